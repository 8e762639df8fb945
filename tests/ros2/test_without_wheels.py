"""What a user without the ``ros2`` extra sees (runs whether or not rclpy is installed)."""
