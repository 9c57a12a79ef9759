"""Per-target predicted uncertainty (docs/model.md §10): first-order propagation to a horizontal error ellipse.

For a located point G on its surface, the projection ground → pixel is
linearised (:mod:`boresight.jacobian`): a horizontal displacement (dE, dN) of
G moves its pixel by ``J_EN (dE, dN)`` (with the terrain slope when on a DEM),
a measurement error dm by ``J_m dm``, a parameter error dθ by ``J_θ dθ``, a DEM
height error dh by ``J_T·up·dh``.  The pixel stays the measured one, so

    Σ_EN = J_EN⁻¹ (σ_px² I + J_m Σ_m J_mᵀ + J_θ Σ_θ J_θᵀ + σ_h² (J_T up)(J_T up)ᵀ) J_EN⁻ᵀ

with Σ_m the sensor's ``[noise]`` (attitude, gimbal, position), Σ_θ the
calibration covariance (if given) and σ_h the DEM's height error.  The
horizontal ellipse (semi-axes, azimuth) comes from Σ_EN; **CEP and CE90 are
computed from the ellipse itself** (the radius holding 50 % / 90 % of the
2-D Gaussian, by quadrature over the angle), not from a circular formula,
which overstates CE90 by up to 30 % for the 6:1 ellipses of 80° tilt.  LE90 =
1.6449 σ_v with σ_v² = slope·Σ_EN·slopeᵀ + σ_h².
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import functools

import numpy as np

from boresight._numba import for_job
from boresight.geodesy import ecef_from_enu
from boresight.jacobian import projection_jacobian
from boresight.sensor import Frames, SensorModel

__all__ = [
    "Uncertainty",
    "predict_uncertainty",
    "calibration_covariance",
    "ellipse_radius",
    "summarize_covariance",
    "LE90_K",
]

LE90_K = 1.6448536269514722  # two-sided 90 % of a normal: P(|x| < kσ) = 0.9
_THETA, _WEIGHTS = np.polynomial.legendre.leggauss(96)
_THETA = 0.5 * np.pi * (_THETA + 1.0)  # [0, π]: the integrand has period π
_WEIGHTS = 0.5 * np.pi * _WEIGHTS
# … and depends on the angle only through cos² and sin², the same at θ and π − θ: the nodes are symmetric about
# π/2 (exactly, as leggauss gives them), so the 96-node rule is its 48 nodes below π/2 at twice their weights
_THETA, _WEIGHTS = _THETA[:48], 2.0 * _WEIGHTS[:48]


@dataclass(frozen=True)
class Uncertainty:
    """Predicted horizontal and vertical uncertainty per located point (metres, degrees from north)."""

    cov_en: np.ndarray  # (N, 2, 2) east/north covariance, m²
    major: np.ndarray  # 1σ semi-major axis, m
    minor: np.ndarray  # 1σ semi-minor axis, m
    azimuth_deg: np.ndarray  # of the major axis, clockwise from north, [0, 180)
    cep: np.ndarray  # radius containing 50 %
    ce90: np.ndarray  # radius containing 90 %
    le90: np.ndarray  # vertical, 90 %


_HERMITE_Z, _HERMITE_W = np.polynomial.hermite_e.hermegauss(64)
_HERMITE_W = _HERMITE_W / np.sqrt(2.0 * np.pi)
# the integrand is even in z (it reads z²) and the nodes symmetric: the 32 positive ones at twice their weights
_HERMITE_Z, _HERMITE_W = _HERMITE_Z[32:], 2.0 * _HERMITE_W[32:]


class _Inside:
    """P(|x| ≤ R) for 2-D zero-mean Gaussians with standard deviations s1 ≥ s2 along their axes, and its
    derivative dP/dR, as functions of R: what does not depend on R is computed once (the root finder calls it
    a few times a row).

    Up to an axis ratio of 8, quadrature over the angle of the polar form; beyond, the equivalent
    ``E_z[erf(sqrt(R² − s2² z²) / (√2 s1))]`` over the minor axis by Gauss–Hermite, which stays exact
    as the ellipse degenerates to a segment.  A branch no row keeps is not evaluated (the common case: every
    axis ratio < 8); each branch runs on every row when it runs, and the sums run along each row (numpy's
    summation, not a BLAS product), so a row's numbers do not depend on the other rows of the call.
    """

    def __init__(self, s1, s2):
        self.s1, self.s2 = s1, s2
        self.use_polar = s1 / s2 < 8.0
        # each row's position among the rows of its branch (−1: the other branch)
        polar, segment = np.flatnonzero(self.use_polar), np.flatnonzero(~self.use_polar)
        self._polar_at = np.full(s1.shape, -1)
        self._polar_at[polar] = np.arange(polar.size)
        self._segment_at = np.full(s1.shape, -1)
        self._segment_at[segment] = np.arange(segment.size)
        c, s = np.cos(_THETA), np.sin(_THETA)
        a, b = s1[polar], s2[polar]
        self.q = (c * c)[None, :] / (a * a)[:, None] + (s * s)[None, :] / (b * b)[:, None]
        self.norm = np.pi * a * b
        self.x2 = s2[segment][:, None] * _HERMITE_Z[None, :]
        self.scale = np.sqrt(2.0) * s1[segment]

    def __call__(self, radius, rows=None):
        """(P(|x| ≤ radius), dP/dradius) for *rows* (indices; all when None), *radius* one value each."""
        from scipy.special import erf

        rows = np.arange(self.s1.shape[0]) if rows is None else rows
        p, dp = np.empty(radius.shape), np.empty(radius.shape)
        at = self._polar_at[rows]
        sel = at >= 0
        if sel.any():
            i, r = at[sel], radius[sel]
            q = self.q[i]
            e = np.exp(-0.5 * (r * r)[:, None] * q)
            p[sel] = ((1.0 - e) / q * _WEIGHTS).sum(axis=1) / self.norm[i]
            dp[sel] = r * (e * _WEIGHTS).sum(axis=1) / self.norm[i]
        sel = ~sel
        if sel.any():
            j, r = self._segment_at[rows[sel]], radius[sel]
            r2 = (r * r)[:, None]
            rest = np.sqrt(np.maximum(r2 - self.x2[j] * self.x2[j], 0.0))
            scale = self.scale[j]
            t = rest / scale[:, None]
            with np.errstate(divide="ignore", invalid="ignore"):
                slope = np.where(rest > 0, np.exp(-t * t) * r2 / rest, 0.0)
            p[sel] = (erf(t) * _HERMITE_W).sum(axis=1)
            dp[sel] = (slope * _HERMITE_W).sum(axis=1) * (2.0 / np.sqrt(np.pi)) / scale / r
        return p, dp


#: a row's root is found when a step moves it by less than this (relative): P itself is known to ≈ 1e-16, so the
#: root is only defined to a few ulp; a smaller tolerance lets a row oscillate between two neighbours
_TOL = 16.0 * np.finfo(float).eps


def ellipse_radius(s1, s2, probability: float):
    """The radius of the circle (centred on the mean) holding *probability* of a 2-D Gaussian (s1, s2 > 0).

    Exact to quadrature (96-point Gauss–Legendre over the angle, evaluated on its 48 nodes below π/2): the root of
    P(R) = *probability* by Newton's method kept inside a shrinking bracket (bisection where a step would leave
    it), to a step below 16 ulp (3.6e-15 relative) — for 0.5 and 0.9 from a start within 1.2e-8 of the root
    (1.9 evaluations of P a row), else from the circular formula (five or six), where bisection to the same
    precision takes sixty.  Each row stops on its own, so its radius does not depend on the other rows of the
    call.

    >>> round(float(ellipse_radius(np.array([1.0]), np.array([1.0]), 0.5)[0]), 6)   # circular: σ·sqrt(2 ln 2)
    1.17741
    """
    a = np.maximum(np.atleast_1d(np.asarray(s1, dtype=float)), 1e-12)
    b = np.maximum(np.atleast_1d(np.asarray(s2, dtype=float)), 1e-12)
    s1, s2 = np.maximum(a, b), np.minimum(a, b)
    return _radii(s1, s2, probability)


#: whether the polar rows' radii are found by the compiled root finder (the same bits: its docstring) — turned on by
#: the live locator (:class:`~boresight.live.locator.PacketLocator`), whose packets are small calls: a packet's 50
#: radii took 0.8 ms through numpy's few hundred small calls, 0.1 ms compiled (and 100 000 rows 2.0 → 0.54 s).  Off
#: for batch work unless already compiled in the process: compiling it costs a first run 1.5 s and more (the first
#: `boresight demo` measured 4–8 s longer with it)
compiled_radii = False


def _radii(s1, s2, probability):
    """:func:`ellipse_radius` of axes s1 ≥ s2 > 0 (arrays), *probability* a number or one per row."""
    import sys

    probability = np.broadcast_to(np.asarray(probability, dtype=float), s1.shape)
    compiled = sys.modules.get("boresight._uncertainty_kernel")
    if not (compiled_radii or (compiled is not None and compiled.polar_radius_kernel.signatures)):
        return _radius(_Inside(s1, s2), s1, s2, probability)
    from boresight._uncertainty_kernel import polar_radius_kernel

    radius = np.empty(s1.shape)
    polar = s1 / s2 < 8.0  # _Inside's branch
    at = np.flatnonzero(polar)
    c, s = np.cos(_THETA), np.sin(_THETA)
    out = np.empty(at.size)
    polar_radius_kernel(
        np.ascontiguousarray(s1[at]), np.ascontiguousarray(s2[at]),
        np.ascontiguousarray(probability[at]), c * c, s * s, _WEIGHTS, _TOL,
        _START_P_ARRAY, _START_LO, _START_SCALE, _start_coef(), out,
    )  # fmt: skip
    radius[at] = out
    rest = np.flatnonzero(~polar)
    if rest.size:
        a, b = s1[rest], s2[rest]
        radius[rest] = _radius(_Inside(a, b), a, b, probability[rest])
    return radius


#: the root finder's start for CEP and CE90 (probabilities 0.5 and 0.9, what :func:`summarize_covariance` asks):
#: the root's radius / s1 as a Chebyshev series (degree 16) in the axis ratio ρ = s2/s1 on each of four
#: intervals of ρ, [0, 1/32), [1/32, 1/8), [1/8, 1/2), [1/2, 1] — within 1.2e-8 of the root (relative; measured
#: on 200 000 random ratios: 1.15e-8 for 0.5 just above ρ = 1/8, 5.3e-11 for 0.9), so that Newton's method ends in
#: 1.9 evaluations of P a row where the circular start took 4.7 (:func:`_fit_start` makes them,
#: tests/test_uncertainty.py checks them).  Other probabilities start from the circular formula.
_START_P = (0.5, 0.9)
_START_P_ARRAY = np.array(_START_P)  # as the compiled root finder takes them (built once)
_START_LO = np.array([0.0, 1.0 / 32.0, 1.0 / 8.0, 1.0 / 2.0])
_START_SCALE = 2.0 / (np.array([1.0 / 32.0, 1.0 / 8.0, 1.0 / 2.0, 1.0]) - _START_LO)
_START_DEGREE = 16


@functools.cache
def _start_coef() -> np.ndarray:
    """The (2, 4, 17) coefficients of the start (``boresight/data/radius_start.json``)."""
    from importlib.resources import files
    import json

    doc = json.loads(files("boresight").joinpath("data/radius_start.json").read_text())
    assert tuple(doc["probabilities"]) == _START_P
    return np.ascontiguousarray(doc["coefficients"], dtype=float)


def _plain_start(s1, s2, probability):
    """The circular formula at the RMS axis: within 10 % of the root for any axis ratio."""
    return np.sqrt(0.5 * (s1 * s1 + s2 * s2) * -2.0 * np.log1p(-probability))


def _start_radius(s1, s2, probability):
    """Where the root finder starts, row by row (s1 ≥ s2 > 0; *probability* one per row): the series of
    :func:`_start_coef` for 0.5 and 0.9 (Clenshaw's recurrence, in the order the compiled root finder repeats),
    else the circular formula."""
    start = _plain_start(s1, s2, probability)
    for j, p in enumerate(_START_P):
        rows = np.flatnonzero(probability == p)
        if rows.size == 0:
            continue
        coef = _start_coef()
        a = s1[rows]
        rho = s2[rows] / a
        k = (rho >= _START_LO[1]).astype(np.intp) + (rho >= _START_LO[2]) + (rho >= _START_LO[3])
        x = (rho - _START_LO[k]) * _START_SCALE[k] - 1.0
        c = coef[j, k]
        x2 = 2.0 * x
        c0, c1 = c[:, -2], c[:, -1]
        for i in range(3, c.shape[1] + 1):
            c0, c1 = c[:, -i] - c1, c0 + c1 * x2
        start[rows] = a * (c0 + c1 * x)
    return start


def _fit_start() -> np.ndarray:
    """:func:`_start_coef` anew: each interval's Chebyshev interpolant (at the 17 Chebyshev points of the first
    kind) of the root finder's radius for s1 = 1, found from the circular start."""
    from numpy.polynomial import chebyshev

    out = np.empty((len(_START_P), _START_LO.size, _START_DEGREE + 1))
    for j, p in enumerate(_START_P):
        for k, (lo, scale) in enumerate(zip(_START_LO, _START_SCALE)):

            def radius(x, lo=lo, scale=scale, p=p):
                rho = np.maximum(lo + (x + 1.0) / scale, 1e-12)
                one, prob = np.ones_like(rho), np.full(rho.shape, p)
                return _radius(_Inside(one, rho), one, rho, prob, _plain_start(one, rho, prob))

            out[j, k] = chebyshev.chebinterpolate(radius, _START_DEGREE)
    return out


def _radius(inside_of: _Inside, s1, s2, probability, start=None):
    """:func:`ellipse_radius` with the axes (s1 ≥ s2 > 0) and their :class:`_Inside` given; *probability* a
    number or one per row; *start* where the iteration starts (default :func:`_start_radius`)."""
    lo = np.zeros_like(s1)
    hi = 4.0 * s1 + 1e-12
    probability = np.broadcast_to(np.asarray(probability, dtype=float), s1.shape)
    radius = _start_radius(s1, s2, probability) if start is None else start
    active = np.arange(s1.shape[0])  # the rows still iterating: only they are evaluated
    for _ in range(100):
        r, target = radius[active], probability[active]
        p, dp = inside_of(r, active)
        below = p < target
        lo_a = np.where(below, r, lo[active])
        hi_a = np.where(below, hi[active], r)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = (target - p) / dp
        new = r + step
        new = np.where((new >= lo_a) & (new <= hi_a), new, 0.5 * (lo_a + hi_a))
        done = np.abs(new - r) <= _TOL * r
        lo[active], hi[active], radius[active] = lo_a, hi_a, new
        active = active[~(done | (hi_a - lo_a <= _TOL * hi_a))]
        if active.size == 0:
            break
    return radius


def calibration_covariance(sensor: SensorModel):
    """(covariance in internal units, free parameter names) of the sensor file's ``[calibration]`` record, or
    (None, None) when it has none — the file stores it in file units (deg, m, px, ppm), per component label."""
    from boresight.parameters import BY_NAME

    cal = sensor.calibration or {}
    if not (cal.get("covariance") and cal.get("parameters")):
        return None, None
    labels = cal["parameters"]
    free = list(dict.fromkeys(lbl.split(".")[0] for lbl in labels))
    scale = np.array([BY_NAME[lbl.split(".")[0]].to_internal for lbl in labels])
    return np.asarray(cal["covariance"], dtype=float) * np.outer(scale, scale), free


#: up to this many points :func:`predict_uncertainty` projects the points and their moves in one call
_ONE_CALL_ROWS = 4096


def predict_uncertainty(
    sensor: SensorModel,
    frames: Frames,
    lat,
    lon,
    h,
    slope=None,
    sigma_h=0.0,
    param_cov=None,
    param_free=None,
) -> Uncertainty:
    """Predicted uncertainty of located points (lat, lon in rad, h in m) seen in *frames*.

    Parameters
    ----------
    slope : array_like, shape (N, 2), optional
        Terrain slope (∂h/∂E, ∂h/∂N) at each point (DEM); zero on a constant-height surface.
    sigma_h : float or array_like, shape (N,)
        1σ height error of the surface (a DEM's, or of a given target height), m.  0 takes the surface as
        exact: LE90 then holds only the slope term and CE90 lacks the height term, which dominates at
        70–80° off nadir.
    param_cov, param_free : optional
        Covariance (internal units) of a calibration's free parameters, in the order of
        ``Calibration.names``, and the free list — propagated as a common error.

    Examples
    --------
    >>> from boresight.camera import Camera
    >>> from boresight.geolocate import locate
    >>> from boresight.sensor import Frames, SensorModel
    >>> sensor = SensorModel(Camera.from_focal_mm(1000, 1000, 100.0, 10.0))
    >>> frames = Frames.from_degrees(34.0, 108.0, 5000.0, 0, 0, 0, [0, 0], 499.5, 499.5)
    >>> out = locate(sensor, frames, height=0.0)
    >>> u = predict_uncertainty(sensor, frames, out.lat, out.lon, out.h, sigma_h=5.0)
    >>> round(float(u.le90[0]), 3)                         # 1.6449 σ_h on a flat surface seen at nadir
    8.224
    """
    n = max(len(frames), np.size(lat))
    sigma_h = np.broadcast_to(np.asarray(sigma_h, dtype=float), (n,))
    if not np.all(np.isfinite(sigma_h) & (sigma_h >= 0)):
        from boresight.errors import InputError

        raise InputError(
            f"sigma_h: expected non-negative finite height errors (m), got {sigma_h[~(sigma_h >= 0)][:3]}"
        )
    free = list(param_free or [])
    # ∂(u, v)/∂T in ECEF: through the detector frame, d = Mᵀ(T − S) — by finite difference of the projection
    # of small east/north/up moves (exact enough: 1 mm steps on a linear map)
    e_enu = ecef_from_enu(lat, lon)
    from boresight.geodesy import ecef2geodetic, geodetic2ecef

    base = geodetic2ecef(lat, lon, h)
    step = 0.01
    # the three moves (east, north, up) of every point projected in one call (rows are independent)
    moved = np.concatenate(
        [base + step * np.broadcast_to(e_enu[..., :, k], (n, 3)) for k in range(3)]
    )
    la, lo, hh = ecef2geodetic(moved)
    engine = for_job("numba", n)  # numpy for a small job in a process without numba yet
    if n <= _ONE_CALL_ROWS:
        # the points and their moves in one call: each row's numbers are those of a call of its own (the moves'
        # derivatives are computed and not read; a small job saves a call's overhead, a large one their memory)
        four = frames.take(np.tile(np.arange(n), 4)) if len(frames) > 1 else frames
        points = (np.broadcast_to(np.asarray(x, dtype=float), (n,)) for x in (lat, lon, h))
        lat4, lon4, h4 = (np.concatenate([x, m]) for x, m in zip(points, (la, lo, hh)))
        both = projection_jacobian(sensor, four, lat4, lon4, h4, free, engine=engine)
        jac = replace(
            both, **{k: getattr(both, k)[:n] for k in ("u", "v", "d_params", "d_meas", "depth")}
        )
        pu, pv = both.u[n:].reshape(3, n), both.v[n:].reshape(3, n)
    else:
        jac = projection_jacobian(sensor, frames, lat, lon, h, free, engine=engine)
        thrice = frames.take(np.tile(np.arange(n), 3)) if len(frames) > 1 else frames
        pj = projection_jacobian(sensor, thrice, la, lo, hh, [], measurements=False, engine=engine)
        pu, pv = pj.u.reshape(3, n), pj.v.reshape(3, n)
    j_e, j_n, j_u = (
        np.stack([(pu[k] - jac.u) / step, (pv[k] - jac.v) / step], axis=1) for k in range(3)
    )  # (N, 2) each: pixels per metre east/north/up
    slope = (
        np.zeros((n, 2))
        if slope is None
        else np.broadcast_to(np.asarray(slope, dtype=float), (n, 2))
    )
    j_en = np.stack([j_e + j_u * slope[:, 0:1], j_n + j_u * slope[:, 1:2]], axis=2)  # (N, 2, 2)
    nz = sensor.noise
    sig_m = np.array(list(nz.attitude_rad) + list(nz.gimbal_rad) + list(nz.position_m), dtype=float)
    jm = jac.d_meas * sig_m[None, None, :]
    cov_px = jm @ np.swapaxes(jm, -1, -2)
    cov_px[:, 0, 0] += nz.pixel_px**2
    cov_px[:, 1, 1] += nz.pixel_px**2
    if param_cov is not None and free:
        jp = jac.d_params
        cov_px = cov_px + jp @ np.asarray(param_cov)[None] @ np.swapaxes(jp, -1, -2)
    if np.any(sigma_h > 0):
        ju = j_u[..., None]
        cov_px = cov_px + (sigma_h**2)[:, None, None] * (ju @ np.swapaxes(ju, -1, -2))
    inv = np.linalg.inv(j_en)
    cov = inv @ cov_px @ np.swapaxes(inv, -1, -2)
    var_v = np.einsum("ni,nij,nj->n", slope, cov, slope) + sigma_h**2
    return summarize_covariance(cov, var_v)


def summarize_covariance(cov_en, var_up) -> Uncertainty:
    """The error ellipse (1σ axes, azimuth of the major one), CEP, CE90 and LE90 of east/north covariances
    (N, 2, 2) and vertical variances (N,)."""
    cov = np.asarray(cov_en, dtype=float)
    w, v = np.linalg.eigh(cov)
    major = np.sqrt(np.maximum(w[:, 1], 0.0))
    minor = np.sqrt(np.maximum(w[:, 0], 0.0))
    az = np.degrees(np.arctan2(v[:, 0, 1], v[:, 1, 1])) % 180.0
    # both radii in one root-finding pass (rows are independent): ellipse_radius's floor, major ≥ minor
    n = major.shape[0]
    s1, s2 = (np.tile(np.maximum(x, 1e-12), 2) for x in (major, minor))
    radii = _radii(s1, s2, np.repeat([0.5, 0.9], n))
    return Uncertainty(
        cov,
        major,
        minor,
        az,
        radii[:n],
        radii[n:],
        LE90_K * np.sqrt(np.maximum(np.asarray(var_up, dtype=float), 0.0)),
    )
