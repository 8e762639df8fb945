"""Demonstration bag -> traversability model file -> map (PNG, npz, map bag), end to end, on
bags of terragp's simulator and of a plain rosbags script, in ROS 1, ROS 2 sqlite3 and MCAP."""

from __future__ import annotations

import importlib.util
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from terragp.config import Config
from terragp.errors import InputError, LogReadError, ModelFileError, OutputExistsError
from terragp.evaluation.traversability_plots import traversability_map_figure
from terragp.io import (
    GRIDMAP_TOPIC,
    MAP_TOPIC,
    PATH_TOPIC,
    hash_training_data,
    read_demonstration_log,
    read_map_bag,
    read_model_header,
    save_model,
)
from terragp.sim import ArenaConfig, DemonstrationConfig
from terragp.sim.arena_bag import simulate_demonstration_bag
from terragp.terrain import build_patch_set
from terragp.terrain.from_bag import (
    load_traversability_model,
    map_traversability_from_bag,
    train_traversability_from_bag,
)
from terragp.terrain.uncertainty import normalized_entropy

_spec = importlib.util.spec_from_file_location("_terragp_plain_demo",
                                               Path(__file__).with_name("plain_demo.py"))
plain_demo = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plain_demo)

FLAVOURS = ["ros1", "sqlite3", "mcap"]
# a 20 m arena, a 15 m drive with 2 presses: about 450 patches, 90 untraversable
TINY = {"demonstration": DemonstrationConfig(path_length_m=15.0, n_presses=2),
        "arena_config": ArenaConfig(size_m=20.0, n_hills=4)}
PARAMS = {"theta1": 0.5, "theta2": 0.3, "theta3": 3.0, "theta4": 0.3}


bag_name = plain_demo.plain.bag_name


_messages = plain_demo.plain.read_messages


@pytest.fixture(scope="module", params=FLAVOURS)
def simulated(request, tmp_path_factory):
    """bag -> model -> map on a simulated demonstration, once per flavour."""
    flavour = request.param
    d = tmp_path_factory.mktemp(f"trav_{flavour}")
    bag = d / bag_name(flavour, "demo")
    sim = simulate_demonstration_bag(bag, random_state=1, flavour=flavour, **TINY)
    # mcap: the pipeline's grid search; the others: fixed hyperparameters (faster)
    kw = {"n_select": 80, "max_train": 300} if flavour == "mcap" else {"params": PARAMS}
    train = train_traversability_from_bag(bag, d / "model.npz", random_state=0, **kw)
    mp = map_traversability_from_bag(bag, d / "model.npz", d / "map", flavour=flavour,
                                     figure=traversability_map_figure)
    log = read_demonstration_log(bag)
    ps = build_patch_set(log, show_progress=False)
    return {"flavour": flavour, "dir": d, "bag": bag, "sim": sim, "train": train, "map": mp,
            "log": log, "ps": ps}


def test_simulated_bag_holds_the_demonstration(simulated):
    log = simulated["log"]
    assert simulated["sim"]["bag"] == str(simulated["bag"])
    assert len(log.clouds) == simulated["sim"]["n_clouds"] > 50
    assert log.button_stamps_ns.size == simulated["sim"]["n_presses"] == 2
    assert log.meta["flavour"] in ("ros1", "sqlite3", "mcap")


def test_model_file_header_and_training_hash(simulated):
    d, tr = simulated["dir"], simulated["train"]
    head = read_model_header(d / "model.npz")
    assert head["kind"] == "traversability"
    spec = head["feature_spec"]
    assert (spec["grid_cells"], spec["cell_size_m"], spec["n_features"]) == (5, 0.25, 25)
    assert spec["frames"]["poses"] == "odom" and spec["frames"]["clouds"] == "camera_optical_frame"
    assert spec["label"]["ahead_count"] == 47 and spec["method"] == "gpc_height"
    assert tr["n_untraversable"] > 20 and tr["n_patches"] > 5 * tr["n_untraversable"] / 2
    assert head["training_data_sha256"] == tr["training_data_sha256"]
    # the hash is that of the training subsample: rebuild it with the pipeline's functions
    from terragp._rng import as_generator
    from terragp.terrain.selection import stratified_subsample

    ps = simulated["ps"]
    idx = stratified_subsample(np.arange(len(ps)), ps.y,
                                300 if simulated["flavour"] == "mcap" else 2000, as_generator(0))
    assert hash_training_data(ps.heights[idx], ps.y[idx]) == tr["training_data_sha256"]
    if simulated["flavour"] == "mcap":
        assert tr["selection"] == "grid search on validation ROC AUC"
    else:
        assert tr["params"] == PARAMS


def test_loaded_model_separates_the_training_patches(simulated):
    from sklearn.metrics import roc_auc_score

    m = load_traversability_model(simulated["dir"] / "model.npz")
    assert m.method == "gpc_height" and m.patch_config.n_cells == 5
    ps = simulated["ps"]
    p = m.predict_proba(ps.heights)
    assert np.all((p >= 0) & (p <= 1))
    assert roc_auc_score(ps.y, p) > 0.9
    # loading is deterministic: two loads predict the same
    p2 = load_traversability_model(simulated["dir"] / "model.npz").predict_proba(ps.heights[:50])
    np.testing.assert_allclose(p[:50], p2, rtol=1e-12)


def test_map_npz_is_consistent(simulated):
    mp = simulated["map"]
    with np.load(mp["npz"], allow_pickle=False) as z:
        keys = set(z.files)
        g = {k: z[k] for k in z.files}
    assert keys == {"p_untraversable", "p_traversable", "entropy", "elevation", "x_m", "y_m",
                    "origin_xy_m", "resolution_m", "path_xy", "press_xy", "info",
                    "p_untraversable_best", "p_untraversable_per_heading", "headings_rad"}
    p = g["p_untraversable"]
    nx, ny = p.shape
    # issue 10: every heading; p_untraversable is the worst of them, p_..._best the best
    per, heads = g["p_untraversable_per_heading"], g["headings_rad"]
    np.testing.assert_allclose(heads, 2 * np.pi * np.arange(8) / 8)
    assert per.shape == (8, nx, ny)
    seen = np.isfinite(per).any(axis=0)
    np.testing.assert_array_equal(np.isfinite(p), seen)
    np.testing.assert_array_equal(p[seen], np.nanmax(per[:, seen], axis=0))
    np.testing.assert_array_equal(g["p_untraversable_best"][seen], np.nanmin(per[:, seen], axis=0))
    assert np.all(g["p_untraversable_best"][seen] <= p[seen])
    assert [nx, ny] == mp["shape"] and g["x_m"].shape == (nx,) and g["y_m"].shape == (ny,)
    ok = np.isfinite(p)
    assert 0.05 < ok.mean() == pytest.approx(mp["coverage"])
    np.testing.assert_array_equal(np.isfinite(g["entropy"]), ok)
    np.testing.assert_allclose(g["p_traversable"][ok], 1.0 - p[ok])
    np.testing.assert_allclose(g["entropy"][ok], normalized_entropy(p[ok]), atol=1e-12)
    assert np.all(np.isfinite(g["elevation"][ok]))  # a predicted cell was seen
    cell = float(g["resolution_m"])
    np.testing.assert_allclose(g["x_m"], g["origin_xy_m"][0] + (np.arange(nx) + 0.5) * cell)
    np.testing.assert_allclose(g["y_m"], g["origin_xy_m"][1] + (np.arange(ny) + 0.5) * cell)
    log = simulated["log"]
    np.testing.assert_allclose(g["path_xy"], log.odometry.position[:, :2])
    assert g["press_xy"].shape == (2, 2)
    info = json.loads(str(g["info"]))
    assert info["frame_id"] == "odom" and info["method"] == "gpc_height"
    png = Path(mp["png"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_map_bag_types_and_layouts(simulated):
    mp = simulated["map"]
    with np.load(mp["npz"], allow_pickle=False) as z:
        p, ent, elev = z["p_untraversable"], z["entropy"], z["elevation"]
        origin, cell = z["origin_xy_m"], float(z["resolution_m"])
    nx, ny = p.shape
    msgs = _messages(Path(mp["bag"]))
    assert {t: (mt, len(v)) for t, (mt, v) in msgs.items()} == {
        MAP_TOPIC: ("nav_msgs/msg/OccupancyGrid", 1),
        GRIDMAP_TOPIC: ("grid_map_msgs/msg/GridMap", 1),
        PATH_TOPIC: ("nav_msgs/msg/Path", 1)}
    occ = msgs[MAP_TOPIC][1][0]
    assert (occ.info.width, occ.info.height) == (nx, ny)
    assert occ.info.resolution == pytest.approx(cell)
    assert (occ.info.origin.position.x, occ.info.origin.position.y) == pytest.approx(tuple(origin))
    data = np.asarray(occ.data).reshape(ny, nx).T  # data[iy * nx + ix]
    expect = np.where(np.isfinite(p), np.rint(100 * np.nan_to_num(p)), -1)
    np.testing.assert_array_equal(data, expect)
    gm = msgs[GRIDMAP_TOPIC][1][0]
    assert list(gm.layers) == (["traversability", "entropy", "elevation", "traversability_best"]
                               + [f"traversability_h{k}" for k in range(8)])
    info = gm.info
    assert (info.length_x, info.length_y) == pytest.approx((nx * cell, ny * cell))
    assert (info.pose.position.x, info.pose.position.y) == pytest.approx(
        (origin[0] + nx * cell / 2, origin[1] + ny * cell / 2))
    for layer, grid in zip(gm.data[:3], (1.0 - p, ent, elev), strict=True):
        dims = [(dm.label, dm.size, dm.stride) for dm in layer.layout.dim]
        assert dims == [("column_index", ny, nx * ny), ("row_index", nx, nx)]
        M = np.asarray(layer.data).reshape(ny, nx).T  # column-major Eigen matrix (nx rows)
        np.testing.assert_allclose(M, grid[::-1, ::-1].astype(np.float32), equal_nan=True)
    back = read_map_bag(mp["bag"])
    np.testing.assert_allclose(back.layers["traversability"], 1.0 - p, rtol=1e-6,
                               equal_nan=True)
    with np.load(mp["npz"], allow_pickle=False) as z:
        best, per = z["p_untraversable_best"], z["p_untraversable_per_heading"]
    np.testing.assert_allclose(back.layers["traversability_best"], 1.0 - best, rtol=1e-6,
                               equal_nan=True)
    for k in range(8):
        np.testing.assert_allclose(back.layers[f"traversability_h{k}"], 1.0 - per[k], rtol=1e-6,
                                   equal_nan=True)
    assert len(msgs[PATH_TOPIC][1][0].poses) == len(simulated["log"].odometry.stamp_ns)


def test_outputs_that_exist_need_force(simulated):
    d, bag = simulated["dir"], simulated["bag"]
    before = Path(simulated["map"]["npz"]).read_bytes()
    with pytest.raises(OutputExistsError, match="already holds a map.*--force"):
        map_traversability_from_bag(bag, d / "model.npz", d / "map",
                                    flavour=simulated["flavour"])
    assert Path(simulated["map"]["npz"]).read_bytes() == before
    with pytest.raises(OutputExistsError, match="already exists; pass --force"):
        train_traversability_from_bag(bag, d / "model.npz", params=PARAMS)
    with pytest.raises(OutputExistsError, match="already exists"):
        simulate_demonstration_bag(bag, flavour=simulated["flavour"], **TINY)


def test_wrong_model_kind_is_refused(tmp_path, simulated):
    motion = save_model(tmp_path / "motion.npz", "motion", {"w": np.zeros(3)}, {"terrains": []})
    with pytest.raises(ModelFileError, match="is a 'motion' model, but a 'traversability' model"):
        load_traversability_model(motion)
    with pytest.raises(ModelFileError, match="'motion' model"):
        map_traversability_from_bag(simulated["bag"], motion, tmp_path / "out")
    assert not (tmp_path / "out" / "map.npz").exists()


def test_missing_topic_names_the_topics_there(tmp_path, simulated):
    cfg = Config()
    cfg = replace(cfg, topics=replace(cfg.topics, clouds="/stereo/points2"))
    with pytest.raises(LogReadError, match=r"no topic '/stereo/points2'.*/camera/points"):
        train_traversability_from_bag(simulated["bag"], tmp_path / "m.npz", config=cfg)
    assert not (tmp_path / "m.npz").exists()


# ------------------------------------------------------------- a plain rosbags demonstration

@pytest.mark.parametrize("flavour", FLAVOURS)
def test_plain_rosbags_bag_to_model_to_map(tmp_path, flavour):
    bag = plain_demo.write_plain_demonstration(tmp_path / bag_name(flavour, "plain"), flavour)
    # the script's camera is terragp's default mast camera (no /tf_static in the bag)
    np.testing.assert_allclose(plain_demo._mast_camera(), Config().camera.extrinsic(),
                               atol=1e-9)
    tr = train_traversability_from_bag(bag, tmp_path / "m.npz", selection="lml", n_select=100)
    assert tr["n_untraversable"] == 47 and tr["n_patches"] > 200
    head = read_model_header(tmp_path / "m.npz")
    assert head["meta"]["selection"]["selection"].startswith("Laplace LML")
    assert head["meta"]["selection"]["theta4_floor"] > 0  # the length-scale guard
    mp = map_traversability_from_bag(bag, tmp_path / "m.npz", tmp_path / "map", resolution_m=0.25,
                                     flavour=flavour)
    with np.load(mp["npz"], allow_pickle=False) as z:
        p, xs, ys = z["p_untraversable"], z["x_m"], z["y_m"]
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    near = (X > 7.5) & (X < 9.1) & (np.abs(Y) < 0.8) & np.isfinite(p)  # patches on the boulder
    flat = (X < 6.0) & (np.abs(Y) < 1.0) & np.isfinite(p)
    assert near.sum() > 10 and flat.sum() > 50
    assert p[near].min() > 0.5 > p[flat].max()
    msgs = _messages(Path(mp["bag"]))
    assert msgs[MAP_TOPIC][0] == "nav_msgs/msg/OccupancyGrid"
    assert msgs[GRIDMAP_TOPIC][0] == "grid_map_msgs/msg/GridMap"


def test_plain_bag_without_presses_has_one_class(tmp_path):
    bag = plain_demo.write_plain_demonstration(tmp_path / "nopress", "mcap", presses=False)
    with pytest.raises(InputError, match="no untraversable example.*joy.button"):
        train_traversability_from_bag(bag, tmp_path / "m.npz", params=PARAMS)


def test_plain_bag_with_joystick_elsewhere(tmp_path):
    bag = plain_demo.write_plain_demonstration(tmp_path / "joy", "sqlite3", joy_topic="/pad")
    with pytest.raises(LogReadError, match=r"no topic '/joy' for the joystick.*/pad"):
        train_traversability_from_bag(bag, tmp_path / "m.npz", params=PARAMS)
    cfg = Config()
    cfg = replace(cfg, topics=replace(cfg.topics, joy="/pad"))
    tr = train_traversability_from_bag(bag, tmp_path / "m.npz", config=cfg, params=PARAMS)
    assert tr["n_untraversable"] == 47
