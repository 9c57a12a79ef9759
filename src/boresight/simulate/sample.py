"""The sample kit (``boresight sample DIR``): every file the README's Quick start uses, consistent with each
other and made here, offline — so that each command there runs as written on a fresh clone.

One scene: a 20 km fractal DEM (30 m posts, MSL heights on EGM96) north of a 10 s eastbound flight at
5 000 m MSL; an az-el turret camera looks north at the terrain 15–25 km away (≈ 75° off nadir).  From it:

| file | what |
|---|---|
| ``dem.tif`` | the DEM, GeoTIFF, heights MSL (``--dem-datum egm96``), void-free |
| ``flight.klv`` | the flight's MISB ST 0601 packets (5 Hz; tags 2, 136 — MISP time —, pose, az/el, FOV, frame centre; a VMTI detection in tag 74) |
| ``flight.ts`` | the same packets in an MPEG-TS beside a 320 × 180 video at 25 fps |
| ``sensor.toml`` | the camera (az-el, the video's size, the KLV's field of view) |
| ``frames.csv``, ``frames.parquet`` | the packets as frames: image centre and corners (``boresight klv --points all``) |
| ``points.csv`` | the frame centres on the DEM, to ``project`` back into the frames |
| ``pos.csv`` | the platform trajectory at 10 Hz (a POS file for ``--trajectory``) |
| ``gcps.csv`` | GCP observations: 6 surveyed points on the terrain imaged from 36 stills on two orbits (15 and 5 km) by the *true* camera, whose boresight is off by (0.02°, −0.015°, 0.01°) from ``sensor.toml`` (0.3 px noise) — ``calibrate --free boresight`` recovers it |

With ``ground=True`` (``boresight sample DIR --ground``) also:

| file | what |
|---|---|
| ``reference.tif`` | a reference orthoimage: the real Landsat 5 TM band 3 crop shipped in the package (public domain, USGS), georeferenced onto this terrain (UTM 49N, mirrored to cover it; not where it was taken) |
| ``ground.ts`` | a video that looks like ground: one 320 × 180 frame per KLV packet (H.264, 5 fps, the same packets), each rendered from ``reference.tif`` over ``dem.tif`` through the *true* camera, lit by another sun (135°/40°), hazy (60 km), blurred and noisy — ``register --video ground.ts`` + ``calibrate`` recover the boresight from it |
"""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["write_sample", "SAMPLE_FILES"]

SAMPLE_FILES = (
    "dem.tif",
    "flight.klv",
    "flight.ts",
    "sensor.toml",
    "frames.csv",
    "frames.parquet",
    "points.csv",
    "pos.csv",
    "gcps.csv",
)
#: the installation error the GCP observations carry (what `calibrate` recovers) and their pixel noise
TRUE_BORESIGHT_DEG = (0.02, -0.015, 0.01)
GCP_NOISE_PX = 0.3
WIDTH, HEIGHT, HFOV_DEG = 320, 180, 3.0
RATE_HZ, DURATION_S, FPS = 5.0, 10.0, 25
T0 = dt.datetime(2026, 6, 1, 10, 0, 0, tzinfo=dt.UTC)
TAI_MINUS_UTC = 37  # at T0


def _dem(directory: Path, seed: int):
    """The DEM GeoTIFF (MSL heights, north-up) and the boresight DEM read back from it."""
    from boresight.simulate.terrain import fractal_heights
    from boresight.terrain import read_dem
    from boresight.terrain.dem import write_dem_geotiff

    post_m, size_km, lat0, lon0 = 30.0, 20.0, 34.0, 108.0
    n = int(round(size_km * 1000.0 / post_m)) + 1
    dlat = post_m / 111_320.0
    dlon = post_m / (111_320.0 * math.cos(math.radians(lat0)))
    h = (600.0 + fractal_heights(n, n, 900.0, seed)).astype(np.float32)  # row 0 south
    path = write_dem_geotiff(
        directory / "dem.tif", h, lat0, lon0, dlat, dlon, tags={"VERTICAL_DATUM": "EGM96 (MSL)"}
    )
    return path, read_dem(path, datum="egm96")


def _poses(t):
    """Platform (lat, lon, h_msl) deg/m along the flight, and the ground point the turret tracks."""
    lat = np.full_like(t, 33.95)
    lon = 108.05 + 0.00065 * t  # ≈ 60 m/s east
    h_msl = np.full_like(t, 5000.0)
    aim_lat = np.full_like(t, 34.085)
    aim_lon = 108.08 + 0.0025 * t  # the turret sweeps slowly east over the ridges
    return lat, lon, h_msl, aim_lat, aim_lon


def _turret(lat, lon, h, tlat, tlon, th, heading_deg):
    """Sensor-relative azimuth and elevation (deg) pointing from (lat, lon, h) at the target (ellipsoidal)."""
    from boresight.geodesy import geodetic2ecef
    from boresight.geodesy.conversions import ecef_from_ned

    r = np.radians
    c = geodetic2ecef(r(lat), r(lon), h)
    p = geodetic2ecef(r(tlat), r(tlon), th)
    ned = np.einsum("nji,nj->ni", ecef_from_ned(r(lat), r(lon)), p - c)
    az = np.degrees(np.arctan2(ned[:, 1], ned[:, 0]))
    el = np.degrees(np.arctan2(-ned[:, 2], np.hypot(ned[:, 0], ned[:, 1])))
    return np.mod(az - heading_deg, 360.0), el


def _packets(dem, geoid, with_centre=None, targets=None):
    """The ST 0601 packets' values (and their VMTI sets) at 5 Hz."""
    t = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    lat, lon, h_msl, alat, alon = _poses(t)
    r = np.radians
    h = geoid.ellipsoidal(r(lat), r(lon), h_msl)
    ah, _ = dem.height(r(alat), r(alon))
    az, el = _turret(lat, lon, h, alat, alon, ah, 90.0)
    out = []
    for k in range(t.size):
        utc = T0 + dt.timedelta(seconds=float(t[k]))
        misp_us = int(round(utc.timestamp() * 1e6)) + TAI_MINUS_UTC * 1_000_000
        v = {
            "precision_time_us": misp_us,
            "leap_seconds": -TAI_MINUS_UTC,
            "platform_heading_deg": 90.0,
            "platform_pitch_deg": 0.0,
            "platform_roll_deg": 0.0,
            "sensor_lat_deg": float(lat[k]),
            "sensor_lon_deg": float(lon[k]),
            "sensor_true_alt_m_msl": float(h_msl[k]),
            "sensor_hfov_deg": HFOV_DEG,
            "sensor_vfov_deg": 2
            * math.degrees(math.atan(math.tan(math.radians(HFOV_DEG / 2)) * HEIGHT / WIDTH)),
            "sensor_rel_az_deg": float(az[k]),
            "sensor_rel_el_deg": float(el[k]),
            "sensor_rel_roll_deg": 0.0,
            "uas_ls_version": 17,
        }
        if with_centre is not None:
            v.update(with_centre[k])
        out.append((t[k], v, None if targets is None else targets[k]))
    return out


#: the ground video's look: the frames' sun (the reference carries the Landsat scene's own), haze, blur, noise
GROUND_SUN, GROUND_HAZE_KM, GROUND_BLUR_PX, GROUND_NOISE = (135.0, 40.0), 60.0, 0.7, 2.0


def write_sample(directory, seed: int = 1, ground: bool = False) -> dict:
    """Write the sample kit into *directory* (created); returns {file name: path}.  Deterministic for a seed.

    *ground*: also the reference orthoimage and the rendered video (``reference.tif``, ``ground.ts``)."""
    from boresight.defaults import atmosphere
    from boresight.geodesy.geoid import egm96
    from boresight.geolocate import locate, project
    from boresight.io.atomic import atomic_path
    from boresight.io.sensor_toml import write_sensor
    from boresight.klv.frames import frames_from_packets, packet_poses, sensor_for_klv
    from boresight.klv.st0601 import decode_stream, encode_packet
    from boresight.klv.st0903 import encode_vmti
    from boresight.sensor import Frames

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    geoid = egm96()
    dem_path, dem = _dem(d, seed)
    atm = atmosphere("standard")
    # 1. the packets without their frame centre, decoded as boresight reads them …
    first = b"".join(encode_packet(v) for _, v, _ in _packets(dem, geoid))
    packets, problems = decode_stream(first)
    assert not problems and packets
    sensor = sensor_for_klv(WIDTH, HEIGHT, packets[0].values["sensor_hfov_deg"])
    # the sample's camera: its [noise] is the simulated world's own (stated), not a KLV-derived default
    from dataclasses import replace as _with

    sensor = _with(sensor, noise=_with(sensor.noise, source="stated"))
    poses = packet_poses(packets, geoid, time_scale="misp")
    frames = Frames.from_degrees(
        poses["lat_deg"].to_numpy(float),
        poses["lon_deg"].to_numpy(float),
        poses["h_m"].to_numpy(float),
        poses["yaw_deg"].to_numpy(float),
        poses["pitch_deg"].to_numpy(float),
        poses["roll_deg"].to_numpy(float),
        np.stack([poses[c].to_numpy(float) for c in ("az_deg", "el_deg", "sroll_deg")], axis=1),
        (WIDTH - 1) / 2.0,
        (HEIGHT - 1) / 2.0,
    )
    # 2. … their image centres on the DEM (the frame centre tags 21/23–25), and a vehicle on the road east
    centre = locate(sensor, frames, dem=dem, refraction=atm)
    assert np.all(centre.ok), "the sample's frame centres must all reach the DEM"
    h_msl_c = geoid.orthometric(centre.lat, centre.lon, centre.h)
    t = np.arange(len(packets)) / RATE_HZ
    car_lat, car_lon = (
        centre.lat + np.radians(0.0012),
        centre.lon + np.radians(0.0008 + 0.00002 * t),
    )
    car_h, _ = dem.height(car_lat, car_lon)
    px = project(sensor, frames, car_lat, car_lon, car_h, refraction=atm, dem=dem)
    centres, targets = [], []
    for k in range(len(packets)):
        centres.append(
            {
                "slant_range_m": float(centre.slant_range[k]),
                "frame_center_lat_deg": float(np.degrees(centre.lat[k])),
                "frame_center_lon_deg": float(np.degrees(centre.lon[k])),
                "frame_center_elev_m_msl": float(h_msl_c[k]),
            }
        )
        seen = px.status[k] == 0
        col, row = int(round(px.u[k])) + 1, int(round(px.v[k])) + 1
        targets.append(
            encode_vmti(
                [(1, col, row, (col - 3, row - 2, col + 3, row + 2), 90)] if seen else [],
                WIDTH,
                HEIGHT,
                precision_time_us=packets[k].values["precision_time_us"],
                frame_number=int(round(t[k] * FPS)),
            )
        )
    stream = [
        (tk, encode_packet(v, vmti))
        for tk, v, vmti in _packets(dem, geoid, with_centre=centres, targets=targets)
    ]
    with atomic_path(d / "flight.klv") as tmp:
        tmp.write_bytes(b"".join(p for _, p in stream))
    _write_ts(d / "flight.ts", stream)
    write_sensor(sensor, d / "sensor.toml")
    # 3. the tables: frames (centre + corners, as `klv --points all`), points, trajectory
    final, _ = decode_stream((d / "flight.klv").read_bytes())
    table = frames_from_packets(final, WIDTH, HEIGHT, points="all", geoid=geoid, time_scale="misp")
    table.to_csv(d / "frames.csv", index=False)
    table.to_parquet(d / "frames.parquet", index=False)
    pts = pd.DataFrame(
        {
            "frame_id": poses["frame_id"],
            "target_lat_deg": np.round(np.degrees(centre.lat), 9),
            "target_lon_deg": np.round(np.degrees(centre.lon), 9),
            "target_h_m": np.round(centre.h, 3),
        }
    )
    pts.to_csv(d / "points.csv", index=False)
    tt = np.arange(0.0, DURATION_S + 1e-9, 0.1)
    lat, lon, h_msl, _, _ = _poses(tt)
    pos = pd.DataFrame(
        {
            "time": [
                (T0 + dt.timedelta(seconds=float(x))).isoformat(timespec="milliseconds") for x in tt
            ],
            "lat_deg": lat,
            "lon_deg": lon,
            "h_msl_m": h_msl,
            "yaw_deg": 90.0,
            "pitch_deg": 0.0,
            "roll_deg": 0.0,
        }
    )
    pos.to_csv(d / "pos.csv", index=False)
    _gcps(d, sensor, poses, frames, centre, dem, atm, seed)
    out = {name: d / name for name in SAMPLE_FILES}
    if ground:
        out.update(_ground(d, sensor, frames, dem, atm, stream, seed))
    return out


def sample_reference(dem):
    """The Landsat crop shipped in the package, georeferenced onto the sample's terrain: its centre at the
    turret's mid-flight aim point, mirrored on every side to cover the whole DEM (UTM zone 49N, 30 m)."""
    from importlib.resources import files

    from affine import Affine
    from pyproj import Transformer
    import rasterio

    from boresight.register.reference import reference_from_array

    with rasterio.open(files("boresight") / "data" / "landsat5_tm_b3.tif") as src:
        data = src.read(1).astype(np.float32)
    # a linear stretch of the DN (mostly forest: 13–34 between the 1st and 99th percentiles) to 8 bits
    lo, hi = np.percentile(data, [1, 99])
    data = np.clip(20.0 + (data - lo) * (215.0 / (hi - lo)), 0, 255).round()
    rows, cols = data.shape
    big = np.pad(data, ((rows, rows), (cols, cols)), mode="symmetric")
    _, _, _, aim_lat, aim_lon = _poses(np.array([DURATION_S / 2]))
    xc, yc = Transformer.from_crs("EPSG:4326", "EPSG:32649", always_xy=True).transform(
        aim_lon[0], aim_lat[0]
    )
    px = 30.0
    transform = Affine.translation(
        xc - big.shape[1] * px / 2, yc + big.shape[0] * px / 2
    ) @ Affine.scale(px, -px)
    return reference_from_array(big, transform, "EPSG:32649", ["B3"], 0.0, "Landsat 5 TM B3 (USGS)")


def _ground(d: Path, sensor, frames, dem, atm, stream, seed) -> dict:
    """reference.tif and ground.ts (see the module's docstring)."""
    import rasterio

    from boresight.io.atomic import atomic_path
    from boresight.register.render import Look, render

    ref = sample_reference(dem)
    with atomic_path(d / "reference.tif") as tmp:
        with rasterio.open(tmp, "w", driver="GTiff", width=ref.data.shape[2], height=ref.data.shape[1],
                           count=1, dtype="uint8", crs=ref.crs, transform=ref.transform,
                           compress="deflate") as dst:  # fmt: skip
            dst.write(ref.data[:1].astype(np.uint8))
            dst.set_band_description(1, "B3")
    true = sensor.with_values_deg(boresight=list(TRUE_BORESIGHT_DEG))
    images = []
    for k in range(len(frames)):
        look = Look(GROUND_SUN[0], GROUND_SUN[1], 0.5, GROUND_HAZE_KM, None, GROUND_BLUR_PX, GROUND_NOISE,
                    seed * 1000 + k)  # fmt: skip
        img = render(true, frames.take([k]), ref, dem, look=look, refraction=atm).image
        images.append(
            np.clip(np.rint(img * 2.0), 0, 255).astype(np.uint8)
        )  # DN 11–92 → the 8-bit range
    _write_ground_ts(d / "ground.ts", stream, images)
    return {"reference.tif": d / "reference.tif", "ground.ts": d / "ground.ts"}


def _write_ground_ts(path: Path, stream, images) -> None:
    """An MPEG-TS: the rendered frames as H.264 at 5 fps, each at its KLV packet's time, and the packets."""
    from fractions import Fraction

    import av

    from boresight.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        container = av.open(str(tmp), "w", format="mpegts")
        vs = container.add_stream("libx264", rate=Fraction(int(RATE_HZ), 1))
        vs.width, vs.height, vs.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        vs.options = {"crf": "12", "preset": "veryfast", "g": "10", "bf": "0"}
        ds = container.add_data_stream(codec_name="klv")
        tb = Fraction(1, 90000)
        for (tk, packet), img in zip(stream, images):
            pts = int(round(float(tk) * 90000))
            frame = av.VideoFrame.from_ndarray(
                np.repeat(img[:, :, None], 3, axis=2), format="rgb24"
            )
            frame.pts, frame.time_base = pts, tb
            for pkt in vs.encode(frame):
                container.mux(pkt)
            pkt = av.Packet(packet)
            pkt.stream, pkt.time_base = ds, tb
            pkt.pts = pkt.dts = pts
            container.mux(pkt)
        for pkt in vs.encode():
            container.mux(pkt)
        container.close()


def _gcps(d: Path, sensor, poses, frames, centre, dem, atm, seed):
    """GCP observations: 6 surveyed points within 300 m of a spot on the terrain, imaged by the *true*
    camera from 36 stills on two orbits around it (15 km at 5 000 m MSL and 5 km at 7 000 m, every 10° of
    heading: a straight leg at one tilt would not separate the boresight's axes)."""
    from boresight.geodesy.geoid import egm96
    from boresight.geolocate import project
    from boresight.sensor import Frames

    rng = np.random.default_rng(seed)
    true = sensor.with_values_deg(boresight=list(TRUE_BORESIGHT_DEG))
    k = len(poses) // 2
    spot_lat, spot_lon = float(centre.lat[k]), float(centre.lon[k])
    m = np.radians(1 / 111_320.0)
    off = np.array([(0, 0), (150, -200), (-120, 250), (240, 160), (-200, -130), (60, 300)], float)
    g_lat = spot_lat + off[:, 0] * m
    g_lon = spot_lon + off[:, 1] * m / math.cos(spot_lat)
    g_h, _ = dem.height(g_lat, g_lon)
    bearing = np.radians(np.arange(0.0, 360.0, 10.0))
    radius = np.where(np.arange(bearing.size) % 2, 5_000.0, 15_000.0)  # two orbits: two tilts
    p_lat = spot_lat + radius * np.cos(bearing) * m
    p_lon = spot_lon + radius * np.sin(bearing) * m / math.cos(spot_lat)
    p_h = egm96().ellipsoidal(p_lat, p_lon, np.where(radius > 10_000, 5000.0, 7000.0))
    heading = np.degrees(np.mod(bearing + np.pi / 2, 2 * np.pi))  # flying the orbit clockwise
    spot_h, _ = dem.height(np.array([spot_lat]), np.array([spot_lon]))
    az, el = _turret(np.degrees(p_lat), np.degrees(p_lon), p_h, np.full(bearing.size, np.degrees(spot_lat)),
                     np.full(bearing.size, np.degrees(spot_lon)), np.full(bearing.size, spot_h[0]), heading)  # fmt: skip
    rows = []
    for j in range(bearing.size):
        f = Frames.from_degrees(
            np.degrees(p_lat[j]), np.degrees(p_lon[j]), p_h[j], heading[j], 0.0, 0.0,
            [az[j], el[j], 0.0], 0.0, 0.0,
        )  # fmt: skip
        f = f.take(np.zeros(g_lat.size, dtype=int))
        p = project(true, f, g_lat, g_lon, g_h, refraction=atm, dem=dem)
        for i in np.flatnonzero(p.status == 0):
            rows.append(
                {
                    "frame_id": f"S{j:02d}",
                    "lat_deg": round(float(np.degrees(p_lat[j])), 9),
                    "lon_deg": round(float(np.degrees(p_lon[j])), 9),
                    "h_m": round(float(p_h[j]), 3),
                    "yaw_deg": round(float(heading[j]), 6),
                    "pitch_deg": 0.0,
                    "roll_deg": 0.0,
                    "az_deg": round(float(az[j]), 6),
                    "el_deg": round(float(el[j]), 6),
                    "sroll_deg": 0.0,
                    "u_px": round(float(p.u[i] + rng.normal(0, GCP_NOISE_PX)), 3),
                    "v_px": round(float(p.v[i] + rng.normal(0, GCP_NOISE_PX)), 3),
                    "gcp_id": f"G{i + 1}",
                    "gcp_lat_deg": round(float(np.degrees(g_lat[i])), 9),
                    "gcp_lon_deg": round(float(np.degrees(g_lon[i])), 9),
                    "gcp_h_m": round(float(g_h[i]), 3),
                }
            )
    pd.DataFrame(rows).to_csv(d / "gcps.csv", index=False)


def _write_ts(path: Path, stream) -> None:
    """An MPEG-TS: a 320 × 180 MPEG-2 video at 25 fps (a grey ramp, the frame number in a white bar) and the
    KLV packets as an asynchronous KLV data stream at their times (PyAV's muxer, FFmpeg's libraries)."""
    from boresight.simulate.media import write_klv_ts

    ramp = (np.arange(WIDTH)[None, :, None] * 200 // (WIDTH - 1)).astype(np.uint8)

    def picture(i):
        img = np.repeat(np.repeat(ramp, HEIGHT, axis=0), 3, axis=2)
        img[:12, : int((i + 1) * WIDTH / (DURATION_S * FPS))] = 255
        return img

    # the video ends with the last packet: every frame has metadata around it
    write_klv_ts(path, [(float(tk), p) for tk, p in stream], WIDTH, HEIGHT, FPS, picture)
