"""Benchmark: horizons and svf of sierra_30m.tif (1100², 36 azimuths), every mode and backend.

Run: ``python tests/benchmarks/bench_horizon.py [--dem PATH] [--directions 36] [--radius 3000]``.
Each case runs in its own process so that its peak memory (max RSS) is its own. Prints, side by
side: the compute time of the ``svf`` product (horizons + svf, no file I/O) in seconds and
Mpixel/s, the peak memory, and the accuracy of its horizons against the exact mode on OpenCL
(mean |Δσ| in degrees; svf RMS). Peers measured on this machine class (shared/data/README.md,
3000 m radius) are printed beside. Targets (issue 3, 2-core CI machine): svf with the default
mode ≤ 1.0 s; multires at 3000 m ≤ 3 s.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
PEERS = {"RVT sky_view_factor": 10.8, "WhiteboxTools": 32.6, "SAGA ta_lighting": 35.6, "horayzon": 94.8,
         "GRASS r.horizon": 100.0}
CASES = ("auto-opencl", "exact-opencl", "multires-opencl", "pixels-opencl", "exact-numpy", "multires-numpy")
"""mode-backend; ``multires`` marches along the sweep lines, ``pixels`` is the 2-D per-pixel march
(``pixels-numpy`` takes about 3 minutes here: pass it in ``--cases`` to include it)."""


def run_case(case: str, dem: Path, directions: int, radius: float, out: Path) -> dict:
    """In the child process: time one case, save its slopes and svf."""
    sys.path.insert(0, str(ROOT))
    from compute import backend as backend_mod
    from compute import horizon as hz
    from compute.terrain import TerrainParams
    from tiles.raster import read_dem

    mode, be_name = case.split("-")
    march = "pixels" if mode == "pixels" else "lines"
    mode = "multires" if mode == "pixels" else mode
    d = read_dem(dem)
    grid = hz.Grid.from_spacing(d.dx, d.dy)
    be = backend_mod.select(be_name, allow_fallback=False)
    params = TerrainParams(directions=directions, horizon=mode, radius_m=radius, march=march)
    if be_name == "opencl":  # build the programs and warm the caches on a small raster
        be.terrain(d.height[:64, :64], hz.Grid.from_spacing(d.dx[:64], d.dy[:64]), "svf", params)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    svf = be.terrain(d.height, grid, "svf", params)
    dt = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    hor = be.terrain(d.height, grid, "horizon", params)
    np.save(out / f"{case}-svf.npy", svf[0].astype(np.float32))
    np.save(out / f"{case}-hor.npy", hor.astype(np.float32))
    return {"seconds": dt, "peak_mb": rss / 1024, "delta_mb": (rss - rss0) / 1024, "pixels": int(d.height.size),
            "device": getattr(be, "device", "numpy")}


def equal_radius_reference(dem: Path, directions: int, radius: float) -> tuple[tuple[slice, slice], np.ndarray]:
    """Exact horizons (deg) within ``radius`` on the central 200² pixels, from a crop with a full-radius margin."""
    sys.path.insert(0, str(ROOT))
    from compute import geometry as hz
    from tests.truth import lines_brute_force
    from tiles.raster import read_dem

    d = read_dem(dem)
    rows, cols = d.shape
    margin = int(np.ceil(radius / min(d.dx.min(), d.dy.min()))) + 2
    r0, c0 = rows // 2 - 100, cols // 2 - 100
    a0, b0 = max(0, r0 - margin), max(0, c0 - margin)
    a1, b1 = min(rows, r0 + 200 + margin), min(cols, c0 + 200 + margin)
    grid = hz.Grid.from_spacing(d.dx[a0:a1], d.dy[a0:a1])
    t = lines_brute_force(d.height[a0:a1, b0:b1], grid, directions, radius_m=radius)
    inner = (slice(r0 - a0, r0 - a0 + 200), slice(c0 - b0, c0 - b0 + 200))
    return (slice(r0, r0 + 200), slice(c0, c0 + 200)), np.degrees(np.arctan(t[(slice(None), *inner)]))


def main() -> None:
    """Run every case in a subprocess and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dem", type=Path, default=ROOT / "tiles" / "data" / "sierra_30m.tif")
    ap.add_argument("--directions", type=int, default=36)
    ap.add_argument("--radius", type=float, default=3000.0)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        print(json.dumps(run_case(args.case, args.dem, args.directions, args.radius, args.out)))
        return
    cases = args.cases.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        res = {}
        for c in cases:
            p = subprocess.run([sys.executable, __file__, "--case", c, "--out", tmp, "--dem", str(args.dem),
                                "--directions", str(args.directions), "--radius", str(args.radius)],
                               capture_output=True, text=True)
            if p.returncode != 0:
                print(f"{c}: failed\n{p.stderr.strip().splitlines()[-1] if p.stderr else ''}")
                continue
            res[c] = json.loads(p.stdout.strip().splitlines()[-1])
            print(f"  {c}: {res[c]['seconds']:.2f} s", file=sys.stderr)
        ref_case = "exact-opencl" if "exact-opencl" in res else next(iter(res))
        ref_h = np.load(Path(tmp) / f"{ref_case}-hor.npy")
        ref_s = np.load(Path(tmp) / f"{ref_case}-svf.npy")
        n = next(iter(res.values()))["pixels"]
        print(f"{args.dem.name}: {n / 1e6:.2f} Mpx, {args.directions} azimuths, multires radius {args.radius:g} m; "
              f"device: {next((r['device'] for r in res.values() if r['device'] != 'numpy'), '-')}")
        eq = equal_radius_reference(args.dem, args.directions, args.radius)
        print(f"{'case':<17}{'svf s':>8}{'Mpx/s':>8}{'peak MB':>9}{'+MB':>7}{'|dσ| deg':>10}{'bias deg':>10}"
              f"{'svf RMS':>9}{'@R |dσ|':>9}{'@R bias':>9}{'RVT / this':>12}")
        for c, r in res.items():
            h = np.load(Path(tmp) / f"{c}-hor.npy")
            s = np.load(Path(tmp) / f"{c}-svf.npy")
            dh = h - ref_h
            de = h[(slice(None), *eq[0])] - eq[1]
            print(f"{c:<17}{r['seconds']:8.2f}{n / r['seconds'] / 1e6:8.2f}{r['peak_mb']:9.0f}{r['delta_mb']:7.0f}"
                  f"{np.nanmean(np.abs(dh)):10.3f}{np.nanmean(dh):10.3f}{np.sqrt(np.nanmean((s - ref_s) ** 2)):9.4f}"
                  f"{np.nanmean(np.abs(de)):9.3f}{np.nanmean(de):9.3f}"
                  f"{PEERS['RVT sky_view_factor'] / r['seconds']:11.1f}x")
        print("peers, svf at 3000 m on this machine class (s): "
              + ", ".join(f"{k} {v:g}" for k, v in PEERS.items()))
        print(f"|dσ|, bias, svf RMS: against {ref_case} (unlimited range; multires sees only {args.radius:g} m). "
              f"@R: against the exact horizon within {args.radius:g} m (brute force over every line point) "
              f"on the central 200² pixels")


if __name__ == "__main__":
    main()
