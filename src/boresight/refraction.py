"""Atmospheric refraction in a spherically stratified atmosphere (docs/model.md §6.3).

The camera measures the *apparent* line of sight: the tangent, at the
camera, of a light path that bends towards denser air.  The path lies in the
vertical plane of the line of sight; about the local osculating sphere
(radius of curvature of the ellipsoid in the ray's azimuth) Snell's law for a
stratified medium keeps ``n(r)·r·sin z = c`` constant along it (z the local
nadir angle of the path), and the central angle it sweeps from the camera down
to the target's height is (Auer & Standish 2000, with the central angle for
the refraction angle)

    θ = ∫_{z₀}^{z_t} n / (n + r·dn/dr) dz,      sin z_t = c / (n(r_t)·r_t),

an integrand that stays bounded to a ray grazing the target's height and is
analytic within each layer of the atmosphere: the path is cut where it crosses a
layer boundary and each piece takes 12-point Gauss–Legendre, r(z) found on it
by Newton on n(r)·r = c / sin z.  (The integral over r it replaced diverges at
grazing incidence, and its kinks at the layer boundaries cost 48 nodes 0.4 m on
the ground from a camera above 11 km: docs/model-notes.md.)  The chord from
the camera to that point is the *true* direction; the deviation (apparent −
true nadir angle) is what :func:`apparent_to_true` removes and
:func:`true_to_apparent` adds back.  The intersection itself is then made on
the exact surface with the chord.

Atmosphere: the US Standard Atmosphere 1976 (temperature lapse rates and
hydrostatic pressure), optionally with another surface pressure and
temperature; refractivity ``n − 1 = 77.6e-6 · P[hPa] / T[K]`` (dry air).
Tested against an independent fine numerical ray trace (RK4) of the same
atmosphere over sensor heights to 20 km, targets −500…9 000 m and rays to the
horizon (tests/test_refraction.py::test_path_integral_agrees_with_fine_ray_trace).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
import math

import numpy as np

from boresight._formulas_nb import atan2, versin_sin
from boresight._numba import in_threads, inline, kernel, nb, nogil_kernel, parallel_kernel, select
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
    "needs_frame",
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
#: Gauss–Legendre on each layer's piece of the path: the integrand is analytic there, and 12 nodes agree with 64
#: to 3e-9 m on the ground at worst (grazing rays from 20 km; docs/model-notes.md)
_X, _W = np.polynomial.legendre.leggauss(8)
#: the top of US-76 (geometric height, m): vacuum above
_TOP_M = 86000.0
#: the compiled integral's table of n − 1 (:attr:`Atmosphere.profile`): every 4 m of geopotential height from
#: −5 km to 84 852 m (every US-76 layer boundary a node)
_PROFILE_HG0_M, _PROFILE_STEP_M = -5000.0, 4.0
_PROFILE_NODES = int((84852.0 - _PROFILE_HG0_M) / _PROFILE_STEP_M) + 1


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
    def layers(self) -> np.ndarray:
        """(9, 5): each US-76 layer's base geopotential height (m), lapse rate (K/m), base temperature (K) and
        pressure (hPa), and its base as a geometric height (m); row 8 the vacuum above 86 km (the compiled
        path integral's atmosphere)."""
        out = np.zeros((9, 5))
        for k, (hb, lapse, t, p) in enumerate(self._bases()):
            out[k, :4] = hb, lapse, t, p
            out[k, 4] = _R_EARTH_GEOPOTENTIAL * hb / (_R_EARTH_GEOPOTENTIAL - hb)
        out[0, 4] = -np.inf
        out[8, 4] = _TOP_M
        return out

    @cached_property
    def profile(self) -> np.ndarray:
        """(3, M): n − 1 and its derivative in geopotential height (per m), from the layer below and from the layer
        above, every :data:`_PROFILE_STEP_M` of geopotential height from −5 km to 84 852 m — the compiled path
        integral's atmosphere, interpolated by cubic Hermite within a layer (its error ~1e-17 of n − 1; the
        layer boundaries fall on nodes, where the two derivatives differ)."""
        hg = _PROFILE_HG0_M + _PROFILE_STEP_M * np.arange(_PROFILE_NODES)
        h = _R_EARTH_GEOPOTENTIAL * hg / (_R_EARTH_GEOPOTENTIAL - hg)
        nn = self.refractivity(h)
        t = self.temperature_pressure(h)[0]
        bases = self._bases()
        out = np.empty((3, hg.size))
        out[0] = nn
        for side, row in (
            (0, 1),
            (1, 2),
        ):  # the derivative from below (the layer under the node), from above
            k = (
                np.searchsorted([b[0] for b in bases], hg, side="left" if side == 0 else "right")
                - 1
            )
            lapse = np.array([b[1] for b in bases])[np.clip(k, 0, len(bases) - 1)]
            out[row] = -nn * (_G0_M_OVER_R + lapse) / t
        return out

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


@inline
def _layer_of(h, layers):
    """The layer (0–7; 8: the vacuum above 86 km) that holds geometric height *h* (m)."""
    if h > _TOP_M:
        return 8
    k = 0
    for j in range(1, 8):
        if h >= layers[j, 4]:
            k = j
    return k


@inline
def _n_dn(h, k, profile):
    """(n − 1, dn/dh) at geometric height *h* (m) in layer *k* (8: vacuum), by cubic Hermite on
    :attr:`Atmosphere.profile`; below −5 km and above 84 852 m geopotential n is held, as
    :meth:`Atmosphere.refractivity` holds it."""
    if k == 8:
        return 0.0, 0.0
    e = _R_EARTH_GEOPOTENTIAL / (_R_EARTH_GEOPOTENTIAL + h)
    u = (h * e - _PROFILE_HG0_M) / _PROFILE_STEP_M
    last = profile.shape[1] - 1
    if u <= 0.0:
        return profile[0, 0], 0.0
    if u >= last:
        return profile[0, last], 0.0
    j = min(int(u), last - 1)
    f = u - j
    y0, y1 = profile[0, j], profile[0, j + 1]
    m0, m1 = profile[2, j] * _PROFILE_STEP_M, profile[1, j + 1] * _PROFILE_STEP_M
    f2 = f * f
    f3 = f2 * f
    value = (
        (2 * f3 - 3 * f2 + 1) * y0
        + (f3 - 2 * f2 + f) * m0
        + (-2 * f3 + 3 * f2) * y1
        + (f3 - f2) * m1
    )
    slope = (6 * f2 - 6 * f) * (y0 - y1) + (3 * f2 - 4 * f + 1) * m0 + (3 * f2 - 2 * f) * m1
    return value, slope / _PROFILE_STEP_M * e * e


@kernel
def _n_dn_called(h, k, profile):
    """:func:`_n_dn`, called rather than inlined: where a ray needs it once or twice (the path's ends, each
    piece's), so that the Hermite is inlined once, in the Newton loop — the first run's compile of the integral
    2.3 → 1.3 s, its speed the same."""
    return _n_dn(h, k, profile)


@inline
def _n_of(h, k, profile):
    """n − 1 alone at geometric height *h* in layer *k* (:func:`_n_dn_called`)."""
    return _n_dn_called(h, k, profile)[0]


@inline
def _piece(c, radius, top, bottom, k, profile):
    """(z at the top, z at the bottom − z at the top) of the path's piece between two heights in layer *k*, the
    difference formed from the small quantities (the heights' and refractivities' differences), not from two
    nadir angles: a short path's Δz is 1e-3 rad, and two arcsines carry 1e-16 rad each."""
    nn_a = _n_of(top, k, profile)
    nn_b = _n_of(bottom, k, profile)
    ur_a = (1.0 + nn_a) * (radius + top)
    ur_b = (1.0 + nn_b) * (radius + bottom)
    s_a = min(c / ur_a, 1.0)
    s_b = min(c / ur_b, 1.0)
    ds = c * ((1.0 + nn_a) * (top - bottom) + (radius + bottom) * (nn_a - nn_b)) / (ur_a * ur_b)
    c_a = math.sqrt(max(1.0 - s_a * s_a, 0.0))
    c_b = math.sqrt(max(1.0 - s_b * s_b, 0.0))
    # sin(z_b − z_a) = s_b c_a − s_a c_b = Δs (c_a + s_a (s_a + s_b) / (c_a + c_b))
    sin_dz = ds * (c_a + s_a * (s_a + s_b) / (c_a + c_b)) if c_a + c_b > 0.0 else 0.0
    return math.asin(s_a), math.asin(min(max(sin_dz, 0.0), 1.0))


@kernel
def central_angle_one(radius, h0, nadir_app, h_t, layers, profile, x, w):
    """One ray of :func:`path_central_angle` (NaN where the path turns back up before h_t): θ = ∫ n/(n + r n′) dz
    over the path's pieces in each layer, Gauss–Legendre on each, r(z) by Newton."""
    k = _layer_of(h0, layers)
    c = (1.0 + _n_of(h0, k, profile)) * (radius + h0) * math.sin(nadir_app)
    if not (1.0 + _n_of(h_t, _layer_of(h_t, layers), profile)) * (radius + h_t) > c:
        return math.nan  # n·r grows with r: the path turns back above h_t
    if c == 0.0:
        return 0.0
    theta = 0.0
    top = h0
    while True:
        bottom = max(h_t, layers[k, 4])
        z_top, dz = _piece(c, radius, top, bottom, k, profile)
        half = 0.5 * dz
        total = 0.0
        r = radius + top
        nn, dn = _n_dn_called(top, k, profile)
        z_last = z_top
        for j in range(x.shape[0]):
            z = z_top + half * (1.0 + x[j])
            sz = math.sin(z)
            q = c / sz
            # from the node before along dr/dz = −q·cot z / (n + r·n′), then Newton on n(r)·r = q: 1–2 steps
            r -= q * math.cos(z) / sz / (1.0 + nn + r * dn) * (z - z_last)
            z_last = z
            for _ in range(12):
                nn, dn = _n_dn(r - radius, k, profile)
                step = ((1.0 + nn) * r - q) / (1.0 + nn + r * dn)
                r -= step
                nn -= dn * step  # n − 1 at the stepped r, to second order in a step under 1e-7 m
                if abs(step) < 1e-7:
                    break
            total += w[j] * (1.0 + nn) / (1.0 + nn + r * dn)
        theta += half * total
        if bottom <= h_t:
            return theta
        top = bottom
        k -= 1


@parallel_kernel
def _central_angle_kernel(radius, h0, nadir_app, h_t, layers, profile, x, w, out):
    """Compiled :func:`path_central_angle` on flat arrays (the numpy version is its reference)."""
    for i in nb.prange(radius.shape[0]):
        out[i] = central_angle_one(radius[i], h0[i], nadir_app[i], h_t[i], layers, profile, x, w)


@kernel
def _frame_rows(sl, cl, so, co, los, nadir, azimuth, perp):
    """:func:`_frame_kernel` for rows of one camera (its latitude's and longitude's sines and cosines), *los* and
    *perp* the (n, 3) rows raveled, every row from 0 (so that numba knows an index is ≥ 0)."""
    for i in range(nadir.shape[0]):
        dx, dy, dz = los[3 * i], los[3 * i + 1], los[3 * i + 2]
        north = -sl * co * dx - sl * so * dy + cl * dz
        east = -so * dx + co * dy
        d_comp = -cl * co * dx - cl * so * dy - sl * dz
        nadir[i] = math.acos(min(max(d_comp, -1.0), 1.0))
        azimuth[i] = math.atan2(east, north)
        px = -cl * co - d_comp * dx
        py = -cl * so - d_comp * dy
        pz = -sl - d_comp * dz
        norm = math.sqrt(px * px + py * py + pz * pz)
        keep = norm > 1e-12
        perp[3 * i] = px / norm if keep else 0.0
        perp[3 * i + 1] = py / norm if keep else 0.0
        perp[3 * i + 2] = pz / norm if keep else 0.0


#: rows a call of :func:`_frame_rows` takes
_FRAME_BATCH = 4096


@parallel_kernel(rows="nadir")
def _frame_kernel(lat, lon, los, nadir, azimuth, perp):
    """Compiled per-ray part of :func:`vertical_frame`, from each ray's camera latitude and longitude (*los* and
    *perp* raveled): :data:`_FRAME_BATCH` rows at a time, the sines and cosines once for a batch of one camera (a
    frame's pixels), row by row otherwise — the same values either way."""
    n = nadir.shape[0]
    for b in nb.prange((n + _FRAME_BATCH - 1) // _FRAME_BATCH):
        lo, hi = b * _FRAME_BATCH, min((b + 1) * _FRAME_BATCH, n)
        one = True
        for i in range(lo + 1, hi):
            one &= (lat[i] == lat[lo]) & (lon[i] == lon[lo])
        if one:
            _frame_rows(math.sin(lat[lo]), math.cos(lat[lo]), math.sin(lon[lo]), math.cos(lon[lo]),
                        los[3 * lo : 3 * hi], nadir[lo:hi], azimuth[lo:hi], perp[3 * lo : 3 * hi])  # fmt: skip
        else:
            for i in range(lo, hi):
                _frame_rows(math.sin(lat[i]), math.cos(lat[i]), math.sin(lon[i]), math.cos(lon[i]),
                            los[3 * i : 3 * i + 3], nadir[i : i + 1], azimuth[i : i + 1],
                            perp[3 * i : 3 * i + 3])  # fmt: skip


@inline
def _radius_msl(lat, azimuth, n_geoid):
    """:func:`radius_in_azimuth` raised to mean sea level by the undulation (:func:`msl_sphere`)."""
    wr = math.sqrt(1.0 - E2 * math.sin(lat) ** 2)
    m_r = A * (1.0 - E2) / wr**3
    n_r = A / wr
    ca, sa = math.cos(azimuth), math.sin(azimuth)
    return 1.0 / (ca * ca / m_r + sa * sa / n_r) + n_geoid


@inline
def _deviation(nadir, radius, h0, h_t, theta):
    """Apparent − true nadir angle of a ray whose path sweeps *theta* from radius + h0 down to radius + h_t."""
    r0 = radius + h0
    rt = radius + h_t
    return nadir - math.atan2(rt * math.sin(theta), r0 - rt * math.cos(theta))


@inline
def _turn(i, dev, los, perp, out):
    """Row *i* of *out*: ray *i* of *los* turned by *dev* towards the nadir (along *perp*), unit length."""
    c, sd = math.cos(dev), math.sin(dev)
    ox = c * los[i, 0] + sd * perp[i, 0]
    oy = c * los[i, 1] + sd * perp[i, 1]
    oz = c * los[i, 2] + sd * perp[i, 2]
    norm = math.sqrt(ox * ox + oy * oy + oz * oz)
    out[i, 0], out[i, 1], out[i, 2] = ox / norm, oy / norm, oz / norm


@parallel_kernel(rows="los")
def _refract_kernel(
    lat, h0, nadir, azimuth, perp, n_geoid, los, h_t, layers, profile, x, w, out, reaches
):
    """Compiled :func:`refract_los` on a :func:`vertical_frame`: the osculating sphere raised to mean sea
    level, the central angle, the true nadir angle, the apparent ray turned towards the nadir by the
    deviation (the numpy path is its reference)."""
    for i in nb.prange(los.shape[0]):
        dev = 0.0
        reaches[i] = True
        if nadir[i] < 0.5 * math.pi and h0[i] > h_t[i]:
            radius = _radius_msl(lat[i], azimuth[i], n_geoid[i])
            h0m = h0[i] - n_geoid[i]
            htm = h_t[i] - n_geoid[i]
            theta = central_angle_one(radius, h0m, nadir[i], htm, layers, profile, x, w)
            if math.isnan(theta):
                reaches[i] = False
            else:
                dev = _deviation(nadir[i], radius, h0m, htm, theta)
        _turn(i, dev, los, perp, out)


# --- a run of rays from one camera to one height: the central angle from a table of its own ------------------
#: a run of at least this many consecutive rays sharing a camera and a target height is refracted through a table
#: of its own (:func:`_run_table`) — below it the table's ≈ 1 700 integrals cost more than they save
TABLE_MIN_RAYS = 16384
#: the table: pieces in w (the path's incidence at the target on the reduced sphere, sin w = c / (n_t·r_t)),
#: the Chebyshev degree on each, Chebyshev nodes in the osculating radius and in the target's height
_TABLE_PIECES, _TABLE_DEGREE, _TABLE_R_NODES, _TABLE_H_NODES = 32, 9, 4, 5
#: a piece whose check points miss the integral by more than this (rad: 0.1 mm on the ground) is left to the
#: integral, ray by ray — so the table can only be as wrong as its check allows
_TABLE_TOLERANCE_RAD = 1.5e-11
_CHEB_X = np.cos(np.pi * (np.arange(_TABLE_DEGREE + 1) + 0.5) / (_TABLE_DEGREE + 1))[::-1].copy()
_CHEB_FIT = np.linalg.inv(np.polynomial.chebyshev.chebvander(_CHEB_X, _TABLE_DEGREE))
#: where a piece is checked: between the fit's nodes (x in −1…1), and in R between its nodes
_CHECK_X = np.array([-0.97, -0.55, 0.05, 0.62, 0.985])


@parallel_kernel(rows="nadir")
def _incidence_kernel(lat, azimuth, nadir, h0, n_geoid, h_t, profile, layers, w_out, radius_out):
    """Each ray's w (NaN: it turns back above h_t; −1: it is not refracted — up, or from below h_t) and its
    osculating radius raised to mean sea level, for a run of one camera (*lat*, *h0*, *n_geoid*: its values,
    scalars; its refractivity taken once)."""
    h0m = h0 - n_geoid
    n0 = 1.0 + _n_of(h0m, _layer_of(h0m, layers), profile)
    sl2 = math.sin(lat) ** 2
    for i in nb.prange(nadir.shape[0]):
        wr = math.sqrt(1.0 - E2 * sl2)
        m_r = A * (1.0 - E2) / wr**3
        n_r = A / wr
        ca, sa = math.cos(azimuth[i]), math.sin(azimuth[i])
        radius = 1.0 / (ca * ca / m_r + sa * sa / n_r) + n_geoid
        radius_out[i] = radius
        w_out[i] = -1.0
        if nadir[i] < 0.5 * math.pi and h0 > h_t[i]:
            htm = h_t[i] - n_geoid
            c = n0 * (radius + h0m) * math.sin(nadir[i])
            ut = (1.0 + _n_of(htm, _layer_of(htm, layers), profile)) * (radius + htm)
            w_out[i] = math.asin(c / ut) if c < ut else math.nan


@inline
def _r_weights(xr, r_nodes, r_den):
    """The Lagrange weights of the four R nodes at *xr* (the radius in the table's −1…1)."""
    e0, e1, e2, e3 = xr - r_nodes[0], xr - r_nodes[1], xr - r_nodes[2], xr - r_nodes[3]
    return (
        r_den[0] * e1 * e2 * e3,
        r_den[1] * e0 * e2 * e3,
        r_den[2] * e0 * e1 * e3,
        r_den[3] * e0 * e1 * e2,
    )


@inline
def _table_theta(wi, rad, nadir, h0m, htm, tw, r_nodes, r_den, h_nodes, h_den, coef, exact, layers, profile,
                 x, wq):  # fmt: skip
    """θ of one ray of a run from the run's table (Clenshaw in w, Lagrange in R and in the target's height), or
    from the integral where the ray's piece failed its check.  *tw*: w_lo, w_step, r_mid, r_half, h_mid,
    h_half."""
    k = min(max(int((wi - tw[0]) / tw[1]), 0), coef.shape[2] - 1)
    if exact[k]:
        return central_angle_one(rad, h0m, nadir, htm, layers, profile, x, wq)
    t = 2.0 * (wi - tw[0] - k * tw[1]) / tw[1] - 1.0
    l0, l1, l2, l3 = _r_weights((rad - tw[2]) / tw[3], r_nodes, r_den)
    nh = h_nodes.shape[0]
    if nh == 1:
        return _table_piece(0, k, t, l0, l1, l2, l3, coef)
    xh = (htm - tw[4]) / tw[5]
    theta = 0.0
    for i in range(nh):
        lh = h_den[i]
        for m in range(nh):
            if m != i:
                lh *= xh - h_nodes[m]
        theta += lh * _table_piece(i, k, t, l0, l1, l2, l3, coef)
    return theta


@inline
def _table_piece(i, k, t, l0, l1, l2, l3, coef):
    """θ at height node *i* from piece *k* of a run's table at the piece's coordinate *t*: the piece's Chebyshev
    coefficients combined across the four R nodes by their Lagrange weights l0…l3, then Clenshaw (degree 9)."""
    a9 = (
        l0 * coef[i, 0, k, 9]
        + l1 * coef[i, 1, k, 9]
        + l2 * coef[i, 2, k, 9]
        + l3 * coef[i, 3, k, 9]
    )
    a8 = (
        l0 * coef[i, 0, k, 8]
        + l1 * coef[i, 1, k, 8]
        + l2 * coef[i, 2, k, 8]
        + l3 * coef[i, 3, k, 8]
    )
    a7 = (
        l0 * coef[i, 0, k, 7]
        + l1 * coef[i, 1, k, 7]
        + l2 * coef[i, 2, k, 7]
        + l3 * coef[i, 3, k, 7]
    )
    a6 = (
        l0 * coef[i, 0, k, 6]
        + l1 * coef[i, 1, k, 6]
        + l2 * coef[i, 2, k, 6]
        + l3 * coef[i, 3, k, 6]
    )
    a5 = (
        l0 * coef[i, 0, k, 5]
        + l1 * coef[i, 1, k, 5]
        + l2 * coef[i, 2, k, 5]
        + l3 * coef[i, 3, k, 5]
    )
    a4 = (
        l0 * coef[i, 0, k, 4]
        + l1 * coef[i, 1, k, 4]
        + l2 * coef[i, 2, k, 4]
        + l3 * coef[i, 3, k, 4]
    )
    a3 = (
        l0 * coef[i, 0, k, 3]
        + l1 * coef[i, 1, k, 3]
        + l2 * coef[i, 2, k, 3]
        + l3 * coef[i, 3, k, 3]
    )
    a2 = (
        l0 * coef[i, 0, k, 2]
        + l1 * coef[i, 1, k, 2]
        + l2 * coef[i, 2, k, 2]
        + l3 * coef[i, 3, k, 2]
    )
    a1 = (
        l0 * coef[i, 0, k, 1]
        + l1 * coef[i, 1, k, 1]
        + l2 * coef[i, 2, k, 1]
        + l3 * coef[i, 3, k, 1]
    )
    a0 = (
        l0 * coef[i, 0, k, 0]
        + l1 * coef[i, 1, k, 0]
        + l2 * coef[i, 2, k, 0]
        + l3 * coef[i, 3, k, 0]
    )
    t2 = 2.0 * t
    b1 = a9
    b1, b2 = t2 * b1 + a8, b1
    b1, b2 = t2 * b1 - b2 + a7, b1
    b1, b2 = t2 * b1 - b2 + a6, b1
    b1, b2 = t2 * b1 - b2 + a5, b1
    b1, b2 = t2 * b1 - b2 + a4, b1
    b1, b2 = t2 * b1 - b2 + a3, b1
    b1, b2 = t2 * b1 - b2 + a2, b1
    b1, b2 = t2 * b1 - b2 + a1, b1
    return t * b1 - b2 + a0


@parallel_kernel(rows="nadir")
def _table_refract_kernel(
    nadir, w, radius, perp, los, h0m, htm, tw, r_nodes, r_den, h_nodes, h_den, coef, exact, layers, profile, x,
    wq, out, reaches,
):  # fmt: skip
    """:func:`_refract_kernel` for a run of one camera (*htm*: each ray's target MSL height), θ from
    :func:`_table_theta`."""
    for i in nb.prange(nadir.shape[0]):
        dev = 0.0
        reaches[i] = True
        wi = w[i]
        if math.isnan(wi):
            reaches[i] = False
        elif wi >= 0.0:
            rad = radius[i]
            theta = _table_theta(wi, rad, nadir[i], h0m, htm[i], tw, r_nodes, r_den, h_nodes, h_den, coef,
                                 exact, layers, profile, x, wq)  # fmt: skip
            if math.isnan(theta):
                reaches[i] = False
            else:
                dev = _deviation(nadir[i], rad, h0m, htm[i], theta)
        _turn(i, dev, los, perp, out)


@parallel_kernel(rows="w")
def _table_apparent_kernel(
    w, radius, perp, chord, h0m, htm, tw, top, r_nodes, r_den, h_nodes, h_den, coef, exact, layers, profile,
    xq, wq, out, done,
):  # fmt: skip
    """:func:`apparent_los` for a run of one camera: each chord turned up by its deviation from the run's table of
    deviations (:func:`_dev_at`), at the chord's incidence *w*; ``done`` False where the table cannot say (the
    ray is left to the integral)."""
    for i in nb.prange(w.shape[0]):
        done[i] = True
        dev = 0.0
        wi = w[i]
        if math.isnan(wi) or (wi >= 0.0 and (wi < tw[0] or wi > top)):
            done[i] = False
        elif wi >= 0.0:
            k = min(max(int((wi - tw[0]) / tw[1]), 0), coef.shape[2] - 1)
            if exact[k]:
                done[i] = False
            else:
                dev = _table_theta(wi, radius[i], 0.0, h0m, htm[i], tw, r_nodes, r_den, h_nodes, h_den, coef,
                                   exact, layers, profile, xq, wq)  # fmt: skip
        _turn(i, -dev, chord, perp, out)


def _dev_at(atm, radius, h0m, htm, n0, w):
    """The deviation (apparent − true nadir angle, rad) of the ray from one camera at *h0m* whose chord to the
    target at *htm* has incidence *w* (as :func:`_incidence_kernel` gives it for the chord's nadir angle), by
    secant on the integral (:func:`true_to_apparent`); the values :func:`apparent_los`'s tables are made of."""
    htm = np.broadcast_to(np.asarray(htm, dtype=float), np.shape(w))
    n_t = 1.0 + atm.refractivity(htm)
    sin_nt = np.minimum(n_t * (radius + htm) * np.sin(w) / (n0 * (radius + h0m)), 1.0)
    nt = np.arcsin(sin_nt)
    with np.errstate(
        invalid="ignore"
    ):  # NaN where the path cannot reach the target: that piece is integrated
        return true_to_apparent(atm, radius, np.full(np.shape(w), h0m), nt, htm) - nt


def _apparent_run(atm, lat, h0, nadir, azimuth, perp, n_geoid, chord, h_t, out):
    """One camera's run of :func:`apparent_los` through a table of deviations of its own; returns the rows it
    could not do (bool), which the caller gives to the integral."""
    n = nadir.shape[0]
    w, radius = np.empty(n), np.empty(n)
    prof, lay = atm.profile, atm.layers
    _incidence_kernel(
        float(lat[0]), azimuth, nadir, float(h0[0]), float(n_geoid[0]), h_t, prof, lay, w, radius
    )
    good = w >= 0.0
    if not good.any():
        return np.ones(n, dtype=bool)
    h0m = float(h0[0] - n_geoid[0])
    htm = np.ascontiguousarray(h_t - n_geoid[0])
    wg, rg, hg = w[good], radius[good], htm[good]
    w_lo, w_step, r_mid, r_half, h_mid, h_half, *nodes = (
        _run_table(  # over the spans: their ends suffice
            atm,
            np.array([float(wg.min()), float(wg.max())]),
            np.array([float(rg.min()), float(rg.max())]),
            h0m,
            np.array([float(hg.min()), float(hg.max())]),
            tabulate=_dev_at,
        )
    )
    tw = (w_lo, w_step, r_mid, r_half, h_mid, h_half)
    top = w_lo + w_step * nodes[4].shape[2]
    done = np.empty(n, dtype=np.bool_)
    _table_apparent_kernel(w, radius, perp, chord, h0m, htm, tw, top, *nodes, lay, prof, _X, _W, out,
                           done)  # fmt: skip
    return ~done


def _theta_at(atm, radius, h0m, htm, n0, w):
    """The integral's θ at incidences *w*, radii *radius* and target MSL heights *htm* (arrays of one shape; one
    camera at *h0m*, where n = *n0*)."""
    htm = np.broadcast_to(np.asarray(htm, dtype=float), np.shape(w))
    n_t = 1.0 + atm.refractivity(htm)
    sin_z = np.minimum(n_t * (radius + htm) * np.sin(w) / (n0 * (radius + h0m)), 1.0)
    return path_central_angle(atm, radius, np.full(np.shape(w), h0m), np.arcsin(sin_z), htm)


def _lagrange(x, nodes):
    """Lagrange weights (len(x), len(nodes)) of *nodes* at points *x*."""
    out = np.ones((np.size(x), len(nodes)))
    for j in range(len(nodes)):
        for m in range(len(nodes)):
            if m != j:
                out[:, j] *= (np.asarray(x) - nodes[m]) / (nodes[j] - nodes[m])
    return out


def _run_table(atm, w, radius, h0m, htm, tabulate=None):
    """The table of one run (one camera) over the spans of *w*, *radius* and the target MSL heights *htm* of its
    refracted rays (those with w ≥ 0): (w_lo, w_step, r_mid, r_half, h_mid, h_half, R nodes, their Lagrange
    denominators' inverses, height nodes, theirs, Chebyshev coefficients (height nodes, R nodes, pieces,
    degree + 1), each piece's verdict from its check points — True: the integral, ray by ray).  One height node
    where the heights span less than a metre (the ellipsoid), five Chebyshev nodes otherwise (a DEM's passes).
    *tabulate*: what is tabulated, as a function of (atm, radius, h0m, htm, n0, w) — :func:`_theta_at` (the central
    angle at the apparent incidence w) by default, :func:`_dev_at` for :func:`apparent_los`."""
    n0 = 1.0 + float(atm.refractivity(np.array(h0m)))
    good = w >= 0.0
    w_lo, w_hi = float(np.min(w[good])), float(np.max(w[good]))
    r_lo, r_hi = float(np.min(radius[good])), float(np.max(radius[good]))
    h_t = np.broadcast_to(htm, w.shape)[good]
    h_lo, h_hi = float(np.min(h_t)), float(np.max(h_t))
    pieces = _TABLE_PIECES if w_hi - w_lo > 1e-9 else 1
    w_step = max((w_hi - w_lo) / pieces, 1e-12)
    # four nodes in R always (one radius: a span of 2 m about it, the four values nearly equal)
    r_mid, r_half = 0.5 * (r_lo + r_hi), max(0.5 * (r_hi - r_lo), 1.0)
    r_nodes = np.cos(np.pi * (np.arange(_TABLE_R_NODES) + 0.5) / _TABLE_R_NODES)
    nh = 1 if h_hi - h_lo < 1.0 else _TABLE_H_NODES
    h_mid, h_half = 0.5 * (h_lo + h_hi), max(0.5 * (h_hi - h_lo), 0.5)
    h_nodes = np.cos(np.pi * (np.arange(nh) + 0.5) / nh) if nh > 1 else np.zeros(1)
    centres = w_lo + w_step * (np.arange(pieces) + 0.5)

    def theta(xh, xr, xw):  # θ on the grid (heights, radii, pieces, points in a piece)
        shape = (len(xh), len(xr), pieces, len(xw))
        hh = np.broadcast_to((h_mid + h_half * np.asarray(xh))[:, None, None, None], shape)
        rr = np.broadcast_to((r_mid + r_half * np.asarray(xr))[None, :, None, None], shape)
        ww = np.broadcast_to(centres[None, None, :, None] + 0.5 * w_step * np.asarray(xw), shape)
        return (tabulate or _theta_at)(atm, rr.copy(), h0m, hh.copy(), n0, ww.copy())

    values = theta(h_nodes, r_nodes, _CHEB_X)
    coef = np.ascontiguousarray(values @ _CHEB_FIT.T)
    # the check: between the nodes in w, and in R and in height between the nodes (and at the spans' ends)
    xr_check = np.array([-1.0, 0.0, 1.0])
    xh_check = np.array([-1.0, -0.5, 0.0, 0.5, 1.0]) if nh > 1 else np.zeros(1)
    truth = theta(xh_check, xr_check, _CHECK_X)
    cheb = np.polynomial.chebyshev.chebvander(_CHECK_X, _TABLE_DEGREE)  # (checks, degree + 1)
    lh = _lagrange(xh_check, h_nodes) if nh > 1 else np.ones((1, 1))
    table = np.einsum("ai,cj,ijpd,xd->acpx", lh, _lagrange(xr_check, r_nodes), coef, cheb)
    miss = np.abs(table - truth)
    exact = ~np.all(np.isfinite(values), axis=(0, 1, 3)) | ~np.all(
        miss <= _TABLE_TOLERANCE_RAD, axis=(0, 1, 3)
    )
    den = lambda nodes: np.array(  # noqa: E731
        [
            1.0 / np.prod([nodes[j] - nodes[m] for m in range(len(nodes)) if m != j])
            for j in range(len(nodes))
        ]
    )
    return (w_lo, w_step, r_mid, r_half, h_mid, h_half, r_nodes, den(r_nodes), h_nodes, den(h_nodes), coef,
            exact)  # fmt: skip


#: a frame's single polynomial in w (:func:`frame_polynomial`): its degree, and the w span's widening on each side
FRAME_DEGREE = 24
_FRAME_MARGIN = 0.02


def frame_polynomial(atm: Atmosphere, w_lo, w_hi, r_lo, r_hi, h0m, htm, tabulate=None):
    """θ over one frame's span of incidences as one Chebyshev polynomial of degree :data:`FRAME_DEGREE` in w
    at each of four Chebyshev nodes in R (the radii of every azimuth): no piece to pick, so the kernel that
    reads it has no table lookup (a gather keeps LLVM from running rays four or eight to a register).  Returns
    ((w_lo, w_hi, r_mid, r_half), R nodes, their Lagrange denominators' inverses, coefficients (4, degree + 1)
    flattened), tuples of floats
    *tabulate*: what is tabulated (:func:`_run_table`'s) —
    or None where the check points (between the nodes, in w and in R) miss the integral by more than
    :data:`_TABLE_TOLERANCE_RAD` or a node does not reach: the caller takes the pieced table."""
    n0 = 1.0 + float(atm.refractivity(np.array(h0m)))
    span = max(w_hi - w_lo, 1e-9)
    w_lo, w_hi = (
        max(w_lo - _FRAME_MARGIN * span, 0.0),
        min(w_hi + _FRAME_MARGIN * span, 0.5 * np.pi),
    )
    r_mid, r_half = 0.5 * (r_lo + r_hi), max(0.5 * (r_hi - r_lo), 1.0)
    d = FRAME_DEGREE
    xw = np.cos(np.pi * (np.arange(d + 1) + 0.5) / (d + 1))
    r_nodes = np.cos(np.pi * (np.arange(4) + 0.5) / 4)
    wn = 0.5 * (w_lo + w_hi) + 0.5 * (w_hi - w_lo) * xw
    grid_r, grid_w = np.meshgrid(r_mid + r_half * r_nodes, wn, indexing="ij")
    values = (tabulate or _theta_at)(atm, grid_r.copy(), h0m, htm, n0, grid_w.copy())
    if not np.all(np.isfinite(values)):
        return None
    coef = np.linalg.solve(np.polynomial.chebyshev.chebvander(xw, d), values.T).T
    xc = np.linspace(-1.0, 1.0, 3 * d + 1)
    xr = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    grid_r, grid_w = np.meshgrid(
        r_mid + r_half * xr, 0.5 * (w_lo + w_hi) + 0.5 * (w_hi - w_lo) * xc, indexing="ij"
    )
    truth = (tabulate or _theta_at)(atm, grid_r.copy(), h0m, htm, n0, grid_w.copy())
    r_den = np.array(
        [1.0 / np.prod([r_nodes[j] - r_nodes[m] for m in range(4) if m != j]) for j in range(4)]
    )
    lagrange = np.array([[r_den[j] * np.prod([x - r_nodes[m] for m in range(4) if m != j]) for j in range(4)]
                         for x in xr])  # fmt: skip
    table = lagrange @ (coef @ np.polynomial.chebyshev.chebvander(xc, d).T)
    if not np.all(np.abs(table - truth) <= _TABLE_TOLERANCE_RAD):
        return None
    return (
        (w_lo, w_hi, r_mid, r_half),
        tuple(map(float, r_nodes)),
        tuple(map(float, r_den)),
        tuple(map(float, coef.ravel())),
    )


#: n − 1 over a run's target heights: the Chebyshev degree of its polynomial (:func:`height_polynomials`), and how
#: far it may miss the atmosphere's refractivity (a layer boundary in the span misses by more: the pieced table)
_N_DEGREE, _N_TOLERANCE = 12, 1e-17


def height_polynomials(atm: Atmosphere, w_lo, w_hi, r_lo, r_hi, h0m, h_lo, h_hi, tabulate=None):
    """:func:`frame_polynomial` at five Chebyshev nodes in the target's MSL height over [*h_lo*, *h_hi*] (at least
    a metre), for a run whose rays end at heights of their own (a DEM's pass): θ at a ray's height is their
    Lagrange combination, checked against the integral between the nodes in w, in R and in height (and at the
    spans' ends) to :data:`_TABLE_TOLERANCE_RAD`; and n − 1 over the same heights as a Chebyshev polynomial of
    degree 12, checked against the atmosphere to 1e-17.  Returns the arguments of :func:`_run_refract_rows`
    after *cam* — (w_lo, w_hi, r_mid, r_half), R nodes, their Lagrange denominators' inverses, (h_mid, h_half),
    the five height nodes, theirs, the five nodes' coefficients (tuples of 100) and n − 1's (13) — or None where a
    node or a check fails (rays that graze a height, a span across a layer boundary): the caller takes the
    pieced table.  *tabulate*: θ (:func:`_theta_at`) by default, the deviation (:func:`_dev_at`) for
    :func:`apparent_los`."""
    h_mid, h_half = 0.5 * (h_lo + h_hi), max(0.5 * (h_hi - h_lo), 0.5)
    h_nodes = np.cos(np.pi * (np.arange(5) + 0.5) / 5)
    polys = []
    for x in h_nodes:
        poly = frame_polynomial(atm, w_lo, w_hi, r_lo, r_hi, h0m, h_mid + h_half * x, tabulate)
        if poly is None:
            return None
        polys.append(poly)
    tw, r_nodes, r_den = polys[0][:3]
    coef = np.array([p[3] for p in polys]).reshape(5, 4, FRAME_DEGREE + 1)
    h_den = np.array(
        [1.0 / np.prod([h_nodes[j] - h_nodes[m] for m in range(5) if m != j]) for j in range(5)]
    )
    # between the height nodes (frame_polynomial checked each node in w and R)
    n0 = 1.0 + float(atm.refractivity(np.array(h0m)))
    xw = np.linspace(-1.0, 1.0, 3 * FRAME_DEGREE + 1)
    xr = np.array([-1.0, 0.0, 1.0])
    xh = np.array([-1.0, -0.75, -0.3, 0.3, 0.75, 1.0])
    w = 0.5 * (tw[0] + tw[1]) + 0.5 * (tw[1] - tw[0]) * xw
    hh, rr, ww = np.meshgrid(h_mid + h_half * xh, tw[2] + tw[3] * xr, w, indexing="ij")
    truth = (tabulate or _theta_at)(atm, rr.copy(), h0m, hh.copy(), n0, ww.copy())
    cheb = np.polynomial.chebyshev.chebvander(xw, FRAME_DEGREE)
    table = np.einsum("ai,cj,ijd,xd->acx", _lagrange(xh, h_nodes), _lagrange(xr, np.asarray(r_nodes)), coef,
                      cheb, optimize=True)  # fmt: skip
    if not np.all(np.abs(table - truth) <= _TABLE_TOLERANCE_RAD):
        return None
    xn = np.cos(np.pi * (np.arange(_N_DEGREE + 1) + 0.5) / (_N_DEGREE + 1))
    n_coef = np.linalg.solve(
        np.polynomial.chebyshev.chebvander(xn, _N_DEGREE), atm.refractivity(h_mid + h_half * xn)
    )
    x_check = np.linspace(-1.0, 1.0, 401)
    n_miss = np.polynomial.chebyshev.chebval(x_check, n_coef) - atm.refractivity(
        h_mid + h_half * x_check
    )
    if not np.all(np.abs(n_miss) <= _N_TOLERANCE):
        return None
    return (tw, r_nodes, r_den, (h_mid, h_half), tuple(map(float, h_nodes)), tuple(map(float, h_den)),
            *(tuple(map(float, c.ravel())) for c in coef), tuple(map(float, n_coef)))  # fmt: skip


@inline
def _cheb12(c, x):
    """The Chebyshev series of degree 12 with coefficients *c* (a tuple) at *x*, by Clenshaw, written out."""
    x2 = 2.0 * x
    b1 = c[12]
    b1, b2 = x2 * b1 + c[11], b1
    b1, b2 = x2 * b1 - b2 + c[10], b1
    b1, b2 = x2 * b1 - b2 + c[9], b1
    b1, b2 = x2 * b1 - b2 + c[8], b1
    b1, b2 = x2 * b1 - b2 + c[7], b1
    b1, b2 = x2 * b1 - b2 + c[6], b1
    b1, b2 = x2 * b1 - b2 + c[5], b1
    b1, b2 = x2 * b1 - b2 + c[4], b1
    b1, b2 = x2 * b1 - b2 + c[3], b1
    b1, b2 = x2 * b1 - b2 + c[2], b1
    b1, b2 = x2 * b1 - b2 + c[1], b1
    return x * b1 - b2 + c[0]


@inline
def chord_on_sphere(dx, dy, dz, dc, sin_nadir, rad, h0m, htm, theta, sl, cl, so, co):
    """The unit chord from a camera at MSL height *h0m* (latitude and longitude by their sines and cosines) to the
    point at central angle *theta* on the sphere of radius *rad* + *htm*, in the vertical plane of the apparent ray
    (dx, dy, dz) of nadir cosine *dc* and sine *sin_nadir*: (r₀ − r_t cos θ) along the down and r_t sin θ along
    the ray's horizontal — the ray turned to its true nadir angle, with no trigonometric call."""
    one_minus_cos, sin_t = versin_sin(theta)
    rt = rad + htm
    along_down = (h0m - htm) + rt * one_minus_cos
    along_h = rt * sin_t / sin_nadir if sin_nadir > 0.0 else 0.0
    qx = along_down * (-cl * co) + along_h * (dx + dc * cl * co)
    qy = along_down * (-cl * so) + along_h * (dy + dc * cl * so)
    qz = along_down * (-sl) + along_h * (dz + dc * sl)
    qn = math.sqrt(qx * qx + qy * qy + qz * qz)
    return qx / qn, qy / qn, qz / qn


@inline
def _incidence_n(dx, dy, dz, h, cam, n_t1):
    """For a unit direction (dx, dy, dz) from a run's camera *cam* to a target at MSL height *h*, where n − 1 is *n_t1*:
    its nadir cosine and sine, its osculating radius at mean sea level, its incidence w at the target
    (``sin w = n₀ r₀ sin z / (n_t r_t)``), whether it is refracted (downwards, to a target below the camera) and
    whether the path reaches the height.  Arithmetic and selects only."""
    sl, cl, so, co, m_r, n_r, n_geoid, h0m, n0 = cam
    dc = -cl * co * dx - cl * so * dy - sl * dz  # the cosine of the nadir angle
    north = -sl * co * dx - sl * so * dy + cl * dz
    east = -so * dx + co * dy
    hn = north * north + east * east
    cos2 = (
        north * north / hn if hn > 0.0 else 1.0
    )  # cos² and sin² of the azimuth (straight down: 0)
    sin2 = east * east / hn if hn > 0.0 else 0.0
    rad = 1.0 / (cos2 / m_r + sin2 / n_r) + n_geoid
    refracted = (dc > 0.0) & (h0m > h)
    dcc = min(max(dc, 0.0), 1.0)
    sin_nadir = math.sqrt(1.0 - dcc * dcc)
    sigma = n0 * (rad + h0m) * sin_nadir / ((1.0 + n_t1) * (rad + h))  # sin w
    reach = sigma < 1.0  # else the path turns back above the height
    sg = min(sigma, 1.0) if sigma == sigma else 0.0
    wi = atan2(sg, math.sqrt((1.0 - sg) * (1.0 + sg)))
    return dc, sin_nadir, rad, wi, refracted, reach


@inline
def _run_incidence(dx, dy, dz, h, cam, hw, n_coef):
    """:func:`_incidence_n`, n_t from the run's polynomial in height, and the target's height in the polynomials'
    −1…1 (after the incidence, before whether it is refracted)."""
    xh = (h - hw[0]) / hw[1]
    dc, sin_nadir, rad, wi, refracted, reach = _incidence_n(dx, dy, dz, h, cam, _cheb12(n_coef, xh))
    return dc, sin_nadir, rad, wi, xh, refracted, reach


@inline
def _height_poly(wi, rad, xh, tw, r_nodes, r_den, h_nodes, h_den, k0, k1, k2, k3, k4):
    """What :func:`height_polynomials` tabulates, at incidence *wi*, radius *rad* and height *xh* (in −1…1): the
    five height nodes' polynomials combined by Lagrange."""
    e0, e1, e2, e3, e4 = (
        xh - h_nodes[0],
        xh - h_nodes[1],
        xh - h_nodes[2],
        xh - h_nodes[3],
        xh - h_nodes[4],
    )
    return (
        h_den[0] * e1 * e2 * e3 * e4 * frame_theta(wi, rad, tw, r_nodes, r_den, k0)
        + h_den[1] * e0 * e2 * e3 * e4 * frame_theta(wi, rad, tw, r_nodes, r_den, k1)
        + h_den[2] * e0 * e1 * e3 * e4 * frame_theta(wi, rad, tw, r_nodes, r_den, k2)
        + h_den[3] * e0 * e1 * e2 * e4 * frame_theta(wi, rad, tw, r_nodes, r_den, k3)
        + h_den[4] * e0 * e1 * e2 * e3 * frame_theta(wi, rad, tw, r_nodes, r_den, k4)
    )


@inline
def _unit_row(flat, i):
    """Row *i* of the raveled (n, 3) *flat*, made a unit vector."""
    dx, dy, dz = flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    return dx / norm, dy / norm, dz / norm


@inline
def _put_chord(out, reaches, i, qx, qy, qz, dx, dy, dz, use, reach):
    """Row *i* of the raveled chords *out*: (qx, qy, qz) where *use*, else the apparent (dx, dy, dz); and *reaches*."""
    out[3 * i] = qx if use else dx
    out[3 * i + 1] = qy if use else dy
    out[3 * i + 2] = qz if use else dz
    reaches[i] = reach


@nogil_kernel
def _run_refract_rows(los, htm, cam, tw, r_nodes, r_den, hw, h_nodes, h_den, k0, k1, k2, k3, k4, n_coef,
                      out, reaches, redo):  # fmt: skip
    """:func:`refract_los` for some rows of a run of one camera, θ from :func:`height_polynomials`: each ray's
    nadir angle, osculating radius and incidence from its direction cosines (:func:`_run_incidence`), θ, and the
    chord to the point at θ on the sphere.  Arithmetic and selects on scalars, tuples and flat arrays (*los* and
    *out* the (n, 3) rows raveled), in a function of its own, not the body of the threaded loop: LLVM runs it
    several rays to a register (39 ns a ray on one thread; 280 ns as the threaded loop's body, 250 ns with the
    arrays' rows and the profile's table).  *cam*: the sines and cosines of the camera's latitude and longitude,
    the meridian and prime-vertical radii, N, its MSL height and n there; *htm*: each ray's target MSL height.
    ``redo`` True where the polynomials do not hold the ray (an incidence or a height outside their spans, a
    central angle beyond the series): the caller refracts it by the integral."""
    sl, cl, so, co, _, _, _, h0m, _ = cam
    for i in range(htm.shape[0]):  # from 0: numba then knows i ≥ 0, and the loop vectorises
        dx, dy, dz = _unit_row(los, i)
        h = htm[i]
        dc, sin_nadir, rad, wi, xh, refracted, reach = _run_incidence(
            dx, dy, dz, h, cam, hw, n_coef
        )
        theta = _height_poly(wi, rad, xh, tw, r_nodes, r_den, h_nodes, h_den, k0, k1, k2, k3, k4)
        qx, qy, qz = chord_on_sphere(dx, dy, dz, dc, sin_nadir, rad, h0m, h, theta, sl, cl, so, co)
        use = refracted & reach
        _put_chord(out, reaches, i, qx, qy, qz, dx, dy, dz, use, reach | ~refracted)
        redo[i] = use & ((wi < tw[0]) | (wi > tw[1]) | ~(theta <= 0.12) | ~(abs(xh) <= 1.0))


@nogil_kernel
def _run_refract_rows_one(los, htm, cam, tw, r_nodes, r_den, coef, n_t1, out, reaches, redo):
    """:func:`_run_refract_rows` for a run whose rays all end at one height (a DEM's first pass, to its lowest):
    θ from that height's :func:`frame_polynomial` (*coef*; n − 1 there *n_t1*), a fifth of the five nodes' work."""
    sl, cl, so, co, _, _, _, h0m, _ = cam
    for i in range(htm.shape[0]):  # from 0: numba then knows i ≥ 0, and the loop vectorises
        dx, dy, dz = _unit_row(los, i)
        h = htm[i]
        dc, sin_nadir, rad, wi, refracted, reach = _incidence_n(dx, dy, dz, h, cam, n_t1)
        theta = frame_theta(wi, rad, tw, r_nodes, r_den, coef)
        qx, qy, qz = chord_on_sphere(dx, dy, dz, dc, sin_nadir, rad, h0m, h, theta, sl, cl, so, co)
        use = refracted & reach
        _put_chord(out, reaches, i, qx, qy, qz, dx, dy, dz, use, reach | ~refracted)
        redo[i] = use & ((wi < tw[0]) | (wi > tw[1]) | ~(theta <= 0.12))


@nogil_kernel
def _run_apparent_rows(chord, htm, cam, tw, r_nodes, r_den, hw, h_nodes, h_den, k0, k1, k2, k3, k4, n_coef, out,
                       redo):  # fmt: skip
    """:func:`apparent_los` for some rows of a run of one camera, as :func:`_run_refract_rows` is for
    :func:`refract_los`: each chord's incidence, its deviation from :func:`height_polynomials` (of
    :func:`_dev_at`), and the chord turned up by it in its vertical plane (its sine and cosine from their series).
    ``redo`` True where the polynomials do not hold the ray: the caller solves it on the integral."""
    sl, cl, so, co = cam[0], cam[1], cam[2], cam[3]
    for i in range(htm.shape[0]):  # from 0: numba then knows i ≥ 0, and the loop vectorises
        dx, dy, dz = chord[3 * i], chord[3 * i + 1], chord[3 * i + 2]
        norm = math.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / norm, dy / norm, dz / norm
        dc, _, rad, wi, xh, refracted, _ = _run_incidence(dx, dy, dz, htm[i], cam, hw, n_coef)
        dev = _height_poly(wi, rad, xh, tw, r_nodes, r_den, h_nodes, h_den, k0, k1, k2, k3, k4)
        px = -cl * co - dc * dx  # towards the nadir in the chord's vertical plane
        py = -cl * so - dc * dy
        pz = -sl - dc * dz
        pn = math.sqrt(px * px + py * py + pz * pz)
        one_minus_cos, sd = versin_sin(dev)
        cd = 1.0 - one_minus_cos
        turn = refracted & (pn > 1e-12)
        ax = cd * dx - sd * px / pn if turn else dx
        ay = cd * dy - sd * py / pn if turn else dy
        az = cd * dz - sd * pz / pn if turn else dz
        an = math.sqrt(ax * ax + ay * ay + az * az)
        out[3 * i] = ax / an
        out[3 * i + 1] = ay / an
        out[3 * i + 2] = az / an
        redo[i] = refracted & (
            (wi < tw[0]) | (wi > tw[1]) | ~(abs(dev) <= 0.12) | ~(abs(xh) <= 1.0)
        )


@inline
def frame_theta(wi, rad, tw, r_nodes, r_den, coef):
    """θ from :func:`frame_polynomial`'s coefficients at incidence *wi* and radius *rad*: the four R nodes'
    coefficients combined by Lagrange, then Clenshaw.  Every argument but the two is a tuple (values, not
    memory: with arrays LLVM must check at run time that none overlaps the kernel's outputs, and beyond a few
    such checks it does not vectorise) — *coef* the (4, 25) coefficients flattened."""
    t = (2.0 * wi - tw[0] - tw[1]) / (tw[1] - tw[0])
    l0, l1, l2, l3 = _r_weights((rad - tw[2]) / tw[3], r_nodes, r_den)
    # Clenshaw written out (degree 24): a loop here would be the innermost one, and LLVM vectorises only those —
    # unrolled, the loop over the rays is innermost and runs several rays to a register
    t2 = 2.0 * t
    b1 = l0 * coef[24] + l1 * coef[49] + l2 * coef[74] + l3 * coef[99]
    b2 = 0.0
    b1, b2 = t2 * b1 - b2 + (l0 * coef[23] + l1 * coef[48] + l2 * coef[73] + l3 * coef[98]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[22] + l1 * coef[47] + l2 * coef[72] + l3 * coef[97]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[21] + l1 * coef[46] + l2 * coef[71] + l3 * coef[96]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[20] + l1 * coef[45] + l2 * coef[70] + l3 * coef[95]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[19] + l1 * coef[44] + l2 * coef[69] + l3 * coef[94]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[18] + l1 * coef[43] + l2 * coef[68] + l3 * coef[93]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[17] + l1 * coef[42] + l2 * coef[67] + l3 * coef[92]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[16] + l1 * coef[41] + l2 * coef[66] + l3 * coef[91]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[15] + l1 * coef[40] + l2 * coef[65] + l3 * coef[90]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[14] + l1 * coef[39] + l2 * coef[64] + l3 * coef[89]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[13] + l1 * coef[38] + l2 * coef[63] + l3 * coef[88]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[12] + l1 * coef[37] + l2 * coef[62] + l3 * coef[87]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[11] + l1 * coef[36] + l2 * coef[61] + l3 * coef[86]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[10] + l1 * coef[35] + l2 * coef[60] + l3 * coef[85]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[9] + l1 * coef[34] + l2 * coef[59] + l3 * coef[84]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[8] + l1 * coef[33] + l2 * coef[58] + l3 * coef[83]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[7] + l1 * coef[32] + l2 * coef[57] + l3 * coef[82]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[6] + l1 * coef[31] + l2 * coef[56] + l3 * coef[81]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[5] + l1 * coef[30] + l2 * coef[55] + l3 * coef[80]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[4] + l1 * coef[29] + l2 * coef[54] + l3 * coef[79]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[3] + l1 * coef[28] + l2 * coef[53] + l3 * coef[78]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[2] + l1 * coef[27] + l2 * coef[52] + l3 * coef[77]), b1
    b1, b2 = t2 * b1 - b2 + (l0 * coef[1] + l1 * coef[26] + l2 * coef[51] + l3 * coef[76]), b1
    return t * b1 - b2 + (l0 * coef[0] + l1 * coef[25] + l2 * coef[50] + l3 * coef[75])


def _runs(*columns):
    """(start, stop) of the runs of consecutive rows equal in every column, at least :data:`TABLE_MIN_RAYS` long."""
    n = columns[0].shape[0]
    if n < TABLE_MIN_RAYS:
        return []
    change = np.zeros(n, dtype=bool)
    change[0] = True
    for col in columns:
        change[1:] |= col[1:] != col[:-1]
    starts = np.flatnonzero(change)
    stops = np.append(starts[1:], n)
    keep = stops - starts >= TABLE_MIN_RAYS
    return list(zip(starts[keep].tolist(), stops[keep].tolist()))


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
        _central_angle_kernel(*flat, atm.layers, atm.profile, _X, _W, out)
        return out.reshape(arrays[0].shape)
    radius, h0, nadir_app, h_t = np.broadcast_arrays(
        *(np.asarray(a, dtype=float) for a in (radius, h0, nadir_app, h_t))
    )
    layers = atm.layers

    def n_dn(h, k):  # _n_dn on arrays: (n − 1, dn/dh)
        if k == 8:
            return np.zeros_like(h), np.zeros_like(h)
        e = _R_EARTH_GEOPOTENTIAL / (_R_EARTH_GEOPOTENTIAL + h)
        held = h * e < -5000.0
        hg = np.where(held, -5000.0, h * e)
        hb, lapse, tb, pb = layers[k, :4]
        if lapse == 0.0:
            t = np.full_like(hg, tb)
            p = pb * np.exp(-_G0_M_OVER_R * (hg - hb) / tb)
        else:
            t = tb + lapse * (hg - hb)
            p = pb * (tb / t) ** (_G0_M_OVER_R / lapse)
        nn = 77.6e-6 * p / t
        return nn, np.where(held, 0.0, -nn * (_G0_M_OVER_R + lapse) / t * e * e)

    def layer_of(h):
        k = np.zeros(h.shape, dtype=int)
        for j in range(1, 8):
            k = np.where(h >= layers[j, 4], j, k)
        return np.where(h > _TOP_M, 8, k)

    def n_at(h):
        k, out = layer_of(h), np.ones_like(h)
        for j in range(8):
            out = np.where(k == j, 1.0 + n_dn(h, j)[0], out)
        return out

    c = n_at(h0) * (radius + h0) * np.sin(nadir_app)
    ok = n_at(h_t) * (radius + h_t) > c
    theta = np.zeros(radius.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        for k in range(8, -1, -1):
            ceiling = np.inf if k == 8 else layers[k + 1, 4]
            top, bottom = np.minimum(h0, ceiling), np.maximum(h_t, layers[k, 4])
            on = ok & (top > bottom) & (c > 0.0)
            if not on.any():
                continue
            cc, rr, ta, bo = c[on], radius[on], top[on], bottom[on]
            nn_a, nn_b = n_dn(ta, k)[0], n_dn(bo, k)[0]
            ur_a, ur_b = (1.0 + nn_a) * (rr + ta), (1.0 + nn_b) * (rr + bo)
            s_a, s_b = np.minimum(cc / ur_a, 1.0), np.minimum(cc / ur_b, 1.0)
            ds = cc * ((1.0 + nn_a) * (ta - bo) + (rr + bo) * (nn_a - nn_b)) / (ur_a * ur_b)
            c_a, c_b = (np.sqrt(np.maximum(1.0 - v * v, 0.0)) for v in (s_a, s_b))
            sin_dz = np.where(c_a + c_b > 0.0, ds * (c_a + s_a * (s_a + s_b) / (c_a + c_b)), 0.0)
            z_top, half = np.arcsin(s_a), 0.5 * np.arcsin(np.clip(sin_dz, 0.0, 1.0))
            r, total = rr + ta, 0.0
            for xj, wj in zip(_X, _W):
                q = cc / np.sin(z_top + half * (1.0 + xj))
                for _ in range(12):
                    nn, dn = n_dn(r - rr, k)
                    r = r - ((1.0 + nn) * r - q) / (1.0 + nn + r * dn)
                nn, dn = n_dn(r - rr, k)
                total = total + wj * (1.0 + nn) / (1.0 + nn + r * dn)
            theta[on] += half * total
    return np.where(ok, theta, np.nan)


def _true_nadir(radius, h0, h_t, theta):
    r0 = radius + h0
    rt = radius + h_t
    return np.arctan2(rt * np.sin(theta), r0 - rt * np.cos(theta))


def apparent_to_true(atm: Atmosphere, radius, h0, nadir_app, h_t, engine: str = "numba"):
    """True (chord) nadir angle to where the apparent LOS reaches height h_t, and the chord length (*engine*: of
    :func:`path_central_angle`).

    Returns
    -------
    nadir_true, chord_m : ndarray
        NaN where the refracted path does not reach h_t.
    """
    radius = np.asarray(radius, dtype=float)
    h0 = np.asarray(h0, dtype=float)
    h_t = np.asarray(h_t, dtype=float)
    theta = path_central_angle(atm, radius, h0, nadir_app, h_t, engine=engine)
    r0, rt = radius + h0, radius + h_t
    chord = np.sqrt(r0 * r0 + rt * rt - 2 * r0 * rt * np.cos(theta))
    return _true_nadir(radius, h0, h_t, theta), chord


def true_to_apparent(
    atm: Atmosphere, radius, h0, nadir_true, h_t, iterations: int = 6, engine: str = "numba"
):
    """Inverse of :func:`apparent_to_true`: the apparent nadir angle whose refracted path meets the point at
    height h_t seen along the chord of nadir angle *nadir_true*.  Secant iteration to < 1e-14 rad, each ray
    only until it has converged (most need three evaluations); *engine*: of :func:`path_central_angle`."""
    arrays = np.broadcast_arrays(
        np.asarray(radius, float),
        np.asarray(h0, float),
        np.asarray(h_t, float),
        np.asarray(nadir_true, float),
    )
    shape = arrays[0].shape
    radius, h0, h_t, nadir_true = (a.ravel() for a in arrays)
    x0 = nadir_true.copy()
    f0 = apparent_to_true(atm, radius, h0, x0, h_t, engine)[0] - nadir_true
    x1 = nadir_true - f0  # the deviation is nearly constant near the solution
    active = np.arange(x1.size)
    for _ in range(iterations):
        f1 = (
            apparent_to_true(atm, radius[active], h0[active], x1[active], h_t[active], engine)[0]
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
    if starts.size == 1:  # one camera: its values repeated, no gather
        return tuple(np.repeat(v, centre.shape[0], axis=0) for v in fn(centre[:1]))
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
        _frame_kernel(np.ascontiguousarray(lat), np.ascontiguousarray(lon), los.reshape(-1), nadir, azimuth,
                      perp.reshape(-1))  # fmt: skip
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


@kernel
def _down_spans(nadir, htm, h0m):
    """(min, max) of the nadir angle and of the target height over the rays that are refracted (downwards, to a
    target below the camera at *h0m*): (inf, −inf, inf, −inf) where none is."""
    z_lo, z_hi, h_lo, h_hi = math.inf, -math.inf, math.inf, -math.inf
    for i in range(nadir.shape[0]):
        z, h = nadir[i], htm[i]
        if (z < 0.5 * math.pi) & (h < h0m):
            z_lo, z_hi, h_lo, h_hi = min(z_lo, z), max(z_hi, z), min(h_lo, h), max(h_hi, h)
    return z_lo, z_hi, h_lo, h_hi


@kernel
def _down_spans_los(los, htm, h0m, sl, cl, so, co):
    """:func:`_down_spans` from the rays' directions (*los* (n, 3)) of one camera, its latitude's and longitude's sines
    and cosines given: each ray's nadir cosine as :func:`_frame_rows` computes it, the angle taken only for the
    extremes (arccos is decreasing) and for a cosine within 1e-6 of 0 (whether the angle is below π/2), so that the
    spans are those of the angles :func:`vertical_frame` gives."""
    d_lo, d_hi, h_lo, h_hi = math.inf, -math.inf, math.inf, -math.inf
    for i in range(htm.shape[0]):
        dx, dy, dz = los[i, 0], los[i, 1], los[i, 2]
        d = min(max(-cl * co * dx - cl * so * dy - sl * dz, -1.0), 1.0)
        h = htm[i]
        down = d > 1e-6 or (d > -1e-6 and math.acos(d) < 0.5 * math.pi)
        if down & (h < h0m):
            d_lo, d_hi, h_lo, h_hi = min(d_lo, d), max(d_hi, d), min(h_lo, h), max(h_hi, h)
    if d_lo > d_hi:
        return math.inf, -math.inf, math.inf, -math.inf
    return math.acos(d_hi), math.acos(d_lo), h_lo, h_hi


def _polynomial_run(atm, lat, h0, n_geoid, centre, nadir, los, h_t, out, reaches, apparent=False):
    """A run of one camera refracted through :func:`height_polynomials` (:func:`_run_refract_rows`, in threads) into *out*
    and *reaches* — or, *apparent*, its chords (*los*) turned to their apparent directions into *out*
    (:func:`_run_apparent_rows`, the polynomials of :func:`_dev_at`); returns the rows it could not do (bool: the caller gives them to the integral), or None where
    the polynomials do not hold the run — rays that graze a height or do not reach it, no ray refracted — and
    nothing is written: the caller takes the pieced table.  The spans of the incidences come from the corners of
    the run's spans of nadir angle, radius and target height (the incidence is monotonic in each)."""
    h0m = h0 - n_geoid
    htm = np.ascontiguousarray(h_t - n_geoid)
    lon = math.atan2(float(centre[1]), float(centre[0]))
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    if nadir is None:  # the spans from the rays' directions (no vertical_frame)
        z_lo, z_hi, h_lo, h_hi = _down_spans_los(los, htm, h0m, sl, cl, so, co)
    else:
        z_lo, z_hi, h_lo, h_hi = _down_spans(nadir, htm, h0m)
    if not z_lo <= z_hi:  # no ray refracted
        return None
    m_r, n_r = (float(radius_in_azimuth(lat, az)) for az in (0.0, 0.5 * np.pi))
    r_lo, r_hi = min(m_r, n_r) + n_geoid, max(m_r, n_r) + n_geoid
    n0 = 1.0 + float(atm.refractivity(np.array(h0m)))
    zz, rr, hh = np.meshgrid([z_lo, z_hi], [r_lo, r_hi], [h_lo, h_hi], indexing="ij")
    sigma = n0 * (rr + h0m) * np.sin(zz) / ((1.0 + atm.refractivity(hh)) * (rr + hh))
    if not sigma.max() < 1.0:
        return None
    one = not apparent and h_lo == h_hi  # every ray to one height: that height's polynomial alone
    if one:
        poly = frame_polynomial(atm, float(np.arcsin(sigma.min())), float(np.arcsin(sigma.max())), r_lo, r_hi,
                                h0m, h_lo)  # fmt: skip
        if poly is not None:
            poly = (*poly, float(atm.refractivity(np.array(h_lo))))
    else:
        poly = height_polynomials(atm, float(np.arcsin(sigma.min())), float(np.arcsin(sigma.max())), r_lo, r_hi,
                                  h0m, h_lo, h_hi, _dev_at if apparent else None)  # fmt: skip
    if poly is None:
        return None
    cam = (sl, cl, so, co, m_r, n_r, n_geoid, h0m, n0)
    redo = np.empty(htm.shape[0], dtype=np.bool_)
    flat, flat_out = los.reshape(-1), out.reshape(-1)

    def rows(lo, hi):  # in threads for a large run (each part one call: its loop vectorised)
        if apparent:
            _run_apparent_rows(flat[3 * lo : 3 * hi], htm[lo:hi], cam, *poly, flat_out[3 * lo : 3 * hi],
                               redo[lo:hi])  # fmt: skip
        elif one:
            _run_refract_rows_one(flat[3 * lo : 3 * hi], htm[lo:hi], cam, *poly, flat_out[3 * lo : 3 * hi],
                                  reaches[lo:hi], redo[lo:hi])  # fmt: skip
        else:
            _run_refract_rows(flat[3 * lo : 3 * hi], htm[lo:hi], cam, *poly, flat_out[3 * lo : 3 * hi],
                              reaches[lo:hi], redo[lo:hi])  # fmt: skip

    in_threads(htm.shape[0], rows)
    return redo


def refract_los(
    atm: Atmosphere, centre_ecef, los_ecef, h_target, frame=None, engine: str = "numba"
):
    """Apparent lines of sight → the true (chord) directions to where the refracted paths reach h_target.

    Rays that point up, or start below h_target, are returned unchanged (refraction of upward rays is
    not modelled).  *frame*: :func:`vertical_frame` of the rays, if already computed.  Returns (chord
    directions (N, 3), reaches (N,) bool: False where the refracted path turns back up before reaching
    h_target).  *engine*: one compiled pass per ray (default) or the numpy reference (chords within 1e-12 rad,
    99.9 % within 3e-13: tests/test_refraction.py::test_compiled_refraction_equals_numpy).
    """
    centre = np.asarray(centre_ecef, dtype=float)
    los = np.asarray(los_ecef, dtype=float)
    # where the run's polynomials do not hold (found without a frame): the pieced table
    no_polynomials = False
    if frame is None and select(engine) == "numba":
        done = _one_camera(atm, centre, los, h_target)
        if done is not None and done is not _NO_POLYNOMIALS:
            return done
        no_polynomials = done is _NO_POLYNOMIALS
    if frame is None:
        frame = vertical_frame(centre, los, engine=engine)
    lat, h0, nadir, azimuth, perp, n_geoid = frame
    h_t = np.broadcast_to(np.asarray(h_target, dtype=float), nadir.shape)
    if select(engine) == "numba" and nadir.ndim == 1:
        n = nadir.shape[0]
        out, reaches = np.empty((n, 3)), np.empty(n, dtype=np.bool_)
        lat, h0, nadir, azimuth, n_geoid, h_t = (
            np.ascontiguousarray(a, dtype=float) for a in (lat, h0, nadir, azimuth, n_geoid, h_t)
        )
        perp, los = np.ascontiguousarray(perp, dtype=float), np.ascontiguousarray(los, dtype=float)
        runs = _runs(lat, h0, n_geoid)
        rest = np.ones(n, dtype=bool)
        for a, b in runs:  # a frame's pixels (to one height, or to a DEM's): its own table
            cut = slice(a, b)
            c = centre[a] if centre.ndim == 2 else centre
            redo = None if no_polynomials else _polynomial_run(
                atm, float(lat[a]), float(h0[a]), float(n_geoid[a]), c, nadir[cut], los[cut], h_t[cut], out[cut],
                reaches[cut],
            )  # fmt: skip
            if redo is not None:  # the rays the polynomials do not hold: to the integral, below
                rest[cut] = redo
                continue
            w, radius = np.empty(b - a), np.empty(b - a)
            _incidence_kernel(float(lat[a]), azimuth[cut], nadir[cut], float(h0[a]), float(n_geoid[a]), h_t[cut],
                              atm.profile, atm.layers, w, radius)  # fmt: skip
            if not np.any(w >= 0.0):
                continue
            h0m = h0[a] - n_geoid[a]
            htm = np.ascontiguousarray(h_t[cut] - n_geoid[a])
            w_lo, w_step, r_mid, r_half, h_mid, h_half, *nodes = _run_table(
                atm, w, radius, h0m, htm
            )
            tw = (w_lo, w_step, r_mid, r_half, h_mid, h_half)
            _table_refract_kernel(nadir[cut], w, radius, perp[cut], los[cut], h0m, htm, tw, *nodes, atm.layers,
                                  atm.profile, _X, _W, out[cut], reaches[cut])  # fmt: skip
            rest[cut] = False
        if rest.any():
            idx = np.flatnonzero(rest) if not rest.all() else slice(None)
            o, r = (
                np.empty((n if rest.all() else idx.size, 3)),
                np.empty(n if rest.all() else idx.size, dtype=np.bool_),
            )
            _refract_kernel(lat[idx], h0[idx], nadir[idx], azimuth[idx], perp[idx], n_geoid[idx], los[idx],
                            h_t[idx], atm.layers, atm.profile, _X, _W, o, r)  # fmt: skip
            out[idx], reaches[idx] = o, r
        return out, reaches
    down = (nadir < np.pi / 2) & (h0 > h_t)
    radius, h0, h_t = msl_sphere(lat, azimuth, h0, h_t, n_geoid)
    nadir_true, _ = apparent_to_true(
        atm, radius, h0, np.where(down, nadir, 0.1), np.where(down, h_t, 0.0), engine
    )
    reaches = ~down | np.isfinite(nadir_true)
    dev = np.where(down & reaches, nadir - np.nan_to_num(nadir_true), 0.0)
    return _rotate_towards_nadir(los, perp, dev), reaches


@kernel
def _same_rows(a):
    """Whether every row of the (n, 3) array *a* equals its first."""
    for i in range(1, a.shape[0]):
        if (a[i, 0] != a[0, 0]) | (a[i, 1] != a[0, 1]) | (a[i, 2] != a[0, 2]):
            return False
    return True


def needs_frame(centre_ecef, los_ecef) -> bool:
    """Whether :func:`refract_los` of these rays would make their :func:`vertical_frame` itself: False for at least
    :data:`TABLE_MIN_RAYS` rays of one camera (a frame's pixels), which it refracts without one.  A caller that
    refracts the same rays several times (a DEM's passes) makes the frame once where this is True."""
    centre = np.asarray(centre_ecef, dtype=float)
    los = np.asarray(los_ecef, dtype=float)
    if los.ndim != 2 or los.shape[0] < TABLE_MIN_RAYS:
        return True
    return centre.ndim == 2 and (
        centre.shape[0] != los.shape[0] or not _same_rows(np.ascontiguousarray(centre))
    )


#: :func:`_one_camera`'s answer where the run's polynomials do not hold it
_NO_POLYNOMIALS = object()


def _one_camera(atm, centre, los, h_target):
    """:func:`refract_los` of at least :data:`TABLE_MIN_RAYS` rays of one camera given no *frame*: the run's
    polynomials take the spans of its nadir angles from the rays' directions (:func:`_down_spans_los`), so that the
    vertical planes are computed only for the rays the polynomials do not hold (then by the integral, as with a
    frame) — the same chords, bit for bit, as through :func:`vertical_frame`.  None where this is not such a job,
    :data:`_NO_POLYNOMIALS` where the polynomials do not hold the run: the caller takes the frame (and then the
    pieced table)."""
    from boresight.geodesy import ecef2geodetic
    from boresight.geodesy.geoid import egm96

    if los.ndim != 2 or los.shape[0] < TABLE_MIN_RAYS:
        return None
    n = los.shape[0]
    if centre.ndim == 2 and (centre.shape[0] != n or not _same_rows(np.ascontiguousarray(centre))):
        return None
    c1 = centre[:1] if centre.ndim == 2 else centre[None, :]
    # the camera as vertical_frame takes it (_per_camera: one camera's values)
    lat, lon, h0 = ecef2geodetic(c1)
    n_geoid = np.nan_to_num(egm96().undulation(lat, lon))
    lat, h0, n_geoid = float(lat[0]), float(h0[0]), float(n_geoid[0])
    los = np.ascontiguousarray(los)
    h_t = np.ascontiguousarray(np.broadcast_to(np.asarray(h_target, dtype=float), (n,)))
    out, reaches = np.empty((n, 3)), np.empty(n, dtype=np.bool_)
    redo = _polynomial_run(atm, lat, h0, n_geoid, c1[0], None, los, h_t, out, reaches)
    if redo is None:
        return _NO_POLYNOMIALS
    idx = np.flatnonzero(redo)
    if idx.size:  # the rays the polynomials do not hold: by the integral, on their vertical planes
        f_lat, f_h0, nadir, azimuth, perp, f_ng = (
            np.ascontiguousarray(a, dtype=float)
            for a in vertical_frame(c1[[0] * idx.size], los[idx])
        )
        o, r = np.empty((idx.size, 3)), np.empty(idx.size, dtype=np.bool_)
        _refract_kernel(f_lat, f_h0, nadir, azimuth, perp, f_ng, los[idx], h_t[idx], atm.layers, atm.profile, _X,
                        _W, o, r)  # fmt: skip
        out[idx], reaches[idx] = o, r
    return out, reaches


def apparent_los(atm: Atmosphere, centre_ecef, chord_ecef, h_target, engine: str = "numba"):
    """Inverse of :func:`refract_los`: the apparent direction in which a point at h_target along the chord is seen.

    A run of at least :data:`TABLE_MIN_RAYS` consecutive rows from one camera (a frame's points) is solved on a
    table of its own, as :func:`refract_los` is (secant on the table; the table checked against the integral
    piece by piece); other rows, and ``engine="numpy"``, by secant on the integral (:func:`true_to_apparent`)."""
    centre = np.asarray(centre_ecef, dtype=float)
    chord = np.asarray(chord_ecef, dtype=float)
    chord = chord / np.linalg.norm(chord, axis=-1, keepdims=True)
    frame = vertical_frame(centre, chord, engine=engine)
    lat, h0, nadir_true, azimuth, perp, n_geoid = frame
    h_t = np.broadcast_to(np.asarray(h_target, dtype=float), nadir_true.shape)
    if select(engine) == "numba" and nadir_true.ndim == 1:
        cols = [
            np.ascontiguousarray(a, dtype=float)
            for a in (lat, h0, nadir_true, azimuth, n_geoid, h_t)
        ]
        runs = _runs(cols[0], cols[1], cols[4])
        if runs:
            out = np.empty(chord.shape)
            rest = np.ones(nadir_true.shape[0], dtype=bool)
            perp_c, chord_c = np.ascontiguousarray(perp), np.ascontiguousarray(chord)
            for a, b in runs:
                cut = slice(a, b)
                la, hh, na, az, ng, ht = (c[cut] for c in cols)
                c = centre[a] if centre.ndim == 2 else centre
                redo = _polynomial_run(atm, float(la[0]), float(hh[0]), float(ng[0]), c, na, chord_c[cut], ht,
                                       out[cut], None, apparent=True)  # fmt: skip
                if redo is not None:  # the rows the polynomials do not hold: to the integral, below
                    rest[cut] = redo
                    continue
                rest[cut] = _apparent_run(
                    atm, la, hh, na, az, perp_c[cut], ng, chord_c[cut], ht, out[cut]
                )
            if rest.any():
                idx = np.flatnonzero(rest)
                out[idx] = _apparent_integral(atm, chord[idx], *(f[idx] for f in frame), h_t[idx])
            return out
    return _apparent_integral(atm, chord, *frame, h_t, engine=engine)


def _apparent_integral(
    atm, chord, lat, h0, nadir_true, azimuth, perp, n_geoid, h_t, engine="numba"
):
    """:func:`apparent_los` by secant on the integral, on the rays' :func:`vertical_frame`."""
    down = (nadir_true < np.pi / 2) & (h0 > h_t)
    radius, h0, h_t = msl_sphere(lat, azimuth, h0, h_t, n_geoid)
    nadir_app = true_to_apparent(
        atm, radius, h0, np.where(down, nadir_true, 0.1), np.where(down, h_t, 0.0), engine=engine
    )
    dev = np.where(down & np.isfinite(nadir_app), np.nan_to_num(nadir_app) - nadir_true, 0.0)
    return _rotate_towards_nadir(chord, perp, -dev)
