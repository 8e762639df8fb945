"""Predict a drive's trajectory open loop from its commands, with its uncertainty
(``terragp motion predict --bag``).

:func:`predict_drive` replays a :class:`~terragp.logs.DriveLog` through
:func:`terragp.motion.pipeline.run_dynamic` (classification + 2-step Bayes filter + GP velocity +
UKF) and returns the prediction as data (:class:`MotionPrediction`);
:func:`predict_motion_from_bag` does it for a bag and writes the outputs. Figures and scores
belong to the caller: it passes ``draw`` and ``score`` (``terragp motion predict`` passes
:func:`terragp.evaluation.motion_plots.plot_prediction` and
:func:`terragp.evaluation.motion_protocol.score_prediction`).

Prediction outputs, in ``out_dir``, all or none: they are written into a hidden folder inside
it and moved in together once complete (:func:`terragp._outdir.staged_output_dir`; with
``force`` a previous prediction is removed only then), while a lock keeps a second command from
writing the same folder:

``prediction.csv``
    One row per command stamp: ``stamp_ns, t_s, x_m, y_m, theta_rad, cov_xx, cov_xy,
    cov_xtheta, cov_yy, cov_ytheta, cov_thetatheta, v_mps, omega_rps, v_var, omega_var,
    applied_terrain`` (velocity and terrain of the step that ends at this row, ``mixture``
    before the first classification; empty in row 0)
    and ``odom_x_m, odom_y_m, odom_theta_rad`` (the bag's odometry at the stamp; empty outside
    it or without odometry).
``prediction`` (``prediction.bag`` for ROS 1)
    :func:`terragp.io.write_path_bag`: a ``nav_msgs/Path`` on
    :data:`terragp.io.PREDICTED_PATH_TOPIC` and a ``geometry_msgs/PoseWithCovarianceStamped``
    per step on :data:`terragp.io.PREDICTED_POSE_TOPIC` (covariance of x, y, yaw).
``prediction.png`` (when a ``draw`` is given)
    Predicted path (UKF mean) with 2-sigma position ellipses, and the bag's odometry path if it
    has one.
"""

from __future__ import annotations

import csv
import os
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from terragp._geometry import quaternion_from_yaw, yaw_from_quaternion
from terragp.config import Config, as_config
from terragp.errors import InputError
from terragp.logs import DriveLog, PoseSeries
from terragp.motion.model_file import MotionModel, load_motion_model

__all__ = [
    "CSV_COLUMNS",
    "PREDICTION_OUTPUTS",
    "MotionPrediction",
    "predict_drive",
    "predict_motion_from_bag",
    "write_prediction_csv",
]

#: File names written into a prediction folder (the bag is ``prediction.bag`` for ROS 1).
PREDICTION_OUTPUTS = ("prediction.png", "prediction.csv", "prediction")
# what a previous prediction may have left in the folder: the existence check and what --force
# replaces
_PREVIOUS_PREDICTION = (*PREDICTION_OUTPUTS, "prediction.bag")
CSV_COLUMNS = ("stamp_ns", "t_s", "x_m", "y_m", "theta_rad", "cov_xx", "cov_xy", "cov_xtheta",
               "cov_yy", "cov_ytheta", "cov_thetatheta", "v_mps", "omega_rps", "v_var",
               "omega_var", "applied_terrain", "odom_x_m", "odom_y_m", "odom_theta_rad")


@dataclass(frozen=True)
class MotionPrediction:
    """An open-loop prediction of a drive from its ``K`` commands.

    Attributes
    ----------
    stamp_ns : ndarray of shape (K,) of int64
        Command stamps (repeated stamps dropped).
    mean : ndarray of shape (K, 3)
        Predicted ``x, y, theta`` (UKF mean) at each stamp.
    cov : ndarray of shape (K, 3, 3)
        Their covariances.
    v, omega, v_var, omega_var : ndarray of shape (K - 1,)
        Velocity of each step and its GP variance.
    applied : ndarray of shape (K - 1,) of str
        Terrain model applied in each step (``"mixture"``: the belief-weighted mixture of all
        terrain models, before the first classification).
    odom_xyt : ndarray of shape (K, 3) or None
        The drive's odometry ``x, y, theta`` at the stamps (NaN outside it); None without
        odometry.
    true_terrain : ndarray of shape (K - 1,) of str or None
        The drive's terrain label of each step, where it has one per command.
    terrains : tuple of str
        The model's terrains.
    frame_id : str
        Frame of the poses.
    n_classifications : int
        Vibration windows classified.
    n_out_of_range_steps : int
        Steps whose commands lay outside a model's training range.
    out_of_range_warning : bool
        Whether such a step was warned about.
    """

    stamp_ns: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    v_var: np.ndarray
    omega_var: np.ndarray
    applied: np.ndarray
    odom_xyt: np.ndarray | None
    true_terrain: np.ndarray | None
    terrains: tuple[str, ...]
    frame_id: str
    n_classifications: int
    n_out_of_range_steps: int
    out_of_range_warning: bool

    @property
    def n_steps(self) -> int:
        return int(self.stamp_ns.size - 1)

    @property
    def duration_s(self) -> float:
        return float((self.stamp_ns[-1] - self.stamp_ns[0]) * 1e-9)

    @property
    def final_position_std_m(self) -> float:
        """``sqrt(var x + var y)`` at the last stamp (m)."""
        return float(np.sqrt(max(np.trace(self.cov[-1, :2, :2]), 0.0)))


def _check_initial_terrain(model: MotionModel, terrain: str | None) -> None:
    if terrain is not None and terrain not in model.velocity:
        raise InputError(f"unknown terrain {terrain!r}; the model knows {sorted(model.velocity)}")


def predict_drive(log: DriveLog, model: MotionModel, *,
                  initial_terrain: str | None = None) -> MotionPrediction:
    """Predict a drive open loop from its commands, replaying its IMU as on the robot.

    Every full window of vertical acceleration faster than the model's ``tau`` is classified,
    the 2-step Bayes filter chooses the terrain, whose GP velocity model advances the UKF at each
    command. The prediction starts standing at the odometry's pose at the first command (the
    origin when the log has no odometry: ``log.meta["odometry"]`` false).

    Parameters
    ----------
    log : DriveLog
        Commands and IMU; odometry is optional (start pose and comparison only).
    model : MotionModel
    initial_terrain : str, optional
        Model applied before the first classification. Default: the mixture of the terrain
        models weighted by the Bayes filter's initial belief (the classifier's class prior),
        moment matched; those steps' ``applied`` label is ``"mixture"``.

    Raises
    ------
    InputError
        Fewer than 3 commands, an unknown ``initial_terrain``.
    """
    from terragp._threads import limit_blas_threads
    from terragp.motion.dataset import VelocityDataset
    from terragp.motion.pipeline import run_dynamic

    _check_initial_terrain(model, initial_terrain)
    has_odom = bool(log.meta.get("odometry", True))
    stamps = np.asarray(log.commands.stamp_ns, dtype=np.int64)
    if stamps.size < 3:
        raise InputError(f"{stamps.size} command(s); a prediction needs at least 3")
    if np.any(np.diff(stamps) <= 0):
        keep = np.concatenate([[True], np.diff(stamps) > 0])  # repeated stamps: keep the first
        stamps = stamps[keep]
        lx, az = log.commands.linear_x[keep], log.commands.angular_z[keep]
    else:
        lx, az = log.commands.linear_x, log.commands.angular_z
    half = 0.5 * model.track_width_m * np.asarray(az, dtype=float)
    left, right = (np.asarray(lx, dtype=float) - half)[:-1], (np.asarray(lx, dtype=float)
                                                              + half)[:-1]
    odom_xyt = None
    start = np.zeros(3)
    if has_odom:
        tp = np.asarray(log.pose.stamp_ns, dtype=np.int64)
        th = np.unwrap(yaw_from_quaternion(log.pose.orientation))
        tq = (stamps - tp[0]).astype(float)
        tf = (tp - tp[0]).astype(float)
        inside = (stamps >= tp[0]) & (stamps <= tp[-1])
        odom_xyt = np.column_stack([np.interp(tq, tf, log.pose.position[:, 0]),
                                    np.interp(tq, tf, log.pose.position[:, 1]),
                                    np.interp(tq, tf, th)])
        odom_xyt[~inside] = np.nan
        start = np.nan_to_num(odom_xyt[0]) if inside[0] else np.array(
            [log.pose.position[0, 0], log.pose.position[0, 1], th[0]])
    K = stamps.size
    unknown = np.full((K - 1, 2), np.nan)
    pose_xyt = np.vstack([start, np.full((K - 1, 3), np.nan)])
    ds = VelocityDataset(X=np.full((K - 1, 6), np.nan), Y=unknown, stamp_ns=stamps, left=left,
                         right=right, dt_s=np.diff(stamps) * 1e-9, pose_xyt=pose_xyt)
    with limit_blas_threads(1), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_dynamic(log, ds, model.classifier, model.velocity, tau_mps=model.tau_mps,
                          initial_terrain=initial_terrain)
    n_oor_warn = sum(1 for w in caught if "training range" in str(w.message))
    traj = res.trajectory
    true_terrain = None
    if log.terrain is not None and len(log.terrain) == len(log.commands.stamp_ns) == K:
        true_terrain = np.asarray(log.terrain).astype(str)[:-1]
    return MotionPrediction(
        stamp_ns=stamps, mean=np.asarray(traj.mean)[:, :3], cov=np.asarray(traj.cov)[:, :3, :3],
        v=np.asarray(traj.v), omega=np.asarray(traj.omega), v_var=np.asarray(traj.v_var),
        omega_var=np.asarray(traj.omega_var), applied=np.asarray(traj.applied).astype(str),
        odom_xyt=odom_xyt, true_terrain=true_terrain, terrains=tuple(model.terrains),
        frame_id=log.pose.frame_id if has_odom else "odom",
        n_classifications=int(res.class_stamp_ns.size),
        n_out_of_range_steps=int(traj.n_out_of_range), out_of_range_warning=bool(n_oor_warn))


def write_prediction_csv(path: str | Path, prediction: MotionPrediction) -> Path:
    """Write ``prediction.csv`` (columns :data:`CSV_COLUMNS`, layout in the module docstring),
    whole or not at all (:func:`terragp._outdir.atomic_write`; the existence check is the
    caller's)."""
    from terragp._outdir import atomic_write

    p = prediction
    stamps, mean, cov, odom_xyt = p.stamp_ns, p.mean, p.cov, p.odom_xyt
    t0 = int(stamps[0])
    with atomic_write(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for k in range(stamps.size):
            c = cov[k]
            step = ([repr(float(p.v[k - 1])), repr(float(p.omega[k - 1])),
                     repr(float(p.v_var[k - 1])), repr(float(p.omega_var[k - 1])),
                     str(p.applied[k - 1])] if k else ["", "", "", "", ""])
            odo = (["" if not np.isfinite(x) else repr(float(x)) for x in odom_xyt[k]]
                   if odom_xyt is not None else ["", "", ""])
            w.writerow([int(stamps[k]), repr((int(stamps[k]) - t0) * 1e-9),
                        *(repr(float(x)) for x in mean[k, :3]),
                        repr(float(c[0, 0])), repr(float(c[0, 1])), repr(float(c[0, 2])),
                        repr(float(c[1, 1])), repr(float(c[1, 2])), repr(float(c[2, 2])),
                        *step, *odo])
    return Path(path)


def predict_motion_from_bag(
        bag: str | Path, model: str | Path | MotionModel, out_dir: str | Path, *,
        config: Config | None = None, force: bool = False, initial_terrain: str | None = None,
        flavour: str = "mcap", draw: Callable[[Path, MotionPrediction], Any] | None = None,
        score: Callable[[MotionPrediction], Mapping[str, Any]] | None = None) -> dict:
    """Predict a bag's drive open loop from its commands (:func:`predict_drive`) and write it.

    Parameters
    ----------
    bag : str or Path
        A drive bag: commands (``topics.cmd``) and IMU (``topics.imu``); odometry
        (``topics.odometry``) is optional and only used for the start pose and the comparison.
    model : str, Path or MotionModel
        A model file of kind ``"motion"`` or a loaded model.
    out_dir : str or Path
        Folder for ``prediction.csv``, the bag ``prediction`` and (with ``draw``)
        ``prediction.png``.
    config : Config, optional
    force : bool
        Overwrite a previous prediction in ``out_dir``.
    initial_terrain : str, optional
        Model applied before the first classification. Default: the mixture of the terrain
        models weighted by the Bayes filter's initial belief (the classifier's class prior),
        moment matched; those steps' ``applied`` label is ``"mixture"``.
    flavour : {"mcap", "sqlite3", "ros1"}
        Of the path bag.
    draw : callable, optional
        ``draw(png_path, prediction)`` draws ``prediction.png``; without it no figure is made.
    score : callable, optional
        ``score(prediction)`` returns scores (e.g. errors against the odometry), added to the
        result.

    Returns
    -------
    dict
        ``png`` (with ``draw``), ``csv``, ``bag``, ``n_steps``, ``duration_s``,
        ``terrains_applied`` (steps per terrain), ``n_classifications``,
        ``final_position_std_m``, ``has_odometry``, ``n_out_of_range_steps``,
        ``out_of_range_warning``, ``read_s``, ``predict_s``, ``write_s``, and what ``score``
        returns.

    Raises
    ------
    OutputExistsError
        ``out_dir`` already holds a prediction (any of ``prediction.csv``, ``prediction.png``,
        the path bag) and ``force`` is false, or is not a folder (checked first).
    OutputLockedError
        Another process is writing ``out_dir``.
    ModelFileError
        ``model`` is not a motion model (e.g. a traversability model).
    LogReadError
        Missing or mistyped command or IMU topic, no commands, time going backwards.
    InputError
        Fewer than 3 commands, an unknown ``initial_terrain``.
    """
    from terragp._outdir import staged_output_dir
    from terragp.io import check_flavour, check_target, read_drive_log, write_path_bag

    cfg = as_config(config)
    png_name, csv_name, bag_name = PREDICTION_OUTPUTS
    bag_file = f"{bag_name}.bag" if flavour == "ros1" else bag_name
    out = Path(out_dir)
    check_flavour(out / bag_file, flavour)
    with staged_output_dir(out, _PREVIOUS_PREDICTION, force, what="a prediction") as stage:
        for name in _PREVIOUS_PREDICTION:  # even with force, a folder is replaced only if a bag
            if os.path.lexists(out / name):
                check_target(out / name, force)
        mm = model if isinstance(model, MotionModel) else load_motion_model(model)
        _check_initial_terrain(mm, initial_terrain)  # before the bag is read
        t0 = time.perf_counter()
        log = read_drive_log(bag, cfg, require_odometry=False)
        read_s = time.perf_counter() - t0
        n_cmd = int(np.asarray(log.commands.stamp_ns).size)
        if n_cmd < 3:
            raise InputError(f"{bag}: {n_cmd} command(s) on {cfg.topics.cmd}; a prediction "
                             "needs at least 3")
        t0 = time.perf_counter()
        pred = predict_drive(log, mm, initial_terrain=initial_terrain)
        predict_s = time.perf_counter() - t0

        # every output goes into the stage first: the folder gets all of them or none
        t0 = time.perf_counter()
        write_prediction_csv(stage / csv_name, pred)
        if draw is not None:
            draw(stage / png_name, pred)
        K = pred.stamp_ns.size
        poses = PoseSeries(pred.stamp_ns, np.column_stack([pred.mean[:, 0], pred.mean[:, 1],
                                                           np.zeros(K)]),
                           quaternion_from_yaw(pred.mean[:, 2]), frame_id=pred.frame_id)
        write_path_bag(stage / bag_file, poses, pred.cov, flavour=flavour, force=False)
    write_s = time.perf_counter() - t0
    png_path = out / png_name if draw is not None else None
    csv_path, bag_out = out / csv_name, out / bag_file

    result: dict[str, Any] = {} if png_path is None else {"png": str(png_path)}
    result.update({
        "csv": str(csv_path), "bag": str(bag_out),
        "n_steps": pred.n_steps, "duration_s": pred.duration_s,
        "terrains_applied": {str(t): int(np.sum(pred.applied == t))
                             for t in sorted(set(pred.applied))},
        "n_classifications": pred.n_classifications,
        "final_position_std_m": pred.final_position_std_m,
        "has_odometry": pred.odom_xyt is not None,
        "n_out_of_range_steps": pred.n_out_of_range_steps,
        "out_of_range_warning": pred.out_of_range_warning, "read_s": read_s,
        "predict_s": predict_s, "write_s": write_s})
    if score is not None:
        result.update(score(pred))
    return result
