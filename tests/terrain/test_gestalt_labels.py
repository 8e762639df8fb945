"""GESTALT statistics, labels from demonstration and gravity alignment (seed 000)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from terragp.errors import InputError
from terragp.logs import PoseSeries
from terragp.terrain import (
    LabelConfig,
    gestalt_features,
    label_demonstration,
    roll_pitch_from_accel,
)
from terragp.terrain.gestalt import cell_centres


def test_gestalt_of_a_plane_and_a_step():
    u, v = cell_centres(5, 0.25)
    plane = (np.tan(np.radians(15.0)) * u)[None, :]
    g = gestalt_features(plane)
    assert g[0, 0] == pytest.approx(15.0, abs=1e-9)
    assert g[0, 1] == pytest.approx(0.0, abs=1e-12)
    assert g[0, 2] == pytest.approx(np.tan(np.radians(15.0)) * 0.25, abs=1e-12)
    step = np.where(u > 0.1, 0.3, 0.0)[None, :]
    gs = gestalt_features(step)
    assert gs[0, 2] == pytest.approx(0.3)
    assert gs[0, 1] > 0.05


def test_gestalt_bad_input():
    with pytest.raises(InputError, match="NaN"):
        gestalt_features(np.full((1, 25), np.nan))
    with pytest.raises(InputError, match="square number"):
        gestalt_features(np.zeros((2, 24)))


def _odom(n=101, step=0.01):
    t = 1_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000
    pos = np.column_stack([step * np.arange(n), np.zeros(n), np.zeros(n)])
    q = Rotation.from_euler("z", np.full((n, 1), np.pi / 2)).as_quat()  # facing +y
    return PoseSeries(t, pos, q)


def test_driven_spacing_and_poses_ahead_of_a_press():
    od = _odom()
    cfg = LabelConfig(pose_spacing_m=0.1, ahead_start_m=0.5, ahead_spacing_m=0.25, ahead_count=4)
    lab = label_demonstration(od, np.array([od.stamp_ns[50]]), cfg)
    driven = lab.source == 0
    assert driven.sum() == 11  # 1 m at 0.1 m spacing, both ends
    assert not lab.untraversable[driven].any()
    ahead = lab.position[lab.untraversable]
    np.testing.assert_allclose(ahead[:, 1], [0.5, 0.75, 1.0, 1.25], atol=1e-9)  # along +y
    np.testing.assert_allclose(ahead[:, 0], 0.5, atol=1e-9)
    assert np.all(np.diff(lab.stamp_ns) >= 0)


def test_presses_outside_the_log_are_counted_not_raised():
    od = _odom()
    lab = label_demonstration(od, np.array([0, od.stamp_ns[-1] + 10**10]))
    reasons = [s["reason"] for s in lab.skipped_presses]
    assert "log start" in reasons[0] and "after the last" in reasons[1]
    assert lab.untraversable.sum() == 0


def test_bad_odometry():
    with pytest.raises(InputError, match="at least 2 poses"):
        label_demonstration(PoseSeries(np.array([1]), np.zeros((1, 3)), np.array([[0, 0, 0, 1.0]])),
                            np.zeros(0))
    t = np.array([2, 1])
    with pytest.raises(InputError, match="strictly increasing"):
        label_demonstration(PoseSeries(t, np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1))),
                            np.zeros(0))
    with pytest.raises(InputError, match="pose_spacing_m"):
        LabelConfig(pose_spacing_m=0.0)


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-3.0, 3.0))
def test_inclination_from_the_specific_force(roll, pitch, yaw):
    R = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
    f = R.T @ np.array([0.0, 0.0, 9.81])
    r, p = roll_pitch_from_accel(f[None, :])
    assert r[0] == pytest.approx(roll, abs=1e-9)
    assert p[0] == pytest.approx(pitch, abs=1e-9)
