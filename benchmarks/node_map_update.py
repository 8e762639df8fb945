"""Benchmark: the live node's map update per cloud, and its online update after one press.

1. **Map update per cloud** (``terragp node traversability``'s map thread,
   :meth:`terragp.terrain.live_map.LiveTraversabilityMap.add_cloud`) at the default map size
   (a grid growing with the clouds, 0.5 m cells, 8 headings) over a simulated demonstration bag
   (``--quick``: the 20 m arena, 45 m, 304 clouds), each cloud placed as the node places it
   (:func:`terragp.terrain.placed_clouds` of the bag's log), with the bag's own model (fixed
   hyperparameters, trained here). Median and 95th percentile; the reference in the same
   process is the offline map of the same bag (:func:`terragp.terrain.map_demonstration`).
   Target: <= 100 ms at the 95th percentile on the 2-core machine.
2. **Online update with one press** (the node's learner): ``deepcopy(classifier).update(X50,
   y50)`` of a sparse ``gpc_height`` classifier (m = 500 inducing inputs) trained on 5000
   patches (``make_problem`` of ``benchmarks/gp_classifier.py``: cell-height-like 25-d
   inputs), then the re-prediction of the map's patches with the new model, which the learner's
   thread does before the map swaps models. Target: the update <= 200 ms.

Usage (from the repository root)::

    python benchmarks/node_map_update.py [--repeats 7] [--out DIR]
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gp_classifier import THETA3, THETA4, make_problem

PARAMS = {"theta1": 0.5, "theta2": 0.3, "theta3": 3.0, "theta4": 0.3}


def _load() -> str:
    la = os.getloadavg()
    return f"load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} on {os.cpu_count()} CPUs"


def map_updates(out: Path) -> dict:
    from terragp._threads import limit_blas_threads
    from terragp.io import read_demonstration_log
    from terragp.sim.arena_bag import simulate_demonstration_bag
    from terragp.terrain.from_bag import train_traversability_from_bag
    from terragp.terrain.live_map import LiveTraversabilityMap
    from terragp.terrain.maps import map_demonstration
    from terragp.terrain.model import load_traversability_model
    from terragp.terrain.patches import placed_clouds

    bag = out / "demo"
    if not bag.exists():
        simulate_demonstration_bag(bag, quick=True, random_state=0)
    if not (out / "model.npz").exists():
        train_traversability_from_bag(bag, out / "model.npz", params=PARAMS)
    tm = load_traversability_model(out / "model.npz")
    log = read_demonstration_log(bag)
    clouds, stamps = placed_clouds(log)
    lm = LiveTraversabilityMap(tm.patch_config, tm.representation, tm.predict_proba, 0.5)
    ms = []
    with limit_blas_threads(1):
        t_all = time.perf_counter()
        for c, s in zip(clouds, stamps, strict=True):
            t0 = time.perf_counter()
            lm.add_cloud(c, s)
            ms.append(1e3 * (time.perf_counter() - t0))
        live_s = time.perf_counter() - t_all
    t0 = time.perf_counter()
    off = map_demonstration(log, tm, resolution_m=0.5)
    offline_s = time.perf_counter() - t0
    m = lm.current()
    return {"clouds": len(ms), "cells": int(m.probability.size),
            "known": int(np.isfinite(m.probability).sum()),
            "offline_known": int(np.isfinite(off.probability).sum()),
            "median_ms": statistics.median(ms), "p95_ms": float(np.percentile(ms, 95)),
            "max_ms": max(ms), "live_total_s": live_s, "offline_map_s": offline_s,
            "lmap": lm}


def online_update(repeats: int, lmap) -> dict:
    from terragp._threads import limit_blas_threads
    from terragp.terrain.classifiers import TraversabilityClassifier

    n = 5000
    X, y, _, _ = make_problem(n + 50 * repeats, 10, 25, 0)
    params = {"theta1": 1.0, "theta2": 1.0, "theta3": THETA3, "theta4": THETA4,
              "n_inducing": 500}
    base = TraversabilityClassifier("gpc_height", params).fit(X[:n], y[:n])
    upd, pred = [], []
    with limit_blas_threads(1):
        for r in range(repeats):
            lo = n + 50 * r
            t0 = time.perf_counter()
            new = copy.deepcopy(base).update(X[lo:lo + 50], y[lo:lo + 50])
            upd.append(1e3 * (time.perf_counter() - t0))
            snap = lmap.snapshot()
            t0 = time.perf_counter()
            lmap.predict_snapshot(snap, new.predict_proba)
            pred.append(1e3 * (time.perf_counter() - t0))
    patches = int(np.all(np.isfinite(snap.heights), axis=3).sum())
    return {"update_median_ms": statistics.median(upd), "update_max_ms": max(upd),
            "repredict_median_ms": statistics.median(pred), "patches": patches}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default=None, help="folder for the bag and model (default temp)")
    a = ap.parse_args()
    os.environ.setdefault("TERRAGP_NO_PROGRESS", "1")
    out = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="terragp_node_bench_"))
    out.mkdir(parents=True, exist_ok=True)
    print(f"before: {_load()}")
    r = map_updates(out)
    print(f"map update per cloud ({r['clouds']} clouds, growing grid of {r['cells']} cells "
          f"at 0.5 m, 8 headings; {r['known']} known, offline {r['offline_known']}): median "
          f"{r['median_ms']:.0f} ms, p95 {r['p95_ms']:.0f} ms, max {r['max_ms']:.0f} ms "
          f"(target p95 <= 100 ms); all clouds {r['live_total_s']:.1f} s against "
          f"{r['offline_map_s']:.1f} s for the offline map of the whole bag "
          f"(ratio {r['live_total_s'] / r['offline_map_s']:.2f})")
    print(f"after the map: {_load()}")
    u = online_update(a.repeats, r["lmap"])
    print(f"online update, one press (+50 labels) into a sparse gpc_height of 5000 (m 500), "
          f"{a.repeats} repeats: median {u['update_median_ms']:.0f} ms (max "
          f"{u['update_max_ms']:.0f}; target <= 200 ms); re-prediction of the map's "
          f"{u['patches']} patches with the new model (learner thread) median "
          f"{u['repredict_median_ms']:.0f} ms")
    print(f"after: {_load()}")


if __name__ == "__main__":
    main()
