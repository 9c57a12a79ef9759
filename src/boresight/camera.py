"""Intrinsics and lens distortion: pixel ⇄ ray in the detector frame (docs/model.md §3).

Nothing here knows about the aircraft.  Pixel convention: u = column,
v = row, 0-based, pixel centres at integers, (0, 0) the centre of the
top-left pixel.  The nominal principal point is the image centre
((W − 1)/2, (H − 1)/2); the sensor model adds its offset (Δc_u, Δc_v).

Distortion is Brown–Conrady on normalised coordinates, as OpenCV writes it::

    r² = x² + y²
    x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)
    y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y

applied forward in projection and inverted by Newton's method in
back-projection to 1e-6 px (the model asks for 1e-4 px).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from boresight._formulas import UNDISTORT_MAX_ITER as _UNDISTORT_MAX_ITER
from boresight._formulas import UNDISTORT_TOL_PX, brown_conrady, brown_conrady_jacobian
from boresight.errors import InputError

__all__ = ["Camera", "MIRRORS", "distort", "distort_jacobian", "undistort", "UNDISTORT_TOL_PX"]

#: Detector mount mirrors (docs/model.md §3).
MIRRORS = ("none", "x", "y")


#: Back-projection stops when the re-distorted point is this close to the input, px.


def distort(x, y, dist):
    """Apply Brown–Conrady distortion to normalised coordinates.

    Parameters
    ----------
    x, y : ndarray
        Undistorted normalised coordinates (X/Z, Y/Z in the detector frame).
    dist : sequence of 5 floats
        (k1, k2, k3, p1, p2).

    Returns
    -------
    x_d, y_d : ndarray
    """
    xd, yd, _, _ = brown_conrady(x, y, *dist)
    return xd, yd


def distort_jacobian(x, y, dist):
    _, _, r2, radial = brown_conrady(x, y, *dist)
    jxx, jxy, jyy = brown_conrady_jacobian(x, y, r2, radial, *dist)
    return jxx, jxy, jxy, jyy


def undistort(xd, yd, dist, f_px):
    """Invert :func:`distort` by Newton's method.

    Parameters
    ----------
    xd, yd : ndarray
        Distorted normalised coordinates.
    dist : sequence of 5 floats
        (k1, k2, k3, p1, p2).
    f_px : float or ndarray
        Focal length in pixels, to express the stopping tolerance in pixels.

    Returns
    -------
    x, y : ndarray
        Undistorted normalised coordinates.
    converged : ndarray of bool
        False where the re-distorted point misses the input by more than
        ``UNDISTORT_TOL_PX`` (outside the region where the polynomial is
        invertible); callers turn that into a status.
    """
    xd = np.asarray(xd, dtype=float)
    yd = np.asarray(yd, dtype=float)
    if not np.any(dist):
        return xd, yd, np.ones(np.broadcast(xd, yd).shape, dtype=bool)
    x, y = xd.copy(), yd.copy()
    tol = UNDISTORT_TOL_PX / np.asarray(f_px, dtype=float)
    for _ in range(_UNDISTORT_MAX_ITER):
        fx, fy = distort(x, y, dist)
        rx_, ry_ = fx - xd, fy - yd
        if np.all(np.hypot(rx_, ry_) < tol * 1e-3):
            break
        jxx, jxy, jyx, jyy = distort_jacobian(x, y, dist)
        det = jxx * jyy - jxy * jyx
        with np.errstate(divide="ignore", invalid="ignore"):
            x = x - (jyy * rx_ - jxy * ry_) / det
            y = y - (-jyx * rx_ + jxx * ry_) / det
    fx, fy = distort(x, y, dist)
    converged = np.hypot(fx - xd, fy - yd) < tol
    return x, y, converged


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics of the detector (docs/model.md §3).

    Attributes
    ----------
    width_px, height_px : int
        Image size W × H.
    f_u_px, f_v_px : float
        Nominal focal length in pixels along u and v (before ``focal_scale``).
    distortion : tuple of 5 floats
        Brown–Conrady (k1, k2, k3, p1, p2) on normalised coordinates.
    mount_rotation_deg : int
        Detector mount: 0, 90, 180 or 270° about the LOS.
    mount_mirror : str
        ``none``, ``x`` or ``y``.
    focal_length_mm, pixel_pitch_um : float or None
        Kept when the focal length was given that way, so a written file reads as the original.
    """

    width_px: int
    height_px: int
    f_u_px: float
    f_v_px: float
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    mount_rotation_deg: int = 0
    mount_mirror: str = "none"
    focal_length_mm: float | None = None
    pixel_pitch_um: float | None = None

    def __post_init__(self):
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            if not (isinstance(value, (int, np.integer)) and value > 0):
                raise InputError(f"camera.{name}={value!r}: expected a positive integer")
        for name in ("f_u_px", "f_v_px"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(
                    f"camera.{name}={value!r}: expected a positive focal length in pixels"
                )
        if len(self.distortion) != 5 or not all(math.isfinite(k) for k in self.distortion):
            raise InputError(
                f"camera.distortion={self.distortion!r}: expected 5 finite numbers (k1, k2, k3, p1, p2)"
            )
        if self.mount_rotation_deg not in (0, 90, 180, 270):
            raise InputError(
                f"camera.detector_mount.rotation_deg={self.mount_rotation_deg!r}: expected 0, 90, 180 or 270"
            )
        if self.mount_mirror not in MIRRORS:
            raise InputError(
                f"camera.detector_mount.mirror={self.mount_mirror!r}: expected one of {', '.join(MIRRORS)}"
            )

    @classmethod
    def from_focal_mm(
        cls, width_px: int, height_px: int, focal_length_mm: float, pixel_pitch_um: float, **kw
    ) -> Camera:
        """Square pixels: f_u = f_v = f / p."""
        if not (math.isfinite(pixel_pitch_um) and pixel_pitch_um > 0):
            raise InputError(
                f"camera.pixel_pitch_um={pixel_pitch_um!r}: expected a positive pitch in µm"
            )
        if not (math.isfinite(focal_length_mm) and focal_length_mm > 0):
            raise InputError(
                f"camera.focal_length_mm={focal_length_mm!r}: expected a positive focal length in mm"
            )
        f_px = focal_length_mm * 1e3 / pixel_pitch_um
        return cls(
            width_px,
            height_px,
            f_px,
            f_px,
            focal_length_mm=focal_length_mm,
            pixel_pitch_um=pixel_pitch_um,
            **kw,
        )

    @property
    def centre_px(self) -> tuple[float, float]:
        """Nominal principal point, the image centre ((W − 1)/2, (H − 1)/2)."""
        return ((self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0)
