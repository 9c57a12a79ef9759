"""``boresight track``: detections → tracks with speed and course (Stone Soup), as CSV, GeoPackage and CoT."""

from __future__ import annotations

import click

from boresight.cli._common import (
    EXIT_FAILURE,
    atmosphere_from,
    existing_input,
    fail_on_input_errors,
    output_option,
    output_stream,
    refraction_options,
    sensor_option,
    surface_cli_options,
    surface_options,
)
from boresight.track import TrackOptions

_D = TrackOptions()


def _m_of_n(ctx, param, value):
    try:
        m, n = (int(x) for x in value.split("/"))
    except ValueError:
        raise click.BadParameter(f"{value!r}: expected M/N, e.g. 3/5") from None
    if not 1 <= m <= n:
        raise click.BadParameter(f"{value!r}: expected 1 ≤ M ≤ N")
    return m, n


@click.command("track")
@sensor_option()
@click.option("--frames", "frames_path", callback=existing_input, default=None,
              help="Detections: a frames CSV with one row per detection (pose, gimbal, u_px/v_px, time); a "
              "track_id / vmti_target_id column is carried to the output as a hint, never trusted.")  # fmt: skip
@click.option("--video", "video_path", default=None,
              help="Or a STANAG 4609 video: its ST 0903 VMTI detections, each posed by its packet.")  # fmt: skip
@surface_cli_options("detection")
@refraction_options
@click.option("--accel-mps2", type=click.FloatRange(min=0, min_open=True), default=_D.accel_mps2,
              show_default=True, help="1σ of the white acceleration of the constant-velocity model, m/s².")  # fmt: skip
@click.option("--gate-sigma", type=click.FloatRange(min=0, min_open=True), default=_D.gate_sigma,
              show_default=True, help="Association gate: Mahalanobis distance from a track's prediction.")  # fmt: skip
@click.option("--confirm", "m_of_n", default=f"{_D.confirm_m}/{_D.confirm_n}", show_default=True,
              callback=_m_of_n, help="M/N: a track is confirmed after M detections within N scans.")  # fmt: skip
@click.option("--max-misses", type=click.IntRange(min=1), default=_D.max_misses, show_default=True,
              help="Delete a track after this many scans in a row without a detection.")  # fmt: skip
@click.option("--max-sigma-m", type=click.FloatRange(min=0, min_open=True), default=_D.max_sigma_m,
              show_default=True, help="… or when its position's 1σ grows past this, m.")  # fmt: skip
@click.option("--extra-sigma-m", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="White noise added to each detection, 1σ per axis, m: what the sensor's [noise] misses "
              "(KLV poses between packets, a tracker's jitter).")  # fmt: skip
@click.option("--tentative/--no-tentative", default=False, show_default=True,
              help="Also write the rows of tracks not yet confirmed.")  # fmt: skip
@click.option("--gpkg", "gpkg_path", default=None,
              help="Also a GeoPackage: a LineString per track and a point per update.")  # fmt: skip
@click.option("--cot", "cot_path", default=None, help="Also Cursor-on-Target events, one a line.")
@click.option("--stale-s", type=click.FloatRange(min=0, min_open=True), default=None,
              help="CoT stale time after each update (default: 3 scan intervals, at least 5 s).")  # fmt: skip
@click.option(
    "--detections-out", default=None, help="Also the located detections with their covariance."
)
@output_option(
    help="TRACKS.csv: one row per track and scan (docs/track.md); '-' writes stdout.", required=True
)
def command(**o):
    """Turn detections into tracks: where each vehicle is, how fast and where it is going, with one id.

    Each detection is located with its full east/north covariance (`locate --uncertainty`), then a multi-target
    tracker (Stone Soup: constant velocity in a tangent plane at the scene, global-nearest-neighbour
    association within a Mahalanobis gate, M-of-N initiation, deletion after misses or a covariance past a
    bound) fuses them.  What a detection shares with every other — the calibration's uncertainty, the DEM's
    height error — is kept out of the fusion and added to each track's covariance.
    """
    import numpy as np

    from boresight.io import read_sensor
    from boresight.pipeline.track import track_table
    from boresight.track.products import tracks_cot, write_track_layers

    with fail_on_input_errors():
        sensor = read_sensor(o["sensor_path"])
        surface = surface_options(o)
        atm = atmosphere_from(
            o["refraction"], o["surface_pressure_hpa"], o["surface_temperature_k"]
        )
        table, label = _detections(o)
        m, n = o["m_of_n"]
        options = TrackOptions(o["accel_mps2"], o["gate_sigma"], m, n, o["max_misses"], o["max_sigma_m"],
                               extra_sigma_m=o["extra_sigma_m"])  # fmt: skip
        tracks, located, errors = track_table(sensor, table, surface, atm, options, label)
        for e in errors:
            click.echo(f"ERROR: {label}: {e}", err=True)
        out = tracks if o["tentative"] else tracks[tracks["status"] != "tentative"]
        with output_stream(o["output_path"]) as f:
            out.to_csv(f, index=False, lineterminator="\n")
        if o["gpkg_path"]:
            write_track_layers(tracks, o["gpkg_path"])
        if o["cot_path"]:
            from boresight.io.atomic import write_text_atomic

            times = np.unique(table["time"].astype(str))
            stale = o["stale_s"] or _stale_default(times)
            write_text_atomic(o["cot_path"], tracks_cot(tracks, stale))
        if o["detections_out"]:
            from boresight.io.atomic import write_text_atomic

            write_text_atomic(o["detections_out"], located.to_csv(index=False, lineterminator="\n"))
        ids = out.loc[out["status"] != "tentative", "track_id"].unique()
        n_ok = int((located["status"] == "ok").sum())
        click.echo(f"{n_ok} of {len(table)} detections located → {len(ids)} track(s) "
                   f"({(out['status'] == 'confirmed').sum()} updates)", err=True)  # fmt: skip
        if len(table) and n_ok == 0:
            raise SystemExit(EXIT_FAILURE)
    if errors:
        raise SystemExit(1)


def _stale_default(times) -> float:
    import numpy as np

    from boresight.trajectory import parse_times

    t, _, _ = parse_times(__import__("pandas").Series(times))
    t = np.sort(t[np.isfinite(t)])
    step = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    return max(3.0 * step, 5.0)


def _detections(o):
    """The detections table and its label: --frames, or the video's VMTI detections."""
    from boresight.errors import OptionError

    if (o["frames_path"] is None) == (o["video_path"] is None):
        raise OptionError("give --frames DETECTIONS.csv or --video VIDEO (its VMTI detections)")
    if o["frames_path"] is not None:
        import pandas as pd

        from boresight.cli._common import input_source

        return pd.read_csv(input_source(o["frames_path"]), dtype=str, keep_default_na=False), o[
            "frames_path"
        ]
    from boresight.pipeline.klv import video_frames

    table = video_frames(o["video_path"], points="vmti")
    if "vmti_target_id" in table.columns:
        table = table[table["point"].astype(str).str.startswith("vmti")]
    return table.reset_index(drop=True), o["video_path"]
