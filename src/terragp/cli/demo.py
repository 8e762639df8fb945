"""``terragp demo``: the main job on built-in data, for a newcomer's first run."""

from __future__ import annotations

import argparse
import time

import numpy as np

__all__ = ["register", "run_gp_demo"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the built-in demonstration and say where the results are")
    p.add_argument("--out", default="terragp-demo", help="output folder (default: terragp-demo)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--force", action="store_true", help="overwrite an existing demo report")
    p.set_defaults(func=_run)


def run_gp_demo(seed: int = 0) -> dict:
    """A small binary GP classification with seed 000's prior, fitted by LML optimisation.

    Returns a dict of what was done (sizes, hyperparameters, test accuracy and entropy).
    """
    from terragp.gp import GPClassifier, LogMean, berczi_kernel

    rng = np.random.default_rng(seed)
    n, d = 400, 25
    rough = rng.lognormal(-3.0, 0.7, size=n)
    X = rough[:, None] * rng.standard_normal((n, d))
    y = (np.ptp(X, axis=1) + 0.02 * rng.standard_normal(n) > 0.25).astype(int)
    Xtr, ytr, Xte, yte = X[:300], y[:300], X[300:], y[300:]
    t0 = time.perf_counter()
    clf = GPClassifier(kernel=berczi_kernel(1.0, 1.0), mean=LogMean(0.5, 1.0),
                       random_state=seed).fit(Xtr, ytr)
    fit_s = time.perf_counter() - t0
    p = clf.predict_proba(Xte)[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -(np.where(p > 0, p * np.log2(p), 0) + np.where(p < 1, (1 - p) * np.log2(1 - p), 0))
    acc = float(np.mean(clf.predict(Xte) == yte))
    return {"n_train": len(ytr), "n_test": len(yte), "n_features": d,
            "positives": float(ytr.mean()), "kernel": repr(clf.kernel_), "mean": repr(clf.mean_),
            "lml": float(clf.log_marginal_likelihood_value_), "fit_s": fit_s,
            "test_accuracy": acc, "median_entropy": float(np.median(h))}


def _run(args: argparse.Namespace) -> int:
    info = run_gp_demo(args.seed)
    print("terragp demo: binary GP classification with seed 000's prior "
          "(log mean, SE x dot-product kernel), hyperparameters by LML optimisation")
    for k, v in info.items():
        print(f"  {k}: {v:.4g}" if isinstance(v, float) else f"  {k}: {v}")
    return 0
