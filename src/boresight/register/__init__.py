"""Calibrate without GCPs: register frames against a reference orthoimage and a DEM (docs/register.md).

For each frame: the predicted view (:func:`render`: the reference draped over the DEM, seen through the
nominal sensor), then the frame matched to it coarse to fine (:func:`match_frame`); each matched tile is a
pseudo ground control point — the frame's pixel, and the ground point the predicted view shows there — with
its pixel σ and its ground σ (the DEM's height error, the reference's CE).  The observations are in
``calibrate``'s format (:func:`register_frames` → :class:`Registration`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from boresight.errors import InputError
from boresight.register.match import FrameMatch, MatchOptions, match_frame
from boresight.register.reference import Reference, read_reference, reference_from_array
from boresight.register.render import Look, View, render

__all__ = [
    "Reference",
    "read_reference",
    "reference_from_array",
    "Look",
    "View",
    "render",
    "MatchOptions",
    "FrameMatch",
    "match_frame",
    "Registration",
    "register_frame",
    "register_frames",
    "OBSERVATION_COLUMNS",
    "REPORT_COLUMNS",
    "CE90_PER_SIGMA",
]

#: CE90 of a circular normal distribution in units of its per-axis σ: √(−2 ln 0.1)
CE90_PER_SIGMA = 2.1459660262893472

#: what registration adds to the frame's own columns, each documented in docs/register.md
OBSERVATION_COLUMNS = (
    "u_px", "v_px", "gcp_lat_deg", "gcp_lon_deg", "gcp_h_m", "gcp_id", "pose_group", "sigma_px",
    "gcp_sigma_horizontal_m", "gcp_sigma_vertical_m", "pred_u_px", "pred_v_px", "match_score",
    "slant_range_m",
)  # fmt: skip
REPORT_COLUMNS = (
    "frame", "status", "reason", "n_features", "n_gated", "n_inliers", "n_tiles_tried", "n_observations",
    "spread", "agree", "shift_u_px", "shift_v_px", "parallax_rms_px", "chi2_dof",
)  # fmt: skip


@dataclass
class Registration:
    """The result of :func:`register_frames`.

    Attributes
    ----------
    observations : pandas.DataFrame
        One row per pseudo-GCP: the frame's columns, then :data:`OBSERVATION_COLUMNS`.
    report : pandas.DataFrame
        One row per frame: :data:`REPORT_COLUMNS` (status ``registered`` or the refusal).
    views, matches : list
        Each frame's predicted :class:`View` and :class:`FrameMatch` (kept with ``keep_views``).
    """

    observations: object
    report: object
    views: list = field(default_factory=list)
    matches: list = field(default_factory=list)

    @property
    def registered(self) -> int:
        return int((self.report["status"] == "registered").sum())


def register_frame(sensor, frame, image, reference, dem, band=0, refraction="standard",
                   options: MatchOptions | None = None) -> tuple[View, FrameMatch]:  # fmt: skip
    """One frame: its predicted view through *sensor* and the frame's matches to it."""
    options = options or MatchOptions()
    image = np.asarray(image, dtype=np.float64)
    if image.ndim == 3:  # (bands, rows, cols): the mean of the bands
        image = image.mean(axis=0)
    step = working_step(sensor.camera.width_px, options.work_px)
    view = render(sensor, frame, reference, dem, band=band, refraction=refraction, step=step)
    fm = match_frame(bin_image(image, step), view, options)
    if step > 1:  # back to the camera's pixels
        fm.u_px, fm.v_px = view.full_px(fm.u_px, fm.v_px)
        fm.sigma_px = fm.sigma_px * step
        fm.residual_px = fm.residual_px * step
        fm.shift_px = (fm.shift_px[0] * step, fm.shift_px[1] * step)
    return view, fm


def working_step(width_px: int, work_px: int) -> int:
    """The binning factor that brings a frame's width to at most *work_px* (1 for frames that narrow)."""
    return max(1, int(np.ceil(width_px / work_px)))


def bin_image(image: np.ndarray, step: int) -> np.ndarray:
    """The mean of each *step* × *step* block (the frame at the predicted view's binned resolution)."""
    if step == 1:
        return image
    r, c = image.shape[0] // step, image.shape[1] // step
    return image[: r * step, : c * step].reshape(r, step, c, step).mean(axis=(1, 3))


def register_frames(
    sensor,
    frames,
    images,
    reference: Reference,
    dem,
    table=None,
    band=0,
    refraction="standard",
    options: MatchOptions | None = None,
    keep_views: bool = False,
    say=None,
    dem_sigma_m: float | None = None,
) -> Registration:
    """Register each frame (row of *frames*) with its image (*images*: a sequence, or a callable k → image).

    Parameters
    ----------
    table : pandas.DataFrame, optional
        The frames' own table (one row per frame): its columns are repeated on each observation (``time``,
        ``frame_id``…), its ``u_px``/``v_px``/``image`` columns replaced.
    dem : boresight.terrain.DEM
        The reference DEM (ellipsoidal heights); its ``sigma_h`` is each pseudo-GCP's vertical σ, unless
        *dem_sigma_m* gives it.
    """
    import pandas as pd

    options = options or MatchOptions()
    obs_parts, report, views, matches = [], [], [], []
    h_sigma = reference.ce90_m / CE90_PER_SIGMA
    v_sigma = float(getattr(dem, "sigma_h", 0.0) if dem_sigma_m is None else dem_sigma_m)

    def done(row, view, fm):
        report.append(row)
        if keep_views:
            views.append(view)
            matches.append(fm)
        if say is not None:
            say(row)

    for k in range(len(frames)):
        frame = frames.take([k])
        try:
            image = images(k) if callable(images) else images[k]
            view, fm = register_frame(
                sensor, frame, image, reference, dem, band, refraction, options
            )
        except (
            InputError,
            OSError,
        ) as exc:  # one frame's image or size: that frame, said; the others go on
            row = {c: np.nan for c in REPORT_COLUMNS}
            row.update(frame=k, status="bad_input", reason=str(exc), n_observations=0)
            done(row, None, None)
            continue
        row = {
            "frame": k,
            "status": "registered" if fm.refused is None else fm.refused,
            "reason": fm.reason,
        }
        row.update(
            n_features=fm.n_features, n_gated=fm.n_gated, n_inliers=fm.n_inliers,
            n_tiles_tried=fm.n_tiles_tried, n_observations=fm.n if fm.refused is None else 0,
            spread=round(fm.spread, 4), agree=round(fm.agree, 4), shift_u_px=round(fm.shift_px[0], 3),
            shift_v_px=round(fm.shift_px[1], 3),
            parallax_rms_px=round(float(np.sqrt(np.mean(np.sum((fm.residual_px - np.median(
                fm.residual_px, axis=0)) ** 2, axis=1)))), 4) if fm.n else np.nan,
            chi2_dof=np.nan,
        )  # fmt: skip
        if fm.refused is None:
            pu, pv = fm.pred_u_px, fm.pred_v_px  # the binned view's pixels
            gcp = (view.lat[pv, pu], view.lon[pv, pu], view.h[pv, pu])
            fu, fv = view.full_px(pu, pv)
            ground_cov = ground_cov_px(sensor, frame, fm, gcp, h_sigma, v_sigma)
            sig = match_sigma(fm, ground_cov)
            chi2 = frame_chi2(fm, sig, ground_cov)
            row["chi2_dof"] = round(chi2, 4)
            if chi2 > options.max_chi2:
                fm.refuse(
                    "chi2_high",
                    f"the matches scatter about one homography {chi2:.3g}× more than their σ predict "
                    f"(reduced χ² > {options.max_chi2:g})",
                )
                row.update(status="chi2_high", reason=fm.reason, n_observations=0)
        if fm.refused is None:
            part = (
                {}
                if table is None
                else {c: np.repeat(table.iloc[k][c], fm.n) for c in table.columns}
            )
            for c in ("u_px", "v_px", "image"):
                part.pop(c, None)
            part.update(
                u_px=np.round(fm.u_px, 4), v_px=np.round(fm.v_px, 4),
                gcp_lat_deg=np.round(np.degrees(view.lat[pv, pu]), 10),
                gcp_lon_deg=np.round(np.degrees(view.lon[pv, pu]), 10),
                gcp_h_m=np.round(view.h[pv, pu], 4),
                gcp_id=[f"f{k}-t{j}" for j in range(fm.n)], pose_group=np.full(fm.n, k),
                sigma_px=np.round(sig, 4), gcp_sigma_horizontal_m=np.full(fm.n, round(h_sigma, 4)),
                gcp_sigma_vertical_m=np.full(fm.n, round(v_sigma, 4)), pred_u_px=fu, pred_v_px=fv,
                match_score=np.round(fm.response, 4), slant_range_m=np.round(view.slant_range[pv, pu], 2),
            )  # fmt: skip
            if table is None:
                part = {**_frame_columns(sensor, frame, fm.n), **part}
            obs_parts.append(pd.DataFrame(part))
        done(row, view, fm)
    obs = (
        pd.concat(obs_parts, ignore_index=True)
        if obs_parts
        else pd.DataFrame(columns=OBSERVATION_COLUMNS)
    )
    return Registration(obs, pd.DataFrame(report, columns=list(REPORT_COLUMNS)), views, matches)


def ground_cov_px(sensor, frame, fm: FrameMatch, gcp, h_sigma, v_sigma) -> np.ndarray:
    """Each tile's ground σ (east, north: *h_sigma*; up: *v_sigma*) mapped into the frame: (n, 2, 2), px²."""
    from boresight.calibrate.nonlinear import ground_jacobian
    from boresight.calibrate.observations import Observations, ObservationWeights

    n = fm.n
    cov = np.zeros((n, 2, 2))
    f = frame.take(np.zeros(n, dtype=int)).with_pixels(fm.u_px, fm.v_px)
    w = ObservationWeights(
        np.full(n, np.nan), np.full(n, h_sigma), np.full(n, v_sigma), np.full(n, -1)
    )
    jg = ground_jacobian(sensor, Observations(f, *gcp, weights=w), ["boresight"])
    if jg is not None:
        s = jg * np.array([h_sigma, h_sigma, v_sigma])[None, None, :]
        cov += s @ np.swapaxes(s, -1, -2)
    return cov


def frame_chi2(fm: FrameMatch, sigma_px, ground_cov) -> float:
    """The reduced χ² of one frame's tile matches (camera pixels) about the least-squares homography of them,
    each whitened by its pixel σ and its ground covariance in the image (:func:`ground_cov_px`).  Near 1 where
    the σ are honest; far above where the matches disagree with each other."""
    import cv2

    n = fm.n
    if n <= 4:
        return float("inf")
    pred = np.stack([fm.pred_u_px, fm.pred_v_px], axis=1).astype(np.float64)
    meas = np.stack([fm.u_px, fm.v_px], axis=1)
    h, _ = cv2.findHomography(pred, meas, 0)
    if h is None:
        return float("inf")
    r = meas - cv2.perspectiveTransform(pred.reshape(-1, 1, 2), h).reshape(-1, 2)
    cov = ground_cov.copy()
    cov[:, 0, 0] += sigma_px**2
    cov[:, 1, 1] += sigma_px**2
    white = np.einsum("ni,nij,nj->n", r, np.linalg.inv(cov), r)
    return float(np.sum(white) / (2 * n - 8))


def match_sigma(fm: FrameMatch, ground_cov) -> np.ndarray:
    """Each tile's pixel σ: its Cramér–Rao bound (noise) and the frame's match scatter, in quadrature.

    The scatter is measured on the tiles' offsets from the homography, along and across the direction in which
    they spread most, as 1.4826 × their median absolute deviations.  The direction of most spread is the
    DEM's parallax (the image of the local vertical), which the ground σ already carries: along it, what the
    ground covariance predicts (its mean over the tiles) is taken off; across it, what scatters is the
    matching's own error (texture that a wrong DEM warps within a tile, the aperture problem of straight
    edges).  The larger of the two is the frame's match scatter, on both axes."""
    d = fm.residual_px - np.median(fm.residual_px, axis=0)
    if d.shape[0] < 3:
        return fm.sigma_px
    _, vec = np.linalg.eigh(np.cov(d.T))
    spread = []
    for j in (0, 1):
        x = d @ vec[:, j]
        spread.append(1.4826 * float(np.median(np.abs(x - np.median(x)))))
    along_dem = float(np.mean(np.einsum("i,nij,j->n", vec[:, 1], ground_cov, vec[:, 1])))
    along = np.sqrt(max(spread[1] ** 2 - along_dem, 0.0))
    scatter = max(spread[0], along)
    return np.sqrt(fm.sigma_px**2 + scatter**2)


def _frame_columns(sensor, frame, n) -> dict:
    """The frames-CSV columns of one in-memory frame, repeated *n* times."""
    d = np.degrees
    cols = {
        "lat_deg": d(frame.lat[0]), "lon_deg": d(frame.lon[0]), "h_m": float(frame.h[0]),
        "yaw_deg": float(np.mod(d(frame.yaw[0]), 360.0)), "pitch_deg": d(frame.pitch[0]),
        "roll_deg": d(frame.roll[0]),
    }  # fmt: skip
    g = d(np.asarray(frame.gimbal)[0])
    if sensor.gimbal_type == "az-el":
        cols.update(az_deg=g[0], el_deg=g[1])
    elif sensor.gimbal_type == "roll-pitch":
        cols.update(alpha_deg=g[0], beta_deg=g[1])
    return {c: np.full(n, float(np.round(v, 10))) for c, v in cols.items()}
