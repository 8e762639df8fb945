"""Hostile model files against each kind's own schema, and through the CLI (issue 13).

Traversability (method, schema, patch and label configuration, hyperparameters, GP state,
array shapes and values) and motion (terrains, velocity models, classifier, track width, tau,
array shapes and values): each edit written with the checksum recomputed (it proves integrity,
not authenticity) and refused by the kind's loader with one ModelFileError line naming the
entry. A few go through ``traversability map``, ``traversability evaluate`` and
``motion predict``: exit 2, one ``terragp: error:`` line, nothing written.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from terragp.cli import main
from terragp.io import model_files
from terragp.io.model_files import load_model
from terragp.motion.model_file import load_motion_model
from terragp.terrain.model import load_traversability_model

_spec = importlib.util.spec_from_file_location(
    "_terragp_model_files_common", Path(__file__).with_name("test_model_files_common.py"))
common = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(common)
models = common.models  # the fixture
KINDS, LOADERS, REMEDY, _DELETE = common.KINDS, common.LOADERS, common.REMEDY, common.DELETE
_members, _write, _relist, _refused, _copy, _edit_path = (
    common.members, common.write, common.relist, common.refused, common.copy, common.edit_path)


# --------------------------------------------------------------------- traversability schema

_KERNEL = "meta.gp.kernel.params"
TRAV_META_CASES: dict[str, tuple[str, str, Any, str]] = {
    # name: (model, header path, value, expected in the message)
    "meta.gp a list": ("gpc", "meta.gp", [1, 2], "meta.gp is an array"),
    "meta.gp a string": ("gpc", "meta.gp", "GPClassifier", "meta.gp is a string"),
    "meta.gp missing": ("gpc", "meta.gp", _DELETE, "meta.gp is null"),
    "meta.gp a regressor": ("gpc", "meta.gp.estimator", "GPRegressor", "expected a GPClassifier"),
    "gp state version": ("gpc", "meta.gp.state_version", 7, "GP state version 7"),
    "theta3 1e300": ("gpc", "meta.params.theta3", 1e300, "meta.params.theta3 is 1e+300"),
    "theta1 NaN": ("gpc", "meta.params.theta1", float("nan"), "meta.params.theta1 is nan"),
    "theta4 a string": ("gpc", "meta.params.theta4", "0.3", "meta.params.theta4 is '0.3'"),
    "kernel constant 1e300": ("gpc", f"{_KERNEL}.k1.params.k1.params.constant_value", 1e300,
                              "the limit is exceeded"),
    "kernel length NaN": ("gpc", f"{_KERNEL}.k1.params.k2.params.length_scale",
                          float("nan"), "expected a finite number"),
    "kernel length 1e-300": ("gpc", f"{_KERNEL}.k1.params.k2.params.length_scale", 1e-300,
                             "the limit is exceeded"),
    "kernel length negative": ("gpc", f"{_KERNEL}.k1.params.k2.params.length_scale", -1.0,
                               "expected a positive number"),
    "kernel type unknown": ("gpc", f"{_KERNEL}.k1.type", "os.system", "unknown kernel type"),
    "kernel bounds negative": ("gpc", f"{_KERNEL}.k2.params.sigma_0_bounds", [-1, 2],
                               "expected a positive number"),
    "kernel params a list": ("gpc", f"{_KERNEL}.k1.params", [], "params is a list"),
    "mean type unknown": ("gpc", "meta.gp.mean.type", "Evil", "unknown mean type"),
    "mean theta2 inf": ("gpc", "meta.gp.mean.params.theta2", float("inf"), "finite"),
    "likelihood unknown": ("gpc", "meta.gp.params.likelihood", "evil", "params.likelihood"),
    "n_samples huge": ("gpc", "meta.gp.params.n_samples", 10**12, "params.n_samples"),
    "gp unknown param": ("gpc", "meta.gp.params.exec", "x", "not a parameter"),
    "proba_seed negative": ("gpc", "meta.gp.proba_seed", -1, "proba_seed is -1"),
    "n_cells 100000": ("gpc", "feature_spec.patch.n_cells", 100_000,
                       "n_cells is 100000; expected an integer in [2, 64] (the limit)"),
    "n_cells 2.5": ("gpc", "feature_spec.patch.n_cells", 2.5, "n_cells is 2.5"),
    "cell_size_m NaN": ("gpc", "feature_spec.patch.cell_size_m", float("nan"),
                        "cell_size_m is nan"),
    "cell_size_m -1": ("svm", "feature_spec.patch.cell_size_m", -1.0, "cell_size_m is -1.0"),
    "cell_size_m a string": ("svm", "feature_spec.patch.cell_size_m", "0.25", "is '0.25'"),
    "grid_cells disagrees": ("svm", "feature_spec.grid_cells", 7, "gives grid_cells 7"),
    "height_reference": ("svm", "feature_spec.patch.height_reference", "up",
                         "height_reference is 'up'"),
    "patch extra entry": ("svm", "feature_spec.patch.evil", 1, "unexpected ['evil']"),
    "patch a list": ("svm", "feature_spec.patch", [5], "feature_spec.patch is an array"),
    "label ahead_count 1e9": ("svm", "feature_spec.label.ahead_count", 10**9, "ahead_count"),
    "label missing": ("svm", "feature_spec.label", _DELETE, "feature_spec.label is null"),
    "n_features": ("svm", "feature_spec.n_features", 24, "n_features is 24"),
    "method unknown": ("svm", "meta.method", "svm_lidar", "of another layout"),
    "schema": ("svm", "meta.schema", "x/1", "of another layout"),
    "spec method disagrees": ("svm", "feature_spec.method", "gpc_height", "says method"),
    "C 1e300": ("svm", "meta.params.C", 1e300, "meta.params.C is 1e+300"),
    "gamma missing": ("svm", "meta.params.gamma", _DELETE, "meta.params.gamma is None"),
    "params a list": ("svm", "meta.params", [], "meta.params is an array"),
    "seed negative": ("svm", "meta.seed", -3, "meta.seed is -3"),
    "fitted_params NaN": ("svm", "meta.fitted_params.C", float("nan"), "fitted_params.C"),
}


@pytest.mark.parametrize("case", sorted(TRAV_META_CASES))
def test_traversability_meta(models, tmp_path, case):
    kind, path, value, needle = TRAV_META_CASES[case]
    header, arrays = _members(models[kind])
    _edit_path(header, path, value)
    p = tmp_path / "m.npz"
    _write(p, header, arrays)
    _refused(p, load_traversability_model, str(p), needle, "terragp traversability train")
    load_model(p, "traversability")  # the generic layer holds no opinion on the meta


def _gp_rows(arrays: dict[str, np.ndarray], n: int) -> None:
    rng = np.random.default_rng(0)
    arrays["gp__X_train"] = np.abs(rng.normal(size=(n, 3)))
    arrays["gp__a"] = np.zeros(n)
    arrays["gp__f_hat"] = np.zeros(n)
    arrays["gp__y_pm"] = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)


TRAV_ARRAY_CASES: dict[str, tuple[str, Callable[[dict], None], str]] = {
    "gp X_train NaN": ("gpc", lambda a: a["gp__X_train"].__setitem__((0, 0), np.nan),
                       "'gp__X_train' holds NaN"),
    "gp a inf": ("gpc", lambda a: a["gp__a"].__setitem__(3, np.inf), "'gp__a' holds NaN"),
    "scale negative": ("gpc", lambda a: a["scale"].__setitem__(0, -1.0), "not positive"),
    "scale of 4": ("gpc", lambda a: a.__setitem__("scale", np.ones(4)),
                   "'scale' has shape [4]; expected [3]"),
    "gp X_train 2 features": ("gpc", lambda a: a.__setitem__("gp__X_train",
                                                             a["gp__X_train"][:, :2]),
                              "expected ['N', 3]"),
    "gp a short": ("gpc", lambda a: a.__setitem__("gp__a", a["gp__a"][:-1]), "'a' has shape"),
    "gp y_pm not ±1": ("gpc", lambda a: a["gp__y_pm"].__setitem__(0, 0.5), "-1 and +1"),
    "gp 20001 points": ("gpc", lambda a: _gp_rows(a, 20_001),
                        "exceeds the limit" if False else "1 to 20000 (the limit"),
    "gp extra array": ("gpc", lambda a: a.__setitem__("evil", np.ones(1)), "'evil'"),
    "gp classes 3": ("gpc", lambda a: a.__setitem__("gp__classes", np.arange(3)),
                     "'gp__classes' has shape [3]; expected [2]"),
    "svm y_train one class": ("svm", lambda a: a.__setitem__("y_train",
                                                             np.zeros_like(a["y_train"])),
                              "labels 0 and 1, both"),
    "svm y_train 7": ("svm", lambda a: a["y_train"].__setitem__(0, 7), "labels 0 and 1"),
    "svm X_train inf": ("svm", lambda a: a["X_train"].__setitem__((1, 1), -np.inf),
                        "'X_train' holds NaN or infinite"),
    "svm one row": ("svm", lambda a: (a.__setitem__("X_train", a["X_train"][:1]),
                                      a.__setitem__("y_train", a["y_train"][:1])),
                    "holds 1 training points; expected 2 to 200000 (the limit)"),
    "svm X_train as strings": ("svm", lambda a: a.__setitem__("X_train",
                                                              a["X_train"].astype("U8")),
                               "expected kind 'f'"),
    "svm y_train float": ("svm", lambda a: a.__setitem__("y_train", a["y_train"] + 0.5),
                          "'y_train' has dtype <f8"),
    "svm missing y_train": ("svm", lambda a: a.pop("y_train"), "arrays lack 'y_train'"),
}


@pytest.mark.parametrize("case", sorted(TRAV_ARRAY_CASES))
def test_traversability_arrays(models, tmp_path, case):
    kind, edit, needle = TRAV_ARRAY_CASES[case]
    header, arrays = _members(models[kind])
    arrays = {k: v.copy() for k, v in arrays.items()}
    edit(arrays)
    _relist(header, arrays)
    p = tmp_path / "m.npz"
    _write(p, header, arrays)
    _refused(p, load_traversability_model, needle)


# ----------------------------------------------------------------------------- motion schema

_VEL = "meta.velocity.grass"
_CLF = "meta.classifier"
MOTION_META_CASES: dict[str, tuple[str, Any, str]] = {
    "terrains a string": ("meta.terrains", "grass", "meta.terrains is 'grass'"),
    "one terrain": ("meta.terrains", ["grass"], "a list of 2 to 64"),
    "terrain twice": ("meta.terrains", ["grass", "grass", "gravel"], "distinct"),
    "terrain with __": ("meta.terrains", ["a__b", "grass", "gravel"], "distinct terrain"),
    "schema": ("meta.schema", "other/1", "of another layout"),
    "velocity a list": ("meta.velocity", [], "meta.velocity is an array"),
    "velocity lacks a terrain": ("meta.velocity.gravel", _DELETE, "missing ['gravel']"),
    "velocity estimator": (f"{_VEL}.estimator", "SVR", "estimator is 'SVR'"),
    "velocity gp a string": (f"{_VEL}.gp", "x", "meta.velocity.grass.gp is a string"),
    "velocity gp.v a list": (f"{_VEL}.gp.v", [], "GP state"),
    "noise_variance 1e300": (f"{_VEL}.gp.v.outputs.0.noise_variance", 1e300, "noise_variance"),
    "y_scale 0": (f"{_VEL}.gp.omega.outputs.0.y_scale", 0.0, "y_scale is 0, expected a positive"),
    "outputs empty": (f"{_VEL}.gp.v.outputs", [], "1 to 1000 outputs"),
    "velocity length NaN": (f"{_VEL}.gp.v.outputs.0.kernel.params.k2.params.length_scale",
                            float("nan"), "finite"),
    "range_margin inf": (f"{_VEL}.range_margin", float("inf"), "range_margin is inf"),
    "n_max -1": (f"{_VEL}.n_max", -1, "n_max is -1"),
    "classifier a list": (_CLF, [], "meta.classifier is an array"),
    "classifier gp missing": (f"{_CLF}.gp", _DELETE, "GP state"),
    "classifier constant 1e300": (f"{_CLF}.gp.kernel.params.k1.params.constant_value", 1e300,
                                  "the limit is exceeded"),
    "classifier proba_method": (f"{_CLF}.proba_method", "quadrature", "proba_method"),
    "p_stay 2": (f"{_CLF}.p_stay", 2.0, "p_stay is 2.0"),
    "cv_folds a string": (f"{_CLF}.cv_folds", "3", "cv_folds is '3'"),
    "temperature 0": (f"{_CLF}.temperature", 0.0, "temperature is 0.0"),
    "observation unknown": (f"{_CLF}.observation", "hard", "observation is 'hard'"),
    "smoothing 2": (f"{_CLF}.smoothing", 2.0, "smoothing is 2.0"),
    "filter_enabled a string": (f"{_CLF}.filter_enabled", "yes", "filter_enabled is 'yes'"),
    "track_width_m NaN": ("feature_spec.track_width_m", float("nan"), "track_width_m is nan"),
    "track_width_m 0": ("feature_spec.track_width_m", 0, "track_width_m is 0"),
    "tau_mps -1": ("feature_spec.tau_mps", -1.0, "tau_mps is -1.0"),
    "fft_bins 32": ("feature_spec.fft_bins", 32, "fft_bins is 32"),
    "seed a float": ("meta.seed", 0.5, "meta.seed is 0.5"),
}


@pytest.mark.parametrize("case", sorted(MOTION_META_CASES))
def test_motion_meta(models, tmp_path, case):
    path, value, needle = MOTION_META_CASES[case]
    header, arrays = _members(models["motion"])
    _edit_path(header, path, value)
    p = tmp_path / "m.npz"
    _write(p, header, arrays)
    _refused(p, load_motion_model, str(p), needle, "terragp motion train")


MOTION_ARRAY_CASES: dict[str, tuple[Callable[[dict], None], str]] = {
    "classes are other terrains": (lambda a: a.__setitem__(
        "classifier__classes", np.array(["lava", "grass", "gravel"])), "the model's terrains"),
    "x_scale zero": (lambda a: a["velocity__grass__x_scale"].__setitem__(0, 0.0),
                     "not positive"),
    "noise_var negative": (lambda a: a["velocity__grass__noise_var"].__setitem__(0, -1.0),
                           "negative"),
    "alpha NaN": (lambda a: a["velocity__asphalt__v__alpha_0"].__setitem__(0, np.nan),
                  "holds NaN"),
    "transition 2x2x2": (lambda a: a.__setitem__("classifier__transition", np.ones((2, 2, 2))),
                         "'classifier__transition' has shape [2, 2, 2]"),
    "mu of 32": (lambda a: a.__setitem__("classifier__mu", np.zeros(32)), "expected [64]"),
    "bias of 2": (lambda a: a.__setitem__("classifier__bias", np.zeros(2)),
                  "'classifier__bias' has shape [2]"),
    "velocity X_train 5 inputs": (lambda a: a.__setitem__(
        "velocity__grass__v__X_train", a["velocity__grass__v__X_train"][:, :5]),
        "has 5 features; expected 6"),
    "extra array": (lambda a: a.__setitem__("velocity__lava__x_mean", np.ones(6)),
                    "'velocity__lava__x_mean'"),
    "classifier Y not one-hot": (lambda a: a["classifier__gp__Y"].__setitem__((0, 0), 2.0),
                                 "one-hot"),
}


@pytest.mark.parametrize("case", sorted(MOTION_ARRAY_CASES))
def test_motion_arrays(models, tmp_path, case):
    edit, needle = MOTION_ARRAY_CASES[case]
    header, arrays = _members(models["motion"])
    arrays = {k: v.copy() for k, v in arrays.items()}
    edit(arrays)
    _relist(header, arrays)
    p = tmp_path / "m.npz"
    _write(p, header, arrays)
    _refused(p, load_motion_model, needle)


def test_motion_file_of_the_layout_before_issue_9_loads(models, tmp_path):
    """Files written before the calibrated filter (no temperature, no filter settings, no
    bias array) load as they were written: temperature 1 and their own filter."""
    header, arrays = _members(models["motion"])
    cm = header["meta"]["classifier"]
    for key in ("observation", "temperature", "smoothing", "pseudo_count", "max_recall_drop",
                "filter_enabled", "class_bias", "safeguard", "p_stay_given"):
        del cm[key]
    cm["p_stay"] = 0.9
    arrays = {k: v for k, v in arrays.items()
              if k not in ("classifier__bias", "classifier__soft_confusion")}
    _relist(header, arrays)
    p = tmp_path / "old.npz"
    _write(p, header, arrays)
    clf = load_motion_model(p).classifier
    assert clf.temperature_ == 1.0 and clf.filter_enabled_ and clf.p_stay == 0.9
    assert clf.obs_confusion_ is clf.confusion_


# ------------------------------------------------------------------------------------- CLI

def _cli_file(models: dict[str, Path], tmp_path: Path, case: str) -> tuple[Path, str]:
    """A hostile model of the kind the CLI case needs; returns (path, its kind)."""
    p = tmp_path / "models" / f"{case.replace(' ', '_')}.npz"
    p.parent.mkdir(exist_ok=True)
    kind = "motion" if case.startswith("motion") else "gpc"
    header, arrays = _members(models[kind])
    if case.endswith("empty"):
        p.write_bytes(b"")
    elif case.endswith("truncated"):
        p.write_bytes(models[kind].read_bytes()[:-5000])
    elif case.endswith("deep"):
        _write(p, header, arrays, raw_header=b"[" * 100_000 + b"]" * 100_000)
    elif case.endswith("gp list"):
        header["meta"]["gp"] = [1]
        _write(p, header, arrays)
    elif case.endswith("n_cells"):
        header["feature_spec"]["patch"]["n_cells"] = 100_000
        _write(p, header, arrays)
    elif case.endswith("cell NaN"):
        header["feature_spec"]["patch"]["cell_size_m"] = float("nan")
        _write(p, header, arrays)
    elif case.endswith("1e300"):
        header["meta"]["velocity"]["grass"]["gp"]["v"]["outputs"][0]["noise_variance"] = 1e300
        _write(p, header, arrays)
    elif case.endswith("shape"):
        header["arrays"][sorted(header["arrays"])[0]]["shape"] = [10**6, 10**6]
        _write(p, header, arrays, recompute=False)
    else:
        raise AssertionError(case)
    return p, kind


CLI_CASES = ["map empty", "map truncated", "map deep", "map gp list", "map n_cells",
             "evaluate cell NaN", "evaluate truncated", "evaluate shape",
             "motion empty", "motion truncated", "motion 1e300", "motion shape"]


def _listing(root: Path) -> dict[str, bytes]:
    return {str(q): (q.read_bytes() if q.is_file() else b"") for q in sorted(root.rglob("*"))}


@pytest.mark.parametrize("case", CLI_CASES)
def test_cli(models, tmp_path, capsys, case):
    p, _ = _cli_file(models, tmp_path, case)
    out = tmp_path / "out"
    verb = case.split()[0]
    argv = {"map": ["traversability", "map", "--bag", str(tmp_path / "demo.bag"), "--model",
                    str(p), "--out", str(out)],
            "evaluate": ["traversability", "evaluate", "--model", str(p), "--patches",
                         str(tmp_path / "ps.npz")],
            "motion": ["motion", "predict", "--bag", str(tmp_path / "test"), "--model", str(p),
                       "--out", str(out)]}[verb]
    if verb == "map":
        # `map --bag` makes its --out folder before it reads the model (terrain/from_bag.py,
        # the output-safety group of issue 13): an existing empty folder keeps this test on
        # what the model file does
        out.mkdir()
    before = _listing(tmp_path)
    capsys.readouterr()
    assert main(argv) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("terragp: error: "), cap.err
    assert str(p) in lines[0] and "Traceback" not in cap.err
    assert cap.out == ""
    assert _listing(tmp_path) == before  # nothing written or changed


def test_file_api_is_unchanged(models):
    header, arrays = model_files.read_model(models["gpc"], "traversability")
    assert header == model_files.read_model_header(models["gpc"])
    a2, meta = load_model(models["gpc"], "traversability")
    assert meta == header["meta"] and set(a2) == set(arrays) == set(header["arrays"])

