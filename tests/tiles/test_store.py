"""The tile store: versions, atomic validated writes, crash safety, invalidation, HF log-SH cache."""

from __future__ import annotations

import contextlib
import errno
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from terrashade.tiles.errors import DiskFull, StoreBusy, StoreError, TileError, TileNotFound
from terrashade.tiles.store import TileStore, tile_box
from tests.conftest import ROOT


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


WRITER = r"""
import sys, numpy as np
sys.path.insert(0, sys.argv[2])
from terrashade.tiles.store import TileStore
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
    from terrashade.tiles.store.sqlite import _store_error

    assert isinstance(_store_error(tmp_path, sqlite3.OperationalError("database is locked")), StoreBusy)
    assert isinstance(_store_error(tmp_path, sqlite3.OperationalError("database or disk is full")), DiskFull)
    assert _store_error(tmp_path, sqlite3.OperationalError("no such table: x")) is None
    s = TileStore(tmp_path / "s.sqlite")
    with pytest.raises(sqlite3.OperationalError, match="no such table"):  # a bug stays a bug
        s._conn().execute("SELECT * FROM no_such_table")

