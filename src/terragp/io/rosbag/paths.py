"""Predicted trajectories as bags: one ``nav_msgs/Path`` and, with covariances, a
``geometry_msgs/PoseWithCovarianceStamped`` per pose (RViz draws both)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terragp.io.rosbag.messages import header_msg, path_msg, pose_msg
from terragp.io.rosbag.topics import PREDICTED_PATH_TOPIC, PREDICTED_POSE_TOPIC
from terragp.io.rosbag.typestore import grid_map_typestore
from terragp.io.rosbag.writer import BagWriter
from terragp.logs import PoseSeries

__all__ = ["covariance_6x6", "write_path_bag"]


def covariance_6x6(cov: np.ndarray) -> np.ndarray:
    """ROS pose covariance (x, y, z, roll, pitch, yaw) from (2, 2) xy, (3, 3) x-y-yaw or (6, 6)."""
    c = np.asarray(cov, dtype=float)
    out = np.zeros((6, 6))
    if c.shape == (6, 6):
        return c.copy()
    idx = {(2, 2): [0, 1], (3, 3): [0, 1, 5]}.get(c.shape)
    if idx is None:  # pragma: no cover - checked by the caller
        raise ValueError(f"covariance must be 2x2, 3x3 or 6x6, got {c.shape}")
    out[np.ix_(idx, idx)] = c
    return out


def write_path_bag(path: str | Path, poses: PoseSeries, covariances: np.ndarray | None = None, *,
                   flavour: str = "mcap", force: bool = False,
                   path_topic: str = PREDICTED_PATH_TOPIC,
                   pose_topic: str = PREDICTED_POSE_TOPIC) -> Path:
    """Write a (predicted) trajectory as one ``nav_msgs/Path`` and, with ``covariances``, a
    ``geometry_msgs/PoseWithCovarianceStamped`` per pose.

    Parameters
    ----------
    poses : PoseSeries
        The trajectory (T poses in ``poses.frame_id``, usually ``odom``).
    covariances : ndarray of shape (T, 3, 3), (T, 2, 2) or (T, 6, 6), optional
        Per-pose covariance of (x, y, yaw), of (x, y), or the full ROS 6x6 in the order
        (x, y, z, roll, pitch, yaw); m^2 and rad^2.

    The Path message is stamped at the first pose and offered latched; the per-pose messages at
    each pose's stamp.

    Raises
    ------
    OutputExistsError, ValueError
    """
    stamps = np.asarray(poses.stamp_ns, dtype=np.int64)
    if stamps.size == 0:
        raise ValueError("poses is empty: nothing to write")
    if covariances is not None:
        cov = np.asarray(covariances, dtype=float)
        if cov.ndim != 3 or cov.shape[0] != stamps.size or cov.shape[1:] not in ((2, 2), (3, 3),
                                                                                 (6, 6)):
            raise ValueError(
                f"covariances must have shape (T, 3, 3), (T, 2, 2) or (T, 6, 6) with T = "
                f"{stamps.size} poses, got {cov.shape}"
            )
    w = BagWriter(path, flavour, force, grid_map_typestore(flavour))
    ts = w.ts
    t = ts.types
    w.topic(path_topic, "nav_msgs/msg/Path", latched=True)
    w.add(path_topic, int(stamps[0]), path_msg(ts, poses, int(stamps[0])))
    if covariances is not None:
        w.topic(pose_topic, "geometry_msgs/msg/PoseWithCovarianceStamped")
        for i, s in enumerate(stamps):
            w.add(pose_topic, int(s), t["geometry_msgs/msg/PoseWithCovarianceStamped"](
                header=header_msg(ts, int(s), poses.frame_id, i),
                pose=t["geometry_msgs/msg/PoseWithCovariance"](
                    pose=pose_msg(ts, poses.position[i], poses.orientation[i]),
                    covariance=covariance_6x6(cov[i]).reshape(-1))))
    w.custom["terragp.kind"] = "predicted_path"
    return w.close()
