"""EG 0104 (the Predator UAV Basic Universal Metadata Set, 16-byte keys): decoded into ST 0601's values, read by
`klv` and `live` into the same frame columns.  The encoder is ours, written from the standard's key list
(boresight.klv.eg0104.ELEMENTS): a round trip, not a validation against a real archive (none is at hand)."""

from __future__ import annotations

from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pandas as pd
import pytest

from boresight.cli import main
from boresight.klv.eg0104 import EG0104_KEY, decode_eg0104_stream, encode_eg0104
from boresight.klv.st0601 import decode_stream

AZ, EL = 97.5, -12.0  # relative to the nose, below the horizon


def geometry(k: int):
    """A pose and the straight-line frame centre of the az/el line of sight on h = 800 m (refraction off)."""
    from boresight.geolocate import locate
    from boresight.klv.frames import sensor_for_klv
    from boresight.sensor import Frames

    sensor = sensor_for_klv(1280, 720, 4.0)
    lat, lon, h_msl = 34.0 + 0.001 * k, 108.0 + 0.002 * k, 6000.0
    from boresight.geodesy.geoid import egm96

    h = float(egm96().ellipsoidal(np.radians(lat), np.radians(lon), h_msl))
    heading, pitch, roll = 35.0 + k, 2.0, -4.0
    frames = Frames.from_degrees(lat, lon, h, yaw_deg=heading, pitch_deg=pitch, roll_deg=roll,
                                 gimbal_deg=[AZ, EL, 0.0], u_px=639.5, v_px=359.5)  # fmt: skip
    g = locate(sensor, frames, 800.0, refraction=None)
    fc_h_msl = 800.0 - float(egm96().undulation(g.lat[0], g.lon[0]))
    values = {
        "precision_time_us": 1_700_000_000_000_000 + 200_000 * k,
        "sensor_lat_deg": lat,
        "sensor_lon_deg": lon,
        "sensor_true_alt_m_msl": h_msl,
        "platform_heading_deg": heading,
        "platform_pitch_deg": pitch,
        "platform_roll_deg": roll,
        "sensor_rel_roll_deg": 0.0,
        "sensor_hfov_deg": 4.0,
        "sensor_vfov_deg": 2.25,
        "slant_range_m": float(g.slant_range[0]),
        "frame_center_lat_deg": float(g.lat_deg[0]),
        "frame_center_lon_deg": float(g.lon_deg[0]),
        "frame_center_elev_m_msl": fc_h_msl,
        "eg0104_angle_to_north_deg": 12.5,
        "eg0104_obliquity_deg": 78.0,
        "eg0104_device_designation": "MQ-1 test",
    }
    return values


def test_round_trip_and_pointing():
    """float64 elements exact, float32 ones to their rounding; the derived relative az/el equal the pose's
    (measured ≤ 4.4e-8°, the float32 platform angles' rounding; asserted 1e-7°) and the pass-through elements arrive."""
    v = geometry(0)
    packets, problems = decode_eg0104_stream(encode_eg0104(v) + encode_eg0104(geometry(1)))
    assert problems == [] and len(packets) == 2
    got = packets[0].values
    for k in ("sensor_lat_deg", "frame_center_lat_deg", "frame_center_lon_deg"):
        assert got[k] == v[k]
    assert got["precision_time_us"] == v["precision_time_us"]
    assert abs(got["sensor_true_alt_m_msl"] - v["sensor_true_alt_m_msl"]) < 1e-3
    assert abs(got["sensor_rel_az_deg"] - AZ) < 1e-7 and abs(got["sensor_rel_el_deg"] - EL) < 1e-7
    assert got["eg0104_device_designation"] == "MQ-1 test" and packets[0].checksum_ok
    # the shared decoder finds them too, in stream order with ST 0601 packets
    assert len(decode_stream(encode_eg0104(v))[0]) == 1


def test_klv_and_locate_on_an_eg0104_archive(tmp_path):
    """`klv` reads a raw EG 0104 archive into the frame columns; the located image centre (straight rays, on
    the frame centre's height) is the encoder's frame centre (measured 0.05 mm, asserted 0.2 mm)."""
    data = b"".join(encode_eg0104(geometry(k)) for k in range(10))
    (tmp_path / "old.klv").write_bytes(data)
    r = CliRunner()
    res = r.invoke(main, ["klv", str(tmp_path / "old.klv"), "-o", str(tmp_path / "f.csv"),
                          "--sensor-out", str(tmp_path / "s.toml"), "--width-px", "1280", "--height-px", "720"])  # fmt: skip
    assert res.exit_code == 0, res.output
    f = pd.read_csv(tmp_path / "f.csv")
    assert len(f) == 10 and (f["klv_status"] == "ok").all()
    np.testing.assert_allclose(f["az_deg"], AZ, atol=1e-7)
    np.testing.assert_allclose(f["el_deg"], EL, atol=1e-7)
    assert (f["klv_eg0104_obliquity_deg"] == 78.0).all()
    res = r.invoke(main, ["locate", "--sensor", str(tmp_path / "s.toml"), "--frames", str(tmp_path / "f.csv"),
                          "--height-from", "klv_frame_center_h_msl_m", "--refraction", "none",
                          "-o", str(tmp_path / "l.csv")])  # fmt: skip
    assert res.exit_code == 0, res.output
    loc = pd.read_csv(tmp_path / "l.csv")
    from pyproj import Geod

    _, _, d = Geod(ellps="WGS84").inv(loc["target_lon_deg"], loc["target_lat_deg"],
                                      loc["klv_frame_center_lon_deg"], loc["klv_frame_center_lat_deg"])  # fmt: skip
    assert np.max(d) < 2e-4, d


def test_live_reads_eg0104_in_a_transport_stream(tmp_path):
    """An EG 0104 KLV stream in MPEG-TS through `live`: every set located, the log's centre on the frame centre."""
    from pathlib import Path
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from _media import make_ts

    sets = [(encode_eg0104(geometry(k)), k / 5.0) for k in range(10)]
    ts = make_ts(tmp_path / "old.ts", [sets], fps=10.0, width=1280, height=720)
    res = CliRunner().invoke(main, ["live", str(ts), "--height-from", "klv_frame_center_h_msl_m",
                                    "--refraction", "none", "--log", str(tmp_path / "l.csv")])  # fmt: skip
    assert res.exit_code == 0, res.output
    log = pd.read_csv(tmp_path / "l.csv")
    centre = log[log["point"] == "centre"]
    assert len(centre) == 10
    np.testing.assert_allclose(
        centre["target_lat_deg"], centre["klv_frame_center_lat_deg"], atol=1e-8
    )
    assert "consistency 0.00 %" in res.output


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.binary(max_size=300))
def test_garbage_after_the_key_never_raises(tail):
    packets, problems = decode_eg0104_stream(EG0104_KEY + tail)
    # never an exception: one set at byte 0, either decoded (no checksum to fail) or one problem saying why
    assert len(packets) + len(problems) == 1
    assert all(p.offset == 0 and p.checksum_ok for p in packets)
    assert all(pr.offset == 0 and "EG 0104" in pr.reason for pr in problems)


@pytest.mark.parametrize("cut", [17, 40, 80])
def test_truncated_set_is_a_problem(cut):
    data = encode_eg0104(geometry(0))[:cut]
    packets, problems = decode_eg0104_stream(data)
    assert packets == [] and len(problems) == 1 and "EG 0104" in problems[0].reason
