"""The compute pool (bounded queue, single flight), a real uvicorn on loopback, and the viewer in a
headless browser."""

from __future__ import annotations

import asyncio
import shutil
import threading

import httpx
import pytest

from terrashade.service.errors import QueueFull
from terrashade.service.http import create_app
from terrashade.service.http.pool import ComputePool
from terrashade.service.settings import Settings
from tests.service.conftest import TOKEN, running_server


def test_single_flight_and_bounded_queue() -> None:
    calls = []
    gate = threading.Event()

    def slow(tag: str):
        def fn():
            calls.append(tag)
            gate.wait(5)
            return tag
        return fn

    async def main():
        pool = ComputePool(threads=2, limit=2)
        a1 = asyncio.create_task(pool.run("a", slow("a")))
        a2 = asyncio.create_task(pool.run("a", slow("a-again")))  # joins the flight of "a"
        b = asyncio.create_task(pool.run("b", slow("b")))
        await asyncio.sleep(0.2)
        with pytest.raises(QueueFull):
            await pool.run("c", slow("c"))
        gate.set()
        res = await asyncio.gather(a1, a2, b)
        pool.close()
        return res

    assert asyncio.run(main()) == ["a", "a", "b"]
    assert sorted(calls) == ["a", "b"]


def test_full_queue_answers_503_with_retry_after(tmp_path) -> None:
    from fastapi.testclient import TestClient

    app = create_app(Settings(store=tmp_path / "s.sqlite", write_token=TOKEN, queue_size=1, directions=8,
                              radius_m=1000.0))
    with TestClient(app) as c:
        svc = app.state.service
        svc.pool.pending = 1  # as if one job were running
        r = c.get("/layers/sierra/tiles/WebMercatorQuad/12/691/1587.png", params={"product": "svf"})
        assert r.status_code == 503 and r.headers["retry-after"] == "2" and "queue" in r.json()["detail"]
        svc.pool.pending = 0
        assert c.get("/layers/sierra/tiles/WebMercatorQuad/12/691/1587.png", params={"product": "svf"}).status_code \
            == 200


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """A real uvicorn on 127.0.0.1 with the demo layer."""
    with running_server(tmp_path_factory.mktemp("srv")) as (url, _):
        yield url


def test_real_uvicorn_serves_concurrent_clients(server) -> None:
    url = f"{server}/layers/sierra/tiles/WebMercatorQuad/12/690/1587.png"

    async def main():
        async with httpx.AsyncClient(timeout=60) as c:
            rs = await asyncio.gather(*(c.get(url, params={"product": "svf"}) for _ in range(8)))
            return rs

    rs = asyncio.run(main())
    assert all(r.status_code == 200 for r in rs) and len({r.content for r in rs}) == 1
    assert len({r.headers["etag"] for r in rs}) == 1
    assert httpx.get(f"{server}/healthz").json()["status"] == "ok"


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")


def _chromium():  # noqa: ANN202 - a selenium driver
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service as ChromeService

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=900,700", "--disable-dev-shm-usage"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=ChromeService(CHROMEDRIVER), options=opts)


def _open_viewer(driver, url: str):  # noqa: ANN202 - (WebDriverWait, the viewer's state)
    """Open the viewer at ``url`` and wait for its first tiles; ``(wait, state)``."""
    from selenium.webdriver.support.ui import WebDriverWait

    driver.set_page_load_timeout(60)
    driver.get(url)
    wait = WebDriverWait(driver, 120, poll_frequency=0.25)
    wait.until(lambda d: d.execute_script("return window.terrashade && window.terrashade.loadEvents > 0"))
    state = driver.execute_script("return window.terrashade")
    assert state["tilesLoaded"] > 0 and state["tileErrors"] == 0, state
    return wait, state


@pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER), reason="Debian chromium and chromium-driver are not installed")
def test_viewer_works_with_a_read_token(tmp_path) -> None:
    """With TERRASHADE_READ_TOKEN set, the viewer opened as /?access_token=… loads its tiles."""
    with running_server(tmp_path, read_token="reader") as (base, _):
        driver = _chromium()
        try:
            _open_viewer(driver, f"{base}/?access_token=reader")
        finally:
            driver.quit()


@pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER), reason="Debian chromium and chromium-driver are not installed")
def test_viewer_loads_tiles_in_headless_chromium(server) -> None:
    driver = _chromium()
    try:
        wait, state = _open_viewer(driver, f"{server}/")
        # the product switch loads the server's tiles (the first product is relit in the browser
        # where WebGL2 works, else the server's shaded tiles)
        driver.execute_script("document.getElementById('product').value = 'svf';"
                              "document.getElementById('product').dispatchEvent(new Event('change'));")
        wait.until(lambda d: d.execute_script("return window.terrashade.loadEvents > 1"))
        assert len(driver.find_elements("css selector", "img.leaflet-tile-loaded")) > 0
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, errors
    finally:
        driver.quit()


@pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER), reason="Debian chromium and chromium-driver are not installed")
def test_a_cross_origin_page_reads_every_tile_in_chromium(server) -> None:
    """A page from another origin fetches one tile cold, warm (the in-memory hot path), revalidated
    (304) and a missing one (404): the browser lets it read every answer (CORS on every path)."""
    import http.server

    from selenium.webdriver.support.ui import WebDriverWait

    from tests.service.conftest import free_port

    tile = f"{server}/layers/sierra/tiles/WebMercatorQuad/12/691/1588.png?product=ao"
    page = f"""<!doctype html><script>
    window.result = null;
    (async () => {{
      const out = [];
      for (const [url, cache] of [["{tile}", "no-store"], ["{tile}", "no-store"], ["{tile}", "no-store"],
                                  ["{tile}", "no-cache"], ["{tile}", "no-cache"],
                                  ["{server}/layers/sierra/tiles/WebMercatorQuad/12/0/0.png", "no-store"]]) {{
        try {{ const r = await fetch(url, {{cache}}); out.push(r.status); }} catch (e) {{ out.push("blocked"); }}
      }}
      window.result = out;
    }})();
    </script>""".encode()

    class Page(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - http.server's naming
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *a) -> None:
            pass

    port = free_port()
    origin = http.server.ThreadingHTTPServer(("127.0.0.1", port), Page)
    threading.Thread(target=origin.serve_forever, daemon=True).start()
    driver = _chromium()
    try:
        driver.set_page_load_timeout(60)
        driver.get(f"http://localhost:{port}/")  # another origin than 127.0.0.1:<server port>
        got = WebDriverWait(driver, 120, poll_frequency=0.25).until(lambda d: d.execute_script("return window.result"))
        assert got == [200, 200, 200, 200, 200, 404], got
    finally:
        driver.quit()
        origin.shutdown()
