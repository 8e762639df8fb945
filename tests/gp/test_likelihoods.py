import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.special import expit

from terragp.gp.likelihoods import Gaussian, Logistic, Probit, get_likelihood


@pytest.mark.parametrize("lik", [Logistic(), Probit(), Gaussian(0.3)])
@pytest.mark.parametrize("y", [-1.0, 1.0])
def test_derivatives_match_finite_differences(lik, y):
    f = np.linspace(-6, 6, 25)
    yy = np.full_like(f, y)
    h = 1e-5
    d = lik.derivatives(yy, f)
    dp = lik.derivatives(yy, f + h)
    dm = lik.derivatives(yy, f - h)
    for k in range(3):
        np.testing.assert_allclose((dp[k] - dm[k]) / (2 * h), d[k + 1], rtol=1e-5, atol=1e-8)


def test_log_likelihoods_do_not_overflow():
    f = np.array([-800.0, 800.0])
    for lik in (Logistic(), Probit()):
        lp, d1, d2, d3 = lik.derivatives(np.array([1.0, -1.0]), f)
        assert np.all(np.isfinite(lp)) and np.all(np.isfinite(d1)) and np.all(np.isfinite(d2))


def _reference(mu, var):
    s = np.sqrt(var)
    g = lambda f: expit(f) * np.exp(-0.5 * (f - mu) ** 2 / var) / np.sqrt(2 * np.pi * var)  # noqa: E731
    pts = sorted({mu, 0.0})
    total = quad(g, -np.inf, pts[0], epsabs=1e-15, epsrel=1e-13, limit=500)[0]
    if len(pts) == 2:
        total += quad(g, pts[0], pts[1], epsabs=1e-15, epsrel=1e-13, limit=500)[0]
    total += quad(g, pts[-1], np.inf, epsabs=1e-15, epsrel=1e-13, limit=500)[0]
    del s
    return total


def test_logistic_predictive_integral_accuracy_stated_in_docs():
    worst = 0.0
    mus = np.linspace(-30, 30, 13)
    for sd in (0.1, 0.5, 1.0, 2.0, 5.0, 20.0, 100.0):
        got = Logistic().predict_proba(mus, np.full_like(mus, sd * sd))
        ref = np.array([_reference(m, sd * sd) for m in mus])
        worst = max(worst, float(np.max(np.abs(got - ref))))
    assert worst < 1e-12


def test_zero_variance_and_probit_closed_form():
    mu = np.array([-2.0, 0.0, 3.0])
    np.testing.assert_allclose(Logistic().predict_proba(mu, np.zeros(3)), expit(mu), atol=1e-14)
    from scipy.stats import norm

    np.testing.assert_allclose(Probit().predict_proba(mu, np.full(3, 3.0)),
                               norm.cdf(mu / 2.0), rtol=1e-14)


def test_probit_approximation_is_close_not_exact():
    mu, var = np.array([1.5]), np.array([4.0])
    exact = Logistic().predict_proba(mu, var)
    approx = Logistic().predict_proba(mu, var, method="probit_approx")
    assert abs(exact - approx)[0] < 0.02 and abs(exact - approx)[0] > 1e-6


@settings(max_examples=50, deadline=None)
@given(mu=st.floats(-50, 50), var=st.floats(0, 1e4))
def test_probabilities_in_unit_interval_and_symmetric(mu, var):
    p = Logistic().predict_proba(np.array([mu]), np.array([var]))[0]
    q = Logistic().predict_proba(np.array([-mu]), np.array([var]))[0]
    assert 0.0 <= p <= 1.0
    assert p + q == pytest.approx(1.0, abs=1e-12)


def test_get_likelihood_errors():
    assert isinstance(get_likelihood("probit"), Probit)
    with pytest.raises(ValueError, match="likelihood must be one of"):
        get_likelihood("cauchy")
    with pytest.raises(ValueError, match="probit_approx"):
        Logistic().predict_proba(np.zeros(1), np.zeros(1), method="magic")
