"""Benchmark: GP classification from n = 2000 to 100 000, terragp exact and sparse side by side
with scikit-learn's exact GPC and GPyTorch's SVGP (issue 12 item 6).

One problem for every row and size: ``make_problem`` of ``benchmarks/gp_classifier.py`` (cell-
height-like patches, d 25, about 9 % positives), drawn once for the largest size; the first ``n``
rows train and one fixed set of ``--n-test`` rows tests, so every size sees the same test set and
nested training sets. Every model has the seed-000 kernel with fixed hyperparameters,
``theta3 exp(-||x - x'||^2 / (2 theta4)) x.T x'`` (theta3 = 4, theta4 = 2) and the logistic
likelihood; the terragp and GPyTorch rows have seed 000's log mean ``theta1 log(theta2 ||x||^2)``
(theta1 = 1, theta2 = 0.03 / median ||x||^2: the protocol's grid centres on inputs scaled to a
median ||x||^2 of 1; ``--mean zero`` drops it). scikit-learn's GPC takes no prior mean: its row
is the zero-mean model, timed like the others, and its AUC is that of a different model (with
the dot-product factor a zero-mean latent is odd in ``x``, which these labels are not):

* ``terragp exact``: ``GPClassifier(kernel, optimizer=None)`` (Laplace, RW Alg. 3.1 / 3.2);
* ``terragp sparse``: ``GPClassifier(kernel, optimizer=None, n_inducing=M)`` (skipped with its
  reason where this terragp does not take ``n_inducing``);
* ``sklearn exact``: ``GaussianProcessClassifier(kernel, optimizer=None)`` (Laplace);
* ``gpytorch SVGP``: ``ApproximateGP`` with a whitened ``VariationalStrategy`` over M inducing
  inputs (initialised by terragp's k-means++ selection, then learnt), a Cholesky variational
  distribution, the same fixed kernel (``RBFKernel * LinearKernel``) and mean, and a logistic
  ``Bernoulli(logits=f)`` likelihood (expected log-likelihood by Gauss-Hermite quadrature; test
  probabilities ``E[sigmoid(f)]`` by quadrature, as terragp's), fitted
  by Adam on the ELBO for ``--svgp-epochs`` epochs of mini-batches of ``--svgp-batch`` (stated in
  the output), float64; skipped with its reason where torch or gpytorch is not installed
  (``pip install 'terragp[bench]'``).

Each (row, n) runs in its own spawned process: fit and predict wall time, the process's peak RSS
(``ru_maxrss``, which includes the interpreter, the data and, for GPyTorch, torch itself: the RSS
before the fit is printed too), test ROC AUC and log loss. Rows that cannot fit are skipped with
the reason: scikit-learn above ``--max-sklearn`` (default 6800; its fit is O(n^3) and about 9x
terragp's), the exact terragp above ``--max-exact`` (default 20 000; at 100 000 one n x n float64
matrix is 75 GiB). A run that passes ``--time-limit`` is stopped and reported. The table is
followed by the ratios of each row's fit time to terragp exact's and to GPyTorch's at the same
n, and ``--plot FILE.png`` draws fit time against n on log axes.

Usage::

    python benchmarks/gp_scaling.py --plot gp_scaling.png
    python benchmarks/gp_scaling.py --sizes 2000 6800 --rows "terragp exact" "gpytorch SVGP"
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import multiprocessing as mp
import os
import queue
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gp_classifier import THETA3, THETA4, make_problem

ROWS = ("terragp exact", "terragp sparse", "sklearn exact", "gpytorch SVGP")
#: seed 000's log mean m(x) = theta1 log(theta2 ||x||^2): theta1 and theta2 at the centres of the
#: protocol's grid (terragp.terrain.selection.DEFAULT_GPC_GRID), theta2 on inputs scaled to a
#: median ||x||^2 of 1 (as the traversability classifiers scale them)
THETA1, THETA2_SCALED = 1.0, 0.03


def _logistic_gaussian(mu: np.ndarray, var: np.ndarray, n: int = 40) -> np.ndarray:
    """E[sigmoid(f)] for f ~ N(mu, var), by Gauss-Hermite quadrature (what terragp computes)."""
    t, w = np.polynomial.hermite.hermgauss(n)
    f = mu[:, None] + np.sqrt(2.0 * np.maximum(var, 0.0))[:, None] * t[None, :]
    return (1.0 / (1.0 + np.exp(-f))) @ w / np.sqrt(np.pi)


def _rss() -> int:
    """Peak resident set size of this process so far, bytes (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _scores(y: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    from sklearn.metrics import log_loss, roc_auc_score

    p = np.clip(np.asarray(p, dtype=float), 1e-15, 1 - 1e-15)
    return float(roc_auc_score(y, p)), float(log_loss(y, p, labels=[0, 1]))


def _fit_terragp(args, X, y, Xs, sparse: bool):
    from terragp.gp import GPClassifier, berczi_kernel
    from terragp.gp.means import LogMean, ZeroMean

    kw = {"n_inducing": args.m, "random_state": args.seed} if sparse else {}
    mean = LogMean(THETA1, args.theta2) if args.mean == "log" else ZeroMean()
    clf = GPClassifier(kernel=berczi_kernel(THETA3, THETA4), mean=mean, optimizer=None, **kw)
    rss0 = _rss()
    t0 = time.perf_counter()
    clf.fit(X, y)
    t1 = time.perf_counter()
    p = clf.predict_proba(Xs)[:, 1]
    return rss0, t1 - t0, time.perf_counter() - t1, p, {}


def _fit_sklearn(args, X, y, Xs):
    from sklearn.gaussian_process import GaussianProcessClassifier
    from sklearn.gaussian_process import kernels as sk

    kern = (sk.ConstantKernel(THETA3, "fixed") * sk.RBF(np.sqrt(THETA4), "fixed")
            * sk.DotProduct(0.0, sigma_0_bounds="fixed"))
    clf = GaussianProcessClassifier(kernel=kern, optimizer=None)
    rss0 = _rss()
    t0 = time.perf_counter()
    clf.fit(X, y)
    t1 = time.perf_counter()
    p = clf.predict_proba(Xs)[:, 1]
    return rss0, t1 - t0, time.perf_counter() - t1, p, {}


def _fit_svgp(args, X, y, Xs):
    import gpytorch
    import torch

    from terragp.gp.inducing import select_inducing

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    dt = torch.float64

    class Logistic(gpytorch.likelihoods._OneDimensionalLikelihood):
        """Bernoulli with the logistic link (GPyTorch's own BernoulliLikelihood is probit)."""

        def forward(self, function_samples, *a, **kw):
            return torch.distributions.Bernoulli(logits=function_samples)

    class LogMean(gpytorch.means.Mean):
        """Seed 000's m(x) = theta1 log(theta2 max(||x||^2, 1e-6)), fixed."""

        def forward(self, x):
            return THETA1 * torch.log(args.theta2 * torch.clamp((x * x).sum(-1), min=1e-6))

    class SVGP(gpytorch.models.ApproximateGP):
        def __init__(self, Z):
            q = gpytorch.variational.CholeskyVariationalDistribution(Z.size(0))
            s = gpytorch.variational.VariationalStrategy(self, Z, q,
                                                         learn_inducing_locations=True)
            super().__init__(s)
            self.mean_module = LogMean() if args.mean == "log" else gpytorch.means.ZeroMean()
            rbf, lin = gpytorch.kernels.RBFKernel(), gpytorch.kernels.LinearKernel()
            rbf.lengthscale = math.sqrt(THETA4)  # exp(-r^2 / (2 l^2)), l^2 = theta4
            lin.variance = THETA3  # theta3 x.T x'
            self.covar_module = rbf * lin

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(x),
                                                             self.covar_module(x))

    rss0 = _rss()
    t0 = time.perf_counter()
    Xt, yt = torch.as_tensor(X, dtype=dt), torch.as_tensor(y, dtype=dt)
    Z = Xt[torch.as_tensor(select_inducing(X, args.m, method="kmeans++",
                                           random_state=args.seed))].clone()
    model, lik = SVGP(Z).to(dt), Logistic()
    for name, par in model.named_parameters():  # the kernel is fixed, as in the other rows
        if "covar_module" in name:
            par.requires_grad_(False)
    model.train()
    lik.train()
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=args.svgp_lr)
    mll = gpytorch.mlls.VariationalELBO(lik, model, num_data=yt.numel())
    gen = torch.Generator().manual_seed(args.seed)
    elbo = []
    for _ in range(args.svgp_epochs):
        perm = torch.randperm(yt.numel(), generator=gen)
        tot = 0.0
        for i in range(0, yt.numel(), args.svgp_batch):
            b = perm[i:i + args.svgp_batch]
            opt.zero_grad()
            loss = -mll(model(Xt[b]), yt[b])
            loss.backward()
            opt.step()
            tot += loss.item() * b.numel()
        elbo.append(-tot / yt.numel())
    t1 = time.perf_counter()
    model.eval()
    lik.eval()
    with torch.no_grad():
        f = model(torch.as_tensor(Xs, dtype=dt))
        p = _logistic_gaussian(f.mean.numpy(), f.variance.numpy())
    info = {"elbo_last": elbo[-1], "elbo_change_last_10pct":
            elbo[-1] - elbo[max(0, len(elbo) - 1 - max(1, len(elbo) // 10))],
            "threads": torch.get_num_threads()}
    return rss0, t1 - t0, time.perf_counter() - t1, p, info


def _child(row, args, X, y, Xs, ys, q):
    import scipy.linalg  # noqa: F401  (its own OpenBLAS: loaded before the cap below)
    from threadpoolctl import threadpool_limits

    threadpool_limits(args.threads)  # every BLAS and OpenMP pool loaded by now
    try:
        if row == "sklearn exact":
            out = _fit_sklearn(args, X, y, Xs)
        elif row == "gpytorch SVGP":
            out = _fit_svgp(args, X, y, Xs)
        else:
            out = _fit_terragp(args, X, y, Xs, sparse=row == "terragp sparse")
        rss0, fit_s, pred_s, p, info = out
        auc, ll = _scores(ys, p)
        q.put({"fit_s": fit_s, "pred_s": pred_s, "rss0": rss0, "maxrss": _rss(), "auc": auc,
               "log_loss": ll, **info})
    except MemoryError:
        q.put({"skip": "MemoryError"})
    except Exception as e:  # reported in the table as the row's result
        q.put({"skip": f"failed: {type(e).__name__}: {e}"})


def _in_process(row, args, X, y, Xs, ys) -> dict:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    proc = ctx.Process(target=_child, args=(row, args, X, y, Xs, ys, q))
    proc.start()
    try:
        out = q.get(timeout=args.time_limit)
    except queue.Empty:
        proc.kill()
        out = {"skip": f"stopped after --time-limit {args.time_limit:.0f} s"}
    proc.join()
    if proc.exitcode not in (0, None) and "fit_s" not in out:
        out = {"skip": f"process died (exit {proc.exitcode}; out of memory?)"}
    return out


def _skip_reason(row, n, args) -> str | None:
    if row == "sklearn exact" and n > args.max_sklearn:
        return (f"n > --max-sklearn {args.max_sklearn}: O(n^3), ~{(n / 6800) ** 3:.0f}x its "
                "n=6800 fit")
    if row == "terragp exact" and n > args.max_exact:
        return (f"n > --max-exact {args.max_exact}: one n x n float64 matrix is "
                f"{n * n * 8 / 2**30:.0f} GiB")
    if row == "gpytorch SVGP":
        missing = [m for m in ("torch", "gpytorch") if importlib.util.find_spec(m) is None]
        if missing:
            return f"{' and '.join(missing)} not installed (pip install 'terragp[bench]')"
    if row == "terragp sparse":
        import inspect

        from terragp.gp import GPClassifier

        if "n_inducing" not in inspect.signature(GPClassifier).parameters:
            return "this terragp's GPClassifier takes no n_inducing"
    return None


def _plot(res: dict, sizes: list[int], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for row, marker in zip(ROWS, "osD^", strict=True):
        pts = [(n, res[row, n]["fit_s"]) for n in sizes if "fit_s" in res.get((row, n), {})]
        if pts:
            ax.loglog(*zip(*pts, strict=True), marker=marker, label=row)
    ax.set_xlabel("training points n")
    ax.set_ylabel("fit wall time (s), median")
    ax.set_title("GP classification, d 25 (one shared 2-core machine)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 6800, 20_000, 100_000])
    ap.add_argument("--n-test", type=int, default=2000)
    ap.add_argument("--pool", type=int, default=100_000,
                    help="training rows drawn (the first n of them train): the same data "
                    "whatever --sizes")
    ap.add_argument("--d", type=int, default=25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--m", type=int, default=500, help="inducing points (sparse, SVGP)")
    ap.add_argument("--mean", choices=["log", "zero"], default="log",
                    help="prior mean of the terragp and SVGP rows: seed 000's log mean (theta1 1, "
                    "theta2 0.03 / median ||x||^2) or zero; scikit-learn's GPC takes none")
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=ROWS, metavar="ROW",
                    help=f"which of {', '.join(ROWS)}")
    ap.add_argument("--threads", type=int, default=1,
                    help="BLAS / torch threads of every row (1: the machine is shared; a "
                    "multi-threaded BLAS waits for a free core on every call there)")
    ap.add_argument("--repeats", type=int, default=1, help="repeats; medians are reported")
    ap.add_argument("--max-sklearn", type=int, default=6800)
    ap.add_argument("--max-exact", type=int, default=20_000)
    ap.add_argument("--svgp-epochs", type=int, default=10)
    ap.add_argument("--svgp-batch", type=int, default=1024)
    ap.add_argument("--svgp-lr", type=float, default=0.01)
    ap.add_argument("--time-limit", type=float, default=1800.0,
                    help="seconds a single fit + predict may take")
    ap.add_argument("--plot", metavar="FILE.png", help="fit time against n, log axes")
    args = ap.parse_args(argv)
    sizes = sorted(set(args.sizes))
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(args.threads)  # inherited by every row's process
    pool = max(args.pool, *sizes)

    X, y, Xs, ys = make_problem(pool, args.n_test, args.d, args.seed)
    args.theta2 = THETA2_SCALED / float(np.median(np.einsum("ij,ij->i", X, X)))
    print(f"problem: make_problem(n_train={pool}, n_test={len(ys)}, d={X.shape[1]}, "
          f"seed={args.seed}), the first n rows train; positives {y.mean():.1%}; kernel "
          f"{THETA3} exp(-r^2/(2*{THETA4})) x.T x' fixed, logistic likelihood; prior mean "
          + (f"{THETA1} log({args.theta2:.4g} ||x||^2)" if args.mean == "log" else "zero")
          + " (scikit-learn: zero, it takes no prior mean)")
    print(f"sparse and SVGP: m = {args.m}; SVGP: Adam lr {args.svgp_lr}, {args.svgp_epochs} "
          f"epochs of batches of {args.svgp_batch}, float64; repeats {args.repeats} (medians); "
          f"{args.threads} BLAS/torch thread(s) per row")
    res: dict = {}
    for n in sizes:
        for row in ROWS:
            if row not in args.rows:
                continue
            why = _skip_reason(row, n, args)
            if why:
                res[row, n] = {"skip": why}
                continue
            runs = [_in_process(row, args, X[:n], y[:n], Xs, ys) for _ in range(args.repeats)]
            ok = [r for r in runs if "fit_s" in r]
            if not ok:
                res[row, n] = runs[0]
            else:
                res[row, n] = {k: statistics.median(r[k] for r in ok) for k in ok[0]}
            r = res[row, n]
            print(f"  n={n:>6d} {row:15s} " + (f"fit {r['fit_s']:.2f}s" if "fit_s" in r
                                                else f"skipped: {r['skip']}"),
                  file=sys.stderr, flush=True)

    print(f"\n{'n':>7s} {'row':15s} {'fit s':>8s} {'pred s':>7s} {'peak RSS':>9s} "
          f"{'RSS pre-fit':>11s} {'ROC AUC':>8s} {'log loss':>8s} {'fit / exact':>11s} "
          f"{'fit / SVGP':>10s}")
    for n in sizes:
        ref = res.get(("terragp exact", n), {}).get("fit_s")
        svgp = res.get(("gpytorch SVGP", n), {}).get("fit_s")
        for row in ROWS:
            r = res.get((row, n))
            if r is None:
                continue
            if "fit_s" not in r:
                print(f"{n:7d} {row:15s} skipped: {r['skip']}")
                continue
            rel = f"{r['fit_s'] / ref:.3f}" if ref else "-"
            rs = f"{r['fit_s'] / svgp:.3f}" if svgp else "-"
            print(f"{n:7d} {row:15s} {r['fit_s']:8.2f} {r['pred_s']:7.2f} "
                  f"{r['maxrss'] / 2**20:6.0f} MiB {r['rss0'] / 2**20:7.0f} MiB "
                  f"{r['auc']:8.4f} {r['log_loss']:8.4f} {rel:>11s} {rs:>10s}")
    print("\nratios at each n (fit wall time; > 1: the first is slower):")
    for n in sizes:
        got = {row: res[row, n] for row in ROWS if "fit_s" in res.get((row, n), {})}
        parts = []
        for a, b in (("sklearn exact", "terragp exact"), ("terragp exact", "terragp sparse"),
                     ("gpytorch SVGP", "terragp sparse"), ("gpytorch SVGP", "terragp exact")):
            if a in got and b in got:
                parts.append(f"{a} / {b} {got[a]['fit_s'] / got[b]['fit_s']:.1f}x")
        if "terragp exact" in got and "terragp sparse" in got:
            parts.append("AUC sparse - exact "
                         f"{got['terragp sparse']['auc'] - got['terragp exact']['auc']:+.4f}")
        if "gpytorch SVGP" in got and "terragp sparse" in got:
            parts.append("AUC sparse - SVGP "
                         f"{got['terragp sparse']['auc'] - got['gpytorch SVGP']['auc']:+.4f}")
        if parts:
            print(f"  n={n}: " + "; ".join(parts))
    for n in sizes:
        r = res.get(("gpytorch SVGP", n), {})
        if "elbo_last" not in r:
            continue
        print(f"  SVGP n={n}: ELBO per point {r['elbo_last']:.4f}, change over the last 10 % "
              f"of epochs {r['elbo_change_last_10pct']:+.4f}, torch threads {r['threads']:.0f}")
    if args.plot:
        _plot(res, sizes, args.plot)
        print(f"\nwrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
