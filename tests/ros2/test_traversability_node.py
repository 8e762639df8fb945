"""``terragp bag play`` into ``terragp node traversability`` over the real middleware.

A tiny simulated demonstration bag (12 m, 2 presses, a cloud every 0.4 m: about 40 clouds) is
played through rclpy into the node, run as a subprocess on the loopback; a subscriber in this
process checks what the node publishes: a map arrives; with the bag's model and the offline
map's extent it is the offline ``traversability map`` of the same bag (the same known cells,
p within 0.05); a help request is a pose where the published entropy is high; under
``--learn`` the training size and the untraversable labels grow after each press.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy", reason='rclpy is not installed (pip install "terragp[ros2]")')
pytest.importorskip("rosbags", reason='rosbags is not installed (pip install "terragp[ros2]")')

from terragp.cli import main as cli_main
from terragp.sim.arena import ArenaConfig
from terragp.sim.arena_bag import simulate_demonstration_bag
from terragp.sim.arena_drive import DemonstrationConfig
from terragp.terrain.from_bag import train_traversability_from_bag

_spec = importlib.util.spec_from_file_location("_terragp_ros2_helpers",
                                               Path(__file__).with_name("_helpers.py"))
_helpers = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_helpers)
Listener, start_node, stop_node = _helpers.Listener, _helpers.start_node, _helpers.stop_node

PARAMS = {"theta1": 0.5, "theta2": 0.3, "theta3": 3.0, "theta4": 0.3}
SMALL = {"demonstration": DemonstrationConfig(path_length_m=12.0, n_presses=2,
                                              frame_spacing_m=0.4),
         "arena_config": ArenaConfig(size_m=20.0, n_hills=4)}
RATE = 10.0


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    d = tmp_path_factory.mktemp("ros2_demo")
    sim = simulate_demonstration_bag(d / "demo", random_state=1, **SMALL)
    train_traversability_from_bag(d / "demo", d / "model.npz", params=PARAMS)
    assert cli_main(["traversability", "map", "--bag", str(d / "demo"), "--model",
                     str(d / "model.npz"), "--out", str(d / "map")]) == 0
    z = np.load(d / "map" / "map.npz")
    return {"dir": d, "sim": sim, "p": z["p_untraversable"], "origin": z["origin_xy_m"],
            "res": float(z["resolution_m"]), "entropy": z["entropy"]}


def _extent(demo) -> str:
    o, p, r = demo["origin"], demo["p"], demo["res"]
    return "[" + ",".join(repr(float(v)) for v in
                          (o[0], o[0] + p.shape[0] * r, o[1], o[1] + p.shape[1] * r)) + "]"


def _occupancy(msg) -> np.ndarray:
    """The OccupancyGrid's values as a ``[ix, iy]`` grid."""
    return np.frombuffer(bytes(msg.data), dtype=np.int8).reshape(
        msg.info.height, msg.info.width).T


def _play_into(args: list[str], params: dict[str, str], demo) -> tuple[Listener, dict]:
    from terragp.ros2.bag_play import play_bag

    proc = start_node(args, {"qos.sensor": "reliable", **params})
    listener = Listener()
    try:
        play = play_bag(demo["dir"] / "demo", rate=RATE, wait_for=["/camera/points", "/odom"],
                        wait_timeout_s=30)
        n = play["published"]["/camera/points"]
        assert n == demo["sim"]["n_clouds"]
        # all mapped, and no cell waiting for a refresh (the map thread refreshes between
        # clouds): the live map is then the offline map
        assert listener.wait(lambda s: s.status and s.status[-1]["n_clouds"] >= n
                             and s.status[-1]["pending_clouds"] == 0
                             and s.status[-1]["stale_cells"] == 0, 90), \
            f"the node mapped {listener.status[-1] if listener.status else 'nothing'}"
    finally:
        summary = stop_node(proc)
    for topic in ("/camera/points", "/odom", "/imu/data", "/joy"):  # nothing lost
        assert summary["received"][topic] == play["published"][topic], (topic, summary)
    return listener, summary


@pytest.fixture(scope="module")
def mapped(demo):
    listener, summary = _play_into(["--model", str(demo["dir"] / "model.npz")],
                                   {"map.extent": _extent(demo)}, demo)
    yield listener, summary
    listener.close()


def test_live_map_is_the_offline_map(demo, mapped):
    listener, summary = mapped
    assert listener.maps, "no map arrived"
    m = listener.maps[-1]
    assert m.header.frame_id == "odom"
    assert m.info.resolution == pytest.approx(demo["res"])
    assert (m.info.origin.position.x, m.info.origin.position.y) == pytest.approx(
        tuple(demo["origin"]), abs=1e-6)
    occ = _occupancy(m)
    p = demo["p"]
    assert occ.shape == p.shape
    known = np.isfinite(p)
    assert np.array_equal(occ >= 0, known), \
        (f"{int(np.sum((occ >= 0) != known))} cells differ in being known: live "
         f"{occ[(occ >= 0) != known]}, offline {p[(occ >= 0) != known]}; {summary}")
    assert np.max(np.abs(occ[known] / 100.0 - p[known])) <= 0.05 + 0.005  # 0.005: rounding
    assert summary["n_clouds"] == demo["sim"]["n_clouds"]
    # the cloud carries the same cells with their probabilities and entropies
    from terragp.ros2._convert import cloud_fields

    f = cloud_fields(listener.clouds[-1])
    assert set(f) >= {"x", "y", "z", "p_untraversable", "entropy"}
    assert f["x"].size == int(known.sum())
    ix = np.floor((f["x"] - demo["origin"][0]) / demo["res"]).astype(int)
    iy = np.floor((f["y"] - demo["origin"][1]) / demo["res"]).astype(int)
    assert np.allclose(f["p_untraversable"], p[ix, iy], atol=0.05)
    assert np.allclose(f["entropy"], demo["entropy"][ix, iy], atol=0.05)


def test_help_request_where_entropy_is_high(demo, mapped):
    """Each request is a known cell and heading of the map; on the final (offline) map the
    normalized entropy of p at that cell and heading is high for most of them (the map kept
    changing after some requests, as later clouds came)."""
    from terragp.terrain.uncertainty import normalized_entropy

    listener, _ = mapped
    assert listener.help, "no help request"
    z = np.load(demo["dir"] / "map" / "map.npz")
    per, hd = z["p_untraversable_per_heading"], z["headings_rad"]
    ent = []
    for h in listener.help:
        assert h.header.frame_id == "odom"
        ix = int(np.floor((h.pose.position.x - demo["origin"][0]) / demo["res"]))
        iy = int(np.floor((h.pose.position.y - demo["origin"][1]) / demo["res"]))
        yaw = 2.0 * np.arctan2(h.pose.orientation.z, h.pose.orientation.w)
        k = int(np.argmin(np.abs(np.angle(np.exp(1j * (hd - yaw))))))
        assert abs(np.angle(np.exp(1j * (hd[k] - yaw)))) < 1e-6  # one of the map's headings
        assert np.isfinite(per[k, ix, iy])
        ent.append(float(normalized_entropy(np.array([per[k, ix, iy]]))[0]))
    assert max(ent) >= 0.8 and np.median(ent) >= 0.6, ent


def test_status_is_strict_json_with_the_training_size(mapped):
    listener, summary = mapped
    s = listener.status[-1]
    assert s["n_train"] > 0 and s["learning"] is False
    assert s["map_latency_ms"] is not None and s["last_update_ns"] > 1.7e18
    assert summary["update_ms_p95"] is not None


def test_learning_grows_with_each_press(demo, tmp_path):
    out = tmp_path / "learned.npz"
    listener, summary = _play_into(["--model", str(demo["dir"] / "model.npz"), "--learn",
                                    "--save-model", str(out)], {}, demo)
    try:
        from terragp.io import read_demonstration_log

        presses = read_demonstration_log(demo["dir"] / "demo").button_stamps_ns
        assert presses.size == 2
        st = [s for s in listener.status if s["labels_until_ns"] is not None] + [summary]
        base = listener.status[0]["n_train"]
        for t in presses:
            # the learner's progress (labels stamped before labels_until_ns taken) around t
            before = [s for s in st if s["labels_until_ns"] < t]
            after = [s for s in st if s["labels_until_ns"] > t]
            assert before and after, [s["labels_until_ns"] for s in st]
            assert max(s["n_untraversable"] for s in after) > before[-1]["n_untraversable"]
            assert max(s["n_train"] for s in after) > before[-1]["n_train"]
        assert summary["n_train"] > base
        assert summary["saved_model"] == str(out) and out.exists()
        from terragp.terrain.model import load_traversability_model

        assert load_traversability_model(out).method == "gpc_height"
    finally:
        listener.close()


def test_save_model_never_overwrites(demo, tmp_path):
    out = tmp_path / "exists.npz"
    out.write_bytes(b"x")
    code = cli_main(["node", "traversability", "--model", str(demo["dir"] / "model.npz"),
                     "--learn", "--save-model", str(out), "--duration-s", "1"])
    assert code == 2 and out.read_bytes() == b"x"


@pytest.mark.parametrize("flavour", ["ros1", "sqlite3"])
def test_bag_play_delivers_every_message(tmp_path, flavour):
    """ROS 1 and ROS 2 sqlite3 bags played with their timing reach a subscriber whole."""
    import threading
    import time

    import rclpy

    from terragp.ros2._runtime import message_class, node_context, sensor_qos, spin_in_thread
    from terragp.ros2.bag_play import play_bag

    bag = tmp_path / ("demo.bag" if flavour == "ros1" else "demo")
    simulate_demonstration_bag(bag, flavour=flavour, random_state=1, demonstration=
                               DemonstrationConfig(path_length_m=3.0, n_presses=1,
                                                   frame_spacing_m=0.4),
                               arena_config=ArenaConfig(size_m=20.0, n_hills=4))
    got: list = []
    lock = threading.Lock()
    with node_context() as ctx:
        node = rclpy.create_node("terragp_test_play", context=ctx)
        node.create_subscription(message_class("sensor_msgs/msg/PointCloud2"), "/camera/points",
                                 lambda m: (lock.acquire(), got.append(m), lock.release()),
                                 sensor_qos(True))
        ex, spin = spin_in_thread(node, ctx, threads=1)
        t0 = time.monotonic()
        res = play_bag(bag, rate=5.0, wait_for=["/camera/points"], wait_timeout_s=30)
        wall = time.monotonic() - t0
        n = res["published"]["/camera/points"]
        t_end = time.monotonic() + 10
        while len(got) < n and time.monotonic() < t_end:
            time.sleep(0.05)
        ex.shutdown(timeout_sec=1.0)
        spin.join(timeout=5.0)
        node.destroy_node()
    assert len(got) == n > 0 and "/tf_static" in res["skipped_topics"]
    first = got[0].header.stamp
    assert first.sec > 1.7e9 and got[0].width > 0  # the bag's stamps and points, converted
    # the timing: the bag's span divided by the rate (at least; discovery adds to it)
    from terragp.io import read_demonstration_log

    log = read_demonstration_log(bag)
    span = (max(log.odometry.stamp_ns[-1], log.clouds[-1].stamp_ns)
            - min(log.odometry.stamp_ns[0], log.clouds[0].stamp_ns)) / 1e9
    assert wall >= 0.8 * span / 5.0
