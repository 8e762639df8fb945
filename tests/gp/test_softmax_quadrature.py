"""Deterministic multi-class predictive probabilities (issue 12): the Gauss-Hermite rule on
the C - 1 dimensions the softmax sees, against quasi- and plain Monte Carlo."""

import json

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.gp import GPClassifier
from terragp.gp import inference as inf
from terragp.gp.softmax_quadrature import (
    gauss_hermite_nodes,
    softmax_expectation,
    softmax_expectation_one,
    softmax_expectation_projected,
)


def _latents(C, n, rng, sd_max=4.5):
    mean = rng.normal(0.0, 3.0, size=(n, C))
    A = rng.normal(size=(n, C, C))
    cov = A @ np.swapaxes(A, 1, 2)
    # the widest direction's standard deviation up to sd_max (the terrain windows': 4.7)
    scale = rng.uniform(0.05, sd_max, size=n) ** 2 / np.linalg.eigvalsh(cov)[:, -1]
    return mean, cov * scale[:, None, None]


def test_three_classes_match_a_fine_quasi_monte_carlo_reference():
    mean, cov = _latents(3, 40, np.random.default_rng(3))
    ref = inf.multiclass_proba(mean, cov, method="qmc", n_samples=2**16)
    P = softmax_expectation(mean, cov)
    np.testing.assert_allclose(P.sum(axis=1), 1.0, atol=1e-12)
    # the stated tolerance for latent standard deviations up to 4.5: 5e-3 (here 2.4e-3;
    # 8.8e-4 on the simulator's held-out terrain windows, docs/performance.md)
    assert np.max(np.abs(P - ref)) < 5e-3
    # the 2000-draw Monte Carlo of the exact path is far noisier (standard error <= 0.011)
    mc = inf.multiclass_proba(mean, cov, method="mc", n_samples=2000, random_state=0)
    assert np.max(np.abs(P - mc)) < 0.05
    assert np.max(np.abs(P - ref)) < np.max(np.abs(mc - ref))


def test_more_nodes_converge_and_other_class_counts():
    mean, cov = _latents(4, 10, np.random.default_rng(4), sd_max=2.0)
    ref = inf.multiclass_proba(mean, cov, method="qmc", n_samples=2**16)
    e8 = np.max(np.abs(softmax_expectation(mean, cov, n_quadrature=8) - ref))
    e16 = np.max(np.abs(softmax_expectation(mean, cov, n_quadrature=16) - ref))
    assert e16 < 3e-3 and e16 < e8
    # two classes: the logistic of the difference, a 1-D integral
    m2, c2 = _latents(2, 5, np.random.default_rng(5))
    d = m2[:, 1] - m2[:, 0]
    v = c2[:, 0, 0] + c2[:, 1, 1] - 2 * c2[:, 0, 1]
    z = np.linspace(-12, 12, 200_001)
    w = np.exp(-0.5 * z**2)
    w /= w.sum()
    p1 = np.array([np.sum(w / (1 + np.exp(-(di + np.sqrt(vi) * z)))) for di, vi
                   in zip(d, v, strict=True)])
    np.testing.assert_allclose(softmax_expectation(m2, c2)[:, 1], p1, atol=2e-3)
    np.testing.assert_allclose(softmax_expectation(m2, c2, n_quadrature=200)[:, 1], p1,
                               atol=1e-6)


def test_a_certain_latent_gives_the_softmax_of_its_mean():
    mean = np.array([[1.0, -2.0, 0.5]])
    P = softmax_expectation(mean, np.zeros((1, 3, 3)))
    e = np.exp(mean - mean.max())
    np.testing.assert_allclose(P, e / e.sum(), atol=1e-14)


def test_bad_inputs_are_named():
    with pytest.raises(InputError, match="mean must be"):
        softmax_expectation(np.zeros((2, 3)), np.zeros((2, 2, 2)))
    with pytest.raises(InputError, match="NaN or inf"):
        softmax_expectation(np.full((1, 3), np.nan), np.zeros((1, 3, 3)))
    with pytest.raises(InputError, match="at most"):
        gauss_hermite_nodes(8, 20)
    with pytest.raises(InputError, match="C >= 2"):
        gauss_hermite_nodes(1, 20)


def test_classifier_gauss_hermite_method_and_state_round_trip():
    from terragp.gp.kernels import ConstantKernel, SquaredExponential

    rng = np.random.default_rng(0)
    X = rng.normal(size=(90, 2))
    y = (X[:, 0] > 0).astype(int) + (X[:, 1] > 0.5).astype(int)
    k = ConstantKernel(4.0) * SquaredExponential(1.0)
    gh = GPClassifier(kernel=k, optimizer=None, proba_method="gauss_hermite").fit(X, y)
    mc = GPClassifier(kernel=k, optimizer=None, random_state=0).fit(X, y)
    Xs = rng.normal(size=(30, 2))
    np.testing.assert_allclose(gh.predict_proba(Xs), mc.predict_proba(Xs), atol=0.05)
    mean, cov = gh.latent_mean_and_variance(Xs)
    np.testing.assert_allclose(gh.predict_proba(Xs), softmax_expectation(mean, cov))
    arrays, meta = gh.to_state()
    back = GPClassifier.from_state(arrays, json.loads(json.dumps(meta)))
    np.testing.assert_array_equal(back.predict_proba(Xs), gh.predict_proba(Xs))


@pytest.mark.parametrize("C", [2, 3, 4])
def test_one_latent_equals_the_batched_projection(C):
    # the streaming classification's one-window rule against the batched one, to rounding;
    # a singular projected covariance (a certain direction) included
    mean, cov = _latents(C, 12, np.random.default_rng(C))
    B, _, _ = gauss_hermite_nodes(C, 1)
    g = mean @ B
    S = np.einsum("ci,mcd,dj->mij", B, cov, B)
    S[0] = np.outer(S[0][0], S[0][0]) / S[0][0, 0]  # rank one
    n = 20 if C < 4 else 12
    ref = softmax_expectation_projected(g, S, n)
    one = np.array([softmax_expectation_one(g[i], S[i], n) for i in range(g.shape[0])])
    np.testing.assert_allclose(one, ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(one.sum(axis=1), 1.0, atol=1e-13)
