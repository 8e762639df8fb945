"""`terragp motion ...`: thin shells over the library, exit codes, --force; drive bags through
`simulate --bag`, `train --bag BAG:TERRAIN` and `predict --bag` end to end (MCAP, ROS 1)."""

import contextlib
import csv
import io
import json
import shlex
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from terragp.cli import main
from terragp.io import PREDICTED_PATH_TOPIC, read_drive_log, read_model_header, save_model
from terragp.motion.prediction import CSV_COLUMNS
from terragp.sim.drives import load_drive_npz


def test_simulate_writes_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "drive.npz"
    assert main(["motion", "simulate", "--out", str(out), "--seed", "2", "--positions", "30"]) == 0
    log = load_drive_npz(out)
    assert log.commands.stamp_ns.size == 30
    assert main(["motion", "simulate", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["motion", "simulate", "--out", str(out), "--positions", "30", "--force"]) == 0


def test_reproduce_calls_the_library(tmp_path, monkeypatch, capsys):
    calls = {}

    def fake(out_dir, quick=False, random_state=0, force=False):
        calls.update(out=out_dir, quick=quick, random_state=random_state, force=force)
        return {"dynamic_gp": {"mse_v": 0.1}}

    monkeypatch.setattr("terragp.evaluation.motion_reproduce.reproduce_motion", fake)
    rc = main(["motion", "reproduce", "--quick", "--seed", "7", "--out", str(tmp_path), "--force"])
    assert rc == 0
    assert calls == {"out": str(tmp_path), "quick": True, "random_state": 7, "force": True}
    out = capsys.readouterr().out  # the human summary: a title and one rounded line per model
    assert out.splitlines()[1] == "  dynamic_gp: MSE v 0.100"
    assert main(["motion", "reproduce", "--quick", "--out", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"dynamic_gp": {"mse_v": 0.1}}


def test_real_data_commands_fail_cleanly(tmp_path, capsys):
    assert main(["motion", "evaluate-borealtc", str(tmp_path / "nope"),
                 "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["motion", "evaluate-drive", str(tmp_path / "nope"),
                 "--out", str(tmp_path / "o2")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_motion_without_subcommand_prints_help(capsys):
    assert main(["motion"]) == 2
    out = capsys.readouterr().out
    # the subcommands' list: one entry per subcommand, indented by four spaces
    listed = [ln.split()[0] for ln in out.splitlines()
              if ln.startswith("    ") and not ln.startswith("     ")]
    assert listed == ["reproduce", "evaluate-borealtc", "evaluate-drive", "simulate", "train",
                      "predict"]


# ----------------------------------------------------------- bags: simulate -> train -> predict

def _run(argv: list[str]) -> tuple[int, str, str]:
    """``main(argv)`` with its stdout and stderr (usable in module-scoped fixtures)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _fingerprint(root: Path) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module", params=["mcap", "ros1"])
def bag_pipeline(request, tmp_path_factory):
    """`motion simulate --bag` -> the printed `motion train` line -> `motion predict --bag`."""
    flavour = request.param
    d = tmp_path_factory.mktemp(f"motion_cli_{flavour}")
    rc, out, err = _run(["motion", "simulate", "--bag", str(d / "drives"), "--flavour", flavour,
                         "--cases", "60", "--positions", "45", "--seed", "0"])
    assert rc == 0, err
    lines = [shlex.split(line) for line in out.strip().splitlines()]
    assert [ln[:3] for ln in lines] == [["terragp", "motion", "train"],
                                        ["terragp", "motion", "predict"]]
    train_argv = lines[0][1:]
    bag_args = [train_argv[i + 1] for i, a in enumerate(train_argv) if a == "--bag"]
    train_argv[train_argv.index("--out") + 1] = str(d / "motion.npz")
    rc, train_out, err = _run([*train_argv, "--json"])
    assert rc == 0, err
    pred_argv = lines[1][1:]
    test_bag = pred_argv[pred_argv.index("--bag") + 1]
    pred_argv[pred_argv.index("--model") + 1] = str(d / "motion.npz")
    pred_argv[pred_argv.index("--out") + 1] = str(d / "pred")
    rc, pred_out, err = _run([*pred_argv, "--json"])
    assert rc == 0, err
    return {"flavour": flavour, "dir": d, "bag_args": bag_args, "test_bag": test_bag,
            "train_out": train_out, "pred_out": pred_out, "pred_argv": pred_argv}


def _summary(text: str) -> dict:
    return json.loads(text)  # --json


def test_bag_simulate_train_predict(bag_pipeline):
    flavour, d = bag_pipeline["flavour"], bag_pipeline["dir"]
    suffix = ".bag" if flavour == "ros1" else ""
    assert sorted(bag_pipeline["bag_args"]) == sorted(
        f"{d / 'drives' / f'train_{t}{suffix}'}:{t}" for t in ("asphalt", "field", "grass"))
    assert bag_pipeline["test_bag"] == str(d / "drives" / f"test{suffix}")
    assert read_drive_log(bag_pipeline["test_bag"]).commands.stamp_ns.size == 45
    train = _summary(bag_pipeline["train_out"])
    assert train["model"] == str(d / "motion.npz")
    assert train["terrains"] == ["asphalt", "field", "grass"]
    assert read_model_header(d / "motion.npz")["kind"] == "motion"
    pred = _summary(bag_pipeline["pred_out"])
    assert pred["n_steps"] == 44 and pred["has_odometry"] is True
    assert ("--flavour" in bag_pipeline["pred_argv"]) == (flavour != "mcap")
    assert pred["bag"] == str(d / "pred" / f"prediction{suffix}")
    with open(pred["csv"], newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(CSV_COLUMNS) and len(rows) == 45
    assert Path(pred["png"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with AnyReader([Path(pred["bag"])]) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        path_msgs = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages()
                     if c.topic == PREDICTED_PATH_TOPIC]
    assert types[PREDICTED_PATH_TOPIC] == "nav_msgs/msg/Path"
    assert len(path_msgs) == 1 and len(path_msgs[0].poses) == 45
    assert path_msgs[0].poses[-1].pose.position.x == pytest.approx(float(rows[-1]["x_m"]))


def test_bag_commands_refuse_bad_input_and_keep_outputs(bag_pipeline, tmp_path, capsys):
    d, flavour = bag_pipeline["dir"], bag_pipeline["flavour"]
    model, test_bag = str(d / "motion.npz"), bag_pipeline["test_bag"]
    before = _fingerprint(d)
    train_bags = [x for a in bag_pipeline["bag_args"] for x in ("--bag", a)]

    def refused(argv: list[str], *needles: str) -> None:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("terragp: error: ") and "\n" not in err, err
        for needle in needles:
            assert needle in err, err

    refused(["motion", "simulate", "--bag", str(d / "drives"), "--flavour", flavour,
             "--cases", "60"], "already exists", "--force")
    refused(["motion", "simulate", "--bag", str(tmp_path / "x"), "--flavour", "zip"],
            "--flavour 'zip'", "mcap, sqlite3, ros1")
    refused(["motion", "predict", "--bag", test_bag, "--model", model, "--out",
             str(tmp_path / "p"), "--flavour", "ros2"], "--flavour 'ros2'")
    refused(["motion", "train", "--bag", bag_pipeline["bag_args"][0], "--bag",
             bag_pipeline["bag_args"][1].rpartition(":")[0], "--out", str(tmp_path / "m.npz")],
            "give BAG:TERRAIN")
    refused(["motion", "train", *train_bags,
             "--bag", f"{test_bag}:2fast", "--out", str(tmp_path / "m.npz")],
            "terrain name '2fast' is not valid")
    refused(["motion", "train", *train_bags,
             "--out", model], "already exists", "--force")
    trav = save_model(tmp_path / "trav.npz", "traversability", {"w": np.zeros(3)}, {})
    refused(["motion", "predict", "--bag", test_bag, "--model", str(trav), "--out",
             str(tmp_path / "p")], "'traversability' model", "'motion' model")
    refused(["motion", "predict", "--bag", test_bag, "--model", model, "--out",
             str(d / "pred"), "--flavour", flavour], "already holds a prediction", "--force")
    refused(["motion", "predict", "--bag", test_bag, "--model", model, "--out",
             str(tmp_path / "p"), "--initial-terrain", "snow"], "unknown terrain 'snow'")
    refused(["motion", "predict", "--bag", test_bag, "--model", model, "--out",
             str(tmp_path / "p"), "--cmd-topic", "/nav/cmd_vel"], "no topic '/nav/cmd_vel'")
    assert _fingerprint(d) == before  # nothing the user had was touched
    assert not (tmp_path / "p").exists() and not (tmp_path / "m.npz").exists()
    assert not (tmp_path / "x").exists()


def test_simulate_out_and_bag_exclude_each_other(tmp_path, capsys):
    for argv, needle in (
            (["--out", str(tmp_path / "a.npz"), "--bag", str(tmp_path / "b")], "not both"),
            ([], "not neither"),
            (["--out", str(tmp_path / "a.npz"), "--flavour", "ros1"], "are for --bag")):
        assert main(["motion", "simulate", *argv]) == 2
        assert needle in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_predict_force_overwrites_deterministically(bag_pipeline):
    csv_path = bag_pipeline["dir"] / "pred" / "prediction.csv"
    before = csv_path.read_bytes()
    rc, _, err = _run([*bag_pipeline["pred_argv"], "--force"])
    assert rc == 0, err
    assert csv_path.read_bytes() == before


def test_train_with_the_fast_classifier_predictor(bag_pipeline, tmp_path):
    # --cov-inducing m: the classifier's fast predictor, recorded in the model file and used
    # when it is loaded (the same fitted classifier as without the flag: the fit is exact)
    from terragp.motion.classifier_fast import ProjectedLatent
    from terragp.motion.model_file import load_motion_model

    train_bags = [x for a in bag_pipeline["bag_args"] for x in ("--bag", a)]
    out = tmp_path / "fast.npz"
    rc, text, err = _run(["motion", "train", *train_bags, "--out", str(out), "--seed", "0",
                          "--cov-inducing", "25", "--json"])
    assert rc == 0, err
    assert _summary(text)["model"] == str(out)
    clf = load_motion_model(out).classifier
    assert clf.cov_inducing == 25
    assert isinstance(clf._projected(clf.model_), ProjectedLatent)
    exact = load_motion_model(bag_pipeline["dir"] / "motion.npz").classifier
    assert exact.cov_inducing is None and exact._projected(exact.model_) is None
    F = np.abs(np.random.default_rng(0).normal(0.0, 3.0, (4, exact.mu_.size)))
    np.testing.assert_allclose(clf.predict_proba(F).sum(axis=1), 1.0)
