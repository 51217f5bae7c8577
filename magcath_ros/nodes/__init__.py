"""ROS 2 nodes: thin adapters over :mod:`magcath_ros.model`."""
