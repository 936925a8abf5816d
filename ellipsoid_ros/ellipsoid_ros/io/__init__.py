"""Recordings (rosbag2-compatible MCAP), their summaries and plots; no rclpy here."""
