"""``boresight register``: pseudo ground control points from frames matched to their predicted views."""

from __future__ import annotations

import click

from boresight.cli._common import (
    EXIT_FAILURE,
    atmosphere_from,
    fail_on_input_errors,
    output_option,
    refraction_options,
    sensor_option,
)
from boresight.cli._register_options import frames_input_options, read_dem_option, reference_options
from boresight.register.match import MatchOptions

_D = MatchOptions()


@click.command("register")
@sensor_option(
    help="Sensor TOML: the nominal installation the predicted views are rendered through."
)
@frames_input_options
@reference_options
@click.option("--reference-ce90-m", type=click.FloatRange(min=0), required=True,
              help="The reference's stated horizontal accuracy (CE90, m): part of each pseudo-GCP's σ.")  # fmt: skip
@click.option("--image-band", type=click.IntRange(min=1), default=None,
              help="The frames' band matched (1-based; default: the mean of their bands).")  # fmt: skip
@refraction_options
@click.option("--min-matches", type=click.IntRange(min=4), default=_D.min_features, show_default=True,
              help="Refuse a frame with fewer matches agreeing on one homography.")  # fmt: skip
@click.option("--min-tiles", type=click.IntRange(min=5), default=_D.min_tiles, show_default=True,
              help="Refuse a frame with fewer matched tiles (pseudo-GCPs).")  # fmt: skip
@click.option("--min-spread", type=click.FloatRange(0, 1), default=_D.min_spread, show_default=True,
              help="Refuse a frame whose matched tiles' convex hull covers less of it.")  # fmt: skip
@click.option("--max-chi2", type=click.FloatRange(min=0, min_open=True), default=_D.max_chi2,
              show_default=True, help="Refuse a frame whose matches scatter more than their σ say.")  # fmt: skip
@click.option("--max-shift", type=click.FloatRange(0, 1, min_open=True), default=_D.max_shift_frac,
              show_default=True, help="The largest error looked for, as a share of the frame's width.")  # fmt: skip
@click.option("--tile-px", type=click.IntRange(min=16), default=None,
              help="Tile size of the local refinement, one pseudo-GCP per tile (default 64 px; 32 for frames "
              "narrower than 480 px).")  # fmt: skip
@click.option("--step-px", type=click.IntRange(min=8), default=None,
              help="Tile spacing (default ¾ of the tile).")  # fmt: skip
@click.option("--report", "report_path", default=None,
              help="Per-frame report CSV: matches, inliers, tiles, spread, χ², status and reason.")  # fmt: skip
@click.option("--predicted", "predicted_dir", default=None, type=click.Path(file_okay=False),
              help="Write each frame's predicted view (<name>_predicted.png) and matches "
              "(<name>_matches.png) into this directory.")  # fmt: skip
@output_option(help="Observations CSV for `calibrate --gcps`; '-' writes stdout.", required=True)
def command(**o):
    """Register frames against a reference orthoimage and DEM: pseudo-GCPs for `calibrate`, without GCPs.

    For each frame: its predicted view (the reference draped over the DEM through the nominal sensor:
    `render`), then the frame matched to it coarse to fine — a global shift (phase correlation), SIFT and
    correlated tiles → one homography (MAGSAC++), then tiles refined by ECC.  Each matched tile becomes an
    observation: the frame's pixel, the ground point the predicted view shows there, its pixel σ and its
    ground σ (the DEM's σ_h, the reference's CE90).  A frame is refused — said, and left out — with too few
    matches, a poor spread, matches that disagree, or a χ² far above 1; none left: exit 2.
    """
    import numpy as np

    from boresight.io import read_sensor
    from boresight.io.atomic import write_text_atomic
    from boresight.pipeline.register import frame_names, frame_set, gray, parse_frames_at
    from boresight.register import read_reference, register_frames

    with fail_on_input_errors():
        sensor = read_sensor(o["sensor_path"])
        fs = frame_set(
            sensor, o["frames_path"], o["video_path"], o["every"], parse_frames_at(o["frames_at"])
        )
        for e in fs.errors:
            click.echo(f"ERROR: {e}", err=True)
        reference = read_reference(o["reference_path"], ce90_m=o["reference_ce90_m"])
        band = reference.band_index(o["band"])
        dem = read_dem_option(o)
        _check_dem_sigma(dem, o)
        atm = atmosphere_from(
            o["refraction"], o["surface_pressure_hpa"], o["surface_temperature_k"]
        )
        options = MatchOptions(
            max_shift_frac=o["max_shift"], tile_px=o["tile_px"], step_px=o["step_px"],
            min_features=o["min_matches"], min_tiles=o["min_tiles"], min_spread=o["min_spread"],
            max_chi2=o["max_chi2"],
        )  # fmt: skip
        names = frame_names(fs.table)

        def say(row):
            k = row["frame"]
            if row["status"] == "registered":
                click.echo(
                    f"frame {k} ({names[k]}): {row['n_observations']} pseudo-GCPs — {row['n_inliers']} of "
                    f"{row['n_gated']} matches on one homography, {row['n_observations']} of "
                    f"{row['n_tiles_tried']} tiles, spread {row['spread']:.0%}, χ² {row['chi2_dof']:.2f}",
                    err=True,
                )
            else:
                click.echo(
                    f"frame {k} ({names[k]}): refused ({row['status']}): {row['reason']}", err=True
                )

        reg = register_frames(
            sensor, fs.frames, lambda k: gray(fs.image(k), o["image_band"]), reference, dem,
            table=fs.table, band=band, refraction=atm, options=options,
            keep_views=o["predicted_dir"] is not None, say=say,
        )  # fmt: skip
        if o["predicted_dir"] is not None:
            _write_predicted(o["predicted_dir"], names, reg, fs, o["image_band"])
        if o["report_path"] is not None:
            report = reg.report.copy()
            report.insert(1, "name", names)
            write_text_atomic(o["report_path"], report.to_csv(index=False, lineterminator="\n"))
        n_ok = reg.registered
        if n_ok == 0:
            click.echo(
                f"ERROR: no frame registered (of {len(fs.table)}): nothing to calibrate from",
                err=True,
            )
            raise SystemExit(EXIT_FAILURE)
        from boresight.cli._common import output_stream

        with output_stream(o["output_path"]) as out:
            reg.observations.to_csv(out, index=False, lineterminator="\n")
        n_obs = len(reg.observations)
        click.echo(
            f"registered {n_ok} of {len(fs.table)} frames: {n_obs} pseudo-GCPs "
            f"(median σ {np.median(reg.observations['sigma_px']):.2f} px; ground σ "
            f"{reg.observations['gcp_sigma_vertical_m'].iloc[0]:g} m vertical, "
            f"{reg.observations['gcp_sigma_horizontal_m'].iloc[0]:g} m horizontal)",
            err=True,
        )
    if fs.errors:
        raise SystemExit(1)


def _check_dem_sigma(dem, o):
    """A DEM whose σ nobody stated would weight its pseudo-GCPs as if it were the truth."""
    from boresight.errors import OptionError

    if o["dem_sigma_m"] is None and dem.sigma_h == 0:
        raise OptionError(
            "the DEM's height error is not known from its format: give its 1σ (e.g. SRTM/Copernicus ≈ 5–10 m; "
            "0 only for the truth) — it is each pseudo-GCP's vertical σ",
            "--dem-sigma-m",
        )


def _write_predicted(directory, names, reg, fs, image_band):
    """Each frame's predicted view, and the frame beside it with the matched tiles drawn."""
    from pathlib import Path

    import cv2
    import numpy as np

    from boresight.pipeline.register import gray
    from boresight.register import bin_image
    from boresight.register.match import to_8bit

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    for k, (view, fm) in enumerate(zip(reg.views, reg.matches)):
        if view is None:  # a frame whose image could not be read
            continue
        p8 = to_8bit(view.image, view.ground)
        cv2.imwrite(str(out / f"{names[k]}_predicted.png"), p8)
        a = bin_image(gray(fs.image(k), image_band), view.step)  # the matching's resolution
        a8 = to_8bit(a, np.isfinite(a))
        c = (view.step - 1) / 2.0
        pair = cv2.cvtColor(np.hstack([p8, a8]), cv2.COLOR_GRAY2BGR)
        w = p8.shape[1]
        for pu, pv, u, v in zip(
            fm.pred_u_px, fm.pred_v_px, (fm.u_px - c) / view.step, (fm.v_px - c) / view.step
        ):
            cv2.line(pair, (int(pu), int(pv)), (int(round(u)) + w, int(round(v))), (0, 200, 255), 1)
            cv2.circle(pair, (int(pu), int(pv)), 3, (0, 255, 0), 1)
            cv2.circle(pair, (int(round(u)) + w, int(round(v))), 3, (0, 255, 0), 1)
        cv2.imwrite(str(out / f"{names[k]}_matches.png"), pair)
