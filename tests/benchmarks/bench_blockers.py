"""Benchmark: sphere blockers cast onto a 256² tile of sierra_30m.tif, against the HF-only tile.

Run: ``python tests/benchmarks/bench_blockers.py [--repeat 5]``. Scenes like the talk's: 25 spheres
(one figure, "Cone Man"), 50 (two objects, "Whale"), 402 (a chain and a ball, "Wrecking Ball"),
clustered 30–300 m above the terrain. Times are for the ``vis`` product through the log route
(16 exact directions, sh_exp per pixel), best of ``--repeat``, in ms per tile, with the added cost
over the HF-only tile; then 10 000 points on meshes above the tile (terrain cast visibility out to
the tile's diagonal, 16 directions, plus the 402 spheres). Targets (issue 4, 2-core machine):
25 spheres add ≤ 30 %; 402 spheres ≤ 150 ms.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from terrashade.compute.blockers import (
    points as points_mod,
    spheres as blockers,
)
from terrashade.compute.horizon import sweeps as hz
from terrashade.compute.pipeline.terrain import TerrainParams
from terrashade.compute.runtime import backend as backend_mod
from terrashade.tiles import demo_dem
from terrashade.tiles.raster import read_dem
from tests.benchmarks.bench_sh import best_of as best


def scene(h: np.ndarray, grid: hz.Grid, n: int, rng: np.random.Generator) -> np.ndarray:
    """n spheres in clusters of ≤ 25 (objects of 40–200 m), 30–300 m above the ground."""
    pts = blockers.terrain_points(h, grid)
    out = []
    while len(out) < n:
        r, c = rng.integers(20, h.shape[0] - 20), rng.integers(20, h.shape[1] - 20)
        centre = pts[r, c] + np.array([0.0, 0.0, rng.uniform(30, 300)])
        size = rng.uniform(40, 200)
        for _ in range(min(25, n - len(out))):
            out.append([*(centre + rng.normal(0, size / 3, 3)), rng.uniform(3, size / 4)])
    return np.array(out)




def main() -> None:
    """Run and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    d = read_dem(demo_dem())
    h = d.height[400:656, 400:656]
    grid = hz.Grid.from_spacing(d.dx[400:656], d.dy[400:656])
    params = TerrainParams(directions=16, vis_domain="log")
    rng = np.random.default_rng(0)
    scenes = {0: None, 25: scene(h, grid, 25, rng), 50: scene(h, grid, 50, rng), 402: scene(h, grid, 402, rng)}
    print("256 x 256 tile of sierra_30m.tif, vis via the log route, 16 exact directions; ms per tile (best of "
          f"{args.repeat})")
    print(f"{'backend':<8}" + "".join(f"{f'{n} spheres':>14}" for n in scenes) + f"{'+% at 25':>10}{'+% at 402':>11}")
    for name in ("opencl", "numpy"):
        try:
            be = backend_mod.select(name, allow_fallback=False)
        except Exception as exc:  # noqa: BLE001 - report and go on
            print(f"{name:<8} unavailable: {exc}")
            continue
        be.terrain(h[:32, :32], hz.Grid.from_spacing(d.dx[:32], d.dy[:32]), "vis", params,
                   spheres=np.array([[0.0, 0.0, 3000.0, 10.0]]))  # build and warm
        rep = args.repeat if name == "opencl" else 1
        ms = {n: 1e3 * best(lambda s=s, be=be: be.terrain(h, grid, "vis", params, spheres=s), rep)
              for n, s in scenes.items()}
        print(f"{name:<8}" + "".join(f"{ms[n]:14.1f}" for n in scenes)
              + f"{100 * (ms[25] / ms[0] - 1):9.0f}%{100 * (ms[402] / ms[0] - 1):10.0f}%")
        pts = blockers.terrain_points(h, grid)[rng.integers(0, 256, 10_000), rng.integers(0, 256, 10_000)]
        pts[:, 2] += rng.uniform(2, 100, len(pts))
        nrm = rng.normal(size=(len(pts), 3))
        nrm[:, 2] = np.abs(nrm[:, 2])
        def fn(be=be, pts=pts, nrm=nrm, name=name) -> None:
            if name == "opencl":
                points_mod.shade_opencl(be.runtime, h, grid, pts, nrm, scenes[402])
            else:
                points_mod.shade_reference(h, grid, pts, nrm, scenes[402])

        fn()
        print(f"{'':<8}10 000 mesh points with 402 spheres: {1e3 * best(fn, rep):.1f} ms")


if __name__ == "__main__":
    main()
