"""From labelled drive bags to a fitted terrain-aware motion model (``terragp motion train
--bag BAG:TERRAIN``).

Drives are read with :func:`terragp.io.read_drive_log` (ROS 1, ROS 2 sqlite3 and MCAP); the
fits are the seed-001 pipeline's own: :func:`terragp.motion.velocity.drive_dataset` and
:func:`~terragp.motion.velocity.fit_terrain_models` (per terrain a GP for ``v`` and one for
``omega`` on ``[l_{t-1}, l_t, r_{t-1}, r_t, v_{t-1}, omega_{t-1}]``, each a residual over the
pooled model of all terrains: ``kind="hierarchical"``),
:func:`terragp.motion.features.vibration_windows` and
:class:`~terragp.motion.terrain_classifier.GPTerrainClassifier` (multi-class Laplace GPC with the
cross-validated confusion the 2-step Bayes filter needs). The result is one model file
(:mod:`terragp.motion.model_file`).
"""

from __future__ import annotations

import re
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from terragp._rng import RNGLike, base_seed
from terragp.config import Config, as_config
from terragp.errors import InputError, LogReadError
from terragp.logs import DriveLog
from terragp.motion.features import DEFAULT_TAU_MPS, WINDOW

__all__ = ["parse_bag_terrain", "train_motion_from_bags"]

_TERRAIN_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")


def _check_terrain_name(name: str, where: str) -> str:
    # the model file keeps a terrain's arrays under "velocity__<terrain>__...": a name holding
    # "__" could collide with that layout, and the loader refuses it, so training does too; the
    # loader's length limit (64) likewise
    if (not isinstance(name, str) or not _TERRAIN_NAME.match(name) or "__" in name
            or len(name) > 64):
        raise InputError(
            f"{where}: terrain name {name!r} is not valid; use at most 64 letters, digits, '_' "
            "or '-', starting with a letter, without '__' (e.g. grass, asphalt, gravel_2)")
    return name


def parse_bag_terrain(spec: str) -> tuple[str, str]:
    """Split a ``BAG:TERRAIN`` argument (the last ``:`` separates; the bag may hold colons).

    Raises
    ------
    InputError
        No ``:``, an empty bag path or an invalid terrain name.
    """
    bag, sep, terrain = str(spec).rpartition(":")
    if not sep or not bag:
        raise InputError(f"--bag {spec!r}: give BAG:TERRAIN, e.g. --bag grass_run.bag:grass")
    return bag, _check_terrain_name(terrain, f"--bag {spec!r}")


def _crop_to_pose(log: DriveLog, bag: str) -> DriveLog:
    """The drive's part inside the odometry span (velocity targets need poses around each
    command)."""
    from terragp.io.drive import crop_drive

    tp = np.asarray(log.pose.stamp_ns)
    if tp.size < 2:
        raise InputError(f"{bag}: the odometry holds {tp.size} pose(s); a training drive needs "
                         "the measured poses along the whole drive")
    try:
        return crop_drive(log, int(tp[0]), int(tp[-1]))
    except InputError as err:
        raise InputError(f"{bag}: no usable samples: {err} inside the odometry span "
                         f"({tp[0] / 1e9:.3f}-{tp[-1] / 1e9:.3f} s); check that commands and "
                         "odometry share a clock") from err


def train_motion_from_bags(bags_with_terrain: Sequence[tuple[str | Path, str]],
                           out_model: str | Path, *, config: Config | None = None,
                           random_state: RNGLike = 0, force: bool = False, n_max: int = 1500,
                           n_hyper: int = 200, n_classifier: int = 1500, cv_folds: int = 3,
                           tau_mps: float = DEFAULT_TAU_MPS,
                           n_inducing: int | None = None,
                           cov_inducing: int | None = None) -> dict:
    """Train per-terrain velocity models and the terrain classifier on labelled drive bags.

    Each bag is one drive on one terrain (``motion train --bag BAG:TERRAIN``; several bags may
    share a terrain). From each drive: the eq. (10) regression data (targets from the odometry
    poses, commands inside the odometry span) and the vibration windows of its IMU faster than
    ``tau_mps`` (speed from the odometry). Then, with the pipeline's own functions,
    :func:`~terragp.motion.velocity.fit_terrain_models` and
    :class:`~terragp.motion.terrain_classifier.GPTerrainClassifier` (its ``cv_folds``-fold
    confusion, windows grouped in blocks of 10 per drive, feeds the Bayes filter), all saved in
    one model file of kind ``"motion"`` (:func:`terragp.motion.model_file.save_motion_model`).

    Parameters
    ----------
    bags_with_terrain : sequence of (bag, terrain)
        At least two terrains (the classifier chooses between them).
    out_model : str or Path
        Model file to write (``.npz``).
    config : Config, optional
        Topics (``topics.cmd``, ``topics.imu``, ``topics.odometry``), ``motion.track_width_m``
        and ``motion.command_type``.
    random_state : int, numpy Generator or None
        Seeds the fits (an int ``N``: the velocity models from ``N``, the classifier from
        ``N + 1``; recorded in the model file as ``seed``).
    force : bool
        Overwrite ``out_model``.
    n_max : int
        Training cases per velocity model (seed 001: 1500).
    n_hyper : int
        Subsample on which the GP hyperparameters are learned (velocity models and classifier).
    n_classifier : int
        Training windows of the classifier (stratified subsample).
    cv_folds : int
        Folds of the confusion cross-validation (0: the filter trusts the classifier).
    tau_mps : float
        Speed threshold of the vibration windows.
    n_inducing : int, optional
        Sparse velocity GPs with this many inducing inputs (saved in the model file; a
        streaming step then costs O(n_inducing) per GP mean instead of O(n_max)); None: exact.
    cov_inducing : int, optional
        The terrain classifier's fast predictor (:class:`~terragp.motion.terrain_classifier.
        GPTerrainClassifier` ``cov_inducing``: its predictive covariance projected on this many
        inducing windows, at most the training windows; used by the cross-validation too and
        saved in the model file); None: the exact predictor.

    Returns
    -------
    dict
        ``model``, ``terrains``, per terrain ``n_cases`` and ``n_windows``, ``bags``,
        ``read_s``, ``fit_velocity_s``, ``fit_classifier_s``, ``training_data_sha256``.

    Raises
    ------
    OutputExistsError
        ``out_model`` exists and ``force`` is false (checked before reading any bag).
    OutputLockedError
        Another process is writing ``out_model``.
    LogReadError
        A bag cannot be read as a drive (missing topic, wrong type, ...).
    InputError
        An invalid terrain name, fewer than two terrains, a bag with no usable samples (too few
        commands inside the odometry, no vibration window above ``tau_mps``), a terrain with
        too little training data.
    """
    from terragp._outdir import check_output_file, output_lock
    from terragp._threads import limit_blas_threads
    from terragp.io import hash_training_data, read_drive_log
    from terragp.motion.dataset import drive_dataset
    from terragp.motion.features import speed_from_pose, vibration_windows
    from terragp.motion.model_file import save_motion_model
    from terragp.motion.terrain_classifier import GPTerrainClassifier
    from terragp.motion.velocity import fit_terrain_models

    cfg = as_config(config)
    if cov_inducing is not None and (isinstance(cov_inducing, bool)
                                     or not isinstance(cov_inducing, (int, np.integer))
                                     or cov_inducing < 1):
        raise InputError(f"cov_inducing must be None or an integer of at least 1, got "
                         f"{cov_inducing!r}")
    pairs = [(str(b), _check_terrain_name(t, f"bag {b}")) for b, t in bags_with_terrain]
    terrains = sorted({t for _, t in pairs})
    if len(terrains) < 2:
        raise InputError(
            f"motion train needs drives on at least two terrains (the classifier chooses between "
            f"them); got {terrains or 'none'}: add --bag BAG:TERRAIN for another terrain")
    with output_lock(out_model):  # a second command writing this model fails at once
        out = check_output_file(out_model, force=force)
        seed = base_seed(random_state)
        times: dict[str, float] = {}
        t0 = time.perf_counter()
        data: dict[str, list] = {t: [] for t in terrains}
        F, L, G = [], [], []
        per_bag = []
        track_widths: list[float] = []
        for gi, (bag, terrain) in enumerate(pairs):
            log = _crop_to_pose(read_drive_log(bag, cfg, terrain=terrain), bag)
            track_widths.append(log.track_width_m)
            try:
                ds = drive_dataset(log)
            except InputError as err:
                raise InputError(f"{bag} ({terrain}): no usable samples: {err}") from err
            st, sp = speed_from_pose(log.pose)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # gaps are counted, not fatal
                try:
                    w = vibration_windows(log.imu, speed_stamp_ns=st, speed_mps=sp, tau_mps=tau_mps)
                except InputError as err:
                    raise InputError(f"{bag} ({terrain}): no usable IMU samples: {err}") from err
            if w.features.shape[0] == 0:
                raise InputError(
                    f"{bag} ({terrain}): no vibration window of {WINDOW} IMU samples while the "
                    f"robot moved faster than tau = {tau_mps} m/s; record a longer or faster drive")
            data[terrain].append(ds)
            F.append(w.features)
            L += [terrain] * w.features.shape[0]
            G.append(gi * 100_000 + np.arange(w.features.shape[0]) // 10)
            per_bag.append({"bag": bag, "terrain": terrain, "n_cases": int(ds.X.shape[0]),
                            "n_windows": int(w.features.shape[0]),
                            "flavour": log.meta.get("flavour")})
        times["read_s"] = time.perf_counter() - t0
        per_terrain = {t: (np.vstack([d.X for d in v]), np.vstack([d.Y for d in v]))
                       for t, v in data.items()}
        Fa, La, Ga = np.vstack(F), np.asarray(L), np.concatenate(G)
        for t in terrains:
            nw = int(np.sum(La == t))
            if nw < 5:
                raise InputError(
                    f"terrain {t!r} has {nw} vibration window(s) faster than {tau_mps} m/s; the "
                    "classifier needs at least 5: record a longer drive on it")
        with limit_blas_threads(1):
            t0 = time.perf_counter()
            models = fit_terrain_models(per_terrain, kind="hierarchical", n_max=n_max,
                                        n_hyper=n_hyper, random_state=seed,
                                        n_inducing=n_inducing)
            times["fit_velocity_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            gpc = GPTerrainClassifier(n_max=n_classifier, n_hyper=n_hyper, cv_folds=cv_folds,
                                      random_state=seed + 1,
                                      cov_inducing=cov_inducing).fit(Fa, La, groups=Ga)
            times["fit_classifier_s"] = time.perf_counter() - t0

        Xall = np.vstack([per_terrain[t][0] for t in terrains])
        Yall = np.vstack([per_terrain[t][1] for t in terrains])
        sha = hash_training_data(Xall, Yall, Fa, La.astype(str))
        if cfg.topics.imu is None:  # read_drive_log has refused the bags already
            raise LogReadError("a drive needs an IMU: set topics.imu to your sensor_msgs/Imu topic")
        save_motion_model(out, gpc, models, track_width_m=float(track_widths[0]), tau_mps=tau_mps,
                          topics={"cmd": cfg.topics.cmd, "imu": cfg.topics.imu,
                                  "odometry": cfg.topics.odometry},
                          training_seed=seed, training=per_bag, training_data_sha256=sha,
                          force=force)
        return {"model": str(out), "terrains": terrains,
                "n_cases": {t: int(per_terrain[t][0].shape[0]) for t in terrains},
                "n_windows": {t: int(np.sum(La == t)) for t in terrains}, "bags": per_bag,
                "training_data_sha256": sha, **times}
