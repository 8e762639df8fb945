"""Labelled drive bags -> motion model file -> open-loop prediction (PNG, CSV, Path bag), end to
end, on bags of terragp's simulator and of a plain rosbags script, in ROS 1, ROS 2 sqlite3 and
MCAP: :mod:`terragp.sim.drive_bags`, :mod:`terragp.motion.training`,
:mod:`terragp.motion.model_file` and :mod:`terragp.motion.prediction` (figure and scores passed
in from :mod:`terragp.evaluation`, as ``terragp motion predict`` does)."""

from __future__ import annotations

import csv
import importlib.util
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from terragp.config import Config
from terragp.errors import InputError, LogReadError, ModelFileError, OutputExistsError
from terragp.evaluation.motion_plots import plot_prediction
from terragp.evaluation.motion_protocol import score_prediction
from terragp.io import (
    PREDICTED_PATH_TOPIC,
    PREDICTED_POSE_TOPIC,
    read_drive_log,
    read_model_header,
    save_model,
)
from terragp.motion.dataset import drive_dataset
from terragp.motion.model_file import INPUT_LAYOUT, load_motion_model
from terragp.motion.prediction import CSV_COLUMNS, predict_drive
from terragp.motion.prediction import predict_motion_from_bag as _predict_motion_from_bag
from terragp.motion.training import parse_bag_terrain, train_motion_from_bags
from terragp.sim.drive_bags import simulate_drive_bags

_spec = importlib.util.spec_from_file_location("_terragp_plain_drives",
                                               Path(__file__).with_name("plain_drives.py"))
plain_drives = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plain_drives)

FLAVOURS = ["ros1", "sqlite3", "mcap"]
SMALL = {"n_max": 60, "n_hyper": 40, "n_classifier": 90}  # tiny models: fast, not accurate


bag_name = plain_drives.plain.bag_name


def predict_motion_from_bag(*args, **kwargs) -> dict:
    """The prediction with its figure and scores, as ``terragp motion predict`` makes it."""
    return _predict_motion_from_bag(*args, draw=plot_prediction, score=score_prediction,
                                    **kwargs)


def _rows(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


_messages = plain_drives.plain.read_messages


@pytest.fixture(scope="module", params=FLAVOURS)
def simulated(request, tmp_path_factory):
    """bags -> model -> prediction on simulated drives, once per flavour."""
    flavour = request.param
    d = tmp_path_factory.mktemp(f"motion_{flavour}")
    sim = simulate_drive_bags(d / "drives", random_state=0, flavour=flavour, n_cases=60,
                              n_test_positions=45)
    pairs = [parse_bag_terrain(s) for s in sim["bag_args"]]
    train = train_motion_from_bags(pairs, d / "motion.npz", random_state=0, **SMALL)
    pred = predict_motion_from_bag(sim["test"], d / "motion.npz", d / "pred", flavour=flavour)
    return {"flavour": flavour, "dir": d, "sim": sim, "pairs": pairs, "train": train,
            "pred": pred}


def test_simulated_bags(simulated):
    sim = simulated["sim"]
    assert sorted(sim["train"]) == ["asphalt", "field", "grass"]
    for terrain, bag in sim["train"].items():
        log = read_drive_log(bag)
        assert set(log.terrain.tolist()) == {terrain}
        assert log.commands.stamp_ns.size >= 60
    test = read_drive_log(sim["test"])
    assert test.commands.stamp_ns.size == 45
    assert set(test.terrain.tolist()) == {"asphalt", "field", "grass"}


def test_model_file_and_reload(simulated):
    d, tr = simulated["dir"], simulated["train"]
    head = read_model_header(d / "motion.npz")
    assert head["kind"] == "motion" and head["training_data_sha256"] == tr["training_data_sha256"]
    spec = head["feature_spec"]
    assert spec["input_layout"] == list(INPUT_LAYOUT) == [
        "l_prev", "l", "r_prev", "r", "v_prev", "omega_prev"]
    assert (spec["window"], spec["fft_bins"], spec["tau_mps"]) == (128, 64, 0.3)
    assert spec["track_width_m"] == 0.8 and spec["terrains"] == ["asphalt", "field", "grass"]
    names = set(head["arrays"])
    for t in spec["terrains"]:
        assert {f"velocity__{t}__v__X_train", f"velocity__{t}__omega__alpha_0",
                f"velocity__{t}__x_scale"} <= names
    assert {"classifier__gp__X_train", "classifier__gp__a", "classifier__confusion"} <= names
    m = load_motion_model(d / "motion.npz")
    assert m.terrains == ["asphalt", "field", "grass"] and m.track_width_m == 0.8
    # the reloaded velocity models fit their own training drives; the core agrees
    for bag, terrain in simulated["pairs"]:
        ds = drive_dataset(read_drive_log(bag, terrain=terrain))
        mean, var = m.velocity[terrain].predict(ds.X, return_var=True)
        smse_v = np.mean((mean[:, 0] - ds.Y[:, 0]) ** 2) / np.var(ds.Y[:, 0])
        assert smse_v < 0.5 and np.all(var > 0)
        core_mean, _ = m.velocity[terrain].predict_core(ds.X[:10])
        np.testing.assert_allclose(mean[:10], core_mean, rtol=1e-8, atol=1e-10)
    assert m.classifier.confusion_.sum() > 0
    proba = m.classifier.predict_proba(np.ones((2, 64)))
    np.testing.assert_allclose(proba.sum(axis=1), 1.0)


def test_prediction_csv_png_and_bag_agree(simulated):
    pred = simulated["pred"]
    rows = _rows(pred["csv"])
    assert list(rows[0]) == list(CSV_COLUMNS)
    assert len(rows) == pred["n_steps"] + 1 == 45
    assert rows[0]["applied_terrain"] == "" and rows[0]["v_mps"] == ""
    applied = [r["applied_terrain"] for r in rows[1:]]
    # before the first classification: the prior-weighted mixture of the terrain models
    n_mix = applied.count("mixture")
    assert applied[0] == "mixture" and 0 < n_mix < len(applied) // 2
    assert set(applied[n_mix:]) <= {"asphalt", "field", "grass"}
    assert pred["n_classifications"] > 0
    assert {t: applied.count(t) for t in set(applied)} == pred["terrains_applied"]
    xy = np.array([[float(r["x_m"]), float(r["y_m"])] for r in rows])
    odom = np.array([[float(r["odom_x_m"]), float(r["odom_y_m"])] for r in rows])
    np.testing.assert_allclose(xy[0], odom[0], atol=1e-9)  # starts at the odometry's pose
    assert np.linalg.norm(xy[-1] - odom[-1]) == pytest.approx(pred["final_error_m"])
    cxx = np.array([float(r["cov_xx"]) for r in rows])
    assert np.all(cxx > 0) and cxx[-1] > cxx[0]  # open loop: the uncertainty grows
    assert np.sqrt(cxx[-1] + float(rows[-1]["cov_yy"])) == pytest.approx(
        pred["final_position_std_m"])
    assert Path(pred["png"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    msgs = _messages(Path(pred["bag"]))
    assert {t: mt for t, (mt, _) in msgs.items()} == {
        PREDICTED_PATH_TOPIC: "nav_msgs/msg/Path",
        PREDICTED_POSE_TOPIC: "geometry_msgs/msg/PoseWithCovarianceStamped"}
    path = msgs[PREDICTED_PATH_TOPIC][1]
    assert len(path) == 1 and len(path[0].poses) == len(rows)
    poses = msgs[PREDICTED_POSE_TOPIC][1]
    assert len(poses) == len(rows)
    for r, p, ps in zip(rows, poses, path[0].poses, strict=True):
        assert p.header.frame_id == "odom"
        c = np.asarray(p.pose.covariance).reshape(6, 6)
        assert (p.pose.pose.position.x, ps.pose.position.x) == pytest.approx(
            (float(r["x_m"]),) * 2)
        assert p.pose.pose.position.y == pytest.approx(float(r["y_m"]))
        q = p.pose.pose.orientation
        assert 2 * np.arctan2(q.z, q.w) == pytest.approx(
            np.arctan2(np.sin(float(r["theta_rad"])), np.cos(float(r["theta_rad"]))), abs=1e-9)
        assert (c[0, 0], c[0, 1], c[0, 5], c[1, 1], c[1, 5], c[5, 5]) == pytest.approx(
            tuple(float(r[k]) for k in ("cov_xx", "cov_xy", "cov_xtheta", "cov_yy",
                                        "cov_ytheta", "cov_thetatheta")))
    assert 0.0 <= pred["applied_model_accuracy"] <= 1.0


def test_prediction_is_data_figure_and_scores_come_from_the_caller(simulated, tmp_path):
    d, sim, pred = simulated["dir"], simulated["sim"], simulated["pred"]
    plain = _predict_motion_from_bag(sim["test"], d / "motion.npz", tmp_path / "p",
                                     flavour=simulated["flavour"])
    assert "png" not in plain and not (tmp_path / "p" / "prediction.png").exists()
    assert not {"final_error_m", "mean_error_m", "applied_model_accuracy"} & set(plain)
    assert Path(plain["csv"]).read_bytes() == Path(pred["csv"]).read_bytes()
    assert {k: pred[k] for k in plain if not k.endswith("_s") and k not in ("csv", "bag")} == {
        k: v for k, v in plain.items() if not k.endswith("_s") and k not in ("csv", "bag")}
    # the same prediction from the DriveLog itself, scored by the evaluation layer
    p = predict_drive(read_drive_log(sim["test"]), load_motion_model(d / "motion.npz"))
    rows = _rows(pred["csv"])
    np.testing.assert_array_equal(p.stamp_ns, [int(r["stamp_ns"]) for r in rows])
    np.testing.assert_allclose(p.mean[:, 0], [float(r["x_m"]) for r in rows], rtol=1e-12)
    assert p.final_position_std_m == pytest.approx(pred["final_position_std_m"])
    scores = score_prediction(p)
    assert scores == pytest.approx({k: pred[k] for k in scores})
    # a forced initial terrain replaces the mixture until the first classification
    q = predict_drive(read_drive_log(sim["test"]), load_motion_model(d / "motion.npz"),
                      initial_terrain="grass")
    n_mix = int(np.sum(p.applied == "mixture"))
    assert n_mix > 0 and "mixture" not in q.applied
    assert np.all(q.applied[:n_mix] == "grass")
    np.testing.assert_array_equal(q.applied[n_mix:], p.applied[n_mix:])
    assert set(scores) == {"final_error_m", "mean_error_m", "msde_10", "applied_model_accuracy"}


def test_outputs_that_exist_need_force(simulated):
    d, sim = simulated["dir"], simulated["sim"]
    before = Path(simulated["pred"]["csv"]).read_bytes()
    with pytest.raises(OutputExistsError, match="already holds a prediction.*--force"):
        predict_motion_from_bag(sim["test"], d / "motion.npz", d / "pred",
                                flavour=simulated["flavour"])
    assert Path(simulated["pred"]["csv"]).read_bytes() == before
    with pytest.raises(OutputExistsError, match="already exists; pass --force"):
        train_motion_from_bags(simulated["pairs"], d / "motion.npz", **SMALL)
    with pytest.raises(OutputExistsError, match="already exists"):
        simulate_drive_bags(d / "drives", flavour=simulated["flavour"], n_cases=60)
    again = predict_motion_from_bag(sim["test"], d / "motion.npz", d / "pred", force=True,
                                    flavour=simulated["flavour"])
    assert Path(again["csv"]).read_bytes() == before  # deterministic


def test_wrong_model_kind_is_refused(tmp_path, simulated):
    trav = save_model(tmp_path / "trav.npz", "traversability", {"w": np.zeros(3)}, {})
    with pytest.raises(ModelFileError, match="is a 'traversability' model, but a 'motion' model"):
        load_motion_model(trav)
    with pytest.raises(ModelFileError, match="'traversability' model"):
        predict_motion_from_bag(simulated["sim"]["test"], trav, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_bad_arguments_give_clear_errors(tmp_path, simulated):
    d, sim = simulated["dir"], simulated["sim"]
    with pytest.raises(InputError, match="give BAG:TERRAIN"):
        parse_bag_terrain("drive.bag")
    with pytest.raises(InputError, match="terrain name '2grass' is not valid"):
        parse_bag_terrain("drive.bag:2grass")
    for bad in ("wet__grass", "g" * 65):  # what the model file's loader refuses, refused early
        with pytest.raises(InputError, match="is not valid; use at most 64"):
            parse_bag_terrain(f"drive.bag:{bad}")
    assert parse_bag_terrain("d.bag:wet_grass-2") == ("d.bag", "wet_grass-2")
    assert parse_bag_terrain("C:/runs/a.bag:grass") == ("C:/runs/a.bag", "grass")
    one = [(sim["train"]["grass"], "grass")]
    with pytest.raises(InputError, match="at least two terrains"):
        train_motion_from_bags(one, tmp_path / "m.npz", **SMALL)
    for bad in (0, 2.5, True):  # refused before a bag is read
        with pytest.raises(InputError, match="cov_inducing must be None or an integer"):
            train_motion_from_bags(simulated["pairs"], tmp_path / "m.npz", cov_inducing=bad,
                                   **SMALL)
    with pytest.raises(InputError, match="unknown terrain 'snow'.*asphalt"):
        predict_motion_from_bag(sim["test"], d / "motion.npz", tmp_path / "p",
                                initial_terrain="snow")
    cfg = Config()
    cfg = replace(cfg, topics=replace(cfg.topics, cmd="/nav/cmd_vel"))
    with pytest.raises(LogReadError, match=r"no topic '/nav/cmd_vel'.*/cmd_vel"):
        predict_motion_from_bag(sim["test"], d / "motion.npz", tmp_path / "p", config=cfg)
    with pytest.raises(LogReadError, match=r"no topic '/nav/cmd_vel'"):
        train_motion_from_bags(simulated["pairs"], tmp_path / "m.npz", config=cfg, **SMALL)
    assert not (tmp_path / "m.npz").exists()


# ------------------------------------------------------------------- plain rosbags drives

@pytest.mark.parametrize("flavour", FLAVOURS)
def test_plain_rosbags_bags_to_model_to_prediction(tmp_path, flavour):
    a = plain_drives.write_plain_drive(tmp_path / bag_name(flavour, "slip"), flavour,
                                       [(0.0, "slippery")], seed=1)
    b = plain_drives.write_plain_drive(tmp_path / bag_name(flavour, "grip"), flavour,
                                       [(0.0, "grippy")], seed=2, stamped=True)
    schedule = [(0.0, "slippery"), (15.0, "grippy")]
    test = plain_drives.write_plain_drive(tmp_path / bag_name(flavour, "test"), flavour,
                                          schedule, duration_s=30.0, seed=3)
    tr = train_motion_from_bags([(a, "slippery"), (b, "grippy")], tmp_path / "m.npz",
                                n_max=120, n_hyper=60, n_classifier=90)
    assert tr["n_windows"]["slippery"] > 20 and tr["n_cases"]["grippy"] > 100
    pred = predict_motion_from_bag(test, tmp_path / "m.npz", tmp_path / "pred", flavour=flavour)
    rows = _rows(pred["csv"])
    applied = [r["applied_terrain"] for r in rows[1:]]
    n = len(applied)
    # the classifier finds the terrain: slippery in the first part, grippy at the end
    assert applied[: n // 3].count("slippery") > 0.8 * (n // 3)
    assert applied[-(n // 4):].count("grippy") > 0.8 * (n // 4)
    kin, true = plain_drives.kinematic_final_xy(schedule, 30.0, 3)
    assert pred["final_error_m"] < 0.25 * np.linalg.norm(kin - true)
    msgs = _messages(Path(pred["bag"]))
    assert msgs[PREDICTED_PATH_TOPIC][0] == "nav_msgs/msg/Path"


def test_plain_bag_without_odometry_is_predicted_from_the_origin(tmp_path):
    a = plain_drives.write_plain_drive(tmp_path / "slip", "mcap", [(0.0, "slippery")], seed=1)
    b = plain_drives.write_plain_drive(tmp_path / "grip", "mcap", [(0.0, "grippy")], seed=2)
    test = plain_drives.write_plain_drive(tmp_path / "test", "mcap", [(0.0, "grippy")],
                                          duration_s=10.0, seed=4, odometry=False)
    with pytest.raises(LogReadError, match="no topic '/odom'"):  # training needs the poses
        train_motion_from_bags([(a, "slippery"), (test, "grippy")], tmp_path / "x.npz", **SMALL)
    train_motion_from_bags([(a, "slippery"), (b, "grippy")], tmp_path / "m.npz", **SMALL)
    pred = predict_motion_from_bag(test, tmp_path / "m.npz", tmp_path / "pred")
    assert pred["has_odometry"] is False and "final_error_m" not in pred
    rows = _rows(pred["csv"])
    assert (float(rows[0]["x_m"]), float(rows[0]["y_m"])) == (0.0, 0.0)
    assert all(r["odom_x_m"] == "" for r in rows)


def test_plain_bags_with_too_little_data(tmp_path):
    short = plain_drives.plain.write_plain_drive(tmp_path / "short", "mcap")  # 2 s, 1 window
    long_ = plain_drives.write_plain_drive(tmp_path / "slip", "mcap", [(0.0, "slippery")],
                                           seed=1)
    with pytest.raises(InputError, match="terrain 'grass' has 1 vibration window"):
        train_motion_from_bags([(long_, "slippery"), (short, "grass")], tmp_path / "m.npz",
                               **SMALL)
    # commands that all lie outside the odometry: no usable samples
    b = plain_drives.plain.PlainBag(tmp_path / "late", "mcap")
    for i in range(20):
        t = plain_drives.T0 + i * plain_drives.SEC // 20
        b.add("/odom", "nav_msgs/msg/Odometry", t, b.odom(t, 0.05 * i))
    for i in range(300):
        t = plain_drives.T0 + 2 * plain_drives.SEC + i * plain_drives.SEC // 100
        b.add("/imu/data", "sensor_msgs/msg/Imu", t, b.imu(t))
        if i % 30 == 0:
            b.add("/cmd_vel", "geometry_msgs/msg/Twist", t, b.twist(0.5, 0.0))
    late = b.close()
    with pytest.raises(InputError, match="late.*no usable samples"):
        train_motion_from_bags([(long_, "slippery"), (late, "grass")], tmp_path / "m.npz",
                               **SMALL)
