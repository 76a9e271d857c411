"""Issue 13's regressions: the service reads only what it declares, bounds every request's cost,
never serves a stale or path-dependent tile, and every response path carries the same headers.
Each test failed on the code before the fix (commit 394100f); HTTP-path bugs are tested on a real
uvicorn on loopback."""

from __future__ import annotations

import asyncio
import io
import json
import math
import threading
import time

import httpx
import numpy as np
import pytest

from terrashade.service.errors import Abandoned, QueueFull
from terrashade.service.http.pool import ComputePool
from terrashade.service.jobs import shadows
from terrashade.service.jobs.blocker_sets import scene_spheres as bs_scene_spheres
from terrashade.tiles import grid
from tests.service.conftest import AUTH, TOKEN, make_client, running_server

ORIGIN = {"Origin": "https://map.example"}
TILE = (12, 691, 1587)
URL = "/layers/sierra/tiles/WebMercatorQuad/{}/{}/{}.png"


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("trust")) as (url, app):
        yield url, app


def _tile_url(base: str, t=TILE) -> str:
    return base + URL.format(*t)


# --- 1. read only the formats we declare -------------------------------------------------

VRT = b"""<VRTDataset rasterXSize="64" rasterYSize="64"><SRS>EPSG:3857</SRS>
<GeoTransform>0, 100, 0, 0, 0, -100</GeoTransform><VRTRasterBand dataType="Byte" band="1">
<SimpleSource><SourceFilename relativeToVRT="0">/etc/passwd</SourceFilename><SourceBand>1</SourceBand>
</SimpleSource></VRTRasterBand></VRTDataset>"""


def test_a_vrt_upload_is_refused_and_reads_nothing(srv) -> None:
    base, _ = srv
    r = httpx.post(f"{base}/layers/leak/dem", content=VRT, headers=AUTH, params={"zooms": "3"})
    assert r.status_code == 422 and "GeoTIFF" in r.json()["detail"], r.text
    assert httpx.get(f"{base}/layers/leak").status_code == 404


def test_a_tiff_that_is_not_a_geotiff_reads_no_sibling(tmp_path) -> None:
    """A TIFF without georeference is refused even when a world file would sit beside it: the upload
    is read from memory with sibling files off."""
    import rasterio

    from terrashade.tiles.errors import UnsupportedDEM
    from terrashade.tiles.ingest import open_upload

    p = tmp_path / "plain.tif"
    with rasterio.open(p, "w", driver="GTiff", width=8, height=8, count=1, dtype="float32") as ds:
        ds.write(np.ones((1, 8, 8), np.float32))
    (tmp_path / "plain.tfw").write_text("30\n0\n0\n-30\n400000\n4000000\n")
    with pytest.raises(UnsupportedDEM, match="georeference"), open_upload(p.read_bytes()):
        pass


def _gltf(uri: str) -> bytes:
    return json.dumps({"asset": {"version": "2.0"}, "buffers": [{"uri": uri, "byteLength": 36}],
                       "bufferViews": [{"buffer": 0, "byteLength": 36}],
                       "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"}],
                       "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}]}).encode()


@pytest.mark.parametrize("fmt, body, msg", [
    ("gltf", _gltf("../../../../etc/passwd"), "refer to other files"),
    ("gltf", _gltf("http://127.0.0.1:9/x.bin"), "refer to other files"),
    ("obj", b"mtllib /etc/passwd\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "mtllib"),
    ("stl", b"ply\nformat ascii 1.0\n", "not an STL"),
    ("glb", b"not a glb at all", "not a GLB"),
])
def test_mesh_uploads_are_their_declared_format_and_refer_to_nothing(srv, fmt, body, msg) -> None:
    base, _ = srv
    r = httpx.post(f"{base}/layers/sierra/blockers", content=body, headers=AUTH,
                   params={"mesh_format": fmt, "lon": -119.0, "lat": 37.0, "height_m": 3000})
    assert r.status_code == 422 and msg in r.json()["detail"], r.text


def test_trimesh_is_new_enough() -> None:
    from importlib.metadata import version

    assert int(version("trimesh").split(".")[0]) >= 5  # older ones resolved ../ paths in glTF


def test_scene_mesh_paths_stay_in_the_scene_folder(tmp_path) -> None:
    from terrashade.tiles.scene import UnsupportedScene, load_scene_full

    inner = tmp_path / "scene"
    inner.mkdir()
    (inner / "s.json").write_text(json.dumps({"meshes": [{"path": "../outside.stl", "position": [0, 0, 0]}]}))

    class Dem:
        crs = None
        shape = (4, 4)

    with pytest.raises(UnsupportedScene, match="leaves the scene's folder"):
        load_scene_full(inner / "s.json", Dem())


def test_envmaps_are_hdr_or_exr_by_content(tmp_path) -> None:
    from terrashade.tiles.images import ImageError, read_envmap

    p = tmp_path / "sky.hdr"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))  # a PNG named .hdr
    with pytest.raises(ImageError, match="Radiance"):
        read_envmap(p)


# --- 2. bound every request's cost ---------------------------------------------------------

def _attack_stl() -> bytes:
    """8 KB: 40 overlapping closed tetrahedra, every face spanning the mesh (a 4^7 fill each)."""
    import trimesh

    rng = np.random.default_rng(0)
    parts = []
    for _ in range(40):
        t = trimesh.Trimesh(rng.uniform(-100, 100, (4, 3)), [[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
        t.fix_normals()
        parts.append(t)
    buf = io.BytesIO()
    trimesh.util.concatenate(parts).export(buf, file_type="stl")
    return buf.getvalue()


def test_a_tiny_mesh_with_a_huge_fill_is_refused_before_the_fill(srv) -> None:
    base, _ = srv
    body = _attack_stl()
    assert len(body) < 10_000
    t0 = time.perf_counter()
    r = httpx.post(f"{base}/layers/sierra/blockers", content=body, headers=AUTH, timeout=60,
                   params={"mesh_format": "stl", "lon": -119.0, "lat": 37.0, "height_m": 3000})
    assert r.status_code == 413 and "budget" in r.json()["detail"], r.text
    assert time.perf_counter() - t0 < 5.0


def _world_tif() -> bytes:
    from rasterio.io import MemoryFile
    from rasterio.transform import from_bounds

    with MemoryFile() as mem:
        with mem.open(driver="GTiff", width=2, height=2, count=1, dtype="float32", crs="EPSG:4326",
                      transform=from_bounds(-180, -85, 180, 85, 2, 2)) as ds:
            ds.write(np.full((1, 2, 2), 100.0, np.float32))
        return mem.read()


def test_an_ingest_past_the_tile_budget_is_refused_before_it_starts(srv) -> None:
    base, _ = srv
    body = _world_tif()
    t0 = time.perf_counter()
    r = httpx.post(f"{base}/layers/world/dem", content=body, headers=AUTH, params={"zooms": "5-6"}, timeout=30)
    assert r.status_code == 413 and "5120 tiles" in r.json()["detail"], r.text
    assert time.perf_counter() - t0 < 2.0
    assert httpx.get(f"{base}/layers/world").status_code == 404


def test_points_have_a_work_cap_and_warn_under_the_terrain(srv) -> None:
    base, app = srv
    pts = [{"lon": -119.0, "lat": 37.0, "height_m": 0.0}] * 20_000
    r = httpx.post(f"{base}/layers/sierra/points", json={"points": pts, "directions": 64}, timeout=30)
    assert r.status_code == 413 and "points x" in r.json()["detail"]
    st = app.state.service.store
    f = grid.TileFrame.for_tile(*TILE)
    lon, lat = f.lonlat(np.array([128.0]), np.array([128.0]))
    h = float(st.dem_heights("sierra", *TILE)[128, 128])
    doc = {"points": [{"lon": float(lon[0]), "lat": float(lat[0]), "height_m": h - 389.0},
                      {"lon": float(lon[0]), "lat": float(lat[0]), "height_m": h + 2.0}], "blockers": False}
    got = httpx.post(f"{base}/layers/sierra/points", json=doc, timeout=120).json()
    assert got["warnings"] and "under the terrain" in got["warnings"][0]
    assert got["points"][0]["below_terrain_m"] == pytest.approx(389.0, abs=5.0)
    assert "below_terrain_m" not in got["points"][1]


def test_points_go_through_the_bounded_pool(srv) -> None:
    base, app = srv
    pool = app.state.service.pool
    pool.pending = pool.limit  # as if the queue were full
    try:
        r = httpx.post(f"{base}/layers/sierra/points", json={"points": [{"lon": -119.0, "lat": 37.0,
                                                                          "height_m": 3000.0}]}, timeout=30)
    finally:
        pool.pending = 0
    assert r.status_code == 503 and r.headers["retry-after"]


def test_mesh_blockers_have_the_sphere_radius_cap(srv) -> None:
    base, _ = srv
    b = {"kind": "mesh", "lon": -119.0, "lat": 37.0, "height_m": 3000.0, "scale": 1000.0,
         "spheres": [[0, 0, 0, 100000.0]]}
    r = httpx.post(f"{base}/layers/sierra/blockers", json={"blockers": [b]}, headers=AUTH)
    assert r.status_code == 422 and "radius" in r.text, r.text
    b["spheres"] = [[1e5, 0, 0, 1.0]]
    r = httpx.post(f"{base}/layers/sierra/blockers", json={"blockers": [b]}, headers=AUTH)
    assert r.status_code == 422 and "reach" in r.text, r.text


def test_queued_work_of_a_gone_client_is_dropped_and_waits_are_bounded() -> None:
    ran, gate = [], threading.Event()

    def job(tag):
        def fn():
            ran.append(tag)
            gate.wait(5)
            return tag
        return fn

    async def gone():
        return True

    async def main():
        pool = ComputePool(threads=1, limit=8, max_wait_s=30.0)
        busy = asyncio.create_task(pool.run("busy", job("busy")))
        await asyncio.sleep(0.1)
        t0 = time.perf_counter()
        with pytest.raises(Abandoned):
            await pool.run("left", job("left"), gone=gone, poll_s=0.05)
        quick = time.perf_counter() - t0
        pool.mean_s = 100.0  # jobs that long: a new one would wait past the bound
        with pytest.raises(QueueFull):
            await pool.run("late", job("late"))
        gate.set()
        await busy
        await asyncio.sleep(0.2)
        pool.close()
        return quick, pool.dropped

    quick, dropped = asyncio.run(main())
    assert quick < 1.0 and ran == ["busy"] and dropped == 1  # "left" never ran


def test_an_abandoned_job_frees_its_queue_place_at_once() -> None:
    gate = threading.Event()

    async def gone():
        return True

    async def main():
        pool = ComputePool(threads=1, limit=3, max_wait_s=30.0)
        busy = asyncio.create_task(pool.run("busy", lambda: gate.wait(5)))
        await asyncio.sleep(0.1)
        for i in range(5):  # more abandoned clients than the queue holds
            with pytest.raises(Abandoned):
                await pool.run(f"left{i}", lambda: None, gone=gone, poll_s=0.01)
        assert pool.pending == 1 and not pool.full  # only the running job holds a place
        gate.set()
        await busy
        await asyncio.sleep(0.2)
        pool.close()

    asyncio.run(main())


def test_the_app_uses_the_wait_bound_it_is_given(tmp_path) -> None:
    with make_client(tmp_path, demo=False, max_wait_s=7.5) as c:
        assert c.app.state.service.pool.max_wait_s == 7.5


def test_blocker_history_is_pruned(tmp_path) -> None:
    from terrashade.tiles.store import TileStore

    st = TileStore(tmp_path / "s.sqlite", keep_blocker_versions=4)
    for i in range(30):
        st.put_blockers("air", [{"id": "a", "lon": 0.001 * i, "lat": 0.0, "height_m": 100.0, "radius_m": 5.0}], [])
    assert st.blocker_versions("air") == 4
    assert st.get_blockers("air")[1][0]["lon"] == pytest.approx(0.029)


def test_jobs_of_a_dead_process_are_failed(tmp_path) -> None:
    from terrashade.tiles.store import TileStore

    st = TileStore(tmp_path / "s.sqlite")
    st.put_job("dead", {"id": "dead", "state": "running", "owner": "elsewhere:1", "heartbeat": time.time() - 1e4})
    with make_client(tmp_path, demo=False) as c:
        j = c.get("/jobs/dead").json()
    assert j["state"] == "failed" and "interrupted" in j["error"]


# --- 3. a cached tile is exactly the tile a fresh render gives ------------------------------

def _pixels(data: bytes) -> np.ndarray:
    """A PNG's pixels ``(rows, cols, channels)``, as ints."""
    import tempfile

    import OpenImageIO as oiio

    with tempfile.NamedTemporaryFile(suffix=".png") as f:
        f.write(data)
        f.flush()
        return np.asarray(oiio.ImageBuf(f.name).get_pixels(oiio.UINT8), dtype=np.int16)


def _sphere_south_of(st, t, km: float, h: float, r: float) -> dict:
    f = grid.TileFrame.for_tile(*t)
    lon, lat = f.lonlat(np.array([128.0]), np.array([128.0]))
    return {"id": "air", "lon": float(lon[0]), "lat": float(lat[0]) - km / 111.0, "height_m": h, "radius_m": r}


def test_a_blocker_sun_shadow_far_from_it_changes_the_etag_and_leaves_no_ghost(srv) -> None:
    """A sphere 7 km up with the sun 12° high over the south puts its shadow on a tile ~21 km north,
    far outside its sky reach (r / SIN_MIN = 12.5 km): that tile must change, and change back."""
    base, app = srv
    st = app.state.service.store
    q = {"sun_azimuth": 180, "sun_elevation": 12, "sky": "uniform"}
    g = float(np.nanmean(st.dem_heights("sierra", *TILE)))
    d_km = (7000.0 - g) / math.tan(math.radians(12.0)) / 1000.0
    url = _tile_url(base)
    before = httpx.get(url, params=q, timeout=120)
    sph = _sphere_south_of(st, TILE, d_km, 7000.0, 250.0)
    put = httpx.put(f"{base}/layers/sierra/blockers", json={"blockers": [sph]}, headers=AUTH)
    assert put.status_code == 200 and put.json()["stale_tiles"] >= 1  # counted by the cached tile's sun
    during = httpx.get(url, params=q, timeout=120)
    assert during.headers["etag"] != before.headers["etag"]
    a, b = _pixels(before.content), _pixels(during.content)
    dark = (a[..., :3].astype(int) - b[..., :3]).max(axis=-1)
    assert (dark > 10).sum() > 50 and (b[..., :3] <= a[..., :3] + 1).all()  # a shadow, and only darker
    sph["lat"] -= 0.5  # 55 km further south: the shadow leaves the tile
    httpx.put(f"{base}/layers/sierra/blockers", json={"blockers": [sph]}, headers=AUTH).raise_for_status()
    after = httpx.get(url, params=q, timeout=120)
    assert after.headers["etag"] == before.headers["etag"] and after.content == before.content  # no ghost
    httpx.put(f"{base}/layers/sierra/blockers", json={"blockers": []}, headers=AUTH).raise_for_status()


def test_tiles_no_blocker_reaches_are_the_tiles_without_blockers(tmp_path) -> None:
    """A blocker 11 000 km away changes nothing, fresh or cached; a blocker in one corner leaves the
    pixels it does not reach within 1/255 of the tile without blockers; svf is served with blockers."""
    with make_client(tmp_path) as c:
        st = c.app.state.service.store
        url = URL.format(*TILE)
        plain = {p: c.get(url, params={"product": p}) for p in ("shaded", "svf", "ao")}
        far = {"id": "far", "lon": 20.0, "lat": -30.0, "height_m": 500.0, "radius_m": 100.0}
        c.put("/layers/sierra/blockers", json={"blockers": [far]}, headers=AUTH).raise_for_status()
        st.purge(k for (k,) in st._conn().execute("SELECT key FROM results"))  # fresh renders
        for p, r in plain.items():
            again = c.get(url, params={"product": p})
            assert again.status_code == 200 and again.content == r.content, p
        f = grid.TileFrame.for_tile(*TILE)
        lon, lat = f.lonlat(np.array([20.0]), np.array([20.0]))
        h = float(st.dem_heights("sierra", *TILE)[20, 20])
        near = {"id": "near", "lon": float(lon[0]), "lat": float(lat[0]), "height_m": h + 30.0, "radius_m": 15.0}
        c.put("/layers/sierra/blockers", json={"blockers": [near]}, headers=AUTH).raise_for_status()
        for p, r in plain.items():
            got = c.get(url, params={"product": p})
            assert got.status_code == 200, (p, got.text)
            a, b = _pixels(r.content), _pixels(got.content)
            assert (np.abs(a - b) > 0).any(), p  # the sphere shows
            yy, xx = np.mgrid[:256, :256]
            out = np.hypot(yy - 20, xx - 20) > 15.0 / 0.02 / float(f.dx.mean()) + 2  # past the sphere's reach
            assert np.abs(a - b)[out].max() <= 1, p
            assert (b[..., :3] <= a[..., :3] + 1).all(), p  # blockers only darken


def test_blockers_across_the_antimeridian_reach_the_tile(tmp_path) -> None:
    from terrashade.compute.pipeline.terrain import TerrainParams
    from terrashade.compute.shading.sun import SunPosition
    from terrashade.service.jobs import tiles as tilejobs
    from terrashade.tiles.store import TileStore, wrapped_boxes

    st = TileStore(tmp_path / "s.sqlite")
    st.create_layer("fiji")
    t = (10, 1023, 561)  # its east edge is the antimeridian
    st.put_dem("fiji", *t, np.full((256, 256), 10.0, np.float32))
    st.put_blockers("air", [{"id": "a", "lon": -179.98, "lat": grid.bounds(*t)[1] + 0.1, "height_m": 300.0,
                             "radius_m": 500.0}], [])
    job = tilejobs.TileJob("svf", TerrainParams(directions=8), radius_m=3000.0)
    assert tilejobs.tile_task(st, "fiji", *t, job, "air").spheres  # 21 km east across 180°, inside its reach
    ss = bs_scene_spheres(st, "air")
    box = grid.xy_bounds(*t)
    assert shadows.sun_shadow_reaches(ss, box, (10.0, 10.0), SunPosition(90.0, 10.0)).all()  # sun in the east
    # a DEM change just across 180° re-keys the tile whose window reaches there
    st.put_dem("fiji", 10, 0, 561, np.full((256, 256), 10.0, np.float32))
    before = tilejobs.tile_task(st, "fiji", *t, job).key
    st.put_dem("fiji", 10, 0, 561, np.full((256, 256), 900.0, np.float32))
    assert tilejobs.tile_task(st, "fiji", *t, job).key != before
    assert len(wrapped_boxes((-2.1e7, 0.0, -1.9e7, 1.0))) == 2


def test_corrupt_dem_tiles_name_no_server_path(srv) -> None:
    base, _ = srv
    for enc, body in (("float32", b"II*\0" + bytes(64)), ("exr", b"\x76\x2f\x31\x01" + bytes(64))):
        r = httpx.put(f"{base}/layers/sierra/dem/10/1/1", content=body, headers=AUTH, params={"encoding": enc})
        assert 400 <= r.status_code < 500 and "/tmp" not in r.text and "terrashade-tile" not in r.text, r.text


def test_a_tile_past_the_work_budget_is_refused(tmp_path) -> None:
    """The budget counts the near window and every far level's (issue 16: a long range is cheap, many
    directions are not)."""
    with make_client(tmp_path, max_tile_work=2_000_000) as c:
        r = c.get(URL.format(*TILE), params={"product": "svf", "radius_m": 50_000, "directions": 64})
        assert r.status_code == 422 and "TERRASHADE_MAX_TILE_WORK" in r.json()["detail"], r.text
        assert c.get(URL.format(*TILE), params={"product": "svf", "directions": 4}).status_code == 200


def test_etags_differ_across_stores(tmp_path) -> None:
    from terrashade.compute.pipeline.terrain import TerrainParams
    from terrashade.service.jobs import tiles as tilejobs
    from terrashade.tiles.store import TileStore

    keys = []
    for name, dh in (("a", 0.0), ("b", 10.0)):
        st = TileStore(tmp_path / f"{name}.sqlite")
        st.create_layer("l")
        st.put_dem("l", 10, 1, 1, np.full((256, 256), 100.0 + dh, np.float32))
        keys.append(tilejobs.tile_task(st, "l", 10, 1, 1, tilejobs.TileJob("svf", TerrainParams(directions=8))).key)
    assert keys[0] != keys[1]


def test_dem_tile_etags_differ_across_stores(tmp_path) -> None:
    from terrashade.tiles import codecs

    tags = []
    for i, name in enumerate(("a", "b")):
        (tmp_path / name).mkdir()
        with make_client(tmp_path / name, demo=False) as c:
            body = codecs.encode(np.full((256, 256), 100.0 + i, np.float32), "float32")
            assert c.put("/layers/l/dem/10/1/1", content=body, headers=AUTH, params={"encoding": "float"}).is_success
            tags.append(c.get("/layers/l/dem/10/1/1").headers["etag"])
    assert tags[0] != tags[1]


def test_the_code_version_covers_every_result_source() -> None:
    from pathlib import Path

    from terrashade.service import jobs as tilejobs

    root = Path(tilejobs.__file__).resolve().parents[2]
    covered = {str(p.relative_to(root)) for pkg, pats in tilejobs.RESULT_SOURCES for pat in pats
               for p in (root / pkg).glob(pat)}
    for f in ("compute/horizon/sweeps.py", "compute/shading/shade.py", "compute/tables/sphere_log_zh.npz",
              "compute/kernels/sh.cl",
              "tiles/halo.py", "tiles/codecs.py", "tiles/images.py", "service/jobs/tiles.py",
              "service/jobs/lighting.py", "service/jobs/blockers.py", "service/facts.py"):
        assert f in covered, f
    builders = {str(p.relative_to(root)) for p in (root / "service").rglob("*.py")
                if any(s in p.read_text() for s in ("TileJob(", "LightOptions(", "build_material(", "tile_lighting("))}
    assert builders and builders <= covered, builders - covered  # every module that builds a job or its light


def test_an_identical_dem_put_invalidates_nothing_and_head_renders_nothing(srv) -> None:
    base, app = srv
    st = app.state.service.store
    z, x, y = TILE
    body = httpx.get(f"{base}/layers/sierra/dem/{z}/{x}/{y}", params={"encoding": "float"}).content
    v0 = st.get_dem("sierra", z, x, y).version
    r = httpx.put(f"{base}/layers/sierra/dem/{z}/{x}/{y}", content=body, headers=AUTH, params={"encoding": "float"})
    assert r.status_code == 200 and r.json()["unchanged"] and r.json()["version"] == v0
    assert r.json()["stale_results"] == 0 and st.get_dem("sierra", z, x, y).version == v0
    n = st.result_count()
    h = httpx.head(_tile_url(base, (12, 690, 1587)), params={"product": "ao", "exposure": 0.5})
    assert h.status_code == 200 and h.headers["etag"] and h.headers["content-type"] == "image/png"
    assert st.result_count() == n  # nothing rendered


# --- 4. every response path carries the same headers ---------------------------------------

def test_every_tile_path_carries_cors_etag_and_cache_control(srv) -> None:
    base, app = srv
    url = _tile_url(base)
    q = {"product": "svf"}
    with httpx.Client(timeout=120, headers=ORIGIN) as c:
        cold = c.get(url, params=q)
        warm = [c.get(url, params=q) for _ in range(3)]  # the hot path
        r304 = c.get(url, params=q, headers={"If-None-Match": cold.headers["etag"]})
        head = c.head(url, params=q)
        missing = c.get(_tile_url(base, (12, 0, 0)), params=q)
        outside = c.get(_tile_url(base, (3, 99, 0)), params=q)
        bad = c.get(url, params={"product": "nope"})
        work = c.post(f"{base}/layers/sierra/points", json={"points": [{"lon": 0, "lat": 0, "height_m": 0}] * 9000,
                                                              "directions": 64})
    big = _raw(base, f"PUT /layers/sierra/dem/12/1/1?encoding=float HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                     f"Origin: {ORIGIN['Origin']}\r\nAuthorization: Bearer {TOKEN}\r\n"
                     f"Content-Length: {1 << 40}\r\n\r\n")
    assert big.startswith("HTTP/1.1 413") and "access-control-allow-origin: *" in big.lower(), big
    for r in (cold, *warm, r304, head, missing, outside, bad, work):
        assert r.headers.get("access-control-allow-origin") in ("*", ORIGIN["Origin"]), (r.status_code, r.headers)
        assert "cache-control" in r.headers, (r.status_code, r.headers)
    for r in (cold, *warm, r304, head):
        assert r.headers["etag"] == cold.headers["etag"]
        assert r.headers["cache-control"] == app.state.service.settings.cache_control
    assert r304.status_code == 304 and missing.status_code == outside.status_code == 404
    assert missing.headers["cache-control"] == app.state.service.settings.missing_cache_control
    assert bad.headers["cache-control"] == "no-store" and work.status_code == 413


def _raw(base: str, request: str) -> str:
    """The status line and headers a raw HTTP request gets (a body it never sends)."""
    import socket

    host, port = base.rsplit(":", 1)
    with socket.create_connection((host.split("//")[1], int(port)), timeout=10) as so:
        so.sendall(request.encode())
        return so.recv(65536).decode("latin-1").split("\r\n\r\n")[0]


# --- 5. smaller ones --------------------------------------------------------------------------

def test_ids_are_url_safe(srv) -> None:
    base, _ = srv
    b = {"id": "a/b", "lon": -119.0, "lat": 37.0, "height_m": 3000.0, "radius_m": 10.0}
    r = httpx.post(f"{base}/layers/sierra/blockers", json={"blockers": [b]}, headers=AUTH)
    assert r.status_code == 422 and "id must be" in r.text


def test_the_write_token_is_kept_printed_once_and_never_logged(tmp_path, caplog) -> None:
    import logging
    import os

    from terrashade.service.cli.serve import write_token as _write_token

    p = tmp_path / "s.sqlite.token"
    tok, made = _write_token(p, "fresh-token")
    assert made and tok == "fresh-token" and (os.stat(p).st_mode & 0o777) == 0o600
    assert _write_token(p, "other") == ("fresh-token", False)
    caplog.set_level(logging.DEBUG)
    with make_client(tmp_path, demo=False) as c:
        c.get("/healthz")
        assert TOKEN not in caplog.text and c.app.state.service.write_token not in caplog.text


def test_with_a_read_token_the_write_token_and_access_token_read(tmp_path) -> None:
    with running_server(tmp_path, read_token="reader") as (base, _):
        url = _tile_url(base)
        q = {"product": "svf"}
        assert httpx.get(url, params=q).status_code == 401
        assert httpx.get(url, params=q, headers={"Authorization": "Bearer reader"}, timeout=120).status_code == 200
        assert httpx.get(url, params=q, headers=AUTH).status_code == 200  # the write token reads too
        assert httpx.get(url, params={**q, "access_token": "reader"}).status_code == 200  # as the viewer does
        assert httpx.get(url, params=q).status_code == 401  # warm, still not public
        assert httpx.get(url, params={**q, "access_token": "wrong"}).status_code == 403
        cc = httpx.get(url, params={**q, "access_token": "reader"}).headers["cache-control"]
        assert cc.startswith("private") and "public" not in cc  # no shared cache hands it to anyone


def test_tilejson_urls_come_from_the_setting_or_an_allowed_host(tmp_path) -> None:
    with make_client(tmp_path, demo=True) as c:
        r = c.get("/layers/sierra/tilejson.json", headers={"Host": "evil.example"})
        assert r.status_code == 400 and "PUBLIC_URL" in r.json()["detail"]
        assert c.get("/layers/sierra/tilejson.json").json()["tiles"][0].startswith("http://testserver/")
    with make_client(tmp_path, public_url="https://tiles.example.com/ts") as c:
        tj = c.get("/layers/sierra/tilejson.json", headers={"Host": "evil.example"}).json()
        assert tj["tiles"][0].startswith("https://tiles.example.com/ts/layers/sierra/")
