"""Benchmark: terragp's Laplace GPC against scikit-learn's on a seed-000-sized problem.

Seed 000 trained its GPC on ~6800 patches of 25 cell heights (75 s in MATLAB) and predicted
1700 in 2 s. This script builds a synthetic problem of that shape (about 9 % positives, the
paper's SE-times-dot-product kernel with fixed hyperparameters), fits and predicts with
scikit-learn's ``GaussianProcessClassifier(optimizer=None)`` and with ``terragp.gp.GPClassifier``
(zero mean and the same kernel, so both compute the same thing), each in its own process so peak
memory is measured cleanly, and prints wall and CPU time, the ratio, peak memory, Newton
iterations and Cholesky factorisations, and the largest latent-mean difference. It also times one
LML-plus-gradient evaluation of each at a smaller size (``--grad-n``).

Issue 12 figures, in the same run: the Cholesky-equivalents of the fit and of one LML +
gradient at ``--count-n`` (by flops: a factorisation 1, an inverse from the factor 2, a product
by K ``2 n^2 / (n^3 / 3)``; and by wall and CPU time against a Cholesky of ``B`` of the same
size timed in the same process), and the median time of ``GPClassifier.update`` adding
``--update-k`` labels to a model of ``--update-n`` against a refit on the union.

Usage::

    python benchmarks/gp_classifier.py                 # n_train 6800, n_test 1700, d 25
    python benchmarks/gp_classifier.py --n-train 1500 --n-test 400 --repeats 3
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import statistics
import sys
import time
import tracemalloc

import numpy as np

THETA3, THETA4 = 4.0, 2.0  # seed 000's kernel: theta3 exp(-r^2 / (2 theta4)) x.T y


def make_problem(n_train: int, n_test: int, d: int, seed: int):
    """Cell-height-like patches: flat ground plus roughness, steps and slopes; ~9 % positive."""
    rng = np.random.default_rng(seed)
    n = n_train + n_test
    rough = rng.lognormal(mean=-3.0, sigma=0.8, size=n)  # metres
    slope = rng.normal(0.0, 0.08, size=(n, 2))
    side = int(round(np.sqrt(d)))
    gx, gy = np.meshgrid(np.arange(side) - side // 2, np.arange(side) - side // 2)
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)[:d] * 0.25
    X = slope @ grid.T + rough[:, None] * rng.standard_normal((n, d))
    steps = rng.random(n) < 0.12
    bumps = rng.lognormal(-2.2, 0.6, size=(steps.sum(), 1))
    X[steps] += bumps * (rng.random((steps.sum(), d)) < 0.3)
    score = np.ptp(X, axis=1) + 2.0 * np.linalg.norm(slope, axis=1)
    thresh = np.quantile(score, 0.91)
    y = (score + 0.03 * rng.standard_normal(n) > thresh).astype(int)
    return X[:n_train], y[:n_train], X[n_train:], y[n_train:]


def _run_sklearn(args, X, y, Xs, q):
    _limit_threads(args)
    from sklearn.gaussian_process import GaussianProcessClassifier, _gpc
    from sklearn.gaussian_process import kernels as sk

    n_chol = [0]
    real = _gpc.cholesky

    def counting(*a, **k):
        n_chol[0] += 1
        return real(*a, **k)

    _gpc.cholesky = counting
    kern = (sk.ConstantKernel(THETA3, "fixed") * sk.RBF(np.sqrt(THETA4), "fixed")
            * sk.DotProduct(0.0, sigma_0_bounds="fixed"))
    tracemalloc.start()
    t0, c0 = time.perf_counter(), time.process_time()
    clf = GaussianProcessClassifier(kernel=kern, optimizer=None).fit(X, y)
    t1, c1 = time.perf_counter(), time.process_time()
    n_fit_chol = n_chol[0]
    mu, var = clf.latent_mean_and_variance(Xs)
    p = clf.predict_proba(Xs)[:, 1]
    t2, c2 = time.perf_counter(), time.process_time()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    q.put(dict(fit_wall=t1 - t0, fit_cpu=c1 - c0, pred_wall=t2 - t1, pred_cpu=c2 - c1,
               n_chol=n_fit_chol, newton=None, mu=mu, var=var, p=p, traced=peak,
               maxrss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
               lml=clf.log_marginal_likelihood_value_))


def _run_terragp(args, X, y, Xs, q):
    _limit_threads(args)
    from terragp.gp import GPClassifier, berczi_kernel

    kern = berczi_kernel(THETA3, THETA4)
    tracemalloc.start()
    t0, c0 = time.perf_counter(), time.process_time()
    clf = GPClassifier(kernel=kern, optimizer=None, solver=args.solver).fit(X, y)
    t1, c1 = time.perf_counter(), time.process_time()
    mu, var = clf.latent_mean_and_variance(Xs)
    p = clf.predict_proba(Xs)[:, 1]
    t2, c2 = time.perf_counter(), time.process_time()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    post = clf.posterior_
    chol_t = _chol_time(clf, X) if args.counts else None
    q.put(dict(fit_wall=t1 - t0, fit_cpu=c1 - c0, pred_wall=t2 - t1, pred_cpu=c2 - c1,
               n_chol=post.n_factorisations, newton=post.n_newton, n_matvec=post.n_matvec,
               chol_t=chol_t, n=len(y),
               mu=mu, var=var, p=p, traced=peak,
               maxrss=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
               lml=clf.log_marginal_likelihood_value_))


def _chol_time(clf, X, repeats: int = 3) -> float:
    """Median wall time of one Cholesky of ``B = I + W^1/2 K W^1/2`` at the fitted mode."""
    from terragp.gp.solvers import factor_B

    K = clf.kernel_(X)
    sW = np.sqrt(clf.posterior_.W)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        factor_B(K, sW)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _chol_equivalents(n: int, n_factorisations: int, n_inverse: int, n_matvec: int,
                      solve_columns: int = 0, precond_rank: int = 0) -> float:
    """Flops of the linear algebra over the ``n^3 / 3`` flops of one n x n Cholesky.

    A factorisation is 1, ``dpotri`` (an inverse from the factor) 2, a product by an n x n
    matrix ``2 n^2``, a triangular solve ``n^2`` per right-hand side, the rank-r pivoted
    Cholesky preconditioner ``n r^2``.
    """
    chol = n ** 3 / 3.0
    flops = ((n_factorisations + 2 * n_inverse) * chol + 2.0 * n * n * n_matvec
             + n * n * solve_columns + n * precond_rank ** 2)
    return flops / chol


def _limit_threads(args) -> None:
    """``--threads`` BLAS threads in this process (0: the library's default).

    scipy loads its own OpenBLAS beside numpy's: it is imported first, so that the limit
    reaches both (a limit set before a library is loaded does not apply to it).
    """
    if args.threads > 0:
        import scipy.linalg  # noqa: F401
        from threadpoolctl import threadpool_limits

        threadpool_limits(args.threads)


def _run_lml_counts(args, X, y, off_mode, q):
    """One LML + gradient (RW Alg. 5.1) as the optimiser evaluates it, phase by phase.

    The seed-000 kernel with ``LogMean(1, 1)``. ``off_mode`` False: at the fitted
    hyperparameters, Newton warm-started at their mode (what the fit computed); True: at
    hyperparameters moved by 0.01 in log space, Newton from the old mode (the optimiser's
    next evaluation).
    """
    from terragp.gp import GPClassifier, LogMean, berczi_kernel
    from terragp.gp import inference as inf
    from terragp.gp.solvers import CG_MIN_N, factor_B

    _limit_threads(args)
    clf = GPClassifier(kernel=berczi_kernel(THETA3, THETA4), mean=LogMean(1.0, 1.0),
                       optimizer=None, solver=args.solver).fit(X, y)
    k, mu, lik = clf.kernel_, clf.mean_, clf.likelihood_
    if off_mode:  # the optimiser's next step: theta moved by 0.01, Newton from the old mode
        k = k.clone_with_theta(k.theta + 0.01)
    a0 = clf.posterior_.a
    sW = np.sqrt(clf.posterior_.W)
    rank = 300 if (args.solver == "cg" or (args.solver == "auto" and len(y) >= CG_MIN_N)) else 0
    rows = []
    for _ in range(args.count_repeats):
        K = k(X)
        t0, c0 = time.perf_counter(), time.process_time()
        factor_B(K, sW)  # the reference: one Cholesky of the same size, same run
        t1, c1 = time.perf_counter(), time.process_time()
        del K
        # RW Alg. 5.1, the whole evaluation from here, as GPClassifier._lml does it
        K, terms = k.value_and_gradient(X)
        m = mu(X)
        t2 = time.perf_counter()
        post = inf.laplace_binary(K, clf.y_train_, m, lik, a0=a0, solver=args.solver)
        t3 = time.perf_counter()
        counts: dict = {}
        n_fact, n_newton, n_matvec = post.n_factorisations, post.n_newton, post.n_matvec
        g = inf.laplace_binary_lml_gradient(post, K, terms, mu.gradient(X), counts=counts,
                                            overwrite_L=True)
        t4, c4 = time.perf_counter(), time.process_time()
        rows.append(dict(chol=t1 - t0, kernel=t2 - t1, newton=t3 - t2, grad=t4 - t3,
                         total=t4 - t1, chol_cpu=c1 - c0, total_cpu=c4 - c1,
                         n_newton=n_newton, n_fact=n_fact, n_matvec=n_matvec, **counts))
        del K, post
    med = {key: statistics.median(r[key] for r in rows) for key in
           ("chol", "kernel", "newton", "grad", "total", "chol_cpu", "total_cpu")}
    r0 = rows[-1]
    med["flop_equiv"] = _chol_equivalents(len(y), r0["n_fact"], r0["cho_inverse"],
                                          r0["n_matvec"], r0["solve_columns"], rank)
    med.update(n=len(y), n_newton=r0["n_newton"], n_fact=r0["n_fact"],
               n_matvec=r0["n_matvec"], n_inverse=r0["cho_inverse"],
               solve_columns=r0["solve_columns"], gradient=np.asarray(g))
    q.put(med)


def _run_update(args, X, y, Xn, yn, q):
    """Median time of adding ``len(yn)`` labels to a fitted model, against a refit."""
    _limit_threads(args)
    import copy

    from terragp.gp import GPClassifier, berczi_kernel

    clf = GPClassifier(kernel=berczi_kernel(THETA3, THETA4), optimizer=None,
                       solver=args.solver).fit(X, y)
    Xu, yu = np.vstack([X, Xn]), np.concatenate([y, yn])
    upd, ref = [], []
    for _ in range(args.update_repeats):
        c = copy.deepcopy(clf)
        t0 = time.perf_counter()
        c.update(Xn, yn)
        t1 = time.perf_counter()
        r = GPClassifier(kernel=clf.kernel_, optimizer=None, solver=args.solver).fit(Xu, yu)
        t2 = time.perf_counter()
        upd.append(t1 - t0)
        ref.append(t2 - t1)
    dp = float(np.max(np.abs(c.posterior_.f_hat - r.posterior_.f_hat)))
    q.put(dict(update=statistics.median(upd), refit=statistics.median(ref), df=dp,
               n_newton=c.n_newton_, n_newton_refit=r.n_newton_))


def _run_grad(args, which, X, y, q):
    _limit_threads(args)
    if which == "sklearn":
        from sklearn.gaussian_process import GaussianProcessClassifier
        from sklearn.gaussian_process import kernels as sk

        kern = sk.ConstantKernel(THETA3) * sk.RBF(np.sqrt(THETA4)) * sk.DotProduct(
            0.0, sigma_0_bounds="fixed")
        clf = GaussianProcessClassifier(kernel=kern, optimizer=None).fit(X, y)
        theta = clf.kernel_.theta
        f = lambda: clf.log_marginal_likelihood(theta, eval_gradient=True)  # noqa: E731
    else:
        from terragp.gp import GPClassifier, berczi_kernel

        clf = GPClassifier(kernel=berczi_kernel(THETA3, THETA4), optimizer=None,
                           solver=args.solver).fit(X, y)
        theta = clf.kernel_.theta
        f = lambda: clf.log_marginal_likelihood(theta, eval_gradient=True)  # noqa: E731
    times, cpus = [], []
    for _ in range(max(args.repeats, 3)):
        t0, c0 = time.perf_counter(), time.process_time()
        lml, g = f()
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    q.put(dict(t=statistics.median(times), cpu=statistics.median(cpus), lml=float(lml),
               grad=np.asarray(g)))


def _print_counts(args, c: dict, off_mode: bool) -> None:
    where = ("theta + 0.01, Newton from the old mode" if off_mode
             else "at the fitted theta, warm start at its mode")
    print(f"\nLML + gradient at n={c['n']} (RW Alg. 5.1, seed-000 kernel + LogMean, {where}; "
          f"medians of {args.count_repeats}): {c['flop_equiv']:.2f} Cholesky-equivalents by "
          f"flops ({c['n_fact']} factorisation, {c['n_inverse']} inverse from the factor, "
          f"{c['n_matvec']} products by K, {c['solve_columns']} solve columns; "
          f"{c['n_newton']} Newton); wall {c['total']:.2f}s = "
          f"{c['total'] / c['chol']:.2f} x one Cholesky ({c['chol']:.3f}s): kernel "
          f"{c['kernel']:.3f}s, Newton + factor {c['newton']:.3f}s, gradient "
          f"{c['grad']:.3f}s; CPU {c['total_cpu'] / c['chol_cpu']:.2f} x one Cholesky "
          f"({c['chol_cpu']:.3f}s)")


def _in_process(target, *a):
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=target, args=(*a, q))
    p.start()
    out = q.get()
    p.join()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n-train", type=int, default=6800)
    ap.add_argument("--n-test", type=int, default=1700)
    ap.add_argument("--d", type=int, default=25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=1, help="repeats; medians are reported")
    ap.add_argument("--solver", default="auto", choices=["auto", "cholesky", "cg"])
    ap.add_argument("--grad-n", type=int, default=2000, help="n for the LML+gradient timing "
                    "(0 to skip)")
    ap.add_argument("--skip-sklearn", action="store_true")
    ap.add_argument("--count-n", type=int, default=3000, help="n for the Cholesky-equivalent "
                    "count of one LML + gradient (0 to skip)")
    ap.add_argument("--count-repeats", type=int, default=3)
    ap.add_argument("--update-n", type=int, default=5000, help="model size for the update "
                    "timing (0 to skip)")
    ap.add_argument("--update-k", type=int, default=50, help="labels added by the update")
    ap.add_argument("--update-repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="BLAS threads of every process "
                    "(0: the library's default, every core)")
    ap.add_argument("--no-counts", dest="counts", action="store_false",
                    help="skip the Cholesky-equivalent counts of the fit")
    args = ap.parse_args(argv)

    X, y, Xs, ys = make_problem(args.n_train, args.n_test, args.d, args.seed)
    print(f"problem: n_train={len(y)} n_test={len(ys)} d={X.shape[1]} "
          f"positives={y.mean():.1%} kernel: {THETA3} exp(-r^2/(2*{THETA4})) x.T y, zero mean")
    try:
        from threadpoolctl import threadpool_info

        blas = [(i["internal_api"], i.get("num_threads")) for i in threadpool_info()]
        print(f"BLAS: {blas}; --threads {args.threads or 'default'} in every process")
    except Exception:  # pragma: no cover
        pass
    res = {"terragp": [], "sklearn": []}
    for r in range(args.repeats):
        res["terragp"].append(_in_process(_run_terragp, args, X, y, Xs))
        if not args.skip_sklearn:
            res["sklearn"].append(_in_process(_run_sklearn, args, X, y, Xs))
        print(f"  repeat {r + 1}/{args.repeats} done", file=sys.stderr)

    def med(name, key):
        return statistics.median(d[key] for d in res[name])

    n = len(y)
    nn_mb = n * n * 8 / 2**20
    print(f"\n{'':10s} {'fit wall':>9s} {'fit cpu':>9s} {'pred wall':>9s} {'total':>8s} "
          f"{'peak traced':>12s} {'max RSS':>9s} {'Newton':>7s} {'chol':>5s}")
    for name in ("terragp", "sklearn"):
        if not res[name]:
            continue
        d0 = res[name][0]
        tot = med(name, "fit_wall") + med(name, "pred_wall")
        print(f"{name:10s} {med(name, 'fit_wall'):8.2f}s {med(name, 'fit_cpu'):8.2f}s "
              f"{med(name, 'pred_wall'):8.2f}s {tot:7.2f}s "
              f"{d0['traced'] / 2**20:8.0f} MiB {d0['maxrss'] / 2**20:6.0f} MiB "
              f"{str(d0['newton'] or '-'):>7s} {d0['n_chol']:5d}")
    t = res["terragp"][0]
    print(f"\n(n x n float64 = {nn_mb:.0f} MiB; terragp peak = "
          f"{t['traced'] / 2**20 / nn_mb:.2f} n x n matrices; CG products by K: "
          f"{t.get('n_matvec')})")
    if res["sklearn"]:
        s = res["sklearn"][0]
        tot_t = med("terragp", "fit_wall") + med("terragp", "pred_wall")
        tot_s = med("sklearn", "fit_wall") + med("sklearn", "pred_wall")
        print(f"speed-up fit+predict (wall): {tot_s / tot_t:.1f}x   fit only: "
              f"{med('sklearn', 'fit_wall') / med('terragp', 'fit_wall'):.1f}x   "
              f"peak memory ratio: {s['traced'] / t['traced']:.2f}")
        dmu = np.max(np.abs(t["mu"] - s["mu"])) / np.max(np.abs(s["mu"]))
        dvar = np.max(np.abs(t["var"] - s["var"])) / np.max(np.abs(s["var"]))
        print(f"largest latent mean difference (relative to max |mean|): {dmu:.2e}; "
              f"variance: {dvar:.2e}; LML terragp {t['lml']:.6f} sklearn {s['lml']:.6f}; "
              f"largest probability difference {np.max(np.abs(t['p'] - s['p'])):.2e} "
              "(scikit-learn approximates the logistic-Gaussian integral; terragp integrates "
              "it)")
    if args.counts:
        rank = 300 if args.solver != "cholesky" else 0  # auto: CG at this n
        eq = _chol_equivalents(t["n"], t["n_chol"], 0, t["n_matvec"], 0, rank)
        print(f"fit at n={t['n']}: {eq:.2f} "
              f"Cholesky-equivalents by flops ({t['n_chol']} factorisations, "
              f"{t['n_matvec']} products by K); wall {med('terragp', 'fit_wall'):.2f}s = "
              f"{med('terragp', 'fit_wall') / t['chol_t']:.2f} x one Cholesky of B "
              f"({t['chol_t']:.2f}s, same process)")
    if args.count_n:
        Xc, yc, _, _ = make_problem(args.count_n, 1, args.d, args.seed)
        for off_mode in (False, True):
            _print_counts(args, _in_process(_run_lml_counts, args, Xc, yc, off_mode), off_mode)
    if args.update_n:
        Xa, ya, _, _ = make_problem(args.update_n + args.update_k, 1, args.d, args.seed + 1)
        u = _in_process(_run_update, args, Xa[:args.update_n], ya[:args.update_n],
                        Xa[args.update_n:], ya[args.update_n:])
        print(f"\nupdate: {args.update_k} labels into a model of {args.update_n}: "
              f"{u['update'] * 1e3:.0f} ms (median of {args.update_repeats}; "
              f"{u['n_newton']} Newton steps) vs refit on the union {u['refit']:.2f}s "
              f"({u['n_newton_refit']} Newton steps): {u['refit'] / u['update']:.1f}x; "
              f"max |f_hat difference| {u['df']:.1e}")
    if args.grad_n:
        Xg, yg = X[:args.grad_n], y[:args.grad_n]
        gt = _in_process(_run_grad, args, "terragp", Xg, yg)
        line = f"\nLML + gradient at n={len(yg)}: terragp {gt['t']:.2f}s"
        if not args.skip_sklearn:
            gs = _in_process(_run_grad, args, "sklearn", Xg, yg)
            line += (f", sklearn {gs['t']:.2f}s, ratio {gs['t'] / gt['t']:.1f}x (CPU "
                     f"{gs['cpu'] / gt['cpu']:.1f}x; medians of {max(args.repeats, 3)}); "
                     f"max |grad diff| {np.max(np.abs(gt['grad'] - gs['grad'])):.2e}")
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
