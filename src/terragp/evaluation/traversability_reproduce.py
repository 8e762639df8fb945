"""Seed 000's reproduction and the stages of ``terragp traversability`` that score or draw.

:func:`reproduce_traversability` runs the experiment end to end on a simulated demonstration:
simulate (:func:`terragp.sim.simulate_demonstration`), build the labelled patches with the
simulator's ground truth (:func:`terragp.terrain.build_patch_set` with
:func:`terragp.sim.arena_from_log`), run the 10-fold protocol
(:mod:`terragp.evaluation.traversability_protocol`), train every method's map model
(:func:`terragp.terrain.training.fit_traversability`, the median fold hyperparameters) and score
each map against the arena's ground truth brought into the map's odometry frame
(:mod:`terragp.evaluation.traversability_mapscore`; ``metrics.json`` key
``map.per_method.<method>``), recommend one on the protocol's out-of-fold predictions (never the
ground truth; its scores at the top level of ``map``), then write ``metrics.json``, the figures
(:mod:`terragp.evaluation.traversability_plots`) and ``report.md``
(:mod:`terragp.evaluation.traversability_report`).

The stage functions serve the CLI on a user's own files: :func:`build_patches` (``patches``),
:func:`evaluate_model` (``evaluate``), :func:`draw_map` (``map --log``). Training is
:mod:`terragp.terrain.training` (``train --patches``), simulation :mod:`terragp.sim.arena_bag`
(``simulate``).
"""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from terragp._outdir import atomic_write, check_output_file, prepare_output_dir
from terragp._progress import in_chunks, stage
from terragp._scheduler import check_scheduler
from terragp._threads import limit_blas_threads
from terragp.errors import InputError
from terragp.evaluation import traversability_plots as plots
from terragp.evaluation.classification import classification_summary
from terragp.evaluation.traversability_ask import ask_for_help_experiment, ask_for_help_figure
from terragp.evaluation.traversability_mapscore import (
    FRAMES,
    RECOMMEND_CRITERION,
    ground_truth_map,
    label_evidence,
    map_scores,
    recommend_method,
)
from terragp.evaluation.traversability_protocol import (
    ExperimentConfig,
    cross_validate,
    median_hyperparameters,
    patch_set_summary,
    summarize_folds,
    summarize_lml,
)
from terragp.evaluation.traversability_report import write_report
from terragp.logs import DemonstrationLog
from terragp.sim import Arena, arena_from_log, simulate_demonstration
from terragp.terrain.classifiers import DEFAULT_ROBUST_EPSILON, REPRESENTATION, with_inducing
from terragp.terrain.logfile import load_demonstration
from terragp.terrain.maps import (
    MAP_CHUNK_CELLS,
    MapPatches,
    TraversabilityMap,
    map_demonstration,
    map_patches,
    map_patches_by_visit,
    traversability_map,
)
from terragp.terrain.model import TraversabilityModel, load_traversability_model
from terragp.terrain.patches import PatchSet, build_patch_set, global_points, placed_clouds
from terragp.terrain.training import fit_traversability

__all__ = ["build_patches", "draw_map", "evaluate_model", "reproduce_traversability"]


def build_patches(log_path: str | Path, out_path: str | Path, force: bool = False) -> dict:
    """Build the labelled patch set of a log file and write it (``.npz``).

    A simulated log (one whose ``meta`` names its arena) gets the simulator's ground truth of
    every patch (:func:`terragp.sim.arena_from_log`); a real log gets none (-1).

    Returns
    -------
    dict
        ``n_patches``, ``n_untraversable``, ``frames_per_s``, the counts and ``path``.
    """
    check_output_file(out_path, force)
    log = load_demonstration(log_path)
    ps = build_patch_set(log, arena=arena_from_log(log))
    ps.save(out_path, force=True)
    return {"n_patches": len(ps), "n_untraversable": int(ps.untraversable.sum()),
            "frames_per_s": ps.meta["frames_per_s"], **ps.counts, "path": str(out_path)}


def _load(model: str | Path | TraversabilityModel) -> TraversabilityModel:
    return model if isinstance(model, TraversabilityModel) else load_traversability_model(model)


def _check_same_patches(tm: TraversabilityModel, ps: PatchSet, where: str) -> None:
    """The patch set must be built as the model's training patches were."""
    pc = ps.config.get("patch", {})
    ours = (pc.get("n_cells"), pc.get("cell_size_m"), pc.get("height_reference"))
    theirs = (tm.patch_config.n_cells, tm.patch_config.cell_size_m,
              tm.patch_config.height_reference)
    if pc and ours != theirs:
        raise InputError(
            f"{where} was built with {ours[0]} x {ours[0]} cells of {ours[1]} m "
            f"(height_reference {ours[2]!r}), the model with {theirs[0]} x {theirs[0]} cells of "
            f"{theirs[1]} m ({theirs[2]!r}); rebuild the patch set with the model's settings")


def evaluate_model(model_path: str | Path | TraversabilityModel,
                   patches_path: str | Path) -> dict:
    """Score a trained model on a patch set (ROC AUC, AP, MR, median entropies).

    Parameters
    ----------
    model_path : str, Path or TraversabilityModel
        A traversability model file (trained on a patch set or a bag).
    patches_path : str or Path
        A patch set built with the model's patch settings.

    Returns
    -------
    dict
        :func:`terragp.evaluation.classification_summary` plus ``predict_s`` and ``method``.

    Raises
    ------
    ModelFileError
        Not a traversability model file.
    InputError
        The patch set's grid differs from the model's.
    """
    tm = _load(model_path)
    ps = PatchSet.load(patches_path)
    _check_same_patches(tm, ps, str(patches_path))
    t0 = time.perf_counter()
    p = tm.predict_proba(ps.features(tm.representation))
    out = classification_summary(ps.y, p)
    out["predict_s"] = time.perf_counter() - t0
    out["method"] = tm.method
    return out


def draw_map(model_path: str | Path | TraversabilityModel, log_path: str | Path,
             out_png: str | Path, resolution_m: float = 0.5, force: bool = False) -> dict:
    """Draw the traversability map of a log's area with a trained model (PNG).

    Parameters
    ----------
    model_path : str, Path or TraversabilityModel
        A traversability model file (trained on a patch set or a bag).
    log_path : str or Path
        Demonstration log (``.npz``, :func:`terragp.terrain.save_demonstration`).
    out_png : str or Path
    resolution_m : float
        Map cell size (m).
    force : bool
        Overwrite ``out_png``.

    Returns
    -------
    dict
        ``path``, ``coverage`` (share of cells with a prediction), ``method``.
    """
    if not resolution_m > 0:
        raise InputError(f"resolution_m={resolution_m} must be > 0")
    check_output_file(out_png, force)
    tm = _load(model_path)
    log = load_demonstration(log_path)
    tmap = map_demonstration(log, tm, resolution_m=resolution_m)
    plots.traversability_map_figure(tmap, log, out_png, title=f"{tm.method}")
    return {"path": str(out_png), "coverage": tmap.coverage, "method": tm.method}


def reproduce_traversability(out_dir: str | Path, quick: bool = False, random_state: int = 0,
                             force: bool = False, config: ExperimentConfig | None = None,
                             scheduler: Any = None) -> dict:
    """Reproduce seed 000's experiment on a simulated demonstration; write report and figures.

    Parameters
    ----------
    out_dir : path
        Gets ``report.md``, ``metrics.json``, ``fig9a_roc.png``, ``fig9b_pr.png``,
        ``fig9c_rejection.png``, ``fig10_entropy.png``, ``map.png`` (the recommended method's
        map beside the ground truth), ``maps_per_method.png`` (every method's map) and
        ``map_reliability.png`` (every method's map against the ground truth),
        ``validation_predictions.npz`` (the protocol's out-of-fold predictions) and
        ``ask_for_help.png`` (map ROC AUC after answered and random questions;
        ``metrics.json`` key ``ask_for_help``).
    quick : bool
        A 20 m arena and a 45 m drive (about a minute end to end).
    random_state : int
        Seeds the world, the folds and the fits (``--seed``; ``seed`` in ``metrics.json``).
    force : bool
        Overwrite a folder that already holds a report.
    config : ExperimentConfig, optional
    scheduler : None, str or dask.distributed.Client
        Where the cross-validation's fits run (:func:`cross_validate`; the same metrics
        wherever: ``"local"``, ``"tcp://HOST:PORT"``, default serial).

    Returns
    -------
    dict
        The content of ``metrics.json``.
    """
    scheduler = check_scheduler(scheduler)  # before anything is written
    seed = int(random_state)
    out = prepare_output_dir(out_dir, force)
    if config is None:
        config = (ExperimentConfig(max_train=600, n_select=200, lml_folds=10, lml_maxiter=15,
                                   map_resolution_m=0.5)
                  if quick else ExperimentConfig())
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    with stage("simulate", timings):
        log = simulate_demonstration(random_state=seed, quick=quick)
    with stage("patches", timings):
        arena = arena_from_log(log)  # the simulator's ground truth, to score against
        ps = build_patch_set(log, arena=arena, n_headings=config.validation_headings)
    with stage("cross_validation", timings):
        cv = cross_validate(ps, config, random_state=seed, scheduler=scheduler)
    agg = summarize_folds(cv)
    lml = summarize_lml(cv)
    with stage("map", timings), limit_blas_threads(config.blas_threads):
        maps, map_info, gt_map, fits, grid = _map_stage(log, ps, arena, agg, cv, config,
                                                        seed)
    ask: dict | None = None
    if gt_map is not None and arena is not None:
        with stage("ask_for_help", timings), limit_blas_threads(config.blas_threads):
            ask = _ask_stage(log, ps, arena, maps, fits, grid, gt_map, map_info["method"],
                             config, seed)
    with stage("figures", timings):
        figs = plots.traversability_figures(cv["per_method"], out)
        plots.traversability_map_figure(maps[map_info["method"]], log, out / "map.png",
                                        title=f"{map_info['method']} (recommended)",
                                        ground_truth=gt_map)
        figs["map"] = "map.png"
        figs["maps_per_method"] = plots.maps_per_method_figure(
            maps, log, out / "maps_per_method.png", ground_truth=gt_map,
            scores=map_info["per_method"], recommended=map_info["method"]).name
        if gt_map is not None:
            figs["map_reliability"] = plots.map_reliability_figure(
                {m: t.probability for m, t in maps.items()}, gt_map, out / "map_reliability.png",
                recommended=map_info["method"]).name
        if ask is not None:
            figs["ask_for_help"] = ask_for_help_figure(
                ask["per_method"], out / "ask_for_help.png").name
    timings["total"] = time.perf_counter() - t_all
    metrics: dict = {m: {k: v for k, v in agg[m].items() if k != "params_per_fold"}
                     for m in agg}
    for m in agg:
        metrics[m]["hyperparameters_median"] = median_hyperparameters(agg[m]["params_per_fold"])
    summary = patch_set_summary(ps)
    metrics.update({
        "n_patches": summary["n_patches"],
        "n_untraversable": summary["n_untraversable"],
        "dataset": summary,
        "demonstration": {k: v for k, v in log.meta.items() if not isinstance(v, dict)},
        "lml_selection": lml,
        "map": map_info,
        **({"ask_for_help": ask} if ask is not None else {}),
        "timings_s": timings,
        "config": config.to_dict(),
        "quick": bool(quick),
        "seed": seed,
        "simulated": True,
        "platform": {"python": sys.version.split()[0], "machine": platform.machine(),
                     "processor": platform.processor()},
    })
    _save_validation_predictions(out / "validation_predictions.npz", cv, ps)
    with atomic_write(out / "metrics.json") as tmp:
        tmp.write_text(json.dumps(metrics, indent=2, default=float))
    with atomic_write(out / "report.md") as tmp:
        write_report(tmp, metrics, figs)
    print(f"report: {out / 'report.md'}", file=sys.stderr)
    return metrics


def _save_validation_predictions(path: Path, cv: dict, ps: PatchSet) -> None:
    """The protocol's out-of-fold predictions, for a user to check a recommendation:
    ``patch_index`` (into the patch set, test folds in order), ``fold``, ``y`` (the
    demonstration labels), ``gt_untraversable`` (-1 where unknown), ``ahead_m``, ``source``
    and ``p_<method>`` (each patch predicted once by a model that did not see it), with
    ``p_headings_<method>`` (K, N) the same patches turned to the map's K headings."""
    idx = np.concatenate([np.asarray(f, dtype=np.int64) for f in cv["folds"]])
    arrays: dict[str, Any] = {
        "patch_index": idx, "y": ps.y[idx], "gt_untraversable": ps.gt_untraversable[idx],
        "ahead_m": ps.ahead_m[idx], "source": ps.source[idx]}
    for m, r in cv["per_method"].items():
        if np.array_equal(np.asarray(r["y"]), ps.y[idx]):
            arrays[f"p_{m}"] = np.asarray(r["p"], dtype=float)
            if "p_headings" in r:  # (K, N): the same patches turned to the map's headings
                arrays[f"p_headings_{m}"] = np.asarray(r["p_headings"], dtype=float)
            arrays["fold"] = np.asarray(r["fold_id"], dtype=np.int64)
    with atomic_write(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)


_MAP_CHUNK = MAP_CHUNK_CELLS  # map cells per predict_proba call (a progress step)


def _map_stage(log: DemonstrationLog, ps: PatchSet, arena: Arena | None, agg: dict, cv: dict,
               config: ExperimentConfig, seed: int
               ) -> tuple[dict[str, TraversabilityMap], dict, np.ndarray | None, dict,
                          MapPatches]:
    """The map of every method (median fold hyperparameters, the whole set) over the arena,
    scored against the arena's ground truth brought into the map's odometry frame
    (:func:`terragp.evaluation.traversability_mapscore.ground_truth_map`); the recommended
    method is chosen on the protocol's out-of-fold predictions alone
    (:func:`~terragp.evaluation.traversability_mapscore.recommend_method`)."""
    methods = [m for m in config.methods if m in agg]
    eps = {m: float(median_hyperparameters(agg[m]["params_per_fold"]).get(
        "epsilon", DEFAULT_ROBUST_EPSILON)) for m in methods if m.endswith("_robust")}
    best, validation = recommend_method({m: cv["per_method"][m] for m in methods}, eps)
    h = arena.half_extent_m if arena is not None else None
    extent = (-h, h, -h, h) if h else None
    scored = arena is not None and log.ground_truth is not None
    maps: dict[str, TraversabilityMap] = {}
    per_method: dict[str, dict] = {}
    gt: dict[str, np.ndarray] = {}
    frame_info: dict = {}
    evidence: dict = {}
    fits: dict = {}
    # every method's map over the same grid: the patches (most of a map's cost) are cut once
    grid = reproduction_map_patches(log, config, extent)
    pts = None
    for m in methods:
        params = median_hyperparameters(agg[m]["params_per_fold"])
        n_fit = len(ps) if config.map_max_train is None else min(len(ps), config.map_max_train)
        params = with_inducing(m, params, n_fit, config.map_n_inducing)
        rep = REPRESENTATION[m]
        t0 = time.perf_counter()
        fit = fit_traversability(ps.features(rep), ps.y, m, params=params,
                                 max_train=config.map_max_train, random_state=seed,
                                 blas_threads=config.blas_threads)
        t1 = time.perf_counter()
        predict = in_chunks(fit.classifier.predict_proba, f"map cells ({m})", _MAP_CHUNK, "cell")
        tmap = traversability_map(pts, predict, rep, patches=grid)
        t2 = time.perf_counter()
        maps[m] = tmap
        fits[m] = fit
        if scored and not gt:
            for frame in FRAMES:
                gt[frame], frame_info[frame] = ground_truth_map(
                    arena, log, tmap.x_m, tmap.y_m, config.map_resolution_m,
                    tmap.heading_rad, frame=frame, headings_rad=tmap.headings,
                    cell_stamp_ns=grid.cell_stamp_ns if frame == "odom" else None)
        r: dict = ({"coverage": tmap.coverage} if not scored
                   else map_scores(tmap.probability, gt["odom"]))
        if scored:
            r["roc_auc_vs_ground_truth_by_frame"] = {
                f: map_scores(tmap.probability, gt[f])["roc_auc_vs_ground_truth"] for f in FRAMES}
            ev = label_evidence(ps.position[:, :2], ps.y, ps.gt_untraversable, tmap.x_m,
                                tmap.y_m, tmap.probability, gt["odom"],
                                radius_m=config.map_resolution_m)
            r.update({k: ev.pop(k) for k in list(ev) if k.startswith("median_p_hazard")})
            evidence = ev
        r.update({"params": params, "n_train": int(fit.train_index.size),
                  **validation[m], "train_s": t1 - t0, "map_s": t2 - t1})
        per_method[m] = r
    map_info = {"method": best, **per_method[best],
                "recommended_by": RECOMMEND_CRITERION,
                "patches": (f"by visit: each cell from the {grid.config.history_frames} "
                            "clouds up to the one with the most points in it (all clouds "
                            "where that leaves a patch incomplete)"
                            if config.map_patches == "visit" else "all clouds at once"),
                "ground_truth_frame": (("odom: each cell through the odometry-to-world "
                                        "transform at the stamp of its visit's cloud"
                                        if grid.cell_stamp_ns is not None else
                                        "odom: each cell through the odometry-to-world "
                                        "transforms of the clouds whose points fall in it "
                                        "(weighted by points); cells without points: the rigid "
                                        "alignment")
                                       if scored else None),
                "frames": frame_info, "label_evidence": evidence, "per_method": per_method}
    return maps, map_info, gt.get("odom"), fits, grid


def reproduction_map_patches(log: DemonstrationLog, config: ExperimentConfig,
                             extent: tuple[float, float, float, float] | None) -> MapPatches:
    """The map patches of the reproduction (``config.map_patches``: by visit, or all clouds)."""
    if config.map_patches == "visit":
        clouds, stamps = placed_clouds(log)
        return map_patches_by_visit(clouds, stamps, resolution_m=config.map_resolution_m,
                                    extent=extent)
    return map_patches(global_points(log), resolution_m=config.map_resolution_m, extent=extent)


#: The GP method the ask-for-help stage also runs when the recommended one is not a GPC.
ASK_GP_METHOD = "gpc_gestalt_robust"


def _ask_stage(log: DemonstrationLog, ps: PatchSet, arena: Arena, maps: dict, fits: dict,
               grid: MapPatches, gt_map: np.ndarray, recommended: str,
               config: ExperimentConfig, seed: int) -> dict:
    """Ask for help (:func:`terragp.evaluation.traversability_ask.ask_for_help_experiment`)
    with the recommended method, and with :data:`ASK_GP_METHOD` too when that is not a GPC
    (an SVM's Platt probability has an entropy, but not a GP's); the top level holds the
    recommended method's curve."""
    run = [recommended]
    if not recommended.startswith("gpc") and ASK_GP_METHOD in fits:
        run.append(ASK_GP_METHOD)
    per: dict = {}
    h = arena.half_extent_m
    extent = (-h, h, -h, h) if h else None
    for m in run:
        fit = fits[m]
        X = ps.features(REPRESENTATION[m])
        per[m] = ask_for_help_experiment(
            fit.classifier, X[fit.train_index], ps.y[fit.train_index], None, maps[m], gt_map,
            arena, log, config.map_resolution_m, extent, random_state=seed, patches=grid)
    top = per[recommended]
    return {**{k: top[k] for k in ("n_questions", "answered", "random", "method")},
            "per_method": per,
            "note": ("the recommended method is not a GPC; its questions use the entropy of its "
                     f"Platt/heuristic probability, and {ASK_GP_METHOD} is reported beside it"
                     if len(run) > 1 else "")}
