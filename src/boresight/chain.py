"""The rotation chain of docs/model.md §5 — its one implementation.

For one row (POS antenna at geodetic (φ_A, λ_A, h_A), attitude (ψ, θ, φ),
gimbal angles) and one pixel (u, v)::

    ned_from_body′   = R(δy, δp, δr) · R(ψ, θ, φ)              attitude bias acts in NED
    body_from_housing = R(Φy, Φp, Φr)                          boresight
    housing_from_gimbal′ = Rx(δα) · Ry(δβ) · housing_from_gimbal(α + α₀, β + β₀)
    ecef_from_det = ecef_from_ned · ned_from_body′ · body_from_housing
                    · housing_from_gimbal′ · gimbal_from_cam · cam_from_det
    centre_ecef = geodetic2ecef(φ_A, λ_A, h_A) + ecef_from_ned · ned_from_body′ · lever_arm_body
    los_ecef    = unit(ecef_from_det · d_det)

(paper eqs. 6–10 in one line).  locate, project, calibrate, uncertainty and
simulation all go through the functions here.  Everything is vectorised:
rows broadcast (a single pose against a million pixels is one row).
"""

from __future__ import annotations

import numpy as np

from boresight import status as st
from boresight._numba import CHAIN_MIN_ROWS, read_only, select
from boresight.camera import distort, undistort
from boresight.geodesy import ecef_from_ned, geodetic2ecef
from boresight.rotation import compose, mount_matrix, rx, ry, rz, ypr
from boresight.sensor import Frames, SensorModel

__all__ = [
    "GIMBAL_FROM_CAM_AZEL",
    "housing_from_gimbal",
    "ned_from_body",
    "gimbal_from_det",
    "ecef_from_det",
    "projection_centre_ecef",
    "intrinsics",
    "pixel2det",
    "det2pixel",
    "row_status",
    "pixel2ray",
    "kernel_inputs",
]

#: gimbal_from_cam for az-el and absolute (docs/model.md §2): image right → Y_G,
#: image down → Z_G, LOS → X_G.
GIMBAL_FROM_CAM_AZEL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _gimbal_angles(sensor: SensorModel, gimbal: np.ndarray) -> np.ndarray:
    """Raw encoder angles → LOS rotation angles: angle = scale·raw + offset (docs/model.md §2)."""
    offset = sensor.value("gimbal_offset")
    g = np.array(gimbal, dtype=float, copy=True)
    g[:, 0] = sensor.encoder_scale[0] * g[:, 0] + offset[0]
    g[:, 1] = sensor.encoder_scale[1] * g[:, 1] + offset[1]
    return g


def housing_from_gimbal(sensor: SensorModel, gimbal: np.ndarray) -> np.ndarray:
    """``housing_from_gimbal′`` including gimbal misalignment and encoder map, shape (N, 3, 3)."""
    g = _gimbal_angles(sensor, gimbal)
    misalignment = sensor_constant(sensor, "misalignment", _misalignment)
    if sensor.gimbal_type == "roll-pitch":
        return compose(misalignment, rx(g[:, 0]), ry(g[:, 1]))
    # az-el, and absolute (whose gimbal angles are zero)
    return compose(misalignment, rz(g[:, 0]), ry(g[:, 1]), rx(g[:, 2]))


def _misalignment(sensor: SensorModel) -> np.ndarray:
    d_alpha, d_beta = sensor.value("gimbal_misalignment")
    return rx(d_alpha) @ ry(d_beta)


def gimbal_from_det(sensor: SensorModel) -> np.ndarray:
    """``gimbal_from_cam · cam_from_det``: constant per sensor, shape (3, 3)."""
    return sensor_constant(sensor, "gimbal_from_det", _gimbal_from_det)


def _gimbal_from_det(sensor: SensorModel) -> np.ndarray:
    cam_from_det = mount_matrix(sensor.camera.mount_rotation_deg, sensor.camera.mount_mirror)
    if sensor.gimbal_type == "roll-pitch":
        return cam_from_det
    return GIMBAL_FROM_CAM_AZEL @ cam_from_det


def ned_from_body(sensor: SensorModel, yaw, pitch, roll) -> np.ndarray:
    """``ned_from_body′ = R(δ) · R(ψ, θ, φ)``, shape (N, 3, 3)."""
    bias = sensor_constant(sensor, "bias", lambda s: ypr(*s.value("attitude_bias")))
    return compose(bias, ypr(yaw, pitch, roll))


def ecef_from_det(sensor: SensorModel, frames: Frames) -> np.ndarray:
    """``ecef_from_det`` (the detector mount included), shape (N, 3, 3)."""
    body_from_housing = sensor_constant(sensor, "boresight", lambda s: ypr(*s.value("boresight")))
    return compose(
        ecef_from_ned(frames.lat, frames.lon),
        ned_from_body(sensor, frames.yaw, frames.pitch, frames.roll),
        body_from_housing,
        housing_from_gimbal(sensor, frames.gimbal),
        gimbal_from_det(sensor),
    )


def pose_size(frames: Frames) -> int:
    """Number of distinct poses: 1 when a single pose serves every pixel, else N."""
    sizes = [np.size(getattr(frames, k)) for k in ("lat", "lon", "h", "yaw", "pitch", "roll")]
    return max(sizes + [frames.gimbal.shape[0]])


def ecef_from_det_and_centre(sensor: SensorModel, frames: Frames, rows_first: bool = False):
    """(``ecef_from_det`` (K, 3, 3), projection centre (K, 3)), K = :func:`pose_size`; with *rows_first* the
    same as (9, K) (row-major entries down the rows) and (3, K), the layout the vectorised kernels read.

    Large stacks go through the compiled per-row chain
    (:mod:`boresight._chain_kernel`); small ones (and rows with an angle beyond the compiled sine's range)
    through numpy.  Both are the same formulas, tested equal to 1e-15.
    """
    k = pose_size(frames)
    if select("numba", k, min_rows=CHAIN_MIN_ROWS) == "numpy":
        rot, centre = ecef_from_det(sensor, frames), projection_centre_ecef(sensor, frames)
        if not rows_first:
            return rot, centre
        rot = np.broadcast_to(rot.reshape(-1, 3, 3), (k, 3, 3)).reshape(k, 9)
        return np.ascontiguousarray(rot.T), np.ascontiguousarray(
            np.broadcast_to(centre.reshape(-1, 3), (k, 3)).T
        )
    from boresight._chain_kernel import chain_kernel, rows_first_to_stacks

    def rows(a):
        return np.ascontiguousarray(np.broadcast_to(a, (k,)), dtype=float)

    gim = np.broadcast_to(frames.gimbal, (k, 3))
    r = np.empty((9, k))
    c = np.empty((3, k))
    far = np.empty(k, dtype=np.bool_)
    chain_kernel(
        rows(frames.lat),
        rows(frames.lon),
        rows(frames.h),
        rows(frames.yaw),
        rows(frames.pitch),
        rows(frames.roll),
        rows(gim[:, 0]),
        rows(gim[:, 1]),
        rows(gim[:, 2]),
        pack_sensor(sensor),
        r,
        c,
        far,
    )
    far = np.flatnonzero(far)
    if far.size:  # angles beyond the compiled sine's range (≥ 8e5 rad): numpy's
        sub = frames.take(far)
        r[:, far] = ecef_from_det(sensor, sub).reshape(-1, 9).T
        c[:, far] = projection_centre_ecef(sensor, sub).reshape(-1, 3).T
    if rows_first:
        return r, c
    rot = np.empty((k, 3, 3))
    centre = np.empty((k, 3))
    rows_first_to_stacks(r, c, rot, centre)
    return rot, centre


#: the latest sensors' constants: id → (weak reference to the sensor, {key: constant})
_KEPT: dict = {}


def sensor_constant(sensor: SensorModel, key: str, make):
    """``make(sensor)``, computed once per sensor model and kept while it lives: a sensor model is immutable
    (its values are read-only arrays), and a live packet or a clicked pixel locates with the same sensor many
    times.  *key* names the constant; what is kept is shared: read it, never write to it (it stays writable, so
    that a compiled kernel given it sees the types it always saw)."""
    import weakref

    hit = _KEPT.get(id(sensor))
    if hit is None or hit[0]() is not sensor:
        # a calibration makes a sensor an iteration: the dead and the oldest go first
        if len(_KEPT) >= 64:
            for k in [k for k, (ref, _) in _KEPT.items() if ref() is None]:
                del _KEPT[k]
            while len(_KEPT) >= 64:
                del _KEPT[next(iter(_KEPT))]
        _KEPT.pop(id(sensor), None)
        hit = _KEPT[id(sensor)] = (weakref.ref(sensor), {})
    kept = hit[1]
    if key not in kept:
        kept[key] = make(sensor)
    return kept[key]


def pack_sensor(sensor: SensorModel) -> np.ndarray:
    """Every constant of the rotation chain in one float64 array at the named indices ``P_*`` of
    :mod:`boresight._chain_kernel` — the one input the compiled chain and Jacobian kernels share, computed once
    per sensor (:func:`sensor_constant`; the kernels only read it)."""
    return sensor_constant(sensor, "packed", _pack_sensor)


def _pack_sensor(sensor: SensorModel) -> np.ndarray:
    from boresight._chain_kernel import (
        P_AZEL,
        P_BIAS,
        P_BORESIGHT,
        P_FACTORS,
        P_GIMBAL_FROM_DET,
        P_LEVER,
        P_MISALIGNMENT,
        P_OFFSET0,
        P_OFFSET1,
        P_SCALE0,
        P_SCALE1,
        P_SIZE,
    )

    out = np.zeros(P_SIZE)
    offset = sensor.value("gimbal_offset")
    out[P_SCALE0], out[P_SCALE1] = sensor.encoder_scale
    out[P_OFFSET0], out[P_OFFSET1] = offset[0], offset[1]
    out[P_AZEL] = float(sensor.gimbal_type != "roll-pitch")
    out[P_LEVER : P_LEVER + 3] = sensor.value("lever_arm")
    out[P_GIMBAL_FROM_DET : P_GIMBAL_FROM_DET + 9] = gimbal_from_det(sensor).ravel()
    bias, bore, (d_alpha, d_beta) = (
        sensor.value(k) for k in ("attitude_bias", "boresight", "gimbal_misalignment")
    )
    out[P_BIAS : P_BIAS + 9] = ypr(*bias).ravel()
    out[P_BORESIGHT : P_BORESIGHT + 9] = ypr(*bore).ravel()
    out[P_MISALIGNMENT : P_MISALIGNMENT + 9] = (rx(d_alpha) @ ry(d_beta)).ravel()
    factors = [rz(bias[0]), ry(bias[1]), rx(bias[2]), rz(bore[0]), ry(bore[1]), rx(bore[2])]
    factors += [rx(d_alpha), ry(d_beta)]
    out[P_FACTORS : P_FACTORS + 72] = np.stack(factors).ravel()
    return out


def projection_centre_ecef(sensor: SensorModel, frames: Frames) -> np.ndarray:
    """Projection centre S in ECEF (antenna position + rotated lever arm), shape (N, 3)."""
    antenna = geodetic2ecef(frames.lat, frames.lon, frames.h)
    lever = sensor.value("lever_arm")
    if not np.any(lever):
        return antenna
    ecef_from_body = compose(
        ecef_from_ned(frames.lat, frames.lon),
        ned_from_body(sensor, frames.yaw, frames.pitch, frames.roll),
    )
    return antenna + ecef_from_body @ lever


def intrinsics(sensor: SensorModel, frames: Frames):
    """Per-row (f_u, f_v, c_u, c_v) in pixels, zoom and focal scale applied (docs/model.md §3–4)."""
    cam = sensor.camera
    scale = 1.0 + sensor.value("focal_scale")[0]
    f_u = (
        np.full(1, cam.f_u_px)
        if frames.f_u is None
        else np.where(np.isnan(frames.f_u), cam.f_u_px, frames.f_u)
    )
    if frames.f_v is not None:
        f_v = np.where(np.isnan(frames.f_v), f_u * (cam.f_v_px / cam.f_u_px), frames.f_v)
    else:
        f_v = f_u * (cam.f_v_px / cam.f_u_px)
    dc = sensor.value("principal_point")
    c_u = cam.centre_px[0] + dc[0]
    c_v = cam.centre_px[1] + dc[1]
    return f_u * scale, f_v * scale, c_u, c_v


def pixel2det(sensor: SensorModel, frames: Frames, u=None, v=None):
    """Pixel → ray in the detector frame ``[x, y, 1]`` (undistorted), shape (N, 3).

    Returns
    -------
    d_det : ndarray, shape (N, 3)
    converged : ndarray of bool
        False where the distortion could not be inverted to 1e-6 px.
    """
    u = frames.u if u is None else u
    v = frames.v if v is None else v
    f_u, f_v, c_u, c_v = intrinsics(sensor, frames)
    xd = (u - c_u) / f_u
    yd = (v - c_v) / f_v
    x, y, converged = undistort(xd, yd, sensor.camera.distortion, np.minimum(f_u, f_v))
    x, y = np.broadcast_arrays(x, y)
    return np.stack([x, y, np.ones_like(x)], axis=-1), converged


def det2pixel(sensor: SensorModel, frames: Frames, d_det):
    """Ray in the detector frame → pixel (u, v); distortion applied (docs/model.md §7).

    Returns
    -------
    u, v : ndarray
        NaN where the ray points away from the scene (z ≤ 0).
    in_front : ndarray of bool
        z > 0.
    """
    f_u, f_v, c_u, c_v = intrinsics(sensor, frames)
    z = d_det[..., 2]
    in_front = z > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(in_front, d_det[..., 0] / z, np.nan)
        y = np.where(in_front, d_det[..., 1] / z, np.nan)
    xd, yd = distort(x, y, sensor.camera.distortion)
    return c_u + f_u * xd, c_v + f_v * yd, in_front


# Ranges beyond which a row is invalid input (radians, metres).
_H_RANGE_M = (-1.2e4, 1.0e7)


def row_status(frames: Frames, check_pixels: bool = True) -> np.ndarray:
    """``ok`` or ``invalid_input`` per row: NaN, ±inf, |lat| > 90°, height outside −12 km…10 000 km,
    |pitch| > 90°, or a non-positive per-row focal length.

    With ``check_pixels=False`` u and v are not looked at and the result has the
    length of the pose arrays (1 when one pose serves every pixel); the
    compiled kernels check the pixels themselves.
    """
    names = ("lat", "lon", "h", "yaw", "pitch", "roll") + (("u", "v") if check_pixels else ())
    sizes = [np.size(getattr(frames, k)) for k in names] + [frames.gimbal.shape[0]]
    for k in ("f_u", "f_v"):
        if getattr(frames, k) is not None:
            sizes.append(np.size(getattr(frames, k)))
    n = max(sizes)
    if (
        n >= CHAIN_MIN_ROWS
    ):  # the same tests in one compiled pass (equal by construction: comparisons only)
        from boresight._chain_kernel import pose_status_kernel

        def flat(a):
            return np.ascontiguousarray(np.ravel(a), dtype=float)

        none = np.zeros(0)
        out = np.empty(n, dtype=np.int8)
        pose_status_kernel(
            *(flat(getattr(frames, k)) for k in ("lat", "lon", "h", "yaw", "pitch", "roll")),
            np.ascontiguousarray(np.reshape(frames.gimbal, (-1, 3)), dtype=float),
            *((flat(frames.u), flat(frames.v)) if check_pixels else (none, none)),
            *(
                none if getattr(frames, k) is None else flat(getattr(frames, k))
                for k in ("f_u", "f_v")
            ),
            _H_RANGE_M[0],
            _H_RANGE_M[1],
            out,
        )
        return out
    bad = np.zeros(n, dtype=bool)
    for name in names:
        bad |= ~np.isfinite(getattr(frames, name))
    bad |= ~np.all(np.isfinite(frames.gimbal), axis=-1)
    with np.errstate(invalid="ignore"):
        bad |= np.abs(frames.lat) > np.pi / 2
        bad |= np.abs(frames.pitch) > np.pi / 2
        bad |= (frames.h < _H_RANGE_M[0]) | (frames.h > _H_RANGE_M[1])
        for name in ("f_u", "f_v"):
            f = getattr(frames, name)
            if f is not None:
                bad |= ~(np.isnan(f) | (f > 0))
    return np.where(bad, st.INVALID_INPUT, st.OK).astype(np.int8)


def kernel_inputs(sensor: SensorModel, frames: Frames, rows_first: bool = False):
    """The arguments of the compiled pixel kernels (:mod:`boresight._pixel_kernel`, :mod:`boresight._geolocate_kernel`):
    (ecef_from_det (K, 3, 3), centre (K, 3), u (N,), v (N,), f_u, f_v (1 or N), c_u, c_v, distortion (5,),
    pose status (K,)), K = 1 when one pose serves every pixel, else N; with *rows_first* the poses as (9, K) and
    (3, K) (:func:`ecef_from_det_and_centre`)."""
    n = len(frames)
    status = row_status(frames, check_pixels=False)  # pose-sized; the kernels check u, v
    rot, centre = ecef_from_det_and_centre(sensor, frames, rows_first)
    if rows_first:
        k = max(rot.shape[1], status.shape[0])  # per-row zoom with one pose: K = N
        rot = np.ascontiguousarray(np.broadcast_to(rot, (9, k)))
        centre = np.ascontiguousarray(np.broadcast_to(centre, (3, k)))
    else:
        k = max(rot.reshape(-1, 3, 3).shape[0], status.shape[0])
        rot = np.ascontiguousarray(np.broadcast_to(rot.reshape(-1, 3, 3), (k, 3, 3)))
        centre = np.ascontiguousarray(np.broadcast_to(centre.reshape(-1, 3), (k, 3)))
    status = np.ascontiguousarray(np.broadcast_to(status, (k,)), dtype=np.int8)
    f_u, f_v, c_u, c_v = intrinsics(sensor, frames)
    f_u, f_v = (
        np.ascontiguousarray(f, dtype=float)
        for f in np.broadcast_arrays(np.atleast_1d(f_u), np.atleast_1d(f_v))
    )
    u = np.ascontiguousarray(np.broadcast_to(frames.u, (n,)), dtype=float)
    v = np.ascontiguousarray(np.broadcast_to(frames.v, (n,)), dtype=float)
    dist = np.asarray(sensor.camera.distortion, dtype=float)
    # read-only, every one: one compiled signature whatever the job's shape (_numba.read_only)
    rot, centre, u, v, f_u, f_v, status = map(read_only, (rot, centre, u, v, f_u, f_v, status))
    return rot, centre, u, v, f_u, f_v, float(c_u), float(c_v), dist, status


def pixel2ray(sensor: SensorModel, frames: Frames, engine: str = "numba"):
    """Pixel → line of sight: projection centre and unit LOS in ECEF.

    Parameters
    ----------
    sensor : SensorModel
    frames : Frames
        N rows (each with its own pixel).
    engine : {"numba", "numpy"}
        The compiled kernel (default; speed in docs/performance.md) or the
        pure-numpy reference it is tested against (tests/test_kernels.py: LOS within 1e-12 rad — the two
        distortion inverses stop ≈ 1e-13 apart — centres within 1e-6 m).

    Returns
    -------
    centre_ecef : ndarray, shape (N, 3)
        Projection centre S, m.
    los_ecef : ndarray, shape (N, 3)
        Unit line of sight towards the scene.
    status : ndarray of int8, shape (N,)
        ``ok``, ``invalid_input`` (bad row) or ``not_converged`` (distortion
        not invertible at that pixel).  Rows that are not ``ok`` carry
        finite placeholder numbers, never NaN surprises downstream.

    Notes
    -----
    Rotations are exact to rounding (orthonormal to 1e-15); the LOS is
    accurate to ≈ 1e-15 rad plus the distortion inverse's 1e-6 px.
    """
    if select(engine) == "numba":
        from boresight._pixel_kernel import pixel2ray_kernel

        args = kernel_inputs(sensor, frames)
        n = args[2].shape[0]
        centre, los, status = np.empty((n, 3)), np.empty((n, 3)), np.empty(n, dtype=np.int8)
        pixel2ray_kernel(*args, centre, los, status)
        return centre, los, status
    status = row_status(frames)
    d_det, converged = pixel2det(sensor, frames)
    status = np.where((status == st.OK) & ~converged, st.NOT_CONVERGED, status).astype(np.int8)
    r = ecef_from_det(sensor, frames)
    los = (r @ d_det[..., None])[..., 0]
    with np.errstate(invalid="ignore"):
        los /= np.linalg.norm(los, axis=-1, keepdims=True)
    centre = projection_centre_ecef(sensor, frames)
    n = max(len(frames), los.shape[0])
    centre = np.broadcast_to(centre, (n, 3))
    los = np.broadcast_to(los, (n, 3))
    bad = status != st.OK
    if np.any(bad):
        centre = np.where(bad[:, None], 0.0, centre)
        los = np.where(bad[:, None], np.array([0.0, 0.0, 1.0]), los)
    return np.ascontiguousarray(centre), np.ascontiguousarray(los), status
