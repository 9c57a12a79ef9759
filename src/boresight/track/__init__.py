"""From detections to tracks (docs/track.md): located detections → a multi-target tracker (Stone Soup).

Each detection is a located point with its **full** horizontal covariance from the per-target uncertainty
(:func:`boresight.uncertainty.predict_uncertainty`), not a CE90 circle.  The tracker works in a local
east/north tangent plane at the scene: constant velocity, measurements of position, association by global
nearest neighbour within a Mahalanobis gate (Stone Soup's Kalman predictor and updater; the gate and the
assignment vectorised here), M-of-N initiation, deletion after misses or when the position's
covariance grows past a bound.

The error a frame's detections share:

* noise of the pose measurements (attitude, gimbal, position: the sensor's ``[noise]``) is one draw per frame,
  independent from frame to frame — for one track it is measurement noise like the pixel's, and it is in each
  detection's covariance;
* what does not change from frame to frame — the calibration's own uncertainty (the sensor file's
  ``[calibration]`` covariance) and the DEM's height error (a vehicle stays on the same few hundred metres of
  terrain for many frames) — cannot be averaged away by fusing detections: it is left out of the filter and
  added to each track's reported covariance (``bias_cov_en``), so that the fused figure stays honest.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from boresight.errors import InputError, extra_or_fail

__all__ = [
    "TrackOptions",
    "Detections",
    "Tracker",
    "run_tracker",
    "TRACK_COLUMNS",
    "stonesoup_or_fail",
]

#: TRACKS.csv, one row per track and scan it is alive in (docs/track.md lists what each means)
TRACK_COLUMNS = (
    "track_id", "time", "status", "lat_deg", "lon_deg", "h_m", "speed_mps", "course_deg", "vel_east_mps",
    "vel_north_mps", "ce90_m", "cov_ee_m2", "cov_en_m2", "cov_nn_m2", "speed_sigma_mps", "n_detections",
    "n_misses", "detection_row", "hint_id",
)  # fmt: skip


def stonesoup_or_fail():
    """Stone Soup, or an InputError saying how to install it."""
    return extra_or_fail("stonesoup", "tracking", "Stone Soup", "track", "stonesoup")


@dataclass(frozen=True)
class TrackOptions:
    """The tracker's parameters (docs/track.md, with their defaults).

    Attributes
    ----------
    accel_mps2 : float
        1σ of the white acceleration the constant-velocity model allows, m/s² (a road vehicle: ≈ 0.5–2).
    gate_sigma : float
        Association gate, Mahalanobis distance of a detection from a track's predicted position (σ).
    confirm_m, confirm_n : int
        M-of-N initiation: a tentative track is confirmed after M detections within N scans of its first.
    max_misses : int
        A confirmed track is deleted after this many scans in a row without a detection.
    max_sigma_m : float
        … or when its position's 1σ (the larger axis) grows past this, m.
    init_speed_mps : float
        1σ of a new track's velocity (the prior before a second detection), m/s.
    extra_sigma_m : float
        White noise added to every detection's covariance, 1σ per axis, m: what the sensor's ``[noise]`` does
        not hold (a KLV pose interpolated between packets, a tracker's pixel jitter).
    """

    accel_mps2: float = 1.0
    gate_sigma: float = 4.0
    confirm_m: int = 3
    confirm_n: int = 5
    max_misses: int = 5
    max_sigma_m: float = 150.0
    init_speed_mps: float = 15.0
    extra_sigma_m: float = 0.0

    def __post_init__(self):
        for name in ("accel_mps2", "gate_sigma", "max_sigma_m", "init_speed_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name}={v!r}: expected a positive number")
        if not (1 <= self.confirm_m <= self.confirm_n):
            raise InputError(f"M-of-N {self.confirm_m}/{self.confirm_n}: expected 1 ≤ M ≤ N")
        if not (math.isfinite(self.extra_sigma_m) and self.extra_sigma_m >= 0):
            raise InputError(f"extra_sigma_m={self.extra_sigma_m!r}: expected a number ≥ 0 (m)")
        if self.max_misses < 1:
            raise InputError(f"max_misses={self.max_misses!r}: expected ≥ 1")


@dataclass
class Detections:
    """Located detections (arrays of shape (K,)), sorted by time.

    Attributes
    ----------
    time_s : ndarray
        Seconds since the Unix epoch of each detection's frame (detections of one frame share it).
    lat, lon, h : ndarray
        The located point (rad, rad, m ellipsoidal).
    cov_en : ndarray, shape (K, 2, 2)
        The frame-by-frame part of its east/north covariance, m² (the filter's measurement noise).
    bias_cov_en : ndarray, shape (K, 2, 2)
        The part that does not average away (calibration, DEM), m².
    row : ndarray of int
        The detection's row in its source (1-based), for the output.
    hint : ndarray of object or None
        A tracker's or VMTI's id, carried to the output, never used to associate.
    """

    time_s: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    h: np.ndarray
    cov_en: np.ndarray
    bias_cov_en: np.ndarray
    row: np.ndarray
    hint: np.ndarray | None = None


def _centre(det: Detections) -> tuple[float, float, float]:
    """The detections' centre (lat, lon, h): their ECEF mean, so that longitudes are never averaged (a scene
    across ±180° would get a centre on the other side of the Earth)."""
    from boresight.geodesy import ecef2geodetic, geodetic2ecef

    m = np.mean(np.asarray(geodetic2ecef(det.lat, det.lon, det.h)).reshape(-1, 3), axis=0)
    la, lo, _ = ecef2geodetic(m.reshape(1, 3))
    return float(la[0]), float(lo[0]), float(np.mean(det.h))


def _tangent_plane(lat0, lon0, h0):
    """(to_en(lat, lon, h) → (e, n), from_en(e, n, h) → (lat, lon)) about (lat0, lon0, h0)."""
    from boresight.geodesy import ecef2geodetic, ecef_from_enu, geodetic2ecef

    o = np.asarray(geodetic2ecef(lat0, lon0, h0)).reshape(3)
    r = np.asarray(ecef_from_enu(lat0, lon0)).reshape(3, 3)

    def to_en(lat, lon, h):
        d = np.asarray(geodetic2ecef(lat, lon, h)).reshape(-1, 3) - o
        enu = d @ r
        return enu[:, 0], enu[:, 1]

    def from_en(e, n, h):
        # the point on the surface of height h under the plane's (e, n): one correction of the plane's drop
        e, n, h = (np.atleast_1d(np.asarray(x, dtype=float)) for x in (e, n, h))
        up = np.zeros_like(e)
        for _ in range(3):
            p = o + np.stack([e, n, up], axis=1) @ r.T
            la, lo, hh = ecef2geodetic(p)
            up = up + (h - hh)
        return la, lo

    return to_en, from_en


def run_tracker(
    det: Detections, options: TrackOptions = TrackOptions(), association: str = "vectorised"
):
    """Run the tracker over the detections, scan by scan (a scan = the detections of one frame time).

    Returns a pandas.DataFrame with :data:`TRACK_COLUMNS`: one row per confirmed track and scan (status
    ``confirmed`` when a detection updated it, ``coasting`` when predicted only, ``deleted`` on its last),
    and ``tentative`` rows for tracks not yet confirmed.

    *association*: ``vectorised`` (default) or ``stonesoup`` — Stone Soup's GNNWith2DAssignment over a
    DistanceHypothesiser (Mahalanobis), the reference the vectorised gate and assignment are tested against
    (tests/test_track.py::test_association_is_stone_soups).
    """
    if det.time_s.size == 0:
        import pandas as pd

        return pd.DataFrame(columns=list(TRACK_COLUMNS))
    return Tracker(options, association, _centre(det)).scan(det)


class Tracker:
    """The tracker, scan by scan (``live --track`` feeds it each packet's detections; :func:`run_tracker` a
    whole file's).  *origin*: the tangent plane's (lat, lon, h), rad/m; default: the first scan's mean."""

    def __init__(
        self, options: TrackOptions = TrackOptions(), association: str = "vectorised", origin=None
    ):
        stonesoup_or_fail()
        from stonesoup.models.measurement.linear import LinearGaussian
        from stonesoup.models.transition.linear import (
            CombinedLinearGaussianTransitionModel,
            ConstantVelocity,
        )
        from stonesoup.predictor.kalman import KalmanPredictor
        from stonesoup.updater.kalman import KalmanUpdater

        if association not in ("vectorised", "stonesoup"):
            raise InputError(f"association={association!r}: expected 'vectorised' or 'stonesoup'")
        self.options, self.association, self.origin = options, association, origin
        q = options.accel_mps2**2
        transition = CombinedLinearGaussianTransitionModel(
            [ConstantVelocity(q), ConstantVelocity(q)]
        )
        self.predictor = KalmanPredictor(transition)
        self.updater = KalmanUpdater(
            LinearGaussian(ndim_state=4, mapping=(0, 2), noise_covar=np.eye(2))
        )
        self.confirmed: list = []  # [track, id, n_detections, misses, last detection]
        self.tentative: list = []  # [track, n_detections, scans_seen, last detection]
        self.next_id = 1
        self._plane = None if origin is None else _tangent_plane(*origin)

    def scan(self, det: Detections):
        """Feed detections (of one or more scans, sorted by time); returns the rows of the scans (a
        pandas.DataFrame of :data:`TRACK_COLUMNS`)."""
        import datetime as dt

        from stonesoup.models.measurement.linear import LinearGaussian
        from stonesoup.types.detection import Detection

        if det.time_s.size == 0:
            return _table([], None)
        if self._plane is None:
            self.origin = _centre(det)
            self._plane = _tangent_plane(*self.origin)
        to_en, from_en = self._plane
        e, n = to_en(det.lat, det.lon, det.h)
        extra = self.options.extra_sigma_m**2 * np.eye(2)
        epoch = dt.datetime(1970, 1, 1)
        times, first = np.unique(det.time_s, return_index=True)
        bounds = list(first) + [det.time_s.size]
        rows: list = []
        for j, t_s in enumerate(times):
            t = epoch + dt.timedelta(seconds=float(t_s))
            dets = []
            for i in range(bounds[j], bounds[j + 1]):
                model = LinearGaussian(
                    ndim_state=4, mapping=(0, 2), noise_covar=det.cov_en[i] + extra
                )
                d = Detection(np.array([[e[i]], [n[i]]]), timestamp=t, measurement_model=model)
                d.row, d.h, d.bias = int(det.row[i]), float(det.h[i]), det.bias_cov_en[i]
                d.hint = "" if det.hint is None else det.hint[i]
                d.order = i
                dets.append(d)
            self._scan(dets, t, rows)
        return _table(rows, from_en)

    def _scan(self, dets, t, rows) -> None:
        from stonesoup.types.hypothesis import SingleHypothesis
        from stonesoup.types.state import GaussianState
        from stonesoup.types.track import Track

        o, updater = self.options, self.updater
        # 1. confirmed tracks first: global nearest neighbour within the gate
        used = set()
        for c, (pred, d) in zip(
            self.confirmed, self._associate([c[0] for c in self.confirmed], dets, t)
        ):
            if d is not None:
                c[0].append(updater.update(SingleHypothesis(pred, d)))
                used.add(d.order)
                c[2] += 1
                c[3] = 0
                c[4] = d
            else:
                c[0].append(pred)
                c[3] += 1
        # 2. tentative tracks on what is left
        rest = [d for d in dets if d.order not in used]
        taken = set()
        for c, (pred, d) in zip(
            self.tentative, self._associate([c[0] for c in self.tentative], rest, t)
        ):
            if d is not None:
                c[0].append(updater.update(SingleHypothesis(pred, d)))
                taken.add(d.order)
                c[1] += 1
                c[3] = d
            else:
                c[0].append(pred)
            c[2] += 1
        rest = [d for d in rest if d.order not in taken]
        # 3. tentative → confirmed (M of N), or dropped
        keep = []
        for c in self.tentative:
            if c[1] >= o.confirm_m:
                self.confirmed.append([c[0], f"T{self.next_id:04d}", c[1], 0, c[3]])
                self.next_id += 1
            elif c[2] < o.confirm_n:
                keep.append(c)
        self.tentative = keep
        # 4. every detection no track took starts a tentative track (in input order: the same ids every run)
        v0 = o.init_speed_mps**2
        for d in rest:
            r = np.asarray(d.measurement_model.noise_covar, dtype=float)
            z = np.asarray(d.state_vector, dtype=float).ravel()
            prior = GaussianState(np.array([[z[0]], [0.0], [z[1]], [0.0]]),
                                  np.diag([r[0, 0], v0, r[1, 1], v0]), timestamp=t)  # fmt: skip
            prior.covar[0, 2] = prior.covar[2, 0] = r[0, 1]
            self.tentative.append([Track([prior]), 1, 1, d])
        # 5. report and delete
        alive = []
        for c in self.confirmed:
            p = np.asarray(c[0].state.covar, dtype=float)
            big = math.sqrt(max(np.linalg.eigvalsh(p[np.ix_([0, 2], [0, 2])]))) > o.max_sigma_m
            gone = c[3] >= o.max_misses or big
            status = "deleted" if gone else ("confirmed" if c[3] == 0 else "coasting")
            rows.append(_row(c[1], c[0], status, c[2], c[3], c[4]))
            if not gone:
                alive.append(c)
        self.confirmed = alive
        for c in self.tentative:
            if c[0].state.timestamp == t:
                rows.append(_row("", c[0], "tentative", c[1], 0, c[3]))

    def _associate(self, tracks: list, dets: list, t) -> list:
        """Global nearest neighbour within the gate: per track (in order) its (prediction, detection or
        None).  The Mahalanobis distance of every pair at once, then one assignment (scipy's
        linear_sum_assignment) in which staying unassigned costs the gate — what Stone Soup's
        GNNWith2DAssignment over a DistanceHypothesiser gives, without its per-pair objects (7–11× faster at 40
        targets: docs/track.md)."""
        from scipy.optimize import linear_sum_assignment

        if not tracks:
            return []
        gate = self.options.gate_sigma
        if self.association == "stonesoup":
            return _stonesoup_gnn(self.predictor, self.updater, gate, tracks, dets, t)
        preds = [self.predictor.predict(tr.state, timestamp=t) for tr in tracks]
        if not dets:
            return [(p, None) for p in preds]
        x = np.array([np.asarray(p.state_vector, dtype=float).ravel()[[0, 2]] for p in preds])
        hp = np.array([np.asarray(p.covar, dtype=float)[np.ix_([0, 2], [0, 2])] for p in preds])
        z = np.array([np.asarray(d.state_vector, dtype=float).ravel() for d in dets])
        r = np.array([np.asarray(d.measurement_model.noise_covar, dtype=float) for d in dets])
        s_ = hp[:, None] + r[None, :]  # (T, D, 2, 2)
        dz = z[None, :, :] - x[:, None, :]
        det_s = s_[..., 0, 0] * s_[..., 1, 1] - s_[..., 0, 1] * s_[..., 1, 0]
        m2 = (s_[..., 1, 1] * dz[..., 0] ** 2 - 2 * s_[..., 0, 1] * dz[..., 0] * dz[..., 1]
              + s_[..., 0, 0] * dz[..., 1] ** 2) / det_s  # fmt: skip
        dist = np.sqrt(np.maximum(m2, 0.0))
        nt, nd = dist.shape
        big = 1e9
        cost = np.full((nt, nd + nt), big)
        cost[:, :nd] = np.where(dist < gate, dist, big)
        cost[np.arange(nt), nd + np.arange(nt)] = gate
        out = [(p, None) for p in preds]
        for i, j in zip(*linear_sum_assignment(cost)):
            if j < nd and cost[i, j] < big:
                out[i] = (preds[i], dets[j])
        return out


def _row(track_id, track, status, n_det, misses, last):
    s = track.state
    x = np.asarray(s.state_vector, dtype=float).ravel()
    p = np.asarray(s.covar, dtype=float)
    cov = p[np.ix_([0, 2], [0, 2])] + last.bias
    return (track_id, s.timestamp, status, x[0], x[2], last.h, x[1], x[3], cov, p, n_det, misses, last.row,
            last.hint)  # fmt: skip


def _stonesoup_gnn(predictor, updater, gate, tracks, dets, t):
    """The reference association: Stone Soup's GNN over every track-detection pair."""
    from stonesoup.dataassociator.neighbour import GNNWith2DAssignment
    from stonesoup.hypothesiser.distance import DistanceHypothesiser
    from stonesoup.measures import Mahalanobis

    hyp = DistanceHypothesiser(predictor, updater, Mahalanobis(), missed_distance=gate)
    assoc = GNNWith2DAssignment(hyp).associate(set(tracks), set(dets), t)
    return [(assoc[tr].prediction, assoc[tr].measurement if assoc[tr] else None) for tr in tracks]


def _table(rows, from_en):
    import pandas as pd

    from boresight.uncertainty import summarize_covariance

    if not rows:
        return pd.DataFrame(columns=list(TRACK_COLUMNS))
    tid, ts, status, e, n, h, ve, vn, cov, p, n_det, misses, last_row, hint = (
        list(x) for x in zip(*rows)
    )
    lat, lon = from_en(np.array(e), np.array(n), np.array(h))
    cov = np.array(cov)
    ce90 = summarize_covariance(cov, np.zeros(len(cov))).ce90
    ve, vn = np.array(ve), np.array(vn)
    p = np.array(p)
    speed = np.hypot(ve, vn)
    with np.errstate(invalid="ignore", divide="ignore"):
        # the speed's 1σ: its gradient (ve, vn)/speed through the velocity's covariance
        g = np.stack([ve, vn], axis=1) / np.where(speed > 0, speed, 1.0)[:, None]
        pv = p[:, [1, 3]][:, :, [1, 3]]
        s_speed = np.sqrt(np.einsum("ni,nij,nj->n", g, pv, g))
    times = [pd.Timestamp(t).tz_localize("UTC").isoformat(timespec="microseconds") for t in ts]
    return pd.DataFrame({
        "track_id": tid, "time": times, "status": status,
        "lat_deg": np.round(np.degrees(lat), 9), "lon_deg": np.round(np.degrees(lon), 9), "h_m": np.round(h, 3),
        "speed_mps": np.round(speed, 4), "course_deg": np.round(np.mod(np.degrees(np.arctan2(ve, vn)), 360.0), 3),
        "vel_east_mps": np.round(ve, 4), "vel_north_mps": np.round(vn, 4), "ce90_m": np.round(ce90, 3),
        "cov_ee_m2": np.round(cov[:, 0, 0], 4), "cov_en_m2": np.round(cov[:, 0, 1], 4),
        "cov_nn_m2": np.round(cov[:, 1, 1], 4), "speed_sigma_mps": np.round(s_speed, 4),
        "n_detections": n_det, "n_misses": misses, "detection_row": last_row, "hint_id": hint,
    })  # fmt: skip
