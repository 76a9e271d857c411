"""Benchmark (issue 29 D4): HTTP views against tiles, side by side with the figures the issue measured.

Run: ``python tests/benchmarks/bench_views.py [--views 6] [--tiles 8]``. Starts ``terrashade serve``
on 127.0.0.1 (a temporary store with the demo DEM, the service's defaults) and prints

* a cold 960 × 540 view, the identical view again (the content-keyed result cache: target < 50 ms;
  the issue measured 0.7-1.2 s), its HEAD and its 304;
* fairness: the median time of cold z12 shaded tiles asked one at a time, alone and while a burst of
  cold views is in flight, with the view lane (views hold at most half the compute threads: the default)
  and, as landed before it, with views free to take every thread (``TERRASHADE_VIEW_THREADS`` = the
  compute threads); and how the burst's views were answered (200, or 503 when the lane's queue is full).
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests.benchmarks.bench_client import TILE, serve, view_tiles

CAM = {"lon": -119.27, "lat": 37.43, "height_m": 3600, "look_lon": -119.25, "look_lat": 37.44,
       "look_height_m": 3000, "width": 960, "height": 540}
ISSUE_IDENTICAL_S = (0.7, 1.2)
TARGET_IDENTICAL_MS = 50.0


def timed(c: httpx.Client, method: str, url: str, **kw) -> tuple[httpx.Response, float]:
    t = time.perf_counter()
    r = c.request(method, url, timeout=600, **kw)
    return r, (time.perf_counter() - t) * 1000


def cache_section(c: httpx.Client, base: str) -> None:
    url = f"{base}/layers/sierra/views.png"
    cold, cold_ms = timed(c, "GET", url, params=CAM)
    cold.raise_for_status()
    again = [timed(c, "GET", url, params=CAM)[1] for _ in range(5)]
    head, head_ms = timed(c, "HEAD", url, params=CAM)
    nm, nm_ms = timed(c, "GET", url, params=CAM, headers={"If-None-Match": cold.headers["etag"]})
    med = statistics.median(again)
    print("## one 960 x 540 view")
    print(f"cold: {cold_ms:.0f} ms ({len(cold.content) / 1024:.0f} KB)")
    print(f"identical again (result cache), median of 5: {med:.1f} ms (target < {TARGET_IDENTICAL_MS:.0f} ms; "
          f"the issue measured {ISSUE_IDENTICAL_S[0]:.1f}-{ISSUE_IDENTICAL_S[1]:.1f} s: "
          f"{ISSUE_IDENTICAL_S[0] * 1000 / med:.0f}-{ISSUE_IDENTICAL_S[1] * 1000 / med:.0f}x)")
    print(f"HEAD: {head.status_code} in {head_ms:.1f} ms, Content-Length {head.headers.get('content-length')}; "
          f"If-None-Match: {nm.status_code} in {nm_ms:.1f} ms")


async def _tiles(base: str, tiles: list[tuple[int, int]], when: str) -> list[float]:
    out = []
    async with httpx.AsyncClient(timeout=600) as c:
        for x, y in tiles:
            t = time.perf_counter()
            r = await c.get(base + TILE.format(x=x, y=y, fmt="png"), params={"datetime": when})
            r.raise_for_status()
            out.append((time.perf_counter() - t) * 1000)
    return out


async def _burst(base: str, n: int) -> list[int]:
    async with httpx.AsyncClient(timeout=600) as c:
        rs = await asyncio.gather(*(c.get(f"{base}/layers/sierra/views.png", params={**CAM, "exposure": 0.1 * (i + 1)})
                                    for i in range(n)))
    return [r.status_code for r in rs]


async def fairness_section(base: str, tiles: list[tuple[int, int]], views: int, name: str) -> None:
    half = len(tiles) // 2
    alone = await _tiles(base, tiles[:half], "2026-06-03T09:17:00Z")
    burst = asyncio.create_task(_burst(base, views))
    await asyncio.sleep(0.2)  # (the views are in the pool first)
    t = time.perf_counter()
    during = await _tiles(base, tiles[half:], "2026-06-04T09:17:00Z")
    codes = await burst
    print(f"{name}: alone median {statistics.median(alone):.0f} ms; during the burst median "
          f"{statistics.median(during):.0f} ms ({statistics.median(during) / statistics.median(alone):.2f}x), first "
          f"{during[0]:.0f} ms, all {len(during)} in {(time.perf_counter() - t):.1f} s; views "
          f"{codes.count(200)} x 200, {codes.count(503)} x 503, others {[c for c in codes if c not in (200, 503)]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--views", type=int, default=16, help="views in the burst")
    ap.add_argument("--tiles", type=int, default=12, help="cold tiles timed (half alone, half during the burst)")
    args = ap.parse_args()
    for i, (name, env) in enumerate((("view lane (default)", {}),
                                     ("no lane, as landed", {"TERRASHADE_VIEW_THREADS": "2"}))):
        with tempfile.TemporaryDirectory(prefix="bench-views-") as d:
            proc, base = serve(Path(d) / "s.sqlite", env)
            try:
                _, tiles = view_tiles(base)
                if i == 0:
                    with httpx.Client() as c:
                        cache_section(c, base)
                    print(f"\n## fairness: {args.tiles // 2} cold z12 shaded tiles one at a time, alone and during a "
                          f"burst of {args.views} cold views (2 compute threads)")
                asyncio.run(fairness_section(base, tiles[:args.tiles], args.views, name))
            finally:
                proc.terminate()
                proc.wait(10)


if __name__ == "__main__":
    main()
