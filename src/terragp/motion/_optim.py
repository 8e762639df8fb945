"""A budgeted L-BFGS-B for the GP core's ``optimizer=`` hook (the callable form of
:func:`terragp.gp._optimize.maximise_lml`): the hyperparameter search of the motion models is a
means to an end, so it stops after ``maxiter`` iterations instead of polishing the last digits."""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

__all__ = ["bounded_lbfgs"]


def bounded_lbfgs(maxiter: int = 40):
    """An optimizer callable ``(obj, theta0, bounds) -> (theta, value)`` with an iteration cap."""

    def opt(obj, theta0, bounds):
        res = minimize(obj, np.asarray(theta0, dtype=float), jac=True, method="L-BFGS-B",
                       bounds=bounds, options={"maxiter": int(maxiter)})
        return res.x, float(res.fun)

    return opt
