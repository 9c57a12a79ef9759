"""Multi-look triangulation: one target seen in several frames, intersected in space (issue 15).

For each target, the position X (ECEF) minimising ``Σ_k ρ(|L_k⁻¹ (p_k − π_k(X))|²)`` over its looks k: p_k the
measured pixel, π_k the exact ground → pixel model of :func:`boresight.project` (refraction included: the line
of sight is the apparent direction, as in ``locate``), L_k L_kᵀ the look's 2 × 2 pixel covariance — pixel noise
plus the attitude, gimbal and position noise of the sensor's ``[noise]`` table mapped through the analytic
Jacobian, as the calibration weights its observations.  ρ is linear, huber or soft_l1 (iteratively reweighted);
a look whose whitened residual exceeds 3.72σ (χ²₂ at 99.9 %) is flagged and, with a robust loss, left out of
a second solve (a robust loss alone only bounds its pull).  An optional height prior (a DEM or a
constant height, with its σ) enters as one more observation.  Gauss–Newton from the closest point of the rays,
vectorised over all targets (3 × 3 normal equations each); the covariance is the inverse normal matrix, turned
into east/north/up and CEP, CE90, LE90 and the error ellipse as for ``locate --uncertainty``.

A target with fewer than two usable looks gets ``few_looks``; one whose looks meet at less than
*min_angle_deg* and has no prior gets ``weak_geometry`` (no number: the depth is not fixed); one whose looks
do not meet — their whitened residuals' χ² above the 99.9 % quantile of χ²(2·looks − 3) — gets
``looks_disagree`` (no number: they see different things).  Every target reports how far its solution lies from
the looks' rays (``miss_m``) and that χ².
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from boresight import status as st
from boresight.defaults import REFRACTION, atmosphere
from boresight.errors import InputError
from boresight.geodesy import ecef2geodetic, ecef_from_enu, geodetic2ecef
from boresight.sensor import Frames, SensorModel

__all__ = ["Triangulated", "triangulate", "LOSSES", "FLAG_SIGMA"]

LOSSES = ("linear", "huber", "soft_l1")
#: a target whose looks' χ² exceeds this quantile of χ²(dof) gets ``looks_disagree``: they see different things
CHI2_QUANTILE = 1.0 - 1e-6  # a false refusal once in a million targets

#: whitened residual above which a look is flagged (√χ²₂(0.999))
FLAG_SIGMA = math.sqrt(-2.0 * math.log(1e-3))
_MAX_ITER = 100
#: the first damping of a refused Levenberg–Marquardt step (relative to the normal matrix's diagonal)
_LAMBDA0 = 1e-3
_TOL_M = 1e-4
#: central-difference step of the projection's derivative with respect to the target, m (a linear map there)
_STEP_M = 0.5
_MAX_STEP_M = 2000.0


@dataclass
class Triangulated:
    """Triangulated targets, one per group.

    Attributes
    ----------
    lat, lon, h : ndarray (T,)
        Geodetic position (rad, rad, m ellipsoidal); NaN where the status is not ok.
    n_looks : ndarray of int (T,)
        Usable looks (in front of the camera, valid pose and pixel).
    n_flagged : ndarray of int (T,)
        Looks whose whitened residual exceeds :data:`FLAG_SIGMA` at the solution.
    intersection_angle : ndarray (T,)
        Largest angle between two looks' lines of sight at the target, rad.
    residual_rms_px : ndarray (T,)
        RMS pixel residual of the unflagged looks.
    status : ndarray of int8 (T,)
        ok, few_looks, weak_geometry, not_converged, looks_disagree (the looks fit no one point: their χ²
        above :data:`CHI2_QUANTILE` of χ²(dof), or their RMS pixel residual above :data:`FLAG_SIGMA` times the
        angular noise — two looks of two things under one id).
    cov_enu : ndarray (T, 3, 3)
        Covariance of the position in east/north/up at the target, m².
    flagged : ndarray of bool (N,)
        Per look.
    """

    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    n_looks: np.ndarray
    n_flagged: np.ndarray
    intersection_angle: np.ndarray
    residual_rms_px: np.ndarray
    status: np.ndarray
    cov_enu: np.ndarray
    flagged: np.ndarray
    #: RMS of the kept looks' reprojection residuals as offsets at the solution's range, m
    miss_m: np.ndarray | None = None
    #: χ² of the kept looks' whitened residuals, and its degrees of freedom (2·looks − 3, + 1 with a prior)
    chi2: np.ndarray | None = None
    dof: np.ndarray | None = None

    def uncertainty(self):
        """:class:`boresight.uncertainty.Uncertainty` of the targets (CEP, CE90, LE90, ellipse)."""
        from boresight.uncertainty import summarize_covariance

        return summarize_covariance(self.cov_enu[:, :2, :2], self.cov_enu[:, 2, 2])


def _weights(r_norm, loss, f_scale):
    if loss == "linear":
        return np.ones_like(r_norm)
    z = r_norm / f_scale
    if loss == "huber":
        return np.where(z <= 1.0, 1.0, 1.0 / np.maximum(z, 1e-300))
    return 1.0 / np.sqrt(1.0 + z * z)


def _closest_point(centre, los, group, n_targets):
    """Per target, the point nearest (least squares) to all its rays: Σ(I − d dᵀ) X = Σ(I − d dᵀ) C."""
    p = np.eye(3)[None] - los[:, :, None] * los[:, None, :]
    a = np.zeros((n_targets, 3, 3))
    b = np.zeros((n_targets, 3))
    np.add.at(a, group, p)
    np.add.at(b, group, (p @ centre[:, :, None])[:, :, 0])
    # rays closer to parallel than ≈ 0.002° (smallest/largest eigenvalue of Σ(I − d dᵀ) < 1e-9) fix no point
    w = np.linalg.eigvalsh(a)
    ok = w[:, 0] > 1e-9 * np.maximum(w[:, 2], 1e-300)
    x = np.full((n_targets, 3), np.nan)
    if np.any(ok):
        x[ok] = np.linalg.solve(a[ok], b[ok][:, :, None])[:, :, 0]
    return x


def _project(sensor, frames, x, refraction):
    from boresight.geolocate import project

    lat, lon, h = ecef2geodetic(x)
    p = project(sensor, frames, lat, lon, h, refraction=refraction)
    return np.stack([p.u, p.v], axis=1), p.status


def triangulate(
    sensor: SensorModel,
    frames: Frames,
    target,
    refraction=REFRACTION,
    dem=None,
    height=None,
    height_sigma_m: float | None = None,
    loss: str = "linear",
    f_scale: float = 2.0,
    min_angle_deg: float = 1.0,
) -> tuple[np.ndarray, Triangulated]:
    """Intersect the looks of each target.

    Parameters
    ----------
    sensor : SensorModel
    frames : Frames
        N looks: pose, gimbal angles and the target's pixel (u, v) in each.
    target : array_like (N,)
        Target identifier of each look (any hashable values); looks sharing one are one target.
    refraction : boresight.refraction.Atmosphere or None
    dem : boresight.terrain.DEM, optional
        A height prior: the target lies on the DEM within its ``sigma_h`` (or *height_sigma_m*).
    height : float or array_like (T,), optional
        Or a constant (per-target) ellipsoidal height prior with *height_sigma_m*.
    loss : {"linear", "huber", "soft_l1"}
        Robust losses down-weight looks beyond *f_scale* σ (whitened).
    min_angle_deg : float
        Without a prior, looks meeting at a smaller angle give ``weak_geometry``.

    Returns
    -------
    ids : ndarray (T,)
        The target identifiers, in order of first appearance.
    Triangulated
    """
    refraction = atmosphere(refraction)
    from boresight.calibrate.nonlinear import noise_whitening, whiten
    from boresight.chain import pixel2ray
    from boresight.jacobian import projection_jacobian

    if loss not in LOSSES:
        raise InputError(f"loss={loss!r}: expected one of {', '.join(LOSSES)}")
    if not (math.isfinite(f_scale) and f_scale > 0):
        raise InputError(f"f_scale={f_scale!r}: expected a positive number")
    if dem is not None and height is not None:
        raise InputError("triangulate: give a DEM or a height prior, not both")
    target = np.asarray(target, dtype=object)
    n = len(frames)
    if target.shape != (n,):
        raise InputError(
            f"target: expected one identifier per look ({n}), got shape {target.shape}"
        )
    ids, first, group = np.unique(target.astype(str), return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # targets in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    group = rank[group]
    ids = target[first[order]]
    t = ids.size
    prior_sigma = None
    if dem is not None or height is not None:
        prior_sigma = (
            height_sigma_m
            if height_sigma_m is not None
            else (dem.sigma_h if dem is not None else None)
        )
        if prior_sigma is None or not (math.isfinite(prior_sigma) and prior_sigma > 0):
            raise InputError(
                "triangulate: a height prior needs its 1σ (height_sigma_m, or the DEM's sigma_h) > 0"
            )
    if height is not None:
        height = np.broadcast_to(np.asarray(height, dtype=float), (t,))

    centre, los, ray_status = pixel2ray(sensor, frames)
    usable = ray_status == st.OK
    n_looks = np.bincount(group[usable], minlength=t)
    x = _closest_point(centre[usable], los[usable], group[usable], t)
    # a target the rays cannot fix alone (parallel rays) starts on the prior from its first look
    need = ~np.all(np.isfinite(x), axis=1) & (n_looks >= 1)
    if np.any(need) and (dem is not None or height is not None):
        from boresight.geolocate import locate

        k = first[order][need]
        sub = frames.take(k)
        loc = (
            locate(sensor, sub, dem=dem, refraction=refraction)
            if dem is not None
            else locate(sensor, sub, height=height[need], refraction=refraction)
        )
        x[need] = np.where(
            (loc.status == st.OK)[:, None], geodetic2ecef(loc.lat, loc.lon, loc.h), np.nan
        )

    u_obs = np.stack([np.broadcast_to(frames.u, (n,)), np.broadcast_to(frames.v, (n,))], axis=1)
    active = np.all(np.isfinite(x), axis=1) & (n_looks >= 2)

    def residuals(x):
        """Whitened residuals (N, 2), their norms, the look-usable mask and the predicted pixels at x."""
        xl = x[group]
        safe = np.where(np.isfinite(xl), xl, centre + los * 1e4)
        pred, ps = _project(sensor, frames, safe, refraction)
        jac = projection_jacobian(sensor, frames, *ecef2geodetic(safe), [], engine="numba")
        white = noise_whitening(sensor, jac.d_meas)
        r = whiten(u_obs - pred, *white)
        look_ok = usable & (ps != st.BEHIND_CAMERA) & np.isfinite(pred).all(axis=1) & active[group]
        return r, np.linalg.norm(r, axis=1), look_ok, pred, safe, white

    def normal_equations(x, excluded):
        """Gauss–Newton normal matrix, gradient and robust cost per target at x (IRLS weights at x)."""
        r, r_norm, look_ok, pred, safe, white = residuals(x)
        j = np.empty((n, 2, 3))
        for a in range(3):
            d = np.zeros(3)
            d[a] = _STEP_M
            up, _ = _project(sensor, frames, safe + d, refraction)
            dn, _ = _project(sensor, frames, safe - d, refraction)
            j[:, :, a] = (up - dn) / (2 * _STEP_M)
        jw = whiten(j, *white)
        use = look_ok & ~excluded
        weights = np.where(use, _weights(np.nan_to_num(r_norm), loss, f_scale), 0.0)
        wj = jw * weights[:, None, None]
        normal = np.zeros((t, 3, 3))
        grad = np.zeros((t, 3))
        np.add.at(normal, group, np.einsum("nki,nkj->nij", wj, jw))
        np.add.at(grad, group, np.einsum("nki,nk->ni", wj, np.nan_to_num(r)))
        cost = _cost(r_norm, use, group, t, loss, f_scale)
        if prior_sigma is not None:
            pr, pj = _prior(x, dem, height, prior_sigma)
            normal += pj[:, :, None] * pj[:, None, :]
            grad += pj * pr[:, None]
            cost += pr * pr
        return normal, grad, cost

    def cost_at(x, excluded):
        _, r_norm, look_ok, _, _, _ = residuals(x)
        cost = _cost(r_norm, look_ok & ~excluded, group, t, loss, f_scale)
        if prior_sigma is not None:
            cost += _prior(x, dem, height, prior_sigma)[0] ** 2
        return cost

    def solve(x, excluded):
        """Levenberg–Marquardt per target: a Gauss–Newton step (λ = 0) while it lowers the cost; a step that
        does not is refused and retried with the normal matrix's diagonal damped by λ (×10 each refusal, ÷10
        after a success).  A DEM prior's bilinear kinks made plain Gauss–Newton cycle between two points."""
        converged = np.zeros(t, dtype=bool)
        lam = np.zeros(t)
        normal = np.zeros((t, 3, 3))
        for _ in range(_MAX_ITER):
            normal, grad, cost = normal_equations(x, excluded)
            solvable = active & ~converged
            damped = normal + lam[:, None, None] * (normal * np.eye(3))
            dx = np.zeros((t, 3))
            with np.errstate(all="ignore"):
                ok_n = solvable & (np.abs(np.linalg.det(damped)) > 0)
                if np.any(ok_n):
                    dx[ok_n] = np.linalg.solve(damped[ok_n], grad[ok_n][:, :, None])[:, :, 0]
            # a step never longer than _MAX_STEP_M: a weak depth (a prior far down the ray) converges, not jumps
            size = np.linalg.norm(dx, axis=1, keepdims=True)
            dx = np.where(size > _MAX_STEP_M, dx * (_MAX_STEP_M / np.maximum(size, 1e-300)), dx)
            small = np.linalg.norm(dx, axis=1) < _TOL_M
            trial = solvable & ~small
            better = np.ones(t, dtype=bool)
            if np.any(trial):
                x_try = np.where(trial[:, None], x + dx, x)
                with np.errstate(invalid="ignore"):
                    better = ~trial | (cost_at(x_try, excluded) < cost) | ~np.isfinite(cost)
            take = solvable & better
            x = np.where(take[:, None], x + dx, x)
            lam = np.where(take, lam / 10.0, np.maximum(lam * 10.0, _LAMBDA0))
            lam = np.where(lam < _LAMBDA0, 0.0, lam)
            converged |= active & small
            if np.all(converged | ~active):
                break
        return x, normal, converged

    none = np.zeros(n, dtype=bool)
    x, normal, converged = solve(x, none)
    _, r_norm, look_ok, _, _, _ = residuals(x)
    flagged = look_ok & (r_norm > FLAG_SIGMA)
    if loss != "linear" and np.any(flagged):
        # a robust loss only bounds a wrong look's pull: leave the flagged looks out and solve again
        left = np.bincount(group[look_ok & ~flagged], minlength=t)
        excluded = flagged & (left[group] >= 2)
        x, normal, converged = solve(x, excluded)
        _, r_norm, look_ok, _, _, _ = residuals(x)
        flagged = excluded | (look_ok & ~excluded & (r_norm > FLAG_SIGMA))

    lat, lon, h = ecef2geodetic(np.where(np.isfinite(x), x, 0.0))
    cov_ecef = np.full((t, 3, 3), np.nan)
    with np.errstate(all="ignore"):
        inv_ok = np.all(np.isfinite(normal), axis=(1, 2)) & (np.abs(np.linalg.det(normal)) > 0)
    if np.any(inv_ok):
        cov_ecef[inv_ok] = np.linalg.inv(normal[inv_ok])
    e = ecef_from_enu(lat, lon)
    cov_enu = np.swapaxes(e, -1, -2) @ cov_ecef @ e
    # final residuals: RMS of the looks kept
    _, r_final, _, pred, _, _ = residuals(x)
    n_flagged = np.bincount(group[flagged], minlength=t)
    keep = usable & active[group] & ~flagged
    sq = np.bincount(group[keep], weights=np.sum((u_obs - pred)[keep] ** 2, axis=1), minlength=t)
    cnt = np.bincount(group[keep], minlength=t)
    with np.errstate(all="ignore"):
        rms = np.sqrt(sq / cnt)
    angle = _intersection_angles(centre, x, group, usable, t)
    # do the looks meet? the distance of the solution from each kept look's ray (RMS a target), and the
    # whitened residuals' χ² against χ²(2·looks − 3 [+ 1 with a prior]) at 99.9 %: looks at different things
    # (two looks of two targets under one id) fit no point, however the solver places it
    with np.errstate(all="ignore"):
        # each look's reprojection residual as the offset it is at the solution's range (the refracted ray's:
        # not the straight line's distance, which the bending of 50 km of air would dominate)
        rng_k = np.linalg.norm(np.where(np.isfinite(x[group]), x[group], 0.0) - centre, axis=1)
        off2 = np.sum((u_obs - pred) ** 2, axis=1) * (rng_k / float(sensor.camera.f_u_px)) ** 2
        miss = np.sqrt(np.bincount(group[keep], weights=off2[keep], minlength=t) / cnt)
        chi2 = np.bincount(group[keep], weights=r_final[keep] ** 2, minlength=t)
    dof = 2 * cnt - 3 + (0 if prior_sigma is None else 1)
    from scipy.stats import chi2 as chi2_dist

    limit = np.where(dof >= 1, chi2_dist.ppf(CHI2_QUANTILE, np.maximum(dof, 1)), np.inf)
    # the whitening holds the position noise, which near the cameras maps to pixel errors of any size: two
    # looks of two things can then "meet" in a point just off the aircraft (5 km up, status ok). The pixel
    # residual against the angular noise alone (pixel, attitude, gimbal: what does not shrink with range)
    # says so wherever the point lies
    nz = sensor.noise
    f = float(sensor.camera.f_u_px)
    angular = math.sqrt(
        nz.pixel_px**2
        + f**2 * (sum(a * a for a in nz.attitude_rad) + sum(g * g for g in nz.gimbal_rad))
    )
    # the χ² speaks where no single look was flagged (one flagged is said by n_flagged, and a robust loss
    # leaves it out): looks that all fit a little badly together, as two of two different things do
    disagree = (
        active & (cnt >= 2) & (((chi2 > limit) & (n_flagged == 0)) | (rms > FLAG_SIGMA * angular))
    )

    status = np.full(t, st.OK, dtype=np.int8)
    status[disagree] = st.LOOKS_DISAGREE
    status[active & ~converged] = st.NOT_CONVERGED
    if prior_sigma is None:
        status[angle < math.radians(min_angle_deg)] = st.WEAK_GEOMETRY
    status[n_looks < 2] = st.FEW_LOOKS
    status[~np.all(np.isfinite(x), axis=1) & (n_looks >= 2)] = st.WEAK_GEOMETRY
    bad = status != st.OK
    for a in (lat, lon, h):
        a[bad] = np.nan
    # the residuals stay where they are the evidence (looks_disagree); elsewhere there is no solution to have them
    for a in (rms, miss, chi2):
        a[bad & (status != st.LOOKS_DISAGREE)] = np.nan
    cov_enu[bad] = np.nan
    return ids, Triangulated(
        lat, lon, h, n_looks, n_flagged, angle, rms, status, cov_enu, flagged, miss, chi2, dof
    )


def _cost(r_norm, use, group, t, loss, f_scale):
    """Σ ρ(‖r‖) over each target's used looks, ρ the loss whose IRLS weights :func:`_weights` gives
    (linear r², huber r² then 2f·r − f², soft_l1 2f²(√(1 + (r/f)²) − 1))."""
    r = np.where(use, np.nan_to_num(r_norm), 0.0)
    if loss == "linear":
        rho = r * r
    elif loss == "huber":
        rho = np.where(r <= f_scale, r * r, 2.0 * f_scale * r - f_scale * f_scale)
    else:
        rho = 2.0 * f_scale * f_scale * (np.sqrt(1.0 + (r / f_scale) ** 2) - 1.0)
    return np.bincount(group, weights=np.where(use, rho, 0.0), minlength=t)


def _prior(x, dem, height, sigma):
    """Whitened residual (h_prior − h(X))/σ and its gradient in ECEF, per target."""
    good = np.all(np.isfinite(x), axis=1)
    xs = np.where(good[:, None], x, 0.0)
    lat, lon, h = ecef2geodetic(xs)
    e = ecef_from_enu(lat, lon)
    up = e[..., :, 2]
    if dem is not None:
        from boresight.terrain.dem import cell_slope

        hp, s = dem.height(lat, lon)
        slope = np.nan_to_num(cell_slope(dem, lat, lon))  # the interpolant's own derivative
        grad = up - slope[:, 0:1] * e[..., :, 0] - slope[:, 1:2] * e[..., :, 1]
        use = good & (s == st.OK)
    else:
        hp = height
        grad = up
        use = good
    r = np.where(use, (hp - h) / sigma, 0.0)
    return r, np.where(use[:, None], grad / sigma, 0.0)


def _intersection_angles(centre, x, group, usable, t):
    """Largest angle between two looks' lines of sight to each target, rad."""
    angle = np.zeros(t)
    xl = x[group]
    d = xl - centre
    with np.errstate(all="ignore"):
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
    idx = np.flatnonzero(usable & np.all(np.isfinite(d), axis=1))
    if idx.size == 0:
        return angle
    order = idx[np.argsort(group[idx], kind="stable")]
    bounds = np.flatnonzero(np.diff(group[order])) + 1
    for seg in np.split(order, bounds):
        if seg.size < 2:
            continue
        dd = d[seg]
        c = np.clip(dd @ dd.T, -1.0, 1.0)
        angle[group[seg[0]]] = float(np.arccos(c.min()))
    return angle
