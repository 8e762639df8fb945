"""Benchmark: the batched rollout of B candidate command sequences (what an MPC planner needs).

Trains (not timed) the hierarchical terrain velocity models of the simulated training drives
(1500 cases per terrain; ``--quick``: 300), sparse with ``--n-inducing M`` inducing inputs
(default 50; ``--n-inducing 0``: exact GPs), then times, with one BLAS thread:

* ``rollout(model, commands[B, T, 2])`` (:func:`terragp.motion.rollout.rollout`) for B random
  command sequences of T steps (default 1000 x 30; side speeds drawn around a forward drive),
  the median over ``--repeats``;
* the same sequences one at a time through the single-sequence predictor
  (:func:`terragp.motion.pipeline.velocity_step`, T steps per sequence), on ``--loop`` of them
  (default 50), scaled to B: the ratio is loop time / batched time.

Wall and CPU (``time.process_time``) times are both printed: on a shared machine the CPU time
is the closer estimate of the time on a quiet one. It checks that the batch equals the single
calls on those sequences (largest difference of the means). Run:
``python benchmarks/rollout.py [--quick] [--batch 1000] [--steps 30] [--n-inducing 50]
[--repeats 5] [--loop 50] [--terrain NAME]``; prints a table and a JSON line.
Target (issue 12): 1000 sequences x 30 steps in at most 0.5 s.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="300 cases per model instead of 1500")
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--n-inducing", type=int, default=50, help="0: exact GPs")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--loop", type=int, default=50,
                    help="sequences timed one at a time (the ratio is scaled to --batch)")
    ap.add_argument("--terrain", default=None, help="terrain model (default: the first)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _run(args)


def _run(args) -> int:
    from terragp.motion.dataset import drive_dataset
    from terragp.motion.pipeline import initial_pose_state, velocity_step
    from terragp.motion.rollout import rollout
    from terragp.motion.velocity import fit_terrain_models
    from terragp.sim.drives import simulate_training_drives

    n = 300 if args.quick else 1500
    m = None if args.n_inducing == 0 else int(args.n_inducing)
    t0 = time.perf_counter()
    train = simulate_training_drives(n, random_state=args.seed)
    ds = {k: drive_dataset(v) for k, v in train.items()}
    models = fit_terrain_models({k: (d.X, d.Y) for k, d in ds.items()}, n_max=n,
                                random_state=args.seed, n_inducing=m)
    t_train = time.perf_counter() - t0
    terrain = args.terrain or sorted(models)[0]
    model = models[terrain]
    rng = np.random.default_rng(args.seed)
    B, T = int(args.batch), int(args.steps)
    v = rng.uniform(0.2, 1.2, (B, 1, 1)) + 0.1 * np.cumsum(rng.normal(size=(B, T, 1)), axis=1)
    w = 0.3 * np.cumsum(rng.normal(size=(B, T, 1)), axis=1) / np.sqrt(T)
    cmds = np.concatenate([v - 0.3 * w, v + 0.3 * w], axis=2)  # (l, r) side speeds
    dt = 0.3
    start = initial_pose_state()
    rollout(model, cmds[:2], start, dt)  # compile the model (cached on it)
    times, cpu = [], []
    for _ in range(args.repeats):
        a, c = time.perf_counter(), time.process_time()
        res = rollout(model, cmds, start, dt)
        times.append(time.perf_counter() - a)
        cpu.append(time.process_time() - c)
    t_batch = float(np.median(times))

    L = min(int(args.loop), B)
    a, c = time.perf_counter(), time.process_time()
    loop_means = np.empty((L, T, 3))
    for b in range(L):
        st = start
        lp = rp = 0.0
        for t in range(T):
            st, *_ = velocity_step(st, model, np.array([lp, cmds[b, t, 0], rp, cmds[b, t, 1]]),
                                   dt)
            loop_means[b, t] = st.mean[:3]
            lp, rp = cmds[b, t]
    t_loop = (time.perf_counter() - a) * B / L
    cpu_loop = (time.process_time() - c) * B / L
    out = {
        "batch": B, "steps": T, "cases_per_model": n, "n_inducing": m or "exact",
        "terrain": terrain, "model_levels": 2 if getattr(model, "prior", None) else 1,
        "rollout_s_median": round(t_batch, 4),
        "rollout_s_min": round(float(np.min(times)), 4),
        "rollout_cpu_s_median": round(float(np.median(cpu)), 4),
        "per_sequence_step_us": round(1e6 * t_batch / (B * T), 3),
        "single_call_loop_s_scaled": round(t_loop, 3),
        "ratio_loop_to_batched": round(t_loop / t_batch, 1),
        "ratio_loop_to_batched_cpu": round(cpu_loop / float(np.median(cpu)), 1),
        "max_mean_difference_to_single_calls": float(np.max(np.abs(res.mean[:L] - loop_means))),
        "target_s": 0.5,
        "training_s": round(t_train, 1),
        "blas_threads": 1,
        "machine": (f"{platform.machine()}, {os.cpu_count()} CPUs, "
                    f"Python {platform.python_version()}"),
    }
    wd = max(len(k) for k in out)
    for k, val in out.items():
        print(f"{k:<{wd}}  {val}")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
