"""``boresight report``: a self-contained interactive HTML map of frames, footprints and located targets."""

from __future__ import annotations

import click

from boresight.cli._common import (
    InputPath,
    dem_options,
    existing_input,
    fail_on_input_errors,
    output_option,
    refraction_options,
)


@click.command("report")
@click.option(
    "--located",
    "located_path",
    type=InputPath(),
    default=None,
    help="Located targets CSV (boresight locate output; with --uncertainty: 90 % error ellipses).",
)
@click.option(
    "--tracks",
    "tracks_path",
    type=InputPath(),
    default=None,
    help="Tracks CSV (boresight track output): a line per track and its last position, with its id.",
)
@click.option(
    "--frames",
    "frames_path",
    callback=existing_input,
    type=InputPath(),
    default=None,
    help="Frames CSV (e.g. boresight klv --at frames): platform track, frame-centre track, footprints.",
)
@click.option(
    "--sensor",
    "sensor_path",
    type=click.Path(dir_okay=False),
    default=None,
    help="Sensor TOML (needed with --frames).",
)
@dem_options(help="Footprints meet this terrain; its hillshade is drawn under the layers.")
@click.option(
    "--tiles",
    default=None,
    help="An XYZ basemap URL template ({z}/{x}/{y}); without one a graticule is drawn (and the report "
    "makes no network request at all).",
)
@click.option("--title", default="boresight report", show_default=True)
@refraction_options
@output_option(
    help="The HTML file to write (one file, Leaflet inside, opens offline).", required=True
)
def command(
    located_path,
    tracks_path,
    frames_path,
    sensor_path,
    dem_paths,
    dem_datum,
    tiles,
    title,
    refraction,
    surface_pressure_hpa,
    surface_temperature_k,
    output_path,
):
    """Write one self-contained HTML map: switchable layers with a legend, every feature's row on click."""
    if not located_path and not frames_path and not tracks_path:
        raise click.UsageError("give --located, --frames and/or --tracks")
    if frames_path and not sensor_path:
        raise click.UsageError("--frames needs --sensor")
    with fail_on_input_errors():
        import pandas as pd

        from boresight.cli._common import atmosphere_from
        from boresight.io.remote import is_url, open_binary
        from boresight.report.maps import located_report
        from boresight.terrain import read_dem

        dem = read_dem(list(dem_paths), datum=dem_datum) if dem_paths else None
        layers = None
        if frames_path:
            from boresight.io import read_sensor
            from boresight.io.layers import frame_layers

            atm = atmosphere_from(refraction, surface_pressure_hpa, surface_temperature_k)
            layers = frame_layers(frames_path, read_sensor(sensor_path), dem=dem, refraction=atm)
        table = (
            pd.read_csv(
                open_binary(located_path) if is_url(located_path) else located_path,
                dtype=str,
                keep_default_na=False,
            )  # fmt: skip
            if located_path
            else pd.DataFrame({"status": [], "target_lat_deg": [], "target_lon_deg": []})
        )
        tracks = pd.read_csv(tracks_path, dtype={"track_id": str}) if tracks_path else None
        info = located_report(
            table,
            output_path,
            title=title,
            tiles=tiles,
            dem=dem,
            frame_layers=layers,
            tracks=tracks,
        )
        click.echo(
            f"wrote {output_path} ({info['bytes'] / 1e6:.2f} MB; "
            + ", ".join(f"{k} {v}" for k, v in info["features"].items())
            + ")",
            err=True,
        )
