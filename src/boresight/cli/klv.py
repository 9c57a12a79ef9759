"""``boresight klv``: MISB ST 0601 KLV → frames CSV (and a sensor file) for ``boresight locate``."""

from __future__ import annotations

from pathlib import Path
import sys

import click

from boresight.cli._common import EXIT_FAILURE, EXIT_ROW_ERRORS, fail_on_input_errors, output_stream
from boresight.io import write_sensor
from boresight.io.klv import decode_stream
from boresight.io.klv_frames import frames_from_packets, sensor_for_klv


@click.command("klv")
@click.argument("klv_path", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", "output_path", default="-", show_default=True, help="Frames CSV; '-' writes stdout.")
@click.option("--sensor-out", type=click.Path(dir_okay=False), default=None,
              help="Also write a sensor TOML for these frames (az-el gimbal, this image size, no installation errors).")
@click.option("--width-px", type=click.IntRange(min=1), default=1920, show_default=True, help="Image width (not in ST 0601).")
@click.option("--height-px", type=click.IntRange(min=1), default=1080, show_default=True, help="Image height.")
@click.option("--points", type=click.Choice(["centre", "all"]), default="centre", show_default=True,
              help="centre: one row per packet at the image centre; all: also the four image corners.")
@click.option("--accept-bad-checksum", is_flag=True, help="Keep packets whose BCC-16 checksum does not verify.")
def command(klv_path, output_path, sensor_out, width_px, height_px, points, accept_bad_checksum):
    """Decode a MISB ST 0601 KLV stream into frames.

    Each problem packet (truncated, malformed, checksum) is reported on
    stderr with its byte offset (exit code 1) and skipped; the rest of the
    stream is still converted.
    """
    with fail_on_input_errors():
        data = Path(klv_path).read_bytes()
        packets, problems = decode_stream(data)
        for p in problems:
            click.echo(f"ERROR: {klv_path}: {p}", err=True)
        keep = [p for p in packets if p.checksum_ok or accept_bad_checksum]
        if not keep:
            why = ("the file is empty" if not data else "no ST 0601 packet found" if not packets else
                   f"all {len(packets)} packets fail their checksum (--accept-bad-checksum keeps them)")
            click.echo(f"ERROR: {klv_path}: no usable ST 0601 packet: {why}", err=True)
            sys.exit(EXIT_FAILURE)
        table = frames_from_packets(keep, width_px, height_px, points)
        with output_stream(output_path) as out:
            table.to_csv(out, index=False, lineterminator="\n", float_format="%.12g")
        if sensor_out:
            hfov = next((p.values["sensor_hfov_deg"] for p in keep if p.values.get("sensor_hfov_deg")), None)
            write_sensor(sensor_for_klv(width_px, height_px, hfov), sensor_out)
        click.echo(f"{len(keep)} packets → {len(table)} rows ({len(problems)} problems)", err=True)
    if problems:
        sys.exit(EXIT_ROW_ERRORS)
