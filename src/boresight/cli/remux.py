"""``boresight remux``: the calibrated geolocation written back into a STANAG 4609 video.  The work is
:mod:`boresight.pipeline.remux`'s."""

from __future__ import annotations

import click

from boresight.cli._common import (
    InputPath,
    atmosphere_from,
    fail_on_input_errors,
    output_option,
    refraction_options,
    sensor_option,
    surface_cli_options,
    surface_options,
)


@click.command("remux")
@click.argument("video_path", type=InputPath())
@output_option(help="The video written (MPEG-TS, atomically); never the input.", required=True)
@sensor_option(help="Sensor TOML (az-el gimbal: `klv --sensor-out`, then `calibrate`).")
@surface_cli_options("packet")
@refraction_options
@click.option("--stream", "stream_index", type=int, default=None,
              help="The KLV stream to rewrite (default: the first that holds ST 0601).")  # fmt: skip
@click.option("--width-px", type=click.IntRange(min=1), default=None,
              help="Image width (default: the video's).")  # fmt: skip
@click.option("--height-px", type=click.IntRange(min=1), default=None,
              help="Image height (default: the video's).")  # fmt: skip
@click.option("--hfov-deg", type=float, default=None,
              help="Horizontal FOV for packets without tag 16.")  # fmt: skip
def command(**o):
    """Write VIDEO_PATH again with its ST 0601 geolocation recomputed by this sensor on this surface.

    Every stream is copied packet for packet (the same bytes and PTS, nothing re-encoded); each ST 0601
    packet gets the frame centre (tags 23–25, 78), slant range (21), target width (22), ground range (57),
    the four corners (82–89, and as offsets 26–33), its target (40–42, 45/46) where it has one and the
    location of each nested VMTI detection located as `klv --points all` + `locate` would; every other tag
    byte for byte, the checksum recomputed.  What cannot be located gets the standard's error value (or no
    item); a packet whose checksum fails is passed on untouched and counted.
    """
    from boresight.io import read_sensor
    from boresight.pipeline.remux import PacketRewriter, remux

    with fail_on_input_errors():
        sensor = read_sensor(o["sensor_path"])
        surface = surface_options(o)
        atm = atmosphere_from(
            o["refraction"], o["surface_pressure_hpa"], o["surface_temperature_k"]
        )
        made = lambda w, h: PacketRewriter(  # noqa: E731
            sensor, surface, atm if atm is not None else "none", width_px=w, height_px=h,
            hfov_deg=o["hfov_deg"],
        )  # fmt: skip
        report = remux(
            o["video_path"],
            o["output_path"],
            made,
            stream_index=o["stream_index"],
            width_px=o["width_px"],
            height_px=o["height_px"],
        )
        for text in report.problems[:20]:
            click.echo(f"ERROR: {text}", err=True)
        click.echo(f"remux: {report.summary()} → {o['output_path']}", err=True)
