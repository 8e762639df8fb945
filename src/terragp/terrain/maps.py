"""A traversability map of the whole demonstration area: probability and normalized entropy.

Every cell of a regular grid (cell side ``resolution_m``, as ``nav_msgs/MapMetaData``) over the
mapped area is a hypothetical robot pose at each of ``n_headings`` headings (default
:data:`DEFAULT_N_HEADINGS` = 8, ``heading_rad + 2 pi k / K`` in ``odom``); each pose's
cell-height patch is cut in the robot's frame (so the patch turns with the heading) from clouds
placed by the odometry, and a trained classifier gives p(untraversable) per heading. Which
clouds: :func:`map_demonstration` and the reproduction cut each cell **by visit**
(:func:`map_patches_by_visit`: the ``history_frames`` clouds up to the one that saw the cell
best, as a training patch is cut from the clouds before its pose), so that odometry drift
between two visits of a place never draws a false step into one patch; :func:`map_patches` and
:func:`traversability_map` on a point array cut from all points at once.

The map's ``probability`` is the **worst heading** (the largest p among the headings
with a complete patch: what a conservative costmap needs), ``probability_best`` the best one,
``probability_per_heading`` all of them; ``entropy`` is the normalized entropy (seed 000, Sec. V)
of ``probability``. A cell is NaN where no heading has a complete patch (never seen, or seen too
sparsely). The cost is ``n_headings`` times the patches and predictions of one heading.

* :func:`traversability_map`: points and a classifier -> :class:`TraversabilityMap`;
* :func:`map_demonstration`: a log and a model file's model -> the map of the area it saw
  (``terragp traversability map --log`` and ``--bag`` compute it so; the caller draws it);
* :func:`elevation_grid`: the median point height of each map cell;
* :func:`map_extent`: the default area, robust to stray points.

The default area is the points' bounding box, cut down to a robust bound when a few stray
points lie far outside (one cloud point at 10 km would otherwise ask for a grid of 8 GiB): the
bound is the box of the points between the :data:`EXTENT_QUANTILE` and ``1 - EXTENT_QUANTILE``
quantiles, joined with the driven path, widened by :data:`EXTENT_MARGIN_M` or half its own size
(whichever is larger). A map is never larger than :data:`MAX_MAP_CELLS` cells; the error says
so, with the numbers, before anything is allocated.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from terragp._progress import in_chunks
from terragp._threads import limit_blas_threads
from terragp.errors import InputError
from terragp.logs import DemonstrationLog
from terragp.terrain.gestalt import gestalt_features
from terragp.terrain.model import TraversabilityModel
from terragp.terrain.patches import (
    PatchConfig,
    extract_patches_at_headings,
    placed_clouds,
)
from terragp.terrain.uncertainty import normalized_entropy

__all__ = [
    "DEFAULT_N_HEADINGS",
    "EXTENT_MARGIN_M",
    "EXTENT_QUANTILE",
    "MAP_CHUNK_CELLS",
    "MAX_MAP_CELLS",
    "MapPatches",
    "TraversabilityMap",
    "elevation_grid",
    "map_demonstration",
    "map_extent",
    "map_patches",
    "map_patches_by_visit",
    "traversability_map",
]

#: The most cells a map may have (1000 x 1000: a 500 m square at 0.5 m). Each cell's patch
#: takes about 400 bytes while the map is computed.
MAX_MAP_CELLS = 1_000_000
#: Map cells per prediction call of :func:`map_demonstration` (one step of its progress bar).
MAP_CHUNK_CELLS = 4096
#: Share of the points at each side left out of the robust bound of the default extent.
EXTENT_QUANTILE = 1e-3
#: The least widening of the robust bound (m): a stereo camera sees about this far.
EXTENT_MARGIN_M = 10.0
#: Headings per map cell (every 45 degrees).
DEFAULT_N_HEADINGS = 8
#: Map cells whose patches (at every heading) are cut and predicted together.
_PATCH_BLOCK = 16384


@dataclass(frozen=True)
class TraversabilityMap:
    """A grid of predictions.

    Attributes
    ----------
    x_m, y_m : ndarray of shape (nx,), (ny,)
        Cell centres in ``odom``.
    probability : ndarray of shape (nx, ny)
        p(untraversable) at the worst heading (the largest over the headings with a complete
        patch); NaN where no heading has one.
    entropy : ndarray of shape (nx, ny)
        Normalized entropy of ``probability``.
    heading_rad : float
        The first heading of the hypothetical poses (``headings_rad[0]``).
    elevation : ndarray of shape (nx, ny) or None
        Median point height of each cell (m; NaN where too few points), when computed.
    n_points : int
        Finite points the patches were cut from.
    probability_best : ndarray of shape (nx, ny) or None
        p(untraversable) at the best heading (the smallest); ``probability`` when None.
    probability_per_heading : ndarray of shape (K, nx, ny) or None
        p(untraversable) at each heading (NaN where that heading's patch is incomplete);
        ``probability[None]`` when None.
    headings_rad : ndarray of shape (K,) or None
        The headings in ``odom`` (rad); ``[heading_rad]`` when None.
    """

    x_m: np.ndarray
    y_m: np.ndarray
    probability: np.ndarray
    entropy: np.ndarray
    heading_rad: float = 0.0
    elevation: np.ndarray | None = None
    n_points: int = 0
    probability_best: np.ndarray | None = None
    probability_per_heading: np.ndarray | None = None
    headings_rad: np.ndarray | None = None

    @property
    def p_best(self) -> np.ndarray:
        """p(untraversable) at the best heading, (nx, ny)."""
        return self.probability if self.probability_best is None else self.probability_best

    @property
    def p_per_heading(self) -> np.ndarray:
        """p(untraversable) per heading, (K, nx, ny)."""
        return (self.probability[None] if self.probability_per_heading is None
                else self.probability_per_heading)

    @property
    def headings(self) -> np.ndarray:
        """Headings in ``odom`` (rad), (K,)."""
        return (np.array([self.heading_rad]) if self.headings_rad is None
                else np.asarray(self.headings_rad, dtype=float))

    @property
    def coverage(self) -> float:
        """Share of the cells with a prediction."""
        return float(np.mean(np.isfinite(self.probability)))


def map_extent(points: np.ndarray, path_xy: np.ndarray | None = None
               ) -> tuple[float, float, float, float]:
    """The default map area ``(xmin, xmax, ymin, ymax)``: the bounding box of ``points``,
    cut down to a robust bound where stray points lie far outside it.

    Parameters
    ----------
    points : ndarray of shape (M, 3) or (M, 2)
        Finite points in ``odom``.
    path_xy : ndarray of shape (T, 2), optional
        The driven path, always inside the robust bound.

    The robust bound is the box of the points between the :data:`EXTENT_QUANTILE` and
    ``1 - EXTENT_QUANTILE`` quantiles (joined with ``path_xy``), widened on each side by
    :data:`EXTENT_MARGIN_M` or half its width, whichever is larger; the extent is the bounding
    box of the points inside it. On a cloud without stray points that is the bounding box of
    all points, unchanged.
    """
    xy = np.asarray(points, dtype=float)[:, :2]
    lo, hi = np.quantile(xy, [EXTENT_QUANTILE, 1.0 - EXTENT_QUANTILE], axis=0)
    if path_xy is not None and np.size(path_xy):
        path = np.asarray(path_xy, dtype=float)[:, :2]
        path = path[np.all(np.isfinite(path), axis=1)]
        if path.size:
            lo, hi = np.minimum(lo, path.min(axis=0)), np.maximum(hi, path.max(axis=0))
    margin = np.maximum(EXTENT_MARGIN_M, 0.5 * (hi - lo))
    inside = xy[np.all((xy >= lo - margin) & (xy <= hi + margin), axis=1)]
    box_lo, box_hi = inside.min(axis=0), inside.max(axis=0)  # the quantile box is inside
    return float(box_lo[0]), float(box_hi[0]), float(box_lo[1]), float(box_hi[1])


def _grid_axes(extent: tuple[float, float, float, float],
               resolution_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres along x and y; :class:`InputError` above :data:`MAX_MAP_CELLS` cells."""
    e = [float(v) for v in extent]
    if len(e) != 4 or not all(np.isfinite(e)):
        raise InputError(f"the map extent {tuple(extent)} must be four finite numbers "
                         f"(xmin, xmax, ymin, ymax) in m")
    n = [max(0, int(np.ceil((e[2 * k + 1] - e[2 * k]) / resolution_m - 0.5))) for k in (0, 1)]
    if n[0] * n[1] > MAX_MAP_CELLS:
        raise InputError(
            f"the map would have {n[0]} x {n[1]} = {n[0] * n[1]} cells of {resolution_m} m over "
            f"x {e[0]:.6g}..{e[1]:.6g} m, y {e[2]:.6g}..{e[3]:.6g} m, which exceeds the limit of "
            f"{MAX_MAP_CELLS} cells; pass a coarser resolution_m (--resolution-m) or a smaller "
            f"extent")
    xs = np.arange(e[0] + 0.5 * resolution_m, e[1], resolution_m)
    ys = np.arange(e[2] + 0.5 * resolution_m, e[3], resolution_m)
    return xs, ys


@dataclass(frozen=True)
class MapPatches:
    """The cell-height patches of every map cell at every heading, cut once.

    A map costs mostly the cutting of its patches (for a GESTALT model nearly all of it); maps
    of several models over the same points and grid (the reproduction maps every method, then
    every refit of asking for help) can share one :func:`map_patches` through
    ``traversability_map(..., patches=)``. The array holds ``K x cells x n^2`` floats: meant for
    maps of moderate size, the blockwise default of :func:`traversability_map` for the largest.

    Attributes
    ----------
    x_m, y_m : ndarray
        Cell centres.
    headings_rad : ndarray of shape (K,)
    heights : ndarray of shape (K, nx * ny, n_cells ** 2)
        NaN rows where the patch is incomplete.
    config : PatchConfig
    n_points : int
    cell_stamp_ns : ndarray of shape (nx * ny,), int64, or None
        Patches cut by visit (:func:`map_patches_by_visit`): the stamp of the last cloud of the
        window each cell's patches were cut from (the odometry at that time placed them), 0
        where no cloud saw the cell; None when cut from all points at once.
    """

    x_m: np.ndarray
    y_m: np.ndarray
    headings_rad: np.ndarray
    heights: np.ndarray
    config: PatchConfig
    n_points: int
    cell_stamp_ns: np.ndarray | None = None


def _map_grid(points: np.ndarray, config: PatchConfig | None, resolution_m: float,
              extent: tuple[float, float, float, float] | None, heading_rad: float,
              n_headings: int):
    """Checked points, the grid's axes and cell poses and the headings of a map."""
    cfg = config or PatchConfig()
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"points must be (M, 3), got {P.shape}")
    P = P[np.all(np.isfinite(P), axis=1)]
    if P.shape[0] == 0:
        raise InputError("no finite points to map (empty or all-NaN cloud)")
    if not resolution_m > 0:
        raise InputError(f"resolution_m={resolution_m} must be > 0")
    if isinstance(n_headings, bool) or not isinstance(n_headings, (int, np.integer)) \
            or n_headings < 1:
        raise InputError(f"n_headings={n_headings!r} must be an integer >= 1")
    if extent is None:
        extent = map_extent(P)
    xs, ys = _grid_axes(extent, resolution_m)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pos = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    if cfg.height_reference == "pose":
        raise InputError("a map needs PatchConfig(height_reference='support'): map poses have no "
                         "robot height of their own")
    headings = float(heading_rad) + 2.0 * np.pi * np.arange(int(n_headings)) / int(n_headings)
    return cfg, P, xs, ys, pos, headings


def map_patches(points: np.ndarray, config: PatchConfig | None = None, resolution_m: float = 0.5,
                extent: tuple[float, float, float, float] | None = None,
                heading_rad: float = 0.0,
                n_headings: int = DEFAULT_N_HEADINGS) -> MapPatches:
    """Cut the patches of every cell of a map at every heading once (:class:`MapPatches`;
    parameters and errors as :func:`traversability_map`)."""
    cfg, P, xs, ys, pos, headings = _map_grid(points, config, resolution_m, extent, heading_rad,
                                              n_headings)
    H = np.full((headings.size, pos.shape[0], cfg.n_cells ** 2), np.nan)
    for a in range(0, pos.shape[0], _PATCH_BLOCK):
        b = min(a + _PATCH_BLOCK, pos.shape[0])
        H[:, a:b], _ = extract_patches_at_headings(P, pos[a:b], headings, cfg)
    return MapPatches(xs, ys, headings, H, cfg, int(P.shape[0]))


def map_patches_by_visit(clouds: Sequence[np.ndarray], stamp_ns: np.ndarray,
                         config: PatchConfig | None = None, resolution_m: float = 0.5,
                         extent: tuple[float, float, float, float] | None = None,
                         heading_rad: float = 0.0,
                         n_headings: int = DEFAULT_N_HEADINGS, choose: str = "densest",
                         fallback: bool = True) -> MapPatches:
    """Cut every map cell's patches from one visit: the clouds the robot had when it last saw
    the cell, as the training patches are cut.

    A training patch is cut from the last ``config.history_frames`` clouds before its pose
    (:func:`terragp.terrain.build_patch_set`), so odometry drift between visits never meets in
    one patch. Cutting the map from all clouds at once (:func:`map_patches`) does meet it: where
    the robot came back with a few decimetres of drift, the ground of the two visits lies
    side by side at different heights and the patch shows a step that is not there. Here each
    cell has one *visit cloud*: the cloud with the most points inside the cell
    (``choose="densest"``, its closest view) or the latest one with any (``"last"``, what a live
    map would hold); its patches at every heading are cut from that cloud and the
    ``history_frames - 1`` clouds before it (one visit, one drift). A (cell, heading) whose
    visit leaves its patch incomplete is cut from all clouds instead (``fallback``), so the
    map covers what :func:`map_patches` covers. ``cell_stamp_ns`` records the visit cloud's
    stamp: the odometry pose of that time is where the cell was placed (what
    :func:`terragp.evaluation.traversability_mapscore` uses to bring the ground truth into the
    map's frame).

    Parameters
    ----------
    clouds : sequence of ndarray of shape (M_k, 3)
        Gravity-aligned clouds placed in ``odom``, in time order
        (:func:`terragp.terrain.placed_clouds`).
    stamp_ns : ndarray of shape (len(clouds),)
        Their stamps.
    config, resolution_m, extent, heading_rad, n_headings
        As :func:`traversability_map`.
    choose : {"densest", "last"}
        Each cell's visit cloud.
    fallback : bool
        Cut from all clouds what the visit leaves incomplete.

    Returns
    -------
    MapPatches
        With ``cell_stamp_ns``.
    """
    if choose not in ("densest", "last"):
        raise InputError(f"choose={choose!r}; expected 'densest' or 'last'")
    if len(clouds) == 0:
        raise InputError("no cloud to map")
    st = np.asarray(stamp_ns, dtype=np.int64).ravel()
    if st.size != len(clouds):
        raise InputError(f"{len(clouds)} clouds but {st.size} stamps")
    if np.any(np.diff(st) < 0):
        raise InputError("the clouds must be in time order (stamps non-decreasing)")
    cl = [np.asarray(c, dtype=float) for c in clouds]
    cl = [c[np.all(np.isfinite(c), axis=1)] if c.ndim == 2 and c.shape[1] == 3 else c
          for c in cl]
    for k, c in enumerate(cl):
        if c.ndim != 2 or c.shape[1] != 3:
            raise InputError(f"cloud {k} must be (M, 3), got {c.shape}")
    cfg, P, xs, ys, pos, headings = _map_grid(np.concatenate(cl, axis=0), config, resolution_m,
                                              extent, heading_rad, n_headings)
    nx, ny = xs.size, ys.size
    last = np.full(nx * ny, -1, dtype=np.int64)
    most = np.zeros(nx * ny, dtype=np.int64)
    if nx and ny:
        ox, oy = xs[0] - 0.5 * resolution_m, ys[0] - 0.5 * resolution_m
        for k, c in enumerate(cl):  # the visit's cloud of each cell (``choose``)
            ix = np.floor((c[:, 0] - ox) / resolution_m).astype(np.int64)
            iy = np.floor((c[:, 1] - oy) / resolution_m).astype(np.int64)
            ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
            cid, n = np.unique(ix[ok] * ny + iy[ok], return_counts=True)
            if choose == "last":
                last[cid] = k
            else:  # the cloud with the most points in the cell (ties: the latest)
                better = n >= most[cid]
                last[cid[better]] = k
                most[cid[better]] = n[better]
    H = np.full((headings.size, pos.shape[0], cfg.n_cells ** 2), np.nan)
    r = cfg.half_m * np.sqrt(2.0)
    boxes = np.array([[*c[:, :2].min(0), *c[:, :2].max(0)] if c.shape[0] else [np.inf] * 2
                      + [-np.inf] * 2 for c in cl])
    for k in np.unique(last[last >= 0]):
        cells = np.flatnonzero(last == k)
        lo = pos[cells, :2].min(axis=0) - r
        hi = pos[cells, :2].max(axis=0) + r
        a = max(0, int(k) - cfg.history_frames + 1)
        parts = []
        for j in range(a, int(k) + 1):
            b = boxes[j]
            if b[2] < lo[0] or b[3] < lo[1] or b[0] > hi[0] or b[1] > hi[1]:
                continue
            c = cl[j]
            m = ((c[:, 0] >= lo[0]) & (c[:, 0] <= hi[0]) & (c[:, 1] >= lo[1])
                 & (c[:, 1] <= hi[1]))
            parts.append(c[m])
        local = np.concatenate(parts, axis=0) if parts else np.zeros((0, 3))
        if local.shape[0]:
            H[:, cells], _ = extract_patches_at_headings(local, pos[cells], headings, cfg)
    if fallback:  # a (cell, heading) the visit leaves incomplete: cut from all clouds
        gap = np.flatnonzero(np.any(~np.all(np.isfinite(H), axis=2), axis=0))
        for a in range(0, gap.size, _PATCH_BLOCK):
            g = gap[a:a + _PATCH_BLOCK]
            Hg, _ = extract_patches_at_headings(P, pos[g], headings, cfg)
            miss = ~np.all(np.isfinite(H[:, g]), axis=2)
            sub = H[:, g]
            sub[miss] = Hg[miss]
            H[:, g] = sub
    cell_stamp = np.where(last >= 0, st[np.maximum(last, 0)], 0).astype(np.int64)
    return MapPatches(xs, ys, headings, H, cfg, int(P.shape[0]), cell_stamp_ns=cell_stamp)


def traversability_map(points: np.ndarray | None,
                       predict_proba: Callable[[np.ndarray], np.ndarray],
                       representation: str = "height", config: PatchConfig | None = None,
                       resolution_m: float = 0.5,
                       extent: tuple[float, float, float, float] | None = None,
                       heading_rad: float = 0.0,
                       n_headings: int = DEFAULT_N_HEADINGS,
                       patches: MapPatches | None = None) -> TraversabilityMap:
    """Predict traversability on a grid, at ``n_headings`` headings per cell.

    Parameters
    ----------
    points : ndarray of shape (M, 3)
        Gravity-aligned points in ``odom`` (ignored with ``patches``).
    predict_proba : callable
        Features (P, D) -> p(untraversable) (P,).
    representation : {"height", "gestalt"}
    config : PatchConfig, optional
    resolution_m : float
        Map cell size (m).
    extent : (xmin, xmax, ymin, ymax), optional
        Default: :func:`map_extent` of the points (their bounding box without stray points).
    heading_rad : float
        The first heading (rad in ``odom``); the others follow every ``2 pi / n_headings``.
    n_headings : int
        Headings per cell (>= 1). ``probability`` is the worst of them.
    patches : MapPatches, optional
        Patches already cut by :func:`map_patches` (then they define the grid, the headings and
        the patch configuration); by default they are cut here, a block of cells at a time.

    Raises
    ------
    InputError
        Bad points, resolution, representation or ``n_headings``, or a grid of more than
        :data:`MAX_MAP_CELLS` cells.
    """
    if representation not in ("height", "gestalt"):
        raise InputError(f"unknown representation {representation!r}; expected 'height' or "
                         "'gestalt'")
    if patches is None:
        if points is None:
            raise InputError("traversability_map needs points, or patches from map_patches")
        cfg, P, xs, ys, pos, headings = _map_grid(points, config, resolution_m, extent,
                                                  heading_rad, n_headings)
        n_points, n_cells = int(P.shape[0]), pos.shape[0]
    else:
        cfg, xs, ys, headings = patches.config, patches.x_m, patches.y_m, patches.headings_rad
        n_points, n_cells = patches.n_points, patches.heights.shape[1]
    per = np.full((headings.size, n_cells), np.nan)
    for a in range(0, n_cells, _PATCH_BLOCK):  # a block of cells at a time: bounded memory
        b = min(a + _PATCH_BLOCK, n_cells)
        if patches is None:
            h, _ = extract_patches_at_headings(P, pos[a:b], headings, cfg)  # (K, B, n*n)
        else:
            h = patches.heights[:, a:b]
        h = h.reshape(-1, h.shape[-1])
        ok = np.all(np.isfinite(h), axis=1)
        if ok.any():
            feats = (h[ok] if representation == "height"
                     else gestalt_features(h[ok], cfg.cell_size_m))
            block = np.full(h.shape[0], np.nan)
            block[ok] = _predict_distinct(predict_proba, feats)
            per[:, a:b] = block.reshape(headings.size, b - a)
    shape = (xs.size, ys.size)
    seen = np.any(np.isfinite(per), axis=0)
    worst = np.full(n_cells, np.nan)
    best = np.full(n_cells, np.nan)
    worst[seen] = np.nanmax(per[:, seen], axis=0)  # the conservative layer
    best[seen] = np.nanmin(per[:, seen], axis=0)
    ent = np.where(seen, normalized_entropy(np.nan_to_num(worst)), np.nan)
    return TraversabilityMap(xs, ys, worst.reshape(shape), ent.reshape(shape),
                             float(headings[0]), n_points=n_points,
                             probability_best=best.reshape(shape),
                             probability_per_heading=per.reshape((headings.size,) + shape),
                             headings_rad=headings)


def _predict_distinct(predict_proba: Callable[[np.ndarray], np.ndarray],
                      feats: np.ndarray) -> np.ndarray:
    """``predict_proba(feats)``, each distinct row (to 1e-9) predicted once.

    GESTALT statistics hardly depend on the heading (slope, roughness and step of the same
    cells; at multiples of 90 degrees the cells are the same, permuted), so of 8 headings about
    2 give distinct rows: predicting those only cuts the map's cost about 4-fold for the
    GESTALT methods, and changes a prediction by at most what a 1e-9 change of its input does.
    """
    key = np.round(feats, 9)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    if first.size > 0.9 * feats.shape[0]:  # hardly any repeats (cell heights): predict all
        return np.asarray(predict_proba(feats), dtype=float)
    return np.asarray(predict_proba(feats[first]), dtype=float)[inverse.ravel()]


def elevation_grid(points: np.ndarray, x_m: np.ndarray, y_m: np.ndarray, resolution_m: float,
                   min_points: int) -> np.ndarray:
    """Median height of the points in each map cell.

    Parameters
    ----------
    points : ndarray of shape (M, 3)
    x_m, y_m : ndarray of shape (nx,), (ny,)
        Cell centres.
    resolution_m : float
        Cell size.
    min_points : int
        Cells with fewer points are NaN.

    Returns
    -------
    ndarray of shape (nx, ny)
    """
    nx, ny = x_m.size, y_m.size
    ox, oy = x_m[0] - 0.5 * resolution_m, y_m[0] - 0.5 * resolution_m
    ix = np.floor((points[:, 0] - ox) / resolution_m).astype(np.int64)
    iy = np.floor((points[:, 1] - oy) / resolution_m).astype(np.int64)
    ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    cid, z = ix[ok] * ny + iy[ok], points[ok, 2]
    out = np.full(nx * ny, np.nan)
    if cid.size == 0:
        return out.reshape(nx, ny)
    order = np.lexsort((z, cid))
    cid, z = cid[order], z[order]
    cnt = np.bincount(cid, minlength=nx * ny)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    has = cnt >= max(1, int(min_points))
    lo = start[has] + (cnt[has] - 1) // 2
    hi = start[has] + cnt[has] // 2
    out[has] = 0.5 * (z[lo] + z[hi])
    return out.reshape(nx, ny)


def map_demonstration(log: DemonstrationLog, model: TraversabilityModel, *,
                      resolution_m: float = 0.5,
                      extent: tuple[float, float, float, float] | None = None,
                      heading_rad: float = 0.0, elevation: bool = False,
                      n_headings: int = DEFAULT_N_HEADINGS,
                      patches_from: str = "visit") -> TraversabilityMap:
    """The traversability map of the area a demonstration saw, with a trained model.

    The clouds of ``log``, gravity-aligned and placed by the odometry
    (:func:`terragp.terrain.placed_clouds`), give every cell's patch, cut with the model's own
    patch settings: by default from the clouds of the cell's last visit, as the training patches
    are (:func:`map_patches_by_visit`), or from all clouds at once (``patches_from="all"``);
    the model gives p(untraversable) (one BLAS thread).

    Parameters
    ----------
    log : DemonstrationLog
        Clouds, odometry and IMU (a log file or a bag read by :mod:`terragp.io`).
    model : TraversabilityModel
        :func:`terragp.terrain.load_traversability_model`'s model.
    resolution_m : float
        Map cell size (m).
    extent : (xmin, xmax, ymin, ymax), optional
        Area in ``odom``; default :func:`map_extent` of all points and the driven path (the
        bounding box of the points without stray ones).
    heading_rad : float
        The first heading of the hypothetical poses.
    n_headings : int
        Headings per cell (the map's ``probability`` is the worst).
    elevation : bool
        Also fill ``TraversabilityMap.elevation`` (median point height per cell).
    patches_from : {"visit", "all"}
        Cut each cell's patches from its last visit's clouds, or from all clouds.

    Returns
    -------
    TraversabilityMap

    Raises
    ------
    InputError
        ``resolution_m`` not positive, no finite point, a model trained with
        ``height_reference="pose"``, or a grid of more than :data:`MAX_MAP_CELLS` cells.
    """
    if not resolution_m > 0:
        raise InputError(f"resolution_m={resolution_m} must be > 0")
    if patches_from not in ("visit", "all"):
        raise InputError(f"patches_from={patches_from!r}; expected 'visit' or 'all'")
    clouds, stamps = placed_clouds(log)
    pts = np.concatenate(clouds, axis=0)
    if extent is None:
        finite = pts[np.all(np.isfinite(pts), axis=1)]
        if finite.shape[0]:
            extent = map_extent(finite, np.asarray(log.odometry.position)[:, :2])
    with limit_blas_threads(1):
        # a progress bar over the cells on a terminal (one predict_proba call per 4096 cells)
        predict = in_chunks(model.predict_proba, "map cells", MAP_CHUNK_CELLS, "cell")
        grid = (map_patches_by_visit(clouds, stamps, model.patch_config, float(resolution_m),
                                     extent, float(heading_rad), n_headings)
                if patches_from == "visit" else None)
        tmap = traversability_map(pts, predict, model.representation,
                                  model.patch_config, resolution_m=float(resolution_m),
                                  extent=extent, heading_rad=float(heading_rad),
                                  n_headings=n_headings, patches=grid)
    if not elevation or tmap.x_m.size == 0 or tmap.y_m.size == 0:
        return tmap
    elev = elevation_grid(pts, tmap.x_m, tmap.y_m, float(resolution_m),
                          model.patch_config.min_points_per_cell)
    return replace(tmap, elevation=elev)
