"""The web-map contract as real clients read it: TileJSON templates that fetch, the data's own bounds,
a raster-dem TileJSON, one TileJSON per product and a MapLibre style whose references hold."""

from __future__ import annotations

from urllib.parse import parse_qsl, urlsplit

import numpy as np
import pytest

from terrashade.service import facts
from terrashade.tiles import grid

BASE = "http://testserver"
TILE = {"z": 12, "x": 691, "y": 1587}
DATETIME = "2026-12-13T10:00+01:00"


def _fill(template: str, z: int = 12, x: int = 691, y: int = 1587) -> str:
    assert template.startswith(BASE + "/"), template
    return template[len(BASE):].replace("{z}", str(z)).replace("{x}", str(x)).replace("{y}", str(y))


def test_tilejson_template_keeps_a_utc_offset(client) -> None:
    tj = client.get("/layers/sierra/tilejson.json", params={"datetime": DATETIME, "sky": "cie:3"})
    assert tj.status_code == 200, tj.text
    url = _fill(tj.json()["tiles"][0])
    assert "%2B01:00" in url and dict(parse_qsl(urlsplit(url).query))["datetime"] == DATETIME
    via = client.get(url)
    assert via.status_code == 200, via.text
    direct = client.get("/layers/sierra/tiles/WebMercatorQuad/12/691/1587.png",
                        params={"datetime": DATETIME, "sky": "cie:3"})
    assert direct.status_code == 200 and via.headers["etag"] == direct.headers["etag"]
    assert via.content == direct.content


def _valid_box_by_decoding_everything(st, layer: str, z: int) -> tuple[float, float, float, float]:
    c0 = r0 = np.inf
    c1 = r1 = -np.inf
    for _, x, y in st.dem_tiles(layer, z):
        ok = np.isfinite(st.dem_heights(layer, z, x, y))
        rows, cols = np.flatnonzero(ok.any(1)), np.flatnonzero(ok.any(0))
        if rows.size:
            c0, c1 = min(c0, x * 256 + cols[0]), max(c1, x * 256 + cols[-1] + 1)
            r0, r1 = min(r0, y * 256 + rows[0]), max(r1, y * 256 + rows[-1] + 1)
    w, e = grid.col_longitude(z, np.array([c0, c1]))
    n, s = grid.row_latitude(z, np.array([r0, r1]))
    return (float(w), float(s), float(e), float(n))


def test_tilejson_bounds_are_the_data_and_zooms_are_stored(client) -> None:
    tj = client.get("/layers/sierra/tilejson.json").json()
    lay = client.get("/layers/sierra").json()
    assert (tj["minzoom"], tj["maxzoom"]) == (lay["minzoom"], lay["maxzoom"]) == (10, 12)
    st = client.app.state.service.store
    assert tj["bounds"] == pytest.approx(_valid_box_by_decoding_everything(st, "sierra", 12), abs=2e-6)
    w, s, e, n = tj["bounds"]
    assert lay["bounds"] == tj["bounds"]  # one convention (issue 28 D8): the data's, the tiles' beside it
    cw, cs, ce, cn = lay["tile_bounds"]  # the tile cover, the z10 tiles': wider on every side
    assert cw < w < e < ce and cs < s < n < cn
    assert client.get("/layers").json()["layers"][0]["bounds"] == tj["bounds"]
    asked = set(grid.tiles_in_bbox(w + 1e-9, s + 1e-9, e - 1e-9, n - 1e-9, 12))
    stored = set(st.dem_tiles("sierra", 12))
    assert stored <= asked and len(asked) < len(grid.tiles_in_bbox(cw, cs, ce, cn, 12)) == 64
    lon, lat, z = tj["center"]
    assert w < lon < e and s < lat < n and tj["minzoom"] <= z <= tj["maxzoom"] and isinstance(z, int)


def test_dem_tilejson_is_a_raster_dem_source(client) -> None:
    for enc in facts.MAP_DEM_ENCODINGS:
        r = client.get("/layers/sierra/dem/tilejson.json", params={"encoding": enc})
        assert r.status_code == 200, r.text
        tj = r.json()
        assert tj["tilejson"] == "3.0.0" and tj["encoding"] == enc and tj["tileSize"] == 256
        assert (tj["minzoom"], tj["maxzoom"]) == (10, 12) and tj["scheme"] == "xyz"
        assert tj["bounds"] == client.get("/layers/sierra/tilejson.json").json()["bounds"]
        via = client.get(_fill(tj["tiles"][0]))
        direct = client.get("/layers/sierra/dem/12/691/1587", params={"encoding": enc})
        assert via.status_code == 200 and via.headers["content-type"] == "image/png"
        assert via.content == direct.content and via.headers["etag"] == direct.headers["etag"]
    product = client.get("/layers/sierra/tilejson.json").json()["dem"]  # the product TileJSON's member stays
    assert product["encoding"] == "mapbox" and product["tiles"][0].endswith("{z}/{x}/{y}?encoding=mapbox")
    assert client.get(product["url"][len(BASE):]).json()["encoding"] == "mapbox"


@pytest.mark.parametrize("path,params,code,field", [
    ("/layers/sierra/dem/tilejson.json", {"encoding": "gray16"}, 422, "encoding"),
    ("/layers/nope/dem/tilejson.json", {}, 404, "nope"),
    ("/layers/sierra/dem/tilejson.json", {"Host": "evil.example"}, 400, "PUBLIC_URL"),
    ("/layers/sierra/tilejson.json", {"product": "vis", "format": "png"}, 422, "format"),
    ("/layers/sierra/tilejson.json", {"format": "gif"}, 422, "format"),
    ("/layers/sierra/tilejson.json", {"datetime": "2026-12-13T10:00 01:00"}, 422, "datetime"),
    ("/layers/sierra/style.json", {"datetime": "yesterday"}, 422, "datetime"),
    ("/layers/sierra/style.json", {"product": "vis"}, 422, "product"),
    ("/layers/sierra/style.json", {"product": "horizon"}, 422, "product"),
    ("/layers/sierra/style.json", {"Host": "evil.example"}, 400, "PUBLIC_URL"),
    ("/layers/nope/style.json", {}, 404, "nope"),
])
def test_web_map_errors(client, path, params, code, field) -> None:
    headers = {"Host": params["Host"]} if "Host" in params else {}
    r = client.get(path, params={k: v for k, v in params.items() if k != "Host"}, headers=headers)
    assert r.status_code == code and field in r.text, r.text
    assert r.headers["content-type"].startswith("application/json") and r.headers["cache-control"] == "no-store"


PAIRS = [(p, f) for p in facts.TILE_FORMATS for f in facts.TILEJSON_FORMATS]


@pytest.mark.parametrize("product,fmt", PAIRS)
def test_one_tilejson_per_product(client, product, fmt) -> None:
    r = client.get("/layers/sierra/tilejson.json", params={"product": product, "format": fmt})
    if fmt not in facts.TILE_FORMATS[product]:
        assert r.status_code == 422 and "format" in r.json()["detail"], r.text
        return
    assert r.status_code == 200, r.text
    tj = r.json()
    url = tj["tiles"][0]
    assert url.endswith(f"/{{z}}/{{x}}/{{y}}.{fmt}?product={product}") or (
        product == "horizon" and f"/{{z}}/{{x}}/{{y}}.{fmt}?product={product}&directions=" in url)  # (explicit)
    member = tj["terrashade"]
    assert {k: member[k] for k in ("product", "format", "light")} == {
        "product": product, "format": fmt, "light": f"{BASE}/layers/sierra/light"}
    packed = product in ("transfer", "horizon") and fmt in facts.PACKED_FORMATS
    assert ("layout" in member) == packed and ("client" in member) == packed


@pytest.mark.parametrize("product", ["transfer", "horizon"])
def test_client_products_have_a_png_tilejson(client, product) -> None:
    r = client.get("/layers/sierra/tilejson.json", params={"product": product, "format": "png", "directions": 32})
    assert r.status_code == 200 and r.json()["terrashade"]["product"] == product, r.text
    layout = r.json()["terrashade"]["layout"]
    assert layout["product"] == product and layout["tile_size"] == 256
    assert len(layout["channels"]) == (18 if product == "transfer" else 32)
    assert r.json()["tiles"][0].endswith("directions=32")


def test_maplibre_style(client) -> None:
    q = {"datetime": DATETIME, "sky": "cie:3"}
    r = client.get("/layers/sierra/style.json", params=q)
    assert r.status_code == 200, r.text
    style = r.json()
    assert style["version"] == 8 and isinstance(style["zoom"], float)
    src, layers = style["sources"], style["layers"]
    assert len({lay["id"] for lay in layers}) == len(layers) and layers[0]["type"] == "background"
    assert all(lay["source"] in src for lay in layers if lay["type"] != "background")
    assert [lay["type"] for lay in layers] == ["background", "raster"]  # no hillshade: the shading is ours
    assert style["terrain"] == {"source": "dem", "exaggeration": 1} and src["dem"]["type"] == "raster-dem"
    assert src["dem"]["encoding"] == "mapbox" and src["shaded"]["type"] == "raster"
    dem = client.get(src["dem"]["url"][len(BASE):]).json()
    assert dem["encoding"] == "mapbox" and dem["tileSize"] == src["dem"]["tileSize"] == 256
    shaded = client.get(src["shaded"]["url"][len(BASE):]).json()
    assert shaded["terrashade"]["product"] == "shaded" and shaded["terrashade"]["format"] == "png"
    tile_q = dict(parse_qsl(urlsplit(shaded["tiles"][0]).query))
    assert tile_q == {"product": "shaded", **q}  # this request's lighting, intact
    w, s, e, n = shaded["bounds"]
    assert w < style["center"][0] < e and s < style["center"][1] < n
    assert shaded["minzoom"] - 1 <= style["zoom"] <= shaded["maxzoom"] - 1  # 256-px tiles: one level up


def test_layer_links_the_web_map_documents(client) -> None:
    lay = client.get("/layers/sierra").json()
    for key in ("tilejson", "dem_tilejson", "style"):
        assert client.get(lay[key]).status_code == 200, key


def test_documents_link_through_the_public_url_with_the_token(tmp_path) -> None:
    from tests.service.conftest import make_client

    public = "https://tiles.example.com/ts"
    with make_client(tmp_path, read_token="r", public_url=public) as c:
        assert c.get("/layers/sierra/style.json").status_code == 401
        style = c.get("/layers/sierra/style.json", params={"access_token": "r", "sun_azimuth": 200,
                                                           "sun_elevation": 25}, headers={"Host": "evil.example"})
        assert style.status_code == 200, style.text
        docs = {name: c.get(src["url"].removeprefix(public)).json() for name, src in style.json()["sources"].items()}
        for name, doc in docs.items():
            template = doc["tiles"][0]
            assert template.startswith(f"{public}/layers/sierra/") and "access_token=r" in template, name
            r = c.get(template.removeprefix(public).replace("{z}/{x}/{y}", "12/691/1587"))
            assert r.status_code == 200 and r.headers["content-type"] == "image/png", (name, r.text)
        assert "sun_azimuth=200" in docs["shaded"]["tiles"][0]
        assert docs["shaded"]["terrashade"]["light"] == f"{public}/layers/sierra/light?access_token=r"
