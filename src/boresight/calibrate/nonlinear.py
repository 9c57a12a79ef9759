"""Nonlinear estimation of any subset of the error parameters from GCP observations (docs/model.md §9).

Minimises ``Σ ρ(|L_k⁻¹ r_k|²)`` where r_k is the reprojection residual of
observation k (pixels) and ``L_k L_kᵀ = Σ_k`` its total noise covariance:
pixel noise plus the attitude, gimbal and position noise of the sensor file
mapped into pixels through the analytic Jacobian (first order).  ρ is
``linear``, ``huber`` or ``soft_l1`` (scipy.optimize.least_squares); the
Jacobian is analytic (:mod:`boresight.jacobian`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.optimize import least_squares

from boresight.calibrate.observations import Observations
from boresight.calibrate.result import Calibration, check_free, diagnose, summarize_fit
from boresight.defaults import F_SCALE, REFRACTION, atmosphere
from boresight.defaults import LOSSES as _LOSSES
from boresight.errors import InputError
from boresight.jacobian import projection_jacobian
from boresight.parameters import BY_NAME, PARAMETERS
from boresight.sensor import SensorModel

__all__ = ["LOSSES", "DEFAULT_F_SCALE", "noise_whitening", "whiten", "estimate_nonlinear"]

LOSSES = _LOSSES  # boresight.defaults: the one list for Python and the command line
#: Robust losses start down-weighting at this many σ of the whitened residual.
DEFAULT_F_SCALE = F_SCALE


def _with_vector(sensor: SensorModel, names, x):
    values = {}
    for p in PARAMETERS:
        idx = [j for j, (name, _) in enumerate(names) if name == p.name]
        if idx:
            v = np.array(sensor.value(p.name), dtype=float)
            for j in idx:
                v[names[j][1]] = x[j]
            values[p.name] = v
    return sensor.with_values(**values)


def noise_whitening(sensor: SensorModel, d_meas: np.ndarray, weights=None, d_ground=None):
    """Cholesky factors (l11, l21, l22) of each observation's 2 × 2 pixel covariance.

    Σ_k = σ_px²·I + J_m diag(σ_meas²) J_mᵀ with σ_meas = (attitude yaw/pitch/roll, gimbal ×2,
    position N/E/D) from the sensor's ``[noise]`` table (docs/model.md §8).

    With per-row *weights* (:class:`~boresight.calibrate.observations.ObservationWeights`): a row's own
    ``sigma_px`` replaces ``[noise].pixel_px``; its GCP's σ (east, north, up) adds ``J_g diag(σ²) J_gᵀ``
    through *d_ground* (K, 2, 3), ∂(u, v)/∂(e, n, u) in px/m.  Rows that share one pose are whitened each on
    its own here; their shared pose noise enters the estimate's covariance (:func:`shared_pose_covariance`).
    """
    nz = sensor.noise
    sig = np.array(list(nz.attitude_rad) + list(nz.gimbal_rad) + list(nz.position_m), dtype=float)
    jm = d_meas * sig[None, None, :]
    cov = jm @ np.swapaxes(jm, -1, -2)
    pixel = np.full(cov.shape[0], nz.pixel_px**2)
    if weights is not None:
        own = np.isfinite(weights.sigma_px)
        pixel[own] = weights.sigma_px[own] ** 2
        if d_ground is not None:
            s_h = np.nan_to_num(weights.gcp_sigma_horizontal_m)
            s_v = np.nan_to_num(weights.gcp_sigma_vertical_m)
            jg = d_ground * np.stack([s_h, s_h, s_v], axis=1)[:, None, :]
            cov += jg @ np.swapaxes(jg, -1, -2)
    cov[:, 0, 0] += pixel
    cov[:, 1, 1] += pixel
    floor = 1e-12
    l11 = np.sqrt(np.maximum(cov[:, 0, 0], floor))
    l21 = cov[:, 1, 0] / l11
    l22 = np.sqrt(np.maximum(cov[:, 1, 1] - l21 * l21, floor))
    return l11, l21, l22


def whiten(r, l11, l21, l22):
    """L⁻¹ r for stacks of 2-vectors r (N, 2) or of 2 × P matrices (N, 2, P)."""
    a = 1.0 / l11
    c = 1.0 / l22
    b = l21 * a * c
    if r.ndim == 3:
        a, b, c = a[:, None], b[:, None], c[:, None]
    out = np.empty_like(r)
    np.multiply(r[:, 0], a, out=out[:, 0])
    np.multiply(r[:, 1], c, out=out[:, 1])
    out[:, 1] -= b * r[:, 0]
    return out


def estimate_nonlinear(
    sensor: SensorModel,
    obs: Observations,
    free=("attitude_bias", "gimbal_misalignment"),
    loss: str = "linear",
    f_scale: float = DEFAULT_F_SCALE,
    max_nfev: int = 100,
    refraction=REFRACTION,
) -> Calibration:
    """Estimate the *free* parameter groups; everything else stays at the sensor file's values.

    Parameters
    ----------
    sensor : SensorModel
        Start values (and the fixed parameters) and the noise model used for weighting.
    obs : Observations
        K observations: one frame's measurements, the GCP's pixel and its coordinates each.
    free : sequence of str
        Registry names (:mod:`boresight.parameters`).
    loss : {"linear", "huber", "soft_l1"}
    f_scale : float
        Where the robust loss starts (whitened residual, σ).
    refraction : boresight.refraction.Atmosphere or None
        Treat the measured pixels as apparent directions through this atmosphere (GCPs are moved to where a
        straight ray sees them, :meth:`Observations.apparent`).

    Returns
    -------
    Calibration
        Estimate, covariance (from the final Jacobian, with robust weights), diagnostics and the
        calibrated sensor model.

    Raises
    ------
    InputError
        Unknown parameter names, a combination that is not estimable (δα with α₀ on a roll-pitch
        gimbal), fewer equations than unknowns, observations whose GCP is behind the camera.

    Examples
    --------
    >>> import numpy as np
    >>> from boresight.simulate.paper_sec4 import TRUE_RESIDUALS_DEG, paper_sec4
    >>> sim = paper_sec4(400, seed=2)
    >>> cal = estimate_nonlinear(sim.sensor_nominal, sim.observations, loss="huber")
    >>> est, sigma, _ = cal.file_units()
    >>> bool(np.all(np.abs(est - np.concatenate(list(TRUE_RESIDUALS_DEG.values()))) < 4 * sigma))
    True
    """
    refraction = atmosphere(refraction)
    free = check_free(sensor, free, obs.n)
    timed = obs.trajectory is not None and obs.times is not None
    if "time_offset" in free and not timed:
        raise InputError(
            "free: time_offset needs the images' times and the POS trajectory their poses come from "
            "(a 'time' column and --trajectory POS.csv)"
        )
    if timed:
        frames0, _ = obs.at_time_offset(float(sensor.value("time_offset")[0]))
        obs = replace(obs, frames=frames0)
    if refraction is not None:
        obs = obs.apparent(sensor, refraction)
    if loss not in LOSSES:
        raise InputError(f"loss={loss!r}: expected one of {', '.join(LOSSES)}")
    names = [(p.name, i) for p in PARAMETERS if p.name in free for i in range(p.size)]
    x0 = np.array([sensor.value(name)[i] for name, i in names], dtype=float)
    u_obs = np.stack([obs.frames.u, obs.frames.v], axis=1)

    jac0 = projection_jacobian(
        sensor, obs.frames, obs.gcp_lat, obs.gcp_lon, obs.gcp_h, free, engine="numba"
    )
    behind = ~(jac0.depth > 0)
    if np.any(behind):
        rows = ", ".join(str(r) for r in obs.rows[behind][:5])
        raise InputError(
            f"observation rows {rows}: the GCP is behind the camera with the start values; "
            "check the GCP coordinates and the frame's angles"
        )
    whitening = noise_whitening(
        sensor, jac0.d_meas, obs.weights, ground_jacobian(sensor, obs, free)
    )
    cache = {}

    moving = "time_offset" in free

    def evaluate(x):
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            s = _with_vector(sensor, names, x)
            frames, rates = obs.frames, None
            if moving:
                frames, pose = obs.at_time_offset(float(s.value("time_offset")[0]))
                rates = (pose.euler_rates, pose.vel_ned)
            cache[key] = projection_jacobian(
                s,
                frames,
                obs.gcp_lat,
                obs.gcp_lon,
                obs.gcp_h,
                free,
                measurements=False,
                engine="numba",
                rates=rates,
            )
        return cache[key]

    def fun(x):
        j = evaluate(x)
        return whiten(u_obs - np.stack([j.u, j.v], axis=1), *whitening).ravel()

    def jac(x):
        j = evaluate(x)
        return -whiten(j.d_params, *whitening).reshape(-1, len(names))

    x_start = _scan_time_offset(fun, x0, names, obs) if moving else x0
    res = least_squares(
        fun,
        x_start,
        jac=jac,
        loss=loss,
        f_scale=f_scale,
        x_scale="jac",
        method="trf",
        max_nfev=max_nfev,
        xtol=1e-10,
        ftol=1e-10,
        gtol=1e-10,
    )
    calibrated = _with_vector(sensor, names, res.x)
    resid_w = fun(res.x).reshape(-1, 2)
    final = evaluate(res.x)
    resid_px = u_obs - np.stack([final.u, final.v], axis=1)
    fit = summarize_fit(res.jac, resid_w, resid_px, len(names))
    fit = shared_pose_covariance(fit, res.jac, sensor, obs, jac0.d_meas, whitening)
    warnings = diagnose(sensor, obs, names, fit)
    if not res.success:
        warnings.append(f"the solver stopped without converging: {res.message}")
    return Calibration(
        method="nonlinear",
        loss=loss,
        free=list(free),
        names=names,
        start=x0,
        estimate=res.x,
        fit=fit,
        warnings=warnings,
        sensor=calibrated,
        n_obs=obs.n,
        iterations=int(res.nfev),
        rows=obs.rows,
    )


def shared_pose_covariance(fit, jac_w, sensor: SensorModel, obs: Observations, d_meas, whitening):
    """*fit* with the covariance of the estimate when rows share one pose (``pose_group``).

    The estimate whitens each row on its own (its pixel, ground and pose noise as if independent); rows of one
    frame share one draw of the pose noise (attitude, gimbal, position: S = diag(σ_meas²)), so their errors
    correlate: Σ_kl = J_m,k S J_m,lᵀ for k ≠ l in a group.  The covariance of that estimate is the sandwich
    ``C (AᵀA + Σ_g M_g M_gᵀ − Σ_k N_k N_kᵀ) C`` with A the whitened Jacobian, C = (AᵀA)⁻¹,
    N_k = A_kᵀ L_k⁻¹ J_m,k S^½ and M_g = Σ_{k∈g} N_k.  Unchanged without groups or pose noise."""
    w = obs.weights
    if w is None or not np.any(w.group_size > 1):
        return fit
    nz = sensor.noise
    sig = np.array(list(nz.attitude_rad) + list(nz.gimbal_rad) + list(nz.position_m), dtype=float)
    if not np.any(sig > 0) or not np.all(np.isfinite(fit.sigma)):
        return fit
    from dataclasses import replace as _replace

    p = jac_w.shape[1]
    a = jac_w.reshape(-1, 2, p)  # (K, 2, P): row k's whitened Jacobian
    e = whiten(d_meas * sig[None, None, :], *whitening)  # (K, 2, 8): L_k⁻¹ J_m,k S^½
    n = np.einsum("kip,kiq->kpq", a, e)  # (K, P, 8)
    middle = np.einsum("kpq,krq->pr", n, n) * -1.0
    groups = np.asarray(w.group)
    for g in np.unique(groups[groups >= 0]):
        m = n[groups == g].sum(axis=0)
        middle += m @ m.T
    own = groups < 0
    middle += np.einsum("kpq,krq->pr", n[own], n[own])
    c = fit.covariance
    cov = c + c @ middle @ c
    sigma = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.nan_to_num(cov / np.outer(sigma, sigma))
    return _replace(fit, covariance=cov, sigma=sigma, correlation=corr)


def ground_jacobian(sensor: SensorModel, obs: Observations, free) -> np.ndarray | None:
    """∂(u, v)/∂(east, north, up) of each GCP, px/m (K, 2, 3), by central differences over ±1 m; None where
    no row states a ground σ."""
    w = obs.weights
    if w is None or not (
        np.any(np.nan_to_num(w.gcp_sigma_horizontal_m) > 0)
        or np.any(np.nan_to_num(w.gcp_sigma_vertical_m) > 0)
    ):
        return None
    from boresight.geodesy.ellipsoid import E2, A

    lat, lon, h = obs.gcp_lat, obs.gcp_lon, obs.gcp_h
    w_ = np.sqrt(1.0 - E2 * np.sin(lat) ** 2)
    m_radius = A * (1.0 - E2) / w_**3 + h
    n_cos = (A / w_ + h) * np.cos(lat)
    steps = (
        (0.0, 1.0 / n_cos, 0.0),
        (1.0 / m_radius, 0.0, 0.0),
        (0.0, 0.0, 1.0),
    )  # 1 m east, north, up
    out = np.empty((obs.n, 2, 3))
    for j, (dlat, dlon, dh) in enumerate(steps):
        uv = []
        for sgn in (1.0, -1.0):
            p = projection_jacobian(
                sensor, obs.frames, lat + sgn * dlat, lon + sgn * dlon, h + sgn * dh, free,
                measurements=False, engine="numba",
            )  # fmt: skip
            uv.append(np.stack([p.u, p.v], axis=1))
        out[:, :, j] = 0.5 * (uv[0] - uv[1])
    return out


#: the start value of ``time_offset`` is the best of a scan this far either side of the sensor file's value, s
TIME_OFFSET_SCAN_S = 1.0


def _scan_time_offset(fun, x0, names, obs):
    """The start value for ``time_offset``: the whitened residual's minimum over a scan of ±1 s (in steps of
    half the trajectory's median sample spacing, at most 5 ms) with the other parameters at their start
    values.  The residual is piecewise smooth in the offset, with a kink at every trajectory sample, so a
    local solver started far away can stop at one of those kinks; the scan puts it in the right segment."""
    k = names.index(("time_offset", 0))
    step = min(0.5 * float(np.median(np.diff(obs.trajectory.t))), 0.005)
    lo, hi = obs.trajectory.span
    t = np.asarray(obs.times, dtype=float)
    dt_lo = max(x0[k] - TIME_OFFSET_SCAN_S, lo - float(np.min(t)))
    dt_hi = min(x0[k] + TIME_OFFSET_SCAN_S, hi - float(np.max(t)))
    best, best_cost = x0, np.inf
    for dt in np.arange(dt_lo, dt_hi + 0.5 * step, step):
        x = x0.copy()
        x[k] = dt
        try:
            cost = float(np.sum(fun(x) ** 2))
        except InputError:  # a row across a gap of the trajectory at this offset
            continue
        if cost < best_cost:
            best, best_cost = x, cost
    return best


def parameter_units(names) -> list[str]:
    """File unit of each component (for reports)."""
    return [BY_NAME[name].file_unit for name, _ in names]
