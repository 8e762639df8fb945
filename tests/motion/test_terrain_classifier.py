"""The terrain classifiers of seed 001 Sec. 4.2 / 5.2 with issue 9's calibrated Bayes filter:
the API the pipeline and the protocols use, calibration, learned transitions, the safeguard,
small and one-run classes, and the state round trip (small synthetic data, fast)."""

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.filters import bayes
from terragp.motion.terrain_classifier import GPTerrainClassifier, KNNTerrainClassifier

NAMES = np.array(["asphalt", "grass", "gravel", "sand"])


def _runs(seed, n_runs=(4, 2, 4, 3), run_len=20, D=6, sep=1.2, small=1, victim=0):
    """Positive "spectra" per run: class means apart by ``sep`` in log space, class ``small``
    close to ``victim``; a run offset and window noise. Returns F (N, D), names, run ids."""
    rng = np.random.default_rng(seed)
    C = len(n_runs)
    mu = sep * rng.normal(size=(C, D))
    mu[small] = 0.4 * mu[small] + 0.6 * mu[victim]
    F, L, G = [], [], []
    for c in range(C):
        for r in range(n_runs[c]):
            n = int(rng.integers(run_len // 2, run_len * 3 // 2))
            x = mu[c] + rng.normal(0.0, 0.3, D) + rng.normal(0.0, 1.0, (n, D))
            F.append(np.exp(x))
            L += [NAMES[c]] * n
            G += [f"{NAMES[c]}-{seed}-{r}"] * n
    return np.vstack(F), np.array(L), np.array(G)


def _scores(clf, F, L, G):
    P = clf.predict_proba(F)
    raw = clf.classes_[np.argmax(P, axis=1)]
    filt = np.empty(L.size, dtype=object)
    for u in np.unique(G):
        m = np.flatnonzero(u == G)
        filt[m] = clf.classes_[np.argmax(clf.filter_sequence(P[m]), axis=1)]
    filt = filt.astype(str)
    return (np.array([np.mean(raw[c == L] == c) for c in clf.classes_]),
            np.array([np.mean(filt[c == L] == c) for c in clf.classes_]))


def test_defaults_api_and_calibrated_probabilities():
    F, L, G = _runs(0)
    for clf in (KNNTerrainClassifier(), GPTerrainClassifier(n_hyper=60, maxiter=10)):
        clf.fit(F, L, groups=G)
        assert list(clf.classes_) == sorted(set(L))
        P = clf.predict_proba(F[:7])
        assert P.shape == (7, 4)
        np.testing.assert_allclose(P.sum(axis=1), 1.0)
        raw = clf._proba(clf.model_, clf.transform(F[:7]))
        np.testing.assert_array_equal(np.argmax(P, axis=1), np.argmax(raw, axis=1))
        np.testing.assert_allclose(P, bayes.calibrate(raw / raw.sum(axis=1, keepdims=True),
                                                      clf.temperature_))
        assert 0.5 < clf.p_stay_ < 1.0
        np.testing.assert_allclose(clf.prior_.sum(), 1.0)
        st = bayes.initial_state(4)
        st = clf.filter_step(st, P[0])
        assert st.belief.shape == (4,) and st.belief.sum() == pytest.approx(1.0)
        assert clf.filter_sequence(P).shape == P.shape


def test_stay_probability_is_learned_from_run_lengths_or_given():
    F, L, G = _runs(1)
    clf = KNNTerrainClassifier(safeguard=False).fit(F, L, groups=G)
    n_runs = np.unique(G).size
    assert clf.p_stay_ == pytest.approx(1 - (n_runs + 1) / (L.size + 2))
    np.testing.assert_allclose(clf.transition_, bayes.transition_tensor(4, clf.p_stay_))
    clf = KNNTerrainClassifier(p_stay=0.8, safeguard=False).fit(F, L, groups=G)
    assert clf.p_stay_ == 0.8
    with pytest.raises(InputError, match="p_stay"):
        KNNTerrainClassifier(p_stay=1.0).fit(F, L, groups=G)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_filter_keeps_every_class_on_held_out_runs(seed):
    """Issue 9's guarantee checked on runs the classifier did not see: balanced accuracy not
    lower than raw, no recall more than 0.1 below raw."""
    F, L, G = _runs(seed)
    clf = KNNTerrainClassifier().fit(F, L, groups=G)
    Fn, Ln, Gn = _held_out_like(F, L, seed)  # new runs of the same classes
    raw, filt = _scores(clf, Fn, Ln, Gn)
    assert filt.mean() >= raw.mean() - 1e-12
    assert np.all(filt >= raw - 0.1), (raw, filt)


def _held_out_like(F, L, seed):
    """New runs with the class means of (F, L): per class mean and sd of the log features."""
    rng = np.random.default_rng(seed + 1000)
    X = np.log(F)
    out_F, out_L, out_G = [], [], []
    for c in np.unique(L):
        m, s = X[c == L].mean(axis=0), X[c == L].std(axis=0)
        for r in range(3):
            n = int(rng.integers(10, 30))
            x = m + rng.normal(0.0, 0.3 * s) + rng.normal(0.0, 0.95, (n, m.size)) * s
            out_F.append(np.exp(x))
            out_L += [c] * n
            out_G += [f"new-{c}-{r}"] * n
    return np.vstack(out_F), np.array(out_L), np.array(out_G)


def test_tiny_and_single_run_classes_fit():
    F, L, G = _runs(2, n_runs=(4, 1, 4, 3))  # grass: one run, fewer groups than folds
    clf = KNNTerrainClassifier().fit(F, L, groups=G)
    assert list(clf.classes_) == list(NAMES)
    keep = np.flatnonzero(L != "sand")
    sand = np.flatnonzero(L == "sand")[:2]  # two windows only
    idx = np.concatenate([keep, sand])
    for clf in (KNNTerrainClassifier(), GPTerrainClassifier(n_hyper=40, maxiter=5)):
        clf.fit(F[idx], L[idx], groups=G[idx])
        assert clf.predict_proba(F[:3]).shape == (3, 4)
        assert np.all(np.isfinite(clf.filter_sequence(clf.predict_proba(F[:10]))))
    clf = KNNTerrainClassifier().fit(F, L)  # no groups: one sequence in the order given
    assert clf.predict_proba(F[:2]).shape == (2, 4)
    clf = KNNTerrainClassifier().fit(F[:, :1], L, groups=G)  # one feature is enough
    assert clf.predict_proba(F[:2, :1]).shape == (2, 4)
    with pytest.raises(InputError, match="at least 2 terrains"):
        KNNTerrainClassifier().fit(F[L == "sand"], L[L == "sand"])
    with pytest.raises(InputError, match="groups must be"):
        KNNTerrainClassifier().fit(F, L, groups=G[:-1])


def test_gp_state_round_trip_and_old_layout():
    F, L, G = _runs(3)
    clf = GPTerrainClassifier(n_hyper=40, maxiter=5).fit(F, L, groups=G)
    arrays, meta = clf.to_state()
    back = GPTerrainClassifier.from_state(arrays, meta)
    P = clf.predict_proba(F[:25])
    np.testing.assert_allclose(back.predict_proba(F[:25]), P, atol=1e-10)
    np.testing.assert_allclose(back.filter_sequence(P), clf.filter_sequence(P), atol=1e-12)
    assert back.temperature_ == clf.temperature_ and back.p_stay_ == clf.p_stay_
    # a state written before issue 9: no temperature, no filter choice, p_stay a setting
    old = {k: v for k, v in meta.items() if k not in (
        "temperature", "filter_enabled", "p_stay_given", "pseudo_count", "safeguard",
        "max_recall_drop", "observation", "class_bias", "smoothing")}
    old["p_stay"] = 0.9
    arr = {k: v for k, v in arrays.items() if k not in ("bias",)}
    prev = GPTerrainClassifier.from_state(arr, old)
    assert prev.temperature_ == 1.0 and prev.filter_enabled_ and prev.p_stay == 0.9
    assert prev.predict_proba(F[:3]).shape == (3, 4)
