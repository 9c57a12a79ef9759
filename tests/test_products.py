"""GeoJSON (RFC 7946 rules checked explicitly), KML (parses, KML namespace), CoT (parses, ce/le), MGRS, footprints."""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET

from click.testing import CliRunner
import pandas as pd
import pytest

from boresight.cli import main


@pytest.fixture(scope="module")
def located(shared_data, tmp_path_factory):
    d = tmp_path_factory.mktemp("klv")
    r = CliRunner().invoke(
        main,
        [
            "klv",
            str(shared_data / "misb0601_sitrec/Truck.klv"),
            "--points",
            "all",
            "--sensor-out",
            str(d / "s.toml"),
            "-o",
            str(d / "f.csv"),
        ],
    )
    assert r.exit_code == 0
    text = (d / "f.csv").read_text().splitlines()
    # 20 packets (100 rows), and one broken row that must survive as invalid_input
    rows = text[:101]
    broken = rows[5].split(",")
    broken[0] = "BROKEN"
    broken[rows[0].split(",").index("lat_deg")] = "abc"
    rows.append(",".join(broken))
    (d / "small.csv").write_text("\n".join(rows) + "\n")
    return d


def _run(d, fmt, *extra):
    return CliRunner().invoke(
        main,
        [
            "locate",
            "--sensor",
            str(d / "s.toml"),
            "--frames",
            str(d / "small.csv"),
            "--height-from",
            "klv_frame_center_h_msl_m",
            "--format",
            fmt,
            *extra,
        ],
    )


def _ccw(ring):
    return sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(ring[:-1], ring[1:])) > 0


def test_geojson_follows_rfc7946(located):
    r = _run(located, "geojson", "--mgrs")
    assert r.exit_code == 1  # the broken row is reported …
    doc = json.loads(r.stdout)  # … and the document is still valid JSON (no NaN)
    assert doc["type"] == "FeatureCollection"
    feats = doc["features"]
    points = [f for f in feats if f["properties"].get("kind") != "footprint"]
    polys = [f for f in feats if f["properties"].get("kind") == "footprint"]
    assert len(points) == 101 and len(polys) == 20
    for f in points:
        assert f["type"] == "Feature" and set(f) == {"type", "geometry", "properties"}
        if f["properties"]["status"] == "ok":
            lon, lat, h = f["geometry"]["coordinates"]
            assert f["geometry"]["type"] == "Point"
            assert -180 <= lon <= 180 and -90 <= lat <= 90  # [lon, lat] order (RFC 7946 §3.1.1)
            assert 40.9 < lat < 41.3 and -105.1 < lon < -104.6  # Cheyenne: the order is not swapped
        else:
            assert f["geometry"] is None  # not located: null geometry, row kept
    assert sum(f["geometry"] is None for f in points) == 1
    for f in polys:
        ring = f["geometry"]["coordinates"][0]
        assert len(ring) == 5 and ring[0] == ring[-1]  # closed linear ring (§3.1.6)
        assert _ccw(ring)  # exterior ring counter-clockwise (§3.1.6)
    assert points[0]["properties"]["mgrs"].startswith("13TEF")


def test_kml_parses_with_namespace(located):
    r = _run(located, "kml")
    root = ET.fromstring(r.stdout.encode())
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    assert root.tag == "{http://www.opengis.net/kml/2.2}kml"
    placemarks = root.findall(".//k:Placemark", ns)
    assert len(placemarks) == 101 + 20
    coords = root.find(".//k:Point/k:coordinates", ns).text.split(",")
    lon, lat, alt = map(float, coords)
    assert (
        -105.1 < lon < -104.6 and 40.9 < lat < 41.3 and 1800 < alt < 2000
    )  # MSL altitude (frame ~1870 m)
    assert len(root.findall(".//k:Polygon", ns)) == 20


def test_cot_events_parse_and_carry_ce_le(located):
    r = _run(located, "cot")
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert len(lines) == 100  # one per located row; the broken row has no position
    for line in lines[:10]:
        ev = ET.fromstring(line)
        assert ev.tag == "event" and ev.get("version") == "2.0" and ev.get("type").startswith("a-")
        pt = ev.find("point")
        assert (
            float(pt.get("ce")) > 0
            and float(pt.get("le")) > 0
            and abs(float(pt.get("lat")) - 41.1) < 0.2
        )
        assert ev.get("stale") > ev.get("time")


def test_mgrs_round_trip(located):
    import mgrs

    r = _run(located, "csv", "--mgrs")
    t = pd.read_csv(io.StringIO(r.stdout))
    ok = t[t.status == "ok"].head(20)
    conv = mgrs.MGRS()
    for ref, lat, lon in zip(ok.mgrs, ok.target_lat_deg, ok.target_lon_deg):
        la, lo = conv.toLatLon(ref)
        assert abs(la - lat) * 111e3 < 1.5 and abs(lo - lon) * 84e3 < 1.5  # 1 m cells
