"""Soak (issue 25): mixed load against ``terrashade serve``, one process or two on one store, with the
server's resources and the hot path's latency printed per minute.

Run: ``python tests/benchmarks/soak.py [--minutes 30] [--processes 1] [--warmup 3]``.

Starts ``--processes`` servers on 127.0.0.1 sharing one temporary SQLite store (the demo layer), then
drives, all at once and bounded in rate:

* **warm** (the hot path, measured): cached shaded tiles, their 304s, TileJSON and ``/light``, about
  20 requests a second spread over the servers;
* **cold**: tiles never shaded before (each a new exposure), one at a time, and a view every 10 s;
* **writes**: a blocker ``PATCH`` a second, and a DEM tile ``PUT`` every 5 s alternating two contents
  (on a layer of its own, so that the warm tiles stay warm);
* **hostile**: every second one of the attacks of issue 25, in turn, each with the answer it must get:
  junk query parameters on a 4 MB ``transfer`` tile, a GLB that instances a cube 10⁶ times, NaN in a
  PATCH, a name with a trailing newline, a 16 MB body without the token, 10 001 blockers in one PUT,
  ``tilesize=2048``, a connection whose head never finishes (held 15 s), a glTF accessor of 10⁸ vertices.

Prints per minute: requests, answers of the wrong class (5xx, or a hostile input not refused as it
must be), warm p50 / p99 (ms, as the client sees them) and the slowest warm answer, cold tiles done,
and per server RSS (MB), open files and the store's size on disk (MB, with its WAL). Then the verdict
after ``--warmup`` minutes: warm p99 ≤ 50 ms every minute, RSS, files and store flat (each minute
within a stated slack of the first measured one), no wrong answer. Exit 1 when it fails.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

TOKEN = "soak"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
TILE = "/layers/sierra/tiles/WebMercatorQuad/12/{x}/{y}.{fmt}"
WARM_TILES = [(690, 1586), (691, 1586), (690, 1587), (691, 1587), (692, 1587), (691, 1588)]
DT = "2026-12-13T18:00Z"
DEM = "/layers/soak/dem/11/345/793"
"""The written layer's tile: blocker and DEM writes go to a layer of their own (a blocker near the warm
tiles would make them stale at every move, and the warm load would measure re-shading)."""
CACHE_MB = 48
"""The store's cache bound for the soak (``TERRASHADE_CACHE_MB``): small, so that the cold load reaches it
within the warm-up and the store's size must then stay flat."""
WARM_P99_MS = 50.0
LOADS = ("warm", "cold", "views", "writes", "hostile")
SLACK = {"rss_mb": 96.0, "files": 16, "store_mb": 16.0}
"""How far a minute's reading may sit above the first minute after warm-up and still count as flat."""


def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))] if v else float("nan")


@dataclass
class Minute:
    """What one minute saw."""

    requests: int = 0
    wrong: list[str] = field(default_factory=list)
    warm_ms: list[float] = field(default_factory=list)
    cold: int = 0
    refused: int = 0
    hostile: int = 0


class Soak:
    def __init__(self, bases: list[str], minutes: float, loads: tuple[str, ...] = LOADS) -> None:
        self.bases = bases
        self.loads = loads
        self.slowest: list[tuple[float, str]] = []
        self.t0 = time.monotonic()
        self.end = self.t0 + 60.0 * minutes
        self.minutes: dict[int, Minute] = {}
        self.rng = random.Random(25)

    def now(self) -> Minute:
        return self.minutes.setdefault(int((time.monotonic() - self.t0) // 60), Minute())

    def base(self) -> str:
        return self.rng.choice(self.bases)

    def record(self, what: str, r: httpx.Response | None, ok: tuple[int, ...]) -> None:
        m = self.now()
        m.requests += 1
        code = None if r is None else r.status_code
        if code not in ok:
            m.wrong.append(f"{what}: {code}")

    async def warm(self, c: httpx.AsyncClient) -> None:
        etags: dict[str, str] = {}
        i = 0
        while time.monotonic() < self.end:
            i += 1
            x, y = WARM_TILES[i % len(WARM_TILES)]
            kind = i % 10
            base = self.base()
            if kind < 6:
                url, params, hdr = base + TILE.format(x=x, y=y, fmt="png"), {"datetime": DT}, {}
            elif kind < 8:
                url, params = base + TILE.format(x=x, y=y, fmt="png"), {"datetime": DT}
                hdr = {"If-None-Match": etags.get(url, "*")}
            elif kind == 8:
                url, params, hdr = base + "/layers/sierra/tilejson.json", {}, {}
            else:
                url, params, hdr = base + "/layers/sierra/light", {"date": "2026-12-13", "step_minutes": 60}, {}
            t = time.perf_counter()
            try:
                r = await c.get(url, params=params, headers=hdr)
            except httpx.HTTPError:
                r = None
            ms = 1e3 * (time.perf_counter() - t)
            if r is not None and r.status_code == 200 and "etag" in r.headers:
                etags[url] = r.headers["etag"]
            self.record("warm", r, (200, 304))
            self.now().warm_ms.append(ms)
            self.slowest = sorted([*self.slowest, (ms, f"{url.split('/', 3)[-1]} {hdr and 'If-None-Match' or ''} "
                                                     f"at {time.monotonic() - self.t0:.1f} s")])[-8:]
            await asyncio.sleep(max(0.0, 0.05 - ms / 1e3))

    async def cold(self, c: httpx.AsyncClient) -> None:
        k = 0
        while time.monotonic() < self.end:
            k += 1
            x, y = WARM_TILES[k % len(WARM_TILES)]
            exposure = round(0.5 + 1e-4 * k, 4)
            try:
                r = await c.get(self.base() + TILE.format(x=x, y=y, fmt="png"),
                                params={"datetime": DT, "exposure": exposure}, timeout=120)
            except httpx.HTTPError:
                r = None
            self.record("cold", r, (200, 503))
            if r is not None and r.status_code == 503:
                self.now().refused += 1
                await asyncio.sleep(1.0)
            else:
                self.now().cold += 1

    async def views(self, c: httpx.AsyncClient) -> None:
        k = 0
        while time.monotonic() < self.end:
            k += 1
            cam = {"lon": -119.27, "lat": 37.43, "height_m": 3600 + k % 50, "look_lon": -119.25,
                   "look_lat": 37.44, "look_height_m": 3000, "width": 160, "height": 96, "range_m": 3000,
                   "directions": 8}
            try:
                r = await c.get(self.base() + "/layers/sierra/views.png", params=cam, timeout=120)
            except httpx.HTTPError:
                r = None
            self.record("view", r, (200, 503))
            await asyncio.sleep(10.0)

    async def writes(self, c: httpx.AsyncClient) -> None:
        from terrashade.tiles import codecs

        dems = [codecs.encode(np.full((256, 256), v, np.float32) + np.arange(256, dtype=np.float32)[None],
                              "terrarium") for v in (500.0, 600.0)]
        r = await c.put(self.bases[0] + DEM, params={"encoding": "terrarium"}, content=dems[1], headers=AUTH)
        self.record("dem put", r, (200, 201))
        r = await c.put(self.bases[0] + "/layers/soak/blockers", headers=AUTH, json={"blockers": [
            {"id": "plane", "lon": -119.35, "lat": 36.62, "height_m": 800, "radius_m": 40}]})
        self.record("blockers", r, (200,))
        k = 0
        while time.monotonic() < self.end:
            k += 1
            try:
                r = await c.patch(self.base() + "/layers/soak/blockers/plane", headers=AUTH,
                                  json={"translate_m": [1.0 if k % 2 else -1.0, 0.0, 0.0]})
            except httpx.HTTPError:
                r = None
            self.record("patch", r, (200,))
            if k % 5 == 0:
                try:
                    r = await c.put(self.base() + DEM, params={"encoding": "terrarium"},
                                    content=dems[(k // 5) % 2], headers=AUTH)
                except httpx.HTTPError:
                    r = None
                self.record("dem put", r, (200, 201))
            await asyncio.sleep(1.0)

    async def hostile(self, c: httpx.AsyncClient) -> None:
        attacks = hostile_set()
        k = 0
        while time.monotonic() < self.end:
            name, fn = attacks[k % len(attacks)]
            k += 1
            try:
                ok = await fn(c, self.base())
            except httpx.HTTPError as exc:
                ok = f"{type(exc).__name__}"
            m = self.now()
            m.requests += 1
            m.hostile += 1
            if ok is not True:
                m.wrong.append(f"hostile {name}: {ok}")
            await asyncio.sleep(1.0)

    async def run(self) -> None:
        limits = httpx.Limits(max_connections=16, max_keepalive_connections=16)
        async with httpx.AsyncClient(timeout=30, limits=limits) as c:
            await asyncio.gather(*(getattr(self, name)(c) for name in self.loads))


def _glb(doc: dict) -> bytes:
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    return b"glTF" + struct.pack("<II", 2, 20 + len(js)) + struct.pack("<II", len(js), 0x4E4F534A) + js


def hostile_set() -> list[tuple[str, object]]:
    """The attacks of issue 25, each an async ``(client, base) -> True | what went wrong``."""
    cube = {"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}
    acc = [{"count": 8, "type": "VEC3", "componentType": 5126}, {"count": 36, "type": "SCALAR", "componentType": 5123}]
    fan = _glb({"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "meshes": [cube], "accessors": acc,
                "nodes": [{"children": [i + 1] * 10} for i in range(6)] + [{"mesh": 0}]})
    ghost = _glb({"asset": {"version": "2.0"}, "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
                  "accessors": [{"count": 100_000_000, "type": "VEC3", "componentType": 5126}]})
    many = json.dumps({"blockers": [{"lon": -119.25, "lat": 37.45, "height_m": 3000.0, "radius_m": 3.0}] * 10_001})
    mesh_q = {"mesh_format": "glb", "lon": -119.25, "lat": 37.44, "height_m": 3000}
    seq = iter(range(10**9))

    def want(r: httpx.Response, codes: tuple[int, ...], small: int = 8192) -> bool | str:
        if r.status_code not in codes:
            return f"{r.status_code} {r.text[:80]!r}"
        if len(r.content) > small:
            return f"{len(r.content)} bytes answered"
        return True

    async def junk(c: httpx.AsyncClient, base: str) -> bool | str:
        r = await c.get(base + TILE.format(x=691, y=1587, fmt="npy"),
                        params={"product": "transfer", "datetime": DT, f"junk{next(seq)}": "1"})
        return want(r, (200, 503), small=8 << 20)

    async def bomb(c: httpx.AsyncClient, base: str) -> bool | str:
        return want(await c.post(base + "/layers/soak/blockers", params=mesh_q, content=fan, headers=AUTH),
                    (413, 422))

    async def ghost_acc(c: httpx.AsyncClient, base: str) -> bool | str:
        return want(await c.post(base + "/layers/soak/blockers", params=mesh_q, content=ghost, headers=AUTH),
                    (413, 422))

    async def nan(c: httpx.AsyncClient, base: str) -> bool | str:
        return want(await c.patch(base + "/layers/soak/blockers/plane", content=b'{"radius_m": NaN}',
                                  headers={**AUTH, "Content-Type": "application/json"}), (422,))

    async def newline(c: httpx.AsyncClient, base: str) -> bool | str:
        return want(await c.get(base + "/layers/sierra%0A/tilejson.json"), (404, 422))

    async def no_token(c: httpx.AsyncClient, base: str) -> bool | str:
        t = time.perf_counter()
        r = await c.put(base + "/layers/soak/blockers", content=b"x" * (16 << 20))
        if time.perf_counter() - t > 5.0:
            return "slow refusal"
        return want(r, (401,))

    async def huge_put(c: httpx.AsyncClient, base: str) -> bool | str:
        return want(await c.put(base + "/layers/soak/blockers", content=many,
                                headers={**AUTH, "Content-Type": "application/json"}), (422,))

    async def tilesize(c: httpx.AsyncClient, base: str) -> bool | str:
        return want(await c.get(base + TILE.format(x=691, y=1587, fmt="png"), params={"tilesize": 2048}), (422,))

    async def slow_head(c: httpx.AsyncClient, base: str) -> bool | str:
        host, port = base.rsplit("/", 1)[1].split(":")
        reader, writer = await asyncio.open_connection(host, int(port))
        writer.write(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
        await writer.drain()
        try:
            data = await asyncio.wait_for(reader.read(100), timeout=15.0)
        except TimeoutError:
            return "an unfinished head held open for 15 s"
        finally:
            writer.close()
        return True if data == b"" or data.startswith(b"HTTP/1.1 408") or data.startswith(b"HTTP/1.1 400") \
            else repr(data[:40])

    return [("junk parameters", junk), ("GLB fan-out", bomb), ("NaN", nan), ("newline name", newline),
            ("body without token", no_token), ("10 001 blockers", huge_put), ("tilesize", tilesize),
            ("unfinished head", slow_head), ("ghost accessor", ghost_acc)]


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def files(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def store_mb(store: Path) -> float:
    return sum(p.stat().st_size for p in store.parent.glob(store.name + "*")) / 2**20


async def monitor(soak: Soak, pids: list[int], store: Path, rows: list[dict]) -> None:
    """One row a minute: the minute's load and the servers' resources at its end."""
    k = 0
    while time.monotonic() < soak.end + 1:
        k += 1
        await asyncio.sleep(max(0.0, soak.t0 + 60.0 * k - time.monotonic()))
        m = soak.minutes.get(k - 1, Minute())
        row = {"minute": k, "requests": m.requests, "wrong": len(m.wrong), "warm_p50": pct(m.warm_ms, 0.5),
               "warm_p99": pct(m.warm_ms, 0.99), "warm_max": max(m.warm_ms, default=float("nan")),
               "cold": m.cold, "refused": m.refused, "hostile": m.hostile,
               "rss_mb": [round(rss_mb(p)) for p in pids], "files": [files(p) for p in pids],
               "store_mb": round(store_mb(store), 1), "examples": m.wrong[:3]}
        rows.append(row)
        print(f"{k:>4} {row['requests']:>6} {row['wrong']:>5} {row['warm_p50']:>8.1f} {row['warm_p99']:>8.1f} "
              f"{row['warm_max']:>8.0f} {row['cold']:>5} {row['refused']:>4} "
              f"{'/'.join(map(str, row['rss_mb'])):>11} {'/'.join(map(str, row['files'])):>7} {row['store_mb']:>8}"
              + (f"   {'; '.join(row['examples'])}" if row["examples"] else ""), flush=True)
        if time.monotonic() > soak.end:
            return


def start_servers(n: int, store: Path, stack: contextlib.ExitStack) -> tuple[list[subprocess.Popen], list[str]]:
    """``n`` servers on one store (:func:`tests.served.server_process`), stopped with ``stack``."""
    from tests.served import server_process

    env = {"TERRASHADE_WRITE_TOKEN": TOKEN, "TERRASHADE_CACHE_MB": str(CACHE_MB)}
    # one after the other: the first makes the store and its demo layer
    started = [stack.enter_context(server_process(store, env, ready_s=300.0)) for _ in range(n)]
    return [p for p, _ in started], [b for _, b in started]


def verdict(rows: list[dict], warmup: int) -> bool:
    after = [r for r in rows if r["minute"] > warmup]
    if not after:
        print("too short for a verdict: raise --minutes above --warmup")
        return False
    first = after[0]
    ok = True

    def check(what: str, good: bool, detail: str) -> None:
        nonlocal ok
        ok &= good
        print(f"  {'ok  ' if good else 'FAIL'} {what}: {detail}")

    p99 = [r["warm_p99"] for r in after]
    check(f"warm p99 <= {WARM_P99_MS:g} ms every minute", max(p99) <= WARM_P99_MS,
          f"worst {max(p99):.1f} ms, median {statistics.median(p99):.1f} ms")
    for key in ("rss_mb", "files"):
        grow = [max(b - a for a, b in zip(first[key], r[key], strict=True)) for r in after]
        check(f"{key} flat (within {SLACK[key]:g} of minute {first['minute']})", max(grow) <= SLACK[key],
              f"first {first[key]}, last {after[-1][key]}, largest rise {max(grow):g}")
    # the store grows while the cold load fills its cache (CACHE_MB), then holds: flat over the last half,
    # and never past the first minute's size plus the cache's bound
    half = after[len(after) // 2:]
    spread = max(r["store_mb"] for r in half) - min(r["store_mb"] for r in half)
    top = max(r["store_mb"] for r in after)
    check(f"store bounded (under minute {first['minute']}'s + CACHE_MB {CACHE_MB}) and flat over the last half "
          f"(within {SLACK['store_mb']:g} MB)", spread <= SLACK["store_mb"] and top <= first["store_mb"] + CACHE_MB,
          f"minute {first['minute']} {first['store_mb']} MB, largest {top} MB, last half spread {spread:.1f} MB")
    wrong = sum(r["wrong"] for r in rows)
    check("no 5xx or unrefused hostile input", wrong == 0, f"{wrong} of {sum(r['requests'] for r in rows)} requests")
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--processes", type=int, default=1, choices=(1, 2), help="servers on one store")
    ap.add_argument("--warmup", type=int, default=3, help="minutes left out of the verdict")
    ap.add_argument("--json", type=Path, help="write the rows here too")
    ap.add_argument("--loads", default=",".join(LOADS), help=f"which loads to run, of {','.join(LOADS)}")
    ap.add_argument("--verdict-of", type=Path, help="only the verdict of rows written by --json")
    args = ap.parse_args()
    if args.verdict_of:
        raise SystemExit(0 if verdict(json.loads(args.verdict_of.read_text()), args.warmup) else 1)
    with tempfile.TemporaryDirectory() as d, contextlib.ExitStack() as stack:
        store = Path(d) / "soak.sqlite"
        procs, bases = start_servers(args.processes, store, stack)
        with httpx.Client(timeout=120) as c:  # the warm set, shaded once
            for x, y in WARM_TILES:
                for b in bases:
                    c.get(b + TILE.format(x=x, y=y, fmt="png"), params={"datetime": DT})
            c.get(bases[0] + TILE.format(x=691, y=1587, fmt="npy"), params={"product": "transfer", "datetime": DT})
        print(f"soak: {args.minutes:g} min, {args.processes} server process(es) on one store, warm-up "
              f"{args.warmup} min; per minute (RSS and files per server):")
        print(" min   reqs wrong warm p50 warm p99 warm max  cold  503     rss MB   files store MB")
        soak = Soak(bases, args.minutes, tuple(args.loads.split(",")))
        rows: list[dict] = []

        async def both() -> None:
            await asyncio.gather(soak.run(), monitor(soak, [p.pid for p in procs], store, rows))

        asyncio.run(both())
        if args.json:
            args.json.write_text(json.dumps(rows, indent=1))
        print("slowest warm answers: " + "; ".join(f"{ms:.0f} ms {what}" for ms, what in soak.slowest[::-1]))
        print("verdict:")
        ok = verdict(rows, args.warmup)
        for p in procs:
            if p.poll() is not None:
                print(f"  FAIL a server exited with {p.returncode}")
                ok = False
    raise SystemExit(0 if ok else 1)


if __name__ == "__main__":
    main()
