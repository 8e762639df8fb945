"""A traversability map of the whole demonstration area: probability and normalized entropy.

Every cell of a regular grid (cell side ``resolution_m``, as ``nav_msgs/MapMetaData``) over the
mapped area is a hypothetical robot pose at each of ``n_headings`` headings (default
:data:`DEFAULT_N_HEADINGS` = 8, ``heading_rad + 2 pi k / K`` in ``odom``); each pose's
cell-height patch is cut from all clouds of the log placed by the odometry
(:func:`terragp.terrain.global_points`), exactly as the training patches are (in the robot's
frame, so the patch turns with the heading), and a trained classifier gives p(untraversable) per
heading. The map's ``probability`` is the **worst heading** (the largest p among the headings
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

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from terragp._progress import in_chunks
from terragp._threads import limit_blas_threads
from terragp.errors import InputError
from terragp.logs import DemonstrationLog
from terragp.terrain.gestalt import gestalt_features
from terragp.terrain.model import TraversabilityModel
from terragp.terrain.patches import PatchConfig, extract_patches_at_headings, global_points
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
    """

    x_m: np.ndarray
    y_m: np.ndarray
    headings_rad: np.ndarray
    heights: np.ndarray
    config: PatchConfig
    n_points: int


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
                      n_headings: int = DEFAULT_N_HEADINGS) -> TraversabilityMap:
    """The traversability map of the area a demonstration saw, with a trained model.

    All clouds of ``log``, gravity-aligned and placed by the odometry
    (:func:`terragp.terrain.global_points`), give every cell's patch, cut with the model's own
    patch settings; the model gives p(untraversable) (one BLAS thread).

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
    pts = global_points(log)
    if extent is None:
        finite = pts[np.all(np.isfinite(pts), axis=1)]
        if finite.shape[0]:
            extent = map_extent(finite, np.asarray(log.odometry.position)[:, :2])
    with limit_blas_threads(1):
        # a progress bar over the cells on a terminal (one predict_proba call per 4096 cells)
        predict = in_chunks(model.predict_proba, "map cells", MAP_CHUNK_CELLS, "cell")
        tmap = traversability_map(pts, predict, model.representation,
                                  model.patch_config, resolution_m=float(resolution_m),
                                  extent=extent, heading_rad=float(heading_rad),
                                  n_headings=n_headings)
    if not elevation or tmap.x_m.size == 0 or tmap.y_m.size == 0:
        return tmap
    elev = elevation_grid(pts, tmap.x_m, tmap.y_m, float(resolution_m),
                          model.patch_config.min_points_per_cell)
    return replace(tmap, elevation=elev)
