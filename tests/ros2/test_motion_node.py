"""``terragp node motion``: the live stream gives what ``motion predict`` gives offline.

Without rclpy, :class:`~terragp.ros2.motion_node.MotionStream` is checked against the offline
prediction by replaying the bag's messages in stamp order in this process. With rclpy (the
``[ros2]`` extra), the node runs as its own process on the real middleware (Fast DDS, loopback
only: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a random ``ROS_DOMAIN_ID``), a simulated
drive bag is played into it at 3x its speed and a subscriber checks the terrain beliefs and
predicted paths against the offline ``motion predict`` of the same bag and model.

Tolerance: the node runs the offline code (the same :class:`DynamicPredictor`, the same inputs
in the same order, float64 all the way through DDS), so the path's first pose at each command
equals the offline prediction's row to 1e-9 (the start pose is interpolated by other code, a
rounding's difference); its second pose, one measured command period later, equals the next
row to 1e-6 m: the simulated periods alternate 333 333 333 and 333 333 334 ns, the look-ahead
uses their median. The pose at the horizon (``-p horizon_s:=2.0`` overriding ``--horizon``: 6
steps) equals the in-process stream's to 1e-9, its covariance to 1e-12 in the x, y, yaw entries
of the 6 x 6.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.evaluation.motion_plots import plot_prediction  # noqa: F401 - offline as the CLI
from terragp.io import read_drive_log
from terragp.motion.model_file import load_motion_model
from terragp.motion.pipeline import run_dynamic
from terragp.motion.prediction import predict_motion_from_bag
from terragp.motion.training import parse_bag_terrain, train_motion_from_bags
from terragp.ros2.motion_node import MotionStream
from terragp.sim.drive_bags import simulate_drive_bags

try:  # an import, not a look-up: rclpy without its RMW wheel is there but does not import
    import rclpy  # noqa: F401

    HAVE_RCLPY = True
except ImportError:
    HAVE_RCLPY = False
needs_rclpy = pytest.mark.skipif(not HAVE_RCLPY, reason='rclpy absent: pip install '
                                 '"terragp[ros2]" (ROS 2 wheels) to test the node on DDS')
SMALL = {"n_max": 60, "n_hyper": 40, "n_classifier": 90}  # tiny models: fast, not accurate
RATE = 3.0  # bag play speed-up
HORIZON_S = 1.0
SRC = str(Path(__file__).resolve().parents[2] / "src")


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """A simulated drive bag, a model trained on the simulated training drives, and the offline
    `motion predict` of the bag (its prediction.csv rows)."""
    d = tmp_path_factory.mktemp("node_motion")
    sim = simulate_drive_bags(d / "drives", random_state=0, n_cases=60, n_test_positions=45)
    train_motion_from_bags([parse_bag_terrain(s) for s in sim["bag_args"]], d / "motion.npz",
                           random_state=0, **SMALL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        predict_motion_from_bag(sim["test"], d / "motion.npz", d / "pred")
    with open(d / "pred" / "prediction.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return {"dir": d, "bag": sim["test"], "model": d / "motion.npz", "rows": rows}


def _offline(rows):
    mean = np.array([[float(r["x_m"]), float(r["y_m"]), float(r["theta_rad"])] for r in rows])
    cov = np.array([[float(r["cov_xx"]), float(r["cov_xy"]), float(r["cov_xtheta"]),
                     float(r["cov_yy"]), float(r["cov_ytheta"]), float(r["cov_thetatheta"])]
                    for r in rows])
    return (np.array([int(r["stamp_ns"]) for r in rows]), mean, cov,
            [r["applied_terrain"] for r in rows[1:]])


def _offline_beliefs(bag, model, stamps):
    """The Bayes filter's belief at each command stamp in the offline replay."""
    from terragp.motion.dataset import VelocityDataset

    log = read_drive_log(bag, require_odometry=False)
    mm = load_motion_model(model)
    K = stamps.size
    b = 0.5 * mm.track_width_m * log.commands.angular_z
    ds = VelocityDataset(X=np.full((K - 1, 6), np.nan), Y=np.full((K - 1, 2), np.nan),
                         stamp_ns=stamps, left=(log.commands.linear_x - b)[:-1],
                         right=(log.commands.linear_x + b)[:-1], dt_s=np.diff(stamps) * 1e-9,
                         pose_xyt=np.zeros((K, 3)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_dynamic(log, ds, mm.classifier, mm.velocity, tau_mps=mm.tau_mps)
    prior = np.asarray(mm.classifier.prior_, dtype=float)
    out = []
    for t in stamps:
        i = int(np.searchsorted(res.class_stamp_ns, t, side="right"))
        out.append(res.belief[i - 1] if i else prior / prior.sum())
    return res.classes, np.array(out), int(res.class_stamp_ns.size)


def _cov3(c6):
    xx, xy, xt, yy, yt, tt = c6
    return np.array([[xx, xy, xt], [xy, yy, yt], [xt, yt, tt]])


# ------------------------------------------------------------------ without the middleware

def _replay(stream, bag):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # out of the small model's training range
        return stream.replay(read_drive_log(bag, require_odometry=False))


def test_stream_matches_motion_predict(drive):
    stamps, mean, cov, applied = _offline(drive["rows"])
    mm = load_motion_model(drive["model"])
    ups = _replay(MotionStream(mm, horizon_s=HORIZON_S), drive["bag"])
    assert [u.stamp_ns for u in ups] == stamps.tolist()
    got = np.array([u.path_mean[0] for u in ups])
    np.testing.assert_allclose(got, mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array([u.path_cov[0] for u in ups]),
                               np.array([_cov3(c) for c in cov]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array([u.path_mean[1] for u in ups[:-1]]), mean[1:],
                               rtol=0, atol=1e-6)
    assert [u.applied for u in ups[:-1]] == applied
    classes, beliefs, n_class = _offline_beliefs(drive["bag"], drive["model"], stamps)
    assert list(ups[0].classes) == list(classes)
    np.testing.assert_allclose(np.array([u.belief for u in ups]), beliefs, atol=1e-12)
    assert n_class >= 1 and ups[-1].n_classifications == n_class
    # the horizon: ceil(1.0 s / (1/3 s)) = 3 steps ahead, stamped one period apart
    assert all(u.path_mean.shape == (4, 3) for u in ups[2:])
    assert np.allclose(np.diff(ups[-1].path_stamp_ns), 1e9 / 3, atol=2)
    # the position uncertainty grows along the look-ahead
    tr = [np.trace(c[:2, :2]) for c in ups[-1].path_cov]
    assert all(b > a for a, b in zip(tr, tr[1:], strict=False))


def test_lookahead_first_step_is_the_next_commands_step(drive):
    from terragp.motion.pipeline import DynamicPredictor

    mm = load_motion_model(drive["model"])
    p = DynamicPredictor(mm.classifier, mm.velocity, tau_mps=mm.tau_mps)
    with pytest.raises(InputError, match="add_command first"):
        p.lookahead(3, 0.3)
    p.add_command(0, 0.4, 0.5)
    p.add_command(300_000_000, 0.6, 0.7)
    mean, cov = p.lookahead(4, 0.25)
    assert mean.shape == (5, 5) and cov.shape == (5, 5, 5)
    np.testing.assert_array_equal(mean[0], p.state.mean)  # the predictor is unchanged
    p.add_command(550_000_000, 0.9, 0.9)  # 0.25 s later: the step look-ahead made first
    np.testing.assert_allclose(p.state.mean, mean[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(p.state.cov, cov[1], rtol=0, atol=1e-12)
    with pytest.raises(InputError, match="dt_s"):
        p.lookahead(1, 0.0)


def test_stream_anchor_pose_starts_at_the_odometry(drive):
    from terragp._geometry import yaw_from_quaternion

    mm = load_motion_model(drive["model"])
    ups = _replay(MotionStream(mm, horizon_s=HORIZON_S, anchor="pose"), drive["bag"])
    log = read_drive_log(drive["bag"])
    t = log.pose.stamp_ns
    u = ups[20]
    tq = float(u.stamp_ns - t[0])
    tf = (t - t[0]).astype(float)
    yaw = np.unwrap(yaw_from_quaternion(log.pose.orientation))
    want = [np.interp(tq, tf, log.pose.position[:, 0]), np.interp(tq, tf, log.pose.position[:, 1]),
            np.interp(tq, tf, yaw)]  # the odometry at the command, as motion predict reads it
    assert u.anchor == "pose"
    np.testing.assert_allclose(u.path_mean[0], want, atol=1e-9)
    assert u.path_cov[0, 0, 0] == pytest.approx(0.01 ** 2)


def test_stream_waits_for_the_imu_then_times_out(drive):
    mm = load_motion_model(drive["model"])
    s = MotionStream(mm, sync_timeout_s=0.05, use_pose=False)
    s.add_imu(1_000_000_000, 9.81)
    s.add_command(1_000_000_000, 0.5, 0.0, arrival_s=10.0)
    assert s.poll(10.01) == []  # no IMU after the stamp yet
    s.add_imu(1_010_000_000, 9.81)
    assert len(s.poll(10.02)) == 1  # the IMU passed the stamp
    s.add_command(1_333_000_000, 0.5, 0.0, arrival_s=10.3)
    assert s.poll(10.32) == []
    (u,) = s.poll(10.36)  # waited sync_timeout_s
    assert u.wait_s >= 0.05 and s.counters.timed_out == 1
    s.add_command(1_333_000_000, 0.5, 0.0, arrival_s=10.4)  # a repeated stamp: dropped
    s.add_command(1_666_000_000, float("nan"), 0.0, arrival_s=10.4)
    assert s.counters.dropped_commands == 2 and s.pending() == 0


def test_stream_restarts_when_the_bag_plays_again(drive):
    mm = load_motion_model(drive["model"])
    log = read_drive_log(drive["bag"], require_odometry=False)
    s = MotionStream(mm, horizon_s=HORIZON_S)
    first = _replay(s, drive["bag"])
    again = _replay(s, drive["bag"])  # time jumps back 15 s: a new drive, not dropped messages
    assert s.counters.restarts == 1 and s.counters.dropped_commands == 0
    assert len(again) == len(first) == log.commands.stamp_ns.size
    np.testing.assert_array_equal(np.array([u.path_mean for u in again]),
                                  np.array([u.path_mean for u in first]))


def test_stream_refuses_bad_settings(drive):
    mm = load_motion_model(drive["model"])
    with pytest.raises(InputError, match="anchor"):
        MotionStream(mm, anchor="map")
    with pytest.raises(InputError, match="horizon_s"):
        MotionStream(mm, horizon_s=-1.0)
    with pytest.raises(InputError, match="unknown terrain"):
        MotionStream(mm, initial_terrain="ice")


def test_ros_parameters_take_their_defaults_type():
    from terragp.ros2.motion_node import _coerce

    assert _coerce("horizon_s", 2, 3.0) == 2.0 and isinstance(_coerce("horizon_s", 2, 3.0), float)
    assert _coerce("topics.cmd", "/cmd", "/cmd_vel") == "/cmd"
    assert _coerce("timing.use_header_stamps", False, True) is False
    with pytest.raises(InputError, match="horizon_s must be a number, got 'far'"):
        _coerce("horizon_s", "far", 3.0)
    with pytest.raises(InputError, match="true or false"):
        _coerce("timing.use_header_stamps", 1, True)


def test_node_motion_without_the_wheels_names_the_extra(drive):
    # as a user without the extra: rclpy hidden from a subprocess (test_without_wheels' runner)
    spec = importlib.util.spec_from_file_location(
        "_terragp_ros2_without_wheels", Path(__file__).with_name("test_without_wheels.py"))
    ww = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ww)
    r = ww._run("node", "motion", "--model", str(drive["model"]))
    assert r.returncode == 2
    assert 'pip install "terragp[ros2]"' in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_cli_defaults_are_the_nodes():
    from terragp.cli import build_parser
    from terragp.ros2 import motion_node

    a = build_parser().parse_args(["node", "motion", "--model", "m.npz", "--ros-args", "-p",
                                   "anchor:=pose"])
    assert a.horizon_s == motion_node.DEFAULT_HORIZON_S
    assert a.anchor == motion_node.ANCHORS[0] and a.ros_args == ["-p", "anchor:=pose"]


def test_cli_missing_model_is_clear(tmp_path, capsys):
    from terragp.cli import main

    assert main(["node", "motion", "--model", str(tmp_path / "none.npz")]) == 2
    assert "no such file; train one with `terragp motion train`" in capsys.readouterr().err


# --------------------------------------------------------------------- on the middleware

def _start_node(model, *extra):
    """``terragp node motion`` in a subprocess (the conftest's loopback and domain)."""
    env = dict(os.environ, PYTHONPATH=SRC, TERRAGP_NO_PROGRESS="1")
    return subprocess.Popen([sys.executable, "-m", "terragp.cli", "node", "motion", "--model",
                             str(model), "--horizon-s", str(HORIZON_S), "--duration-s", "50",
                             "--json", *extra],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


class _Bus:
    """A subscriber of the node's three outputs, in its own rclpy context spun in a thread."""

    def __init__(self):
        import rclpy

        from terragp.ros2._runtime import (
            message_class,
            node_context,
            reliable_qos,
            spin_in_thread,
        )

        self._cm = node_context()
        ctx = self._cm.__enter__()
        self.node = rclpy.create_node("terragp_test_motion", context=ctx)
        self.terrain, self.paths, self.poses = [], [], []
        sub = self.node.create_subscription
        self.subs = [
            sub(message_class("std_msgs/msg/String"), "/terragp/terrain",
                lambda m: self.terrain.append(json.loads(m.data)), reliable_qos(100)),
            sub(message_class("nav_msgs/msg/Path"), "/terragp/predicted_path",
                self.paths.append, reliable_qos(100)),
            sub(message_class("geometry_msgs/msg/PoseWithCovarianceStamped"),
                "/terragp/predicted_pose", self.poses.append, reliable_qos(100))]
        self.ex, _ = spin_in_thread(self.node, ctx, threads=1)

    def publisher(self, msgtype, topic):
        from terragp.ros2._runtime import message_class, reliable_qos

        return self.node.create_publisher(message_class(msgtype), topic, reliable_qos(10))

    def wait(self, ok, what, proc, timeout=30.0):
        t_end = time.monotonic() + timeout
        while not ok():
            if proc.poll() is not None:
                raise AssertionError(f"the node exited while waiting for {what}: "
                                     f"{proc.communicate()[1][-3000:]}")
            if time.monotonic() > t_end:
                raise AssertionError(f"timed out waiting for {what}")
            time.sleep(0.05)

    def close(self):
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._cm.__exit__(None, None, None)


@needs_rclpy
def test_node_on_dds_matches_motion_predict(drive):
    from terragp.ros2.bag_play import play_bag

    stamps, mean, cov, applied = _offline(drive["rows"])
    # the ROS parameter overrides --horizon-s 1.0: 2 s = 6 steps of 1/3 s
    proc = _start_node(drive["model"], "--ros-args", "-p", "sync_timeout_s:=0.2",
                       "-p", "horizon_s:=2")  # an integer to ROS: taken as 2.0
    bus = _Bus()
    try:
        bus.wait(lambda: all(s.get_publisher_count() >= 1 for s in bus.subs),
                 "the node's publishers", proc)
        played = play_bag(drive["bag"], rate=RATE, topics=["/cmd_vel", "/imu/data", "/odom"],
                          wait_for=["/cmd_vel", "/imu/data", "/odom"], wait_timeout_s=30.0)
        assert played["published"]["/cmd_vel"] == stamps.size
        bus.wait(lambda: min(len(bus.paths), len(bus.terrain), len(bus.poses)) >= stamps.size,
                 f"{stamps.size} predicted paths", proc, timeout=15.0)
    finally:
        proc.send_signal(2)  # Ctrl-C: the node stops and prints its summary
        try:
            out, err = proc.communicate(timeout=15)
        finally:
            bus.close()
    assert proc.returncode == 0, err[-3000:]
    summary = json.loads(out)
    assert summary["n_updates"] == stamps.size and summary["dropped_commands"] == 0
    # every IMU sample arrived (a lost one splits the 128-sample windows: other classifications)
    imu_stamps = read_drive_log(drive["bag"], require_odometry=False).imu.stamp_ns
    assert summary["imu_gaps"] == 0, summary  # those after the last command may be in flight
    assert summary["imu_samples"] >= int(np.sum(imu_stamps <= stamps[-1])), summary
    got_stamps = [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in bus.paths]
    assert got_stamps == stamps.tolist()
    from terragp._geometry import yaw_from_quaternion

    def xyt(pose):
        q = pose.orientation
        return [pose.position.x, pose.position.y,
                float(yaw_from_quaternion(np.array([[q.x, q.y, q.z, q.w]]))[0])]

    first = np.array([xyt(p.poses[0].pose) for p in bus.paths])
    np.testing.assert_allclose(first, mean, rtol=0, atol=1e-9)
    second = np.array([xyt(p.poses[1].pose) for p in bus.paths[:-1]])
    np.testing.assert_allclose(second, mean[1:], rtol=0, atol=1e-6)
    assert all(p.header.frame_id == "odom" for p in bus.paths)
    # terrain beliefs: the offline filter's at each command, the applied model the offline one
    classes, beliefs, n_class = _offline_beliefs(drive["bag"], drive["model"], stamps)
    assert [m["stamp_ns"] for m in bus.terrain] == stamps.tolist()
    got = np.array([[m["belief"][c] for c in classes] for m in bus.terrain])
    np.testing.assert_allclose(got, beliefs, atol=1e-12)
    assert [m["applied"] for m in bus.terrain[:-1]] == applied
    assert bus.terrain[-1]["n_classifications"] == n_class >= 1
    # the horizon: 6 steps; the pose there with its x, y, yaw covariance, as the stream computes
    # it in this process (whose first two poses are the offline rows, above)
    assert all(len(p.poses) == 7 for p in bus.paths[3:])
    ups = _replay(MotionStream(load_motion_model(drive["model"]), horizon_s=2.0), drive["bag"])
    assert [p.header.stamp.sec * 10**9 + p.header.stamp.nanosec for p in bus.poses] == \
        [int(u.path_stamp_ns[-1]) for u in ups]
    np.testing.assert_allclose(np.array([xyt(p.pose.pose) for p in bus.poses]),
                               np.array([u.path_mean[-1] for u in ups]), rtol=0, atol=1e-9)
    C = np.array([np.asarray(p.pose.covariance).reshape(6, 6) for p in bus.poses])
    idx = [0, 1, 5]  # x, y, yaw in the ROS order (x, y, z, roll, pitch, yaw)
    np.testing.assert_allclose(C[:, idx][:, :, idx], np.array([u.path_cov[-1] for u in ups]),
                               rtol=0, atol=1e-12)
    assert not C[:, [2, 3, 4]].any() and not C[:, :, [2, 3, 4]].any()


@needs_rclpy
def test_node_refuses_a_command_topic_of_another_type(drive):
    proc = _start_node(drive["model"])
    bus = _Bus()
    try:
        bus.publisher("std_msgs/msg/String", "/cmd_vel")
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        bus.close()
    assert proc.returncode == 2, err[-3000:]
    last = err.strip().splitlines()[-1]  # after the node's log line: one error line
    assert "Traceback" not in err and last.startswith("terragp: error: "), err[-3000:]
    assert "/cmd_vel carries std_msgs/msg/String" in last
    assert "geometry_msgs/msg/Twist or geometry_msgs/msg/TwistStamped" in err
