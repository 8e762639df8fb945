"""ROC/PR, normalized entropy and the misclassification-vs-rejection curve (seed 000, Sec. V)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from terragp.errors import InputError
from terragp.evaluation import (
    classification_summary,
    misclassification_vs_rejection,
    normalized_entropy,
    pr_points,
    roc_points,
)


def test_entropy_closed_forms():
    np.testing.assert_allclose(normalized_entropy(np.array([0.0, 0.5, 1.0])), [0.0, 1.0, 0.0])
    p = 0.1
    h = -(p * np.log2(p) + (1 - p) * np.log2(1 - p))
    assert normalized_entropy(np.array([p]))[0] == pytest.approx(h)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 1.0))
def test_entropy_is_in_unit_interval_and_symmetric(p):
    h = normalized_entropy(np.array([p, 1 - p]))
    assert 0.0 <= h[0] <= 1.0
    assert h[0] == pytest.approx(h[1], abs=1e-12)


def test_rejection_curve_by_hand():
    y = np.array([0, 0, 1, 1, 0])
    p = np.array([0.1, 0.55, 0.9, 0.45, 0.7])  # wrong: 0.55, 0.45, 0.7
    c = misclassification_vs_rejection(y, p, eps=np.array([0.0, 0.1, 0.3, 0.5]))
    np.testing.assert_allclose(c.fraction_classified, [1.0, 0.6, 0.4, 0.0])
    np.testing.assert_allclose(c.misclassification_rate[:3], [0.6, 1 / 3, 0.0])
    assert np.isnan(c.misclassification_rate[3])


def test_rejection_fraction_never_grows():
    rng = np.random.default_rng(1)
    y = rng.integers(0, 2, 500)
    p = np.clip(0.5 + 0.4 * (2 * y - 1) + rng.normal(0, 0.3, 500), 0, 1)
    c = misclassification_vs_rejection(y, p)
    assert c.eps[0] == 0 and c.eps[-1] == pytest.approx(0.5)
    assert np.all(np.diff(c.fraction_classified) <= 0)
    assert c.fraction_classified[0] == 1.0


def test_summary_of_a_perfect_and_a_random_classifier():
    y = np.array([0, 0, 0, 1, 1])
    s = classification_summary(y, np.array([0.0, 0.1, 0.2, 0.9, 1.0]))
    assert s["roc_auc"] == 1.0 and s["average_precision"] == 1.0
    assert s["misclassification_rate"] == 0.0 and np.isnan(s["median_entropy_wrong"])
    fpr, tpr = roc_points(y, np.array([0.0, 0.1, 0.2, 0.9, 1.0]))
    assert fpr[0] == 0 and tpr[-1] == 1
    rec, prec = pr_points(y, np.full(5, 0.5))
    assert prec.min() == pytest.approx(0.4)


def test_bad_inputs():
    with pytest.raises(InputError, match="both classes"):
        classification_summary(np.zeros(4), np.full(4, 0.2))
    with pytest.raises(InputError, match=r"in \[0, 1\]"):
        classification_summary(np.array([0, 1]), np.array([0.2, 1.5]))
    with pytest.raises(InputError, match="same length"):
        misclassification_vs_rejection(np.array([0, 1]), np.array([0.2]))
    with pytest.raises(InputError, match="empty"):
        roc_points(np.zeros(0), np.zeros(0))
    with pytest.raises(InputError, match="0 \\(traversable\\) and 1"):
        classification_summary(np.array([0, 2]), np.array([0.2, 0.3]))
