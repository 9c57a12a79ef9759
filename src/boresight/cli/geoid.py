"""``boresight geoid LAT LON``: the geoid undulation N (h = H + N)."""

from __future__ import annotations

import math

import click

from boresight.cli._common import fail_on_input_errors
from boresight.geodesy.geoid import geoid_for_datum


@click.command("geoid", context_settings={"ignore_unknown_options": True})
@click.argument("lat_deg", type=float)
@click.argument("lon_deg", type=float)
@click.option(
    "--model",
    default="egm96",
    show_default=True,
    help="egm96 (shipped) or a GTX / GeoTIFF grid file.",
)
def command(lat_deg, lon_deg, model):
    """Print the geoid undulation N in metres at LAT_DEG LON_DEG (h = H + N)."""
    if not (-90.0 <= lat_deg <= 90.0) or not math.isfinite(lon_deg):
        raise click.BadParameter(
            f"{lat_deg}, {lon_deg}: expected a latitude in [-90, 90] and a finite longitude"
        )
    with fail_on_input_errors():
        g = geoid_for_datum(model)
        if g is None:
            raise click.BadParameter("'ellipsoid' has no undulation", param_hint="--model")
        n = float(g.undulation(math.radians(lat_deg), math.radians(lon_deg)))
        if not math.isfinite(n):
            raise click.BadParameter(f"{lat_deg}, {lon_deg} is outside the geoid grid {g.name}")
        click.echo(f"{n:.3f}")
