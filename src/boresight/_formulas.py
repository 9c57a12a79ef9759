"""Each formula once: arithmetic-only functions shared by the numpy code and the kernels.

Plain arithmetic on their arguments, so the same function runs elementwise on numpy arrays (the reference
path calls it directly) and on scalars inside compiled kernels (``boresight._formulas_nb`` wraps each with
``numba.njit(inline="always")``).  The tolerances both engines stop at live here too.  GeographicLib's
``geomath.py`` plays the same part in that library.
"""

from __future__ import annotations

import numpy as np

from boresight.geodesy.ellipsoid import E2, EP2, ONE_MINUS_E2, A, B

__all__ = [
    "UNDISTORT_TOL_PX",
    "UNDISTORT_MAX_ITER",
    "HEIGHT_TOL_M",
    "brown_conrady",
    "brown_conrady_jacobian",
    "ypr_entries",
    "ecef_from_ned_entries",
    "ecef_xyz",
    "prime_vertical_radius",
    "bowring_step",
    "geodetic_height",
    "quadratic_roots",
]

#: distortion inverted (Newton) until the pixel residual is below this (docs/model.md §3 asks for 1e-4 px)
UNDISTORT_TOL_PX = 1e-6
UNDISTORT_MAX_ITER = 30
#: a point on the constant-height surface is within this of the height (docs/model.md §6: 0.1 mm)
HEIGHT_TOL_M = 1e-4


def brown_conrady(x, y, k1, k2, k3, p1, p2):
    """Brown–Conrady (OpenCV) distortion of normalised coordinates (docs/model.md §3).

    Returns (x_d, y_d, r², radial factor) — the last two for :func:`brown_conrady_jacobian`.

    >>> brown_conrady(0.1, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0)[:2]
    (0.0999, 0.0)
    """
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd, r2, radial


def brown_conrady_jacobian(x, y, r2, radial, k1, k2, k3, p1, p2):
    """∂(x_d, y_d)/∂(x, y) of :func:`brown_conrady`: (j_xx, j_xy, j_yy); j_yx = j_xy."""
    dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    jxx = radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x
    jxy = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y
    jyy = radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x
    return jxx, jxy, jyy


def ypr_entries(cy, sy, cp, sp, cr, sr):
    """The nine entries (row by row) of ``rz(yaw) @ ry(pitch) @ rx(roll)`` from the angles' cosines and sines."""
    return (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )


def ecef_from_ned_entries(sl, cl, so, co):
    """The nine entries (row by row) of ``ecef_from_ned`` at latitude (sin, cos) *sl, cl* and longitude
    *so, co* (docs/model.md §1): columns north, east, down in ECEF."""
    return (-sl * co, -so, -cl * co, -sl * so, co, -cl * so, cl, 0.0, -sl)


def ecef_xyz(nn, sl, cl, so, co, h):
    """Geodetic → ECEF given the prime-vertical radius *nn* = a / sqrt(1 − e² sin²φ) (docs/model.md §1)."""
    rxy = (nn + h) * cl
    return rxy * co, rxy * so, (nn * ONE_MINUS_E2 + h) * sl


def prime_vertical_radius(sl):
    """N(φ) = a / sqrt(1 − e² sin²φ) from sin φ (docs/model.md §1).  ``np.sqrt`` is IEEE-exact on arrays and, in
    numba, the same instruction as ``math.sqrt``: the engines agree bit for bit."""
    return A / np.sqrt(1.0 - E2 * sl * sl)


def bowring_step(z, p, sb, cb):
    """One Bowring update of the geodetic latitude from the parametric one (sin β, cos β) of a point at
    distance *p* from the axis and height *z*: (numerator, denominator) of tan φ (docs/model.md §1)."""
    return z + EP2 * B * sb * sb * sb, p - E2 * A * cb * cb * cb


def geodetic_height(p, z, sphi, cphi):
    """Height above the ellipsoid of a point (p, z) at geodetic latitude (sin φ, cos φ)."""
    return p * cphi + z * sphi - A * np.sqrt(1.0 - E2 * sphi * sphi)


def quadratic_roots(qa, qb, qc):
    """(discriminant, t1, t2) of qa·t² + 2·qb·t + qc = 0 in the cancellation-free form (the ray ∩ scaled
    ellipsoid of docs/model.md §6.1); the roots are meaningless where the discriminant is negative."""
    disc = qb * qb - qa * qc
    q = -(qb + np.copysign(np.sqrt(disc), qb))
    return disc, q / qa, qc / q
