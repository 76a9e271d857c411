"""Benchmark (issue 7): the HTTP service under load from a second process, on loopback only.

Run: ``python tests/benchmarks/bench_service.py [--clients 64] [--requests 3000]``. Starts
``terrashade serve`` on 127.0.0.1 (a free port, a temporary store with the demo DEM), then from
this process (bounded in count and time):

* **warm**: one cached 256-px shaded tile fetched by ``--clients`` concurrent clients, p50 / p99;
* **cold**: distinct tiles never shaded before, one at a time (halo, horizons, sun, shading, PNG);
* **blocker → tile**: a blocker ``PATCH`` followed by the re-shaded tile (``vis`` through the cached
  HF log-SH, and ``shaded``, which re-runs the window), wall time of the pair;
* **overload**: ``--overload`` concurrent requests for distinct cold tiles from clients that give up
  after 2 s: the 503s' latency, the slowest admitted answer, and the tiles still shaded in the 15 s
  after every client left (work for nobody).

Targets on the 2-core machine: warm p99 ≤ 10 ms, cold ≤ 300 ms, blocker-to-tile ≤ 150 ms. The warm
load runs twice: from Python (httpx, asyncio clients; the client's own CPU competes with the
server for the 2 cores) and, when Debian's ``wrk`` is installed, from ``wrk`` (C).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]
TOKEN = "bench"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
TARGETS = {"warm_p99_ms": 10.0, "cold_ms": 300.0, "blocker_ms": 150.0}
TILE = "/layers/sierra/tiles/WebMercatorQuad/12/{x}/{y}.{fmt}"
DT = {"datetime": "2026-12-13T18:00Z"}


def pct(values: list[float], q: float) -> float:
    """The q-quantile (0..1) of a list."""
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q * (len(v) - 1))))]


def free_port() -> int:
    """A free loopback port."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def warm(base: str, clients: int, total: int, limit_s: float) -> list[float]:
    """Latencies (ms) of ``total`` requests for one cached tile from ``clients`` concurrent clients."""
    url = base + TILE.format(x=691, y=1587, fmt="png")
    lat: list[float] = []
    deadline = time.perf_counter() + limit_s
    per = max(1, total // clients)
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(timeout=30, limits=limits) as c:
        assert (await c.get(url, params=DT)).status_code == 200

        async def one_client() -> None:
            for _ in range(per):
                if time.perf_counter() > deadline:
                    return
                t0 = time.perf_counter()
                r = await c.get(url, params=DT)
                lat.append(1e3 * (time.perf_counter() - t0))
                assert r.status_code == 200

        await asyncio.gather(*(one_client() for _ in range(clients)))
    return lat


def _compute_count(base: str) -> float:
    """Tiles the server has shaded so far (the compute histogram's count over all products)."""
    import re

    text = httpx.get(f"{base}/metrics", timeout=30).text
    return sum(float(m) for m in re.findall(r"^terrashade_compute_seconds_count\{[^}]*\} ([\d.e+]+)$", text, re.M))


async def overload(base: str, n: int, client_timeout_s: float) -> dict:
    """``n`` concurrent requests for distinct cold tiles from clients that give up after
    ``client_timeout_s``: how fast the refused ones are answered, how long admitted ones wait, and
    how many tiles the server still shades after every client has gone."""
    url = base + TILE.format(x=691, y=1587, fmt="png")
    refused, served, gave_up = [], [], 0
    limits = httpx.Limits(max_connections=n, max_keepalive_connections=n)
    async with httpx.AsyncClient(timeout=client_timeout_s, limits=limits) as c:
        async def one(i: int) -> None:
            nonlocal gave_up
            t0 = time.perf_counter()
            try:
                r = await c.get(url, params={**DT, "exposure": round(0.001 * (i + 1), 3)})
            except httpx.TimeoutException:
                gave_up += 1
                return
            (refused if r.status_code == 503 else served).append(1e3 * (time.perf_counter() - t0))

        await asyncio.gather(*(one(i) for i in range(n)))
    after = _compute_count(base)
    await asyncio.sleep(15.0)  # what the server does for clients that have left
    return {"refused": refused, "served": served, "gave_up": gave_up,
            "shaded_after": _compute_count(base) - after, "server_503": _server_quantiles(base, "503")}


def _server_quantiles(base: str, status: str) -> tuple[float, float, int]:
    """(p50, p99 upper bucket bounds in ms, count) of the server's own latency of answers with ``status``
    (the request histogram; the refusals made before routing when the server labels them so, else
    every route): what the server spent, without the client's share."""
    import re

    text = httpx.get(f"{base}/metrics", timeout=30).text
    buckets: dict[float, float] = {}
    lines = [ln for ln in text.splitlines() if ln.startswith("terrashade_request_seconds_bucket{")
             and f'status="{status}"' in ln]
    if any('route="refused (queue full)"' in ln for ln in lines):  # refusals answered before routing
        lines = [ln for ln in lines if 'route="refused (queue full)"' in ln]
    for line in lines:
        le = re.search(r'le="([^"]+)"', line).group(1)  # type: ignore[union-attr]
        key = float("inf") if le == "+Inf" else float(le)
        buckets[key] = buckets.get(key, 0.0) + float(line.rsplit(" ", 1)[1])
    if not buckets:
        return (float("nan"), float("nan"), 0)
    edges = sorted(buckets)
    total = buckets[edges[-1]]

    def q(p: float) -> float:
        return next(1e3 * e for e in edges if buckets[e] >= p * total)

    return (q(0.5), q(0.99), int(total))


def wrk(base: str, clients: int, seconds: int) -> dict | None:
    """p50 / p99 (ms) and requests/s of the cached tile under ``wrk`` (a C load generator, Debian's
    ``wrk``), or None when it is not installed."""
    import re
    import shutil

    exe = shutil.which("wrk")
    if exe is None:
        return None
    url = base + TILE.format(x=691, y=1587, fmt="png") + "?datetime=2026-12-13T18:00Z"
    out = subprocess.run([exe, "-t1", f"-c{clients}", f"-d{seconds}s", "--latency", url], capture_output=True,
                         text=True, timeout=seconds + 30).stdout

    def ms(label: str) -> float:
        m = re.search(rf"^\s*{label}%\s+([\d.]+)(us|ms|s)\s*$", out, re.M)
        if m is None:
            raise RuntimeError(f"cannot read wrk's {label}% line:\n{out}")
        v, unit = float(m.group(1)), m.group(2)
        return v / 1000 if unit == "us" else v * 1000 if unit == "s" else v

    rps = re.search(r"Requests/sec:\s+([\d.]+)", out)
    return {"p50": ms("50"), "p99": ms("99"), "rps": float(rps.group(1)) if rps else float("nan")}


def main() -> None:
    """Start the server, run the loads, print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=64)
    ap.add_argument("--requests", type=int, default=3000)
    ap.add_argument("--limit-s", type=float, default=60.0, help="time limit of the warm load")
    ap.add_argument("--server-workers", type=int, default=1, help="terrashade serve --workers")
    ap.add_argument("--overload", type=int, default=128, help="concurrent cold requests of the overload burst")
    args = ap.parse_args()
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as d:
        env = {**os.environ, "TERRASHADE_WRITE_TOKEN": TOKEN, "PYTHONPATH": str(ROOT)}
        proc = subprocess.Popen([sys.executable, "-m", "terrashade.service.cli", "serve", "--host", "127.0.0.1",
                                 "--port",
                                 str(port), "--store", str(Path(d) / "s.sqlite"), "--workers",
                                 str(args.server_workers)], env=env, cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            for _ in range(600):
                try:
                    if httpx.get(f"{base}/readyz", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                time.sleep(0.1)
            else:
                raise SystemExit("the server did not become ready: " + proc.stderr.read().decode()[-500:])
            with httpx.Client(base_url=base, timeout=60) as c:
                c.get(TILE.format(x=690, y=1587, fmt="png"), params=DT)  # kernels built, L*H table cached
                cold = []
                for x, y in [(691, 1586), (692, 1586), (690, 1588), (691, 1588), (692, 1588), (692, 1587)]:
                    t0 = time.perf_counter()
                    assert c.get(TILE.format(x=x, y=y, fmt="png"), params=DT).status_code == 200
                    cold.append(1e3 * (time.perf_counter() - t0))
                c.get(TILE.format(x=691, y=1587, fmt="png"), params=DT)  # the warm tile
                runs = [wrk(base, args.clients, 5) for _ in range(3)]
                lat = asyncio.run(warm(base, args.clients, args.requests, args.limit_s))
                w = None if runs[0] is None else {k: statistics.median(r[k] for r in runs) for k in runs[0]}
                w_all = [] if w is None else [r["p99"] for r in runs]
                r = c.post("/layers/sierra/blockers", headers=AUTH, json={"blockers": [
                    {"id": "plane", "lon": -119.262, "lat": 37.437, "height_m": 3200, "radius_m": 60}]})
                assert r.status_code == 201, r.text
                res = {}
                for product, fmt in (("vis", "npy"), ("shaded", "png")):
                    params = {"product": product, **(DT if product == "shaded" else {})}
                    c.get(TILE.format(x=691, y=1587, fmt=fmt), params=params)  # HF log-SH cached
                    times = []
                    for i in range(6):
                        t0 = time.perf_counter()
                        c.patch("/layers/sierra/blockers/plane", headers=AUTH,
                                json={"translate_m": [30.0 * (1 if i % 2 else -1), 0, 0]})
                        assert c.get(TILE.format(x=691, y=1587, fmt=fmt), params=params).status_code == 200
                        times.append(1e3 * (time.perf_counter() - t0))
                    res[product] = times
                ov = asyncio.run(overload(base, args.overload, 2.0))
        finally:
            proc.terminate()
            proc.wait(10)
    print(f"terrashade serve on loopback, {args.server_workers} worker process(es), 2 compute threads each; "
          f"{len(lat)} warm requests from {args.clients} clients")
    print(f"{'measure':<42} {'measured':>10} {'target':>10}")
    rows = []
    if w is not None:
        print("wrk p99 of three 5-s runs (ms): " + ", ".join(f"{v:.1f}" for v in w_all))
        rows += [("warm, wrk 1 thread: p50 (ms), median", w["p50"], None),
                 ("warm, wrk 1 thread: p99 (ms), median", w["p99"], TARGETS["warm_p99_ms"]),
                 ("warm, wrk 1 thread: requests/s, median", w["rps"], None)]
    rows += [
        ("warm, httpx clients: p50 (ms)", statistics.median(lat), None),
        ("warm, httpx clients: p99 (ms)", pct(lat, 0.99), TARGETS["warm_p99_ms"]),
        ("cold 256-px shaded tile, median (ms)", statistics.median(cold), TARGETS["cold_ms"]),
        ("cold 256-px shaded tile, worst (ms)", max(cold), None),
        ("blocker PATCH -> vis tile, median (ms)", statistics.median(res["vis"]), TARGETS["blocker_ms"]),
        ("blocker PATCH -> shaded tile, median (ms)", statistics.median(res["shaded"]), TARGETS["blocker_ms"]),
    ]
    rows += [
        (f"overload {args.overload} cold: refused 503s", len(ov["refused"]), None),
        ("overload: 503 latency p50 (ms)", statistics.median(ov["refused"]) if ov["refused"] else float("nan"), None),
        ("overload: 503 latency p99 (ms)", pct(ov["refused"], 0.99) if ov["refused"] else float("nan"), None),
        ("overload: 503 server-side p50, bucket (ms)", ov["server_503"][0], None),
        ("overload: 503 server-side p99, bucket (ms)", ov["server_503"][1], None),
        ("overload: served, slowest (ms)", max(ov["served"]) if ov["served"] else float("nan"), None),
        ("overload: clients gave up after 2 s", ov["gave_up"], None),
        ("overload: tiles shaded after they left", ov["shaded_after"], None),
    ]
    for name, v, t in rows:
        verdict = "" if t is None else ("  met" if v <= t else "  missed")
        print(f"{name:<42} {v:10.1f} {'' if t is None else f'{t:10.0f}'}{verdict}")


if __name__ == "__main__":
    main()
