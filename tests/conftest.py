"""Shared fixtures: the external validation data in ../shared/data, seeded generators, sample sensors."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

# a first run's helper process (boresight._compile_ahead) is for the command line; the tests that exercise it
# turn it on themselves
os.environ.setdefault("BORESIGHT_COMPILE_AHEAD", "0")
# every job runs the engine it is given, whatever ran before it in this process (a small job in a process without
# numba yet runs numpy: boresight._numba.for_job); tests/test_numba_lazy.py runs the commands as a user's would
os.environ.setdefault("BORESIGHT_SMALL_JOB_ROWS", "0")

from boresight.camera import Camera
from boresight.sensor import SensorModel

REPO = Path(__file__).resolve().parents[1]


def _shared_data() -> Path | None:
    env = os.environ.get("BORESIGHT_SHARED_DATA")
    candidates = [Path(env)] if env else []
    candidates.append(REPO.parent / "shared" / "data")
    for c in candidates:
        if c.is_dir():
            return c
    return None


SHARED_DATA = _shared_data()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The external test data folder (``../shared/data``); skips where it is absent."""
    if SHARED_DATA is None:
        pytest.skip("external validation data ../shared/data not found (set BORESIGHT_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


@pytest.fixture
def plain_sensor() -> SensorModel:
    """4096 × 3072, f = 20 000 px, no errors, roll-pitch."""
    return SensorModel(Camera(4096, 3072, 20000.0, 20000.0), "roll-pitch")


def full_error_sensor(
    gimbal_type: str = "roll-pitch", distortion=(-0.08, 0.02, -0.003, 2e-4, -3e-4), mount=(90, "x")
) -> SensorModel:
    """Every §4 parameter non-zero, distortion and a detector mount: the hardest case for round trips."""
    cam = Camera(
        4096,
        3072,
        12000.0,
        12010.0,
        distortion=distortion,
        mount_rotation_deg=mount[0],
        mount_mirror=mount[1],
    )
    return SensorModel(cam, gimbal_type, encoder_scale=(1.0, 1.0)).with_values_deg(
        principal_point=[12.5, -7.25],
        focal_scale=[350.0],
        lever_arm=[0.8, -0.35, 1.6],
        boresight=[0.4, -0.25, 0.15],
        attitude_bias=[0.03, -0.015, 0.012],
        gimbal_misalignment=[0.01, -0.02],
        gimbal_offset=[0.05, -0.03],
    )


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """One line on how to get the external reference data, where it was absent and tests skipped for it."""
    if SHARED_DATA is None:
        skipped = len(terminalreporter.stats.get("skipped", []))
        terminalreporter.write_line(
            f"note: {skipped} test(s) skipped; those comparing against external reference data "
            "(GeographicLib/SPICE/pymap3d vectors, real MISB ST 0601 flights, a DTED tile, EGM96 points) need "
            "it: put the data set in a folder 'shared/data' beside this clone, or set "
            "BORESIGHT_SHARED_DATA=/path/to/data"
        )
