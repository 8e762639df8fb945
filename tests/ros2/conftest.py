"""Fixtures of the ROS 2 tests: the loopback, a random domain, a tiny demonstration bag.

Discovery is kept on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in a random
``ROS_DOMAIN_ID`` per test session, set here before any rclpy context is initialised (the node
subprocesses inherit them). The tests that need rclpy skip, with the reason, when it is absent.
"""

from __future__ import annotations

import os
import random

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 101)))
os.environ.setdefault("TERRAGP_NO_PROGRESS", "1")
