"""MCAP sessions: writing, reading, recovering (no rclpy needed)."""
