"""Labels from a human demonstration (seed 000, Sec. III-B, Fig. 5).

"Any terrain that the operator drives over is considered traversable"; when the operator presses
the button, "several robot poses are added at regular intervals in front of the robot ... and
labelled as unsafe". Driven poses are taken every ``pose_spacing_m`` of travel along the
(estimated) odometry path; each press adds ``ahead_count`` poses from ``ahead_start_m`` ahead of
the robot, ``ahead_spacing_m`` apart, at the robot's height and heading (the operator cannot tell
the robot how far away the obstacle is, nor its shape).

Without a joystick there are no presses; :func:`weak_untraversable` then names the weak
labels a drive can still give (:data:`WEAK_LABEL_SOURCE`): patches away from the driven path
whose GESTALT statistics exceed the heuristic's thresholds by a wide margin. They are weak
(a heuristic's guess, not an operator's), so the model's provenance and a warning say so.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from terragp.config import LabelConfig
from terragp.errors import InputError
from terragp.logs import PoseSeries
from terragp.terrain.gravity import interpolate_poses

__all__ = ["BUTTON", "DRIVEN", "WEAK", "WEAK_LABEL_SOURCE", "WEAK_MARGIN", "LabelConfig",
           "LabelledPoses", "label_demonstration", "weak_untraversable"]

DRIVEN = 0
BUTTON = 1
#: ``source`` of a weakly labelled (heuristic) untraversable patch.
WEAK = 2
#: The weak-label source named in a model's provenance when the bag has no joystick.
WEAK_LABEL_SOURCE = "gestalt_conservative"
#: A weak untraversable patch exceeds a GESTALT threshold (slope 20 deg, roughness 0.05 m,
#: step 0.25 m: :class:`terragp.terrain.classifiers.HeuristicGestalt`'s defaults) by this
#: factor: slope >= 30 deg, roughness >= 7.5 cm or step >= 37.5 cm (conservative: patches
#: near the thresholds get no label at all).
WEAK_MARGIN = 1.5


@dataclass(frozen=True)
class LabelledPoses:
    """Poses to build patches at, with their labels.

    Attributes
    ----------
    stamp_ns : ndarray of shape (P,), int64
        Time after which the patch may be built (a driven pose's time; a press's time).
    position : ndarray of shape (P, 3)
        ``base_link`` position in ``odom`` (estimated).
    yaw : ndarray of shape (P,)
    untraversable : ndarray of shape (P,), bool
    source : ndarray of shape (P,), int8
        ``DRIVEN`` (0) or ``BUTTON`` (1).
    press_index : ndarray of shape (P,), int
        Index of the press in the log's button stamps, -1 for driven poses.
    ahead_m : ndarray of shape (P,)
        Distance ahead of the press pose (0 for driven poses).
    skipped_presses : list of dict
        Presses that gave no poses, each ``{"index", "stamp_ns", "reason"}``.
    """

    stamp_ns: np.ndarray
    position: np.ndarray
    yaw: np.ndarray
    untraversable: np.ndarray
    source: np.ndarray
    press_index: np.ndarray
    ahead_m: np.ndarray
    skipped_presses: list = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.stamp_ns.size)


def _check_odometry(odometry: PoseSeries) -> None:
    t = np.asarray(odometry.stamp_ns)
    if t.ndim != 1 or t.size < 2:
        raise InputError(f"the odometry needs at least 2 poses, got {t.size}; is the odometry "
                         "topic right?")
    if np.any(np.diff(t) <= 0):
        raise InputError("odometry stamps must be strictly increasing; sort the log by time")
    p = np.asarray(odometry.position, dtype=float)
    if p.shape != (t.size, 3) or not np.all(np.isfinite(p)):
        raise InputError(f"odometry positions must be finite, shape ({t.size}, 3); got {p.shape} "
                         "with non-finite values" if p.shape == (t.size, 3) else
                         f"odometry positions must have shape ({t.size}, 3), got {p.shape}")


def label_demonstration(odometry: PoseSeries, button_stamps_ns: np.ndarray,
                        config: LabelConfig | None = None) -> LabelledPoses:
    """Labelled poses of a demonstration: driven poses traversable, poses ahead of presses not.

    Parameters
    ----------
    odometry : PoseSeries
        Estimated poses of ``base_link`` in ``odom`` (seed 000 labels with the VO poses).
    button_stamps_ns : ndarray of shape (K,)
        Rising edges of the "untraversable" button.
    config : LabelConfig, optional

    Returns
    -------
    LabelledPoses
        Presses before the first or after the last odometry pose, or with ``ahead_count = 0``,
        give no poses and are listed in ``skipped_presses`` (never an exception).
    """
    cfg = config or LabelConfig()
    _check_odometry(odometry)
    t = np.asarray(odometry.stamp_ns, dtype=np.int64)
    pos = np.asarray(odometry.position, dtype=float)
    _, yaw_all = interpolate_poses(odometry, t)
    # driven poses: one per pose_spacing_m of travel along the estimated path
    step = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(step)])
    _, idx = np.unique(np.floor(cum / cfg.pose_spacing_m), return_index=True)
    stamps = [t[idx]]
    positions = [pos[idx]]
    yaws = [yaw_all[idx]]
    unt = [np.zeros(idx.size, dtype=bool)]
    src = [np.full(idx.size, DRIVEN, dtype=np.int8)]
    pidx = [np.full(idx.size, -1, dtype=np.int64)]
    ahead_all: list[np.ndarray] = [np.zeros(idx.size)]
    skipped: list[dict] = []
    presses = np.asarray(button_stamps_ns, dtype=np.int64).ravel()
    gap = int(cfg.max_press_gap_s * 1e9)
    d = cfg.ahead_start_m + cfg.ahead_spacing_m * np.arange(cfg.ahead_count)
    for k, ts in enumerate(presses):
        if ts < t[0] - gap:
            skipped.append({"index": k, "stamp_ns": int(ts),
                            "reason": "press before the first odometry pose (log start)"})
            continue
        if ts > t[-1] + gap:
            skipped.append({"index": k, "stamp_ns": int(ts),
                            "reason": "press after the last odometry pose"})
            continue
        if d.size == 0:
            skipped.append({"index": k, "stamp_ns": int(ts),
                            "reason": "no poses ahead (ahead_count = 0)"})
            continue
        p0, y0 = interpolate_poses(odometry, np.array([ts]))
        c, s = np.cos(y0[0]), np.sin(y0[0])
        p = np.repeat(p0, d.size, axis=0)
        p[:, 0] += d * c
        p[:, 1] += d * s
        stamps.append(np.full(d.size, ts, dtype=np.int64))
        positions.append(p)
        yaws.append(np.full(d.size, y0[0]))
        unt.append(np.ones(d.size, dtype=bool))
        src.append(np.full(d.size, BUTTON, dtype=np.int8))
        pidx.append(np.full(d.size, k, dtype=np.int64))
        ahead_all.append(d.copy())
    st = np.concatenate(stamps)
    order = np.argsort(st, kind="stable")
    return LabelledPoses(
        st[order], np.concatenate(positions)[order], np.concatenate(yaws)[order],
        np.concatenate(unt)[order], np.concatenate(src)[order], np.concatenate(pidx)[order],
        np.concatenate(ahead_all)[order], skipped,
    )


def weak_untraversable(gestalt: np.ndarray, centre_xy: np.ndarray, driven_xy: np.ndarray,
                       clearance_m: float) -> np.ndarray:
    """Which candidate patches are weakly labelled untraversable (:data:`WEAK_LABEL_SOURCE`).

    A patch qualifies when one of its GESTALT statistics (slope, roughness, step) is at least
    :data:`WEAK_MARGIN` times the heuristic's default threshold, and its centre is farther than
    ``clearance_m`` from every driven pose (terrain the robot drove over is traversable by
    definition, seed 000).

    Parameters
    ----------
    gestalt : ndarray of shape (N, 3)
        :func:`terragp.terrain.gestalt.gestalt_features` of the candidate patches.
    centre_xy : ndarray of shape (N, 2)
        Patch centres.
    driven_xy : ndarray of shape (P, 2)
        Driven poses.
    clearance_m : float

    Returns
    -------
    ndarray of shape (N,), bool
    """
    from scipy.spatial import cKDTree

    from terragp.terrain.classifiers import HeuristicGestalt

    G = np.asarray(gestalt, dtype=float)
    if G.ndim != 2 or G.shape[1] != 3:
        raise InputError(f"gestalt must be (N, 3), got {G.shape}")
    score = G / HeuristicGestalt().thresholds()
    steep = np.max(score, axis=1) >= WEAK_MARGIN
    D = np.asarray(driven_xy, dtype=float).reshape(-1, 2)
    if D.shape[0] == 0 or G.shape[0] == 0:
        return steep
    dist, _ = cKDTree(D).query(np.asarray(centre_xy, dtype=float).reshape(-1, 2))
    return steep & (dist > clearance_m)
