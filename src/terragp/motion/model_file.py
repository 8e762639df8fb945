"""The motion model file: per-terrain velocity models and the terrain classifier in one
``terragp-model`` file of kind ``"motion"`` (:func:`terragp.io.save_model`; versioned, no pickle).

Arrays: each terrain's :meth:`GPVelocityModel.to_state
<terragp.motion.velocity.GPVelocityModel.to_state>` under ``velocity__<terrain>__`` and the
classifier's :meth:`GPTerrainClassifier.to_state
<terragp.motion.terrain_classifier.GPTerrainClassifier.to_state>` under ``classifier__``
(every GP through :func:`terragp.gp.serialize.estimator_to_state`):

* ``velocity__<terrain>__<v|omega>__<key>``: the two GP regressions of a terrain;
  ``velocity__<terrain>__{x_mean, x_scale, y_mean, y_scale, range_lo, range_hi, noise_var}``:
  its standardisation, training range and noise; a residual model's prior (the pooled model
  of all terrains, :func:`terragp.motion.velocity.fit_hierarchical_models`) likewise under
  ``velocity__<terrain>__prior__`` (metadata ``meta.velocity.<terrain>.prior``);
* ``classifier__gp__<key>``: the multi-class GPC; ``classifier__{classes, mu, sd, prior,
  transition[, confusion, soft_confusion, bias]}``: feature standardisation, class prior, the
  Bayes filter's transition tensor, held-out confusion counts, the filter's soft confusion
  and the calibration's class biases (the last two written since issue 9; the calibration's
  temperature and the filter's settings are in ``meta.classifier``: files without them load
  with their old filter).

Metadata: ``schema`` (the layout version, :data:`MODEL_SCHEMA`), ``terrains``, the velocity
models' and the classifier's own metadata, ``seed`` and the training bags. The header's
``feature_spec`` says how the inputs are made (window, FFT bins, ``tau``, the eq. (10) input
layout, track width, frames, topics).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from terragp.errors import ModelFileError
from terragp.io.model_files import KindSchema
from terragp.motion.features import DEFAULT_TAU_MPS, N_FEATURES, WINDOW

__all__ = [
    "INPUT_LAYOUT",
    "MODEL_KIND",
    "MODEL_SCHEMA",
    "MotionModel",
    "load_motion_model",
    "save_motion_model",
]

MODEL_KIND = "motion"
#: Version of the arrays' and metadata's layout (the name it had when only bags wrote it).
MODEL_SCHEMA = "terragp.motion_from_bags/1"
INPUT_LAYOUT = ("l_prev", "l", "r_prev", "r", "v_prev", "omega_prev")  # seed 001, eq. (10)
_OUTS = ("v", "omega")


@dataclass(frozen=True)
class MotionModel:
    """A terrain-aware motion model read from a model file.

    Attributes
    ----------
    classifier : GPTerrainClassifier
        Fitted terrain classifier with its Bayes-filter confusion.
    velocity : dict of str to GPVelocityModel
        One fitted velocity model per terrain.
    track_width_m : float
        Track width the side commands ``l = v - omega b / 2``, ``r = v + omega b / 2`` use.
    tau_mps : float
        Windows slower than this are not classified.
    header : dict
        The model file's header (``feature_spec``, ``training_data_sha256``, ...).
    """

    classifier: Any
    velocity: dict
    track_width_m: float
    tau_mps: float = DEFAULT_TAU_MPS
    header: dict = field(default_factory=dict)

    @property
    def terrains(self) -> list[str]:
        return [str(c) for c in self.classifier.classes_]


def _prefixed(prefix: str, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {f"{prefix}{k}": v for k, v in arrays.items()}


def _unprefixed(prefix: str, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}


def save_motion_model(path: str | Path, classifier: Any, velocity: Mapping[str, Any], *,
                      track_width_m: float, tau_mps: float, topics: Mapping[str, str | None],
                      training_seed: int, training: Sequence[Mapping[str, Any]] = (),
                      training_data_sha256: str | None = None, force: bool = False) -> Path:
    """Write a motion model file (layout in the module docstring).

    Parameters
    ----------
    path : str or Path
        Model file (``.npz``).
    classifier : GPTerrainClassifier
        Fitted, with ``to_state()``.
    velocity : mapping of str to GPVelocityModel
        Fitted velocity model per terrain, with ``to_state()``.
    track_width_m, tau_mps : float
        Stored in the ``feature_spec``.
    topics : mapping
        ``cmd``, ``imu`` and ``odometry`` topics the training drives were read from.
    training_seed : int
        The seed the fits used (recorded as ``seed`` in the metadata).
    training : sequence of dict
        One record per training drive (bag, terrain, counts).
    training_data_sha256 : str, optional
        :func:`terragp.io.hash_training_data` of the training data.
    force : bool
        Overwrite ``path``.

    Returns
    -------
    Path

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``force`` is false.
    """
    from terragp.io import save_model

    terrains = sorted(velocity)
    arrays: dict[str, np.ndarray] = {}
    vel_meta = {}
    for t in terrains:
        a, vel_meta[t] = velocity[t].to_state()
        arrays.update(_prefixed(f"velocity__{t}__", a))
    a, clf_meta = classifier.to_state()
    arrays.update(_prefixed("classifier__", a))
    meta = {"schema": MODEL_SCHEMA, "terrains": terrains, "velocity": vel_meta,
            "classifier": clf_meta, "seed": int(training_seed), "training": list(training)}
    feature_spec = {
        "window": WINDOW, "fft_bins": N_FEATURES, "imu_rate_hz": 100.0,
        "tau_mps": float(tau_mps), "input_layout": list(INPUT_LAYOUT),
        "outputs": list(_OUTS), "track_width_m": float(track_width_m),
        "terrains": terrains, "frames": {"pose": "odom", "robot": "base_link"},
        "side_commands": "l = v - omega b / 2, r = v + omega b / 2 (b = track_width_m)",
        "targets": "interval-average v, omega between commands from the odometry poses",
        "topics": dict(topics),
    }
    return save_model(path, MODEL_KIND, arrays, meta, feature_spec=feature_spec,
                      training_data_sha256=training_data_sha256, force=force)


_REMEDY = "retrain it with `terragp motion train --bag BAG:TERRAIN ... --out MODEL`"
#: Most terrains one motion model may hold.
MAX_TERRAINS = 64
_VELOCITY_ARRAYS = {"x_mean": len(INPUT_LAYOUT), "x_scale": len(INPUT_LAYOUT),
                    "range_lo": len(INPUT_LAYOUT), "range_hi": len(INPUT_LAYOUT),
                    "y_mean": len(_OUTS), "y_scale": len(_OUTS), "noise_var": len(_OUTS)}
#: Deepest nesting of velocity priors (a terrain's residual model over the pooled one: 1; the
#: pooled model over the kinematic one: 2).
MAX_PRIOR_DEPTH = 2
_CLASSIFIER_SETTINGS = ("n_max", "n_hyper", "maxiter", "cv_folds")


def _gp_state(sc: KindSchema, listed: Mapping[str, Any], prefix: str, meta: Any, where: str,
              n_features: int) -> None:
    from terragp.gp.serialize import check_estimator_state

    shapes = {k[len(prefix):]: (tuple(v["shape"]), np.dtype(v["dtype"]))
              for k, v in listed.items() if k.startswith(prefix)}
    if isinstance(meta, dict) and meta.get("sparse"):  # a sparse GP (gp.sparse_regression):
        # inducing inputs and whitened statistics of one output (values checked on loading)
        if meta.get("n_features") != n_features or shapes.keys() != {
                "Z_0", "Sw_0", "bw_0", "stats_0"}:
            raise sc.error(where, "is not a usable sparse GP state (its arrays or n_features)")
        m, _ = sc.array(listed, f"{prefix}Z_0", (None, n_features), "f")
        sc.array(listed, f"{prefix}Sw_0", (m, m), "f")
        sc.array(listed, f"{prefix}bw_0", (m,), "f")
        sc.array(listed, f"{prefix}stats_0", (3,), "f")
        return
    try:
        check_estimator_state(shapes, meta)
    except ValueError as err:
        raise sc.error(where, f"is not a usable GP state ({err})") from None
    d = shapes["X_train"][0][1]
    if d != n_features:
        raise sc.error(f"array '{prefix}X_train'", f"has {d} features; expected {n_features}")


def _velocity_state(sc: KindSchema, listed: Mapping[str, Any], prefix: str, vm: Any, w: str,
                    depth: int) -> set[str]:
    """Check one velocity model's metadata and arrays (a prior model nested under ``prior``
    and ``<prefix>prior__``, at most :data:`MAX_PRIOR_DEPTH` deep); the array names it owns."""
    vm = sc.obj(vm, w)
    kinds = ("GPVelocityModel",) if depth == 0 else ("GPVelocityModel", "KinematicVelocityModel")
    if sc.choice(vm, "estimator", w, kinds) == "KinematicVelocityModel":
        sc.number(vm, "track_width_m", w, 0.0, 100.0, open_lo=True)
        return set()
    if "prior" in vm and depth >= MAX_PRIOR_DEPTH:
        raise sc.error(f"{w}.prior", f"nests velocity priors deeper than {MAX_PRIOR_DEPTH}")
    for key, hi in (("n_max", 10**6), ("n_hyper", 10**6), ("maxiter", 10**5),
                    ("n_train", 10**9)):
        sc.integer(vm, key, w, 0, hi)
    if "n_restarts" in vm:  # files written before issue 9 have neither
        sc.integer(vm, "n_restarts", w, 0, 1000)
    if "kernel" in vm:
        sc.choice(vm, "kernel", w, ("se", "linear"))
    if "n_inducing" in vm:  # sparse velocity GPs (issue 12)
        sc.integer(vm, "n_inducing", w, 1, 20_000)
    sc.number(vm, "range_margin", w, 0.0, 10.0)
    names: set[str] = set()
    gp = sc.obj(vm.get("gp"), f"{w}.gp", set(_OUTS))
    for out in _OUTS:
        p = f"{prefix}{out}__"
        _gp_state(sc, listed, p, gp[out], f"{w}.gp.{out}", len(INPUT_LAYOUT))
        names |= {k for k in listed if k.startswith(p)}
    for key, n in _VELOCITY_ARRAYS.items():
        sc.array(listed, f"{prefix}{key}", (n,), "f")
        names.add(f"{prefix}{key}")
    if "prior" in vm:
        names |= _velocity_state(sc, listed, f"{prefix}prior__", vm["prior"], f"{w}.prior",
                                 depth + 1)
    return names


def _terrains(sc: KindSchema, meta: Mapping[str, Any]) -> list[str]:
    terrains = meta.get("terrains")
    if (not isinstance(terrains, list) or not 2 <= len(terrains) <= MAX_TERRAINS
            or not all(isinstance(t, str) and 0 < len(t) <= 64 and "__" not in t
                       for t in terrains) or len(set(terrains)) != len(terrains)):
        raise sc.error("meta.terrains", f"is {sc.short(terrains)}; expected a list of 2 to "
                                        f"{MAX_TERRAINS} (the limit) distinct terrain names")
    return terrains


def _header_check(sc: KindSchema) -> Callable[[dict[str, Any]], None]:
    """What a motion model's header must hold, checked before its arrays are read."""

    def check(header: dict[str, Any]) -> None:
        meta, spec, listed = header["meta"], header["feature_spec"], header["arrays"]
        if meta.get("schema") != MODEL_SCHEMA:
            raise ModelFileError(
                f"{sc.path} is a motion model of another layout (schema "
                f"{sc.short(meta.get('schema'))}); {_REMEDY}")
        terrains = _terrains(sc, meta)
        sc.number(spec, "track_width_m", "feature_spec", 0.0, 100.0, open_lo=True)
        sc.number(spec, "tau_mps", "feature_spec", 0.0, 100.0)
        for key, want in (("window", WINDOW), ("fft_bins", N_FEATURES)):
            if key in spec:
                sc.integer(spec, key, "feature_spec", want, want)
        if "seed" in meta:
            sc.integer(meta, "seed", "meta", 0, 2**63 - 1)
        names: set[str] = set()
        velocity = sc.obj(meta.get("velocity"), "meta.velocity", set(terrains))
        for t in terrains:
            names |= _velocity_state(sc, listed, f"velocity__{t}__", velocity[t],
                                     f"meta.velocity.{t}", 0)
        w = "meta.classifier"
        cm = sc.obj(meta.get("classifier"), w)
        sc.choice(cm, "estimator", w, ("GPTerrainClassifier",))
        for key in _CLASSIFIER_SETTINGS:
            sc.integer(cm, key, w, 0, 10**6)
        sc.number(cm, "p_stay", w, 0.0, 1.0)
        sc.choice(cm, "proba_method", w, ("auto", "mc", "qmc", "gauss_hermite"))
        if cm.get("cov_inducing") is not None:  # the fast predictor (issue 12)
            sc.integer(cm, "cov_inducing", w, 1, 10**6)
        if "observation" in cm:  # written since issue 9 (calibrated filter); older files lack it
            sc.choice(cm, "observation", w, ("scaled", "confusion"))
            sc.number(cm, "temperature", w, 0.0, 1e6, open_lo=True)
            sc.number(cm, "smoothing", w, 0.0, 1.0)
            sc.number(cm, "pseudo_count", w, 0.0, 1e9, open_lo=True)
            sc.number(cm, "max_recall_drop", w, 0.0, 1.0)
            for flag in ("filter_enabled", "class_bias", "safeguard", "p_stay_given"):
                sc.choice(cm, flag, w, (True, False))
        _gp_state(sc, listed, "classifier__gp__", cm.get("gp"), f"{w}.gp", N_FEATURES)
        names |= {k for k in listed if k.startswith("classifier__gp__")}
        c = len(terrains)
        for key, shape, kinds in (("classes", (c,), "US"), ("mu", (N_FEATURES,), "f"),
                                  ("sd", (N_FEATURES,), "f"), ("prior", (c,), "f"),
                                  ("transition", (c, c, c), "f")):
            sc.array(listed, f"classifier__{key}", shape, kinds)
            names.add(f"classifier__{key}")
        optional: dict[str, tuple[int, ...]] = {"confusion": (c, c), "soft_confusion": (c, c),
                                                "bias": (c,)}
        for key, oshape in optional.items():
            if f"classifier__{key}" in listed:
                sc.array(listed, f"classifier__{key}", oshape, "f")
                names.add(f"classifier__{key}")
        sc.only(listed, names)
    return check


def _check_values(sc: KindSchema, terrains: list[str], arrays: dict[str, np.ndarray]) -> None:
    """What the arrays must hold (their shapes were checked before they were read)."""
    sc.finite(arrays)
    classes = sorted(str(c) for c in arrays["classifier__classes"])
    if classes != sorted(terrains):
        raise sc.error("array 'classifier__classes'", f"is {sc.short(classes)}; the model's "
                                                      f"terrains are {sc.short(terrains)}")
    vel = [k for k in arrays if k.startswith("velocity__")]  # nested priors included
    sc.positive(arrays, "classifier__sd",
                *(k for k in vel if k.rsplit("__", 1)[-1] in ("x_scale", "y_scale")))
    for name in ("classifier__prior", "classifier__transition", "classifier__confusion",
                 "classifier__soft_confusion",
                 *(k for k in vel if k.rsplit("__", 1)[-1] == "noise_var")):
        if name in arrays and not np.all(arrays[name] >= 0):
            raise sc.error(f"array {name!r}", "holds a negative value")


def load_motion_model(path: str | Path) -> MotionModel:
    """Read a model file written by :func:`save_motion_model` (no pickle).

    The whole header is checked before any array is read (:func:`terragp.io.model_files.
    read_model`), then what this model needs of it: schema, terrains (2 to
    :data:`MAX_TERRAINS`), the velocity models' and the classifier's settings and GP states
    (:func:`terragp.gp.serialize.check_estimator_state`: finite hyperparameters in range,
    array shapes), the track width and ``tau``; then the arrays' values (finite, scales
    positive, the classifier's classes the terrains).

    Raises
    ------
    ModelFileError
        Not a model file, unknown format version, truncated or altered file, a model of
        another kind (a traversability model: "... is a 'traversability' model, but a 'motion'
        model is needed here"), or a header or arrays this model cannot use (saying which
        entry).
    """
    from terragp.io.model_files import read_model
    from terragp.motion.terrain_classifier import GPTerrainClassifier
    from terragp.motion.velocity import GPVelocityModel

    p = Path(path)
    sc = KindSchema(p, "motion model", _REMEDY)
    header, arrays = read_model(p, expected_kind=MODEL_KIND, check=_header_check(sc))
    meta, spec = header["meta"], header["feature_spec"]
    _check_values(sc, meta["terrains"], arrays)
    try:
        velocity = {t: GPVelocityModel.from_state(_unprefixed(f"velocity__{t}__", arrays),
                                                  meta["velocity"][t], name=t)
                    for t in meta["terrains"]}
        clf = GPTerrainClassifier.from_state(_unprefixed("classifier__", arrays),
                                             meta["classifier"])
        track = float(spec["track_width_m"])
        tau = float(spec["tau_mps"])
    except (KeyError, TypeError, ValueError) as err:
        raise ModelFileError(f"{p}: the motion model is incomplete ({err}); retrain it") from err
    return MotionModel(clf, velocity, track, tau, header)
