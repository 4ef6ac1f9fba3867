"""The offline experiments: the paper's protocol, the redesign loop, the design CLI (no rclpy)."""
