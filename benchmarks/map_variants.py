"""Experiment: two changes to the map's learner, scored against the simulator's ground truth.

Not a speed benchmark: it redraws ``terragp traversability reproduce``'s map of a seed with
variants of the two noise-aware GPCs (docs/traversability.md, "Two things tried"):

1. **Training at more headings.** Every driven (traversable) patch is also added turned by
   180 degrees (``rev``: the robot could have driven it backwards), or by 90, 180 and 270 degrees
   (``quarter``: driven terrain is safe at every heading, as the map's ground truth assumes).
   Press patches keep their own heading only: a step the robot could not climb may be one it
   could drive down.
2. **The mean of the two robust GPCs' maps** (``p = (p_height + p_gestalt) / 2`` per cell and
   heading, the worst heading taken after the mean).

Each map model uses the fold-median hyperparameters of a finished ``reproduce`` run of the same
seed (``--from DIR``: its ``metrics.json``), and is scored as ``reproduce`` scores its maps
(:func:`terragp.evaluation.traversability_mapscore.map_scores`, ground truth in the map's
odometry frame). Nothing here feeds back into the library's defaults.

Usage (from the repository root)::

    terragp traversability reproduce --seed 0 --out /tmp/r0
    python benchmarks/map_variants.py --seed 0 --from /tmp/r0
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

METHODS = ("gpc_height_robust", "gpc_gestalt_robust", "heuristic_gestalt")
TURNS = {"own": [], "rev": [4], "quarter": [2, 4, 6]}  # k of 8 headings: 2 pi k / 8


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--from", dest="run", required=True,
                    help="folder of a finished `terragp traversability reproduce --seed S` run")
    args = ap.parse_args()

    from terragp._threads import limit_blas_threads
    from terragp.evaluation.traversability_mapscore import ground_truth_map, map_scores
    from terragp.evaluation.traversability_protocol import ExperimentConfig
    from terragp.evaluation.traversability_reproduce import reproduction_map_patches
    from terragp.sim import arena_from_log, simulate_demonstration
    from terragp.terrain.classifiers import REPRESENTATION, with_inducing
    from terragp.terrain.labels import DRIVEN
    from terragp.terrain.maps import traversability_map
    from terragp.terrain.patches import build_patch_set
    from terragp.terrain.training import fit_traversability

    metrics = json.loads((Path(args.run) / "metrics.json").read_text())
    if int(metrics.get("seed", -1)) != args.seed or metrics.get("quick"):
        raise SystemExit(f"{args.run} is not a default-size run of seed {args.seed}")
    cfg = ExperimentConfig()
    t0 = time.perf_counter()
    log = simulate_demonstration(random_state=args.seed)
    arena = arena_from_log(log)
    ps = build_patch_set(log, arena=arena, n_headings=8, show_progress=False)
    h = arena.half_extent_m
    grid = reproduction_map_patches(log, cfg, (-h, h, -h, h))
    print(f"seed {args.seed}: {len(ps)} patches at 8 headings, map grid "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)
    gt = None
    per_heading: dict[str, np.ndarray] = {}
    print(f"{'method':20s} {'training':8s} {'n_train':>7s} {'ROC AUC':>8s} "
          f"{'p hazard':>8s} {'p safe':>7s} {'coverage':>8s}")

    def report(name: str, turn: str, n: int, p: np.ndarray) -> None:
        s = map_scores(p, gt)
        print(f"{name:20s} {turn:8s} {n:7d} {s['roc_auc_vs_ground_truth']:8.4f} "
              f"{s['median_p_untraversable_at_untraversable']:8.3f} "
              f"{s['median_p_untraversable_at_traversable']:7.3f} {s['coverage']:8.3f}",
              flush=True)

    with limit_blas_threads(1):
        for m in METHODS:
            rep = REPRESENTATION[m]
            X0, XK, y0 = ps.features(rep), ps.features_at_headings(rep), ps.y
            driven = (ps.source == DRIVEN) & (y0 == 0)
            for turn, ks in (TURNS.items() if m.endswith("_robust") else [("own", [])]):
                Xs, ys = [X0], [y0]
                for k in ks:  # the driven patches turned by 2 pi k / 8, where complete
                    ok = driven & np.all(np.isfinite(XK[k]), axis=1)
                    Xs.append(XK[k][ok])
                    ys.append(np.zeros(int(ok.sum()), dtype=np.int64))
                X, y = np.concatenate(Xs), np.concatenate(ys)
                params = with_inducing(m, dict(metrics[m]["hyperparameters_median"]), len(y),
                                       cfg.map_n_inducing)
                fit = fit_traversability(X, y, m, params=params, max_train=None,
                                         random_state=args.seed, blas_threads=1)
                tmap = traversability_map(None, fit.classifier.predict_proba, rep,
                                          patches=grid)
                if gt is None:
                    gt, _ = ground_truth_map(arena, log, tmap.x_m, tmap.y_m,
                                             cfg.map_resolution_m, tmap.heading_rad,
                                             frame="odom", headings_rad=tmap.headings,
                                             cell_stamp_ns=grid.cell_stamp_ns)
                if turn == "own":
                    per_heading[m] = tmap.probability_per_heading
                report(m, turn, len(y), tmap.probability)
    mean = 0.5 * (per_heading["gpc_height_robust"] + per_heading["gpc_gestalt_robust"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # cells with no complete heading
        worst = np.nanmax(mean, axis=0)  # the map's rule: the worst heading
    report("mean of robust GPCs", "own", len(ps), worst)


if __name__ == "__main__":
    main()
