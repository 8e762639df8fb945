"""One traversability model from several demonstration bags (``terragp traversability train
--bag A B ...``), each bag's patches built as its own task.

Each bag is read and cut into labelled patches exactly as
:func:`terragp.terrain.from_bag.train_traversability_from_bag` does for one (the same
configuration: topics, camera, ``grid``, ``labelling``); that per-bag work is independent and runs
as one task per bag, here or on a Dask cluster (``scheduler=``, :mod:`terragp._scheduler`; a
worker reads the bag at the path given, so every worker must see the bags at the same paths:
docs/scale-out.md). The patch sets are concatenated in the order the bags were given, and one
model is fitted on the union (:func:`terragp.terrain.training.fit_traversability`, whose grid
search runs on the same scheduler) and written as the same ``terragp-model`` file of kind
``"traversability"``; its ``training`` record lists every bag with its patch counts. The model is
the same wherever the tasks ran.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from terragp._outdir import check_output_file, output_lock
from terragp._scheduler import task_runner
from terragp.config import Config
from terragp.errors import InputError
from terragp.terrain.classifiers import REPRESENTATION
from terragp.terrain.from_bag import bag_patches, check_training_arguments, log_frames
from terragp.terrain.model import save_traversability_model
from terragp.terrain.patches import PatchSet
from terragp.terrain.training import fit_traversability

__all__ = ["bag_patch_set", "concatenate_patch_sets", "train_traversability_from_bags"]


def bag_patch_set(bag: str, *, config: Config) -> tuple[PatchSet, dict]:
    """Task: the labelled patch set of one demonstration bag, and what the model file records
    of the bag (flavour, presses, frames, read and patch times).

    Parameters
    ----------
    bag : str
        ROS 1 ``.bag`` or ROS 2 bag folder, at a path this process can read.
    config : Config
        Topics, camera, ``grid`` and ``labelling`` (as for one bag).

    Returns
    -------
    PatchSet, dict
    """
    log, ps, labels_info, times = bag_patches(bag, config, show_progress=False)
    info = {"bag": str(bag), "bag_flavour": log.meta.get("flavour"), "n_patches": len(ps),
            "n_untraversable": int(ps.untraversable.sum()), "counts": ps.counts,
            "presses": int(np.asarray(log.button_stamps_ns).size),
            "presses_without_patches": ps.meta.get("presses_without_patches", []),
            "frames": log_frames(log), **labels_info, **times}
    return ps, info


def concatenate_patch_sets(sets: list[PatchSet]) -> PatchSet:
    """The patches of ``sets`` one after the other (their per-patch arrays concatenated).

    ``config`` is the first set's (all were built with one configuration); ``counts`` are
    summed key by key where they are numbers; ``meta["patches_per_set"]`` gives each set's size.

    Raises
    ------
    InputError
        No set, or sets of different patch sizes.
    """
    if not sets:
        raise InputError("no patch set to concatenate")
    widths = {s.heights.shape[1] for s in sets}
    if len(widths) > 1:
        raise InputError(f"the patch sets have different patch sizes ({sorted(widths)} cells)")
    arrays = {k: np.concatenate([getattr(s, k) for s in sets]) for k in PatchSet._ARRAYS}
    counts: dict = {}
    for s in sets:
        for k, v in s.counts.items():
            if isinstance(v, int | float) and not isinstance(v, bool):
                counts[k] = counts.get(k, 0) + v
    meta = {"patches_per_set": [len(s) for s in sets]}
    return PatchSet(**arrays, config=dict(sets[0].config), counts=counts, meta=meta)


def train_traversability_from_bags(bags: list[str | Path], out_model: str | Path, *,
                                   config: Config | None = None, method: str = "gpc_height",
                                   random_state: int = 0, force: bool = False,
                                   params: dict | None = None, selection: str = "grid",
                                   max_train: int | None = 2000, n_select: int = 400,
                                   scheduler: Any = None) -> dict:
    """Train one traversability model on the patches of several demonstration bags.

    Parameters
    ----------
    bags : list of str or Path
        Demonstration bags (ROS 1 ``.bag`` or ROS 2 folders), each given once.
    out_model : str or Path
        Model file to write (``.npz``).
    config : Config, optional
        One configuration for every bag (``terragp.config.load_config(FILE)``).
    method, random_state, force, params, selection, max_train, n_select
        As :func:`terragp.terrain.from_bag.train_traversability_from_bag`.
    scheduler : None, str, dask.distributed.Client or TaskRunner
        Where the per-bag patch building and the grid search's fits run (default here,
        serial; ``"local"``, ``"tcp://HOST:PORT"``): the same model wherever.

    Returns
    -------
    dict
        ``model``, ``method``, ``params``, ``n_patches``, ``n_untraversable``, ``n_train``,
        ``selection``, ``bags`` (per bag: patches, presses, read and patch seconds),
        ``patches_s`` (wall time of the per-bag stage), ``select_s``, ``train_s``,
        ``training_data_sha256``.

    Raises
    ------
    InputError
        Fewer than one bag, a bag given twice, no labelled patch or one class only over all
        bags; an unknown scheduler.
    OutputExistsError
        ``out_model`` exists and ``force`` is false (checked before any bag is read).
    """
    cfg = check_training_arguments(method, config, n_select, params, selection)
    names = [str(b) for b in bags]
    if not names:
        raise InputError("no bag to train on")
    seen: dict[Path, str] = {}
    for b in names:
        key = Path(b).resolve()
        if key in seen:
            raise InputError(f"bag {b} is given twice (as {seen[key]}); give each bag once")
        seen[key] = b
    with output_lock(out_model), task_runner(scheduler) as run:
        out = check_output_file(out_model, force)
        t0 = time.perf_counter()
        per_bag = run.map(bag_patch_set, [(b,) for b in names], shared={"config": cfg},
                          desc="bags (read and patches)", unit="bag")
        patches_s = time.perf_counter() - t0
        ps = concatenate_patch_sets([p for p, _ in per_bag])
        infos = [i for _, i in per_bag]
        y = ps.y
        n_pos = int(y.sum())
        if n_pos == 0 or n_pos == len(ps):
            which = ("labelled patch" if len(ps) == 0 else
                     "untraversable example" if n_pos == 0 else "traversable example")
            each = [(i["bag"], i["n_patches"], i["n_untraversable"]) for i in infos]
            raise InputError(f"the {len(names)} bags give {len(ps)} labelled patches and no "
                             f"{which} (bag, patches, untraversable: {json.dumps(each)}); a "
                             "classifier needs both classes")
        X = ps.features(REPRESENTATION[method])
        fit = fit_traversability(X, y, method, params=params, selection=selection,
                                 max_train=max_train, n_select=n_select,
                                 random_state=int(random_state), scheduler=run)
        idx = fit.train_index
        training = {"source": "bags", "n_patches": len(ps), "n_untraversable": n_pos,
                    "counts": ps.counts, "bags": infos}
        _, sha = save_traversability_model(
            out, fit.classifier, X[idx], y[idx], patch_config=cfg.grid,
            label_config=cfg.labelling, selection=fit.selection, training=training,
            frames=infos[0]["frames"],
            feature_spec_extra={"topics": asdict(cfg.topics), "joy_button": cfg.joy.button},
            force=force)
    return {"model": str(out), "method": method, "params": fit.params, "n_patches": len(ps),
            "n_untraversable": n_pos, "n_train": int(idx.size),
            "selection": fit.selection.get("selection"),
            "bags": [{k: i[k] for k in ("bag", "n_patches", "n_untraversable", "presses",
                                        "read_s", "patches_s")} for i in infos],
            "patches_s": patches_s, "select_s": fit.select_s, "train_s": fit.train_s,
            "training_data_sha256": sha}
