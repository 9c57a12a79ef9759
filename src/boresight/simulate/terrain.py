"""Synthetic terrain: deterministic fractal DEMs for tests, benchmarks and the flight-test replica."""

from __future__ import annotations

import math

import numpy as np

from boresight.terrain.dem import DEM, dem_from_array

__all__ = ["fractal_heights", "fractal_dem"]


def fractal_heights(
    n_rows: int, n_cols: int, relief_m: float, seed: int, beta: float = 3.2
) -> np.ndarray:
    """Spectral-synthesis fractal surface (power spectrum ∝ k^−β), scaled to [0, relief_m]."""
    rng = np.random.default_rng(seed)
    ky = np.fft.fftfreq(n_rows)[:, None]
    kx = np.fft.rfftfreq(n_cols)[None, :]
    k = np.hypot(kx, ky)
    k[0, 0] = 1.0
    amp = k ** (-beta / 2.0)
    amp[0, 0] = 0.0
    phase = rng.uniform(0, 2 * np.pi, amp.shape)
    spec = amp * (rng.normal(size=amp.shape) + 0j) * np.exp(1j * phase)
    z = np.fft.irfft2(spec, s=(n_rows, n_cols))
    z -= z.min()
    return z * (relief_m / z.max())


def fractal_dem(
    lat0_deg: float = 34.0,
    lon0_deg: float = 108.0,
    size_km: float = 60.0,
    post_m: float = 30.0,
    relief_m: float = 2000.0,
    base_m: float = 500.0,
    seed: int = 7,
    datum: str = "ellipsoid",
) -> DEM:
    """A square fractal DEM of *size_km* with posts every *post_m* (heights base … base + relief, in *datum*)."""
    n = int(round(size_km * 1000.0 / post_m)) + 1
    dlat = post_m / 111_320.0
    dlon = post_m / (111_320.0 * math.cos(math.radians(lat0_deg)))
    h = base_m + fractal_heights(n, n, relief_m, seed)
    return dem_from_array(
        h, lat0_deg, lon0_deg, dlat, dlon, datum=datum, name=f"fractal(seed={seed})"
    )
