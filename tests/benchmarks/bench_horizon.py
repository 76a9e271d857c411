"""Benchmark: horizons and svf of sierra_30m.tif (1100², 36 azimuths), every mode and backend.

Run: ``python tests/benchmarks/bench_horizon.py [--dem PATH] [--directions 36] [--radius 3000] [--whole]``.
Then (``--whole``: only this) the whole process of ``terrashade shade`` against RVT's (rvt-py from PyPI
in a venv of its own, else its recorded time), and the accuracy of our exact horizons and svf against
a brute-force bilinear ray march (issue 16).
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
    from terrashade.compute.horizon import sweeps as hz
    from terrashade.compute.pipeline.terrain import TerrainParams
    from terrashade.compute.runtime import backend as backend_mod
    from terrashade.tiles.raster import read_dem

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
    from terrashade.compute import geometry as hz
    from terrashade.tiles.raster import read_dem
    from tests.truth import lines_brute_force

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


RVT_SCRIPT = """
import sys, time, numpy as np, rasterio, rvt.vis
with rasterio.open(sys.argv[1]) as ds:
    dem = ds.read(1).astype(np.float32); prof = ds.profile; res = abs(ds.transform.a)
    nd = ds.nodata
t0 = time.perf_counter()
out = rvt.vis.sky_view_factor(dem, res, svf_n_dir=int(sys.argv[3]), svf_r_max=int(sys.argv[4]), no_data=nd)["svf"]
print(f"compute {time.perf_counter() - t0:.3f}", file=sys.stderr)
prof.update(dtype="float32", count=1, nodata=None)
with rasterio.open(sys.argv[2], "w", **prof) as dst:
    dst.write(out.astype(np.float32), 1)
"""
RVT_RECORDED_S = 13.6
"""RVT's whole process at its best (issue 24: Debian's python3 with numpy 1.26): used when rvt-py cannot be
installed here."""
RVT_ENV = Path.home() / ".cache" / "terrashade-bench" / "rvt-np126"
RVT_PINS = ("numpy==1.26.4", "scipy==1.13.1", "rasterio==1.3.11")
"""RVT at its best: numpy 1.26 (rvt-py's array code runs about 2.2x faster than on numpy 2.x)."""
DEBIAN_PYTHON = Path("/usr/bin/python3")
RECORDED = {"WhiteboxTools": (0.0025, 0.215), "terrashade before issue 16": (0.0039, 0.275)}
"""SVF RMS and horizon mean |Δ| (degrees) against horayzon's ray tracing on the same DEM (issue 16)."""


def rvt_python() -> tuple[Path | None, str]:
    """A Python with rvt-py at its best, made once: a venv of Debian's python3 (else this interpreter) with
    rvt-py from PyPI (without its GDAL extra: ``rvt.vis`` needs numpy and scipy) and :data:`RVT_PINS`."""
    base = DEBIAN_PYTHON if DEBIAN_PYTHON.exists() else Path(sys.executable)
    py = RVT_ENV / "bin" / "python"
    if not py.exists():
        try:
            subprocess.run([str(base), "-m", "venv", str(RVT_ENV)], check=True, capture_output=True)
            subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "rvt-py"], check=True,
                           capture_output=True)
            subprocess.run([str(py), "-m", "pip", "install", "-q", *RVT_PINS], check=True, capture_output=True)
        except (subprocess.CalledProcessError, OSError):
            return None, "rvt-py not installable here"
    probe = subprocess.run([str(py), "-c", "import sys, numpy, rvt, rvt.vis; print(sys.version.split()[0], "
                            "numpy.__version__)"], capture_output=True, text=True)
    if probe.returncode != 0:
        return None, "rvt-py not importable"
    ver, npv = probe.stdout.split()
    return py, f"rvt-py in a venv of {base} (Python {ver}) with numpy {npv}"


def timed(cmd: list[str]) -> tuple[float, float, str]:
    """One whole process: wall seconds, CPU seconds (user + system of the child), its stderr."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, check=True, capture_output=True, text=True)
    wall_s = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall_s, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), p.stderr


def wall(cmd: list[str], repeat: int = 3) -> float:
    """Best wall time of a whole process, seconds."""
    return min(timed(cmd)[0] for _ in range(repeat))


def startup_commands() -> str:
    """``terrashade --version`` and ``--help``, best of 5 whole processes."""
    exe = [sys.executable, "-m", "terrashade.service.cli"]
    v = min(timed([*exe, "--version"])[0] for _ in range(5))
    h = min(timed([*exe, "--help"])[0] for _ in range(5))
    return f"terrashade --version {v:.2f} s, --help {h:.2f} s (target <= 0.2 s)"


def whole_process(dem: Path, directions: int, radius: float, pairs: int = 3) -> None:
    """terrashade shade against RVT, paired whole processes (wall and CPU time); accuracy against the
    per-pixel ray oracle."""
    import re

    sys.path.insert(0, str(ROOT))
    from terrashade.compute.horizon.visibility import svf_reference
    from terrashade.tiles.raster import read_dem
    from tests.truth import ray_march_oracle

    with tempfile.TemporaryDirectory() as tmp:
        ours_cmd = [sys.executable, "-m", "terrashade.service.cli", "shade", str(dem), "-o", f"{tmp}/svf.tif",
                    "--product",
                    "svf", "--directions", str(directions), "-q", "-v"]
        py, how = rvt_python()
        (Path(tmp) / "rvt_svf.py").write_text(RVT_SCRIPT)
        r_px = int(round(radius / 30.0))
        rvt_cmd = [str(py), f"{tmp}/rvt_svf.py", str(dem), f"{tmp}/rvt.tif", str(directions), str(r_px)]
        timed(ours_cmd)  # warm the file cache and the kernel cache
        ours, rvt = [], []
        for _ in range(pairs):  # paired: each of ours beside one of RVT's, under the same load
            w, c, err = timed(ours_cmd)
            loop = float(re.search(r"done in ([0-9.]+) s", err).group(1))  # type: ignore[union-attr]
            ours.append((w, c, loop))
            if py is not None:
                w, c, err = timed(rvt_cmd)
                rvt.append((w, c, float(re.search(r"compute ([0-9.]+)", err).group(1))))  # type: ignore[union-attr]
        ow, oc, ol = min(ours)
        print(f"\nwhole process, svf, {directions} directions ({pairs} pairs, best): terrashade shade {ow:.2f} s "
              f"wall, {oc:.2f} s CPU (unlimited range; its shade loop: read, horizons, svf, write {ol:.2f} s)")
        if rvt:
            rw, rc, rl = min(rvt)
            print(f"RVT {radius:g} m ({how}): {rw:.2f} s wall, {rc:.2f} s CPU (sky_view_factor itself {rl:.2f} s)")
            print(f"ratios RVT / terrashade: wall {rw / ow:.1f}x (target >= 8x), CPU {rc / oc:.1f}x (target >= 4x), "
                  f"compute {rl / ol:.1f}x; per pair: "
                  + ", ".join(f"{r[0] / o[0]:.1f}x" for o, r in zip(ours, rvt, strict=True)))
        else:
            print(f"RVT: {how}; recorded {RVT_RECORDED_S:.1f} s: {RVT_RECORDED_S / ow:.1f}x (target >= 8x)")
        print(startup_commands())
        hor = subprocess.run([sys.executable, "-m", "terrashade.service.cli", "shade", str(dem), "-o", f"{tmp}/hor.tif",
                              "--product", "horizon", "--north", "grid", "--directions", str(directions), "-q"],
                             capture_output=True)
        if hor.returncode != 0:
            print("horizon product failed:", hor.stderr.decode().strip()[-200:])
            return
        import rasterio

        with rasterio.open(f"{tmp}/hor.tif") as ds:
            h_ours = ds.read().astype(np.float64)
        with rasterio.open(f"{tmp}/svf.tif") as ds:
            s_ours = ds.read(1).astype(np.float64)
    d = read_dem(dem)
    rng = np.random.default_rng(16)
    ok = np.argwhere(np.isfinite(d.height))
    pick = ok[rng.choice(len(ok), size=min(2000, len(ok)), replace=False)]
    rr, cc = pick[:, 0], pick[:, 1]
    from terrashade.compute.geometry import Grid

    t = ray_march_oracle(d.height, Grid.from_spacing(d.dx, d.dy), directions, pixels=(rr, cc))
    ref_deg = np.degrees(np.arctan(t))
    dh = h_ours[:, rr, cc] - ref_deg
    svf_ref = svf_reference(t[:, None, :])[0]
    rms = float(np.sqrt(np.mean((s_ours[rr, cc] - svf_ref) ** 2)))
    print(f"accuracy against the per-pixel ray oracle (tests/truth.py, unlimited range, 2000 random pixels): svf RMS "
          f"{rms:.5f}, horizon mean |d| {np.mean(np.abs(dh)):.4f} deg, bias {np.mean(dh):+.4f} deg, max "
          f"{np.max(np.abs(dh)):.2f} deg")
    print("recorded against horayzon (ray tracing, issue 16; not rerun here): " + "; ".join(
        f"{k}: svf RMS {v[0]:.4f}, mean |d| {v[1]:.3f} deg" for k, v in RECORDED.items()))


def main() -> None:
    """Run every case in a subprocess and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dem", type=Path, default=ROOT / "tiles" / "data" / "sierra_30m.tif")
    ap.add_argument("--directions", type=int, default=36)
    ap.add_argument("--radius", type=float, default=3000.0)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--whole", action="store_true", help="only the whole-process comparison with RVT and the "
                                                          "accuracy against the brute-force march")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        print(json.dumps(run_case(args.case, args.dem, args.directions, args.radius, args.out)))
        return
    if args.whole:
        whole_process(args.dem, args.directions, args.radius)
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
    whole_process(args.dem, args.directions, args.radius)


if __name__ == "__main__":
    main()
