"""relight.js in headless Chromium (WebGL2 on SwiftShader): its pixels are the client's numpy
reference (tiles.packed.relight_reference) to ±1/255, a relight makes no request, and the viewer
relights as its time slider moves."""

from __future__ import annotations

import base64

import httpx
import numpy as np
import pytest

from terrashade.tiles import packed
from tests import tolerances as tol
from tests.browser import MISSING, chromium, severe
from tests.service.conftest import AUTH, running_server
from tests.service.test_client_tiles import _rgb

pytestmark = pytest.mark.skipif(MISSING is not None, reason=MISSING or "")
TILES = [[691, 1587], [692, 1588]]
LIGHTS = ["sun_azimuth=355&sun_elevation=12&sky=cie:12",  # (355: between the last direction and north)
          "sun_azimuth=250&sun_elevation=35&sky=uniform&exposure=0.5"]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("relight")) as (url, _):
        yield url


def test_relight_js_is_the_reference(server) -> None:
    driver = chromium()
    try:
        driver.get(f"{server}/static/terrashade/bench.html")
        out = driver.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "window.terrashadeBench.run({layer: 'sierra', z: 12, tiles: arguments[0], lights: arguments[1],"
            " directions: 16, repeats: 4}).then(done).catch((e) => done({error: String(e)}));", TILES, LIGHTS)
        assert "error" not in out, out
        assert out["requestsDuringRelight"] == 0 and not severe(driver)
    finally:
        driver.quit()
    w, h, size = out["width"], out["height"], out["size"]
    base = f"{server}/layers/sierra"
    for lq, pixels in zip(LIGHTS, out["lights"], strict=True):
        view = np.frombuffer(base64.b64decode(pixels), np.uint8).reshape(h, w, 4)[::-1]  # (readPixels: bottom-up)
        light = httpx.get(f"{base}/light?{lq}").json()
        for i, (x, y) in enumerate(TILES):
            got = np.moveaxis(view[:size, i * size:(i + 1) * size], -1, 0)
            tile = f"{base}/tiles/WebMercatorQuad/12/{x}/{y}.webp"
            tr = _rgb(httpx.get(f"{tile}?product=transfer", timeout=120).content)[:3]
            hz = _rgb(httpx.get(f"{tile}?product=horizon&directions=16", timeout=120).content)[:3]
            want = packed.relight_reference(tr, hz, light, size, 16)
            assert np.array_equal(got[3] > 0, want[3] > 0)
            err = np.abs(got[:3].astype(int) - want[:3].astype(int))[:, want[3] > 0]
            over = (err > 1).any(axis=0).mean()
            assert err.mean() < tol.RELIGHT_JS_MEAN and over <= tol.RELIGHT_JS_OVER_1, (lq, (x, y), err.mean(), over)


def test_the_viewer_relights_with_its_time_slider(server) -> None:
    from selenium.webdriver.support.ui import WebDriverWait

    driver = chromium()
    try:
        driver.get(f"{server}/")
        wait = WebDriverWait(driver, 120, poll_frequency=0.25)
        wait.until(lambda d: d.execute_script("return window.terrashade.loadEvents > 0"))
        state = driver.execute_script("return window.terrashade")
        assert state["mode"] == "relit" and state["tilesLoaded"] > 0 and state["tileErrors"] == 0, state
        shot = driver.execute_script  # the relit canvas' pixels at two times of day
        grab = ("const c = document.querySelector('.leaflet-relit-pane canvas'); const g = c.getContext('webgl2');"
                "const p = new Uint8Array(4 * 64 * 64); g.readPixels(c.width / 2 - 32, c.height / 2 - 32, 64, 64,"
                " g.RGBA, g.UNSIGNED_BYTE, p); return Array.from(p);")
        tiles = ("return performance.getEntriesByType('resource').filter(e => e.name.includes('/tiles/'))"
                 ".length")  # (the viewer's 5 s poll of the blocker version is no tile)
        n0 = driver.execute_script(tiles)
        frames = []
        for minutes in (540, 720, 900):
            n = driver.execute_script("return window.terrashade.relights")
            driver.execute_script("const s = document.getElementById('time'); s.value = arguments[0];"
                                  "s.dispatchEvent(new Event('input'));", str(minutes))
            wait.until(lambda d, n=n: d.execute_script("return window.terrashade.relights") > n)
            frames.append(np.array(shot(grab)))
        assert driver.execute_script(tiles) == n0  # relighting fetches no tile
        assert np.abs(frames[0] - frames[2]).mean() > 2  # morning and afternoon light differ
        assert "solar" in driver.find_element("id", "timeText").text and not severe(driver)
        # a blocker edit reloads the relit tiles (their sky shadow changes), within the viewer's 5 s poll
        loads = driver.execute_script("return window.terrashade.loadEvents")
        sphere = {"id": "b1", "kind": "sphere", "lon": -119.25, "lat": 37.44, "height_m": 3500, "radius_m": 300}
        r = httpx.put(f"{server}/layers/sierra/blockers", headers=AUTH, json={"blockers": [sphere]}, timeout=60)
        assert r.status_code == 200, r.text
        wait.until(lambda d: d.execute_script("return window.terrashade.loadEvents") > loads)
        assert driver.execute_script("return window.terrashade.tileErrors") == 0 and not severe(driver)
    finally:
        driver.quit()
