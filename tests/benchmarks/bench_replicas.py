"""Replicas over PostgreSQL against one process over SQLite, in one run (issue 27 D7):

* the store's round trips per request: ``clock`` (every hot request), ``dem_version`` (every tile
  look-up; a covering index on both engines), ``get_result`` (a cached tile), on the same layer;
* warm-tile throughput (the same tiles, many clients) and cold-tile throughput (tiles never made) through
  one SQLite server, one PostgreSQL replica and two PostgreSQL replicas;
* blocker → tile latency: a blocker PUT on one replica until another replica's ETag of a tile it
  shadows changes.

    python tests/benchmarks/bench_replicas.py [--seconds 10] [--clients 8]

PostgreSQL is ``tests/pg.py``'s (``TERRASHADE_TEST_PG_URL``, or a throwaway cluster).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import httpx

from terrashade.service import cli
from terrashade.tiles import grid
from terrashade.tiles.store import TileStore, window_box
from tests import pg
from tests.served import server_process

TOKEN = "bench-token-0123456789abcdef"
ENV = {"TERRASHADE_WRITE_TOKEN": TOKEN, "TERRASHADE_COMPUTE_THREADS": "1"}
Q = "?product=svf&directions=8&radius_m=2000"


def per_call_ms(fn, n: int = 300) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e3


def round_trips(location: str) -> dict[str, float]:
    st = TileStore(location)
    z, x, y = st.dem_tiles("sierra", 11)[len(st.dem_tiles("sierra", 11)) // 2]
    box = window_box(z, x, y, 256, 600)
    st.put_result("bench", layer="sierra", z=z, x=x, y=y, product="svf", phash="p", inputs={"dem": 0},
                  code_version="c", media_type="image/png", data=b"x" * 60_000, window=box)
    out = {"clock": per_call_ms(lambda: st.clock),
           "dem_version": per_call_ms(lambda: st.dem_version("sierra", box, 11)),
           "get_result (60 kB)": per_call_ms(lambda: st.get_result("bench"))}
    st.purge(["bench"])
    st.close()
    return out


def tiles_of(location: str) -> list[tuple[int, int, int]]:
    with TileStore(location) as st:
        return st.dem_tiles("sierra", 11)


_FRESH = itertools.count(3000)


def throughput(bases: list[str], paths: list[str], seconds: float, clients: int,
               cold: bool = False) -> tuple[float, float]:
    """Answers a second and the p50 latency (ms) of ``clients`` clients cycling over ``paths`` (each client
    on the next replica); ``cold``: every request a tile never made (a range of its own)."""
    lat: list[float] = []
    bad = [0]
    stop = time.monotonic() + seconds
    lock = threading.Lock()

    def client(i: int) -> None:
        base = bases[i % len(bases)]
        k = i
        with httpx.Client(timeout=120) as c:
            while time.monotonic() < stop:
                t0 = time.perf_counter()
                path = paths[k % len(paths)]
                if cold:
                    path = path.replace("radius_m=2000", f"radius_m={next(_FRESH)}")
                r = c.get(base + path)
                dt = time.perf_counter() - t0
                with lock:
                    lat.append(dt)
                    bad[0] += r.status_code != 200
                k += clients

    threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert bad[0] == 0, f"{bad[0]} answers were not 200"
    return len(lat) / (time.perf_counter() - t0), statistics.median(lat) * 1e3


def blocker_latency(a: str, b: str, tile: tuple[int, int, int], rounds: int = 10) -> float:
    """Median seconds from a blocker PUT on replica a to replica b's ETag of the tile changing."""
    z, x, y = tile
    w, s, e, n = grid.bounds(z, x, y)
    path = f"/layers/sierra/tiles/WebMercatorQuad/{z}/{x}/{y}.png{Q}"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    out = []
    with httpx.Client(timeout=120) as c:
        for i in range(rounds):
            before = c.head(b + path).headers["etag"]
            ball = {"id": "ball", "lon": w + (e - w) * (0.3 + 0.04 * i), "lat": (s + n) / 2, "height_m": 3300.0,
                    "radius_m": 150.0}
            t0 = time.perf_counter()
            assert c.put(a + "/layers/sierra/blockers", json={"blockers": [ball]}, headers=auth).status_code == 200
            while c.head(b + path).headers["etag"] == before:  # (a HEAD renders nothing)
                time.sleep(0.005)
            out.append(time.perf_counter() - t0)
        c.put(a + "/layers/sierra/blockers", json={"blockers": []}, headers=auth)
    return statistics.median(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of load per configuration")
    ap.add_argument("--clients", type=int, default=8, help="concurrent clients")
    args = ap.parse_args()
    if pg.server() is None:
        print(f"no PostgreSQL: {pg.WHY}")
        return 1
    url = pg.new_database()
    with tempfile.TemporaryDirectory() as tmp:
        lite = str(Path(tmp) / "s.sqlite")
        for store in (lite, url):
            assert cli.main(["ingest", "--demo", "--store", store, "--layer", "sierra", "--zooms", "10-11"]) == 0
        print("store round trips per call (ms), SQLite | PostgreSQL (loopback) | ratio")
        a, b = round_trips(lite), round_trips(url)
        for k in a:
            print(f"  {k:20s} {a[k]:8.3f} | {b[k]:8.3f} | {b[k] / a[k]:6.1f}x")
        tiles = tiles_of(lite)
        paths = [f"/layers/sierra/tiles/WebMercatorQuad/{z}/{x}/{y}.png{Q}" for z, x, y in tiles]
        rows = []
        with contextlib.ExitStack() as stack:
            lite_base = stack.enter_context(server_process(Path(lite), ENV, ("--no-demo",)))[1]
            pa = stack.enter_context(server_process(url, ENV, ("--no-demo",)))[1]
            pb = stack.enter_context(server_process(url, ENV, ("--no-demo",)))[1]
            for name, bases in (("SQLite, 1 process", [lite_base]), ("PostgreSQL, 1 replica", [pa]),
                                ("PostgreSQL, 2 replicas", [pa, pb])):
                c_rate, c_p50 = throughput(bases, paths, args.seconds, args.clients, cold=True)
                for base in bases:  # warm: every replica has made (or read) each tile once
                    throughput([base], paths, 1.0, 1)
                w_rate, w_p50 = throughput(bases, paths, args.seconds, args.clients)
                rows.append((name, w_rate, w_p50, c_rate, c_p50))
            print(f"\ntiles through the servers ({args.clients} clients, {args.seconds:g} s each; this machine's cores "
                  "are shared by every replica and PostgreSQL)")
            print(f"  {'':24s} {'warm/s':>8s} {'p50 ms':>7s} {'cold/s':>7s} {'p50 ms':>7s}")
            for name, w_rate, w_p50, c_rate, c_p50 in rows:
                print(f"  {name:24s} {w_rate:8.1f} {w_p50:7.1f} {c_rate:7.2f} {c_p50:7.0f}")
            base_w, base_c = rows[0][1], rows[0][3]
            for name, w_rate, _, c_rate, _ in rows[1:]:
                print(f"  {name} / SQLite: warm {w_rate / base_w:.2f}x, cold {c_rate / base_c:.2f}x")
            lat = blocker_latency(pa, pb, tiles[len(tiles) // 2])
            print(f"\nblocker PUT on one replica -> the other's ETag changes (HEAD): median {lat * 1e3:.1f} ms")
    pg.drop_database(url)
    return 0


if __name__ == "__main__":
    sys.exit(main())
