"""Calibration, evaluation and triangulation from tables: the jobs behind ``boresight calibrate``,
``evaluate`` and ``triangulate``, and what the workbench runs on the GCPs and looks it collects.

:func:`calibrate_observations` gives the calibrated sensor exactly as the command line writes it (the same
``[calibration]`` record), so a sensor file saved by any front-end from the same observations is the same file.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import datetime as dt
import math

import numpy as np
import pandas as pd

from boresight.errors import InputError, OptionError
from boresight.parameters import BY_NAME

__all__ = [
    "PAPER_SET",
    "MIN_CHECKPOINTS",
    "Calibrated",
    "calibrate_observations",
    "format_report",
    "calibration_json",
    "Evaluation",
    "evaluate_checkpoints",
    "format_evaluation",
    "read_looks",
    "check_triangulation",
    "triangulation_table",
]

#: the paper's free set (and the only one its linear estimator takes)
PAPER_SET = "attitude_bias,gimbal_misalignment"

#: ASPRS Positional Accuracy Standards (2023): at least 30 check points for a statistically meaningful figure.
MIN_CHECKPOINTS = 30


@dataclass(frozen=True)
class Calibrated:
    """A calibration: the estimator's result, and the calibrated sensor carrying its ``[calibration]``
    record (what a sensor file saved from it holds)."""

    result: object
    sensor: object
    excluded: int

    def report(self) -> str:
        """The human-readable table (:func:`format_report`)."""
        return format_report(self.result, self.excluded)


def calibrate_observations(
    sensor,
    obs,
    *,
    free: str = PAPER_SET,
    method: str = "nonlinear",
    loss: str = "linear",
    f_scale: float | None = None,
    iterations: int = 3,
    refraction=None,
    excluded: int = 0,
    now: dt.datetime | None = None,
) -> Calibrated:
    """Estimate *free* (comma-separated registry names) from GCP observations: ``nonlinear`` (weighted,
    robust *loss*) or the paper's ``linear`` estimator of the paper's set; *excluded* the rows left out
    (recorded); *now* the record's time (default: now, UTC)."""
    from boresight.calibrate import estimate_linear, estimate_nonlinear
    from boresight.calibrate.nonlinear import DEFAULT_F_SCALE

    if method == "linear":
        if free != PAPER_SET:
            raise OptionError(
                f"--method linear estimates the paper's set only (--free {PAPER_SET}); use --method "
                "nonlinear for others"
            )
        cal = estimate_linear(sensor, obs, iterations=iterations, refraction=refraction)
    else:
        f_scale = DEFAULT_F_SCALE if f_scale is None else f_scale
        cal = estimate_nonlinear(
            sensor, obs, free=free, loss=loss, f_scale=f_scale, refraction=refraction
        )
    now = now or dt.datetime.now(dt.UTC)
    record = cal.record(now.isoformat(timespec="seconds"))
    record["rows_excluded"] = excluded
    record["refraction"] = refraction.label if refraction is not None else "none"
    return Calibrated(cal, replace(cal.sensor, calibration=record), excluded)


def format_report(cal, excluded: int) -> str:
    """The human-readable table of a calibration."""
    est, sig, _ = cal.file_units()
    start = cal.start * np.array([1.0 / BY_NAME[n].to_internal for n, _ in cal.names])
    lines = [
        f"boresight calibrate — {cal.method}, loss {cal.loss}, {cal.n_obs} observations"
        + (f" ({excluded} rows excluded, see ERROR lines)" if excluded else ""),
        "",
        f"{'parameter':30s} {'start':>12s} {'estimate':>12s} {'1σ':>11s}  unit",
    ]
    for label, name_i, s0, e, s in zip(cal.labels(), cal.names, start, est, sig):
        shown = f"{s:11.6f}" if np.isfinite(s) else f"{'undetermined':>11s}"
        lines.append(f"{label:30s} {s0:12.6f} {e:12.6f} {shown}  {BY_NAME[name_i[0]].file_unit}")
    f = cal.fit
    lines += [
        "",
        f"reduced χ² {f.chi2_reduced:.3f}   condition number {f.condition_number:.3g}   "
        f"residual RMS {f.rms_px:.3f} px   outliers {int(f.outlier.sum())}",
    ]
    strong = [
        (cal.labels()[a], cal.labels()[b], f.correlation[a, b])
        for a in range(len(cal.names))
        for b in range(a + 1, len(cal.names))
        if abs(f.correlation[a, b]) > 0.5
    ]
    if strong:
        lines.append(
            "correlations above 0.5: " + "; ".join(f"{a} ~ {b} {c:+.2f}" for a, b, c in strong)
        )
    for w in cal.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def calibration_json(cal, excluded: int) -> dict:
    """The calibration record with the rows excluded and every residual (``boresight calibrate --json``)."""
    rec = cal.record(dt.datetime.now(dt.UTC).isoformat(timespec="seconds"))
    rec["rows_excluded"] = excluded
    rec["residuals"] = [
        {
            "row": int(r),
            "du_px": round(float(d[0]), 6),
            "dv_px": round(float(d[1]), 6),
            "norm_sigma": round(float(n), 4),
            "outlier": bool(o),
        }
        for r, d, n, o in zip(cal.rows, cal.fit.residual_px, cal.fit.residual_norm, cal.fit.outlier)
    ]
    return rec


@dataclass(frozen=True)
class Evaluation:
    """Check points located and compared with their known coordinates: the figures (``report``, the
    ``evaluate --json`` keys), the located rays, the horizontal summary and the warnings."""

    report: dict
    located: object
    summary: object
    warnings: list

    def east_north(self, obs) -> np.ndarray:
        """(n, 2) east/north errors, m (NaN where not located), for a scatter."""
        from boresight.geodesy import ecef_from_enu, geodetic2ecef

        loc = self.located
        d = geodetic2ecef(loc.lat, loc.lon, loc.h) - geodetic2ecef(
            obs.gcp_lat, obs.gcp_lon, obs.gcp_h
        )
        en = (np.swapaxes(ecef_from_enu(obs.gcp_lat, obs.gcp_lon), -1, -2) @ d[..., None])[..., 0]
        en = en[:, :2]
        en[~loc.ok] = np.nan
        return en


def evaluate_checkpoints(sensor, obs, *, dem=None, refraction=None) -> Evaluation:
    """Locate every check point's pixel (first hit on *dem*, else on its known height) and compare."""
    from boresight.accuracy import along_across, order_statistic, position_errors, summarize
    from boresight.chain import projection_centre_ecef
    from boresight.geolocate import locate, locate_dem

    if dem is not None:
        loc = locate_dem(sensor, obs.frames, dem, refraction=refraction)
    else:
        loc = locate(sensor, obs.frames, obs.gcp_h, refraction=refraction)
    horiz, vert = position_errors(obs.gcp_lat, obs.gcp_lon, obs.gcp_h, loc.lat, loc.lon, loc.h)
    ok = loc.ok
    s = summarize(np.where(ok, horiz, np.nan))
    centre = np.broadcast_to(projection_centre_ecef(sensor, obs.frames), (obs.n, 3))
    along, across = along_across(
        obs.gcp_lat, obs.gcp_lon, obs.gcp_h, loc.lat, loc.lon, loc.h, centre
    )
    v = vert[ok]
    nan = float("nan")
    report = {
        **s.as_dict(),
        "not_located": int((~ok).sum()),
        "vertical_mean_m": float(v.mean()) if v.size else nan,
        "le90_m": order_statistic(np.abs(v), 0.9) if v.size else nan,
        "along_range_mean_m": float(along[ok].mean()) if ok.any() else nan,
        "along_range_rms_m": float(np.sqrt(np.mean(along[ok] ** 2))) if ok.any() else nan,
        "across_range_mean_m": float(across[ok].mean()) if ok.any() else nan,
        "across_range_rms_m": float(np.sqrt(np.mean(across[ok] ** 2))) if ok.any() else nan,
        "refraction": refraction.label if refraction is not None else "none",
        "surface": "dem" if dem is not None else "known height",
    }
    warnings = []
    if s.n < MIN_CHECKPOINTS:
        warnings.append(
            f"only {s.n} check points located: ASPRS (2023) asks for at least {MIN_CHECKPOINTS} "
            "for a meaningful accuracy figure"
        )
    report["warnings"] = warnings
    return Evaluation(report, loc, s, warnings)


def format_evaluation(ev: Evaluation) -> str:
    """The evaluation's lines as ``boresight evaluate`` prints them."""
    s, r = ev.summary, ev.report
    lines = [
        f"check points: {s.n} located, {r['not_located']} not located",
        f"horizontal (m): mean {s.mean:.2f}  RMS {s.rms:.2f}  min {s.min:.2f}  max {s.max:.2f}  "
        f"CEP {s.cep:.2f}  CE90 {s.ce90:.2f}",
        f"vertical (m): mean {r['vertical_mean_m']:.2f}  LE90 {r['le90_m']:.2f}",
        f"along range (m): mean {r['along_range_mean_m']:.2f}  RMS {r['along_range_rms_m']:.2f};  "
        f"across range: mean {r['across_range_mean_m']:.2f}  RMS {r['across_range_rms_m']:.2f}",
    ]
    lines += [f"warning: {w}" for w in ev.warnings]
    return "\n".join(lines)


def check_triangulation(dem, height_prior, height_prior_sigma_m, f_scale, min_angle_deg) -> None:
    """The triangulation options, checked (:class:`~boresight.errors.OptionError` naming the option)."""
    if dem and height_prior is not None:
        raise OptionError("give --dem or --height-prior, not both")
    for name, value in (("--height-prior-sigma-m", height_prior_sigma_m), ("--f-scale", f_scale)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise OptionError(f"{value!r}: expected a positive number", name)
    if height_prior is not None and height_prior_sigma_m is None:
        raise OptionError("--height-prior needs --height-prior-sigma-m")
    if not (math.isfinite(min_angle_deg) and 0 <= min_angle_deg < 90):
        raise OptionError(f"{min_angle_deg!r}: expected degrees in [0, 90)", "--min-angle-deg")


def read_looks(source, sensor, label: str, target_column: str = "target_id", poses=None):
    """(target id per usable look, their :class:`~boresight.sensor.Frames`, row errors) of a looks table
    (one row per look: pose, gimbal, pixel and the target's id); rows with errors are left out."""
    from boresight.io.frames_csv import RowError, read_frames_csv
    from boresight.sensor import concat_frames

    ids_list, frames_list, all_errors = [], [], []
    for table, frames, errors, first in read_frames_csv(source, sensor, name=label, poses=poses):
        if target_column not in table.columns:
            raise InputError(
                f"{label}: no '{target_column}' column (give --target-column NAME); columns found: "
                f"{', '.join(map(str, table.columns))}"
            )
        ids = table[target_column].astype(str).str.strip()
        for k in np.flatnonzero((ids == "").to_numpy()):
            errors.append(RowError(first + int(k), target_column, "", "a target identifier"))
        errors.sort(key=lambda e: e.row)
        all_errors += errors
        bad = np.zeros(len(table), dtype=bool)
        for e in errors:
            bad[e.row - first] = True
        keep = np.flatnonzero(~bad)
        ids_list.append(ids.to_numpy(dtype=object)[keep])
        frames_list.append(frames.take(keep))
    target = np.concatenate(ids_list) if ids_list else np.array([], dtype=object)
    if target.size == 0:
        raise InputError(f"{label}: no usable looks")
    return target, concat_frames(frames_list), all_errors


def triangulation_table(
    ids, tri, with_uncertainty: bool = False, target_column: str = "target_id", refraction=None
) -> pd.DataFrame:
    """One row per target of a :func:`~boresight.triangulate.triangulate` result (``boresight triangulate``'s
    columns)."""
    from boresight import status as st
    from boresight.geodesy.geoid import egm96

    d = np.degrees
    ok = tri.status == st.OK
    n_geoid = np.where(
        ok, egm96().undulation(np.nan_to_num(tri.lat), np.nan_to_num(tri.lon)), np.nan
    )
    cols = {
        target_column: ids,
        "target_lat_deg": np.round(d(tri.lat), 9),
        "target_lon_deg": np.round(d(tri.lon), 9),
        "target_h_m": np.round(tri.h, 3),
        "target_h_msl_m": np.round(tri.h - n_geoid, 3),
        "n_looks": tri.n_looks,
        "n_flagged": tri.n_flagged,
        "intersection_angle_deg": np.round(d(tri.intersection_angle), 4),
        "residual_rms_px": np.round(tri.residual_rms_px, 3),
        # how well the looks meet: the solution's RMS distance from their rays, and their χ² (with its dof)
        "miss_m": np.round(tri.miss_m, 3),
        "chi2": np.round(tri.chi2, 3),
        "chi2_dof": tri.dof,
        "status": st.names(tri.status),
    }
    out = pd.DataFrame(cols)
    if with_uncertainty:
        u = tri.uncertainty()
        for k, v in (
            ("cep_m", u.cep),
            ("ce90_m", u.ce90),
            ("le90_m", u.le90),
            ("ellipse_major_m", u.major),
            ("ellipse_minor_m", u.minor),
            ("ellipse_azimuth_deg", u.azimuth_deg),
        ):
            out[k] = np.where(ok, np.round(v, 3), np.nan)
    out["refraction"] = refraction.label if refraction is not None else "none"
    return out
