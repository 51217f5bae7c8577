"""Bridges to tools outside ROS: OpenIGTLink (3D Slicer, scanners) and Foxglove. No ROS here."""
