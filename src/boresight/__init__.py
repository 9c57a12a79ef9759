"""boresight — where on Earth the thing in the pixel is, for long-range, high-obliquity airborne cameras.

The public API, numpy arrays in and out (radians and metres inside; the
``*_deg`` helpers and the file readers take degrees):

>>> import boresight as bs
>>> sensor = bs.SensorModel(bs.Camera.from_focal_mm(4096, 4096, 1000.0, 7.5))
>>> frames = bs.Frames.from_degrees(34.0, 108.0, 9000.0, yaw_deg=0.0, pitch_deg=0.0, roll_deg=0.0,
...                                 gimbal_deg=[75.0, 0.0], u_px=2047.5, v_px=2047.5)
>>> out = bs.locate(sensor, frames, height=1500.0)         # refraction on (US-76), as on the command line
>>> bs.status.names(out.status).tolist(), round(float(out.slant_range[0]))
(['ok'], 29194)
>>> round(float(bs.locate(sensor, frames, height=1500.0, refraction=None).slant_range[0]))   # straight
29219
"""

from __future__ import annotations

__version__ = "0.1.0"

#: public name → the module that defines it, imported on first use (PEP 562): ``import boresight`` and the
#: command line load only what they use (the estimator's scipy is 0.8 s of a start-up otherwise)
_LAZY = {
    "estimate_linear": "boresight.calibrate",
    "estimate_nonlinear": "boresight.calibrate",
    "Camera": "boresight.camera",
    "BoresightError": "boresight.errors",
    "FileFormatError": "boresight.errors",
    "InputError": "boresight.errors",
    "Located": "boresight.geolocate",
    "Projected": "boresight.geolocate",
    "locate": "boresight.geolocate",
    "locate_dem": "boresight.geolocate",
    "locate_msl": "boresight.geolocate",
    "project": "boresight.geolocate",
    "read_frames_csv": "boresight.io",
    "read_sensor": "boresight.io",
    "write_sensor": "boresight.io",
    "Ortho": "boresight.orthorectify",
    "OrthoGrid": "boresight.orthorectify",
    "ortho": "boresight.orthorectify",
    "PARAMETERS": "boresight.parameters",
    "STANDARD": "boresight.refraction",
    "Atmosphere": "boresight.refraction",
    "Frames": "boresight.sensor",
    "Noise": "boresight.sensor",
    "SensorModel": "boresight.sensor",
    "DEM": "boresight.terrain",
    "DEMFile": "boresight.terrain",
    "dem_from_array": "boresight.terrain",
    "open_dem": "boresight.terrain",
    "read_dem": "boresight.terrain",
    "predict_uncertainty": "boresight.uncertainty",
    "status": "boresight.status",
    "video_frames": "boresight.pipeline.klv",
}


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'boresight' has no attribute {name!r}")
    import importlib

    mod = importlib.import_module(module)
    value = mod if module == f"boresight.{name}" else getattr(mod, name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "__version__",
    "video_frames",
    "Atmosphere",
    "DEM",
    "DEMFile",
    "STANDARD",
    "dem_from_array",
    "estimate_linear",
    "estimate_nonlinear",
    "locate_dem",
    "locate_msl",
    "open_dem",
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
