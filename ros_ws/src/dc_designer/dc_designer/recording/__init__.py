"""Recording the loop's pairs and keeping data sets and results on disk (no rclpy)."""
