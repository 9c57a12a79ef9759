"""MISB ST 0601 packets → frames (docs/model.md §13, az-el gimbal) and a sensor file that ``locate`` accepts.

Mapping (ST 0601 → boresight):

- sensor position: tags 13/14; height: tag 75 (ellipsoid) when present, else tag 15 (MSL) + N (EGM96 under
  the sensor — the point the height belongs to);
- platform attitude: heading 5, pitch 90 (full range) or 6, roll 91 or 7 → ``yaw_deg, pitch_deg, roll_deg``;
- sensor relative azimuth 18, elevation 19, roll 20 → ``az_deg, el_deg, sroll_deg``
  (housing_from_gimbal = Rz(az)·Ry(el)·Rx(ρ), LOS = +X: docs/model.md §2);
- HFOV 16, VFOV 17 → per-row ``hfov_deg, vfov_deg`` (zoom);
- ``u_px, v_px`` = the image centre, so that ``locate`` gives the frame centre; with ``points="all"`` four
  more rows per packet at the image corners (upper-left, upper-right, lower-right, lower-left, the order of
  ST 0601's corner tags), the pixel edges (−0.5 … W − 0.5); with ``points="vmti"`` one row per ST 0903
  detection (tag 74) at its centroid.

Every value is checked against the **same range table the frames reader uses**
(:mod:`boresight.io.frames_csv`), so every row written is one ``locate`` accepts; a packet that lacks a
tag the pose needs, or holds a value no camera can use (HFOV 0°), gets ``klv_status = invalid_input`` and a
``klv_problem`` naming the tag — never an invented value (a missing HFOV is *not* 10°; ``hfov_deg=`` gives
one explicitly).

The packet's own frame centre (23/24/25), corners (82–89, else 23/24 + offsets 26–33), slant range (21),
target error estimates (45/46) and time (2) pass through with a ``klv_`` prefix.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from boresight.camera import Camera
from boresight.errors import InputError
from boresight.geodesy.geoid import egm96
from boresight.io import frames_csv as fc
from boresight.klv.misp_time import TIME_SCALES, iso_utc, packet_utc_us, tai_minus_utc
from boresight.sensor import SensorModel

__all__ = [
    "frames_from_packets",
    "packet_poses",
    "pose_columns",
    "expand_points",
    "interpolate_poses",
    "align_pts",
    "metadata_gaps",
    "vmti_rows",
    "packet_rows",
    "standalone_vmti_rows",
    "ordered_columns",
    "sensor_for_klv",
    "CORNER_NAMES",
    "POSE_FIELDS",
    "KLV_STATUS_OK",
    "KLV_GAP",
]

CORNER_NAMES = ("upper_left", "upper_right", "lower_right", "lower_left")
KLV_STATUS_OK = "ok"
KLV_GAP = "klv_gap"
KLV_INVALID = "invalid_input"

#: output column → (frames-reader Field giving its legal range, ST 0601 tag(s) it comes from)
POSE_FIELDS = {
    "lat_deg": (fc.LAT, "13"),
    "lon_deg": (fc.LON, "14"),
    # ST 0601's sensor altitude range (tags 15/75: −900…19 000 m) widened by the geoid's ±107 m: a height the
    # standard's encoding allows; EG 0104's float32 Device Altitude can carry any number (10⁶ m is no aircraft)
    "h_m": (fc.Field("h_m", -1_100.0, 19_200.0), "75 or 15"),
    "yaw_deg": (fc.YAW, "5"),
    "pitch_deg": (fc.PITCH, "90 or 6"),
    "roll_deg": (fc.ROLL, "91 or 7"),
    "az_deg": (fc.AZ, "18"),
    "el_deg": (fc.EL, "19"),
    "sroll_deg": (fc.SROLL, "20"),
    "hfov_deg": (fc.HFOV, "16"),
    "vfov_deg": (fc.VFOV, "17"),
}
#: tags a pose cannot do without (sroll and vfov have defaults: 0°, the sensor's aspect)
_REQUIRED = (
    "lat_deg",
    "lon_deg",
    "h_m",
    "yaw_deg",
    "pitch_deg",
    "roll_deg",
    "az_deg",
    "el_deg",
    "hfov_deg",
)

_COLUMNS = [
    "frame_id",
    "point",
    "time",
    "lat_deg",
    "lon_deg",
    "h_m",
    "yaw_deg",
    "pitch_deg",
    "roll_deg",
    "az_deg",
    "el_deg",
    "sroll_deg",
    "hfov_deg",
    "vfov_deg",
    "u_px",
    "v_px",
]


def _get(values: dict, *names):
    for n in names:
        v = values.get(n)
        if v is not None:
            return v
    return np.nan


def _iso(time_us) -> str:
    """A raw POSIX-microsecond time (already UTC) as ISO 8601."""
    return iso_utc(time_us)


def stream_time_scale(packets, time_scale: str | None) -> str:
    """The scale a stream's tag 2 is read on: *time_scale* where the caller chose one; else ``misp`` (ST 0603),
    with one warning when no packet carries tag 136 — nothing in the stream then says whether its encoder
    wrote MISP or POSIX time (docs/klv.md, "Time")."""
    if time_scale is not None:
        if time_scale not in TIME_SCALES:
            raise InputError(f"--klv-time {time_scale!r}: expected one of {', '.join(TIME_SCALES)}")
        return time_scale
    # EG 0104 sets' time is UTC by definition: only ST 0601 packets leave the scale open
    timed = [
        p
        for p in packets
        if p.values.get("precision_time_us") is not None and not p.values.get("eg0104")
    ]
    if timed and not any(p.values.get("leap_seconds") is not None for p in timed):
        import warnings

        from boresight.errors import BoresightWarning

        t = packet_utc_us(timed[0].values["precision_time_us"])
        warnings.warn(
            "KLV time: no packet carries tag 136 (Leap Seconds), so tag 2 is read as MISP time (ST 0603) "
            f"and UTC = tag 2 − {tai_minus_utc(t / 1e6)} s (TAI − UTC then); an encoder that writes POSIX "
            "time needs --klv-time posix (time_scale='posix'), --klv-time misp silences this",
            BoresightWarning,
            stacklevel=3,
        )
    return "misp"


def vmti_utc_us(vs, poses: pd.DataFrame):
    """UTC (POSIX µs) of an ST 0903 set's time stamp (MISP time too, without a tag 136 of its own): on the
    scale its stream's ST 0601 packets were read on."""
    scales = poses["klv_time_scale"] if "klv_time_scale" in poses else ()
    scale = "posix" if any(str(x) == "posix" for x in scales) else "misp"
    return packet_utc_us(vs.precision_time_us, scale=scale)


def packet_time(values: dict, scale: str):
    """(UTC POSIX µs or None, how it was derived) of one packet's values."""
    t = values.get("precision_time_us")
    if t is None:
        return None, ""
    if values.get(
        "eg0104"
    ):  # EG 0104's User Defined Time Stamp: UTC, POSIX µs, by its own definition
        return packet_utc_us(t, None, None, "posix"), "eg0104_utc"
    leap = values.get("leap_seconds")
    how = "posix" if scale == "posix" else ("misp+tag136" if leap is not None else "misp+table")
    return packet_utc_us(t, leap, values.get("correction_offset_us"), scale), how


def passthrough_columns(family: str) -> list[str]:
    """The pass-through columns of a family of values, in their fixed order: ``eg0104`` (EG 0104's own
    elements), ``security`` (the ST 0102 security set, ST 0601 tag 48)."""
    if family == "eg0104":
        from boresight.klv.eg0104 import ELEMENTS

        return [f"klv_{name}" for _, name, _ in ELEMENTS if name.startswith("eg0104_")]
    from boresight.klv.st0102 import SECURITY_TAGS

    return [f"klv_security_{name}" for name, _ in SECURITY_TAGS.values()]


PASSTHROUGH_FAMILIES = ("eg0104", "security")


def packet_families(packets) -> set[str]:
    """The pass-through families (:data:`PASSTHROUGH_FAMILIES`) the packets carry values of."""
    found = set()
    for p in packets:
        for name in p.values:
            if name.startswith(("eg0104_", "security_")):
                found.add(name.split("_", 1)[0])
    return found


def packet_poses(
    packets,
    geoid=None,
    hfov_deg: float | None = None,
    pts_s=None,
    pts_source=None,
    first_index: int = 0,
    time_scale: str | None = None,
    passthrough=(),
) -> pd.DataFrame:
    """One row per packet: ``frame_id`` (``P`` + the packet's number, from *first_index*), ``time`` (UTC, from
    tag 2 on *time_scale*: :func:`stream_time_scale`), the pose columns, ``klv_status``/``klv_problem`` and
    the ``klv_*`` pass-through columns (``klv_precision_time_us`` the raw tag 2, ``klv_time_scale`` how
    ``time`` was derived); ``pts_s``/``pts_source`` when given (video).  The pass-through columns of a family
    (:func:`passthrough_columns`) appear, all of them in a fixed order, when a packet carries one of its values
    or the family is in *passthrough* (a caller streaming chunks gives the families of the whole stream, so
    that every chunk has the same columns)."""
    if not packets:
        stream_time_scale(packets, time_scale)  # a bad time_scale is refused all the same
        return pd.DataFrame()
    columns = pose_columns(
        packets, geoid, hfov_deg, pts_s, pts_source, first_index, time_scale, passthrough
    )
    return pd.DataFrame(columns)


def pose_columns(
    packets,
    geoid=None,
    hfov_deg: float | None = None,
    pts_s=None,
    pts_source=None,
    first_index: int = 0,
    time_scale: str | None = None,
    passthrough=(),
) -> dict:
    """:func:`packet_poses`'s columns before they become a frame (name → list or array, in order; at least one
    packet): what a live stream works from (a frame costs about a millisecond to build, and again to read)."""
    geoid = geoid or egm96()
    scale = stream_time_scale(packets, time_scale)
    # column by column (one list each, one frame at the end): a frame built row by row, or column by column
    # in place, costs milliseconds a call — what a live stream pays per packet
    cols = {name: [] for name in _ROW_ORDER}
    for k, p in enumerate(packets):
        v = p.values
        utc_us, time_how = packet_time(v, scale)
        if v.get("sensor_ellipsoid_height_m") is not None:
            h, h_msl, h_source = v["sensor_ellipsoid_height_m"], np.nan, "tag75_hae"
        else:
            h, h_msl, h_source = np.nan, _get(v, "sensor_true_alt_m_msl"), "tag15_msl+egm96"
        fc_lat, fc_lon = _get(v, "frame_center_lat_deg"), _get(v, "frame_center_lon_deg")
        hfov = _get(v, "sensor_hfov_deg")
        hfov_source = "tag16"
        if not np.isfinite(hfov) and hfov_deg is not None:
            hfov, hfov_source = float(hfov_deg), "--hfov-deg"
        t = v.get("precision_time_us")
        row = (
            f"P{first_index + k:05d}",
            iso_utc(utc_us),
            _get(v, "sensor_lat_deg"),
            _get(v, "sensor_lon_deg"),
            h,
            h_msl,
            _get(v, "platform_heading_deg"),
            _get(v, "platform_pitch_full_deg", "platform_pitch_deg"),
            _get(v, "platform_roll_full_deg", "platform_roll_deg"),
            _get(v, "sensor_rel_az_deg"),
            _get(v, "sensor_rel_el_deg"),
            _get(v, "sensor_rel_roll_deg"),
            hfov,
            _get(v, "sensor_vfov_deg"),
            p.offset,
            p.checksum_ok,
            h_source,
            hfov_source if np.isfinite(hfov) else "",
            _get(v, "slant_range_m"),
            fc_lat,
            fc_lon,
            _get(v, "frame_center_elev_m_msl"),
            _get(v, "frame_center_hae_m"),
            _get(v, "target_ce90_m"),
            _get(v, "target_le90_m"),
            None if t is None or t != t else int(t),
            time_how,
        )
        for name, x in zip(_ROW_ORDER, row):
            cols[name].append(x)
        for c in range(1, 5):
            full_lat, full_lon = v.get(f"corner{c}_lat_deg"), v.get(f"corner{c}_lon_deg")
            if full_lat is None or full_lon is None:
                full_lat = fc_lat + _get(v, f"corner{c}_dlat_deg")
                full_lon = fc_lon + _get(v, f"corner{c}_dlon_deg")
            cols[f"klv_corner{c}_lat_deg"].append(full_lat)
            cols[f"klv_corner{c}_lon_deg"].append(full_lon)
    arrays: dict = dict(cols)
    arrays["klv_precision_time_us"] = _int64_array(cols["klv_precision_time_us"])
    # MSL heights (tag 15) → ellipsoidal with N under the sensor, all packets at once
    msl = np.asarray(arrays.pop("_h_msl"), dtype=float)
    use = np.isfinite(msl)
    if use.any():
        with np.errstate(invalid="ignore"):
            h = geoid.ellipsoidal(
                np.radians(np.asarray(arrays["lat_deg"], dtype=float)),
                np.radians(np.asarray(arrays["lon_deg"], dtype=float)),
                msl,
            )
        arrays["h_m"] = np.where(use, h, np.asarray(arrays["h_m"], dtype=float))
    for family in sorted(set(passthrough) | packet_families(packets)):
        for col in passthrough_columns(
            family
        ):  # EG 0104's own elements, ST 0102 security: passed through
            arrays[col] = [p.values.get(col[4:]) for p in packets]
    if pts_s is not None:
        lead = list(arrays.items())
        arrays = dict(lead[:2])
        arrays["pts_s"] = np.asarray(pts_s, dtype=float)
        arrays["pts_source"] = list(pts_source)
        arrays.update(lead[2:])
    arrays["klv_status"], arrays["klv_problem"] = check_poses(arrays)
    for k, p in enumerate(packets):
        # a legacy set's problems in its own standard's terms (never an ST 0601 tag it does not have)
        if p.values.get("eg0104") and arrays["klv_status"][k] != KLV_STATUS_OK:
            arrays["klv_problem"][k] = p.values.get("pointing_problem") or _eg0104_terms(
                arrays["klv_problem"][k]
            )
    return arrays


def _eg0104_terms(problem: str) -> str:
    """An ST 0601-worded pose problem said in EG 0104's element names."""
    from boresight.klv.eg0104 import ELEMENT_NAMES

    for col, (_, tag) in POSE_FIELDS.items():
        name = {"lat_deg": "sensor_lat_deg", "lon_deg": "sensor_lon_deg", "h_m": "sensor_true_alt_m_msl",
                "yaw_deg": "platform_heading_deg", "pitch_deg": "platform_pitch_deg",
                "roll_deg": "platform_roll_deg", "hfov_deg": "sensor_hfov_deg",
                "vfov_deg": "sensor_vfov_deg"}.get(col)  # fmt: skip
        prefix = f"tag {tag} ({col})"
        if problem.startswith(prefix):
            label = f"EG 0104 {ELEMENT_NAMES[name]}" if name else "EG 0104 line of sight"
            return f"{label} ({col}){problem[len(prefix) :]}"
    return "EG 0104: " + problem


def _int64_array(values: list) -> pd.api.extensions.ExtensionArray:
    """``pd.array(values, dtype="Int64")`` of Python ints and None, built from its values and mask (a live
    packet pays pandas' inference on one value ~35 µs; this ~5 µs); what does not fit int64 goes to pandas,
    which refuses it as before."""
    n = len(values)
    mask = np.fromiter((v is None for v in values), dtype=bool, count=n)
    try:
        data = np.fromiter((0 if v is None else v for v in values), dtype=np.int64, count=n)
    except OverflowError:
        return pd.array(values, dtype="Int64")
    return pd.arrays.IntegerArray(data, mask)


def _as_array(values) -> np.ndarray:
    """A column (a list as :func:`pose_columns` gives it, or a frame's column) as the numpy array a frame of
    it holds: numbers and bools as numpy infers them (what pandas infers from such a list), Int64 as Python
    ints (pd.NA missing), text and anything else through pandas' own inference."""
    if isinstance(values, pd.Series):
        x = values
    else:
        if isinstance(values, list):
            kinds = {type(v) for v in values}
            if kinds in ({float}, {int}, {bool}, {float, int}, {np.float64}, {float, np.float64}):
                a = np.asarray(values)
                if a.dtype.kind in "fib":
                    return a
            if kinds == {str}:  # all text: the object array a frame's text column gives
                return np.asarray(values, dtype=object)
        elif isinstance(values, np.ndarray) and values.dtype != object:
            return values
        elif isinstance(values, np.ndarray) and all(type(v) is str for v in values):
            return values
        elif isinstance(values, pd.arrays.IntegerArray) and isinstance(values.dtype, pd.Int64Dtype):
            # what its Series gives (Python ints, pd.NA), without building the Series
            return values.to_numpy(object)
        x = pd.Series(values)
    return x.to_numpy(object) if isinstance(x.dtype, pd.Int64Dtype) else x.to_numpy()


#: packet_poses's columns before the corners, in order (the tuple each packet gives), then the corners
_ROW_ORDER = (
    "frame_id",
    "time",
    "lat_deg",
    "lon_deg",
    "h_m",
    "_h_msl",
    "yaw_deg",
    "pitch_deg",
    "roll_deg",
    "az_deg",
    "el_deg",
    "sroll_deg",
    "hfov_deg",
    "vfov_deg",
    "klv_offset",
    "klv_checksum_ok",
    "klv_h_source",
    "klv_hfov_source",
    "klv_slant_range_m",
    "klv_frame_center_lat_deg",
    "klv_frame_center_lon_deg",
    "klv_frame_center_h_msl_m",
    "klv_frame_center_h_m",
    "klv_target_ce90_m",
    "klv_target_le90_m",
    "klv_precision_time_us",
    "klv_time_scale",
    *(f"klv_corner{c}_{x}_deg" for c in range(1, 5) for x in ("lat", "lon")),
)


#: the checked pose columns, their ranges and whether each is required, as arrays: every column in one comparison
_POSE_NAMES = tuple(POSE_FIELDS)
_POSE_LO = np.array([f.lo for f, _ in POSE_FIELDS.values()])[:, None]
_POSE_HI = np.array([f.hi for f, _ in POSE_FIELDS.values()])[:, None]
_POSE_REQUIRED = np.array([c in _REQUIRED for c in _POSE_NAMES])[:, None]


def check_poses(table: pd.DataFrame):
    """(klv_status, klv_problem) per row: the pose values against the frames reader's ranges (*table*: a frame,
    or a mapping of its columns); a row's problem is its first bad column's, in :data:`POSE_FIELDS`'s order."""
    n = len(table["lat_deg"])
    status = np.full(n, KLV_STATUS_OK, dtype=object)
    problem = np.full(n, "", dtype=object)
    x = np.empty((len(_POSE_NAMES), n))
    for k, col in enumerate(_POSE_NAMES):
        x[k] = np.asarray(table[col], dtype=float)
    finite = np.isfinite(x)
    with np.errstate(invalid="ignore"):
        bad_value = finite & ~((x >= _POSE_LO) & (x <= _POSE_HI))
    flagged = bad_value | (~finite & _POSE_REQUIRED)
    for i in np.flatnonzero(flagged.any(axis=0)):
        k = int(np.argmax(flagged[:, i]))
        col, (f, tag) = _POSE_NAMES[k], POSE_FIELDS[_POSE_NAMES[k]]
        status[i] = KLV_INVALID
        problem[i] = (
            f"tag {tag} ({col}) = {x[k, i]:g}: {f.expected()}"
            if bad_value[k, i]
            else f"tag {tag} ({col}) missing"
        )
    return status, problem


def _point_pixels(width_px: int, height_px: int, points: str):
    """(names, u, v) of the pixels :func:`expand_points` gives each pose."""
    pixels = [("centre", (width_px - 1) / 2.0, (height_px - 1) / 2.0)]
    if points == "all":
        e_u, e_v = width_px - 0.5, height_px - 0.5
        pixels += list(zip(CORNER_NAMES, (-0.5, e_u, e_u, -0.5), (-0.5, -0.5, e_v, e_v)))
    return tuple(zip(*pixels))


def expand_points(
    poses: pd.DataFrame, width_px: int, height_px: int, points: str = "centre"
) -> pd.DataFrame:
    """Rows for ``locate``: per pose the image centre (and, ``all``, the four corners, ST 0601's order)."""
    if poses.empty:
        return pd.DataFrame(columns=_COLUMNS)
    names, us, vs = _point_pixels(width_px, height_px, points)
    # each pose repeated once per pixel, pose-major (centre, then the corners): one take, three columns
    n, k = len(poses), len(names)
    table = poses.take(np.repeat(np.arange(n), k)).reset_index(drop=True)
    table["point"] = np.tile(np.array(names, dtype=object), n)
    table["u_px"] = np.tile(np.array(us, dtype=float), n)
    table["v_px"] = np.tile(np.array(vs, dtype=float), n)
    return ordered_columns(table.reset_index(drop=True))


def ordered_columns(table: pd.DataFrame) -> pd.DataFrame:
    return table[_column_order(table.columns)]


def _column_order(columns) -> list:
    lead = [c for c in ("frame_index", "pts_s", "pts_source") if c in columns]
    cols = _COLUMNS[:3] + lead + _COLUMNS[3:]
    return [c for c in cols if c in columns] + [c for c in columns if c not in cols]


def frames_from_packets(
    packets,
    width_px: int,
    height_px: int,
    points: str = "centre",
    geoid=None,
    hfov_deg: float | None = None,
    time_scale: str | None = None,
) -> pd.DataFrame:
    """A frames table (text-ready DataFrame) from decoded packets (see the module docstring); *time_scale*:
    :func:`stream_time_scale`."""
    poses = packet_poses(packets, geoid, hfov_deg, time_scale=time_scale)
    if points == "vmti":
        return vmti_rows(packets, poses, width_px)
    return expand_points(poses, width_px, height_px, points)


_VMTI_FIELDS = (
    "target_id",
    "box_u0_px",
    "box_v0_px",
    "box_u1_px",
    "box_v1_px",
    "confidence_pct",
    "frame_number",
    "time",
    "system",
)

#: the columns of a detection's own (:func:`_detections`)
_DET_NAMES = ("point", "u_px", "v_px", *(f"vmti_{c}" for c in _VMTI_FIELDS))


def _detections(packets, poses: pd.DataFrame, width_px: int, problems: list | None = None):
    """(the packet of each ST 0903 detection nested in tag 74, a frame of their own columns)."""
    at, rows = _detection_rows(packets, poses, width_px, problems)
    return at, pd.DataFrame(rows, columns=list(_DET_NAMES)) if rows else None


def _plain_columns(rows) -> dict | None:
    """The detections' columns as the frame of *rows* holds them, read back as packet_rows reads them —
    (numeric, float or object array) a column — where every column is plain: numbers (not flags) with or
    without missing values (a float column, NaN where missing), only missing values (an object column of
    None), or text without missing values — the frame's inference is then known (tested); None otherwise."""
    out = {}
    for name, values in zip(_DET_NAMES, zip(*rows)):
        kinds = {type(v) for v in values}
        if kinds <= {int, float}:
            out[name] = (True, np.asarray(values, dtype=float))
        elif kinds == {type(None)}:
            out[name] = (False, np.asarray(values, dtype=object))
        elif kinds <= {int, float, type(None)}:
            out[name] = (True, np.array([np.nan if v is None else v for v in values], dtype=float))
        elif kinds == {str}:
            out[name] = (False, np.asarray(values, dtype=object))
        else:
            return None
    return out


def _detection_rows(packets, poses, width_px: int, problems: list | None = None):
    """(the packet of each detection, one tuple of :data:`_DET_NAMES` a detection); what a damaged nested set
    lost (the packs from a malformed one on) appended to *problems*, by the packet's frame id."""
    from boresight.klv.st0903 import decode_vmti

    at, rows = [], []
    for k, p in enumerate(packets):
        if p.vmti is None:
            continue
        vs = decode_vmti(p.vmti, width_px)
        if vs.problems and problems is not None:
            frame_id = list(poses["frame_id"])[k]
            problems += [f"{frame_id}: nested VMTI set (tag 74): {x}" for x in vs.problems]
        when = _iso(vmti_utc_us(vs, poses))
        for d in vs.detections:
            if d.u_px is None:
                continue
            at.append(k)
            rows.append(
                (
                    f"vmti_{d.target_id}",
                    d.u_px,
                    d.v_px,
                    d.target_id,
                    d.box_u0_px,
                    d.box_v0_px,
                    d.box_u1_px,
                    d.box_v1_px,
                    d.confidence_pct,
                    vs.frame_number,
                    when,
                    vs.system_name or "",
                )
            )
    return np.asarray(at, dtype=np.intp), rows


def _objects_for_int64(base: pd.DataFrame) -> pd.DataFrame:
    """Int64 columns as Python ints (what per-row dictionaries gave them, and a concatenation with them)."""
    for c, dtype in base.dtypes.items():
        if isinstance(dtype, pd.Int64Dtype):
            base[c] = base[c].astype(object)
    return base


def vmti_rows(
    packets, poses: pd.DataFrame, width_px: int, problems: list | None = None
) -> pd.DataFrame:
    """One row per ST 0903 detection (nested in tag 74), at its packet's pose, ``u_px, v_px`` = centroid;
    what damaged sets lost appended to *problems* (:func:`_detection_rows`)."""
    at, det = _detections(packets, poses, width_px, problems)
    if det is None:
        return pd.DataFrame(columns=_COLUMNS + ["vmti_target_id"])
    # each detection's packet pose (one take), then its own columns (one frame): no per-row dictionaries
    base = _objects_for_int64(poses.take(at).reset_index(drop=True))
    clash = [c for c in det.columns if c in base.columns]
    return ordered_columns(pd.concat([base.drop(columns=clash) if clash else base, det], axis=1))


def packet_rows(
    packets, poses, width_px: int, height_px: int, frame: bool = True, problems: list | None = None
):
    """The rows of ``expand_points(poses, …, "all")`` followed by those of ``vmti_rows(packets, poses, …)``,
    as ``pd.concat`` of the two gives them (the same columns, order, types and values: tested) — built with
    one frame instead of four, milliseconds less a call: what a live stream pays per packet.  *poses*: the
    packets' :func:`packet_poses`, or their :func:`pose_columns` (no frame built at all).  With *frame* False
    the same rows as a :class:`~boresight.io.columns.ColumnTable` (the arrays that frame would hold: a live
    packet's, located without building a frame; Int64 columns as Python ints, as rows with detections hold
    them, also where there are none)."""
    if not packets:
        return expand_points(pd.DataFrame(), width_px, height_px, "all")
    at, rows = _detection_rows(packets, poses, width_px, problems)
    if not rows and frame:
        table = poses if isinstance(poses, pd.DataFrame) else pd.DataFrame(poses)
        return expand_points(table, width_px, height_px, "all")
    names, us, vs = _point_pixels(width_px, height_px, "all")
    n, k = len(packets), len(names)
    m = n * k  # the frame's own points come first, then the detections
    idx = np.concatenate([np.repeat(np.arange(n), k), at])
    # column by column (the frame's take costs more than these few rows); Int64 as Python ints, as the
    # concatenation with vmti_rows's (_objects_for_int64) gives them
    cols = {c: _as_array(x)[idx] for c, x in poses.items()}
    own: tuple = ()
    if rows:
        # the detections' columns: straight from their values where the frame's types are known, else the
        # frame's
        det = _plain_columns(rows)
        if det is None:
            table = pd.DataFrame(rows, columns=list(_DET_NAMES))
            det = {}
            for c in _DET_NAMES:
                x = table[c]
                numeric = pd.api.types.is_numeric_dtype(x.dtype) and x.dtype != bool
                det[c] = (numeric, x.to_numpy(float if numeric else object))
        own = _DET_NAMES[3:]
    else:  # the frame's points only (expand_points's rows)
        det = {
            c: (c != "point", np.empty(0, dtype=object if c == "point" else float))
            for c in _DET_NAMES[:3]
        }
    cols["point"] = np.concatenate(
        [np.tile(np.array(names, dtype=object), n), det["point"][1].astype(object)]
    )
    cols["u_px"] = np.concatenate(
        [np.tile(np.array(us, dtype=float), n), det["u_px"][1].astype(float)]
    )
    cols["v_px"] = np.concatenate(
        [np.tile(np.array(vs, dtype=float), n), det["v_px"][1].astype(float)]
    )
    for c in own:  # the detections' own columns: missing (NaN) on the frame's points
        numeric, x = det[c]
        kind = float if numeric else object
        cols[c] = np.concatenate([np.full(m, np.nan, dtype=kind), x.astype(kind)])
    order = _column_order(list(poses) + ["point", "u_px", "v_px"])
    arrays = {c: cols[c] for c in order + list(own)}
    if frame:
        return pd.DataFrame(arrays)
    from boresight.io.columns import ColumnTable

    return ColumnTable(arrays, len(idx))


def standalone_vmti_rows(
    sets, poses: pd.DataFrame, width_px: int, max_gap_s: float = 1.0
) -> pd.DataFrame:
    """One row per detection of standalone ST 0903 sets, [(unit pts_s or None, VmtiSet)], at the pose
    interpolated to the set's time: its precision time stamp through the packets' median PTS − time offset,
    else the PTS of the KLV unit that carried it (the same rules and gaps as :func:`interpolate_poses`)."""
    ref = pd.to_datetime(poses["time"], utc=True, errors="coerce", format="ISO8601")
    good = ref.notna().to_numpy() & np.isfinite(poses["pts_s"].to_numpy(float))
    epoch = pd.Timestamp("1970-01-01", tz="UTC")
    offset = (
        float(
            np.median(
                poses["pts_s"].to_numpy(float)[good]
                - (ref[good] - epoch).dt.total_seconds().to_numpy()
            )
        )
        if good.any()
        else np.nan
    )
    dets, times = [], []
    for unit_pts, vs in sets:
        if vs.precision_time_us is not None and np.isfinite(offset):
            t = vmti_utc_us(vs, poses) / 1e6 + offset
        else:
            t = np.nan if unit_pts is None else unit_pts
        for d in vs.detections:
            if d.u_px is None:
                continue
            dets.append((vs, d))
            times.append(t)
    if not dets:
        return pd.DataFrame(columns=_COLUMNS + ["vmti_target_id"])
    t = np.asarray(times, dtype=float)
    interp = interpolate_poses(poses, np.nan_to_num(t, nan=-1e300), max_gap_s)
    interp["frame_id"] = [f"V{k:06d}" for k in range(len(dets))]
    for k, (vs, d) in enumerate(dets):
        for col, val in (
            ("point", f"vmti_{d.target_id}"),
            ("u_px", d.u_px),
            ("v_px", d.v_px),
            ("vmti_target_id", d.target_id),
            ("vmti_box_u0_px", d.box_u0_px),
            ("vmti_box_v0_px", d.box_v0_px),
            ("vmti_box_u1_px", d.box_u1_px),
            ("vmti_box_v1_px", d.box_v1_px),
            ("vmti_confidence_pct", d.confidence_pct),
            ("vmti_frame_number", vs.frame_number),
            ("vmti_time", _iso(vmti_utc_us(vs, poses))),
            ("vmti_system", vs.system_name or ""),
        ):
            if col not in interp.columns:
                interp[col] = pd.Series([None] * len(interp), dtype=object)
            interp.at[k, col] = val
    return ordered_columns(interp)


def metadata_gaps(time_us, factor: float = 1.5) -> str:
    """A sentence about the gaps in a stream's precision time stamps — packets lost in the file (a damaged TS
    drops whole PES packets without a word from the demuxer) — or "" when there is none: a step longer than
    *factor* × the stream's median step."""
    t = (
        np.sort(np.asarray([x for x in time_us if x is not None and np.isfinite(x)], dtype=float))
        / 1e6
    )
    if t.size < 3:
        return ""
    dt = np.diff(t)
    cadence = float(np.median(dt))
    if not cadence > 0:
        return ""
    big = dt > factor * cadence
    if not big.any():
        return ""
    missing = int(np.sum(np.round(dt[big] / cadence) - 1))
    return (
        f"{int(big.sum())} gap(s) in the metadata: the time stamps jump by up to {dt[big].max():.3f} s "
        f"where the stream's cadence is {cadence:.3f} s (≈ {missing} packet(s) missing from the file)"
    )


# --- time: PTS ⇄ precision time stamp --------------------------------------------------------------------------

#: a packet's PTS is taken as wrong when its offset from the precision time stamp differs from the stream's
#: median offset by more than max(this, 5 × the offsets' median absolute deviation), s
PTS_TOLERANCE_S = 0.25


def align_pts(pts_s, time_us):
    """(pts_s, pts_source) per packet: the container PTS where it is consistent with the stream, else the
    precision time stamp (tag 2) through the stream's median PTS − time offset.

    ``pts_source``: ``pts`` (container PTS), ``time`` (missing, repeated or out-of-order PTS replaced from the
    time stamp), ``pts_unchecked`` (PTS kept, no time stamp to check it against), ``none`` (neither: the
    packet cannot be placed on the video's clock).
    """
    pts = np.array([np.nan if p is None else p for p in pts_s], dtype=float)
    t = np.array([np.nan if x is None else x / 1e6 for x in time_us], dtype=float)
    n = pts.size
    source = np.full(n, "pts", dtype=object)
    both = np.isfinite(pts) & np.isfinite(t)
    # repeated PTS: a PTS shared with the previous packet while the time stamps move is not that packet's
    repeated = np.zeros(n, dtype=bool)
    if n > 1:
        same = (
            (pts[1:] == pts[:-1])
            & np.isfinite(t[1:])
            & np.isfinite(t[:-1])
            & (np.abs(t[1:] - t[:-1]) > 1e-3)
        )
        repeated[1:] = same
    good = both & ~repeated
    if good.sum() >= 1:
        off = pts[good] - t[good]
        med = float(np.median(off))
        mad = float(np.median(np.abs(off - med))) if off.size > 2 else 0.0
        tol = max(PTS_TOLERANCE_S, 5.0 * mad)
        wrong = both & (np.abs((pts - t) - med) > tol)
        replace = (~np.isfinite(pts) | repeated | wrong) & np.isfinite(t)
        pts = np.where(replace, t + med, pts)
        source[replace] = "time"
    source[np.isfinite(pts) & ~np.isfinite(t) & (source == "pts")] = "pts_unchecked"
    source[~np.isfinite(pts)] = "none"
    return pts, source


# --- interpolation to video frames -----------------------------------------------------------------------------


def _angles_to_rot(yaw, pitch, roll):
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]), degrees=True)


def interpolate_poses(poses: pd.DataFrame, t_query, max_gap_s: float = 1.0) -> pd.DataFrame:
    """Poses at the times *t_query* (s, the ``pts_s`` clock), from the bracketing packets.

    Position is interpolated linearly in ECEF; platform attitude (yaw, pitch, roll) and gimbal (az, el,
    roll) as rotations by spherical linear interpolation — never angle by angle, so nothing jumps across a
    ±180° or 0/360° wrap; fields of view and the time stamp linearly.  A query whose bracketing packets are
    more than *max_gap_s* apart, or that lies outside the packets' span (no extrapolation), gets
    ``klv_status = klv_gap`` and no pose: no pose is ever interpolated across more than *max_gap_s*.
    Packets that are not ``ok`` are not used.  Other ``klv_*`` columns come from the nearer packet.
    """
    from boresight.geodesy import ecef2geodetic, geodetic2ecef
    from boresight.trajectory import bracket

    tq = np.asarray(t_query, dtype=float)
    use = poses[
        (poses["klv_status"] == KLV_STATUS_OK) & np.isfinite(poses["pts_s"].to_numpy(float))
    ]
    use = use.sort_values("pts_s", kind="stable").drop_duplicates("pts_s", keep="first")
    tp = use["pts_s"].to_numpy(float)
    out = pd.DataFrame({"pts_s": tq})
    j0, j1, w, usable = bracket(tp, tq, max_gap_s)
    gap = ~usable
    if tp.size:
        a, b = use.iloc[j0], use.iloc[j1]
        r = np.radians
        e0 = geodetic2ecef(
            r(a["lat_deg"].to_numpy(float)),
            r(a["lon_deg"].to_numpy(float)),
            a["h_m"].to_numpy(float),
        )
        e1 = geodetic2ecef(
            r(b["lat_deg"].to_numpy(float)),
            r(b["lon_deg"].to_numpy(float)),
            b["h_m"].to_numpy(float),
        )
        lat, lon, h = ecef2geodetic(e0 + w[:, None] * (e1 - e0))
        out["lat_deg"], out["lon_deg"], out["h_m"] = np.degrees(lat), np.degrees(lon), h
        for names, wrap_first in (
            (("yaw_deg", "pitch_deg", "roll_deg"), True),
            (("az_deg", "el_deg", "sroll_deg"), True),
        ):
            ra = _angles_to_rot(*(np.nan_to_num(a[c].to_numpy(float)) for c in names))
            rb = _angles_to_rot(*(np.nan_to_num(b[c].to_numpy(float)) for c in names))
            rel = (ra.inv() * rb).as_rotvec()
            from scipy.spatial.transform import Rotation

            mid = ra * Rotation.from_rotvec(rel * w[:, None])
            ang = mid.as_euler("ZYX", degrees=True)
            out[names[0]] = np.mod(ang[:, 0], 360.0) if wrap_first else ang[:, 0]
            out[names[1]] = ang[:, 1]
            out[names[2]] = ang[:, 2] if names[2] != "sroll_deg" else np.mod(ang[:, 2], 360.0)
        for c in ("hfov_deg", "vfov_deg"):
            x0, x1 = a[c].to_numpy(float), b[c].to_numpy(float)
            out[c] = x0 + w * (x1 - x0)
        t0 = pd.to_datetime(a["time"], utc=True, errors="coerce", format="ISO8601")
        t1 = pd.to_datetime(b["time"], utc=True, errors="coerce", format="ISO8601")
        t_mid = t0.to_numpy() + (t1.to_numpy() - t0.to_numpy()) * w
        out["time"] = [
            pd.Timestamp(x).isoformat(timespec="microseconds") if not pd.isna(x) else ""
            for x in t_mid
        ]
        near = np.where(w <= 0.5, j0, j1)
        rest = [
            c
            for c in use.columns
            if c.startswith("klv_") and c not in ("klv_status", "klv_problem")
        ]
        for c in rest:
            out[c] = use[c].to_numpy()[near]
        out["klv_packet_before"] = use["frame_id"].to_numpy()[j0]
        out["klv_packet_after"] = use["frame_id"].to_numpy()[j1]
        out["pts_source"] = use["pts_source"].to_numpy()[near] if "pts_source" in use else ""
    out["klv_status"] = np.where(gap, KLV_GAP, KLV_STATUS_OK)
    out["klv_problem"] = np.where(
        gap, f"no KLV packets ≤ {max_gap_s:g} s apart around this time", ""
    )
    pose_cols = [c for c in POSE_FIELDS if c in out.columns] + [
        c for c in out.columns if c.startswith("klv_") and c not in ("klv_status", "klv_problem")
    ]
    for c in pose_cols + ["time"]:
        if c in out.columns:
            out[c] = out[c].astype(object)
            out.loc[gap, c] = np.nan if c != "time" else ""
    return out


def sensor_for_klv(width_px: int, height_px: int, hfov_deg: float | None) -> SensorModel:
    """An az-el sensor with no installation errors; the focal length from the first HFOV (per-row zoom
    overrides it on every row, which carries its own HFOV or is flagged)."""
    from boresight.errors import InputError

    if hfov_deg is None or not np.isfinite(hfov_deg) or not (0 < hfov_deg < 180):
        raise InputError(
            f"no usable horizontal field of view (ST 0601 tag 16) in the stream (got {hfov_deg!r}): "
            f"give --hfov-deg"
        )
    from boresight.sensor import Noise

    f = (width_px / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
    # the noise is boresight's defaults, nobody's measurement: said in the file and on every front-end
    return SensorModel(
        Camera(int(width_px), int(height_px), float(f), float(f)),
        "az-el",
        noise=Noise(source="defaults"),
    )
