"""Estimating the installation errors from GCP observations (docs/model.md §9).

- :func:`estimate_nonlinear` — any subset of the registry's parameters, robust losses, analytic
  Jacobian, weighted by each observation's total noise (the default);
- :func:`estimate_linear` — the paper's linear estimator of (δy, δp, δr, δα, δβ), corrected.
"""

from boresight.calibrate.linear import LINEAR_FREE, estimate_linear, linear_system
from boresight.calibrate.nonlinear import LOSSES, estimate_nonlinear, noise_whitening
from boresight.calibrate.observations import Observations
from boresight.calibrate.result import Calibration, FitStatistics, check_free

__all__ = [
    "LINEAR_FREE",
    "LOSSES",
    "Calibration",
    "FitStatistics",
    "Observations",
    "check_free",
    "estimate_linear",
    "estimate_nonlinear",
    "linear_system",
    "noise_whitening",
]
