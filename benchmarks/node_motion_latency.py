"""Benchmark: per-command latency of ``terragp node motion`` on the real middleware.

Simulates the motion drives as bags (``terragp motion simulate --bag``), trains a model on the
training drives (not timed), starts the node as its own process (Fast DDS, loopback only, a
random ``ROS_DOMAIN_ID``), plays the test drive's commands, IMU and odometry into it at
``--rate`` times their speed, and prints per command, median and 95th percentile:

* ``step``: the node's compute for a command (the IMU samples it releases -- FFT, GPC and Bayes
  filter when a window completes --, the GP velocity + UKF step, the look-ahead over the
  horizon), as the node measures it;
* ``callback_to_publish``: from the start of the callback that released the command to the
  last of its three publishes (the step plus building and publishing the messages);
* ``end_to_end``: from the player's publish of a command to the subscriber's receipt of its
  predicted path (adds DDS transport both ways and the wait for the IMU to pass the command's
  stamp, at most one IMU period);

and, as the reference measured in the same run, the same per-command step replayed in this
process without the middleware (:class:`terragp.ros2.motion_node.MotionStream`, the messages in
stamp order), with the ratio of the node's step to it.

Run: ``python benchmarks/node_motion_latency.py [--quick] [--rate 4] [--horizon 3]
[--positions 190] [--anchor open_loop|pose] [--figure PNG]``. Needs the ``[ros2]`` extra. Prints
a table and a JSON line. The player here is its own (not :func:`terragp.ros2.bag_play.play_bag`):
it notes when it publishes each command, for the end-to-end figure.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

import numpy as np

SRC = str(Path(__file__).resolve().parents[1] / "src")
def _q(values) -> dict:
    a = np.asarray(values, dtype=float) * 1e3
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)),
            "n": int(a.size)}


def _offline_steps(bag: str, model, horizon: float, anchor: str, repeats: int
                   ) -> tuple[list[float], int]:
    """Per-command step times of the stream replayed in this process (the reference), and
    the windows it classified."""
    from terragp.io import read_drive_log
    from terragp.ros2.motion_node import MotionStream

    log = read_drive_log(bag, require_odometry=False)
    steps: list[float] = []
    for _ in range(repeats):
        s = MotionStream(model, horizon_s=horizon, anchor=anchor)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            steps += [u.step_s for u in s.replay(log)]
    return steps, len(s.predictor.classifications)


def _draw(png: str, shown: dict, log, horizon: float) -> None:
    """An RViz-like view drawn from the received messages: the predicted paths (every sixth),
    the 2-sigma ellipses of the predicted poses at the horizon, the odometry; and the terrain
    belief of /terragp/terrain over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.3, 1]})
    fig.patch.set_facecolor("#303030")
    for a in (ax, bx):
        a.set_facecolor("#303030")
        a.tick_params(colors="#cccccc")
        for sp in a.spines.values():
            sp.set_color("#777777")
    ax.grid(color="#4a4a4a", lw=0.6)
    ax.plot(log.pose.position[:, 0], log.pose.position[:, 1], color="#9e9e9e", lw=1.2,
            label="/odom (the drive)")
    for i, msg in enumerate(shown["path"]):
        if i % 6:
            continue
        xy = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses])
        ax.plot(xy[:, 0], xy[:, 1], color="#38d430", lw=1.6,
                label="/terragp/predicted_path" if i == 0 else None)
        ax.plot(xy[0, 0], xy[0, 1], "o", color="#38d430", ms=3)
        pose = shown["pose"][i] if i < len(shown["pose"]) else None
        if pose is not None:
            c = np.asarray(pose.pose.covariance, dtype=float).reshape(6, 6)[:2, :2]
            w, v = np.linalg.eigh(c)
            ang = float(np.degrees(np.arctan2(v[1, 1], v[0, 1])))
            ax.add_patch(Ellipse((pose.pose.pose.position.x, pose.pose.pose.position.y),
                                 4 * np.sqrt(max(w[1], 0)), 4 * np.sqrt(max(w[0], 0)), angle=ang,
                                 fill=False, color="#ff55ff", lw=1.0,
                                 label="/terragp/predicted_pose (2 sigma)" if i == 0 else None))
    ax.set_aspect("equal")
    ax.set_xlabel("x in odom (m)", color="#cccccc")
    ax.set_ylabel("y in odom (m)", color="#cccccc")
    ax.set_title(f"look-ahead {horizon:g} s at each command (every 6th drawn)", color="#eeeeee")
    ax.legend(loc="best", fontsize=8, facecolor="#404040", labelcolor="#eeeeee")
    msgs = shown["terrain"]
    if msgs:
        t0 = msgs[0]["stamp_ns"]
        t = np.array([(m["stamp_ns"] - t0) * 1e-9 for m in msgs])
        names = list(msgs[0]["belief"])
        B = np.array([[m["belief"][k] for k in names] for m in msgs])
        bx.stackplot(t, B.T, labels=names, colors=["#4e79a7", "#f28e2b", "#59a14f", "#e15759",
                                                   "#b07aa1"][:len(names)], alpha=0.9)
        bx.set_xlim(t[0], t[-1])
        bx.set_ylim(0, 1)
        bx.set_xlabel("time since the first command (s)", color="#cccccc")
        bx.set_ylabel("belief", color="#cccccc")
        bx.set_title("/terragp/terrain: the Bayes filter's belief", color="#eeeeee")
        bx.legend(loc="lower left", fontsize=8, facecolor="#404040", labelcolor="#eeeeee")
    fig.tight_layout()
    fig.savefig(png, dpi=110, facecolor=fig.get_facecolor())
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="60 training cases per terrain "
                    "instead of 300, a 60-position test drive")
    ap.add_argument("--rate", type=float, default=4.0, help="play speed-up (default 4)")
    ap.add_argument("--horizon", type=float, default=3.0, help="look-ahead, s (default 3)")
    ap.add_argument("--positions", type=int, default=None,
                    help="commands of the test drive (default 190, the paper's; 60 --quick)")
    ap.add_argument("--anchor", default="open_loop", choices=["open_loop", "pose"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--figure", default=None, metavar="PNG",
                    help="also draw what RViz/Foxglove would show, from the received messages")
    args = ap.parse_args(argv)
    try:
        import rclpy
    except ImportError:
        print('needs the ROS 2 wheels: pip install "terragp[ros2]"', file=sys.stderr)
        return 2
    from nav_msgs.msg import Path as PathMsg
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from rosbags.rosbag2 import Reader

    from terragp.motion.model_file import load_motion_model
    from terragp.motion.training import parse_bag_terrain, train_motion_from_bags
    from terragp.sim.drive_bags import simulate_drive_bags

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(random.Random().randint(1, 100))
    os.environ["PYTHONPATH"] = SRC + os.pathsep + os.environ.get("PYTHONPATH", "")
    positions = args.positions or (60 if args.quick else 190)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        sim = simulate_drive_bags(d / "drives", random_state=args.seed,
                                  n_cases=60 if args.quick else 300, n_test_positions=positions)
        t0 = time.perf_counter()
        train_motion_from_bags([parse_bag_terrain(s) for s in sim["bag_args"]],
                               d / "motion.npz", random_state=args.seed)
        train_s = time.perf_counter() - t0
        model = load_motion_model(d / "motion.npz")
        offline, n_class_offline = _offline_steps(sim["test"], model, args.horizon,
                                                  args.anchor, 3)

        proc = subprocess.Popen(
            [sys.executable, "-m", "terragp.cli", "node", "motion", "--model",
             str(d / "motion.npz"), "--horizon-s", str(args.horizon), "--anchor", args.anchor,
             "--duration-s", "600", "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        node = rclpy.create_node("terragp_bench_motion", context=ctx)
        received: dict[int, float] = {}

        def on_path(msg) -> None:
            received[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = \
                time.perf_counter()

        sub = node.create_subscription(PathMsg, "/terragp/predicted_path", on_path, 100)
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from std_msgs.msg import String

        shown: dict[str, list] = {"path": [], "pose": [], "terrain": []}
        node.create_subscription(PathMsg, "/terragp/predicted_path", shown["path"].append, 100)
        node.create_subscription(PoseWithCovarianceStamped, "/terragp/predicted_pose",
                                 shown["pose"].append, 100)
        node.create_subscription(String, "/terragp/terrain",
                                 lambda m: shown["terrain"].append(json.loads(m.data)), 100)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        stop = threading.Event()

        def spin() -> None:
            while not stop.is_set() and ctx.ok():
                ex.spin_once(timeout_sec=0.05)

        th = threading.Thread(target=spin, daemon=True)
        th.start()
        sent: dict[int, float] = {}
        with Reader(sim["test"]) as r:
            conns = [c for c in r.connections if c.topic in ("/cmd_vel", "/imu/data", "/odom")]
            pubs = {}
            import importlib

            for c in conns:
                pkg, _, name = c.msgtype.split("/")
                cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
                pubs[c.topic] = node.create_publisher(cls, c.topic, QoSProfile(depth=100))
            t_wait = time.monotonic() + 60
            while not (all(p.get_subscription_count() for p in pubs.values())
                       and sub.get_publisher_count()):
                if time.monotonic() > t_wait or proc.poll() is not None:
                    proc.kill()
                    print(proc.communicate()[1][-2000:], file=sys.stderr)
                    return 1
                time.sleep(0.05)
            from rosbags.typesys import Stores, get_typestore

            ts = get_typestore(Stores.ROS2_HUMBLE)
            t_first, w0 = None, time.monotonic()
            for conn, t, raw in r.messages(connections=conns):
                t_first = t if t_first is None else t_first
                delay = w0 + (t - t_first) * 1e-9 / args.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                if conn.topic == "/cmd_vel":
                    h = ts.deserialize_cdr(bytes(raw), conn.msgtype).header.stamp
                    sent[h.sec * 10**9 + h.nanosec] = time.perf_counter()
                pubs[conn.topic].publish(bytes(raw))
        t_wait = time.monotonic() + 10
        while len(received) < len(sent) and time.monotonic() < t_wait:
            time.sleep(0.05)
        proc.send_signal(2)
        out_text, _ = proc.communicate(timeout=30)
        stop.set()
        th.join(5)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        if args.figure:
            from terragp.io import read_drive_log

            _draw(args.figure, shown, read_drive_log(sim["test"]), args.horizon)
    summary = json.loads(out_text)
    e2e = [received[k] - sent[k] for k in sent if k in received]
    off = _q(offline)
    out = {
        "positions": positions, "rate": args.rate, "horizon_s": args.horizon,
        "anchor": args.anchor, "train_s": train_s, "n_updates": summary["n_updates"],
        "n_sent": len(sent), "n_received": len(e2e),
        "n_classifications": summary["n_classifications"],
        "n_classifications_offline": n_class_offline,
        "imu_samples": summary["imu_samples"], "imu_gaps": summary["imu_gaps"],
        "step": summary["step_ms"], "callback_to_publish": summary["publish_ms"],
        "end_to_end": _q(e2e) if e2e else None, "offline_step": off,
        "step_median_vs_offline": summary["step_ms"]["median"] / off["median_ms"],
        "load_1min": os.getloadavg()[0], "cpus": os.cpu_count(),
    }
    print(f"terragp node motion, {positions} commands at {args.rate:g}x, horizon "
          f"{args.horizon:g} s, anchor {args.anchor} (load {out['load_1min']:.2f}, "
          f"{out['cpus']} CPUs)")
    print(f"{'':24s}{'median ms':>12s}{'p95 ms':>10s}")
    for k, v in (("step (node)", summary["step_ms"]),
                 ("callback to publish", summary["publish_ms"])):
        print(f"{k:24s}{v['median']:12.2f}{v['p95']:10.2f}")
    if e2e:
        print(f"{'end to end':24s}{out['end_to_end']['median_ms']:12.2f}"
              f"{out['end_to_end']['p95_ms']:10.2f}")
    print(f"{'step offline (ref)':24s}{off['median_ms']:12.2f}{off['p95_ms']:10.2f}")
    print(f"node step / offline step (medians): {out['step_median_vs_offline']:.2f}; "
          f"{len(e2e)}/{len(sent)} paths received; windows classified "
          f"{summary['n_classifications']} (offline {n_class_offline})")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
