"""``boresight sample DIR``: the sample kit the README's Quick start runs on."""

from __future__ import annotations

import click

from boresight.cli._common import fail_on_input_errors


@click.command("sample")
@click.argument("directory", type=click.Path(file_okay=False), default="sample", required=False)
@click.option("--seed", type=int, default=1, show_default=True, help="The terrain's random seed.")
@click.option("--ground/--no-ground", default=False, show_default=True,
              help="Also a reference orthoimage (reference.tif: a real Landsat crop) and a video that looks "
              "like ground (ground.ts: rendered from it through the true camera), for `register` (≈ 6 s).")  # fmt: skip
def command(directory, seed, ground):
    """Write the sample data the README's Quick start uses into DIRECTORY (default ./sample), offline.

    A 20 km fractal DEM (dem.tif, MSL heights: --dem-datum egm96), a 10 s flight looking 75° off nadir at
    it as MISB ST 0601 KLV (flight.klv) and as an MPEG-TS with video (flight.ts, with a VMTI detection),
    its camera (sensor.toml), the frames (frames.csv, frames.parquet), points on the terrain (points.csv)
    and the platform trajectory (pos.csv) — consistent with each other.  --ground adds reference.tif and
    ground.ts (docs/register.md).
    """
    from boresight.simulate.sample import write_sample

    with fail_on_input_errors():
        files = write_sample(directory, seed=seed, ground=ground)
    for name, path in files.items():
        click.echo(f"wrote {path}", err=True)
