"""`terragp motion ...`: thin shells over the library, exit codes, --force."""

import numpy as np

from terragp.cli import main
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

    def fake(out_dir, quick=False, seed=0, force=False):
        calls.update(out=out_dir, quick=quick, seed=seed, force=force)
        return {"dynamic_gp": {"mse_v": 0.1}}

    monkeypatch.setattr("terragp.evaluation.motion_experiment.reproduce_motion", fake)
    rc = main(["motion", "reproduce", "--quick", "--seed", "7", "--out", str(tmp_path), "--force"])
    assert rc == 0
    assert calls == {"out": str(tmp_path), "quick": True, "seed": 7, "force": True}
    assert 'dynamic_gp: {"mse_v": 0.1}' in capsys.readouterr().out


def test_real_data_commands_fail_cleanly(tmp_path, capsys):
    assert main(["motion", "evaluate-borealtc", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["motion", "evaluate-drive", str(tmp_path / "nope"), "--out", str(tmp_path / "o2")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_motion_without_subcommand_prints_help(capsys):
    assert main(["motion"]) == 2
    assert "reproduce" in capsys.readouterr().out
    assert np is not None
