"""Terrain classification on BorealTC (seed 001, Sec. 4.2, on real data), over repeated splits.

:func:`evaluate_borealtc` writes ``report.md`` (:func:`write_borealtc_report`), ``metrics.json``,
``confusion.png`` and ``reliability.png`` into an output folder, all or none of them
(:func:`terragp._outdir.staged_output_dir`), and returns the metrics as a dict.

Two protocols (``protocol``):

* ``"run"`` (default): windows of 128 samples, never overlapping; about ``test_fraction`` of
  every class's runs are held out, a fresh draw in each of ``n_repeats`` repeats (seed
  ``random_state + r`` in repeat ``r``). Windows of one run never land on both sides.
* ``"borealtc"``: the BorealTC paper's own protocol (norlab-ulaval/BorealTC, ``main.py`` and
  ``utils/preprocessing.py``, ``partition_data``): every run is cut into consecutive 5 s
  partitions, the partitions are dealt to 5 folds by ``StratifiedKFold(5, shuffle=True)`` on their
  class, and 1.7 s windows are cut inside each partition. Partitions of one run therefore sit in
  the training and the test folds at once: neighbouring seconds of the same drive (the same
  ground, speed, tyre pressure, temperature) are in both, which flatters every classifier. The
  repeats are the folds (at most 5). Their windows step by about 0.1 s (a per-class stride that
  balances the classes); here they step by 0.5 s, which changes how often each part of a
  partition is sampled, not what is in the test folds. No Bayes filter: a test fold holds
  scattered 5 s pieces, not sequences.

Methods: the GP classifier (:class:`~terragp.motion.terrain_classifier.GPTerrainClassifier`),
with and without its 2-step Bayes filter over each test run's windows in time order, k-NN (k = 8,
with and without the filter), an RBF SVM with probabilities from ``CalibratedClassifierCV``
(sigmoid, ``ensemble=False``, folds grouped by run) and a logistic regression, all on the same
(subsampled) training windows. All give probabilities, so every method has an expected calibration
error (10 bins) and a log loss.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from terragp._outdir import staged_output_dir
from terragp._progress import progress, stage
from terragp._rng import RNGLike, as_generator, base_seed
from terragp.errors import InputError
from terragp.evaluation import regression as R
from terragp.evaluation.motion_protocol import single_blas_thread
from terragp.evaluation.motion_report import _write_text, write_metrics
from terragp.motion.terrain_classifier import GPTerrainClassifier, KNNTerrainClassifier

__all__ = ["METHODS", "PROTOCOLS", "evaluate_borealtc", "write_borealtc_report"]

METHODS = ("gpc", "gpc_bayes", "svm", "knn", "knn_bayes", "logreg")
PROTOCOLS = ("run", "borealtc")
_OUTPUTS = ("report.md", "metrics.json", "confusion.png", "reliability.png")
#: The BorealTC paper's protocol (main.py): 5 s partitions, 5 stratified folds, 1.7 s windows
_BTC_PARTITION_S, _BTC_FOLDS, _BTC_WINDOW_S, _BTC_HOP_S = 5.0, 5, 1.7, 0.5
#: fewest training windows a class needs (the terrain classifiers refuse fewer than 5)
_MIN_TRAIN = 5
_NAMES = {"gpc": "GP classifier (multi-class Laplace)", "gpc_bayes": "GP classifier + Bayes filter",
          "svm": "SVM (RBF, sigmoid-calibrated)", "knn": "k-NN (k = 8)",
          "knn_bayes": "k-NN + Bayes filter", "logreg": "logistic regression"}


def _k_test(n_units: int, test_fraction: float) -> int:
    return min(n_units - 1, max(1, int(round(test_fraction * n_units))))


def _usable_classes(W, protocol: str, test_fraction: float) -> tuple[list[str], dict[str, str]]:
    """Classes with enough runs (partitions) for the split; the others with the reason."""
    keep, left = [], {}
    for c in sorted(set(W.labels.tolist())):
        m = W.labels == c
        if protocol == "run":
            runs, counts = np.unique(W.runs[m], return_counts=True)
            if runs.size < 2:
                left[c] = f"{runs.size} run with windows; a run-grouped split needs 2"
                continue
            k = _k_test(runs.size, test_fraction)
            if int(np.sort(counts)[k:].sum()) < _MIN_TRAIN:
                left[c] = f"{int(counts.sum())} windows in {runs.size} runs: too few to train on"
                continue
        else:
            n_part = np.unique(W.partitions[m]).size
            if n_part < _BTC_FOLDS:
                left[c] = (f"{n_part} partitions of {_BTC_PARTITION_S:g} s; {_BTC_FOLDS} folds "
                           f"need {_BTC_FOLDS}")
                continue
        keep.append(c)
    return keep, left


def _run_split(W, classes: Sequence[str], test_fraction: float,
               gen: np.random.Generator) -> np.ndarray:
    """Test mask: per class ``k`` runs drawn at random (the ``k`` smallest where the draw would
    leave fewer than 5 training windows)."""
    test_runs: list[str] = []
    for c in classes:
        m = W.labels == c
        runs, counts = np.unique(W.runs[m], return_counts=True)
        k = _k_test(runs.size, test_fraction)
        pick = gen.choice(runs.size, k, replace=False)
        if counts.sum() - counts[pick].sum() < _MIN_TRAIN:
            pick = np.argsort(counts, kind="stable")[:k]
        test_runs += runs[pick].tolist()
    return np.isin(W.runs, test_runs)


def _borealtc_folds(W, seed: int) -> list[np.ndarray]:
    """Test masks of the paper's 5 folds: ``StratifiedKFold`` over the 5 s partitions."""
    from sklearn.model_selection import StratifiedKFold

    parts, first = np.unique(W.partitions, return_index=True)
    skf = StratifiedKFold(n_splits=_BTC_FOLDS, shuffle=True, random_state=seed)
    return [np.isin(W.partitions, parts[te])
            for _, te in skf.split(np.zeros(parts.size), W.labels[first])]


def _subsample(y: np.ndarray, tr: np.ndarray, classes: Sequence[str], n_train: int,
               gen: np.random.Generator) -> np.ndarray:
    """A class-stratified subsample of the training windows ``tr`` (the multi-class Laplace GPC
    costs about C Cholesky factorisations per Newton step)."""
    per = max(_MIN_TRAIN, n_train // len(classes))
    return np.concatenate([gen.choice(tr[y[tr] == c], min(per, int(np.sum(y[tr] == c))),
                                      replace=False) for c in classes])


def _calibrated_svm(X: np.ndarray, y: np.ndarray, g: np.ndarray, seed: int,
                    unit: str) -> tuple[Any, str]:
    """RBF SVM with sigmoid-calibrated probabilities; folds grouped by ``g`` where every class has
    at least 2 training groups, else by window (said in the returned description)."""
    from sklearn.calibration import CalibratedClassifierCV
    from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold
    from sklearn.svm import SVC

    n_groups = min(np.unique(g[y == c]).size for c in np.unique(y))
    svc = SVC(kernel="rbf", C=1.0, gamma="scale")
    if n_groups >= 2:
        k = min(3, n_groups)
        cv = list(StratifiedGroupKFold(n_splits=k, shuffle=True, random_state=seed).split(X, y, g))
        how = f"{k} folds grouped by {unit}"
    else:
        cv = list(StratifiedKFold(n_splits=3, shuffle=True, random_state=seed).split(X, y))
        how = f"3 folds by window (a class has a single training {unit})"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # a fold short of a class: sklearn copes
        model = CalibratedClassifierCV(svc, method="sigmoid", cv=cv, ensemble=False).fit(X, y)
    return model, how


def _beliefs_per_run(clf, P: np.ndarray, runs: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The 2-step Bayes filter over each run's windows in time order (beliefs, rows as ``P``)."""
    B = np.empty_like(P)
    for r in np.unique(runs):
        m = np.flatnonzero(runs == r)
        order = m[np.argsort(t[m], kind="stable")]
        B[order] = clf.filter_sequence(P[order])
    return B


def _one_split(W, classes: list[str], te_mask: np.ndarray, groups: np.ndarray, n_train: int,
               n_hyper: int, seed: int, bayes: bool) -> dict[str, Any]:
    """Fit every method on the training side of one split; probabilities on the test side."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    gen = as_generator(seed)
    tr, te = np.flatnonzero(~te_mask), np.flatnonzero(te_mask)
    sub = _subsample(W.labels, tr, classes, n_train, gen)
    Ftr, ytr, gtr = W.features[sub], W.labels[sub], groups[sub]
    order = np.lexsort((W.start_time_s[sub], gtr))  # each run's windows in time order
    Ftr, ytr, gtr = Ftr[order], ytr[order], gtr[order]
    Fte, yte = W.features[te], W.labels[te]
    P: dict[str, np.ndarray] = {}
    gpc = GPTerrainClassifier(n_max=n_train, n_hyper=n_hyper, random_state=seed).fit(
        Ftr, ytr, groups=gtr)
    P["gpc"] = gpc.predict_proba(Fte)
    knn = KNNTerrainClassifier(k=8, n_max=n_train, random_state=seed).fit(Ftr, ytr, groups=gtr)
    P["knn"] = knn.predict_proba(Fte)
    if bayes:
        P["gpc_bayes"] = _beliefs_per_run(gpc, P["gpc"], W.runs[te], W.start_time_s[te])
        P["knn_bayes"] = _beliefs_per_run(knn, P["knn"], W.runs[te], W.start_time_s[te])
    Xtr, Xte = np.log(Ftr + 1e-3), np.log(Fte + 1e-3)
    sc = StandardScaler().fit(Xtr)
    svm, how = _calibrated_svm(sc.transform(Xtr), ytr, gtr, seed,
                               "run" if bayes else "5 s partition")
    P["svm"] = _columns(svm.predict_proba(sc.transform(Xte)), svm.classes_, gpc.classes_)
    lr = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000)).fit(Xtr, ytr)
    P["logreg"] = _columns(lr.predict_proba(Xte), lr.classes_, gpc.classes_)
    return {"P": P, "y": yte, "classes": [str(c) for c in gpc.classes_], "kernel":
            str(gpc.kernel_fitted_), "svm_calibration": how, "n_train": int(sub.size),
            "test_runs": sorted(set(W.runs[te].tolist()))}


def _columns(P: np.ndarray, have: np.ndarray, want: np.ndarray) -> np.ndarray:
    out = np.zeros((P.shape[0], want.size))
    for j, c in enumerate(have):
        out[:, int(np.flatnonzero(want == c)[0])] = P[:, j]
    return out


def _scores(split: Mapping[str, Any], classes: list[str]) -> dict[str, dict[str, Any]]:
    """Per method: balanced accuracy, accuracy, recall per class, ECE, log loss, confusion."""
    y = split["y"]
    out = {}
    for m, P in split["P"].items():
        pred = np.asarray(split["classes"])[np.argmax(P, axis=1)]
        acc, per = R.accuracy_per_class(y, pred, classes)
        out[m] = {"balanced_accuracy": R.balanced_accuracy(y, pred, classes), "accuracy": acc,
                  "recall": per, "ece": R.expected_calibration_error(y, P, classes),
                  "log_loss": R.log_loss(y, P, classes),
                  "confusion": R.confusion_matrix(y, pred, classes).tolist()}
    return out


def _check_args(n_repeats: int, protocol: str, features: str, test_fraction: float,
                n_train: int) -> None:
    from terragp.motion.features import FEATURE_SETS

    if protocol not in PROTOCOLS:
        raise InputError(f"unknown protocol {protocol!r}; use one of {', '.join(PROTOCOLS)}")
    if features not in FEATURE_SETS:
        raise InputError(f"unknown feature set {features!r}; use one of {', '.join(FEATURE_SETS)}")
    if int(n_repeats) < 1 or (protocol == "borealtc" and int(n_repeats) > _BTC_FOLDS):
        raise InputError(f"repeats must be 1 or more (at most {_BTC_FOLDS} folds under the "
                         f"borealtc protocol), got {n_repeats}")
    if not 0 < test_fraction < 1:
        raise InputError(f"test_fraction must lie in (0, 1), got {test_fraction}")
    if int(n_train) < 20:
        raise InputError(f"n_train must be at least 20, got {n_train}")


@single_blas_thread
def evaluate_borealtc(data_dir: str | Path, out_dir: str | Path, force: bool = False,
                      random_state: RNGLike = 0, n_train: int = 1200,
                      test_fraction: float = 0.3, tau_mps: float = 0.1,
                      quick: bool = False, n_repeats: int = 5, features: str = "seed",
                      protocol: str = "run") -> dict:
    """Terrain classification on a BorealTC-like data set over ``n_repeats`` splits.

    See the module docstring for the protocols and methods. A class with too few runs (under
    ``"run"``: fewer than 2 with windows; under ``"borealtc"``: fewer than 5 partitions) is left
    out with a warning naming it; fewer than two classes left is an error.

    Parameters
    ----------
    data_dir : str or Path
        One folder per class with ``imu_XX.csv`` (and ``pro_XX.csv``), any rate.
    out_dir : str or Path
        Output folder (report.md, metrics.json, confusion.png, reliability.png).
    force : bool
        Replace a previous report.
    random_state : int, numpy Generator or None
        Repeat ``r`` uses seed ``base_seed(random_state) + r`` for its split, subsample and fits
        (under ``"borealtc"`` the seed shuffles the folds).
    n_train : int
        Training windows per split (a class-stratified subsample); ``quick`` caps it at 400.
    test_fraction : float
        Share of each class's runs held out (``"run"``).
    tau_mps : float
        Windows with a slower mean wheel speed are dropped.
    quick : bool
    n_repeats : int
        Splits (folds under ``"borealtc"``, at most 5).
    features : {"seed", "imu6"}
        :func:`terragp.motion.features.borealtc_windows`.
    protocol : {"run", "borealtc"}

    Returns
    -------
    dict
        ``balanced_accuracy``, ``balanced_accuracy_sd``, ``accuracy``, ``accuracy_sd``,
        ``ece``, ``ece_sd``, ``log_loss``, ``log_loss_sd`` (per method: mean and sd over the
        repeats), ``recall`` and ``recall_sd`` (per method and class), ``confusion`` (summed over
        the repeats, with ``labels``), ``n_repeats``, ``repeats`` (per repeat: seed, test runs,
        scores and confusion matrices), and the set-up (``protocol``, ``features``,
        ``window_samples``, ``window_s``, ``rate_hz``, ``classes``, ``classes_left_out``).
    """
    from terragp.evaluation import motion_plots as Pl
    from terragp.io.borealtc import list_borealtc_runs
    from terragp.motion.features import borealtc_windows

    _check_args(n_repeats, protocol, features, test_fraction, n_train)
    list_borealtc_runs(data_dir)  # a missing or empty folder fails before any output is made
    n_repeats, n_train = int(n_repeats), int(n_train)
    if quick:
        n_train = min(n_train, 400)
    n_hyper = min(300, n_train)
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    seed = base_seed(random_state)
    with staged_output_dir(out_dir, _OUTPUTS, force=force, what="a BorealTC report") as out:
        with stage("load windows", timings):
            if protocol == "run":
                W = borealtc_windows(data_dir, tau_mps=tau_mps, features=features)
            else:
                W = borealtc_windows(data_dir, tau_mps=tau_mps, features=features,
                                     window_s=_BTC_WINDOW_S, hop_s=_BTC_HOP_S,
                                     partition_s=_BTC_PARTITION_S)
        classes, left = _usable_classes(W, protocol, test_fraction)
        for c, why in left.items():
            warnings.warn(f"class {c} left out: {why}", UserWarning, stacklevel=3)
        if len(classes) < 2:
            raise InputError(f"fewer than two classes left to classify ({classes}); left out: "
                             + "; ".join(f"{c} ({w})" for c, w in left.items()))
        W = _restrict(W, classes)
        groups = W.runs if protocol == "run" else W.partitions
        if protocol == "run":
            masks = [_run_split(W, classes, test_fraction, as_generator(seed + r))
                     for r in range(n_repeats)]
        else:
            masks = _borealtc_folds(W, seed)[:n_repeats]
        repeats: list[dict[str, Any]] = []
        pooled: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        with stage(f"{n_repeats} repeat(s): fit and score every method", timings):
            for r in progress(range(n_repeats), "BorealTC repeats"):
                split = _one_split(W, classes, masks[r], groups, n_train, n_hyper, seed + r,
                                   bayes=protocol == "run")
                sc = _scores(split, classes)
                repeats.append({"seed": seed + r, "n_test_windows": int(masks[r].sum()),
                                "n_train_windows": split["n_train"],
                                "test_runs": split["test_runs"] if protocol == "run" else None,
                                "kernel": split["kernel"],
                                "svm_calibration": split["svm_calibration"], **_by_metric(sc)})
                for m, P in split["P"].items():
                    pooled.setdefault(m, []).append((P, split["y"]))
        metrics = _summary(repeats, classes)
        rates = np.array(list(W.rate_hz.values()))
        metrics.update({
            "n_repeats": n_repeats, "repeats": repeats, "protocol": protocol,
            "features": features, "n_features": int(W.features.shape[1]),
            "window_samples": int(W.window), "window_s": float(W.window / np.median(rates)),
            "rate_hz": {"median": float(np.median(rates)), "min": float(rates.min()),
                        "max": float(rates.max()), "per_run": dict(W.rate_hz)},
            "classes": classes, "classes_left_out": left, "n_windows": int(W.features.shape[0]),
            "n_runs": len(W.rate_hz), "seed": seed, "tau_mps": tau_mps,
            "test_fraction": test_fraction})
        clean = write_metrics(out, metrics)
        methods = [m for m in METHODS if m in metrics["balanced_accuracy"]]
        Pl.plot_confusions(out / "confusion.png", classes,
                           {m: np.array(metrics["confusion"][m]) for m in methods
                            if m in ("gpc", "gpc_bayes", "svm", "knn")},
                           title=f"BorealTC, {_split_words(protocol)}, summed over {n_repeats} "
                                 "repeat(s) (rows: true)")
        Pl.plot_reliability(out / "reliability.png", {
            _NAMES[m]: _conf_correct(pooled[m], classes)
            for m in ("gpc", "gpc_bayes", "svm") if m in pooled},
            title=f"BorealTC reliability, {_split_words(protocol)}, pooled over {n_repeats} "
                  "repeat(s)")
        timings["total"] = time.perf_counter() - t_start
        write_borealtc_report(out, metrics, timings, data_dir=data_dir)
    return clean


def _restrict(W, classes: Sequence[str]):
    from dataclasses import replace

    m = np.isin(W.labels, list(classes))
    kept = set(W.runs[m].tolist())
    return replace(W, features=W.features[m], labels=W.labels[m], runs=W.runs[m],
                   start_time_s=W.start_time_s[m], partitions=W.partitions[m],
                   rate_hz={k: v for k, v in W.rate_hz.items() if k in kept})


def _by_metric(sc: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """``{method: {metric: v}}`` as ``{metric: {method: v}}``."""
    keys = next(iter(sc.values())).keys()
    return {k: {m: sc[m][k] for m in sc} for k in keys}


def _summary(repeats: list[dict], classes: list[str]) -> dict[str, Any]:
    """Mean and sd over the repeats of every scalar metric, recall per class, summed confusion."""
    methods = [m for m in METHODS if m in repeats[0]["balanced_accuracy"]]
    out: dict[str, Any] = {}
    for key in ("balanced_accuracy", "accuracy", "ece", "log_loss"):
        ms = {m: R.mean_sd([rep[key][m] for rep in repeats]) for m in methods}
        out[key] = {m: v[0] for m, v in ms.items()}
        out[f"{key}_sd"] = {m: v[1] for m, v in ms.items()}
    rec = {m: {c: R.mean_sd([rep["recall"][m][c] for rep in repeats]) for c in classes}
           for m in methods}
    out["recall"] = {m: {c: v[0] for c, v in d.items()} for m, d in rec.items()}
    out["recall_sd"] = {m: {c: v[1] for c, v in d.items()} for m, d in rec.items()}
    out["confusion"] = {"labels": classes, **{
        m: np.sum([rep["confusion"][m] for rep in repeats], axis=0).tolist() for m in methods}}
    return out


def _conf_correct(parts: list[tuple[np.ndarray, np.ndarray]], classes: list[str]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Top-label confidence and correctness of pooled test windows (the reliability diagram)."""
    P = np.vstack([p for p, _ in parts])
    y = np.concatenate([t for _, t in parts])
    idx = np.searchsorted(np.asarray(classes), y)
    return P.max(axis=1), (np.argmax(P, axis=1) == idx).astype(float)


def _split_words(protocol: str) -> str:
    return "split by run" if protocol == "run" else "the BorealTC paper's split (5 s partitions)"


def write_borealtc_report(out: Path, metrics: Mapping[str, Any], timings: Mapping[str, float],
                          *, data_dir: str | Path) -> None:
    """``out/report.md`` of :func:`evaluate_borealtc`: the set-up (measured rate, window
    duration, split), mean +- sd of every metric, recall per class, summed confusion matrices,
    the figures and the run time per stage."""
    m = metrics
    classes = list(m["classes"])
    methods = [k for k in METHODS if k in m["balanced_accuracy"]]
    rate = m["rate_hz"]
    n = m["n_repeats"]
    rates = sorted({round(v, 2) for v in rate["per_run"].values()})
    w = m["window_samples"]
    rate_words = (f"{rates[0]:g} Hz in every run" if len(rates) == 1 else
                  f"per run {rate['min']:.4g} to {rate['max']:.4g} Hz (median "
                  f"{rate['median']:.4g} Hz; the window lasts {w / rate['max']:.3g} to "
                  f"{w / rate['min']:.3g} s)")
    feat = ("seed 001, eq. (11): FFT magnitudes of the vertical acceleration"
            if m["features"] == "seed" else
            "imu6: FFT magnitudes of all six IMU axes, plus mean |x| and sd of the motor currents "
            "and wheel speeds where every run has its pro file")
    if m["protocol"] == "run":
        split = (f"split by run (never by window): about {100 * m['test_fraction']:.0f} % of each "
                 "class's runs held out, a new "
                 f"draw per repeat (seeds {m['seed']} to {m['seed'] + n - 1})")
    else:
        split = ("the BorealTC paper's protocol (norlab-ulaval/BorealTC, utils/preprocessing.py "
                 "partition_data): runs cut into 5 s partitions, StratifiedKFold(5, shuffle) over "
                 f"the partitions (seed {m['seed']}), windows inside each partition every 0.5 s; "
                 "partitions of one run sit on both sides of a fold, so this flatters; no Bayes "
                 "filter (a fold holds scattered 5 s pieces)")
    lines = [
        "# BorealTC terrain classification (real data)", "",
        "Data: BorealTC (LaRocque et al. 2024, arXiv:2403.16877, CC0 1.0), Husky A200, or a data "
        f"set in its layout. Read from `{data_dir}`.", "",
        f"- IMU rate measured from the stamps (median period): {rate_words}",
        f"- windows: {m['window_samples']} samples = {m['window_s']:.3g} s at {rate['median']:.4g}"
        f" Hz; windows slower than {m['tau_mps']} m/s (wheel odometry) dropped: {m['n_windows']} "
        f"windows in {m['n_runs']} runs of {len(classes)} classes ({', '.join(classes)})",
        f"- features ({m['n_features']} per window): {feat}",
        f"- {split}; {n} repeat(s)",
    ]
    for c, why in m["classes_left_out"].items():
        lines.append(f"- class **{c} left out**: {why}")
    rep0 = m["repeats"][0]
    if m["protocol"] == "run":
        lines.append("- Bayes filter: 2-step, eqs. (12)-(13), over each test run's windows in time "
                     "order")
    lines += [
        f"- SVM probabilities: CalibratedClassifierCV(SVC(rbf), sigmoid, ensemble=False), "
        f"{rep0['svm_calibration']}",
        f"- training windows per repeat: {rep0['n_train_windows']} (class-stratified subsample); "
        f"GP classifier kernel (repeat 1): `{rep0['kernel']}`",
        f"- total run time {timings.get('total', float('nan')):.1f} s", "",
        f"## Scores, mean +- sd over {n} repeat(s)", "",
        "| method | balanced accuracy | accuracy | ECE (10 bins) | log loss |",
        "|---|---|---|---|---|"]

    def ms(key: str, k: str, nd: int = 3) -> str:
        v, sd = m[key][k], m[f"{key}_sd"][k]
        return "n/a" if v is None else f"{v:.{nd}f} +- {sd:.{nd}f}"

    for k in methods:
        lines.append(f"| {_NAMES[k]} | {ms('balanced_accuracy', k)} | {ms('accuracy', k)} | "
                     f"{ms('ece', k)} | {ms('log_loss', k)} |")
    lines += ["", f"Chance: {1 / len(classes):.2f}. ECE: expected calibration error of the top "
              "label (Guo et al. 2017); 0 is calibrated.", ""]
    if m["protocol"] == "borealtc":
        lines += ["For comparison, the BorealTC paper's own accuracies on BorealTC under this "
                  "protocol (their `metrics/*.dat`, 1.7 s windows, all proprioceptive channels): "
                  "CNN 93.96 %, Mamba 93.51 %, SVM 78.04 %.", ""]
    lines += ["## Recall per class (mean over repeats)", "",
              "| method | " + " | ".join(classes) + " |", "|---" * (len(classes) + 1) + "|"]
    for k in methods:
        lines.append(f"| {_NAMES[k]} | " + " | ".join(
            f"{m['recall'][k][c]:.2f} +- {m['recall_sd'][k][c]:.2f}" for c in classes) + " |")
    lines += ["", "## Balanced accuracy per repeat", "",
              "| repeat | seed | test windows | " + " | ".join(methods) + " |",
              "|---" * (len(methods) + 3) + "|"]
    for i, rep in enumerate(m["repeats"]):
        lines.append(f"| {i + 1} | {rep['seed']} | {rep['n_test_windows']} | " + " | ".join(
            f"{rep['balanced_accuracy'][k]:.3f}" for k in methods) + " |")
    lines += ["", f"## Confusion matrices summed over {n} repeat(s) (rows true, columns "
              "predicted)", ""]
    for k in [k for k in ("gpc", "gpc_bayes", "svm", "knn") if k in methods]:
        lines += [f"**{_NAMES[k]}**", "", "| true \\ predicted | " + " | ".join(classes) + " |",
                  "|---" * (len(classes) + 1) + "|"]
        for c, row in zip(classes, m["confusion"][k], strict=True):
            lines.append(f"| {c} | " + " | ".join(str(v) for v in row) + " |")
        lines.append("")
    lines += ["![confusion](confusion.png)", "",
              "Reliability (accuracy against confidence of the top label, test windows of all "
              "repeats pooled):", "", "![reliability](reliability.png)", "",
              "## Run time per stage", "", "| stage | s |", "|---|---|"]
    lines += [f"| {k} | {v:.2f} |" for k, v in timings.items()]
    _write_text(out / "report.md", "\n".join(lines) + "\n")
