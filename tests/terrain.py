"""Synthetic height fields and brute-force horizon oracles for the tests."""

from __future__ import annotations

import math

import numpy as np

from terrashade.compute import geometry as hz
from terrashade.compute.horizon.pyramid import bilinear


def fractal(
    rng: np.random.Generator, n: int, slope: float = -3.6, rms_slope: float = 0.35, dx: float = 30.0
) -> np.ndarray:
    """A periodic fractal terrain of n×n (spectral slope ``slope``), scaled to an rms slope."""
    k = np.fft.fftfreq(n)
    kk = np.sqrt(k[:, None] ** 2 + k[None, :] ** 2)
    kk[0, 0] = 1.0
    spec = (rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n))) * kk ** (slope / 2)
    spec[0, 0] = 0.0
    h = np.real(np.fft.ifft2(spec))
    gy, gx = np.gradient(h, dx)
    return h * rms_slope / np.sqrt(np.mean(gx**2 + gy**2)) + 1000.0


def bilinear_ray_horizons(height: np.ndarray, grid: hz.Grid, directions: int, step_px: float = 0.25,
                          radius_m: float | None = None) -> np.ndarray:
    """O(N²) brute force: march every pixel's ray on the bilinear surface, every ``step_px``."""
    h = np.asarray(height, dtype=np.float64)
    rows, cols = h.shape
    rr, cc = np.meshgrid(np.arange(rows, dtype=np.float64), np.arange(cols, dtype=np.float64), indexing="ij")
    s0 = float(min(np.mean(grid.dx), abs(grid.mean_dy)))
    rmax = radius_m if radius_m is not None else math.hypot(rows * abs(grid.mean_dy), cols * float(grid.dx.max()))
    out = np.empty((directions, rows, cols))
    for j, az in enumerate(hz.compass_azimuths(directions)):
        de, dn = math.sin(az), math.cos(az)
        best = np.full(h.shape, -np.inf)
        for tau in np.arange(step_px, rmax / s0 + 1e-9, step_px):
            dist = tau * s0
            col = cc + de * dist / grid.dx[:, None]
            row = rr - dn * dist / abs(grid.mean_dy)
            inside = (col >= 0) & (col <= cols - 1) & (row >= 0) & (row <= rows - 1)
            if not inside.any():
                break
            val = bilinear(h, col, row)
            best = np.where(inside & np.isfinite(val), np.maximum(best, (val - h) / dist), best)
        best[np.isinf(best)] = 0.0
        out[j] = best
    return out
