"""Analytic Jacobian of the projection ground → pixel (docs/model.md §7) through the whole chain.

The chain ``ecef_from_det`` of :mod:`boresight.chain` is a product of
constant matrices and elementary rotations::

    ecef_from_ned · Rz(δy) Ry(δp) Rx(δr) · Rz(ψ) Ry(θ) Rx(φ) · Rz(Φy) Ry(Φp) Rx(Φr)
                  · Rx(δα) Ry(δβ) · [Rx(α′) Ry(β′) | Rz(az′) Ry(el′) Rx(ρ)] · gimbal_from_det

and each rotation angle is a sum of parameters and measurements with known
coefficients (α′ = s₁·α_raw + α₀, …).  Since ``d/da Rx(a) = Rx(a)·[e_x]×``,
the derivative of the product with respect to one angle is the product with
that factor replaced by ``R·[e]×``.  The projection centre
``S = ecef(φ, λ, h) + ecef_from_ned · R(δ) · R(ψ, θ, φ) · lever_arm`` is
differentiated the same way.  Then

    d_det = ecef_from_detᵀ (T − S),   x = X/Z,  y = Y/Z,   (x_d, y_d) = distort(x, y),
    u = c_u + f_u·x_d,                v = c_v + f_v·y_d

closes the chain rule.  The result is checked against central finite
differences of :func:`boresight.geolocate.project` in tests/test_jacobian.py.

Used by the estimator (residual Jacobians) and by noise propagation
(attitude, gimbal and position noise mapped into pixels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from boresight._jacobian_kernel import N_LEVER_FACTORS
from boresight._numba import select
from boresight.camera import distort, distort_jacobian
from boresight.chain import gimbal_from_det, intrinsics, pack_sensor
from boresight.geodesy import ecef_from_ned, geodetic2ecef
from boresight.geodesy.ellipsoid import E2, A
from boresight.parameters import PARAMETERS
from boresight.rotation import compose, rx, ry, rz
from boresight.sensor import Frames, SensorModel

__all__ = ["MEASUREMENTS", "ProjectionJacobian", "projection_jacobian"]

#: Measurement components whose noise is propagated: attitude (yaw, pitch, roll; rad), gimbal
#: (first two axes; rad), antenna position (north, east, down; m).
MEASUREMENTS = ("yaw", "pitch", "roll", "gimbal0", "gimbal1", "pos_n", "pos_e", "pos_d")

_AXES = {0: np.array([1.0, 0.0, 0.0]), 1: np.array([0.0, 1.0, 0.0]), 2: np.array([0.0, 0.0, 1.0])}
_SKEW = {
    k: np.array([[0, -e[2], e[1]], [e[2], 0, -e[0]], [-e[1], e[0], 0]], dtype=float)
    for k, e in _AXES.items()
}
_ELEM = {0: rx, 1: ry, 2: rz}


@dataclass(frozen=True)
class ProjectionJacobian:
    """Projected pixels and their derivatives.

    Attributes
    ----------
    u, v : ndarray, shape (N,)
        Predicted pixel (same as :func:`boresight.geolocate.project`).
    d_params : ndarray, shape (N, 2, P)
        ∂(u, v)/∂θ for the parameter components listed in ``names`` (internal units: px per rad,
        per m, per px, per unit of focal scale).
    names : list of (parameter name, component index)
    d_meas : ndarray, shape (N, 2, 8)
        ∂(u, v)/∂ measurement, in the order of :data:`MEASUREMENTS`.
    depth : ndarray, shape (N,)
        Z of the point in the detector frame (m); ≤ 0 means behind the camera.
    """

    u: np.ndarray
    v: np.ndarray
    d_params: np.ndarray
    names: list
    d_meas: np.ndarray
    depth: np.ndarray


def _factors(sensor: SensorModel, frames: Frames):
    """The chain as a list of (matrix, [(tag, coefficient), …], axis) — axis None for constants."""
    bias = sensor.value("attitude_bias")
    bore = sensor.value("boresight")
    mis = sensor.value("gimbal_misalignment")
    off = sensor.value("gimbal_offset")
    s0, s1 = sensor.encoder_scale
    g = frames.gimbal
    f = [(ecef_from_ned(frames.lat, frames.lon), [], None)]
    for i, axis in ((0, 2), (1, 1), (2, 0)):
        f.append((_ELEM[axis](bias[i]), [(("attitude_bias", i), 1.0)], axis))
    for i, (axis, angle) in enumerate(((2, frames.yaw), (1, frames.pitch), (0, frames.roll))):
        f.append((_ELEM[axis](angle), [(("meas", i), 1.0)], axis))
    for i, axis in ((0, 2), (1, 1), (2, 0)):
        f.append((_ELEM[axis](bore[i]), [(("boresight", i), 1.0)], axis))
    f.append((rx(mis[0]), [(("gimbal_misalignment", 0), 1.0)], 0))
    f.append((ry(mis[1]), [(("gimbal_misalignment", 1), 1.0)], 1))
    a0 = s0 * g[:, 0] + off[0]
    a1 = s1 * g[:, 1] + off[1]
    tags0 = [(("gimbal_offset", 0), 1.0), (("meas", 3), s0)]
    tags1 = [(("gimbal_offset", 1), 1.0), (("meas", 4), s1)]
    if sensor.gimbal_type == "roll-pitch":
        f += [(rx(a0), tags0, 0), (ry(a1), tags1, 1)]
    else:
        f += [(rz(a0), tags0, 2), (ry(a1), tags1, 1), (rx(g[:, 2]), [], 0)]
    f.append((gimbal_from_det(sensor), [], None))
    return f


def _position_derivatives(sensor, frames, factors, prefix, m_t, rel, lever, n):
    """∂d_det/∂(north, east, down) of the antenna: the centre moves, and so does the local level frame
    the attitude is referred to (1.6e-7 rad per metre: tiny, but exact costs nothing)."""
    e_n = np.broadcast_to(factors[0][0], (n, 3, 3))
    out = -(m_t @ e_n)
    slat, clat = np.sin(frames.lat), np.cos(frames.lat)
    slon, clon = np.sin(frames.lon), np.cos(frames.lon)
    w = np.sqrt(1.0 - E2 * slat * slat)
    m_radius = A * (1.0 - E2) / w**3 + frames.h
    n_radius = A / w + frames.h
    zero = np.zeros_like(slat * slon)
    de_dlat = np.stack(
        np.broadcast_arrays(
            np.stack(np.broadcast_arrays(-clat * clon, zero, slat * clon), -1),
            np.stack(np.broadcast_arrays(-clat * slon, zero, slat * slon), -1),
            np.stack(np.broadcast_arrays(-slat, zero, -clat), -1),
        ),
        -2,
    )
    de_dlon = np.stack(
        np.broadcast_arrays(
            np.stack(np.broadcast_arrays(slat * slon, -clon, clat * slon), -1),
            np.stack(np.broadcast_arrays(-slat * clon, -slon, -clat * clon), -1),
            np.stack(np.broadcast_arrays(zero, zero, zero), -1),
        ),
        -2,
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        per_metre = ((de_dlat, 1.0 / m_radius), (de_dlon, 1.0 / (n_radius * clat)))
    e_inv = np.swapaxes(np.broadcast_to(factors[0][0], (n, 3, 3)), -1, -2)
    rest = compose(e_inv, np.broadcast_to(prefix[-1], (n, 3, 3)))  # ned_from_det
    rest_att = compose(e_inv, np.broadcast_to(prefix[N_LEVER_FACTORS], (n, 3, 3)))  # ned_from_body′
    for j, (de, rate) in enumerate(per_metre):
        de = de * np.asarray(rate)[..., None, None]
        dm = np.broadcast_to(compose(de, rest), (n, 3, 3))
        ds = np.broadcast_to(compose(de, rest_att) @ lever, (n, 3))
        out[:, :, j] += (np.swapaxes(dm, -1, -2) @ rel[..., None])[..., 0] - (m_t @ ds[..., None])[
            ..., 0
        ]
    return out


def _projection_jacobian_kernel(
    sensor: SensorModel, frames: Frames, lat, lon, h, names, measurements: bool
) -> ProjectionJacobian:
    """The compiled path of :func:`projection_jacobian`."""
    from boresight._jacobian_kernel import N_FACTORS, jacobian_kernel

    n = max(len(frames), np.size(lat))
    col = {key: j for j, key in enumerate(names)}
    azel = sensor.gimbal_type != "roll-pitch"
    axes = np.array(
        [-1, 2, 1, 0, 2, 1, 0, 2, 1, 0, 0, 1] + ([2, 1, 0] if azel else [0, 1, -1]) + [-1],
        dtype=np.int64,
    )
    slots = [
        None,
        ("attitude_bias", 0),
        ("attitude_bias", 1),
        ("attitude_bias", 2),
        None,
        None,
        None,
        ("boresight", 0),
        ("boresight", 1),
        ("boresight", 2),
        ("gimbal_misalignment", 0),
        ("gimbal_misalignment", 1),
        ("gimbal_offset", 0),
        ("gimbal_offset", 1),
        None,
        None,
    ]
    factor_col = np.array([col.get(t, -1) if t else -1 for t in slots], dtype=np.int64)
    factor_coef = np.ones(N_FACTORS)
    col_lever = np.array([col.get(("lever_arm", i), -1) for i in range(3)], dtype=np.int64)
    f_u, f_v, c_u, c_v = intrinsics(sensor, frames)
    f_u, f_v = (
        np.ascontiguousarray(np.broadcast_to(np.atleast_1d(f), (np.size(f),)), dtype=float)
        for f in (f_u, f_v)
    )

    def rows(a, shape=(n,)):
        return np.ascontiguousarray(np.broadcast_to(a, shape), dtype=float)

    out_u, out_v, depth = np.empty(n), np.empty(n), np.empty(n)
    out_jac = np.empty((n, 2, len(names)))
    out_meas = np.empty((n, 2, len(MEASUREMENTS) if measurements else 0))
    jacobian_kernel(
        rows(frames.lat),
        rows(frames.lon),
        rows(frames.h),
        rows(frames.yaw),
        rows(frames.pitch),
        rows(frames.roll),
        rows(frames.gimbal, (n, 3)),
        rows(geodetic2ecef(lat, lon, h), (n, 3)),
        pack_sensor(sensor),
        axes,
        f_u,
        f_v,
        float(c_u),
        float(c_v),
        np.asarray(sensor.camera.distortion, dtype=float),
        factor_col,
        factor_coef,
        col.get(("principal_point", 0), -1),
        col.get(("principal_point", 1), -1),
        col.get(("focal_scale", 0), -1),
        float(sensor.value("focal_scale")[0]),
        col_lever,
        measurements,
        np.asarray(sensor.encoder_scale, dtype=float),
        out_u,
        out_v,
        out_jac,
        out_meas,
        depth,
    )
    return ProjectionJacobian(out_u, out_v, out_jac, list(names), out_meas, depth)


def projection_jacobian(
    sensor: SensorModel,
    frames: Frames,
    lat,
    lon,
    h,
    free: list[str],
    measurements: bool = True,
    engine: str = "numba",
    rates=None,
) -> ProjectionJacobian:
    """Pixels of ground points (lat, lon in rad, h in m) and their analytic derivatives.

    Parameters
    ----------
    free : list of str
        Registry names whose components get columns in ``d_params`` (in registry order of components).
    measurements : bool
        Also compute ``d_meas`` (noise propagation); the estimator needs it once, not every iteration.
    engine : {"numpy", "numba"}
        ``numba``: the fused compiled kernel of :mod:`boresight._jacobian_kernel`, tested against
        this numpy reference.
    rates : (euler_rates (N, 3), vel_ned (N, 3)) or None
        The POS trajectory's d(yaw, pitch, roll)/dt and antenna d(north, east, down)/dt at each row
        (:class:`boresight.trajectory.TrajectoryPose`): the column of ``time_offset`` is
        ∂(u, v)/∂(ψ, θ, φ)·(ψ̇, θ̇, φ̇) + ∂(u, v)/∂(n, e, d)·v.  Without them it is zero (the pose does not
        depend on the offset when there is no trajectory to evaluate).

    Notes
    -----
    For an elementary rotation factor F_k about axis e in the product M = P_k·F_k·S_k, the
    derivative of the detector-frame vector ``d = Mᵀ (T − S)`` is ``Mᵀ ((T − S) × a_k)`` with
    ``a_k = P_k·e`` the factor's axis in ECEF (F_k leaves its own axis fixed); when the factor also
    turns the lever arm (the first seven factors) the moving centre adds ``Mᵀ (L × a_k)`` with
    ``L = ecef_from_body · lever_arm``.  So one prefix product and a cross product per angle suffice.
    """
    if "time_offset" in free:
        inner = [f for f in free if f != "time_offset"]
        j = projection_jacobian(sensor, frames, lat, lon, h, inner, True, engine)
        if rates is None:
            col = np.zeros((j.u.shape[0], 2, 1))
        else:
            euler, vel = (np.asarray(a, dtype=float) for a in rates)
            col = (j.d_meas[:, :, :3] @ euler[..., None]) + (j.d_meas[:, :, 5:8] @ vel[..., None])
        d_meas = j.d_meas if measurements else np.zeros((j.u.shape[0], 2, 0))
        # time_offset is the registry's last parameter: its column comes last
        return ProjectionJacobian(
            j.u,
            j.v,
            np.concatenate([j.d_params, col], axis=2),
            j.names + [("time_offset", 0)],
            d_meas,
            j.depth,
        )
    n = max(len(frames), np.size(lat))
    names = [(p.name, i) for p in PARAMETERS if p.name in free for i in range(p.size)]
    col = {key: j for j, key in enumerate(names)}
    if select(engine) == "numba":
        return _projection_jacobian_kernel(sensor, frames, lat, lon, h, names, measurements)

    factors = _factors(sensor, frames)
    prefix = [np.eye(3)]
    for mat, _, _ in factors:
        prefix.append(compose(prefix[-1], mat))
    m_total = np.broadcast_to(prefix[-1], (n, 3, 3))
    m_t = np.swapaxes(m_total, -1, -2)

    lever = sensor.value("lever_arm")
    antenna = geodetic2ecef(frames.lat, frames.lon, frames.h)
    e_b = prefix[N_LEVER_FACTORS]  # ecef_from_body′ (E · R(δ) · R(ψ, θ, φ))
    lever_ecef = np.broadcast_to(e_b @ lever, (n, 3))
    centre = np.broadcast_to(antenna, (n, 3)) + lever_ecef
    target = np.broadcast_to(geodetic2ecef(lat, lon, h), (n, 3))
    rel = target - centre
    g = (m_t @ rel[..., None])[..., 0]

    n_p = len(names)
    dv_p = np.zeros(
        (n, 3, n_p)
    )  # d(T − S)-side vectors in ECEF, turned into the detector frame below
    dv_m = np.zeros((n, 3, len(MEASUREMENTS)))
    arm = rel + lever_ecef
    for k, (mat, tags, axis) in enumerate(factors):
        if axis is None:
            continue
        wanted = [(t, c) for t, c in tags if (t[0] == "meas" and measurements) or t in col]
        if not wanted:
            continue
        a_k = np.broadcast_to(prefix[k][..., :, axis], (n, 3))
        vec = np.cross(arm if k < N_LEVER_FACTORS else rel, a_k)
        for (kind, i), coef in wanted:
            if kind == "meas":
                dv_m[:, :, i] += coef * vec
            else:
                dv_p[:, :, col[(kind, i)]] += coef * vec
    dg_p = m_t @ dv_p
    if "lever_arm" in free:
        dg_l = -(m_t @ np.broadcast_to(e_b, (n, 3, 3)))
        for i in range(3):
            dg_p[:, :, col[("lever_arm", i)]] = dg_l[:, :, i]
    dg_m = m_t @ dv_m
    if measurements:
        dg_m[:, :, 5:8] = _position_derivatives(sensor, frames, factors, prefix, m_t, rel, lever, n)

    # projection and distortion
    f_u, f_v, c_u, c_v = intrinsics(sensor, frames)
    z = g[:, 2]
    x = g[:, 0] / z
    y = g[:, 1] / z
    dist = sensor.camera.distortion
    xd, yd = distort(x, y, dist)
    jxx, jxy, jyx, jyy = distort_jacobian(x, y, dist)
    u = c_u + f_u * xd
    v = c_v + f_v * yd

    def to_pixels(dg):
        dx = (dg[:, 0] - x[:, None] * dg[:, 2]) / z[:, None]
        dy = (dg[:, 1] - y[:, None] * dg[:, 2]) / z[:, None]
        du = np.asarray(f_u).reshape(-1, 1) * (jxx[:, None] * dx + jxy[:, None] * dy)
        dv = np.asarray(f_v).reshape(-1, 1) * (jyx[:, None] * dx + jyy[:, None] * dy)
        return np.stack([du, dv], axis=1)

    d_params = to_pixels(dg_p)
    d_meas = to_pixels(dg_m) if measurements else np.zeros((n, 2, 0))
    if ("principal_point", 0) in col:
        d_params[:, 0, col[("principal_point", 0)]] += 1.0
        d_params[:, 1, col[("principal_point", 1)]] += 1.0
    if ("focal_scale", 0) in col:
        scale = 1.0 + sensor.value("focal_scale")[0]
        d_params[:, 0, col[("focal_scale", 0)]] += f_u / scale * xd
        d_params[:, 1, col[("focal_scale", 0)]] += f_v / scale * yd
    return ProjectionJacobian(u, v, d_params, names, d_meas, z)
