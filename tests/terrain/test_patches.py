"""Cell-height patches, the labelled patch set and its bad inputs (seed 000, Sec. III-A)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from terragp.errors import InputError, OutputExistsError
from terragp.logs import DemonstrationLog, PointCloudFrame, PoseSeries
from terragp.sim import (
    ArenaConfig,
    DemonstrationConfig,
    arena_from_log,
    make_arena,
    simulate_demonstration,
)
from terragp.terrain import (
    LabelConfig,
    PatchConfig,
    PatchSet,
    build_patch_set,
    extract_patches,
    load_demonstration,
    save_demonstration,
)
from terragp.terrain.patches import half_turn


def _grid_cloud(fn, lo=-3.0, hi=3.0, step=0.04):
    g = np.arange(lo, hi, step)
    X, Y = np.meshgrid(g, g, indexing="ij")
    return np.stack([X.ravel(), Y.ravel(), fn(X.ravel(), Y.ravel())], axis=1)


def _reference_patch(points, x, y, z, yaw, n=5, cell=0.25, min_pts=3):
    """Slow loop oracle: median of each cell."""
    out = np.full(n * n, np.nan)
    c, s = np.cos(yaw), np.sin(yaw)
    half = 0.5 * n * cell
    for i in range(n):
        for j in range(n):
            vals = []
            for px, py, pz in points:
                u = c * (px - x) + s * (py - y)
                v = -s * (px - x) + c * (py - y)
                if -half + i * cell <= u < -half + (i + 1) * cell and \
                        -half + j * cell <= v < -half + (j + 1) * cell:
                    vals.append(pz)
            if len(vals) >= min_pts:
                out[i * n + j] = np.median(vals) - z
    return out


def test_medians_match_a_slow_loop():
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-1, 1, 1500), rng.uniform(-1, 1, 1500),
                         rng.normal(0, 0.1, 1500)])
    cfg = PatchConfig(height_reference="pose")
    h, c = extract_patches(P, np.array([[0.1, -0.05, 0.02]]), np.array([0.4]), cfg)
    ref = _reference_patch(P, 0.1, -0.05, 0.02, 0.4)
    np.testing.assert_allclose(h[0], ref, atol=1e-12)
    assert c.sum() <= 1500


def test_plane_heights_and_heading_alignment():
    P = _grid_cloud(lambda x, y: 0.2 * x)
    cfg = PatchConfig(height_reference="pose")
    h0, _ = extract_patches(P, np.array([[0.0, 0.0, 0.0]]), np.array([0.0]), cfg)
    G = h0[0].reshape(5, 5)
    np.testing.assert_allclose(G[:, 2], 0.2 * np.array([-0.5, -0.25, 0, 0.25, 0.5]), atol=0.01)
    # turned by 90 degrees the slope runs across the patch (rows are along the heading)
    h90, _ = extract_patches(P, np.array([[0.0, 0.0, 0.0]]), np.array([np.pi / 2]), cfg)
    np.testing.assert_allclose(h90[0].reshape(5, 5), -G.T, atol=0.01)


def test_support_reference_puts_flat_ground_at_the_origin():
    P = _grid_cloud(lambda x, y: np.full_like(x, 1.7))
    h, _ = extract_patches(P, np.array([[0.0, 0.0, 5.0]]), np.array([0.3]), PatchConfig())
    np.testing.assert_allclose(h, 0.0, atol=1e-12)


def test_empty_and_nan_clouds_raise():
    with pytest.raises(InputError, match="no finite points"):
        extract_patches(np.zeros((0, 3)), np.zeros((1, 3)), np.zeros(1))
    with pytest.raises(InputError, match="no finite points"):
        extract_patches(np.full((10, 3), np.nan), np.zeros((1, 3)), np.zeros(1))
    with pytest.raises(InputError, match=r"shape \(N, 3\)"):
        extract_patches(np.zeros((10, 2)), np.zeros((1, 3)), np.zeros(1))


def test_pose_outside_the_cloud_and_too_few_points():
    P = _grid_cloud(lambda x, y: 0 * x, -1.0, 1.0, 0.05)
    h, c = extract_patches(P, np.array([[20.0, 0.0, 0.0]]), np.array([0.0]))
    assert np.all(np.isnan(h)) and c.sum() == 0
    sparse = _grid_cloud(lambda x, y: 0 * x, -0.6, 0.6, 0.3)  # about 1 point per cell
    h2, c2 = extract_patches(sparse, np.zeros((1, 3)), np.zeros(1),
                             PatchConfig(min_points_per_cell=3))
    assert np.all(np.isnan(h2[c2 < 3]))


def test_patch_config_checks():
    with pytest.raises(InputError, match="height_reference"):
        PatchConfig(height_reference="robot")
    with pytest.raises(InputError, match="min_points_per_cell"):
        PatchConfig(min_points_per_cell=0)


# --- the whole chain on a tiny simulated demonstration ------------------------------------------

@pytest.fixture(scope="module")
def tiny_log() -> DemonstrationLog:
    arena = make_arena(ArenaConfig(size_m=14.0, resolution_m=0.05, n_hills=3,
                                   hill_slope_deg=(25.0, 40.0)), random_state=7)
    return simulate_demonstration(arena=arena,
                                  config=DemonstrationConfig(path_length_m=14.0, n_presses=2),
                                  random_state=7)


def test_patch_set_of_a_demonstration(tiny_log):
    ps = build_patch_set(tiny_log, arena=arena_from_log(tiny_log), show_progress=False)
    c = ps.counts
    assert c["kept"] == len(ps) > 100
    assert c["candidate_poses"] == (c["kept"] + c["dropped_below_density"]
                                    + c["dropped_outside_clouds"]
                                    + c["dropped_no_cloud_before_pose"])
    # the simulator takes a frame at the first pose and at every press: no labelled pose comes
    # before the first cloud
    assert c["dropped_no_cloud_before_pose"] == 0
    assert ps.heights.shape == (len(ps), 25) and np.all(np.isfinite(ps.heights))
    assert ps.gestalt.shape == (len(ps), 3)
    assert ps.meta["frames_per_s"] > 0
    if tiny_log.button_stamps_ns.size:
        assert ps.untraversable.sum() > 0
        # poses added ahead of a press carry the press's stamp and label
        assert np.all(ps.source[ps.untraversable] == 1)
    # driven patches match the simulator's ground truth almost always
    assert np.mean(ps.gt_untraversable[~ps.untraversable] == 0) > 0.95


def test_ground_truth_only_from_an_arena_given(tiny_log):
    """Without an arena the ground truth is unknown (-1), even for a simulated log: the
    simulator's ground truth is an argument of whoever scores against it, never guessed."""
    ps = build_patch_set(tiny_log, show_progress=False)
    assert len(ps) > 100 and np.all(ps.gt_untraversable == -1)


def test_patch_set_file_roundtrip(tiny_log, tmp_path):
    ps = build_patch_set(tiny_log, show_progress=False)
    f = ps.save(tmp_path / "ps.npz")
    back = PatchSet.load(f)
    np.testing.assert_array_equal(back.heights, ps.heights)
    assert back.counts == ps.counts
    with pytest.raises(OutputExistsError, match="--force"):
        ps.save(f)


def test_log_file_roundtrip(tiny_log, tmp_path):
    f = save_demonstration(tiny_log, tmp_path / "log.npz")
    back = load_demonstration(f)
    assert len(back.clouds) == len(tiny_log.clouds)
    np.testing.assert_allclose(back.clouds[3].points, tiny_log.clouds[3].points, atol=1e-5)
    np.testing.assert_array_equal(back.button_stamps_ns, tiny_log.button_stamps_ns)
    assert back.meta["arena"]["seed"] == 7


def _straight_log(clouds_fn, presses, n=60):
    """A robot driving along +x on flat ground, one cloud per step."""
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000
    pos = np.column_stack([0.1 * np.arange(n), np.zeros(n), np.zeros(n)])
    q = Rotation.identity(n).as_quat()
    clouds = [PointCloudFrame(int(ti), clouds_fn(p), "base_link")
              for ti, p in zip(t, pos, strict=True)]
    return DemonstrationLog(clouds, PoseSeries(t, pos, q), None, np.asarray(presses, np.int64),
                            np.eye(4))


def _ground_ahead(p):
    g = _grid_cloud(lambda x, y: 0 * x, -2.0, 4.0, 0.05)
    return g[(g[:, 0] > 0.5) & (np.abs(g[:, 1]) < 1.5)]  # in base_link: ground 0.5-4 m ahead


def test_all_empty_clouds_raise():
    log = _straight_log(lambda p: np.full((5, 3), np.nan), [])
    with pytest.raises(InputError, match="empty or all NaN"):
        build_patch_set(log, show_progress=False)


def test_press_at_log_start_and_without_poses_ahead_are_counted():
    log = _straight_log(_ground_ahead, [100_000_000, 1_000_000_000, 3_000_000_000])
    ps = build_patch_set(log, show_progress=False)
    skipped = ps.meta["skipped_presses"]
    assert [s["index"] for s in skipped] == [0]
    assert "log start" in skipped[0]["reason"]
    # the press at the very first pose has its poses ahead but no cloud before them... except
    # the first frame itself; whatever it yields is counted per press
    assert len(ps.meta["kept_per_press"]) == 3
    assert ps.meta["kept_per_press"][2] > 0
    log0 = _straight_log(_ground_ahead, [3_000_000_000])
    ps0 = build_patch_set(log0, label_config=LabelConfig(ahead_count=0), show_progress=False)
    assert "no poses ahead" in ps0.meta["skipped_presses"][0]["reason"]
    assert ps0.untraversable.sum() == 0


@settings(max_examples=25, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(-5, 5), st.floats(-np.pi, np.pi))
def test_patches_are_invariant_to_a_rigid_motion_of_cloud_and_pose(dx, dy, dz, th):
    rng = np.random.default_rng(3)
    P = np.column_stack([rng.uniform(-1, 1, 2000), rng.uniform(-1, 1, 2000),
                         rng.normal(0, 0.05, 2000)])
    pose = np.array([[0.05, -0.1, 0.0]])
    h0, c0 = extract_patches(P, pose, np.array([0.2]))
    c, s = np.cos(th), np.sin(th)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    t = np.array([dx, dy, dz])
    h1, c1 = extract_patches(P @ R.T + t, pose @ R.T + t, np.array([0.2 + th]))
    ok = np.abs(c0 - c1).sum() == 0  # a point on a cell border may switch cells by rounding
    if ok:
        np.testing.assert_allclose(h1, h0, atol=1e-9)
    assert np.abs(c0 - c1).sum() <= 4


def test_patch_set_at_every_heading(tiny_log):
    ps = build_patch_set(tiny_log, show_progress=False)
    ps4 = build_patch_set(tiny_log, show_progress=False, n_headings=4)
    assert ps.heights_at_headings is None and ps.features_at_headings("gestalt") is None
    np.testing.assert_array_equal(ps4.heights, ps.heights)  # the same patches kept
    H = ps4.heights_at_headings
    assert H.shape == (4, len(ps), 25)
    np.testing.assert_array_equal(H[0], ps.heights)
    # heading k is the patch of the pose turned by k pi/2: the half turn is the reversed patch
    both = np.all(np.isfinite(H[2]), axis=1)
    assert both.mean() > 0.9
    assert np.median(np.abs(H[2][both] - half_turn(ps.heights[both]))) < 1e-9
    assert np.median(np.abs(H[1][both] - ps.heights[both])) > 1e-4  # a quarter turn differs
    G = ps4.features_at_headings("gestalt")
    np.testing.assert_allclose(G[0], ps.gestalt)
    assert np.all(np.isnan(G[1][~np.all(np.isfinite(H[1]), axis=1)]))
    with pytest.raises(InputError, match="n_headings"):
        build_patch_set(tiny_log, show_progress=False, n_headings=0)
    with pytest.raises(InputError, match="representation"):
        ps4.features_at_headings("colour")


def _both_cuts(points, pos, yaw, cfg):
    from terragp.terrain.patches import _extract, _extract_batched

    return _extract(points, pos, yaw, cfg), _extract_batched(points, pos, yaw, cfg)


def _assert_same_cut(a, b):
    (h1, c1), (h2, c2) = a, b
    assert np.array_equal(c1, c2)  # the same points in the same cells
    assert np.array_equal(np.isnan(h1), np.isnan(h2))
    if np.isfinite(h1).any():
        assert np.nanmax(np.abs(h1 - h2)) <= 1e-12


@pytest.mark.parametrize("case", ["continuous", "lattice", "pose_reference", "far", "sparse"])
def test_batched_cut_gives_the_loops_patches(case):
    """``_extract_batched`` (the live map's cut) = ``_extract`` (every offline patch): the same
    counts and complete cells everywhere, the same medians within 1e-12, on continuous clouds,
    clouds on a lattice of cell borders with tied heights, per-pose headings, the pose
    reference with an offset, poses outside the cloud and thin clouds."""
    rng = np.random.default_rng(7)
    cfg = PatchConfig()
    xs = np.arange(-3.25, 3.5, 0.5)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    grid = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)  # 169 > one block
    heads = np.broadcast_to(2 * np.pi * np.arange(8) / 8, (grid.shape[0], 8))
    if case == "continuous":
        P = np.c_[rng.uniform(-4, 4, (40_000, 2)), rng.normal(0.0, 0.3, 40_000)]
        pos, yaw = grid, heads
    elif case == "lattice":  # points on cell borders, heights tied within cells
        P = np.c_[np.round(rng.uniform(-4, 4, (30_000, 2)) / 0.125) * 0.125,
                  np.round(rng.normal(0.0, 0.3, 30_000), 2)]
        pos, yaw = grid, heads
    elif case == "pose_reference":  # per-pose yaws, as build_patch_set cuts them
        cfg = PatchConfig(height_reference="pose", ground_offset_m=0.3, min_points_per_cell=5)
        P = np.c_[rng.uniform(-4, 4, (40_000, 2)), rng.normal(0.0, 0.3, 40_000)]
        pos = np.c_[rng.uniform(-4, 4, (120, 2)), rng.normal(0.0, 0.2, 120)]
        yaw = rng.uniform(-4, 4, (120, 3))
    elif case == "far":
        P = np.c_[rng.uniform(-4, 4, (5_000, 2)), rng.normal(0.0, 0.3, 5_000)]
        pos, yaw = grid + [100.0, 0.0, 0.0], heads
    else:  # a few points: many incomplete cells
        P = np.c_[rng.uniform(-4, 4, (1_500, 2)), rng.normal(0.0, 0.3, 1_500)]
        pos, yaw = grid, heads
    a, b = _both_cuts(P, pos, yaw, cfg)
    _assert_same_cut(a, b)
    if case in ("continuous", "lattice", "pose_reference"):
        assert np.all(np.isfinite(a[0]), axis=2).sum() > 100  # complete patches compared


def test_batched_flag_of_extract_patches_at_headings():
    from terragp.terrain.patches import extract_patches_at_headings

    rng = np.random.default_rng(3)
    P = np.c_[rng.uniform(-2, 2, (8_000, 2)), rng.normal(0.0, 0.2, 8_000)]
    pos = np.c_[rng.uniform(-1.5, 1.5, (40, 2)), np.zeros(40)]
    hd = 0.3 + 2 * np.pi * np.arange(6) / 6
    loop = extract_patches_at_headings(P, pos, hd)
    fast = extract_patches_at_headings(P, pos, hd, batched=True)
    assert loop[0].shape == fast[0].shape == (6, 40, 25)
    _assert_same_cut(loop, fast)
    with pytest.raises(InputError, match="no finite points"):
        extract_patches_at_headings(np.full((4, 3), np.nan), pos, hd, batched=True)
