"""Reading bags written by a plain rosbags script (ROS 1, ROS 2 sqlite3, ROS 2 MCAP)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terragp.config import CameraConfig, Config, JoyConfig, MotionConfig, TopicsConfig
from terragp.errors import LogReadError
from terragp.io import inspect_bag, read_demonstration_log, read_drive_log
from terragp.io.rosbag.messages import pointcloud2_to_xyz
from terragp.io.rosbag.typestore import RosbagsNotInstalledError, require_rosbags

_spec = importlib.util.spec_from_file_location("_terragp_rosbag_plain",
                                               Path(__file__).with_name("rosbag_plain.py"))
plain = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plain)

FLAVOURS = ["ros1", "sqlite3", "mcap"]
CFG = Config(joy=JoyConfig(button=plain.DEMO_BUTTON))


bag_name = plain.bag_name


@pytest.fixture(scope="module", params=FLAVOURS)
def demo_bag(request, tmp_path_factory):
    d = tmp_path_factory.mktemp(f"plain_{request.param}")
    return plain.write_plain_demo(d / bag_name(request.param), request.param)


# ---------------------------------------------------------------------- demonstration logs

def test_demonstration_log_from_plain_bag(demo_bag):
    log = read_demonstration_log(demo_bag, CFG)
    # clouds: all 6, shuffled field offsets decoded, NaNs of the non-dense cloud dropped
    assert [c.stamp_ns for c in log.clouds] == plain.DEMO_CLOUD_STAMPS
    for k, c in enumerate(log.clouds):
        expected = plain.demo_points(k)
        if k == 2:
            expected = expected[5:]
        np.testing.assert_allclose(c.points, expected, atol=1e-6)
        assert c.frame_id == "camera_optical_frame"
        assert c.points.dtype == np.float64
    # rising edges only: the first press is held over 3 messages, yet counts once
    np.testing.assert_array_equal(log.button_stamps_ns, plain.DEMO_PRESSES)
    assert log.button_stamps_ns.dtype == np.int64
    # odometry in odom, strictly increasing ns
    assert log.odometry.frame_id == "odom" and log.odometry.child_frame_id == "base_link"
    assert log.odometry.stamp_ns.size == 61 and np.all(np.diff(log.odometry.stamp_ns) > 0)
    np.testing.assert_allclose(log.odometry.position[:, 0], 0.5 * np.arange(61) / 20)
    # IMU: gravity included, orientation not provided (covariance[0] = -1) -> None
    assert log.imu is not None and log.imu.orientation is None
    np.testing.assert_allclose(log.imu.linear_acceleration[:, 2], 9.81)
    assert log.meta["imu_orientation_provided"] is False
    assert log.meta["imu_acceleration_covariance"] == "unknown"
    np.testing.assert_allclose(log.camera_extrinsic, CFG.camera.extrinsic())
    assert log.ground_truth is None
    assert log.meta["flavour"] in ("ros1", "sqlite3", "mcap")


def test_mcap_file_inside_bag_folder_is_accepted(tmp_path):
    bag = plain.write_plain_demo(tmp_path / "run", "mcap")
    (mcap,) = bag.glob("*.mcap")
    log = read_demonstration_log(mcap, CFG)
    assert len(log.clouds) == 6


def test_joy_button_index_is_configurable(demo_bag):
    # button 0 is never pressed in the plain bag: no events, no error
    log = read_demonstration_log(demo_bag, Config(joy=JoyConfig(button=0)))
    assert log.button_stamps_ns.size == 0


def test_imu_optional_when_disabled(demo_bag):
    log = read_demonstration_log(demo_bag, Config(joy=JoyConfig(button=2),
                                                  topics=TopicsConfig(imu=None)))
    assert log.imu is None


def test_imu_orientation_kept_when_provided(tmp_path):
    b = plain.PlainBag(tmp_path / "imu", "mcap")
    for i in range(5):
        t = plain.T0 + i * plain.SEC // 10
        b.add("/imu/data", "sensor_msgs/msg/Imu", t, b.imu(t, orientation=True))
        b.add("/cmd_vel", "geometry_msgs/msg/Twist", t, b.twist(0.1, 0.0))
        b.add("/odom", "nav_msgs/msg/Odometry", t, b.odom(t, 0.0))
    log = read_drive_log(b.close())
    np.testing.assert_allclose(log.imu.orientation, np.tile([0, 0, 0, 1.0], (5, 1)))


# ---------------------------------------------------------------------------- drive logs

@pytest.mark.parametrize("flavour,stamped", [("ros1", False), ("sqlite3", True), ("mcap", True),
                                             ("mcap", False)])
def test_drive_log_from_plain_bag(tmp_path, flavour, stamped):
    bag = plain.write_plain_drive(tmp_path / bag_name(flavour, "drive"), flavour, stamped=stamped)
    log = read_drive_log(bag, Config(motion=MotionConfig(track_width_m=0.6)), terrain="grass")
    assert log.commands.stamp_ns.size == 40
    np.testing.assert_array_equal(log.commands.stamp_ns, plain.T0 + np.arange(40) * plain.SEC // 20)
    np.testing.assert_allclose(log.commands.linear_x, 0.5)
    np.testing.assert_allclose(log.commands.angular_z, 0.2)
    assert log.imu.stamp_ns.size == 200
    np.testing.assert_allclose(log.imu.linear_acceleration[:, 2].mean(), 9.81, atol=0.02)
    assert log.pose.stamp_ns.size == 40
    yaw = 2 * np.arctan2(log.pose.orientation[:, 2], log.pose.orientation[:, 3])
    np.testing.assert_allclose(yaw, 0.2 * np.arange(40) / 20, atol=1e-9)
    assert log.track_width_m == 0.6
    assert list(np.unique(log.terrain)) == ["grass"] and log.terrain.size == 40


def test_drive_log_without_odometry_only_when_allowed(tmp_path):
    b = plain.PlainBag(tmp_path / "noodom", "mcap")
    for i in range(10):
        t = plain.T0 + i * plain.SEC // 20
        b.add("/cmd_vel", "geometry_msgs/msg/Twist", t, b.twist(0.5, 0.0))
    for i in range(50):
        t = plain.T0 + i * plain.SEC // 100
        b.add("/imu/data", "sensor_msgs/msg/Imu", t, b.imu(t))
    bag = b.close()
    with pytest.raises(LogReadError, match="no topic '/odom' for the odometry"):
        read_drive_log(bag)
    log = read_drive_log(bag, require_odometry=False)
    assert log.meta["odometry"] is False and log.meta["topics"]["odometry"] is None
    assert log.commands.stamp_ns.size == 10 and log.imu.stamp_ns.size == 50
    assert log.pose.stamp_ns.tolist() == [plain.T0]  # placeholder: the origin, first command
    np.testing.assert_array_equal(log.pose.position, [[0.0, 0.0, 0.0]])
    with_odom = plain.write_plain_drive(tmp_path / "d", "mcap")
    log = read_drive_log(with_odom, require_odometry=False)
    assert log.meta["odometry"] is True and log.pose.stamp_ns.size == 40
    # an odometry topic of the wrong type is an error even when odometry is optional
    cfg = Config(topics=TopicsConfig(odometry="/imu/data"))
    with pytest.raises(LogReadError, match="odometry must be nav_msgs/Odometry"):
        read_drive_log(with_odom, cfg, require_odometry=False)


def test_drive_command_type_restriction(tmp_path):
    bag = plain.write_plain_drive(tmp_path / "d", "mcap", stamped=False)
    with pytest.raises(LogReadError, match=r"carries geometry_msgs/Twist.*TwistStamped"):
        read_drive_log(bag, Config(motion=MotionConfig(command_type="TwistStamped")))


# ----------------------------------------------------------------------- PointCloud2 decode

def _cloud_msg(raw, fields, step, **kw):
    return plain.PlainBag(Path("unused"), "mcap").cloud(plain.T0, raw, fields, step, **kw)


def test_pointcloud2_float64_fields_and_big_endian():
    xyz = np.array([[1.0, 2.0, 3.0], [-4.5, 5.25, 6.125]])
    dt = np.dtype({"names": ["y", "x", "z"], "formats": [">f8", ">f8", ">f8"],
                   "offsets": [0, 8, 16], "itemsize": 32})
    rec = np.zeros(2, dtype=dt)
    rec["x"], rec["y"], rec["z"] = xyz.T
    msg = _cloud_msg(rec, [("y", 0, 8), ("x", 8, 8), ("z", 16, 8)], 32, bigendian=True)
    np.testing.assert_array_equal(pointcloud2_to_xyz(msg), xyz)


def test_pointcloud2_organised_with_row_padding():
    # 2 rows x 3 points of 12 bytes, each row padded to 40 bytes; one NaN (no disparity)
    xyz = np.arange(18, dtype=np.float32).reshape(2, 3, 3)
    xyz[1, 1, 2] = np.nan
    raw = np.zeros((2, 40), dtype=np.uint8)
    for r in range(2):
        raw[r, :36] = np.frombuffer(xyz[r].astype("<f4").tobytes(), dtype=np.uint8)
    raw[:, 36:] = 0xFF  # padding bytes must be skipped
    msg = _cloud_msg(raw, [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)], 12, width=3, height=2,
                     row_step=40, dense=False)
    got = pointcloud2_to_xyz(msg)
    expected = xyz.reshape(-1, 3).astype(float)
    expected = expected[np.all(np.isfinite(expected), axis=1)]
    np.testing.assert_array_equal(got, expected)
    assert got.shape == (5, 3)


def test_pointcloud2_errors():
    rec, fields, step = plain.shuffled_cloud_bytes(np.zeros((4, 3)))
    no_z = [f for f in fields if f[0] != "z"]
    with pytest.raises(LogReadError, match=r"no z field \(fields: intensity, x, ring, y\)"):
        pointcloud2_to_xyz(_cloud_msg(rec, no_z, step))
    short = _cloud_msg(rec, fields, step, width=5)
    with pytest.raises(LogReadError, match="truncated"):
        pointcloud2_to_xyz(short)
    with pytest.raises(LogReadError, match="does not fit in point_step"):
        pointcloud2_to_xyz(_cloud_msg(rec, fields + [("w", 22, 7)], step))
    msg = _cloud_msg(rec, fields, step)
    msg.fields[1].count = 2  # z with two values per point
    with pytest.raises(LogReadError, match="field 'z' has count 2; x, y, z must be single"):
        pointcloud2_to_xyz(msg)


# ------------------------------------------------------------------------------- extrinsic

def test_extrinsic_from_tf_static(tmp_path):
    b = plain.PlainBag(tmp_path / "tf", "mcap")
    T = b.ts.types
    # base_link -> mast (1.5 m up) -> camera_optical_frame (0.2 m ahead, optical rotation)
    def tr(parent, child, xyz, q):
        return T["geometry_msgs/msg/TransformStamped"](
            header=b.header(plain.T0, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))
    q_opt = [-0.5, 0.5, -0.5, 0.5]  # optical (z fwd, x right, y down) in a REP 103 frame
    b.add("/tf_static", "tf2_msgs/msg/TFMessage", plain.T0, T["tf2_msgs/msg/TFMessage"](
        transforms=[tr("base_link", "mast", (0, 0, 1.5), (0, 0, 0, 1)),
                    tr("mast", "camera_optical_frame", (0.2, 0, 0), q_opt)]))
    demo = plain.write_plain_demo(tmp_path / "demo_tf", "mcap")
    # merge: rewrite the demo's messages plus the tf into one bag
    from rosbags.highlevel import AnyReader
    with AnyReader([demo]) as r:
        for conn, t, raw in r.messages():
            b.add(conn.topic, conn.msgtype, t, r.deserialize(raw, conn.msgtype))
    bag = b.close()
    cfg = Config(joy=JoyConfig(button=2), camera=CameraConfig(source="tf_static"))
    log = read_demonstration_log(bag, cfg)
    ext = log.camera_extrinsic
    np.testing.assert_allclose(ext[:3, 3], [0.2, 0, 1.5], atol=1e-12)
    np.testing.assert_allclose(ext[:3, :3] @ [0, 0, 1], [1, 0, 0], atol=1e-12)  # z_opt = forward
    np.testing.assert_allclose(ext[:3, :3] @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # x_opt = right
    assert log.meta["camera_extrinsic_source"] == "/tf_static"
    bad = Config(joy=JoyConfig(button=2), camera=CameraConfig(source="tf_static",
                                                              base_frame="chassis"))
    with pytest.raises(LogReadError, match=r"no transform chain from 'chassis' to the clouds' "
                                           r"frame 'camera_optical_frame'"):
        read_demonstration_log(bag, bad)


# --------------------------------------------------------------------------------- inspect

def test_inspect_plain_bag(demo_bag):
    rep = inspect_bag(demo_bag)
    by_topic = {t.topic: t for t in rep.topics}
    assert by_topic["/odom"].count == 61 and by_topic["/odom"].msgtype == "nav_msgs/msg/Odometry"
    assert by_topic["/odom"].rate_hz == pytest.approx(20.0)
    assert by_topic["/imu/data"].rate_hz == pytest.approx(50.0)
    assert by_topic["/camera/points"].count == 6
    assert rep.start_ns == plain.T0 and rep.end_ns == plain.T0 + 3 * plain.SEC
    assert rep.duration_s == pytest.approx(3.0)
    assert rep.message_count == 61 + 151 + 6 + 31
    assert rep.role("clouds").status == "ok" and rep.role("clouds").topic == "/camera/points"
    assert rep.role("cmd").status == "missing"
    text = rep.format()
    assert "/camera/points" in text and "sensor_msgs/PointCloud2" in text and "20.00" in text


def test_inspect_suggests_topics(tmp_path):
    bag = plain.write_plain_demo(tmp_path / "odd", "sqlite3", odom_topic="/wheel/odometry",
                                 cloud_topic="/stereo/points2")
    rep = inspect_bag(bag)
    odom = rep.role("odometry")
    assert odom.status == "missing" and odom.topic == "/wheel/odometry"
    assert "set topics.odometry: /wheel/odometry" in odom.note
    assert "set topics.clouds: /stereo/points2" in rep.role("clouds").note
    cfg = Config(topics=TopicsConfig(odometry="/wheel/odometry", clouds="/stereo/points2"))
    assert inspect_bag(bag, cfg).role("odometry").status == "ok"


# ---------------------------------------------------------------------- missing dependency

def test_missing_rosbags_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "rosbags", None)
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)
    with pytest.raises(RosbagsNotInstalledError, match=r'pip install "terragp\[ros\]"'):
        require_rosbags()


# ------------------------------------------------------------------ property: any layout

@settings(max_examples=40, deadline=None)
@given(order=st.permutations(["x", "y", "z", "intensity"]),
       xyz_double=st.booleans(), big=st.booleans(), pad=st.integers(0, 9),
       height=st.integers(1, 3), row_pad=st.integers(0, 7), seed=st.integers(0, 2**16))
def test_pointcloud2_any_layout_decodes(order, xyz_double, big, pad, height, row_pad, seed):
    """Fields in any order and type, padding between them and at row ends, either byte order:
    the decoded x, y, z equal the encoded ones (reference: a per-point struct loop)."""
    import struct

    rng = np.random.default_rng(seed)
    width = 4
    pts = rng.normal(size=(height * width, 3)).astype(np.float32).astype(float)
    pts[rng.random(len(pts)) < 0.2, 0] = np.nan  # some "no return" points
    types = {c: (8 if xyz_double else 7) for c in "xyz"}
    types["intensity"] = 2  # uint8
    size = {7: 4, 8: 8, 2: 1}
    fmt = {7: "f", 8: "d", 2: "B"}
    offsets, off = {}, 0
    for name in order:
        offsets[name] = off
        off += size[types[name]] + pad
    step = off
    row_step = width * step + row_pad
    e = ">" if big else "<"
    raw = bytearray(row_step * height)
    for i, p in enumerate(pts):
        r, c = divmod(i, width)
        base = r * row_step + c * step
        vals = {"x": p[0], "y": p[1], "z": p[2], "intensity": 200}
        for name in order:
            struct.pack_into(e + fmt[types[name]], raw, base + offsets[name], vals[name])
    msg = _cloud_msg(np.frombuffer(bytes(raw), dtype=np.uint8),
                     [(n, offsets[n], types[n]) for n in order], step, width=width,
                     height=height, row_step=row_step, bigendian=big, dense=False)
    got = pointcloud2_to_xyz(msg)
    expected = pts[np.all(np.isfinite(pts), axis=1)]
    np.testing.assert_array_equal(got, expected)


def test_inspect_empty_topic_and_optional_roles(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(tmp_path / "empty", version=8, storage_plugin=StoragePlugin.MCAP) as w:
        w.add_connection("/camera/points", "sensor_msgs/msg/PointCloud2",
                         typestore=plain.store("mcap"))
    rep = inspect_bag(tmp_path / "empty")
    assert rep.start_ns is None and rep.message_count == 0 and "empty bag" in rep.format()
    assert rep.role("clouds").status == "empty"
    assert rep.role("ground_truth").status == "not used"
    assert rep.role("odometry").status == "missing"
    with pytest.raises(LogReadError, match="no topic '/odom' for the odometry"):
        read_demonstration_log(tmp_path / "empty")


def test_rosbags_is_imported_lazily():
    import subprocess

    code = ("import sys, terragp.io, terragp.config, terragp.cli.bag; "
            "print('rosbags' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_reading_without_rosbags_fails_clearly(demo_bag, monkeypatch, capsys):
    from terragp.cli import main

    for name in [m for m in sys.modules if m == "rosbags" or m.startswith("rosbags.")]:
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(RosbagsNotInstalledError, match=r'pip install "terragp\[ros\]"'):
        read_demonstration_log(demo_bag, CFG)
    assert main(["bag", "inspect", str(demo_bag)]) == 2
    assert 'pip install "terragp[ros]"' in capsys.readouterr().err


def test_inspect_quick_uses_the_index(demo_bag):
    full, quick = inspect_bag(demo_bag), inspect_bag(demo_bag, quick=True)
    assert [(t.topic, t.count) for t in quick.topics] == [(t.topic, t.count) for t in full.topics]
    assert (quick.start_ns, quick.end_ns) == (full.start_ns, full.end_ns)
    by_topic = {t.topic: t for t in quick.topics}
    # issue 11: one rate per topic, never two figures in the two modes. A ROS 1 index holds
    # every message's time: the quick report equals the full one; a ROS 2 index holds counts
    # only: no per-topic times, so no rate (it used to be count / bag duration)
    if str(demo_bag).endswith(".bag"):
        assert [(t.topic, t.first_ns, t.last_ns, t.rate_hz) for t in quick.topics] == \
            [(t.topic, t.first_ns, t.last_ns, t.rate_hz) for t in full.topics]
        assert by_topic["/odom"].rate_hz == pytest.approx(20.0)
    else:
        assert all(t.rate_hz is None and t.first_ns is None for t in quick.topics)
        assert {t.topic: t.rate_hz for t in full.topics}["/odom"] == pytest.approx(20.0)
        assert "run without --quick" in quick.format()
    assert [r.status for r in quick.roles] == [r.status for r in full.roles]
