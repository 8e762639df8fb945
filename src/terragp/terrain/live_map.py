"""A traversability map built one cloud at a time: what the live node publishes.

:class:`LiveTraversabilityMap` holds the map of :func:`terragp.terrain.maps.map_demonstration`
(patches cut by visit, :func:`terragp.terrain.maps.map_patches_by_visit` with
``choose="densest"`` and the fallback to all clouds) and keeps it up to date as placed clouds
arrive, without recomputing what a new cloud cannot change. A new cloud ``k`` makes cells
*stale*:

1. the cells ``k`` has at least as many points in as their visit cloud so far (ties: the
   latest, as offline) take ``k`` as their visit; their patches at every heading are to be cut
   again from clouds ``k - history_frames + 1 .. k``;
2. the cells with a heading whose visit patch is incomplete and within a patch radius
   (``half_m * sqrt(2)``, the box :func:`terragp.terrain.patches.extract_patches` searches) of
   a point of ``k`` are to be cut again from all clouds at those headings.

Each cloud then *refreshes* (cuts, and predicts what changed) the stale cells nearest to the
robot, as many as a budget of ``refresh_points`` points allows (a cell's cost: the points in
its patches' search boxes, counted per map cell, over its visit's window for a new visit and
over all clouds for a fallback; the nearest cell is refreshed even alone over the budget); the
others keep their last patches and wait (:attr:`LiveTraversabilityMap.stale_cells`). The
cost of a cut is nearly proportional to those points (times the headings), not to the cells:
where the robot came back, one cell's fallback can hold a hundred clouds.
:meth:`LiveTraversabilityMap.refresh` refreshes more (the node does it whenever no cloud
waits) and :meth:`LiveTraversabilityMap.flush` all (the node: at shutdown). With
``refresh_points=None`` every cloud refreshes every stale cell.
A cell with fewer than ``min_points_per_cell`` points, whose patches can never be complete,
is never stale: it waits, unknown, for more points.

A patch depends on the points within that radius only, so once no cell is stale the map is
the offline map of the same clouds on the same grid (up to the order of a median's ties:
within ``1e-12``). The grid is either fixed (``extent``: the cells of
:func:`terragp.terrain.maps.traversability_map` for that extent) or grows with the clouds on
the lattice of ``resolution_m`` anchored at ``(0, 0)`` of ``odom``.

A model swap (:meth:`LiveTraversabilityMap.set_model`, with predictions made elsewhere from
:meth:`snapshot`) re-predicts only the cells changed since the snapshot: the learner's thread
predicts the rest, so the map's own updates stay short.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from terragp.errors import InputError
from terragp.terrain.gestalt import gestalt_features
from terragp.terrain.maps import DEFAULT_N_HEADINGS, TraversabilityMap, _grid_axes
from terragp.terrain.patches import PatchConfig, extract_patches_at_headings
from terragp.terrain.uncertainty import normalized_entropy

__all__ = ["DEFAULT_REFRESH_POINTS", "GROW_MARGIN_CELLS", "LiveTraversabilityMap", "MapSnapshot",
           "Predictor"]

#: Cells added at each side when a growing map's storage has to grow (amortises the copies).
GROW_MARGIN_CELLS = 16

#: The points a new cloud's refresh may cut (the live node's ``map.refresh_points``): bounds
#: the update (module docstring).
DEFAULT_REFRESH_POINTS = 60_000

#: ``predict(features) -> p(untraversable)``; features as the model's representation.
Predictor = Callable[[np.ndarray], np.ndarray]


def _budget(value: int | None, name: str) -> int | None:
    """A refresh budget: None or an integer >= 1."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"{name}={value!r} must be an integer >= 1 or None (refresh every "
                         "stale cell)")
    return int(value)


@dataclass(frozen=True)
class MapSnapshot:
    """The patches of a map at one revision, for a prediction outside the map's lock."""

    heights: np.ndarray  # (K, nx, ny, n*n)
    revision: np.ndarray  # (nx, ny)
    offset: tuple[int, int]


class LiveTraversabilityMap:
    """The traversability map of the clouds added so far (module docstring).

    Parameters
    ----------
    patch_config : PatchConfig
        The model's patch settings (``height_reference="support"``).
    representation : {"height", "gestalt"}
    predict : callable or None
        Features -> p(untraversable); None: no model yet (every cell unknown).
    resolution_m : float
    extent : (xmin, xmax, ymin, ymax), optional
        A fixed grid (the offline map's for the same extent); default: a grid that grows.
    heading_rad : float
    n_headings : int
    refresh_points : int or None
        The budget of each new cloud's refresh, in points cut (module docstring); None: every
        stale cell (every cloud leaves the map exact, at the cost of a longer update).

    All methods are thread-safe (one lock).
    """

    def __init__(self, patch_config: PatchConfig, representation: str,
                 predict: Predictor | None, resolution_m: float = 0.5,
                 extent: tuple[float, float, float, float] | None = None,
                 heading_rad: float = 0.0, n_headings: int = DEFAULT_N_HEADINGS,
                 refresh_points: int | None = DEFAULT_REFRESH_POINTS) -> None:
        if patch_config.height_reference != "support":
            raise InputError("a map needs grid.height_reference: support (map poses have no "
                             "robot height of their own)")
        if representation not in ("height", "gestalt"):
            raise InputError(f"unknown representation {representation!r}")
        if not (np.isfinite(resolution_m) and resolution_m > 0):
            raise InputError(f"resolution_m={resolution_m} must be > 0")
        if isinstance(n_headings, bool) or int(n_headings) < 1:
            raise InputError(f"n_headings={n_headings!r} must be an integer >= 1")
        self.refresh_points = _budget(refresh_points, "refresh_points")
        self._robot: np.ndarray | None = None  # where the robot was at the last cloud (x, y)
        self.cfg = patch_config
        self.representation = representation
        self.res = float(resolution_m)
        self.headings = (float(heading_rad)
                         + 2.0 * np.pi * np.arange(int(n_headings)) / int(n_headings))
        self._predict = predict
        self._lock = threading.Lock()
        self._clouds: list[np.ndarray] = []
        self._stamps: list[int] = []
        self._boxes = np.zeros((0, 4))
        self.fixed = extent is not None
        K, nn = self.headings.size, self.cfg.n_cells ** 2
        # the patch's centre cell (odd n) lies inside the map cell: its points are the cell's
        self._centre_inside = (self.cfg.n_cells % 2 == 1
                               and self.cfg.cell_size_m * np.sqrt(2.0) <= self.res)
        if extent is not None:
            xs, ys = _grid_axes(extent, self.res)
            self._anchor = (float(extent[0]), float(extent[2]))
            self._off = (0, 0)  # lattice index of storage cell (0, 0)
            self._alloc(xs.size, ys.size, K, nn)
        else:
            self._anchor = (0.0, 0.0)
            self._off = (0, 0)
            self._alloc(0, 0, K, nn)
        self._used: list[int] | None = None  # growing: lattice bounds [i0, i1, j0, j1) seen
        self._cloud_cells: list[np.ndarray] = []  # per cloud: (lattice i, lattice j, points)

    # -------------------------------------------------------------- storage
    def _alloc(self, nx: int, ny: int, K: int, nn: int) -> None:
        self._visit = np.full((nx, ny), -1, dtype=np.int64)
        self._most = np.zeros((nx, ny), dtype=np.int64)
        self._H = np.full((K, nx, ny, nn), np.nan)
        self._vcomplete = np.zeros((K, nx, ny), dtype=bool)
        self._per = np.full((K, nx, ny), np.nan)
        self._rev = np.zeros((nx, ny), dtype=np.int64)
        self._npts = np.zeros((nx, ny), dtype=np.int64)
        self._zsum = np.zeros((nx, ny))
        self._need_visit = np.zeros((nx, ny), dtype=bool)  # visit changed, not cut since
        self._need_fallback = np.zeros((nx, ny), dtype=bool)  # new points near a fallback
        self._nwin = np.zeros((nx, ny), dtype=np.int64)  # points of the last history_frames

    def _grow(self, i0: int, i1: int, j0: int, j1: int) -> None:
        """Make the storage hold lattice cells ``[i0, i1) x [j0, j1)``."""
        nx, ny = self._visit.shape
        o0, o1 = self._off
        if nx and ny and i0 >= o0 and j0 >= o1 and i1 <= o0 + nx and j1 <= o1 + ny:
            return
        m = GROW_MARGIN_CELLS
        if nx and ny:
            i0, j0 = min(i0, o0), min(j0, o1)
            i1, j1 = max(i1, o0 + nx), max(j1, o1 + ny)
        n0, n1 = i0 - m, j0 - m
        old = (self._visit, self._most, self._H, self._vcomplete, self._per, self._rev,
               self._npts, self._zsum, self._need_visit, self._need_fallback,
               self._nwin)
        self._alloc(i1 - i0 + 2 * m, j1 - j0 + 2 * m, self.headings.size,
                    self.cfg.n_cells ** 2)
        a, b = o0 - n0, o1 - n1
        new = (self._visit, self._most, self._H, self._vcomplete, self._per, self._rev,
               self._npts, self._zsum, self._need_visit, self._need_fallback,
               self._nwin)
        for src, dst in zip(old, new, strict=True):
            if src.ndim == 2:  # (nx, ny)
                dst[a:a + nx, b:b + ny] = src
            else:  # a leading heading axis: (K, nx, ny[, n*n])
                dst[:, a:a + nx, b:b + ny] = src
        self._off = (n0, n1)

    def _centres(self, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        """Cell centres (P, 3) of storage indices."""
        x = self._anchor[0] + (ix + self._off[0] + 0.5) * self.res
        y = self._anchor[1] + (iy + self._off[1] + 0.5) * self.res
        return np.stack([x, y, np.zeros_like(x, dtype=float)], axis=1)

    # -------------------------------------------------------------- points
    def _points_near(self, lo: np.ndarray, hi: np.ndarray, clouds: range) -> np.ndarray:
        """The points of ``clouds`` inside the box ``lo``-``hi`` (x, y)."""
        b = self._boxes[clouds.start:clouds.stop]
        over = np.flatnonzero((b[:, 2] >= lo[0]) & (b[:, 3] >= lo[1]) & (b[:, 0] <= hi[0])
                              & (b[:, 1] <= hi[1]))
        parts = []
        for j in over + clouds.start:
            c = self._clouds[int(j)]
            m = ((c[:, 0] >= lo[0]) & (c[:, 0] <= hi[0]) & (c[:, 1] >= lo[1])
                 & (c[:, 1] <= hi[1]))
            parts.append(c[m])
        return np.concatenate(parts, axis=0) if parts else np.zeros((0, 3))

    def _cut(self, cells: np.ndarray, clouds: range) -> np.ndarray:
        """Patches (K, P, n*n) of storage cells ``cells`` (P, 2) from ``clouds``."""
        pos = self._centres(cells[:, 0], cells[:, 1])
        r = self.cfg.half_m * np.sqrt(2.0)
        local = self._points_near(pos[:, :2].min(axis=0) - r, pos[:, :2].max(axis=0) + r,
                                  clouds)
        if local.shape[0] == 0:
            return np.full((self.headings.size, cells.shape[0], self.cfg.n_cells ** 2),
                           np.nan)
        return extract_patches_at_headings(local, pos, self.headings, self.cfg, batched=True)[0]

    def _features(self, h: np.ndarray) -> np.ndarray:
        return h if self.representation == "height" else gestalt_features(h, self.cfg.cell_size_m)

    def _predict_cells(self, ix: np.ndarray, iy: np.ndarray,
                       predict: Predictor | None) -> np.ndarray:
        """p (K, P) of the current patches of cells ``(ix, iy)``; NaN where incomplete."""
        h = self._H[:, ix, iy]  # (K, P, nn)
        out = np.full(h.shape[:2], np.nan)
        ok = np.all(np.isfinite(h), axis=2)
        if predict is not None and ok.any():
            out[ok] = np.asarray(predict(self._features(h[ok])), dtype=float)
        return out

    # -------------------------------------------------------------- update
    def add_cloud(self, points: np.ndarray, stamp_ns: int,
                  robot_xy: np.ndarray | None = None) -> dict:
        """Add one cloud, gravity-aligned and placed in ``odom``
        (:func:`terragp.terrain.placed_clouds` of its log), in time order; refresh at most
        ``refresh_points`` points of stale cells.

        Parameters
        ----------
        points : ndarray of shape (M, 3)
        stamp_ns : int
        robot_xy : array_like of shape (2,), optional
            Where the robot is (``odom``): the stale cells nearest to it are refreshed first.
            Default: the mean of the cloud's points.

        Returns
        -------
        dict
            ``refreshed_cells`` (cells cut again), ``cost_points`` (their cost, module
            docstring: at most ``refresh_points`` unless one cell alone), ``visit_cells``
            (of them, cut from their new visit), ``fallback_cells`` (cut from all clouds at
            the headings their visit leaves incomplete), ``predicted`` (patches predicted),
            ``stale_cells`` (left for later).
        """
        P = np.asarray(points, dtype=float)
        if P.ndim != 2 or P.shape[1] != 3:
            raise InputError(f"points must be (M, 3), got {P.shape}")
        P = P[np.all(np.isfinite(P), axis=1)]
        robot = None
        if robot_xy is not None:
            robot = np.asarray(robot_xy, dtype=float).ravel()
            if robot.shape != (2,) or not np.all(np.isfinite(robot)):
                raise InputError(f"robot_xy must be two finite numbers (x, y), got {robot_xy!r}")
        with self._lock:
            if self._stamps and int(stamp_ns) < self._stamps[-1]:
                raise InputError("clouds must come in time order (stamps non-decreasing)")
            if P.shape[0] == 0:
                return {"refreshed_cells": 0, "visit_cells": 0, "fallback_cells": 0,
                        "predicted": 0, "stale_cells": int(self._stale().sum())}
            self._robot = P[:, :2].mean(axis=0) if robot is None else robot
            self._add(P, int(stamp_ns))
            return self._refresh_nearest(self.refresh_points)

    def refresh(self, max_points: int | None = None) -> dict:
        """Refresh stale cells, the nearest to the robot at the last cloud first, within a
        budget of ``max_points`` points (None: all); what :meth:`add_cloud` returns."""
        budget = _budget(max_points, "max_points")
        with self._lock:
            return self._refresh_nearest(budget)

    def flush(self) -> dict:
        """Refresh every stale cell: the map is then the offline map of the clouds so far."""
        return self.refresh(None)

    @property
    def stale_cells(self) -> int:
        """Cells whose patches wait for a refresh (module docstring)."""
        with self._lock:
            return int(self._stale().sum())

    def _stale(self) -> np.ndarray:
        """(nx, ny) bool: the cells waiting for a refresh that can have a complete patch."""
        st = self._need_visit | self._need_fallback
        if self._centre_inside:  # too few points: never complete, nothing to cut yet
            st &= self._npts >= self.cfg.min_points_per_cell
        return st

    def _add(self, P: np.ndarray, stamp: int) -> None:
        """Take cloud ``P`` and mark the cells it makes stale."""
        k = len(self._clouds)
        self._clouds.append(P)
        self._stamps.append(stamp)
        box = np.array([[*P[:, :2].min(0), *P[:, :2].max(0)]])
        self._boxes = np.vstack([self._boxes, box])
        li = np.floor((P[:, 0] - self._anchor[0]) / self.res).astype(np.int64)
        lj = np.floor((P[:, 1] - self._anchor[1]) / self.res).astype(np.int64)
        if not self.fixed:
            u = [int(li.min()), int(li.max()) + 1, int(lj.min()), int(lj.max()) + 1]
            self._used = u if self._used is None else [
                min(u[0], self._used[0]), max(u[1], self._used[1]),
                min(u[2], self._used[2]), max(u[3], self._used[3])]
            self._grow(*self._used)
        nx, ny = self._visit.shape
        ix, iy = li - self._off[0], lj - self._off[1]
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        # 1. the visit cloud of each cell: the densest so far (ties: the latest)
        cid, n = np.unique(ix[inside] * ny + iy[inside], return_counts=True)
        better = n >= self._most.ravel()[cid]
        vis = cid[better]
        vx, vy = vis // ny, vis % ny
        self._visit[vx, vy] = k
        self._most[vx, vy] = n[better]
        self._need_visit[vx, vy] = True
        # the points of the last history_frames clouds per cell (a visit cut's cost)
        self._nwin[cid // ny, cid % ny] += n
        self._cloud_cells.append(np.stack([cid // ny + self._off[0], cid % ny + self._off[1], n]))
        if k >= self.cfg.history_frames:
            li_o, lj_o, n_o = self._cloud_cells[k - self.cfg.history_frames]
            self._nwin[li_o - self._off[0], lj_o - self._off[1]] -= n_o
        np.add.at(self._npts, (ix[inside], iy[inside]), 1)
        np.add.at(self._zsum, (ix[inside], iy[inside]), P[inside, 2])
        # 2. the cells the new points can reach: within d cells of one holding a point ...
        r = self.cfg.half_m * np.sqrt(2.0)  # extract_patches' search box: |dx|, |dy| < r
        d = int(np.ceil(r / self.res + 0.5))
        near = np.zeros((nx, ny), dtype=bool)
        ci = np.clip(ix, -d - 1, nx + d)
        cj = np.clip(iy, -d - 1, ny + d)
        hit = np.unique(np.stack([ci, cj], axis=1), axis=0)
        for a in range(-d, d + 1):  # the (2d+1)^2 cells around each cell holding a point
            xa = hit[:, 0] + a
            for b in range(-d, d + 1):
                yb = hit[:, 1] + b
                ok = (xa >= 0) & (xa < nx) & (yb >= 0) & (yb < ny)
                near[xa[ok], yb[ok]] = True
        if self._centre_inside:  # a cell with too few points never has a complete patch
            near &= self._npts >= self.cfg.min_points_per_cell
        # ... whose visit patch is incomplete at a heading and whose search box holds a point
        sx, sy = np.nonzero(near)
        gap = ~np.all(self._vcomplete[:, sx, sy], axis=0)
        gx, gy = sx[gap], sy[gap]
        if gx.size:
            from scipy.spatial import cKDTree

            cen = self._centres(gx, gy)[:, :2]
            dist, _ = cKDTree(P[:, :2]).query(cen, k=1, p=np.inf, distance_upper_bound=r)
            reach = np.isfinite(dist)
            self._need_fallback[gx[reach], gy[reach]] = True

    def _box_sum(self, counts: np.ndarray, sx: np.ndarray, sy: np.ndarray) -> np.ndarray:
        """The sum of ``counts`` (nx, ny) over the cells a patch's search box around each of
        cells ``(sx, sy)`` meets."""
        e = int(np.floor(self.cfg.half_m * np.sqrt(2.0) / self.res + 0.5))
        nx, ny = counts.shape
        S = np.zeros((nx + 1, ny + 1), dtype=np.int64)
        S[1:, 1:] = np.cumsum(np.cumsum(counts, axis=0), axis=1)  # integral image
        x0, x1 = np.clip(sx - e, 0, nx), np.clip(sx + e + 1, 0, nx)
        y0, y1 = np.clip(sy - e, 0, ny), np.clip(sy + e + 1, 0, ny)
        return S[x1, y1] - S[x0, y1] - S[x1, y0] + S[x0, y0]

    def _refresh_nearest(self, budget: int | None) -> dict:
        """Refresh the stale cells nearest to ``self._robot`` within ``budget`` points (None:
        all; the nearest one even alone over it)."""
        sx, sy = np.nonzero(self._stale())
        cost = np.zeros(sx.size, dtype=np.int64)
        if sx.size:
            visit = self._need_visit[sx, sy]
            fall = self._need_fallback[sx, sy] | (visit
                                                  & ~np.all(self._vcomplete[:, sx, sy], axis=0))
            cost = (np.where(visit, self._box_sum(self._nwin, sx, sy), 0)
                    + np.where(fall, self._box_sum(self._npts, sx, sy), 0))
        if budget is not None and int(cost.sum()) > budget:
            robot = self._robot if self._robot is not None else np.zeros(2)
            cen = self._centres(sx, sy)[:, :2]
            order = np.argsort(np.sum((cen - robot) ** 2, axis=1), kind="stable")
            n_take = max(1, int(np.searchsorted(np.cumsum(cost[order]), budget, side="right")))
            take = order[:n_take]
            sx, sy, cost = sx[take], sy[take], cost[take]
        out = self._refresh(sx, sy)
        out["cost_points"] = int(cost.sum())
        out["stale_cells"] = int(self._stale().sum())
        return out

    def _refresh(self, sx: np.ndarray, sy: np.ndarray) -> dict:
        """Cut cells ``(sx, sy)`` again (their visit if it changed, all clouds where the visit
        leaves a heading incomplete) and predict the patches that changed."""
        if sx.size == 0:
            return {"refreshed_cells": 0, "visit_cells": 0, "fallback_cells": 0,
                    "predicted": 0}
        k = len(self._clouds) - 1
        old_h = self._H[:, sx, sy].copy()
        redo = self._need_visit[sx, sy]
        vx, vy = sx[redo], sy[redo]
        visit = self._visit[vx, vy]
        for kv in np.unique(visit):  # cut the new visits' patches from their windows
            m = visit == kv
            first = max(0, int(kv) - self.cfg.history_frames + 1)
            h = self._cut(np.stack([vx[m], vy[m]], axis=1), range(first, int(kv) + 1))
            self._H[:, vx[m], vy[m]] = h
            self._vcomplete[:, vx[m], vy[m]] = np.all(np.isfinite(h), axis=2)
        # the headings a visit leaves incomplete: from all clouds
        fb = ((self._need_fallback[sx, sy] | redo)
              & ~np.all(self._vcomplete[:, sx, sy], axis=0))
        gx, gy = sx[fb], sy[fb]
        if gx.size:
            hg = self._cut(np.stack([gx, gy], axis=1), range(0, k + 1))
            sub = self._H[:, gx, gy]
            miss = ~self._vcomplete[:, gx, gy]
            sub[miss] = hg[miss]
            self._H[:, gx, gy] = sub
        self._need_visit[sx, sy] = False
        self._need_fallback[sx, sy] = False
        # predict the patches that changed
        new_h = self._H[:, sx, sy]
        same = np.all((new_h == old_h) | (np.isnan(new_h) & np.isnan(old_h)), axis=2)
        kk, jj = np.nonzero(~same)  # (heading, changed cell)
        p = np.full(kk.size, np.nan)
        h = new_h[kk, jj]
        ok = np.all(np.isfinite(h), axis=1)
        if self._predict is not None and ok.any():
            p[ok] = np.asarray(self._predict(self._features(h[ok])), dtype=float)
        self._per[kk, sx[jj], sy[jj]] = p
        self._rev[sx[jj], sy[jj]] += 1
        return {"refreshed_cells": int(sx.size), "visit_cells": int(vx.size),
                "fallback_cells": int(gx.size), "predicted": int(ok.sum())}

    # -------------------------------------------------------------- model swaps
    def snapshot(self) -> MapSnapshot:
        """A copy of the patches, to predict with a new model outside the lock."""
        with self._lock:
            return MapSnapshot(self._H.copy(), self._rev.copy(), self._off)

    def predict_snapshot(self, snap: MapSnapshot, predict: Predictor) -> np.ndarray:
        """p (K, nx, ny) of a snapshot's patches (no lock held: the learner's thread)."""
        K, nx, ny, nn = snap.heights.shape
        h = snap.heights.reshape(K * nx * ny, nn)
        out = np.full(K * nx * ny, np.nan)
        ok = np.all(np.isfinite(h), axis=1)
        if ok.any():
            out[ok] = np.asarray(predict(self._features(h[ok])), dtype=float)
        return out.reshape(K, nx, ny)

    def set_model(self, predict: Predictor | None, snap: MapSnapshot | None = None,
                  per: np.ndarray | None = None, representation: str | None = None) -> int:
        """Map with a new model from now on.

        With ``snap`` and its predictions ``per`` (:meth:`predict_snapshot`), only the cells
        changed since the snapshot are predicted here; without them every cell is.

        Returns
        -------
        int
            Cells predicted under the lock.
        """
        with self._lock:
            if representation is not None:
                self.representation = representation
            self._predict = predict
            nx, ny = self._visit.shape
            if snap is None or per is None or snap.offset != self._off \
                    or snap.revision.shape != (nx, ny):
                cx, cy = np.nonzero(np.ones((nx, ny), dtype=bool))
            else:
                self._per = per.copy()
                cx, cy = np.nonzero(self._rev != snap.revision)
            if cx.size:
                self._per[:, cx, cy] = self._predict_cells(cx, cy, predict)
            return int(cx.size)

    # -------------------------------------------------------------- reading
    @property
    def n_clouds(self) -> int:
        """Clouds added."""
        return len(self._clouds)

    def points(self) -> np.ndarray:
        """All points added so far (M, 3)."""
        with self._lock:
            return (np.concatenate(self._clouds, axis=0) if self._clouds
                    else np.zeros((0, 3)))

    def current(self) -> TraversabilityMap:
        """The map now (:class:`~terragp.terrain.maps.TraversabilityMap`; a growing map: the
        cells of the lattice the clouds touched); its ``elevation`` is the mean point height
        of each cell (NaN without points)."""
        with self._lock:
            nx, ny = self._visit.shape
            if self.fixed:
                a0, a1, b0, b1 = 0, nx, 0, ny
            elif self._used is None:
                a0 = a1 = b0 = b1 = 0
            else:
                u = self._used
                a0, a1 = u[0] - self._off[0], u[1] - self._off[0]
                b0, b1 = u[2] - self._off[1], u[3] - self._off[1]
            per = self._per[:, a0:a1, b0:b1].copy()
            npts = self._npts[a0:a1, b0:b1]
            with np.errstate(invalid="ignore", divide="ignore"):
                elev = np.where(npts > 0, self._zsum[a0:a1, b0:b1] / npts, np.nan)
            off = (self._off[0] + a0, self._off[1] + b0)
            n_points = int(sum(c.shape[0] for c in self._clouds))
        xs = self._anchor[0] + (np.arange(per.shape[1]) + off[0] + 0.5) * self.res
        ys = self._anchor[1] + (np.arange(per.shape[2]) + off[1] + 0.5) * self.res
        seen = np.any(np.isfinite(per), axis=0)
        worst = np.full(seen.shape, np.nan)
        best = np.full(seen.shape, np.nan)
        worst[seen] = np.nanmax(per[:, seen], axis=0)
        best[seen] = np.nanmin(per[:, seen], axis=0)
        ent = np.where(seen, normalized_entropy(np.nan_to_num(worst)), np.nan)
        return TraversabilityMap(xs, ys, worst, ent, float(self.headings[0]), elevation=elev,
                                 n_points=n_points, probability_best=best,
                                 probability_per_heading=per, headings_rad=self.headings.copy())
