"""The dynamic approach of seed 001 (Algorithm 1) as a streaming predictor.

Two inputs arrive independently: IMU samples at 100 Hz and drive commands at about 3 Hz. Every
time a full window of 128 vertical-acceleration samples has arrived and the robot is faster than
``tau``, the window is classified (GPC), the 2-step Bayes filter is updated, and the terrain of
the highest belief becomes the *applied model*; otherwise the last model is kept. Before the
first classification no terrain is known: the applied model is then the mixture of all terrain
models weighted by the filter's belief (its initial state, the classifier's class prior),
moment matched (:mod:`terragp.motion.mixture`; applied-model label ``"mixture"``), unless
``initial_terrain`` forces one terrain. Every command advances the UKF: the applied model
predicts ``(v, omega)`` with its variance, which the UKF carries into the pose
``(x, y, theta)``.

The UKF state is ``[x, y, theta, v_prev, omega_prev]``: the previous velocities are GP inputs
(eq. 10), so the velocity uncertainty feeds back into the next prediction, and the pose inherits
the uncertainty of both (seed 001, Fig. 3). Each step is one :func:`terragp.filters.ukf.predict`
with the GP's predictive noise as augmented sigma points (``noise="augmented"``, the default;
Julier & Uhlmann 2004, Sec. V.B): the state is augmented with a standard-normal
``w = (w_v, w_omega)``, and the transition of each of the ``2 (5 + 2) + 1 = 15`` sigma points is

    (v, omega) = mu_GP(u(x)) + sqrt(var_GP(u(x_mean))) * w      (per output)
    theta' = theta + omega dt,  p' = p + v dt [cos, sin](theta + omega dt / 2)

with ``u(x)`` the eq. (10) inputs of the sigma point's state: the GP mean is evaluated at every
sigma point (once for the four noise points, which share the mean's state) and the GP
predictive variance (latent variance plus noise) once, at the state's mean, which here is the
same as evaluating it per sigma point: the augmented covariance is block diagonal, so the sigma
points that move the state carry ``w = 0`` and those that carry noise sit at the state's mean.
The noise thus goes through the unicycle kinematics of the same step (heading and position
non-linearly) and, as ``v_prev, omega_prev``, into the next step's GP inputs.
``noise="linearised"`` keeps the former form for comparison: the GP variance at the mean as
additive noise of ``(v, omega)``, mapped into the pose by the kinematics' Jacobian at the mean,
``J var J^T`` (GP-UKF, Ko et al. 2007). Both are checked against Monte Carlo rollouts of
the same GP in :mod:`terragp.evaluation.ukf_monte_carlo`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from terragp.errors import InputError
from terragp.filters import bayes, ukf
from terragp.logs import DriveLog
from terragp.motion.dataset import VelocityDataset
from terragp.motion.features import DEFAULT_TAU_MPS, WINDOW, fft_features
from terragp.motion.mixture import MIXTURE_LABEL, MixtureVelocityModel
from terragp.motion.rollout import _compiled, ukf_step_single, warm_step
from terragp.motion.velocity import OutOfRangeWarning

__all__ = [
    "NOISE_FORMS",
    "STATE_NAMES",
    "DynamicPredictor",
    "DynamicResult",
    "Trajectory",
    "initial_pose_state",
    "predict_fixed",
    "run_dynamic",
    "velocity_step",
]

STATE_NAMES = ("x", "y", "theta", "v", "omega")
#: How the GP's predictive variance enters the UKF step (:func:`velocity_step`).
NOISE_FORMS = ("augmented", "linearised")
_ANGLES = (2,)
_UNIT_NOISE = np.eye(2)  # w ~ N(0, I), scaled by the GP's standard deviation in the transition


class VelocityModel(Protocol):
    """What the pipeline needs of a velocity model (:mod:`terragp.motion.velocity`)."""

    name: str

    def predict(self, X: np.ndarray, return_var: bool = False, check_range: bool = True
                ) -> Any: ...


class TerrainClassifier(Protocol):
    """What the pipeline needs of a terrain classifier (see :mod:`~.terrain_classifier`)."""

    classes_: np.ndarray

    def predict_proba(self, features: np.ndarray) -> np.ndarray: ...

    def filter_step(self, state: bayes.BeliefState, proba: np.ndarray) -> bayes.BeliefState: ...


def initial_pose_state(x: float = 0.0, y: float = 0.0, theta: float = 0.0,
                       pos_std_m: float = 0.01, theta_std_rad: float = 0.005) -> ukf.GaussianState:
    """A standing robot at a well-known pose.

    Seed 001: "starting with a quite certain position".
    """
    P = np.diag([pos_std_m**2, pos_std_m**2, theta_std_rad**2, 1e-6, 1e-6])
    return ukf.GaussianState(np.array([x, y, theta, 0.0, 0.0]), P)


def _propagate(X: np.ndarray, vw: np.ndarray, dt: float) -> np.ndarray:
    """Pose kinematics of one command period for states ``X`` (S, 5) and velocities ``vw`` (S, 2):
    ``theta' = theta + omega dt``, ``p' = p + v dt [cos, sin](theta + omega dt / 2)``."""
    th = X[:, 2]
    dth = vw[:, 1] * dt
    mid = th + 0.5 * dth
    out = np.empty_like(X)
    out[:, 0] = X[:, 0] + vw[:, 0] * dt * np.cos(mid)
    out[:, 1] = X[:, 1] + vw[:, 0] * dt * np.sin(mid)
    out[:, 2] = th + dth
    out[:, 3] = vw[:, 0]
    out[:, 4] = vw[:, 1]
    return out


def _inputs(X: np.ndarray, cmd: np.ndarray) -> np.ndarray:
    inp = np.empty((X.shape[0], 6))
    inp[:, :4] = cmd  # [l_{t-1}, l_t, r_{t-1}, r_t]
    inp[:, 4] = X[:, 3]  # v_{t-1}
    inp[:, 5] = X[:, 4]  # omega_{t-1}
    return inp  # seed 001, eq. (10)


def _noise_jacobian(x: np.ndarray, vw: np.ndarray, dt: float) -> np.ndarray:
    """d(next state) / d(velocity noise) at the mean: how a GP error in (v, omega) moves the
    pose."""
    mid = x[2] + 0.5 * vw[1] * dt
    c, s = np.cos(mid), np.sin(mid)
    return np.array([
        [dt * c, -vw[0] * dt * s * 0.5 * dt],
        [dt * s, vw[0] * dt * c * 0.5 * dt],
        [0.0, dt],
        [1.0, 0.0],
        [0.0, 1.0],
    ])


def _means_and_var(model: VelocityModel, inp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(model, "predict_first_var"):
        return model.predict_first_var(inp)
    mean, var = model.predict(inp, return_var=True, check_range=False)
    return mean, var[0]


def _out_of_range(model: VelocityModel, x: np.ndarray, cmd: np.ndarray) -> bool:
    """Whether one step's commands lie outside the model's training range (no warning)."""
    range_check = getattr(model, "range_", None)
    if range_check is None:
        return False
    commands_outside = getattr(range_check, "commands_outside", None)
    if commands_outside is not None:  # the same bounds for one step's commands alone
        return bool(commands_outside(cmd))
    return bool(range_check.check(_inputs(x[None, :], cmd), model.name, warn=False))


def velocity_step(state: ukf.GaussianState, model: VelocityModel, cmd: np.ndarray, dt: float,
                  use_ukf: bool = True, noise: str = "augmented"
                  ) -> tuple[ukf.GaussianState, np.ndarray, np.ndarray, bool]:
    """Advance one command period.

    Parameters
    ----------
    state : GaussianState
        ``[x, y, theta, v_prev, omega_prev]``.
    model : velocity model
        ``predict(X, return_var=..., check_range=...)`` as in :mod:`terragp.motion.velocity`
        (``predict_first_var`` is used when present).
    cmd : ndarray of shape (4,)
        ``[l_{t-1}, l_t, r_{t-1}, r_t]``.
    dt : float
        Period (s) until the next command.
    use_ukf : bool
        False propagates the mean only (the SVM approach of Sec. 5.2 has no variance).
    noise : {"augmented", "linearised"}
        How the GP's predictive variance enters (module docstring): as augmented sigma points
        through the step's kinematics, or as ``J var J^T`` linearised at the mean.

    Returns
    -------
    state : GaussianState
        Pose at the next command.
    vw_mean, vw_var : ndarray of shape (2,)
        Predicted ``(v, omega)`` (GP mean at the state's mean) and their GP predictive variance
        there.
    out_of_range : bool
        Whether the commands lie outside the model's training range.
    """
    if noise not in NOISE_FORMS:
        raise InputError(f"unknown noise form {noise!r}; use one of {list(NOISE_FORMS)}")
    x = state.mean
    cmd = np.asarray(cmd, dtype=float)
    dt = float(dt)
    oor = _out_of_range(model, x, cmd)
    if not use_ukf:
        vw, var = _means_and_var(model, _inputs(x[None, :], cmd))
        m = _propagate(x[None, :], vw, dt)[0]
        m[2] = ukf.wrap_angle(m[2])
        return ukf.GaussianState(m, np.zeros_like(state.cov)), vw[0], var, oor
    if noise == "augmented":
        c = _compiled(model)
        if c.model is None:  # compiled: the batched step's arithmetic for one belief
            mu, P, vw_c, var_c = ukf_step_single(x, state.cov, cmd, dt, c)
            return ukf.GaussianState.trusted(mu, P), vw_c, var_c, oor
    gp: dict[str, np.ndarray] = {}
    if noise == "augmented":
        def transition_aug(X: np.ndarray, W: np.ndarray) -> np.ndarray:
            # the GP mean at every sigma point, its predictive variance at the first one (the
            # state's mean), the noise scaled by its standard deviation and pushed through this
            # step's kinematics. The noise sigma points repeat the mean's state (block-diagonal
            # augmented covariance): the GP is evaluated once for them
            same = np.any(W != 0.0, axis=1) & np.all(X[0] == X, axis=1)
            vw_u, gp["var"] = _means_and_var(model, _inputs(X[~same], cmd))
            vw = np.empty((X.shape[0], 2))
            vw[~same] = vw_u
            vw[same] = vw_u[0]
            gp["vw"] = vw
            sd = np.sqrt(np.maximum(gp["var"], 1e-12))
            return _propagate(X, vw + W * sd, dt)

        new = ukf.predict(state, transition_aug, noise_cov=_UNIT_NOISE, angles=_ANGLES)
        return new, gp["vw"][0], gp["var"], oor

    def transition(X: np.ndarray) -> np.ndarray:
        # the GP mean at every sigma point (one kernel evaluation per output) and its variance
        # at the mean, the first sigma point (GP-UKF, Ko et al. 2007)
        gp["vw"], gp["var"] = _means_and_var(model, _inputs(X, cmd))
        return _propagate(X, gp["vw"], dt)

    def gp_noise(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        # the GP's predictive variance enters (v, omega) additively and the pose through dt
        J = _noise_jacobian(X[0], Y[0, 3:5], dt)
        return (J * np.maximum(gp["var"], 1e-12)) @ J.T

    new = ukf.predict(state, transition, Q=gp_noise, angles=_ANGLES)
    return new, gp["vw"][0], gp["var"], oor


@dataclass(frozen=True)
class Trajectory:
    """Predicted trajectory at the command stamps.

    Attributes
    ----------
    stamp_ns : ndarray of shape (K,)
    mean : ndarray of shape (K, 5)
        ``x, y, theta, v_prev, omega_prev`` (row 0: the start).
    cov : ndarray of shape (K, 5, 5)
    v, omega : ndarray of shape (K - 1,)
        Predicted velocity of each step (GP mean at the filter mean).
    v_var, omega_var : ndarray of shape (K - 1,)
    applied : ndarray of shape (K - 1,) of str
        Terrain model used at each step.
    n_out_of_range : int
        Steps whose commands lay outside the applied model's training range.
    """

    stamp_ns: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    v_var: np.ndarray
    omega_var: np.ndarray
    applied: np.ndarray
    n_out_of_range: int = 0


def _warn_oor(n: int, names: set[str]) -> None:
    if n:
        warnings.warn(
            f"{n} step(s) had commands outside the training range of the velocity model(s) "
            f"{sorted(names)}: those predictions extrapolate (the GP variance grows); record "
            "training drives covering these commands",
            OutOfRangeWarning,
            stacklevel=3,
        )


def predict_fixed(model: VelocityModel, ds: VelocityDataset, use_ukf: bool = True,
                  start: ukf.GaussianState | None = None, noise: str = "augmented"
                  ) -> Trajectory:
    """Open-loop prediction of a whole drive with one model (the single-terrain and averaged
    baselines), from a standing start at the drive's first pose (``noise``: as in
    :func:`velocity_step`)."""
    K = ds.stamp_ns.size
    st = start or initial_pose_state(*ds.pose_xyt[0])
    means = np.empty((K, 5))
    covs = np.empty((K, 5, 5))
    means[0], covs[0] = st.mean, st.cov
    out = np.empty((K - 1, 4))
    lp, rp = 0.0, 0.0
    n_oor = 0
    for k in range(K - 1):
        cmd = np.array([lp, ds.left[k], rp, ds.right[k]])
        st, m, v, oor = velocity_step(st, model, cmd, ds.dt_s[k], use_ukf, noise)
        n_oor += oor
        means[k + 1], covs[k + 1] = st.mean, st.cov
        out[k] = [m[0], m[1], v[0], v[1]]
        lp, rp = ds.left[k], ds.right[k]
    _warn_oor(n_oor, {getattr(model, "name", "model")})
    return Trajectory(ds.stamp_ns, means, covs, out[:, 0], out[:, 1], out[:, 2], out[:, 3],
                      np.full(K - 1, getattr(model, "name", "model")), n_oor)


class DynamicPredictor:
    """Algorithm 1 of seed 001 as a stateful shell over the pure filters.

    Parameters
    ----------
    classifier : TerrainClassifier
        Fitted; its ``classes_`` name the terrains.
    models : dict of str to velocity model
        One model per terrain the classifier knows.
    tau_mps : float
        Speed threshold below which windows are not classified.
    use_ukf : bool
        Carry the GP variance through a UKF (False: mean only, the SVM approach).
    use_bayes : bool
        Use the 2-step Bayes filter; False applies the raw classification.
    imu_rate_hz : float
        Nominal IMU rate for the gap check.
    window : int
        Samples per classification window (128).
    start : GaussianState, optional
        Initial pose (standing).
    initial_terrain : str, optional
        Model applied before the first classification. Default: the mixture of all terrain
        models weighted by the filter's initial belief (the classifier's ``prior_`` when it has
        one, else uniform), moment matched (:class:`~terragp.motion.mixture.MixtureVelocityModel`,
        applied-model label ``"mixture"``).
    noise : {"augmented", "linearised"}
        How the GP variance enters the UKF (:func:`velocity_step`).

    Attributes
    ----------
    belief : BeliefState
        The Bayes filter's state; it starts at the classifier's class prior.
    current : str
        The applied model's label: a terrain, or ``"mixture"`` before the first classification.
    compiled_step : bool
        Whether the terrain models' command steps run compiled (numba, the ``[fast]`` extra;
        :mod:`terragp.motion._jit_step`) rather than in numpy.
    """

    def __init__(self, classifier: TerrainClassifier, models: Mapping[str, VelocityModel],
                 tau_mps: float = DEFAULT_TAU_MPS,
                 use_ukf: bool = True, use_bayes: bool = True, imu_rate_hz: float = 100.0,
                 window: int = WINDOW, start: ukf.GaussianState | None = None,
                 initial_terrain: str | None = None, noise: str = "augmented") -> None:
        classes = [str(c) for c in classifier.classes_]
        missing = [c for c in classes if c not in models]
        if missing:
            raise InputError(
                f"no velocity model for terrain(s) {missing} the classifier can output; train a "
                f"model on each (have {sorted(models)})"
            )
        if window < 128:
            raise InputError(f"classification windows need at least 128 samples, got {window}")
        if noise not in NOISE_FORMS:
            raise InputError(f"unknown noise form {noise!r}; use one of {list(NOISE_FORMS)}")
        self.noise = noise
        self.classifier = classifier
        self.models = models
        self.classes = classes
        self.tau_mps = float(tau_mps)
        self.use_ukf = use_ukf
        self.use_bayes = use_bayes
        self.window = int(window)
        self.period_ns = 1e9 / imu_rate_hz
        self.state = start or initial_pose_state()
        prior = getattr(classifier, "prior_", None)
        self.belief = bayes.initial_state(len(classes), None if prior is None else
                                          np.asarray(prior, dtype=float))
        self._mixture: MixtureVelocityModel | None = None
        if initial_terrain is None:
            # no terrain known yet: the terrain models mixed by the filter's belief (the prior)
            label = MIXTURE_LABEL if MIXTURE_LABEL not in models else f"{MIXTURE_LABEL} (prior)"
            self._mixture = MixtureVelocityModel(models, classes, self.belief.belief, name=label)
            self.current = self._mixture.name
        else:
            if initial_terrain not in models:
                raise InputError(f"unknown terrain {initial_terrain!r}; known: {sorted(models)}")
            self.current = initial_terrain
        self._buf = np.empty(self.window)
        self._n = 0  # valid samples in the buffer
        self._new = 0  # samples since the last window
        self._last_imu_ns: int | None = None
        self._pending: tuple[int, float, float, str] | None = None
        self._lr_prev = (0.0, 0.0)
        self.classifications: list[tuple[int, str, str, np.ndarray]] = []
        self.n_out_of_range = 0
        self.n_nan = 0
        self.n_gaps = 0
        # the compiled command step (the [fast] extra) is compiled or loaded now, not at the
        # first command
        self.compiled_step = use_ukf and noise == "augmented" and warm_step(models.values())

    # -- IMU -----------------------------------------------------------------------------
    def add_imu(self, stamp_ns: np.ndarray, az: np.ndarray) -> None:
        """Feed vertical-acceleration samples (any number, in time order)."""
        t = np.atleast_1d(np.asarray(stamp_ns, dtype=np.int64))
        a = np.atleast_1d(np.asarray(az, dtype=float))
        if t.shape != a.shape:
            raise InputError(f"IMU stamps and samples differ in length: {t.shape} vs {a.shape}")
        if t.size == 0:
            return
        prev = self._last_imu_ns
        n = t.size
        d = t[1:] - t[:-1]
        first = int(t[0]) - prev if prev is not None else 1
        d_min, d_max = (int(d.min()), int(d.max())) if n > 1 else (1, 0)
        if first <= 0 or d_min <= 0:
            raise InputError("IMU timestamps went backwards or repeated; feed samples in time "
                             "order")
        # split at gaps and NaNs: a window never spans either
        gap = 1.5 * self.period_ns
        lead_gap = prev is not None and first > gap
        breaks = nan = d  # the usual batch (no gap, a finite sum): never read, no stops
        stops: list[int] = []
        if lead_gap or d_max > gap or not math.isfinite(float(a.sum())):
            breaks = np.concatenate([[lead_gap], d > gap])
            nan = ~np.isfinite(a)
            stops = np.flatnonzero(breaks | nan).tolist()  # the samples that end a run
            self.n_gaps += int(np.sum(breaks))
            self.n_nan += int(np.sum(nan))
        stops.append(n)
        s = 0  # stops[s]: the first stop at or after i
        i = 0
        while i < n:
            while stops[s] < i:
                s += 1
            if stops[s] == i:
                if breaks[i]:
                    self._n = self._new = 0
                if nan[i]:
                    self._n = self._new = 0
                    i += 1
                    continue
                nxt = stops[s + 1]
            else:
                nxt = stops[s]
            # copy a run of good samples up to the next break/NaN or window completion
            j = min(nxt, i + (self.window - self._new))
            seg = a[i:j]
            k = seg.size
            if k >= self.window:
                self._buf[:] = seg[-self.window :]
            else:  # shift the buffer left by k (what np.roll did, without its copies)
                self._buf[:-k] = self._buf[k:]
                self._buf[-k:] = seg
            self._n = min(self.window, self._n + k)
            self._new += k
            if self._n == self.window and self._new >= self.window:
                self._new = 0
                self._classify(int(t[j - 1]))
            i = j
        self._last_imu_ns = int(t[-1])

    def _classify(self, stamp_ns: int) -> None:
        speed = abs(self.state.mean[3])
        if speed <= self.tau_mps:
            return  # Algorithm 1, line 3: too slow to show the terrain
        feats = fft_features(self._buf)  # line 4
        proba = self.classifier.predict_proba(feats[None, :])[0]  # line 5
        raw = self.classes[int(np.argmax(proba))]
        if self.use_bayes:
            self.belief = self.classifier.filter_step(self.belief, proba)  # line 6
            chosen = self.classes[int(np.argmax(self.belief.belief))]
        else:
            chosen = raw
        self.current = chosen  # line 7: selectModel
        self.classifications.append((stamp_ns, raw, chosen, self.belief.belief.copy()))

    # -- commands ------------------------------------------------------------------------
    def add_command(self, stamp_ns: int, left: float, right: float) -> ukf.GaussianState:
        """A new command: finish the previous command's period (known now), start this one.

        Returns the pose belief at ``stamp_ns`` (Algorithm 1, lines 9-11).
        """
        if not (math.isfinite(left) and math.isfinite(right)):
            raise InputError(f"command contains NaN or inf: left={left}, right={right}")
        if self._pending is not None:
            t0, l0, r0, terr = self._pending
            if stamp_ns <= t0:
                raise InputError("command timestamps went backwards or repeated")
            self._advance(stamp_ns, t0, l0, r0, terr)
        self._pending = (int(stamp_ns), float(left), float(right), self.current)
        return self.state

    def finish(self, stamp_ns: int) -> ukf.GaussianState:
        """End the drive: finish the pending command's period at ``stamp_ns`` (no new command).

        Returns the pose belief at ``stamp_ns``.
        """
        if self._pending is None:
            raise InputError("no command to finish: call add_command first")
        t0, l0, r0, terr = self._pending
        if stamp_ns <= t0:
            raise InputError("command timestamps went backwards or repeated")
        self._advance(int(stamp_ns), t0, l0, r0, terr)
        self._pending = None
        return self.state

    def _model(self, label: str) -> VelocityModel:
        if self._mixture is not None and label == self._mixture.name:
            return self._mixture
        return self.models[label]

    def _advance(self, stamp_ns: int, t0: int, l0: float, r0: float, terr: str) -> None:
        lp, rp = self._lr_prev
        cmd = np.array([lp, l0, rp, r0])
        self.state, m, v, oor = velocity_step(self.state, self._model(terr), cmd,
                                              (stamp_ns - t0) * 1e-9, self.use_ukf, self.noise)
        self.n_out_of_range += oor
        self._lr_prev = (l0, r0)
        self.last_step = (m, v, terr)

    # -- look-ahead ----------------------------------------------------------------------
    @property
    def applied(self) -> str | None:
        """The model label the pending command's period will apply (None before the first
        command)."""
        return None if self._pending is None else self._pending[3]

    def lookahead(self, n_steps: int, dt_s: float, start: ukf.GaussianState | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Predict ``n_steps`` command periods ahead of the pending command, holding it.

        The pending command ``(l_t, r_t)`` (the last :meth:`add_command`) is applied for every
        step, with the model it will apply (:attr:`applied`) and the previous command as
        ``(l_{t-1}, r_{t-1})`` of the first step (eq. 10): step 1 is the very
        :func:`velocity_step` that the next :meth:`add_command` makes when it comes ``dt_s``
        later (Algorithm 1, lines 9-10, repeated over a horizon). The predictor is unchanged.

        Parameters
        ----------
        n_steps : int
            Steps ahead (0: only the start).
        dt_s : float
            Period of each step (s), usually the command period.
        start : GaussianState, optional
            Belief at the pending command's stamp (default :attr:`state`, the open-loop
            belief); e.g. a measured pose with the filter's velocities.

        Returns
        -------
        mean : ndarray of shape (n_steps + 1, 5)
            ``x, y, theta, v_prev, omega_prev`` at the pending command's stamp and after each
            step.
        cov : ndarray of shape (n_steps + 1, 5, 5)

        Raises
        ------
        InputError
            No command yet, ``n_steps`` negative, ``dt_s`` not positive and finite.
        """
        if self._pending is None:
            raise InputError("no command to look ahead from: call add_command first")
        if n_steps < 0:
            raise InputError(f"n_steps must be 0 or more, got {n_steps}")
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise InputError(f"dt_s must be a positive period in seconds, got {dt_s}")
        _, l0, r0, terr = self._pending
        model = self._model(terr)
        st = self.state if start is None else start
        means = np.empty((n_steps + 1, 5))
        covs = np.empty((n_steps + 1, 5, 5))
        means[0], covs[0] = st.mean, st.cov
        lp, rp = self._lr_prev
        for k in range(n_steps):
            cmd = np.array([lp, l0, rp, r0])
            st, _, _, _ = velocity_step(st, model, cmd, dt_s, self.use_ukf, self.noise)
            means[k + 1], covs[k + 1] = st.mean, st.cov
            lp, rp = l0, r0
        return means, covs


@dataclass(frozen=True)
class DynamicResult:
    """Output of :func:`run_dynamic`: the trajectory and the classification history."""

    trajectory: Trajectory
    class_stamp_ns: np.ndarray
    class_raw: np.ndarray
    class_filtered: np.ndarray
    belief: np.ndarray
    classes: list[str] = field(default_factory=list)


def run_dynamic(log: DriveLog, ds: VelocityDataset, classifier: TerrainClassifier,
                models: Mapping[str, VelocityModel],
                tau_mps: float = DEFAULT_TAU_MPS, use_ukf: bool = True, use_bayes: bool = True,
                initial_terrain: str | None = None, noise: str = "augmented") -> DynamicResult:
    """Replay a drive through :class:`DynamicPredictor`, interleaving IMU samples and commands
    by time as they would arrive on the robot (``initial_terrain``, ``noise``: as there; by
    default the steps before the first classification apply the belief-weighted mixture,
    labelled ``"mixture"``)."""
    t_imu = np.asarray(log.imu.stamp_ns, dtype=np.int64)
    az = np.asarray(log.imu.linear_acceleration, dtype=float)[:, 2]
    pred = DynamicPredictor(classifier, models, tau_mps=tau_mps, use_ukf=use_ukf,
                            use_bayes=use_bayes, start=initial_pose_state(*ds.pose_xyt[0]),
                            initial_terrain=initial_terrain, noise=noise)
    K = ds.stamp_ns.size
    means = np.empty((K, 5))
    covs = np.empty((K, 5, 5))
    vel = np.empty((K - 1, 4))
    applied = []
    cut = np.searchsorted(t_imu, ds.stamp_ns, side="right")
    lo = 0
    for k in range(K):
        pred.add_imu(t_imu[lo : cut[k]], az[lo : cut[k]])
        lo = cut[k]
        if k < K - 1:
            st = pred.add_command(int(ds.stamp_ns[k]), ds.left[k], ds.right[k])
        else:
            st = pred.finish(int(ds.stamp_ns[k]))
        means[k], covs[k] = st.mean, st.cov
        if k > 0:
            m, v, terr = pred.last_step
            vel[k - 1] = [m[0], m[1], v[0], v[1]]
            applied.append(terr)
    _warn_oor(pred.n_out_of_range, set(applied))
    traj = Trajectory(ds.stamp_ns, means, covs, vel[:, 0], vel[:, 1], vel[:, 2], vel[:, 3],
                      np.array(applied), pred.n_out_of_range)
    C = len(pred.classes)
    if pred.classifications:
        cs, raw, filt, bel = zip(*pred.classifications, strict=True)
        return DynamicResult(traj, np.array(cs, dtype=np.int64), np.array(raw), np.array(filt),
                             np.vstack(bel), pred.classes)
    return DynamicResult(traj, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=str),
                         np.zeros(0, dtype=str), np.zeros((0, C)), pred.classes)
