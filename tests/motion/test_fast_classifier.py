"""The terrain classifier's fast predictor (issue 12, ``cov_inducing``): the exact posterior
and mean, the projected predictive covariance, Gauss-Hermite probabilities; against the exact
predictor, through the model file, and in the streaming pipeline."""

import json

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.gp.softmax_quadrature import gauss_hermite_nodes
from terragp.motion.classifier_fast import compile_latent
from terragp.motion.pipeline import run_dynamic
from terragp.motion.terrain_classifier import GPTerrainClassifier


def _fast(clf, m):
    arrays, meta = clf.to_state()
    return GPTerrainClassifier.from_state(arrays, json.loads(json.dumps(
        dict(meta, cov_inducing=m))))


def test_all_training_inputs_reproduce_the_exact_latent(tiny_world, tiny_gpc):
    gp = tiny_gpc.model_
    N = gp.X_train_.shape[0]
    Z = tiny_gpc.transform(tiny_world["F"][:20])
    mean, cov = gp.latent_mean_and_variance(Z)
    B, _, _ = gauss_hermite_nodes(3, 1)
    g, S = compile_latent(gp, N).predict_projected(Z)
    np.testing.assert_allclose(g, mean @ B, atol=1e-8)
    np.testing.assert_allclose(S, np.einsum("ci,mcd,dj->mij", B, cov, B), atol=1e-6)
    P = _fast(tiny_gpc, N).predict_proba(tiny_world["F"][:20])
    ref = tiny_gpc.predict_proba(tiny_world["F"][:20])  # its Monte Carlo
    np.testing.assert_allclose(P, ref, atol=0.05)


def test_fewer_inducing_inputs_keep_the_decisions(tiny_world, tiny_gpc):
    N = tiny_gpc.model_.X_train_.shape[0]
    F = tiny_world["F"]
    fast = _fast(tiny_gpc, max(2, N // 2))
    P, ref = fast.predict_proba(F), tiny_gpc.predict_proba(F)
    np.testing.assert_allclose(P.sum(axis=1), 1.0)
    assert np.max(np.abs(P - ref)) < 0.15
    assert np.mean(np.argmax(P, 1) == np.argmax(ref, 1)) >= 0.95
    # the latent mean is the exact one whatever m
    gp = tiny_gpc.model_
    Z = tiny_gpc.transform(F[:5])
    B, _, _ = gauss_hermite_nodes(3, 1)
    g, _ = compile_latent(gp, 3).predict_projected(Z)
    np.testing.assert_allclose(g, gp.latent_mean_and_variance(Z)[0] @ B, atol=1e-8)
    # compiled once per fitted model
    fast.predict_proba(F[:1])
    first = fast._projected_cache[2]
    fast.predict_proba(F[:1])
    assert fast._projected_cache[2] is first


def test_one_window_path_equals_the_batched_path(tiny_world, tiny_gpc):
    # the streaming pipeline classifies one window at a time (ProjectedLatent.proba_one):
    # the same probabilities as the batched predictor, to rounding
    N = tiny_gpc.model_.X_train_.shape[0]
    fast = _fast(tiny_gpc, max(2, N // 2))
    F = tiny_world["F"][:30]
    batch = fast.predict_proba(F)
    one = np.vstack([fast.predict_proba(F[i:i + 1]) for i in range(F.shape[0])])
    np.testing.assert_allclose(one, batch, rtol=0, atol=1e-12)
    latent = fast._projected(fast.model_)
    X = fast.transform(F)
    g, S = latent.predict_projected(X[:1])  # the batched predictor's one-window forms
    g2, S2 = latent.predict_projected(X[:2])
    np.testing.assert_allclose(g[0], g2[0], atol=1e-12)
    np.testing.assert_allclose(S[0], S2[0], atol=1e-10)
    for i in range(5):
        np.testing.assert_allclose(latent.proba_one(X[i]), latent.proba(X)[i], atol=1e-12)


def test_bad_setting_and_model_file_round_trip(tmp_path, tiny_world, tiny_gpc, tiny_models):
    from terragp.motion.model_file import load_motion_model, save_motion_model

    with pytest.raises(InputError, match="cov_inducing"):
        GPTerrainClassifier(cov_inducing=0)
    fast = _fast(tiny_gpc, 20)
    path = save_motion_model(tmp_path / "m.npz", fast, tiny_models, track_width_m=0.5,
                             tau_mps=0.2, topics={}, training_seed=0)
    back = load_motion_model(path).classifier  # no pickle: arrays and JSON
    assert back.cov_inducing == 20
    F = tiny_world["F"][:10]
    np.testing.assert_allclose(back.predict_proba(F), fast.predict_proba(F), atol=1e-12)


def test_pipeline_fast_and_exact_modes_agree(tiny_world, tiny_gpc, tiny_models):
    ds = tiny_world["test_ds"]
    N = tiny_gpc.model_.X_train_.shape[0]
    ex = run_dynamic(tiny_world["test"], ds, tiny_gpc, tiny_models)
    fa = run_dynamic(tiny_world["test"], ds, _fast(tiny_gpc, max(2, N // 2)), tiny_models)
    assert fa.class_stamp_ns.size == ex.class_stamp_ns.size
    assert np.mean(fa.trajectory.applied == ex.trajectory.applied) >= 0.9
    np.testing.assert_allclose(fa.belief, ex.belief, atol=0.2)
    step = np.linalg.norm(np.diff(ex.trajectory.mean[:, :2], axis=0), axis=1).sum()
    assert np.max(np.abs(fa.trajectory.mean[:, :2] - ex.trajectory.mean[:, :2])) < 0.1 * step
