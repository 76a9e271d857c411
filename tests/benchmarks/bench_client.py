"""Benchmark (issue 15): relighting in the browser against the server's shaded tiles.

Run: ``python tests/benchmarks/bench_client.py [--quick] [--no-browser]``. Starts ``terrashade
serve`` on 127.0.0.1 (a temporary store with the demo DEM at z10–12, the service's defaults) and
prints, side by side:

* **bytes** per 256-px z12 tile of each client product and format (packed transfer, horizon with 16
  and 32 directions) against the fixed-light ``shaded`` PNG and the float transfer EXR;
* **accuracy** of the relit picture against the server's ``shaded`` tile for the same light, 8-bit
  sRGB |Δ| over sun elevations 5°–60°, azimuths all round (off the horizon directions on purpose)
  and the ``cie:12`` and ``uniform`` skies: pooled mean and p99, per elevation, the worst light.
  From the client's numpy reference (tiles.packed.relight_reference) over the whole grid, and from
  the browser's own pixels (headless Chromium, WebGL2 on SwiftShader) for a subset, with the
  browser against the reference;
* **relight time** of a 1280 × 800 view (20 tiles of 256 px) for a new light in the browser: draw
  and wait for the frame, network requests made meanwhile, against the baseline of asking the
  server for that view's 20 cold shaded tiles at a new time (6 at a time, as a browser does), and
  against a trivial full-view quad (the SwiftShader fill floor).

Targets: transfer + horizon ≤ 250 KB per tile; mean |Δ| ≤ 1/255 and p99 ≤ 4/255; relight ≤ 50 ms
with no request.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from terrashade.tiles import packed
from tests.rasters import decode_rgb as decode
from tests.service.conftest import free_port

TILE = "/layers/sierra/tiles/WebMercatorQuad/12/{x}/{y}.{fmt}"
TARGETS = {"bytes_kb": 250.0, "mean": 1.0, "p99": 4.0, "relight_ms": 50.0}
ELEVATIONS = (5, 10, 20, 35, 60)
AZIMUTHS = (10, 55, 100, 145, 190, 235, 280, 325)
SKIES = ("cie:12", "uniform")


def serve(store: Path, env: dict | None = None) -> tuple[subprocess.Popen, str]:
    import os

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "terrashade.service.cli", "serve", "--store", str(store),
                             "--port", str(port)],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, **(env or {})})
    base = f"http://127.0.0.1:{port}"
    for _ in range(600):
        try:
            if httpx.get(f"{base}/readyz", timeout=2).status_code == 200:
                return proc, base
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise SystemExit(f"the server did not start: {proc.stderr.read().decode()[-2000:] if proc.stderr else ''}")


def view_tiles(base: str) -> tuple[int, list[tuple[int, int]]]:
    """A 5 × 4 block of z12 tiles around the layer's centre (the 1280 × 800 view)."""
    lay = httpx.get(f"{base}/layers/sierra").json()
    w, s, e, n = lay["bounds"]
    lon, lat = (w + e) / 2, (s + n) / 2
    z = 12
    x0 = int((lon + 180) / 360 * 2**z)
    y0 = int((1 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2 * 2**z)
    return z, [(x0 + i, y0 + j) for j in range(-1, 3) for i in range(-2, 3)]


def fetch(c: httpx.Client, url: str, **params) -> bytes:
    r = c.get(url, params=params, timeout=600)
    r.raise_for_status()
    return r.content


def measure_bytes(c: httpx.Client, base: str, tiles: list[tuple[int, int]]) -> None:
    rows = [("transfer", "webp", {}), ("transfer", "png", {}), ("horizon", "webp", {"directions": 16}),
            ("horizon", "png", {"directions": 16}), ("horizon", "webp", {"directions": 32}),
            ("shaded", "png", {}), ("transfer", "exr", {})]
    print("\n## bytes per 256-px z12 tile (mean / max over the view's tiles with data)")
    print(f"{'product':10} {'format':6} {'D':>3} {'mean KB':>8} {'max KB':>8}")
    sizes: dict[tuple, float] = {}
    for product, fmt, extra in rows:
        got = []
        for x, y in tiles:
            r = c.get(base + TILE.format(x=x, y=y, fmt=fmt), params={"product": product, **extra}, timeout=600)
            if r.status_code == 200:
                got.append(len(r.content) / 1024)
        sizes[(product, fmt, extra.get("directions"))] = statistics.mean(got)
        print(f"{product:10} {fmt:6} {extra.get('directions', ''):>3} {statistics.mean(got):8.0f} {max(got):8.0f}")
    for d in (16, 32):
        both = sizes[("transfer", "webp", None)] + sizes[("horizon", "webp", d)]
        print(f"transfer + horizon (webp, D={d}): {both:.0f} KB  (target ≤ {TARGETS['bytes_kb']:.0f} KB, "
              f"{both / TARGETS['bytes_kb']:.2f}×); fixed-light shaded PNG {sizes[('shaded', 'png', None)]:.0f} KB")


def light_grid(quick: bool) -> list[dict]:
    els, azs = ((5, 20, 60), (10, 100, 235)) if quick else (ELEVATIONS, AZIMUTHS)
    return [{"sun_azimuth": a, "sun_elevation": e, "sky": s} for s in SKIES for e in els for a in azs]


def summarize(name: str, errs: dict[tuple, np.ndarray]) -> None:
    pooled = np.concatenate(list(errs.values()))
    worst = max(errs, key=lambda k: float(np.percentile(errs[k], 99)))
    print(f"{name}: pooled mean {pooled.mean():.2f}/255 (target ≤ {TARGETS['mean']:.0f}), p99 "
          f"{np.percentile(pooled, 99):.1f}/255 (target ≤ {TARGETS['p99']:.0f}); worst light {worst}: mean "
          f"{errs[worst].mean():.2f}, p99 {np.percentile(errs[worst], 99):.0f}")
    for el in sorted({k[1] for k in errs}):
        e = np.concatenate([v for k, v in errs.items() if k[1] == el])
        print(f"    sun elevation {el:>2}°: mean {e.mean():.2f}, p99 {np.percentile(e, 99):.1f}, "
              f"share > 4/255 {100 * (e > 4).mean():.2f} %")


def measure_accuracy(c: httpx.Client, base: str, tiles: list[tuple[int, int]], lights: list[dict]) -> dict:
    """The reference's relit tiles against the shaded tiles; returns the shaded pixels it fetched."""
    shaded: dict = {}
    print(f"\n## accuracy: relit (client reference) vs the server's shaded tile, {len(lights)} lights x "
          f"{len(tiles)} tiles")
    for d in (16, 32):
        errs: dict[tuple, np.ndarray] = {}
        for x, y in tiles:
            url = base + TILE.format(x=x, y=y, fmt="webp")
            tr = decode(fetch(c, url, product="transfer"))[:3]
            hz = decode(fetch(c, url, product="horizon", directions=d))[:3]
            for q in lights:
                key = (q["sky"], q["sun_elevation"], q["sun_azimuth"])
                if (x, y, key) not in shaded:
                    shaded[(x, y, key)] = decode(fetch(c, base + TILE.format(x=x, y=y, fmt="png"), **q))
                s = shaded[(x, y, key)]
                doc = c.get(f"{base}/layers/sierra/light", params=q).json()
                got = packed.relight_reference(tr, hz, doc, 256, d)
                ok = s[3] > 0
                errs[key] = np.concatenate([errs.get(key, np.zeros(0)),
                                            np.abs(got[:3].astype(int) - s[:3].astype(int))[:, ok].ravel()])
        summarize(f"D = {d}", errs)
    return shaded


def chromium():  # noqa: ANN201 - a selenium driver
    from tests.browser import chromium as make

    return make()


def measure_browser(c: httpx.Client, base: str, z: int, tiles: list[tuple[int, int]], lights: list[dict],
                    directions: int) -> None:
    from tests.browser import MISSING

    if MISSING:
        print(f"\n## browser: skipped ({MISSING})")
        return
    queries = ["&".join(f"{k}={v}" for k, v in q.items()) for q in lights]
    driver = chromium()
    try:
        driver.get(f"{base}/static/terrashade/bench.html")
        out = driver.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "window.terrashadeBench.run({layer: 'sierra', z: arguments[0], tiles: arguments[1], lights: arguments[2],"
            " directions: arguments[3], repeats: 20}).then(done).catch((e) => done({error: String(e)}));",
            z, [list(t) for t in tiles], queries, directions)
        floor = driver.execute_script(_FLOOR)
    finally:
        driver.quit()
    if "error" in out:
        raise SystemExit(f"the browser check failed: {out['error']}")
    times = out["times"][2:]  # (the first frames compile and upload)
    print(f"\n## browser (headless Chromium, WebGL2 on SwiftShader): relight of a {out['width']} x {out['height']} "
          f"view, {len(tiles)} tiles, D = {directions}")
    print(f"tiles loaded and unpacked in {out['loadMs']:.0f} ms (once)")
    med = statistics.median(times)
    print(f"relight for a new light: median {med:.0f} ms, p90 {np.percentile(times, 90):.0f} ms (target ≤ "
          f"{TARGETS['relight_ms']:.0f} ms: {med / TARGETS['relight_ms']:.1f}×); network requests meanwhile: "
          f"{out['requestsDuringRelight']}")
    print(f"SwiftShader floor, a trivial full-view quad: median {statistics.median(floor[2:]):.0f} ms")
    cold = asyncio.run(_cold_view(base, z, tiles))
    print(f"baseline, the server's shaded tiles of the view at a new time (cold, 6 at a time): {cold:.0f} ms "
          f"-> relight is {cold / med:.0f}× faster, with no request")
    w, h, size, across = out["width"], out["height"], out["size"], out["across"]
    errs: dict[tuple, np.ndarray] = {}
    ref_err = []
    for q, pixels in zip(lights, out["lights"], strict=True):
        view = np.frombuffer(base64.b64decode(pixels), np.uint8).reshape(h, w, 4)[::-1]
        doc = c.get(f"{base}/layers/sierra/light", params=q).json()
        key = (q["sky"], q["sun_elevation"], q["sun_azimuth"])
        for i, (x, y) in enumerate(tiles):
            r0, c0 = (i // across) * size, (i % across) * size
            if r0 + size > h:
                continue  # (the view's last row is cut at 800 px)
            got = np.moveaxis(view[r0:r0 + size, c0:c0 + size], -1, 0).astype(int)
            r = c.get(base + TILE.format(x=x, y=y, fmt="png"), params=q, timeout=600)
            if r.status_code != 200:
                continue
            s = decode(r.content)
            url = base + TILE.format(x=x, y=y, fmt="webp")
            ref = packed.relight_reference(decode(fetch(c, url, product="transfer"))[:3],
                                           decode(fetch(c, url, product="horizon", directions=directions))[:3],
                                           doc, size, directions)
            ok = s[3] > 0
            errs[key] = np.concatenate([errs.get(key, np.zeros(0)), np.abs(got[:3] - s[:3])[:, ok].ravel()])
            ref_err.append(np.abs(got[:3] - ref[:3])[:, ok].ravel())
    summarize(f"browser pixels vs the server's shaded tiles ({len(lights)} lights)", errs)
    re = np.concatenate(ref_err)
    print(f"browser vs the client's numpy reference: mean {re.mean():.4f}/255, max {re.max():.0f}, "
          f"share > 1/255 {100 * (re > 1).mean():.3f} %")


_FLOOR = """
const c = new OffscreenCanvas(1280, 800), gl = c.getContext('webgl2', {antialias: false});
const sh = (t, s) => { const x = gl.createShader(t); gl.shaderSource(x, s); gl.compileShader(x); return x; };
const p = gl.createProgram();
gl.attachShader(p, sh(gl.VERTEX_SHADER, `#version 300 es
in vec2 a; void main() { gl_Position = vec4(a, 0., 1.); }`));
gl.attachShader(p, sh(gl.FRAGMENT_SHADER, `#version 300 es
precision highp float; out vec4 o; uniform float u; void main() { o = vec4(gl_FragCoord.xy * 0.001, u, 1.); }`));
gl.linkProgram(p); gl.useProgram(p);
gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
gl.enableVertexAttribArray(0); gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
const px = new Uint8Array(4), out = [];
for (let i = 0; i < 12; i++) {
  const t = performance.now();
  gl.uniform1f(gl.getUniformLocation(p, 'u'), i / 12); gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
  gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px); out.push(performance.now() - t);
}
return out;"""


async def _cold_view(base: str, z: int, tiles: list[tuple[int, int]]) -> float:
    """Wall time of the view's shaded tiles at a datetime never asked for (the server's baseline)."""
    when = f"2026-06-{1 + int(time.time()) % 28:02d}T{int(time.time()) % 10 + 8:02d}:17:00Z"
    sem = asyncio.Semaphore(6)
    async with httpx.AsyncClient(timeout=600) as c:
        async def one(x: int, y: int) -> None:
            async with sem:
                await c.get(base + TILE.format(x=x, y=y, fmt="png"), params={"datetime": when})
        t = time.perf_counter()
        await asyncio.gather(*(one(x, y) for x, y in tiles))
        return (time.perf_counter() - t) * 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a 3 x 3 light grid and 2 tiles for the accuracy")
    ap.add_argument("--no-browser", action="store_true", help="skip the headless-Chromium part")
    args = ap.parse_args()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-client-") as d:
        proc, base = serve(Path(d) / "s.sqlite")
        try:
            z, tiles = view_tiles(base)
            with httpx.Client() as c:
                have = [t for t in tiles if c.get(base + TILE.format(x=t[0], y=t[1], fmt="npy"),
                                                  params={"product": "svf"}, timeout=600).status_code == 200]
                inner = have[len(have) // 2 - 1: len(have) // 2 + (1 if args.quick else 2)]
                measure_bytes(c, base, have)
                measure_accuracy(c, base, inner, light_grid(args.quick))
                if not args.no_browser:
                    subset = [{"sun_azimuth": a, "sun_elevation": e, "sky": s}
                              for s, e, a in (("cie:12", 10, 100), ("cie:12", 35, 235), ("uniform", 20, 145),
                                              ("uniform", 60, 325))]
                    measure_browser(c, base, z, tiles, subset, 32)
        finally:
            proc.terminate()
            proc.wait(10)
    print(f"\n(whole benchmark {time.perf_counter() - t0:.0f} s; the view: {len(tiles)} z12 tiles, {len(have)} "
          "with data)")


if __name__ == "__main__":
    main()
