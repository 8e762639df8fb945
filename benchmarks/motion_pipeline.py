"""Benchmark: the streaming dynamic approach of seed 001 on the paper-sized problem.

Trains (not timed) three terrain velocity models of 1500 cases each (two GPs per terrain), the
multi-class GP terrain classifier on the simulated training windows, then replays the 190-position
test drive (about a minute: 100 Hz IMU, 3 Hz commands) through
:class:`terragp.motion.pipeline.DynamicPredictor` and times it:

* real-time factor = drive duration / wall time of the whole replay (classification, Bayes
  filter, GP prediction, UKF);
* per-command-step latency (GP prediction + UKF) and per-classification latency (FFT, GPC, Bayes
  filter): median and 95th percentile.

Run: ``python benchmarks/motion_pipeline.py [--quick] [--repeats 3] [--noise augmented|linearised]
[--initial-terrain NAME]``. Prints a table and a JSON line. The paper found the GP approach's run
time "a serious issue"; the target here is at least 100x real time on a 2-core machine.

``--compare`` replays, interleaved in one process (so under the same machine load), the default
predictor (augmented sigma points, the prior mixture before the first classification) and the
former one (``noise="linearised"``, the alphabetically first terrain before the first
classification), and prints both real-time factors and their ratio.

``--n-inducing M`` makes the velocity GPs sparse (VFE, M inducing inputs, the same
hyperparameters); ``--vs-exact`` then also fits the exact models and replays both, interleaved,
printing both real-time factors, their ratio and the largest difference of the predicted
positions. Besides the whole replay the command steps alone are timed (``steps_*``: the sum of
the per-step latencies) and the classifications alone (``classification_total_s``).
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
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", default="augmented", choices=["augmented", "linearised"],
                    help="how the GP variance enters the UKF (default augmented)")
    ap.add_argument("--initial-terrain", default=None,
                    help="model before the first classification (default: the prior mixture)")
    ap.add_argument("--compare", action="store_true",
                    help="also time the former predictor (linearised, first terrain), interleaved")
    ap.add_argument("--n-inducing", type=int, default=None,
                    help="sparse velocity GPs with this many inducing inputs (default exact)")
    ap.add_argument("--vs-exact", action="store_true",
                    help="with --n-inducing: also replay the exact models, interleaved")
    ap.add_argument("--blas-threads", type=int, default=1,
                    help="BLAS threads (1: a robot runs the pipeline on one core; 0: library "
                         "default)")
    args = ap.parse_args(argv)
    if args.blas_threads > 0:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(args.blas_threads):
            return _run(args)
    return _run(args)


def _run(args) -> int:
    from terragp.evaluation.motion_reproduce import _train_windows
    from terragp.motion.dataset import drive_dataset
    from terragp.motion.features import DEFAULT_TAU_MPS
    from terragp.motion.pipeline import DynamicPredictor, initial_pose_state
    from terragp.motion.terrain_classifier import GPTerrainClassifier
    from terragp.motion.velocity import fit_terrain_models
    from terragp.sim.drives import simulate_test_drive, simulate_training_drives

    n = 300 if args.quick else 1500
    t0 = time.perf_counter()
    train = simulate_training_drives(n, random_state=args.seed)
    test = simulate_test_drive(190, random_state=args.seed + 1)
    ds = {k: drive_dataset(v) for k, v in train.items()}
    models = fit_terrain_models({k: (d.X, d.Y) for k, d in ds.items()}, n_max=n,
                                random_state=args.seed, n_inducing=args.n_inducing)
    exact_models = None
    if args.vs_exact and args.n_inducing is not None:
        exact_models = fit_terrain_models({k: (d.X, d.Y) for k, d in ds.items()}, n_max=n,
                                          random_state=args.seed)
    F, L, G = _train_windows(train, DEFAULT_TAU_MPS)
    # the confusion matrix does not change the timing: skip its cross validation here
    clf = GPTerrainClassifier(n_max=n, cv_folds=0, random_state=args.seed).fit(F, L, groups=G)
    t_train = time.perf_counter() - t0
    tds = drive_dataset(test)
    t_imu = np.asarray(test.imu.stamp_ns)
    az = test.imu.linear_acceleration[:, 2]
    cut = np.searchsorted(t_imu, tds.stamp_ns, side="right")
    duration_s = (t_imu[-1] - t_imu[0]) * 1e-9

    configs = {"run": {"noise": args.noise, "initial_terrain": args.initial_terrain}}
    if args.compare:
        configs["former"] = {"noise": "linearised", "initial_terrain": str(clf.classes_[0])}
    other_walls: list[float] = []
    walls, step_lat, cls_lat = [], [], []
    exact_walls, exact_steps = [], []
    step_sums: list[float] = []
    cpus: list[float] = []
    cls_sums: list[float] = []
    max_dpos = 0.0
    for _ in range(args.repeats):
        if exact_models is not None:
            q = DynamicPredictor(clf, exact_models, start=initial_pose_state(*tds.pose_xyt[0]),
                                 **configs["run"])
            lo = 0
            ssum = 0.0
            traj_exact = []
            w0 = time.perf_counter()
            for k in range(tds.stamp_ns.size - 1):
                q.add_imu(t_imu[lo : cut[k]], az[lo : cut[k]])
                lo = cut[k]
                a = time.perf_counter()
                q.add_command(int(tds.stamp_ns[k]), tds.left[k], tds.right[k])
                ssum += time.perf_counter() - a
                traj_exact.append(q.state.mean[:2])
            q.add_imu(t_imu[lo:], az[lo:])
            exact_walls.append(time.perf_counter() - w0)
            exact_steps.append(ssum)
        if args.compare:
            q = DynamicPredictor(clf, models, start=initial_pose_state(*tds.pose_xyt[0]),
                                 **configs["former"])
            lo = 0
            w0 = time.perf_counter()
            for k in range(tds.stamp_ns.size - 1):
                q.add_imu(t_imu[lo : cut[k]], az[lo : cut[k]])
                lo = cut[k]
                q.add_command(int(tds.stamp_ns[k]), tds.left[k], tds.right[k])
            q.add_imu(t_imu[lo:], az[lo:])
            other_walls.append(time.perf_counter() - w0)
        p = DynamicPredictor(clf, models, start=initial_pose_state(*tds.pose_xyt[0]),
                             **configs["run"])
        lo = 0
        ssum = csum = 0.0
        traj = []
        c0 = time.process_time()
        w0 = time.perf_counter()
        for k in range(tds.stamp_ns.size - 1):
            # a classification latency: an IMU batch (about 33 samples) that completed a window
            n0 = len(p.classifications)
            a = time.perf_counter()
            p.add_imu(t_imu[lo : cut[k]], az[lo : cut[k]])
            if len(p.classifications) > n0:
                cls_lat.append(time.perf_counter() - a)
                csum += cls_lat[-1]
            lo = cut[k]
            a = time.perf_counter()
            p.add_command(int(tds.stamp_ns[k]), tds.left[k], tds.right[k])
            ssum += time.perf_counter() - a
            if k > 0:
                step_lat.append(time.perf_counter() - a)
            traj.append(p.state.mean[:2])
        p.add_imu(t_imu[lo:], az[lo:])
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
        step_sums.append(ssum)
        cls_sums.append(csum)
        if exact_models is not None:
            max_dpos = max(max_dpos, float(np.max(np.abs(np.array(traj)
                                                          - np.array(traj_exact)))))

    wall = float(np.median(walls))
    res = {
        "cases_per_model": n,
        "classifier_windows": (int(clf.model_.X_train_.shape[0])
                               if hasattr(clf.model_, "X_train_") else None),
        "drive_s": round(duration_s, 2),
        "command_steps": int(tds.stamp_ns.size),
        "classifications_per_run": len(cls_lat) // max(args.repeats, 1),
        "replay_wall_s": round(wall, 4),
        "real_time_factor": round(duration_s / wall, 1),
        "replay_cpu_s": round(float(np.median(cpus)), 4),
        "real_time_factor_cpu": round(duration_s / float(np.median(cpus)), 1),
        "step_latency_ms_median": round(1e3 * float(np.median(step_lat)), 3),
        "step_latency_ms_p95": round(1e3 * float(np.percentile(step_lat, 95)), 3),
        "classification_latency_ms_median": (round(1e3 * float(np.median(cls_lat)), 3)
                                             if cls_lat else None),
        "classification_latency_ms_p95": (round(1e3 * float(np.percentile(cls_lat, 95)), 3)
                                          if cls_lat else None),
        "steps_wall_s": round(float(np.median(step_sums)), 4),
        "steps_real_time_factor": round(duration_s / float(np.median(step_sums)), 1),
        "classification_total_s": round(float(np.median(cls_sums)), 4),
        "n_inducing": args.n_inducing,
        "noise": args.noise,
        "initial_terrain": args.initial_terrain or "prior mixture",
        "training_s": round(t_train, 1),
        "blas_threads": args.blas_threads or "default",
        "machine": (f"{platform.machine()}, {os.cpu_count()} CPUs, "
                    f"Python {platform.python_version()}"),
    }
    if exact_walls:
        ew = float(np.median(exact_walls))
        res["exact_real_time_factor"] = round(duration_s / ew, 1)
        res["exact_steps_real_time_factor"] = round(duration_s / float(np.median(exact_steps)), 1)
        res["wall_ratio_exact_to_sparse"] = round(ew / wall, 2)
        res["steps_ratio_exact_to_sparse"] = round(float(np.median(exact_steps))
                                                   / float(np.median(step_sums)), 2)
        res["max_position_difference_to_exact_m"] = round(max_dpos, 4)
    if args.compare:
        ow = float(np.median(other_walls))
        res["former_real_time_factor"] = round(duration_s / ow, 1)
        res["wall_ratio_to_former"] = round(wall / ow, 3)
    w = max(len(k) for k in res)
    for k, v in res.items():
        print(f"{k:<{w}}  {v}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
