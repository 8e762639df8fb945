"""Every heading (issue 10): the map's worst / best / per-heading layers, the 180-degree patch
symmetry the training assumption rests on, and that assumption checked on the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from terragp.errors import InputError
from terragp.sim import make_arena
from terragp.sim.arena import ArenaConfig
from terragp.terrain.maps import DEFAULT_N_HEADINGS, traversability_map
from terragp.terrain.patches import PatchConfig, extract_patches


def _ridge(seed: int = 0, n: int = 60_000) -> np.ndarray:
    """Ground with a 0.3 m wall along y = 0 for x > 0 (a wall crossed when driving along y)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-6.0, 6.0, size=(n, 2))
    z = np.where((np.abs(xy[:, 1]) < 0.15) & (xy[:, 0] > 0), 0.3, 0.0) + rng.normal(0, 0.005, n)
    return np.column_stack([xy, z])


def _front_minus_back(h: np.ndarray) -> np.ndarray:
    """A directional 'classifier': p grows with the front row's height over the back row's."""
    g = h.reshape(len(h), 5, 5)  # [forward u, left v]
    return 1.0 / (1.0 + np.exp(-20.0 * (g[:, -1].mean(axis=1) - g[:, 0].mean(axis=1))))


def test_default_is_eight_headings_and_the_layers_agree():
    m = traversability_map(_ridge(), _front_minus_back, resolution_m=1.0,
                           extent=(-5, 5, -5, 5))
    assert DEFAULT_N_HEADINGS == 8
    np.testing.assert_allclose(m.headings, np.arange(8) * np.pi / 4)
    per = m.p_per_heading
    assert per.shape == (8,) + m.probability.shape
    seen = np.isfinite(per).any(axis=0)
    np.testing.assert_array_equal(np.isfinite(m.probability), seen)
    np.testing.assert_array_equal(m.probability[seen], np.nanmax(per[:, seen], axis=0))
    np.testing.assert_array_equal(m.p_best[seen], np.nanmin(per[:, seen], axis=0))
    assert np.all(m.p_best[seen] <= m.probability[seen])


def test_worst_heading_sees_a_wall_that_one_heading_misses():
    P = _ridge()
    one = traversability_map(P, _front_minus_back, resolution_m=0.5, extent=(0.5, 4, -1, 1),
                             n_headings=1)
    every = traversability_map(P, _front_minus_back, resolution_m=0.5, extent=(0.5, 4, -1, 1))
    iy = np.argmin(np.abs(every.y_m + 0.5))  # cells just south of the wall: it is ahead at +y
    assert np.nanmax(one.probability[:, iy]) < 0.6  # heading +x: the wall runs alongside
    assert np.nanmin(every.probability[:, iy]) > 0.7  # heading +y (pi / 2) faces it
    np.testing.assert_array_equal(one.probability, one.p_best)
    np.testing.assert_array_equal(one.p_per_heading[0], one.probability)


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "8"])
def test_bad_heading_count_is_refused(bad):
    with pytest.raises(InputError, match="n_headings"):
        traversability_map(_ridge(n=500), _front_minus_back, n_headings=bad)


def test_opposite_heading_reverses_the_patch():
    """A patch at yaw + pi is the patch at yaw with both axes reversed (cell (i, j) ->
    (n-1-i, n-1-j)): the same terrain seen by a robot facing the other way."""
    P = _ridge(1)
    rng = np.random.default_rng(2)
    pos = np.column_stack([rng.uniform(-3, 3, (40, 2)), np.zeros(40)])
    yaw = rng.uniform(-np.pi, np.pi, 40)
    cfg = PatchConfig()
    a, _ = extract_patches(P, pos, yaw, cfg)
    b, _ = extract_patches(P, pos, yaw + np.pi, cfg)
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    assert ok.sum() > 30
    np.testing.assert_allclose(b[ok], a[ok][:, ::-1], atol=1e-9)


def test_simulator_ground_truth_is_symmetric_under_a_half_turn():
    """The assumption behind using a labelled patch at the opposite heading: the robot's
    footprint is symmetric, so a pose and its half-turn have the same ground truth."""
    arena = make_arena(ArenaConfig(size_m=16.0), random_state=3)
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-7, 7, 3000), rng.uniform(-7, 7, 3000)
    yaw = rng.uniform(-np.pi, np.pi, 3000)
    a = arena.assess(x, y, yaw).traversable
    assert 0 < a.mean() < 1
    np.testing.assert_array_equal(a, arena.assess(x, y, yaw + np.pi).traversable)
    # ... but not under a quarter turn: a pose safe at one heading need not be at every heading
    assert np.any(a != arena.assess(x, y, yaw + np.pi / 2).traversable)


def test_patches_at_headings_equal_one_heading_at_a_time():
    from terragp.terrain.patches import extract_patches_at_headings

    P = _ridge(3, n=20_000)
    rng = np.random.default_rng(4)
    pos = np.column_stack([rng.uniform(-3, 3, (25, 2)), rng.normal(0, 0.1, 25)])
    heads = np.array([0.3, 1.0, 2.5])
    for ref in ("support", "pose"):
        cfg = PatchConfig(height_reference=ref)
        h, c = extract_patches_at_headings(P, pos, heads, cfg)
        assert h.shape == (3, 25, 25)
        for k, yaw in enumerate(heads):
            hk, ck = extract_patches(P, pos, np.full(25, yaw), cfg)
            np.testing.assert_array_equal(h[k], hk)
            np.testing.assert_array_equal(c[k], ck)


def test_half_turn_is_the_opposite_heading_patch_and_feeds_the_fit():
    from terragp.terrain.patches import half_turn
    from terragp.terrain.training import fit_traversability

    P = _ridge(5, n=20_000)
    rng = np.random.default_rng(6)
    pos = np.column_stack([rng.uniform(-3, 3, (20, 2)), np.zeros(20)])
    yaw = rng.uniform(-np.pi, np.pi, 20)
    a, _ = extract_patches(P, pos, yaw)
    b, _ = extract_patches(P, pos, yaw + np.pi)
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    np.testing.assert_allclose(half_turn(a[ok]), b[ok], atol=1e-9)
    np.testing.assert_array_equal(half_turn(half_turn(a)), a)
    H = rng.normal(0, 0.02, (60, 25))
    H[:15, 20:] += 0.3  # a step in the front row: untraversable
    y = np.arange(60) < 15
    params = {"theta1": 1.0, "theta2": 0.1, "theta3": 3.0, "theta4": 1.0}
    fit = fit_traversability(H, y, "gpc_height", params=params, max_train=None, half_turn=True)
    assert fit.classifier.estimator_.X_train_.shape[0] == 120 and fit.train_index.size == 60
    plain = fit_traversability(H, y, "gpc_height", params=params, max_train=None)
    back = half_turn(H[:15])  # the step now behind the robot: seen only in the augmented fit
    assert fit.classifier.predict_proba(back).mean() > plain.classifier.predict_proba(back).mean()
    with pytest.raises(InputError, match="half_turn is for the cell-height methods"):
        fit_traversability(np.abs(H[:, :3]), y, "gpc_gestalt", params=params, half_turn=True)


def test_gestalt_map_predicts_each_distinct_row_once():
    rows = []

    def heuristic(f):
        rows.append(len(f))
        return np.clip(f[:, 2] / 0.3, 0, 1)

    m = traversability_map(_ridge(), heuristic, "gestalt", resolution_m=1.0,
                           extent=(-5, 5, -5, 5))
    n_seen = int(np.isfinite(m.p_per_heading).sum())
    assert sum(rows) < 0.5 * n_seen  # headings 90 degrees apart give the same statistics
    per = m.p_per_heading
    ok = np.isfinite(per[0]) & np.isfinite(per[2])
    np.testing.assert_allclose(per[0][ok], per[2][ok], atol=1e-6)


def test_a_map_from_patches_cut_once_equals_the_map_that_cuts_them():
    from terragp.terrain.maps import map_patches, traversability_map

    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-3, 3, 6000), rng.uniform(-3, 3, 6000),
                           0.05 * rng.standard_normal(6000)])
    pts[pts[:, 0] > 1.0, 2] += 0.4  # a step

    def predict(F):
        return 1.0 / (1.0 + np.exp(-10.0 * (np.abs(F).max(axis=1) - 0.2)))

    grid = map_patches(pts, resolution_m=0.5, extent=(-2, 2, -2, 2), n_headings=4)
    for rep in ("height", "gestalt"):
        direct = traversability_map(pts, predict, rep, resolution_m=0.5, extent=(-2, 2, -2, 2),
                                    n_headings=4)
        shared = traversability_map(None, predict, rep, patches=grid)
        assert direct.coverage > 0.3
        np.testing.assert_array_equal(shared.probability_per_heading,
                                      direct.probability_per_heading)
        np.testing.assert_array_equal(shared.x_m, direct.x_m)
        np.testing.assert_array_equal(shared.headings, direct.headings)
