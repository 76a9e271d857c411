"""Issue 27: the service on several replicas over one PostgreSQL store. The command line reads and writes
a database as it does a file; two ``serve`` replicas agree on every tile, blocker and job; a replica killed
in the middle of writes loses no acknowledged write while the other keeps answering; a database restart
is a 503 with Retry-After while it is down, and the replicas recover by themselves.

The server is ``tests/pg.py``'s (``.ci/run`` starts one; locally a throwaway cluster, or a skip with the
reason when none can start)."""

from __future__ import annotations

import os
import signal
import threading
import time

import httpx
import numpy as np
import pytest

from terrashade.tiles import archives, grid
from terrashade.tiles.store import PgStore, TileStore
from tests import pg
from tests.clirun import run
from tests.served import server_process

TOKEN = "replica-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
ENV = {"TERRASHADE_WRITE_TOKEN": TOKEN, "TERRASHADE_COMPUTE_THREADS": "1"}
Z, X, Y = 11, 345, 793
TILE = f"/layers/sierra/tiles/WebMercatorQuad/{Z}/{X}/{Y}.png?product=svf&directions=8&radius_m=2000"


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    """A database holding the demo DEM at zooms 10-11 (ingested by the command line)."""
    if pg.server() is None:
        pytest.skip(pg.WHY)
    url = pg.new_database()
    code = _cli("ingest", "--demo", "--store", url, "--layer", "sierra", "--zooms", "10-11")
    assert code == 0
    yield url
    pg.drop_database(url)


def _cli(*argv: str) -> int:
    from terrashade.service import cli

    return cli.main(list(argv))


def test_the_command_line_on_a_database_makes_what_a_file_makes(capsys, db, tmp_path) -> None:
    """ingest, db upgrade, export and tiles take ``postgresql://`` as they take a file, with the same tiles."""
    lite = tmp_path / "s.sqlite"
    assert run(capsys, "ingest", "--demo", "--store", str(lite), "--layer", "sierra", "--zooms", "10-11")[0] == 0
    code, out, _ = run(capsys, "db", "upgrade", "--store", db)
    assert code == 0 and "store schema 1" in out
    w, s, e, n = grid.bounds(Z, X, Y)
    box = f"--bbox={w + 1e-4},{s + 1e-4},{e - 1e-4},{n - 1e-4}"
    got = {}
    for name, store in (("pg", db), ("lite", str(lite))):
        out = tmp_path / f"{name}.mbtiles"
        code, _, err = run(capsys, "tiles", "--store", store, "--layer", "sierra", "-o", str(out), "--product", "svf",
                           "--zooms", str(Z), box, "--directions", "8", "--radius", "2000", "-q")
        assert code == 0, err
        got[name] = archives.read_tile(out, Z, X, Y)
        dem_out = str(tmp_path / f"{name}.pmtiles")
        assert run(capsys, "export", "--store", store, "--layer", "sierra", "-o", dem_out)[0] == 0
    assert got["pg"] is not None and got["pg"] == got["lite"]
    dem = {n: archives.read_tile(tmp_path / f"{n}.pmtiles", Z, X, Y) for n in ("pg", "lite")}
    assert dem["pg"] is not None and dem["pg"] == dem["lite"]


def test_a_database_that_is_wrong_or_away_is_a_clear_error(capsys, db) -> None:
    code, _, err = run(capsys, "export", "--store", db.rsplit("/", 1)[0] + "/no_such_db", "--layer", "sierra", "-o",
                       "x.pmtiles")
    assert code == 3 and "does not exist" in err and "Traceback" not in err
    code, _, err = run(capsys, "export", "--store", "postgresql://u:secret@127.0.0.1:1/x", "--layer", "s", "-o", "x")
    assert code == 1 and "unreachable" in err and "secret" not in err and "u:***@" in err


def _get(base: str, path: str = TILE, **kw) -> httpx.Response:
    return httpx.get(base + path, timeout=60, **kw)


def test_two_replicas_agree_on_tiles_blockers_and_jobs(db) -> None:
    with server_process(db, ENV, ("--no-demo",)) as (_, a), server_process(db, ENV, ("--no-demo",)) as (_, b):
        ra, rb = _get(a), _get(b)
        assert ra.status_code == rb.status_code == 200
        assert ra.headers["etag"] == rb.headers["etag"] and ra.content == rb.content  # one store, one key
        w, s, e, n = grid.bounds(Z, X, Y)
        ball = {"id": "ball", "lon": (w + e) / 2, "lat": (s + n) / 2, "height_m": 3300.0, "radius_m": 150.0}
        assert httpx.put(a + "/layers/sierra/blockers", json={"blockers": [ball]}, headers=AUTH).status_code == 200
        t0 = time.monotonic()
        while _get(b).headers["etag"] == rb.headers["etag"]:  # the other replica sees the blocker
            assert time.monotonic() - t0 < 1.0, "replica b did not see the blocker within 1 s"
            time.sleep(0.02)
        ra, rb = _get(a), _get(b)
        assert ra.headers["etag"] == rb.headers["etag"] and ra.content == rb.content
        assert httpx.get(b + "/layers/sierra/blockers").json()["blockers"][0]["id"] == "ball"
        assert httpx.put(b + "/layers/sierra/blockers", json={"blockers": []}, headers=AUTH).status_code == 200
        assert httpx.get(a + "/layers/sierra/blockers").json()["blockers"] == []
        # an ingest posted to one replica runs there once, and every replica sees its job
        from terrashade.tiles import demo_dem

        r = httpx.post(a + "/layers/up/dem", content=demo_dem().read_bytes(), params={"zooms": "9-10"}, headers=AUTH,
                       timeout=60)
        assert r.status_code == 202, r.text
        job = r.json()["id"]
        t0 = time.monotonic()
        while (doc := httpx.get(b + f"/jobs/{job}").json())["state"] not in ("done", "failed"):
            assert time.monotonic() - t0 < 60
            time.sleep(0.2)
        assert doc["state"] == "done" and doc["result"]["tiles"] > 0
        assert httpx.get(b + "/layers/up").json()["tiles"] == doc["result"]["tiles"]


def test_a_killed_replica_loses_no_acknowledged_write_and_the_other_keeps_answering(db) -> None:
    store = TileStore(db)
    assert isinstance(store, PgStore)
    size = store.layer("sierra").tile_size
    with server_process(db, ENV, ("--no-demo",)) as (pa, a), server_process(db, ENV, ("--no-demo",)) as (_, b):
        acked: list[tuple[int, int, float]] = []
        answers: list[int] = []
        stop = threading.Event()

        def write() -> None:
            i = 0
            with httpx.Client(timeout=10) as c:
                while not stop.is_set():
                    h = np.full((size, size), 1000.0 + i, np.float32)
                    x = 100 + i % 50
                    try:
                        from terrashade.tiles import codecs

                        r = c.put(a + f"/layers/sierra/dem/14/{x}/200", content=codecs.encode(h, "float32"),
                                  params={"encoding": "float"}, headers=AUTH)
                    except httpx.HTTPError:
                        return  # the replica is gone
                    if r.status_code in (200, 201):
                        acked.append((x, int(r.json()["version"]), 1000.0 + i))
                    i += 1

        def read() -> None:
            with httpx.Client(timeout=60) as c:
                while not stop.is_set():
                    answers.append(c.get(b + "/layers/sierra").status_code)

        threads = [threading.Thread(target=write), threading.Thread(target=read)]
        for t in threads:
            t.start()
        t0 = time.monotonic()
        while len(acked) < 30 and time.monotonic() - t0 < 60:
            time.sleep(0.05)
        os.kill(pa.pid, signal.SIGKILL)
        time.sleep(1.0)
        stop.set()
        for t in threads:
            t.join(30)
        assert len(acked) >= 30 and answers and set(answers) == {200}, (len(acked), set(answers))
        for x, version, value in acked:
            t = store.get_dem("sierra", 14, x, 200, version=version)
            assert t is not None and float(t.heights()[0, 0]) == value, (x, version)
        versions = [v for _, v, _ in acked]
        assert versions == sorted(versions) and len(set(versions)) == len(versions)
        assert _get(b).status_code == 200
    store.close()


def test_a_database_restart_is_a_503_with_retry_after_and_the_replica_recovers(tmp_path) -> None:
    """On a cluster of its own (stopped and started here)."""
    if pg.server() is None:
        pytest.skip(pg.WHY)
    cluster = pg.Cluster()
    try:
        url = cluster.url
        assert _cli("ingest", "--demo", "--store", url, "--layer", "sierra", "--zooms", "10-11") == 0
        with server_process(url, ENV, ("--no-demo",)) as (_, base):
            assert _get(base).status_code == 200
            cluster.stop()
            for path in (TILE, "/readyz", "/layers/sierra"):
                r = _get(base, path)
                assert r.status_code == 503 and "retry-after" in r.headers, (path, r.status_code, r.text)
                assert "detail" in r.json()
            cluster.start()
            t0 = time.monotonic()
            while _get(base, "/readyz").status_code != 200:
                assert time.monotonic() - t0 < 20, "the replica did not recover"
                time.sleep(0.2)
            assert _get(base).status_code == 200
    finally:
        cluster.remove()


def test_batch_workers_shade_a_layer_of_the_database_that_the_replicas_then_serve(capsys, db, tmp_path) -> None:
    """``terrashade tiles --store postgresql://… --workers 1``: a Dask worker reads the layer from the
    database and caches what it makes there; a replica then serves those tiles from the cache, the same
    bytes as the command line in this process."""
    w, s, e, n = grid.bounds(Z, X, Y)
    argv = ["tiles", "--store", db, "--layer", "sierra", "--product", "svf", "--zooms", str(Z),
            f"--bbox={w + 1e-4},{s + 1e-4},{e - 1e-4},{n - 1e-4}", "--directions", "8", "--radius", "2001", "-q"]
    with TileStore(db) as st:
        before = st.result_count()
    code, out, err = run(capsys, *argv, "-o", str(tmp_path / "dask.mbtiles"), "--workers", "1")
    assert code == 0, err
    assert "0 from the cache" in out and "Dask, 1 worker" in out
    with TileStore(db) as st:
        assert st.result_count() > before  # written by the worker, into the shared store
    code, out, err = run(capsys, *argv, "-o", str(tmp_path / "here.mbtiles"), "--no-cache")
    assert code == 0, err
    dask, here = (archives.read_tile(tmp_path / f"{n}.mbtiles", Z, X, Y) for n in ("dask", "here"))
    assert dask is not None and dask == here
    code, out, _ = run(capsys, *argv, "-o", str(tmp_path / "again.mbtiles"))
    assert code == 0 and "1 from the cache" in out  # what the worker cached is every process's


def test_writers_on_two_replicas_lose_nothing_and_versions_stay_strictly_increasing(db) -> None:
    from terrashade.tiles import codecs

    with server_process(db, ENV, ("--no-demo",)) as (_, a), server_process(db, ENV, ("--no-demo",)) as (_, b):
        acked: dict[str, list[tuple[int, int]]] = {a: [], b: []}

        def write(base: str, x0: int) -> None:
            with httpx.Client(timeout=30) as c:
                for i in range(25):
                    h = np.full((256, 256), float(i), np.float32)
                    r = c.put(base + f"/layers/sierra/dem/15/{x0 + i}/300", content=codecs.encode(h, "float32"),
                              params={"encoding": "float"}, headers=AUTH)
                    assert r.status_code == 201, r.text
                    acked[base].append((x0 + i, int(r.json()["version"])))

        threads = [threading.Thread(target=write, args=(a, 1000)), threading.Thread(target=write, args=(b, 2000))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(120)
        versions = [v for base in (a, b) for _, v in acked[base]]
        assert len(versions) == 50 and len(set(versions)) == 50  # strictly increasing: no two writes share one
        for base in (a, b):
            assert [v for _, v in acked[base]] == sorted(v for _, v in acked[base])
        with TileStore(db) as st:
            for base in (a, b):
                for x, v in acked[base]:
                    assert st.get_dem("sierra", 15, x, 300, version=v) is not None
