"""``boresight render``: the view each frame's camera would see of a reference orthoimage draped over a DEM."""

from __future__ import annotations

import click

from boresight.cli._common import (
    atmosphere_from,
    fail_on_input_errors,
    refraction_options,
    sensor_option,
)
from boresight.cli._register_options import frames_input_options, read_dem_option, reference_options


def _sun(ctx, param, value):
    if value is None:
        return None
    try:
        az, el = (float(x) for x in value.split(","))
    except ValueError:
        raise click.BadParameter(f"{value!r}: expected AZ,EL in degrees (e.g. 135,40)") from None
    return az, el


@click.command("render")
@sensor_option()
@frames_input_options
@reference_options
@refraction_options
@click.option("--sun", callback=_sun, default=None,
              help="AZ,EL (deg): Lambert shading from the DEM's slopes under this sun.")  # fmt: skip
@click.option("--ambient", type=click.FloatRange(0, 1), default=0.35, show_default=True,
              help="With --sun: the light a slope facing away still gets.")  # fmt: skip
@click.option("--haze-km", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Range at which the ground's contrast falls to 1/e.")  # fmt: skip
@click.option("--airlight", type=float, default=None,
              help="The haze's and the sky's value (default: the reference's 98th percentile).")  # fmt: skip
@click.option("--blur-px", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Gaussian blur, 1σ px.")  # fmt: skip
@click.option("--noise", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Gaussian noise, 1σ in the reference's units.")  # fmt: skip
@click.option(
    "--seed",
    type=int,
    default=0,
    show_default=True,
    help="Seed of the noise (each frame: seed + row).",
)
@click.option("--dtype", type=click.Choice(["uint8", "uint16", "float32"]), default="float32",
              show_default=True, help="Pixel type written (integers: rounded and clipped).")  # fmt: skip
@click.option("--ground/--no-ground", default=False, show_default=True,
              help="Also write each frame's ground: <name>_ground.tif (lat_deg, lon_deg, h_m per pixel).")  # fmt: skip
@click.option("-o", "--output", "output_dir", required=True, type=click.Path(file_okay=False),
              help="Output directory: <name>.tif per frame and frames.csv (the frames with an 'image' "
              "column: `register --frames`, `ortho --frames` read it).")  # fmt: skip
def command(**o):
    """Render each frame's view of a reference orthoimage draped over a DEM, through the full sensor model.

    Every pixel's line of sight is located on the DEM as `locate` does (first hit, occlusion, refraction,
    distortion) and the reference sampled there (bilinear); pixels that see no reference get the airlight.
    Optional: Lambert shading under --sun, haze with range, blur, noise.  Without them it is the predicted
    view that `register` matches each frame against.
    """
    from pathlib import Path

    import numpy as np

    from boresight.io import read_sensor
    from boresight.io.atomic import write_text_atomic
    from boresight.pipeline.register import frame_names, frame_set, parse_frames_at, write_image
    from boresight.register import Look, read_reference, render

    with fail_on_input_errors():
        sensor = read_sensor(o["sensor_path"])
        fs = frame_set(sensor, o["frames_path"], o["video_path"], o["every"], parse_frames_at(o["frames_at"]),
                       need_images=False)  # fmt: skip
        for e in fs.errors:
            click.echo(f"ERROR: {e}", err=True)
        reference = read_reference(o["reference_path"])
        band = reference.band_index(o["band"])
        dem = read_dem_option(o)
        atm = atmosphere_from(
            o["refraction"], o["surface_pressure_hpa"], o["surface_temperature_k"]
        )
        sun = o["sun"] or (None, None)
        out = Path(o["output_dir"])
        out.mkdir(parents=True, exist_ok=True)
        names = frame_names(fs.table)
        images = []
        for k in range(len(fs.table)):
            look = Look(sun[0], sun[1], o["ambient"], o["haze_km"], o["airlight"], o["blur_px"], o["noise"],
                        o["seed"] + k)  # fmt: skip
            view = render(sensor, fs.frames.take([k]), reference, dem, band, look, atm)
            write_image(out / f"{names[k]}.tif", view.image, o["dtype"])
            if o["ground"]:
                g = np.stack([np.degrees(view.lat), np.degrees(view.lon), view.h])
                write_image(out / f"{names[k]}_ground.tif", g, "float64")
            images.append(f"{names[k]}.tif")
            click.echo(f"frame {k}: {names[k]}.tif, {view.ground.mean():.0%} of the pixels see the reference",
                       err=True)  # fmt: skip
        table = fs.table.drop(
            columns=[c for c in ("image", "u_px", "v_px") if c in fs.table.columns]
        )
        table.insert(0, "image", images)
        write_text_atomic(out / "frames.csv", table.to_csv(index=False, lineterminator="\n"))
        click.echo(f"wrote {len(images)} frame(s) and {out / 'frames.csv'}", err=True)
    if fs.errors:
        raise SystemExit(1)
