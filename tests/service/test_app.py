"""The HTTP service through FastAPI's TestClient: tiles, caching, DEM and blocker APIs, bad input."""

from __future__ import annotations

import io
import threading
import time

import numpy as np
import OpenImageIO as oiio
import pytest

from terrashade.tiles import codecs
from tests.service.conftest import AUTH, make_client

T = "/layers/sierra/tiles/WebMercatorQuad/12/691/1587"


@pytest.fixture(autouse=True)
def _no_blockers_left(client):
    """Each test starts without blockers on the shared layer, whatever ran before (tests run in random order)."""
    assert client.put("/layers/sierra/blockers", json={"blockers": []}, headers=AUTH).status_code == 200
    yield


def _read(data: bytes, ext: str, tmp_path) -> tuple[np.ndarray, list[str]]:
    p = tmp_path / f"t.{ext}"
    p.write_bytes(data)
    i = oiio.ImageInput.open(str(p))
    a = i.read_image("float")
    names = list(i.spec().channelnames)
    i.close()
    return a, names


def test_operations(client) -> None:
    h = client.get("/healthz").json()
    from terrashade.compute.runtime import backend

    want = backend.select().name  # the backend this machine selects, not any of the two
    assert h["status"] == "ok" and h["store"]["reachable"] and h["backend"] == want
    assert client.get("/readyz").json()["ready"]
    spec = client.get("/openapi.json").json()
    p = spec["paths"]["/layers/{layer}/tiles/{tileMatrixSetId}/{z}/{x}/{y}.{fmt}"]["get"]["parameters"]
    assert all(q.get("description") for q in p), [q["name"] for q in p if not q.get("description")]
    assert client.get("/docs").status_code == 200
    assert client.get("/tileMatrixSets/WebMercatorQuad").json()["id"] == "WebMercatorQuad"
    assert client.get("/sh/convention").json()["channels"][0] == "sh00_l0_m0"


def test_layers(client) -> None:
    doc = client.get("/layers").json()  # (other tests add layers to this client's store: find it by name)
    lay = next(x for x in doc["layers"] if x["name"] == "sierra")
    assert lay["name"] == "sierra" and lay["tiles"] == 42 and (lay["minzoom"], lay["maxzoom"]) == (10, 12)
    assert client.get("/layers/sierra").json()["tile_size"] == 256
    assert client.get("/layers/nope").status_code == 404


def test_shaded_tile_etag_and_304(client) -> None:
    r = client.get(f"{T}.png", params={"datetime": "2026-12-13T18:00Z"})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert r.content[:4] == b"\x89PNG" and r.headers["cache-control"]
    etag = r.headers["etag"]
    r2 = client.get(f"{T}.png", params={"datetime": "2026-12-13T18:00Z"}, headers={"If-None-Match": etag})
    assert r2.status_code == 304 and r2.headers["etag"] == etag and not r2.content
    r3 = client.get(f"{T}.png", params={"datetime": "2026-12-13T20:00Z"}, headers={"If-None-Match": etag})
    assert r3.status_code == 200 and r3.headers["etag"] != etag
    m = client.get("/metrics").text
    assert 'terrashade_tile_cache_total{outcome="not_modified"}' in m and "terrashade_request_seconds" in m


def test_products_and_formats(client, tmp_path) -> None:
    a, names = _read(client.get(f"{T}.exr", params={"product": "transfer"}).content, "exr", tmp_path)
    assert a.shape == (256, 256, 16) and names[0] == "sh00_l0_m0"
    svf, _ = _read(client.get(f"{T}.png", params={"product": "svf"}).content, "png", tmp_path)
    assert 0.5 < float(np.median(svf[..., 0])) <= 1.0
    npy = np.load(io.BytesIO(client.get(f"{T}.npy", params={"product": "vis"}).content))
    assert npy.shape == (16, 256, 256)
    assert client.get(f"{T}.webp", params={"sun_azimuth": 90, "sun_elevation": 20}).headers["content-type"] == \
        "image/webp"
    jpg = client.get(f"{T}.jpg", params={"sun_azimuth": 90, "sun_elevation": 20})
    assert jpg.headers["content-type"] == "image/jpeg" and jpg.content[:2] == b"\xff\xd8"
    rgb, _ = _read(jpg.content, "jpg", tmp_path)
    png, _ = _read(client.get(f"{T}.png", params={"sun_azimuth": 90, "sun_elevation": 20}).content, "png", tmp_path)
    assert rgb.shape == (256, 256, 3) and np.mean(np.abs(rgb - png[..., :3])) < 0.02


@pytest.mark.parametrize("path,params,code,field", [
    ("/layers/nope/tiles/WebMercatorQuad/12/691/1587.png", {}, 404, "nope"),
    ("/layers/sierra/tiles/WorldCRS84Quad/12/691/1587.png", {}, 404, "WebMercatorQuad"),
    ("/layers/sierra/tiles/WebMercatorQuad/12/5000/1587.png", {}, 404, "outside"),
    ("/layers/sierra/tiles/WebMercatorQuad/12/100/100.png", {}, 404, "no DEM tile"),
    (f"{T}.png", {"product": "hillshade"}, 422, "product"),
    (f"{T}.png", {"sun_elevation": 95}, 422, "sun_elevation"),
    (f"{T}.png", {"datetime": "yesterday"}, 422, "datetime"),
    (f"{T}.png", {"datetime": "2026-12-13T18:00Z", "sun_azimuth": 3}, 422, "either"),
    (f"{T}.jpg", {"product": "transfer"}, 422, "format"),
    (f"{T}.jpg", {"product": "svf"}, 422, "lossy"),
    (f"{T}.gif", {}, 422, "fmt"),
    (f"{T}.png", {"tilesize": 512}, 422, "tilesize"),
    (f"{T}.png", {"sky": "hosek"}, 422, "sky"),
    (f"{T}.png", {"albedo": "x"}, 422, "albedo"),
])
def test_tile_errors(client, path, params, code, field) -> None:
    r = client.get(path, params=params)
    assert r.status_code == code and field in r.text, r.text
    assert r.headers["content-type"].startswith("application/json")


def _terrarium(v: float) -> bytes:
    return codecs.encode(np.full((256, 256), v, np.float32) + np.arange(256, dtype=np.float32)[None], "terrarium")


def test_dem_put_get_and_auth(client) -> None:
    url = "/layers/newdem/dem/11/345/793"
    body = _terrarium(500.0)
    assert client.put(url, params={"encoding": "terrarium"}, content=body).status_code == 401
    assert client.put(url, params={"encoding": "terrarium"}, content=body,
                      headers={"Authorization": "Bearer nope"}).status_code == 403
    r = client.put(url, params={"encoding": "terrarium"}, content=body, headers=AUTH)
    assert r.status_code == 201, r.text
    v1 = r.json()["version"]
    r = client.put(url, params={"encoding": "terrarium"}, content=_terrarium(600.0), headers=AUTH)
    assert r.status_code == 200 and r.json()["version"] > v1
    g = client.get(url, params={"encoding": "mapbox"})
    assert g.headers["content-type"] == "image/png"
    got = codecs.decode(g.content, "mapbox")
    assert np.max(np.abs(got - (600.0 + np.arange(256)[None]))) <= 0.05 + 1e-3
    assert client.get(url, params={"encoding": "mapbox"}, headers={"If-None-Match": g.headers["etag"]}).status_code \
        == 304
    assert client.get("/layers/newdem").json()["tiles"] == 1


@pytest.mark.parametrize("encoding", ["mapbox", "terrarium", "gray16"])
def test_edge_dem_tiles_have_no_walls(client, encoding) -> None:
    """A tile at the raster's edge (some no data): complete and opaque in the client encodings, no
    height below the valid minimum (MapLibre read transparent Terrain-RGB as −10 000 m), gray16 200."""
    url = "/layers/sierra/dem/12/690/1590"
    h = codecs.decode(client.get(url, params={"encoding": "float"}).content, "float32", allow_nodata=True)
    ok = np.isfinite(h)
    assert 0.05 < ok.mean() < 0.95
    r = client.get(url, params={"encoding": encoding})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png", r.text
    from terrashade.service.jobs import code_version

    assert code_version().rsplit("+", 1)[-1] in r.headers["etag"]  # tiles cached before the fill revalidate
    got = codecs.decode(r.content, encoding)  # strict: no transparent pixel
    e = codecs.resolve(encoding)
    assert got.min() >= h[ok].min() - e.step and got.max() <= h[ok].max() + e.step
    assert np.max(np.abs(got[ok] - codecs.quantize(h, e)[ok])) < 1e-3


@pytest.mark.parametrize("body,encoding,code,msg", [
    (b"not an image", "terrarium", 400, "corrupt"),
    (codecs.encode(np.zeros((256, 256)), "mapbox")[:300], "mapbox", 400, "truncated"),
    (codecs.encode(np.zeros((512, 512)), "mapbox"), "mapbox", 422, "512-pixel"),
    (codecs.encode(np.zeros((256, 256)), "float32"), "mapbox", 422, "PNG"),
])
def test_bad_dem_uploads_change_nothing(client, body, encoding, code, msg) -> None:
    before = client.get("/layers/sierra").json()["version"]
    r = client.put("/layers/sierra/dem/12/691/1587", params={"encoding": encoding}, content=body, headers=AUTH)
    assert r.status_code == code and msg in r.text, r.text
    assert client.get("/layers/sierra").json()["version"] == before


def test_out_of_range_heights_and_grid(client) -> None:
    h = np.zeros((256, 256), np.float32)
    h[0, 0] = np.nan
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "n.tif"
        spec = oiio.ImageSpec(256, 256, 1, "float")
        o = oiio.ImageOutput.create(str(p))
        o.open(str(p), spec)
        o.write_image(h[..., None])
        o.close()
        nan_tif = p.read_bytes()
    r = client.put("/layers/sierra/dem/12/0/0", params={"encoding": "float"}, content=nan_tif, headers=AUTH)
    assert r.status_code == 422 and "NaN" in r.text
    r = client.put("/layers/sierra/dem/3/9/0", params={"encoding": "terrarium"}, content=_terrarium(1.0),
                   headers=AUTH)
    assert r.status_code == 404 and "outside" in r.text


def test_upload_limit(tmp_path) -> None:
    with make_client(tmp_path, max_upload_mb=0.05, demo=False) as c:
        r = c.put("/layers/a/dem/5/1/1", params={"encoding": "float"}, content=b"\0" * 100_000, headers=AUTH)
        assert r.status_code == 413 and "limit" in r.json()["detail"]
        assert c.get("/layers").json()["layers"] == []


def test_blockers_crud_and_versions(client) -> None:
    base = "/layers/sierra/blockers"
    r = client.post(base, json={"blockers": [{"id": "b1", "lon": -119.2, "lat": 37.45, "height_m": 3000,
                                              "radius_m": 50}]}, headers=AUTH)
    assert r.status_code == 201, r.text
    v1 = r.json()["version"]
    assert client.get(base).json()["blockers"][0]["id"] == "b1"
    r = client.post(base, json={"blockers": [{"id": "b1", "lon": 0, "lat": 0, "height_m": 0, "radius_m": 1}]},
                    headers=AUTH)
    assert r.status_code == 422 and "exist" in r.text
    r = client.patch(f"{base}/b1", json={"translate_m": [100, 0, 0]}, headers=AUTH)
    assert r.status_code == 200 and r.json()["version"] > v1
    b = client.get(base).json()["blockers"][0]
    assert b["lon"] > -119.2 and abs(b["lon"] + 119.2 - 100 / (111_320 * np.cos(np.radians(37.45)))) < 1e-4
    r = client.post(f"{base}:batch", json={"ops": [
        {"op": "upsert", "blocker": {"id": "b2", "lon": -119.21, "lat": 37.45, "height_m": 3000, "radius_m": 30}},
        {"op": "patch", "id": "b1", "edit": {"radius_m": 60}},
        {"op": "delete", "id": "b2"}]}, headers=AUTH)
    assert r.status_code == 200 and r.json()["count"] == 1 and r.json()["ops"] == 3
    assert client.patch(f"{base}/nope", json={"radius_m": 3}, headers=AUTH).status_code == 404
    assert client.patch(f"{base}/b1", json={"radius_m": -3}, headers=AUTH).status_code == 422
    assert client.patch(f"{base}/b1", json={"colour": "red"}, headers=AUTH).status_code == 422
    assert client.delete(f"{base}/b1").status_code == 401
    r = client.delete(f"{base}/b1", headers=AUTH)
    assert r.status_code == 200 and r.json()["count"] == 0
    r = client.put(base, json={"blockers": []}, headers=AUTH)
    assert r.status_code == 200 and r.json()["count"] == 0


def test_blockers_shade_tiles_and_invalidate(client) -> None:
    base = "/layers/sierra/blockers"
    params = {"product": "vis"}
    clear = np.load(io.BytesIO(client.get(f"{T}.npy", params=params).content))
    from terrashade.tiles import grid

    f = grid.TileFrame.for_tile(12, 691, 1587)
    lon, lat = f.lonlat(np.array([128.0]), np.array([128.0]))
    h = float(np.nanmax(clear[0])) * 0 + 3000.0
    r = client.put(base, json={"blockers": [{"id": "plane", "lon": float(lon[0]), "lat": float(lat[0]),
                                             "height_m": h, "radius_m": 400}]}, headers=AUTH)
    assert r.status_code == 200 and r.json()["stale_tiles"] >= 1
    shadowed = np.load(io.BytesIO(client.get(f"{T}.npy", params=params).content))
    assert np.nanmax(np.abs(shadowed - clear)) > 0.05
    off = np.load(io.BytesIO(client.get(f"{T}.npy", params={**params, "blockers": "false"}).content))
    assert np.array_equal(off, clear)
    con = client.app.state.service.store._conn()
    hf = con.execute("SELECT params_hash, created FROM hf_logsh WHERE z = 12 AND x = 691 AND y = 1587").fetchall()
    assert hf
    client.patch(f"{base}/plane", json={"translate_m": [200, 0, 0]}, headers=AUTH)
    moved = np.load(io.BytesIO(client.get(f"{T}.npy", params=params).content))
    assert np.nanmax(np.abs(moved - shadowed)) > 1e-3
    # the HF log-SH came from the cache: the row was not rewritten
    assert con.execute("SELECT params_hash, created FROM hf_logsh WHERE z = 12 AND x = 691 AND y = 1587").fetchall() \
        == hf
    client.put(base, json={"blockers": []}, headers=AUTH)


def test_mesh_upload(client) -> None:
    import trimesh

    box = trimesh.creation.box(extents=(40.0, 10.0, 8.0))
    stl = box.export(file_type="stl")
    r = client.post("/layers/sierra/blockers", params={"mesh_format": "stl", "sphere_count": 8, "lon": -119.2,
                                                       "lat": 37.45, "height_m": 3100, "id": "plane-mesh"},
                    content=stl, headers=AUTH)
    assert r.status_code == 201, r.text
    b = [x for x in client.get("/layers/sierra/blockers").json()["blockers"] if x["id"] == "plane-mesh"][0]
    assert b["kind"] == "mesh" and len(b["spheres"]) == 8
    r = client.patch("/layers/sierra/blockers/plane-mesh", json={"sphere_updates": [{"index": 0, "radius": 3.0}],
                                                                 "orientation": [0.7071, 0, 0, 0.7071]}, headers=AUTH)
    assert r.status_code == 200, r.text
    bad = client.post("/layers/sierra/blockers", params={"mesh_format": "stl", "lon": 0, "lat": 0, "height_m": 0},
                      content=b"garbage", headers=AUTH)
    assert bad.status_code == 422
    client.delete("/layers/sierra/blockers/plane-mesh", headers=AUTH)


def test_tilejson_and_points(client) -> None:
    tj = client.get("/layers/sierra/tilejson.json", params={"product": "svf"}).json()
    assert tj["tilejson"] == "3.0.0" and tj["tiles"][0].endswith("{z}/{x}/{y}.png?product=svf")
    assert tj["maxzoom"] == 12 and tj["dem"]["encoding"] == "mapbox"
    r = client.post("/layers/sierra/points", json={"points": [
        {"lon": -119.25, "lat": 37.44, "height_m": 4000, "normal": [0, 0, 1]},
        {"lon": -119.25, "lat": 37.44, "height_m": 2000, "normal": [0, 0, 1]}]})
    assert r.status_code == 200, r.text
    p = r.json()["points"]
    assert len(p) == 2 and len(p[0]["vis"]) == 16 and p[0]["ao"] >= p[1]["ao"]
    far = client.post("/layers/sierra/points", json={"points": [
        {"lon": -119.4, "lat": 37.3, "height_m": 4000}, {"lon": -119.0, "lat": 37.6, "height_m": 4000}]})
    assert far.status_code == 422 and "tiles" in far.text


def test_geotiff_ingest_job(client, tmp_path) -> None:
    from tests.rasters import write_tif
    from tests.terrain import fractal

    p = write_tif(tmp_path / "d.tif", fractal(np.random.default_rng(1), 128).astype(np.float32), res=60.0)
    r = client.post("/layers/uploaded/dem", params={"zooms": "9-10"}, content=p.read_bytes(), headers=AUTH)
    assert r.status_code == 202
    job = r.json()["id"]
    for _ in range(600):
        j = client.get(f"/jobs/{job}").json()
        if j["state"] in ("done", "failed"):
            break
        time.sleep(0.1)
    assert j["state"] == "done", j
    assert client.get("/layers/uploaded").json()["tiles"] == j["result"]["tiles"] > 0
    bad = client.post("/layers/uploaded2/dem", content=b"II*\0garbage", headers=AUTH)  # refused before any job
    assert bad.status_code == 422 and "cannot read" in bad.json()["detail"], bad.text
    assert "/tmp" not in bad.json()["detail"] and "vsimem" not in bad.json()["detail"]
    assert client.get("/layers/uploaded2").status_code == 404


def test_concurrent_writers_to_one_tile_lose_nothing(client) -> None:
    url = "/layers/race/dem/11/345/793"
    out: list = []

    def put(i: int) -> None:
        r = client.put(url, params={"encoding": "terrarium"}, content=_terrarium(100.0 + i), headers=AUTH)
        out.append((i, r.status_code, r.json().get("version")))

    threads = [threading.Thread(target=put, args=(i,)) for i in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(code in (200, 201) for _, code, _ in out) and len(out) == 12
    st = client.app.state.service.store
    for i, _, v in out:
        t = st.get_dem("race", 11, 345, 793, version=v)
        assert t is not None and float(t.heights()[0, 0]) == 100.0 + i


def test_read_token(tmp_path) -> None:
    with make_client(tmp_path, read_token="r", demo=False) as c:
        assert c.get("/layers").status_code == 401
        assert c.get("/layers", headers={"Authorization": "Bearer r"}).status_code == 200
        assert c.get("/healthz").status_code == 200


def test_every_body_has_the_upload_limit(tmp_path) -> None:
    with make_client(tmp_path, max_upload_mb=0.01, demo=False) as c:
        big = {"blockers": [{"lon": 0.0, "lat": 0.0, "height_m": 0.0, "radius_m": 1.0}] * 400}
        r = c.put("/layers/a/blockers", json=big, headers=AUTH)
        assert r.status_code == 413 and "limit" in r.json()["detail"]

        def chunks():
            for _ in range(20):
                yield b"x" * 1000

        r = c.post("/layers/a/blockers", content=chunks(), headers=AUTH)  # streamed, no length
        assert r.status_code == 413


def test_views_of_a_layer(client, tmp_path) -> None:
    """Issue 17: GET /layers/{layer}/views.{fmt}: a frame from a camera over the layer, ETag and 304,
    a sphere blocker drawn and shadowing, bad cameras refused before any work."""
    from terrashade.tiles.images import read_oiio

    cam = {"lon": -119.27, "lat": 37.43, "height_m": 3600, "look_lon": -119.25, "look_lat": 37.44,
           "look_height_m": 3000, "width": 96, "height": 64, "range_m": 3000, "directions": 8}
    client.put("/layers/sierra/blockers", json={"blockers": [
        {"id": "ball", "lon": -119.25, "lat": 37.44, "height_m": 3300, "radius_m": 120}]}, headers=AUTH)
    r = client.get("/layers/sierra/views.png", params=cam)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png" and r.headers["etag"]
    png = tmp_path / "view.png"
    png.write_bytes(r.content)
    pixels, _, _ = read_oiio(png)
    assert pixels.shape[-2:] == (64, 96) or pixels.shape[:2] == (64, 96)
    with_ball = client.get("/layers/sierra/views.png", params={**cam, "blockers": "false"})
    assert with_ball.headers["etag"] != r.headers["etag"] and with_ball.content != r.content
    again = client.get("/layers/sierra/views.png", params=cam, headers={"If-None-Match": r.headers["etag"]})
    assert again.status_code == 304 and again.headers["etag"] == r.headers["etag"]
    exr = client.get("/layers/sierra/views.exr", params=cam)
    assert exr.status_code == 200 and exr.content[:4] == b"\x76\x2f\x31\x01"
    no_look_lat = {k: v for k, v in cam.items() if k != "look_lat"}
    for bad in ({**cam, "width": 5000}, {**cam, "pitch_deg": 120}, no_look_lat, {**cam, "width": 4096, "height": 4096}):
        b = client.get("/layers/sierra/views.png", params=bad)
        assert b.status_code == 422 and "detail" in b.json(), (bad, b.text)
    assert client.get("/layers/nowhere/views.png", params=cam).status_code == 404
    client.put("/layers/sierra/blockers", json={"blockers": []}, headers=AUTH)


def test_bodies_that_are_not_utf8_get_a_422(client) -> None:
    """A JSON body of invalid UTF-8 is a 422 with a detail (it was a 500: the error echoed the raw bytes)."""
    for path in ("/layers/sierra/blockers", "/layers/sierra/points"):
        r = client.post(path, content=b'\xff\xfe{"blockers": ["\xc3"]}',
                        headers={**AUTH, "content-type": "application/json"})
        assert r.status_code == 422 and r.json()["detail"], (path, r.text)
