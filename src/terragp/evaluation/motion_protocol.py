"""What seed 001's real-data protocols share, and the scores of a bag's prediction.

The protocols themselves: :mod:`terragp.evaluation.borealtc_protocol` (terrain classification
on BorealTC, split by run) and :mod:`terragp.evaluation.drive_protocol` (velocity models and
open-loop trajectories on the DRIVE Warthog runs).

* :func:`score_prediction`: a prediction of ``terragp motion predict`` against the bag's odometry
  and terrain labels (:func:`terragp.motion.prediction.predict_motion_from_bag` takes it as
  ``score``).

Each protocol writes ``report.md`` and ``metrics.json`` (:mod:`terragp.evaluation.motion_report`)
into an output folder and returns the metrics as a dict.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from terragp._threads import limit_blas_threads
from terragp.evaluation import regression as R
from terragp.motion.dataset import VelocityDataset
from terragp.motion.pipeline import Trajectory

if TYPE_CHECKING:
    from terragp.motion.prediction import MotionPrediction

__all__ = [
    "score_prediction",
    "single_blas_thread",
    "velocity_metrics",
]


def single_blas_thread(fn: Callable) -> Callable:
    """Run an experiment with one BLAS thread (see :func:`terragp._threads.limit_blas_threads`)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with limit_blas_threads(1):
            return fn(*args, **kwargs)

    return wrapper


def velocity_metrics(ds: VelocityDataset, traj: Trajectory, segment: int = 10) -> dict[str, float]:
    """MSE and SMSE of ``v`` and ``omega`` and the MSDE of ``segment`` positions of a predicted
    trajectory against a drive's targets and poses (seed 001, Table 1)."""
    return {
        "mse_v": R.mse(ds.Y[:, 0], traj.v),
        "smse_v": R.smse(ds.Y[:, 0], traj.v),
        "mse_omega": R.mse(ds.Y[:, 1], traj.omega),
        "smse_omega": R.smse(ds.Y[:, 1], traj.omega),
        "msde_10": R.msde(ds.pose_xyt, traj.mean[:, :3], segment),
    }

def score_prediction(prediction: MotionPrediction) -> dict[str, float]:
    """Scores of a bag's open-loop prediction against what the bag recorded.

    Returns
    -------
    dict
        With odometry: ``final_error_m`` and ``mean_error_m`` (position error at the last
        stamp and on average, over the stamps inside the odometry) and, when every stamp is
        inside it and there are more than 10, ``msde_10`` (m); with a terrain label per command:
        ``applied_model_accuracy``.
    """
    p = prediction
    result: dict[str, float] = {}
    if p.odom_xyt is not None:
        ok = np.all(np.isfinite(p.odom_xyt), axis=1)
        err = np.linalg.norm(p.mean[ok, :2] - p.odom_xyt[ok, :2], axis=1)
        if err.size:
            result["final_error_m"] = float(err[-1])
            result["mean_error_m"] = float(err.mean())
        if ok.all() and p.stamp_ns.size > 10:
            result["msde_10"] = R.msde(p.odom_xyt, p.mean[:, :3], 10)
    if p.true_terrain is not None:
        result["applied_model_accuracy"] = R.applied_model_accuracy(p.true_terrain, p.applied)
    return result
