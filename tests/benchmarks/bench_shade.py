"""Benchmark (issue 5): a 512 x 512 tile end to end, OpenCL against the numpy reference, side by side.

Run: ``python tests/benchmarks/bench_shade.py [--size 512] [--repeat 3]``. End to end is: exact
horizons (16 directions) and the sun's sweep, visibility, L∗H table, shading (CIE clear sky plus
the directional sun, diffuse and Phong), 8-bit sRGB encoding and PNG writing. The target on the
2-core CI machine is ≤ 0.3 s with OpenCL. Prints the best of ``--repeat`` runs and the ratio.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from terrashade.compute.geometry import Grid
from terrashade.compute.pipeline import terrain
from terrashade.compute.runtime import backend as backend_mod
from terrashade.compute.shading import (
    lighting,
    shade as shading,
)
from terrashade.compute.shading.sun import SunPosition
from terrashade.tiles import (
    demo_dem,
    images,
)
from terrashade.tiles.raster import read_dem

TARGET_S = 0.3


def run(be: object, h: np.ndarray, grid: Grid, light: lighting.Lighting, mat: shading.Material, out: Path) -> float:
    """One end-to-end tile, seconds."""
    t0 = time.perf_counter()
    rgb = be.render(h, grid, "shaded", terrain.TerrainParams(), light, mat)  # type: ignore[attr-defined]
    images.write_oiio(out, images.to_8bit(rgb), ["R", "G", "B", "A"], half=False)
    return time.perf_counter() - t0


def main() -> None:
    """Print the timings."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--specular", type=float, default=0.1)
    args = ap.parse_args()
    d = read_dem(demo_dem())
    n = args.size
    h = d.height[:n, :n].astype(np.float32)
    grid = Grid.from_spacing(d.dx[:n], d.dy[:n])
    sun = SunPosition(150.0, 30.0)
    light = lighting.Lighting(lighting.cie_sky(12, sun, 0.25), sun, 1.0)
    mat = shading.Material(0.5, args.specular, 32.0)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "tile.png"
        res = {}
        for name in ("opencl", "numpy"):
            try:
                be = backend_mod.select(name)
            except Exception as exc:  # noqa: BLE001 - report and go on
                print(f"{name}: unavailable ({exc})")
                continue
            run(be, h, grid, light, mat, out)  # warm-up: kernel builds, table caches
            reps = args.repeat if name == "opencl" else 1
            res[name] = min(run(be, h, grid, light, mat, out) for _ in range(reps))
            print(f"{name:>7}: {res[name]:7.3f} s  ({getattr(be, 'device', name)})")
    if "opencl" in res and "numpy" in res:
        print(f"{n} x {n} tile end to end: opencl {res['opencl']:.3f} s, numpy {res['numpy']:.2f} s, "
              f"speed-up x{res['numpy'] / res['opencl']:.1f}; target <= {TARGET_S} s: "
              f"{'met' if res['opencl'] <= TARGET_S else 'NOT met'}")


if __name__ == "__main__":
    main()
