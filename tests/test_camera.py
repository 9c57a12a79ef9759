"""Brown–Conrady distortion: inverse to 1e-4 px (docs/model.md §3), Jacobian vs finite differences."""

from __future__ import annotations

import numpy as np

from boresight.camera import distort, distort_jacobian, undistort

DIST = (-0.12, 0.03, -0.004, 3e-4, -2e-4)
F_PX = 3000.0
TOL_PX = 1e-4


def test_undistort_roundtrip(rng):
    # the whole image of a 4000 × 3000 detector at f = 3000 px (normalised radius up to 0.83)
    x = rng.uniform(-2000, 2000, 100_000) / F_PX
    y = rng.uniform(-1500, 1500, 100_000) / F_PX
    xd, yd = distort(x, y, DIST)
    xu, yu, ok = undistort(xd, yd, DIST, F_PX)
    assert ok.all()
    assert (np.hypot(xu - x, yu - y) * F_PX).max() < TOL_PX / 100


def test_no_distortion_is_identity(rng):
    x = rng.uniform(-1, 1, 10)
    xu, yu, ok = undistort(x, -x, (0.0,) * 5, F_PX)
    assert np.array_equal(xu, x) and np.array_equal(yu, -x) and ok.all()


def test_distortion_jacobian_matches_finite_differences(rng):
    x, y = rng.uniform(-0.6, 0.6, (2, 1000))
    jxx, jxy, jyx, jyy = distort_jacobian(x, y, DIST)
    eps = 1e-7
    fx1, fy1 = distort(x + eps, y, DIST)
    fx0, fy0 = distort(x - eps, y, DIST)
    assert np.abs((fx1 - fx0) / (2 * eps) - jxx).max() < 1e-7
    assert np.abs((fy1 - fy0) / (2 * eps) - jyx).max() < 1e-7
    fx1, fy1 = distort(x, y + eps, DIST)
    fx0, fy0 = distort(x, y - eps, DIST)
    assert np.abs((fx1 - fx0) / (2 * eps) - jxy).max() < 1e-7
    assert np.abs((fy1 - fy0) / (2 * eps) - jyy).max() < 1e-7


def test_opencv_convention_pin():
    # a pure k1 barrel moves (0.5, 0) to 0.5·(1 + k1·0.25); p1 adds p1·(r² + 2y²) to y
    xd, yd = distort(np.array([0.5]), np.array([0.0]), (-0.1, 0, 0, 0, 0))
    assert abs(xd[0] - 0.5 * (1 - 0.025)) < 1e-16 and yd[0] == 0
    xd, yd = distort(np.array([0.0]), np.array([0.5]), (0, 0, 0, 1e-3, 0))
    assert abs(yd[0] - (0.5 + 1e-3 * (0.25 + 0.5))) < 1e-16
