"""terragp's Gaussian-process core, following Rasmussen & Williams (2006).

Cut by role: :mod:`~terragp.gp.kernels`, :mod:`~terragp.gp.means`,
:mod:`~terragp.gp.likelihoods`, :mod:`~terragp.gp.inference` (exact, Laplace binary and
multi-class), the Newton-system solvers in :mod:`~terragp.gp.solvers`, the estimators in
:mod:`~terragp.gp.regression` and :mod:`~terragp.gp.classification` (sparse FITC-Laplace
classification with ``n_inducing=``: :mod:`~terragp.gp.sparse_inference`,
:mod:`~terragp.gp.sparse_classification`), state I/O in
:mod:`~terragp.gp.serialize`; dense linear algebra in the base module ``terragp._linalg``.
"""

from terragp.gp._optimize import bounded_lbfgs
from terragp.gp.classification import GPClassifier
from terragp.gp.kernels import (
    ConstantKernel,
    DotProduct,
    Kernel,
    Product,
    SquaredExponential,
    Sum,
    WhiteKernel,
    berczi_kernel,
)
from terragp.gp.likelihoods import Gaussian, Logistic, Probit, RobustLogistic
from terragp.gp.means import ConstantMean, LogMean, Mean, ZeroMean
from terragp.gp.regression import GPRegressor

__all__ = [
    "GPClassifier",
    "GPRegressor",
    "Kernel",
    "ConstantKernel",
    "SquaredExponential",
    "DotProduct",
    "WhiteKernel",
    "Sum",
    "Product",
    "berczi_kernel",
    "Mean",
    "ZeroMean",
    "ConstantMean",
    "LogMean",
    "Logistic",
    "Probit",
    "RobustLogistic",
    "Gaussian",
    "bounded_lbfgs",
]
