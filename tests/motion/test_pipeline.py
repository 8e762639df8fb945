"""The streaming dynamic approach (Algorithm 1) on a tiny simulated world."""

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.motion.pipeline import DynamicPredictor, predict_fixed, run_dynamic
from terragp.motion.terrain_classifier import KNNTerrainClassifier


def test_classifier_probabilities_and_names(tiny_world, tiny_gpc):
    P = tiny_gpc.predict_proba(tiny_world["F"][:10])
    assert P.shape == (10, 3)
    np.testing.assert_allclose(P.sum(axis=1), 1.0)
    assert list(tiny_gpc.classes_) == ["asphalt", "field", "grass"]
    assert tiny_gpc.confusion_ is not None
    # the training windows are mostly recognised
    assert np.mean(tiny_gpc.predict(tiny_world["F"]) == tiny_world["L"]) > 0.6
    with pytest.raises(InputError, match="unknown terrain 'snow'"):
        tiny_gpc.index_of("snow")
    with pytest.raises(InputError, match="expected 64 vibration features"):
        tiny_gpc.predict_proba(np.ones((1, 10)))


def test_dynamic_run_end_to_end(tiny_world, tiny_gpc, tiny_models):
    ds = tiny_world["test_ds"]
    res = run_dynamic(tiny_world["test"], ds, tiny_gpc, tiny_models)
    tr = res.trajectory
    K = ds.stamp_ns.size
    assert tr.mean.shape == (K, 5) and tr.cov.shape == (K, 5, 5)
    assert np.all(np.isfinite(tr.mean))
    assert res.class_stamp_ns.size > 0
    np.testing.assert_allclose(res.belief.sum(axis=1), 1.0)
    # the pose uncertainty grows from the well-known start (seed 001, Fig. 3)
    area = np.array([np.linalg.det(c[:2, :2]) for c in tr.cov])
    assert area[-1] > 100 * area[0]
    # applied models only change at classifications: between two, the model is kept
    changes = np.flatnonzero(tr.applied[1:] != tr.applied[:-1])
    assert changes.size <= res.class_stamp_ns.size


def test_fixed_model_and_mean_only(tiny_world, tiny_models):
    ds = tiny_world["test_ds"]
    t = predict_fixed(tiny_models["grass"], ds, use_ukf=False)
    assert np.all(t.cov[1:] == 0)
    assert np.all(t.applied == "grass")


def test_missing_velocity_model_and_unknown_initial_terrain(tiny_gpc, tiny_models):
    with pytest.raises(InputError, match=r"no velocity model for terrain\(s\) \['field'\]"):
        DynamicPredictor(tiny_gpc, {k: v for k, v in tiny_models.items() if k != "field"})
    with pytest.raises(InputError, match="unknown terrain 'mud'"):
        DynamicPredictor(tiny_gpc, tiny_models, initial_terrain="mud")


def test_streaming_bad_input(tiny_gpc, tiny_models):
    p = DynamicPredictor(tiny_gpc, tiny_models)
    p.add_imu(np.arange(10) * 10_000_000, np.full(10, 9.81))
    with pytest.raises(InputError, match="backwards"):
        p.add_imu(np.array([50_000_000]), np.array([9.81]))
    p.add_command(0, 1.0, 1.0)
    with pytest.raises(InputError, match="backwards"):
        p.add_command(0, 1.0, 1.0)
    with pytest.raises(InputError, match="NaN"):
        p.add_command(10, np.nan, 1.0)
    # NaN samples and gaps reset the window instead of classifying across them
    p2 = DynamicPredictor(tiny_gpc, tiny_models, tau_mps=-1.0)
    az = np.full(200, 9.81)
    az[100] = np.nan
    p2.add_imu(np.arange(200) * 10_000_000, az)
    assert p2.classifications == [] and p2.n_nan == 1
    p2.add_imu(np.arange(200, 330) * 10_000_000 + 2_000_000_000, np.full(130, 9.81))
    assert p2.n_gaps == 1 and len(p2.classifications) == 1


def test_knn_vote_shares(tiny_world):
    # the k-NN's own outputs are vote shares; predict_proba returns their temperature
    # calibration (issue 9), which keeps the zeros and the argmax
    from terragp.filters import bayes

    knn = KNNTerrainClassifier(k=8, random_state=0).fit(tiny_world["F"], tiny_world["L"])
    votes = knn._proba(knn.model_, knn.transform(tiny_world["F"][:5]))
    np.testing.assert_allclose((votes * 8) % 1, 0, atol=1e-12)
    P = knn.predict_proba(tiny_world["F"][:5])
    np.testing.assert_allclose(P, bayes.calibrate(votes, knn.temperature_), atol=1e-12)
    np.testing.assert_array_equal(P == 0, votes == 0)


class _LinearModel:
    """A known velocity model: v = 0.9 (l + r) / 2, omega = 0.5 (r - l) / 0.8, fixed variance."""

    name = "linear"

    def __init__(self, var=(0.01, 0.001)):
        self.var = np.array(var)

    def predict(self, X, return_var=False, check_range=True):
        m = np.column_stack([0.45 * (X[:, 1] + X[:, 3]), 0.625 * (X[:, 3] - X[:, 1])])
        return (m, np.tile(self.var, (X.shape[0], 1))) if return_var else m


def _unicycle_moments(x0, th0, mv, mw, sv, sw, dt):
    """Closed-form mean and covariance of p' = p + v dt [cos, sin](th + omega dt / 2) for
    independent v ~ N(mv, sv), omega ~ N(mw, sw): E cos(a + e) = cos(a) exp(-var(e) / 2)."""
    am = th0 + 0.5 * dt * mw
    k = sw * dt**2 / 8.0  # var(omega dt / 2) / 2
    ec, es = np.cos(am) * np.exp(-k), np.sin(am) * np.exp(-k)
    e2 = np.exp(-4.0 * k)
    ecc, ess, ecs = (1 + np.cos(2 * am) * e2) / 2, (1 - np.cos(2 * am) * e2) / 2, \
        np.sin(2 * am) * e2 / 2
    m2 = mv**2 + sv
    mean = np.array([x0[0] + dt * mv * ec, x0[1] + dt * mv * es])
    cov = dt**2 * np.array([[m2 * ecc - mv**2 * ec**2, m2 * ecs - mv**2 * ec * es],
                            [m2 * ecs - mv**2 * ec * es, m2 * ess - mv**2 * es**2]])
    return mean, cov


def test_velocity_step_mean_and_noise_mapping():
    from terragp.filters.ukf import GaussianState
    from terragp.motion.pipeline import velocity_step

    st = GaussianState(np.array([1.0, 2.0, 0.3, 0.0, 0.0]), np.eye(5) * 1e-14)
    cmd = np.array([0.0, 1.0, 0.0, 1.4])
    lin, m, _, _ = velocity_step(st, _LinearModel(), cmd, 0.5, use_ukf=True, noise="linearised")
    aug, m2, _, _ = velocity_step(st, _LinearModel(), cmd, 0.5, use_ukf=True)
    b, *_ = velocity_step(st, _LinearModel(), cmd, 0.5, use_ukf=False)
    # the linearised form keeps the mean of the mean-only propagation
    np.testing.assert_allclose(lin.mean, b.mean, atol=1e-9)
    np.testing.assert_allclose(m, [1.08, 0.25])
    np.testing.assert_allclose(m2, [1.08, 0.25])
    # exact unicycle step with the midpoint heading
    th = 0.3 + 0.25 * 0.5
    np.testing.assert_allclose(b.mean[:2], [1.0 + 1.08 * 0.5 * np.cos(0.3 + 0.0625),
                                            2.0 + 1.08 * 0.5 * np.sin(0.3 + 0.0625)])
    assert b.mean[2] == pytest.approx(th)
    for a in (lin, aug):
        # the GP variance is the variance of the new velocities, and moves the heading by
        # dt^2 var
        assert a.cov[3, 3] == pytest.approx(0.01, rel=1e-6)
        assert a.cov[4, 4] == pytest.approx(0.001, rel=1e-6)
        assert a.cov[2, 2] == pytest.approx(0.25 * 0.001, rel=1e-6)
    # augmented sigma points: the noise goes through the step's kinematics, so the pose moments
    # are those of the unicycle under noisy (v, omega) (closed form), not the linearisation's
    mean, cov = _unicycle_moments((1.0, 2.0), 0.3, 1.08, 0.25, 0.01, 0.001, 0.5)
    np.testing.assert_allclose(aug.mean[:2], mean, atol=1e-8)
    assert abs(aug.mean[0] - b.mean[0]) > 1e-5  # E cos shrinks with the heading noise
    np.testing.assert_allclose(aug.cov[:2, :2], cov, rtol=2e-3)
    with pytest.raises(InputError, match="unknown noise form 'exact'"):
        velocity_step(st, _LinearModel(), cmd, 0.5, noise="exact")


def test_augmented_noise_is_pushed_through_the_kinematics():
    # a heading noise of 0.22 rad sd in one step: the linearised J var J^T keeps the noise-free
    # mean, the augmented form finds the closed-form mean (E cos shrinks) and the moments to
    # within a few per cent (its +-sqrt(7) sd sigma points overstate the fourth moment a little)
    from terragp.filters.ukf import GaussianState
    from terragp.motion.pipeline import velocity_step

    st = GaussianState(np.array([0.0, 0.0, 0.0, 0.0, 0.0]), np.eye(5) * 1e-14)
    cmd = np.array([0.0, 1.0, 0.0, 1.0])
    model = _LinearModel(var=(0.01, 0.05))
    aug, *_ = velocity_step(st, model, cmd, 1.0)
    lin, *_ = velocity_step(st, model, cmd, 1.0, noise="linearised")
    mean, cov = _unicycle_moments((0.0, 0.0), 0.0, 0.9, 0.0, 0.01, 0.05, 1.0)
    assert abs(lin.mean[0] - mean[0]) > 5e-3
    assert abs(aug.mean[0] - mean[0]) < 0.01 * abs(lin.mean[0] - mean[0])
    np.testing.assert_allclose(np.diag(aug.cov[:2, :2]), np.diag(cov), rtol=0.05)


def test_before_the_first_window_the_prior_mixture_is_applied(tiny_gpc, tiny_models):
    from terragp.motion.pipeline import initial_pose_state

    start = initial_pose_state(1.0, -2.0, 0.4, pos_std_m=1e-7, theta_std_rad=1e-7)
    start = type(start)(start.mean, np.diag([1e-14, 1e-14, 1e-14, 1e-14, 1e-14]))
    p = DynamicPredictor(tiny_gpc, tiny_models, start=start)
    np.testing.assert_allclose(p.belief.belief, tiny_gpc.prior_)
    assert p.current == "mixture"
    p.add_command(0, 0.8, 1.2)
    st = p.add_command(333_000_000, 0.8, 1.2)  # no IMU yet: no classification
    m, v, terr = p.last_step
    assert terr == "mixture" and p.classifications == []
    # closed form: moment-matched mixture of the terrains' GP predictions at the start's inputs
    u = np.array([[0.0, 0.8, 0.0, 1.2, 0.0, 0.0]])
    mus, vs = zip(*(tiny_models[c].predict(u, return_var=True, check_range=False)
                    for c in tiny_gpc.classes_), strict=True)
    mus, vs = np.vstack(mus), np.vstack(vs)
    b = np.asarray(tiny_gpc.prior_, dtype=float)
    mean = b @ mus
    var = b @ (vs + mus**2) - mean**2
    np.testing.assert_allclose(m, mean, rtol=1e-9)
    np.testing.assert_allclose(v, var, rtol=1e-7)
    np.testing.assert_allclose(st.mean[3:5], mean, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.diag(st.cov)[3:5], var, rtol=1e-5)
    # not the alphabetically first terrain's model
    first = str(tiny_gpc.classes_[0])
    assert np.max(np.abs(mus[0] - mean)) > 1e-3
    # --initial-terrain still forces one model
    q = DynamicPredictor(tiny_gpc, tiny_models, start=start, initial_terrain=first)
    q.add_command(0, 0.8, 1.2)
    q.add_command(333_000_000, 0.8, 1.2)
    assert q.last_step[2] == first
    np.testing.assert_allclose(q.last_step[0], mus[0], rtol=1e-9)


def test_mixture_moment_matching_and_bad_weights(tiny_models):
    from terragp.motion.mixture import MixtureVelocityModel, moment_match

    rng = np.random.default_rng(0)
    w = np.array([0.2, 0.5, 0.3])
    mu, s2 = rng.normal(size=(3, 4)), rng.uniform(0.1, 1.0, size=(3, 4))
    # Monte Carlo of the mixture: component, then its Gaussian
    k = rng.choice(3, size=400_000, p=w)
    draws = mu[k, 0] + np.sqrt(s2[k, 0]) * rng.standard_normal(k.size)
    m, v = moment_match(w, mu, s2)
    assert m[0] == pytest.approx(draws.mean(), abs=0.01)
    assert v[0] == pytest.approx(draws.var(), rel=0.01)
    # a one-hot belief is that terrain's model
    names = sorted(tiny_models)
    mix = MixtureVelocityModel(tiny_models, names, np.array([0.0, 1.0, 0.0]))
    X = np.array([[0.0, 1.0, 0.0, 1.2, 0.0, 0.0], [1.0, 1.0, 1.2, 1.2, 0.9, 0.1]])
    a, va = mix.predict(X, return_var=True)
    b, vb = tiny_models[names[1]].predict(X, return_var=True, check_range=False)
    np.testing.assert_allclose(a, b, rtol=1e-12)
    np.testing.assert_allclose(va, vb, rtol=1e-9)
    m1, v1 = mix.predict_first_var(X)
    np.testing.assert_allclose(m1, b, rtol=1e-12)
    np.testing.assert_allclose(v1, vb[0], rtol=1e-9)
    with pytest.raises(InputError, match="mixture weights"):
        MixtureVelocityModel(tiny_models, names, np.array([0.5, -0.1, 0.6]))


def test_dynamic_run_labels_the_mixture_steps(tiny_world, tiny_gpc, tiny_models):
    ds = tiny_world["test_ds"]
    res = run_dynamic(tiny_world["test"], ds, tiny_gpc, tiny_models)
    app = res.trajectory.applied
    assert app[0] == "mixture"
    n_mix = int(np.sum(app == "mixture"))
    # the mixture is applied only until the first classification, then terrains
    assert np.all(app[:n_mix] == "mixture") and set(app[n_mix:]) <= set(tiny_gpc.classes_)
    assert n_mix < app.size and res.class_stamp_ns.size > 0
    assert res.class_stamp_ns[0] < ds.stamp_ns[n_mix + 1]


def test_gp_terrain_classifier_state_round_trip(tiny_world, tiny_gpc):
    import json

    from terragp.motion.terrain_classifier import GPTerrainClassifier

    arrays, meta = tiny_gpc.to_state()
    assert {"gp__X_train", "gp__a", "classes", "mu", "sd", "prior", "transition"} <= set(arrays)
    back = GPTerrainClassifier.from_state(arrays, json.loads(json.dumps(meta)))
    assert list(back.classes_) == list(tiny_gpc.classes_)
    F = tiny_world["F"][:15]
    Z = tiny_gpc.transform(F)
    np.testing.assert_allclose(back.transform(F), Z)
    for a, b in zip(back.model_.latent_mean_and_variance(Z),
                    tiny_gpc.model_.latent_mean_and_variance(Z), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-8)
    # Monte Carlo class probabilities: equal up to sampling noise
    np.testing.assert_allclose(back.predict_proba(F), tiny_gpc.predict_proba(F), atol=0.05)
    if tiny_gpc.confusion_ is not None:
        np.testing.assert_array_equal(back.confusion_, tiny_gpc.confusion_)
    with pytest.raises(ValueError, match="not a GPTerrainClassifier state"):
        GPTerrainClassifier.from_state(arrays, {**meta, "estimator": "GPVelocityModel"})
