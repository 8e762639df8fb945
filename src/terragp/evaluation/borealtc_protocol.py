"""Terrain classification on BorealTC (seed 001, Sec. 4.2, on real data), split by run.

:func:`evaluate_borealtc` writes ``report.md`` (:func:`write_borealtc_report`) and
``metrics.json`` into an output folder and returns the metrics as a dict.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from terragp._outdir import prepare_output_dir
from terragp._progress import stage
from terragp._rng import RNGLike, as_generator, base_seed
from terragp.errors import InputError
from terragp.evaluation import regression as R
from terragp.evaluation.motion_protocol import single_blas_thread
from terragp.evaluation.motion_report import _write_text, write_metrics
from terragp.motion.terrain_classifier import GPTerrainClassifier, KNNTerrainClassifier

__all__ = ["evaluate_borealtc", "write_borealtc_report"]


@single_blas_thread
def evaluate_borealtc(data_dir: str | Path, out_dir: str | Path, force: bool = False,
                      random_state: RNGLike = 0, n_train: int = 1200,
                      test_fraction: float = 0.3, tau_mps: float = 0.1,
                      quick: bool = False) -> dict:
    """Terrain classification on BorealTC with a run-grouped split.

    128-sample windows of the 100 Hz vertical acceleration (windows slower than ``tau_mps`` by the
    wheel odometry dropped) are split by run (never by window): per class about
    ``test_fraction`` of the runs are held out. The GP classifier (with and without the 2-step
    Bayes filter over each test run's sequence of windows), an RBF SVM, k-NN (k = 8, with and
    without the filter) and a logistic regression are trained on the same (subsampled) windows.

    ``random_state`` (an int, a numpy Generator or None; :func:`terragp._rng.base_seed`)
    chooses the split and the subsample and seeds the classifiers; ``quick`` caps ``n_train`` at
    400.

    Returns
    -------
    dict
        ``balanced_accuracy`` and ``confusion`` per method (plus ``labels`` of the confusion
        rows/columns).
    """
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    from terragp.evaluation import motion_plots as Pl
    from terragp.io.borealtc import list_borealtc_runs
    from terragp.motion.features import borealtc_windows

    list_borealtc_runs(data_dir)  # a missing or empty folder fails before any output is made
    out = prepare_output_dir(out_dir, force=force)
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    if quick:
        n_train = min(n_train, 400)
    with stage("load BorealTC windows", timings):
        W = borealtc_windows(data_dir, tau_mps=tau_mps)
    classes = sorted(set(W.labels.tolist()))
    seed = base_seed(random_state)
    gen = as_generator(seed)
    runs = sorted(set(zip(W.labels.tolist(), W.runs.tolist(), strict=True)))
    test_runs = set()
    for c in classes:
        rc = [r for (cc, r) in runs if cc == c]
        if len(rc) < 2:
            raise InputError(f"class {c} has only {len(rc)} run(s); a run-grouped split needs two")
        k = max(1, int(round(test_fraction * len(rc))))
        test_runs |= set(gen.choice(rc, k, replace=False).tolist())
    is_test = np.isin(W.runs, list(test_runs))
    tr = np.flatnonzero(~is_test)
    te = np.flatnonzero(is_test)
    # stratified subsample of the training windows (the multi-class Laplace GPC costs about C
    # Cholesky factorisations per Newton step)
    per = n_train // len(classes)
    sub = np.concatenate([gen.choice(tr[W.labels[tr] == c],
                                     min(per, int(np.sum(W.labels[tr] == c))), replace=False)
                          for c in classes])
    Ftr, ytr, gtr = W.features[sub], W.labels[sub], W.runs[sub]
    Fte, yte = W.features[te], W.labels[te]
    pred: dict[str, np.ndarray] = {}
    with stage("fit GP classifier", timings):
        gpc = GPTerrainClassifier(n_max=n_train, n_hyper=min(300, n_train), random_state=seed).fit(
            Ftr, ytr, groups=gtr)
    with stage("GP classifier on test windows (+ Bayes filter per run)", timings):
        P = gpc.predict_proba(Fte)
        pred["gpc"] = gpc.classes_[np.argmax(P, axis=1)]
        pred["gpc_bayes"] = _filter_per_run(gpc, P, W, te)
    with stage("fit k-NN, SVM, logistic regression", timings):
        knn = KNNTerrainClassifier(k=8, n_max=n_train, random_state=seed).fit(Ftr, ytr, groups=gtr)
        Pk = knn.predict_proba(Fte)
        pred["knn"] = knn.classes_[np.argmax(Pk, axis=1)]
        pred["knn_bayes"] = _filter_per_run(knn, Pk, W, te)
        Xtr = np.log(Ftr + 1e-3)
        Xte = np.log(Fte + 1e-3)
        svm = make_pipeline(StandardScaler(), SVC(kernel="rbf", C=1.0, gamma="scale")).fit(Xtr, ytr)
        pred["svm"] = svm.predict(Xte)
        lr = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000)).fit(Xtr, ytr)
        pred["logreg"] = lr.predict(Xte)
    bal = {k: R.balanced_accuracy(yte, p, classes) for k, p in pred.items()}
    conf = {k: R.confusion_matrix(yte, p, classes).tolist() for k, p in pred.items()}
    metrics = {"balanced_accuracy": bal, "confusion": {"labels": classes, **conf}}
    clean = write_metrics(out, metrics)
    total = time.perf_counter() - t_start
    Pl.plot_confusions(out / "confusion.png", classes,
                       {k: np.array(conf[k]) for k in ("gpc", "gpc_bayes", "svm", "knn")},
                       title="BorealTC, run-grouped split (rows: true)")
    write_borealtc_report(
        out, bal, conf, classes, timings, total, data_dir=data_dir, tau_mps=tau_mps, seed=seed,
        n_windows=W.features.shape[0], n_runs=len(runs), n_runs_test=len(test_runs),
        n_test_windows=te.size, n_train_windows=tr.size, n_subsampled=sub.size,
        classifier_kernel=str(gpc.kernel_fitted_))
    return clean


def _filter_per_run(clf, P: np.ndarray, W, te: np.ndarray) -> np.ndarray:
    out = np.empty(te.size, dtype=object)
    runs = W.runs[te]
    for r in np.unique(runs):
        m = np.flatnonzero(runs == r)
        order = m[np.argsort(W.start_time_s[te][m])]
        B = clf.filter_sequence(P[order])
        out[order] = clf.classes_[np.argmax(B, axis=1)]
    return out.astype(str)




def write_borealtc_report(
        out: Path, bal: Mapping[str, float], confusion: Mapping[str, list],
        classes: Sequence[str], timings: Mapping[str, float], total: float, *,
        data_dir: str | Path, tau_mps: float, seed: int, n_windows: int, n_runs: int,
        n_runs_test: int, n_test_windows: int, n_train_windows: int, n_subsampled: int,
        classifier_kernel: str) -> None:
    """``out/report.md`` of the BorealTC terrain classification (balanced accuracies and
    confusion matrices)."""
    lines = [
        "# BorealTC terrain classification (real data)",
        "",
        "Data: BorealTC (LaRocque et al. 2024, arXiv:2403.16877, CC0 1.0), Husky A200, 100 Hz IMU. "
        f"Read from `{data_dir}`.",
        "",
        f"- windows: 128 samples of the vertical acceleration, FFT, first 64 magnitudes; windows "
        f"slower than {tau_mps} m/s (wheel odometry) dropped: {n_windows} windows in "
        f"{n_runs} runs",
        f"- split by run (never by window), seed {seed}: {n_runs_test} test runs "
        f"({n_test_windows} windows), {n_runs - n_runs_test} training runs "
        f"({n_train_windows} windows, "
        f"subsampled to {n_subsampled}, stratified)",
        "- Bayes filter: 2-step, eqs. (12)-(13), over each test run's windows in time order, with "
        "the confusion of a run-grouped 3-fold cross validation inside the training set",
        f"- GP classifier kernel: `{classifier_kernel}`",
        f"- total run time {total:.1f} s",
        "",
        "| method | balanced accuracy |",
        "|---|---|",
    ]
    names = {"gpc": "GP classifier (multi-class Laplace)",
             "gpc_bayes": "GP classifier + Bayes filter",
             "svm": "SVM (RBF)", "knn": "k-NN (k = 8)", "knn_bayes": "k-NN + Bayes filter",
             "logreg": "logistic regression (log FFT)"}
    for k in ("gpc", "gpc_bayes", "svm", "knn", "knn_bayes", "logreg"):
        lines.append(f"| {names[k]} | {bal[k]:.3f} |")
    lines += ["", f"Chance: {1 / len(classes):.2f}. For scale (issue 4): a logistic regression on "
              "log FFT magnitudes reaches about 0.49 under a run-grouped split.", "",
              "## Confusion matrices (rows true, columns predicted)", ""]
    for k in ("gpc", "gpc_bayes", "svm", "knn"):
        lines += [f"**{names[k]}**", "", "| true \\ predicted | " + " | ".join(classes) + " |",
                  "|---" * (len(classes) + 1) + "|"]
        for c, row in zip(classes, confusion[k], strict=True):
            lines.append(f"| {c} | " + " | ".join(str(v) for v in row) + " |")
        lines.append("")
    lines += ["![confusion](confusion.png)", "", "## Run time per stage", "", "| stage | s |",
              "|---|---|"] + [f"| {k} | {v:.2f} |" for k, v in timings.items()]
    _write_text(out / "report.md", "\n".join(lines) + "\n")
