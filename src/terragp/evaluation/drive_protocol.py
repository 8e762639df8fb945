"""Velocity models and open-loop trajectories on the DRIVE Warthog runs (seed 001 on real data).

:func:`evaluate_drive` writes ``report.md`` (:func:`write_drive_report`), ``metrics.json`` and
the trajectory figures (``figures/``) into an output folder, all at once or not at all
(:func:`terragp._outdir.staged_output_dir`), and returns the metrics as a dict.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from terragp._outdir import staged_output_dir
from terragp._progress import progress, stage
from terragp._rng import RNGLike, as_generator, base_seed
from terragp.errors import InputError
from terragp.evaluation import regression as R
from terragp.evaluation.motion_protocol import single_blas_thread
from terragp.evaluation.motion_report import _write_text, fmt, write_metrics
from terragp.logs import DriveLog
from terragp.motion.dataset import VelocityDataset, drive_dataset
from terragp.motion.pipeline import Trajectory, predict_fixed
from terragp.motion.velocity import (
    MIN_CASES,
    GPVelocityModel,
    KinematicVelocityModel,
    fit_hierarchical_models,
    fit_terrain_models,
)

__all__ = ["COMMAND_RATE_HZ", "DriveSplit", "drive_split", "evaluate_drive", "steady_state_summary",
           "write_drive_report"]

#: Metrics of every model, pooled and per held-out drive (each also with ``_sd`` over repeats).
METRICS = ("mse_v", "smse_v", "mse_omega", "smse_omega", "msde_10", "msde_10s")
#: The models compared besides one per training terrain (under the terrain's name).
#: The command rate the default ``every`` aims at: seed 001's robot (about 3.3 Hz, 20 Hz / 6).
COMMAND_RATE_HZ = 20.0 / 6.0
BASE_MODELS = ("terrain_aware", "terrain_only", "averaged", "pooled", "kinematic")
_SS_NAME = "steady_state_all_terrain.csv.gz"
_OUTPUTS = ("report.md", "metrics.json", "figures")


@dataclass
class DriveSplit:
    """Training cases per terrain and the held-out drives ``(name, terrain, dataset)``."""

    train: dict[str, list[VelocityDataset]]
    tests: list[tuple[str, str, VelocityDataset]]
    held_out_runs: dict[str, list[str]] = field(default_factory=dict)
    train_runs: dict[str, list[str]] = field(default_factory=dict)
    time_split: list[str] = field(default_factory=list)


def _load_runs(root: str | Path) -> dict[str, DriveLog]:
    from terragp.io.drive import list_drive_runs, load_drive_run

    return {p.name.split(".")[0]: load_drive_run(p) for p in list_drive_runs(root)}


def drive_split(logs: Mapping[str, DriveLog], every: int = 6, test_runs: int = 2,
                train_fraction: float = 0.6, random_state: RNGLike = 0,
                test_logs: Mapping[str, DriveLog] | None = None) -> DriveSplit:
    """Run-grouped training and held-out drives (only the commanded segments of each run,
    :func:`terragp.io.drive.commanded_segments`).

    Without ``test_logs``: per terrain with several runs, ``min(test_runs, runs - 1)`` whole runs
    (drawn from ``random_state``) are held out; a terrain with a single run gives the first
    ``train_fraction`` of its commanded time to training and holds out the rest. With
    ``test_logs`` every run of ``logs`` trains and every run of ``test_logs`` is held out.
    """
    from terragp.io.drive import commanded_segments, crop_drive

    if not 0 < train_fraction < 1:
        raise InputError(f"train_fraction must lie in (0, 1), got {train_fraction}")
    terr_of = {k: str(v.meta["terrain"]) for k, v in logs.items()}
    gen = as_generator(random_state)
    sp = DriveSplit(train={t: [] for t in sorted(set(terr_of.values()))}, tests=[])

    def segs(log: DriveLog) -> list[DriveLog]:
        return commanded_segments(log)

    if test_logs is not None:
        for k in sorted(logs):
            sp.train[terr_of[k]] += [drive_dataset(s, every=every) for s in segs(logs[k])]
            sp.train_runs.setdefault(terr_of[k], []).append(k)
        for k in sorted(test_logs):
            t = str(test_logs[k].meta["terrain"])
            sp.tests += [(f"{k} #{i}", t, drive_dataset(s, every=every))
                         for i, s in enumerate(segs(test_logs[k]))]
            sp.held_out_runs.setdefault(t, []).append(k)
        return sp
    for terrain in sorted(set(terr_of.values())):
        runs = sorted(k for k, t in terr_of.items() if t == terrain)
        if len(runs) > 1:
            held = sorted(gen.choice(runs, min(test_runs, len(runs) - 1), replace=False).tolist())
            sp.held_out_runs[terrain] = held
            sp.train_runs[terrain] = [k for k in runs if k not in held]
            for k in runs:
                for i, s in enumerate(segs(logs[k])):
                    ds = drive_dataset(s, every=every)
                    if k in held:
                        sp.tests.append((f"{k} #{i}", terrain, ds))
                    else:
                        sp.train[terrain].append(ds)
            continue
        # a single run: its commanded time split into a first part for training and the rest
        k = runs[0]
        sp.time_split.append(k)
        parts = segs(logs[k])
        durs = np.array([(s.commands.stamp_ns[-1] - s.commands.stamp_ns[0]) for s in parts])
        budget = train_fraction * durs.sum()
        used = 0
        for i, s in enumerate(parts):
            if used + durs[i] <= budget:
                sp.train[terrain].append(drive_dataset(s, every=every))
            elif used >= budget:
                sp.tests.append((f"{k} #{i}", terrain, drive_dataset(s, every=every)))
            else:
                t0 = s.commands.stamp_ns[0]
                cut = int(t0 + (budget - used))
                a, b = crop_drive(s, None, cut), crop_drive(s, cut, None)
                sp.train[terrain].append(drive_dataset(a, every=every))
                sp.tests.append((f"{k} #{i} (last part)", terrain, drive_dataset(b, every=every)))
            used += durs[i]
    return sp


def _stack(parts: Sequence[VelocityDataset]) -> tuple[np.ndarray, np.ndarray]:
    if not parts:
        return np.empty((0, 6)), np.empty((0, 2))
    return np.vstack([d.X for d in parts]), np.vstack([d.Y for d in parts])


def _fit_models(per_terrain: dict[str, tuple[np.ndarray, np.ndarray]], seed: int, n_max: int,
                n_hyper: int, n_restarts: int, kernel: str, n_inducing: int | None = None
                ) -> tuple[dict[str, dict], dict[str, Any]]:
    """Every compared model of one training seed: the terrain-aware ones (``{model: {terrain:
    velocity model}}``) and those applied to every drive (``{model: velocity model}``)."""
    enough = {t: d for t, d in per_terrain.items() if d[0].shape[0] >= MIN_CASES}
    kw: dict[str, Any] = {"n_max": n_max, "n_hyper": n_hyper, "n_restarts": n_restarts,
                          "kernel": kernel, "n_inducing": n_inducing}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the protocol reports small terrains
        pooled, hier = fit_hierarchical_models(per_terrain, random_state=seed, **kw)
    only = fit_terrain_models(enough, kind="gp", random_state=seed + 1, **kw) if enough else {}
    share = n_max // max(len(enough), 1)
    rs = as_generator(seed + 2)
    Xa, Ya = [], []
    for X, Y in enough.values():
        i = rs.choice(X.shape[0], min(share, X.shape[0]), replace=False)
        Xa.append(X[i])
        Ya.append(Y[i])
    averaged = (GPVelocityModel("averaged", random_state=seed + 3, **kw).fit(np.vstack(Xa),
                                                                              np.vstack(Ya))
                if enough else pooled)
    aware: dict[str, dict] = {"terrain_aware": dict(hier), "terrain_only": {t: only.get(t, pooled)
                                                           for t in per_terrain}}
    fixed: dict[str, Any] = {"averaged": averaged, "pooled": pooled}
    for t, m in only.items():
        fixed[t if t not in (*BASE_MODELS, "n_repeats", "per_run") else f"terrain_{t}"] = m
    return aware, fixed


def _scores(pairs: Sequence[tuple[VelocityDataset, Trajectory]], seg10s: int) -> dict[str, float]:
    """The metrics of predicted trajectories, pooled over drives (MSDE: over all segments)."""
    Yt = np.vstack([d.Y for d, _ in pairs])
    vp = np.concatenate([tr.v for _, tr in pairs])
    wp = np.concatenate([tr.omega for _, tr in pairs])

    def seg(n: int) -> float:
        errs = [R.segment_end_errors(d.pose_xyt, tr.mean[:, :3], n) for d, tr in pairs
                if d.pose_xyt.shape[0] >= n]
        return float(np.mean(np.concatenate(errs))) if errs else float("nan")

    return {"mse_v": R.mse(Yt[:, 0], vp), "smse_v": R.smse(Yt[:, 0], vp),
            "mse_omega": R.mse(Yt[:, 1], wp), "smse_omega": R.smse(Yt[:, 1], wp),
            "msde_10": seg(10), "msde_10s": seg(seg10s)}


def _mean_sd(per_repeat: Sequence[Mapping[str, float]]) -> dict[str, float]:
    out: dict[str, float] = {}
    for k in METRICS:
        out[k], out[f"{k}_sd"] = R.mean_sd([r[k] for r in per_repeat])
    return out


@single_blas_thread
def evaluate_drive(data_dir: str | Path, out_dir: str | Path, force: bool = False,
                   random_state: RNGLike = 0, every: int | None = None, n_max: int = 1500,
                   test_runs: int = 2, train_fraction: float = 0.6, quick: bool = False,
                   repeats: int = 5, test_dir: str | Path | None = None, n_hyper: int = 500,
                   n_restarts: int = 2, kernel: str = "linear",
                   n_inducing: int | None = None) -> dict:
    """Velocity models and open-loop trajectories on the DRIVE Warthog runs.

    ``v`` and ``omega`` come from the lidar-ICP ground-truth poses (interval averages at the
    command rate: the log rate, measured from the stamps (the published runs: 20 Hz), over
    ``every``; by default ``every`` keeps the command rate nearest the paper's 3.3 Hz,
    :data:`COMMAND_RATE_HZ`, so a log at another rate gives the same command period). Only the
    commanded parts of the runs are used (:func:`terragp.io.drive.commanded_segments`: the
    operator's joystick commands are not logged), each predicted open loop from a standstill.
    The split is :func:`drive_split` (run-grouped; with ``test_dir``: train on ``data_dir``,
    score the runs of ``test_dir``). Models compared, each fitted ``repeats`` times with
    different training seeds (the split stays): ``terrain_aware`` (the run's known terrain's
    hierarchical model, a residual GP over the pooled one,
    :func:`terragp.motion.velocity.fit_hierarchical_models`; DRIVE has no 100 Hz IMU for
    vibration classification), ``terrain_only`` (an independent GP per terrain, seed 001's
    model), ``averaged`` (one GP on an equal share of every terrain), ``pooled`` (one GP on all
    cases), one model per training terrain applied everywhere, and ``kinematic`` (the commands
    taken as achieved). A held-out terrain without training runs gets the pooled model (a
    warning says so). All GPs use the same covariance (``kernel``: ``"linear"``, Bayesian linear
    regression, or ``"se"``, seed 001's squared exponential; see
    :class:`terragp.motion.velocity.GPVelocityModel`) and hyperparameter search (``n_hyper``
    cases, ``1 + n_restarts`` starts); ``n_inducing`` makes every GP sparse with that many
    inducing inputs (:class:`~terragp.motion.velocity.GPVelocityModel`; None: exact).

    ``random_state`` (an int, a numpy Generator or None; :func:`terragp._rng.base_seed`)
    chooses the held-out runs and the training seeds; ``quick`` caps ``n_max`` at 300 and
    ``n_hyper`` at 150.

    Returns
    -------
    dict
        Per model: ``mse_v``, ``smse_v``, ``mse_omega``, ``smse_omega``, ``msde_10`` (MSDE of
        10-position segments, the paper's), ``msde_10s`` (segments of 10 s), each the mean
        over the repeats and with ``_sd`` the standard deviation, and ``msde_10_per_seed`` (for
        paired comparisons); ``n_repeats``; ``per_run`` (the same per held-out drive and model,
        without the per-seed list).

    Raises
    ------
    LogReadError
        A folder without DRIVE runs, a run that cannot be read.
    InputError
        ``repeats`` < 1, no training cases, no held-out drive.
    """
    from terragp.io.drive import load_drive_steady_state

    if int(repeats) < 1:
        raise InputError(f"repeats must be at least 1, got {repeats}")
    if kernel not in ("linear", "se"):
        raise InputError(f"unknown velocity kernel {kernel!r}; use 'linear' or 'se'")
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    if quick:
        n_max, n_hyper = min(n_max, 300), min(n_hyper, 150)
    with stage("load DRIVE runs", timings):
        logs = _load_runs(data_dir)
        test_logs = _load_runs(test_dir) if test_dir is not None else None
    seed = base_seed(random_state)
    rates = [float(lg.meta["rate_hz"]) for lg in
             [*logs.values(), *(test_logs.values() if test_logs else [])]]
    rate_hz = float(np.median(rates))
    if every is None:
        every = max(1, int(round(rate_hz / COMMAND_RATE_HZ)))
    if int(every) < 1:
        raise InputError(f"every must be at least 1, got {every}")
    sp = drive_split(logs, every=every, test_runs=test_runs, train_fraction=train_fraction,
                     random_state=seed, test_logs=test_logs)
    if not sp.tests:
        raise InputError(f"no held-out drive with commanded segments in "
                         f"{test_dir if test_dir is not None else data_dir}")
    per_terrain = {t: _stack(v) for t, v in sp.train.items()}
    if sum(X.shape[0] for X, _ in per_terrain.values()) < MIN_CASES:
        raise InputError(f"{data_dir}: the training runs hold fewer than {MIN_CASES} commanded "
                         "cases")
    notes = []
    for t in sorted({t for _, t, _ in sp.tests}):
        n = per_terrain.get(t, (np.empty((0, 6)),))[0].shape[0]
        if n < MIN_CASES:
            msg = (f"terrain {t!r} has {n} training cases (fewer than {MIN_CASES}): its drives "
                   "are predicted with the pooled model of all terrains")
            warnings.warn(msg, UserWarning, stacklevel=2)
            notes.append(msg)
    dt = every / rate_hz
    seg10s = int(round(10.0 / dt)) + 1  # positions spanning 10 s
    fit_seeds = as_generator(seed + 1).integers(2**31, size=int(repeats))
    track_width_m = next(iter(logs.values())).track_width_m
    kin = KinematicVelocityModel(track_width_m)
    pooled_runs: dict[str, list[dict]] = {}
    per_run: dict[str, dict[str, list[dict]]] = {name: {} for name, _, _ in sp.tests}
    first: dict[str, list[Trajectory]] = {}
    n_oor = 0
    for r, fs in enumerate(progress(fit_seeds.tolist(), "DRIVE training seeds")):
        with stage("fit GP velocity models", timings):
            aware, fixed = _fit_models(per_terrain, int(fs), n_max, n_hyper, n_restarts, kernel,
                                       n_inducing)
        with stage("open-loop prediction of the held-out drives", timings), \
                warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            trajs: dict[str, list[Trajectory]] = {m: [] for m in [*aware, *fixed, "kinematic"]}
            for _, terr, ds in sp.tests:
                for m, by_t in aware.items():
                    trajs[m].append(predict_fixed(by_t.get(terr, fixed["pooled"]), ds))
                for m, model in fixed.items():
                    trajs[m].append(predict_fixed(model, ds))
                trajs["kinematic"].append(predict_fixed(kin, ds, use_ukf=False))
            n_oor += sum(1 for w in caught if "training range" in str(w.message))
        for m, tr in trajs.items():
            pairs = list(zip([ds for _, _, ds in sp.tests], tr, strict=True))
            pooled_runs.setdefault(m, []).append(_scores(pairs, seg10s))
            for (name, _, _), pair in zip(sp.tests, pairs, strict=True):
                per_run[name].setdefault(m, []).append(_scores([pair], seg10s))
        if r == 0:
            first = trajs
    order = [m for m in (*BASE_MODELS, *sorted(pooled_runs)) if m in pooled_runs]
    order = list(dict.fromkeys(order))
    metrics: dict = {m: {**_mean_sd(pooled_runs[m]),
                         "msde_10_per_seed": [r["msde_10"] for r in pooled_runs[m]]}
                     for m in order}
    metrics["n_repeats"] = int(repeats)
    metrics["per_run"] = {name: {m: _mean_sd(v[m]) for m in order} for name, v in per_run.items()}
    ss_path = Path(data_dir) / _SS_NAME
    with stage("steady-state table", timings):
        ss_lines = (steady_state_summary(load_drive_steady_state(ss_path)) if ss_path.is_file()
                    else [f"The steady-state table ({_SS_NAME}) is missing from `{data_dir}`: "
                          "no steady-state check."])
    from terragp.evaluation import motion_plots as Pl

    with staged_output_dir(out_dir, _OUTPUTS, force=force, what="a DRIVE report") as out:
        clean = write_metrics(out, metrics)
        (out / "figures").mkdir()
        figs = []
        for i, (name, terr, ds) in enumerate(sp.tests):
            f = f"figures/trajectories_{i}.png"
            Pl.plot_trajectories(out / f, ds.pose_xyt[:, :2],
                                 {m: first[m][i].mean[:, :2] for m in order},
                                 title=f"{name} ({terr}), open loop from commands")
            figs.append((name, f))
        write_drive_report(
            out, clean, [(name, terr) for name, terr, _ in sp.tests], ss_lines, figs, timings,
            time.perf_counter() - t_start, data_dir=data_dir, test_dir=test_dir, every=every,
            split=sp, train_cases={t: int(X.shape[0]) for t, (X, _) in per_terrain.items()},
            n_max=n_max, n_hyper=n_hyper, n_restarts=n_restarts, n_oor=n_oor, notes=notes,
            kernel=kernel, rate_hz=rate_hz,
            seg10s=seg10s, train_fraction=train_fraction)
    return clean


def _pm(m: Mapping[str, float | None], key: str, nd: int = 3) -> str:
    return f"{fmt(m.get(key), nd)} +- {fmt(m.get(f'{key}_sd'), nd)}"


def write_drive_report(
        out: Path, metrics: Mapping, held_out: Sequence[tuple[str, str]],
        ss_lines: Sequence[str], figures: Sequence[tuple[str, str]],
        timings: Mapping[str, float], total: float, *, data_dir: str | Path,
        test_dir: str | Path | None, every: int, split: DriveSplit,
        train_cases: Mapping[str, int], n_max: int, n_hyper: int, n_restarts: int, n_oor: int,
        notes: Sequence[str], seg10s: int, train_fraction: float, kernel: str = "linear",
        rate_hz: float = 20.0) -> None:
    """``out/report.md`` of the DRIVE evaluation (pooled and per held-out drive tables, mean +-
    sd over the training seeds, the steady-state check, the trajectory figures)."""
    dt = every / rate_hz
    models = [m for m in metrics if m not in ("n_repeats", "per_run")]
    n_rep = metrics["n_repeats"]
    lines = [
        "# DRIVE: velocity models and open-loop position prediction (real data)",
        "",
        "Data: the DRIVE project of norlab-ulaval (BSD-3-Clause), Clearpath Warthog, commands and "
        f"lidar-ICP poses at {rate_hz:.1f} Hz (measured). Training runs from `{data_dir}`"
        + (f", held-out runs from `{test_dir}`." if test_dir is not None else "."),
        "",
        f"- commands and ground truth at {1 / dt:.1f} Hz (one sample in {every} of the "
        f"{rate_hz:.1f} Hz log); v and omega are interval averages from the ICP poses",
    ]
    for t in sorted(set(split.train_runs) | set(split.held_out_runs)):
        lines.append(f"- {t}: training runs {split.train_runs.get(t, [])}, held-out runs "
                     f"{split.held_out_runs.get(t, [])}")
    for k in split.time_split:
        lines.append(f"- {k}: the only run of its terrain; the first {train_fraction:.0%} of its "
                     "commanded time for training, the rest held out")
    lines += [
        "- only the commanded segments of each run are used (calibration protocol, or standing "
        "with a zero command): outside them an operator moved the robot with joystick commands "
        f"that are not logged; {len(held_out)} held-out segments; training cases per terrain: "
        + ", ".join(f"{t} {n}" for t, n in train_cases.items()),
        f"- every GP: kernel `{kernel}`, at most {n_max} training cases, hyperparameters "
        "maximising the LML on "
        f"{n_hyper} of them from {1 + n_restarts} starts; `averaged`: an equal share per "
        "terrain; `pooled`: all cases",
        "- `terrain_aware`: the run's terrain's hierarchical model (a residual GP over the pooled "
        "model: where its terrain's data say nothing it predicts what the pooled model does); "
        "`terrain_only`: an independent GP per terrain (seed 001's model, this evaluation's "
        "`terrain_aware` before issue 9); a terrain's name: its `terrain_only` model on every "
        "drive; `kinematic`: the commands taken as achieved velocities (the terrain is known: "
        "DRIVE has no 100 Hz IMU for the vibration classifier)",
        f"- every figure is the mean +- sd over {n_rep} training seed(s) (the split stays); "
        f"MSDE_10: segments of 10 positions ({9 * dt:.1f} s, the paper's); MSDE_10s: segments "
        f"of {seg10s} positions ({(seg10s - 1) * dt:.1f} s; drives shorter than that are left "
        "out of it)",
        f"- open loop from a standstill over each held-out drive; commands outside a model's "
        f"training range: {'yes, warned' if n_oor else 'none'}",
        *(f"- {n}" for n in notes),
        f"- total run time {total:.1f} s",
        "",
        "## Prediction quality, all held-out drives pooled",
        "",
        "| model | SMSE v | SMSE omega | MSDE_10 (m) | MSDE_10s (m) |",
        "|---|---|---|---|---|",
    ]
    for m in models:
        r = metrics[m]
        lines.append(f"| {m} | {_pm(r, 'smse_v')} | {_pm(r, 'smse_omega')} | "
                     f"{_pm(r, 'msde_10')} | {_pm(r, 'msde_10s')} |")
    lines += ["", "## Per held-out drive", "",
              "| drive | model | SMSE v | SMSE omega | MSDE_10 (m) | MSDE_10s (m) |",
              "|---|---|---|---|---|---|"]
    for name, terr in held_out:
        for m in models:
            r = metrics["per_run"][name][m]
            lines.append(f"| {name} ({terr}) | {m} | {_pm(r, 'smse_v')} | "
                         f"{_pm(r, 'smse_omega')} | {_pm(r, 'msde_10')} | {_pm(r, 'msde_10s')} |")
    lines += ["", "## Steady-state check: terrain changes the response to the same command", ""]
    lines += ss_lines
    lines += ["", "## Figures (first training seed)", ""]
    for name, f in figures:
        lines += [f"![{name}]({f})", ""]
    lines += ["## Run time per stage", "", "| stage | s |", "|---|---|"]
    lines += [f"| {k} | {v:.2f} |" for k, v in timings.items()]
    _write_text(out / "report.md", "\n".join(lines) + "\n")


def steady_state_summary(ss: dict[str, np.ndarray]) -> list[str]:
    """Per terrain: achieved / commanded body speed and yaw rate, and the same command cells."""
    terr = ss["terrain"]
    cx, cw = ss["cmd_body_x"], ss["cmd_body_yaw"]
    vx, vw = ss["icp_vel_x_smoothed"], ss["icp_vel_yaw_smoothed"]
    lines = ["Linear gain = median of `icp_vel_x_smoothed / cmd_body_x` over windows with "
             "|cmd_body_x| > 0.5 m/s; yaw gain likewise with |cmd_body_yaw| > 0.3 rad/s. (The "
             "source's later version swaps the ice and gravel labels: treat those two with care.)",
             "", "| terrain | windows | linear gain | yaw gain |", "|---|---|---|---|"]
    for t in sorted(set(terr.tolist())):
        m = terr == t
        ml = m & (np.abs(cx) > 0.5) & np.isfinite(vx)
        mw = m & (np.abs(cw) > 0.3) & np.isfinite(vw)
        gl = float(np.median(vx[ml] / cx[ml])) if ml.any() else float("nan")
        gw = float(np.median(vw[mw] / cw[mw])) if mw.any() else float("nan")
        lines.append(f"| {t} | {int(m.sum())} | {fmt(gl, 3)} | {fmt(gw, 3)} |")
    # same command on different terrains: cells of 0.5 m/s x 0.5 rad/s
    key = np.round(cx / 0.5).astype(int) * 1000 + np.round(cw / 0.5).astype(int)
    diffs_v, diffs_w, n_cells = [], [], 0
    for k in np.unique(key):
        m = key == k
        ts = sorted(set(terr[m].tolist()))
        if len(ts) < 2:
            continue
        mv = [np.nanmean(vx[m & (terr == t)]) for t in ts]
        mw = [np.nanmean(vw[m & (terr == t)]) for t in ts]
        diffs_v.append(np.nanmax(mv) - np.nanmin(mv))
        diffs_w.append(np.nanmax(mw) - np.nanmin(mw))
        n_cells += 1
    if n_cells:
        lines += ["", f"In {n_cells} command cells (0.5 m/s x 0.5 rad/s) driven on two or more "
                  f"terrains, the terrains' mean achieved speeds differ by a median of "
                  f"{np.median(diffs_v):.3f} m/s and their yaw rates by "
                  f"{np.median(diffs_w):.3f} rad/s "
                  "for the same command."]
    return lines
