"""The SQLite foundation of the tile store: one file in WAL mode, a connection per thread, one
``BEGIN IMMEDIATE`` transaction per write, one store-wide clock, and the schema every aggregate's
tables live in (``tiles/store/dem.py``, ``blockers.py``, ``results.py``, ``arrays.py``, ``jobs.py``).

Durability: every write is one transaction, validated before it starts (tiles are decoded, heights
range-checked), with ``synchronous=FULL``: an acknowledged write survives a crash, an interrupted one
leaves nothing.
"""

from __future__ import annotations

import contextlib
import sqlite3
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from terrashade.tiles.errors import DiskFull, StoreBusy, StoreError, is_disk_full
from terrashade.tiles.store.base import SCHEMA_VERSION, StoreBase

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS layers (
    name TEXT PRIMARY KEY, tile_size INTEGER NOT NULL, encoding TEXT NOT NULL,
    attrs TEXT NOT NULL DEFAULT '{}', created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS dem_tiles (
    layer TEXT NOT NULL REFERENCES layers(name) ON DELETE CASCADE,
    z INTEGER NOT NULL, x INTEGER NOT NULL, y INTEGER NOT NULL, version INTEGER NOT NULL,
    encoding TEXT, data BLOB, sha256 TEXT, deleted INTEGER NOT NULL DEFAULT 0,
    minx REAL NOT NULL, miny REAL NOT NULL, maxx REAL NOT NULL, maxy REAL NOT NULL,
    created REAL NOT NULL, PRIMARY KEY (layer, z, x, y, version));
CREATE INDEX IF NOT EXISTS dem_tiles_box ON dem_tiles (layer, minx, maxx);
CREATE TABLE IF NOT EXISTS blocker_sets (
    scene TEXT NOT NULL, version INTEGER NOT NULL, spheres TEXT NOT NULL,
    minx REAL, miny REAL, maxx REAL, maxy REAL, created REAL NOT NULL,
    PRIMARY KEY (scene, version));
CREATE TABLE IF NOT EXISTS results (
    id INTEGER PRIMARY KEY, key TEXT NOT NULL UNIQUE, layer TEXT NOT NULL,
    z INTEGER NOT NULL, x INTEGER NOT NULL, y INTEGER NOT NULL, product TEXT NOT NULL,
    params_hash TEXT NOT NULL, inputs TEXT NOT NULL, code_version TEXT NOT NULL, scene TEXT,
    dem_version INTEGER NOT NULL, blockers_version INTEGER NOT NULL,
    media_type TEXT NOT NULL, data BLOB NOT NULL, created REAL NOT NULL);
CREATE INDEX IF NOT EXISTS results_tile ON results (layer, z, x, y);
CREATE VIRTUAL TABLE IF NOT EXISTS results_box USING rtree(id, minx, maxx, miny, maxy);
CREATE TABLE IF NOT EXISTS jobs (id TEXT PRIMARY KEY, doc TEXT NOT NULL, updated REAL NOT NULL);
CREATE TABLE IF NOT EXISTS hf_logsh (
    layer TEXT NOT NULL, z INTEGER NOT NULL, x INTEGER NOT NULL, y INTEGER NOT NULL,
    params_hash TEXT NOT NULL, dem_version INTEGER NOT NULL, data BLOB NOT NULL, created REAL NOT NULL,
    PRIMARY KEY (layer, z, x, y, params_hash));
"""

_ADDED_COLUMNS = (("dem_tiles", "hmin", "REAL"), ("dem_tiles", "hmax", "REAL"),
                  ("results", "sun_az", "REAL"), ("results", "sun_el", "REAL"),
                  ("results", "used", "REAL"), ("hf_logsh", "used", "REAL"))
"""Columns added after schema 1's first release (``ALTER TABLE`` on open): a DEM tile's height
range, the sun a cached result was shaded with (for blocker sun-shadow invalidation), when a cached
entry was last read (eviction goes least recently used first)."""

_BUSY_CODES = (sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED, sqlite3.SQLITE_READONLY)


def _store_error(path: str | Path, exc: sqlite3.Error) -> StoreBusy | DiskFull | None:
    """The error of ours that a SQLite error on the store at ``path`` means: :class:`DiskFull`
    for a full disk, :class:`StoreBusy` for a lock held past the busy timeout or a read-only file,
    None for anything else (a bug, a damaged file: the SQLite error stands)."""
    if is_disk_full(exc):
        return DiskFull(path, str(exc))
    code = getattr(exc, "sqlite_errorcode", None)
    if isinstance(code, int):
        busy = code & 0xFF in _BUSY_CODES
    else:  # raised without a code (by Python code, not SQLite): go by SQLite's wording
        busy = any(w in str(exc) for w in ("database is locked", "database table is locked", "readonly database"))
    return StoreBusy(f"tile store {path} is busy or read-only ({exc})") if busy else None


class _Connection(sqlite3.Connection):
    """A store connection: a statement that meets a locked or read-only store raises
    :class:`StoreBusy`, one that meets a full disk :class:`DiskFull` (reads as well as writes)."""

    store_path: Path = Path()

    def execute(self, sql: str, parameters: Any = (), /) -> sqlite3.Cursor:
        try:
            return super().execute(sql, parameters)
        except sqlite3.OperationalError as exc:
            err = _store_error(self.store_path, exc)
            if err is None:
                raise
            raise err from exc

    def executemany(self, sql: str, parameters: Any, /) -> sqlite3.Cursor:
        try:
            return super().executemany(sql, parameters)
        except sqlite3.OperationalError as exc:
            err = _store_error(self.store_path, exc)
            if err is None:
                raise
            raise err from exc


class SqliteBase(StoreBase):
    """The SQLite engine: one file in WAL mode, a connection per thread, ``BEGIN IMMEDIATE`` writes."""

    def __init__(self, path: str | Path, *, create: bool = True, timeout_s: float = 30.0,
                 cache_mb: float | None = None, keep_blocker_versions: int = 16, keep_dem_versions: int = 16) -> None:
        self.path = Path(path)
        self.location = str(self.path)
        self.timeout_s = timeout_s
        self._options(cache_mb, keep_blocker_versions, keep_dem_versions)
        self._local = threading.local()
        if not self.path.exists() and not create:
            raise StoreError(f"no tile store at {self.path}")
        if self.path.is_dir():
            raise StoreError(f"{self.path} is a directory, not a tile store")
        try:
            con = self._conn()
            version = con.execute("SELECT value FROM meta WHERE key = 'schema'").fetchone() if self._has_meta(con) \
                else None
            if version is None:
                with self._tx() as c:
                    self._create_tables(c)
                    c.execute("INSERT OR IGNORE INTO meta VALUES ('schema', ?), ('clock', '0')", (str(SCHEMA_VERSION),))
                    c.execute("INSERT OR IGNORE INTO meta VALUES ('identity', ?)", (uuid.uuid4().hex,))
            elif int(version[0]) > SCHEMA_VERSION:
                raise StoreError(f"{self.path} has store schema {version[0]}; this terrashade reads up to "
                                 f"{SCHEMA_VERSION}")
            elif con.execute("SELECT 1 FROM sqlite_master WHERE name = 'jobs'").fetchone() is None:
                with self._tx() as c:  # a store from before the jobs table: add what is missing
                    self._create_tables(c)
            self._migrate()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path} is not a terrashade tile store ({exc})") from exc
        self.identity = self._read_identity()

    def _migrate(self) -> None:
        """Add what stores made by older terrashade versions lack (columns, the identity)."""
        con = self._conn()
        cols = {t: {r[1] for r in con.execute(f"PRAGMA table_info({t})")} for t in ("dem_tiles", "results", "hf_logsh")}
        todo = [f"ALTER TABLE {t} ADD COLUMN {c} {kind}" for t, c, kind in _ADDED_COLUMNS if c not in cols[t]]
        has_id = con.execute("SELECT 1 FROM meta WHERE key = 'identity'").fetchone() is not None
        if not todo and has_id:
            return
        with self._tx() as c:
            for stmt in todo:
                c.execute(stmt)
            c.execute("INSERT OR IGNORE INTO meta VALUES ('identity', ?)", (uuid.uuid4().hex,))

    @staticmethod
    def _create_tables(con: sqlite3.Connection) -> None:
        """Create what :data:`_SCHEMA` declares and the store lacks (every statement is IF NOT EXISTS)."""
        for stmt in _SCHEMA.split(";"):
            if stmt.strip():
                con.execute(stmt)

    @staticmethod
    def _has_meta(con: sqlite3.Connection) -> bool:
        return con.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'meta'").fetchone() is not None

    def _conn(self) -> sqlite3.Connection:
        con = getattr(self._local, "con", None)
        if con is None:
            con = sqlite3.connect(self.path, timeout=self.timeout_s, isolation_level=None, factory=_Connection)
            con.store_path = self.path
            try:
                con.execute("PRAGMA journal_mode=WAL")
                con.execute("PRAGMA synchronous=FULL")
                con.execute("PRAGMA foreign_keys=ON")
            except BaseException:
                con.close()
                raise
            self._local.con = con
        return con

    def close(self) -> None:
        """Close this thread's connection."""
        con = getattr(self._local, "con", None)
        if con is not None:
            con.close()
            self._local.con = None

    @contextlib.contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        """One ``BEGIN IMMEDIATE`` transaction: committed when the block succeeds, rolled back when
        it (or the commit) raises. A store that is locked or read-only raises :class:`StoreBusy`,
        a full disk :class:`DiskFull`."""
        con = self._conn()
        try:
            con.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:  # neither busy nor full (those are raised as such): no write starts
            raise StoreError(f"tile store {self.path}: cannot start a write ({exc})") from exc
        try:
            yield con
            con.execute("COMMIT")
        except BaseException:
            with contextlib.suppress(sqlite3.Error):  # SQLite may have rolled back already (a full disk)
                con.rollback()
            raise

    def ping(self) -> bool:
        """Whether the store answers a query."""
        try:
            self._conn().execute("SELECT value FROM meta WHERE key = 'schema'").fetchone()
            return True
        except (sqlite3.Error, StoreError):
            return False

    def integrity_check(self) -> str:
        """SQLite's ``PRAGMA integrity_check`` (``"ok"`` when sound)."""
        return str(self._conn().execute("PRAGMA integrity_check").fetchone()[0])

