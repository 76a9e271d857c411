"""Benchmark (issue 6): tile jobs against their baselines, side by side.

Run: ``python tests/benchmarks/bench_tiles.py [--radius 5000] [--repeat 2]``. On the demo DEM's
z12 tiles (ingested into a temporary store):

* **halo overhead**: a 3 x 3 block shaded tile by tile (each with its own halo) against the same
  block shaded as one mosaic window (the whole-raster route of ``terrashade shade``);
* **result cache**: a cached tile against shading it;
* **blocker change**: the blocker pass on the cached HF log-SH against the full pipeline with the
  spheres over the tile's window;
* **cold tiles** (issue 28 D9): 20 z12 ``shaded`` PNG tiles one at a time, as the server makes them
  (its job, reach and lighting: the layer's sun at a time never asked), the median against the goal
  of 300 ms and the landed 674 ms, with the time split into read, horizons, far field, shading and
  encode (each stage synchronised with the device), then again under ``--baseline`` (a landed commit) and
  under this tree in child processes one beside the other (:mod:`tests.benchmarks.baseline`);
* **codecs**: decoding and encoding one 512² tile per encoding (the real Fuji tile when
  ``../shared/data`` is there, else the demo DEM).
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

from terrashade.compute.pipeline.terrain import TerrainParams
from terrashade.compute.runtime import backend as backend_mod
from terrashade.service.jobs import tiles as tilejobs
from terrashade.tiles import (
    codecs,
    demo_dem,
    grid,
    halo,
)
from terrashade.tiles.ingest import ingest
from terrashade.tiles.store import TileStore
from tests.benchmarks.bench_sh import best_of as best

BLOCK = (12, 690, 1586)


def row(name: str, ours: float, base: float, base_name: str) -> None:
    """One side-by-side line."""
    print(f"{name:<34} {ours:9.3f} s   {base_name:<28} {base:9.3f} s   ratio {ours / base:6.2f}")


COLD_GOAL_MS, COLD_LANDED_MS = 300.0, 674.0
LANDED = "f0e6d6c"
"""main when issue 28's D9 was last taken up (cold tiles 507 ms there)."""
STAGES = {"heights": "read", "slopes": "horizons", "sun_slopes": "horizons", "far": "far field",
          "lift": "far field", "visibility": "shading", "shade": "shading", "to_host": "shading"}
"""The stages of a tile's render, by the part of the split they count in."""


def cold_tiles(store: TileStore, be: object, n: int = 20) -> dict:
    """Issue 28 D9: cold z12 shaded tiles one at a time, median and the time split (printed, and returned:
    ``median_ms``, ``p90_ms``, ``split_ms``)."""
    import collections

    from terrashade.compute.runtime import stages as stage_mod
    from terrashade.service.jobs import tile_requests
    from terrashade.service.jobs.lighting import TileLight

    spent: dict[str, float] = collections.defaultdict(float)
    saved = []

    def timed(c: type, name: str) -> None:
        f = getattr(c, name)

        def run(self, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
            q = getattr(getattr(self, "runtime", None), "queue", None)
            if q is not None:
                q.finish()
            t0 = time.perf_counter()
            out = f(self, *a, **k)
            if q is not None:
                q.finish()
            spent[STAGES[name]] += time.perf_counter() - t0
            return out

        saved.append((c, name, f))
        setattr(c, name, run)

    for c in (stage_mod.OpenCLStages, stage_mod.NumpyStages):
        for name in STAGES:
            if hasattr(c, name):
                timed(c, name)
    real_window, real_encode = tilejobs.window, tilejobs.encode

    def window(t):  # noqa: ANN001, ANN202
        t0 = time.perf_counter()
        out = real_window(t)
        spent["read"] += time.perf_counter() - t0
        return out

    def encode(bands, job):  # noqa: ANN001, ANN202
        t0 = time.perf_counter()
        out = real_encode(bands, job)
        spent["encode"] += time.perf_counter() - t0
        return out

    tilejobs.window, tilejobs.encode = window, encode
    try:
        ask = tile_requests.TileAsk("shaded", "png", light=TileLight(datetime="2026-06-02T10:17Z"))
        todo = store.dem_tiles("sierra", 12)[:n + 1]
        times = []
        for i, (z, x, y) in enumerate(todo):
            f = tile_requests.look_up(store, "sierra", z, x, y, ask, backend_id=tilejobs.backend_id(be),
                                      max_work=1 << 40)
            assert f is not None
            if i == 0:  # (the first compiles the kernels)
                tilejobs.shade_tile(f.task, be, cache=False)
                spent.clear()
                continue
            t0 = time.perf_counter()
            tilejobs.shade_tile(f.task, be, cache=False)
            times.append(time.perf_counter() - t0)
    finally:
        tilejobs.window, tilejobs.encode = real_window, real_encode
        for c, name, f in saved:
            setattr(c, name, f)
    med = 1e3 * float(np.median(times))
    print(f"cold z12 shaded PNG tiles, one at a time ({len(times)}): median {med:.0f} ms (p90 "
          f"{1e3 * float(np.percentile(times, 90)):.0f}); goal {COLD_GOAL_MS:.0f} ms ({med / COLD_GOAL_MS:.2f}x), "
          f"landed {COLD_LANDED_MS:.0f} ms ({med / COLD_LANDED_MS:.2f}x)")
    total = sum(spent.values())
    other = 1e3 * sum(times) - 1e3 * total
    parts = [(k, 1e3 * v / len(times)) for k, v in sorted(spent.items(), key=lambda kv: -kv[1])]
    print("  split per tile: " + ", ".join(f"{k} {v:.0f} ms" for k, v in parts) +
          f", the rest (look-ups, normals, assembly) {other / len(times):.0f} ms")
    return {"median_ms": med, "p90_ms": 1e3 * float(np.percentile(times, 90)),
            "split_ms": {**{k: round(v, 1) for k, v in parts}, "rest": round(other / len(times), 1)}}


def cold_paired(ref: str) -> None:
    """The cold tiles under commit ``ref`` and under this tree, one child process beside the other."""
    from tests.benchmarks import baseline

    code = ("import json, tempfile; from pathlib import Path; from tests.benchmarks import bench_tiles as b\n"
            "from terrashade.compute.runtime import backend\n"
            "with tempfile.TemporaryDirectory() as d:\n"
            "    store = b.TileStore(Path(d) / 's.sqlite')\n"
            "    b.ingest(b.demo_dem(), store, 'sierra', zooms=(10, 12))\n"
            "    print(json.dumps(b.cold_tiles(store, backend.select('auto'))))")
    print(f"cold tiles paired with {ref} ({baseline.resolve(ref)[:10]}), each in its own process:")
    runs = {which: baseline.run_json(which, code) for which in (ref, None)}
    for which, r in ((None, runs[None]), (ref, runs[ref])):
        print(f"  {which or 'now':<8} median {r['median_ms']:.0f} ms (p90 {r['p90_ms']:.0f})  {r['split_ms']}")
    print(f"  ratio {runs[ref]['median_ms'] / runs[None]['median_ms']:.2f}x faster; goal {COLD_GOAL_MS:.0f} ms: "
          f"{'met' if runs[None]['median_ms'] <= COLD_GOAL_MS else 'MISSED'}")


def main() -> None:
    """Print the timings."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=5000.0, help="halo radius, metres")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--baseline", default=LANDED, help="a commit to pair the cold tiles with ('none': skip)")
    args = ap.parse_args()
    be = backend_mod.select("auto")
    print(f"backend {be.name} {getattr(be, 'device', '')}; halo {args.radius:.0f} m")
    with tempfile.TemporaryDirectory() as d:
        store = TileStore(Path(d) / "s.sqlite")
        t0 = time.perf_counter()
        ingest(demo_dem(), store, "sierra", zooms=(10, 12))
        n = len(store.dem_tiles("sierra"))
        print(f"ingest of the demo DEM, z10-12 ({n} tiles): {time.perf_counter() - t0:.2f} s")
        z, x0, y0 = BLOCK
        job = tilejobs.TileJob("svf", TerrainParams(directions=16), radius_m=args.radius)

        def tiles() -> None:
            for j in range(3):
                for i in range(3):
                    w = tilejobs.window_far(tilejobs.tile_task(store, "sierra", z, x0 + i, y0 + j, job), be)
                    tilejobs.shade_far(w, job, be)

        rch = tilejobs.tile_task(store, "sierra", z, x0 + 1, y0 + 1, job).reach

        def mosaic() -> None:  # the whole range at full resolution, as before issue 16
            w = halo.assemble(store.fetcher("sierra"), z, x0, y0, size=rch.size, radius_px=rch.reach_px, nx=3, ny=3)
            tilejobs.shade_window(w, job, be)

        print(f"near field {rch.near_px} px per side around 256-px tiles, far field from zooms "
              f"{[lv.frame.z for lv in rch.levels]}, range {rch.reach_m / 1000:.1f} km")
        row("9 tiles one by one (svf)", best(tiles, args.repeat), best(mosaic, args.repeat), "one 3x3 mosaic window")

        t = (z, x0 + 1, y0 + 1)
        task = tilejobs.tile_task(store, "sierra", *t, job)
        fresh = best(lambda: tilejobs.render_tile(task, be, use_cache=False), args.repeat)
        tilejobs.render_tile(task, be)
        hit = best(lambda: tilejobs.render_tile(tilejobs.tile_task(store, "sierra", *t, job), be), args.repeat)
        row("cached tile (svf PNG)", hit, fresh, "shading it (window + encode)")

        vjob = tilejobs.TileJob("vis", TerrainParams(directions=16, vis_domain="log"), radius_m=args.radius, fmt="npy")
        f = grid.TileFrame.for_tile(*t)
        lon, lat = f.lonlat(np.array([100.0, 160.0]), np.array([120.0, 90.0]))
        hmax = float(np.nanmax(store.dem_heights("sierra", *t)))
        spheres = [{"lon": float(a), "lat": float(b), "height_m": hmax + 80.0, "radius_m": 30.0} for a, b in
                   zip(lon, lat, strict=True)]
        vtask = tilejobs.tile_task(store, "sierra", *t, vjob)
        tilejobs.hf_logsh(vtask, be)  # fill the HF cache
        cached = best(lambda: tilejobs.blocker_pass(tilejobs.tile_task(store, "sierra", *t, vjob), be, spheres),
                      args.repeat)

        def full() -> None:
            w = tilejobs.window(tilejobs.tile_task(store, "sierra", *t, vjob))
            tilejobs.shade_window(w, vjob, be, tilejobs.spheres_in_frame(w.frame, spheres))

        row("blocker change on cached HF log-SH", cached, best(full, args.repeat), "full pipeline with spheres")

        cold_tiles(store, be)
    if args.baseline != "none":
        cold_paired(args.baseline)

    fuji = ROOT.parent / "shared" / "data" / "martini" / "fuji.png"
    if fuji.exists():
        h = codecs.decode(fuji.read_bytes(), "mapbox")
        src = "fuji.png"
    else:
        from terrashade.tiles.raster import read_dem

        h = np.nan_to_num(read_dem(demo_dem()).height[:512, :512], nan=1000.0)
        src = "demo DEM"
    print(f"codecs, one 512² tile ({src}), best of {max(args.repeat, 3)}:")
    for enc, fmt in [("mapbox", "png"), ("mapbox", "webp"), ("terrarium", "png"), ("gray16", None),
                     ("float32", None), ("exr", None)]:
        data = codecs.encode(h, enc, fmt=fmt)
        te = best(lambda e=enc, f=fmt: codecs.encode(h, e, fmt=f), max(args.repeat, 3))
        td = best(lambda b=data, e=enc: codecs.decode(b, e), max(args.repeat, 3))
        print(f"  {enc:<10} {fmt or '':<5} {len(data) / 1024:7.0f} KiB   encode {te * 1e3:7.1f} ms   "
              f"decode {td * 1e3:6.1f} ms")


if __name__ == "__main__":
    main()
