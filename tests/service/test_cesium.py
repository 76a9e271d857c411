"""Cesium terrain (issue 28 D6): quantized-mesh-1.0 tiles and their layer.json, checked by a decoder of
our own against the DEM, and the CesiumJS example page (CesiumJS from npm, pinned) in headless Chromium."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest

from terrashade.service.jobs import cesium
from tests.browser import MISSING, chromium, npm_install, severe
from tests.quantized_mesh import decode, interpolate
from tests.service.conftest import running_server

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "service" / "static" / "cesium.html"
PIN = re.search(r'const CESIUM_VERSION = "([^"]+)"', PAGE.read_text())
VERSION = PIN.group(1) if PIN else None


def test_layer_json_is_what_cesium_reads(client) -> None:
    r = client.get("/layers/sierra/cesium/layer.json")
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["format"] == "quantized-mesh-1.0" and doc["projection"] == "EPSG:3857"
    assert doc["scheme"] == "slippyMap" and doc["extensions"] == ["octvertexnormals"]
    assert (doc["minzoom"], doc["maxzoom"]) == (0, 12) and len(doc["available"]) == 13
    assert doc["bounds"] == client.get("/layers/sierra/tilejson.json").json()["bounds"]
    # availability rows are TMS (bottom-up): the stored tiles exactly at the stored zooms
    for z in (10, 11, 12):
        listed = {(x, (1 << z) - 1 - y) for a in doc["available"][z] for x in range(a["startX"], a["endX"] + 1)
                  for y in range(a["startY"], a["endY"] + 1)}
        assert listed == {(x, y) for _, x, y in client.app.state.service.store.dem_tiles("sierra", z)}
    assert all(len(doc["available"][z]) == 1 for z in range(10))  # (coarser: made from them)
    assert doc["tiles"][0].endswith("/layers/sierra/cesium/{z}/{x}/{y}.terrain?v=" + str(
        client.get("/layers/sierra").json()["version"]))


@pytest.mark.parametrize("tile", [(12, 691, 1588), (11, 345, 794), (10, 172, 396)])
def test_mesh_heights_are_within_the_stated_error_of_the_dem(client, tile) -> None:
    """Every vertex, and every point of the pixel-corner lattice inside the mesh's triangles, is within
    the tile's stated error (plus the 15-bit height step) of the DEM's lattice; the edges are listed."""
    z, x, y = tile
    r = client.get(f"/layers/sierra/cesium/{z}/{x}/{y}.terrain")
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/vnd.quantized-mesh")
    err = float(r.headers["x-terrashade-max-error-m"])
    assert err == pytest.approx(cesium.max_error_m(z, y, 256), abs=1e-3)
    mesh = decode(r.content)
    st = client.app.state.service.store
    lat = cesium.lattice(st, "sierra", z, x, y)
    step = (mesh.header["maximumHeight"] - mesh.header["minimumHeight"]) / 32767
    col = np.rint(mesh.u / 32767 * 256).astype(int)
    row = np.rint((1 - mesh.v / 32767) * 256).astype(int)
    assert np.max(np.abs(mesh.height - lat[row, col])) <= 2 * step + 0.05  # the vertices are lattice heights
    got = interpolate(mesh, 256)
    assert np.isfinite(got).mean() > 0.999  # the triangles cover the tile
    diff = np.abs(got - lat)[np.isfinite(got)]
    assert diff.max() <= err + 2 * step + 0.05, (diff.max(), err)
    assert 1 in mesh.extensions and len(mesh.extensions[1]) == 2 * len(mesh.u)  # oct-encoded normals
    assert all(len(mesh.edges[s]) >= 2 for s in ("west", "south", "east", "north"))
    assert len(r.content) < 80_000  # (20-50 KB on the demo)


def test_terrain_tiles_are_versioned_like_the_dem(client) -> None:
    t = "/layers/sierra/cesium/12/691/1588.terrain"
    a = client.get(t)
    assert client.get(t, headers={"If-None-Match": a.headers["etag"]}).status_code == 304
    head = client.head(t)  # (kept: its true length, no body)
    assert head.status_code == 200 and head.content == b"" and head.headers["etag"] == a.headers["etag"]
    assert head.headers["content-length"] == str(len(a.content))
    assert head.headers["x-terrashade-max-error-m"] == a.headers["x-terrashade-max-error-m"]
    cold = client.head("/layers/sierra/cesium/11/345/794.terrain")  # (not built for a HEAD)
    assert cold.status_code == 200 and cold.headers["content-type"].startswith("application/vnd.quantized-mesh")
    st = client.app.state.service.store
    x, y = next((x, y) for x in range(686, 696) for y in range(1583, 1593) if not st.has_dem("sierra", 12, x, y))
    for verb in (client.get, client.head):  # a tile where the layer has no DEM: 404 either way
        assert verb(f"/layers/sierra/cesium/12/{x}/{y}.terrain").status_code == 404
    assert client.get("/layers/sierra/cesium/13/0/0.terrain").status_code == 404
    assert client.get("/layers/sierra/cesium/0/0/0.terrain").status_code == 200  # (Cesium starts at level 0)
    st = client.app.state.service.store
    h = st.dem_heights("sierra", 12, 691, 1588)
    from terrashade.tiles import codecs

    body = codecs.encode(h + 100.0, "float32", allow_nodata=True)
    assert client.put("/layers/sierra/dem/12/691/1588", params={"encoding": "float32"}, content=body,
                      headers={"Authorization": "Bearer test-token"}).status_code in (200, 201)
    try:
        b = client.get(t)
        assert b.headers["etag"] != a.headers["etag"]
        assert decode(b.content).header["maximumHeight"] > decode(a.content).header["maximumHeight"] + 90
    finally:
        client.put("/layers/sierra/dem/12/691/1588", params={"encoding": "float32"},
                   content=codecs.encode(h, "float32", allow_nodata=True),
                   headers={"Authorization": "Bearer test-token"})


@pytest.fixture(scope="session")
def cesium_build() -> Path:
    """CesiumJS's ``Build/Cesium`` of the pinned version, installed once from npm into the test cache."""
    assert VERSION, f"{PAGE} pins no CESIUM_VERSION"
    build = npm_install("cesium", VERSION, "npm-cesium") / "Build" / "Cesium"
    assert (build / "Cesium.js").is_file(), build
    return build


@pytest.mark.skipif(MISSING is not None, reason=MISSING or "")
def test_cesium_drapes_the_shaded_tiles_on_our_terrain(tmp_path, cesium_build) -> None:
    from selenium.webdriver.support.ui import WebDriverWait

    from tests.service.test_maplibre import _served, _static

    with _static(cesium_build) as lib, running_server(tmp_path) as (base, app):
        import httpx

        httpx.get(f"{base}/layers")  # (the app's middleware stack exists after a first request)
        seen = _served(app)
        driver = chromium(size=(960, 640))
        try:
            driver.get(f"{base}/static/terrashade/cesium.html?cesium={lib}&datetime=2026-12-13T10:00-08:00")
            t0 = time.monotonic()
            WebDriverWait(driver, 240, poll_frequency=0.5).until(lambda d: d.execute_script(
                "const s = window.terrashadeCesium; return s && (s.ready || s.errors.length > 0)"))
            state = driver.execute_script("return window.terrashadeCesium")
            assert state["ready"] and state["errors"] == [], (state, time.monotonic() - t0)
            assert state["version"] == state["pinned"] == VERSION
            logged = [e for e in severe(driver)  # (Chromium logs each 404: shaded tiles where the data is not)
                      if not (e["source"] == "network" and "status of 404" in e["message"])]
            assert not logged, logged
        finally:
            driver.quit()
    terrain = [p for p in seen if p.startswith("/layers/sierra/cesium/")]
    assert "/layers/sierra/cesium/layer.json" in terrain and sum(p.endswith(".terrain") or ".terrain?" in p
                                                                 for p in terrain) >= 4, terrain
    assert any("/tiles/WebMercatorQuad/" in p and "product=shaded" in p for p in seen), seen[-20:]
    # the heights Cesium reads from our terrain are the DEM's, within the finest level's stated error
    from terrashade.tiles import grid
    from terrashade.tiles.store import TileStore

    st = TileStore(app.state.service.store.location)
    for p in state["heights"]:
        gr, gc = grid.lonlat_to_global_pixel(12, np.array([p["lon"]]), np.array([p["lat"]]), 256)
        r, c = float(gr[0]), float(gc[0])
        lat_ = cesium.lattice(st, "sierra", 12, int(c // 256), int(r // 256))
        fr, fc = r % 256, c % 256  # (lattice points are pixel corners: bilinear between them)
        i, j = int(fr), int(fc)
        a, b = fr - i, fc - j
        want = (lat_[i, j] * (1 - a) * (1 - b) + lat_[i, j + 1] * (1 - a) * b + lat_[i + 1, j] * a * (1 - b)
                + lat_[i + 1, j + 1] * a * b)
        assert abs(p["h"] - want) <= cesium.max_error_m(12, int(r // 256), 256) + 1.0, (p, want)
