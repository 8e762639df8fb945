"""The two real ROS 1 bags of ../shared/data/bags (issue 11): ``bag inspect`` on both, and the
SICK LiDAR bag (clouds and /tf only) read as a demonstration with poses and extrinsic from tf.

Real message layouts, topic names, stamps and rates; nothing here is scored.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from terragp.config import config_from_dict
from terragp.io import inspect_bag, read_demonstration_log

BAGS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bags"
SICK = BAGS / "sick_rms_lms_movement_off.bag"
HUSKY = BAGS / "robot_localization_test1.bag"
pytestmark = pytest.mark.skipif(not (SICK.is_file() and HUSKY.is_file()),
                                reason=f"the real bags of issue 11 are not present at {BAGS}")

#: the SICK bag as a user would configure it: a LMS1xx scan on /cloud, tf /cloud -> /radar
#: (frames: odom = cloud, base = radar), nothing else; the tf starts 0.25 s after the first
#: scan, so the first scans have no pose and are dropped
SICK_CONFIG = {"topics": {"clouds": "/cloud", "odometry": None, "imu": None, "joy": None,
                          "cmd": None},
               "frames": {"odom": "cloud", "base": "radar"},
               "timing": {"skip_clouds_without_odometry": True}}


@pytest.mark.parametrize("quick", [False, True])
def test_inspect_husky(quick):
    rep = inspect_bag(HUSKY, quick=quick)
    odom = rep.role("odometry")
    assert odom.status == "missing" and odom.topic == "/husky_velocity_controller/odom"
    # the robot's odometry is never proposed as ground truth
    gt = rep.role("ground_truth")
    assert gt.status == "not used" and gt.candidates == ()
    assert rep.role("imu").status == "ok" and rep.role("clouds").status == "missing"
    assert "no topic of type sensor_msgs/PointCloud2" in rep.role("clouds").note
    rates = {t.topic: t.rate_hz for t in rep.topics}
    assert rates["/husky_velocity_controller/odom"] == pytest.approx(9.99, abs=0.01)
    assert rates["/imu/data"] == pytest.approx(30.01, abs=0.01)
    assert rep.pose_source == ("none: /odom not in bag; set topics.odometry: "
                               "/husky_velocity_controller/odom")
    cfg = config_from_dict({"topics": {"odometry": "/husky_velocity_controller/odom"}})
    assert inspect_bag(HUSKY, cfg, quick=quick).pose_source == \
        "odometry /husky_velocity_controller/odom"


def test_inspect_rates_agree_between_modes():
    for bag in (SICK, HUSKY):
        full, quick = inspect_bag(bag), inspect_bag(bag, quick=True)
        assert [(t.topic, t.count, t.rate_hz) for t in full.topics] == \
            [(t.topic, t.count, t.rate_hz) for t in quick.topics]


def test_inspect_sick_names_tf_poses_and_extrinsic():
    rep = inspect_bag(SICK, config_from_dict(SICK_CONFIG))
    assert rep.role("clouds").status == "ok" and rep.role("tf").status == "ok"
    assert rep.pose_source == "tf cloud -> radar (dynamic)"
    assert rep.cloud_frame == "cloud"
    assert rep.extrinsic_source == "tf /tf: radar -> cloud (dynamic)"
    assert rep.tf_edges == "cloud->radar (17 samples)"
    default = inspect_bag(SICK)
    assert default.role("odometry").note.startswith(
        "/odom not in bag; this bag has no topic of type nav_msgs/Odometry; set "
        "topics.odometry: null")
    assert "candidates: /cloud, /cloud_radar_rawtarget, /cloud_radar_track" in default.format()


@pytest.mark.parametrize("header_stamps", [True, False])
def test_sick_reads_with_poses_from_tf(header_stamps):
    cfg = config_from_dict({**SICK_CONFIG, "timing": {**SICK_CONFIG["timing"],
                                                      "use_header_stamps": header_stamps}})
    log = read_demonstration_log(SICK, cfg)
    assert log.meta["pose_source"] == "tf cloud -> radar (interpolated at the cloud stamps)"
    assert log.meta["camera_extrinsic_source"] == "/tf (radar -> cloud, constant)"
    assert log.meta["joystick"] is False and log.imu is None
    n = len(log.clouds)
    assert 70 <= n <= 89 and n + log.meta["clouds_dropped_without_odometry"] == 89
    np.testing.assert_allclose(log.camera_extrinsic, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(log.odometry.position, 0.0, atol=1e-12)  # standing still
    assert log.clouds[0].stamp_ns > 1_600_000_000 * 10**9  # 2022 wall-clock stamps
    assert all(c.points.shape == (541, 3) for c in log.clouds)
