"""rclpy nodes: thin shells that translate messages and parameters to the core."""
