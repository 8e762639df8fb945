"""Motion model files holding hierarchical velocity models (issue 9): a terrain's residual GP
over the pooled model, its prior nested under ``velocity__<terrain>__prior__``; round trip, and
hostile edits of the nested entries refused with one line naming the entry."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from terragp.motion.model_file import load_motion_model, save_motion_model

_spec = importlib.util.spec_from_file_location(
    "_terragp_model_files_common", Path(__file__).with_name("test_model_files_common.py"))
common = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(common)


@pytest.fixture(scope="module")
def hier_file(tmp_path_factory):
    from terragp.motion.terrain_classifier import GPTerrainClassifier
    from terragp.motion.velocity import GPVelocityModel, KinematicVelocityModel

    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 6))
    Y = np.column_stack([X[:, 1] + X[:, 3], X[:, 3] - X[:, 1]]) + 0.05 * rng.normal(size=(40, 2))
    fast = {"n_max": 40, "n_hyper": 40, "maxiter": 3}
    pooled = GPVelocityModel("pooled", kernel="linear", prior=KinematicVelocityModel(0.8),
                             **fast).fit(X, Y)
    vel = {"asphalt": GPVelocityModel("asphalt", prior=pooled, **fast).fit(X[:20], Y[:20]),
           "grass": pooled}
    F = np.abs(rng.normal(size=(30, 64))) * np.repeat([1.0, 3.0], 15)[:, None]
    clf = GPTerrainClassifier(n_max=30, n_hyper=30, maxiter=3, random_state=0).fit(
        F, np.repeat(np.array(["asphalt", "grass"]), 15))
    p = tmp_path_factory.mktemp("hier") / "motion.npz"
    save_motion_model(p, clf, vel, track_width_m=0.8, tau_mps=0.3,
                      topics={"cmd": "/cmd_vel", "imu": "/imu/data", "odometry": "/odom"},
                      training_seed=0)
    return p, vel, X


def test_round_trip(hier_file):
    p, vel, X = hier_file
    m = load_motion_model(p)
    a = m.velocity["asphalt"]
    assert a.prior is not None and a.prior.kernel == "linear"
    assert a.prior.prior.track_width_m == 0.8  # the kinematic model under the pooled one
    for t in vel:
        for want, got in zip(vel[t].predict(X[:5], return_var=True),
                             m.velocity[t].predict(X[:5], return_var=True), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


_P = "meta.velocity.asphalt.prior"
META_CASES = {
    "prior estimator": (f"{_P}.estimator", "SVR", "prior.estimator is 'SVR'"),
    "prior kernel": (f"{_P}.kernel", "rbf", "prior.kernel is 'rbf'"),
    "kinematic track width": (f"{_P}.prior.track_width_m", -1.0, "track_width_m"),
    "top level kinematic": ("meta.velocity.grass.estimator", "KinematicVelocityModel",
                            "expected one of 'GPVelocityModel'"),
    "prior restarts": (f"{_P}.n_restarts", -3, "n_restarts"),
    "prior too deep": (f"{_P}.prior", None, "deeper than 2"),
}


@pytest.mark.parametrize("case", sorted(META_CASES))
def test_hostile_nested_meta(hier_file, tmp_path, case):
    path, value, needle = META_CASES[case]
    header, arrays = common.members(hier_file[0])
    if value is None:  # the pooled model's metadata one level further down
        value = json.loads(json.dumps(header["meta"]["velocity"]["asphalt"]["prior"]))
    common.edit_path(header, path, value)
    p = tmp_path / "m.npz"
    common.write(p, header, arrays)
    common.refused(p, load_motion_model, needle)


ARRAY_CASES = {
    "prior x_scale zero": (lambda a: a["velocity__asphalt__prior__x_scale"].__setitem__(0, 0.0),
                           "not positive"),
    "prior noise negative": (lambda a: a["velocity__asphalt__prior__noise_var"]
                             .__setitem__(0, -1.0), "negative"),
    "prior array missing": (lambda a: a.pop("velocity__asphalt__prior__y_mean"),
                            "velocity__asphalt__prior__y_mean"),
    "prior alpha NaN": (lambda a: a["velocity__asphalt__prior__v__alpha_0"].__setitem__(0, np.nan),
                        "NaN"),
}


@pytest.mark.parametrize("case", sorted(ARRAY_CASES))
def test_hostile_nested_arrays(hier_file, tmp_path, case):
    edit, needle = ARRAY_CASES[case]
    header, arrays = common.members(hier_file[0])
    arrays = {k: v.copy() for k, v in arrays.items()}
    edit(arrays)
    common.relist(header, arrays)
    p = tmp_path / "m.npz"
    common.write(p, header, arrays)
    common.refused(p, load_motion_model, needle)
