"""A demonstration bag written by a plain ``rosbags`` script that knows nothing of terragp.

Loaded by the tests with ``importlib`` (as ``tests/io/rosbag_plain.py``, whose ``PlainBag`` it
reuses). The world: flat ground (2 mm noise) with one 0.6 x 0.6 x 0.5 m boulder centred at
x = 8.3 m. The robot drives along +x at 0.5 m/s for 14 s (to x = 7 m), stops in front of the
boulder and presses joystick button 0 at 15 s. A mast camera (terragp's default extrinsic:
0.3 m ahead, 1.45 m up, 24 degrees down; no ``/tf_static``) sees the ground 0.5-5 m ahead; its
clouds are in ``camera_optical_frame`` (z forward, x right, y down), 2 Hz, with x, y, z not at
offsets 0/4/8. Odometry 20 Hz, IMU 50 Hz (level, no orientation), joystick 10 Hz.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

_spec = importlib.util.spec_from_file_location(
    "_terragp_rosbag_plain_for_terrain",
    Path(__file__).resolve().parents[1] / "io" / "rosbag_plain.py")
plain = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plain)

SEC = plain.SEC
T0 = plain.T0
BOULDER = (8.0, 8.6, -0.3, 0.3, 0.5)  # xmin, xmax, ymin, ymax, height
PRESS_S = 15.0
DRIVE_END_S = 14.0
DURATION_S = 18.0
SPEED = 0.5


def world_points(rng: np.random.Generator) -> np.ndarray:
    """Ground grid (5 cm) with noise, and the boulder's top and faces, in ``odom`` (M, 3)."""
    xs = np.arange(-1.0, 11.0, 0.05)
    ys = np.arange(-2.5, 2.5, 0.05)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    g = np.column_stack([X.ravel(), Y.ravel(), rng.normal(0.0, 0.002, X.size)])
    x0, x1, y0, y1, h = BOULDER
    inside = (g[:, 0] >= x0) & (g[:, 0] <= x1) & (g[:, 1] >= y0) & (g[:, 1] <= y1)
    g[inside, 2] = h  # top
    zs = np.arange(0.0, h, 0.05)
    ys_b = np.arange(y0, y1, 0.05)
    Zf, Yf = np.meshgrid(zs, ys_b, indexing="ij")
    front = np.column_stack([np.full(Zf.size, x0), Yf.ravel(), Zf.ravel()])
    back = front.copy()
    back[:, 0] = x1
    return np.vstack([g, front, back])


def robot_x(t_s: np.ndarray | float) -> np.ndarray:
    return SPEED * np.minimum(np.asarray(t_s, dtype=float), DRIVE_END_S)


def _mast_camera() -> np.ndarray:
    """T_base_camera of terragp's default config (0.3, 0, 1.45), 24 degrees down, optical."""
    from scipy.spatial.transform import Rotation

    p = np.radians(24.0)
    R_down = Rotation.from_euler("y", p).as_matrix()  # pitch down about +y (base frame)
    R_opt = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical -> base
    T = np.eye(4)
    T[:3, :3] = R_down @ R_opt
    T[:3, 3] = (0.3, 0.0, 1.45)
    return T


def write_plain_demonstration(path: Path, flavour: str, *, joy_topic: str = "/joy",
                              presses: bool = True, seed: int = 0) -> Path:
    """Write the demonstration; ``presses=False`` leaves the button untouched."""
    rng = np.random.default_rng(seed)
    b = plain.PlainBag(path, flavour)
    W = world_points(rng)
    T_bc = _mast_camera()
    T_cb = np.linalg.inv(T_bc)
    n_odom = int(DURATION_S * 20) + 1
    for i in range(n_odom):
        t = T0 + i * SEC // 20
        b.add("/odom", "nav_msgs/msg/Odometry", t, b.odom(t, float(robot_x(i / 20))))
    for i in range(int(DURATION_S * 50) + 1):
        t = T0 + i * SEC // 50
        b.add("/imu/data", "sensor_msgs/msg/Imu", t, b.imu(t))
    for k in range(int(DURATION_S * 2) + 1):
        ts = k * 0.5
        t = T0 + int(ts * SEC)
        x = float(robot_x(ts))
        d = W[:, 0] - x
        seen = W[(d > 0.5) & (d < 5.0) & (np.abs(W[:, 1]) < 2.5)]
        base = seen - np.array([x, 0.0, 0.0])  # odom -> base_link (yaw 0, on the ground)
        cam = base @ T_cb[:3, :3].T + T_cb[:3, 3]
        rec, fields, step = plain.shuffled_cloud_bytes(cam.astype(np.float32))
        b.add("/camera/points", "sensor_msgs/msg/PointCloud2", t, b.cloud(t, rec, fields, step))
    for i in range(int(DURATION_S * 10) + 1):
        ts = i / 10
        t = T0 + i * SEC // 10
        held = presses and PRESS_S <= ts < PRESS_S + 0.3
        b.add(joy_topic, "sensor_msgs/msg/Joy", t, b.joy(t, [int(held), 0, 0, 0]))
    return b.close()
