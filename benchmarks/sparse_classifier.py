"""Benchmark: terragp's sparse (FITC-Laplace) GPClassifier against its exact one (issue 12).

Exact and sparse fits are interleaved in one process on the same data (``make_problem`` of
``benchmarks/gp_classifier.py``, the seed-000 kernel and log mean, hyperparameters fixed), so the
printed ratios hold on a busy machine; ``big`` runs in a subprocess to read its peak memory.

Usage (from the repository root)::

    python benchmarks/sparse_classifier.py compare --repeats 3  # n 6800 x 25: exact vs sparse m=500
    python benchmarks/sparse_classifier.py big --n-train 100000  # fit time and peak RSS
    python benchmarks/sparse_classifier.py update --repeats 5    # add 50 labels to a model of 5000
"""

from __future__ import annotations

import argparse
import copy
import multiprocessing as mp
import resource
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from gp_classifier import THETA3, THETA4, make_problem

THETA1, THETA2 = 1.0, 1.0  # seed 000's log mean theta1 log(theta2 |x|^2), fixed (not tuned)


def _clf(m=None, inducing="kmeans++", seed=0):
    from terragp.gp import GPClassifier, LogMean, berczi_kernel

    return GPClassifier(kernel=berczi_kernel(THETA3, THETA4), mean=LogMean(THETA1, THETA2),
                        optimizer=None, n_inducing=m, inducing=inducing, random_state=seed)


def _scores(clf, Xs, ys):
    from sklearn.metrics import log_loss, roc_auc_score

    p = clf.predict_proba(Xs)[:, 1]
    return roc_auc_score(ys, p), log_loss(ys, np.clip(p, 1e-12, 1 - 1e-12))


def compare(args):
    X, y, Xs, ys = make_problem(args.n_train, args.n_test, 25, args.seed)
    rows = {}
    configs = [("exact", None, "kmeans++")] + [
        (f"sparse m={args.m} {ind}", args.m, ind) for ind in ("kmeans++", "pivoted_cholesky")]
    for rep in range(args.repeats):
        for name, m, ind in configs:  # interleaved: the shared machine's load hits all alike
            t0, c0 = time.perf_counter(), time.process_time()
            clf = _clf(m, ind, seed=rep).fit(X, y)
            t, c = time.perf_counter() - t0, time.process_time() - c0
            auc, ll = _scores(clf, Xs, ys)
            rows.setdefault(name, []).append((t, auc, ll, clf.n_newton_, c))
    t_ex = statistics.median(r[0] for r in rows["exact"])
    c_ex = statistics.median(r[4] for r in rows["exact"])
    auc_ex = statistics.median(r[1] for r in rows["exact"])
    print(f"n_train {args.n_train} n_test {args.n_test} d 25 seed {args.seed}, "
          f"{args.repeats} repeats (k-means++ seeded by the repeat index)")
    print(f"{'model':34s} {'fit wall s':>10s} {'speed-up':>9s} {'fit CPU s':>10s} {'speed-up':>9s}"
          f" {'AUC':>14s} {'dAUC':>8s} {'log loss':>9s} newton")
    for name, r in rows.items():
        t = statistics.median(x[0] for x in r)
        c = statistics.median(x[4] for x in r)
        aucs = [x[1] for x in r]
        print(f"{name:34s} {t:10.2f} {t_ex / t:9.1f} {c:10.2f} {c_ex / c:9.1f} "
              f"{np.mean(aucs):7.4f}+-{np.std(aucs):.4f} "
              f"{np.mean(aucs) - auc_ex:+8.4f} {np.mean([x[2] for x in r]):9.4f} "
              f"{r[0][3]}")


def _big_child(args, q):
    X, y, Xs, ys = make_problem(args.n_train, args.n_test, 25, args.seed)
    r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0, c0 = time.perf_counter(), time.process_time()
    clf = _clf(args.m, args.inducing).fit(X, y)
    t1, c1 = time.perf_counter(), time.process_time()
    auc, ll = _scores(clf, Xs, ys)
    t2 = time.perf_counter()
    q.put(dict(fit=t1 - t0, fit_cpu=c1 - c0, predict=t2 - t1, auc=auc, ll=ll, newton=clf.n_newton_,
               rss0=r0 * 1024, rss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024))


def big(args):
    q = mp.get_context("spawn").Queue()
    p = mp.get_context("spawn").Process(target=_big_child, args=(args, q))
    p.start()
    r = q.get()
    p.join()
    print(f"n_train {args.n_train} x 25, m {args.m} ({args.inducing}), n_test {args.n_test}: "
          f"fit {r['fit']:.1f} s wall ({r['fit_cpu']:.1f} s CPU), predict {r['predict']:.1f} s, "
          f"Newton {r['newton']}, "
          f"AUC {r['auc']:.4f}, log loss {r['ll']:.4f}, peak RSS {r['rss'] / 2**30:.2f} GiB "
          f"(after making the data {r['rss0'] / 2**30:.2f} GiB)")


def update(args):
    X, y, Xs, ys = make_problem(args.n_train + 50 * args.repeats, args.n_test, 25, args.seed)
    base = _clf(args.m).fit(X[:args.n_train], y[:args.n_train])
    times, cpus, errs = [], [], []
    for rep in range(args.repeats):
        lo = args.n_train + 50 * rep
        est = copy.deepcopy(base)
        t0, c0 = time.perf_counter(), time.process_time()
        est.update(X[lo:lo + 50], y[lo:lo + 50])
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        # refit on the union with the same hyperparameters and inducing inputs
        from terragp.gp import sparse_classification as sc

        Xa = np.vstack([X[:args.n_train], X[lo:lo + 50]])
        ya = np.where(np.concatenate([y[:args.n_train], y[lo:lo + 50]]) == 1, 1.0, -1.0)
        t0 = time.perf_counter()
        prior = sc.make_prior(est.kernel_, Xa, est.inducing_inputs_)
        ref = sc.sparse_posterior(prior, ya, est.mean_(Xa), est.likelihood_, a0=None,
                                  tol=est.newton_tol, max_iter=est.max_iter_newton)
        t_ref = time.perf_counter() - t0
        errs.append((float(np.max(np.abs(ref.f_hat - est.posterior_.f_hat))), t_ref,
                     est.n_newton_))
    print(f"update: 50 labels added to a sparse model of {args.n_train} (m {args.m}), "
          f"{args.repeats} repeats: median {1e3 * statistics.median(times):.0f} ms "
          f"(min {1e3 * min(times):.0f}, max {1e3 * max(times):.0f}), CPU median "
          f"{1e3 * statistics.median(cpus):.0f} ms; refit on the union "
          f"(same hyperparameters and inducing inputs) median "
          f"{1e3 * statistics.median(e[1] for e in errs):.0f} ms; max |f_update - f_refit| "
          f"{max(e[0] for e in errs):.1e}; Newton steps of the update {[e[2] for e in errs]}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=("compare", "big", "update"))
    ap.add_argument("--n-train", type=int, default=None)
    ap.add_argument("--n-test", type=int, default=1700)
    ap.add_argument("--m", type=int, default=500)
    ap.add_argument("--inducing", default="kmeans++")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    if a.n_train is None:
        a.n_train = {"compare": 6800, "big": 100_000, "update": 5000}[a.what]
    {"compare": compare, "big": big, "update": update}[a.what](a)
