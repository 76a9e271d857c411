"""Benchmark: the exact horizons against the independent per-pixel ray oracle, and their cost (issue 24).

Run: ``python tests/benchmarks/bench_exact.py [--dem PATH] [--directions 36] [--pixels 2000]``.

Prints, for each near-field length (``near_steps``: the major steps each pixel marches its own ray
before the sweep lines take over) and side by side with the line-blended sweep that issue 24 replaced
(its numpy reference, loaded from git at ``BEFORE``, run now on the same pixels): the mean, bias, p99
and max of |Δσ| in degrees against ``tests/truth.py:ray_march_oracle`` (each pixel's own ray, closed
form per cell, unlimited range) at ``--pixels`` random pixels of the whole DEM, every direction; the
same over every pixel and direction of the sharp 1 m scenes of ``tests/compute/test_horizon.py``, with
the highest horizon any flat-top pixel sees (and the multires marches' there, to the scenes' size); and
the OpenCL time of the horizons of the whole DEM
(kernel and transfers, programs warm; the line-blended kernel took 1.9 s here).
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from terrashade.compute.geometry import Grid
from terrashade.compute.horizon import sweeps as hz
from terrashade.compute.runtime import backend as backend_mod
from terrashade.tiles.raster import read_dem
from tests.compute.test_horizon import sharp_scenes
from tests.truth import ray_march_oracle

BEFORE = "0811aed"
"""The last commit of the line-blended sweep (with midpoints)."""


def before_module():  # noqa: ANN201 - a module loaded from git, or None
    """``compute/horizon.py`` as of :data:`BEFORE` (before the sub-packages: its relative imports are
    pointed at the modules' places now), loaded as ``terrashade.compute._horizon_before`` (None without git)."""
    import importlib.util
    import subprocess
    import types

    try:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{BEFORE}:compute/horizon.py"], capture_output=True,
                             text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    moved = {"": "runtime", "layouts": "runtime.layouts", "pyramid": "horizon.pyramid", "cl_runtime": "runtime.opencl"}
    src = re.sub(r"from \.(\w*) import", lambda m: f"from terrashade.compute.{moved.get(m[1], m[1])} import", src)
    spec = importlib.util.spec_from_loader("terrashade.compute._horizon_before", loader=None)
    mod = types.ModuleType(spec.name)
    mod.__package__ = "terrashade.compute"
    sys.modules[spec.name] = mod  # dataclasses look their module up
    exec(compile(src, f"{BEFORE}:compute/horizon.py", "exec"), mod.__dict__)  # noqa: S102 - our own history
    return mod


def deg(t: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan(t))


def stats(e: np.ndarray) -> str:
    a = np.abs(e[np.isfinite(e)])
    return (f"mean {a.mean():6.3f}  bias {np.nanmean(e):+6.3f}  p99 {np.percentile(a, 99):6.2f}  "
            f"max {a.max():5.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dem", type=Path, default=ROOT.parent / "shared" / "data" / "topocalc" / "sierra_30m.tif")
    ap.add_argument("--directions", type=int, default=36)
    ap.add_argument("--pixels", type=int, default=2000)
    ap.add_argument("--steps", default="2,4,8", help="near-field lengths to compare")
    ap.add_argument("--sharp-only", action="store_true", help="the sharp scenes only (seconds, not minutes)")
    args = ap.parse_args()
    steps = [int(s) for s in args.steps.split(",")]
    be = backend_mod.select("opencl", allow_fallback=False)
    rt = be.runtime

    old = before_module()
    print("== sharp 1 m scenes, every pixel and 16 directions, |Δσ| (deg) against the ray oracle ==")
    scenes = sharp_scenes()
    truth = {n: deg(ray_march_oracle(h, Grid.regular(h.shape[0], 1.0), 16)) for n, (h, _) in scenes.items()}
    if old is not None:
        errs, roof = [], -np.inf
        for n, (h, top) in scenes.items():
            got = deg(old.exact_reference(h, Grid.regular(h.shape[0], 1.0), 16))
            errs.append((got - truth[n]).ravel())
            roof = max(roof, float(got[:, top].max())) if top.any() else roof
        print(f"  before ({BEFORE}, numpy): {stats(np.concatenate(errs))}  highest flat-top horizon {roof:5.2f}")
    for k in steps:
        errs, roof = [], -np.inf
        for n, (h, top) in scenes.items():
            got = deg(hz.exact_opencl(rt, h, Grid.regular(h.shape[0], 1.0), 16, near_steps=k))
            errs.append((got - truth[n]).ravel())
            if top.any():
                roof = max(roof, float(got[:, top].max()))
        print(f"  near_steps {k}: {stats(np.concatenate(errs))}  highest flat-top horizon {roof:5.2f}")
    from terrashade.compute.pipeline.terrain import TerrainParams

    for march in ("lines", "pixels"):  # SN08's marches, to the scenes' size (their sharp-feature error)
        errs, roof = [], -np.inf
        for n, (h, top) in scenes.items():
            p = TerrainParams(directions=16, horizon="multires", march=march, radius_m=float(h.shape[0]))
            got = be.terrain(h, Grid.regular(h.shape[0], 1.0), "horizon", p)
            errs.append((got - truth[n]).ravel())
            if top.any():
                roof = max(roof, float(got[:, top].max()))
        print(f"  multires {march:6s}: {stats(np.concatenate(errs))}  highest flat-top horizon {roof:5.2f}")
    if args.sharp_only:
        return

    d = read_dem(args.dem)
    grid = Grid.from_spacing(d.dx, d.dy)
    h = d.height.astype(np.float32)
    rng = np.random.default_rng(24)
    ok = np.argwhere(np.isfinite(h))
    pick = ok[rng.choice(len(ok), size=min(args.pixels, len(ok)), replace=False)]
    t0 = time.perf_counter()
    want = deg(ray_march_oracle(h, grid, args.directions, pixels=(pick[:, 0], pick[:, 1])))
    print(f"== {args.dem.name} {h.shape[1]}x{h.shape[0]}, {args.directions} directions, unlimited range: "
          f"{len(pick)} random pixels against the ray oracle ({time.perf_counter() - t0:.0f} s) ==")
    if old is not None:
        t0 = time.perf_counter()
        got = old.exact_reference(h, grid, args.directions)
        e = deg(got[:, pick[:, 0], pick[:, 1]]) - want
        print(f"  before ({BEFORE}, numpy {time.perf_counter() - t0:.0f} s): {stats(e)}")
    hz.exact_opencl(rt, h[:64, :64], Grid.from_spacing(d.dx[:64], d.dy[:64]), args.directions)  # warm up
    for k in steps:
        t0 = time.perf_counter()
        got = hz.exact_opencl(rt, h, grid, args.directions, near_steps=k)
        dt = time.perf_counter() - t0
        e = deg(got[:, pick[:, 0], pick[:, 1]]) - want
        print(f"  near_steps {k}: {stats(e)}  OpenCL {dt:5.2f} s")


if __name__ == "__main__":
    main()
