"""``terragp bag inspect`` and ``terragp config dump`` through ``main(argv)``."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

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
