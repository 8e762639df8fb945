"""Every kind of bad bag gives a LogReadError with a specific, actionable message."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from terragp.config import Config, JoyConfig, TimingConfig, TopicsConfig
from terragp.errors import LogReadError
from terragp.io import inspect_bag, read_demonstration_log, read_drive_log

_spec = importlib.util.spec_from_file_location("_terragp_rosbag_plain",
                                               Path(__file__).with_name("rosbag_plain.py"))
plain = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plain)

CFG = Config(joy=JoyConfig(button=plain.DEMO_BUTTON))


def name(flavour: str, stem: str = "bad") -> str:
    return f"{stem}.bag" if flavour == "ros1" else stem


def _truncate(path: Path, fraction: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])


# ------------------------------------------------------------------ damaged or not a bag

def test_garbage_ros1_bag(tmp_path):
    bag = tmp_path / "garbage.bag"
    bag.write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(LogReadError, match=r"cannot open bag .*garbage\.bag.*truncated or corrupt"):
        read_demonstration_log(bag, CFG)


@pytest.mark.parametrize("flavour", ["ros1", "sqlite3", "mcap"])
def test_truncated_bag(tmp_path, flavour):
    bag = plain.write_plain_demo(tmp_path / name(flavour), flavour)
    target = bag if flavour == "ros1" else next(
        p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
    _truncate(target, 0.5)
    with pytest.raises(LogReadError, match=r"truncated or corrupt.*reindex"):
        read_demonstration_log(bag, CFG)
    with pytest.raises(LogReadError, match=r"truncated or corrupt"):
        inspect_bag(bag)


def test_not_a_bag(tmp_path):
    with pytest.raises(LogReadError, match=r"bag .*nowhere not found"):
        read_demonstration_log(tmp_path / "nowhere")
    (tmp_path / "folder").mkdir()
    with pytest.raises(LogReadError, match="folder without metadata.yaml, so not a ROS 2 bag"):
        read_demonstration_log(tmp_path / "folder")
    (tmp_path / "cloud.csv").write_text("1,2,3\n")
    with pytest.raises(LogReadError, match=r"neither a ROS 1 bag .* nor a ROS 2 bag"):
        inspect_bag(tmp_path / "cloud.csv")


# ---------------------------------------------------------------------- topics and types

@pytest.mark.parametrize("flavour", ["ros1", "mcap"])
def test_missing_topic_names_existing_topics(tmp_path, flavour):
    # issue 11: a missing topic's error says when the bag has no topic of the needed type, and
    # otherwise lists only the topics of that type (never the clouds or tf for a joystick)
    bag = plain.write_plain_demo(tmp_path / name(flavour), flavour, joy=False)
    with pytest.raises(LogReadError, match=(
            r"no topic '/joy' for the joystick; this bag has no topic of type sensor_msgs/Joy: "
            r"set topics.joy: null to train without button presses")) as err:
        read_demonstration_log(bag, CFG)
    assert "/camera/points" not in str(err.value) and "/odom" not in str(err.value)
    wrong = Config(joy=JoyConfig(button=2), topics=TopicsConfig(odometry="/odometry/filtered"))
    with pytest.raises(LogReadError, match=(
            r"no topic '/odometry/filtered' for the odometry; set topics.odometry in your config "
            r"\(`terragp config dump`\) to one of the nav_msgs/Odometry topics in this bag: "
            r"/odom or set topics.odometry: null")) as err:
        read_demonstration_log(bag, wrong)
    assert "/camera/points" not in str(err.value) and "/imu/data" not in str(err.value)


def test_missing_imu_suggests_null(tmp_path):
    bag = plain.write_plain_demo(tmp_path / "noimu", "mcap", imu=False)
    with pytest.raises(LogReadError, match=r"no topic '/imu/data' for the IMU.*topics.imu: null"):
        read_demonstration_log(bag, CFG)
    assert read_demonstration_log(bag, Config(joy=JoyConfig(button=2),
                                              topics=TopicsConfig(imu=None))).imu is None


def test_wrong_message_type(tmp_path):
    bag = plain.write_plain_demo(tmp_path / "wrong", "sqlite3", wrong_type_on_odom=True)
    with pytest.raises(LogReadError, match=(r"topic '/odom' carries sensor_msgs/Imu, but the "
                                            r"odometry must be nav_msgs/Odometry")):
        read_demonstration_log(bag, CFG)


# ------------------------------------------------------------------------- content errors

def test_empty_cloud(tmp_path):
    bag = plain.write_plain_demo(tmp_path / "empty", "mcap", empty_cloud=True)
    with pytest.raises(LogReadError, match=(r"cloud 3 on /camera/points .* has no finite point "
                                            r"\(1 of 6 clouds are empty\).*skip_empty_clouds")):
        read_demonstration_log(bag, CFG)
    cfg = Config(joy=JoyConfig(button=2), timing=TimingConfig(skip_empty_clouds=True))
    log = read_demonstration_log(bag, cfg)
    assert len(log.clouds) == 5 and log.meta["clouds_dropped_empty"] == 1


def test_time_going_backwards(tmp_path):
    bag = plain.write_plain_demo(tmp_path / "back.bag", "ros1", backwards=True)
    with pytest.raises(LogReadError, match=r"time goes backwards on /odom: message 30 is stamped"):
        read_demonstration_log(bag, CFG)


def test_no_odometry_near_cloud(tmp_path):
    # odometry missing from 1.0 s to 1.5 s: the cloud at 1.25 s is 0.25 s from the nearest pose
    bag = plain.write_plain_demo(tmp_path / "gap", "mcap", odom_gap=(1.0, 1.5))
    with pytest.raises(LogReadError, match=(r"no odometry within 0.1 s of cloud 2 .*nearest "
                                            r"odometry 0.250 s away.*odometry_tolerance_s")):
        read_demonstration_log(bag, CFG)
    loose = Config(joy=JoyConfig(button=2), timing=TimingConfig(odometry_tolerance_s=0.3))
    assert len(read_demonstration_log(bag, loose).clouds) == 6
    skip = Config(joy=JoyConfig(button=2), timing=TimingConfig(skip_clouds_without_odometry=True))
    log = read_demonstration_log(bag, skip)
    assert len(log.clouds) == 5 and log.meta["clouds_dropped_without_odometry"] == 1


def test_joystick_without_configured_button(tmp_path):
    bag = plain.write_plain_demo(tmp_path / "joy", "sqlite3", n_buttons=2)
    with pytest.raises(LogReadError, match=(r"the joystick on /joy has 2 button\(s\) \(indices "
                                            r"0-1\), so it has no button 2; set joy.button")):
        read_demonstration_log(bag, CFG)


def test_drive_without_commands_topic(tmp_path):
    bag = plain.write_plain_demo(tmp_path / "demo", "mcap")
    with pytest.raises(LogReadError, match=r"no topic '/cmd_vel' for the drive commands"):
        read_drive_log(bag)
