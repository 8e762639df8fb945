"""Velocity models and open-loop trajectories on the DRIVE Warthog runs (seed 001 on real data).

:func:`evaluate_drive` writes ``report.md`` (:func:`write_drive_report`) and ``metrics.json``
into an output folder and returns the metrics as a dict.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from terragp._outdir import prepare_output_dir
from terragp._progress import progress, stage
from terragp._rng import RNGLike, as_generator, base_seed
from terragp.errors import InputError, LogReadError
from terragp.evaluation import regression as R
from terragp.evaluation.motion_protocol import single_blas_thread, velocity_metrics
from terragp.evaluation.motion_report import _write_text, fmt, model_rows, write_metrics
from terragp.logs import DriveLog
from terragp.motion.dataset import VelocityDataset, drive_dataset
from terragp.motion.pipeline import Trajectory, predict_fixed
from terragp.motion.velocity import GPVelocityModel, KinematicVelocityModel, fit_terrain_models

__all__ = ["evaluate_drive", "steady_state_summary", "write_drive_report"]


@single_blas_thread
def evaluate_drive(data_dir: str | Path, out_dir: str | Path, force: bool = False,
                   random_state: RNGLike = 0, every: int = 6, n_max: int = 1500,
                   test_grass_runs: int = 2, asphalt_train_fraction: float = 0.6,
                   quick: bool = False) -> dict:
    """Velocity models and open-loop trajectories on the DRIVE Warthog runs.

    ``v`` and ``omega`` come from the lidar-ICP ground-truth poses (interval averages at the
    command rate, 20 Hz / ``every``; the default 3.3 Hz is the paper's command rate). Only the
    commanded parts of the runs are used (:func:`terragp.io.drive.commanded_segments`: the
    operator's joystick commands are not logged), each predicted open loop from a standstill.
    Per-terrain GP models (asphalt, grass), an averaged GP model (both terrains equally) and the
    command-only kinematic baseline predict held-out drives open loop from their commands.
    Grass: ``test_grass_runs`` whole runs held out; asphalt (a single run): its last
    ``1 - asphalt_train_fraction`` is held out. ``terrain_aware`` applies the model of the run's
    known terrain (DRIVE has no 100 Hz IMU for vibration classification).

    ``random_state`` (an int, a numpy Generator or None; :func:`terragp._rng.base_seed`)
    chooses the held-out grass runs and seeds the GP fits; ``quick`` caps ``n_max`` at 300.

    Returns
    -------
    dict
        Per model (``terrain_aware``, ``averaged``, ``asphalt``, ``grass``, ``kinematic``):
        ``mse_v``, ``smse_v``, ``mse_omega``, ``smse_omega``, ``msde_10``.
    """
    from terragp.evaluation import motion_plots as Pl
    from terragp.io.drive import (
        commanded_segments,
        crop_drive,
        list_drive_runs,
        load_drive_run,
        load_drive_steady_state,
    )

    paths = list_drive_runs(data_dir)
    ss_path = Path(data_dir) / "steady_state_all_terrain.csv.gz"
    if not ss_path.is_file():
        raise LogReadError(f"{ss_path} is missing: the DRIVE folder needs the steady-state table")
    out = prepare_output_dir(out_dir, force=force)
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    if quick:
        n_max = min(n_max, 300)
    with stage("load DRIVE runs", timings):
        logs = {p.name.split(".")[0]: load_drive_run(p) for p in paths}
    terr_of = {k: str(v.meta["terrain"]) for k, v in logs.items()}
    grass = sorted(k for k, t in terr_of.items() if t == "grass")
    asphalt = sorted(k for k, t in terr_of.items() if t == "asphalt")
    if not grass or not asphalt:
        raise InputError(f"DRIVE evaluation needs asphalt and grass runs, found "
                         f"{sorted(terr_of.values())}")
    seed = base_seed(random_state)
    gen = as_generator(seed)
    g_test = sorted(gen.choice(grass, min(test_grass_runs, len(grass) - 1), replace=False).tolist())
    segs = {k: commanded_segments(v) for k, v in logs.items()}
    train: dict[str, list[VelocityDataset]] = {"asphalt": [], "grass": []}
    tests: list[tuple[str, str, DriveLog, VelocityDataset]] = []
    for k in grass:
        for i, sg in enumerate(segs[k]):
            ds = drive_dataset(sg, every=every)
            if k in g_test:
                tests.append((f"{k} #{i}", "grass", sg, ds))
            else:
                train["grass"].append(ds)
    for k in asphalt:
        parts = segs[k]
        if len(asphalt) > 1:
            train["asphalt"] += [drive_dataset(sg, every=every) for sg in parts]
            continue
        # a single asphalt run: its commanded time split into a first part for training and
        # the rest held out
        durs = np.array([(sg.commands.stamp_ns[-1] - sg.commands.stamp_ns[0]) for sg in parts])
        budget = asphalt_train_fraction * durs.sum()
        used = 0
        for i, sg in enumerate(parts):
            t = sg.commands.stamp_ns
            if used + durs[i] <= budget:
                train["asphalt"].append(drive_dataset(sg, every=every))
            elif used >= budget:
                tests.append((f"{k} #{i}", "asphalt", sg, drive_dataset(sg, every=every)))
            else:
                cut = int(t[0] + (budget - used))
                a, b = crop_drive(sg, None, cut), crop_drive(sg, cut, None)
                train["asphalt"].append(drive_dataset(a, every=every))
                tests.append((f"{k} #{i} (last part)", "asphalt", b, drive_dataset(b, every=every)))
            used += durs[i]
    per_terrain = {t: (np.vstack([d.X for d in v]), np.vstack([d.Y for d in v]))
                   for t, v in train.items()}
    with stage("fit GP velocity models", timings):
        models = fit_terrain_models(per_terrain, kind="gp", n_max=n_max, random_state=seed)
        share = n_max // 2
        rs = as_generator(seed + 1)
        Xa, Ya = [], []
        for X, Y in per_terrain.values():
            i = rs.choice(X.shape[0], min(share, X.shape[0]), replace=False)
            Xa.append(X[i])
            Ya.append(Y[i])
        averaged = GPVelocityModel("averaged", n_max=n_max, random_state=seed + 2).fit(
            np.vstack(Xa), np.vstack(Ya))
    track_width_m = next(iter(logs.values())).track_width_m
    kin = KinematicVelocityModel(track_width_m)
    results: dict[str, list[tuple[VelocityDataset, Trajectory]]] = {
        m: [] for m in ("terrain_aware", "averaged", "asphalt", "grass", "kinematic")}
    n_oor = 0
    with stage("open-loop prediction of the held-out drives", timings):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for _, terr, _, ds in progress(tests, "DRIVE test runs"):
                results["terrain_aware"].append((ds, predict_fixed(models[terr], ds)))
                results["averaged"].append((ds, predict_fixed(averaged, ds)))
                for terrain in ("asphalt", "grass"):
                    results[terrain].append((ds, predict_fixed(models[terrain], ds)))
                results["kinematic"].append((ds, predict_fixed(kin, ds, use_ukf=False)))
        n_oor = sum(1 for w in caught if "training range" in str(w.message))
    metrics: dict = {}
    per_run: dict = {}
    for m, pairs in results.items():
        Yt = np.vstack([d.Y for d, _ in pairs])
        vp = np.concatenate([tr.v for _, tr in pairs])
        wp = np.concatenate([tr.omega for _, tr in pairs])
        seg = np.concatenate([R.segment_end_errors(d.pose_xyt, tr.mean[:, :3], 10)
                              for d, tr in pairs])
        metrics[m] = {"mse_v": R.mse(Yt[:, 0], vp), "smse_v": R.smse(Yt[:, 0], vp),
                      "mse_omega": R.mse(Yt[:, 1], wp), "smse_omega": R.smse(Yt[:, 1], wp),
                      "msde_10": float(np.mean(seg))}
        per_run[m] = [velocity_metrics(d, tr) for d, tr in pairs]
    clean = write_metrics(out, metrics)
    with stage("steady-state table", timings):
        ss = load_drive_steady_state(ss_path)
        ss_lines = steady_state_summary(ss)
    total = time.perf_counter() - t_start
    figs = []
    for i, (name, terr, _, ds) in enumerate(tests):
        f = f"trajectories_{i}.png"
        Pl.plot_trajectories(out / f, ds.pose_xyt[:, :2],
                             {m: results[m][i][1].mean[:, :2] for m in results},
                             title=f"{name} ({terr}), open loop from commands")
        figs.append((name, f))
    write_drive_report(
        out, metrics, per_run, [(name, terr) for name, terr, _, _ in tests], ss_lines, figs,
        timings, total, data_dir=data_dir, every=every,
        grass_train=[k for k in grass if k not in g_test], grass_test=g_test,
        asphalt_train_fraction=asphalt_train_fraction,
        train_cases={t: sum(d.X.shape[0] for d in v) for t, v in train.items()}, n_max=n_max,
        n_oor=n_oor)
    return clean


def write_drive_report(
        out: Path, metrics: Mapping[str, Mapping[str, float]],
        per_run: Mapping[str, Sequence[Mapping[str, float]]],
        held_out: Sequence[tuple[str, str]], ss_lines: Sequence[str],
        figures: Sequence[tuple[str, str]], timings: Mapping[str, float], total: float, *,
        data_dir: str | Path, every: int, grass_train: Sequence[str],
        grass_test: Sequence[str], asphalt_train_fraction: float,
        train_cases: Mapping[str, int], n_max: int, n_oor: int) -> None:
    """``out/report.md`` of the DRIVE evaluation (pooled and per held-out drive tables, the
    steady-state check, the trajectory figures)."""
    dt = 0.05 * every
    lines = [
        "# DRIVE: velocity models and open-loop position prediction (real data)",
        "",
        "Data: the DRIVE project of norlab-ulaval (BSD-3-Clause), Clearpath Warthog, commands and "
        f"lidar-ICP poses at 20 Hz. Read from `{data_dir}`.",
        "",
        f"- commands and ground truth at {1 / dt:.1f} Hz (every {every}th 20 Hz sample); v and "
        "omega are interval averages from the ICP poses",
        f"- grass: training runs {grass_train}, held-out runs {grass_test}",
        f"- asphalt: a single run; the first {asphalt_train_fraction:.0%} of its commanded time "
        "for "
        "training, the rest held out",
        "- only the commanded segments of each run are used (calibration protocol, or standing "
        "with a zero command): outside them an operator moved the robot with joystick commands "
        f"that are not logged; {len(held_out)} held-out segments, "
        "training cases per terrain: "
        + ", ".join(f"{t} {n}" for t, n in train_cases.items())
        + " (a model is only as good as the commands its terrain's drives covered)",
        f"- GP models: at most {n_max} training cases each; averaged: {n_max // 2} per terrain",
        "- `terrain_aware`: the model of the run's terrain (known label: DRIVE has no 100 Hz IMU, "
        "so the vibration classifier is not part of this evaluation); `kinematic`: the commands "
        "taken as achieved velocities",
        f"- open loop from a standstill over each held-out drive; commands outside a model's "
        f"training range: {'yes, warned' if n_oor else 'none'}",
        f"- total run time {total:.1f} s",
        "",
        "## Prediction quality, all held-out drives pooled",
        "",
        "| model | | MSE | SMSE | MSDE_10 (m) |",
        "|---|---|---|---|---|",
    ]
    for m in metrics:
        lines += model_rows(m, metrics[m])[0:2]
    lines = [ln[:-2] if ln.endswith(" | |") else ln for ln in lines]
    lines += ["", "## Per held-out drive", "", "| drive | model | SMSE v | SMSE omega | MSDE_10 |",
              "|---|---|---|---|---|"]
    for i, (name, _) in enumerate(held_out):
        for m in metrics:
            r = per_run[m][i]
            lines.append(f"| {name} | {m} | {fmt(r['smse_v'], 4)} | {fmt(r['smse_omega'], 4)} | "
                         f"{fmt(r['msde_10'], 3)} |")
    lines += ["", "## Steady-state check: terrain changes the response to the same command", ""]
    lines += ss_lines
    lines += ["", "## Figures", ""]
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
