"""The UKF's 2-sigma ellipses against Monte Carlo rollouts of the same GP (issue 9, item 5)."""

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.evaluation.ukf_monte_carlo import (
    GAUSSIAN_2SIGMA_SHARE,
    fraction_inside,
    monte_carlo_rollouts,
    segment_check,
)


@pytest.fixture(scope="module")
def small_case():
    from terragp.motion.dataset import drive_dataset
    from terragp.motion.velocity import GPVelocityModel
    from terragp.sim.drives import simulate_test_drive, simulate_training_drives

    train = simulate_training_drives(150, random_state=3)
    d = drive_dataset(train["grass"])
    model = GPVelocityModel("grass", n_max=150, n_hyper=100, random_state=0).fit(d.X, d.Y)
    test = drive_dataset(simulate_test_drive(60, random_state=4))
    return model, test


def test_fraction_inside_a_gaussian():
    rng = np.random.default_rng(0)
    C = np.array([[2.0, 0.6], [0.6, 0.5]])
    P = rng.multivariate_normal([1.0, -1.0], C, size=200_000)
    assert fraction_inside(P, [1.0, -1.0], C) == pytest.approx(GAUSSIAN_2SIGMA_SHARE, abs=0.005)
    # an ellipse half as wide holds the share within 1 sigma: 1 - exp(-1/2)
    assert fraction_inside(P, [1.0, -1.0], C / 4) == pytest.approx(1 - np.exp(-0.5), abs=0.005)


def test_ukf_ellipse_holds_the_monte_carlo_share_at_10_s(small_case):
    model, test = small_case
    r = segment_check(model, test, k0=0, horizon_s=10.0, n_rollouts=2000, random_state=0)
    assert r["n_steps"] == 30 and r["horizon_s"] == pytest.approx(10.0)
    for form in ("augmented", "linearised"):
        assert abs(r[f"fraction.{form}"] - GAUSSIAN_2SIGMA_SHARE) <= 0.05, r
    # the Monte Carlo cloud and the UKF ellipse have about the same area
    assert r["n_rollouts"] == 2000 and r["sd_ratio.augmented"] == pytest.approx(1.0, abs=0.1)


def test_rollouts_sample_the_gp_at_their_own_inputs(small_case):
    from terragp.motion.pipeline import initial_pose_state

    model, test = small_case
    st = initial_pose_state()
    left, right, dt = test.left[:3], test.right[:3], test.dt_s[:3]
    a = monte_carlo_rollouts(model, left, right, dt, st, 500, random_state=7)
    b = monte_carlo_rollouts(model, left, right, dt, st, 500, random_state=7)
    np.testing.assert_array_equal(a, b)  # random_state makes it reproducible
    assert a.shape == (500, 5) and np.all(np.isfinite(a))
    # one step from standing: the velocities are draws from the GP's predictive Gaussian
    one = monte_carlo_rollouts(model, left[:1], right[:1], dt[:1], st, 20_000, random_state=1)
    u = np.array([[0.0, left[0], 0.0, right[0], 0.0, 0.0]])
    mu, var = model.predict(u, return_var=True, check_range=False)
    for j in range(2):  # within 4 standard errors
        assert one[:, 3 + j].mean() == pytest.approx(mu[0, j], abs=4 * np.sqrt(var[0, j] / 2e4))
    np.testing.assert_allclose(one[:, 3:5].var(axis=0), var[0], rtol=0.05)
    with pytest.raises(InputError, match="n_rollouts"):
        monte_carlo_rollouts(model, left, right, dt, st, 1)
    with pytest.raises(InputError, match="one length"):
        monte_carlo_rollouts(model, left, right[:2], dt, st, 10)
    with pytest.raises(InputError, match="horizon"):
        segment_check(model, test, k0=50, horizon_s=10.0, n_rollouts=10)
    with pytest.raises(InputError, match="unknown noise form"):
        segment_check(model, test, noise_forms=("exact",), n_rollouts=10)
