"""Issue 16: long shadows at any zoom. Per-tile time and memory against the range, seams at a low
sun, and tile horizons against the whole mosaic's exact horizons, in one run.

    python -m tests.benchmarks.bench_range [--quick] [--only time,seams,accuracy]

* **time**: an svf tile (16 directions) at z12, z14 and z16 of a synthetic fractal layer (tiles at
  every zoom from z3, the relief of a mountain range: octaves from 200 km down to 2 m), at ranges of
  5, 20, 50, 100 km and unlimited (the layer's 1° horizon), against the same tile at 5 km; the old
  scheme (the whole range at full resolution, as before issue 16) beside it where it fits.
* **seams**: the directional sun's visibility times its cosine over a 6 × 6 block of z13 tiles of the
  demo DEM, sun in the west at 1°, 2° and 4°: mean step across tile borders over the mean step between
  neighbouring interior pixels (target ≤ 1.10 at 1°), against the old 5 km halo.
* **accuracy**: every z12 tile's horizons (16 directions) against exact horizons of the whole z12
  mosaic (unlimited range, curvature), on the demo DEM and on bigtujunga: mean |Δσ| (target ≤ 0.3°)
  and the share of pixel-directions where both agree that a 2° sun is up (target ≥ 99.5 %).
"""

from __future__ import annotations

import argparse
import math
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from terrashade.compute.pipeline.terrain import TerrainParams
from terrashade.compute.runtime.backend import select
from terrashade.compute.shading.sun import SunPosition, disc_fraction_above
from terrashade.service.jobs import reach as rmod, tiles as tj
from terrashade.tiles import demo_dem, grid, halo
from terrashade.tiles.extent import layer_extent
from terrashade.tiles.store import TileStore

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
BIGTUJUNGA = SHARED / "topotoolbox-dems" / "bigtujunga.tif"
CENTRE = (-118.6, 36.6)  # lon, lat of the synthetic layer
RANGES_KM = (5.0, 20.0, 50.0, 100.0, None)


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# --- a synthetic layer with every zoom ----------------------------------------------------------


class Fractal:
    """A procedural mountain range: random-phase sinusoids, 3 per octave from 200 km to 2 m, amplitude
    falling as wavelength^1.1 (a fractal surface); heights of metres east/north of ``CENTRE``."""

    def __init__(self, seed: int = 16) -> None:
        rng = np.random.default_rng(seed)
        lam = np.repeat(200_000.0 / 2.0 ** np.arange(17), 3)
        ang = rng.uniform(0, math.pi, lam.size)
        self.k = np.stack([np.cos(ang), np.sin(ang)], 1) * (2 * math.pi / lam)[:, None]
        self.a = 600.0 * (lam / 200_000.0) ** 1.1
        self.phase = rng.uniform(0, 2 * math.pi, lam.size)

    def tile(self, z: int, x: int, y: int, size: int = 256) -> np.ndarray:
        r = (y * size + np.arange(size) + 0.5)
        c = (x * size + np.arange(size) + 0.5)
        lat = grid.row_latitude(z, r, size)
        lon = grid.col_longitude(z, c, size)
        north = np.radians(lat - CENTRE[1]) * 6_371_000.0
        east = np.radians(lon - CENTRE[0]) * 6_371_000.0 * math.cos(math.radians(CENTRE[1]))
        out = np.full((size, size), 2500.0)
        for (kx, ky), a, p in zip(self.k, self.a, self.phase, strict=True):
            if a < 0.05 * grid.pixel_size_m(z, size):  # far below a pixel: averaged out
                continue
            out += a * np.sin(kx * east[None, :] + ky * north[:, None] + p)
        return out.astype(np.float32)


def synthetic_store(path: Path, zooms: tuple[int, int], reach_km: float = 130.0) -> TileStore:
    """Tiles of :class:`Fractal` at every zoom, out to ``reach_km`` around the centre (finer zooms only
    a few tiles around it: all that the near and far fields read)."""
    st = TileStore(path)
    st.create_layer("fractal")
    f = Fractal()
    with st.bulk() as b:
        for z in range(zooms[0], zooms[1] + 1):
            _, cx, cy = grid.tile_for(CENTRE[0], CENTRE[1], z)
            tile_km = grid.pixel_size_m(z) * 256 / 1000.0 * math.cos(math.radians(CENTRE[1]))
            n = max(3, math.ceil(reach_km / tile_km) + 1)
            n = min(n, 3) if z > 10 else n
            m = 1 << z
            todo = {(tx % m, ty) for ty in range(cy - n, cy + n + 1) for tx in range(cx - n, cx + n + 1) if 0 <= ty < m}
            for tx, ty in sorted(todo):
                b.put_dem("fractal", z, tx, ty, f.tile(z, tx, ty))
    return st


def time_tile(st: TileStore, layer: str, t: tuple[int, int, int], radius_m: float | None, be, near_px: int,
              repeat: int = 2) -> tuple[float, rmod.Reach]:
    job = tj.TileJob("svf", TerrainParams(directions=16), radius_m=radius_m, fmt="npy")
    rch = rmod.reach(st, layer, *t, radius_m, job.params, near_px=near_px)
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        h = halo.assemble(st.fetcher(layer), *t, size=rch.size, radius_px=rch.near_px)
        far = rmod.far_field(st, layer, *t, rch, h, be, rmod.sky_azimuths(16), 0.13)
        tj.shade_window(h, job, be, far=far, params=rch.params(job.params))
        best = min(best, time.perf_counter() - t0)
    return best, rch


def bench_time(be, quick: bool) -> None:
    print("\n== per-tile time against the range (svf, 16 directions; synthetic fractal layer) ==")
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        st = synthetic_store(Path(d) / "f.sqlite", (3, 16))
        print(f"layer built in {time.perf_counter() - t0:.0f} s; relief "
              f"{layer_extent(st, 'fractal').relief:.0f} m")
        for z in (12, 14, 16):
            _, x, y = grid.tile_for(CENTRE[0], CENTRE[1], z)
            time_tile(st, "fractal", (z, x, y), None, be, halo.NEAR_PX, repeat=1)  # warm: programs, store pages
            t5, _ = time_tile(st, "fractal", (z, x, y), 5000.0, be, halo.NEAR_PX, repeat=3)
            print(f"z{z}: 5 km {t5 * 1000:.0f} ms")
            for r in RANGES_KM[1:]:
                tr, rch = time_tile(st, "fractal", (z, x, y), None if r is None else r * 1000.0, be, halo.NEAR_PX,
                                    repeat=3)
                label = "unlimited" if r is None else f"{r:g} km"
                print(f"  {label:>9}: {tr * 1000:6.0f} ms = {tr / t5:4.2f} x the 5 km time (target <= 2); reach "
                      f"{rch.reach_m / 1000:.0f} km from zooms {[lv.frame.z for lv in rch.levels]}")
            print(f"  peak RSS so far {rss_mb():.0f} MB (target <= 1024)")
        for z in (12, 14):
            if quick and z == 14:
                break
            _, x, y = grid.tile_for(CENTRE[0], CENTRE[1], z)
            t5, _ = time_tile(st, "fractal", (z, x, y), 5000.0, be, halo.NEAR_PX)
            told, rch = time_tile(st, "fractal", (z, x, y), 5000.0, be, halo.MAX_HALO_PX, repeat=1)
            print(f"old scheme z{z} 5 km (full-resolution halo {rch.near_px} px): {told * 1000:.0f} ms; new 5 km "
                  f"{t5 * 1000:.0f} ms ({told / t5:.1f}x faster)")
        print("old scheme z16 5 km: a 2 600-px halo, 5 456² pixels x 16 directions (1.9 GB of slopes): not run")


# --- seams at a low sun --------------------------------------------------------------------------


def _sun_picture(st: TileStore, t: tuple[int, int, int], az: float, el: float, be, radius_m: float | None,
                 near_px: int) -> np.ndarray:
    job = tj.TileJob("svf", TerrainParams(directions=4), radius_m=radius_m, fmt="npy")
    rch = rmod.reach(st, "sierra", *t, radius_m, job.params, near_px=near_px)
    h = halo.assemble(st.fetcher("sierra"), *t, size=rch.size, radius_px=rch.near_px)
    far = rmod.far_field(st, "sierra", *t, rch, h, be, np.array([az]), 0.13)
    p = rch.params(job.params)
    s = be.sun_horizon(h.heights, tj.frame_grid(h.frame), az, p.curvature, p.refraction,
                       far=far)
    sun = SunPosition(az, el)
    vis = disc_fraction_above(el - np.degrees(np.arctan(h.crop(np.asarray(s, np.float64)))), sun.angular_radius_deg)
    n = tj.window_normals(h)
    d = np.array([math.sin(math.radians(az)) * math.cos(math.radians(el)),
                  math.cos(math.radians(az)) * math.cos(math.radians(el)), math.sin(math.radians(el))])
    return vis * np.maximum(np.tensordot(d, n, 1), 0.0)


def seam_ratio(mosaic: np.ndarray, size: int) -> float:
    """Mean |step| across tile borders over the mean |step| between neighbouring interior pixels."""
    steps = []
    for axis in (0, 1):
        d = np.abs(np.diff(mosaic, axis=axis))
        idx = np.arange(d.shape[axis])
        border = (idx % size) == size - 1
        sel = [slice(None), slice(None)]
        sel[axis] = border
        b = d[tuple(sel)]
        sel[axis] = ~border
        i = d[tuple(sel)]
        steps.append((np.nanmean(b), np.nanmean(i)))
    b = np.mean([s[0] for s in steps])
    i = np.mean([s[1] for s in steps])
    return float(b / i)


def bench_seams(be, quick: bool) -> None:
    from terrashade.tiles.ingest import ingest

    print("\n== seams at a low sun: border step / interior step over 6 x 6 z13 tiles of the demo DEM ==")
    with tempfile.TemporaryDirectory() as d:
        st = TileStore(Path(d) / "s.sqlite")
        ingest(demo_dem(), st, "sierra", zooms=(8, 13))
        ts = st.dem_tiles("sierra", 13)
        xs, ys = sorted({t[1] for t in ts}), sorted({t[2] for t in ts})
        x0, y0 = xs[len(xs) // 2 - 3], ys[len(ys) // 2 - 3]
        for el in ((1.0,) if quick else (1.0, 2.0, 4.0)):
            row = []
            schemes = (("old 5 km halo", 5000.0, halo.MAX_HALO_PX), ("new default", None, halo.NEAR_PX))
            for name, radius, near in schemes:
                m = np.full((6 * 256, 6 * 256), np.nan)
                for j in range(6):
                    for i in range(6):
                        m[j * 256:(j + 1) * 256, i * 256:(i + 1) * 256] = _sun_picture(
                            st, (13, x0 + i, y0 + j), 270.0, el, be, radius, near)
                row.append(f"{name} {seam_ratio(m, 256):.3f}")
            print(f"sun 270°, {el:g}°: " + ", ".join(row) + (" (target <= 1.10)" if el == 1.0 else ""))


# --- accuracy against the whole mosaic ---------------------------------------------------------


def accuracy(st: TileStore, layer: str, be, z: int, d: int = 16) -> tuple[float, float, float]:
    ts = st.dem_tiles(layer, z)
    xs, ys = sorted({t[1] for t in ts}), sorted({t[2] for t in ts})
    wf = grid.TileFrame(z, ys[0] * 256, xs[0] * 256, (ys[-1] - ys[0] + 1) * 256, (xs[-1] - xs[0] + 1) * 256, 256)
    whole = halo.assemble_frame(st.fetcher(layer), wf, max_fallback=0)
    ref = be.terrain(whole, tj.frame_grid(wf), "horizon", TerrainParams(directions=d, horizon="exact", curvature=True))
    errs, lit = [], []
    for t in ts:
        job = tj.TileJob("horizon", TerrainParams(directions=d, horizon="exact"), fmt="npy")
        w = tj.window_far(tj.tile_task(st, layer, *t, job), be, sun=False)
        out = tj.shade_far(w, job, be)
        i, j = t[2] - ys[0], t[1] - xs[0]
        r = ref[:, i * 256:(i + 1) * 256, j * 256:(j + 1) * 256]
        ok = np.isfinite(r) & np.isfinite(out)
        errs.append(np.abs(out - r)[ok])
        lit.append(((out < 2.0) == (r < 2.0))[ok])
    e, li = np.concatenate(errs), np.concatenate(lit)
    return float(e.mean()), float(np.percentile(e, 99)), float(li.mean())


def bench_accuracy(be, quick: bool) -> None:
    from terrashade.tiles.ingest import ingest, native_zoom, open_raster

    print("\n== tile horizons against the whole mosaic's exact horizons (16 directions, unlimited range) ==")
    sources = [("demo (sierra)", demo_dem(), (8, 12))]
    if BIGTUJUNGA.is_file() and not quick:
        with open_raster(BIGTUJUNGA) as ds:
            zn = native_zoom(ds, 256)
        sources.append(("bigtujunga", BIGTUJUNGA, (zn - 4, zn)))
    elif not BIGTUJUNGA.is_file():
        print(f"bigtujunga: skipped ({BIGTUJUNGA} absent)")
    for name, src, zooms in sources:
        with tempfile.TemporaryDirectory() as d:
            st = TileStore(Path(d) / "a.sqlite")
            ingest(src, st, "l", zooms=zooms)
            mean, p99, lit = accuracy(st, "l", be, zooms[1])
            print(f"{name} z{zooms[1]}: mean |dsigma| {mean:.3f} deg (target <= 0.3), p99 {p99:.2f} deg; "
                  f"2 deg sun-lit agreement {lit * 100:.2f} % (target >= 99.5)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer cases (a smoke run)")
    ap.add_argument("--only", default="time,seams,accuracy")
    a = ap.parse_args(argv)
    be = select("auto")
    print(f"backend: {be.name} ({getattr(be, 'device', '')})")
    parts = set(a.only.split(","))
    if "accuracy" in parts:
        bench_accuracy(be, a.quick)
    if "seams" in parts:
        bench_seams(be, a.quick)
    if "time" in parts:
        bench_time(be, a.quick)
    print(f"\npeak RSS {rss_mb():.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
