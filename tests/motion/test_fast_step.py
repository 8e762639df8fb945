"""The streaming pipeline's B = 1 command step (rollout.ukf_step_single) and its helpers: the
same numbers as the batched step (rollout.ukf_step) and the GP core, to rounding."""

import warnings

import numpy as np
import pytest

from terragp.errors import InputError, JitterWarning
from terragp.filters.ukf import GaussianState
from terragp.motion.mixture import MixtureVelocityModel
from terragp.motion.pipeline import DynamicPredictor, initial_pose_state, predict_fixed
from terragp.motion.rollout import _compiled, rollout, ukf_step, ukf_step_single


@pytest.fixture(autouse=True)
def _numpy_step(monkeypatch):
    # these tests hold the numpy single step to the batched one (the same BLAS sums, 1e-10);
    # the numba step of the [fast] extra is held to this one in test_jit_step.py
    monkeypatch.setenv("TERRAGP_JIT", "0")


@pytest.fixture(scope="module")
def sparse_models(tiny_world):
    from terragp.motion.velocity import fit_terrain_models

    return fit_terrain_models({k: (d.X, d.Y) for k, d in tiny_world["ds"].items()}, n_max=90,
                              n_hyper=60, random_state=0, n_inducing=25)


def _model(which, tiny_models, sparse_models):
    models = tiny_models if which == "exact" else sparse_models
    if which == "mixture":
        return MixtureVelocityModel(models, sorted(models), np.array([0.2, 0.3, 0.5]))
    return models[sorted(models)[0]]


@pytest.mark.filterwarnings("ignore::terragp.motion.velocity.OutOfRangeWarning")
@pytest.mark.parametrize("which", ["exact", "sparse", "mixture"])
def test_single_step_drive_equals_batched_rollout(tiny_world, tiny_models, sparse_models,
                                                  which):
    # predict_fixed goes through velocity_step -> ukf_step_single (B = 1); rollout through the
    # batched ukf_step: the same drive to 1e-10
    ds = tiny_world["test_ds"]
    model = _model(which, tiny_models, sparse_models)
    start = initial_pose_state(*ds.pose_xyt[0])
    K = ds.stamp_ns.size
    cmds = np.column_stack([ds.left[:K - 1], ds.right[:K - 1]])
    fast = predict_fixed(model, ds, start=start)
    batched = rollout(model, cmds[None], start, ds.dt_s[:K - 1])
    np.testing.assert_allclose(fast.mean[1:], batched.state_mean[0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(fast.cov[1:], batched.state_cov[0], rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("which", ["exact", "sparse", "mixture"])
def test_single_step_equals_batched_step_on_random_beliefs(tiny_models, sparse_models, which):
    c = _compiled(_model(which, tiny_models, sparse_models))
    rng = np.random.default_rng(5)
    for _ in range(20):
        mean = np.array([*rng.normal(0, 5, 2), rng.uniform(-np.pi, np.pi),
                         rng.uniform(0, 1.2), rng.normal(0, 0.3)])
        A = rng.normal(0, 0.05, (5, 5))
        cov = A @ A.T + 1e-6 * np.eye(5)
        cmd = rng.uniform(-0.2, 1.2, 4)
        dt = float(rng.uniform(0.2, 0.4))
        one = ukf_step_single(mean, cov, cmd, dt, c)
        many = ukf_step(mean[None], cov[None], cmd[None], dt, c)
        for a, b in zip(one, many, strict=True):
            np.testing.assert_allclose(a, b[0], rtol=1e-10, atol=1e-14)
        assert np.array_equal(one[1], one[1].T)  # symmetric to the bit


def test_single_step_factor_fallback_matches_batched(sparse_models):
    # a singular covariance: LAPACK's factor fails in both paths, the UKF's jitter schedule
    # (ukf._chol) takes over, with its warning
    c = _compiled(sparse_models[sorted(sparse_models)[0]])
    mean = np.array([0.0, 0.0, 0.1, 0.5, 0.0])
    cov = np.diag([1e-4, 1e-4, 1e-5, 0.0, 0.0])
    cmd = np.array([0.5, 0.6, 0.5, 0.6])
    with pytest.warns(JitterWarning):
        one = ukf_step_single(mean, cov, cmd, 0.3, c)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JitterWarning)
        many = ukf_step(mean[None], cov[None], cmd[None], 0.3, c)
    for a, b in zip(one, many, strict=True):
        np.testing.assert_allclose(a, b[0], rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("which", ["exact", "sparse"])
def test_one_model_prediction_equals_the_general_one(tiny_models, sparse_models, which):
    # the command step's path for one model of c * SE terms (_Fused.predict_one_model)
    # against _Fused.predict: the same numbers
    f = _compiled(_model(which, tiny_models, sparse_models))._fused
    assert f.one_model
    rng = np.random.default_rng(3)
    for _ in range(10):
        cmd = rng.uniform(0, 1.2, 4)
        vel = np.column_stack([rng.uniform(0, 1.2, 11), rng.normal(0, 0.3, 11)])
        mean, v_var, w_var = f.predict_one_model(cmd, vel)
        ref_mean, ref_var = f.predict(np.column_stack([np.tile(cmd, (11, 1)), vel]), 1)
        np.testing.assert_allclose(mean, ref_mean, rtol=1e-15, atol=0)
        np.testing.assert_allclose([v_var, w_var], ref_var[0], rtol=1e-15, atol=0)
    mix = _compiled(_model("mixture", tiny_models, sparse_models))
    assert not mix._fused.one_model


def test_compiled_mixture_equals_the_models_own_prediction(sparse_models):
    mix = MixtureVelocityModel(sparse_models, sorted(sparse_models), np.array([0.2, 0.3, 0.5]))
    rng = np.random.default_rng(2)
    U = np.column_stack([rng.uniform(0, 1, (40, 4)), rng.uniform(0, 1, 40),
                         rng.normal(0, 0.3, 40)])
    mean, var = _compiled(mix).predict(U, 1)
    ref_mean, ref_var = mix.predict_first_var(U)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(var[0], ref_var, rtol=1e-9, atol=1e-13)


def test_sparse_variance_operator_equals_the_two_norms(sparse_models):
    # |k Mt|^2 = |Li k|^2 - |LBi k|^2 (motion.rollout._sparse_var_operator), at kernel rows of
    # real inputs
    model = sparse_models[sorted(sparse_models)[1]]
    c = _compiled(model)
    for (c0, c1, _, term), reg in zip(c._fused.se, model.models_, strict=True):
        post = reg.outputs_[0].post
        Z = post.Z * model.x_scaler_.scale + model.x_scaler_.mean
        U = Z + np.random.default_rng(0).normal(0, 0.05, Z.shape)
        phi = np.column_stack([U - c._fused.shift, (U - c._fused.shift) ** 2,
                               np.ones(U.shape[0])])
        K = np.exp(phi @ c._fused.W[:, c0:c1])
        a, b = K @ post.Li.T, K @ post.LBi.T
        ref = np.maximum(term.amp - (a * a).sum(1) + (b * b).sum(1), 0.0) * term.var_scale
        np.testing.assert_allclose(term.var(K), ref, rtol=1e-8, atol=1e-12 * term.amp)
        assert term.var_one(K[3]) == pytest.approx(float(term.var(K[3:4])[0]), rel=1e-12)


def test_range_check_of_one_step_equals_the_array_check(tiny_models):
    model = tiny_models[sorted(tiny_models)[0]]
    rng = np.random.default_rng(1)
    for _ in range(200):
        cmd = rng.uniform(-1.0, 2.5, 4)
        X = np.concatenate([cmd, [0.3, 0.0]])[None, :]
        assert model.range_.commands_outside(cmd) == model.range_.check(X, "m", warn=False)
    mix = MixtureVelocityModel(tiny_models, sorted(tiny_models), np.array([0.2, 0.3, 0.5]))
    assert mix.range_.commands_outside is not None
    cmd = np.array([5.0, 5.0, 5.0, 5.0])
    assert mix.range_.commands_outside(cmd) is True
    # the bounds are computed once, again for a new range or margin (a refit)
    from terragp.motion.velocity import _RangeCheck

    rc = _RangeCheck(np.zeros(6), np.ones(6))
    assert not rc.commands_outside(np.array([1.02, 0.5, 0.5, 0.5]))
    rc.margin = 0.01
    assert rc.commands_outside(np.array([1.02, 0.5, 0.5, 0.5]))
    rc.hi = np.full(6, 2.0)
    assert not rc.commands_outside(np.array([1.02, 0.5, 0.5, 0.5]))


def test_trusted_state_still_rejects_non_finite_arrays():
    st = GaussianState.trusted(np.zeros(3), np.eye(3))
    assert st.mean.shape == (3,)
    with pytest.raises(InputError, match="finite"):
        GaussianState.trusted(np.array([0.0, np.nan, 0.0]), np.eye(3))
    with pytest.raises(InputError, match="finite"):
        GaussianState.trusted(np.zeros(3), np.full((3, 3), np.inf))


class _RecordingClassifier:
    classes_ = np.array(["a", "b"])

    def __init__(self):
        self.windows = []

    def predict_proba(self, features):
        self.windows.append(features.copy())
        return np.array([[0.7, 0.3]])

    def filter_step(self, state, proba):
        from terragp.filters import bayes

        return bayes.BeliefState(np.asarray(proba), state.belief)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_imu_windows_do_not_depend_on_the_batching(tiny_models):
    # the same IMU stream with gaps and NaNs, fed in one batch, sample by sample and in
    # random batches, classifies the same windows at the same stamps
    rng = np.random.default_rng(4)
    n = 2500
    t = np.cumsum(rng.choice([10_000_000] * 300 + [40_000_000], n)).astype(np.int64)
    az = rng.normal(9.81, 0.5, n)
    az[rng.choice(n, 4, replace=False)] = np.nan
    az[[700, 705]] = 1.7e308  # finite samples whose batch sum overflows: checked one by one
    runs = []
    for cuts in ([0, n], list(range(n + 1)), [0, *np.sort(rng.choice(n, 60)), n]):
        clf = _RecordingClassifier()
        p = DynamicPredictor(clf, {"a": tiny_models[sorted(tiny_models)[0]],
                                   "b": tiny_models[sorted(tiny_models)[1]]},
                             tau_mps=-1.0, initial_terrain="a")
        for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
            p.add_imu(t[lo:hi], az[lo:hi])
        runs.append((clf.windows, [c[0] for c in p.classifications], p.n_gaps, p.n_nan))
    windows, stamps, gaps, nans = runs[0]
    assert len(windows) >= 10 and gaps > 0 and nans == 4
    for w, s, g, k in runs[1:]:
        assert s == stamps and g == gaps and k == nans
        assert all(np.array_equal(x, y) for x, y in zip(w, windows, strict=True))
