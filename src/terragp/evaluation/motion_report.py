"""The motion experiments' reports: ``report.md`` (tables like the paper's) and ``metrics.json``.

The protocols (:mod:`~.borealtc_protocol`, :mod:`~.drive_protocol`) and the reproduction
(:mod:`terragp.evaluation.motion_reproduce`) compute; this module formats what they computed.
Both files are written whole or not at all (:func:`terragp._outdir.atomic_write`).
"""

from __future__ import annotations

import json
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from terragp._outdir import atomic_write

__all__ = [
    "fmt",
    "json_ready",
    "model_rows",
    "pct",
    "write_metrics",
    "write_reproduction_report",
]

# seed 001, Tables 1-5 (for the side-by-side columns of the report)
_PAPER_TABLE1 = {
    "field": (0.02522, 0.10588, 0.00331, 0.23605, 0.42923),
    "asphalt": (0.07032, 0.29517, 0.00533, 0.38034, 0.56363),
    "grass": (0.05161, 0.21662, 0.00365, 0.26041, 0.51907),
    "averaged": (0.06203, 0.26038, 0.00377, 0.26929, 0.45478),
    "dynamic_gp": (0.01181, 0.04956, 0.00279, 0.19917, 0.31407),
    "dynamic_svm_knn": (0.01923, 0.08073, 0.00464, 0.33089, 0.30336),
}


def fmt(x: float | None, nd: int = 5) -> str:
    """``x`` with ``nd`` decimals; ``n/a`` for None, NaN or inf."""
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def pct(x: float | None) -> str:
    """``x`` as a percentage with two decimals; ``n/a`` for None, NaN or inf."""
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.2f}%"


def json_ready(d: Any) -> Any:
    """``d`` as JSON values: numpy scalars and arrays as numbers and lists, NaN and inf as None;
    dict keys starting with ``_`` (report-only entries) are left out."""
    if isinstance(d, dict):
        return {str(k): json_ready(v) for k, v in d.items() if not str(k).startswith("_")}
    if isinstance(d, (list, tuple)):
        return [json_ready(v) for v in d]
    if isinstance(d, np.ndarray):
        return json_ready(d.tolist())
    if isinstance(d, (np.floating, float)):
        return None if not np.isfinite(d) else float(d)
    if isinstance(d, np.integer):
        return int(d)
    return d


def _write_text(path: Path, text: str) -> None:
    with atomic_write(path) as tmp:
        tmp.write_text(text)


def write_metrics(out: Path, metrics: Mapping[str, Any]) -> dict:
    """Write ``out/metrics.json`` (:func:`json_ready` of ``metrics``) and return what it holds."""
    clean = json_ready(dict(metrics))
    _write_text(out / "metrics.json", json.dumps(clean, indent=2) + "\n")
    return clean


def model_rows(name: str, m: Mapping[str, float], paper: Sequence[float] | None = None
               ) -> list[str]:
    """Two table rows (v, omega) of a velocity model's MSE, SMSE, MSDE_10 (and the paper's)."""
    rows = [f"| {name} | v | {fmt(m['mse_v'])} | {fmt(m['smse_v'])} | {fmt(m['msde_10'])} |"
            + (f" {paper[0]:.5f} / {paper[1]:.5f} / {paper[4]:.5f} |" if paper else " |"),
            f"| | omega | {fmt(m['mse_omega'])} | {fmt(m['smse_omega'])} | |"
            + (f" {paper[2]:.5f} / {paper[3]:.5f} |" if paper else " |")]
    return rows


def write_reproduction_report(
        out: Path, metrics: Mapping[str, Any], kin_m: Mapping[str, float],
        cls_gp: Mapping[str, Any], cls_svm: Mapping[str, Any], timings: Mapping[str, float],
        total: float, *, quick: bool, seed: int, n_cases: int, n_clf: int,
        n_test_positions: int, test_duration_s: float, classifier_kernel: str,
        classes: Sequence[str], confusion: list | None,
        velocity_kernels: Mapping[str, tuple[str, str]], figs: Mapping[str, str],
        n_warn: int) -> None:
    """``out/report.md`` of the simulated reproduction (Tables 1-5, Figs. 3-7)."""
    lines = [
        "# Terrain-aware motion prediction (Brunner et al.): reproduction on simulated drives",
        "",
        "**Simulated data.** Everything below comes from terragp's built-in drive simulator "
        "(`terragp.sim.drives`: a Longcross-like 340 kg differential drive, ISO 8608 road "
        "profiles under a quarter-car model, terrain-dependent traction, rolling resistance and "
        "drive lag). It checks that the pipeline works and behaves as the paper describes; it is "
        "not evidence about real terrain. The paper's numbers (real Longcross drives) are shown "
        "for orientation only.",
        "",
        f"- reproduce with: `terragp motion reproduce{' --quick' if quick else ''} --seed {seed}` "
        "(--seed: the random seed of this run)",
        f"- training cases per velocity model: {n_cases}; averaged model: {n_cases} in total, "
        f"{n_cases // 3} per terrain; classifier windows: at most {n_clf}",
        f"- test drive: {n_test_positions} positions ({test_duration_s:.1f} s) "
        "crossing field, grass and asphalt in equal parts, predicted open loop from a standstill",
        f"- total run time: {total:.1f} s on {platform.machine()} ({platform.python_version()})",
        f"- steps with commands outside a model's training range: {n_warn and 'warned' or 'none'}",
        "",
        "## Table 1 - prediction quality (MSE, SMSE; MSDE with segment size 10)",
        "",
        "Units: v in m/s, omega in rad/s, MSDE in m. Last column: the paper's Table 1 "
        "(MSE / SMSE / MSDE).",
        "",
        "| model | | MSE | SMSE | MSDE_10 | paper |",
        "|---|---|---|---|---|---|",
    ]
    for name in ("field", "asphalt", "grass", "averaged", "dynamic_gp"):
        lines += model_rows(name, metrics[name], _PAPER_TABLE1.get(name))
    lines += model_rows("kinematic (commands only, not in the paper)", kin_m)
    lines += [
        "",
        "## Table 2 - classification and applied models (GP approach)",
        "",
        "Classification after the 2-step Bayes filter (as in the paper's Fig. 6 and Table 2); "
        f"windows spanning a terrain transition are not scored ({cls_gp['_n_transition_windows']} "
        f"of {cls_gp['_n_windows'] + cls_gp['_n_transition_windows']}). Raw GPC accuracy before "
        f"the filter: {pct(cls_gp['_raw_accuracy'])}.",
        "",
        "| | classification | applied model | paper (classification / applied) |",
        "|---|---|---|---|",
        f"| correct terrain | {pct(cls_gp['accuracy'])} | "
        f"{pct(cls_gp['applied_model_accuracy'])} | 96.06% / 96.45% |",
    ]
    paper2 = {"field": "100.00% / 100.00%", "asphalt": "93.75% / 93.84%",
              "grass": "94.44% / 95.52%"}
    for c in ("field", "asphalt", "grass"):
        lines.append(f"| p(y={c} \\| x in {c}) | {pct(cls_gp['per_class'].get(c))} | "
                     f"{pct(cls_gp['_applied_per_class'].get(c))} | {paper2[c]} |")
    lines += [
        "",
        "## Table 3 - the two dynamic approaches",
        "",
        "| model | | MSE | SMSE | MSDE_10 | paper |",
        "|---|---|---|---|---|---|",
    ]
    lines += model_rows("GP approach", metrics["dynamic_gp"], _PAPER_TABLE1["dynamic_gp"])
    lines += model_rows("SVM approach (SVR + k-NN, no UKF)", metrics["dynamic_svm_knn"],
                  _PAPER_TABLE1["dynamic_svm_knn"])
    lines += [
        "",
        "## Tables 4 and 5 - classification and applied models of the two dynamic approaches",
        "",
        "| | SVM approach: classification | GP approach: classification | SVM approach: applied "
        "| GP approach: applied |",
        "|---|---|---|---|---|",
        f"| correct terrain | {pct(cls_svm['accuracy'])} | {pct(cls_gp['accuracy'])} | "
        f"{pct(cls_svm['applied_model_accuracy'])} | {pct(cls_gp['applied_model_accuracy'])} |",
    ]
    for c in ("field", "asphalt", "grass"):
        lines.append(f"| p(y={c} \\| x in {c}) | {pct(cls_svm['per_class'].get(c))} | "
                     f"{pct(cls_gp['per_class'].get(c))} | "
                     f"{pct(cls_svm['_applied_per_class'].get(c))} | "
                     f"{pct(cls_gp['_applied_per_class'].get(c))} |")
    lines += [
        "",
        "Paper: classification SVM 70.00% vs GP 96.06%; applied model SVM 75.26% vs GP 96.45%.",
        "",
        "## Figures",
        "",
        "Fig. 3 - trajectory with UKF error ellipses (2 sigma):",
        "",
        f"![fig3]({figs['fig3']})",
        "",
        "Fig. 4 - velocity estimates of the field, averaged and dynamic models:",
        "",
        f"![fig4]({figs['fig4']})",
        "",
        "Fig. 5 - trajectories of all models:",
        "",
        f"![fig5]({figs['fig5']})",
        "",
        "Fig. 6 / 9 - classifications and applied models over time:",
        "",
        f"![fig6]({figs['fig6']})",
        "",
        "Fig. 7 - the two dynamic approaches' velocity estimates:",
        "",
        f"![fig7]({figs['fig7']})",
        "",
        "## Models",
        "",
        f"- GP classifier kernel: `{classifier_kernel}`; held-out confusion used by the Bayes "
        f"filter (rows true, columns predicted, order {list(classes)}): `{confusion}`",
    ]
    for k, (kv, kw) in velocity_kernels.items():
        lines.append(f"- {k} velocity GPs: v `{kv}`, omega `{kw}`")
    lines += ["", "## Run time per stage", "", "| stage | s |", "|---|---|"]
    lines += _timing_rows(timings, total)
    _write_text(out / "report.md", "\n".join(lines) + "\n")


#: Labels of the parts of a stage (timings keys that start with ``_``), shown under it.
_PART_LABELS = {
    "_dynamic_gp_stream_s": "of which the GP approach (classifier, Bayes filter, GP models, UKF)",
    "_dynamic_svm_stream_s": "of which the SVM approach (k-NN, SVR)",
}


def _timing_rows(timings: Mapping[str, float], total: float) -> list[str]:
    """Table rows: each stage, the parts of a stage (``_`` keys) under the stage they belong to
    (the next stage in order), and the total."""
    rows, parts = [], []
    for k, v in timings.items():
        if k.startswith("_"):
            label = _PART_LABELS.get(k, "of which " + k.strip("_").removesuffix("_s")
                                     .replace("_", " "))
            parts.append(f"| &nbsp;&nbsp;{label} | {v:.2f} |")
            continue
        rows += [f"| {k} | {v:.2f} |", *parts]
        parts = []
    return [*rows, *parts, f"| **total** | {total:.2f} |"]
