"""Monte Carlo check of the UKF's 2-sigma ellipses (issue 9, item 5).

For each seed: simulated training drives, one GP velocity model per terrain, three 10 s segments
of a simulated test drive (standing start on field, moving starts on grass and asphalt); the
same GP rolled out by Monte Carlo on the unicycle model (each rollout samples ``(v, omega)``
from the GP's predictive Gaussian at its own inputs) against the UKF's predicted ellipse at the
horizon (:mod:`terragp.evaluation.ukf_monte_carlo`). Prints, per noise form of the UKF step
(``augmented``: augmented sigma points, the pipeline's default; ``linearised``: ``J var J^T``),
the share of Monte Carlo end points inside the 2-sigma ellipse, per segment and as mean +- sd
over all segments and seeds; a Gaussian puts ``1 - exp(-2) = 0.865`` there.

Run: ``python benchmarks/ukf_monte_carlo.py [--seed 0] [--n-seeds 5] [--rollouts 2000]
[--n-cases 300] [--horizon 10]``. Prints a table and a JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    ap.add_argument("--n-seeds", type=int, default=1, help="seeds seed, seed + 1, ... (default 1)")
    ap.add_argument("--rollouts", type=int, default=2000, help="Monte Carlo rollouts (2000)")
    ap.add_argument("--n-cases", type=int, default=300,
                    help="training cases per terrain model (300)")
    ap.add_argument("--horizon", type=float, default=10.0, help="horizon in s (10)")
    args = ap.parse_args(argv)

    from terragp.evaluation.ukf_monte_carlo import GAUSSIAN_2SIGMA_SHARE, monte_carlo_check
    from terragp.motion.pipeline import NOISE_FORMS

    t0 = time.perf_counter()
    rows = []
    for s in range(args.seed, args.seed + args.n_seeds):
        r = monte_carlo_check(s, n_cases=args.n_cases, n_rollouts=args.rollouts,
                              horizon_s=args.horizon)
        for seg in r["segments"]:
            rows.append({"seed": s, **seg})
            print(f"seed {s}  {seg['terrain']:<8} k0={seg['k0']:<4}"
                  + "".join(f"  {f} {seg[f'fraction.{f}']:.4f}" for f in NOISE_FORMS)
                  + f"  (MC/UKF sd ratio {seg['sd_ratio.augmented']:.3f}, mean offset "
                    f"{seg['mean_offset_sd.augmented']:.3f} sd)", flush=True)
    summary: dict = {"target": round(GAUSSIAN_2SIGMA_SHARE, 4), "n_cases": args.n_cases,
                     "rollouts": args.rollouts, "horizon_s": args.horizon,
                     "seeds": list(range(args.seed, args.seed + args.n_seeds)),
                     "n_segments": len(rows)}
    for f in NOISE_FORMS:
        v = np.array([r[f"fraction.{f}"] for r in rows])
        summary[f"fraction.{f}.mean"] = round(float(v.mean()), 4)
        summary[f"fraction.{f}.sd"] = round(float(v.std(ddof=1)) if v.size > 1 else 0.0, 4)
        summary[f"fraction.{f}.max_abs_dev"] = round(float(np.max(np.abs(
            v - GAUSSIAN_2SIGMA_SHARE))), 4)
        print(f"{f:<11} fraction inside 2 sigma: {v.mean():.4f} +- "
              f"{summary[f'fraction.{f}.sd']:.4f} (target {GAUSSIAN_2SIGMA_SHARE:.4f}; "
              f"largest deviation {summary[f'fraction.{f}.max_abs_dev']:.4f})")
    summary["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
