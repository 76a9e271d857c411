"""The MapLibre GL JS example page (service/static/maplibre.html) in headless Chromium with WebGL (SwiftShader):
the layer's DEM as 3-D terrain, the picture relit in the browser draped on it, relit for any time of day with
no request.

MapLibre GL JS is not ours to bundle: the test installs the version the page pins from the npm registry (once,
into a cache folder), serves its dist/ folder from another origin and hands the page that folder's URL.
"""

from __future__ import annotations

import contextlib
import functools
import http.server
import re
import shutil
import threading
from pathlib import Path

import pytest

from tests.browser import NPM, npm_install
from tests.service.conftest import free_port, running_server

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "service" / "static" / "maplibre.html"
PIN = re.search(r'const MAPLIBRE_VERSION = "([^"]+)"', PAGE.read_text())
VERSION = PIN.group(1) if PIN else None

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")

pytestmark = [
    pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER), reason="Debian chromium and chromium-driver are not installed"),
    pytest.mark.skipif(not NPM, reason="npm is not installed (it installs maplibre-gl for the page)"),
]


@pytest.fixture(scope="session")
def maplibre_dist() -> Path:
    """``node_modules/maplibre-gl/dist`` of the pinned version, installed once into the cache folder."""
    assert VERSION, f"{PAGE} pins no MAPLIBRE_VERSION"
    dist = npm_install("maplibre-gl", VERSION) / "dist"
    assert (dist / "maplibre-gl.mjs").is_file() and (dist / "maplibre-gl.css").is_file(), dist
    return dist


class _Dist(http.server.SimpleHTTPRequestHandler):
    """Static files for a page of another origin (a module import and a module worker need CORS)."""

    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, ".mjs": "text/javascript",
                      ".css": "text/css"}

    def end_headers(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, *a) -> None:
        pass


@contextlib.contextmanager
def _static(folder: Path):
    """``folder`` over HTTP on a free loopback port: its URL."""
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", free_port()), functools.partial(_Dist, directory=str(folder)))
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}/"
    finally:
        srv.shutdown()
        srv.server_close()


def _served(app) -> list[str]:
    """From now on, the path and query of every HTTP request ``app`` answers (a page's workers' too, which the
    page's resource timing does not list). Wraps the app's built middleware stack, so after its first request."""
    seen: list[str] = []
    inner = app.middleware_stack
    assert inner is not None, "the app has not answered a request yet"

    async def counted(scope, receive, send) -> None:
        if scope["type"] == "http":
            q = scope.get("query_string", b"").decode()
            seen.append(scope["path"] + (f"?{q}" if q else ""))
        await inner(scope, receive, send)

    app.middleware_stack = counted
    return seen


def _chromium():  # noqa: ANN202 - a selenium driver
    """Headless Chromium with WebGL2 on SwiftShader."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service as ChromeService

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-gl=angle", "--use-angle=swiftshader",
              "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--window-size=720,540"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=ChromeService(CHROMEDRIVER), options=opts)


# Set the slider to arguments[0] (minutes of local solar time) as a user would: an `input` event.
SLIDE = ("const s = document.getElementById('time'); s.value = String(arguments[0]);"
         " s.dispatchEvent(new Event('input'));")

# The relight canvas (relight.js draws into it), 64 x 64 samples of its RGBA bytes.
RELIT = """
const r = window.terrashadeMap.relighter, gl = r.gl, w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
const px = new Uint8Array(w * h * 4), out = [];
gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
for (let j = 0; j < 64; j++) for (let i = 0; i < 64; i++) {
  const k = (Math.floor((j + 0.5) * h / 64) * w + Math.floor((i + 0.5) * w / 64)) * 4;
  out.push(px[k], px[k + 1], px[k + 2], px[k + 3]);
}
return out;
"""

# Set the slider to arguments[0], wait for the map to settle, then sample what MapLibre drew (96 x 72 RGB): read in
# the `render` event, while the frame's drawing buffer is still there.
MAP_FRAME = """
const [minutes, done] = arguments, map = window.terrashadeMap.map;
map.once("idle", () => {
  map.once("render", () => {
    const c = document.createElement("canvas");
    c.width = 96; c.height = 72;
    const g = c.getContext("2d", { willReadFrequently: true });
    g.drawImage(map.getCanvas(), 0, 0, 96, 72);
    const d = g.getImageData(0, 0, 96, 72).data, out = [];
    for (let i = 0; i < d.length; i += 4) out.push(d[i], d[i + 1], d[i + 2]);
    done(out);
  });
  map.triggerRepaint();
});
""" + SLIDE


def _mean_abs(a: list[int], b: list[int]) -> float:
    assert len(a) == len(b) and a
    return sum(abs(x - y) for x, y in zip(a, b, strict=True)) / len(a)


def test_relit_terrain_in_maplibre(tmp_path, maplibre_dist) -> None:
    from selenium.webdriver.support.ui import WebDriverWait

    with _static(maplibre_dist) as lib, running_server(tmp_path) as (base, app):
        driver = _chromium()
        try:
            # every resource entry is kept (the browser's buffer holds 250 by default)
            driver.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument",
                                   {"source": "performance.setResourceTimingBufferSize(100000);"})
            driver.set_page_load_timeout(60)
            driver.set_script_timeout(30)
            # max_px=512 (the demo's zoom 10: 2 x 2 tiles) and directions=8 keep the server's work small
            driver.get(f"{base}/static/terrashade/maplibre.html?maplibre={lib}&max_px=512&directions=8"
                       "&date=2024-06-21&time=08:00")
            wait = WebDriverWait(driver, 120, poll_frequency=0.25)
            wait.until(lambda d: d.execute_script(
                "const s = window.terrashadeMap; return s && (s.ready || s.errors.length > 0)"))
            state = driver.execute_script("return window.terrashadeMap")
            assert state["ready"] and state["errors"] == [], state
            assert state["version"] == VERSION and state["zoom"] == 10, state
            assert state["tiles"] == 4 and state["mosaic"]["width"] == 512, state
            # 3-D terrain: DEM tiles loaded, and a terrain elevation at the centre (the Sierra: above 1 km)
            wait.until(lambda d: d.execute_script(
                "const m = window.terrashadeMap.map; return m.loaded() && m.queryTerrainElevation(m.getCenter())"))
            dem = driver.execute_script("return performance.getEntriesByType('resource').map((e) => e.name)"
                                        ".filter((n) => /\\/dem\\/\\d+\\//.test(n))")
            elevation = driver.execute_script("const m = window.terrashadeMap.map;"
                                              " return m.queryTerrainElevation(m.getCenter())")
            assert len(dem) >= 4 and elevation > 1000, (dem, elevation)

            # MapLibre: terrain on, the relit picture a canvas source under a raster layer
            got = driver.execute_script("""
                const m = window.terrashadeMap.map, t = m.getTerrain(), src = m.getSource('relit');
                return { terrain: t && { source: t.source, exaggeration: t.exaggeration }, pitch: m.getPitch(),
                         source: src && src.serialize().type, animate: src && src.serialize().animate,
                         layer: m.getLayer('relit') && m.getLayer('relit').type };""")
            assert got == {"terrain": {"source": "dem", "exaggeration": 1.5}, "pitch": 60, "source": "canvas",
                           "animate": False, "layer": "raster"}, got

            # the slider relights with no request (none in the page's resource timing, none at the server)
            requests = "return performance.getEntriesByType('resource').length"
            before, relights = driver.execute_script(requests), state["relights"]
            served = _served(app)
            driver.execute_script(f"for (const m of arguments[0]) {{ {SLIDE.replace('arguments[0]', 'm')} }}",
                                  [300, 420, 555, 720, 905, 1080, 1195])
            state = driver.execute_script("return window.terrashadeMap")
            assert driver.execute_script(requests) == before and served == [], "moving the slider made requests"
            assert state["relights"] == relights + 7 and state["lastRelightMs"] is not None, state
            assert driver.find_element("id", "clock").text == "19:55 solar time = 2024-06-22 03:51 UTC"

            # the relit canvas differs between two times of day
            driver.execute_script(SLIDE, 420)
            morning = driver.execute_script(RELIT)
            driver.execute_script(SLIDE, 780)
            afternoon = driver.execute_script(RELIT)
            assert sum(morning[3::4]) > 0, "nothing relit"
            assert _mean_abs(morning, afternoon) > 5, "07:00 and 13:00 look the same"

            # ... and so does the map drawn by MapLibre (the draped picture follows on terrain), the same time alike
            frames = [driver.execute_async_script(MAP_FRAME, m) for m in (420, 780, 420)]
            assert _mean_abs(frames[0], frames[2]) < 1, "the same time drew another map"
            assert _mean_abs(frames[0], frames[1]) > 3 * max(_mean_abs(frames[0], frames[2]), 0.5), \
                "the map did not follow the relight"
            assert driver.execute_script(requests) == before and served == [], "relighting made requests"

            # another date: one request, its day of lights, then the slider again relights with none
            relights = driver.execute_script("return window.terrashadeMap.relights")
            driver.execute_script("const d = document.getElementById('date'); d.value = '2024-12-21';"
                                  "d.dispatchEvent(new Event('change'));")
            wait.until(lambda d: d.execute_script("return window.terrashadeMap.relights") > relights)
            names = driver.execute_script("return performance.getEntriesByType('resource').map((e) => e.name)")
            assert len(names) == before + 1 and "/layers/sierra/light?date=2024-12-21" in names[-1], names[before:]
            winter = driver.execute_script(RELIT)
            assert _mean_abs(winter, afternoon) > 1, "the date changed nothing"
            driver.execute_script(SLIDE, 600)
            assert driver.execute_script(requests) == before + 1
            assert served == ["/layers/sierra/light?date=2024-12-21&step_minutes=10"], served

            state = driver.execute_script("return window.terrashadeMap")
            assert state["errors"] == [], state
            severe = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
            assert not severe, severe
        finally:
            driver.quit()
