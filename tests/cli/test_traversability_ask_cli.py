"""``terragp traversability ask``: questions for an operator on a tiny simulated log."""

from __future__ import annotations

import csv
import json

import pytest

from terragp.cli import main
from terragp.sim import ArenaConfig, DemonstrationConfig, make_arena, simulate_demonstration
from terragp.terrain import save_demonstration


@pytest.fixture(scope="module")
def model_and_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("ask")
    arena = make_arena(ArenaConfig(size_m=14.0, resolution_m=0.05, n_hills=3,
                                   hill_slope_deg=(25.0, 40.0)), random_state=7)
    log = simulate_demonstration(arena=arena,
                                 config=DemonstrationConfig(path_length_m=16.0, n_presses=2),
                                 random_state=7)
    log_file = save_demonstration(log, d / "log.npz")
    ps, model = d / "ps.npz", d / "gpc.npz"
    assert main(["traversability", "patches", "--log", str(log_file), "--out", str(ps)]) == 0
    assert main(["traversability", "train", "--patches", str(ps), "--out", str(model),
                 "--method", "gpc_gestalt", "--max-train", "200", "--n-select", "80"]) == 0
    return model, log_file


def test_ask_writes_sorted_questions_and_a_picture(model_and_log, tmp_path, capsys,
                                                   monkeypatch):
    monkeypatch.setenv("TERRAGP_NO_PROGRESS", "1")
    model, log = model_and_log
    out = tmp_path / "q"
    capsys.readouterr()
    assert main(["traversability", "ask", "--model", str(model), "--log", str(log), "--n", "7",
                 "--out", str(out), "--resolution-m", "1.0", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["n_questions"] == 7 and res["method"] == "gpc_gestalt"
    rows = list(csv.DictReader((out / "questions.csv").open()))
    assert [int(r["rank"]) for r in rows] == list(range(1, 8))
    scores = [float(r["score"]) for r in rows]
    assert scores == sorted(scores, reverse=True)
    js = json.loads((out / "questions.json").read_text())
    assert len(js["questions"]) == 7 and js["questions"][0]["score"] == pytest.approx(scores[0])
    assert (out / "questions.png").stat().st_size > 1000
    # a second run needs --force; the one-line summary without --json
    assert main(["traversability", "ask", "--model", str(model), "--log", str(log),
                 "--out", str(out), "--resolution-m", "1.0"]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["traversability", "ask", "--model", str(model), "--log", str(log), "--n", "3",
                 "--out", str(out), "--resolution-m", "1.0", "--force"]) == 0
    assert "3 questions" in capsys.readouterr().out
    assert len(list(csv.DictReader((out / "questions.csv").open()))) == 3


@pytest.mark.parametrize("bad", [["--n", "0"], ["--model", "MISSING"]])
def test_ask_refuses_bad_input_with_one_line_and_writes_nothing(model_and_log, tmp_path,
                                                                capsys, bad):
    model, log = model_and_log
    out = tmp_path / "q"
    args = {"--model": str(model), "--log": str(log), "--out": str(out), "--n": "5"}
    if bad[0] == "--model":
        bad = ["--model", str(tmp_path / "missing.npz")]
    args[bad[0]] = bad[1]
    capsys.readouterr()
    argv = ["traversability", "ask", *[v for kv in args.items() for v in kv]]
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse refuses --n 0 itself
        rc = e.code
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("terragp") and "error" in err[0]
    assert not out.exists()
