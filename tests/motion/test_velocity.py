"""Velocity models of eq. (10): data layout, ground-truth velocities, extrapolation."""

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.logs import PoseSeries
from terragp.motion.dataset import build_inputs, interval_velocities
from terragp.motion.velocity import (
    GPVelocityModel,
    KinematicVelocityModel,
    OutOfRangeWarning,
    SVRVelocityModel,
    fit_terrain_models,
)


def test_build_inputs_layout_and_standing_start():
    l = np.array([1.0, 2.0, 3.0])
    r = np.array([1.5, 2.5, 3.5])
    v = np.array([0.1, 0.2, 0.3])
    w = np.array([0.01, 0.02, 0.03])
    X = build_inputs(l, r, v, w)
    np.testing.assert_array_equal(X[0], [0, 1.0, 0, 1.5, 0, 0])
    np.testing.assert_array_equal(X[2], [2.0, 3.0, 2.5, 3.5, 0.2, 0.02])


def test_interval_velocities_on_a_circle():
    # constant v = 2 m/s, omega = 0.5 rad/s, sampled at 100 Hz
    t = np.arange(0, 10, 0.01)
    th = 0.5 * t
    pos = np.column_stack([4 * np.sin(th), 4 * (1 - np.cos(th)), np.zeros_like(t)])
    quat = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.sin(th / 2), np.cos(th / 2)])
    pose = PoseSeries((t * 1e9).astype(np.int64), pos, quat)
    stamps = (np.arange(0, 9.5, 1 / 3) * 1e9).astype(np.int64)
    v, w, xyt = interval_velocities(pose, stamps)
    # the chord of an arc: v_mean = 2 sin(w dt / 2) / (w dt / 2), close to 2
    np.testing.assert_allclose(v, 2.0, rtol=2e-3)
    np.testing.assert_allclose(w, 0.5, rtol=1e-6)
    assert xyt.shape == (stamps.size, 3)
    with pytest.raises(InputError, match="beyond the ground-truth poses"):
        interval_velocities(pose, np.array([0, int(20e9)]))


def _toy(n=200, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(0.0, 2.0, (n, 6))
    Y = np.column_stack([0.5 * (X[:, 1] + X[:, 3]) * 0.9, 0.3 * (X[:, 3] - X[:, 1])])
    return X, Y + 0.01 * rng.standard_normal(Y.shape)


def test_gp_model_fits_and_matches_the_core():
    X, Y = _toy()
    m = GPVelocityModel("toy", n_max=200, n_hyper=80, maxiter=15, random_state=0).fit(X, Y)
    mean, var = m.predict(X[:20], return_var=True)
    assert np.sqrt(np.mean((mean - Y[:20]) ** 2)) < 0.05
    # the streaming cache is the core's prediction
    cm, cv = m.predict_core(X[:20])
    np.testing.assert_allclose(mean, cm, atol=1e-10)
    np.testing.assert_allclose(var, cv, rtol=1e-8, atol=1e-12)


def test_commands_outside_training_range_warn_and_variance_grows():
    X, Y = _toy()
    m = GPVelocityModel("toy", n_max=200, n_hyper=80, maxiter=15, random_state=0).fit(X, Y)
    inside = np.array([[1.0, 1.0, 1.0, 1.0, 1.0, 1.0]])
    far = np.array([[6.0, 6.0, 6.0, 6.0, 1.0, 1.0]])
    _, v_in = m.predict(inside, return_var=True)
    with pytest.warns(OutOfRangeWarning, match="outside the training range of the 'toy'"):
        _, v_out = m.predict(far, return_var=True)
    assert np.all(v_out > 10 * v_in)


def test_terrain_without_training_data():
    X, Y = _toy(50)
    # seed 001's independent models need data on every terrain
    with pytest.raises(InputError, match=r"terrain\(s\) \['grass'\] have no"):
        fit_terrain_models({"field": (X, Y), "grass": (X[:0], Y[:0])}, kind="gp", n_max=50,
                           n_hyper=20)
    # the hierarchical default falls back to the pooled model, with a warning (issue 9)
    with pytest.warns(UserWarning, match=r"\['grass'\] have fewer than 10 training cases"):
        models = fit_terrain_models({"field": (X, Y), "grass": (X[:3], Y[:3])}, n_max=50,
                                    n_hyper=50, n_restarts=0, maxiter=10)
    assert models["grass"] is models["field"].prior
    with pytest.raises(InputError, match="at least 10 are needed"):
        fit_terrain_models({"field": (X[:4], Y[:4]), "grass": (X[:3], Y[:3])})
    with pytest.raises(InputError, match="unknown velocity model kind"):
        fit_terrain_models({"field": (X, Y)}, kind="nn")
    with pytest.raises(InputError, match="unknown velocity kernel"):
        GPVelocityModel(kernel="rbf")
    with pytest.raises(InputError, match=r"must be \(N, 6\)"):
        GPVelocityModel().fit(X[:, :5], Y)
    with pytest.raises(InputError, match="NaN"):
        GPVelocityModel().fit(np.full((20, 6), np.nan), np.zeros((20, 2)))


def test_svr_and_kinematic_baselines():
    X, Y = _toy()
    s = SVRVelocityModel("toy").fit(X, Y)
    mean, var = s.predict(X[:10], return_var=True)
    assert np.all(var == 0)
    assert np.sqrt(np.mean((mean - Y[:10]) ** 2)) < 0.1
    k = KinematicVelocityModel(0.8)
    out = k.predict(np.array([[0, 1.0, 0, 2.0, 0, 0]]))
    np.testing.assert_allclose(out, [[1.5, 1.25]])


def test_gp_velocity_model_state_round_trip(tiny_world, tiny_models):
    m = tiny_models["grass"]
    arrays, meta = m.to_state()
    assert {"v__X_train", "omega__alpha_0", "x_scale", "range_hi", "noise_var"} <= set(arrays)
    assert all(isinstance(v, np.ndarray) for v in arrays.values())
    import json

    back = GPVelocityModel.from_state(arrays, json.loads(json.dumps(meta)))  # JSON-able
    assert back.name == "grass" and back.n_train_ == m.n_train_
    X = tiny_world["test_ds"].X[:20]
    mean, var = m.predict(X, return_var=True, check_range=False)
    mean2, var2 = back.predict(X, return_var=True, check_range=False)
    np.testing.assert_allclose(mean2, mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(var2, var, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="missing 'noise_var'"):
        GPVelocityModel.from_state({k: v for k, v in arrays.items() if k != "noise_var"}, meta)
    with pytest.raises(ValueError, match="not fitted"):
        GPVelocityModel("x").to_state()
