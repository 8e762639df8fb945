"""ROS bags (ROS 1 ``.bag``, ROS 2 sqlite3 and MCAP) without ROS installed, through ``rosbags``
(imported only when a bag is opened or written: ``pip install "terragp[ros]"``).

Modules, by job:

* :mod:`~terragp.io.rosbag.typestore`: the optional ``rosbags`` import, the flavours and the
  typestores (with ``grid_map_msgs`` and ``tf2_msgs`` registered);
* :mod:`~terragp.io.rosbag.topics`: terragp's own topics and the message types each role accepts;
* :mod:`~terragp.io.rosbag.messages`: ROS messages to and from numpy (headers, poses, odometry,
  paths, PointCloud2);
* :mod:`~terragp.io.rosbag.reader`: open a bag, find a role's topic, walk its messages, stamps;
* :mod:`~terragp.io.rosbag.decode`: one collector per message type (odometry, IMU, joystick,
  clouds, commands);
* :mod:`~terragp.io.rosbag.tf`: the tf tree (``/tf`` and ``/tf_static``, ROS 1 and ROS 2
  types), chained and interpolated: poses without odometry, extrinsics of any sensor frame;
* :mod:`~terragp.io.rosbag.writer`: the flavour and target checks and the all-or-nothing writer;
* :mod:`~terragp.io.rosbag.demonstration`, :mod:`~terragp.io.rosbag.drive`: the two log kinds,
  read and written; :mod:`~terragp.io.rosbag.maps`: traversability maps (OccupancyGrid and
  GridMap), written and read; :mod:`~terragp.io.rosbag.paths`: predicted paths, written;
* :mod:`~terragp.io.rosbag.inspect`: ``terragp bag inspect``.

The public names are re-exported by :mod:`terragp.io`; import them from there.
"""

from terragp.io.rosbag.demonstration import (
    clouds_in_base_frame,
    read_demonstration_log,
    write_demonstration_log,
)
from terragp.io.rosbag.drive import read_drive_log, write_drive_log
from terragp.io.rosbag.inspect import BagReport, RoleReport, TopicSummary, inspect_bag
from terragp.io.rosbag.maps import (
    MapGrids,
    grid_to_gridmap_layer,
    occupancy_from_traversability,
    read_map_bag,
    write_map_bag,
)
from terragp.io.rosbag.paths import write_path_bag
from terragp.io.rosbag.reader import open_bag
from terragp.io.rosbag.topics import (
    GRIDMAP_TOPIC,
    MAP_TOPIC,
    META_TOPIC,
    PATH_TOPIC,
    PREDICTED_PATH_TOPIC,
    PREDICTED_POSE_TOPIC,
)
from terragp.io.rosbag.typestore import FLAVOURS, RosbagsNotInstalledError
from terragp.io.rosbag.writer import check_flavour, check_target

__all__ = [
    # reading
    "open_bag",
    "read_demonstration_log",
    "read_drive_log",
    "read_map_bag",
    "MapGrids",
    "clouds_in_base_frame",
    "inspect_bag",
    "BagReport",
    "TopicSummary",
    "RoleReport",
    # writing
    "write_demonstration_log",
    "write_drive_log",
    "write_map_bag",
    "write_path_bag",
    "occupancy_from_traversability",
    "grid_to_gridmap_layer",
    "check_flavour",
    "check_target",
    # names
    "MAP_TOPIC",
    "GRIDMAP_TOPIC",
    "PATH_TOPIC",
    "PREDICTED_PATH_TOPIC",
    "PREDICTED_POSE_TOPIC",
    "META_TOPIC",
    "FLAVOURS",
    "RosbagsNotInstalledError",
]
