"""Benchmark: our horizons and svf against WhiteboxTools', both against horayzon's ray tracing (issue 24, D3).

Run: ``python tests/benchmarks/bench_peers.py [--dem PATH] [--directions 36] [--row-step 1]``.

The truth is horayzon-extpar's Embree ray tracing (``Terrain.horizon_vertex``) on the DEM as a
triangle mesh in Earth-centred coordinates: every pixel centre a vertex at its longitude, latitude
and height on the WGS84 ellipsoid (so the Earth's curvature and each pixel's own true north are
in it, with no map projection between), each cell cut into four triangles at its centre (height
the mean of its corners: the triangle mesh closest to the bilinear surface at this density),
unlimited range (the search reaches past the raster), 0.01° accuracy. Directions are compass
azimuths 360k/D from true north.

Beside it, on the same grid and directions:

- terrashade: ``terrashade shade --product horizon`` (true north, the default), exact horizons,
  with and without ``--curvature``;
- WhiteboxTools (whitebox-workflows from PyPI): ``horizon_angle`` at each direction turned to
  grid north by the raster's meridian convergence, ``max_dist`` past the raster; its own
  ``sky_view_factor`` too. It is given the DEM as Float32 (it writes its results in the input's
  type, and the demo is Int16: whole degrees).

The peers install from PyPI into a venv of Debian's python3 (made once under
``~/.cache/terrashade-bench/peers``, pins in :data:`PEER_PINS`). Prints horizon mean |Δ| (degrees, all
pixel-directions, both sides clamped at :data:`ELEV_MIN_DEG`), its p99, and SVF RMS
(``1 − mean sin(max(σ, 0))`` from each one's horizons; WhiteboxTools' own tool apart), with the
issue's targets, and each one's whole-process time. ``--row-step N`` traces every N-th row only
(faster; the figures are then of those rows).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DEM = ROOT.parent / "shared" / "data" / "topocalc" / "sierra_30m.tif"
PEER_ENV = Path.home() / ".cache" / "terrashade-bench" / "peers"
PEER_PINS = ("whitebox-workflows==2.0.6", "horayzon-extpar==2.1.0", "numpy==1.26.4")
DEBIAN_PYTHON = Path("/usr/bin/python3")
ELEV_MIN_DEG = -30.0
"""Horizons below this are compared as this (horayzon stops searching below it)."""
HORIZON_ACC_DEG = 0.01
TARGETS = {"horizon mean |Δ|": 0.20, "SVF RMS": 0.0025}
"""Issue 24 D3: ahead of WhiteboxTools (recorded by the issue: 0.215° and 0.0025)."""

HORAYZON_SCRIPT = """
import sys, time, json, numpy as np
import horayzon_extpar as hz
z = np.load(sys.argv[1])
t0 = time.perf_counter()
ter = hz.Terrain()
ter.initialise(np.ascontiguousarray(z["vert"]), np.ascontiguousarray(z["face"]), z["centre"], z["pole"])
rows, cols, step, dirs = (int(v) for v in z["meta"])
out = []
for r in range(0, rows, step):
    sl = np.array([r * cols, (r + 1) * cols], dtype=np.uint32)
    out.append(ter.horizon_vertex(dirs, 0.0, sl, float(z["dist"]), 5.0, float(z["acc"]), float(z["elev_min"])))
np.save(sys.argv[2], np.stack(out).astype(np.float32))
print(json.dumps({"seconds": time.perf_counter() - t0}))
"""

WBT_SCRIPT = """
import sys, time, json, numpy as np
import whitebox_workflows as wbw
dem, out, dirs, north, dist = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5])
t0 = time.perf_counter()
wbe = wbw.WbEnvironment()
wbe.verbose = False
r = wbe.read_raster(dem)
bands = []
for k in range(dirs):
    az = (360.0 * k / dirs - north) % 360.0
    bands.append(np.asarray(wbe.horizon_angle(r, azimuth=az, max_dist=dist).to_numpy(), dtype=np.float32))
t1 = time.perf_counter()
svf = np.asarray(wbe.sky_view_factor(r, az_fraction=360.0 / dirs, max_dist=dist, observer_hgt_offset=0.0)
                 .to_numpy(), dtype=np.float32)
t2 = time.perf_counter()
np.savez(out, horizon=np.stack(bands), svf=svf)
print(json.dumps({"horizon_s": t1 - t0, "svf_s": t2 - t1}))
"""


def peer_python() -> tuple[Path | None, str]:
    """A Python with the peers, made once: a venv of Debian's python3 (else this one) with :data:`PEER_PINS`."""
    base = DEBIAN_PYTHON if DEBIAN_PYTHON.exists() else Path(sys.executable)
    py = PEER_ENV / "bin" / "python"
    if not py.exists():
        try:
            subprocess.run([str(base), "-m", "venv", str(PEER_ENV)], check=True, capture_output=True)
            subprocess.run([str(py), "-m", "pip", "install", "-q", *PEER_PINS], check=True, capture_output=True)
        except (subprocess.CalledProcessError, OSError) as e:
            return None, f"the peers are not installable here ({e})"
    probe = subprocess.run([str(py), "-c", "import sys, numpy, whitebox_workflows, horayzon_extpar; "
                            "print(sys.version.split()[0], numpy.__version__)"], capture_output=True, text=True)
    if probe.returncode != 0:
        return None, "the peers are not importable: " + probe.stderr.strip()[-200:]
    ver, npv = probe.stdout.split()
    return py, f"{', '.join(PEER_PINS[:2])} in a venv of {base} (Python {ver}, numpy {npv})"


def ecef(lon: np.ndarray, lat: np.ndarray, h: np.ndarray) -> np.ndarray:
    """WGS84 geodetic to Earth-centred Cartesian, metres, (n, 3)."""
    a, f = 6378137.0, 1.0 / 298.257223563
    e2 = f * (2.0 - f)
    lo, la = np.radians(lon), np.radians(lat)
    n = a / np.sqrt(1.0 - e2 * np.sin(la) ** 2)
    return np.stack([(n + h) * np.cos(la) * np.cos(lo), (n + h) * np.cos(la) * np.sin(lo),
                     (n * (1.0 - e2) + h) * np.sin(la)], axis=-1)


def mesh(dem: Path, directions: int, step: int, dist_m: float, path: Path, subdiv: int = 1) -> tuple[int, int]:
    """The DEM's bilinear surface as horayzon's triangle mesh, written to ``path``.

    Each cell is cut into ``subdiv``² sub-cells at bilinearly interpolated heights, and each sub-cell
    into four triangles at its centre (the mean of its corners, which is the bilinear surface's value
    there): the mesh follows the bilinear surface exactly along every sub-cell edge and converges to it
    as ``subdiv`` grows. Every vertex at its longitude, latitude and height on WGS84, about the centre
    pixel (so float32 keeps millimetres); the pixel centres are vertices 0 … rows·cols − 1, row-major.
    """
    import rasterio
    from rasterio.warp import transform

    with rasterio.open(dem) as ds:
        h = ds.read(1, masked=True).astype(np.float64).filled(np.nan)
        t, crs = ds.transform, ds.crs
    if not np.isfinite(h).all():
        raise SystemExit(f"{dem}: nodata pixels; this benchmark wants a complete DEM")
    rows, cols = h.shape
    s = subdiv
    fr, fc = s * (rows - 1) + 1, s * (cols - 1) + 1
    u = np.arange(fc) / s
    v = np.arange(fr) / s
    c0 = np.minimum(np.floor(u).astype(int), cols - 2)
    r0 = np.minimum(np.floor(v).astype(int), rows - 2)
    a, b = u - c0, v - r0
    hf = ((1 - b)[:, None] * ((1 - a) * h[r0][:, c0] + a * h[r0][:, c0 + 1])
          + b[:, None] * ((1 - a) * h[r0 + 1][:, c0] + a * h[r0 + 1][:, c0 + 1]))
    # vertex numbers: pixel centres first (row-major), then the other fine vertices, then sub-cell centres
    num = np.full((fr, fc), -1, dtype=np.int64)
    num[::s, ::s] = np.arange(rows * cols).reshape(rows, cols)
    rest = num < 0
    num[rest] = rows * cols + np.arange(int(rest.sum()))
    cu, cv = (u[:-1] + u[1:]) / 2, (v[:-1] + v[1:]) / 2
    hc = 0.25 * (hf[:-1, :-1] + hf[:-1, 1:] + hf[1:, :-1] + hf[1:, 1:])
    mid = fr * fc + np.arange((fr - 1) * (fc - 1)).reshape(fr - 1, fc - 1)
    order = np.empty(fr * fc, dtype=np.int64)
    order[num.ravel()] = np.arange(fr * fc)
    uu, vv = np.meshgrid(u, v)
    cuu, cvv = np.meshgrid(cu, cv)
    px = np.concatenate([uu.ravel()[order], cuu.ravel()]) + 0.5
    py = np.concatenate([vv.ravel()[order], cvv.ravel()]) + 0.5
    xs, ys = t * (px, py)
    lon, lat = transform(crs, "EPSG:4326", xs, ys)
    p = ecef(np.asarray(lon), np.asarray(lat), np.concatenate([hf.ravel()[order], hc.ravel()]))
    ref = p[(rows // 2) * cols + cols // 2].copy()
    vert = (p - ref).astype(np.float32)
    nw, ne, sw, se = num[:-1, :-1], num[:-1, 1:], num[1:, :-1], num[1:, 1:]
    # anticlockwise seen from above (x east, y north): the S, E, N and W edges each with the centre
    face = np.concatenate([np.stack([sw, se, mid], -1), np.stack([se, ne, mid], -1),
                           np.stack([ne, nw, mid], -1), np.stack([nw, sw, mid], -1)]).reshape(-1, 3)
    # horayzon's "up" is the line from its Earth centre: the point where the ellipsoid's normal at the
    # DEM's centre meets the polar axis makes it the geodetic vertical (the geocentric one is 0.18° off)
    a_e, f_e = 6378137.0, 1.0 / 298.257223563
    e2 = f_e * (2.0 - f_e)
    lat0 = np.radians(float(lat[(rows // 2) * cols + cols // 2]))
    n0 = a_e / np.sqrt(1.0 - e2 * np.sin(lat0) ** 2)
    centre = (np.array([0.0, 0.0, -e2 * n0 * np.sin(lat0)]) - ref).astype(np.float32)
    pole = (np.array([0.0, 0.0, 6356752.314245]) - ref).astype(np.float32)
    np.savez(path, vert=vert, face=face.astype(np.uint32), centre=centre, pole=pole,
             meta=np.array([rows, cols, step, directions]), dist=dist_m, acc=HORIZON_ACC_DEG, elev_min=ELEV_MIN_DEG)
    return rows, cols


def run(cmd: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"{cmd[:3]} failed: {p.stderr.strip()[-400:]}")
    return time.perf_counter() - t0, p.stdout


def svf_of(deg: np.ndarray) -> np.ndarray:
    return 1.0 - np.mean(np.sin(np.radians(np.maximum(deg, 0.0))), axis=0)


def own_cell(dem: Path, azimuths_grid: np.ndarray, sel: slice, ours: np.ndarray) -> np.ndarray:
    """Where our horizon is the pixel's own surface (reached within 1.5 pixels): there the DEM says nothing
    about the surface's shape inside the cell, and bilinear patches and triangles disagree by design."""
    from terrashade.compute import geometry as geo
    from terrashade.tiles.raster import read_dem
    from tests.truth import ray_march_oracle

    d = read_dem(dem)
    grid = geo.Grid.from_spacing(d.dx, d.dy)
    rr, cc = np.meshgrid(np.arange(d.shape[0])[sel], np.arange(d.shape[1]), indexing="ij")
    near = ray_march_oracle(d.height, grid, azimuths=azimuths_grid, curvature=True, pixels=(rr.ravel(), cc.ravel()),
                            max_px=1.5)
    return np.abs(np.degrees(np.arctan(near)).reshape(len(azimuths_grid), *rr.shape) - ours) < 1e-3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dem", type=Path, default=DEM)
    ap.add_argument("--directions", type=int, default=36)
    ap.add_argument("--row-step", type=int, default=11, help="trace every N-th row (default 11: 100 of 1100)")
    ap.add_argument("--subdiv", type=int, default=2, help="sub-cells a cell side in the truth's mesh (default 2)")
    ap.add_argument("--keep", type=Path, help="save every horizon array (.npz) here")
    a = ap.parse_args()
    if not a.dem.exists():
        print(f"skipped: {a.dem} is absent (../shared/data)")
        return
    py, how = peer_python()
    if py is None:
        print("skipped:", how)
        return
    sys.path.insert(0, str(ROOT))
    import rasterio

    from terrashade.tiles.raster import DemReader

    with DemReader(a.dem) as rd:
        north = rd.grid_north_deg()
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        rows, cols = mesh(a.dem, a.directions, a.row_step, 100_000.0, tmpd / "mesh.npz", a.subdiv)
        (tmpd / "hz.py").write_text(HORAYZON_SCRIPT)
        (tmpd / "wbt.py").write_text(WBT_SCRIPT)
        sel = slice(0, rows, a.row_step)
        print(f"{a.dem.name}: {cols}x{rows}, {a.directions} directions from true north (grid north is "
              f"{north:+.2f}° true), unlimited range, every {a.row_step}. row ({len(range(rows)[sel])} rows); "
              f"peers: {how}")
        w, out = run([str(py), str(tmpd / "hz.py"), str(tmpd / "mesh.npz"), str(tmpd / "hz.npy")])
        truth = np.load(tmpd / "hz.npy").transpose(2, 0, 1).astype(np.float64)  # (D, rows/step, cols)
        print(f"truth: horayzon horizon_vertex on the bilinear surface cut {a.subdiv}x{a.subdiv} a cell "
              f"({4 * a.subdiv ** 2} triangles), WGS84 Earth-centred, {HORIZON_ACC_DEG}° accuracy: {w:.1f} s")
        results: dict[str, tuple[np.ndarray, float]] = {}
        for name, extra in (("terrashade exact --curvature", ["--curvature"]), ("terrashade exact (flat)", [])):
            cmd = [sys.executable, "-m", "terrashade.service.cli", "shade", str(a.dem), "-o", str(tmpd / "ours.tif"),
                   "--product", "horizon", "--horizon", "exact", "--directions", str(a.directions), "-q", *extra]
            w, _ = run(cmd)
            with rasterio.open(tmpd / "ours.tif") as ds:
                results[name] = (ds.read().astype(np.float64)[:, sel], w)
        with rasterio.open(a.dem) as src:  # WhiteboxTools writes its output in the input's type: Int16 truncates
            prof = src.profile | {"dtype": "float32", "nodata": None}
            with rasterio.open(tmpd / "dem32.tif", "w", **prof) as dst:
                dst.write(src.read(1, masked=True).astype(np.float32).filled(np.nan), 1)
        w, out = run([str(py), str(tmpd / "wbt.py"), str(tmpd / "dem32.tif"), str(tmpd / "wbt.npz"), str(a.directions),
                      str(north), "100000"])
        z = np.load(tmpd / "wbt.npz")
        wt = json.loads(out.strip().splitlines()[-1])
        results["WhiteboxTools horizon_angle"] = (z["horizon"].astype(np.float64)[:, sel], wt["horizon_s"])
        found = truth > ELEV_MIN_DEG + HORIZON_ACC_DEG  # the truth met terrain above ELEV_MIN_DEG
        azg = 360.0 * np.arange(a.directions) / a.directions - north
        own = own_cell(a.dem, azg, sel, results["terrashade exact --curvature"][0])
        s_truth = svf_of(truth)
        print(f"pixel-directions compared: {found.sum()} (where the truth meets terrain above {ELEV_MIN_DEG:g}°; "
              f"the rest look off the raster); {100 * (own & found).sum() / found.sum():.0f} % of them have "
              "their horizon on the pixel's own cell")
        print(f"{'':30s} {'horizon mean |Δ|':>16s} {'bias':>7s} {'p99':>6s} {'max':>6s} {'beyond own cell':>15s} "
              f"{'SVF RMS':>8s} {'time':>7s}")
        for name, (deg, secs) in results.items():
            d = deg - truth
            e = np.abs(d[found])
            far = np.abs(d[found & ~own])
            rms = float(np.sqrt(np.mean((svf_of(deg) - s_truth) ** 2)))
            print(f"{name:30s} {e.mean():15.3f}° {d[found].mean():+6.3f}° {np.percentile(e, 99):5.2f}° "
                  f"{e.max():5.1f}° {far.mean():14.3f}° {rms:8.4f} {secs:6.1f} s")
        srms = float(np.sqrt(np.mean((z["svf"].astype(np.float64)[sel] - s_truth) ** 2)))
        print(f"{'WhiteboxTools sky_view_factor':30s} {'':>16s} {'':>7s} {'':>6s} {'':>6s} {'':>15s} "
              f"{srms:8.4f} {wt['svf_s']:6.1f} s")
        print("targets (issue 24): " + ", ".join(f"{k} <= {v:g}" for k, v in TARGETS.items())
              + "; recorded by the issue on its own mesh: WhiteboxTools 0.215°, 0.0025; terrashade then 0.275°, "
              "0.0036")
        if a.keep:
            np.savez(a.keep, truth=truth, own=own, wbt_svf=z["svf"][sel],
                     **{k.split(" (")[0].replace(" ", "_"): v[0] for k, v in results.items()})


if __name__ == "__main__":
    main()
