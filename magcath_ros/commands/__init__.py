"""Offline subcommands of ``magcath`` (no ROS)."""
