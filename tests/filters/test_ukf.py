"""UKF: a linear model must give the Kalman filter's answer; angles wrap."""

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.filters import ukf


def _kalman(m, P, F, Q, H, R, z):
    m1 = F @ m
    P1 = F @ P @ F.T + Q
    S = H @ P1 @ H.T + R
    K = P1 @ H.T @ np.linalg.inv(S)
    return m1 + K @ (z - H @ m1), (np.eye(m.size) - K @ H) @ P1, m1, P1


@pytest.mark.parametrize("params", [ukf.SigmaPointParams(), ukf.SigmaPointParams(0.3, 2.0, 1.0)])
def test_linear_model_equals_kalman(params):
    rng = np.random.default_rng(0)
    n, m = 4, 2
    F = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    H = rng.standard_normal((m, n))
    A = rng.standard_normal((n, n))
    P = A @ A.T + np.eye(n)
    Q = 0.1 * np.eye(n)
    R = 0.2 * np.eye(m)
    mean = rng.standard_normal(n)
    st = ukf.GaussianState(mean, P)
    for _ in range(5):
        z = rng.standard_normal(m)
        km, kP, pm, pP = _kalman(st.mean, st.cov, F, Q, H, R, z)
        pred = ukf.predict(st, lambda X: X @ F.T, Q=Q, params=params)
        np.testing.assert_allclose(pred.mean, pm, atol=1e-10)
        np.testing.assert_allclose(pred.cov, pP, atol=1e-10)
        st = ukf.update(pred, z, lambda X: X @ H.T, R, params=params)
        np.testing.assert_allclose(st.mean, km, atol=1e-9)
        np.testing.assert_allclose(st.cov, kP, atol=1e-9)


def test_augmented_noise_equals_additive_for_linear_noise():
    rng = np.random.default_rng(1)
    F = np.array([[1.0, 0.5], [0.0, 1.0]])
    G = np.array([[0.2], [1.0]])
    q = np.array([[0.3]])
    st = ukf.GaussianState(np.array([1.0, -1.0]), np.diag([0.5, 0.2]))
    aug = ukf.predict(st, lambda X, W: X @ F.T + W @ G.T, noise_cov=q)
    add = ukf.predict(st, lambda X: X @ F.T, Q=G @ q @ G.T)
    np.testing.assert_allclose(aug.mean, add.mean, atol=1e-12)
    np.testing.assert_allclose(aug.cov, add.cov, atol=1e-12)
    assert rng is not None


@pytest.mark.parametrize("sd", [0.05, 0.1, 0.2])
def test_augmented_noise_through_a_nonlinear_model(sd):
    # x' = x + cos(w), w ~ N(0, sd^2): E cos(w) = exp(-sd^2 / 2). With n = 1 + 1 and the default
    # alpha = 1, kappa = 0 the four sigma points have weight 1/4: two at w = 0, two at
    # w = +-sqrt(2) sd, so the UKF mean is 0.5 + 0.5 cos(sqrt(2) sd), exact to second order
    st = ukf.GaussianState(np.array([1.0]), np.array([[0.3]]))
    out = ukf.predict(st, lambda X, W: X + np.cos(W), noise_cov=np.array([[sd**2]]))
    assert out.mean[0] == pytest.approx(1.0 + 0.5 + 0.5 * np.cos(np.sqrt(2) * sd), abs=1e-12)
    assert abs(out.mean[0] - (1.0 + np.exp(-sd**2 / 2))) < sd**4 / 20  # the error is O(sd^4)
    # covariance: the centre (weight 2 with beta = 2) and the noise points each put the residual
    # a = (1 - cos(sqrt(2) sd)) / 2 in: 0.3 + 3 a^2; the true value is 0.3 + var(cos w)
    a = 0.5 * (1 - np.cos(np.sqrt(2) * sd))
    assert out.cov[0, 0] == pytest.approx(0.3 + 3 * a**2, rel=1e-9)
    assert abs(out.cov[0, 0] - (0.3 + 0.5 * (1 - np.exp(-sd**2))**2)) < sd**4


def test_heading_wraps_and_averages_on_the_circle():
    # a heading just below +pi turning left crosses to -pi: the mean must stay near +-pi, not 0
    st = ukf.GaussianState(np.array([np.pi - 0.02]), np.array([[0.05**2]]))
    out = ukf.predict(st, lambda X: X + 0.05, angles=(0,))
    assert -np.pi <= out.mean[0] < np.pi
    assert abs(ukf.wrap_angle(out.mean[0] - (np.pi + 0.03))) < 1e-6
    assert out.cov[0, 0] == pytest.approx(0.05**2, rel=1e-6)  # no spurious 2 pi spread


def test_update_uses_wrapped_innovation():
    st = ukf.GaussianState(np.array([np.pi - 0.05]), np.array([[0.1**2]]))
    z = np.array([-np.pi + 0.05])  # 0.1 rad away across the cut, not 2 pi - 0.1
    out = ukf.update(st, z, lambda X: X, np.array([[0.1**2]]), angles=(0,), z_angles=(0,))
    assert abs(ukf.wrap_angle(out.mean[0] - np.pi)) < 1e-6


def test_wrap_angle_range():
    a = np.linspace(-20, 20, 1001)
    w = ukf.wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)


def test_bad_state_and_noise():
    with pytest.raises(InputError, match="mean \\(n,\\) and cov \\(n, n\\)"):
        ukf.GaussianState(np.zeros(2), np.eye(3))
    with pytest.raises(InputError, match="finite"):
        ukf.GaussianState(np.array([np.nan]), np.eye(1))
    st = ukf.GaussianState(np.zeros(2), np.eye(2))
    with pytest.raises(InputError, match="R must be"):
        ukf.update(st, np.zeros(2), lambda X: X, np.eye(3))


def test_singular_covariance_gets_a_reported_jitter():
    from terragp.errors import JitterWarning

    with pytest.warns(JitterWarning, match="UKF covariance"):
        # a variance a rounding error below zero: the first jitter (1e-12 of the largest) fixes it
        X, _, _ = ukf.sigma_points(np.zeros(2), np.diag([1.0, -1e-14]))
    assert np.all(np.isfinite(X))
