"""Atmospheric refraction in a spherically stratified atmosphere (docs/model.md §6.3).

The camera measures the *apparent* line of sight: the tangent, at the
camera, of a light path that bends towards denser air.  The path lies in the
vertical plane of the line of sight; about the local osculating sphere
(radius of curvature of the ellipsoid in the ray's azimuth) Snell's law for a
stratified medium keeps ``n(r)·r·sin z`` constant, so the central angle the
path sweeps between the camera (radius r₀) and a point at radius r is

    θ(r) = ∫_r^{r₀} c dr′ / (r′ sqrt(n(r′)² r′² − c²)),    c = n(r₀)·r₀·sin z₀,

evaluated by 48-point Gauss–Legendre quadrature after the substitution
r = r_t + (r₀ − r_t)·x², which removes the square-root singularity of
grazing rays.  The chord from the camera to that point is the *true*
direction; the deviation (apparent − true nadir angle) is what
:func:`apparent_to_true` removes and :func:`true_to_apparent` adds back.
The intersection itself is then made on the exact surface with the chord.

Atmosphere: the US Standard Atmosphere 1976 (temperature lapse rates and
hydrostatic pressure), optionally with another surface pressure and
temperature; refractivity ``n − 1 = 77.6e-6 · P[hPa] / T[K]`` (dry air).
Tested against an independent fine numerical ray trace (RK4) of the same
atmosphere (tests/test_refraction.py::test_quadrature_agrees_with_fine_ray_trace: ≤ 0.5 µm on the
ground to 100 km, measured 0.18 µm).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
import math

import numba as nb
import numpy as np

from boresight._numba import inline, kernel, parallel_kernel, select
from boresight.errors import InputError
from boresight.geodesy.ellipsoid import E2, A

__all__ = [
    "Atmosphere",
    "STANDARD",
    "apparent_to_true",
    "true_to_apparent",
    "path_central_angle",
    "radius_in_azimuth",
    "REFRACTION_MODES",
    "refract_los",
    "apparent_los",
    "vertical_frame",
]

REFRACTION_MODES = ("standard", "none")

# US-76 layers: base geopotential height (m), lapse rate (K/m)
_LAYERS = (
    (0.0, -0.0065),
    (11000.0, 0.0),
    (20000.0, 0.001),
    (32000.0, 0.0028),
    (47000.0, 0.0),
    (51000.0, -0.0028),
    (71000.0, -0.002),
    (84852.0, 0.0),
)
_G0_M_OVER_R = 9.80665 * 0.0289644 / 8.3144598  # K/m
_R_EARTH_GEOPOTENTIAL = 6356766.0
_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(48)
_X = 0.5 * (_GAUSS_NODES + 1.0)
_W = 0.5 * _GAUSS_WEIGHTS


@dataclass(frozen=True)
class Atmosphere:
    """A spherically stratified atmosphere: US-76 lapse rates from a given surface pressure and temperature.

    Attributes
    ----------
    surface_pressure_hpa : float
        Pressure at mean sea level (H = 0), hPa (US-76: 1013.25).
    surface_temperature_k : float
        Temperature at mean sea level, K (US-76: 288.15); the lapse rates are US-76's.  Heights in the
        atmosphere are orthometric (above mean sea level): :func:`refract_los` and :func:`apparent_los` take
        ellipsoidal ones and subtract N; the functions on the osculating sphere take orthometric ones.

    Examples
    --------
    >>> atm = Atmosphere()                                  # US-76, the CLI's default (STANDARD)
    >>> round(float(atm.refractivity(0.0)) * 1e6, 1)       # n − 1 at mean sea level, ppm
    272.9
    >>> Atmosphere(surface_pressure_hpa=1500.0)
    Traceback (most recent call last):
    ...
    boresight.errors.InputError: surface_pressure_hpa=1500.0: expected 300…1200 hPa
    """

    surface_pressure_hpa: float = 1013.25
    surface_temperature_k: float = 288.15

    def __post_init__(self):
        if not (
            math.isfinite(self.surface_pressure_hpa) and 300.0 < self.surface_pressure_hpa < 1200.0
        ):
            raise InputError(
                f"surface_pressure_hpa={self.surface_pressure_hpa!r}: expected 300…1200 hPa"
            )
        if not (
            math.isfinite(self.surface_temperature_k) and 180.0 < self.surface_temperature_k < 340.0
        ):
            raise InputError(
                f"surface_temperature_k={self.surface_temperature_k!r}: expected 180…340 K"
            )

    @property
    def label(self) -> str:
        return f"us76(P0={self.surface_pressure_hpa:g} hPa, T0={self.surface_temperature_k:g} K)"

    def _bases(self):
        t, p = self.surface_temperature_k, self.surface_pressure_hpa
        out = []
        for k, (hb, lapse) in enumerate(_LAYERS):
            out.append((hb, lapse, t, p))
            if k + 1 < len(_LAYERS):
                h_next = _LAYERS[k + 1][0]
                if lapse == 0.0:
                    p = p * math.exp(-_G0_M_OVER_R * (h_next - hb) / t)
                else:
                    t_next = t + lapse * (h_next - hb)
                    p = p * (t / t_next) ** (_G0_M_OVER_R / lapse)
                    t = t_next
        return out

    @cached_property
    def refractivity_table(self) -> np.ndarray:
        """n − 1 every 1 m of geopotential height from −5 km to 84 852 m (the compiled path integral's table)."""
        hg = _TABLE_HG0_M + np.arange(int(_TABLE_HG_TOP_M - _TABLE_HG0_M) + 1, dtype=float)
        return self.refractivity(_R_EARTH_GEOPOTENTIAL * hg / (_R_EARTH_GEOPOTENTIAL - hg))

    def temperature_pressure(self, h):
        """(T in K, P in hPa) at geometric height h (m); above 86 km the air is taken as vacuum (P = 0)."""
        h = np.asarray(h, dtype=float)
        hg = _R_EARTH_GEOPOTENTIAL * h / (_R_EARTH_GEOPOTENTIAL + h)
        hg = np.clip(hg, -5000.0, 84852.0)
        t_out = np.empty_like(hg)
        p_out = np.empty_like(hg)
        bases = self._bases()
        for k, (hb, lapse, tb, pb) in enumerate(bases):
            top = bases[k + 1][0] if k + 1 < len(bases) else np.inf
            sel = (hg >= hb) & (hg < top) if k > 0 else (hg < top)
            dh = hg[sel] - hb
            if lapse == 0.0:
                t_out[sel] = tb
                p_out[sel] = pb * np.exp(-_G0_M_OVER_R * dh / tb)
            else:
                tt = tb + lapse * dh
                t_out[sel] = tt
                p_out[sel] = pb * (tb / tt) ** (_G0_M_OVER_R / lapse)
        p_out = np.where(h > 86000.0, 0.0, p_out)
        return t_out, p_out

    def refractivity(self, h):
        """n − 1 at height h (m): 77.6e-6 · P / T."""
        t, p = self.temperature_pressure(h)
        return 77.6e-6 * p / t


STANDARD = Atmosphere()


def radius_in_azimuth(lat, azimuth):
    """Radius of curvature of the WGS-84 ellipsoid in the normal section of *azimuth* at *lat* (rad) → m."""
    s2 = np.sin(lat) ** 2
    w = np.sqrt(1.0 - E2 * s2)
    m_r = A * (1.0 - E2) / w**3
    n_r = A / w
    return 1.0 / (np.cos(azimuth) ** 2 / m_r + np.sin(azimuth) ** 2 / n_r)


# The compiled path integral reads n − 1 from a table every 1 m of geopotential height from −5 km to the
# top of US-76 (84 852 m), linearly interpolated.  The layer boundaries fall on table nodes, so the only
# error is the curvature's: ≤ (1 m)²/8 · max|d²(n − 1)/dh²| ≈ 6e-13, a relative 2e-9 of the refractivity
# (tests/test_refraction.py: the kernel's central angles agree with the numpy reference to < 1e-10 rad).
_TABLE_HG0_M = -5000.0
_TABLE_HG_TOP_M = 84852.0


@inline
def _refractivity_at(h, table):
    if h > 86000.0:
        return 0.0
    u = max(_R_EARTH_GEOPOTENTIAL * h / (_R_EARTH_GEOPOTENTIAL + h) - _TABLE_HG0_M, 0.0)
    k = min(int(u), table.shape[0] - 2)
    f = min(u - k, 1.0)
    return table[k] + f * (table[k + 1] - table[k])


@kernel
def _central_angle(radius, h0, nadir_app, h_t, table, x, w):
    """One ray of :func:`path_central_angle` (NaN where the path turns back up before h_t)."""
    r0 = radius + h0
    rt = radius + h_t
    c = (1.0 + _refractivity_at(h0, table)) * r0 * math.sin(nadir_app)
    span = r0 - rt
    theta = 0.0
    if not (1.0 + _refractivity_at(h_t, table)) * rt > c:
        return math.nan
    for k in range(x.shape[0]):
        r = rt + span * x[k] * x[k]
        nr = (1.0 + _refractivity_at(r - radius, table)) * r
        w2 = nr * nr - c * c
        if not w2 > 0.0:
            return math.nan
        theta += w[k] * c * 2.0 * span * x[k] / (r * math.sqrt(w2))
    return theta


@parallel_kernel
def _central_angle_kernel(radius, h0, nadir_app, h_t, table, x, w, out):
    """Compiled :func:`path_central_angle` on flat arrays (the numpy version is its reference)."""
    for i in nb.prange(radius.shape[0]):
        out[i] = _central_angle(radius[i], h0[i], nadir_app[i], h_t[i], table, x, w)


@parallel_kernel(rows="los")
def _frame_kernel(lat, lon, los, nadir, azimuth, perp):
    """Compiled per-ray part of :func:`vertical_frame`, from each ray's camera latitude and longitude."""
    for i in nb.prange(los.shape[0]):
        sl, cl = math.sin(lat[i]), math.cos(lat[i])
        so, co = math.sin(lon[i]), math.cos(lon[i])
        dx, dy, dz = los[i, 0], los[i, 1], los[i, 2]
        north = -sl * co * dx - sl * so * dy + cl * dz
        east = -so * dx + co * dy
        d_comp = -cl * co * dx - cl * so * dy - sl * dz
        nadir[i] = math.acos(min(max(d_comp, -1.0), 1.0))
        azimuth[i] = math.atan2(east, north)
        px = -cl * co - d_comp * dx
        py = -cl * so - d_comp * dy
        pz = -sl - d_comp * dz
        norm = math.sqrt(px * px + py * py + pz * pz)
        if norm > 1e-12:
            perp[i, 0], perp[i, 1], perp[i, 2] = px / norm, py / norm, pz / norm
        else:
            perp[i, 0], perp[i, 1], perp[i, 2] = 0.0, 0.0, 0.0


@parallel_kernel(rows="los")
def _refract_kernel(lat, h0, nadir, azimuth, perp, n_geoid, los, h_t, table, x, w, out, reaches):
    """Compiled :func:`refract_los` on a :func:`vertical_frame`: the osculating sphere raised to mean sea
    level, the central angle, the true nadir angle, the apparent ray turned towards the nadir by the
    deviation (the numpy path is its reference)."""
    for i in nb.prange(los.shape[0]):
        dev = 0.0
        reaches[i] = True
        if nadir[i] < 0.5 * math.pi and h0[i] > h_t[i]:
            s2 = math.sin(lat[i]) ** 2
            wr = math.sqrt(1.0 - E2 * s2)
            m_r = A * (1.0 - E2) / wr**3
            n_r = A / wr
            ca, sa = math.cos(azimuth[i]), math.sin(azimuth[i])
            radius = 1.0 / (ca * ca / m_r + sa * sa / n_r) + n_geoid[i]
            h0m = h0[i] - n_geoid[i]
            htm = h_t[i] - n_geoid[i]
            theta = _central_angle(radius, h0m, nadir[i], htm, table, x, w)
            if math.isnan(theta):
                reaches[i] = False
            else:
                r0 = radius + h0m
                rt = radius + htm
                dev = nadir[i] - math.atan2(rt * math.sin(theta), r0 - rt * math.cos(theta))
        c, sd = math.cos(dev), math.sin(dev)
        ox = c * los[i, 0] + sd * perp[i, 0]
        oy = c * los[i, 1] + sd * perp[i, 1]
        oz = c * los[i, 2] + sd * perp[i, 2]
        norm = math.sqrt(ox * ox + oy * oy + oz * oz)
        out[i, 0], out[i, 1], out[i, 2] = ox / norm, oy / norm, oz / norm


def path_central_angle(atm: Atmosphere, radius, h0, nadir_app, h_t, engine: str = "numba"):
    """Central angle swept by the refracted path from height h0 to height h_t (both above the sphere).

    Parameters
    ----------
    radius : array_like
        Local sphere radius, m.
    h0, h_t : array_like
        Camera and target heights above the sphere, m (h_t < h0).
    nadir_app : array_like
        Apparent nadir angle of the line of sight at the camera, rad (0 = straight down).

    engine : {"numba", "numpy"}
        The compiled kernel (default; docs/performance.md) or the numpy reference it is tested against.

    Returns
    -------
    theta : ndarray
        Central angle (rad); NaN where the path turns back up before reaching h_t.
    """
    if select(engine) == "numba":
        arrays = np.broadcast_arrays(
            *(np.asarray(a, dtype=float) for a in (radius, h0, nadir_app, h_t))
        )
        flat = [np.ascontiguousarray(a).ravel() for a in arrays]
        out = np.empty(flat[0].shape[0])
        _central_angle_kernel(*flat, atm.refractivity_table, _X, _W, out)
        return out.reshape(arrays[0].shape)
    radius = np.asarray(radius, dtype=float)
    r0 = radius + np.asarray(h0, dtype=float)
    rt = radius + np.asarray(h_t, dtype=float)
    n0 = 1.0 + atm.refractivity(np.asarray(h0, dtype=float))
    c = n0 * r0 * np.sin(nadir_app)
    # r = rt + (r0 − rt) x², dr = 2 (r0 − rt) x dx
    span = (r0 - rt)[..., None]
    x = _X
    r = rt[..., None] + span * x * x
    n = 1.0 + atm.refractivity(r - radius[..., None])
    w2 = (n * r) ** 2 - c[..., None] ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        integrand = c[..., None] * 2.0 * span * x / (r * np.sqrt(w2))
    theta = np.sum(integrand * _W, axis=-1)
    # the path reaches h_t only if n·r > c all the way down (no turning point above h_t)
    n_t = 1.0 + atm.refractivity(np.asarray(h_t, dtype=float))
    ok = (n_t * rt > c) & np.all(w2 > 0, axis=-1)
    return np.where(ok, theta, np.nan)


def _true_nadir(radius, h0, h_t, theta):
    r0 = radius + h0
    rt = radius + h_t
    return np.arctan2(rt * np.sin(theta), r0 - rt * np.cos(theta))


def apparent_to_true(atm: Atmosphere, radius, h0, nadir_app, h_t):
    """True (chord) nadir angle to where the apparent LOS reaches height h_t, and the chord length.

    Returns
    -------
    nadir_true, chord_m : ndarray
        NaN where the refracted path does not reach h_t.
    """
    radius = np.asarray(radius, dtype=float)
    h0 = np.asarray(h0, dtype=float)
    h_t = np.asarray(h_t, dtype=float)
    theta = path_central_angle(atm, radius, h0, nadir_app, h_t)
    r0, rt = radius + h0, radius + h_t
    chord = np.sqrt(r0 * r0 + rt * rt - 2 * r0 * rt * np.cos(theta))
    return _true_nadir(radius, h0, h_t, theta), chord


def true_to_apparent(atm: Atmosphere, radius, h0, nadir_true, h_t, iterations: int = 6):
    """Inverse of :func:`apparent_to_true`: the apparent nadir angle whose refracted path meets the point at
    height h_t seen along the chord of nadir angle *nadir_true*.  Secant iteration to < 1e-14 rad, each ray
    only until it has converged (most need three evaluations)."""
    arrays = np.broadcast_arrays(
        np.asarray(radius, float),
        np.asarray(h0, float),
        np.asarray(h_t, float),
        np.asarray(nadir_true, float),
    )
    shape = arrays[0].shape
    radius, h0, h_t, nadir_true = (a.ravel() for a in arrays)
    x0 = nadir_true.copy()
    f0 = apparent_to_true(atm, radius, h0, x0, h_t)[0] - nadir_true
    x1 = nadir_true - f0  # the deviation is nearly constant near the solution
    active = np.arange(x1.size)
    for _ in range(iterations):
        f1 = (
            apparent_to_true(atm, radius[active], h0[active], x1[active], h_t[active])[0]
            - nadir_true[active]
        )
        with np.errstate(invalid="ignore", divide="ignore"):
            denom = f1 - f0[active]
            x2 = np.where(
                np.abs(denom) > 0, x1[active] - f1 * (x1[active] - x0[active]) / denom, x1[active]
            )
        x0[active], f0[active] = x1[active], f1
        x1[active] = x2
        active = active[np.isfinite(f1) & (np.abs(f1) >= 1e-14)]
        if active.size == 0:
            break
    return x1.reshape(shape)


def _per_camera(centre, fn):
    """*fn* of the camera positions, evaluated once per run of identical consecutive positions (rows of one
    frame) and repeated: the same values, bit for bit, as evaluating it on every row."""
    if centre.ndim != 2 or centre.shape[0] < 2:
        return fn(centre)
    change = np.empty(centre.shape[0], dtype=bool)
    change[0] = True
    np.any(centre[1:] != centre[:-1], axis=1, out=change[1:])
    starts = np.flatnonzero(change)
    if starts.size > centre.shape[0] // 4:
        return fn(centre)
    run = np.cumsum(change) - 1
    return tuple(v[run] for v in fn(centre[starts]))


def vertical_frame(centre_ecef, direction, engine: str = "numba"):
    """The vertical plane of each ray: (camera latitude, camera height, nadir angle, azimuth, the in-plane
    unit vector perpendicular to the ray towards the nadir, the geoid undulation N under the camera).
    Computed once per ray and reusable while the target height changes (:func:`refract_los`'s *frame*).
    *engine*: the compiled per-ray part (default) or the numpy reference (equal to ≤ 4e-16 rad,
    tests/test_refraction.py::test_compiled_refraction_equals_numpy)."""
    from boresight.geodesy import ecef2geodetic
    from boresight.geodesy.geoid import egm96

    def camera(c):
        lat, lon, h0 = ecef2geodetic(c)
        return lat, lon, h0, np.nan_to_num(egm96().undulation(lat, lon))

    lat, lon, h0, n_geoid = _per_camera(np.asarray(centre_ecef, dtype=float), camera)
    if select(engine) == "numba" and lat.ndim == 1 and np.ndim(direction) == 2:
        los = np.ascontiguousarray(direction, dtype=float)
        n = los.shape[0]
        nadir, azimuth, perp = np.empty(n), np.empty(n), np.empty((n, 3))
        _frame_kernel(
            np.ascontiguousarray(lat), np.ascontiguousarray(lon), los, nadir, azimuth, perp
        )
        return lat, h0, nadir, azimuth, perp, n_geoid
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    dx, dy, dz = direction[..., 0], direction[..., 1], direction[..., 2]
    north = -sl * co * dx - sl * so * dy + cl * dz
    east = -so * dx + co * dy
    d_comp = -cl * co * dx - cl * so * dy - sl * dz  # the ray's component along the local down
    down = np.stack([-cl * co, -cl * so, -sl], axis=-1)
    nadir = np.arccos(np.clip(d_comp, -1.0, 1.0))
    azimuth = np.arctan2(east, north)
    perp = down - d_comp[..., None] * direction
    norm = np.linalg.norm(perp, axis=-1, keepdims=True)
    perp = np.where(norm > 1e-12, perp / np.where(norm > 0, norm, 1.0), 0.0)
    return lat, h0, nadir, azimuth, perp, n_geoid


def msl_sphere(lat, azimuth, h0, h_t, n_geoid):
    """(radius, camera height, target height) of the osculating sphere raised to mean sea level.

    The atmosphere is stratified above mean sea level (US-76 is in geopotential height), not above the
    ellipsoid: with N the undulation under the camera, radii r = R + h = (R + N) + (h − N), so the sphere of
    radius R + N carries the same radii with orthometric heights H = h − N.  N varies by ≤ 0.2 m/km, ≪ the
    8 km scale height, so N under the camera stands for N along the path (docs/model-notes.md).
    """
    return radius_in_azimuth(lat, azimuth) + n_geoid, h0 - n_geoid, h_t - n_geoid


def _rotate_towards_nadir(direction, perp, angle):
    out = np.cos(angle)[..., None] * direction + np.sin(angle)[..., None] * perp
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def refract_los(
    atm: Atmosphere, centre_ecef, los_ecef, h_target, frame=None, engine: str = "numba"
):
    """Apparent lines of sight → the true (chord) directions to where the refracted paths reach h_target.

    Rays that point up, or start below h_target, are returned unchanged (refraction of upward rays is
    not modelled).  *frame*: :func:`vertical_frame` of the rays, if already computed.  Returns (chord
    directions (N, 3), reaches (N,) bool: False where the refracted path turns back up before reaching
    h_target).  *engine*: one compiled pass per ray (default) or the numpy reference (chords equal to
    ≤ 4e-16 rad, tests/test_refraction.py::test_compiled_refraction_equals_numpy).
    """
    centre = np.asarray(centre_ecef, dtype=float)
    los = np.asarray(los_ecef, dtype=float)
    if frame is None:
        frame = vertical_frame(centre, los, engine=engine)
    lat, h0, nadir, azimuth, perp, n_geoid = frame
    h_t = np.broadcast_to(np.asarray(h_target, dtype=float), nadir.shape)
    if select(engine) == "numba" and nadir.ndim == 1:
        n = nadir.shape[0]
        out, reaches = np.empty((n, 3)), np.empty(n, dtype=np.bool_)
        flat = (np.ascontiguousarray(a, dtype=float) for a in (lat, h0, nadir, azimuth))
        _refract_kernel(
            *flat,
            np.ascontiguousarray(perp, dtype=float),
            np.ascontiguousarray(n_geoid, dtype=float),
            np.ascontiguousarray(los),
            np.ascontiguousarray(h_t),
            atm.refractivity_table,
            _X,
            _W,
            out,
            reaches,
        )
        return out, reaches
    down = (nadir < np.pi / 2) & (h0 > h_t)
    radius, h0, h_t = msl_sphere(lat, azimuth, h0, h_t, n_geoid)
    nadir_true, _ = apparent_to_true(
        atm, radius, h0, np.where(down, nadir, 0.1), np.where(down, h_t, 0.0)
    )
    reaches = ~down | np.isfinite(nadir_true)
    dev = np.where(down & reaches, nadir - np.nan_to_num(nadir_true), 0.0)
    return _rotate_towards_nadir(los, perp, dev), reaches


def apparent_los(atm: Atmosphere, centre_ecef, chord_ecef, h_target):
    """Inverse of :func:`refract_los`: the apparent direction in which a point at h_target along the chord is seen."""
    centre = np.asarray(centre_ecef, dtype=float)
    chord = np.asarray(chord_ecef, dtype=float)
    chord = chord / np.linalg.norm(chord, axis=-1, keepdims=True)
    lat, h0, nadir_true, azimuth, perp, n_geoid = vertical_frame(centre, chord)
    h_t = np.broadcast_to(np.asarray(h_target, dtype=float), nadir_true.shape)
    down = (nadir_true < np.pi / 2) & (h0 > h_t)
    radius, h0, h_t = msl_sphere(lat, azimuth, h0, h_t, n_geoid)
    nadir_app = true_to_apparent(
        atm, radius, h0, np.where(down, nadir_true, 0.1), np.where(down, h_t, 0.0)
    )
    dev = np.where(down & np.isfinite(nadir_app), np.nan_to_num(nadir_app) - nadir_true, 0.0)
    return _rotate_towards_nadir(chord, perp, -dev)
