"""Study: which resampling kernel makes tiled-ingest slopes match the source's.

Run: ``python tests/benchmarks/study_resampling.py [--tiles 4]``. The demo DEM (30 m, USA
Contiguous Albers: its grid is turned about 14° from Web Mercator's there) is reprojected onto
inner z12 tiles (30.4 m ground pixels) with each candidate kernel, and its slope field
(``np.gradient`` of the heights over the tile's metre spacing) compared against a reference:
``lanczos`` onto the 4× finer frame (z14), box-averaged 4 × 4.

Columns:

* ``rms°``: RMS slope error against the reference, degrees;
* ``mean°``: mean slope (the source's own, on its grid over the same area, is printed above);
* ``diag``: energy of the slope field's second differences along both diagonals, as a ratio
  to the reference's (the cross-hatch's texture: 1 is the reference, less is smoother);
* ``mod``: spatial modulation of sharpness: the local (Gaussian σ = 4 px) energy of the heights'
  Laplacian, divided by the reference's, its coefficient of variation over the tile (the moiré: a
  kernel whose smoothing changes with the sub-pixel phase of the rotated source grid scores high);
* ``ph0``/``ph½``: that ratio's mean where the tile pixel centre falls on a source pixel centre
  (phase weight < 0.1) and where it falls between four (> 0.35);
* ``ms``: milliseconds per tile.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from terrashade.tiles import (
    demo_dem,
    grid,
)
from terrashade.tiles.ingest import open_raster, reproject_window

TILES = [(690, 1587), (691, 1587), (690, 1588), (691, 1588), (690, 1589), (691, 1586), (692, 1587), (692, 1588)]
"""The z12 tiles the demo DEM covers completely."""
METHODS = ["bilinear", "cubic", "cubic_spline", "lanczos", "bilinear@2x", "cubic@2x", "lanczos@2x"]


def frame(z: int, x: int, y: int, up: int) -> grid.TileFrame:
    """Tile (z, x, y) as a frame ``up`` times finer (same footprint)."""
    k = up.bit_length() - 1
    return grid.TileFrame(z + k, y * 256 * up, x * 256 * up, 256 * up, 256 * up, 256)


def box(a: np.ndarray, k: int) -> np.ndarray:
    """k × k means."""
    n = a.shape[0] // k
    return a.reshape(n, k, n, k).mean(axis=(1, 3))


def slope(h: np.ndarray, f: grid.TileFrame) -> np.ndarray:
    """Slope in degrees, central differences over the frame's metre spacing."""
    gy, gx = np.gradient(h.astype(np.float64))
    gx = gx / f.dx[:, None]
    gy = gy / float(np.mean(f.dy))
    return np.degrees(np.arctan(np.hypot(gx, gy)))


def diag_energy(s: np.ndarray) -> float:
    """Mean squared second difference along both diagonals."""
    c = s[1:-1, 1:-1]
    d1 = s[2:, 2:] - 2 * c + s[:-2, :-2]
    d2 = s[2:, :-2] - 2 * c + s[:-2, 2:]
    return float(np.mean(d1 ** 2) + np.mean(d2 ** 2))


def lap2(h: np.ndarray) -> np.ndarray:
    """Squared Laplacian of the heights per pixel, interior pixels."""
    from scipy.ndimage import laplace

    return (laplace(h.astype(np.float64)) ** 2)[8:-8, 8:-8]


def hf_error(s: np.ndarray, ref: np.ndarray) -> float:
    """RMS of the slope error's part above 1/4 cycle per pixel (degrees): the cross-hatch."""
    e = np.fft.fft2(s - ref)
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(s.shape[0]), np.fft.fftfreq(s.shape[1]), indexing="ij"))
    return float(np.sqrt(np.sum(np.abs(e[f > 0.25]) ** 2)) / s.size)


def alias_frequencies(ds, f: grid.TileFrame) -> np.ndarray:  # noqa: ANN001 - rasterio dataset
    """The source grid's lattice frequencies (and their sums) folded into the tile's band, cycles
    per tile pixel: where a kernel that samples the rotated grid unevenly puts its cross-hatch."""
    from rasterio.warp import transform

    r = np.array([127.0, 127.0, 128.0])
    c = np.array([127.0, 128.0, 127.0])
    lon, lat = f.lonlat(r, c)
    x, y = transform("EPSG:4326", ds.crs, lon.tolist(), lat.tolist())
    col, row = ~ds.transform * (np.array(x), np.array(y))
    jac = np.array([[row[2] - row[0], row[1] - row[0]], [col[2] - col[0], col[1] - col[0]]])  # d(row, col)/d(r, c)
    ks = np.array([(1, 0), (0, 1), (1, 1), (1, -1)], dtype=np.float64)
    kt = ks @ jac  # source lattice frequencies in tile (row, col) cycles per pixel
    kt = kt - np.round(kt)
    return np.concatenate([kt, -kt])


def hatch(s: np.ndarray, ref: np.ndarray, freqs: np.ndarray, radius: float = 0.02) -> float:
    """RMS of the slope error (degrees) within ``radius`` cycles/px of the alias frequencies."""
    e = np.fft.fft2(s - ref)
    fr, fc = np.meshgrid(np.fft.fftfreq(s.shape[0]), np.fft.fftfreq(s.shape[1]), indexing="ij")
    near = np.zeros(s.shape, dtype=bool)
    for k in freqs:
        dr = (fr - k[0] + 0.5) % 1.0 - 0.5
        dc = (fc - k[1] + 0.5) % 1.0 - 0.5
        near |= np.hypot(dr, dc) < radius
    return float(np.sqrt(np.sum(np.abs(e[near]) ** 2)) / s.size)


def phase_weight(ds, f: grid.TileFrame) -> np.ndarray:  # noqa: ANN001 - rasterio dataset
    """Per tile pixel: t_c(1 − t_c) + t_r(1 − t_r) of its centre's fractional source position
    (0 on a source pixel centre, 0.5 half-way between four): how much bilinear smooths there."""
    from rasterio.warp import transform

    r, c = np.meshgrid(np.arange(f.rows, dtype=np.float64), np.arange(f.cols, dtype=np.float64), indexing="ij")
    lon, lat = f.lonlat(r.ravel(), c.ravel())
    x, y = transform("EPSG:4326", ds.crs, lon.tolist(), lat.tolist())
    col, row = ~ds.transform * (np.array(x), np.array(y))
    tc = np.abs((col - 0.5) - np.round(col - 0.5))
    tr = np.abs((row - 0.5) - np.round(row - 0.5))
    return (tc * (1 - tc) + tr * (1 - tr)).reshape(f.rows, f.cols)


def source_mean_slope(ds, f: grid.TileFrame) -> float:  # noqa: ANN001 - rasterio dataset
    """Mean slope of the source on its own grid, over its pixels whose centres are in the tile."""
    from rasterio.warp import transform

    a = ds.read(1).astype(np.float64)
    gy, gx = np.gradient(a, abs(ds.transform.e), ds.transform.a)
    s = np.degrees(np.arctan(np.hypot(gx, gy)))
    rr, cc = np.meshgrid(np.arange(s.shape[0], dtype=np.float64) + 0.5, np.arange(s.shape[1], dtype=np.float64) + 0.5,
                         indexing="ij")
    x, y = ds.transform * (cc.ravel(), rr.ravel())
    lon, lat = transform(ds.crs, "EPSG:4326", list(x), list(y))
    r, c = f.pixel(np.array(lon), np.array(lat))
    inside = ((r > 0.5) & (r < f.rows - 1.5) & (c > 0.5) & (c < f.cols - 1.5)).reshape(s.shape)
    return float(s[inside].mean())


def run(method: str, ds, z: int, x: int, y: int) -> tuple[np.ndarray, float]:  # noqa: ANN001
    """Heights of the tile by ``method`` and the seconds it took."""
    t0 = time.perf_counter()
    if method.endswith("@2x"):
        h = box(reproject_window(ds, frame(z, x, y, 2), resampling=method[:-3]), 2)
    else:
        h = reproject_window(ds, frame(z, x, y, 1), resampling=method)
    return h, time.perf_counter() - t0


def main() -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tiles", type=int, default=len(TILES), help="inner z12 tiles to average over")
    args = ap.parse_args()
    z = 12
    rows: dict[str, list[list[float]]] = {m: [] for m in METHODS}
    src_means = []
    with open_raster(demo_dem()) as ds, warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for x, y in TILES[:args.tiles]:
            f = frame(z, x, y, 1)
            ref_h = box(reproject_window(ds, frame(z, x, y, 4), resampling="lanczos"), 4)
            ref_s = slope(ref_h, f)
            ref_d = diag_energy(ref_s)
            ref_e = lap2(ref_h)
            w = phase_weight(ds, f)[8:-8, 8:-8]
            freqs = alias_frequencies(ds, f)
            src_means.append(source_mean_slope(ds, f))
            for m in METHODS:
                h, dt = run(m, ds, z, x, y)
                s = slope(h, f)
                e = lap2(h)
                lo, hi = (float(e[b].mean() / ref_e[b].mean()) for b in (w < 0.1, w > 0.35))
                rows[m].append([float(np.sqrt(np.mean((s - ref_s) ** 2))), hf_error(s, ref_s), hatch(s, ref_s, freqs),
                                float(s.mean()), diag_energy(s) / ref_d, lo, hi, dt * 1e3])
            rows.setdefault("reference", []).append([0.0, 0.0, 0.0, float(ref_s.mean()), 1.0, 1.0, 1.0, float("nan")])
    print(f"demo DEM, {args.tiles} inner z{z} tiles; source mean slope {np.mean(src_means):.2f}°")
    print(f"{'kernel':<14}{'rms°':>7}{'hf°':>7}{'hatch°':>8}{'mean°':>8}{'diag':>7}{'ph0':>7}{'ph½':>7}{'ms':>7}")
    for m, vals in rows.items():
        v = np.mean(np.array(vals), axis=0)
        print(f"{m:<14}{v[0]:>7.3f}{v[1]:>7.3f}{v[2]:>8.4f}{v[3]:>8.2f}{v[4]:>7.3f}{v[5]:>7.3f}{v[6]:>7.3f}{v[7]:>7.1f}")


if __name__ == "__main__":
    main()
