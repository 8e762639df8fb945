"""``terragp bag inspect`` and ``terragp config dump`` through ``main(argv)``."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from terragp.cli import main
from terragp.config import Config, config_from_dict

_spec = importlib.util.spec_from_file_location(
    "_terragp_rosbag_plain", Path(__file__).parents[1] / "io" / "rosbag_plain.py")
plain = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plain)


def test_bag_inspect(tmp_path, capsys):
    bag = plain.write_plain_demo(tmp_path / "demo.bag", "ros1")
    assert main(["bag", "inspect", str(bag)]) == 0
    out = capsys.readouterr().out
    assert f"bag: {bag} (ros1)" in out
    assert "time span:" in out and "(3.00 s)" in out
    assert "/camera/points" in out and "sensor_msgs/PointCloud2" in out
    assert "terragp would use:" in out
    assert "[missing] /cmd_vel not in bag" in out
    # a missing role shows "-" in the would-use column and its candidates after the status
    cmd = next(line for line in out.splitlines() if line.strip().startswith("cmd"))
    assert cmd.split()[1] == "-" and "[missing] /cmd_vel not in bag; this bag has no topic " \
        "of type geometry_msgs/Twist or geometry_msgs/TwistStamped" in cmd
    # issue 11: the robot's odometry (/odom) is never proposed as ground truth
    gt = next(line for line in out.splitlines() if line.strip().startswith("ground_truth"))
    assert gt.split()[1] == "-" and "[not used]" in gt and "/odom" not in gt


def test_bag_inspect_json_with_config(tmp_path, capsys):
    bag = plain.write_plain_demo(tmp_path / "demo", "mcap", odom_topic="/vo")
    cfg = tmp_path / "my.yaml"
    cfg.write_text("topics:\n  odometry: /vo\n")
    assert main(["bag", "inspect", str(bag), "--config", str(cfg), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    roles = {r["role"]: r for r in rep["roles"]}
    assert roles["odometry"]["status"] == "ok" and roles["odometry"]["topic"] == "/vo"
    assert rep["flavour"] == "mcap"
    assert {t["topic"]: t["count"] for t in rep["topics"]}["/vo"] == 61


def test_bag_inspect_bad_input_is_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 50)
    assert main(["bag", "inspect", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("terragp: error: cannot open bag") and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert main(["bag", "inspect", str(tmp_path / "missing")]) == 2
    assert "not found" in capsys.readouterr().err


def test_bag_without_subcommand_prints_help(capsys):
    assert main(["bag"]) == 2
    assert "inspect" in capsys.readouterr().out


def test_config_dump_round_trips(tmp_path, capsys):
    assert main(["config", "dump"]) == 0
    text = capsys.readouterr().out
    assert config_from_dict(yaml.safe_load(text)) == Config()
    partial = tmp_path / "p.yaml"
    partial.write_text("joy:\n  button: 5\n")
    assert main(["config", "dump", "--config", str(partial)]) == 0
    assert config_from_dict(yaml.safe_load(capsys.readouterr().out)).joy.button == 5


def test_config_dump_rejects_typos(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("joy:\n  buton: 5\n")
    assert main(["config", "dump", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'joy.buton'; did you mean 'button'?" in err


def test_bag_inspect_flags_override_config(tmp_path, capsys):
    bag = plain.write_plain_demo(tmp_path / "demo", "sqlite3", cloud_topic="/stereo/points2")
    cfg = tmp_path / "my.yaml"
    cfg.write_text("topics:\n  clouds: /wrong\n")
    assert main(["bag", "inspect", str(bag), "--config", str(cfg),
                 "--clouds-topic", "/stereo/points2", "--json"]) == 0
    roles = {r["role"]: r for r in json.loads(capsys.readouterr().out)["roles"]}
    assert roles["clouds"]["status"] == "ok" and roles["clouds"]["topic"] == "/stereo/points2"


# ------------------------------------------------------- hostile bags through the CLI (issue 13)

_pd_spec = importlib.util.spec_from_file_location(
    "_terragp_plain_demo_cli", Path(__file__).parents[1] / "terrain" / "plain_demo.py")
plain_demo = importlib.util.module_from_spec(_pd_spec)
_pd_spec.loader.exec_module(plain_demo)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A plain demonstration bag, a quick (heuristic) model of it, and its log."""
    from terragp.io import read_demonstration_log
    from terragp.terrain.from_bag import train_traversability_from_bag

    d = tmp_path_factory.mktemp("hostile_demo")
    bag = plain_demo.write_plain_demonstration(d / "plain", "mcap")
    train_traversability_from_bag(bag, d / "m.npz", method="heuristic_gestalt")
    return {"dir": d, "bag": bag, "model": d / "m.npz", "log": read_demonstration_log(bag)}


def _variant(demo, name: str, *, point=None, imu_nan: str | None = None) -> Path:
    """The demo log written back with one extra cloud point or NaN IMU samples."""
    from terragp.io import write_demonstration_log

    log = demo["log"]
    path = demo["dir"] / name
    if path.exists():
        return path
    if point is not None:
        c = log.clouds[3]
        clouds = list(log.clouds)
        clouds[3] = replace(c, points=np.vstack([c.points, [point]]))
        log = replace(log, clouds=clouds)
    if imu_nan is not None:
        values = getattr(log.imu, imu_nan).copy()
        values[[10, 11, 12], 0] = np.nan
        log = replace(log, imu=replace(log.imu, **{imu_nan: values}))
    return write_demonstration_log(log, path)


def _listing(root: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def _refused(capsys, argv: list[str], where: Path, match: str) -> str:
    before = _listing(where)
    try:
        code = main(argv)
    except SystemExit as exc:  # argument errors end in the parser (TerragpParser.error)
        code = exc.code
    assert code == 2
    captured = capsys.readouterr()
    err = captured.err
    assert err.startswith("terragp: error: ") and len(err.strip().splitlines()) == 1, err
    assert re.search(match, err), err
    assert _listing(where) == before
    return err


@pytest.fixture
def _no_hang():
    old = signal.signal(signal.SIGALRM, lambda *a: pytest.fail("the CLI blocked"))
    signal.alarm(30)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


@pytest.mark.usefixtures("_no_hang")
@pytest.mark.parametrize("command", ["inspect", "inspect-quick", "map", "train"])
def test_fifo_named_like_a_bag_is_refused(tmp_path, capsys, demo, command):
    fifo = tmp_path / "x.bag"
    os.mkfifo(fifo)
    out = tmp_path / "out"
    out.mkdir()
    argv = {"inspect": ["bag", "inspect", str(fifo)],
            "inspect-quick": ["bag", "inspect", str(fifo), "--quick"],
            "map": ["traversability", "map", "--bag", str(fifo), "--model", str(demo["model"]),
                    "--out", str(out)],
            "train": ["traversability", "train", "--bag", str(fifo), "--out",
                      str(out / "m.npz")]}[command]
    _refused(capsys, argv, tmp_path, r"x\.bag is neither a regular file nor a folder")


@pytest.mark.parametrize("new", [b"flo@t64 x", b"float64[ ", b"MSG: nav_"])
def test_rosbags_parse_error_is_one_line(tmp_path, capsys, new):
    bag = plain.write_plain_demo(tmp_path / "demo", "mcap")
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes().replace(b"float64 x", new))
    err = _refused(capsys, ["bag", "inspect", str(bag)], tmp_path,
                   r"cannot open bag .*demo: rosbags says: ")
    assert len(err) < 700


_BAD_CONTENT = [
    ("point_1e30", r"cloud 3 on /camera/points .* coordinate beyond 100000 m \(largest 1e\+30 m\)"),
    ("point_-3e38", r"coordinate beyond 100000 m \(largest 3e\+38 m\)"),
    ("imu_acc", r"3 of 901 IMU samples on /imu/data hold NaN or infinite values "
                r"\(linear_acceleration in 3"),
    ("imu_gyro", r"3 of 901 IMU samples on /imu/data hold NaN .*angular_velocity in 3"),
    # the CLI refuses a resolution below its range before any bag is read; the map-cell cap of
    # the library itself is tested in tests/terrain/test_map_extent.py
    ("fine_grid", r"argument --resolution-m: must be between 0.05 and 100, got 0.001"),
]


@pytest.mark.parametrize("command,case,match", [
    (command, case, match) for command in ("map", "train") for case, match in _BAD_CONTENT
    if not (command == "train" and case == "fine_grid")])  # train has no map grid
def test_bad_bag_content_is_refused(capsys, demo, tmp_path, case, match, command):
    kw = {"point_1e30": {"point": [1e30, 0.0, 0.0]}, "point_-3e38": {"point": [0.0, -3e38, 1.0]},
          "imu_acc": {"imu_nan": "linear_acceleration"},
          "imu_gyro": {"imu_nan": "angular_velocity"}}.get(case, {})
    bag = _variant(demo, case, **kw) if kw else demo["bag"]
    out = tmp_path / "out"
    out.mkdir()
    if command == "map":
        argv = ["traversability", "map", "--bag", str(bag), "--model", str(demo["model"]),
                "--out", str(out)] + (["--resolution-m", "0.001"] if case == "fine_grid" else [])
    else:
        argv = ["traversability", "train", "--bag", str(bag), "--method", "heuristic_gestalt",
                "--out", str(out / "m.npz")]
    _refused(capsys, argv, tmp_path, match)


def test_cloud_point_at_10_km_maps_the_same_area(capsys, demo, tmp_path):
    far = _variant(demo, "point_10km", point=[0.0, 0.0, 1e4])  # 10 km ahead of the camera
    shapes = []
    clean = _variant(demo, "rewritten")  # the same trip through the bag writer
    for name, bag in (("clean", clean), ("far", far)):
        t0 = time.perf_counter()
        assert main(["traversability", "map", "--bag", str(bag), "--model", str(demo["model"]),
                     "--out", str(tmp_path / name)]) == 0
        assert time.perf_counter() - t0 < 30
        capsys.readouterr()
        with np.load(tmp_path / name / "map.npz", allow_pickle=False) as z:
            shapes.append((z["p_untraversable"].shape, tuple(z["origin_xy_m"])))
    assert shapes[0] == shapes[1]
