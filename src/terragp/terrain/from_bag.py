"""From a demonstration bag to a traversability model, and from a bag and a model to a map.

The library layer of ``terragp traversability train --bag / map --bag``: each command is one
call of this module. Bags are read and written by :mod:`terragp.io` (ROS 1, ROS 2 sqlite3 and
MCAP); everything between is the seed-000 pipeline itself
(:func:`terragp.terrain.build_patch_set` with the configuration's ``grid`` and ``labelling``
sections, which are the pipeline's :class:`~terragp.config.PatchConfig` and
:class:`~terragp.config.LabelConfig`; :func:`terragp.terrain.training.fit_traversability`;
:func:`terragp.terrain.maps.map_demonstration`). A simulated demonstration bag comes from
:func:`terragp.sim.arena_bag.simulate_demonstration_bag`.

Model files are ``terragp-model`` files of kind ``"traversability"``, written and read by
:func:`terragp.terrain.model.save_traversability_model` and
:func:`~terragp.terrain.model.load_traversability_model`, the functions the patch-set path
(``terragp traversability train --patches``) uses too: a model trained on a patch set maps a
bag, and one trained on a bag maps a log. Nothing is pickled.

Map outputs (``map_traversability_from_bag``), in ``out_dir``, all or none: they are written
into a hidden folder inside it and moved in together once complete
(:func:`terragp._outdir.staged_output_dir`; with ``force`` a previous map is removed only then),
while a lock keeps a second command from writing the same folder:

``map.png``
    p(untraversable) and normalized entropy, with the driven (odometry) path and the presses,
    drawn by the ``figure`` the caller passes (the CLI passes
    :func:`terragp.evaluation.traversability_plots.traversability_map_figure`).
``map.npz`` (``numpy.load(..., allow_pickle=False)``), grids indexed ``[ix, iy]``, shape
(nx, ny), cell ``(ix, iy)`` centred at ``origin_xy_m + (ix + 0.5, iy + 0.5) * resolution_m``
in ``frame_id``; NaN = unknown:
    ``p_untraversable`` (the worst of the map's headings), ``p_untraversable_best`` (the best
    heading), ``p_untraversable_per_heading`` (K, nx, ny), ``headings_rad`` (K,), ``p_traversable``
    (``1 - p_untraversable``), ``entropy`` (normalized, in [0, 1], of ``p_untraversable``),
    ``elevation`` (median point height, m), ``x_m`` (nx,), ``y_m`` (ny,) cell
    centres, ``origin_xy_m`` (2,), ``resolution_m`` () the cell size, ``path_xy`` (T, 2)
    odometry path, ``press_xy`` (K, 2) button presses, ``info`` (JSON text: frame, headings,
    method, model and bag provenance, coverage).
``map`` (``map.bag`` for ROS 1)
    :func:`terragp.io.write_map_bag`: ``nav_msgs/OccupancyGrid`` on
    :data:`terragp.io.MAP_TOPIC` (from the worst heading), ``grid_map_msgs/GridMap`` with layers
    ``traversability`` (p traversable at the worst heading), ``entropy``, ``elevation``,
    ``traversability_best`` (p traversable at the best heading) and ``traversability_hK`` for
    each heading ``K`` (``headings_rad[K]``, in ``info``) on :data:`terragp.io.GRIDMAP_TOPIC`,
    the driven ``nav_msgs/Path`` on :data:`terragp.io.PATH_TOPIC`.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from terragp._outdir import atomic_write, check_output_file, output_lock, staged_output_dir
from terragp.config import Config, as_config
from terragp.errors import InputError
from terragp.logs import DemonstrationLog
from terragp.terrain.classifiers import REPRESENTATION, check_method
from terragp.terrain.gestalt import gestalt_features
from terragp.terrain.gravity import interpolate_poses
from terragp.terrain.labels import WEAK, WEAK_LABEL_SOURCE, WEAK_MARGIN, weak_untraversable
from terragp.terrain.maps import DEFAULT_N_HEADINGS, TraversabilityMap, map_demonstration
from terragp.terrain.model import (
    MODEL_KIND,
    TraversabilityModel,
    load_traversability_model,
    save_traversability_model,
)
from terragp.terrain.patches import PatchSet, build_patch_set, global_points
from terragp.terrain.selection import check_selection
from terragp.terrain.training import fit_traversability

__all__ = [
    "LOW_COVERAGE",
    "MAP_OUTPUTS",
    "MODEL_KIND",
    "MapFigure",
    "TraversabilityModel",
    "bag_patches",
    "check_training_arguments",
    "load_traversability_model",
    "log_frames",
    "map_traversability_from_bag",
    "train_traversability_from_bag",
]

#: File names written into a map folder (the bag is ``map.bag`` for the ROS 1 flavour).
MAP_OUTPUTS = ("map.png", "map.npz", "map")
# what a previous map may have left in the folder: the existence check and what --force replaces
_PREVIOUS_MAP = (*MAP_OUTPUTS, "map.bag")

#: A map covering less than this share of its cells is written with a warning.
LOW_COVERAGE = 0.05
#: Candidate poses of the weak labels: headings per cell, and the most cells.
_WEAK_HEADINGS = 4
_WEAK_MAX_CELLS = 200_000

#: ``figure(tmap, log, out_png, title=...)`` draws ``map.png`` (e.g.
#: :func:`terragp.evaluation.traversability_plots.traversability_map_figure`).
MapFigure = Callable[..., Any]


# ------------------------------------------------------------------------------ weak labels

def _with_weak_labels(log: DemonstrationLog, ps: PatchSet, cfg: Config) -> tuple[PatchSet, dict]:
    """``ps`` (driven patches, traversable) plus weak untraversable patches
    (:func:`terragp.terrain.labels.weak_untraversable`) cut on a grid of poses over the whole
    area the clouds saw, every half patch, at :data:`_WEAK_HEADINGS` headings."""
    from terragp.terrain.maps import map_extent, map_patches

    pcfg = cfg.grid
    if pcfg.height_reference != "support":
        raise InputError("weak labels (topics.joy: null) need grid.height_reference: support "
                         "(their poses have no robot height of their own)")
    pts = global_points(log)
    e = map_extent(pts)
    area = max((e[1] - e[0]) * (e[3] - e[2]), 0.0)
    res = max(pcfg.half_m, float(np.sqrt(area / _WEAK_MAX_CELLS)))
    mp = map_patches(pts, pcfg, resolution_m=res, extent=e, n_headings=_WEAK_HEADINGS)
    K, C, nn = mp.heights.shape
    X, Y = np.meshgrid(mp.x_m, mp.y_m, indexing="ij")
    H = mp.heights.reshape(K * C, nn)
    xy = np.tile(np.stack([X.ravel(), Y.ravel()], axis=1), (K, 1))
    yaw = np.repeat(mp.headings_rad, C)
    ok = np.flatnonzero(np.all(np.isfinite(H), axis=1))
    G = gestalt_features(H[ok], pcfg.cell_size_m) if ok.size else np.zeros((0, 3))
    clearance = 2.0 * pcfg.half_m * np.sqrt(2.0)  # no overlap with any driven patch
    weak = ok[weak_untraversable(G, xy[ok], np.asarray(log.odometry.position)[:, :2],
                                 clearance)]
    n = int(weak.size)
    Gw = gestalt_features(H[weak], pcfg.cell_size_m) if n else np.zeros((0, 3))
    stamp = int(log.clouds[-1].stamp_ns) if log.clouds else 0
    cat = {
        "heights": np.concatenate([ps.heights.reshape(-1, nn), H[weak]]),
        "gestalt": np.concatenate([ps.gestalt.reshape(-1, 3), Gw]),
        "untraversable": np.concatenate([ps.untraversable, np.ones(n, dtype=bool)]),
        "stamp_ns": np.concatenate([ps.stamp_ns, np.full(n, stamp, dtype=np.int64)]),
        "position": np.concatenate([ps.position.reshape(-1, 3),
                                    np.column_stack([xy[weak], np.zeros(n)])]),
        "yaw": np.concatenate([ps.yaw, yaw[weak]]),
        "source": np.concatenate([ps.source, np.full(n, WEAK, dtype=ps.source.dtype)]),
        "press_index": np.concatenate([ps.press_index, np.full(n, -1, ps.press_index.dtype)]),
        "ahead_m": np.concatenate([ps.ahead_m, np.zeros(n)]),
        "n_points": np.concatenate([ps.n_points, np.zeros(n, dtype=ps.n_points.dtype)]),
        "gt_untraversable": np.concatenate([ps.gt_untraversable, np.full(n, -1, np.int8)]),
    }
    info = {"untraversable_labels": f"weak: {WEAK_LABEL_SOURCE}", "weak_margin": WEAK_MARGIN,
            "weak_candidates": int(ok.size), "weak_untraversable": n,
            "weak_resolution_m": res, "weak_clearance_m": float(clearance)}
    counts = dict(ps.counts, weak_candidates=int(ok.size), weak_untraversable=n)
    return PatchSet(**cat, config=ps.config, counts=counts, meta=dict(ps.meta, **info)), info


# ------------------------------------------------------------------------------ train

def check_training_arguments(method: str, config: Config | None, n_select: int,
                             params: dict | None, selection: str) -> Config:
    """The checks every bag training makes before it reads anything; returns the config."""
    check_method(method)
    cfg = as_config(config)
    if n_select < 20:
        raise InputError(f"n_select={n_select} is too small to score a grid point; use >= 20")
    if params is None:
        check_selection(method, selection)
    return cfg


def log_frames(log: DemonstrationLog) -> dict:
    """What a model file records of a bag's frames and where its poses and extrinsic came
    from (``feature_spec.frames``)."""
    return {"poses": log.odometry.frame_id, "robot": log.odometry.child_frame_id,
            "clouds": log.clouds[0].frame_id if log.clouds else None,
            "pose_source": log.meta.get("pose_source"),
            "camera_extrinsic_source": log.meta.get("camera_extrinsic_source"),
            "camera_extrinsic_default": log.meta.get("camera_extrinsic_default")}


def bag_patches(bag: str | Path, cfg: Config, show_progress: bool = True
                ) -> tuple[DemonstrationLog, PatchSet, dict[str, Any], dict[str, float]]:
    """Read a demonstration bag and build its labelled patches, as every bag training does.

    Without a joystick (``topics.joy: null``) the untraversable examples are the weak labels
    of :func:`_with_weak_labels`, with a warning.

    Returns
    -------
    log : DemonstrationLog
    ps : PatchSet
    labels_info : dict
        Where the untraversable labels came from (``untraversable_labels``, and the weak-label
        counts when there was no joystick).
    times : dict
        ``read_s``, ``patches_s``.
    """
    from terragp.io import read_demonstration_log

    times: dict[str, float] = {}
    t0 = time.perf_counter()
    log = read_demonstration_log(bag, cfg)
    times["read_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ps = build_patch_set(log, cfg.grid, cfg.labelling, show_progress=show_progress)
    labels_info: dict[str, Any] = {"untraversable_labels": "joystick presses"}
    if not bool(log.meta.get("joystick", True)) and len(ps):
        ps, labels_info = _with_weak_labels(log, ps, cfg)
    if labels_info.get("weak_untraversable"):
        warnings.warn(
            f"{bag}: no joystick (topics.joy: null), so the model's "
            f"{labels_info['weak_untraversable']} untraversable examples are weak labels "
            f"({WEAK_LABEL_SOURCE}: patches away from the driven path with a GESTALT slope, "
            f"roughness or step >= {WEAK_MARGIN} x the heuristic's thresholds), not an "
            "operator's presses; the model file says so", UserWarning, stacklevel=3)
    times["patches_s"] = time.perf_counter() - t0
    return log, ps, labels_info, times


def train_traversability_from_bag(bag: str | Path, out_model: str | Path, *,
                                  config: Config | None = None, method: str = "gpc_height",
                                  random_state: int = 0, force: bool = False,
                                  params: dict | None = None,
                                  selection: str = "grid", max_train: int | None = 2000,
                                  n_select: int = 400, show_progress: bool = False,
                                  scheduler: Any = None) -> dict:
    """Train a traversability model on a demonstration bag and save it.

    The bag is read with :func:`terragp.io.read_demonstration_log` (``config.topics``,
    ``config.joy``, ``config.camera``, ``config.timing``); the labelled patches are built by
    :func:`terragp.terrain.build_patch_set` with ``config.grid`` and ``config.labelling``; the
    classifier is fitted by :func:`terragp.terrain.training.fit_traversability`, as on a patch
    set (default ``gpc_height``: Laplace GPC, ``m(x) = theta1 log(theta2 ||x||^2)``,
    ``k = theta3 exp(-||xi - xj||^2 / (2 theta4)) xi.T xj`` on origin-scaled cell heights).

    Parameters
    ----------
    bag : str or Path
        ROS 1 ``.bag`` or ROS 2 bag folder (sqlite3 or MCAP).
    out_model : str or Path
        Model file to write (``.npz``).
    config : Config, optional
        ``terragp.config.load_config(FILE)``; defaults to ``Config()``.
    method : str
        One of :data:`terragp.terrain.classifiers.METHODS`.
    random_state : int
        Seeds the subsampling, the split and the fits (``--seed``).
    force : bool
        Overwrite ``out_model``.
    params : dict, optional
        Fixed hyperparameters (GPC: ``theta1..theta4``; SVM: ``C``, ``gamma``; heuristic:
        ``slope_max_deg``, ``roughness_max_m``, ``step_max_m``); skips the selection.
    selection : {"grid", "lml"}
        How hyperparameters are chosen without ``params``
        (:func:`terragp.terrain.selection.select_hyperparameters`, as on a patch set):
        ``"grid"``, the pipeline's grid search on validation ROC AUC; ``"lml"`` (GPC only), the
        Laplace-LML optimisation with the length-scale-collapse guard (``theta4`` bounded below
        by 0.25 x the median squared distance between training inputs).
    max_train : int or None
        Stratified subsample the final model is fitted on (GPC cost is O(n^3)); None: all.
    n_select : int
        Patches that score each grid point (or feed the LML optimisation).
    show_progress : bool
    scheduler : None, str, dask.distributed.Client or TaskRunner
        Where the grid search's fits run (:func:`terragp.terrain.selection.select_grid`: the
        same model wherever; default here, serial).

    Returns
    -------
    dict
        ``model``, ``method``, ``params``, ``n_patches``, ``n_untraversable``, ``n_train``,
        ``selection``, ``counts`` (candidate poses and drops), ``read_s``, ``patches_s``,
        ``select_s``, ``train_s``, ``training_data_sha256``.

    Raises
    ------
    OutputExistsError
        ``out_model`` exists and ``force`` is false (checked before reading the bag).
    OutputLockedError
        Another process is writing ``out_model``.
    LogReadError
        The bag cannot be read as a demonstration (missing topic, wrong type, ...).
    InputError
        No labelled patch, or one class only (no button press gave a complete patch).
    """
    cfg = check_training_arguments(method, config, n_select, params, selection)
    with output_lock(out_model):  # a second command writing this model fails at once
        out = check_output_file(out_model, force)
        log, ps, labels_info, times = bag_patches(bag, cfg, show_progress)
        joystick = bool(log.meta.get("joystick", True))
        y = ps.y
        n_pos = int(y.sum())
        if len(ps) == 0:
            raise InputError(
                f"{bag}: no labelled patch could be built ({json.dumps(ps.counts)}); check the "
                "camera extrinsic (camera.*), grid.min_points_per_cell and that clouds overlap "
                "the driven path")
        if n_pos == 0 and not joystick:
            raise InputError(
                f"{bag}: no joystick (topics.joy: null) and none of the "
                f"{labels_info.get('weak_candidates', 0)} patches away from the driven path is "
                f"steep, rough or stepped enough for a weak untraversable label "
                f"({WEAK_LABEL_SOURCE}: >= {WEAK_MARGIN} x the GESTALT thresholds), so the "
                f"{len(ps)} driven patches are all traversable and a classifier cannot be "
                "trained; record presses on a sensor_msgs/Joy topic (topics.joy)")
        if n_pos == 0 or n_pos == len(ps):
            which = "untraversable" if n_pos == 0 else "traversable"
            raise InputError(
                f"{bag}: the {len(ps)} labelled patches hold no {which} example "
                f"({int(np.asarray(log.button_stamps_ns).size)} button presses on "
                f"{cfg.topics.joy}, button {cfg.joy.button}; presses without patches: "
                f"{ps.meta.get('presses_without_patches')}); a classifier needs both: check "
                "joy.button and labelling.ahead_*")
        X = ps.features(REPRESENTATION[method])
        fit = fit_traversability(X, y, method, params=params, selection=selection,
                                 max_train=max_train, n_select=n_select,
                                 random_state=int(random_state), scheduler=scheduler)
        times["select_s"], times["train_s"] = fit.select_s, fit.train_s
        idx = fit.train_index
        training = {"source": "bag", "n_patches": len(ps), "n_untraversable": n_pos,
                    "counts": ps.counts, "bag": str(bag),
                    "bag_flavour": log.meta.get("flavour"),
                    "presses": int(np.asarray(log.button_stamps_ns).size),
                    "presses_without_patches": ps.meta.get("presses_without_patches", []),
                    "skipped_presses": ps.meta.get("skipped_presses", []), **labels_info}
        _, sha = save_traversability_model(
            out, fit.classifier, X[idx], y[idx], patch_config=cfg.grid,
            label_config=cfg.labelling,
            selection=fit.selection, training=training, frames=log_frames(log),
            feature_spec_extra={"topics": asdict(cfg.topics), "joy_button": cfg.joy.button},
            force=force)
        return {"model": str(out), "method": method, "params": fit.params,
                "n_patches": len(ps), "n_untraversable": n_pos, "n_train": int(idx.size),
                "untraversable_labels": labels_info["untraversable_labels"],
                "pose_source": log.meta.get("pose_source"),
                "camera_extrinsic_source": log.meta.get("camera_extrinsic_source"),
                "selection": fit.selection.get("selection"), "counts": ps.counts,
                "training_data_sha256": sha, **times}


# ------------------------------------------------------------------------------ map

def _map_bag_name(flavour: str) -> str:
    return "map.bag" if flavour == "ros1" else "map"


def _write_map_npz(path: Path, tmap: TraversabilityMap, resolution_m: float,
                   origin: tuple[float, float], log: DemonstrationLog, info: dict) -> None:
    if tmap.elevation is None:
        raise InputError("the map has no elevation layer; build it with "
                         "map_demonstration(..., elevation=True)")
    p_unt = np.asarray(tmap.probability, dtype=float)
    p_trav = np.where(np.isfinite(p_unt), 1.0 - p_unt, np.nan)
    path_xy = np.asarray(log.odometry.position, dtype=float)[:, :2]
    presses = np.asarray(log.button_stamps_ns, dtype=np.int64)
    press_xy = (interpolate_poses(log.odometry, presses)[0][:, :2] if presses.size
                else np.zeros((0, 2)))
    with atomic_write(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(
            fh, p_untraversable=p_unt, p_traversable=p_trav,
            p_untraversable_best=np.asarray(tmap.p_best, dtype=float),
            p_untraversable_per_heading=np.asarray(tmap.p_per_heading, dtype=float),
            headings_rad=np.asarray(tmap.headings, dtype=float),
            entropy=np.asarray(tmap.entropy, dtype=float), elevation=tmap.elevation,
            x_m=np.asarray(tmap.x_m, dtype=float), y_m=np.asarray(tmap.y_m, dtype=float),
            origin_xy_m=np.asarray(origin), resolution_m=np.asarray(float(resolution_m)),
            path_xy=path_xy, press_xy=press_xy, info=np.asarray(json.dumps(info)))


def map_traversability_from_bag(bag: str | Path, model: str | Path | TraversabilityModel,
                                out_dir: str | Path, *, config: Config | None = None,
                                force: bool = False, resolution_m: float = 0.5,
                                extent: tuple[float, float, float, float] | None = None,
                                heading_rad: float = 0.0, flavour: str = "mcap",
                                figure: MapFigure | None = None,
                                n_headings: int = DEFAULT_N_HEADINGS) -> dict:
    """A traversability map of the area a bag saw, as ``.npz``, a map bag and (with ``figure``)
    a PNG.

    Every cell of a ``resolution_m`` grid over the area is a hypothetical pose at
    ``n_headings`` headings (from ``heading_rad`` in ``odom``, every ``2 pi / n_headings``); the
    map's p(untraversable) is the worst heading's. Each pose's patch is cut from all clouds of
    the bag placed by the odometry exactly as the training patches were (the model's own patch
    settings), and the model gives p(untraversable) and its normalized entropy
    (:func:`terragp.terrain.maps.map_demonstration`). Cells without a complete patch are unknown
    (NaN; -1 in the OccupancyGrid). The layouts are in the module docstring.

    Parameters
    ----------
    bag : str or Path
        Demonstration bag (clouds, odometry, joystick; as for training).
    model : str, Path or TraversabilityModel
        A model file of kind ``"traversability"`` or a loaded model.
    out_dir : str or Path
        Folder for ``map.png``, ``map.npz`` and the bag ``map`` (``map.bag`` for ROS 1).
    config : Config, optional
    force : bool
        Overwrite a previous map in ``out_dir``.
    resolution_m : float
        Map cell size (m).
    extent : (xmin, xmax, ymin, ymax), optional
        Area in ``odom``; default the bounding box of all points.
    heading_rad : float
        The first heading of the hypothetical poses.
    flavour : {"mcap", "sqlite3", "ros1"}
        Of the map bag.
    figure : callable, optional
        ``figure(tmap, log, out_png, title=method)`` draws ``map.png`` (the CLI passes
        :func:`terragp.evaluation.traversability_plots.traversability_map_figure`); without it
        no PNG is written and ``png`` is None.
    n_headings : int
        Headings per cell (default 8).

    Returns
    -------
    dict
        ``png``, ``npz``, ``bag``, ``shape`` (nx, ny), ``origin_xy_m``, ``resolution_m``,
        ``coverage`` (share of cells with a prediction), ``n_points``, ``method``,
        ``mean_p_untraversable``, ``read_s``, ``map_s``, ``write_s``.

    Raises
    ------
    OutputExistsError
        ``out_dir`` already holds a map (any of ``map.npz``, ``map.png``, ``map``, ``map.bag``)
        and ``force`` is false, or is not a folder (checked first).
    OutputLockedError
        Another process is writing ``out_dir``.
    ModelFileError
        ``model`` is not a traversability model (e.g. a motion model).
    LogReadError
        The bag cannot be read as a demonstration.
    """
    from terragp.io import check_flavour, check_target, read_demonstration_log, write_map_bag

    cfg = as_config(config)
    if not resolution_m > 0:
        raise InputError(f"resolution_m={resolution_m} must be > 0")
    out = Path(out_dir)
    bag_name = _map_bag_name(flavour)
    check_flavour(out / bag_name, flavour)
    with staged_output_dir(out, _PREVIOUS_MAP, force, what="a map") as stage:
        for name in _PREVIOUS_MAP:  # even with force, a folder is replaced only if a bag
            if os.path.lexists(out / name):
                check_target(out / name, force)
        tm = model if isinstance(model, TraversabilityModel) else load_traversability_model(model)
        if tm.patch_config.height_reference != "support":
            raise InputError("this model was trained with grid.height_reference: pose; a map "
                             "needs 'support' (map poses have no robot height): retrain with "
                             "the default")
        t0 = time.perf_counter()
        log = read_demonstration_log(bag, cfg)
        read_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        tmap = map_demonstration(log, tm, resolution_m=float(resolution_m), extent=extent,
                                 heading_rad=float(heading_rad), elevation=True,
                                 n_headings=n_headings)
        if tmap.x_m.size == 0 or tmap.y_m.size == 0:
            raise InputError(f"the map area is smaller than one cell of {resolution_m} m; lower "
                             "resolution_m or widen the extent")
        map_s = time.perf_counter() - t0
        if not np.isfinite(np.asarray(tmap.probability, dtype=float)).any():
            raise InputError(
                f"{bag}: the map has no covered cell: none of its "
                f"{tmap.x_m.size * tmap.y_m.size} cells has a complete patch (every one of the "
                f"model's {tm.patch_config.n_cells} x {tm.patch_config.n_cells} cells of "
                f"{tm.patch_config.cell_size_m} m with >= {tm.patch_config.min_points_per_cell} "
                f"points); check the extrinsic ({log.meta.get('camera_extrinsic_source')}) and "
                f"the poses ({log.meta.get('pose_source')}), or map with a model trained with a "
                f"coarser grid (grid.cell_size_m, grid.min_points_per_cell)")
        if tmap.coverage < LOW_COVERAGE:
            warnings.warn(
                f"{bag}: the map covers only {100 * tmap.coverage:.1f} % of its cells (under "
                f"{100 * LOW_COVERAGE:.0f} %); the rest are unknown", UserWarning, stacklevel=2)
        res = float(resolution_m)
        origin = (float(tmap.x_m[0] - 0.5 * res), float(tmap.y_m[0] - 0.5 * res))
        info = {"frame_id": log.odometry.frame_id, "heading_rad": float(heading_rad),
                "headings_rad": [float(v) for v in tmap.headings],
                "p_untraversable": "worst heading",
                "method": tm.method, "model_training_data_sha256":
                tm.header.get("training_data_sha256"), "bag": str(bag),
                "coverage": tmap.coverage, "layout": "grid[ix, iy]; cell centre = origin_xy_m + "
                "(ix + 0.5, iy + 0.5) * resolution_m; NaN = unknown"}

        # every output goes into the stage first: the folder gets all of them or none
        t0 = time.perf_counter()
        _write_map_npz(stage / "map.npz", tmap, res, origin, log, info)
        if figure is not None:
            figure(tmap, log, stage / "map.png", title=tm.method)
        p_unt = np.asarray(tmap.probability, dtype=float)
        p_trav = np.where(np.isfinite(p_unt), 1.0 - p_unt, np.nan)
        headings = {"traversability_best": 1.0 - np.asarray(tmap.p_best, dtype=float)}
        for k, pk in enumerate(tmap.p_per_heading):
            headings[f"traversability_h{k}"] = 1.0 - np.asarray(pk, dtype=float)
        write_map_bag(stage / bag_name, p_trav, origin_xy_m=origin, resolution_m=res,
                      entropy=tmap.entropy, elevation=tmap.elevation,
                      frame_id=log.odometry.frame_id, stamp_ns=int(log.odometry.stamp_ns[-1]),
                      driven_path=log.odometry, flavour=flavour, force=False,
                      extra_layers=headings)
    write_s = time.perf_counter() - t0
    png = str(out / "map.png") if figure is not None else None
    # a covered cell exists (checked above): the mean is finite, so stdout JSON stays strict
    mean_p = float(np.nanmean(p_unt))
    return {"png": png, "npz": str(out / "map.npz"), "bag": str(out / bag_name),
            "shape": [int(s) for s in p_unt.shape], "origin_xy_m": list(origin),
            "resolution_m": res, "coverage": float(tmap.coverage),
            "n_points": int(tmap.n_points), "method": tm.method, "mean_p_untraversable": mean_p,
            "read_s": read_s, "map_s": map_s, "write_s": write_s}
