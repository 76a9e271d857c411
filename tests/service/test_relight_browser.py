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


def _bench(server: str, tiles: list, lights: list, **opts) -> dict:  # noqa: ANN003
    """``window.terrashadeBench.run`` (bench.html) of z12 ``tiles`` under ``lights`` (16 directions): its
    answer, once no request was made while relighting and the console holds no error."""
    driver = chromium()
    try:
        driver.get(f"{server}/static/terrashade/bench.html")
        out = driver.execute_async_script(
            "const done = arguments[arguments.length - 1];"
            "window.terrashadeBench.run({layer: 'sierra', z: 12, tiles: arguments[0], lights: arguments[1],"
            " directions: 16, ...arguments[2]}).then(done).catch((e) => done({error: String(e)}));",
            tiles, lights, opts)
        assert "error" not in out, out
        assert out["requestsDuringRelight"] == 0 and not severe(driver)
        return out
    finally:
        driver.quit()


def _like_reference(got: np.ndarray, want: np.ndarray, label: object) -> None:
    """relight.js's pixels ``(4, s, s)`` are its numpy reference's within the named tolerances."""
    err = np.abs(got[:3].astype(int) - want[:3].astype(int))[:, want[3] > 0]
    over = (err > 1).any(axis=0).mean()
    assert err.mean() < tol.RELIGHT_JS_MEAN and over <= tol.RELIGHT_JS_OVER_1, (label, err.mean(), over)


def _open_viewer(url: str, seconds: float):  # noqa: ANN202 - (a selenium driver, its wait)
    """The viewer at ``url`` in headless Chromium, once its first tiles are all in."""
    from selenium.webdriver.support.ui import WebDriverWait

    driver = chromium()
    try:
        driver.get(f"{url}/")
        wait = WebDriverWait(driver, seconds, poll_frequency=0.25)
        wait.until(lambda d: d.execute_script("return window.terrashade.loadEvents > 0"))
    except BaseException:
        driver.quit()
        raise
    return driver, wait


def test_relight_js_is_the_reference(server) -> None:
    out = _bench(server, TILES, LIGHTS, repeats=4)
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
            _like_reference(got, want, (lq, (x, y)))


def test_the_viewer_relights_with_its_time_slider(server) -> None:
    driver, wait = _open_viewer(server, 120)
    try:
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
        st = driver.execute_script("return window.terrashade")  # input to pixels, GPU-synced (issue 28 D3)
        assert 0 < st["lastDrawMs"] <= st["lastRelightMs"] < 10_000, st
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


def test_relight_js_casts_the_spheres_sun_shadows(server) -> None:
    """Issue 28 D1 in the browser: with the layer's spheres and the tile's DEM, relight.js draws the
    spheres' sun shadows as its numpy reference does, and places the spheres in the tile's frame as
    tiles/grid.py does."""
    from tests.service.test_client_tiles import dem_heights, shadow_sphere

    z, x, y = 12, 691, 1588
    light_q = "sun_azimuth=200&sun_elevation=35&sky=cie:12"
    base = f"{server}/layers/sierra"
    heights = dem_heights(httpx.get(f"{base}/dem/{z}/{x}/{y}?encoding=mapbox").content)
    sphere = shadow_sphere(lambda p, **kw: httpx.get(f"{server}{p}", **kw), z, x, y)
    assert httpx.put(f"{base}/blockers", headers=AUTH, json={"blockers": [sphere]}, timeout=60).status_code == 200
    try:
        out = _bench(server, [[x, y]], [light_q], repeats=2, spheres=True)
        doc = httpx.get(f"{base}/spheres").json()
        tile = f"{base}/tiles/WebMercatorQuad/{z}/{x}/{y}.webp"
        tr = _rgb(httpx.get(f"{tile}?product=transfer", timeout=120).content)[:3]
        hz = _rgb(httpx.get(f"{tile}?product=horizon&directions=16", timeout=120).content)[:3]
    finally:
        httpx.put(f"{base}/blockers", headers=AUTH, json={"blockers": []}, timeout=60)
    local = packed.tile_spheres(z, x, y, 256, doc["spheres"])
    assert np.allclose(out["local"][0], local, atol=0.01, rtol=0), (out["local"][0], local)  # (cm: the frame)
    w, h, size = out["width"], out["height"], out["size"]
    got = np.moveaxis(np.frombuffer(base64.b64decode(out["lights"][0]), np.uint8).reshape(h, w, 4)[::-1][:size, :size],
                      -1, 0)
    light = httpx.get(f"{base}/light?{light_q}").json()
    want = packed.relight_reference(tr, hz, light, size, 16, positions=packed.tile_positions(z, x, y, heights),
                                    spheres=local)
    bare = packed.relight_reference(tr, hz, light, size, 16)
    assert ((bare[:3].astype(int) - want[:3].astype(int)).max(axis=0) > 20).sum() > 300  # the shadow is there
    _like_reference(got, want, light_q)


def test_the_viewer_retries_tiles_a_busy_server_refused(tmp_path) -> None:
    """Issue 28 D5: with a one-job queue, most cold tiles first get 503 with Retry-After; the viewer asks
    again after it, names the missing tiles meanwhile, and says "loaded" only once every tile is in, in
    both the relit and the server-shaded modes."""
    with running_server(tmp_path, queue_size=1, retry_after_s=1) as (url, _):
        driver, wait = _open_viewer(url, 240)
        try:
            s = driver.execute_script("return window.terrashade")
            assert s["mode"] == "relit" and s["retries"] > 0 and s["tilesMissing"] == 0, s
            said = s["statusLog"]
            first = next(i for i, t in enumerate(said) if "tiles loaded" in t)
            assert any("missing" in t for t in said[:first]), said  # holes were named, not called loaded
            drawn = driver.execute_script("return window.terrashade.tilesLoaded")
            assert drawn >= 4, s
            retries, loads = s["retries"], s["loadEvents"]
            driver.execute_script("const p = document.getElementById('product'); p.value = 'shaded';"
                                  "p.dispatchEvent(new Event('change'));")
            wait.until(lambda d: d.execute_script("return window.terrashade.loadEvents") > loads)
            s = driver.execute_script("return window.terrashade")
            assert s["mode"] == "shaded" and s["tilesMissing"] == 0 and s["retries"] > retries, s
            imgs = driver.execute_script("return [...document.querySelectorAll('.leaflet-tile-loaded')]"
                                         ".filter((i) => i.naturalWidth === 256).length")
            logged = [e for e in severe(driver) if not (e["source"] == "network" and "status of 503" in e["message"])]
            assert imgs >= 4 and not logged, (imgs, logged)  # (Chromium logs each 503 it was answered)
        finally:
            driver.quit()
