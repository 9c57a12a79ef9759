"""Test data factories shared by several test modules (imported as `from _factories import …`)."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner
import numpy as np

from boresight.cli import main
from boresight.sensor import Frames

DATA = Path(__file__).parent / "data"
SENSOR = str(DATA / "sensor_rp.toml")
FRAMES = str(DATA / "frames_rp.csv")


def run(*args, input=None):
    """The CLI in-process (click's CliRunner); exceptions propagate."""
    return CliRunner().invoke(main, [str(a) for a in args], input=input, catch_exceptions=False)


def locate_1200(frames, *extra):
    """``boresight locate`` of *frames* with the test sensor on h = 1200 m, no refraction."""
    return run(
        "locate",
        "--sensor",
        SENSOR,
        "--frames",
        frames,
        "--height",
        "1200",
        "--refraction",
        "none",
        *extra,
    )


def project_points(points, *extra):
    """``boresight project`` of a points file into the test frames, no refraction."""
    return run(
        "project",
        "--sensor",
        SENSOR,
        "--frames",
        FRAMES,
        "--points",
        points,
        "--refraction",
        "none",
        *extra,
    )


def random_frames(rng, n, sensor, max_att_deg=30.0, max_gimbal_deg=85.0):
    cam = sensor.camera
    lat = rng.uniform(-70, 70, n)
    lon = rng.uniform(-180, 180, n)
    h = rng.uniform(3000, 15000, n)
    yaw = rng.uniform(-180, 180, n)
    pitch = rng.uniform(-max_att_deg, max_att_deg, n)
    roll = rng.uniform(-max_att_deg, max_att_deg, n)
    if sensor.gimbal_type == "roll-pitch":
        g = np.c_[
            rng.uniform(-max_gimbal_deg, max_gimbal_deg, n),
            rng.uniform(-max_gimbal_deg, max_gimbal_deg, n) / 3,
        ]
    else:
        g = np.c_[
            rng.uniform(-180, 180, n), rng.uniform(-max_gimbal_deg, -5, n), rng.uniform(-10, 10, n)
        ]
    u = rng.uniform(-0.5, cam.width_px - 0.5, n)
    v = rng.uniform(-0.5, cam.height_px - 0.5, n)
    return Frames.from_degrees(lat, lon, h, yaw, pitch, roll, g, u, v)


def fan_of_rays(lat_deg, lon_deg, h_m, n, tilt_deg, az_deg, seed):
    """*n* rays from one point (ECEF origins, unit directions) at random tilts from the nadir and azimuths
    (uniform in the given (low, high) degree ranges)."""
    from boresight.geodesy import ecef_from_ned, geodetic2ecef

    rng = np.random.default_rng(seed)
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    o = np.broadcast_to(geodetic2ecef(lat, lon, h_m), (n, 3)).copy()
    tilt = np.radians(rng.uniform(*tilt_deg, n))
    az = np.radians(rng.uniform(*az_deg, n))
    d_ned = np.stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)], axis=1)
    return o, (ecef_from_ned(lat, lon) @ d_ned[..., None])[..., 0]


def look_cost(sensor, frames, x0, refraction, dem=None, sigma_h=None):
    """The triangulation's cost at x0 + dx (ECEF, m), written again for brute-force checks: the looks' whitened
    image residuals squared, plus ((h_DEM − h)/σ)² with a DEM prior."""
    import boresight as bs
    from boresight.calibrate.nonlinear import noise_whitening, whiten
    from boresight.geodesy import ecef2geodetic
    from boresight.jacobian import projection_jacobian

    def cost(dx):
        lat, lon, h = ecef2geodetic((x0 + dx)[None])
        p = bs.project(sensor, frames, lat, lon, h, refraction=refraction)
        jac = projection_jacobian(sensor, frames, lat, lon, h, [], engine="numba")
        r = whiten(
            np.stack([frames.u - p.u, frames.v - p.v], 1), *noise_whitening(sensor, jac.d_meas)
        )
        prior = 0.0
        if dem is not None:
            hp, _ = dem.height(lat, lon)
            prior = ((hp[0] - h[0]) / sigma_h) ** 2
        return float(np.sum(r**2) + prior)

    return cost


def wait_for_scheduler(proc, port: int, seconds: float = 60.0) -> None:
    """Block until the `dask scheduler` *proc* listens on 127.0.0.1:*port* — before any worker is started: a
    worker started earlier may bind that free port first (the scheduler then dies and the test hangs on a
    worker that answers in its place)."""
    import socket
    import time

    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the test's dask scheduler exited ({proc.returncode})")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(
        f"the test's dask scheduler did not listen on 127.0.0.1:{port} in {seconds:g} s"
    )


def oblique_over_relief(w: int):
    """The benchmark frame's scene at w² rays: 2 km of fractal relief (30 m posts, seed 3), a camera 10 km up
    looking 75° off nadir across it; (dem, sensor, frames)."""
    import boresight as bs
    from boresight.simulate.terrain import fractal_dem

    dem = fractal_dem(
        lat0_deg=34.0, lon0_deg=108.0, size_km=80.0, post_m=30.0, relief_m=2000.0, seed=3
    )
    sensor = bs.SensorModel(bs.Camera.from_focal_mm(w, w, 300.0 * w / 4096, 7.5), "roll-pitch")
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(w, dtype=float))
    lat0, lon0 = 34.0 + 40.0 / 111.32, 108.0 + 5.0 / (111.32 * np.cos(np.radians(34.0)))
    frames = bs.Frames.from_degrees(
        lat0, lon0, 10_000.0, 0.0, 0.0, 0.0, [-75.0, 0.0], uu.ravel(), vv.ravel()
    )
    return dem, sensor, frames


#: modules whose import a command-line run reports (:data:`CLI_REPORTING_IMPORTS`)
HEAVY_MODULES = ("numba", "pandas", "pyarrow")

#: runs the command line (argv after ``-c``), then says on stderr's last line which of HEAVY_MODULES it imported:
#: ``imported: numba,pandas`` (nothing after the colon: none)
CLI_REPORTING_IMPORTS = (
    "import runpy, sys\n"
    "sys.argv = ['boresight'] + sys.argv[1:]\n"
    "try:\n"
    "    runpy.run_module('boresight', run_name='__main__')\n"
    "except SystemExit as e:\n"
    "    code = e.code\n"
    "else:\n"
    "    code = 0\n"
    f"heavy = sorted(m for m in {HEAVY_MODULES!r} if m in sys.modules)\n"
    "print('imported:', ','.join(heavy), file=sys.stderr)\n"
    "sys.exit(code)\n"
)


def imported(stderr: str) -> set:
    """The HEAVY_MODULES a run of :data:`CLI_REPORTING_IMPORTS` imported, from its stderr."""
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("imported:"), stderr
    return set(filter(None, last.split(":", 1)[1].strip().split(",")))
