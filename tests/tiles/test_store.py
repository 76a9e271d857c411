"""The tile store: versions, atomic validated writes, crash safety, invalidation, HF log-SH cache."""

from __future__ import annotations

import contextlib
import errno
import json
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from tests.conftest import ROOT
from tiles import codecs, grid
from tiles.errors import DiskFull, HeightsOutOfRange, StoreBusy, StoreError, TileError, TileNotFound, WrongTileShape
from tiles.store import TileStore, params_hash, result_key, sphere_box, tile_box, window_box


@pytest.fixture
def store(tmp_path) -> TileStore:
    s = TileStore(tmp_path / "s.sqlite")
    s.create_layer("dem", tile_size=256)
    return s


def _tile(v: float) -> np.ndarray:
    return np.full((256, 256), v, np.float32) + np.arange(256, dtype=np.float32)[None, :] * 0.5


def test_wal_mode_and_versions_are_monotonic(store) -> None:
    con = sqlite3.connect(store.path)
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    v1 = store.put_dem("dem", 5, 3, 4, _tile(100))
    v2 = store.put_dem("dem", 5, 3, 4, _tile(200))
    v3 = store.put_dem("dem", 5, 4, 4, _tile(300))
    assert v1 < v2 < v3 == store.clock
    assert store.get_dem("dem", 5, 3, 4).version == v2
    assert np.array_equal(store.dem_heights("dem", 5, 3, 4), _tile(200))
    assert np.array_equal(store.get_dem("dem", 5, 3, 4, version=v1).heights(), _tile(100))
    assert store.dem_tiles("dem") == [(5, 3, 4), (5, 4, 4)]


def test_delete_is_a_tombstone_version_and_prune_keeps_the_newest(store) -> None:
    for v in (1, 2, 3):
        store.put_dem("dem", 5, 3, 4, _tile(v))
    box = tile_box(5, 3, 4)
    before = store.dem_version("dem", box)
    assert store.prune("dem", keep=1) == 2
    assert store.dem_version("dem", box) == before
    dv = store.delete_dem("dem", 5, 3, 4)
    assert store.get_dem("dem", 5, 3, 4) is None and store.dem_version("dem", box) == dv > before
    assert store.dem_tiles("dem") == []
    with pytest.raises(TileNotFound):
        store.delete_dem("dem", 5, 3, 4)


def test_unchanged_heights_are_not_rewritten(store) -> None:
    v = store.put_dem("dem", 5, 3, 4, _tile(7))
    assert store.put_dem("dem", 5, 3, 4, _tile(7), skip_unchanged=True) is None
    # the same heights in another encoding: _tile(7) is a multiple of 0.5 m, which Terrain-RGB's
    # 0.1 m steps hold exactly, so the bytes decode to the heights stored and nothing is written
    b = codecs.encode(_tile(7), "mapbox")
    assert np.array_equal(codecs.decode(b, "mapbox"), _tile(7))
    assert store.put_dem("dem", 5, 3, 4, b, "mapbox", skip_unchanged=True) is None
    assert store.clock == v
    # heights that Terrain-RGB rounds (0.03 m off its steps) are a change: a new version
    off = _tile(7) + np.float32(0.03)
    w = store.put_dem("dem", 5, 3, 4, off)
    assert store.put_dem("dem", 5, 3, 4, codecs.encode(off, "mapbox"), "mapbox", skip_unchanged=True) == w + 1
    assert store.clock == w + 1 and np.array_equal(store.dem_heights("dem", 5, 3, 4), _tile(7))


@pytest.mark.parametrize("bad", [
    lambda: codecs.encode(_tile(1), "mapbox")[:500],
    lambda: b"not an image",
    lambda: codecs.encode(np.zeros((512, 512)), "mapbox"),
])
def test_bad_tiles_write_nothing(store, bad) -> None:
    clock = store.clock
    with pytest.raises((codecs.CorruptTile, WrongTileShape, codecs.HeightsOutOfRange, ValueError)):
        store.put_dem("dem", 5, 3, 4, bad(), "mapbox")
    assert store.clock == clock and store.dem_tiles("dem") == []


@pytest.mark.parametrize("value", [np.nan, 9500.0, -13000.0])
def test_bad_heights_write_nothing(store, value) -> None:
    h = _tile(0)
    h[10, 10] = value
    with pytest.raises(HeightsOutOfRange):
        store.put_dem("dem", 5, 3, 4, h)
    with pytest.raises(grid.TileOutOfGrid):
        store.put_dem("dem", 5, 32, 4, _tile(0))
    assert store.clock == 0 and store.dem_tiles("dem") == []


def test_bad_layers_names_and_files(tmp_path, store) -> None:
    with pytest.raises(TileNotFound):
        store.put_dem("nope", 1, 0, 0, _tile(0))
    with pytest.raises(ValueError, match="name"):
        store.create_layer("../etc")
    with pytest.raises(ValueError, match="exists"):
        store.create_layer("dem", tile_size=512, exist_ok=True)
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match="not a terrashade tile store"):
        TileStore(junk)
    with pytest.raises(StoreError, match="no tile store"):
        TileStore(tmp_path / "missing.sqlite", create=False)


def test_a_failed_bulk_write_leaves_nothing(store) -> None:
    with pytest.raises(HeightsOutOfRange):
        with store.bulk() as w:
            w.put_dem("dem", 5, 3, 4, _tile(1))
            w.put_dem("dem", 5, 4, 4, _tile(np.nan))
    assert store.dem_tiles("dem") == [] and store.clock == 0


WRITER = r"""
import sys, numpy as np
sys.path.insert(0, sys.argv[2])
from tiles.store import TileStore
s = TileStore(sys.argv[1])
s.create_layer("dem", exist_ok=True)
i = 0
while True:
    x, y = i % 64, i // 64 % 64
    v = s.put_dem("dem", 6, x, y, np.full((256, 256), float(i % 5000), np.float32) + np.float32(i % 7))
    print(f"{x} {y} {v} {i}", flush=True)
    i += 1
"""


def test_killed_writer_loses_no_acknowledged_write(tmp_path) -> None:
    """SIGKILL a writer mid-stream: the store reopens sound, with every acknowledged write."""
    path = tmp_path / "crash.sqlite"
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    proc = subprocess.Popen([sys.executable, str(script), str(path), str(ROOT)], stdout=subprocess.PIPE, text=True)
    acked = []
    t0 = time.time()
    try:
        while len(acked) < 40 and time.time() - t0 < 60:
            line = proc.stdout.readline()
            if not line:
                break
            acked.append(tuple(int(v) for v in line.split()))
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert len(acked) >= 40, "the writer did not get going"
    s = TileStore(path)
    assert s.integrity_check() == "ok"
    for x, y, v, i in acked:
        t = s.get_dem("dem", 6, x, y, version=v)
        assert t is not None, f"acknowledged write {i} (version {v}) lost"
        assert float(t.heights()[0, 0]) == float(i % 5000) + i % 7
    assert s.clock >= acked[-1][2]


def _cache(store, layer, z, x, y, halo_px, *, scene=None, product="svf") -> str:
    box = window_box(z, x, y, 256, halo_px)
    inputs = {"dem": store.dem_version(layer, box, max_zoom=z), "blockers": 0}
    key = result_key(layer, z, x, y, product, params_hash({"p": 1}), inputs, "test")
    store.put_result(key, layer=layer, z=z, x=x, y=y, product=product, phash="p", inputs=inputs,
                     code_version="test", media_type="image/png", data=b"tile", window=box, scene=scene,
                     scene_version=store.blockers_head(scene) if scene else 0)
    return key


def test_dem_invalidation_is_exactly_the_windows_that_meet_the_tile(store) -> None:
    """Results at z = 8 (halo 100 px) and z = 9, 7; a change at 8/20/20 stales, by brute force, those
    at zoom >= 8 whose window box meets the tile's box, and nothing else."""
    for x in range(18, 23):
        for y in range(18, 23):
            store.put_dem("dem", 8, x, y, _tile(x + y))
    keys = {}
    for z, rng_ in ((8, range(17, 24)), (9, range(38, 44)), (7, range(9, 12))):
        for x in rng_:
            for y in rng_:
                keys[(z, x, y)] = _cache(store, "dem", z, x, y, 100)
    assert store.stale_for_dem("dem", 8, 20, 20) == []  # nothing shaded from older data yet
    store.put_dem("dem", 8, 20, 20, _tile(1000))
    got = {(r.z, r.x, r.y) for r in store.stale_for_dem("dem", 8, 20, 20)}
    tb = tile_box(8, 20, 20)
    want = set()
    for (z, x, y) in keys:
        wb = window_box(z, x, y, 256, 100)
        if z >= 8 and wb[0] < tb[2] and wb[2] > tb[0] and wb[1] < tb[3] and wb[3] > tb[1]:
            want.add((z, x, y))
    assert got == want and len(want) == 9 + 16  # 3 x 3 at z8 (100 px < a tile); at z9 the children and their ring
    # a fresh result keyed on the new version is a new key; the stale ones are purged
    new_key = _cache(store, "dem", 8, 20, 20, 100)
    assert new_key != keys[(8, 20, 20)] and store.get_result(new_key) is not None
    n = store.result_count()
    assert store.purge(r.key for r in store.stale_for_dem("dem", 8, 20, 20)) == len(want)
    assert store.result_count() == n - len(want)
    # untouched results keep their keys: same effective versions
    far = window_box(8, 17, 17, 256, 100)
    assert result_key("dem", 8, 17, 17, "svf", params_hash({"p": 1}),
                      {"dem": store.dem_version("dem", far, max_zoom=8), "blockers": 0}, "test") == keys[(8, 17, 17)]


def test_blocker_invalidation_uses_old_and_new_footprints(store) -> None:
    z = 12
    zz, x0, y0 = grid.tile_for(11.0, 47.0, z)
    keys = {(x, y): _cache(store, "dem", z, x, y, 50, scene="airport") for x in range(x0 - 3, x0 + 4)
            for y in range(y0 - 3, y0 + 4)}
    old = sphere_box(11.0, 47.0, 300.0)
    new = sphere_box(11.1, 47.0, 300.0)  # 7.6 km east
    store.put_blockers("airport", [{"id": "a1", "lon": 11.1, "lat": 47.0, "height_m": 900, "radius_m": 6}],
                       [old, new])
    got = {(r.x, r.y) for r in store.stale_for_blockers("airport", [old, new])}
    want = set()
    for (x, y) in keys:
        wb = window_box(z, x, y, 256, 50)
        if any(wb[0] < b[2] and wb[2] > b[0] and wb[1] < b[3] and wb[3] > b[1] for b in (old, new)):
            want.add((x, y))
    assert got == want and (x0, y0) in got
    _, nx, _ = grid.tile_for(11.1, 47.0, z)
    assert any(x == nx for x, _ in got)
    assert store.get_blockers("airport")[1][0]["id"] == "a1"
    assert store.stale_for_blockers("other", [old]) == []


def test_hf_logsh_cache_is_tied_to_the_dem_version(store) -> None:
    v = store.put_dem("dem", 5, 3, 4, _tile(1))
    a = np.random.default_rng(0).normal(size=(16, 256, 256)).astype(np.float32)
    store.put_array("dem", 5, 3, 4, "p", v, a)
    assert np.array_equal(store.get_array("dem", 5, 3, 4, "p", v), a)
    assert store.get_array("dem", 5, 3, 4, "p", v + 1) is None
    assert store.get_array("dem", 5, 3, 4, "q", v) is None
    with pytest.raises(ValueError, match="bands, rows, cols"):
        store.put_array("dem", 5, 3, 4, "p", v, a[0])


def test_threads_share_a_store(store) -> None:
    from concurrent.futures import ThreadPoolExecutor

    def put(i: int) -> int:
        return store.put_dem("dem", 6, i, 0, _tile(i))

    with ThreadPoolExecutor(4) as ex:
        versions = list(ex.map(put, range(16)))
    assert sorted(versions) == list(range(1, 17))
    assert len(store.dem_tiles("dem")) == 16


def test_layer_summary(store) -> None:
    assert store.layer_summary("dem") == {"tiles": 0, "minzoom": None, "maxzoom": None, "bounds": None,
                                          "version": 0, "heights": None}
    store.put_dem("dem", 8, 20, 20, _tile(1))
    v = store.put_dem("dem", 9, 40, 41, _tile(1))  # a child of 8/20/20: inside its bounds
    s = store.layer_summary("dem")
    assert s["tiles"] == 2 and (s["minzoom"], s["maxzoom"]) == (8, 9) and s["version"] == v
    w, so, e, n = grid.bounds(8, 20, 20)
    assert s["bounds"] == pytest.approx([w, so, e, n], abs=1e-9)
    h = _tile(1)
    assert s["heights"] == pytest.approx([float(np.nanmin(h)), float(np.nanmax(h))])  # the layer's relief
    assert json.loads(json.dumps(s)) == s  # JSON-ready for the service
    # deleted tiles leave the summary; the newest live version is reported
    store.delete_dem("dem", 9, 40, 41)
    s = store.layer_summary("dem")
    assert s["tiles"] == 1 and (s["minzoom"], s["maxzoom"]) == (8, 8) and s["version"] == v - 1
    with pytest.raises(TileNotFound):
        store.layer_summary("nope")


def test_the_caches_are_bounded_oldest_first(tmp_path) -> None:
    s = TileStore(tmp_path / "c.sqlite", cache_mb=1.0)  # 1 MiB
    s.create_layer("dem")
    keys = []
    for i in range(40):
        box = window_box(8, 20 + i % 5, 20, 256, 10)
        k = result_key("dem", 8, 20 + i, 20, "svf", "p", {"dem": 0, "blockers": 0, "i": i}, "c")
        s.put_result(k, layer="dem", z=8, x=20 + i % 5, y=20, product="svf", phash="p", inputs={"dem": 0},
                     code_version="c", media_type="image/png", data=bytes([i]) * 60_000, window=box)
        keys.append(k)
    assert s.cache_bytes() <= 1 << 20
    assert s.get_result(keys[-1]) is not None and s.get_result(keys[0]) is None  # the oldest went first
    a = np.zeros((16, 256, 256), np.float32)
    s.put_array("dem", 8, 20, 20, "p", 1, a)  # 4 MiB, more than the whole cache: everything goes
    assert s.cache_bytes() <= 1 << 20 and s.get_array("dem", 8, 20, 20, "p", 1) is None
    assert s.evict(1 << 20) == 0
    assert s.integrity_check() == "ok"
    with pytest.raises(ValueError, match="cache size"):
        TileStore(tmp_path / "d.sqlite", cache_mb=-1)


def test_the_caches_keep_what_is_read(tmp_path) -> None:
    """Eviction went by creation time, so the most requested tiles, made first, went first and were
    shaded again (1.5 s warm answers in the soak). Reads now count: the least recently used go."""
    s = TileStore(tmp_path / "c.sqlite", cache_mb=1.0)
    s.create_layer("dem")
    keys = []
    for i in range(40):
        k = result_key("dem", 8, 20 + i, 20, "svf", "p", {"dem": 0, "blockers": 0, "i": i}, "c")
        s.put_result(k, layer="dem", z=8, x=20 + i, y=20, product="svf", phash="p", inputs={"dem": 0},
                     code_version="c", media_type="image/png", data=bytes([i]) * 60_000,
                     window=window_box(8, 20 + i, 20, 256, 10))
        keys.append(k)
        assert s.get_result(keys[0]) is not None  # the first, read after every write: never evicted
    assert s.cache_bytes() <= 1 << 20 and s.get_result(keys[1]) is None
    other = TileStore(tmp_path / "c.sqlite")  # another process's view: the read times are in the store
    assert other._conn().execute("SELECT used FROM results WHERE key = ?", (keys[0],)).fetchone()[0] is not None


@pytest.fixture
def locker(store):
    """A second connection to ``store``'s file, closed after the test whatever happens."""
    con = sqlite3.connect(store.path, isolation_level=None, timeout=0)
    try:
        yield con
    finally:
        with contextlib.suppress(sqlite3.ProgrammingError):  # the test closed it already
            if con.in_transaction:
                con.execute("ROLLBACK")
        con.close()


def test_a_write_lock_held_elsewhere_is_store_busy(tmp_path, store, locker) -> None:
    """Another writer holds the lock past the busy timeout: every write is StoreBusy (a StoreError,
    the message as before); reads go on (WAL)."""
    store.put_dem("dem", 5, 3, 4, _tile(1))
    quick = TileStore(store.path, timeout_s=0.05)
    locker.execute("BEGIN IMMEDIATE")
    writes = [lambda: quick.put_dem("dem", 5, 3, 4, _tile(2)), lambda: quick.create_layer("other"),
              lambda: quick.put_blockers("airport", [], []), lambda: quick.prune("dem")]
    for write in writes:
        with pytest.raises(StoreBusy, match="busy or read-only") as info:
            write()
        assert isinstance(info.value, StoreError) and str(store.path) in str(info.value)
    assert quick.get_dem("dem", 5, 3, 4).version == 1 and quick.clock == 1
    locker.execute("ROLLBACK")
    assert quick.put_dem("dem", 5, 3, 4, _tile(2)) == 2  # free again: nothing was left half-done


def test_an_exclusive_lock_makes_reads_store_busy_too(tmp_path, store, locker) -> None:
    """A connection in exclusive locking mode (a maintenance job, a foreign tool) blocks reads: plain
    SELECTs and opening the store are StoreBusy, not bare sqlite3 errors or "not a tile store"."""
    store.put_dem("dem", 5, 3, 4, _tile(1))
    store.close()  # WAL readers hold a shared lock; the next read opens a fresh connection
    locker.execute("PRAGMA locking_mode=EXCLUSIVE")
    locker.execute("BEGIN EXCLUSIVE")
    store.timeout_s = 0.05
    reads = [lambda: store.clock, store.layers, lambda: store.get_dem("dem", 5, 3, 4),
             lambda: store.dem_tiles("dem"), lambda: store.get_result("k"), lambda: store.blockers_head("a"),
             lambda: TileStore(store.path, timeout_s=0.05)]
    for read in reads:
        with pytest.raises(StoreBusy, match="busy or read-only"):
            read()
    assert store.ping() is False
    locker.execute("COMMIT")
    locker.close()  # the exclusive lock goes with the connection
    assert store.ping() and store.clock == 1 and store.get_dem("dem", 5, 3, 4) is not None


def _limit_pages(con: sqlite3.Connection, extra: int) -> None:
    """Let SQLite grow the file by ``extra`` pages at most: past them it answers SQLITE_FULL, as on a full disk."""
    (pages,) = con.execute("PRAGMA page_count").fetchone()
    con.execute(f"PRAGMA max_page_count = {pages + extra}").fetchone()


def test_a_full_disk_is_disk_full_and_writes_nothing(store) -> None:
    v = store.put_dem("dem", 5, 3, 4, _tile(1))
    _limit_pages(store._conn(), 2)
    noisy = np.random.default_rng(0).normal(1000.0, 50.0, (256, 256)).astype(np.float32)  # 256 KiB, ~64 pages
    with pytest.raises(DiskFull, match="disk is full") as info:
        store.put_dem("dem", 5, 4, 4, noisy)
    err = info.value
    assert err.path == str(store.path) and str(store.path) in str(err)
    assert isinstance(err, TileError) and isinstance(err, OSError) and err.errno == errno.ENOSPC
    assert isinstance(err.__cause__, sqlite3.OperationalError)
    with pytest.raises(DiskFull):  # the result cache too
        store.put_result("k", layer="dem", z=5, x=4, y=4, product="svf", phash="p", inputs={"dem": v},
                         code_version="t", media_type="image/png", data=noisy.tobytes(),
                         window=tile_box(5, 4, 4))
    assert store.clock == v and store.dem_tiles("dem") == [(5, 3, 4)] and store.result_count() == 0
    store._conn().execute("PRAGMA max_page_count = 1073741823").fetchone()  # space again
    assert store.put_dem("dem", 5, 4, 4, noisy) == v + 1 and store.integrity_check() == "ok"


def test_busy_and_full_are_told_apart_from_other_sqlite_errors(tmp_path) -> None:
    from tiles.store import _store_error

    assert isinstance(_store_error(tmp_path, sqlite3.OperationalError("database is locked")), StoreBusy)
    assert isinstance(_store_error(tmp_path, sqlite3.OperationalError("database or disk is full")), DiskFull)
    assert _store_error(tmp_path, sqlite3.OperationalError("no such table: x")) is None
    s = TileStore(tmp_path / "s.sqlite")
    with pytest.raises(sqlite3.OperationalError, match="no such table"):  # a bug stays a bug
        s._conn().execute("SELECT * FROM no_such_table")

