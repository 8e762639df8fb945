"""The live map (one cloud at a time) is the offline map cut by visit, on the same grid: after
every cloud without a refresh budget, and after :meth:`flush` with one; the budget bounds what a
cloud cuts."""

from __future__ import annotations

import numpy as np
import pytest

from terragp.config import LabelConfig, PatchConfig
from terragp.errors import InputError
from terragp.sim.arena import ArenaConfig
from terragp.sim.arena_drive import DemonstrationConfig, simulate_demonstration
from terragp.terrain.classifiers import REPRESENTATION, TraversabilityClassifier
from terragp.terrain.live_map import LiveTraversabilityMap
from terragp.terrain.maps import map_demonstration
from terragp.terrain.model import TraversabilityModel
from terragp.terrain.patches import build_patch_set, placed_clouds

PARAMS = {"theta1": 0.5, "theta2": 0.3, "theta3": 3.0, "theta4": 0.3}


@pytest.fixture(scope="module")
def demo():
    log = simulate_demonstration(
        random_state=3, config=DemonstrationConfig(path_length_m=8.0, n_presses=1,
                                                   frame_spacing_m=0.5),
        arena_config=ArenaConfig(size_m=20.0, n_hills=4))
    ps = build_patch_set(log, show_progress=False)
    clf = TraversabilityClassifier("gpc_height", dict(PARAMS)).fit(
        ps.features(REPRESENTATION["gpc_height"]), ps.y)
    model = TraversabilityModel(clf, PatchConfig(), LabelConfig())
    clouds, stamps = placed_clouds(log)
    return log, model, clouds, stamps


def _live(model, clouds, stamps, extent=None, predict=True, refresh_points=None):
    lm = LiveTraversabilityMap(model.patch_config, model.representation,
                               model.predict_proba if predict else None, 0.5, extent,
                               refresh_points=refresh_points)
    for c, s in zip(clouds, stamps, strict=True):
        lm.add_cloud(c, s)
    return lm


def test_fixed_extent_gives_the_offline_map(demo):
    log, model, clouds, stamps = demo
    off = map_demonstration(log, model, resolution_m=0.5)
    r = 0.5
    ext = (off.x_m[0] - r / 2, off.x_m[-1] + r / 2, off.y_m[0] - r / 2, off.y_m[-1] + r / 2)
    live = _live(model, clouds, stamps, ext).current()
    assert np.allclose(live.x_m, off.x_m) and np.allclose(live.y_m, off.y_m)
    assert np.array_equal(np.isfinite(live.probability), np.isfinite(off.probability))
    assert np.isfinite(off.probability).sum() > 50
    assert np.nanmax(np.abs(live.probability - off.probability)) < 1e-9
    assert np.nanmax(np.abs(live.p_per_heading - off.p_per_heading)) < 1e-9


def test_growing_grid_is_the_offline_map_of_its_lattice(demo):
    log, model, clouds, stamps = demo
    live = _live(model, clouds, stamps).current()
    assert np.allclose((live.x_m - 0.25) / 0.5, np.round((live.x_m - 0.25) / 0.5))  # lattice
    ext = (live.x_m[0] - 0.25, live.x_m[-1] + 0.25, live.y_m[0] - 0.25, live.y_m[-1] + 0.25)
    off = map_demonstration(log, model, resolution_m=0.5, extent=ext)
    assert np.array_equal(np.isfinite(live.probability), np.isfinite(off.probability))
    assert np.nanmax(np.abs(live.probability - off.probability)) < 1e-9


def test_no_model_is_unknown_until_set(demo):
    log, model, clouds, stamps = demo
    lm = _live(model, clouds[:10], stamps[:10], predict=False)
    assert not np.isfinite(lm.current().probability).any()
    snap = lm.snapshot()
    per = lm.predict_snapshot(snap, model.predict_proba)
    lm.add_cloud(clouds[10], stamps[10])  # changes some cells after the snapshot
    lm.set_model(model.predict_proba, snap, per)
    ref = _live(model, clouds[:11], stamps[:11]).current()
    got = lm.current()
    assert np.array_equal(np.isfinite(got.probability), np.isfinite(ref.probability))
    assert np.nanmax(np.abs(got.probability - ref.probability)) < 1e-9


def test_bad_input(demo):
    _, model, clouds, stamps = demo
    lm = LiveTraversabilityMap(model.patch_config, "height", model.predict_proba)
    lm.add_cloud(clouds[1], stamps[1])
    with pytest.raises(InputError, match="time order"):
        lm.add_cloud(clouds[0], stamps[0])
    with pytest.raises(InputError, match=r"\(M, 3\)"):
        lm.add_cloud(np.zeros((3, 2)), stamps[2])
    with pytest.raises(InputError, match="height_reference"):
        LiveTraversabilityMap(PatchConfig(height_reference="pose"), "height", None)


def _same_map(a, b, tol=1e-12):
    assert np.array_equal(a.x_m, b.x_m) and np.array_equal(a.y_m, b.y_m)
    assert np.array_equal(np.isfinite(a.p_per_heading), np.isfinite(b.p_per_heading))
    assert np.nanmax(np.abs(a.p_per_heading - b.p_per_heading)) <= tol


def _spy_cuts(lm):
    """Record the cells of every cut of ``lm`` (a list per call)."""
    seen = []
    cut = lm._cut

    def spy(cells, clouds):
        seen.append(cells.copy())
        return cut(cells, clouds)
    lm._cut = spy
    return seen


def test_budget_bounds_each_cloud_and_flush_gives_the_exact_map(demo):
    log, model, clouds, stamps = demo
    exact = _live(model, clouds, stamps)
    assert exact.stale_cells == 0
    budget = 3000
    lm = LiveTraversabilityMap(model.patch_config, model.representation, model.predict_proba,
                               0.5, refresh_points=budget)
    cut = _spy_cuts(lm)
    stale = []
    for c, s in zip(clouds, stamps, strict=True):
        cut.clear()
        r = lm.add_cloud(c, s)
        stale.append(r["stale_cells"])
        assert r["stale_cells"] == lm.stale_cells
        # within the budget, or the one nearest cell alone
        assert r["cost_points"] <= budget or r["refreshed_cells"] == 1, r
        cells = {tuple(v) for v in np.concatenate(cut)} if cut else set()
        assert len(cells) == r["refreshed_cells"]  # only the refreshed cells are cut
        assert r["visit_cells"] <= r["refreshed_cells"]
        assert r["fallback_cells"] <= r["refreshed_cells"]
    assert max(stale) > 20  # the budget did hold cells back
    known = np.sum(np.isfinite(lm.current().probability))
    assert known < np.sum(np.isfinite(exact.current().probability))  # stale: not yet known
    f = lm.flush()
    assert f["stale_cells"] == 0 and lm.stale_cells == 0 and f["refreshed_cells"] == stale[-1]
    _same_map(lm.current(), exact.current())
    assert lm.flush()["refreshed_cells"] == 0  # nothing left


def test_refresh_takes_the_stale_cells_nearest_to_the_robot(demo):
    _, model, clouds, stamps = demo
    lm = LiveTraversabilityMap(model.patch_config, model.representation, model.predict_proba,
                               0.5, refresh_points=1)  # one cell per cloud
    robot = np.array([2.0, -1.0])
    for c, s in zip(clouds[:8], stamps[:8], strict=True):
        assert lm.add_cloud(c, s, robot_xy=robot)["refreshed_cells"] == 1
    cut = _spy_cuts(lm)
    for _ in range(3):
        sx, sy = np.nonzero(lm._stale())
        d = np.hypot(*(lm._centres(sx, sy)[:, :2] - robot).T)
        cut.clear()
        assert lm.refresh(1)["refreshed_cells"] == 1
        (cell,) = {tuple(v) for v in np.concatenate(cut)}
        here = d[(sx == cell[0]) & (sy == cell[1])]
        assert here.size == 1 and here[0] == d.min()


def test_budgeted_map_with_a_model_swap_then_flush(demo):
    _, model, clouds, stamps = demo
    lm = _live(model, clouds[:10], stamps[:10], predict=False, refresh_points=2000)
    snap = lm.snapshot()
    per = lm.predict_snapshot(snap, model.predict_proba)
    lm.add_cloud(clouds[10], stamps[10])
    lm.set_model(model.predict_proba, snap, per)
    lm.flush()
    _same_map(lm.current(), _live(model, clouds[:11], stamps[:11]).current())


def test_budget_input_errors(demo):
    _, model, clouds, stamps = demo
    for bad in (0, -5, 2.5, True):
        with pytest.raises(InputError, match="refresh_points"):
            LiveTraversabilityMap(model.patch_config, "height", None, refresh_points=bad)
    lm = LiveTraversabilityMap(model.patch_config, "height", None)
    with pytest.raises(InputError, match="robot_xy"):
        lm.add_cloud(clouds[0], stamps[0], robot_xy=[1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="max_points"):
        lm.refresh(0)


def test_the_node_maps_with_the_default_budget():
    from terragp.ros2.traversability_node import NodeSettings
    from terragp.terrain.live_map import DEFAULT_REFRESH_POINTS

    assert NodeSettings().refresh_points == DEFAULT_REFRESH_POINTS
