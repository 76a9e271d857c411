"""Shading accuracy on the real DEMs (issue 5): sky plus directional sun against exact-horizon truth.

Run: ``python tests/benchmarks/accuracy_shade.py [--size 96]``. Per DEM, a crop of the given size;
truth from exact horizons at 256 azimuths with quadrature of the same band-limited CIE sky and the
sun's disc above the exact horizon in its azimuth (``tests/truth.py:shading_errors``); ours from 16
directions through the shaded pipeline (LH table, primal V, directional sun). Prints mean / p95.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from terrashade.compute.horizon import sweeps as hz
from terrashade.tiles.raster import read_dem
from tests.benchmarks.calibrate_eps import DEMS
from tests.truth import shading_errors

CASES = [(12, 20.0), (12, 45.0), (5, 45.0)]


def main() -> None:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--shared", type=Path, default=ROOT.parent / "shared" / "data")
    args = ap.parse_args()
    if not args.shared.is_dir():
        sys.exit(f"real DEMs not found at {args.shared}")
    print(f"relative shading error (sky + sun, albedo 1), mean / p95 (%), {args.size}^2 crops, 16 directions")
    print(f"{'case':<16}" + "".join(f"{n:>16}" for n in DEMS) + f"{'all':>16}")
    for sky, elev in CASES:
        cells, pooled = [], []
        for rel in DEMS.values():
            d = read_dem(args.shared / rel)
            s = min(args.size, *d.shape)
            h = d.height[100 : 100 + s, 100 : 100 + s] if min(d.shape) >= s + 100 else d.height[:s, :s]
            grid = hz.Grid.from_spacing(d.dx[:s], d.dy[:s])
            e = shading_errors(h.astype(np.float64), grid, sky, elev)
            pooled.append(e)
            cells.append(f"{100 * e.mean():6.2f} /{100 * np.percentile(e, 95):6.2f}")
        e = np.concatenate(pooled)
        cells.append(f"{100 * e.mean():6.2f} /{100 * np.percentile(e, 95):6.2f}")
        print(f"{f'cie:{sky} sun {elev:g}':<16}" + "".join(f"{c:>16}" for c in cells))


if __name__ == "__main__":
    main()
