"""The patch pipeline on a real Husky lidar scan (ctu-vras/monoforce sample, BSD-3-Clause).

The scan labels the points under the robot's later footprint as traversed; it has no
untraversable labels, so it checks the pipeline and the positive labels, not a classifier.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from terragp.logs import PoseSeries
from terragp.terrain import PatchConfig, extract_patches, label_demonstration

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "monoforce" / "husky"
CLOUD = DATA / "clouds" / "1666877643_267394304.npz"
POSES = DATA / "poses" / "lidar_poses.csv"

pytestmark = pytest.mark.skipif(not (CLOUD.exists() and POSES.exists()),
                                reason=f"real monoforce scan not found under {DATA}")


@pytest.fixture(scope="module")
def scan():
    c = np.load(CLOUD, allow_pickle=False)["cloud"]
    P = np.stack([c["x"], c["y"], c["z"]], axis=1).astype(float)
    valid = np.any(P != 0.0, axis=1)  # invalid returns are stored as zeros
    trav = np.asarray(c["traversability"]) == 1
    A = np.loadtxt(POSES, delimiter=",", skiprows=1)
    T = np.tile(np.eye(4), (len(A), 1, 1))
    T[:, :3, :] = A[:, 1:].reshape(-1, 3, 4)
    # the scan is taken where the robot waits before the first pose: the lidar frame of pose 0;
    # the SLAM map frame is gravity-aligned, so placing the scan by pose 0 aligns it
    G = P @ T[0, :3, :3].T + T[0, :3, 3]
    odom = PoseSeries((A[:, 0] * 1e9).astype(np.int64), T[:, :3, 3],
                      Rotation.from_matrix(T[:, :3, :3]).as_quat())
    lab = label_demonstration(odom, np.zeros(0, dtype=np.int64))
    near = np.linalg.norm(lab.position[:, :2] - T[0, :2, 3], axis=1) < 5.0
    return {"G": G, "valid": valid, "trav": trav, "lab": lab, "near": near}


def _patches(scan, reference="pose"):
    cfg = PatchConfig(height_reference=reference)
    lab, near = scan["lab"], scan["near"]
    h, c = extract_patches(scan["G"][scan["valid"]], lab.position[near], lab.yaw[near], cfg)
    return h, c, cfg


def test_patches_exist_at_the_poses_inside_the_scan(scan):
    h, c, _ = _patches(scan)
    complete = np.all(np.isfinite(h), axis=1)
    assert scan["near"].sum() >= 10
    assert complete.sum() >= 5
    assert np.all(scan["lab"].untraversable[scan["near"]] == 0)  # driven: traversable


def test_cell_heights_reflect_the_real_ground(scan):
    h, _, cfg = _patches(scan)
    lab, near = scan["lab"], scan["near"]
    pos, yaw = lab.position[near], lab.yaw[near]
    ok = np.all(np.isfinite(h), axis=1)
    G = scan["G"][scan["valid"]]
    # slow reference: median of the raw points in each cell, by an independent loop
    for k in np.flatnonzero(ok)[:3]:
        c, s = np.cos(yaw[k]), np.sin(yaw[k])
        d = G[:, :2] - pos[k, :2]
        u, v = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        for i in range(5):
            for j in range(5):
                m = ((u >= -0.625 + 0.25 * i) & (u < -0.375 + 0.25 * i)
                     & (v >= -0.625 + 0.25 * j) & (v < -0.375 + 0.25 * j))
                assert h[k, 5 * i + j] == pytest.approx(np.median(G[m, 2]) - pos[k, 2], abs=1e-9)
    # the lidar rides about 0.66 m above the ground the robot then drove on
    trav_z = np.median(scan["G"][scan["trav"], 2] - pos[0, 2])
    assert np.median(h[ok]) == pytest.approx(trav_z, abs=0.05)
    assert -1.0 < np.median(h[ok]) < -0.4
    hs, _, _ = _patches(scan, "support")
    assert abs(np.median(hs[np.all(np.isfinite(hs), axis=1)])) < 0.05  # flat ground near 0


def test_traversed_points_fall_inside_traversable_patches(scan):
    lab, near = scan["lab"], scan["near"]
    h, _, cfg = _patches(scan)
    pos, yaw = lab.position[near], lab.yaw[near]
    T = scan["G"][scan["trav"]]
    inside = np.zeros(T.shape[0], dtype=bool)
    for k in range(pos.shape[0]):
        c, s = np.cos(yaw[k]), np.sin(yaw[k])
        d = T[:, :2] - pos[k, :2]
        u, v = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        inside |= (np.abs(u) < cfg.half_m) & (np.abs(v) < cfg.half_m)
    assert inside.mean() > 0.8
    # where a cell holds traversed points, its median is the traversed ground's height
    k = int(np.flatnonzero(np.all(np.isfinite(h), axis=1))[0])
    c, s = np.cos(yaw[k]), np.sin(yaw[k])
    d = T[:, :2] - pos[k, :2]
    u, v = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    m = (np.abs(u) < cfg.half_m) & (np.abs(v) < cfg.half_m)
    if m.any():
        assert np.median(T[m, 2] - pos[k, 2]) == pytest.approx(np.median(h[k]), abs=0.1)
