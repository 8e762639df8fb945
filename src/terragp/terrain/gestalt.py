"""The GESTALT terrain statistics of a patch (seed 000, Sec. III-A; Goldberg et al. 2002).

GESTALT "represents terrain by fitting a plane to points in a robot-sized patch centred at the
robot. The plane-fit statistics are then used to compute the slope, roughness, and largest step
height in the patch". Here the plane is the least-squares fit to the patch's cell median heights
at the cell centres (the medians are robust to stereo mismatches, as the paper's cell heights);
roughness is the RMS residual about that plane and the step the largest height difference between
8-neighbouring cells.

References
----------
Goldberg, Maimone, Matthies (2002), "Stereo vision and rover navigation software for planetary
exploration", IEEE Aerospace Conference.
"""

from __future__ import annotations

import numpy as np

from terragp.errors import InputError

__all__ = ["GESTALT_NAMES", "cell_centres", "gestalt_features"]

GESTALT_NAMES = ("slope_deg", "roughness_m", "step_m")


def cell_centres(n_cells: int, cell_size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Forward (u) and left (v) coordinates of the cells of an ``n x n`` patch, flattened
    row-major with the row index along u (rear to front) and the column along v (right to left)."""
    c = (np.arange(n_cells) - 0.5 * (n_cells - 1)) * cell_size_m
    U, V = np.meshgrid(c, c, indexing="ij")
    return U.ravel(), V.ravel()


def gestalt_features(heights: np.ndarray, cell_size_m: float = 0.25) -> np.ndarray:
    """Slope (deg), roughness (m) and largest step (m) of cell-height patches.

    Parameters
    ----------
    heights : ndarray of shape (N, n*n)
        Cell median heights, as :func:`terragp.terrain.extract_patches` returns them.
    cell_size_m : float

    Returns
    -------
    ndarray of shape (N, 3)
        Columns :data:`GESTALT_NAMES`.
    """
    H = np.asarray(heights, dtype=float)
    if H.ndim != 2:
        raise InputError(f"heights must be (N, n*n), got shape {H.shape}")
    n = int(round(np.sqrt(H.shape[1])))
    if n * n != H.shape[1] or n < 2:
        raise InputError(f"heights must have a square number (>= 4) of columns, got {H.shape[1]}")
    if not np.all(np.isfinite(H)):
        raise InputError("heights contain NaN or inf; drop incomplete patches first")
    u, v = cell_centres(n, cell_size_m)
    A = np.stack([np.ones_like(u), u, v], axis=1)  # [n*n, 3]
    coef = np.linalg.lstsq(A, H.T, rcond=None)[0].T  # [N, 3]: z = a + b u + c v
    resid = H - coef @ A.T
    slope = np.degrees(np.arctan(np.hypot(coef[:, 1], coef[:, 2])))
    rough = np.sqrt(np.mean(resid**2, axis=1))
    G = H.reshape(-1, n, n)
    steps = [np.abs(G[:, 1:, :] - G[:, :-1, :]).reshape(len(H), -1),
             np.abs(G[:, :, 1:] - G[:, :, :-1]).reshape(len(H), -1),
             np.abs(G[:, 1:, 1:] - G[:, :-1, :-1]).reshape(len(H), -1),
             np.abs(G[:, 1:, :-1] - G[:, :-1, 1:]).reshape(len(H), -1)]
    step = np.concatenate(steps, axis=1).max(axis=1)
    return np.stack([slope, rough, step], axis=1)
