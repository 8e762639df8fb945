"""Scoring traversability maps the way a planner uses them, in the map's own (odometry) frame.

A map (:func:`terragp.terrain.maps.traversability_map`) lives in ``odom``: every cloud is placed
by the drifting visual odometry. The simulator's ground truth lives in the world frame. To
compare them cell by cell the ground truth is brought into ``odom`` through the estimated
trajectory (:func:`cell_world_poses`):

* every cloud ``k`` was placed with the odometry pose ``(o_k, psi_k)`` at its stamp while the
  robot truly stood at ``(g_k, phi_k)`` (``DemonstrationLog.ground_truth``); a point the cloud
  put at ``q`` in ``odom`` truly lies at ``A_k(q) = R(phi_k - psi_k) (q - o_k) + g_k`` (planar;
  the gravity-aligned roll and pitch are the IMU's in both);
* a map cut by visit (:func:`terragp.terrain.maps.map_patches_by_visit`, the reproduction's
  default) places each cell with its visit cloud ``k``: ``A_k(cell centre)``, heading offset
  ``phi_k - psi_k`` (``cell_stamp_ns``);
* otherwise a map cell's world position is the mean of ``A_k(cell centre)`` over the clouds
  whose points fall in the cell, weighted by their number of points; its world heading is the
  map's heading plus the same weighted (circular) mean of ``phi_k - psi_k``;
* a cell without any point of its own (its patch is complete from the neighbouring points) takes
  the single rigid alignment of the odometry positions to the true ones (least squares,
  :func:`rigid_alignment_2d`).

:func:`ground_truth_map` evaluates the arena there (``frame="odom"``), or at the rigid alignment
only (``"rigid"``), or at the odometry coordinates taken as world ones (``"world"``, what the
reproduction did before). :func:`map_scores` gives a map's scores against it;
:func:`recommend_method` picks a method from the protocol's out-of-fold predictions on the
labelled patches alone (never the ground truth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.metrics import average_precision_score, roc_auc_score

from terragp.errors import InputError
from terragp.logs import DemonstrationLog
from terragp.terrain.classifiers import DEFAULT_ROBUST_EPSILON
from terragp.terrain.gravity import aligned_transforms, interpolate_poses

__all__ = [
    "FRAMES",
    "RECOMMEND_CRITERION",
    "CellFrame",
    "cell_world_poses",
    "ground_truth_map",
    "label_evidence",
    "map_scores",
    "recommend_method",
    "rigid_alignment_2d",
]

#: How :func:`ground_truth_map` places the map's cells in the world.
FRAMES = ("odom", "rigid", "world")
#: What :func:`recommend_method` minimises.
RECOMMEND_CRITERION = ("among the methods whose likelihood knows labels can be wrong (the "
                       "*_robust GPCs; all methods when none was run), the lowest pooled "
                       "out-of-fold log loss of the method's own probability of the label "
                       "(epsilon/2 + (1 - epsilon) p; p at the labelled heading, or at the "
                       "patch's worst heading of the map's when the protocol predicted them, "
                       "validation_headings > 1) against the demonstration labels; the ground "
                       "truth is never read")


def rigid_alignment_2d(src: np.ndarray, dst: np.ndarray,
                       weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """The rotation ``R`` and translation ``t`` minimising ``sum_i w_i ||R s_i + t - d_i||^2``.

    Kabsch / Umeyama (1991) without scale: with the weighted means ``mu_s``, ``mu_d`` and the
    cross-covariance ``H = sum_i w_i (s_i - mu_s)(d_i - mu_d)^T = U S V^T``,
    ``R = V diag(1, det(V U^T)) U^T`` and ``t = mu_d - R mu_s``.

    Parameters
    ----------
    src, dst : ndarray of shape (N, 2)
        Corresponding points (here: odometry and true positions at the same stamps).
    weights : ndarray of shape (N,), optional

    Returns
    -------
    R : ndarray of shape (2, 2)
    t : ndarray of shape (2,)
    yaw : float
        The rotation angle of ``R`` (rad).
    """
    s = np.asarray(src, dtype=float)[:, :2]
    d = np.asarray(dst, dtype=float)[:, :2]
    if s.shape != d.shape or s.shape[0] < 2:
        raise InputError(f"rigid alignment needs two (N >= 2, 2) arrays of the same shape, got "
                         f"{s.shape} and {d.shape}")
    w = np.ones(s.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    mu_s, mu_d = w @ s, w @ d
    H = ((s - mu_s) * w[:, None]).T @ (d - mu_d)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    t = mu_d - R @ mu_s
    return R, t, float(np.arctan2(R[1, 0], R[0, 0]))


@dataclass(frozen=True)
class CellFrame:
    """Where the cells of a map truly are.

    Attributes
    ----------
    x_m, y_m : ndarray of shape (nx, ny)
        World position of each cell centre.
    yaw_offset_rad : ndarray of shape (nx, ny)
        World heading minus ``odom`` heading at the cell.
    n_points : ndarray of shape (nx, ny), int
        Points in the cell whose clouds gave its transform (0: the rigid alignment).
    rigid : dict
        The rigid alignment (``yaw_rad``, ``t_m``, ``rms_m`` of the aligned trajectory).
    """

    x_m: np.ndarray
    y_m: np.ndarray
    yaw_offset_rad: np.ndarray
    n_points: np.ndarray
    rigid: dict


def _cloud_points(log: DemonstrationLog) -> tuple[list[np.ndarray], np.ndarray]:
    pts, stamps = [], []
    for fr in log.clouds:
        P = np.asarray(fr.points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3:
            continue
        P = P[np.all(np.isfinite(P), axis=1)]
        if P.shape[0]:
            pts.append(P)
            stamps.append(int(fr.stamp_ns))
    return pts, np.asarray(stamps, dtype=np.int64)


def cell_world_poses(log: DemonstrationLog, x_m: np.ndarray, y_m: np.ndarray,
                     resolution_m: float, cell_stamp_ns: np.ndarray | None = None) -> CellFrame:
    """The world position and heading offset of every cell of a map in ``odom``.

    See the module docstring for the transform. Needs ``log.ground_truth`` (simulated logs).

    Parameters
    ----------
    log : DemonstrationLog
    x_m, y_m : ndarray of shape (nx,), (ny,)
        Cell centres in ``odom`` (:class:`terragp.terrain.maps.TraversabilityMap`).
    resolution_m : float
        Cell size.
    cell_stamp_ns : ndarray of shape (nx * ny,), optional
        A map cut by visit (``MapPatches.cell_stamp_ns``): each cell with a stamp > 0 takes the
        transform ``A_k`` of that one stamp (the odometry that placed its patches), the others
        the weighted mean above.

    Returns
    -------
    CellFrame
    """
    if log.ground_truth is None:
        raise InputError("the log has no true poses (ground_truth); only a simulated log can "
                         "be scored against the simulator's ground truth")
    xs, ys = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
    nx, ny = xs.size, ys.size
    # the rigid alignment of the whole trajectory (odometry -> truth), the fallback
    gt_pos, _ = interpolate_poses(log.ground_truth, np.asarray(log.odometry.stamp_ns))
    R, t, yaw0 = rigid_alignment_2d(np.asarray(log.odometry.position)[:, :2], gt_pos[:, :2])
    od = np.asarray(log.odometry.position)[:, :2]
    rms = float(np.sqrt(np.mean(np.sum((od @ R.T + t - gt_pos[:, :2]) ** 2, axis=1))))
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    q = np.stack([X.ravel(), Y.ravel()], axis=1)
    W = np.zeros(nx * ny)
    SX, SY, SC, SS = (np.zeros(nx * ny) for _ in range(4))
    pts, stamps = _cloud_points(log)
    if pts and nx and ny:
        T = aligned_transforms(log.odometry, log.imu, stamps) @ np.asarray(log.camera_extrinsic)
        o_pos, o_yaw = interpolate_poses(log.odometry, stamps)
        g_pos, g_yaw = interpolate_poses(log.ground_truth, stamps)
        ox, oy = xs[0] - 0.5 * resolution_m, ys[0] - 0.5 * resolution_m
        for k, (P, Tk) in enumerate(zip(pts, T, strict=True)):
            xy = P @ Tk[:2, :3].T + Tk[:2, 3]
            ix = np.floor((xy[:, 0] - ox) / resolution_m).astype(np.int64)
            iy = np.floor((xy[:, 1] - oy) / resolution_m).astype(np.int64)
            ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
            if not ok.any():
                continue
            cid, n = np.unique(ix[ok] * ny + iy[ok], return_counts=True)
            d = g_yaw[k] - o_yaw[k]
            c, s = np.cos(d), np.sin(d)
            rel = q[cid] - o_pos[k, :2]
            # A_k(q) = R(phi_k - psi_k) (q - o_k) + g_k
            SX[cid] += n * (c * rel[:, 0] - s * rel[:, 1] + g_pos[k, 0])
            SY[cid] += n * (s * rel[:, 0] + c * rel[:, 1] + g_pos[k, 1])
            SC[cid] += n * c
            SS[cid] += n * s
            W[cid] += n
    has = W > 0
    rig = q @ R.T + t
    wx = np.where(has, SX / np.maximum(W, 1), rig[:, 0])
    wy = np.where(has, SY / np.maximum(W, 1), rig[:, 1])
    wyaw = np.where(has, np.arctan2(SS, SC), yaw0)
    if cell_stamp_ns is not None:
        cs = np.asarray(cell_stamp_ns, dtype=np.int64).ravel()
        if cs.size != nx * ny:
            raise InputError(f"cell_stamp_ns has {cs.size} entries for a map of {nx} x {ny} "
                             f"cells")
        own = cs > 0
        if own.any():
            o_p, o_y = interpolate_poses(log.odometry, cs[own])
            g_p, g_y = interpolate_poses(log.ground_truth, cs[own])
            d = g_y - o_y
            c, s_ = np.cos(d), np.sin(d)
            rel = q[own] - o_p[:, :2]
            wx[own] = c * rel[:, 0] - s_ * rel[:, 1] + g_p[:, 0]  # A_k(q), one visit's k
            wy[own] = s_ * rel[:, 0] + c * rel[:, 1] + g_p[:, 1]
            wyaw[own] = np.arctan2(np.sin(d), np.cos(d))
    return CellFrame(wx.reshape(nx, ny), wy.reshape(nx, ny), wyaw.reshape(nx, ny),
                     W.astype(np.int64).reshape(nx, ny),
                     {"yaw_rad": yaw0, "t_m": [float(t[0]), float(t[1])], "rms_m": rms})


def ground_truth_map(arena, log: DemonstrationLog, x_m: np.ndarray, y_m: np.ndarray,
                     resolution_m: float, heading_rad: float = 0.0,
                     frame: str = "odom", headings_rad: np.ndarray | None = None,
                     cell_stamp_ns: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """The simulator's ground truth (1 = untraversable) of every cell of a map in ``odom``.

    With ``headings_rad`` (a map drawn at several headings, whose ``probability`` is the worst
    heading) a cell is untraversable when it is so at any of them, the same rule as the map's.

    Parameters
    ----------
    arena : terragp.sim.Arena
        Anything with ``assess(x, y, yaw).traversable``.
    log : DemonstrationLog
        The demonstration the map was drawn from (clouds, odometry, true poses).
    x_m, y_m : ndarray
        Cell centres in ``odom``.
    resolution_m : float
    heading_rad : float
        The map's heading in ``odom``.
    frame : {"odom", "rigid", "world"}
        ``"odom"``: each cell through the transforms of the clouds that saw it (module
        docstring); ``"rigid"``: the single least-squares alignment of the trajectory;
        ``"world"``: the ``odom`` coordinates taken as world ones (no correction).
    headings_rad : ndarray of shape (K,), optional
        All headings of the map in ``odom`` (``TraversabilityMap.headings_rad``); overrides
        ``heading_rad``.
    cell_stamp_ns : ndarray of shape (nx * ny,), optional
        A map cut by visit: each cell through the odometry of its own visit
        (:func:`cell_world_poses`; ``frame="odom"`` only).

    Returns
    -------
    gt : ndarray of shape (nx, ny), bool
    info : dict
        ``frame``, the cell shift from ``odom`` (median and max, m), the share of cells placed
        by their own clouds and the rigid alignment.
    """
    if frame not in FRAMES:
        raise InputError(f"unknown frame {frame!r}; expected one of {', '.join(FRAMES)}")
    X, Y = np.meshgrid(np.asarray(x_m, float), np.asarray(y_m, float), indexing="ij")
    info: dict = {"frame": frame}
    if frame == "world" or X.size == 0:
        wx, wy, wyaw = X, Y, np.full(X.shape, float(heading_rad))
    else:
        cf = cell_world_poses(log, x_m, y_m, resolution_m, cell_stamp_ns)
        info["rigid"] = cf.rigid
        if frame == "rigid":
            R = np.array([[np.cos(cf.rigid["yaw_rad"]), -np.sin(cf.rigid["yaw_rad"])],
                          [np.sin(cf.rigid["yaw_rad"]), np.cos(cf.rigid["yaw_rad"])]])
            xy = np.stack([X.ravel(), Y.ravel()], 1) @ R.T + np.asarray(cf.rigid["t_m"])
            wx, wy = xy[:, 0].reshape(X.shape), xy[:, 1].reshape(X.shape)
            wyaw = np.full(X.shape, heading_rad + cf.rigid["yaw_rad"])
        else:
            wx, wy, wyaw = cf.x_m, cf.y_m, heading_rad + cf.yaw_offset_rad
            info["share_cells_own_clouds"] = float(np.mean(cf.n_points > 0))
        shift = np.hypot(wx - X, wy - Y)
        info["shift_median_m"] = float(np.median(shift))
        info["shift_max_m"] = float(np.max(shift))
    offsets = (np.zeros(1) if headings_rad is None
               else np.asarray(headings_rad, dtype=float).ravel() - float(heading_rad))
    gt = np.zeros(X.size, dtype=bool)
    for d in offsets:  # untraversable at any of the map's headings: the worst-heading rule
        gt |= ~np.asarray(arena.assess(wx.ravel(), wy.ravel(), (wyaw + d).ravel()).traversable,
                          dtype=bool)
    info["n_headings"] = int(offsets.size)
    return gt.reshape(X.shape), info


def map_scores(probability: np.ndarray, gt_untraversable: np.ndarray) -> dict:
    """A map's scores against the ground truth of its cells (cells with a prediction).

    Returns
    -------
    dict
        ``roc_auc_vs_ground_truth``, ``average_precision_vs_ground_truth``,
        ``brier_vs_ground_truth`` (mean of ``(p - gt)^2``),
        ``median_p_untraversable_at_untraversable`` / ``_at_traversable``, ``coverage`` (share of
        all cells with a prediction), ``n_cells``, ``n_cells_untraversable``; the ROC AUC and AP
        are NaN when the scored cells hold one class only.
    """
    p = np.asarray(probability, dtype=float).ravel()
    g = np.asarray(gt_untraversable, dtype=bool).ravel()
    if p.shape != g.shape:
        raise InputError(f"map {p.shape} and ground truth {g.shape} differ in shape")
    ok = np.isfinite(p)
    p, g = p[ok], g[ok]
    two = p.size > 0 and 0 < g.sum() < g.size
    nan = float("nan")
    return {
        "roc_auc_vs_ground_truth": float(roc_auc_score(g, p)) if two else nan,
        "average_precision_vs_ground_truth": float(average_precision_score(g, p)) if two else nan,
        "brier_vs_ground_truth": float(np.mean((p - g) ** 2)) if p.size else nan,
        "median_p_untraversable_at_untraversable": float(np.median(p[g])) if g.any() else nan,
        "median_p_untraversable_at_traversable": float(np.median(p[~g])) if (~g).any() else nan,
        "coverage": float(ok.mean()) if ok.size else 0.0,
        "n_cells": int(ok.sum()),
        "n_cells_untraversable": int(g.sum()),
    }


def _binary_log_loss(y: np.ndarray, p: np.ndarray, eps: float = 1e-6) -> float:
    """``-1/N sum_n [y_n log p_n + (1 - y_n) log(1 - p_n)]``, p clipped to ``[eps, 1 - eps]``
    (a heuristic's hard 0 or 1 would otherwise make one wrong patch infinite)."""
    p = np.clip(np.asarray(p, dtype=float), eps, 1.0 - eps)
    y = np.asarray(y, dtype=float)
    return float(-np.mean(y * np.log(p) + (1.0 - y) * np.log1p(-p)))


def recommend_method(per_method: dict, epsilon: dict[str, float] | None = None
                     ) -> tuple[str, dict]:
    """The method to draw the map with, chosen on the protocol's out-of-fold predictions.

    Only a method whose likelihood knows that labels can be wrong (the ``*_robust`` GPCs, an
    epsilon-contaminated logistic) outputs a probability of the *terrain*; every other method is
    fitted to the demonstration's labels and outputs a probability of the *label*, and about
    half of the untraversable labels (the poses ahead of a button press) are traversable
    terrain. A planner needs the first. So the candidates are the noise-aware methods that were
    run (all methods when none was), and the recommended one has the lowest pooled out-of-fold
    log loss of its own probability of the label: ``q = epsilon / 2 + (1 - epsilon) p`` for a
    noise-aware method (``epsilon`` its label-noise share), ``q = p`` otherwise. The ground truth
    is never read.

    The map shows each cell's *worst* heading, so when the protocol also predicted every test
    patch turned to the map's headings (``p_headings``), ``p`` is that worst heading's
    probability, as the map would show the patch. This judges a method as the map uses it: a
    method whose prediction swings with the heading inflates the worst one, and the map shows
    every such swing as a hazard. It assumes what the map's ground truth assumes of a driven
    pose: terrain driven over is safe at every heading (a pose ahead of a press is untraversable
    at its own heading, so at its worst one too). ``validation_label_log_loss_own_heading`` is
    the criterion at the labelled heading alone.

    Parameters
    ----------
    per_method : dict
        :func:`terragp.evaluation.traversability_protocol.cross_validate`'s ``per_method``:
        each method's pooled test-fold labels ``y`` and predictions ``p`` (demonstration labels
        only), and optionally ``p_headings`` (K, N), the same patches at K headings (NaN where
        a turned patch is incomplete; those headings are left out of the worst).
    epsilon : dict, optional
        ``method -> epsilon`` of the noise-aware methods (default
        :data:`terragp.terrain.classifiers.DEFAULT_ROBUST_EPSILON` for every ``*_robust``).

    Returns
    -------
    method : str
    scores : dict
        ``method -> {"validation_log_loss", "validation_label_log_loss", "validation_roc_auc",
        "candidate", "worst_heading"}`` (pooled test folds; ``validation_label_log_loss`` is the
        criterion, of the worst heading when ``worst_heading``; then also
        ``validation_label_log_loss_own_heading``).
    """
    if not per_method:
        raise InputError("no method to recommend from")
    eps = {m: float((epsilon or {}).get(m, DEFAULT_ROBUST_EPSILON))
           for m in per_method if m.endswith("_robust")}
    candidates = set(eps) or set(per_method)
    scores = {}
    for m, r in per_method.items():
        y, p = np.asarray(r["y"]), np.asarray(r["p"], dtype=float)
        auc = float(roc_auc_score(y, p)) if 0 < y.sum() < y.size else float("nan")

        def label_q(p: np.ndarray, m: str = m) -> np.ndarray:
            return eps[m] / 2.0 + (1.0 - eps[m]) * p if m in eps else p

        s = {"validation_log_loss": _binary_log_loss(y, p),
             "validation_label_log_loss": _binary_log_loss(y, label_q(p)),
             "validation_roc_auc": auc, "candidate": m in candidates, "worst_heading": False}
        ph = r.get("p_headings")
        if ph is not None:
            ph = np.asarray(ph, dtype=float)
            if ph.ndim != 2 or ph.shape[1] != p.size:
                raise InputError(f"{m}: p_headings has shape {ph.shape}; expected (K, {p.size})")
            worst = np.fmax(p, np.nanmax(np.where(np.isfinite(ph), ph, -np.inf), axis=0))
            s["validation_label_log_loss_own_heading"] = s["validation_label_log_loss"]
            s["validation_label_log_loss"] = _binary_log_loss(y, label_q(worst))
            s["worst_heading"] = True
        scores[m] = s
    best = min(candidates, key=lambda m: (scores[m]["validation_label_log_loss"], m))
    return best, scores


def label_evidence(patch_xy: np.ndarray, labels: np.ndarray, gt_patch: np.ndarray,
                   x_m: np.ndarray, y_m: np.ndarray, probability: np.ndarray,
                   gt_untraversable: np.ndarray, radius_m: float = 0.5) -> dict:
    """What the labelled patches near the truly untraversable cells of a map say.

    A diagnosis of why hazards come out near 0.5: for the cells the ground truth calls
    untraversable, the share that has a labelled patch within ``radius_m``, the share of those
    patches labelled untraversable, and the map's median p with and without nearby labels; for
    the labelled patches that are truly untraversable, the share labelled so.

    Parameters
    ----------
    patch_xy : ndarray of shape (N, 2)
        Labelled patch centres in ``odom``.
    labels : ndarray of shape (N,)
        Demonstration labels (1 = untraversable).
    gt_patch : ndarray of shape (N,)
        The ground truth of the patches (1/0; -1 unknown).
    x_m, y_m, probability, gt_untraversable
        The map and its ground truth.
    radius_m : float

    Returns
    -------
    dict
    """
    from scipy.spatial import cKDTree

    X, Y = np.meshgrid(np.asarray(x_m, float), np.asarray(y_m, float), indexing="ij")
    p = np.asarray(probability, dtype=float).ravel()
    g = np.asarray(gt_untraversable, dtype=bool).ravel() & np.isfinite(p)
    lab = np.asarray(labels).astype(bool)
    gtp = np.asarray(gt_patch)
    nan = float("nan")
    out: dict = {"radius_m": float(radius_m)}
    known = gtp >= 0
    tu = known & (gtp == 1)
    out["truly_untraversable_patches"] = int(tu.sum())
    out["share_of_them_labelled_untraversable"] = float(lab[tu].mean()) if tu.any() else nan
    out["share_of_untraversable_labels_truly_so"] = (
        float(gtp[lab & known].mean()) if (lab & known).any() else nan)
    if not g.any() or patch_xy.shape[0] == 0:
        return out
    tree = cKDTree(np.asarray(patch_xy, dtype=float)[:, :2])
    cells = np.stack([X.ravel()[g], Y.ravel()[g]], axis=1)
    near = tree.query_ball_point(cells, r=radius_m)
    has = np.array([len(n) > 0 for n in near])
    frac = np.array([lab[n].mean() for n in near if n])
    pg = p[g]
    out["share_hazard_cells_with_labels_nearby"] = float(has.mean())
    out["label_untraversable_share_near_hazard_cells"] = float(frac.mean()) if frac.size else nan
    out["median_p_hazard_cells_with_labels"] = float(np.median(pg[has])) if has.any() else nan
    out["median_p_hazard_cells_without_labels"] = (float(np.median(pg[~has])) if (~has).any()
                                                   else nan)
    return out
