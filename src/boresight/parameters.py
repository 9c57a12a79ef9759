"""THE registry of the sensor model's error parameters (docs/model.md §4).

Each parameter is written down once, here: its name, size, the TOML table
and key it lives under, its unit in files, the factor to internal SI/radian
units, and the names of its components.  The sensor file reader/writer, the
rotation chain and the estimator's ``--free`` list all read this table; a
parameter added here appears in all three.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

__all__ = ["Parameter", "PARAMETERS", "BY_NAME", "parameter"]

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class Parameter:
    """One group of error parameters that the estimator can fix or free together.

    Attributes
    ----------
    name : str
        Registry name, e.g. ``"boresight"``.
    components : tuple of str
        Names of the scalar components, in order.
    table, key : str
        Where it lives in the sensor TOML file (``[table] key = [...]``).
    file_unit : str
        Unit in files and reports (``px``, ``ppm``, ``m``, ``deg``).
    to_internal : float
        Multiply a file value by this to get the internal value (rad, m, px, 1).
    where : str
        Where it acts in the chain (docs/model.md section), for docs and reports.
    limit : float
        Largest magnitude a file may give a component (file unit): beyond it the value is a unit mix-up or
        garbage (a lever arm of 1e30 m, a boresight of 1e300°), refused by the sensor reader.
    """

    name: str
    components: tuple[str, ...]
    table: str
    key: str
    file_unit: str
    to_internal: float
    where: str
    limit: float = math.inf

    @property
    def size(self) -> int:
        return len(self.components)


PARAMETERS: tuple[Parameter, ...] = (
    Parameter(
        "principal_point",
        ("dc_u", "dc_v"),
        "camera",
        "principal_point_offset_px",
        "px",
        1.0,
        "§3 c = image centre + (Δc_u, Δc_v)",
        1e5,
    ),
    Parameter(
        "focal_scale", ("s_f",), "camera", "focal_scale_ppm", "ppm", 1e-6, "§4 f → f·(1 + s_f)", 5e5
    ),
    Parameter(
        "lever_arm",
        ("x", "y", "z"),
        "pos",
        "lever_arm_m",
        "m",
        1.0,
        "§5 antenna → projection centre, body frame",
        1000.0,
    ),
    Parameter(
        "boresight",
        ("yaw", "pitch", "roll"),
        "pos",
        "boresight_deg",
        "deg",
        _DEG,
        "§4 body_from_housing = R(Φy, Φp, Φr)",
        360.0,
    ),
    Parameter(
        "attitude_bias",
        ("yaw", "pitch", "roll"),
        "pos",
        "attitude_bias_deg",
        "deg",
        _DEG,
        "§4 ned_from_body′ = R(δy, δp, δr)·ned_from_body",
        360.0,
    ),
    Parameter(
        "gimbal_misalignment",
        ("alpha", "beta"),
        "gimbal",
        "misalignment_deg",
        "deg",
        _DEG,
        "§4 housing_from_gimbal′ = Rx(δα)·Ry(δβ)·housing_from_gimbal",
        360.0,
    ),
    Parameter(
        "gimbal_offset",
        ("alpha0", "beta0"),
        "gimbal",
        "offset_deg",
        "deg",
        _DEG,
        "§2 angle = scale·raw + offset (first two gimbal axes)",
        360.0,
    ),
    Parameter(
        "time_offset",
        ("dt",),
        "pos",
        "time_offset_s",
        "s",
        1.0,
        "POS pose at the image's time + Δt (with a trajectory; docs/calibration.md)",
        3600.0,
    ),
)

BY_NAME: dict[str, Parameter] = {p.name: p for p in PARAMETERS}


def parameter(name: str) -> Parameter:
    """Look up a parameter by name, with an error that lists the known names."""
    try:
        return BY_NAME[name]
    except KeyError:
        from boresight.errors import InputError

        raise InputError(
            f"unknown parameter {name!r}; expected one of: {', '.join(BY_NAME)}"
        ) from None
