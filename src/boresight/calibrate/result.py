"""What an estimate reports: values, covariance, correlation, χ², outliers, and warnings a user can act on."""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from boresight.errors import InputError
from boresight.parameters import BY_NAME, PARAMETERS, parameter
from boresight.sensor import SensorModel

__all__ = [
    "FitStatistics",
    "Calibration",
    "check_free",
    "summarize_fit",
    "diagnose",
    "OUTLIER_PROBABILITY",
    "FAMILY_FALSE_ALARM",
    "outlier_threshold",
    "CORRELATION_WARN",
]

#: An observation is flagged when its whitened residual norm exceeds the χ²(2) quantile of this probability,
#: or of 1 − FAMILY_FALSE_ALARM / K over K observations where that is higher (:func:`outlier_threshold`).
OUTLIER_PROBABILITY = 0.999
#: the chance that a set of observations with no blunder in it has any flagged (Šidák/Bonferroni over K)
FAMILY_FALSE_ALARM = 0.01


def outlier_threshold(k: int) -> float:
    """Whitened residual norm (σ) above which one of *k* observations is flagged: the χ²(2) quantile of
    max(:data:`OUTLIER_PROBABILITY`, 1 − :data:`FAMILY_FALSE_ALARM` / k) — 3.72 σ up to 10 observations,
    5.12 σ for 5 000, so that a clean set raises a false alarm with probability ≤ 1 % whatever its size.

    >>> round(outlier_threshold(1), 2), round(outlier_threshold(5000), 2)
    (3.72, 5.12)
    """
    p = max(OUTLIER_PROBABILITY, 1.0 - FAMILY_FALSE_ALARM / max(int(k), 1))
    return math.sqrt(-2.0 * math.log1p(-p))  # χ²(2) is exponential: its p quantile is −2 ln(1 − p)


#: |correlation| above this gets a warning (docs/model.md §9).
CORRELATION_WARN = 0.95


@dataclass(frozen=True)
class FitStatistics:
    """Covariance and residual statistics of a fit (internal units)."""

    covariance: np.ndarray
    sigma: np.ndarray
    correlation: np.ndarray
    condition_number: float
    chi2_reduced: float
    rank: int
    residual_px: np.ndarray  # (K, 2) observed − predicted
    residual_norm: np.ndarray  # (K,) whitened |r_k| (σ)
    outlier: np.ndarray  # (K,) bool

    @property
    def rms_px(self) -> float:
        return float(np.sqrt(np.mean(np.sum(self.residual_px**2, axis=1))))


@dataclass(frozen=True)
class Calibration:
    """The result of :func:`~boresight.calibrate.estimate_nonlinear` or :func:`~boresight.calibrate.estimate_linear`."""

    method: str
    loss: str
    free: list
    names: list  # [(parameter, component)]
    start: np.ndarray
    estimate: np.ndarray  # internal units
    fit: FitStatistics
    warnings: list = field(default_factory=list)
    sensor: SensorModel | None = None
    n_obs: int = 0
    iterations: int = 0
    rows: np.ndarray | None = None  # source row of each observation

    def file_units(self):
        """(estimate, 1σ, covariance) in file units (deg, px, m, ppm)."""
        scale = np.array([1.0 / BY_NAME[name].to_internal for name, _ in self.names])
        return (
            self.estimate * scale,
            self.fit.sigma * scale,
            self.fit.covariance * np.outer(scale, scale),
        )

    def labels(self) -> list[str]:
        return [f"{name}.{BY_NAME[name].components[i]}" for name, i in self.names]

    def undetermined(self) -> list[str]:
        """The parameters the observations do not determine (their σ is infinite: in a direction of the
        parameter space the observations do not see), by label."""
        return [lab for lab, sg in zip(self.labels(), self.fit.sigma) if not np.isfinite(sg)]

    def record(self, date: str) -> dict:
        """The ``[calibration]`` table written into the calibrated sensor file (file units)."""
        est, sig, cov = self.file_units()
        return {
            "date": date,
            "method": self.method,
            "loss": self.loss,
            "free": list(self.free),
            "parameters": self.labels(),
            "units": [BY_NAME[name].file_unit for name, _ in self.names],
            "estimate": [float(f"{x:.12g}") for x in est],
            "sigma": [float(f"{x:.6g}") for x in sig],
            "covariance": [[float(f"{x:.6g}") for x in row] for row in cov],
            "correlation": [[round(float(x), 6) for x in row] for row in self.fit.correlation],
            "condition_number": float(f"{self.fit.condition_number:.6g}"),
            "chi2_reduced": float(f"{self.fit.chi2_reduced:.6g}"),
            "observations": int(self.n_obs),
            "outliers": int(self.fit.outlier.sum()),
            "residual_rms_px": float(f"{self.fit.rms_px:.6g}"),
            "warnings": list(self.warnings),
            "undetermined": self.undetermined(),
        }


def check_free(sensor: SensorModel, free, n_obs: int) -> list[str]:
    """Validate a ``--free`` list before any work: names, estimability, enough observations."""
    if isinstance(free, str):
        free = [f.strip() for f in free.split(",") if f.strip()]
    free = list(dict.fromkeys(free))
    if not free:
        raise InputError("free: expected at least one parameter to estimate")
    for name in free:
        parameter(name)  # raises with the list of known names
    if (
        sensor.gimbal_type == "roll-pitch"
        and "gimbal_misalignment" in free
        and "gimbal_offset" in free
    ):
        raise InputError(
            "free: gimbal_misalignment and gimbal_offset cannot both be estimated on a roll-pitch "
            "gimbal: δα and α₀ are the same rotation (Rx(δα)·Rx(α + α₀) = Rx(α + α₀ + δα)); "
            "fix one (free only one of them)"
        )
    if "boresight" in free and "gimbal_misalignment" in free:
        raise InputError(
            "free: boresight and gimbal_misalignment cannot both be estimated: boresight roll and δα "
            "are the same rotation (R(Φ) ends in Rx(Φr), and Rx(Φr)·Rx(δα) = Rx(Φr + δα)); "
            "fix one (free only one of them)"
        )
    n_par = sum(BY_NAME[name].size for name in free)
    if 2 * n_obs < n_par:
        raise InputError(
            f"{n_obs} observations give {2 * n_obs} equations for {n_par} unknowns "
            f"({', '.join(free)}): need at least {math.ceil(n_par / 2)} observations"
        )
    return [p.name for p in PARAMETERS if p.name in free]


def summarize_fit(
    jac_w: np.ndarray, resid_w: np.ndarray, resid_px: np.ndarray, n_par: int
) -> FitStatistics:
    """Covariance (JᵀJ)⁻¹ by SVD, correlation, condition number (of the column-normalised J), χ²."""
    u, s, vt = np.linalg.svd(jac_w, full_matrices=False)
    tol = s.max() * max(jac_w.shape) * np.finfo(float).eps if s.size else 0.0
    rank = int(np.sum(s > tol))
    inv_s2 = np.where(s > tol, 1.0 / np.where(s > tol, s, 1.0) ** 2, 0.0)
    cov = (vt.T * inv_s2) @ vt
    sigma = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sigma, sigma)
    corr = np.nan_to_num(corr)
    norms = np.linalg.norm(jac_w, axis=0)
    _, sn, vtn = np.linalg.svd(jac_w / np.where(norms > 0, norms, 1.0), full_matrices=False)
    cond = float(sn.max() / sn.min()) if sn.min() > 0 else math.inf
    # directions the observations do not determine (column-normalised: whatever the parameters' units): the
    # pseudo-inverse leaves them out of the covariance, which would make the σ of the parameters in them look
    # small — those σ are undetermined (inf), never a number (issue 43: 1σ 0.0008° at condition 8.5e15)
    tol_n = sn.max() * max(jac_w.shape) * np.finfo(float).eps if sn.size else 0.0
    null = vtn[sn <= tol_n] if sn.size else np.zeros((0, jac_w.shape[1]))
    undetermined = (null**2).sum(axis=0) > 1e-6 if null.size else np.zeros(jac_w.shape[1], bool)
    rank = min(rank, int(np.sum(sn > tol_n)))
    if undetermined.any():
        sigma = np.where(undetermined, np.inf, sigma)
        cov = cov.copy()
        cov[undetermined, :] = np.inf
        cov[:, undetermined] = np.inf
    norm = np.sqrt(np.sum(resid_w**2, axis=1))
    dof = max(resid_w.size - n_par, 1)
    threshold = outlier_threshold(norm.size)
    return FitStatistics(
        cov,
        sigma,
        corr,
        cond,
        float(np.sum(resid_w**2) / dof),
        rank,
        resid_px,
        norm,
        norm > threshold,
    )


_YAW_PAIR = {("attitude_bias", 0), ("boresight", 0)}


#: below this change of the attitude over the images (°), the time offset is seen only through the motion
TIME_OFFSET_ATTITUDE_CHANGE_DEG = 0.1


def diagnose(sensor: SensorModel, obs, names, fit: FitStatistics) -> list[str]:
    """Warnings in words a user can act on (docs/model.md §9)."""
    warnings = []
    labels = [f"{n}.{BY_NAME[n].components[i]}" for n, i in names]
    if fit.rank < len(names):
        warnings.append(
            f"rank deficient ({fit.rank} of {len(names)} parameters determined): the observations "
            "cannot separate all free parameters; fix some or add views at other headings and tilts"
        )
    k = len(names)
    for a in range(k):
        for b in range(a + 1, k):
            c = fit.correlation[a, b]
            if abs(c) <= CORRELATION_WARN:
                continue
            pair = {names[a], names[b]}
            if pair == _YAW_PAIR:
                warnings.append(
                    f"boresight yaw and attitude-bias yaw are not separable in level flight "
                    f"(correlation {c:+.3f}) — fix one or add banked passes"
                )
            else:
                warnings.append(
                    f"{labels[a]} and {labels[b]} correlate at {c:+.3f}: this geometry does not "
                    "separate them — fix one, or add views at other headings, tilts and ranges"
                )
    heading = np.broadcast_to(obs.frames.yaw, (obs.n,))
    spread = np.abs(
        np.angle(np.exp(1j * (heading - np.angle(np.mean(np.exp(1j * heading))))))
    ).max()
    if spread < math.radians(20.0):
        warnings.append(
            f"all observations share one heading (within ±{math.degrees(spread):.0f}°): "
            "NED-frame attitude bias and body-frame errors are poorly separated — add views at other headings"
        )
    if ("time_offset", 0) in names and getattr(obs, "trajectory", None) is not None:
        _, pose = obs.at_time_offset(float(sensor.value("time_offset")[0]))
        att = np.stack([np.unwrap(pose.yaw), pose.pitch, pose.roll], axis=1)
        change = float(np.degrees(np.max(np.ptp(att, axis=0)))) if obs.n > 1 else 0.0
        if change < TIME_OFFSET_ATTITUDE_CHANGE_DEG:
            warnings.append(
                f"the attitude changes by only {change:.3g}° over the images (straight, level flight): the "
                "time offset is then seen only through the platform's motion along track, which an attitude "
                "(yaw) bias mimics for targets at one range; the estimate rests on the GCPs' spread in range "
                "— use images from turns, or while the airframe rolls or pitches"
            )
    n_par = len(names)
    if obs.n * 2 < 3 * n_par:
        warnings.append(
            f"only {obs.n} observations for {n_par} parameters: the estimate is barely determined; "
            "use more GCP images"
        )
    if fit.chi2_reduced > 4.0:
        warnings.append(
            f"reduced χ² = {fit.chi2_reduced:.1f}: residuals are larger than the [noise] table "
            "predicts — check the noise model, or blunders (try --loss huber)"
        )
    if fit.outlier.any():
        warnings.append(
            f"{int(fit.outlier.sum())} observation(s) flagged as outliers (whitened residual > "
            f"{outlier_threshold(fit.outlier.size):.2f} σ, which a set of {fit.outlier.size} "
            f"observations without blunders exceeds anywhere with probability ≤ {FAMILY_FALSE_ALARM:.0%}): check "
            "those GCP identifications"
        )
    return warnings
