"""boresight — where on Earth the thing in the pixel is, for long-range, high-obliquity airborne cameras.

The public API, numpy arrays in and out (radians and metres inside; the
``*_deg`` helpers and the file readers take degrees):

>>> import boresight as bs
>>> sensor = bs.SensorModel(bs.Camera.from_focal_mm(4096, 4096, 1000.0, 7.5))
>>> frames = bs.Frames.from_degrees(34.0, 108.0, 9000.0, yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0,
...                                 gimbal_deg=[75.0, 0.0], u_px=2047.5, v_px=2047.5)
>>> out = bs.locate(sensor, frames, height=1500.0)
>>> bs.status.names(out.status).tolist(), round(float(out.slant_range[0]))
(['ok'], 29219)
"""

from __future__ import annotations

__version__ = "0.1.0"

from boresight import status
from boresight.calibrate import estimate_linear, estimate_nonlinear
from boresight.camera import Camera
from boresight.errors import BoresightError, FileFormatError, InputError
from boresight.geolocate import Located, Projected, locate, locate_dem, locate_msl, project
from boresight.io import read_frames_csv, read_sensor, write_sensor
from boresight.orthorectify import Ortho, OrthoGrid, ortho
from boresight.parameters import PARAMETERS
from boresight.refraction import STANDARD, Atmosphere
from boresight.sensor import Frames, Noise, SensorModel
from boresight.terrain import DEM, dem_from_array, read_dem
from boresight.uncertainty import predict_uncertainty

__all__ = [
    "__version__",
    "Atmosphere",
    "DEM",
    "STANDARD",
    "dem_from_array",
    "estimate_linear",
    "estimate_nonlinear",
    "locate_dem",
    "locate_msl",
    "predict_uncertainty",
    "read_dem",
    "BoresightError",
    "Camera",
    "FileFormatError",
    "Frames",
    "InputError",
    "Located",
    "Noise",
    "Ortho",
    "OrthoGrid",
    "ortho",
    "PARAMETERS",
    "Projected",
    "SensorModel",
    "locate",
    "project",
    "read_frames_csv",
    "read_sensor",
    "status",
    "write_sensor",
]
