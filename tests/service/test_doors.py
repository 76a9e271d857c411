"""Issue 25: every door bounded. Each test replays an attack on the landed version."""

from __future__ import annotations

import numpy as np

from terrashade.service.http.caching import HotTiles

T = "/layers/sierra/tiles/WebMercatorQuad/12/691/1587"


def test_hot_tiles_hold_one_body_per_etag_and_are_bounded_in_bytes() -> None:
    """1 000 junk-parameter variants of one 4 MB tile took the server from 329 MB to 4.3 GB: the hot
    cache held one copy a query. Now one body per ETag, and the bodies bounded in bytes."""
    hot = HotTiles(size=2048, max_bytes=10 << 20)
    body = bytes(4 << 20)
    for i in range(1000):
        hot.put(("/t", f"product=transfer&junk={i}"), 7, '"e1"', "application/octet-stream", body)
    assert len(hot) == 1000 and hot.bytes == len(body)
    assert hot.get(("/t", "product=transfer&junk=999"), 7) == ('"e1"', "application/octet-stream", body)
    for i in range(10):  # distinct tiles: the oldest go once the bytes exceed the bound
        hot.put(("/t", f"x={i}"), 7, f'"d{i}"', "application/octet-stream", bytes(3 << 20))
    assert hot.bytes <= 10 << 20
    assert hot.get(("/t", "product=transfer&junk=0"), 7) is None
    assert hot.get(("/t", "x=9"), 7) is not None and hot.get(("/t", "x=0"), 7) is None
    hot.put(("/t", "huge"), 7, '"h"', "x", bytes(11 << 20))  # larger than the whole bound: not kept
    assert hot.get(("/t", "huge"), 7) is None and hot.bytes <= 10 << 20


def test_junk_parameters_do_not_grow_the_server(client) -> None:
    """The attack over HTTP: many GETs of one transfer tile, each with a junk parameter, hold one body."""
    svc = client.app.state.service
    first = client.get(f"{T}.npy", params={"product": "transfer"})
    assert first.status_code == 200
    before = svc.hot.bytes
    for i in range(50):
        r = client.get(f"{T}.npy", params={"product": "transfer", "junk": str(i)})
        assert r.status_code == 200 and r.content == first.content
    assert svc.hot.bytes - before <= len(first.content)
    assert np.load(__import__("io").BytesIO(first.content)).shape[0] == 16


def test_names_and_ids_are_matched_whole(client) -> None:
    """``PUT /layers/sierra%0A/…`` created a layer "sierra\\n" (``^…$`` with ``match`` lets a trailing
    newline through) and a blocker id "nl\\n" was stored."""
    from terrashade.tiles.errors import BadParameter
    from terrashade.tiles.store import check_name
    from tests.service.conftest import AUTH

    for bad in ("sierra\n", "a\nb", "x\r"):
        try:
            check_name(bad, "layer")
        except BadParameter:
            continue
        raise AssertionError(f"{bad!r} accepted")
    assert client.get("/layers/sierra%0A/tilejson.json").status_code == 404
    r = client.put("/layers/sierra/blockers", json={"blockers": [
        {"id": "nl\n", "lon": -119.25, "lat": 37.45, "height_m": 3000.0, "radius_m": 30.0}]}, headers=AUTH)
    assert r.status_code == 422 and "id must be" in r.text
    assert client.put("/layers/sierra/blockers", json={"blockers": []}, headers=AUTH).status_code == 200


def test_tilesize_of_the_query_string_is_coerced(client) -> None:
    """``tilesize=256`` was refused with "Input should be 256 or 512" (a query string is text)."""
    assert client.get(f"{T}.png", params={"product": "svf", "tilesize": "256"}).status_code == 200
    r = client.get(f"{T}.png", params={"product": "svf", "tilesize": "300"})
    assert r.status_code == 422 and "256" in r.text
    r = client.get(f"{T}.png", params={"product": "svf", "tilesize": "512"})
    assert r.status_code in (200, 400, 404, 422) and r.status_code != 500


def test_non_finite_numbers_in_a_body_are_a_422(client) -> None:
    """NaN or Infinity in a PATCH was a 500 ("internal error (ValueError)"): the validation error echoed a
    float JSON cannot encode."""
    from tests.service.conftest import AUTH

    b = {"id": "nan1", "lon": -119.25, "lat": 37.45, "height_m": 3000.0, "radius_m": 30.0}
    assert client.put("/layers/sierra/blockers", json={"blockers": [b]}, headers=AUTH).status_code == 200
    for text in ('{"height_m": NaN}', '{"height_m": Infinity}', '{"translate_m": [0, -Infinity, 0]}'):
        r = client.patch("/layers/sierra/blockers/nan1", content=text,
                         headers={**AUTH, "Content-Type": "application/json"})
        assert r.status_code == 422, (text, r.status_code, r.text)
        assert "detail" in r.json()
    r = client.put("/layers/sierra/blockers", content='{"blockers": [{"lon": NaN, "lat": 1, "height_m": 1, '
                   '"radius_m": 1}]}', headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422 and "detail" in r.json()
    assert client.put("/layers/sierra/blockers", json={"blockers": []}, headers=AUTH).status_code == 200


def test_documents_with_a_token_in_their_links_are_not_stored(tmp_path) -> None:
    """With a read token, TileJSON and style.json put ``?access_token=…`` in every link and sent no
    Cache-Control: a shared cache could keep (and hand out) the token."""
    from tests.service.conftest import make_client

    with make_client(tmp_path, read_token="reader") as c:
        for path in ("/layers/sierra/tilejson.json", "/layers/sierra/dem/tilejson.json", "/layers/sierra/style.json"):
            r = c.get(path, params={"access_token": "reader"})
            assert r.status_code == 200 and "access_token=reader" in r.text
            assert r.headers["cache-control"] == "private, no-store", path
            r = c.get(path, headers={"Authorization": "Bearer reader"})
            assert r.status_code == 200 and "private" in r.headers["cache-control"], path


def test_writes_without_the_token_are_refused_before_their_body_is_read(client) -> None:
    """Six 60 MB unauthenticated bodies took 12.3 s to refuse: the route's token check came after the
    body. Now 401/403 from the middleware, having read nothing."""
    from tests.service.conftest import AUTH

    app = client.app
    reads = {"n": 0}

    def body():  # a streamed body that counts what the server pulls
        for _ in range(64):
            reads["n"] += 1
            yield b"x" * 65536

    r = client.put("/layers/sierra/blockers", content=body(), headers={"Content-Type": "application/json"})
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer" and reads["n"] <= 1
    reads["n"] = 0
    r = client.put("/layers/sierra/blockers", content=body(),
                   headers={"Content-Type": "application/json", "Authorization": "Bearer wrong"})
    assert r.status_code == 403 and reads["n"] <= 1
    assert client.put("/layers/sierra/blockers", json={"blockers": []}, headers=AUTH).status_code == 200
    assert app is not None


def test_dem_history_is_bounded(tmp_path) -> None:
    """300 PUTs alternating two contents of one tile added 46 MB and kept 409 versions of it."""
    import sqlite3

    from terrashade.tiles.store import TileStore

    s = TileStore(tmp_path / "s.sqlite", keep_dem_versions=4)
    s.create_layer("d", tile_size=256)
    a, b = np.zeros((256, 256), np.float32), np.ones((256, 256), np.float32)
    versions = [s.put_dem("d", 8, 10, 10, a if i % 2 else b) for i in range(30)]
    s.put_dem("d", 8, 11, 10, a)
    con = sqlite3.connect(s.path)
    rows = con.execute("SELECT version FROM dem_tiles WHERE layer='d' AND x=10 ORDER BY version").fetchall()
    assert [r[0] for r in rows] == versions[-4:]
    assert s.get_dem("d", 8, 10, 10).version == versions[-1]
    assert s.get_dem("d", 8, 10, 10, version=versions[0]) is None  # pruned
    assert con.execute("SELECT COUNT(*) FROM dem_tiles WHERE layer='d' AND x=11").fetchone()[0] == 1
    s.delete_dem("d", 8, 10, 10)  # a tombstone is a version too
    assert con.execute("SELECT COUNT(*) FROM dem_tiles WHERE layer='d' AND x=10").fetchone()[0] == 4


def test_a_huge_put_is_refused_without_echoing_it(client) -> None:
    """PUT of 10⁶ blockers blocked the event loop for 22 s and answered 55 MB (the input echoed; 10 001
    blockers: 550 KB). Bodies are now validated off the loop and refusals name fields only."""
    import json

    from tests.service.conftest import AUTH

    b = {"lon": -119.25, "lat": 37.45, "height_m": 3000.0, "radius_m": 3.0}
    body = json.dumps({"blockers": [b] * 10_001})
    r = client.put("/layers/sierra/blockers", content=body, headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 422 and len(r.content) < 4096 and "input" not in r.json()["detail"][0]


def test_every_reference_of_the_openapi_document_resolves(client) -> None:
    """Bodies read by hand keep their schemas: every ``$ref`` names a component."""
    import json
    import re

    doc = client.get("/openapi.json").json()
    refs = set(re.findall(r'"\$ref": "#/components/schemas/([^"]+)"', json.dumps(doc)))
    assert refs and refs <= set(doc["components"]["schemas"])
    patch = doc["paths"]["/layers/{layer}/blockers/{blocker_id}"]["patch"]
    assert patch["requestBody"]["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/BlockerEdit"}


def test_a_killed_ingest_job_is_failed_at_once_after_a_restart() -> None:
    """A killed ingest job showed "running" for 120 s after a restart: its dead process, not yet reaped by
    its parent, is a zombie, which ``kill(pid, 0)`` still finds. A zombie, or a pid taken by another
    process since, now counts as gone."""
    import os
    import signal
    import socket
    import subprocess
    import sys
    import time

    from terrashade.service.jobs import ingest

    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        start = ingest._proc_stat(p.pid)
        job = {"state": "running", "owner": f"{socket.gethostname()}:{p.pid}", "heartbeat": time.time(),
               "owner_start": start[1] if start else None}
        assert not ingest.orphaned(job, at_start=True)
        assert ingest.orphaned({**job, "owner_start": "1"}, at_start=True)  # the pid is someone else's now
        os.kill(p.pid, signal.SIGKILL)
        for _ in range(100):  # killed, not reaped: a zombie
            st = ingest._proc_stat(p.pid)
            if st and st[0] == "Z":
                break
            time.sleep(0.02)
        assert ingest.orphaned(job, at_start=True)
    finally:
        p.kill()
        p.wait()


def test_healthz_names_no_path(client) -> None:
    """/healthz is public (probes) and named the store's absolute path."""
    svc = client.app.state.service
    h = client.get("/healthz")
    assert h.status_code == 200 and h.json()["store"] == {"reachable": True}
    assert str(svc.settings.store) not in h.text and "/tmp" not in h.text


def _glb(doc: dict) -> bytes:
    import json
    import struct

    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    return b"glTF" + struct.pack("<II", 2, 20 + len(js)) + struct.pack("<II", len(js), 0x4E4F534A) + js


def test_meshes_are_counted_before_they_are_expanded() -> None:
    """A 57 KB GLB instancing one cube a million times passed 10.4 GB; a 692-byte GLB whose accessor
    declares 10⁸ vertices with no buffer view reached 6.6 GB in 6 s. Both refused from their JSON,
    and PLY/OBJ/STL from their headers, before trimesh sees them."""
    import pytest

    from terrashade.tiles.meshes import MeshTooCostly, check_mesh_bytes

    cube = {"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}
    accessors = [{"count": 8, "type": "VEC3", "componentType": 5126}, {"count": 36, "type": "SCALAR",
                                                                       "componentType": 5123}]
    # six levels of ten children each: 10⁶ paths to the cube, in a few hundred bytes
    nodes = [{"children": [i + 1] * 10} for i in range(6)] + [{"mesh": 0}]
    fan = {"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "nodes": nodes, "meshes": [cube],
           "accessors": accessors}
    with pytest.raises(MeshTooCostly, match="expanded"):
        check_mesh_bytes(_glb(fan), "glb")
    ghost = {"asset": {"version": "2.0"}, "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
             "accessors": [{"count": 100_000_000, "type": "VEC3", "componentType": 5126}]}
    with pytest.raises(MeshTooCostly, match="accessor 0"):
        check_mesh_bytes(_glb(ghost), "glb")
    inst = {"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "meshes": [cube],
            "nodes": [{"mesh": 0, "extensions": {"EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": 2}}}}],
            "accessors": [*accessors, {"count": 50_000, "type": "VEC3", "componentType": 5126}]}
    with pytest.raises(MeshTooCostly, match="expanded"):
        check_mesh_bytes(_glb(inst), "glb")
    cyc = {**fan, "nodes": [{"children": [1]}, {"children": [0]}]}
    with pytest.raises(Exception, match="deeper than 64"):
        check_mesh_bytes(_glb(cyc), "glb")
    with pytest.raises(MeshTooCostly, match="vertices"):
        check_mesh_bytes(b"ply\nformat ascii 1.0\nelement vertex 900000000\nelement face 1\nend_header\n", "ply")
    with pytest.raises(MeshTooCostly, match="triangles"):
        check_mesh_bytes(b"solid x\n" + b"facet normal 0 0 1\n" * 100_001, "stl")
    small = {**fan, "nodes": [{"children": [1] * 3}, {"mesh": 0}]}
    check_mesh_bytes(_glb(small), "glb")  # 36 triangles: fine


def test_a_tiff_whose_data_lies_fails_its_job_with_a_clean_message(tmp_path) -> None:
    """A TIFF whose strips do not decode was accepted (202) and failed as "internal error
    (WarpOperationError)", with GDAL's temporary file name in other messages."""
    import rasterio
    from rasterio.io import MemoryFile
    from rasterio.transform import from_origin

    from terrashade.service.jobs import ingest
    from terrashade.tiles.store import TileStore

    h = np.random.default_rng(2).normal(1000, 50, (512, 512)).astype(np.float32)
    with MemoryFile() as mem:
        with mem.open(driver="GTiff", width=512, height=512, count=1, dtype="float32", crs="EPSG:32611",
                      transform=from_origin(500000, 4100000, 30, 30), compress="deflate", blockysize=16) as ds:
            ds.write(h, 1)
        body = bytearray(mem.read())
    mid = len(body) // 2
    body[mid : mid + 4096] = np.random.default_rng(3).integers(0, 256, 4096, dtype=np.uint8).tobytes()
    st = TileStore(tmp_path / "s.sqlite")
    job = {"id": "j1", "layer": "bad", "state": "queued", "progress": 0, "total": 1, "result": None, "error": None,
           **ingest.owner()}
    ingest.run(st, job, bytes(body), None, 256, 4096)
    got = st.get_job("j1")
    assert got["state"] == "failed" and "internal error" not in got["error"], got["error"]
    assert "vsimem" not in got["error"] and "/tmp" not in got["error"]
    assert rasterio is not None


def test_slow_or_missing_headers_are_dropped_and_connections_capped(tmp_path) -> None:
    """2 000 connections with unfinished headers were all open after 62 s, and idle sockets took every
    file. The guarded protocol closes a connection whose head has not arrived in time (bytes trickling
    in do not keep it alive), keeps serving complete requests, and answers 503 past the cap."""
    import socket
    import time

    import httpx

    from terrashade.service.http.server import GuardedH11
    from terrashade.service.settings import Settings
    from tests.service.conftest import running_server

    class Quick(GuardedH11):
        header_timeout_s = 0.6

    opts = {**Settings(store=tmp_path / "x.sqlite", max_connections=8).uvicorn_options(), "http": Quick}
    with running_server(tmp_path, opts, demo=False, max_connections=8) as (base, _app):
        port = int(base.rsplit(":", 1)[1])
        slow = socket.create_connection(("127.0.0.1", port))
        slow.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        silent = socket.create_connection(("127.0.0.1", port))
        for _ in range(4):  # a byte now and then: uvicorn's keep-alive timer would stop counting
            time.sleep(0.3)
            try:
                slow.sendall(b"X")
            except OSError:
                break
        slow.settimeout(2.0)
        silent.settimeout(2.0)
        assert slow.recv(100) == b"" and silent.recv(100) == b""  # both closed by the server
        assert httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=5).status_code == 200
        held = [socket.create_connection(("127.0.0.1", port)) for _ in range(12)]
        for s in held:
            s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # heads left open: requests in flight
        time.sleep(0.1)
        codes = []
        for s in held[8:]:
            s.sendall(b"\r\n")
        for s in held[8:]:
            s.settimeout(2.0)
            codes.append(s.recv(100)[:12])
        assert codes and all(c.startswith(b"HTTP/1.1 503") for c in codes), codes  # 12 open, the cap is 8
        for s in held:
            s.close()


def test_a_running_fit_stops_when_its_client_goes() -> None:
    """A mesh fit went on after its client had gone (256 spheres: 10 s of k-means for nobody). The pool
    tells a stoppable job once every caller has left; the fit stops at its next k-means iteration."""
    import asyncio
    import threading
    import time

    import pytest
    import trimesh

    from terrashade.compute.errors import Cancelled
    from terrashade.service.errors import Abandoned
    from terrashade.service.http.pool import ComputePool
    from terrashade.service.jobs import blockers as bl

    glb = trimesh.creation.icosphere(subdivisions=5).export(file_type="glb")
    asked = []
    with pytest.raises(Cancelled):
        bl.fit_mesh_bytes(glb, "glb", 64, stop=lambda: asked.append(1) or len(asked) > 3)
    assert len(asked) == 4  # load, fill, then the k-means iterations: stopped at the second
    ended = threading.Event()
    outcome: list[BaseException] = []

    def job(stop):  # noqa: ANN001, ANN202
        try:
            return bl.fit_mesh_bytes(glb, "glb", 256, stop=stop)
        except BaseException as exc:
            outcome.append(exc)
            raise
        finally:
            ended.set()

    async def main() -> float:
        pool = ComputePool(threads=1, limit=4)
        t0 = time.perf_counter()
        left = t0 + 0.3

        async def gone() -> bool:
            return time.perf_counter() > left

        with pytest.raises(Abandoned):
            await pool.run("fit", job, gone=gone, poll_s=0.05, stoppable=True)
        await asyncio.to_thread(ended.wait, 30)
        pool.close()
        return time.perf_counter() - t0

    took = asyncio.run(main())
    assert ended.is_set() and outcome and isinstance(outcome[0], Cancelled)
    assert took < 1.5, took  # the whole fit takes seconds


def test_the_process_gives_memory_back_after_large_work(tmp_path) -> None:
    """RSS stayed at 553 MB after one 16-band ingest, from 150 MB. Measured on a real server process:
    its RSS after a 16-band 2000² ingest returns to within 48 MB of where it started."""
    import time

    import httpx
    import rasterio
    from rasterio.transform import from_origin

    from tests.benchmarks.soak import rss_mb
    from tests.served import server_process

    def bands(n: int) -> bytes:
        tif = tmp_path / f"bands{n}.tif"
        with rasterio.open(tif, "w", driver="GTiff", width=n, height=n, count=16, dtype="float32", crs="EPSG:4326",
                           transform=from_origin(-119.5, 37.6, 0.6 / n, 0.6 / n), tiled=True,
                           compress="deflate") as ds:
            for b in range(16):
                ds.write((np.add.outer(np.arange(n), np.arange(n)) * 0.01 + 1000 + b).astype(np.float32), b + 1)
        return tif.read_bytes()

    def ingested(layer: str, body: bytes) -> float:
        """Post an upload, wait for its job; the peak RSS seen meanwhile."""
        r = httpx.post(base + f"/layers/{layer}/dem", content=body, headers={"Authorization": "Bearer t"},
                       timeout=120)
        assert r.status_code == 202, r.text
        peak = rss_mb(p.pid)
        for _ in range(1200):
            job = httpx.get(base + f"/jobs/{r.json()['id']}").json()
            peak = max(peak, rss_mb(p.pid))
            if job["state"] in ("done", "failed"):
                break
            time.sleep(0.1)
        assert job["state"] == "done", job
        time.sleep(0.5)
        return peak

    with server_process(tmp_path / "s.sqlite", {"TERRASHADE_WRITE_TOKEN": "t"}, ("--no-demo",)) as (p, base):
        ingested("small", bands(256))  # GDAL and the ingest's modules loaded, GDAL's block cache in use
        start = rss_mb(p.pid)
        peak = ingested("bands", bands(2000))
        after = rss_mb(p.pid)
        assert peak > start + 40, (start, peak)  # the job did take memory
        assert after < start + 48, (start, peak, after)


def test_memory_attacks_against_a_server_in_an_address_space_limit(tmp_path) -> None:
    """The memory attacks of issue 25 replayed on a real server process whose address space is capped at
    3 GiB (as before, 600 junk-parameter GETs of a 4 MB transfer tile would hold 2.4 GB; a GLB fan-out
    passed 10 GB): every answer is the refusal or the tile, the server stays up, and its RSS rises by no
    more than the hot cache's bound plus 48 MB."""
    import json
    import resource

    import httpx

    from tests.benchmarks.soak import hostile_set, rss_mb
    from tests.served import server_process

    cap = 3 << 30

    def limited() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    env = {"TERRASHADE_WRITE_TOKEN": "soak", "TERRASHADE_DIRECTIONS": "8", "TERRASHADE_HOT_CACHE_MB": "32"}
    with server_process(tmp_path / "s.sqlite", env, preexec_fn=limited) as (p, base):
        auth = {"Authorization": "Bearer soak"}
        tile = base + "/layers/sierra/tiles/WebMercatorQuad/12/691/1587.npy"
        q = {"product": "transfer", "datetime": "2026-12-13T18:00Z"}
        with httpx.Client(timeout=120) as c:
            assert c.get(tile, params=q).status_code == 200
            c.put(base + "/layers/soak/blockers", headers=auth, json={"blockers": [
                {"id": "plane", "lon": -119.35, "lat": 36.62, "height_m": 800, "radius_m": 40}]})
            start = rss_mb(p.pid)
            for i in range(600):
                r = c.get(tile, params={**q, f"junk{i}": "1"})
                assert r.status_code == 200 and len(r.content) > 4_000_000
            hot = rss_mb(p.pid)

        async def replay() -> list[str]:
            async with httpx.AsyncClient(timeout=60) as ac:
                out = []
                for name, attack in hostile_set():
                    if name == "unfinished head":
                        continue  # no memory in it, and 10 s of waiting
                    ok = await attack(ac, base)
                    if ok is not True:
                        out.append(f"{name}: {ok}")
                return out

        import asyncio

        wrong = [w for _ in range(3) for w in asyncio.run(replay())]
        after = rss_mb(p.pid)
        assert wrong == [], wrong
        assert p.poll() is None
        assert hot - start < 32 + 48, (start, hot)
        assert after - start < 32 + 48, (start, hot, after)
        print(json.dumps({"start": start, "after_junk": hot, "after_hostile": after}))
