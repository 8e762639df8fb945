"""Training and mapping on bags as they are recorded (issue 11): no odometry topic (poses on
/tf), no joystick (weak untraversable labels), the map's coverage checks, and the real SICK
LiDAR bag of ../shared/data/bags (clouds and tf only)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from terragp.config import config_from_dict
from terragp.errors import InputError
from terragp.io import read_demonstration_log, read_model_header
from terragp.sim import ArenaConfig, DemonstrationConfig
from terragp.sim.arena_bag import SIM_EPOCH_NS, simulate_demonstration_bag
from terragp.terrain.from_bag import (
    LOW_COVERAGE,
    map_traversability_from_bag,
    train_traversability_from_bag,
)
from terragp.terrain.labels import WEAK, WEAK_LABEL_SOURCE, weak_untraversable
from terragp.terrain.model import save_traversability_model
from terragp.terrain.training import fit_traversability

TINY = {"demonstration": DemonstrationConfig(path_length_m=15.0, n_presses=2),
        "arena_config": ArenaConfig(size_m=20.0, n_hills=4)}
PARAMS = {"theta1": 0.5, "theta2": 0.3, "theta3": 3.0, "theta4": 0.3}
#: a robot with a lidar and tf, but no odometry topic and no joystick
AS_RECORDED = config_from_dict({"topics": {"odometry": None, "joy": None}})

BAGS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bags"
SICK = BAGS / "sick_rms_lms_movement_off.bag"
needs_sick = pytest.mark.skipif(not SICK.is_file(),
                                reason=f"the SICK LiDAR bag of issue 11 is not present at {BAGS}")
SICK_CONFIG = {"topics": {"clouds": "/cloud", "odometry": None, "imu": None, "joy": None,
                          "cmd": None},
               "frames": {"odom": "cloud", "base": "radar"},
               "timing": {"skip_clouds_without_odometry": True}}
#: a 2 x 2 patch of 1 m cells, one point each: a planar 2D scan fills it
COARSE = {"grid": {"n_cells": 2, "cell_size_m": 1.0, "min_points_per_cell": 1}}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("as_recorded")
    sim = simulate_demonstration_bag(d / "demo", random_state=1, config=AS_RECORDED, **TINY)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        train = train_traversability_from_bag(d / "demo", d / "model.npz", config=AS_RECORDED,
                                              params=PARAMS)
    return {"dir": d, "sim": sim, "train": train, "warnings": [str(w.message) for w in caught]}


def test_several_bags_without_joystick_use_the_same_weak_labels(recorded, tmp_path):
    """Multi-bag training cuts each bag as the one-bag training does (weak labels included)."""
    import shutil

    from terragp.terrain.multi_bag import train_traversability_from_bags

    second = tmp_path / "demo_copy"
    shutil.copytree(recorded["dir"] / "demo", second)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        two = train_traversability_from_bags([recorded["dir"] / "demo", second],
                                             tmp_path / "model.npz", config=AS_RECORDED,
                                             params=PARAMS)
    one = recorded["train"]
    assert two["n_patches"] == 2 * one["n_patches"]
    assert two["n_untraversable"] == 2 * one["n_untraversable"] > 0
    meta = read_model_header(tmp_path / "model.npz")["meta"]
    bags = meta["training"]["bags"]
    assert [b["untraversable_labels"] for b in bags] == [f"weak: {WEAK_LABEL_SOURCE}"] * 2
    assert bags[0]["frames"]["pose_source"].startswith("tf odom -> base_link")


def test_simulated_bag_without_odometry_and_joystick(recorded):
    log = read_demonstration_log(recorded["dir"] / "demo", AS_RECORDED)
    assert log.meta["pose_source"] == "tf odom -> base_link (interpolated at the cloud stamps)"
    assert log.button_stamps_ns.size == 0 and log.meta["joystick"] is False
    # realistic stamps: 2024-01-01 UTC plus the simulated time, never 1970
    assert recorded["sim"]["start_ns"] == log.odometry.stamp_ns[0] >= SIM_EPOCH_NS
    assert SIM_EPOCH_NS == 1_704_067_200 * 10**9


def test_training_without_joystick_uses_named_weak_labels(recorded):
    train = recorded["train"]
    assert train["untraversable_labels"] == f"weak: {WEAK_LABEL_SOURCE}"
    assert 0 < train["n_untraversable"] < train["n_patches"]
    assert train["counts"]["weak_untraversable"] == train["n_untraversable"]
    assert any("no joystick (topics.joy: null)" in w and WEAK_LABEL_SOURCE in w
               for w in recorded["warnings"])
    header = read_model_header(recorded["dir"] / "model.npz")
    assert header["meta"]["training"]["untraversable_labels"] == f"weak: {WEAK_LABEL_SOURCE}"
    assert header["meta"]["training"]["weak_margin"] == 1.5
    frames = header["feature_spec"]["frames"]
    assert frames["pose_source"].startswith("tf odom -> base_link")
    assert frames["camera_extrinsic_source"] == "/tf_static"
    assert header["feature_spec"]["topics"]["joy"] is None


def test_weak_labels_rule():
    G = np.array([[10.0, 0.01, 0.1], [31.0, 0.01, 0.1], [10.0, 0.08, 0.1], [10.0, 0.01, 0.4],
                  [25.0, 0.06, 0.3], [40.0, 0.2, 0.9]])
    xy = np.array([[5.0, 0], [5, 0], [5, 0], [5, 0], [5, 0], [0.5, 0]])
    got = weak_untraversable(G, xy, np.zeros((1, 2)), clearance_m=1.0)
    # 1.5 x (20 deg, 0.05 m, 0.25 m): slope 31, roughness 0.08, step 0.4 qualify; near the
    # thresholds (25 deg, 6 cm, 30 cm) does not; anything within the clearance does not
    assert got.tolist() == [False, True, True, True, False, False]
    assert WEAK == 2


@needs_sick
def test_sick_bag_patches_map_and_training(recorded, tmp_path):
    from terragp.terrain import build_patch_set

    cfg = config_from_dict({**SICK_CONFIG, **COARSE})
    log = read_demonstration_log(SICK, cfg)
    ps = build_patch_set(log, cfg.grid, cfg.labelling, show_progress=False)
    assert len(ps) == 1 and not ps.untraversable.any()  # standing still: one driven patch
    # a flat indoor scan: nothing for a weak untraversable label, so no classifier
    with pytest.raises(InputError, match=r"no joystick \(topics.joy: null\) and none of the "
                       r"\d+ patches away from the driven path is steep"):
        train_traversability_from_bag(SICK, tmp_path / "m.npz", config=cfg, params=PARAMS)
    assert not (tmp_path / "m.npz").exists()
    # a model of the default 5 x 5 patch of 25 cm cells covers no cell of a 2D scan: an error
    with pytest.raises(InputError, match=r"the map has no covered cell"):
        map_traversability_from_bag(SICK, recorded["dir"] / "model.npz", tmp_path / "none",
                                    config=config_from_dict(SICK_CONFIG), n_headings=1)
    assert not (tmp_path / "none" / "map.npz").exists()
    # a coarse heuristic model maps it
    X = np.array([[2.0, 0.01, 0.02], [45.0, 0.2, 0.6]] * 5)
    fit = fit_traversability(X, np.array([0, 1] * 5), "heuristic_gestalt",
                             params={"slope_max_deg": 20.0, "roughness_max_m": 0.05,
                                     "step_max_m": 0.25})
    save_traversability_model(tmp_path / "coarse.npz", fit.classifier, X, np.array([0, 1] * 5),
                              patch_config=cfg.grid)
    res = map_traversability_from_bag(SICK, tmp_path / "coarse.npz", tmp_path / "map",
                                      config=cfg, resolution_m=0.5, n_headings=2)
    assert res["coverage"] > LOW_COVERAGE and np.isfinite(res["mean_p_untraversable"])
    with np.load(tmp_path / "map" / "map.npz") as z:
        assert z["path_xy"].shape[0] == len(log.odometry.stamp_ns)


def test_map_under_five_percent_warns(recorded, tmp_path):
    # a huge extent around the tiny arena: few cells covered
    with pytest.warns(UserWarning, match=r"the map covers only \d+\.\d % of its cells"):
        res = map_traversability_from_bag(recorded["dir"] / "demo", recorded["dir"] / "model.npz",
                                          tmp_path / "wide", config=AS_RECORDED,
                                          resolution_m=4.0, extent=(-60, 60, -60, 60),
                                          n_headings=1)
    assert 0 < res["coverage"] < LOW_COVERAGE
