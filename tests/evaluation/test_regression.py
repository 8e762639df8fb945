"""MSE, SMSE, MSDE (seed 001, Sec. 5.1) and classification scores: closed forms and invariances."""

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.evaluation import regression as R


def test_mse_smse_closed_form():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    p = y + np.array([0.1, -0.1, 0.2, 0.0])
    assert R.mse(y, p) == pytest.approx((0.01 + 0.01 + 0.04) / 4)
    assert R.smse(y, p) == pytest.approx(R.mse(y, p) / np.var(y))
    # SMSE does not depend on the scale of the values
    assert R.smse(10 * y, 10 * p) == pytest.approx(R.smse(y, p))


def _circle(n, r=5.0, w=0.1):
    t = np.arange(n) * w
    return np.column_stack([r * np.sin(t), r * (1 - np.cos(t)), t])


def test_msde_is_zero_for_identical_and_rigidly_moved_trajectories():
    a = _circle(40)
    assert R.msde(a, a) == 0.0
    # the same path started elsewhere and rotated: every segment normalised to a common start pose
    th = 0.7
    c, s = np.cos(th), np.sin(th)
    b = np.column_stack([c * a[:, 0] - s * a[:, 1] + 3.0, s * a[:, 0] + c * a[:, 1] - 2.0,
                         a[:, 2] + th])
    assert R.msde(a, b) == pytest.approx(0.0, abs=1e-12)


def test_msde_known_value_and_reference_loop():
    a = np.column_stack([np.arange(30.0), np.zeros(30), np.zeros(30)])
    b = np.column_stack([np.arange(30.0) * 1.1, np.zeros(30), np.zeros(30)])  # 10 % too fast
    # each 10-position segment spans 9 m: the end points differ by 0.9 m
    assert R.msde(a, b, 10) == pytest.approx(0.9)
    rng = np.random.default_rng(0)
    p = a + rng.normal(0, 0.1, a.shape)
    ref = []
    for i in range(3):
        sa, sb = a[10 * i : 10 * i + 10], p[10 * i : 10 * i + 10]
        ends = []
        for seg in (sa, sb):
            d = seg[-1, :2] - seg[0, :2]
            c, s = np.cos(seg[0, 2]), np.sin(seg[0, 2])
            ends.append(np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]]))
        ref.append(np.linalg.norm(ends[0] - ends[1]))
    assert R.msde(a, p, 10) == pytest.approx(np.mean(ref))


def test_classification_scores():
    t = ["a", "a", "b", "b", "c"]
    p = ["a", "b", "b", "b", "a"]
    acc, per = R.accuracy_per_class(t, p, ["a", "b", "c"])
    assert acc == pytest.approx(3 / 5)
    assert per == {"a": 0.5, "b": 1.0, "c": 0.0}
    assert R.balanced_accuracy(t, p) == pytest.approx(0.5)
    M = R.confusion_matrix(t, p, ["a", "b", "c"])
    np.testing.assert_array_equal(M, [[1, 1, 0], [0, 2, 0], [1, 0, 0]])
    assert R.applied_model_accuracy(["x", "y", "y"], ["x", "x", "y"]) == pytest.approx(2 / 3)


def test_bad_inputs():
    with pytest.raises(InputError, match="same non-empty shape"):
        R.mse([1.0, 2.0], [1.0])
    with pytest.raises(InputError, match="NaN"):
        R.mse([1.0, np.nan], [1.0, 2.0])
    with pytest.raises(InputError, match="zero variance"):
        R.smse([1.0, 1.0], [1.0, 2.0])
    with pytest.raises(InputError, match="no segment of 10"):
        R.msde(np.zeros((5, 3)), np.zeros((5, 3)))
    with pytest.raises(InputError, match="not among the classes"):
        R.confusion_matrix(["a"], ["z"], ["a", "b"])


# -- probabilistic classification metrics and repeats ------------------------------------------
def test_log_loss_matches_scikit_learn():
    from sklearn.metrics import log_loss as sk_log_loss

    from terragp.evaluation.regression import log_loss

    rng = np.random.default_rng(0)
    P = rng.dirichlet(np.ones(3), size=50)
    y = rng.choice(["a", "b", "c"], size=50)
    assert log_loss(y, P, ["a", "b", "c"]) == pytest.approx(
        sk_log_loss(y, P, labels=["a", "b", "c"]), rel=1e-12)


def test_expected_calibration_error_closed_forms():
    from terragp.evaluation.regression import expected_calibration_error as ece

    # all predictions at confidence 0.7, 70 % correct: calibrated
    P = np.tile([0.7, 0.3], (10, 1))
    y = np.array(["a"] * 7 + ["b"] * 3)
    assert ece(y, P, ["a", "b"]) == pytest.approx(0.0, abs=1e-12)
    # confidence 0.9, half correct: |0.5 - 0.9|
    P = np.tile([0.9, 0.1], (10, 1))
    y = np.array(["a"] * 5 + ["b"] * 5)
    assert ece(y, P, ["a", "b"]) == pytest.approx(0.4)
    # two bins, weighted by their share: 6 at conf 0.6 (all right), 4 at conf 1.0 (all wrong)
    P = np.array([[0.6, 0.4]] * 6 + [[0.0, 1.0]] * 4)
    y = np.array(["a"] * 6 + ["a"] * 4)
    assert ece(y, P, ["a", "b"]) == pytest.approx(0.6 * 0.4 + 0.4 * 1.0)


def test_calibration_metrics_refuse_bad_input():
    from terragp.errors import InputError
    from terragp.evaluation.regression import expected_calibration_error, log_loss

    with pytest.raises(InputError, match="not among the classes"):
        log_loss(["z"], np.array([[0.5, 0.5]]), ["a", "b"])
    with pytest.raises(InputError, match=r"\(N, C\)"):
        expected_calibration_error(["a"], np.array([0.5, 0.5]), ["a", "b"])
    with pytest.raises(InputError, match="finite"):
        log_loss(["a"], np.array([[np.nan, 0.5]]), ["a", "b"])


def test_mean_sd():
    from terragp.evaluation.regression import mean_sd

    assert mean_sd([1.0, 3.0]) == pytest.approx((2.0, np.sqrt(2.0)))
    assert mean_sd([2.0]) == (2.0, 0.0)
    assert mean_sd([1.0, float("nan"), 3.0]) == pytest.approx((2.0, np.sqrt(2.0)))
    m, s = mean_sd([])
    assert np.isnan(m) and np.isnan(s)
