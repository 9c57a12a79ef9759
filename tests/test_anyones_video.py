"""Issue 43: anyone's video, end to end — legacy EG 0104 as archives are, streams as other encoders write them,
a workbench that always opens, honest numbers, a newcomer's API.  Each test writes its file the way other
encoders do and failed before the fix."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    from boresight.simulate.sample import write_sample

    d = tmp_path_factory.mktemp("kit")
    write_sample(d)
    return d


def test_a_newcomers_api(kit, tmp_path):
    """Item 14: `dir(boresight.pipeline)` listed nothing, `from boresight.pipeline import KlvConversion` failed
    though the docs name it, there was no one-call "video → frames", and `write_sensor(path, sensor)` swapped
    raised an AttributeError from deep inside."""
    import boresight as bs
    import boresight.pipeline as pipeline
    from boresight.pipeline import KlvConversion, KlvOptions, remux, video_frames  # noqa: F401

    assert {"KlvConversion", "LocateJob", "surface_from", "video_frames", "remux"} <= set(
        dir(pipeline)
    )
    assert "video_frames" in dir(bs)
    frames = bs.video_frames(kit / "flight.ts")
    assert len(frames) == 246 and {"frame_index", "lat_deg", "az_deg", "u_px"} <= set(
        frames.columns
    )
    sensor = bs.read_sensor(kit / "sensor.toml")
    with pytest.raises(TypeError, match="the sensor comes first"):
        bs.write_sensor(tmp_path / "s.toml", sensor)
    bs.write_sensor(sensor, tmp_path / "s.toml")
    assert bs.read_sensor(tmp_path / "s.toml").camera.width_px == sensor.camera.width_px
