"""Robot-centred cell-height patches and the labelled patch set of a demonstration (seed 000).

Sec. III-A: "our representation bins a pointcloud acquired by the robot's sensors into a grid of
cells centred at the robot ... we compute the median height of each cell and concatenate all of
the cell heights into a vector (e.g., 25 cell heights)"; Sec. IV: "5 x 5 grid of cells (each with
a sidelength of 0.25 metres) ... Only patches whose pointcloud density was above a specific
threshold were used". Patches are aligned with the robot's heading, heights are relative to the
robot's ground level (so flat ground is near the origin), and a patch is kept only if every cell
holds at least ``min_points_per_cell`` points.

:func:`build_patch_set` runs the whole terrain-modelling and labelling chain on a
:class:`terragp.logs.DemonstrationLog` as a stream, frame by frame, as it would run on the robot:
gravity-align each cloud (IMU roll and pitch), place it by the odometry, keep the last
``history_frames`` clouds, and build the patch of every labelled pose from the clouds taken before
it (the terrain under the robot was imaged on the way there, Fig. 4).
"""

from __future__ import annotations

import json
import time
import warnings
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from terragp._outdir import atomic_write, check_output_file
from terragp._progress import progress
from terragp.config import PatchConfig
from terragp.errors import InputError
from terragp.logs import DemonstrationLog
from terragp.terrain.gestalt import gestalt_features
from terragp.terrain.gravity import aligned_transforms, interpolate_poses
from terragp.terrain.labels import BUTTON, LabelConfig, LabelledPoses, label_demonstration

__all__ = [
    "GroundTruth",
    "PatchConfig",
    "PatchSet",
    "build_patch_set",
    "extract_patches",
    "extract_patches_at_headings",
    "global_points",
    "placed_clouds",
    "half_turn",
]


def _check_points(points: np.ndarray, what: str = "points") -> np.ndarray:
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"{what} must have shape (N, 3), got {P.shape}")
    return P[np.all(np.isfinite(P), axis=1)]


def extract_patches(points: np.ndarray, position: np.ndarray, yaw: np.ndarray,
                    config: PatchConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cell-height patches of robot poses in a gravity-aligned cloud.

    Parameters
    ----------
    points : ndarray of shape (M, 3)
        Gravity-aligned points in the poses' frame (non-finite rows are ignored).
    position : ndarray of shape (P, 3)
        Pose positions; heights are relative to ``z - config.ground_offset_m``.
    yaw : ndarray of shape (P,)
        Headings: cell rows run along the heading (rear to front), columns from right to left.
    config : PatchConfig, optional

    Returns
    -------
    heights : ndarray of shape (P, n*n)
        Median height of each cell relative to the robot (see ``PatchConfig.height_reference``);
        NaN where a cell holds fewer than ``min_points_per_cell`` points.
    counts : ndarray of shape (P, n*n), int
        Points per cell.

    Raises
    ------
    InputError
        If ``points`` is empty or all non-finite, or shapes disagree.
    """
    pos = np.atleast_2d(np.asarray(position, dtype=float))
    yw = np.atleast_1d(np.asarray(yaw, dtype=float))
    if pos.shape[1] != 3 or yw.shape != (pos.shape[0],):
        raise InputError(f"position must be (P, 3) and yaw (P,), got {pos.shape} and {yw.shape}")
    h, c = _extract(points, pos, yw[:, None], config or PatchConfig())
    return h[:, 0], c[:, 0]


def half_turn(heights: np.ndarray) -> np.ndarray:
    """Cell-height patches (N, n*n) seen by the robot turned by pi: cell ``(i, j)`` becomes
    ``(n-1-i, n-1-j)``, i.e. the flattened patch reversed (:func:`extract_patches` at
    ``yaw + pi``, up to points on cell borders)."""
    H = np.asarray(heights, dtype=float)
    if H.ndim != 2:
        raise InputError(f"heights must be (N, n*n), got shape {H.shape}")
    return H[:, ::-1].copy()


def extract_patches_at_headings(points: np.ndarray, position: np.ndarray,
                                headings_rad: np.ndarray, config: PatchConfig | None = None,
                                batched: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """:func:`extract_patches` of every pose at each of ``K`` headings, the points near a pose
    found once for all its headings (the map's every-heading patches).

    Parameters
    ----------
    points : ndarray of shape (M, 3)
    position : ndarray of shape (P, 3)
    headings_rad : ndarray of shape (K,)
        The same headings for every pose.
    config : PatchConfig, optional
    batched : bool
        Cut all poses and headings in one vectorised pass (:func:`_extract_batched`; about
        1.7x faster for many poses): the same points in the same cells and the same medians,
        up to heights within a cell closer than about ``1e-15`` of the patch's height span
        (tested within ``1e-12``).

    Returns
    -------
    heights, counts : ndarray of shape (K, P, n*n)
        ``heights[k]`` is ``extract_patches(points, position, full(P, headings_rad[k]))[0]``.
    """
    pos = np.atleast_2d(np.asarray(position, dtype=float))
    hd = np.atleast_1d(np.asarray(headings_rad, dtype=float))
    if pos.shape[1] != 3 or hd.ndim != 1 or hd.size == 0:
        raise InputError(f"position must be (P, 3) and headings_rad (K,), got {pos.shape} and "
                         f"{hd.shape}")
    cut = _extract_batched if batched else _extract
    h, c = cut(points, pos, np.broadcast_to(hd, (pos.shape[0], hd.size)), config or PatchConfig())
    return np.moveaxis(h, 1, 0), np.moveaxis(c, 1, 0)


def _extract(points: np.ndarray, pos: np.ndarray, yw: np.ndarray,
             cfg: PatchConfig) -> tuple[np.ndarray, np.ndarray]:
    """Patches (P, K, n*n) of poses ``pos`` (P, 3) at headings ``yw`` (P, K)."""
    P = _check_points(points)
    if P.shape[0] == 0:
        raise InputError("the cloud holds no finite points (empty or all NaN); check the point "
                         "cloud topic and its fields")
    n, cell, half = cfg.n_cells, cfg.cell_size_m, cfg.half_m
    nn = n * n
    n_head = yw.shape[1]
    heights = np.full((pos.shape[0], n_head, nn), np.nan)
    counts = np.zeros((pos.shape[0], n_head, nn), dtype=np.int64)
    r = half * np.sqrt(2.0)
    # sort by x once so each pose only scans the points in its x range
    order = np.argsort(P[:, 0], kind="stable")
    Ps = P[order]
    xs = Ps[:, 0]
    for k in range(pos.shape[0]):
        x, y, z = pos[k]
        a, b = np.searchsorted(xs, [x - r, x + r])
        Q = Ps[a:b]
        Q = Q[np.abs(Q[:, 1] - y) < r]
        if Q.shape[0] == 0:
            continue
        dx, dy = Q[:, 0] - x, Q[:, 1] - y
        ref = z - cfg.ground_offset_m
        for t in range(n_head):
            c, s = np.cos(yw[k, t]), np.sin(yw[k, t])
            u = c * dx + s * dy  # forward
            v = -s * dx + c * dy  # left
            inn = (np.abs(u) < half) & (np.abs(v) < half)
            if not inn.any():
                continue
            i = np.minimum(((u[inn] + half) / cell).astype(np.intp), n - 1)
            j = np.minimum(((v[inn] + half) / cell).astype(np.intp), n - 1)
            cid = i * n + j
            zz = Q[inn, 2]
            zmin = zz.min()
            span = zz.max() - zmin + 1e-9
            zs = zz[np.argsort(cid + 0.999 * (zz - zmin) / span)]  # by cell, then by height
            cnt = np.bincount(cid, minlength=nn)
            start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
            ok = cnt >= cfg.min_points_per_cell
            lo = start[ok] + (cnt[ok] - 1) // 2
            hi = start[ok] + cnt[ok] // 2
            heights[k, t, ok] = 0.5 * (zs[lo] + zs[hi]) - ref  # cell median, seed 000 Sec. III-A
            counts[k, t] = cnt
    return _relative_to_support(heights, cfg), counts


def _relative_to_support(heights: np.ndarray, cfg: PatchConfig) -> np.ndarray:
    """``heights`` (P, K, n*n) minus each patch's border median (``height_reference="support"``;
    unchanged for ``"pose"``)."""
    if cfg.height_reference != "support":
        return heights
    n = cfg.n_cells
    ring = np.ones((n, n), dtype=bool)
    ring[1:-1, 1:-1] = False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rings stay NaN
        support = np.nanmedian(heights[:, :, ring.ravel()], axis=2)
    return heights - support[:, :, None]


#: Poses cut together by :func:`_extract_batched` (its arrays stay in the cache: faster).
_BATCH_POSES = 16


def _extract_batched(points: np.ndarray, pos: np.ndarray, yw: np.ndarray,
                     cfg: PatchConfig) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_extract` without its loop over poses and headings: the same patches (P, K, n*n).

    The same arithmetic on every (pose, point) pair, so the same points fall in the same cells;
    the medians come from one sort per block of poses of integer keys
    ``(pose, heading, cell, rank of the point's height)`` instead of one sort per patch. The
    values are :func:`_extract`'s, except where two heights within a cell differ by less than
    the resolution of :func:`_extract`'s sort key (about ``1e-15`` of the patch's height
    span): there this median is the exact one (tested: within ``1e-12``).
    """
    P = _check_points(points)
    if P.shape[0] == 0:
        raise InputError("the cloud holds no finite points (empty or all NaN); check the point "
                         "cloud topic and its fields")
    n, cell, half = cfg.n_cells, cfg.cell_size_m, cfg.half_m
    nn, n_pose, n_head = n * n, pos.shape[0], yw.shape[1]
    heights = np.full((n_pose, n_head, nn), np.nan)
    counts = np.zeros((n_pose, n_head, nn), dtype=np.int64)
    r = half * np.sqrt(2.0)
    # buckets of side r: a pose's search box (x +- r, y +- r, widened by a rounding margin)
    # meets at most 4 x 4 of them; the pairs found there are then kept by _extract's own test
    x0, y0 = float(P[:, 0].min()), float(P[:, 1].min())
    bx = np.floor((P[:, 0] - x0) / r).astype(np.int64)
    by = np.floor((P[:, 1] - y0) / r).astype(np.int64)
    nbx, nby = int(bx.max()) + 1, int(by.max()) + 1
    x, y = pos[:, 0], pos[:, 1]
    w = r + 1e-9 * np.maximum(1.0, np.maximum(np.abs(x), np.abs(y)))
    lox = np.floor((x - w - x0) / r).astype(np.int64)
    hix = np.floor((x + w - x0) / r).astype(np.int64)
    loy = np.floor((y - w - y0) / r).astype(np.int64)
    hiy = np.floor((y + w - y0) / r).astype(np.int64)
    a = np.arange(4)
    cx = lox[:, None, None] + a[None, :, None]  # (P, 4, 1)
    cy = loy[:, None, None] + a[None, None, :]  # (P, 1, 4)
    use = ((cx <= hix[:, None, None]) & (cy <= hiy[:, None, None]) & (cx >= 0) & (cx < nbx)
           & (cy >= 0) & (cy < nby))
    nb = a.size ** 2
    b = np.where(use, cx * nby + cy, -1).reshape(n_pose, nb)
    # only the points of buckets some pose searches, in height order: a point's index is then
    # the rank of its height
    bid = bx * nby + by
    wanted = np.unique(b[b >= 0])
    if wanted.size == 0:
        return _relative_to_support(heights, cfg), counts
    sel = np.isin(bid, wanted)
    P, bid = P[sel], bid[sel]
    oz = np.argsort(P[:, 2], kind="stable")
    P, bid = P[oz], bid[oz]
    px, py, pz = P[:, 0], P[:, 1], P[:, 2]
    by_bucket = np.argsort(bid, kind="stable")
    sb = bid[by_bucket]
    s0 = np.where(b >= 0, np.searchsorted(sb, b, side="left"), 0)
    ln = np.where(b >= 0, np.searchsorted(sb, b, side="right"), 0) - s0
    # cos and sin of each heading by the scalar calls of _extract (identical roundings)
    uh, inv = np.unique(yw, return_inverse=True)
    cos = np.array([np.cos(v) for v in uh])[inv].reshape(yw.shape)
    sin = np.array([np.sin(v) for v in uh])[inv].reshape(yw.shape)
    same = bool(np.all(yw == yw[:1]))
    ref = pos[:, 2] - cfg.ground_offset_m
    shift = max(1, int(P.shape[0] - 1).bit_length())
    for p0 in range(0, n_pose, _BATCH_POSES):
        p1 = min(p0 + _BATCH_POSES, n_pose)
        lens = ln[p0:p1].ravel()
        tot = int(lens.sum())
        if tot == 0:
            continue
        # the (pose, point) pairs of the block, pose by pose
        pose = np.repeat(np.repeat(np.arange(p0, p1), nb), lens)
        ends = np.cumsum(lens)
        pt = by_bucket[np.arange(tot) - np.repeat(ends - lens - s0[p0:p1].ravel(), lens)]
        qx, qy = px[pt], py[pt]
        xp, yp = x[pose], y[pose]
        keep = (qx >= xp - r) & (qx < xp + r) & (np.abs(qy - yp) < r)  # _extract's box
        pose, pt = pose[keep], pt[keep]
        dx, dy = qx[keep] - xp[keep], qy[keep] - yp[keep]
        # beyond the circle through the patch's corners no heading takes the point
        # (|u|, |v| < half gives u^2 + v^2 = dx^2 + dy^2 < r^2; the margin covers rounding)
        ring = dx * dx + dy * dy < (r * r) * (1.0 + 1e-9)
        pose, pt, dx, dy = pose[ring], pt[ring], dx[ring], dy[ring]
        if same:  # one set of headings for all poses (a map): (K,) broadcast
            c, s = cos[0], sin[0]
        else:
            c, s = cos[pose], sin[pose]  # (pairs, K)
        u = dx[:, None] * c + dy[:, None] * s  # forward, (pairs, K)
        v = dx[:, None] * -s + dy[:, None] * c  # left
        inn = (np.abs(u) < half) & (np.abs(v) < half)
        li, t = np.nonzero(inn)  # pair by pair, heading by heading
        i = np.minimum(((u[inn] + half) / cell).astype(np.intp), n - 1)
        j = np.minimum(((v[inn] + half) / cell).astype(np.intp), n - 1)
        g = ((pose[li] - p0) * n_head + t) * nn + i * n + j
        key = np.sort((g << shift) | pt[li])  # by (pose, heading, cell), then height
        g = key >> shift
        zs = pz[key & ((1 << shift) - 1)]
        cnt = np.bincount(g, minlength=(p1 - p0) * n_head * nn)
        start = np.cumsum(cnt) - cnt
        ok = cnt >= cfg.min_points_per_cell
        lo = start[ok] + (cnt[ok] - 1) // 2
        hi = start[ok] + cnt[ok] // 2
        med = np.full(cnt.size, np.nan)
        med[ok] = 0.5 * (zs[lo] + zs[hi])  # cell median, seed 000 Sec. III-A
        blk = med.reshape(p1 - p0, n_head, nn) - ref[p0:p1, None, None]
        heights[p0:p1] = blk
        counts[p0:p1] = cnt.reshape(p1 - p0, n_head, nn)
    return _relative_to_support(heights, cfg), counts


@dataclass
class PatchSet:
    """A labelled patch set: cell heights, GESTALT statistics, labels and provenance.

    Attributes
    ----------
    heights : ndarray of shape (N, n*n)
        Cell-height representation (m, relative to the robot).
    gestalt : ndarray of shape (N, 3)
        Slope (deg), roughness (m), step (m).
    untraversable : ndarray of shape (N,), bool
        Demonstration label (1 = untraversable, the positive class).
    stamp_ns, position, yaw, source, press_index, ahead_m, n_points
        Per patch: when, where (estimated ``odom``), how it was labelled, points in the patch.
    gt_untraversable : ndarray of shape (N,), int8
        Simulator ground truth of the labelled pose (1/0), -1 where unknown (real logs).
    config : dict
        Patch and label settings.
    counts : dict
        Candidate poses and why patches were dropped.
    meta : dict
        Timing (``frames_per_s``), skipped presses, source of the log.
    heights_at_headings : ndarray of shape (K, N, n*n) or None
        Each patch cut at ``K`` headings, ``k = 0`` its own (``heights``) and every ``2 pi / K``
        after it; NaN rows where a turned patch is incomplete
        (``build_patch_set(n_headings=K)``). Not written by :meth:`save`: it is rebuilt from
        the log when needed.
    """

    heights: np.ndarray
    gestalt: np.ndarray
    untraversable: np.ndarray
    stamp_ns: np.ndarray
    position: np.ndarray
    yaw: np.ndarray
    source: np.ndarray
    press_index: np.ndarray
    ahead_m: np.ndarray
    n_points: np.ndarray
    gt_untraversable: np.ndarray
    config: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    heights_at_headings: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.untraversable.size)

    @property
    def y(self) -> np.ndarray:
        """Integer labels, 1 = untraversable."""
        return self.untraversable.astype(np.int64)

    def features(self, representation: str) -> np.ndarray:
        """``"height"`` (cell heights) or ``"gestalt"``."""
        if representation == "height":
            return self.heights
        if representation == "gestalt":
            return self.gestalt
        raise InputError(f"unknown representation {representation!r}; expected 'height' or "
                         "'gestalt'")

    def features_at_headings(self, representation: str) -> np.ndarray | None:
        """:meth:`features` of every patch at each of ``K`` headings, ``(K, N, d)`` (NaN rows
        where a turned patch is incomplete), or None when the set was built at one heading."""
        H = self.heights_at_headings
        if H is None:
            return None
        if representation == "height":
            return H
        self.features(representation)  # the same error for an unknown representation
        cell = float(self.config.get("patch", {}).get("cell_size_m", PatchConfig().cell_size_m))
        G = np.full(H.shape[:2] + (3,), np.nan)
        for k in range(H.shape[0]):
            ok = np.all(np.isfinite(H[k]), axis=1)
            if ok.any():
                G[k, ok] = gestalt_features(H[k, ok], cell)
        return G

    _ARRAYS = ("heights", "gestalt", "untraversable", "stamp_ns", "position", "yaw", "source",
               "press_index", "ahead_m", "n_points", "gt_untraversable")

    def save(self, path: str | Path, force: bool = False) -> Path:
        """Write an ``.npz`` (no pickle; dictionaries as JSON)."""
        p = check_output_file(path, force)
        arrays = {k: getattr(self, k) for k in self._ARRAYS}
        info = json.dumps({"config": self.config, "counts": self.counts, "meta": self.meta})
        with atomic_write(p) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, __info__=np.array(info), format=np.array("terragp.patchset/1"),
                                **arrays)
        return p

    @classmethod
    def load(cls, path: str | Path) -> PatchSet:
        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"patch set {p} does not exist; build it with "
                                    "`terragp traversability patches`")
        try:
            with np.load(p, allow_pickle=False) as z:
                if str(z["format"]) != "terragp.patchset/1":
                    raise InputError(f"{p} is not a terragp patch set (format {z['format']})")
                info = json.loads(str(z["__info__"]))
                arrays = {k: z[k] for k in cls._ARRAYS}
        except (KeyError, ValueError, OSError) as err:
            if isinstance(err, InputError):
                raise
            raise InputError(f"{p} is not a readable terragp patch set: {err}") from err
        return cls(**arrays, config=info["config"], counts=info["counts"], meta=info["meta"])


def _frame_points(log: DemonstrationLog) -> tuple[list[np.ndarray], np.ndarray, int]:
    pts, stamps, n_empty = [], [], 0
    for fr in log.clouds:
        P = np.asarray(fr.points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3:
            raise InputError(f"cloud at {fr.stamp_ns} ns has shape {P.shape}; expected (N, 3)")
        P = P[np.all(np.isfinite(P), axis=1)]
        if P.shape[0] == 0:
            n_empty += 1
            continue
        pts.append(P)
        stamps.append(int(fr.stamp_ns))
    return pts, np.asarray(stamps, dtype=np.int64), n_empty


def placed_clouds(log: DemonstrationLog, max_range_m: float | None = None
                  ) -> tuple[list[np.ndarray], np.ndarray]:
    """Each non-empty cloud of a log, gravity-aligned and placed in ``odom`` by the odometry.

    Returns
    -------
    clouds : list of ndarray of shape (M_k, 3)
        In time order (the clouds' stamps sorted, stable).
    stamp_ns : ndarray of shape (len(clouds),), int64
    """
    pts, stamps, _ = _frame_points(log)
    if not pts:
        raise InputError("the log holds no finite points in any cloud (empty or all NaN)")
    order = np.argsort(stamps, kind="stable")
    pts, stamps = [pts[i] for i in order], stamps[order]
    T = aligned_transforms(log.odometry, log.imu, stamps) @ np.asarray(log.camera_extrinsic)
    out = []
    for P, Tk in zip(pts, T, strict=True):
        if max_range_m is not None:
            P = P[np.linalg.norm(P, axis=1) <= max_range_m]
        out.append(P @ Tk[:3, :3].T + Tk[:3, 3])
    return out, stamps


def global_points(log: DemonstrationLog, max_range_m: float | None = None) -> np.ndarray:
    """All clouds of a log, gravity-aligned and placed in ``odom`` by the odometry, (M, 3)."""
    return np.concatenate(placed_clouds(log, max_range_m)[0], axis=0)


class GroundTruth(Protocol):
    """What scores poses against a simulated world: :class:`terragp.sim.Arena` is one."""

    def assess(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> Any:
        """An object whose ``traversable`` (P,) bool array is the ground truth of the poses."""
        ...


def _ground_truth(log: DemonstrationLog, lab: LabelledPoses, keep: np.ndarray,
                  arena: GroundTruth | None) -> np.ndarray:
    gt = np.full(keep.size, -1, dtype=np.int8)
    if arena is None or log.ground_truth is None or keep.size == 0:
        return gt
    st = lab.stamp_ns[keep]
    pos, yaw = interpolate_poses(log.ground_truth, st)
    ahead = lab.ahead_m[keep]
    pos[:, 0] += ahead * np.cos(yaw)
    pos[:, 1] += ahead * np.sin(yaw)
    a = arena.assess(pos[:, 0], pos[:, 1], yaw)
    return (~a.traversable).astype(np.int8)


def build_patch_set(log: DemonstrationLog, patch_config: PatchConfig | None = None,
                    label_config: LabelConfig | None = None, arena: GroundTruth | None = None,
                    show_progress: bool = True, n_headings: int = 1) -> PatchSet:
    """Labelled cell-height and GESTALT patches of a demonstration log.

    Parameters
    ----------
    log : DemonstrationLog
        Clouds (any frame, mapped to ``base_link`` by ``camera_extrinsic``), odometry, IMU and
        button presses.
    patch_config, label_config : optional
    arena : GroundTruth, optional
        The simulated world (a :class:`terragp.sim.Arena`, e.g. from
        :func:`terragp.sim.arena_from_log`), to attach the ground truth of each labelled pose
        (``gt_untraversable``); without it the ground truth is unknown (-1), as for a real log.
        The caller that scores against the simulator passes it; it is never guessed here.
    show_progress : bool
    n_headings : int
        With ``K > 1``, each kept pose's patch is also cut at ``K`` headings, its own and every
        ``2 pi / K`` after it, from the same clouds (``PatchSet.heights_at_headings``; the map's
        rule, so that a method can be judged on labelled patches as the map uses it).

    Returns
    -------
    PatchSet
        ``counts`` holds the candidate poses, kept patches and drops by reason
        (``no_cloud_before_pose``, ``outside_clouds``, ``below_density``), empty clouds, and
        ``meta`` the skipped presses, presses that gave no patch and the extraction
        ``frames_per_s``.

    Raises
    ------
    InputError
        If no cloud of the log holds a finite point, or the odometry is unusable.
    """
    pcfg = patch_config or PatchConfig()
    lcfg = label_config or LabelConfig()
    if isinstance(n_headings, bool) or not isinstance(n_headings, (int, np.integer)) \
            or n_headings < 1:
        raise InputError(f"n_headings={n_headings!r} must be an integer >= 1")
    offsets = 2.0 * np.pi * np.arange(int(n_headings)) / int(n_headings)
    pts, f_stamps, n_empty = _frame_points(log)
    if not pts:
        raise InputError(f"all {len(log.clouds)} clouds of the log are empty or all NaN; nothing "
                         "to build patches from (check the point cloud topic)")
    if np.any(np.diff(f_stamps) < 0):
        order = np.argsort(f_stamps, kind="stable")
        pts = [pts[i] for i in order]
        f_stamps = f_stamps[order]
    lab = label_demonstration(log.odometry, log.button_stamps_ns, lcfg)
    nn = pcfg.n_cells**2
    P = len(lab)
    heights = np.full((P, offsets.size, nn), np.nan)  # at the pose's heading, then the others
    cnts = np.zeros((P, nn), dtype=np.int64)
    no_cloud = lab.stamp_ns < f_stamps[0]
    # frame k serves the poses stamped in [stamp_k, stamp_k+1)
    slot = np.searchsorted(f_stamps, lab.stamp_ns, side="right") - 1
    bounds = np.searchsorted(slot, np.arange(len(pts) + 1), side="left")
    t0 = time.perf_counter()
    T = aligned_transforms(log.odometry, log.imu, f_stamps) @ np.asarray(log.camera_extrinsic)
    buf: deque[np.ndarray] = deque(maxlen=pcfg.history_frames)
    boxes = np.zeros((len(pts), 4))  # xmin, ymin, xmax, ymax of each placed cloud
    r = pcfg.half_m * np.sqrt(2.0)
    frames = range(len(pts))
    for k in progress(frames, desc="patches", total=len(pts)) if show_progress else frames:
        Tk = T[k]
        G = pts[k] @ Tk[:3, :3].T + Tk[:3, 3]  # gravity-aligned, placed in odom by the odometry
        buf.append(G)
        boxes[k, :2] = G[:, :2].min(axis=0)
        boxes[k, 2:] = G[:, :2].max(axis=0)
        a, b = bounds[k], bounds[k + 1]
        if b > a:
            lo = lab.position[a:b, :2].min(axis=0) - r
            hi = lab.position[a:b, :2].max(axis=0) + r
            bx = boxes[k + 1 - len(buf):k + 1]
            overlap = ((bx[:, 2] >= lo[0]) & (bx[:, 3] >= lo[1]) & (bx[:, 0] <= hi[0])
                       & (bx[:, 1] <= hi[1]))
            parts = []
            # the clouds overlapping the patches (bx holds the boxes of the clouds in buf)
            for Gf in (g for g, o in zip(buf, overlap, strict=True) if o):
                m = ((Gf[:, 0] >= lo[0]) & (Gf[:, 0] <= hi[0]) & (Gf[:, 1] >= lo[1])
                     & (Gf[:, 1] <= hi[1]))
                parts.append(Gf[m])
            local = np.concatenate(parts, axis=0) if parts else np.zeros((0, 3))
            if local.shape[0]:
                h, c = _extract(local, lab.position[a:b],
                                lab.yaw[a:b, None] + offsets[None, :], pcfg)
                heights[a:b], cnts[a:b] = h, c[:, 0]
    dt_loop = time.perf_counter() - t0
    total = cnts.sum(axis=1)
    complete = np.all(np.isfinite(heights[:, 0]), axis=1)
    keep = complete & ~no_cloud
    counts = {
        "candidate_poses": int(P),
        "candidate_driven": int(np.sum(lab.source != BUTTON)),
        "candidate_button": int(np.sum(lab.source == BUTTON)),
        "kept": int(keep.sum()),
        "dropped_no_cloud_before_pose": int(no_cloud.sum()),
        "dropped_outside_clouds": int(np.sum(~no_cloud & (total == 0))),
        "dropped_below_density": int(np.sum(~no_cloud & (total > 0) & ~complete)),
        "empty_clouds": int(n_empty),
        "frames": len(pts),
    }
    presses = np.asarray(log.button_stamps_ns).ravel()
    kept_per_press = [int(np.sum(keep & (lab.press_index == i))) for i in range(presses.size)]
    skipped_idx = {d["index"] for d in lab.skipped_presses}
    no_patch = [i for i, c in enumerate(kept_per_press) if c == 0 and i not in skipped_idx]
    idx = np.flatnonzero(keep)
    H = heights[idx, 0]
    meta = {
        "frames_per_s": float(len(pts) / dt_loop) if dt_loop > 0 else float("inf"),
        "extraction_s": float(dt_loop),
        "skipped_presses": lab.skipped_presses,
        "presses_without_patches": no_patch,
        "kept_per_press": kept_per_press,
        "log_source": (str(log.meta.get("source", "unknown")) if isinstance(log.meta, dict)
                       else "unknown"),
    }
    return PatchSet(
        heights=H,
        gestalt=gestalt_features(H, pcfg.cell_size_m) if H.size else np.zeros((0, 3)),
        untraversable=lab.untraversable[idx],
        stamp_ns=lab.stamp_ns[idx],
        position=lab.position[idx],
        yaw=lab.yaw[idx],
        source=lab.source[idx],
        press_index=lab.press_index[idx],
        ahead_m=lab.ahead_m[idx],
        n_points=total[idx],
        gt_untraversable=_ground_truth(log, lab, idx, arena),
        config={"patch": pcfg.to_dict(), "label": lcfg.to_dict()},
        counts=counts,
        meta=meta,
        heights_at_headings=np.moveaxis(heights[idx], 1, 0) if offsets.size > 1 else None,
    )
