"""The live map (one cloud at a time) is the offline map cut by visit, on the same grid."""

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


def _live(model, clouds, stamps, extent=None, predict=True):
    lm = LiveTraversabilityMap(model.patch_config, model.representation,
                               model.predict_proba if predict else None, 0.5, extent)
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
