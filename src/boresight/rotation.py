"""Elementary rotations and the yaw-pitch-roll convention — the only place Euler angles live.

All rotations are *active* and right-handed (docs/model.md §1):

- ``rx(a) = [[1, 0, 0], [0, c, −s], [0, s, c]]``
- ``ry(a) = [[c, 0, s], [0, 1, 0], [−s, 0, c]]``
- ``rz(a) = [[c, −s, 0], [s, c, 0], [0, 0, 1]]``
- ``ypr(y, p, r) = rz(y) @ ry(p) @ rx(r)``

Angles are radians; every function broadcasts and returns ``(..., 3, 3)``.
"""

from __future__ import annotations

import numpy as np

from boresight._formulas import ypr_entries
from boresight._numba import MATMUL_MIN_ROWS, nb, parallel_kernel, select

__all__ = ["rx", "ry", "rz", "ypr", "ypr_from_matrix", "skew", "mount_matrix", "compose"]


@parallel_kernel(rows="out")
def _matmul33(a, b, out):
    # a: (Na, 3, 3), b: (Nb, 3, 3), Na and Nb each 1 or N
    n = out.shape[0]
    sa = 0 if a.shape[0] == 1 else 1
    sb = 0 if b.shape[0] == 1 else 1
    for k in nb.prange(n):
        ka = k * sa
        kb = k * sb
        for i in range(3):
            for j in range(3):
                out[k, i, j] = (
                    a[ka, i, 0] * b[kb, 0, j]
                    + a[ka, i, 1] * b[kb, 1, j]
                    + a[ka, i, 2] * b[kb, 2, j]
                )


def compose(*mats):
    """Matrix product of stacks of 3 × 3 rotations, ``mats[0] @ mats[1] @ …``, broadcasting.

    Each argument is (3, 3), (1, 3, 3) or (N, 3, 3).  Equal to ``functools.reduce(np.matmul, mats)``
    (to rounding); large stacks go through a compiled loop (docs/performance.md).
    """
    out = np.asarray(mats[0], dtype=float)
    for m in mats[1:]:
        m = np.asarray(m, dtype=float)
        n = max(out.reshape(-1, 3, 3).shape[0], m.reshape(-1, 3, 3).shape[0])
        if select("numba", n, min_rows=MATMUL_MIN_ROWS) == "numpy" or out.ndim > 3 or m.ndim > 3:
            out = out @ m
            continue
        res = np.empty((n, 3, 3))
        _matmul33(
            np.ascontiguousarray(out.reshape(-1, 3, 3)),
            np.ascontiguousarray(m.reshape(-1, 3, 3)),
            res,
        )
        out = res
    return out


def _elementary(angle, i: int, j: int, sign: float):
    a = np.asarray(angle, dtype=float)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    k = 3 - i - j
    m[..., k, k] = 1.0
    m[..., i, i] = c
    m[..., j, j] = c
    m[..., i, j] = -sign * s
    m[..., j, i] = sign * s
    return m


def rx(a):
    """Rotation by *a* (rad) about X.

    >>> np.round(rx(np.pi / 2) @ [0.0, 1.0, 0.0], 12).tolist()
    [0.0, 0.0, 1.0]
    """
    return _elementary(a, 1, 2, 1.0)


def ry(a):
    """Rotation by *a* (rad) about Y.

    >>> np.round(ry(np.pi / 2) @ [0.0, 0.0, 1.0], 12).tolist()
    [1.0, 0.0, 0.0]
    """
    return _elementary(a, 0, 2, -1.0)


def rz(a):
    """Rotation by *a* (rad) about Z.

    >>> np.round(rz(np.pi / 2) @ [1.0, 0.0, 0.0], 12).tolist()
    [0.0, 1.0, 0.0]
    """
    return _elementary(a, 0, 1, 1.0)


def ypr(yaw, pitch, roll):
    """``rz(yaw) @ ry(pitch) @ rx(roll)`` — e.g. ``ned_from_body`` from heading, pitch, roll.

    Built element-wise (no matrix products), so a stack of a million
    attitudes costs one pass.

    >>> np.round(ypr(np.pi / 2, 0.0, 0.0) @ [1.0, 0.0, 0.0], 12).tolist()   # nose east
    [0.0, 1.0, 0.0]
    """
    y = np.asarray(yaw, dtype=float)
    p = np.asarray(pitch, dtype=float)
    r = np.asarray(roll, dtype=float)
    cy, sy, cp, sp, cr, sr = np.broadcast_arrays(
        np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    )
    m = np.empty(cy.shape + (3, 3))
    for k, value in enumerate(ypr_entries(cy, sy, cp, sp, cr, sr)):
        m[..., k // 3, k % 3] = value
    return m


def ypr_from_matrix(m):
    """Inverse of :func:`ypr`: (yaw, pitch, roll) in rad, pitch in [−π/2, π/2].

    At gimbal lock (|pitch| = π/2) roll is set to 0 and yaw takes the whole
    rotation about the vertical.
    """
    m = np.asarray(m, dtype=float)
    pitch = np.arcsin(np.clip(-m[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    roll = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    lock = np.hypot(m[..., 0, 0], m[..., 1, 0]) < 1e-12
    if np.any(lock):
        yaw = np.where(lock, np.arctan2(-m[..., 0, 1], m[..., 1, 1]), yaw)
        roll = np.where(lock, 0.0, roll)
    return yaw, pitch, roll


def skew(v):
    """Cross-product matrix ``[v]×`` with ``skew(a) @ b == cross(a, b)``; shape (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], axis=-1),
            np.stack([v[..., 2], z, -v[..., 0]], axis=-1),
            np.stack([-v[..., 1], v[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


def mount_matrix(rotation_deg: int, mirror: str):
    """Detector mount ``cam_from_det`` (docs/model.md §2): a quarter-turn about Z_S, then an optional mirror.

    Parameters
    ----------
    rotation_deg : {0, 90, 180, 270}
        Rotation of the detector's axes about the LOS (Z_S), degrees.
    mirror : {"none", "x", "y"}
        Flip the detector's x (u) or y (v) axis first — an image seen through a mirror.

    Returns
    -------
    ndarray, shape (3, 3)
        Exact integer matrix: ``d_cam = cam_from_det @ d_det``.
    """
    quarter = {0: 0, 90: 1, 180: 2, 270: 3}[int(rotation_deg)]
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][quarter]
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=float)
    flip = {"none": np.eye(3), "x": np.diag([-1.0, 1.0, 1.0]), "y": np.diag([1.0, -1.0, 1.0])}[
        mirror
    ]
    return rot @ flip
