"""Benchmark (issue 8): ``terrashade shade`` on a raster far larger than one window, memory bounded.

Run: ``python tests/benchmarks/bench_large.py [--size 20000] [--scheduler sync]``. Builds a
``size`` × ``size`` Int16 GeoTIFF (tiled, deflate) by mirroring the demo DEM, then shades its svf
(16 exact directions, 3 km halo) and reports wall time, throughput and the peak resident memory of
the process tree (sampled every 0.2 s). Target: ≤ 2 GB resident for 20 000 × 20 000.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from terrashade.tiles import demo_dem
from tests.benchmarks.bench_batch import measure

TARGET_MB = 2048


def make_raster(path: Path, size: int) -> None:
    """A mirrored tiling of the demo DEM, written block by block (never whole in memory)."""
    import rasterio
    from rasterio.windows import Window

    with rasterio.open(demo_dem()) as src:
        base = src.read(1)
        prof = src.profile
    base = np.where(base == prof.get("nodata"), np.int16(1500), base).astype(np.int16)
    tile = np.block([[base, base[:, ::-1]], [base[::-1], base[::-1, ::-1]]])  # seamless 2200²
    prof.update(width=size, height=size, dtype="int16", tiled=True, blockxsize=512, blockysize=512,
                compress="deflate", nodata=-32768, BIGTIFF="YES")
    n = tile.shape[0]
    with rasterio.open(path, "w", **prof) as dst:
        for r0 in range(0, size, 2048):
            rows = min(2048, size - r0)
            rr = (np.arange(r0, r0 + rows) % n)
            band = tile[rr]
            cc = np.arange(size) % n
            dst.write(band[:, cc][None], window=Window(0, r0, size, rows))


def main() -> None:
    """Build, shade, report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=20000)
    ap.add_argument("--scheduler", default="sync")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "big.tif"
        make_raster(src, args.size)
        dt, mb, line = measure(["shade", str(src), "-o", str(Path(d) / "svf.tif"), "--radius", "3000", "-q",
                                "--scheduler", args.scheduler])
    mpx = args.size * args.size / 1e6
    print(line)
    print(f"{args.size} x {args.size} ({mpx:.0f} Mpx) svf, {args.scheduler}: {dt:.0f} s, {mpx / dt:.2f} Mpx/s, "
          f"peak RSS {mb:.0f} MB (target <= {TARGET_MB} MB: {'met' if mb <= TARGET_MB else 'missed'})")


if __name__ == "__main__":
    main()
