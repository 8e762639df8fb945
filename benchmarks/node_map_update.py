"""Benchmark: the live node's map update per cloud, and its online update after one press.

1. **Map update per cloud** (``terragp node traversability``'s map thread,
   :meth:`terragp.terrain.live_map.LiveTraversabilityMap.add_cloud`) at the default map size
   (a grid growing with the clouds, 0.5 m cells, 8 headings) over a simulated demonstration bag
   (``--quick``: the 20 m arena, 45 m, 304 clouds, one every 0.5 s), each cloud placed as the
   node places it (:func:`terragp.terrain.placed_clouds` of the bag's log, the robot at the
   odometry's position), with the bag's own model (fixed hyperparameters, trained here):

   - with the node's refresh budget (``map.refresh_points``, default
     :data:`~terragp.terrain.live_map.DEFAULT_REFRESH_POINTS`), clouds back to back (no time
     between them to refresh: the most cells left stale), then :meth:`flush`; the flushed map
     is compared with the offline map of the same bag on the same grid
     (:func:`terragp.terrain.map_demonstration`, also the time reference in this process);
   - without a budget (``refresh_points=None``: every cloud refreshes every stale cell, the
     map exact after each cloud);
   - with the budget at ``--rate`` times the bag's own pace, refreshing between clouds as the
     node's map thread does: the stale cells at each cloud's arrival.

   Median, 95th percentile and max. Target: <= 100 ms at the 95th percentile on the 2-core
   machine.
2. **Online update with one press** (the node's learner): ``deepcopy(classifier).update(X50,
   y50)`` of a sparse ``gpc_height`` classifier (m = 500 inducing inputs) trained on 5000
   patches (``make_problem`` of ``benchmarks/gp_classifier.py``: cell-height-like 25-d
   inputs), then the re-prediction of the map's patches with the new model, which the learner's
   thread does before the map swaps models. Target: the update <= 200 ms.

Usage (from the repository root)::

    python benchmarks/node_map_update.py [--repeats 7] [--rate 1] [--out DIR]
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


def _pct(ms: list[float]) -> dict:
    return {"median_ms": statistics.median(ms), "p95_ms": float(np.percentile(ms, 95)),
            "max_ms": max(ms)}


def _replay(tm, clouds, stamps, robot, refresh_points, rate: float = 0.0) -> dict:
    """Add the clouds one by one (back to back, or at ``rate`` x the bag's pace refreshing
    stale cells in between), then flush."""
    from terragp.terrain.live_map import LiveTraversabilityMap

    lm = LiveTraversabilityMap(tm.patch_config, tm.representation, tm.predict_proba, 0.5,
                               refresh_points=refresh_points)
    ms, stale = [], []
    t_all = time.perf_counter()
    for i, (c, s) in enumerate(zip(clouds, stamps, strict=True)):
        if rate > 0:  # the stale cells left when this cloud arrives
            due = t_all + (s - stamps[0]) / 1e9 / rate
            while time.perf_counter() < due and lm.stale_cells:
                lm.refresh(refresh_points)
            time.sleep(max(0.0, due - time.perf_counter()))
            stale.append(lm.stale_cells)
        t0 = time.perf_counter()
        r = lm.add_cloud(c, s, robot[i])
        ms.append(1e3 * (time.perf_counter() - t0))
        if rate <= 0:
            stale.append(r["stale_cells"])
    live_s = time.perf_counter() - t_all
    t0 = time.perf_counter()
    lm.flush()
    return {"lmap": lm, **_pct(ms), "live_s": live_s, "flush_s": time.perf_counter() - t0,
            "stale_median": float(np.median(stale)), "stale_max": int(max(stale))}


def map_updates(out: Path, rate: float) -> dict:
    from terragp._threads import limit_blas_threads
    from terragp.io import read_demonstration_log
    from terragp.sim.arena_bag import simulate_demonstration_bag
    from terragp.terrain.from_bag import train_traversability_from_bag
    from terragp.terrain.gravity import interpolate_poses
    from terragp.terrain.live_map import DEFAULT_REFRESH_POINTS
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
    robot = interpolate_poses(log.odometry, stamps)[0][:, :2]
    with limit_blas_threads(1):
        budget = _replay(tm, clouds, stamps, robot, DEFAULT_REFRESH_POINTS)
        exact = _replay(tm, clouds, stamps, robot, None)
        paced = (_replay(tm, clouds, stamps, robot, DEFAULT_REFRESH_POINTS, rate)
                 if rate > 0 else None)
    m = budget["lmap"].current()
    h = 0.25  # half a cell: the offline map on the live map's lattice
    ext = (m.x_m[0] - h, m.x_m[-1] + h, m.y_m[0] - h, m.y_m[-1] + h)
    t0 = time.perf_counter()
    off = map_demonstration(log, tm, resolution_m=0.5, extent=ext)
    offline_s = time.perf_counter() - t0
    known, off_known = np.isfinite(m.probability), np.isfinite(off.probability)
    dp = np.abs(m.p_per_heading - off.p_per_heading)
    return {"clouds": len(clouds), "cells": int(m.probability.size), "known": int(known.sum()),
            "offline_known": int(off_known.sum()),
            "same_known": bool(np.array_equal(known, off_known)),
            "max_dp": float(np.nanmax(dp)) if np.isfinite(dp).any() else float("nan"),
            "budget_points": DEFAULT_REFRESH_POINTS, "budget": budget, "exact": exact,
            "paced": paced, "rate": rate, "offline_map_s": offline_s, "lmap": budget["lmap"]}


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
    ap.add_argument("--rate", type=float, default=1.0,
                    help="pace of the refreshing replay, x the bag's (0: skip it)")
    ap.add_argument("--out", default=None, help="folder for the bag and model (default temp)")
    a = ap.parse_args()
    os.environ.setdefault("TERRAGP_NO_PROGRESS", "1")
    out = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="terragp_node_bench_"))
    out.mkdir(parents=True, exist_ok=True)
    print(f"before: {_load()}")
    r = map_updates(out, a.rate)
    b, e, off = r["budget"], r["exact"], r["offline_map_s"]
    print(f"map update per cloud ({r['clouds']} clouds, growing grid of {r['cells']} cells "
          f"at 0.5 m, 8 headings):")
    print(f"  budget {r['budget_points']} points (the node's default), back to back: median "
          f"{b['median_ms']:.0f} ms, p95 {b['p95_ms']:.0f} ms, max {b['max_ms']:.0f} ms "
          f"(target p95 <= 100 ms); stale cells after each cloud median {b['stale_median']:.0f}"
          f", max {b['stale_max']}; flush at the end {b['flush_s']:.2f} s; then {r['known']} "
          f"known cells, offline {r['offline_known']} (same cells: {r['same_known']}), max "
          f"|dp| {r['max_dp']:.1e}; all clouds {b['live_s']:.1f} s + flush = "
          f"{(b['live_s'] + b['flush_s']) / off:.2f} x the offline map ({off:.1f} s)")
    print(f"  no budget (exact after every cloud): median {e['median_ms']:.0f} ms, p95 "
          f"{e['p95_ms']:.0f} ms, max {e['max_ms']:.0f} ms; all clouds {e['live_s']:.1f} s = "
          f"{e['live_s'] / off:.2f} x the offline map")
    if r["paced"] is not None:
        pc = r["paced"]
        print(f"  budget, at {r['rate']:g} x the bag's pace refreshing between clouds: median "
              f"{pc['median_ms']:.0f} ms, p95 {pc['p95_ms']:.0f} ms, max {pc['max_ms']:.0f} "
              f"ms; stale cells when a cloud arrives median {pc['stale_median']:.0f}, max "
              f"{pc['stale_max']}")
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
