"""Desktop GIS (issue 28 D7): WMTS 1.0.0 capabilities per layer, read by GDAL's WMTS driver (the one QGIS
uses), and MBTiles as the offline format GDAL reads (its PMTiles driver is vector-only)."""

from __future__ import annotations

import math
from xml.etree import ElementTree as ET

import httpx
import numpy as np
import pytest

from terrashade.service.jobs.wmts import NS, scale_denominator
from terrashade.tiles import grid
from tests.clirun import run
from tests.rasters import decode_rgb
from tests.service.conftest import running_server

CAPS = "/layers/sierra/wmts/1.0.0/WMTSCapabilities.xml"
W = "{http://www.opengis.net/wmts/1.0}"
OWS = "{http://www.opengis.net/ows/1.1}"


def _layers(xml: bytes) -> dict[str, ET.Element]:
    root = ET.fromstring(xml)
    assert root.tag == f"{W}Capabilities" and root.get("version") == "1.0.0"
    return {lay.find(f"{OWS}Identifier").text: lay for lay in root.iter(f"{W}Layer")}


def test_capabilities_name_every_picture_and_carry_the_query(client) -> None:
    r = client.get(CAPS, params={"datetime": "2026-12-13T10:00+01:00", "sky": "cie:12"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/xml"), r.text
    layers = _layers(r.content)
    assert set(layers) == {"sierra-shaded", "sierra-svf", "sierra-ao", "sierra-dem"}
    url = layers["sierra-shaded"].find(f"{W}ResourceURL").get("template")
    assert url.startswith("http://testserver/layers/sierra/tiles/WebMercatorQuad/{TileMatrix}/{TileCol}/{TileRow}.png?")
    assert "product=shaded" in url and "datetime=2026-12-13T10:00%2B01:00" in url and "sky=cie:12" in url
    dem = layers["sierra-dem"].find(f"{W}ResourceURL").get("template")
    assert dem.endswith("/layers/sierra/dem/{TileMatrix}/{TileCol}/{TileRow}?encoding=mapbox")
    # the bounds are the data's (as the TileJSON's), the limits the stored zooms' tiles that hold it
    tj = client.get("/layers/sierra/tilejson.json").json()
    box = layers["sierra-svf"].find(f"{OWS}WGS84BoundingBox")
    w, s = map(float, box.find(f"{OWS}LowerCorner").text.split())
    e, n = map(float, box.find(f"{OWS}UpperCorner").text.split())
    assert [w, s, e, n] == tj["bounds"]
    lim = {int(m.find(f"{W}TileMatrix").text): m for m in layers["sierra-ao"].iter(f"{W}TileMatrixLimits")}
    assert sorted(lim) == [10, 11, 12]
    stored = client.app.state.service.store.dem_tiles("sierra", 12)
    m = lim[12]
    rows = range(int(m.find(f"{W}MinTileRow").text), int(m.find(f"{W}MaxTileRow").text) + 1)
    cols = range(int(m.find(f"{W}MinTileCol").text), int(m.find(f"{W}MaxTileCol").text) + 1)
    assert all(y in rows and x in cols for _, x, y in stored) and len(rows) * len(cols) < 64
    # OGC 17-083r2 Annex D.1: GoogleMapsCompatible's scale denominators
    assert scale_denominator(0, 256) == pytest.approx(559082264.0287178, rel=1e-12)
    mats = ET.fromstring(r.content).find(f"{W}Contents/{W}TileMatrixSet")
    assert [t.find(f"{OWS}Identifier").text for t in mats.iter(f"{W}TileMatrix")] == [str(z) for z in range(13)]
    assert set(NS) >= {"", "ows"}


def test_capabilities_in_key_value_form(client) -> None:
    kvp = client.get("/layers/sierra/wmts", params={"SERVICE": "WMTS", "REQUEST": "GetCapabilities"})
    assert kvp.status_code == 200 and kvp.content == client.get(CAPS).content
    bad = client.get("/layers/sierra/wmts", params={"SERVICE": "WMTS", "REQUEST": "GetTile"})
    assert bad.status_code == 422 and "RESTful" in bad.json()["detail"]
    assert client.get("/layers/nowhere/wmts/1.0.0/WMTSCapabilities.xml").status_code == 404


def _tile_window(ds, z: int, x: int, y: int):  # noqa: ANN001, ANN202 - a rasterio dataset, a window
    from rasterio.windows import Window

    x0, _, _, y1 = grid.xy_bounds(z, x, y)
    col, row = ~ds.transform * (x0, y1)
    assert abs(col - round(col)) < 2e-3 and abs(row - round(row)) < 2e-3  # pixel-aligned: no resampling
    return Window(round(col), round(row), 256, 256)


def test_gdal_reads_the_capabilities(tmp_path) -> None:
    rasterio = pytest.importorskip("rasterio")
    with rasterio.Env() as env:
        if "WMTS" not in env.drivers():
            pytest.skip("this GDAL has no WMTS driver")
    with running_server(tmp_path) as (url, _), rasterio.Env(GDAL_HTTP_TIMEOUT="120"):
        caps = f"{url}{CAPS}"
        with rasterio.open(f"WMTS:{caps},layer=sierra-shaded") as ds:
            assert ds.crs.to_epsg() == 3857 and ds.count == 4 and ds.overviews(1)  # z12 and coarser
            assert math.isclose(ds.transform.a, 2 * grid.ORIGIN_SHIFT / (256 << 12), rel_tol=1e-9)
            got = ds.read(window=_tile_window(ds, 12, 691, 1588))
        want = decode_rgb(httpx.get(f"{url}/layers/sierra/tiles/WebMercatorQuad/12/691/1588.png", timeout=120).content)
        assert np.array_equal(got, want)  # the server's tile, pixel for pixel
        with rasterio.open(f"WMTS:{caps},layer=sierra-dem") as ds:
            rgb = ds.read(window=_tile_window(ds, 12, 691, 1588))[:3].astype(np.float64)
        h = -10000 + (rgb[0] * 65536 + rgb[1] * 256 + rgb[2]) * 0.1
        assert 800 < np.median(h) < 3400  # the Sierra's heights


def test_gdal_reads_an_mbtiles_export(capsys, tmp_path, client) -> None:
    """The offline format for desktop GIS: ``terrashade tiles --store … -o x.mbtiles`` opens in GDAL (and so
    in QGIS), georeferenced, with the served tile's pixels."""
    pytest.importorskip("rasterio")
    import rasterio.windows

    store = client.app.state.service.store
    out = tmp_path / "svf.mbtiles"
    code, _, err = run(capsys, "tiles", "--store", str(store.location), "--layer", "sierra", "--product", "svf",
                       "--zooms", "10", "--directions", "8", "--radius", "2000", "-q", "-o", str(out))
    assert code == 0, err
    with rasterio.open(out) as ds:  # (GDAL's extent is the metadata's bounds: the data's, on the tiles' pixels)
        assert ds.crs.to_epsg() == 3857
        win = _tile_window(ds, 10, 172, 396)
        c0, r0 = max(0, -win.col_off), max(0, -win.row_off)
        part = win.intersection(rasterio.windows.Window(0, 0, ds.width, ds.height))
        got = ds.read(window=part)
    served = client.get("/layers/sierra/tiles/WebMercatorQuad/10/172/396.png",
                        params={"product": "svf", "directions": 8, "radius_m": 2000})
    assert served.status_code == 200, served.text
    want = decode_rgb(served.content)[:, r0:r0 + part.height, c0:c0 + part.width]
    assert part.width > 100 and part.height > 100
    if want.shape[0] == 2:  # (grey and alpha: GDAL gives RGBA)
        want = want[[0, 0, 0, 1]]
    assert np.array_equal(got, want)  # the served tile's pixels
