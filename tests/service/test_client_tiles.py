"""Client products over HTTP: packed transfer and horizon tiles, the light endpoint, and the client's
relit picture (tiles.packed.relight_reference, which the browser test holds relight.js to) against
the server's shaded tile for the same light."""

from __future__ import annotations

import io

import numpy as np
import pytest

from terrashade.service.jobs.lighting import TileLight, tile_lighting
from terrashade.tiles import packed
from tests import tolerances as tol
from tests.rasters import decode_rgb
from tests.service.conftest import AUTH

T = "/layers/sierra/tiles/WebMercatorQuad/12/691/1588"


_rgb = decode_rgb


def test_packed_tiles_decode_to_their_layout(client) -> None:
    tj = client.get("/layers/sierra/tilejson.json", params={"product": "transfer", "format": "webp"}).json()
    lay = tj["terrashade"]["layout"]
    a = client.get(f"{T}.webp", params={"product": "transfer"})
    b = client.get(f"{T}.png", params={"product": "transfer"})
    assert a.headers["content-type"] == "image/webp" and b.headers["content-type"] == "image/png"
    ia, ib = _rgb(a.content), _rgb(b.content)
    assert ia.shape[0] >= 3 and ia.shape[1:] == (lay["height"], lay["width"])
    assert np.array_equal(ia[:3], ib[:3])  # both lossless
    ex = np.load(io.BytesIO(client.get(f"{T}.npy", params={"product": "transfer"}).content))
    got = packed.unpack(ia[:3], "transfer", 256)
    for i, c in enumerate(packed.transfer_channels()[:16]):
        assert np.nanmax(np.abs(got[i] - np.clip(ex[i], c.low, c.high))) <= c.scale / 2 + 1e-6, c.name


def test_horizon_tiles_are_the_exact_horizons_at_half_size(client) -> None:
    q = {"product": "horizon", "directions": 16}
    full = np.load(io.BytesIO(client.get(f"{T}.npy", params=q).content))
    assert full.shape == (16, 256, 256) and -10 < np.nanmedian(full) < 40
    img = _rgb(client.get(f"{T}.webp", params=q).content)[:3]
    got = packed.unpack(img, "horizon", 256, 16)
    step = packed.horizon_channels(16)[0].scale
    assert np.nanmax(np.abs(got - np.clip(packed.half(full), *packed.HORIZON_RANGE))) <= step / 2 + 1e-4


def test_blockers_do_not_change_horizon_tiles(client) -> None:
    q = {"product": "horizon", "directions": 8}
    before, transfer = client.get(f"{T}.webp", params=q), client.get(f"{T}.webp", params={"product": "transfer"})
    sphere = {"id": "hz", "kind": "sphere", "lon": -119.22, "lat": 37.40, "height_m": 3500, "radius_m": 400}
    r = client.put("/layers/sierra/blockers", headers=AUTH, json={"blockers": [sphere]})
    assert r.status_code == 200, r.text
    try:
        after = client.get(f"{T}.webp", params=q)
        assert after.headers["etag"] == before.headers["etag"] and after.content == before.content
        moved = client.get(f"{T}.webp", params={"product": "transfer"})  # (the sphere does reach the tile)
        assert moved.headers["etag"] != transfer.headers["etag"]
    finally:
        client.put("/layers/sierra/blockers", headers=AUTH, json={"blockers": []})


def test_the_light_is_the_shaded_tiles_light(client) -> None:
    q = {"datetime": "2026-12-13T10:00-08:00", "sky": "cie:12", "albedo": 0.4, "exposure": 0.5}
    r = client.get("/layers/sierra/light", params=q)
    assert r.status_code == 200 and r.headers["etag"].startswith('"light-'), r.text
    doc = r.json()
    place = (doc["place"]["lon"], doc["place"]["lat"], doc["place"]["altitude_m"])
    lighting, material = tile_lighting(TileLight(datetime=q["datetime"], sky="cie:12", albedo=0.4), place)
    res = lighting.resolved()
    assert np.allclose(doc["sh"], res.sh, atol=1e-8) and doc["albedo"] == 0.4 and doc["exposure"] == 0.5
    assert doc["sun"]["elevation_deg"] == pytest.approx(res.sun.elevation_deg)
    assert np.allclose(doc["sun"]["direction"], res.sun.direction) and doc["sun"]["mode"] == "directional"
    assert client.get("/layers/sierra/light", params=q, headers={"If-None-Match": r.headers["etag"]}).status_code == 304


def test_a_day_of_lights_in_local_solar_time(client) -> None:
    doc = client.get("/layers/sierra/light", params={"date": "2026-06-21", "step_minutes": 30}).json()
    lights = doc["lights"]
    assert len(lights) == 49 and lights[0]["solar_minutes"] == 0 and lights[-1]["solar_minutes"] == 1440
    assert doc["utc_offset_hours"] == pytest.approx(doc["place"]["lon"] / 15)
    top = max(lights, key=lambda li: li["sun"]["elevation_deg"])  # solar noon, within the equation of time
    assert abs(top["solar_minutes"] - 720) <= 30 and 150 < top["sun"]["azimuth_deg"] < 210
    assert 70 < top["sun"]["elevation_deg"] < 78  # 90 - 37.4 + 23.4 at the solstice
    assert lights[0]["sun"]["elevation_deg"] < -20 and lights[0]["sh"] == [[0.0] * 16] * 3  # night: no sky
    # the nominal sun irradiance day and night: the client switches the sun by the server's rule
    assert all(li["sun"]["irradiance"] == [1.0, 1.0, 1.0] and li["sun"]["mode"] == "directional" for li in lights)
    assert [li["sun"]["above_horizon"] for li in lights] == [
        li["sun"]["elevation_deg"] + li["sun"]["angular_radius_deg"] > 0 for li in lights]


@pytest.mark.parametrize("params,field", [({"date": "2026-12-13", "datetime": "2026-12-13T10:00Z"}, "either"),
                                          ({"date": "2026-13-40"}, "date"), ({"date": "x"}, "date"),
                                          ({"date": "0001-01-01"}, "years"),
                                          ({"step_minutes": 1, "date": "2026-12-13"}, "step_minutes")])
def test_bad_light_requests_are_422(client, params, field) -> None:
    r = client.get("/layers/sierra/light", params=params)
    assert r.status_code == 422 and field in r.text, r.text


@pytest.mark.parametrize("light", [{"sun_azimuth": 300, "sun_elevation": 40, "sky": "cie:12"},
                                   {"sun_azimuth": 357, "sun_elevation": 25, "sky": "uniform"}])  # (357: the wrap)
def test_relit_tiles_match_the_shaded_tile(client, light) -> None:
    """The bar of issue 15: mean |d| <= 1/255 and p99 <= 4/255 in 8-bit sRGB against the server."""
    d = 32
    tr = _rgb(client.get(f"{T}.webp", params={"product": "transfer"}).content)[:3]
    hz = _rgb(client.get(f"{T}.webp", params={"product": "horizon", "directions": d}).content)[:3]
    doc = client.get("/layers/sierra/light", params=light).json()
    shaded = _rgb(client.get(f"{T}.png", params=light).content)
    got = packed.relight_reference(tr, hz, doc, 256, d)
    ok = shaded[3] > 0
    assert np.array_equal(got[3] > 0, ok)
    err = np.abs(got[:3].astype(int) - shaded[:3].astype(int))[:, ok]
    p99 = np.percentile(err, 99)
    assert err.mean() <= tol.RELIT_MEAN and p99 <= tol.RELIT_P99, (err.mean(), p99)


def dem_heights(content: bytes) -> np.ndarray:
    """Heights of a Terrain-RGB (``mapbox``) DEM tile, as relight.js decodes them."""
    rgb = _rgb(content)[:3].astype(np.float64)
    return -10000.0 + (rgb[0] * 65536 + rgb[1] * 256 + rgb[2]) * 0.1


def shadow_sphere(get, z: int, x: int, y: int, above_m: float = 800.0, radius_m: float = 400.0) -> dict:  # noqa: ANN001
    """A sphere ``above_m`` over the middle of tile z/x/y (the issue's: 400 m, 800 m up); ``get(path,
    params=)`` asks the server (a test client's, or httpx on a base URL)."""
    from terrashade.tiles.grid import TileFrame

    h = dem_heights(get(f"/layers/sierra/dem/{z}/{x}/{y}", params={"encoding": "mapbox"}).content)
    lon, lat = TileFrame.for_tile(z, x, y).lonlat(np.array([128.0]), np.array([128.0]))
    return {"id": "sun-shadow", "kind": "sphere", "lon": float(lon[0]), "lat": float(lat[0]),
            "height_m": float(h[128, 128] + above_m), "radius_m": radius_m}


def test_the_spheres_document_is_versioned_and_etagged(client) -> None:
    empty = client.get("/layers/sierra/spheres")
    assert empty.status_code == 200 and empty.json()["spheres"] == [], empty.text
    sphere = shadow_sphere(client.get, 12, 691, 1588)
    assert client.put("/layers/sierra/blockers", headers=AUTH, json={"blockers": [sphere]}).status_code == 200
    try:
        r = client.get("/layers/sierra/spheres")
        doc = r.json()
        assert doc["count"] == 1 and doc["fields"] == ["lon", "lat", "height_m", "radius_m"], doc
        assert doc["spheres"] == [[sphere["lon"], sphere["lat"], sphere["height_m"], sphere["radius_m"]]]
        assert doc["version"] > empty.json()["version"] and r.headers["etag"] != empty.headers["etag"]
        assert "no-cache" in r.headers["cache-control"]  # (one URL, a changing set: always revalidated)
        again = client.get("/layers/sierra/spheres", headers={"If-None-Match": r.headers["etag"]})
        assert again.status_code == 304 and again.headers["etag"] == r.headers["etag"]
        tj = client.get("/layers/sierra/tilejson.json", params={"product": "transfer", "format": "webp"}).json()
        assert tj["terrashade"]["spheres"].endswith("/layers/sierra/spheres")
    finally:
        client.put("/layers/sierra/blockers", headers=AUTH, json={"blockers": []})
    assert client.get("/layers/nowhere/spheres").status_code == 404


@pytest.mark.parametrize("light", [{"sun_azimuth": 200, "sun_elevation": 35, "sky": "cie:12"},
                                   {"sun_azimuth": 100, "sun_elevation": 15, "sky": "uniform"}])
def test_relit_tiles_carry_the_spheres_sun_shadows(client, light) -> None:
    """Issue 28 D1: the client's picture with the spheres' sun shadows (DEM tile heights, the spheres
    document) equals the server's shaded tile with blockers: mean <= 1/255 and p99 <= 4/255 over the
    tile and within 8 px of the shadow; without them the shadow is missing (the test can fail)."""
    from scipy import ndimage

    z, x, y, d = 12, 691, 1588, 32
    sphere = shadow_sphere(client.get, z, x, y)
    if light["sun_elevation"] < 20:  # (a longer shadow, to the west: the sphere on the tile's east side)
        sphere = {**sphere, "lon": sphere["lon"] + 0.02}
    assert client.put("/layers/sierra/blockers", headers=AUTH, json={"blockers": [sphere]}).status_code == 200
    try:
        tile = f"/layers/sierra/tiles/WebMercatorQuad/{z}/{x}/{y}"
        tr = _rgb(client.get(f"{tile}.webp", params={"product": "transfer"}).content)[:3]
        hz = _rgb(client.get(f"{tile}.webp", params={"product": "horizon", "directions": d}).content)[:3]
        doc = client.get("/layers/sierra/light", params=light).json()
        shaded = _rgb(client.get(f"{tile}.png", params=light).content)
        clear = _rgb(client.get(f"{tile}.png", params={**light, "blockers": "false"}).content)
        heights = dem_heights(client.get(f"/layers/sierra/dem/{z}/{x}/{y}", params={"encoding": "mapbox"}).content)
        spheres = packed.tile_spheres(z, x, y, 256, client.get("/layers/sierra/spheres").json()["spheres"])
        got = packed.relight_reference(tr, hz, doc, 256, d, positions=packed.tile_positions(z, x, y, heights),
                                       spheres=spheres)
        bare = packed.relight_reference(tr, hz, doc, 256, d)
    finally:
        client.put("/layers/sierra/blockers", headers=AUTH, json={"blockers": []})
    ok = shaded[3] > 0
    dark = (clear[:3].astype(int) - shaded[:3].astype(int)).max(axis=0) > 20
    assert dark.sum() > 300, dark.sum()  # the server's sun shadow is in the tile
    near = ndimage.binary_dilation(dark, iterations=8) & ok
    for where in (ok, near) if light["sun_elevation"] >= 20 else (near,):  # (a low sun's terrain: D4, below)
        err = np.abs(got[:3].astype(int) - shaded[:3].astype(int))[:, where]
        assert err.mean() <= tol.RELIT_MEAN and np.percentile(err, 99) <= tol.RELIT_P99, (err.mean(),
                                                                                          np.percentile(err, 99))
    missed = np.abs(bare[:3].astype(int) - shaded[:3].astype(int))[:, near]
    assert np.percentile(missed, 99) > 4 * tol.RELIT_P99  # (the picture without them: the shadow is missing)
