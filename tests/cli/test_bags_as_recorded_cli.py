"""Bags as they are recorded, through the command line (issue 11): null topics in the config
and on the command line, ``config dump`` truthful about them, strict JSON, and a map with no
covered cell refused (exit 2, nothing written)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from terragp.cli import main
from terragp.config import config_from_dict, load_config

_spec = importlib.util.spec_from_file_location(
    "_terragp_rosbag_plain", Path(__file__).parents[1] / "io" / "rosbag_plain.py")
plain = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plain)

BAGS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bags"
SICK = BAGS / "sick_rms_lms_movement_off.bag"


def _strict(text: str):
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def test_config_dump_keeps_null_topics(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text("topics:\n  joy: null\n  odometry: null\n  cmd: null\n  clouds: null\n"
                 "frames:\n  odom: map\n  base: base_footprint\n")
    assert main(["config", "dump", "--config", str(f)]) == 0
    out = capsys.readouterr().out
    data = yaml.safe_load(out)
    assert data["topics"]["joy"] is None and data["topics"]["odometry"] is None
    assert data["topics"]["tf"] == "/tf" and data["frames"] == {"odom": "map",
                                                                "base": "base_footprint"}
    assert "null = absent" in out and config_from_dict(data) == load_config(f)
    f.write_text("topics:\n  joy: ''\n")
    assert main(["config", "dump", "--config", str(f)]) == 2
    assert "topics.joy must be a topic name such as '/joy' or null" in capsys.readouterr().err


def test_inspect_with_null_flags_is_strict_json(tmp_path, capsys):
    bag = plain.write_plain_demo(tmp_path / "demo", "mcap", joy=False)
    assert main(["bag", "inspect", str(bag), "--json", "--joy-topic", "null",
                 "--cmd-topic", "null"]) == 0
    rep = _strict(capsys.readouterr().out)
    roles = {r["role"]: r for r in rep["roles"]}
    assert roles["joy"]["status"] == "disabled" and "weak" in roles["joy"]["note"]
    assert roles["cmd"]["status"] == "disabled" and "no motion" in roles["cmd"]["note"]
    assert roles["ground_truth"]["status"] == "not used"  # /odom is the odometry
    assert rep["pose_source"] == "odometry /odom"
    assert rep["extrinsic_source"].startswith("config: terragp's default mast camera")


@pytest.mark.skipif(not SICK.is_file(), reason=f"the SICK LiDAR bag is not present at {BAGS}")
def test_map_without_covered_cell_is_exit_2_and_writes_nothing(tmp_path, capsys):
    from terragp.config import PatchConfig
    from terragp.terrain.model import save_traversability_model
    from terragp.terrain.training import fit_traversability

    X = np.array([[2.0, 0.01, 0.02], [45.0, 0.2, 0.6]] * 5)
    y = np.array([0, 1] * 5)
    fit = fit_traversability(X, y, "heuristic_gestalt", params={
        "slope_max_deg": 20.0, "roughness_max_m": 0.05, "step_max_m": 0.25})
    for name, grid in (("fine", PatchConfig()),
                       ("coarse", PatchConfig(n_cells=2, cell_size_m=1.0, min_points_per_cell=1))):
        save_traversability_model(tmp_path / f"{name}.npz", fit.classifier, X, y,
                                  patch_config=grid)
    cfg = tmp_path / "sick.yaml"
    cfg.write_text("topics: {clouds: /cloud, odometry: null, imu: null}\n"
                   "frames: {odom: cloud, base: radar}\n"
                   "timing: {skip_clouds_without_odometry: true}\n")
    args = ["traversability", "map", "--bag", str(SICK), "--config", str(cfg),
            "--joy-topic", "null", "--resolution-m", "1.0"]
    assert main([*args, "--model", str(tmp_path / "fine.npz"), "--out",
                 str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("terragp: error: ") and "the map has no covered cell" in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "none").exists() or not any((tmp_path / "none").iterdir())
    assert main([*args, "--model", str(tmp_path / "coarse.npz"), "--out",
                 str(tmp_path / "map"), "--json"]) == 0
    res = _strict(capsys.readouterr().out)
    assert res["coverage"] > 0.05 and 0.0 <= res["mean_p_untraversable"] <= 1.0
