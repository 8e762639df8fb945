"""Map patches cut by visit (issue 10): drift between two visits must not draw a false step."""

from __future__ import annotations

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.terrain.maps import map_patches, map_patches_by_visit, traversability_map
from terragp.terrain.patches import PatchConfig


def _flat_clouds(n_frames: int, z: float, x0: float, seed: int, n: int = 4000) -> list:
    """Clouds of flat ground at height ``z``, each a 3 m square sliding along x from ``x0``."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_frames):
        xy = rng.uniform(0, 3.0, size=(n, 2)) + [x0 + 0.1 * k, -1.5]
        out.append(np.column_stack([xy, z + rng.normal(0, 0.003, n)]))
    return out


def _two_visits():
    """The same flat ground seen twice; the second visit's odometry drifted 0.3 m up (a VO
    height drift), so all clouds together show a 0.3 m mixture in every cell."""
    first = _flat_clouds(20, 0.0, 0.0, seed=1)
    second = _flat_clouds(20, 0.3, 0.0, seed=2)
    clouds = first + second
    stamps = np.arange(len(clouds), dtype=np.int64) * 100_000_000 + 10**18
    return clouds, stamps


def _roughness(h: np.ndarray) -> np.ndarray:
    """max - min of a patch's cell heights (a crude 'step' classifier's input)."""
    return np.nanmax(h, axis=1) - np.nanmin(h, axis=1)


def test_visit_patches_do_not_mix_the_drift_of_two_visits():
    clouds, stamps = _two_visits()
    cfg = PatchConfig(history_frames=20)
    ext = (1.5, 3.5, -0.5, 0.5)
    allp = map_patches(np.concatenate(clouds), cfg, resolution_m=0.5, extent=ext, n_headings=1)
    vis = map_patches_by_visit(clouds, stamps, cfg, resolution_m=0.5, extent=ext, n_headings=1,
                               choose="last")
    ha, hv = allp.heights[0], vis.heights[0]
    ok = np.all(np.isfinite(hv), axis=1) & np.all(np.isfinite(ha), axis=1)
    assert ok.sum() >= 4
    # all clouds at once: cells take medians of a 50/50 mixture, patches flicker between heights
    # by visit: every patch is one flat visit (about 0.01 m of noise)
    assert np.max(_roughness(hv[ok])) < 0.05
    # the cell's visit is the second one (its clouds are the latest), stamps recorded
    assert np.all(vis.cell_stamp_ns[ok] >= stamps[20])
    assert allp.cell_stamp_ns is None


def test_densest_visit_is_the_closest_view():
    clouds, stamps = _two_visits()
    # the first visit sees the cells with 4x the points
    clouds = [np.repeat(c, 4, axis=0) if k < 20 else c for k, c in enumerate(clouds)]
    vis = map_patches_by_visit(clouds, stamps, PatchConfig(history_frames=20), resolution_m=0.5,
                               extent=(1.5, 3.5, -0.5, 0.5), n_headings=1, choose="densest")
    seen = vis.cell_stamp_ns > 0
    assert seen.any() and np.all(vis.cell_stamp_ns[seen] < stamps[20])


def test_fallback_fills_what_the_visit_cannot():
    # one cloud per 'visit' window: each window too sparse for a complete patch, all together not
    rng = np.random.default_rng(0)
    clouds = [np.column_stack([rng.uniform(0, 3, (60, 2)) - [0, 1.5], np.zeros(60)])
              for _ in range(30)]
    stamps = np.arange(30, dtype=np.int64) + 1
    cfg = PatchConfig(history_frames=1)
    kw = dict(resolution_m=0.5, extent=(1.0, 2.0, -0.5, 0.5), n_headings=2)
    nofb = map_patches_by_visit(clouds, stamps, cfg, fallback=False, **kw)
    fb = map_patches_by_visit(clouds, stamps, cfg, fallback=True, **kw)
    full = map_patches(np.concatenate(clouds), cfg, **kw)
    assert not np.all(np.isfinite(nofb.heights))
    np.testing.assert_array_equal(np.isfinite(fb.heights), np.isfinite(full.heights))


def test_a_map_from_visit_patches_predicts_like_any_other():
    clouds, stamps = _two_visits()
    vis = map_patches_by_visit(clouds, stamps, PatchConfig(history_frames=20), resolution_m=0.5,
                               extent=(1.5, 3.5, -0.5, 0.5), n_headings=4, choose="last")
    m = traversability_map(None, lambda h: np.clip(_roughness(h), 0, 1), patches=vis)
    assert m.probability.shape == (vis.x_m.size, vis.y_m.size)
    assert np.nanmax(m.probability) < 0.05


def test_bad_input_is_refused():
    clouds, stamps = _two_visits()
    with pytest.raises(InputError, match="stamps"):
        map_patches_by_visit(clouds, stamps[:-1])
    with pytest.raises(InputError, match="time order"):
        map_patches_by_visit(clouds, stamps[::-1])
    with pytest.raises(InputError, match="no cloud"):
        map_patches_by_visit([], np.zeros(0))
    with pytest.raises(InputError, match="choose"):
        map_patches_by_visit(clouds, stamps, choose="first")
