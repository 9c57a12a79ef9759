"""Render the view a camera would see: a reference orthoimage draped over a DEM, through the full sensor model.

Each pixel's line of sight is located on the DEM exactly as :func:`boresight.locate` does (first hit, so
occlusion; refraction; the camera's distortion), and the reference is sampled where it lands.  Optional
effects make the rendering look like a camera's frame: Lambert shading under a sun, haze with range, blur,
noise.  The ground point behind every pixel is kept (:class:`View`): it is what turns a match in the rendered
view into a pseudo ground control point (:mod:`boresight.register`).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from boresight.defaults import REFRACTION
from boresight.errors import InputError

__all__ = ["View", "Look", "render", "lambert"]


@dataclass(frozen=True)
class Look:
    """How a rendering looks beyond the geometry (all off by default: the predicted view of registration).

    Attributes
    ----------
    sun_az_deg, sun_el_deg : float or None
        Sun azimuth (from true north, clockwise) and elevation: Lambert shading from the DEM's slopes,
        ``ambient + (1 − ambient)·max(0, n·s)/sin(el)`` (flat ground keeps its brightness). None: no shading.
    ambient : float
        The share of light that reaches a slope facing away from the sun.
    haze_km : float or None
        Range at which the ground's contrast falls to 1/e: ``I·τ + airlight·(1 − τ)``, τ = exp(−range/haze).
    airlight : float or None
        The haze's (and the sky's) value; None: the reference's 98th percentile.
    blur_px : float
        Gaussian blur, 1σ in pixels (optics and motion).
    noise : float
        Gaussian noise, 1σ in the reference's units, seeded by *seed*.
    seed : int
    """

    sun_az_deg: float | None = None
    sun_el_deg: float | None = None
    ambient: float = 0.35
    haze_km: float | None = None
    airlight: float | None = None
    blur_px: float = 0.0
    noise: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if (self.sun_az_deg is None) != (self.sun_el_deg is None):
            raise InputError("sun: give both azimuth and elevation (deg), or neither")
        if self.sun_el_deg is not None and not 0 < self.sun_el_deg <= 90:
            raise InputError(f"sun elevation {self.sun_el_deg!r}: expected 0 < el ≤ 90 (deg)")
        if not 0 <= self.ambient <= 1:
            raise InputError(f"ambient {self.ambient!r}: expected 0…1")
        if self.haze_km is not None and not self.haze_km > 0:
            raise InputError(f"haze {self.haze_km!r}: expected a range > 0 (km)")
        for name in ("blur_px", "noise"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"{name} {v!r}: expected a finite number ≥ 0")


@dataclass(frozen=True)
class View:
    """A rendered view and the ground behind each of its pixels (arrays of the image's shape (rows, cols)).

    Attributes
    ----------
    image : ndarray, float32
        The rendered band; the sky / no-ground value where no ground was hit (``ground`` False).
    lat, lon : ndarray
        Geodetic coordinates of each pixel's first hit, rad (NaN where none).
    h : ndarray
        Its ellipsoidal height, m (NaN where none).
    slant_range : ndarray
        Distance from the projection centre, m (NaN where none).
    status : ndarray of int8
        :mod:`boresight.status` codes of each pixel's locating.
    ground : ndarray of bool
        The pixel shows the reference (a first hit that landed on the reference's data).
    """

    image: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    slant_range: np.ndarray
    status: np.ndarray
    ground: np.ndarray
    step: int = 1

    @property
    def shape(self) -> tuple[int, int]:
        return self.image.shape

    def full_px(self, u, v):
        """The camera's own pixel coordinates of this view's pixels (a view rendered every *step* pixels:
        its pixel (j, i) is the centre of the camera's step × step block)."""
        c = (self.step - 1) / 2.0
        return self.step * np.asarray(u, dtype=float) + c, self.step * np.asarray(
            v, dtype=float
        ) + c


def render(
    sensor,
    frame,
    reference,
    dem,
    band: int = 0,
    look: Look = Look(),
    refraction=REFRACTION,
    step: int = 1,
) -> View:
    """The view of one frame: *reference* band *band* (0-based) draped over *dem*, seen through *sensor*.

    Parameters
    ----------
    sensor : SensorModel
    frame : Frames
        One row: the pose and gimbal angles (its pixel is ignored).
    reference : boresight.register.Reference
    dem : boresight.terrain.DEM
        Ellipsoidal heights.
    look : Look
        Shading, haze, blur, noise.
    refraction : "standard", Atmosphere or None
    step : int
        Render one pixel in *step* × *step*: at the centre of each block (a binned camera; ``View.full_px``).

    Returns
    -------
    View
    """
    from boresight import status as st
    from boresight.geolocate import locate

    if len(frame) != 1:
        raise InputError(f"render: one frame at a time, got {len(frame)} rows")
    cam = sensor.camera
    if not (isinstance(step, int | np.integer) and step >= 1):
        raise InputError(f"step {step!r}: expected an integer ≥ 1")
    rows, cols = cam.height_px // step, cam.width_px // step
    v, u = np.mgrid[0:rows, 0:cols].astype(float)
    u, v = step * u + (step - 1) / 2.0, step * v + (step - 1) / 2.0
    f = frame.take(np.zeros(u.size, dtype=int)).with_pixels(u.ravel(), v.ravel())
    loc = locate(sensor, f, dem=dem, refraction=refraction)
    lat, lon, h, rng = (a.reshape(rows, cols) for a in (loc.lat, loc.lon, loc.h, loc.slant_range))
    status = loc.status.reshape(rows, cols)
    value = reference.sample(lat, lon, band).astype(np.float64)
    ground = (status == st.OK) & np.isfinite(value)
    finite = reference.data[band][np.isfinite(reference.data[band])]
    if finite.size == 0:
        raise InputError(f"reference {reference.name}: band {band + 1} has no data")
    airlight = look.airlight if look.airlight is not None else float(np.percentile(finite, 98))
    if look.sun_el_deg is not None and np.any(ground):
        value[ground] *= lambert(dem, lat[ground], lon[ground], look)
    if look.haze_km is not None:
        tau = np.exp(-rng[ground] / (look.haze_km * 1000.0))
        value[ground] = value[ground] * tau + airlight * (1.0 - tau)
    image = np.where(ground, value, airlight)
    if look.blur_px > 0:
        from scipy.ndimage import gaussian_filter

        image = gaussian_filter(image, look.blur_px, mode="nearest")
    if look.noise > 0:
        image = image + np.random.default_rng(look.seed).normal(0.0, look.noise, image.shape)
    return View(image.astype(np.float32), lat, lon, h, rng, status, ground, step)


def lambert(dem, lat, lon, look: Look) -> np.ndarray:
    """Lambert factor of the terrain at the points under the look's sun (flat ground: 1)."""
    from boresight.terrain.dem import dem_slope

    g = dem_slope(dem, lat, lon)
    gx = np.nan_to_num(g[..., 0])
    gy = np.nan_to_num(g[..., 1])
    az, el = math.radians(look.sun_az_deg), math.radians(look.sun_el_deg)
    s = np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])
    n_dot_s = (-gx * s[0] - gy * s[1] + s[2]) / np.sqrt(gx * gx + gy * gy + 1.0)
    return look.ambient + (1.0 - look.ambient) * np.maximum(n_dot_s, 0.0) / s[2]
