"""The numba command step (the [fast] extra, terragp.motion._jit_step) against the numpy one.

The two sum in different orders, and a sparse GP's mean sum_j k_j w_j is badly conditioned, so
they are held to the rounding bound of those sums (Higham's gamma_n * sum |k_j w_j|), and each
to the exactly rounded sum (math.fsum) by the same bound, rather than to a fixed tolerance.
"""

import math
import warnings

import numpy as np
import pytest

pytest.importorskip("numba", reason="numba (the [fast] extra) is not installed: the compiled "
                                    "step is not used, the numpy step is tested alone")

from terragp.errors import JitterWarning
from terragp.motion import _jit_step
from terragp.motion.mixture import MixtureVelocityModel
from terragp.motion.pipeline import DynamicPredictor, initial_pose_state, predict_fixed, run_dynamic
from terragp.motion.rollout import (
    _JIT_WEIGHTS,
    _compiled,
    ukf_step_single,
    warm_step,
)

EPS = np.finfo(float).eps


@pytest.fixture(autouse=True)
def _compiled_step_works():
    # a compile failure would switch the compiled step off with a warning and every test here
    # would compare the numpy step with itself: fail instead
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message="the compiled command step is unavailable")
        assert _jit_step._kernel() is not None
        yield
    assert _jit_step._broken is None and _jit_step.enabled()


@pytest.fixture(scope="module")
def sparse_models(tiny_world):
    from terragp.motion.velocity import fit_terrain_models

    return fit_terrain_models({k: (d.X, d.Y) for k, d in tiny_world["ds"].items()}, n_max=90,
                              n_hyper=60, random_state=0, n_inducing=25)


@pytest.fixture(scope="module")
def chain_model(tiny_world):
    # a residual GP over a pooled one (fit_hierarchical_models' shape): four sparse SE terms,
    # two per output, summed in the mean and the variance
    from terragp.motion.velocity import GPVelocityModel
    from terragp.motion.velocity_fit import fit_pooled_model

    data = {k: (d.X, d.Y) for k, d in tiny_world["ds"].items()}
    pooled = fit_pooled_model(data, n_max=90, n_hyper=60, random_state=0, n_restarts=0,
                              maxiter=8, n_inducing=20)
    X, Y = data[sorted(data)[0]]
    return GPVelocityModel("chain", prior=pooled, n_max=90, n_hyper=60, random_state=1,
                           maxiter=8, n_inducing=25).fit(X, Y)


def _numpy_step(monkeypatch, *args):
    with monkeypatch.context() as m:
        m.setenv("TERRAGP_JIT", "0")
        return ukf_step_single(*args)


def _beliefs(n, seed):
    rng = np.random.default_rng(seed)
    for i in range(n):
        # headings all round, some next to the +-pi cut (the wrapped angle must agree)
        th = (np.pi - 1e-9) * (-1) ** i if i % 4 == 0 else rng.uniform(-np.pi, np.pi)
        mean = np.array([*rng.normal(0, 5, 2), th, rng.uniform(0, 1.2), rng.normal(0, 0.3)])
        A = rng.normal(0, 0.05, (5, 5))
        yield (mean, A @ A.T + 1e-6 * np.eye(5), rng.uniform(-0.2, 1.2, 4),
               float(rng.uniform(0.2, 0.4)))


def _mean_terms(f, mean, cmd):
    """Per output: the terms k_j w_j of the GP mean at the belief's mean, and the constant."""
    phi = np.empty((1, 13))
    phi[0, :4] = cmd - f.shift[:4]
    phi[0, 4:6] = mean[3:5] - f.shift[4:]
    D, _ = f._kernel_rows(phi)
    return [(D[0] * f.Wm[:, k], f.const[k]) for k in range(2)], D[0]


def test_compiled_step_applies_to_sparse_models_only(tiny_models, sparse_models, monkeypatch):
    name = sorted(sparse_models)[0]
    assert _jit_step.params_for(_compiled(sparse_models[name])._fused) is not None
    assert _jit_step.params_for(_compiled(tiny_models[name])._fused) is None  # exact GPs
    mix = _compiled(MixtureVelocityModel(sparse_models, sorted(sparse_models),
                                         np.array([0.2, 0.3, 0.5])))
    assert mix._fused.n_groups == 3 and _jit_step.params_for(mix._fused) is None
    assert warm_step(sparse_models.values()) is True
    assert warm_step(tiny_models.values()) is False
    monkeypatch.setenv("TERRAGP_JIT", "0")
    assert not _jit_step.enabled()
    assert _jit_step.params_for(_compiled(sparse_models[name])._fused) is None
    assert warm_step(sparse_models.values()) is False


def test_compiled_step_equals_numpy_step_to_the_rounding_of_its_sums(sparse_models,
                                                                      chain_model, monkeypatch):
    chain = _compiled(chain_model)._fused
    assert len(chain.se) == 4 and sorted(col for _, _, col, _ in chain.se) == [0, 0, 1, 1]
    for model in [*(sparse_models[k] for k in sorted(sparse_models)), chain_model]:
        c = _compiled(model)
        f = c._fused
        jp = _jit_step.params_for(f)
        M = f.W.shape[1]
        gamma = M * EPS / (1 - M * EPS)  # Higham (2002) eq. 3.8: n-term sums
        for mean, cov, cmd, dt in _beliefs(25, 3):
            fast = _jit_step.step(mean, cov, cmd, dt, jp, _JIT_WEIGHTS)
            assert fast is not None
            ref = _numpy_step(monkeypatch, mean, cov, cmd, dt, c)
            terms, k0 = _mean_terms(f, mean, cmd)
            for k, (t, const) in enumerate(terms):
                bound = 4 * gamma * (np.abs(t).sum() + abs(const)) + 4 * EPS * abs(ref[2][k])
                exact = math.fsum([*t.tolist(), const])
                assert abs(fast[2][k] - ref[2][k]) <= 2 * bound
                assert abs(fast[2][k] - exact) <= bound  # as accurate as a sum can be
                assert abs(ref[2][k] - exact) <= bound
            # variances: amp - |k Mt|^2, each |a_j| summed with error gamma sum_i |k_i Mt_ij|
            for k in range(2):
                s = sum((t.amp + float(np.sum((np.abs(k0[c0:c1]) @ np.abs(t.Mt)) ** 2)))
                        * t.var_scale for c0, c1, col, t in f.se if col == k)
                assert abs(fast[3][k] - ref[3][k]) <= 8 * gamma * s + 4 * EPS * ref[3][k]
            # the propagated belief moves with those velocities (times dt); the state's own
            # arithmetic (factor, sigma points, kinematics, moments) agrees to 1e-12
            dv = float(np.max(np.abs(fast[2] - ref[2]))) + float(
                np.sqrt(np.max(np.abs(fast[3] - ref[3]))))
            np.testing.assert_allclose(fast[0], ref[0], rtol=1e-12, atol=20 * dt * dv + 1e-14)
            scale = np.sqrt(np.outer(np.diag(ref[1]), np.diag(ref[1])))
            assert np.all(np.abs(fast[1] - ref[1]) <= 1e-12 * scale + 20 * dv * np.sqrt(scale)
                          + 1e-15)
            assert np.array_equal(fast[1], fast[1].T)  # symmetric to the bit
            assert -np.pi <= fast[0][2] <= np.pi


def test_compiled_step_falls_back_to_the_jitter_schedule(sparse_models, monkeypatch):
    # a singular covariance: the compiled factor refuses it (None), and ukf_step_single takes
    # the numpy step with the UKF's jitter schedule and its warning -- the same numbers as
    # with the compiled step switched off
    c = _compiled(sparse_models[sorted(sparse_models)[0]])
    jp = _jit_step.params_for(c._fused)
    mean = np.array([0.0, 0.0, 0.1, 0.5, 0.0])
    cov = np.diag([1e-4, 1e-4, 1e-5, 0.0, 0.0])
    cmd = np.array([0.5, 0.6, 0.5, 0.6])
    assert _jit_step.step(mean, cov, cmd, 0.3, jp, _JIT_WEIGHTS) is None
    nan_cov = np.eye(5)
    nan_cov[3, 3] = np.nan
    assert _jit_step.step(mean, nan_cov, cmd, 0.3, jp, _JIT_WEIGHTS) is None
    with pytest.warns(JitterWarning):
        got = ukf_step_single(mean, cov, cmd, 0.3, c)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JitterWarning)
        ref = _numpy_step(monkeypatch, mean, cov, cmd, 0.3, c)
    for a, b in zip(got, ref, strict=True):
        assert np.array_equal(a, b)


def _close_cov(a, b, rel):
    """Covariances (..., 5, 5) equal to ``rel`` of each entry's scale sqrt(P_ii P_jj) (a
    cross-covariance near zero has no relative precision of its own)."""
    d = np.sqrt(np.abs(np.diagonal(b, axis1=-2, axis2=-1)))
    scale = d[..., :, None] * d[..., None, :]
    assert np.all(np.abs(a - b) <= rel * scale + 1e-15), float(np.max(np.abs(a - b) / scale))


def _counting(monkeypatch):
    calls = {"n": 0}
    real = _jit_step.step

    def step(*a, **k):
        calls["n"] += 1
        return real(*a, **k)

    monkeypatch.setattr(_jit_step, "step", step)
    return calls


@pytest.mark.filterwarnings("ignore::terragp.motion.velocity.OutOfRangeWarning")
def test_drive_with_the_compiled_step_equals_the_numpy_drive(tiny_world, sparse_models,
                                                             monkeypatch):
    ds = tiny_world["test_ds"]
    start = initial_pose_state(*ds.pose_xyt[0])
    model = sparse_models[sorted(sparse_models)[0]]
    calls = _counting(monkeypatch)
    fast = predict_fixed(model, ds, start=start)
    assert calls["n"] == ds.stamp_ns.size - 1  # every step compiled
    monkeypatch.setenv("TERRAGP_JIT", "0")
    ref = predict_fixed(model, ds, start=start)
    assert calls["n"] == ds.stamp_ns.size - 1  # and none with it switched off
    np.testing.assert_allclose(fast.mean, ref.mean, rtol=1e-9, atol=1e-11)
    _close_cov(fast.cov, ref.cov, 1e-8)


@pytest.mark.filterwarnings("ignore::terragp.motion.velocity.OutOfRangeWarning")
def test_streaming_replay_with_the_compiled_step(tiny_world, sparse_models, tiny_gpc,
                                                 monkeypatch):
    # the dynamic predictor: the prior mixture (numpy) until the first classification, then
    # the classified terrain's model (compiled); the same trajectory and terrains as numpy's
    calls = _counting(monkeypatch)
    fast = run_dynamic(tiny_world["test"], tiny_world["test_ds"], tiny_gpc, sparse_models)
    n_fast = calls["n"]
    monkeypatch.setenv("TERRAGP_JIT", "0")
    ref = run_dynamic(tiny_world["test"], tiny_world["test_ds"], tiny_gpc, sparse_models)
    applied = fast.trajectory.applied
    # one at construction (warm_step), then all but the prior mixture's steps
    assert n_fast == 1 + int(np.sum(applied != applied[0])) > 1
    assert calls["n"] == n_fast  # none with it switched off
    assert np.array_equal(applied, ref.trajectory.applied)
    assert np.array_equal(fast.class_filtered, ref.class_filtered)
    start = initial_pose_state(0.0, 0.0, 0.0)
    assert not DynamicPredictor(tiny_gpc, sparse_models, start=start).compiled_step
    monkeypatch.delenv("TERRAGP_JIT")
    assert DynamicPredictor(tiny_gpc, sparse_models, start=start).compiled_step
    assert not DynamicPredictor(tiny_gpc, sparse_models, start=start,
                                noise="linearised").compiled_step
    np.testing.assert_allclose(fast.trajectory.mean, ref.trajectory.mean, rtol=1e-9,
                               atol=1e-11)
    _close_cov(fast.trajectory.cov, ref.trajectory.cov, 1e-8)


def test_vectorised_exp_is_within_one_ulp_of_libm():
    _jit_step._kernel()
    rng = np.random.default_rng(7)
    x = np.concatenate([rng.uniform(-708, 708, 200_000), rng.uniform(-1, 1, 50_000),
                        rng.uniform(-1e-9, 1e-9, 1000), np.arange(-708.0, 709.0, 0.5),
                        [0.0, -0.0, 1.0, np.log(2.0)]])
    out = np.empty_like(x)
    _jit_step.vexp(x, out, np.empty_like(x), np.empty_like(x))
    ref = np.exp(x)
    assert np.max(np.abs(out - ref) / ref) <= 1.5 * EPS
    assert np.all(out[x == 0.0] == 1.0)
    # outside the fast range and at NaN: libm's own values (subnormals, 0, inf, nan)
    edge = np.array([-745.2, -720.0, -708.5, 708.5, 709.7, 710.0, -np.inf, np.inf, np.nan])
    out = np.empty_like(edge)
    _jit_step.vexp(edge, out, np.empty_like(edge), np.empty_like(edge))
    with np.errstate(over="ignore"):
        np.testing.assert_array_equal(out, np.exp(edge))


def test_a_numba_that_cannot_compile_switches_to_the_numpy_step(sparse_models, monkeypatch):
    c = _compiled(sparse_models[sorted(sparse_models)[0]])
    mean = np.array([0.0, 0.0, 0.1, 0.5, 0.0])
    cov = np.diag([1e-4, 1e-4, 1e-5, 1e-4, 1e-4])
    cmd = np.array([0.5, 0.6, 0.5, 0.6])
    ref = _numpy_step(monkeypatch, mean, cov, cmd, 0.3, c)

    def broken(*a):
        raise TypeError("no implementation for this numba")

    monkeypatch.setattr(_jit_step, "_broken", None)  # restored after the test (monkeypatch)
    monkeypatch.setattr(_jit_step, "_compiled_step", broken)
    with pytest.warns(RuntimeWarning, match="compiled command step is unavailable.*TypeError"):
        got = ukf_step_single(mean, cov, cmd, 0.3, c)
    for a, b in zip(got, ref, strict=True):
        assert np.array_equal(a, b)
    assert not _jit_step.enabled() and not warm_step(sparse_models.values())
