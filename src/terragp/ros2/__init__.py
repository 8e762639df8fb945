"""terragp on a live robot: ROS 2 nodes (``pip install "terragp[ros2]"``).

rclpy is imported only inside this subpackage, and only where a node runs.
"""

__all__: list[str] = []
