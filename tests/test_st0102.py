"""ST 0102 security metadata (ST 0601 tag 48): passed through as klv_security_* columns, never interpreted —
present on every row of a stream that carries it anywhere (a chunked CSV keeps one header)."""

from __future__ import annotations

from click.testing import CliRunner
import pandas as pd

from boresight.cli import main
from boresight.klv.st0102 import decode_security, encode_security
from boresight.klv.st0601 import decode_stream, encode_packet

SECURITY = {
    "classification": "UNCLASSIFIED",
    "cc_coding_method": 7,
    "classifying_country": "//USA",
    "caveats": "FOUO",
    "releasing_instructions": "CAN GBR USA",
    "oc_coding_method": 7,
    "object_country_codes": "US;CA",
    "version": 12,
}


def packets(n: int, every: int):
    base = {
        "sensor_lat_deg": 34.0,
        "sensor_lon_deg": 108.0,
        "sensor_true_alt_m_msl": 5000.0,
        "platform_heading_deg": 90.0,
        "platform_pitch_deg": 0.0,
        "platform_roll_deg": 0.0,
        "sensor_rel_az_deg": 270.0,
        "sensor_rel_el_deg": -20.0,
        "sensor_rel_roll_deg": 0.0,
        "sensor_hfov_deg": 5.0,
        "sensor_vfov_deg": 2.8,
        "leap_seconds": 37,
    }
    out = b""
    for k in range(n):
        values = {"precision_time_us": 1_800_000_000_000_000 + 200_000 * k, **base}
        sec = encode_security(SECURITY) if k % every == every - 1 else None
        out += encode_packet(values, security=sec)
    return out


def test_round_trip():
    got = decode_security(encode_security(SECURITY))
    assert got == {f"security_{k}": v for k, v in SECURITY.items()}


def test_klv_passes_security_through_on_every_row(tmp_path):
    """Tag 48 in every 3rd packet (not the first): every row has the columns, the values where sent."""
    (tmp_path / "s.klv").write_bytes(packets(9, 3))
    assert len(decode_stream(packets(9, 3))[0]) == 9
    r = CliRunner().invoke(main, ["klv", str(tmp_path / "s.klv"), "-o", str(tmp_path / "f.csv")])
    assert r.exit_code == 0, r.output
    t = pd.read_csv(tmp_path / "f.csv", keep_default_na=False)
    assert len(t) == 9
    sent = t["klv_security_classification"] == "UNCLASSIFIED"
    assert sent.tolist() == [k % 3 == 2 for k in range(9)]
    assert set(t.loc[sent, "klv_security_releasing_instructions"]) == {"CAN GBR USA"}
    assert set(t.loc[sent, "klv_security_object_country_codes"]) == {"US;CA"}
    assert (t.loc[~sent, "klv_security_caveats"] == "").all()
