"""ROS 2 through rclpy: play a bag live and run terragp as nodes (``pip install "terragp[ros2]"``).

rclpy and the message wheels are imported only when a node or the player starts
(:func:`terragp.ros2._runtime.require_rclpy`), so ``import terragp`` and the CLI's help work
without them. Modules, by job:

* :mod:`~terragp.ros2._runtime`: the optional import, the loopback and domain settings, the
  context, node and executor helpers, and the QoS profiles;
* :mod:`~terragp.ros2._convert`: numpy to and from messages (PointCloud2 with the
  traversability fields, OccupancyGrid, PoseStamped, String) and bag messages (rosbags) to
  rclpy messages;
* :mod:`~terragp.ros2.bag_play`: :func:`play_bag`, a bag's messages published with their timing;
* :mod:`~terragp.ros2.traversability_node`: ``terragp node traversability``, the live map;
* :mod:`~terragp.ros2._motion_convert`: commands, IMU and odometry to arrays; the predicted
  path, pose and terrain belief to messages;
* :mod:`~terragp.ros2.motion_node`: ``terragp node motion``, seed 001's Algorithm 1 live.
"""

__all__: list[str] = []
