"""Monte Carlo check of the UKF's predicted uncertainty (issue 9, item 5).

The streaming predictor carries a GP velocity model's predictive variance through a UKF
(:func:`terragp.motion.pipeline.velocity_step`). Here the same GP is rolled out by Monte Carlo on
the unicycle model, open loop over a command sequence: every rollout starts from a draw of the
UKF's start belief and at each command period samples

    (v, omega) ~ N(mu_GP(u), diag(var_GP(u)))

at its *own* eq. (10) inputs ``u = [l_{t-1}, l_t, r_{t-1}, r_t, v_{t-1}, omega_{t-1}]`` (its own
previous sampled velocities), then moves ``theta' = theta + omega dt``, ``p' = p + v dt
[cos, sin](theta + omega dt / 2)`` (written out here, independently of the pipeline). At the
horizon the share of rollout end points inside the UKF's 2-sigma position ellipse (squared
Mahalanobis distance in ``x, y`` at most 4) is compared with what a Gaussian puts there,
``1 - exp(-2) = 0.865``.

:func:`monte_carlo_check` does it on simulated drives (:mod:`terragp.sim.drives`): training
drives of the three simulated terrains, GP velocity models fitted as the reproduction fits them
(:func:`terragp.motion.velocity.fit_terrain_models`), and segments of a simulated test drive (a
standing start on field, a moving start on grass and one on asphalt, each predicted with its
terrain's model), for both noise forms of the UKF step. ``python benchmarks/ukf_monte_carlo.py``
prints the fractions.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from terragp._rng import RNGLike, as_generator, base_seed
from terragp.errors import InputError
from terragp.filters import ukf
from terragp.motion.dataset import VelocityDataset
from terragp.motion.pipeline import NOISE_FORMS, initial_pose_state, velocity_step

__all__ = [
    "GAUSSIAN_2SIGMA_SHARE",
    "fraction_inside",
    "monte_carlo_check",
    "monte_carlo_rollouts",
    "segment_check",
    "ukf_rollout",
]

#: The share of a 2-D Gaussian within Mahalanobis distance 2 of its mean: 1 - exp(-2).
GAUSSIAN_2SIGMA_SHARE = float(1.0 - np.exp(-2.0))


def _commands(left: np.ndarray, right: np.ndarray, lr_prev: tuple[float, float]
              ) -> np.ndarray:
    """``[l_{t-1}, l_t, r_{t-1}, r_t]`` for each step (K, 4)."""
    lp = np.concatenate([[lr_prev[0]], left[:-1]])
    rp = np.concatenate([[lr_prev[1]], right[:-1]])
    return np.column_stack([lp, left, rp, right])


def _check_sequence(left: np.ndarray, right: np.ndarray, dt_s: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    left, right, dt_s = (np.asarray(a, dtype=float).ravel() for a in (left, right, dt_s))
    if not (left.size == right.size == dt_s.size) or left.size == 0:
        raise InputError(f"left, right and dt_s must be non-empty and of one length, got "
                         f"{left.size}, {right.size}, {dt_s.size}")
    if not (np.all(np.isfinite(left)) and np.all(np.isfinite(right)) and np.all(dt_s > 0)):
        raise InputError("commands must be finite and periods positive")
    return left, right, dt_s


def ukf_rollout(model: Any, left: np.ndarray, right: np.ndarray, dt_s: np.ndarray,
                start: ukf.GaussianState, lr_prev: tuple[float, float] = (0.0, 0.0),
                noise: str = "augmented") -> ukf.GaussianState:
    """The UKF's open-loop belief after the command sequence (:func:`velocity_step` per step)."""
    left, right, dt_s = _check_sequence(left, right, dt_s)
    st = start
    for cmd, dt in zip(_commands(left, right, lr_prev), dt_s, strict=True):
        st, *_ = velocity_step(st, model, cmd, float(dt), True, noise)
    return st


def monte_carlo_rollouts(model: Any, left: np.ndarray, right: np.ndarray, dt_s: np.ndarray,
                         start: ukf.GaussianState, n_rollouts: int = 2000,
                         lr_prev: tuple[float, float] = (0.0, 0.0),
                         random_state: RNGLike = 0) -> np.ndarray:
    """End states (R, 5) ``[x, y, theta, v, omega]`` of ``n_rollouts`` Monte Carlo rollouts.

    Each rollout draws its start from ``start`` and at every step ``(v, omega)`` from the GP's
    predictive Gaussian at its own inputs (``model.predict(X, return_var=True,
    check_range=False)``: mean and variance per row), then moves on the unicycle.
    """
    left, right, dt_s = _check_sequence(left, right, dt_s)
    R = int(n_rollouts)
    if R < 2:
        raise InputError(f"n_rollouts must be at least 2, got {n_rollouts}")
    gen = as_generator(random_state)
    S = gen.multivariate_normal(start.mean, start.cov, size=R, method="eigh")
    x, y, th, v, w = (S[:, i].copy() for i in range(5))
    U = np.empty((R, 6))
    for cmd, dt in zip(_commands(left, right, lr_prev), dt_s, strict=True):
        U[:, :4] = cmd
        U[:, 4], U[:, 5] = v, w  # seed 001, eq. (10): the rollout's own previous velocities
        mean, var = model.predict(U, return_var=True, check_range=False)
        eps = gen.standard_normal((R, 2))
        vw = np.asarray(mean) + np.sqrt(np.maximum(np.asarray(var), 0.0)) * eps
        v, w = vw[:, 0], vw[:, 1]
        mid = th + 0.5 * w * dt
        x = x + v * dt * np.cos(mid)
        y = y + v * dt * np.sin(mid)
        th = th + w * dt
    return np.column_stack([x, y, th, v, w])


def fraction_inside(points_xy: np.ndarray, mean_xy: np.ndarray, cov_xy: np.ndarray,
                    n_sigma: float = 2.0) -> float:
    """Share of ``points_xy`` (R, 2) within Mahalanobis distance ``n_sigma`` of a Gaussian."""
    d = np.asarray(points_xy, dtype=float) - np.asarray(mean_xy, dtype=float)
    C = np.asarray(cov_xy, dtype=float)
    L = np.linalg.cholesky(0.5 * (C + C.T))
    z = np.linalg.solve(L, d.T)  # L^-1 d: squared Mahalanobis distance = |z|^2
    return float(np.mean(np.sum(z**2, axis=0) <= n_sigma**2))


def _segment(ds: VelocityDataset, k0: int, horizon_s: float
             ) -> tuple[slice, ukf.GaussianState, tuple[float, float]]:
    """Steps ``k0 ..`` covering ``horizon_s``, the start belief (the true pose and, moving, the
    true previous velocities) and the previous command."""
    t = np.cumsum(ds.dt_s[k0:])
    n = int(np.searchsorted(t, horizon_s - 1e-9)) + 1
    if k0 + n > ds.dt_s.size:
        raise InputError(f"the drive has {t[-1] if t.size else 0:.1f} s after step {k0}; "
                         f"the horizon is {horizon_s} s")
    st = initial_pose_state(*ds.pose_xyt[k0])
    lr_prev = (0.0, 0.0)
    if k0 > 0:
        m = st.mean.copy()
        m[3:5] = ds.Y[k0 - 1]
        st = ukf.GaussianState(m, st.cov)
        lr_prev = (float(ds.left[k0 - 1]), float(ds.right[k0 - 1]))
    return slice(k0, k0 + n), st, lr_prev


def segment_check(model: Any, ds: VelocityDataset, k0: int = 0, horizon_s: float = 10.0,
                  n_rollouts: int = 2000, noise_forms: Sequence[str] = NOISE_FORMS,
                  random_state: RNGLike = 0) -> dict[str, Any]:
    """UKF against Monte Carlo on one segment of a drive.

    Parameters
    ----------
    model : velocity model
        ``predict(X, return_var=True, check_range=False)`` and what :func:`velocity_step` needs.
    ds : VelocityDataset
        The drive whose commands (from step ``k0``, for ``horizon_s``) are replayed.
    k0 : int
        First step; 0 starts standing, a later step starts from the drive's true pose and
        velocities there.
    horizon_s : float
    n_rollouts : int
    noise_forms : sequence of str
        UKF noise forms to check (:data:`terragp.motion.pipeline.NOISE_FORMS`).
    random_state : int, numpy Generator or None

    Returns
    -------
    dict
        ``fraction.<form>`` (share of rollout end points within the form's 2-sigma ellipse),
        ``mean_offset_sd.<form>`` (distance of the Monte Carlo mean from the UKF mean in UKF
        standard deviations), ``sd_ratio.<form>`` (``sqrt`` of the ratio of the Monte Carlo
        and UKF ellipse areas), ``n_steps``, ``horizon_s``, ``n_rollouts``.
    """
    for f in noise_forms:
        if f not in NOISE_FORMS:
            raise InputError(f"unknown noise form {f!r}; use one of {list(NOISE_FORMS)}")
    sl, start, lr_prev = _segment(ds, int(k0), float(horizon_s))
    left, right, dt = ds.left[sl], ds.right[sl], ds.dt_s[sl]
    end = monte_carlo_rollouts(model, left, right, dt, start, n_rollouts, lr_prev, random_state)
    xy = end[:, :2]
    mc_cov = np.cov(xy.T)
    out: dict[str, Any] = {"n_steps": int(left.size), "horizon_s": float(np.sum(dt)),
                           "n_rollouts": int(n_rollouts)}
    for f in noise_forms:
        st = ukf_rollout(model, left, right, dt, start, lr_prev, f)
        m, C = st.mean[:2], st.cov[:2, :2]
        out[f"fraction.{f}"] = fraction_inside(xy, m, C)
        out[f"mean_offset_sd.{f}"] = float(np.sqrt(_mahalanobis2(xy.mean(axis=0), m, C)))
        out[f"sd_ratio.{f}"] = float((np.linalg.det(mc_cov) / np.linalg.det(C)) ** 0.25)
    return out


def _mahalanobis2(p: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> float:
    """Squared Mahalanobis distance of one point."""
    d = np.asarray(p, dtype=float) - np.asarray(mean, dtype=float)
    return float(d @ np.linalg.solve(cov, d))


def monte_carlo_check(random_state: RNGLike = 0, n_cases: int = 300, n_rollouts: int = 2000,
                      horizon_s: float = 10.0, noise_forms: Sequence[str] = NOISE_FORMS
                      ) -> dict[str, Any]:
    """The Monte Carlo check on simulated drives for one seed.

    Simulates training drives of ``n_cases`` command steps per terrain, fits a GP velocity model
    per terrain (:func:`~terragp.motion.velocity.fit_terrain_models`, ``n_max = n_cases``),
    simulates the paper's 190-position test drive (field, grass, asphalt) and checks three
    segments of ``horizon_s``: standing at the start (field), moving from a third into the drive
    (grass) and from two thirds (asphalt), each with its terrain's model.

    Returns
    -------
    dict
        ``seed``, ``segments`` (a list of :func:`segment_check` results with ``terrain`` and
        ``k0``), and ``fraction.<form>`` the mean over segments.
    """
    from terragp._threads import limit_blas_threads
    from terragp.motion.dataset import drive_dataset
    from terragp.motion.velocity import fit_terrain_models
    from terragp.sim.drives import simulate_test_drive, simulate_training_drives

    seed = base_seed(random_state)
    seeds = as_generator(seed).integers(2**31, size=4)
    with limit_blas_threads(1):
        train = simulate_training_drives(int(n_cases), random_state=int(seeds[0]))
        data = {k: drive_dataset(v) for k, v in train.items()}
        models = fit_terrain_models({k: (d.X, d.Y) for k, d in data.items()}, n_max=int(n_cases),
                                    random_state=int(seeds[1]))
        test = drive_dataset(simulate_test_drive(190, random_state=int(seeds[2])))
        K = test.dt_s.size
        segs = []
        for j, k0 in enumerate((0, K // 3 + 3, 2 * K // 3 + 3)):
            terrain = str(test.terrain[k0]) if test.terrain is not None else "field"
            r = segment_check(models[terrain], test, k0, horizon_s, n_rollouts, noise_forms,
                              random_state=int(seeds[3]) + j)
            segs.append({"terrain": terrain, "k0": int(k0), **r})
    out: dict[str, Any] = {"seed": seed, "segments": segs}
    for f in noise_forms:
        out[f"fraction.{f}"] = float(np.mean([s[f"fraction.{f}"] for s in segs]))
    return out
