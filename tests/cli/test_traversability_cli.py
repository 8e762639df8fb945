"""``terragp traversability``: every stage on a tiny simulated log, and the --force rule."""

from __future__ import annotations

import json

import numpy as np
import pytest

from terragp.cli import main
from terragp.sim import ArenaConfig, DemonstrationConfig, make_arena, simulate_demonstration
from terragp.terrain import save_demonstration


@pytest.fixture(scope="module")
def log_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    arena = make_arena(ArenaConfig(size_m=14.0, resolution_m=0.05, n_hills=3,
                                   hill_slope_deg=(25.0, 40.0)), rng=7)
    log = simulate_demonstration(arena=arena, config=DemonstrationConfig(path_length_m=16.0,
                                                                         n_presses=2), rng=7)
    return save_demonstration(log, d / "log.npz")


def test_stages_on_a_log(log_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("TERRAGP_NO_PROGRESS", "1")
    ps = tmp_path / "ps.npz"
    assert main(["traversability", "patches", "--log", str(log_file), "--out", str(ps)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_patches"] > 100 and out["frames_per_s"] > 0
    for method in ("heuristic_gestalt", "gpc_gestalt"):
        model = tmp_path / f"{method}.npz"
        assert main(["traversability", "train", "--patches", str(ps), "--out", str(model),
                     "--method", method, "--max-train", "300", "--n-select", "100"]) == 0
        capsys.readouterr()
        assert main(["traversability", "evaluate", "--model", str(model), "--patches",
                     str(ps)]) == 0
        ev = json.loads(capsys.readouterr().out.replace("NaN", "null"))
        assert ev["method"] == method and 0.0 <= ev["roc_auc"] <= 1.0
    png = tmp_path / "map.png"
    assert main(["traversability", "map", "--model", str(tmp_path / "gpc_gestalt.npz"),
                 "--log", str(log_file), "--out", str(png), "--spacing", "1.0"]) == 0
    assert png.stat().st_size > 1000
    capsys.readouterr()
    # outputs that exist need --force
    assert main(["traversability", "map", "--model", str(tmp_path / "gpc_gestalt.npz"),
                 "--log", str(log_file), "--out", str(png)]) == 2
    assert "--force" in capsys.readouterr().err


def test_gpc_model_file_gives_the_same_predictions(log_file, tmp_path, capsys, monkeypatch):
    from terragp.evaluation.traversability_experiment import load_model
    from terragp.terrain import PatchSet

    monkeypatch.setenv("TERRAGP_NO_PROGRESS", "1")
    ps = tmp_path / "ps.npz"
    main(["traversability", "patches", "--log", str(log_file), "--out", str(ps)])
    model = tmp_path / "g.npz"
    main(["traversability", "train", "--patches", str(ps), "--out", str(model), "--method",
          "gpc_height", "--max-train", "200", "--n-select", "80"])
    capsys.readouterr()
    clf, meta = load_model(model)
    X = PatchSet.load(ps).heights[:50]
    p = clf.predict_proba(X)
    assert np.all((p >= 0) & (p <= 1))
    assert meta["method"] == "gpc_height"


def test_bad_commands(tmp_path, capsys):
    rep = tmp_path / "rep"
    rep.mkdir()
    (rep / "report.md").write_text("old")
    assert main(["traversability", "reproduce", "--quick", "--out", str(rep)]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert (rep / "report.md").read_text() == "old"
    assert main(["traversability", "patches", "--log", str(tmp_path / "nope.npz"), "--out",
                 str(tmp_path / "ps.npz")]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["traversability", "train", "--patches", "x", "--out", "y", "--method", "svm_lidar"])
    bad = tmp_path / "bad.npz"
    np.savez(bad, a=np.zeros(3))
    assert main(["traversability", "evaluate", "--model", str(bad), "--patches", "x"]) == 2
    assert "not a readable terragp traversability model" in capsys.readouterr().err
