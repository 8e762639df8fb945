"""The 2-step Bayes filter of seed 001, eqs. (12)-(13)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from terragp.errors import InputError
from terragp.filters import bayes


def test_transition_tensor_is_a_distribution():
    for C in (2, 3, 5):
        T = bayes.transition_tensor(C, p_stay=0.85)
        np.testing.assert_allclose(T.sum(axis=2), 1.0)
        assert np.all(T >= 0)
        assert T[0, 0, 0] == pytest.approx(0.85)
    T = bayes.transition_tensor(3, p_stay=0.9)
    assert T[0, 1, 0] < T[0, 1, 2]  # going straight back after a change is rarer


def test_prediction_is_the_double_sum_of_eq_12():
    rng = np.random.default_rng(0)
    C = 3
    T = rng.dirichlet(np.ones(C), size=(C, C))
    b1, b2 = rng.dirichlet(np.ones(C)), rng.dirichlet(np.ones(C))
    ref = np.zeros(C)
    for k in range(C):
        for j in range(C):
            for i in range(C):
                ref[k] += T[i, j, k] * b1[j] * b2[i]
    got = bayes.predict(bayes.BeliefState(b1, b2), T)
    assert isinstance(got, bayes.BeliefState)
    np.testing.assert_allclose(got.belief, ref / ref.sum())
    np.testing.assert_array_equal(got.previous, b1)  # the history shifts at the prediction


def test_trusting_classifier_multiplies_by_proba():
    pred = np.array([0.5, 0.3, 0.2])
    p = np.array([0.1, 0.6, 0.3])
    lik = bayes.observation_likelihood(p)
    st0 = bayes.initial_state(3)
    out = bayes.update(bayes.BeliefState(pred, st0.belief), lik)
    np.testing.assert_allclose(out.belief, pred * p / (pred * p).sum())
    np.testing.assert_allclose(out.previous, st0.belief)


def test_confusion_discounts_an_unreliable_answer():
    # the classifier often says class 1 for true class 0: an answer "1" is weak evidence for 1
    conf = np.array([[50.0, 40.0], [0.0, 90.0]])
    lik = bayes.observation_likelihood(np.array([0.0, 1.0]), conf)
    trust = bayes.observation_likelihood(np.array([0.0, 1.0]))
    assert lik[0] > 0 and trust[0] == 0
    assert lik[1] / lik[0] < 10


def test_single_false_classification_is_smoothed():
    T = bayes.transition_tensor(3, 0.95)
    conf = np.diag([40.0, 40.0, 40.0]) + 5.0
    probas = np.array([[0.9, 0.05, 0.05]] * 5 + [[0.05, 0.9, 0.05]] + [[0.9, 0.05, 0.05]] * 3)
    B = bayes.filter_sequence(probas, T, conf)
    assert np.all(np.argmax(B, axis=1) == 0)
    # and a lasting change is followed
    probas = np.array([[0.9, 0.05, 0.05]] * 5 + [[0.05, 0.9, 0.05]] * 6)
    B = bayes.filter_sequence(probas, T, conf)
    assert np.argmax(B[-1]) == 1


@settings(max_examples=60, deadline=None)
@given(
    arrays(np.float64, (6, 3), elements=st.floats(0.0, 1.0)),
    st.floats(0.05, 0.99),
    arrays(np.float64, (3, 3), elements=st.floats(0.0, 50.0)),
)
def test_beliefs_are_distributions(raw, p_stay, conf):
    probas = raw + 1e-9
    probas /= probas.sum(axis=1, keepdims=True)
    T = bayes.transition_tensor(3, p_stay)
    for c in (None, conf):
        B = bayes.filter_sequence(probas, T, c)
        assert np.all(B >= 0)
        np.testing.assert_allclose(B.sum(axis=1), 1.0, atol=1e-9)


def test_bad_inputs():
    with pytest.raises(InputError, match="at least 2 terrain classes"):
        bayes.initial_state(1)
    with pytest.raises(InputError, match="p_stay must be in"):
        bayes.transition_tensor(3, 1.0)
    with pytest.raises(InputError, match="non-negative"):
        bayes.observation_likelihood(np.array([0.5, -0.1, 0.6]))
    with pytest.raises(InputError, match="transition tensor must be"):
        bayes.predict(bayes.initial_state(3), np.ones((2, 2, 2)))
    with pytest.raises(InputError, match="confusion must be"):
        bayes.observation_likelihood(np.array([0.5, 0.5]), np.ones((3, 3)))


# -- issue 9: calibration, soft confusion, learned transitions, the safeguard ----------------

def _synthetic_outputs(seed, n_classes=3, small=1, victim=0, n_runs=(6, 2, 6), run_len=30,
                       temp=3.0, sep=3.0):
    """Under-confident classifier outputs per run that trigger issue 9's failure: a small class
    whose windows score close to ``victim`` (so the cross validation calls them ``victim``),
    outputs softened by ``temp``. Returns outputs (N, C), classes (N,), runs (N,)."""
    rng = np.random.default_rng(seed)
    C = n_classes
    mu = sep * np.eye(C)
    mu[small] = 0.45 * sep * np.eye(C)[small] + 0.75 * sep * np.eye(C)[victim]
    P, y, g = [], [], []
    for x in range(C):
        for _ in range(n_runs[x]):
            n = int(rng.integers(run_len // 2, run_len * 3 // 2))
            s = mu[x] + rng.normal(0.0, 0.5, C) + rng.normal(0.0, 1.0, (n, C))
            z = s / temp
            z -= z.max(axis=1, keepdims=True)
            p = np.exp(z)
            P.append(p / p.sum(axis=1, keepdims=True))
            y += [x] * n
            g += [len(P)] * n
    return np.vstack(P), np.array(y), np.array(g)


_LAYOUTS = {
    "3 classes": {},
    "4 classes, small 1 ~ 0": {"n_classes": 4, "n_runs": (6, 2, 6, 5)},
    "4 classes, small 3 ~ 2": {"n_classes": 4, "small": 3, "victim": 2, "n_runs": (6, 5, 6, 2)},
}


def _filtered_recalls(P, y, g, T, conf, C, prior=None):
    pred = np.empty(y.size, dtype=int)
    for u in np.unique(g):
        m = g == u
        pred[m] = np.argmax(bayes.filter_sequence(P[m], T, conf, prior), axis=1)
    return np.array([np.mean(pred[y == c] == c) for c in range(C)])


@pytest.mark.parametrize("observation", ["scaled", "confusion"])
@pytest.mark.parametrize("layout", list(_LAYOUTS))
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_old_eq13_erases_a_class_the_new_one_does_not(seed, layout, observation):
    """Issue 9: hard-count confusion + raw outputs + p_stay 0.9 erase the victim class on
    held-out runs; calibration + the scaled likelihood (the classifiers' default) or the soft
    confusion + a learned stay probability + the safeguard keep balanced accuracy and every
    recall within 0.1 of raw."""
    kw = _LAYOUTS[layout]
    C = kw.get("n_classes", 3)
    victim = kw.get("victim", 0)
    Pt, yt, gt = _synthetic_outputs(seed, **kw)  # the training cross-validation outputs
    Pe, ye, ge = _synthetic_outputs(seed + 100, **kw)  # new runs
    raw = np.array([np.mean(np.argmax(Pe, axis=1)[ye == c] == c) for c in range(C)])
    hard = np.zeros((C, C))
    np.add.at(hard, (yt, np.argmax(Pt, axis=1)), 1.0)
    old = _filtered_recalls(Pe, ye, ge, bayes.transition_tensor(C, 0.9), hard, C)
    assert old[victim] < raw[victim] - 0.5  # the reported failure, reproduced
    temp = bayes.fit_temperature(Pt, yt)
    assert temp < 1.0  # under-confident outputs are sharpened
    Qt, Qe = bayes.calibrate(Pt, temp), bayes.calibrate(Pe, temp)
    if observation == "scaled":
        conf, prior = None, np.bincount(yt, minlength=C) / yt.size
        s = C / (yt.size + C)  # a pseudo-count of 1 per class
        Qt, Qe = (1 - s) * Qt + s * prior, (1 - s) * Qe + s * prior
    else:
        conf, prior = bayes.soft_confusion(Qt, yt, C), None
    p = bayes.stay_probability(yt, gt)
    best, info = bayes.select_stay_probability(Qt, yt, gt, [p, 1 - 4 * (1 - p)], conf, prior)
    if best is None:
        new = raw
    else:
        new = _filtered_recalls(Qe, ye, ge, bayes.transition_tensor(C, best), conf, C, prior)
    assert new.mean() >= raw.mean()
    assert np.all(new >= raw - 0.1), (raw, new)


def test_calibration_keeps_the_argmax_and_fits_a_known_temperature():
    rng = np.random.default_rng(3)
    logits = rng.normal(0.0, 2.0, (4000, 4))
    true = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    y = np.array([rng.choice(4, p=p) for p in true])
    soft = bayes.calibrate(true, 2.5)  # an under-confident classifier
    np.testing.assert_array_equal(np.argmax(soft, axis=1), np.argmax(true, axis=1))
    temp = bayes.fit_temperature(soft, y)
    assert temp == pytest.approx(1 / 2.5, rel=0.1)
    np.testing.assert_allclose(bayes.calibrate(soft, temp), true, atol=0.05)
    np.testing.assert_allclose(bayes.calibrate(true, 1.0), true)


def test_soft_confusion_factor_has_prior_mean_one():
    """With the prior taken from the same table, sum_x p(x) L(x) = 1 for every output."""
    rng = np.random.default_rng(4)
    Q = rng.dirichlet(np.ones(3), size=200)
    y = rng.integers(0, 3, 200)
    M = bayes.soft_confusion(Q, y, 3, pseudo_count=0.5)
    np.testing.assert_allclose(M.sum(), 200 + 9 * 0.5)
    prior = M.sum(axis=1) / M.sum()
    for q in rng.dirichlet(np.ones(3), size=20):
        L = bayes.observation_likelihood(q, M)
        assert np.all(L > 0)
        assert prior @ L == pytest.approx(1.0, abs=1e-4)  # the 1e-3 cell floor shifts it a hair
    # a perfect confusion gives the scaled likelihood q / p(x)
    q = np.array([0.2, 0.5, 0.3])
    D = np.diag([10.0, 30.0, 60.0])
    np.testing.assert_allclose(bayes.observation_likelihood(q, D * 1e6),
                               q / np.array([0.1, 0.3, 0.6]), rtol=1e-6)


def test_stay_probability_from_durations():
    # one run of 99 windows, one terrain: 1 segment of 99 -> (1 + 1) / (99 + 2)
    assert bayes.stay_probability(np.zeros(99, int)) == pytest.approx(1 - 2 / 101)
    # ten runs of 20 windows each: p_stay about 1 - 1/20 (the runs' ends count as changes)
    lab = np.repeat(np.arange(10) % 3, 20)
    runs = np.repeat(np.arange(10), 20)
    assert bayes.stay_probability(lab, runs) == pytest.approx(1 - 11 / 202)
    # changes inside a run are counted: 2 changes -> 3 segments
    lab = np.array([0] * 10 + [1] * 10 + [0] * 10)
    assert bayes.stay_probability(lab) == pytest.approx(1 - 4 / 32)
    # never 1, even for a short single run
    assert 0 < bayes.stay_probability(np.zeros(2, int)) < 1


def test_safeguard_turns_a_harmful_filter_off():
    # terrain 1 comes in bursts of two windows inside long stretches of 0: a sticky filter
    # smooths the bursts away (recall of 1 falls), so no stay probability is chosen
    C = 3
    y = np.tile(np.r_[np.zeros(20, int), [1, 1], np.full(20, 2), [1, 1]], 5)
    P = np.full((y.size, C), 0.2)
    P[np.arange(y.size), y] = 0.6
    best, info = bayes.select_stay_probability(P, y, None, [0.99, 0.95], None)
    assert best is None
    assert info["balanced_accuracy_raw"] == 1.0
    assert all(r[1] < 0.9 for r in info["recall"].values())
    # steady terrains with every third window misclassified: the filter is kept
    yl = np.repeat(np.arange(C), 30)
    Pl = np.full((yl.size, C), 0.3)
    Pl[np.arange(yl.size), yl] = 0.4
    Pl[::3] = np.roll(Pl[::3], 1, axis=1)  # every third window misclassified
    best, info = bayes.select_stay_probability(Pl, yl, None, [0.99], None)
    assert best == 0.99 and info["balanced_accuracy"][0.99] > info["balanced_accuracy_raw"]


def test_new_functions_refuse_bad_input():
    with pytest.raises(InputError, match="temperature must be positive"):
        bayes.calibrate(np.array([0.5, 0.5]), 0.0)
    with pytest.raises(InputError, match="class indices"):
        bayes.fit_temperature(np.full((3, 2), 0.5), np.array([0, 1, 2]))
    with pytest.raises(InputError, match="pseudo_count"):
        bayes.soft_confusion(np.full((3, 2), 0.5), np.array([0, 1, 1]), 2, 0.0)
    with pytest.raises(InputError, match="groups must match"):
        bayes.stay_probability(np.zeros(3, int), np.zeros(4))
