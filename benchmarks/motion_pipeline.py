"""Benchmark: the streaming dynamic approach of seed 001 on the paper-sized problem.

Trains (not timed) three terrain velocity models of 1500 cases each (two GPs per terrain), the
multi-class GP terrain classifier on the simulated training windows, then replays the 190-position
test drive (about a minute: 100 Hz IMU, 3 Hz commands) through
:class:`terragp.motion.pipeline.DynamicPredictor` and times it:

* real-time factor = drive duration / wall time of the whole replay (IMU buffering, FFT
  features, classification, Bayes filter, GP prediction, UKF);
* per-command-step latency (GP prediction + UKF) and per-classification latency (FFT, GPC, Bayes
  filter): median and 95th percentile.

Run: ``python benchmarks/motion_pipeline.py [--quick] [--repeats 3] [--noise augmented|linearised]
[--initial-terrain NAME]``. Prints a table and a JSON line.

``--compare`` replays, interleaved in one process (so under the same machine load), the default
predictor (augmented sigma points, the prior mixture before the first classification) and the
former one (``noise="linearised"``, the alphabetically first terrain before the first
classification), and prints both real-time factors and their ratio.

``--n-inducing M`` makes the velocity GPs sparse (VFE, M inducing inputs, the same
hyperparameters); ``--cov-inducing m`` gives the terrain classifier the fast predictor
(:class:`terragp.motion.terrain_classifier.GPTerrainClassifier` ``cov_inducing``: the same
fitted classifier, its predictive covariance projected on m inducing inputs, Gauss-Hermite
probabilities). ``--vs-exact`` then also replays the exact models (exact velocity GPs, the
exact classifier with its 2000-draw Monte Carlo probabilities), interleaved, and prints both
real-time factors (whole replay and command steps alone), their ratios, the largest
difference of the predicted positions, and the MSDE_10 (seed 001's mean segment distance
error, segments of 10 positions) of both against the simulated ground truth, with their
relative difference. ``--seeds S1 S2 ...`` repeats all of it for several simulator seeds
(training and test drives) and adds the mean and standard deviation over the seeds.

With numba installed (the ``[fast]`` extra) the command steps of a sparse model run compiled
(:mod:`terragp.motion._jit_step`; ``step_backend`` in the output says which ran).
``--compare-step`` then also replays the same models with the numpy step (``TERRAGP_JIT=0``),
interleaved, and prints its real-time factor, the ratio and the largest position difference.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from unittest import mock

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="300 cases per model instead of 1500")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help="several simulator seeds (overrides --seed); mean and sd over them")
    ap.add_argument("--noise", default="augmented", choices=["augmented", "linearised"],
                    help="how the GP variance enters the UKF (default augmented)")
    ap.add_argument("--initial-terrain", default=None,
                    help="model before the first classification (default: the prior mixture)")
    ap.add_argument("--compare", action="store_true",
                    help="also time the former predictor (linearised, first terrain), interleaved")
    ap.add_argument("--n-inducing", type=int, default=None,
                    help="sparse velocity GPs with this many inducing inputs (default exact)")
    ap.add_argument("--cov-inducing", type=int, default=None,
                    help="the terrain classifier's fast predictor with this many inducing "
                         "inputs (default exact)")
    ap.add_argument("--compare-step", action="store_true",
                    help="also replay the same models with the numpy command step "
                         "(TERRAGP_JIT=0), interleaved, when the compiled one ([fast]) is used")
    ap.add_argument("--vs-exact", action="store_true",
                    help="also replay the exact models, interleaved, and compare MSDE_10")
    ap.add_argument("--blas-threads", type=int, default=1,
                    help="BLAS threads (1: a robot runs the pipeline on one core; 0: library "
                         "default)")
    args = ap.parse_args(argv)
    if args.blas_threads > 0:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(args.blas_threads):
            return _run(args)
    return _run(args)


def _replay(clf, models, tds, t_imu, az, cut, config, timing: dict | None = None):
    """One replay of the test drive; returns its wall time and fills ``timing`` (the sums and
    latencies of the command steps and classifications, the CPU time, the trajectory)."""
    from terragp.motion.pipeline import DynamicPredictor, initial_pose_state

    p = DynamicPredictor(clf, models, start=initial_pose_state(*tds.pose_xyt[0]), **config)
    lo = 0
    ssum = csum = 0.0
    step_lat, cls_lat, traj = [], [], []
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
    wall = time.perf_counter() - w0
    if timing is not None:
        timing.setdefault("walls", []).append(wall)
        timing.setdefault("cpus", []).append(time.process_time() - c0)
        timing.setdefault("steps", []).append(ssum)
        timing.setdefault("cls", []).append(csum)
        timing.setdefault("step_lat", []).extend(step_lat)
        timing.setdefault("cls_lat", []).extend(cls_lat)
        timing["traj"] = np.array(traj)
        timing["n_cls"] = len(cls_lat)
    return wall


def _ms(x) -> float:
    return round(1e3 * float(x), 3)


def _one_seed(args, seed: int) -> dict:
    from terragp.evaluation import regression as R
    from terragp.evaluation.motion_reproduce import _train_windows
    from terragp.motion.dataset import drive_dataset
    from terragp.motion.features import DEFAULT_TAU_MPS
    from terragp.motion.pipeline import run_dynamic
    from terragp.motion.terrain_classifier import GPTerrainClassifier
    from terragp.motion.velocity import fit_terrain_models
    from terragp.sim.drives import simulate_test_drive, simulate_training_drives

    n = 300 if args.quick else 1500
    t0 = time.perf_counter()
    train = simulate_training_drives(n, random_state=seed)
    test = simulate_test_drive(190, random_state=seed + 1)
    ds = {k: drive_dataset(v) for k, v in train.items()}
    data = {k: (d.X, d.Y) for k, d in ds.items()}
    models = fit_terrain_models(data, n_max=n, random_state=seed, n_inducing=args.n_inducing)
    F, L, G = _train_windows(train, DEFAULT_TAU_MPS)
    # the confusion matrix does not change the timing: skip its cross validation here
    clf_exact = GPTerrainClassifier(n_max=n, cv_folds=0, random_state=seed).fit(F, L, groups=G)
    clf = clf_exact
    if args.cov_inducing is not None:  # the same fitted classifier, its fast predictor
        arrays, meta = clf_exact.to_state()
        clf = GPTerrainClassifier.from_state(arrays, dict(meta, cov_inducing=args.cov_inducing))
    fast = args.n_inducing is not None or args.cov_inducing is not None
    exact_models = None
    if args.vs_exact and fast:
        exact_models = (fit_terrain_models(data, n_max=n, random_state=seed)
                        if args.n_inducing is not None else models)
    t_train = time.perf_counter() - t0
    tds = drive_dataset(test)
    t_imu = np.asarray(test.imu.stamp_ns)
    az = test.imu.linear_acceleration[:, 2]
    cut = np.searchsorted(t_imu, tds.stamp_ns, side="right")
    duration_s = (t_imu[-1] - t_imu[0]) * 1e-9

    from terragp.motion.rollout import warm_step

    compiled = args.noise == "augmented" and warm_step(models.values())
    config = {"noise": args.noise, "initial_terrain": args.initial_terrain}
    former = {"noise": "linearised", "initial_terrain": str(clf.classes_[0])}
    # the first replay of each compiles (velocity models, the fast classifier): not timed
    _replay(clf, models, tds, t_imu, az, cut, config)
    if exact_models is not None:
        _replay(clf_exact, exact_models, tds, t_imu, az, cut, config)
    run: dict = {}
    ex: dict = {}
    other_walls: list[float] = []
    np_run: dict = {}
    max_dpos = 0.0
    for _ in range(args.repeats):
        if args.compare_step and compiled:
            with mock.patch.dict(os.environ, {"TERRAGP_JIT": "0"}):  # the numpy step
                _replay(clf, models, tds, t_imu, az, cut, config, np_run)
        if exact_models is not None:
            _replay(clf_exact, exact_models, tds, t_imu, az, cut, config, ex)
        if args.compare:
            other_walls.append(_replay(clf, models, tds, t_imu, az, cut, former))
        _replay(clf, models, tds, t_imu, az, cut, config, run)
        if exact_models is not None:
            max_dpos = max(max_dpos, float(np.max(np.abs(run["traj"] - ex["traj"]))))

    wall = float(np.median(run["walls"]))
    steps = float(np.median(run["steps"]))
    res = {
        "seed": seed,
        "cases_per_model": n,
        "classifier_windows": int(clf_exact.model_.X_train_.shape[0]),
        "drive_s": round(duration_s, 2),
        "command_steps": int(tds.stamp_ns.size),
        "classifications_per_run": run["n_cls"],
        "replay_wall_s": round(wall, 4),
        "real_time_factor": round(duration_s / wall, 1),
        "replay_cpu_s": round(float(np.median(run["cpus"])), 4),
        "real_time_factor_cpu": round(duration_s / float(np.median(run["cpus"])), 1),
        "step_latency_ms_median": _ms(np.median(run["step_lat"])),
        "step_latency_ms_p95": _ms(np.percentile(run["step_lat"], 95)),
        "classification_latency_ms_median": (_ms(np.median(run["cls_lat"]))
                                             if run["cls_lat"] else None),
        "classification_latency_ms_p95": (_ms(np.percentile(run["cls_lat"], 95))
                                          if run["cls_lat"] else None),
        "steps_wall_s": round(steps, 4),
        "steps_real_time_factor": round(duration_s / steps, 1),
        "classification_total_s": round(float(np.median(run["cls"])), 4),
        "step_backend": "numba" if compiled else "numpy",
        "n_inducing": args.n_inducing,
        "cov_inducing": args.cov_inducing,
        "noise": args.noise,
        "initial_terrain": args.initial_terrain or "prior mixture",
        "training_s": round(t_train, 1),
    }
    if exact_models is not None:
        ew = float(np.median(ex["walls"]))
        es = float(np.median(ex["steps"]))
        res.update({
            "exact_replay_wall_s": round(ew, 4),
            "exact_real_time_factor": round(duration_s / ew, 1),
            "exact_real_time_factor_cpu": round(duration_s / float(np.median(ex["cpus"])), 1),
            "exact_steps_real_time_factor": round(duration_s / es, 1),
            "exact_classification_total_s": round(float(np.median(ex["cls"])), 4),
            "exact_classification_latency_ms_median": _ms(np.median(ex["cls_lat"])),
            "wall_ratio_exact_to_fast": round(ew / wall, 2),
            "steps_ratio_exact_to_fast": round(es / steps, 2),
            "max_position_difference_to_exact_m": round(max_dpos, 4),
        })
        # MSDE_10 against the simulated ground truth (the same replay, not timed)
        m_fast = R.msde(tds.pose_xyt, run_dynamic(test, tds, clf, models, **config)
                        .trajectory.mean[:, :3], 10)
        res_e = run_dynamic(test, tds, clf_exact, exact_models, **config)
        m_ex = R.msde(tds.pose_xyt, res_e.trajectory.mean[:, :3], 10)
        res.update({"msde_10_fast_m": round(m_fast, 5), "msde_10_exact_m": round(m_ex, 5),
                    "msde_10_relative_difference": round(m_fast / m_ex - 1.0, 5)})
    if np_run:
        nw = float(np.median(np_run["walls"]))
        res.update({
            "numpy_step_real_time_factor": round(duration_s / nw, 1),
            "numpy_step_steps_real_time_factor": round(
                duration_s / float(np.median(np_run["steps"])), 1),
            "wall_ratio_numpy_step_to_compiled": round(nw / wall, 3),
            "max_position_difference_to_numpy_step_m": float(
                np.max(np.abs(np_run["traj"] - run["traj"]))),
        })
    if args.compare:
        ow = float(np.median(other_walls))
        res["former_real_time_factor"] = round(duration_s / ow, 1)
        res["wall_ratio_to_former"] = round(wall / ow, 3)
    return res


def _run(args) -> int:
    seeds = args.seeds if args.seeds else [args.seed]
    rows = []
    for s in seeds:
        res = _one_seed(args, s)
        res["blas_threads"] = args.blas_threads or "default"
        res["load_average"] = round(os.getloadavg()[0], 2)
        res["machine"] = (f"{platform.machine()}, {os.cpu_count()} CPUs, "
                          f"Python {platform.python_version()}")
        w = max(len(k) for k in res)
        for k, v in res.items():
            print(f"{k:<{w}}  {v}")
        print(json.dumps(res))
        rows.append(res)
    if len(rows) > 1:
        keys = [k for k in ("real_time_factor", "real_time_factor_cpu", "exact_real_time_factor",
                            "numpy_step_real_time_factor", "wall_ratio_numpy_step_to_compiled",
                            "wall_ratio_exact_to_fast", "steps_real_time_factor",
                            "msde_10_fast_m", "msde_10_exact_m", "msde_10_relative_difference")
                if k in rows[0]]
        summary = {"seeds": seeds}
        for k in keys:
            v = np.array([r[k] for r in rows], dtype=float)
            summary[k] = {"mean": round(float(v.mean()), 5), "sd": round(float(v.std(ddof=1)), 5)}
        print("over seeds:", json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
