"""Compute budgets for the motion models: a budgeted L-BFGS-B for the GP core's ``optimizer=`` hook (the callable form of
:func:`terragp.gp._optimize.maximise_lml`): the hyperparameter search of the motion models is a
means to an end, so it stops after ``maxiter`` iterations instead of polishing the last digits."""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

__all__ = ["bounded_lbfgs", "limit_blas_threads"]


def bounded_lbfgs(maxiter: int = 40):
    """An optimizer callable ``(obj, theta0, bounds) -> (theta, value)`` with an iteration cap."""

    def opt(obj, theta0, bounds):
        res = minimize(obj, np.asarray(theta0, dtype=float), jac=True, method="L-BFGS-B",
                       bounds=bounds, options={"maxiter": int(maxiter)})
        return res.x, float(res.fun)

    return opt


def limit_blas_threads(n: int | None = 1):
    """Context manager: run BLAS/LAPACK with at most ``n`` threads (``None``: unchanged).

    The motion models factorise matrices of at most a few thousand rows, where a second BLAS
    thread gains little; on a machine whose cores are shared with other jobs a multi-threaded
    BLAS call can instead wait for a free core on every call (measured here: a 90 x 90 ``dpotri``
    took 0.06 ms single-threaded and up to 180 ms with two threads under load).
    """
    from contextlib import nullcontext

    if n is None:
        return nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=int(n), user_api="blas")
