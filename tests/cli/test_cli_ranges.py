"""Bad numbers and bad configurations are refused at the edge: every numeric option of every
subcommand at 0, negative, huge, NaN and inf, and configuration files with wrong types, values
out of range, deep nesting and broken YAML. Each case ends in one line ``terragp: error: ...``
naming the limit, exit status 2, and nothing written (the working folder stays empty)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pytest

from terragp.cli import build_parser, main
from terragp.cli._args import Range
from terragp.config import LIMITS, MAX_CONFIG_BYTES, MAX_CONFIG_DEPTH


def _leaves(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(command words, parser) of every subcommand that runs something."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
    for action in subs:
        for name, child in action.choices.items():
            yield from _leaves(child, (*path, name))


LEAVES = list(_leaves(build_parser()))


def _numeric_options():
    for words, parser in LEAVES:
        for action in parser._actions:
            if isinstance(action.type, Range):
                yield words, action.option_strings[-1], action.type


def _bad_values(r: Range) -> list[str]:
    """0, a negative, a huge value, NaN, inf and a word; the ones the range refuses."""
    cand = ["0", "-5", "1000000000000", "nan", "inf", "-inf", "ten"]
    if r.kind is float:
        cand.append("1e300")
    out = []
    for text in cand:
        try:
            v = r.kind(text)
        except ValueError:
            out.append(text)
            continue
        inside = math.isfinite(v) and (v > r.low if r.low_open else v >= r.low) and v <= r.high
        if not inside:
            out.append(text)
    return out


CASES = [(words, flag, text) for words, flag, r in _numeric_options() for text in _bad_values(r)]


def test_every_numeric_option_has_a_range():
    """No option parses a bare int or float: each one states its limits."""
    bare = [(words, a.option_strings) for words, p in LEAVES for a in p._actions
            if a.type in (int, float)]
    assert bare == []
    flags = {(w, f) for w, f, _ in _numeric_options()}
    assert (("traversability", "map"), "--resolution-m") in flags
    assert (("traversability", "train"), "--max-train") in flags
    assert (("motion", "simulate"), "--cases") in flags
    assert (("motion", "simulate"), "--positions") in flags
    # bounded (node traversability and bag play added 40), and every subcommand is covered
    assert 60 <= len(CASES) <= 300


def _refused(argv: list[str], capsys, *needles: str) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    cap = capsys.readouterr()
    err = cap.err
    assert cap.out == ""
    assert err.startswith("terragp: error: ") and err.count("\n") == 1, err
    for needle in needles:
        assert needle in err, err
    return err


@pytest.mark.parametrize(("words", "flag", "text"), CASES,
                         ids=[f"{' '.join(w)} {f} {t}" for w, f, t in CASES])
def test_out_of_range_numbers_exit_2_with_one_line(words, flag, text, tmp_path, monkeypatch,
                                                    capsys):
    monkeypatch.chdir(tmp_path)
    r = next(a.type for w, p in LEAVES if w == words for a in p._actions
             if flag in a.option_strings)
    try:
        r.kind(text)
        needle = f"must be {r.bounds()}, got {text}"
    except ValueError:  # not a number of the option's kind at all
        needle = "must be an integer" if r.kind is int else "must be a number"
    err = _refused([*words, f"{flag}={text}", "--out", "o"], capsys, f"argument {flag}: ", needle)
    assert "--help" in err
    assert list(tmp_path.iterdir()) == []


def test_issue_reproductions(tmp_path, monkeypatch, capsys):
    """The issue's cases: each refused with its limit, nothing written."""
    monkeypatch.chdir(tmp_path)
    for argv, needle in [
        (["traversability", "map", "--model", "m", "--log", "l", "--out", "o",
          "--resolution-m", "0.001"], "--resolution-m: must be between 0.05 and 100, got 0.001"),
        (["motion", "simulate", "--out", "d.npz", "--positions", "1000000000"],
         "--positions: must be between 9 and 20000"),
        (["motion", "simulate", "--bag", "b", "--cases", "1000000000"],
         "--cases: must be between 10 and 20000"),
        (["motion", "simulate", "--bag", "b", "--cases", "0"], "--cases: must be between 10"),
        (["traversability", "train", "--patches", "p", "--out", "m", "--max-train", "0"],
         "--max-train: must be between 10 and 10000, got 0"),
        (["traversability", "train", "--patches", "p", "--out", "m", "--max-train", "-5"],
         "--max-train: must be between 10 and 10000, got -5"),
    ]:
        _refused(argv, capsys, needle)
    assert list(tmp_path.iterdir()) == []


def test_argparse_usage_errors_are_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for argv, needle in [
        (["bogus"], "invalid choice: 'bogus'"),
        (["traversability", "bogus"], "invalid choice: 'bogus'"),
        (["traversability", "train", "--out", "m"], "one of the arguments --patches --bag"),
        (["traversability", "train", "--patches", "p", "--out", "m", "--method", "svm_lidar"],
         "invalid choice: 'svm_lidar'"),
        (["traversability", "simulate", "--bag", "x", "--out", "y.npz"], "not allowed with"),
        (["motion", "predict", "--bag", "b"], "the following arguments are required"),
        (["demo", "--no-such-flag"], "unrecognized arguments: --no-such-flag"),
    ]:
        _refused(argv, capsys, needle, "--help")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------- configuration files

def _config_cases():
    cases = []
    for key, (low, high) in LIMITS.items():
        section, name = key.split(".")
        is_int = isinstance(low, int) and isinstance(high, int)
        huge = 10 ** 12 if is_int else 1e300
        vals = [huge, low - 1, "'x'", "[1, 2]"]
        if not is_int:
            vals += [".nan", ".inf"]
        for v in vals:
            if key == "camera.translation_m":
                text = f"{section}:\n  {name}: [{v}, 0, 0]\n"
                if isinstance(v, str) and v.startswith("["):
                    text = f"{section}:\n  {name}: {v}\n"
            else:
                text = f"{section}:\n  {name}: {v}\n"
            cases.append((f"{key}={v}", text, key.partition(".")[2]))
    cases += [
        ("nested", "grid: " + "[" * 100_000 + "]" * 100_000 + "\n",
         f"exceeds the limit of {MAX_CONFIG_DEPTH} levels"),
        ("nested-map", "grid:\n" + "".join("  " * i + f"k{i}:\n" for i in range(1, 40)),
         f"exceeds the limit of {MAX_CONFIG_DEPTH} levels"),
        ("unclosed", "grid: {n_cells: 5\ntopics: [\n", "not valid YAML: line 2, column"),
        ("tab", "grid:\n\tn_cells: 3\n", "not valid YAML: line 2, column 1"),
        ("bad-indent", "grid:\n  n_cells: 3\n bad: 1\n", "not valid YAML: line"),
        ("list", "- 1\n- 2\n", "must be a mapping"),
        ("big-int-float", "grid:\n  cell_size_m: " + "9" * 400 + "\n", "finite number"),
    ]
    return cases


CONFIG_CASES = _config_cases()


@pytest.mark.parametrize(("text", "needle"), [c[1:] for c in CONFIG_CASES],
                         ids=[c[0] for c in CONFIG_CASES])
def test_bad_configs_exit_2_with_one_line(text, needle, tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(text)
    before = sorted(tmp_path.iterdir())
    assert main(["config", "dump", "--config", str(cfg)]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""
    assert cap.err.startswith("terragp: error: ") and cap.err.count("\n") == 1, cap.err
    assert needle in cap.err
    assert sorted(tmp_path.iterdir()) == before and cfg.read_text() == text


def test_range_messages_state_the_limits(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("grid: {n_cells: 100000}\n")
    assert main(["config", "dump", "--config", str(cfg)]) == 2
    assert "grid.n_cells must be between 2 and 64, got 100000" in capsys.readouterr().err


def test_oversized_and_binary_configs(tmp_path, capsys):
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * MAX_CONFIG_BYTES + "\n")
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"grid:\n  n_cells: \xff\xfe\n")
    for path, needle in ((big, f"exceeds the limit of {MAX_CONFIG_BYTES} bytes"),
                         (binary, "not UTF-8 text")):
        assert main(["config", "dump", "--config", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("terragp: error: ") and err.count("\n") == 1 and needle in err


def test_a_bad_config_stops_a_bag_command_before_it_writes(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("grid:\n  n_cells: 100000\n")
    out = tmp_path / "out"
    for argv in (["traversability", "simulate", "--bag", str(out / "demo"), "--quick"],
                 ["motion", "simulate", "--bag", str(out), "--cases", "10"],
                 ["traversability", "train", "--bag", str(tmp_path / "none"), "--out",
                  str(out / "m.npz")]):
        assert main([*argv, "--config", str(cfg)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "grid.n_cells must be between 2 and 64" in err, err
    assert not out.exists()
    assert sorted(p.name for p in Path(tmp_path).iterdir()) == ["c.yaml"]
