"""Bags as they are recorded (issue 11): poses and extrinsics from the tf tree, null topics.

The bags are written by a plain rosbags script (tests/io/rosbag_plain.py): clouds in a lidar
frame and a tf tree ``odom -> base_footprint`` (dynamic, on ``/tf``), ``base_footprint ->
base_link`` (static, on ``/tf_static``) and ``base_link -> lidar`` (on ``/tf``), with no
odometry, IMU or joystick topic, as the SICK and JSK bags of the issue. ROS 1 bags carry the old
``tf/tfMessage`` type, ROS 2 bags ``tf2_msgs/TFMessage``.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from terragp.config import CameraConfig, Config, FramesConfig, TimingConfig, TopicsConfig
from terragp.errors import LogReadError
from terragp.io import inspect_bag, read_demonstration_log
from terragp.io.rosbag.tf import TfBuffer

_spec = importlib.util.spec_from_file_location("_terragp_rosbag_plain",
                                               Path(__file__).with_name("rosbag_plain.py"))
plain = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plain)

SEC, T0 = plain.SEC, plain.T0
#: no odometry, IMU, joystick or commands: poses from tf
NO_ODOM = Config(topics=TopicsConfig(clouds="/points", odometry=None, imu=None, joy=None,
                                     cmd=None))
LIDAR = np.array([0.2, 0.0, 0.5])  # base_link -> lidar
FOOT_Z = 0.1  # base_footprint -> base_link


def _tf_type(flavour: str) -> str:
    return "tf/msg/tfMessage" if flavour == "ros1" else "tf2_msgs/msg/TFMessage"


def _register_tf(b) -> None:
    from rosbags.typesys import get_types_from_msg

    if b.flavour == "ros1":  # ROS 1's tf/tfMessage: not in rosbags' Noetic store
        b.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                         "tf/msg/tfMessage"))
    else:
        b.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                         "tf2_msgs/msg/TFMessage"))


def _tr(b, t_ns, parent, child, xyz, yaw):
    T = b.ts.types
    q = Rotation.from_euler("z", yaw).as_quat()
    return T["geometry_msgs/msg/TransformStamped"](
        header=b.header(t_ns, parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
            rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))


def truth(t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The robot's true base_footprint pose: 1 m/s along a gentle left turn."""
    return np.stack([t_s, 0.1 * t_s**2, np.zeros_like(t_s)], axis=1), 0.2 * t_s


def write_tf_bag(path: Path, flavour: str, *, lidar_yaw_rate: float = 0.0,
                 slash: bool = False) -> Path:
    """3 s: /tf odom -> base_footprint at 10 Hz, base_link -> lidar at 10 Hz (turning at
    ``lidar_yaw_rate`` rad/s), /tf_static base_footprint -> base_link, clouds at 4 Hz in
    ``lidar``; ROS 1 frame ids with a leading ``/`` when ``slash``."""
    b = plain.PlainBag(path, flavour)
    _register_tf(b)
    tft = _tf_type(flavour)
    s = "/" if slash else ""
    T = b.ts.types
    b.add("/tf_static", tft, T0, T[tft](transforms=[
        _tr(b, T0, f"{s}base_footprint", f"{s}base_link", (0.0, 0.0, FOOT_Z), 0.0)]))
    for i in range(31):
        t = T0 + i * SEC // 10
        p, yaw = truth(np.array([i / 10]))
        b.add("/tf", tft, t, T[tft](transforms=[
            _tr(b, t, f"{s}odom", f"{s}base_footprint", p[0], float(yaw[0])),
            _tr(b, t, f"{s}base_link", f"{s}lidar", LIDAR, lidar_yaw_rate * i / 10)]))
    rng = np.random.default_rng(0)
    for k in range(10):
        t = T0 + SEC // 8 + k * SEC // 4  # between tf samples: interpolated
        xyz = rng.uniform([1, -1, -0.6], [3, 1, -0.4], size=(50, 3)).astype(np.float32)
        b.add("/points", "sensor_msgs/msg/PointCloud2", t,
              b.cloud(t, xyz, [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)], 12, frame=f"{s}lidar"))
    return b.close()


@pytest.mark.parametrize("flavour,slash", [("ros1", True), ("mcap", False)])
def test_poses_from_tf_chain_interpolated_at_cloud_stamps(tmp_path, flavour, slash):
    bag = write_tf_bag(tmp_path / plain.bag_name(flavour, "tf"), flavour, slash=slash)
    cfg = Config(topics=NO_ODOM.topics, frames=FramesConfig(odom="odom", base="base_link"))
    log = read_demonstration_log(bag, cfg)
    assert log.meta["pose_source"] == ("tf odom -> base_footprint -> base_link "
                                       "(interpolated at the cloud stamps)")
    assert log.meta["joystick"] is False and log.button_stamps_ns.size == 0
    assert log.odometry.frame_id == "odom" and log.odometry.child_frame_id == "base_link"
    clouds = np.array([c.stamp_ns for c in log.clouds])
    assert clouds.size == 10 and np.isin(clouds, log.odometry.stamp_ns).all()
    k = np.searchsorted(log.odometry.stamp_ns, clouds)
    t_s = (clouds - T0) / 1e9
    p_true, yaw_true = truth(t_s)
    # between two samples 0.1 s apart the path is linear to 1.25e-3 m (0.1 t^2 curvature)
    np.testing.assert_allclose(log.odometry.position[k, :2], p_true[:, :2], atol=2e-3)
    np.testing.assert_allclose(log.odometry.position[k, 2], FOOT_Z, atol=1e-9)
    # slerp of a rotation about z: the yaw is interpolated linearly, here exactly
    yaw = Rotation.from_quat(log.odometry.orientation[k]).as_euler("zyx")[:, 0]
    np.testing.assert_allclose(yaw, yaw_true, atol=1e-9)
    # the lidar is reached through /tf (dynamic topic, constant transform)
    assert log.meta["camera_extrinsic_source"] == "/tf (base_link -> lidar, constant)"
    np.testing.assert_allclose(log.camera_extrinsic[:3, 3], LIDAR, atol=1e-9)
    np.testing.assert_allclose(log.camera_extrinsic[:3, :3], np.eye(3), atol=1e-9)


def test_moving_lidar_moves_each_cloud_into_the_base_frame(tmp_path):
    bag = write_tf_bag(tmp_path / "spin", "mcap", lidar_yaw_rate=1.0)
    raw = read_demonstration_log(bag, Config(topics=NO_ODOM.topics,
                                             camera=CameraConfig(source="config")))
    log = read_demonstration_log(bag, NO_ODOM)
    assert log.meta["camera_extrinsic_source"] == "/tf (base_link -> lidar, per cloud)"
    np.testing.assert_array_equal(log.camera_extrinsic, np.eye(4))
    for c, r in zip(log.clouds, raw.clouds, strict=True):
        assert c.frame_id == "base_link"
        yaw = 1.0 * (c.stamp_ns - T0) / 1e9  # the lidar's yaw at the cloud's stamp
        R = Rotation.from_euler("z", yaw).as_matrix()
        np.testing.assert_allclose(c.points, r.points @ R.T + LIDAR, atol=1e-6)


def test_no_chain_names_the_tree(tmp_path):
    bag = write_tf_bag(tmp_path / "tf", "mcap")
    cfg = Config(topics=NO_ODOM.topics, frames=FramesConfig(odom="map"))
    with pytest.raises(LogReadError, match=r"no chain from frames.odom 'map' to frames.base "
                       r"'base_link' \(transforms in this bag: base_footprint->base_link "
                       r"\(static\), base_link->lidar \(31 samples\), odom->base_footprint"):
        read_demonstration_log(bag, cfg)


def test_clouds_outside_the_tf_span_are_dropped_or_refused(tmp_path):
    bag = write_tf_bag(tmp_path / "tf", "mcap")
    tight = Config(topics=NO_ODOM.topics, timing=TimingConfig(odometry_tolerance_s=0.01))
    # every cloud lies inside the tf span: interpolated, never extrapolated
    assert len(read_demonstration_log(bag, tight).clouds) == 10
    b = plain.PlainBag(tmp_path / "late", "mcap")
    _register_tf(b)
    T = b.ts.types
    tft = _tf_type("mcap")
    for i in range(5):  # tf for 0.4 s only
        t = T0 + i * SEC // 10
        b.add("/tf", tft, t, T[tft](transforms=[_tr(b, t, "odom", "base_link", (i / 10, 0, 0),
                                                    0.0)]))
    for k in range(4):
        t = T0 + k * SEC // 2
        b.add("/points", "sensor_msgs/msg/PointCloud2", t, b.cloud(
            t, np.ones((5, 3), np.float32), [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)], 12,
            frame="base_link"))
    late = b.close()
    with pytest.raises(LogReadError, match=r"no tf pose within 0.1 s of cloud 2"):
        read_demonstration_log(late, NO_ODOM)
    skip = Config(topics=NO_ODOM.topics, timing=TimingConfig(skip_clouds_without_odometry=True))
    log = read_demonstration_log(late, skip)
    assert len(log.clouds) == 2 and log.meta["clouds_dropped_without_odometry"] == 2
    assert log.meta["camera_extrinsic_source"].startswith("identity")


def test_tf_buffer_inverse_and_tolerance():
    cfg = Config()
    buf = TfBuffer(cfg)

    class _M:  # a TFMessage-like object
        def __init__(self, trs):
            self.transforms = trs

    class _H:
        def __init__(self, t, frame):
            self.stamp = type("S", (), {"sec": t // SEC, "nanosec": t % SEC})()
            self.frame_id = frame

    def tr(t, parent, child, x, yaw):
        q = Rotation.from_euler("z", yaw).as_quat()
        v = type("V", (), {"x": x, "y": 0.0, "z": 0.0})()
        r = type("Q", (), {"x": q[0], "y": q[1], "z": q[2], "w": q[3]})()
        return type("TS", (), {"header": _H(t, parent), "child_frame_id": child,
                               "transform": type("T", (), {"translation": v, "rotation": r})()})()

    buf.dynamic(_M([tr(T0, "a", "b", 0.0, 0.0)]), T0)
    buf.dynamic(_M([tr(T0 + SEC, "a", "b", 2.0, np.pi / 2)]), T0 + SEC)
    chain = buf.chain("b", "a")  # the edge traversed child -> parent
    assert chain is not None and chain.inverted == (True,) and not chain.is_static
    stamps = np.array([T0 + SEC // 2, T0 - SEC // 20, T0 - SEC // 5])
    T, ok = buf.lookup(chain, stamps, tolerance_ns=SEC // 10)
    assert ok.tolist() == [True, True, False]  # 0.05 s before: held; 0.2 s before: refused
    fwd = np.linalg.inv(T[0])  # T_a_b at the midpoint: x = 1, yaw = pi/4 (slerp)
    np.testing.assert_allclose(fwd[:3, 3], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_matrix(fwd[:3, :3]).as_euler("zyx")[0],
                               np.pi / 4, atol=1e-12)


def test_inspect_reports_tf_pose_and_extrinsic_sources(tmp_path):
    bag = write_tf_bag(tmp_path / plain.bag_name("ros1", "tf"), "ros1")
    full = inspect_bag(bag, NO_ODOM)
    quick = inspect_bag(bag, NO_ODOM, quick=True)
    for rep in (full, quick):
        assert rep.pose_source == "tf odom -> base_footprint -> base_link (dynamic)"
        assert rep.cloud_frame == "lidar"
        assert rep.extrinsic_source == "tf /tf: base_link -> lidar (dynamic)"
        assert rep.role("tf").status == "ok" and rep.role("tf_static").status == "ok"
        assert rep.role("joy").status == "disabled"
        assert "weak" in rep.role("joy").note
    # one rate per topic, the same in both modes (ROS 1: the index holds every time)
    assert [t.rate_hz for t in full.topics] == [t.rate_hz for t in quick.topics]
    assert {t.topic: round(t.rate_hz or 0, 6) for t in full.topics}["/tf"] == 10.0
    text = full.format()
    assert "poses:         tf odom -> base_footprint -> base_link (dynamic)" in text


def test_drive_pose_from_tf_matches_odometry(tmp_path):
    from terragp.io import read_drive_log, write_drive_log
    from terragp.sim.arena_bag import at_epoch
    from terragp.sim.drives import simulate_test_drive

    log = at_epoch(simulate_test_drive(9, ("asphalt", "grass"), random_state=0))
    no_odom = Config(topics=TopicsConfig(odometry=None))
    a = read_drive_log(write_drive_log(log, tmp_path / "tf", config=no_odom), no_odom)
    b = read_drive_log(write_drive_log(log, tmp_path / "odom"))
    assert a.meta["pose_source"] == "tf odom -> base_link (its own samples)"
    assert b.meta["pose_source"] == "odometry /odom"
    np.testing.assert_array_equal(a.pose.stamp_ns, b.pose.stamp_ns)
    np.testing.assert_allclose(a.pose.position, b.pose.position, atol=1e-12)
    assert b.commands.stamp_ns[0] >= 1_704_067_200 * SEC  # 2024, not 1970
    no_tf = Config(topics=TopicsConfig(odometry=None, tf=None))
    with pytest.raises(LogReadError, match=r"topics.odometry is null and topics.tf is null too, "
                       r"but training a motion model needs the measured poses"):
        read_drive_log(tmp_path / "tf", no_tf)
    # a drive to predict needs no pose: the placeholder at the origin
    assert read_drive_log(tmp_path / "tf", no_tf, require_odometry=False).pose.stamp_ns.size == 1
