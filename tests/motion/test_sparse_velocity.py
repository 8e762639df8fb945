"""Sparse velocity GPs (issue 12): close to the exact models, their LOO means, the motion model
file round trip and the rollout of a model file."""

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.motion.velocity import GPVelocityModel, fit_hierarchical_models


def _drive(n, seed):
    rng = np.random.default_rng(seed)
    cmd = rng.uniform(0.0, 1.0, (n, 4))
    v = 0.5 * (cmd[:, 1] + cmd[:, 3]) * 0.8 + 0.02 * rng.normal(size=n)
    w = (cmd[:, 3] - cmd[:, 1]) / 0.8 + 0.02 * rng.normal(size=n)
    X = np.column_stack([cmd, np.roll(v, 1), np.roll(w, 1)])
    return X, np.column_stack([v, w])


FAST = {"n_max": 120, "n_hyper": 60, "maxiter": 15, "n_restarts": 0}


@pytest.mark.parametrize("kernel", ["se", "linear"])
def test_sparse_model_is_close_to_exact_and_all_inducing_is_exact(kernel):
    X, Y = _drive(120, 0)
    Xt, _ = _drive(30, 1)
    ex = GPVelocityModel("g", kernel=kernel, random_state=0, **FAST).fit(X, Y)
    full = GPVelocityModel("g", kernel=kernel, random_state=0, n_inducing=120, **FAST).fit(X, Y)
    sp = GPVelocityModel("g", kernel=kernel, random_state=0, n_inducing=40, **FAST).fit(X, Y)
    me, ve = ex.predict(Xt, return_var=True)
    mf, vf = full.predict(Xt, return_var=True)
    np.testing.assert_allclose(mf, me, atol=1e-5)  # inducing inputs = training inputs
    np.testing.assert_allclose(vf, ve, rtol=1e-3, atol=1e-7)
    ms, _ = sp.predict(Xt, return_var=True)
    assert np.max(np.abs(ms - me)) < 0.1 * np.std(Y, axis=0).max()
    np.testing.assert_allclose(full.loo_mean(), ex.loo_mean(), atol=1e-4)


def test_hierarchical_sparse_state_round_trip(tmp_path):
    from terragp.motion.rollout import rollout

    Xg, Yg = _drive(100, 2)
    Xa, Ya = _drive(60, 3)
    pooled, models = fit_hierarchical_models({"grass": (Xg, Yg), "asphalt": (Xa, Ya)},
                                             random_state=0, n_inducing=20, **FAST)
    for m in models.values():
        arrays, meta = m.to_state()
        assert meta["n_inducing"] == 20 and "v__X_train" not in arrays
        back = GPVelocityModel.from_state(arrays, meta)
        np.testing.assert_allclose(back.predict(Xg[:7], return_var=True),
                                   m.predict(Xg[:7], return_var=True), rtol=1e-10, atol=1e-12)
        cmds = np.full((3, 4, 2), 0.4)
        np.testing.assert_allclose(rollout(back, cmds).mean, rollout(m, cmds).mean,
                                   rtol=1e-10, atol=1e-12)
    _, meta = pooled.to_state()
    meta["n_inducing"] = 0
    with pytest.raises(InputError, match="n_inducing"):
        GPVelocityModel.from_state(pooled.to_state()[0], meta)


def test_motion_model_file_with_sparse_models(tmp_path, tiny_gpc):
    from terragp.motion.model_file import load_motion_model, save_motion_model
    from terragp.motion.rollout import rollout

    parts = {t: _drive(60, i) for i, t in enumerate(tiny_gpc.classes_)}
    _, models = fit_hierarchical_models(parts, random_state=0, n_inducing=15, **FAST)
    path = save_motion_model(tmp_path / "m.npz", tiny_gpc, models, track_width_m=0.8,
                             tau_mps=0.3, topics={}, training_seed=0)
    back = load_motion_model(path)
    t = str(tiny_gpc.classes_[0])
    X, _ = _drive(5, 9)
    np.testing.assert_allclose(back.velocity[t].predict(X), models[t].predict(X), rtol=1e-10)
    r = rollout(back, np.full((2, 3, 2), 0.5), terrain=t)
    assert r.mean.shape == (2, 3, 3)
    mix = rollout(back, np.full((2, 3, 2), 0.5))  # no terrain: the prior mixture
    assert np.all(np.isfinite(mix.cov))
