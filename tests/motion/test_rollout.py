"""The batched rollout and the compiled velocity models: the same numbers as the generic
single-sequence predictor (filters.ukf.predict through the models' own predict methods)."""

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.motion.mixture import MixtureVelocityModel
from terragp.motion.pipeline import initial_pose_state, predict_fixed
from terragp.motion.rollout import compile_velocity, rollout


class _Opaque:
    """A velocity model the compiler does not know: the pipeline takes its generic path
    (ukf.predict with the model's own predict_first_var)."""

    def __init__(self, model):
        self.m = model
        self.name = model.name
        self.range_ = model.range_

    def predict(self, X, return_var=False, check_range=True):
        return self.m.predict(X, return_var=return_var, check_range=check_range)

    def predict_first_var(self, X):
        return self.m.predict_first_var(X)


@pytest.fixture(scope="module")
def sparse_models(tiny_world):
    from terragp.motion.velocity import fit_terrain_models

    return fit_terrain_models({k: (d.X, d.Y) for k, d in tiny_world["ds"].items()}, n_max=90,
                              n_hyper=60, random_state=0, n_inducing=25)


def _commands(ds):
    K = ds.stamp_ns.size
    return np.column_stack([ds.left[:K - 1], ds.right[:K - 1]]), ds.dt_s[:K - 1]


@pytest.mark.filterwarnings("ignore::terragp.motion.velocity.OutOfRangeWarning")
@pytest.mark.parametrize("which", ["exact", "sparse", "mixture"])
def test_single_sequence_equals_generic_predictor(tiny_world, tiny_models, sparse_models,
                                                  which):
    ds = tiny_world["test_ds"]
    models = tiny_models if which == "exact" else sparse_models
    model = models[sorted(models)[0]]
    if which == "mixture":
        model = MixtureVelocityModel(models, sorted(models), np.array([0.2, 0.3, 0.5]))
        opaque = MixtureVelocityModel({k: _Opaque(v) for k, v in models.items()},
                                      sorted(models), np.array([0.2, 0.3, 0.5]))
    else:
        opaque = _Opaque(model)
    assert compile_velocity(model).model is None  # compiled to arrays
    start = initial_pose_state(*ds.pose_xyt[0])
    ref = predict_fixed(opaque, ds, start=start)  # the generic ukf.predict path
    fast = predict_fixed(model, ds, start=start)  # the compiled step
    cmds, dt = _commands(ds)
    r = rollout(model, cmds[None], start, dt)
    for got in (fast.mean[1:], r.state_mean[0]):
        np.testing.assert_allclose(got, ref.mean[1:], rtol=1e-7, atol=1e-8)  # rounding only
    for got in (fast.cov[1:], r.state_cov[0]):
        np.testing.assert_allclose(got, ref.cov[1:], rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(fast.v_var, ref.v_var, rtol=1e-6, atol=1e-10)
    assert r.mean.shape == (1, cmds.shape[0], 3) and r.cov.shape == (1, cmds.shape[0], 3, 3)


def test_batch_equals_separate_calls(tiny_models):
    model = tiny_models[sorted(tiny_models)[1]]
    rng = np.random.default_rng(3)
    B, T = 6, 8
    cmds = rng.uniform(-0.2, 1.0, (B, T, 2))
    start = initial_pose_state(1.0, -2.0, 0.3)
    dt = rng.uniform(0.25, 0.35, T)
    batch = rollout(model, cmds, start, dt)
    for b in range(B):
        one = rollout(model, cmds[b:b + 1], start, dt)
        np.testing.assert_allclose(batch.mean[b], one.mean[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(batch.cov[b], one.cov[0], rtol=1e-10, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(batch.cov) > -1e-12)


def test_terrain_of_a_mapping_and_bad_commands(tiny_models):
    cmds = np.full((2, 3, 2), 0.5)
    a = rollout(tiny_models, cmds, terrain="grass")
    b = rollout(tiny_models["grass"], cmds)
    np.testing.assert_array_equal(a.mean, b.mean)
    with pytest.raises(InputError, match=r"\(B, T, 2\)"):
        rollout(tiny_models["grass"], np.zeros((3, 2)))
    with pytest.raises(InputError, match="NaN"):
        rollout(tiny_models["grass"], np.full((1, 2, 2), np.nan))
    with pytest.raises(InputError, match="dt"):
        rollout(tiny_models["grass"], cmds, dt=[0.3, -1.0, 0.3])
