"""Plant models and their vectorised closed-loop simulation (pure: numpy, no rclpy)."""
