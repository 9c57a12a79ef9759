"""Options ``render`` and ``register`` share: the frames, their sampling, the reference and the DEM."""

from __future__ import annotations

import click

from boresight.cli._common import dem_options, existing_input


def frames_input_options(f):
    """``--frames``/``--video``/``--every``/``--frames-at``."""
    f = click.option("--frames-at", default=None,
                     help="Only these frames: comma-separated video frame indices (a frames CSV: its "
                     "frame_index column, else 0-based row numbers).")(f)  # fmt: skip
    f = click.option("--every", type=click.IntRange(min=1), default=None,
                     help="Every Nth frame (after --frames-at).")(f)  # fmt: skip
    f = click.option("--video", "video_path", default=None,
                     help="A STANAG 4609 video: its frames, each posed by its KLV (or the images of a "
                     "frames CSV's frame_index column).")(f)  # fmt: skip
    return click.option("--frames", "frames_path", callback=existing_input, default=None,
                        help="Frames CSV: pose and gimbal columns, one row per frame (register: an 'image' "
                        "column, paths relative to the CSV).")(f)  # fmt: skip


def reference_options(f):
    """``--reference``/``--band``/``--dem``/``--dem-datum``/``--dem-sigma-m``."""
    f = click.option("--dem-sigma-m", type=click.FloatRange(min=0), default=None,
                     help="The DEM's 1σ height error, m (default: DTED/SRTM 8 m; other formats must say).")(f)  # fmt: skip
    f = dem_options(help="The reference DEM (repeat for a mosaic).")(f)
    f = click.option("--band", default="1", show_default=True,
                     help="The reference's band: a 1-based number or its description.")(f)  # fmt: skip
    return click.option("--reference", "reference_path", required=True, type=click.Path(dir_okay=False),
                        help="Reference orthoimage: any raster rasterio reads, any CRS.")(f)  # fmt: skip


def read_dem_option(o):
    """The DEM of ``--dem``/``--dem-datum``/``--dem-sigma-m``, held whole."""
    from boresight.errors import OptionError
    from boresight.terrain import read_dem

    if not o["dem_paths"]:
        raise OptionError("give the reference DEM: --dem DEM", "--dem")
    return read_dem(list(o["dem_paths"]), datum=o["dem_datum"], sigma_h=o["dem_sigma_m"])
