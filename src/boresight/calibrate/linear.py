"""The paper's linear estimator of (δy, δp, δr, δα, δβ) — §3.4, as corrected in docs/model.md §9.

Per observation, with everything else at its current value::

    A = R(δ) · R(ψ, θ, φ) · R(Φ)              NED ← housing
    m = housing_from_gimbal′ · gimbal_from_det · unit(d_det)       the measured ray, housing frame
    n = unit(ned_from_ecef · (T_E − S_E))     the direction camera → GCP (eq. 11)
    n − A·m = −[A·m]× · ω_N − A·[m]× · ω_A     ω_N = (dδr, dδp, dδy), ω_A = (dδα, dδβ, 0)

Three rows per observation are stacked into X (3K × 5) and y and solved by
least squares (``numpy.linalg.lstsq``, SVD — never (XᵀX)⁻¹ explicitly), and
optionally iterated, re-linearising at the new values.  The covariance is
s²·(XᵀX)⁺ with s² from the residuals on 2K − 5 degrees of freedom (each
observation's three rows carry two independent directions).
"""

from __future__ import annotations

import numpy as np

from boresight.calibrate.nonlinear import noise_whitening, whiten
from boresight.calibrate.observations import Observations
from boresight.calibrate.result import (
    Calibration,
    FitStatistics,
    check_free,
    diagnose,
    summarize_fit,
)
from boresight.chain import (
    gimbal_from_det,
    housing_from_gimbal,
    ned_from_body,
    pixel2det,
    projection_centre_ecef,
)
from boresight.defaults import REFRACTION, atmosphere
from boresight.geodesy import ecef_from_ned, geodetic2ecef
from boresight.jacobian import projection_jacobian
from boresight.rotation import compose, skew, ypr
from boresight.sensor import SensorModel

__all__ = ["LINEAR_FREE", "linear_system", "estimate_linear"]

LINEAR_FREE = ("attitude_bias", "gimbal_misalignment")
# unknown order (δy, δp, δr, δα, δβ) → positions in ω_N = (δr, δp, δy) and ω_A = (δα, δβ, 0)
_NAMES = [
    ("attitude_bias", 0),
    ("attitude_bias", 1),
    ("attitude_bias", 2),
    ("gimbal_misalignment", 0),
    ("gimbal_misalignment", 1),
]


def linear_system(sensor: SensorModel, obs: Observations):
    """X (3K × 5) and y (3K) of docs/model.md §9 at the sensor's current values."""
    f = obs.frames
    d_det, _ = pixel2det(sensor, f)
    housing_m = compose(housing_from_gimbal(sensor, f.gimbal), gimbal_from_det(sensor))
    m = (np.broadcast_to(housing_m, (obs.n, 3, 3)) @ d_det[..., None])[..., 0]
    m /= np.linalg.norm(m, axis=-1, keepdims=True)
    a = compose(ned_from_body(sensor, f.yaw, f.pitch, f.roll), ypr(*sensor.value("boresight")))
    a = np.broadcast_to(a, (obs.n, 3, 3))
    am = (a @ m[..., None])[..., 0]
    target = geodetic2ecef(obs.gcp_lat, obs.gcp_lon, obs.gcp_h)
    rel = target - projection_centre_ecef(sensor, f)
    n_ned = (np.swapaxes(ecef_from_ned(f.lat, f.lon), -1, -2) @ rel[..., None])[..., 0]
    n_ned /= np.linalg.norm(n_ned, axis=-1, keepdims=True)
    xn = -skew(am)  # columns: δr, δp, δy
    xa = -(a @ skew(m))  # columns: δα, δβ, (unused)
    x = np.concatenate(
        [xn[..., 2:3], xn[..., 1:2], xn[..., 0:1], xa[..., 0:1], xa[..., 1:2]], axis=-1
    )
    return x.reshape(-1, 5), (n_ned - am).reshape(-1)


def estimate_linear(
    sensor: SensorModel, obs: Observations, iterations: int = 3, refraction=REFRACTION
) -> Calibration:
    """The paper's estimator: corrections to attitude bias and gimbal misalignment by linear least squares.

    Parameters
    ----------
    iterations : int
        Re-linearisations (1 = the paper's single solve; 3, the default, removes the second-order
        terms the paper drops).

    Examples
    --------
    >>> import numpy as np
    >>> from boresight.simulate.paper_sec4 import TRUE_RESIDUALS_DEG, paper_sec4
    >>> sim = paper_sec4(400, seed=2)
    >>> cal = estimate_linear(sim.sensor_nominal, sim.observations)
    >>> est, sigma, _ = cal.file_units()
    >>> bool(np.all(np.abs(est - np.concatenate(list(TRUE_RESIDUALS_DEG.values()))) < 4 * sigma))    # the paper's §4
    True
    """
    refraction = atmosphere(refraction)
    check_free(sensor, list(LINEAR_FREE), obs.n)
    if refraction is not None:
        obs = obs.apparent(sensor, refraction)
    current = sensor
    start = np.concatenate([sensor.value("attitude_bias"), sensor.value("gimbal_misalignment")])
    for _ in range(max(1, iterations)):
        x, y = linear_system(current, obs)
        theta, *_ = np.linalg.lstsq(x, y, rcond=None)
        bias = current.value("attitude_bias") + theta[:3]
        mis = current.value("gimbal_misalignment") + theta[3:]
        current = current.with_values(attitude_bias=bias, gimbal_misalignment=mis)
    x, y = linear_system(current, obs)
    resid = y - x @ np.linalg.lstsq(x, y, rcond=None)[0]
    dof = max(2 * obs.n - 5, 1)
    s2 = float(resid @ resid) / dof
    estimate = np.concatenate(
        [current.value("attitude_bias"), current.value("gimbal_misalignment")]
    )
    # covariance of the unweighted solve, scaled by its own residual variance; report pixel residuals
    # and outliers the same way the nonlinear estimator does, so the two can be compared
    jac = projection_jacobian(
        current, obs.frames, obs.gcp_lat, obs.gcp_lon, obs.gcp_h, list(LINEAR_FREE), engine="numba"
    )
    resid_px = np.stack([obs.frames.u - jac.u, obs.frames.v - jac.v], axis=1)
    whitening = noise_whitening(current, jac.d_meas)
    resid_w = whiten(resid_px, *whitening)
    fit_w = summarize_fit(-whiten(jac.d_params, *whitening).reshape(-1, 5), resid_w, resid_px, 5)
    u, s, vt = np.linalg.svd(x, full_matrices=False)
    cov = (vt.T / s**2) @ vt * s2
    sigma = np.sqrt(np.diag(cov))
    fit = FitStatistics(
        cov,
        sigma,
        cov / np.outer(sigma, sigma),
        float(s.max() / s.min()),
        fit_w.chi2_reduced,
        int(np.sum(s > s.max() * 1e-12)),
        resid_px,
        fit_w.residual_norm,
        fit_w.outlier,
    )
    warnings = diagnose(current, obs, _NAMES, fit)
    return Calibration(
        method="linear",
        loss="linear",
        free=list(LINEAR_FREE),
        names=list(_NAMES),
        start=start,
        estimate=estimate,
        fit=fit,
        warnings=warnings,
        sensor=current,
        n_obs=obs.n,
        iterations=max(1, iterations),
        rows=obs.rows,
    )
