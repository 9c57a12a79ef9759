"""A registration scene on real data: a real Landsat 5 TM crop draped over a real SRTM DTED1 tile.

The imagery (Pará, Brazil) and the DEM (São Tomé) are **not of the same place**: the crop is georeferenced
here onto the DEM's relief (its centre put at :data:`CENTRE_DEG`, in UTM zone 32N, 30 m pixels as shot).  The
true DEM is the tile with its voids filled from their nearest posts; the reference DEM a user would have is
that DEM smoothed and with noise added (not the truth); the reference orthoimage is the crop lit by another
sun than the frames'.  Frames look at the crop's centre from ≈ 45 km at ≥ 75° off nadir.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path

import numpy as np

__all__ = [
    "CENTRE_DEG",
    "RegistrationScene",
    "registration_scene",
    "scene_camera",
    "frame_at",
    "shaded",
    "LOOKS",
    "frame_look",
    "reference_of",
    "flight",
    "write_scene",
]

#: where the Landsat crop's centre is put on the DTED tile n00_e006 (São Tomé: 82–1360 m of relief around)
CENTRE_DEG = (0.215, 6.615)
#: the frames' look: 640 × 480 pixels, 3.0° horizontal field of view
WIDTH, HEIGHT, HFOV_DEG = 640, 480, 3.0
LANDSAT = "imagery/landsat5_tm_1988/LT52240631988227CUB02_B{band}.TIF"
DTED = "dem/n00_e006_3arc_v2.dt1"


@dataclass(frozen=True)
class RegistrationScene:
    """Everything a registration test needs (see the module's docstring).

    Attributes
    ----------
    dem_true, dem_reference : boresight.terrain.DEM
        The terrain the frames are rendered on; the user's DEM (smoothed + noise; its ``sigma_h`` the RMS of
        its difference from the truth over the crop).
    albedo : dict of int to Reference
        The Landsat bands as the ground's albedo (band number → reference, georeferenced onto the DEM).
    target_lat, target_lon, target_h : float
        The crop's centre (rad, rad, m ellipsoidal).
    """

    dem_true: object
    dem_reference: object
    albedo: dict
    target_lat: float
    target_lon: float
    target_h: float


def scene_camera(width=WIDTH, height=HEIGHT, hfov_deg=HFOV_DEG):
    """The frames' camera: *width* × *height* pixels of 10 µm, *hfov_deg* horizontal field of view."""
    from boresight.camera import Camera

    f_mm = 0.5 * width * 0.010 / math.tan(math.radians(hfov_deg) / 2)
    return Camera.from_focal_mm(width, height, f_mm, 10.0)


def _fill_voids(h: np.ndarray) -> np.ndarray:
    from scipy.ndimage import distance_transform_edt

    bad = ~np.isfinite(h)
    if not np.any(bad):
        return h
    _, (ii, jj) = distance_transform_edt(bad, return_indices=True)
    return h[ii, jj]


def registration_scene(
    data_dir,
    bands=(3, 4),
    smooth_posts: float = 1.5,
    noise_m: float = 4.0,
    seed: int = 7,
    half_deg=0.2,
) -> RegistrationScene:
    """The scene from the shared data directory *data_dir* (``imagery/landsat5_tm_1988``, ``dem/``).

    The reference DEM is the true DEM smoothed (Gaussian, *smooth_posts* posts) plus white noise (*noise_m*,
    seeded).  Only a window of ±*half_deg* around the centre is kept.
    """
    from affine import Affine
    from pyproj import Transformer
    import rasterio
    from scipy.ndimage import gaussian_filter

    from boresight.register.reference import reference_from_array
    from boresight.terrain import read_dem
    from boresight.terrain.dem import DEM

    data_dir = Path(data_dir)
    tile = read_dem(data_dir / DTED, datum="egm96")
    lat_c, lon_c = (math.radians(x) for x in CENTRE_DEG)
    i0 = int(round((lat_c - math.radians(half_deg) - tile.lat0) / tile.dlat))
    j0 = int(round((lon_c - math.radians(half_deg) - tile.lon0) / tile.dlon))
    n = int(round(2 * math.radians(half_deg) / tile.dlat)) + 1
    i0, j0 = max(i0, 0), max(j0, 0)
    h = _fill_voids(tile.h)[i0 : i0 + n, j0 : j0 + n].copy()
    lat0, lon0 = tile.lat0 + i0 * tile.dlat, tile.lon0 + j0 * tile.dlon
    true = DEM(h, lat0, lon0, tile.dlat, tile.dlon, "egm96", "DTED1 n00_e006 (voids filled)", 0.0)
    rng = np.random.default_rng(seed)
    h_ref = gaussian_filter(h, smooth_posts, mode="nearest") + rng.normal(0.0, noise_m, h.shape)

    to_utm = Transformer.from_crs("EPSG:4326", "EPSG:32632", always_xy=True)
    albedo = {}
    for b in bands:
        with rasterio.open(data_dir / LANDSAT.format(band=b)) as src:
            data = src.read(1, masked=True).astype(np.float32).filled(np.nan)
            rows, cols = data.shape
            px = src.transform.a
        xc, yc = to_utm.transform(CENTRE_DEG[1], CENTRE_DEG[0])
        transform = Affine.translation(xc - cols * px / 2, yc + rows * px / 2) @ Affine.scale(
            px, -px
        )
        albedo[b] = reference_from_array(
            data, transform, "EPSG:32632", [f"B{b}"], 0.0, f"Landsat 5 TM B{b}"
        )
    # the crop's footprint decides the reference DEM's stated σ_h: its RMS error where the frames look
    a = albedo[bands[0]]
    rr, cc = np.mgrid[0 : a.data.shape[1], 0 : a.data.shape[2]]
    x, y = a.transform @ (cc.ravel() + 0.5, rr.ravel() + 0.5)
    lon_d, lat_d = Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True).transform(x, y)
    probe_true, _ = true.height(np.radians(lat_d), np.radians(lon_d))
    ref0 = DEM(h_ref, lat0, lon0, tile.dlat, tile.dlon, "egm96", "reference", 0.0)
    probe_ref, _ = ref0.height(np.radians(lat_d), np.radians(lon_d))
    sigma = float(np.sqrt(np.mean((probe_ref - probe_true) ** 2)))
    reference_dem = DEM(
        h_ref, lat0, lon0, tile.dlat, tile.dlon, "egm96",
        f"DTED1 smoothed {smooth_posts} posts + {noise_m} m noise", sigma,
    )  # fmt: skip
    th, _ = true.height(np.array([lat_c]), np.array([lon_c]))
    return RegistrationScene(true, reference_dem, albedo, lat_c, lon_c, float(th[0]))


def frame_at(scene: RegistrationScene, sensor, azimuth_deg: float, slant_km: float = 45.0,
             height_m: float = 10_500.0, aim_east_m: float = 0.0, aim_north_m: float = 0.0,
             relative_az_deg: float = 90.0):  # fmt: skip
    """A frame looking at the scene's centre (shifted by *aim_east_m*, *aim_north_m*) from *azimuth_deg* (the
    direction from the target to the platform), *slant_km* away at *height_m*: the platform flies level with
    the line of sight *relative_az_deg* to the right of its heading (90: side-looking; 45: forward oblique);
    the gimbal points through *sensor* (the nominal one).

    Returns (Frames, off-nadir angle in deg).
    """
    from boresight.geodesy import ecef2geodetic, ecef_from_ned, geodetic2ecef
    from boresight.sensor import Frames
    from boresight.simulate.oblique import point_gimbal

    lat_t, lon_t = scene.target_lat, scene.target_lon
    m_per_rad = 6_378_137.0
    lat_t = lat_t + aim_north_m / m_per_rad
    lon_t = lon_t + aim_east_m / (m_per_rad * math.cos(lat_t))
    th, _ = scene.dem_true.height(np.array([lat_t]), np.array([lon_t]))
    target = geodetic2ecef(lat_t, lon_t, float(th[0]))
    az = math.radians(azimuth_deg)
    # ground distance for the slant range, by a few fixed-point steps on the sphere
    dist = math.sqrt(max((slant_km * 1e3) ** 2 - (height_m - th[0]) ** 2, 1.0))
    for _ in range(20):
        ang = dist / 6_371_000.0
        lat_p = math.asin(
            math.sin(lat_t) * math.cos(ang) + math.cos(lat_t) * math.sin(ang) * math.cos(az)
        )
        lon_p = lon_t + math.atan2(
            math.sin(az) * math.sin(ang) * math.cos(lat_t),
            math.cos(ang) - math.sin(lat_t) * math.sin(lat_p),
        )
        p = geodetic2ecef(lat_p, lon_p, height_m)
        slant = float(np.linalg.norm(np.asarray(p) - np.asarray(target)))
        dist *= slant_km * 1e3 / slant
    d_ned = ecef_from_ned(lat_p, lon_p).T @ (np.asarray(target) - np.asarray(p)).reshape(3)
    off_nadir = math.degrees(math.acos(d_ned[2] / np.linalg.norm(d_ned)))
    los_az = math.atan2(d_ned[1], d_ned[0])
    yaw = los_az - math.radians(relative_az_deg)
    la, lo, hh = ecef2geodetic(np.asarray(p).reshape(1, 3))
    g = point_gimbal(
        sensor,
        la,
        lo,
        hh,
        np.array([yaw]),
        np.zeros(1),
        np.zeros(1),
        np.asarray(target).reshape(1, 3),
    )
    cu, cv = sensor.camera.centre_px
    f = Frames(
        la, lo, hh, np.array([yaw]), np.zeros(1), np.zeros(1), g, np.array([cu]), np.array([cv])
    )
    return f, off_nadir


def shaded(reference, dem, sun_az_deg: float, sun_el_deg: float, ambient: float = 0.35):
    """*reference* (its first band) lit by a sun over *dem*: an orthoimage taken on another day."""
    from pyproj import Transformer

    from boresight.register.reference import reference_from_array
    from boresight.register.render import Look, lambert

    rows, cols = reference.data.shape[1:]
    rr, cc = np.mgrid[0:rows, 0:cols]
    x, y = reference.transform @ (cc.ravel() + 0.5, rr.ravel() + 0.5)
    lon, lat = Transformer.from_crs(reference.crs, "EPSG:4326", always_xy=True).transform(x, y)
    look = Look(sun_az_deg=sun_az_deg, sun_el_deg=sun_el_deg, ambient=ambient)
    factor = lambert(dem, np.radians(lat), np.radians(lon), look).reshape(rows, cols)
    return reference_from_array(
        reference.data[0] * factor, reference.transform, reference.crs, reference.band_names,
        reference.ce90_m, f"{reference.name} under sun {sun_az_deg:g}°/{sun_el_deg:g}°",
    )  # fmt: skip


#: the three looks of the registration tests: (azimuth from the target to the platform, the line of sight's
#: azimuth relative to the platform's heading), deg — side-looking, forward and aft oblique
LOOKS = ((0.0, 90.0), (120.0, 45.0), (240.0, 135.0))
#: the reference orthoimage's sun (the frames are lit by the Landsat scene's own, 61.97°/49.76°)
REFERENCE_SUN = (75.0, 52.0)
FRAME_SUN = (62.0, 50.0)
AMBIENT = 0.5


def frame_look(seed: int):
    """How the test frames look: the scene's sun, haze (60 km), blur (0.8 px), noise (1 DN), seeded."""
    from boresight.register.render import Look

    return Look(
        FRAME_SUN[0], FRAME_SUN[1], AMBIENT, haze_km=60.0, blur_px=0.8, noise=1.0, seed=seed
    )


def reference_of(scene: RegistrationScene, band: int = 3):
    """The reference orthoimage of *band*: the crop lit by :data:`REFERENCE_SUN` over the true DEM."""
    return shaded(scene.albedo[band], scene.dem_true, *REFERENCE_SUN, ambient=AMBIENT)


def flight(scene: RegistrationScene, sensor, times_s, offset_s: float = 0.0, speed_mps: float = 200.0,
           slant_km: float = 45.0, height_m: float = 10_500.0, azimuth_deg: float = 120.0):  # fmt: skip
    """A straight, level pass abeam of the scene's centre, side-looking: (frames as recorded — the pose of the
    POS at each image time, the gimbal angles that point the nominal *sensor* at the centre — and the frames
    as they were: the pose at each time + *offset_s*, the same gimbal angles), and the trajectory sampler
    ``pose(t) → Frames``."""
    from boresight.geodesy import ecef2geodetic, ecef_from_ned, geodetic2ecef
    from boresight.sensor import Frames
    from boresight.simulate.oblique import point_gimbal

    f0, _ = frame_at(scene, sensor, azimuth_deg, slant_km, height_m)
    lat0, lon0, h0, yaw0 = float(f0.lat[0]), float(f0.lon[0]), float(f0.h[0]), float(f0.yaw[0])
    p0 = np.asarray(geodetic2ecef(lat0, lon0, h0)).reshape(3)
    heading = ecef_from_ned(lat0, lon0) @ np.array([math.cos(yaw0), math.sin(yaw0), 0.0])

    def pose(t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        p = p0[None, :] + speed_mps * t[:, None] * heading[None, :]
        la, lo, hh = ecef2geodetic(p)
        hh = np.full_like(hh, h0)  # level: the height held, not the tangent line's climb
        return la, lo, hh, np.full(t.size, yaw0)

    times_s = np.asarray(times_s, dtype=float)
    la, lo, hh, yaw = pose(times_s)
    zero = np.zeros(times_s.size)
    target = np.asarray(geodetic2ecef(scene.target_lat, scene.target_lon, scene.target_h)).reshape(
        1, 3
    )
    g = point_gimbal(sensor, la, lo, hh, yaw, zero, zero, np.repeat(target, times_s.size, axis=0))
    cu, cv = sensor.camera.centre_px
    recorded = Frames(
        la, lo, hh, yaw, zero, zero, g, np.full(times_s.size, cu), np.full(times_s.size, cv)
    )
    la2, lo2, hh2, yaw2 = pose(times_s + offset_s)
    actual = Frames(la2, lo2, hh2, yaw2, zero, zero, g, recorded.u, recorded.v)
    return recorded, actual, pose


def write_scene(scene: RegistrationScene, directory, bands=(3, 4)) -> dict:
    """The scene's rasters as files a user would have: ``reference_b<N>.tif`` (the lit crop, UTM 32N),
    ``albedo_b<N>.tif``, ``dem_true.tif`` and ``dem_reference.tif`` (ellipsoidal heights, geographic).
    Returns {name: path}."""
    import rasterio

    from boresight.terrain.dem import write_dem_geotiff

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    out = {}
    for b in bands:
        for kind, ref in (("reference", reference_of(scene, b)), ("albedo", scene.albedo[b])):
            path = d / f"{kind}_b{b}.tif"
            with rasterio.open(path, "w", driver="GTiff", width=ref.data.shape[2], height=ref.data.shape[1],
                               count=1, dtype="float32", crs=ref.crs, transform=ref.transform,
                               nodata=float("nan")) as dst:  # fmt: skip
                dst.write(ref.data[:1])
                dst.set_band_description(1, ref.band_names[0])
            out[f"{kind}_b{b}"] = path
    for kind, dem in (("dem_true", scene.dem_true), ("dem_reference", scene.dem_reference)):
        path = d / f"{kind}.tif"
        write_dem_geotiff(path, dem.h, math.degrees(dem.lat0), math.degrees(dem.lon0), math.degrees(dem.dlat),
                          math.degrees(dem.dlon), tags={"VERTICAL_DATUM": "ellipsoid"})  # fmt: skip
        out[kind] = path
    return out
