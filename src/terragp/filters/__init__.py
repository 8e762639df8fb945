"""State estimation filters: the unscented Kalman filter and the 2-step terrain Bayes filter.

Both are pure functions over small frozen state objects: ``predict(state, ...) -> state`` and
``update(...) -> state``.
"""

from terragp.filters import bayes, ukf
from terragp.filters.bayes import BeliefState, transition_tensor
from terragp.filters.ukf import GaussianState, SigmaPointParams, wrap_angle

__all__ = [
    "BeliefState",
    "GaussianState",
    "SigmaPointParams",
    "bayes",
    "transition_tensor",
    "ukf",
    "wrap_angle",
]
