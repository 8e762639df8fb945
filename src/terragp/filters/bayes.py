"""The 2-step discrete Bayes filter over terrain classes of seed 001, eqs. (12)-(13).

The state is the pair of the two last posterior beliefs ``b(x_{t-1|t-1})`` and
``b(x_{t-2|t-2})``; as in Stone Soup both steps are pure functions that return a new state:
``predict(state, T) -> BeliefState`` and ``update(state, likelihood) -> BeliefState``. The
prediction (eq. 12) sums a second-order transition model over both; the update (eq. 13) brings
in the classifier's output ``q(c_t | z_t)`` through the classifier's confusion matrix:

    b(x_t|t) ∝ sum_c  p(x_t | c_t = c) q(c_t = c | z_t) / p(x_t)  *  b(x_t|t-1)

Derivation (what makes the factor a likelihood). A Bayes filter needs ``p(z_t | x_t)`` up to a
factor that does not depend on ``x_t``. By Bayes, ``p(z | x) = p(x | z) p(z) / p(x)`` and
``p(z)`` cancels in the normalisation, so

    p(z | x)  ∝  p(x | z) / p(x)                                         (*)

*provided* ``p(x | z)`` and ``p(x)`` belong to one joint distribution: the one the classifier's
probabilities are calibrated under. Eq. (13) writes ``p(x | z) = sum_c p(x | c, z) q(c | z)``.

* The scaled likelihood (the terrain classifiers' default, Bourlard & Morgan 1994): the
  classifier's output, calibrated on held-out data (:func:`fit_temperature`,
  :func:`calibrate`), *is* ``p(x | z)``, i.e. ``p(x | c, z) = [x = c]``; ``p(x)`` is the class
  share of the data it was calibrated on. Pass ``confusion=None, prior=p(x)``: the factor is
  ``q(x | z) / p(x)`` and (*) holds exactly as far as ``q`` is calibrated. A Dirichlet
  pseudo-count ``alpha`` per class mixes ``q`` with ``p(x)`` first
  (``q <- (1 - s) q + s p(x)``, ``s = C alpha / (N + C alpha)``), so no factor is below ``s``.
* The confusion form (``p(x | c, z) = p(x | c)``): :func:`soft_confusion` estimates the joint
  ``P[x, c] ∝ sum_{n: y_n = x} q(c | z_n) + alpha`` from held-out outputs; ``p(x | c)`` is its
  column-normalised form and ``p(x)`` its row shares (the default prior of
  :func:`observation_likelihood`). With one table, ``sum_x p(x) L(x) = sum_c q(c | z) = 1``.
  But applied to *calibrated* outputs it counts the confusion twice (``q`` already is
  ``p(x | z)``) and blurs the evidence of classes that are confused with others.

Both satisfy ``sum_x p(x) L(x) = 1`` for every output (no class gains on average).

What went wrong before (issue 9): the confusion counted *hard* answers ``argmax q`` while the
factor weighted its columns by *soft* outputs. ``p(x | c) / p(x) = p(c | x) / p(c)`` with
``p(c)`` the share of hard answers ``c``: a class the classifier seldom names has a small
column, nearly pure, so ``p(x = small | c = small) / p(small)`` is large (1 / p(small) in the
limit), and every soft output's small mass on it (0.018 in the report) is multiplied by that
ratio, while the small class's windows that the cross validation called "victim" also raise
``p(small | c = victim)``. On data built to show it (tests/filters/test_bayes.py: an
under-confident classifier, a small class scoring near a bigger one) a victim class with raw
recall 0.9 falls to 0.0 after filtering with ``p_stay = 0.9``; with the scaled likelihood of
calibrated outputs, a learned stay probability and the safeguard of
:func:`select_stay_probability` every recall stays within 0.1 of raw. On BorealTC (5
run-grouped splits) the old form erased a class in 2 of 5 splits, the scaled likelihood in none
(measurements in the terragp notes for issue 9).

Transitions: :func:`stay_probability` learns the stay probability from terrain durations in
windows (a Beta prior keeps it below 1), :func:`transition_tensor` spreads the rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from terragp.errors import InputError

__all__ = [
    "BeliefState",
    "calibrate",
    "estimate_transition_tensor",
    "filter_sequence",
    "fit_temperature",
    "fit_temperature_bias",
    "initial_state",
    "observation_likelihood",
    "predict",
    "select_stay_probability",
    "soft_confusion",
    "stay_probability",
    "step",
    "transition_tensor",
    "update",
]


@dataclass(frozen=True)
class BeliefState:
    """The 2-step filter's state.

    Attributes
    ----------
    belief : ndarray of shape (C,)
        ``b(x_{t-1|t-1})``, the last posterior; right after :func:`predict` the prediction
        ``b(x_t|t-1)``.
    previous : ndarray of shape (C,)
        ``b(x_{t-2|t-2})``; right after :func:`predict` the last posterior ``b(x_{t-1|t-1})``
        (the history is shifted by the prediction, so :func:`update` keeps it).
    """

    belief: np.ndarray
    previous: np.ndarray


def _check_prob(p: np.ndarray, name: str, n: int | None = None) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.ndim != 1 or (n is not None and p.size != n):
        raise InputError(f"{name} must be a vector of {n or 'C'} probabilities, "
                         f"got shape {p.shape}")
    total = float(p.sum())
    if not math.isfinite(total) or total <= 0 or float(p.min()) < 0:  # NaN/inf: a sum not finite
        raise InputError(f"{name} must be finite, non-negative and not all zero, got {p}")
    return p / total


def initial_state(n_classes: int, prior: np.ndarray | None = None) -> BeliefState:
    """Both beliefs set to ``prior`` (uniform by default)."""
    if int(n_classes) < 2:
        raise InputError(f"need at least 2 terrain classes, got {n_classes}")
    if prior is None:
        b = np.full(n_classes, 1.0 / n_classes)
    else:
        b = _check_prob(prior, "prior", n_classes)
    return BeliefState(b.copy(), b.copy())


def transition_tensor(n_classes: int, p_stay: float = 0.9,
                      p_back: float | None = None) -> np.ndarray:
    """A second-order transition model ``T[i, j, k] = p(x_t = k | x_{t-1} = j, x_{t-2} = i)``.

    The robot stays on its terrain with probability ``p_stay``; after a change (``i != j``)
    going straight back to ``i`` has probability ``p_back`` (default ``(1 - p_stay) / (4 (C - 1))``,
    a flip-flop between terrains within two windows being rare on real ground), the rest spread
    evenly over the other terrains.
    """
    C = int(n_classes)
    if C < 2:
        raise InputError(f"need at least 2 terrain classes, got {n_classes}")
    if not 0.0 < p_stay < 1.0:
        raise InputError(f"p_stay must be in (0, 1), got {p_stay}")
    if p_back is None:
        p_back = (1.0 - p_stay) / (4.0 * (C - 1))
    if not 0.0 <= p_back <= 1.0 - p_stay:
        raise InputError(f"p_back must be in [0, 1 - p_stay], got {p_back}")
    T = np.empty((C, C, C))
    for i in range(C):
        for j in range(C):
            row = np.full(C, (1.0 - p_stay) / (C - 1))
            row[j] = p_stay
            if i != j and C > 2:
                others = [k for k in range(C) if k not in (i, j)]
                row[i] = p_back
                row[others] = (1.0 - p_stay - p_back) / len(others)
            elif i != j:
                row[i] = 1.0 - p_stay
            T[i, j] = row
    return T


def estimate_transition_tensor(sequences: list[np.ndarray], n_classes: int,
                               pseudo_count: float = 1.0) -> np.ndarray:
    """Count terrain triples ``(x_{t-2}, x_{t-1}, x_t)`` in labelled index sequences, with a
    Dirichlet pseudo-count, into a transition tensor."""
    C = int(n_classes)
    counts = np.full((C, C, C), float(pseudo_count))
    for seq in sequences:
        s = np.asarray(seq, dtype=int)
        if s.size and (s.min() < 0 or s.max() >= C):
            raise InputError(f"class indices must be in [0, {C}), got {s.min()}..{s.max()}")
        for a, b, c in zip(s[:-2], s[1:-1], s[2:], strict=True):
            counts[a, b, c] += 1.0
    return counts / counts.sum(axis=2, keepdims=True)


def _check_probas(P: np.ndarray, name: str) -> np.ndarray:
    P = np.asarray(P, dtype=float)
    if P.ndim != 2 or P.shape[1] < 2:
        raise InputError(f"{name} must be (N, C) probabilities with C >= 2, got shape {P.shape}")
    if not np.all(np.isfinite(P)) or np.any(P < 0):
        raise InputError(f"{name} must be finite and non-negative")
    return P


def calibrate(proba: np.ndarray, temperature: float,
              bias: np.ndarray | None = None) -> np.ndarray:
    """Temperature scaling (Guo et al. 2017): ``q ∝ p^(1 / T)``, i.e. the softmax of
    ``log p / T``; ``T > 1`` softens, ``T < 1`` sharpens, the argmax is unchanged. With
    ``bias`` (C,), the softmax of ``log p / T + bias`` (a class-wise shift of the log odds,
    which can change the argmax).

    ``proba`` is (C,) or (N, C); zeros stay zeros (``log 0 / T``).
    """
    T = float(temperature)
    if not np.isfinite(T) or T <= 0:
        raise InputError(f"temperature must be positive, got {temperature}")
    P = np.asarray(proba, dtype=float)
    with np.errstate(divide="ignore"):
        L = np.log(np.clip(P, 0.0, None)) / T
    if bias is not None:
        L = L + np.asarray(bias, dtype=float)
    L -= np.max(L, axis=-1, keepdims=True)
    Q = np.exp(L)
    return Q / Q.sum(axis=-1, keepdims=True)


def fit_temperature(proba: np.ndarray, y: np.ndarray,
                    bounds: tuple[float, float] = (0.05, 20.0)) -> float:
    """The temperature that minimises the log loss of :func:`calibrate` on held-out outputs.

    One parameter, so a few independent runs suffice, and the argmax (the raw decision) is
    kept: the recalibration cannot change the raw classifier's accuracy.

    Parameters
    ----------
    proba : ndarray of shape (N, C)
        Held-out class probabilities (e.g. run-grouped cross-validation outputs).
    y : ndarray of shape (N,)
        True class indices.
    bounds : (float, float)
        Search range of ``T``.
    """
    from scipy.optimize import minimize_scalar

    P = _check_probas(proba, "proba")
    yi = np.asarray(y, dtype=int)
    if yi.shape != (P.shape[0],) or yi.size == 0 or yi.min() < 0 or yi.max() >= P.shape[1]:
        raise InputError(f"y must hold {P.shape[0]} class indices in [0, {P.shape[1]})")
    logp = np.log(np.clip(P, 1e-300, None))

    def nll(log_t: float) -> float:
        z = logp / np.exp(log_t)
        z -= z.max(axis=1, keepdims=True)
        lse = np.log(np.exp(z).sum(axis=1))
        return float(np.mean(lse - z[np.arange(yi.size), yi]))

    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    res = minimize_scalar(nll, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    return float(np.exp(res.x))


def fit_temperature_bias(proba: np.ndarray, y: np.ndarray, penalty: float = 10.0
                         ) -> tuple[float, np.ndarray]:
    """Temperature and class biases of :func:`calibrate` by penalised log loss on held-out
    outputs: ``mean(-log q_y) + penalty / (2 N) |b|^2`` (a Gaussian prior on ``b``, worth
    ``penalty`` windows; ``sum b = 0`` is enforced by centring). Returns ``(T, b)``."""
    from scipy.optimize import minimize

    P = _check_probas(proba, "proba")
    yi = np.asarray(y, dtype=int)
    N, C = P.shape
    if yi.shape != (N,) or N == 0 or yi.min() < 0 or yi.max() >= C:
        raise InputError(f"y must hold {N} class indices in [0, {C})")
    logp = np.log(np.clip(P, 1e-300, None))
    Y = np.eye(C)[yi]

    def obj(theta: np.ndarray) -> tuple[float, np.ndarray]:
        T = np.exp(theta[0])
        b = theta[1:] - theta[1:].mean()
        z = logp / T + b
        z -= z.max(axis=1, keepdims=True)
        e = np.exp(z)
        S = e / e.sum(axis=1, keepdims=True)
        f = float(np.mean(np.log(e.sum(axis=1)) - z[np.arange(N), yi]))
        f += 0.5 * penalty / N * float(b @ b)
        R = (S - Y) / N
        g_b = R.sum(axis=0) + penalty / N * b
        g_b -= g_b.mean()
        g_t = float(np.sum(R * (-logp / T)))
        return f, np.concatenate([[g_t], g_b])

    t0 = np.concatenate([[np.log(fit_temperature(P, yi))], np.zeros(C)])
    bounds = [(np.log(0.05), np.log(20.0))] + [(-10.0, 10.0)] * C
    res = minimize(obj, t0, jac=True, method="L-BFGS-B", bounds=bounds)
    b = res.x[1:] - res.x[1:].mean()
    return float(np.exp(res.x[0])), b


def soft_confusion(proba: np.ndarray, y: np.ndarray, n_classes: int,
                   pseudo_count: float = 1.0) -> np.ndarray:
    """``P[x, c] = sum_{n: y_n = x} q_n(c) + pseudo_count``: the joint table of true class ``x``
    and classifier output ``c`` behind eq. (13) (see the module docstring).

    Built from the same (calibrated) probabilities that later enter the filter, with a
    Dirichlet pseudo-count per cell so that no ``p(x | c)`` is zero.
    """
    C = int(n_classes)
    P = _check_probas(proba, "proba")
    if P.shape[1] != C:
        raise InputError(f"proba has {P.shape[1]} columns for {C} classes")
    yi = np.asarray(y, dtype=int)
    if yi.shape != (P.shape[0],) or (yi.size and (yi.min() < 0 or yi.max() >= C)):
        raise InputError(f"y must hold {P.shape[0]} class indices in [0, {C})")
    if not pseudo_count > 0:
        raise InputError(f"pseudo_count must be positive, got {pseudo_count}")
    M = np.full((C, C), float(pseudo_count))
    np.add.at(M, yi, P / P.sum(axis=1, keepdims=True))
    return M


def stay_probability(labels: np.ndarray, groups: np.ndarray | None = None,
                     prior: tuple[float, float] = (1.0, 1.0)) -> float:
    """Stay probability per window from terrain durations, a Beta-geometric estimate.

    ``labels`` (class indices) of windows in time order within each group (a run; ``None``:
    one sequence). Each maximal stretch of one label within a group is a terrain segment of
    ``d`` windows; with geometric durations the change probability per window is
    ``(n_segments + a) / (sum d + a + b)`` (``prior = (a, b)``, a Beta(a, b) prior on it). A
    run's end counts as its last segment's end: the run shows the terrain lasted that long, not
    longer, so single-terrain runs give ``p_stay = 1 - 1 / (mean run length)`` in the limit of
    many runs, and the prior keeps it below 1 for short data.
    """
    lab = np.asarray(labels)
    g = np.zeros(lab.size, dtype=int) if groups is None else np.asarray(groups)
    if g.shape != lab.shape:
        raise InputError(f"groups must match labels: {g.shape} vs {lab.shape}")
    a, b = float(prior[0]), float(prior[1])
    if not (a > 0 and b > 0):
        raise InputError(f"prior must be two positive numbers, got {prior}")
    n_seg = 0
    for u in dict.fromkeys(g.tolist()):
        s = lab[g == u]
        n_seg += 1 + int(np.sum(s[1:] != s[:-1]))
    return float(1.0 - (n_seg + a) / (lab.size + a + b))


def observation_likelihood(proba: np.ndarray, confusion: np.ndarray | None = None,
                           prior: np.ndarray | None = None) -> np.ndarray:
    """The factor of eq. (13): ``sum_c p(x | c) p(c | z) / p(x)`` for every terrain ``x``.

    Parameters
    ----------
    proba : ndarray of shape (C,)
        The classifier's class probabilities ``p(c_t | z_t)``.
    confusion : ndarray of shape (C, C), optional
        ``confusion[x, c]``: true class ``x`` (rows) and output ``c`` (columns) on held-out
        data, hard counts or the soft table of :func:`soft_confusion`. ``None`` trusts the
        classifier: ``p(x | c) = [x = c]``.
    prior : ndarray of shape (C,), optional
        ``p(x)``; default the row sums of ``confusion`` (uniform without one): the prior
        consistent with ``p(x | c)`` (module docstring). Without a confusion, pass the class
        shares the classifier was trained with to get the scaled likelihood.
    """
    p = _check_prob(proba, "proba")
    C = p.size
    post: np.ndarray | None = None  # without a confusion p(x | c) = [x = c]: the sum is p
    if confusion is not None:
        M = np.asarray(confusion, dtype=float)
        if M.shape != (C, C) or np.any(M < 0) or not np.all(np.isfinite(M)):
            raise InputError(f"confusion must be a non-negative ({C}, {C}) count matrix, "
                             f"got {M.shape}")
        M = M + 1e-3  # keep every p(x | c) positive: a classifier is never certainly wrong
        post = M / M.sum(axis=0, keepdims=True)  # p(x | c): column-normalised counts
        if prior is None:
            prior = M.sum(axis=1)
    pri = np.full(C, 1.0 / C) if prior is None else _check_prob(prior, "prior", C)
    num = p if post is None else post @ p
    return num / pri  # seed 001, eq. (13): sum_c p(x|c) p(c|z) / p(x)


def predict(state: BeliefState, T: np.ndarray) -> BeliefState:
    """Eq. (12): ``b(x_t|t-1) ∝ sum_j sum_i T[i, j, k] b_{t-1}(j) b_{t-2}(i)``.

    Returns the predicted state: ``belief`` is ``b(x_t|t-1)`` and ``previous`` the last
    posterior ``b(x_{t-1|t-1})``.
    """
    C = state.belief.size
    if T.shape != (C, C, C):
        raise InputError(f"transition tensor must be ({C}, {C}, {C}), got {T.shape}")
    b = np.einsum("ijk,j,i->k", T, state.belief, state.previous)  # seed 001, eq. (12)
    return BeliefState(belief=b / b.sum(), previous=state.belief)


def update(predicted: BeliefState, likelihood: np.ndarray) -> BeliefState:
    """Eq. (13): multiply the prediction of :func:`predict` by the observation factor, normalise.

    ``previous`` (already shifted by :func:`predict`) is kept.
    """
    lik = np.asarray(likelihood, dtype=float)
    b = np.asarray(predicted.belief, dtype=float) * lik
    s = b.sum()
    if not np.isfinite(s) or s <= 0:
        # the observation contradicts the prediction entirely: fall back to the observation alone
        b = lik
        s = b.sum()
    return BeliefState(belief=b / s, previous=predicted.previous)


def step(state: BeliefState, proba: np.ndarray, T: np.ndarray,
         confusion: np.ndarray | None = None, prior: np.ndarray | None = None) -> BeliefState:
    """One classification: predict (eq. 12) and update (eq. 13)."""
    return update(predict(state, T), observation_likelihood(proba, confusion, prior))


def filter_sequence(probas: np.ndarray, T: np.ndarray, confusion: np.ndarray | None = None,
                    prior: np.ndarray | None = None, init: BeliefState | None = None) -> np.ndarray:
    """Run the filter over a sequence of classifier outputs (N, C); returns beliefs (N, C)."""
    P = np.asarray(probas, dtype=float)
    if P.ndim != 2:
        raise InputError(f"probas must be (N, C), got shape {P.shape}")
    st = init or initial_state(P.shape[1])
    out = np.empty_like(P)
    for n in range(P.shape[0]):
        st = step(st, P[n], T, confusion, prior)
        out[n] = st.belief
    return out


def _recalls(pred: np.ndarray, y: np.ndarray, C: int) -> np.ndarray:
    return np.array([np.mean(pred[y == c] == c) for c in range(C) if np.any(y == c)])


def select_stay_probability(probas: np.ndarray, y: np.ndarray, groups: np.ndarray | None,
                            candidates: list[float], confusion: np.ndarray | None = None,
                            prior: np.ndarray | None = None, max_recall_drop: float = 0.1
                            ) -> tuple[float | None, dict]:
    """The safeguard: the filter strength that held-out data say helps, or none.

    Every candidate stay probability filters each group's held-out outputs (in the order
    given) with :func:`transition_tensor` and the given observation model; a candidate
    *qualifies* when its balanced accuracy is at least the raw argmax's and no class's recall is
    more than ``max_recall_drop`` below its raw recall. The qualifying candidate with the
    highest balanced accuracy (above the raw one) is returned; ``None`` means "do not filter",
    which trivially qualifies. So on these outputs, by construction, the choice never lowers
    the balanced accuracy nor any recall by more than ``max_recall_drop``; on other data it is
    the estimate these outputs give.

    Parameters
    ----------
    probas : ndarray of shape (N, C)
        Held-out (calibrated) classifier outputs.
    y : ndarray of shape (N,)
        True class indices.
    groups : ndarray of shape (N,) or None
        Sequence ids (runs), each run's rows in time order; ``None``: one sequence.
    candidates : list of float
        Stay probabilities in (0, 1) to try.
    confusion, prior : see :func:`observation_likelihood`.
    max_recall_drop : float

    Returns
    -------
    best : float or None
    info : dict
        ``balanced_accuracy_raw``, ``recall_raw`` (per class present), and
        ``balanced_accuracy`` and ``recall`` per candidate.
    """
    P = _check_probas(probas, "probas")
    C = P.shape[1]
    yi = np.asarray(y, dtype=int)
    if yi.shape != (P.shape[0],):
        raise InputError(f"y must hold {P.shape[0]} class indices, got shape {yi.shape}")
    g = np.zeros(yi.size, dtype=int) if groups is None else np.asarray(groups)
    seqs = [np.flatnonzero(g == u) for u in dict.fromkeys(g.tolist())]
    raw_rec = _recalls(np.argmax(P, axis=1), yi, C)
    raw_bal = float(raw_rec.mean())
    best, best_bal, tried, recalls = None, raw_bal, {}, {}
    for p in candidates:
        T = transition_tensor(C, float(p))
        pred = np.empty(yi.size, dtype=int)
        for s in seqs:
            pred[s] = np.argmax(filter_sequence(P[s], T, confusion, prior), axis=1)
        rec = _recalls(pred, yi, C)
        bal = float(rec.mean())
        tried[float(p)] = bal
        recalls[float(p)] = rec.tolist()
        if bal > best_bal and np.all(rec >= raw_rec - max_recall_drop):
            best, best_bal = float(p), bal
    return best, {"balanced_accuracy_raw": raw_bal, "balanced_accuracy": tried,
                  "recall_raw": raw_rec.tolist(), "recall": recalls}
