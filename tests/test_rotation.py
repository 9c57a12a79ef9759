"""Rotation conventions (docs/model.md §1): active, right-handed, ypr = Rz·Ry·Rx."""

from __future__ import annotations

import numpy as np
import pytest

from boresight.rotation import mount_matrix, rx, ry, rz, skew, ypr, ypr_from_matrix

TOL = 1e-15


@pytest.mark.parametrize(
    "rot, v, expected",
    [
        (rx, [0, 1, 0], [0, 0, 1]),  # +90° about X takes Y to Z
        (ry, [0, 0, 1], [1, 0, 0]),  # +90° about Y takes Z to X
        (rz, [1, 0, 0], [0, 1, 0]),  # +90° about Z takes X to Y
    ],
)
def test_elementary_quarter_turns(rot, v, expected):
    assert np.abs(rot(np.pi / 2) @ v - expected).max() < TOL * 10


def test_ypr_is_rz_ry_rx(rng):
    a = rng.uniform(-np.pi, np.pi, (1000, 3))
    lhs = ypr(a[:, 0], a[:, 1], a[:, 2])
    rhs = rz(a[:, 0]) @ ry(a[:, 1]) @ rx(a[:, 2])
    assert np.abs(lhs - rhs).max() < 1e-15 * 4


def test_ypr_matches_scipy_intrinsic_zyx(rng):
    rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    a = rng.uniform(-np.pi, np.pi, (1000, 3))
    a[:, 1] /= 2
    ref = rotation.from_euler("ZYX", a).as_matrix()
    assert np.abs(ypr(a[:, 0], a[:, 1], a[:, 2]) - ref).max() < 1e-15 * 4


def test_heading_pins():
    # yaw 90°: body X (nose) points east in NED; pitch +: nose up (−down); roll +: right wing down
    assert np.abs(ypr(np.pi / 2, 0, 0) @ [1, 0, 0] - [0, 1, 0]).max() < TOL * 2
    assert (
        np.abs(
            ypr(0, np.radians(10), 0) @ [1, 0, 0]
            - [np.cos(np.radians(10)), 0, -np.sin(np.radians(10))]
        ).max()
        < TOL * 2
    )
    assert (
        np.abs(
            ypr(0, 0, np.radians(10)) @ [0, 1, 0]
            - [0, np.cos(np.radians(10)), np.sin(np.radians(10))]
        ).max()
        < TOL * 2
    )


def test_ypr_from_matrix_roundtrip(rng):
    a = rng.uniform(-np.pi, np.pi, (10000, 3))
    a[:, 1] = rng.uniform(-np.pi / 2 + 1e-6, np.pi / 2 - 1e-6, 10000)
    back = np.stack(ypr_from_matrix(ypr(*a.T)), axis=-1)
    assert np.abs(back - a).max() < 1e-9


def test_skew_is_cross(rng):
    a, b = rng.normal(size=(2, 100, 3))
    assert np.abs((skew(a) @ b[..., None])[..., 0] - np.cross(a, b)).max() < 1e-14


def test_mount_matrix_pins():
    assert np.array_equal(mount_matrix(0, "none"), np.eye(3))
    # 90°: the detector's +u axis shows as image down (+Y_S)
    assert np.array_equal(mount_matrix(90, "none") @ [1, 0, 0], [0, 1, 0])
    assert np.array_equal(mount_matrix(0, "x") @ [1, 0, 0], [-1, 0, 0])
    assert np.array_equal(mount_matrix(180, "y") @ [0, 1, 0], [0, 1, 0])
    for r in (0, 90, 180, 270):
        for m in ("none", "x", "y"):
            mat = mount_matrix(r, m)
            assert np.array_equal(mat.T @ mat, np.eye(3))
            assert mat[2, 2] == 1.0
