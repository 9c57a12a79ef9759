"""EG 0104 — the Predator UAV Basic Universal Metadata Set (the legacy of ST 0601, in old archives): decoded into
the same packet values as ST 0601, so that ``klv`` and ``live`` give the same frame columns.

A set is the universal key :data:`EG0104_KEY`, a BER length, and elements each with a 16-byte SMPTE key, a BER
length and a value: latitudes/longitudes IEEE-754 float64 (degrees), angles, heights, fields of view and slant
range float32 (degrees, metres above MSL), times ST 0603 microseconds or text. Keys are matched without their
version byte (byte 8), as SMPTE keys are.  There is no checksum.

EG 0104 gives no sensor angles relative to the platform (its "angle to north" and "obliquity" describe the image,
not the turret): the line of sight is the straight line from the sensor to the encoder's frame centre (tags of
the same meaning as ST 0601 tags 23–25), expressed in the platform's body frame as ST 0601's relative azimuth and
elevation, with the sensor roll element as the relative roll (docs/klv.md, "EG 0104").  Where the set has no
Frame Center Elevation (real archives often have none), the centre's height is the one at which the ray is as
long as the recorded Slant Range; with neither, the packet has no line of sight, said in EG 0104's terms.

Its "User Defined Time Stamp" is UTC — POSIX microseconds since 1970 —, not MISP time: such a packet's time is
read on that scale whatever the ST 0601 streams around it are read on (``--klv-time`` does not apply).  Angle to north,
obliquity, target width, episode, device designation, image source device and the coordinate system are passed
through as ``eg0104_*`` values.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from boresight.klv.ber import ber_length, encode_length
from boresight.klv.packet import Packet, Problem

__all__ = ["EG0104_KEY", "ELEMENTS", "decode_eg0104_stream", "encode_eg0104"]

#: the Predator UAV Basic Universal Metadata Set (EG 0104.5)
EG0104_KEY = bytes.fromhex("060E2B34020101010E01010201010000")


def _k(hexkey: str) -> bytes:
    return bytes.fromhex(hexkey)


#: (16-byte key, value name, kind): kinds f64, f32, us (ST 0603 µs), text
ELEMENTS = (
    (_k("060E2B34010101010701020103020000"), "frame_center_lat_deg", "f64"),
    (_k("060E2B34010101010701020103040000"), "frame_center_lon_deg", "f64"),
    (_k("060E2B340101010A0701020103160000"), "frame_center_elev_m_msl", "f32"),
    (_k("060E2B34010101010701010100000000"), "eg0104_image_coordinate_system", "text"),
    (_k("060E2B34010101010701090201000000"), "eg0104_target_width_m", "f32"),
    (_k("060E2B34010101010702010201010000"), "eg0104_start_datetime", "text"),
    (_k("060E2B34010101010702010207010000"), "eg0104_event_start_datetime", "text"),
    (_k("060E2B34010101030702010101050000"), "precision_time_us", "us"),
    (_k("060E2B34010101030701020103070100"), "corner1_lat_deg", "f64"),
    (_k("060E2B34010101030701020103080100"), "corner2_lat_deg", "f64"),
    (_k("060E2B34010101030701020103090100"), "corner3_lat_deg", "f64"),
    (_k("060E2B340101010307010201030A0100"), "corner4_lat_deg", "f64"),
    (_k("060E2B340101010307010201030B0100"), "corner1_lon_deg", "f64"),
    (_k("060E2B340101010307010201030C0100"), "corner2_lon_deg", "f64"),
    (_k("060E2B340101010307010201030D0100"), "corner3_lon_deg", "f64"),
    (_k("060E2B340101010307010201030E0100"), "corner4_lon_deg", "f64"),
    (_k("060E2B34010101010701080101000000"), "slant_range_m", "f32"),
    (_k("060E2B34010101010701100101000000"), "sensor_rel_roll_deg", "f32"),
    (_k("060E2B34010101010701100102000000"), "eg0104_angle_to_north_deg", "f32"),
    (_k("060E2B34010101010701100103000000"), "eg0104_obliquity_deg", "f32"),
    (_k("060E2B34010101070701100104000000"), "platform_roll_deg", "f32"),
    (_k("060E2B34010101070701100105000000"), "platform_pitch_deg", "f32"),
    (_k("060E2B34010101070701100106000000"), "platform_heading_deg", "f32"),
    (_k("060E2B34010101020420020101080000"), "sensor_hfov_deg", "f32"),
    (_k("060E2B340101010704200201010A0100"), "sensor_vfov_deg", "f32"),
    (_k("060E2B34010101010701020102020000"), "sensor_true_alt_m_msl", "f32"),
    (_k("060E2B34010101030701020102040200"), "sensor_lat_deg", "f64"),
    (_k("060E2B34010101030701020102060200"), "sensor_lon_deg", "f64"),
    (_k("060E2B34010101010420010201010000"), "eg0104_image_source_device", "text"),
    (_k("060E2B34010101010105050000000000"), "eg0104_episode_number", "text"),
    (_k("060E2B34010101010101200100000000"), "eg0104_device_designation", "text"),
)


def _unversioned(key: bytes) -> bytes:
    return key[:7] + b"\x00" + key[8:]


_BY_KEY = {_unversioned(k): (name, kind) for k, name, kind in ELEMENTS}
_BY_NAME = {name: (k, kind) for k, name, kind in ELEMENTS}


def _value(kind: str, raw: bytes):
    if kind == "f64":
        if len(raw) != 8:
            raise ValueError(f"expected 8 bytes (float64), got {len(raw)}")
        return struct.unpack(">d", raw)[0]
    if kind == "f32":
        if len(raw) != 4:
            raise ValueError(f"expected 4 bytes (float32), got {len(raw)}")
        return float(struct.unpack(">f", raw)[0])
    if kind == "us":
        if len(raw) != 8:
            raise ValueError(f"expected 8 bytes (ST 0603 µs), got {len(raw)}")
        return int.from_bytes(raw, "big")
    return raw.decode("utf-8", errors="replace").rstrip("\x00")


def decode_eg0104_stream(data: bytes, geoid=None):
    """(packets, problems) of every EG 0104 set in *data*: :class:`~boresight.klv.st0601.Packet` s whose values carry
    ST 0601's names (``checksum_ok`` True: the format has none), the line of sight derived from the frame
    centre (module docstring)."""
    packets: list[Packet] = []
    problems: list[Problem] = []
    pos = data.find(EG0104_KEY)
    while pos >= 0:
        try:
            length, vpos = ber_length(data, pos + 16)
            end = vpos + length
            if end > len(data):
                raise ValueError(
                    f"truncated set: {length} bytes announced, {len(data) - vpos} left"
                )
            pkt = Packet(pos, checksum_ok=True)
            p = vpos
            while p < end:
                if p + 16 > end:
                    raise ValueError("an element key runs past the set's end")
                key = data[p : p + 16]
                n, q = ber_length(data, p + 16)
                if q + n > end:
                    raise ValueError(f"element {key.hex()} runs past the set's end")
                found = _BY_KEY.get(_unversioned(key))
                if found is None:
                    pkt.unknown_tags.append(key.hex())
                else:
                    name, kind = found
                    try:
                        pkt.values[name] = _value(kind, data[q : q + n])
                    except ValueError as exc:
                        raise ValueError(f"{name}: {exc}") from None
                p = q + n
        except ValueError as exc:
            problems.append(Problem(pos, f"malformed EG 0104 set: {exc}"))
            pos = data.find(EG0104_KEY, pos + 1)
            continue
        _pointing(pkt.values, geoid)
        pkt.values["eg0104"] = True
        packets.append(pkt)
        pos = data.find(EG0104_KEY, end)
    return packets, problems


def _pointing(v: dict, geoid=None) -> None:
    """ST 0601's relative azimuth/elevation from the straight line sensor → frame centre, in the body frame
    (``ned_from_body = R(heading, pitch, roll)``; az clockwise from the nose, el below the horizon < 0)."""
    need = (
        "sensor_lat_deg",
        "sensor_lon_deg",
        "sensor_true_alt_m_msl",
        "frame_center_lat_deg",
        "frame_center_lon_deg",
        "platform_heading_deg",
        "platform_pitch_deg",
        "platform_roll_deg",
    )
    have = lambda k: isinstance(v.get(k), (int, float)) and math.isfinite(v[k])  # noqa: E731
    missing = [ELEMENT_NAMES[k] for k in need if not have(k)]
    if missing:
        v["pointing_problem"] = (
            f"EG 0104: no line of sight: {', '.join(missing)} missing (the line of sight is the ray to the "
            "frame centre)"
        )
        return
    from boresight.geodesy import ecef_from_ned, geodetic2ecef
    from boresight.geodesy.geoid import egm96
    from boresight.rotation import ypr

    geoid = geoid or egm96()
    r = np.radians
    lat, lon = r(v["sensor_lat_deg"]), r(v["sensor_lon_deg"])
    flat, flon = r(v["frame_center_lat_deg"]), r(v["frame_center_lon_deg"])
    h = float(geoid.ellipsoidal(lat, lon, v["sensor_true_alt_m_msl"]))
    sensor = np.asarray(geodetic2ecef(lat, lon, h))
    if have("frame_center_elev_m_msl"):
        fh = float(geoid.ellipsoidal(flat, flon, v["frame_center_elev_m_msl"]))
        v["eg0104_pointing_from"] = "frame_centre"
    elif have("slant_range_m") and v["slant_range_m"] > 0:
        # archives often carry no frame-centre elevation: the centre's height is where the ray from the
        # sensor to its latitude/longitude is as long as the recorded slant range (docs/model-notes.md)
        fh = _height_at_range(sensor, flat, flon, float(v["slant_range_m"]), h)
        if fh is None:
            v["pointing_problem"] = (
                f"EG 0104: no line of sight: no height of the frame centre is {v['slant_range_m']:.0f} m "
                "(Slant Range) from the sensor"
            )
            return
        v["eg0104_pointing_from"] = "frame_centre+slant_range"
    else:
        v["pointing_problem"] = (
            "EG 0104: no line of sight: neither Frame Center Elevation nor Slant Range in the set (the "
            "ray to the frame centre needs one of them for the centre's height)"
        )
        return
    los = np.asarray(geodetic2ecef(flat, flon, fh)) - sensor
    ned = ecef_from_ned(lat, lon).T @ los
    body = (
        ypr(r(v["platform_heading_deg"]), r(v["platform_pitch_deg"]), r(v["platform_roll_deg"])).T
        @ ned
    )
    x, y, z = body
    v["sensor_rel_az_deg"] = float(np.degrees(np.arctan2(y, x)) % 360.0)
    v["sensor_rel_el_deg"] = float(np.degrees(np.arctan2(-z, math.hypot(x, y))))
    v.setdefault("sensor_rel_roll_deg", 0.0)


def _height_at_range(sensor, flat, flon, slant_m: float, h_sensor: float) -> float | None:
    """The ellipsoidal height of (flat, flon) whose distance to *sensor* (ECEF) is *slant_m*: the root below
    the sensor (the distance shrinks as the point rises towards it), or None where there is none."""
    from scipy.optimize import brentq

    from boresight.geodesy import geodetic2ecef

    f = lambda fh: (
        float(np.linalg.norm(np.asarray(geodetic2ecef(flat, flon, fh)) - sensor)) - slant_m
    )  # noqa: E731
    lo, hi = -1_000.0, min(h_sensor, 19_000.0)
    if not f(lo) >= 0.0 >= f(hi):
        return None
    return float(brentq(f, lo, hi, xtol=1e-4))


#: the EG 0104 element of each value name, as the standard names it (what a problem says)
ELEMENT_NAMES = {
    "sensor_lat_deg": "Sensor Latitude",
    "sensor_lon_deg": "Sensor Longitude",
    "sensor_true_alt_m_msl": "Device Altitude",
    "frame_center_lat_deg": "Frame Center Latitude",
    "frame_center_lon_deg": "Frame Center Longitude",
    "frame_center_elev_m_msl": "Frame Center Elevation",
    "platform_heading_deg": "Platform Heading Angle",
    "platform_pitch_deg": "Platform Pitch Angle",
    "platform_roll_deg": "Platform Roll Angle",
    "sensor_hfov_deg": "Field of View (Horizontal)",
    "sensor_vfov_deg": "Field of View (Vertical)",
    "slant_range_m": "Slant Range",
    "precision_time_us": "User Defined Time Stamp",
}


def encode_eg0104(values: dict) -> bytes:
    """An EG 0104 set from {value name: value} (the names of :data:`ELEMENTS`) — the inverse of the decoder, for
    tests and synthetic archives."""

    body = b""
    for name, value in values.items():
        key, kind = _BY_NAME[name]
        if kind == "f64":
            raw = struct.pack(">d", float(value))
        elif kind == "f32":
            raw = struct.pack(">f", float(value))
        elif kind == "us":
            raw = int(value).to_bytes(8, "big")
        else:
            raw = str(value).encode("utf-8")
        body += key + encode_length(len(raw)) + raw
    return EG0104_KEY + encode_length(len(body)) + body
