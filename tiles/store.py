"""The tile store: DEM tiles, blocker sets and shading results in one SQLite file (WAL mode).

Embedded by default (stdlib :mod:`sqlite3`, no server). What it holds:

* **DEM layers and tiles**, versioned. Every write (a tile put or delete, a blocker change)
  takes the next value of one store-wide clock, so versions are monotonic and comparable. A
  tile's history is kept (``prune`` drops old versions); a delete is a tombstone version.
* **Blocker sets** per scene, versioned, each change with the footprint it touched (the union
  of the old and new spheres' footprints).
* **Results**: encoded tiles keyed by layer, z/x/y, product, parameter hash, input versions and
  code version (:func:`result_key`), each with the EPSG:3857 box of the window it was shaded
  from (tile plus halo), in an R*Tree for invalidation queries.
* **Per-tile arrays** (the HF log-SH, bands without blockers, clear renders) per tile and parameter
  hash, at the DEM version they came from: a blocker change re-runs only blockers and exponentiation.

Input versions of a window are *effective* versions: the newest DEM tile version (or blocker
change) whose box intersects the window. A result therefore stays valid (same key) until
something inside its window changes, and the invalidation queries (:meth:`TileStore.stale_for_dem`,
:meth:`TileStore.stale_for_blockers`) return exactly the cached results whose windows a change
touches.

Durability: every write is one ``BEGIN IMMEDIATE`` transaction, validated before it starts
(tiles are decoded, heights range-checked), with ``synchronous=FULL``: an acknowledged write
survives a crash, an interrupted one leaves nothing.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import re
import sqlite3
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import codecs, grid
from .errors import BadParameter, DiskFull, StoreBusy, StoreError, TileNotFound, WrongTileShape, is_disk_full

SCHEMA_VERSION = 1
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
MAX_ARRAY_BYTES = 256 << 20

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
TOUCH_FLUSH = 1024
"""Reads of cached entries remembered in memory before their times are written (and at each eviction)."""

_DEM_COLUMNS = "layer, z, x, y, version, encoding, data, sha256, deleted, minx, miny, maxx, maxy, created, hmin, hmax"

Box = tuple[float, float, float, float]
"""``(minx, miny, maxx, maxy)`` in EPSG:3857 metres."""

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


@dataclass(frozen=True)
class Layer:
    """A DEM layer: its tile size and the encoding its tiles are kept in."""

    name: str
    tile_size: int
    encoding: str
    attrs: dict


@dataclass(frozen=True)
class DemTile:
    """A stored DEM tile: encoded bytes, their encoding and the tile's version."""

    z: int
    x: int
    y: int
    version: int
    encoding: str
    data: bytes

    def heights(self, size: int | None = None) -> np.ndarray:
        """Decoded heights, float32 metres (NaN = no data)."""
        return codecs.decode(self.data, self.encoding, size=size, allow_nodata=True)


@dataclass(frozen=True)
class StaleResult:
    """A cached result that a change makes stale."""

    key: str
    layer: str
    z: int
    x: int
    y: int
    product: str
    scene: str | None


def check_name(name: object, what: str) -> str:
    """A layer or scene name: 1–64 of letters, digits, ``_ . -``, starting alphanumeric."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise BadParameter(f"{what} name must be 1-64 letters, digits, '_', '.' or '-' (starting with a letter "
                         f"or digit), got {name!r}")
    return name


def params_hash(params: dict) -> str:
    """A stable hash of canonical JSON parameters (sorted keys, no spaces)."""
    text = json.dumps(params, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def result_key(layer: str, z: int, x: int, y: int, product: str, phash: str, inputs: dict,
               code_version: str) -> str:
    """The cache key of a result: a hash of every component."""
    parts = {"layer": layer, "z": z, "x": x, "y": y, "product": product, "params": phash, "inputs": inputs,
             "code": code_version}
    return hashlib.sha256(json.dumps(parts, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def tile_box(z: int, x: int, y: int) -> Box:
    """A tile's EPSG:3857 box."""
    return grid.xy_bounds(z, x, y)


def window_box(z: int, x: int, y: int, size: int, halo_px: int) -> Box:
    """The EPSG:3857 box of a tile grown by ``halo_px`` pixels (its shading window)."""
    minx, miny, maxx, maxy = grid.xy_bounds(z, x, y)
    pad = halo_px * grid.pixel_size_m(z, size)
    return (minx - pad, miny - pad, maxx + pad, maxy + pad)


def sphere_box(lon: float, lat: float, reach_m: float) -> Box:
    """The EPSG:3857 box of the ground a sphere can shade: ``reach_m`` around its centre.

    Web Mercator stretches ground distances by ``1/cos φ``; the box is grown accordingly.
    """
    r, c = grid.lonlat_to_global_pixel(0, np.array([lon]), np.array([lat]), 256)
    res = grid.pixel_size_m(0, 256)
    x = float(c[0]) * res - grid.ORIGIN_SHIFT
    y = grid.ORIGIN_SHIFT - float(r[0]) * res
    pad = reach_m / max(np.cos(np.radians(lat)), 1e-6) * 1.01
    return (x - pad, y - pad, x + pad, y + pad)


def _shift(box: Box, dx: float) -> Box:
    return (box[0] + dx, box[1], box[2] + dx, box[3])


def wrapped_boxes(box: Box) -> list[Box]:
    """A box and, where it passes ±180°, its copy shifted by the world's width (Mercator x wraps)."""
    w = 2.0 * grid.ORIGIN_SHIFT
    out = [box]
    if box[0] < -grid.ORIGIN_SHIFT:
        out.append(_shift(box, w))
    if box[2] > grid.ORIGIN_SHIFT:
        out.append(_shift(box, -w))
    return out


def union_box(boxes: Iterable[Box]) -> Box | None:
    """The box around ``boxes`` (None when there are none)."""
    b = list(boxes)
    if not b:
        return None
    a = np.array(b, dtype=np.float64)
    return (float(a[:, 0].min()), float(a[:, 1].min()), float(a[:, 2].max()), float(a[:, 3].max()))


def content_hash(heights: np.ndarray) -> str:
    """SHA-256 of a tile's float32 heights (NaN canonical): equal heights, equal hash, whatever the
    encoder wrote around them."""
    a = np.ascontiguousarray(np.asarray(heights, dtype=np.float32))
    a = np.where(np.isnan(a), np.float32(np.nan), a)
    return hashlib.sha256(a.tobytes()).hexdigest()


def array_to_bytes(a: np.ndarray) -> bytes:
    """``.npy`` bytes of an array."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
    return buf.getvalue()


def array_from_bytes(b: bytes) -> np.ndarray:
    """The array of ``.npy`` bytes."""
    return np.load(io.BytesIO(b), allow_pickle=False)


class TileStore:
    """A tile store in one SQLite file; safe to share between threads (a connection per thread)."""

    def __init__(self, path: str | Path, *, create: bool = True, timeout_s: float = 30.0,
                 cache_mb: float | None = None, keep_blocker_versions: int = 16, keep_dem_versions: int = 16) -> None:
        self.path = Path(path)
        self.timeout_s = timeout_s
        if keep_blocker_versions < 1 or keep_dem_versions < 1:
            raise BadParameter("keep at least one version")
        self.keep_dem_versions = int(keep_dem_versions)
        """Versions kept per DEM tile (the newest, tombstones included); older ones go with each write."""
        self.keep_blocker_versions = int(keep_blocker_versions)
        """Blocker sets kept per scene (the newest); older ones are deleted with each change."""
        if cache_mb is not None and not (math.isfinite(cache_mb) and cache_mb > 0):
            raise BadParameter(f"cache size must be a positive number of MiB, got {cache_mb}")
        self.cache_limit = None if cache_mb is None else int(cache_mb * (1 << 20))
        """Bytes the result and per-tile array caches may hold together (None: unbounded); LRU first."""
        self._since_check = 0
        self._evict_lock = threading.Lock()
        self._touched: dict[tuple[str, tuple], float] = {}  # ("r", (key,)) | ("h", (layer, z, x, y, phash)) -> time
        self._touch_lock = threading.Lock()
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
        self.identity = self._conn().execute("SELECT value FROM meta WHERE key = 'identity'").fetchone()[0]
        """A random id made with the store: part of every cache key and ETag, so a rebuilt store or
        another store never answers 304 for a tile it did not serve."""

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

    def __enter__(self) -> TileStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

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

    @staticmethod
    def _tick(con: sqlite3.Connection) -> int:
        (clock,) = con.execute("SELECT CAST(value AS INTEGER) + 1 FROM meta WHERE key = 'clock'").fetchone()
        con.execute("UPDATE meta SET value = ? WHERE key = 'clock'", (str(clock),))
        return int(clock)

    @property
    def clock(self) -> int:
        """The newest version handed out."""
        return int(self._conn().execute("SELECT value FROM meta WHERE key = 'clock'").fetchone()[0])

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

    # --- layers ---------------------------------------------------------------------------

    def create_layer(self, name: str, *, tile_size: int = 256, encoding: str = "float32",
                     attrs: dict | None = None, exist_ok: bool = False) -> Layer:
        """Create a DEM layer (tiles of ``tile_size`` kept in ``encoding``)."""
        size, enc = _layer_args(name, tile_size, encoding)
        with self._tx() as con:
            self._create_layer(con, name, size, enc.name, attrs, exist_ok)
        return self.layer(name)

    @staticmethod
    def _create_layer(con: sqlite3.Connection, name: str, size: int, enc: str, attrs: dict | None,
                      exist_ok: bool) -> None:
        row = con.execute("SELECT tile_size, encoding FROM layers WHERE name = ?", (name,)).fetchone()
        if row is not None:
            if not exist_ok:
                raise BadParameter(f"layer {name!r} exists")
            if (row[0], row[1]) != (size, enc):
                raise BadParameter(f"layer {name!r} exists with {row[0]}-px {row[1]} tiles, not {size}-px {enc}")
        else:
            con.execute("INSERT INTO layers VALUES (?, ?, ?, ?, ?)", (name, size, enc, json.dumps(attrs or {}),
                                                                      time.time()))

    def layer(self, name: str) -> Layer:
        """A layer, or :class:`TileNotFound`."""
        row = self._conn().execute("SELECT name, tile_size, encoding, attrs FROM layers WHERE name = ?",
                                   (name,)).fetchone()
        if row is None:
            raise TileNotFound(f"no DEM layer {name!r}")
        return Layer(row[0], int(row[1]), row[2], json.loads(row[3]))

    def layers(self) -> list[Layer]:
        """Every layer."""
        names = [r[0] for r in self._conn().execute("SELECT name FROM layers ORDER BY name")]
        return [self.layer(n) for n in names]

    def layer_summary(self, name: str) -> dict:
        """Zoom range, tile count, newest version, lon/lat bounds and height range (``heights``, None when
        no tile holds data) of a layer's live tiles."""
        self.layer(name)
        rows = self._conn().execute(
            "SELECT z, MIN(minx), MIN(miny), MAX(maxx), MAX(maxy), COUNT(*), MAX(version), MIN(hmin), MAX(hmax) "
            f"FROM ({self._LIVE}) GROUP BY z", (name,)).fetchall()
        if not rows:
            return {"tiles": 0, "minzoom": None, "maxzoom": None, "bounds": None, "version": 0, "heights": None}
        box = union_box((r[1], r[2], r[3], r[4]) for r in rows)
        assert box is not None  # rows is not empty
        w, s = _lonlat_of(box[0], box[1])
        e, n = _lonlat_of(box[2], box[3])
        lo = [r[7] for r in rows if r[7] is not None]
        hi = [r[8] for r in rows if r[8] is not None]
        return {"tiles": sum(r[5] for r in rows), "minzoom": min(r[0] for r in rows),
                "maxzoom": max(r[0] for r in rows), "bounds": [w, s, e, n], "version": max(r[6] for r in rows),
                "heights": [float(min(lo)), float(max(hi))] if lo and hi else None}

    _LIVE = ("SELECT t.* FROM dem_tiles t WHERE t.layer = ? AND t.deleted = 0 AND t.version = "
             "(SELECT MAX(version) FROM dem_tiles u WHERE u.layer = t.layer AND u.z = t.z AND u.x = t.x AND u.y = t.y)")

    # --- DEM tiles ------------------------------------------------------------------------

    def _newest_dem(self, cols: str, layer: str, z: int, x: int, y: int, version: int | None = None,
                    con: sqlite3.Connection | None = None) -> Any:
        """Columns ``cols`` of a tile's newest version (or of ``version``), tombstones included; None when none."""
        q = f"SELECT {cols} FROM dem_tiles WHERE layer = ? AND z = ? AND x = ? AND y = ?"
        args: tuple = (layer, z, x, y)
        if version is not None:
            q += " AND version = ?"
            args += (int(version),)
        return (con if con is not None else self._conn()).execute(q + " ORDER BY version DESC LIMIT 1", args).fetchone()

    def _prepare_dem(self, lay: Layer, data: bytes | np.ndarray, encoding: str | None,
                     allow_nodata: bool) -> tuple[bytes, str, tuple]:
        """Validate a tile; its bytes in the layer's encoding and the hash of the heights they hold
        (nothing is written yet)."""
        if isinstance(data, np.ndarray):
            heights = data.astype(np.float32)
            if heights.shape != (lay.tile_size, lay.tile_size):
                raise WrongTileShape(f"layer {lay.name!r} holds {lay.tile_size}-px tiles, got {heights.shape}")
            codecs.check_heights(heights, allow_nodata=allow_nodata)
            blob = codecs.encode(heights, lay.encoding, allow_nodata=allow_nodata)
            heights = codecs.quantize(heights, lay.encoding).astype(np.float32)
        else:
            if encoding is None:
                raise ValueError("encoded DEM tile bytes need their encoding")
            heights = codecs.decode(data, encoding, size=lay.tile_size, allow_nodata=allow_nodata)
            if codecs.resolve(encoding).name == lay.encoding:
                blob = bytes(data)
            else:
                blob = codecs.encode(heights, lay.encoding, allow_nodata=allow_nodata)
                heights = codecs.quantize(heights, lay.encoding).astype(np.float32)
        ok = heights[np.isfinite(heights)]
        rng = (float(ok.min()), float(ok.max())) if ok.size else (None, None)
        return blob, content_hash(heights), rng

    def _insert_dem(self, con: sqlite3.Connection, layer: str, z: int, x: int, y: int, blob: bytes, digest: str,
                    encoding: str, skip_unchanged: bool, rng: tuple = (None, None)) -> int | None:
        if skip_unchanged:
            row = self._newest_dem("sha256", layer, z, x, y, con=con)
            if row is not None and row[0] == digest:
                return None
        v = self._tick(con)
        con.execute(f"INSERT INTO dem_tiles ({_DEM_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, 0, ?, ?, ?, ?, ?, ?, ?)",
                    (layer, z, x, y, v, encoding, blob, digest, *tile_box(z, x, y), time.time(), *rng))
        self._prune_dem(con, layer, z, x, y)
        return v

    def _prune_dem(self, con: sqlite3.Connection, layer: str, z: int, x: int, y: int) -> None:
        """Delete a tile's versions older than its :attr:`keep_dem_versions` newest (the history is
        bounded: 300 alternating PUTs of one tile kept 409 versions). Every key of a cached result
        holds the newest version of its window, which stays."""
        con.execute("DELETE FROM dem_tiles WHERE layer = ? AND z = ? AND x = ? AND y = ? AND version < ("
                    "SELECT MIN(version) FROM (SELECT version FROM dem_tiles WHERE layer = ? AND z = ? AND x = ? "
                    "AND y = ? ORDER BY version DESC LIMIT ?))",
                    (layer, z, x, y, layer, z, x, y, self.keep_dem_versions))

    def put_dem(self, layer: str, z: int, x: int, y: int, data: bytes | np.ndarray, encoding: str | None = None,
                *, allow_nodata: bool = False, skip_unchanged: bool = False) -> int | None:
        """Store a DEM tile (encoded bytes in ``encoding``, or a heights array); returns its version
        (None when ``skip_unchanged`` and the bytes equal the newest version's).

        The tile is decoded and checked first (size, pixel format, heights); nothing is written
        when a check fails. Bytes in an encoding other than the layer's are re-encoded.
        """
        z, x, y = grid.check_tile(z, x, y)
        lay = self.layer(layer)
        blob, digest, rng = self._prepare_dem(lay, data, encoding, allow_nodata)
        with self._tx() as con:
            return self._insert_dem(con, layer, z, x, y, blob, digest, lay.encoding, skip_unchanged, rng)

    @contextlib.contextmanager
    def bulk(self) -> Iterator[_Bulk]:
        """One transaction for many DEM writes (``put_dem`` as above): all land, or none."""
        with self._tx() as con:
            yield _Bulk(self, con)

    def delete_dem(self, layer: str, z: int, x: int, y: int) -> int:
        """Delete a tile (a tombstone version, so caches see the change); returns that version."""
        z, x, y = grid.check_tile(z, x, y)
        self.layer(layer)
        if self.get_dem(layer, z, x, y) is None:
            raise TileNotFound(f"layer {layer!r} has no tile {z}/{x}/{y}")
        with self._tx() as con:
            v = self._tick(con)
            con.execute(f"INSERT INTO dem_tiles ({_DEM_COLUMNS}) VALUES (?, ?, ?, ?, ?, NULL, NULL, NULL, 1, ?, ?, ?, "
                        "?, ?, NULL, NULL)", (layer, z, x, y, v, *tile_box(z, x, y), time.time()))
            self._prune_dem(con, layer, z, x, y)
        return v

    def get_dem(self, layer: str, z: int, x: int, y: int, version: int | None = None) -> DemTile | None:
        """The newest version of a tile (or the given one), None when absent or deleted."""
        z, x, y = grid.check_tile(z, x, y)
        row = self._newest_dem("version, encoding, data, deleted", layer, z, x, y, version)
        if row is None or row[3]:
            return None
        return DemTile(z, x, y, int(row[0]), row[1], bytes(row[2]))

    def dem_range(self, layer: str, z: int, x: int, y: int) -> tuple[float, float]:
        """``(min, max)`` height of the newest version of a tile, metres (``(0, 0)`` when it is absent
        or holds no data)."""
        row = self._newest_dem("hmin, hmax, deleted", layer, z, x, y)
        if row is None or row[2]:
            return (0.0, 0.0)
        if row[0] is None:  # written before heights ranges were kept
            h = self.dem_heights(layer, z, x, y)
            ok = h[np.isfinite(h)] if h is not None else np.zeros(0)
            return (float(ok.min()), float(ok.max())) if ok.size else (0.0, 0.0)
        return (float(row[0]), float(row[1]))

    def has_dem(self, layer: str, z: int, x: int, y: int) -> bool:
        """Whether the newest version of a tile is live (no blob read)."""
        row = self._newest_dem("deleted", layer, z, x, y)
        return row is not None and not row[0]

    def dem_heights(self, layer: str, z: int, x: int, y: int) -> np.ndarray | None:
        """Decoded heights of the newest version of a tile, or None."""
        t = self.get_dem(layer, z, x, y)
        return None if t is None else t.heights()

    def dem_tiles(self, layer: str, zoom: int | None = None) -> list[tuple[int, int, int]]:
        """``(z, x, y)`` of every live tile of a layer (one zoom, or all), sorted."""
        self.layer(layer)
        q = f"SELECT z, x, y FROM ({self._LIVE})"
        args: tuple = (layer,)
        if zoom is not None:
            q += " WHERE z = ?"
            args += (int(zoom),)
        return [(int(z), int(x), int(y)) for z, x, y in self._conn().execute(q + " ORDER BY z, y, x", args)]

    def fetcher(self, layer: str) -> Callable[[int, int, int], np.ndarray | None]:
        """A ``fetch(z, x, y) -> heights | None`` for :func:`tiles.halo.assemble`, memoised per call."""
        cache: dict[tuple[int, int, int], np.ndarray | None] = {}

        def fetch(z: int, x: int, y: int) -> np.ndarray | None:
            k = (z, x, y)
            if k not in cache:
                cache[k] = self.dem_heights(layer, z, x, y)
            return cache[k]

        return fetch

    def dem_version(self, layer: str, box: Box, max_zoom: int | None = None) -> int:
        """Effective DEM version of a window: the newest tile version (puts and deletes) of zooms
        ``<= max_zoom`` whose box intersects ``box`` (0 when none)."""
        q = ("SELECT MAX(version) FROM dem_tiles WHERE layer = ? AND minx < ? AND maxx > ? AND miny < ? "
             "AND maxy > ?")
        if max_zoom is not None:
            q += " AND z <= ?"
        best = 0
        for b in wrapped_boxes(box):  # a window across the antimeridian meets tiles on the other side
            args: tuple = (layer, b[2], b[0], b[3], b[1]) + (() if max_zoom is None else (int(max_zoom),))
            (v,) = self._conn().execute(q, args).fetchone()
            best = max(best, int(v or 0))
        return best

    def layer_version(self, layer: str) -> int:
        """The newest version of any of a layer's tiles, deletes included (0 when none): it changes
        with every DEM write of the layer and with nothing else (one index look-up)."""
        (v,) = self._conn().execute("SELECT MAX(version) FROM dem_tiles WHERE layer = ?", (layer,)).fetchone()
        return int(v or 0)

    def prune(self, layer: str, keep: int = 1) -> int:
        """Drop all but the newest ``keep`` versions of each tile (tombstones stay); returns rows deleted.

        Effective versions of windows never decrease: the newest version of each tile survives."""
        if keep < 1:
            raise ValueError("keep at least one version")
        with self._tx() as con:
            cur = con.execute(
                "DELETE FROM dem_tiles WHERE layer = ? AND deleted = 0 AND (SELECT COUNT(*) FROM dem_tiles u "
                "WHERE u.layer = dem_tiles.layer AND u.z = dem_tiles.z AND u.x = dem_tiles.x AND u.y = dem_tiles.y "
                "AND u.version > dem_tiles.version) >= ?", (layer, keep))
            return cur.rowcount

    # --- blockers -------------------------------------------------------------------------

    def _newest_blockers(self, cols: str, scene: str, version: int | None = None,
                         con: sqlite3.Connection | None = None) -> Any:
        """Columns ``cols`` of a scene's newest blocker set (or of ``version``); None when none."""
        q = f"SELECT {cols} FROM blocker_sets WHERE scene = ?"
        args: tuple = (scene,)
        if version is not None:
            q += " AND version = ?"
            args += (int(version),)
        return (con if con is not None else self._conn()).execute(q + " ORDER BY version DESC LIMIT 1", args).fetchone()

    def put_blockers(self, scene: str, spheres: list[dict], footprints: Iterable[Box]) -> int:
        """Store a scene's new blocker set; ``footprints`` are the boxes the change touched (old and
        new footprints of every sphere that moved, appeared or went). Returns the new version."""
        return self.edit_blockers(scene, lambda cur: (spheres, list(footprints)))[0]

    def edit_blockers(self, scene: str,
                      edit: Callable[[list[dict]], tuple[list[dict], list[Box]]]) -> tuple[int, list[dict]]:
        """Read-modify-write of a scene's blocker set in one transaction (safe across processes):
        ``edit(current) -> (new set, footprints touched)``; returns ``(new version, new set)``.
        An exception in ``edit`` writes nothing. Versions older than the newest
        ``keep_blocker_versions`` are deleted (renders in flight read the version they were keyed at)."""
        check_name(scene, "scene")
        with self._tx() as con:
            row = self._newest_blockers("spheres", scene, con=con)
            new, fps = edit(json.loads(row[0]) if row else [])
            box = union_box((f[0], f[1], f[2], f[3]) for f in fps)
            v = self._tick(con)
            con.execute("INSERT INTO blocker_sets VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                        (scene, v, json.dumps(new, sort_keys=True), *(box or (None,) * 4), time.time()))
            con.execute("DELETE FROM blocker_sets WHERE scene = ? AND version < (SELECT MIN(version) FROM "
                        "(SELECT version FROM blocker_sets WHERE scene = ? ORDER BY version DESC LIMIT ?))",
                        (scene, scene, self.keep_blocker_versions))
        return v, new

    def get_blockers(self, scene: str, version: int | None = None) -> tuple[int, list[dict]]:
        """``(version, spheres)`` of a scene's newest (or given, while kept) blocker set; ``(0, [])`` when none."""
        row = self._newest_blockers("version, spheres", scene, version)
        if row is None:
            if version is not None:
                raise TileNotFound(f"scene {scene!r} has no blocker version {version} (or no longer keeps it)")
            return 0, []
        return int(row[0]), json.loads(row[1])

    def blockers_head(self, scene: str) -> int:
        """The newest blocker version of a scene (0: none); no set is read."""
        row = self._newest_blockers("version", scene)
        return 0 if row is None else int(row[0])

    def blocker_versions(self, scene: str) -> int:
        """How many blocker sets of a scene are kept."""
        return int(self._conn().execute("SELECT COUNT(*) FROM blocker_sets WHERE scene = ?", (scene,)).fetchone()[0])

    # --- results --------------------------------------------------------------------------

    def put_result(self, key: str, *, layer: str, z: int, x: int, y: int, product: str, phash: str,
                   inputs: dict, code_version: str, media_type: str, data: bytes, window: Box,
                   scene: str | None = None, scene_version: int = 0,
                   sun: tuple[float, float] | None = None) -> None:
        """Cache an encoded result under ``key`` (from :func:`result_key`), shaded from version
        ``scene_version`` of ``scene``'s blockers and with the sun ``(azimuth, elevation)`` if any."""
        if not isinstance(data, bytes | bytearray) or not data:
            raise ValueError("a result is a non-empty byte string")
        with self._tx() as con:
            old = con.execute("SELECT id FROM results WHERE key = ?", (key,)).fetchone()
            if old is not None:
                con.execute("DELETE FROM results WHERE id = ?", old)
                con.execute("DELETE FROM results_box WHERE id = ?", old)
            cur = con.execute(
                "INSERT INTO results (key, layer, z, x, y, product, params_hash, inputs, code_version, scene, "
                "dem_version, blockers_version, media_type, data, created, sun_az, sun_el) VALUES "
                "(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (key, layer, z, x, y, product, phash, json.dumps(inputs, sort_keys=True), code_version, scene,
                 int(inputs.get("dem", 0)), int(scene_version), media_type, bytes(data), time.time(),
                 *(sun if sun is not None else (None, None))))
            con.execute("INSERT INTO results_box VALUES (?, ?, ?, ?, ?)",
                        (cur.lastrowid, window[0], window[2], window[1], window[3]))
        self._maybe_evict(len(data))

    def cache_bytes(self) -> int:
        """Bytes held by cached results and per-tile arrays."""
        con = self._conn()
        a = con.execute("SELECT COALESCE(SUM(length(data)), 0) FROM results").fetchone()[0]
        b = con.execute("SELECT COALESCE(SUM(length(data)), 0) FROM hf_logsh").fetchone()[0]
        return int(a) + int(b)

    def _maybe_evict(self, added: int) -> None:
        if self.cache_limit is None:
            return
        self._since_check += added
        if self._since_check < self.cache_limit // 20:
            return
        with self._evict_lock:
            self._since_check = 0
            self.evict(self.cache_limit)

    def evict(self, limit_bytes: int, keep: float = 0.8) -> int:
        """Drop the least recently used cached results and per-tile arrays until the caches hold at most
        ``keep · limit_bytes`` (when they hold more than ``limit_bytes``); returns rows dropped.
        Evicted entries are recomputed on demand: nothing but time is lost."""
        total = self.cache_bytes()
        if total <= limit_bytes:
            return 0
        self.flush_touches()
        target = int(keep * limit_bytes)
        rows = self._conn().execute(
            "SELECT 'r', id, length(data), COALESCE(used, created) FROM results UNION ALL "
            "SELECT 'h', rowid, length(data), COALESCE(used, created) FROM hf_logsh ORDER BY 4").fetchall()
        drop_r: list[tuple[int]] = []
        drop_h: list[tuple[int]] = []
        for kind, rid, size, _ in rows:
            if total <= target:
                break
            (drop_r if kind == "r" else drop_h).append((rid,))
            total -= int(size)
        with self._tx() as con:
            con.executemany("DELETE FROM results WHERE id = ?", drop_r)
            con.executemany("DELETE FROM results_box WHERE id = ?", drop_r)
            con.executemany("DELETE FROM hf_logsh WHERE rowid = ?", drop_h)
        return len(drop_r) + len(drop_h)

    def get_result(self, key: str) -> tuple[str, bytes] | None:
        """``(media_type, data)`` of a cached result, or None."""
        row = self._conn().execute("SELECT media_type, data FROM results WHERE key = ?", (key,)).fetchone()
        if row is None:
            return None
        self._touch("r", (key,))
        return row[0], bytes(row[1])

    def _touch(self, kind: str, ident: tuple) -> None:
        """Remember that a cached entry was read now (written with the next flush)."""
        with self._touch_lock:
            self._touched[(kind, ident)] = time.time()
            full = len(self._touched) >= TOUCH_FLUSH
        if full:
            self.flush_touches()

    def flush_touches(self) -> None:
        """Write this process's remembered read times: eviction, in any process, goes LRU first."""
        with self._touch_lock:
            touched, self._touched = self._touched, {}
        if not touched:
            return
        r = [(t, k[0]) for (kind, k), t in touched.items() if kind == "r"]
        h = [(t, *k) for (kind, k), t in touched.items() if kind == "h"]
        with self._tx() as con:
            con.executemany("UPDATE results SET used = ? WHERE key = ?", r)
            con.executemany("UPDATE hf_logsh SET used = ? WHERE layer = ? AND z = ? AND x = ? AND y = ? AND "
                            "params_hash = ?", h)

    def _stale(self, where: str, args: tuple, box: Box) -> list[StaleResult]:
        rows = self._conn().execute(
            "SELECT r.key, r.layer, r.z, r.x, r.y, r.product, r.scene FROM results r JOIN results_box b ON b.id = r.id "
            f"WHERE b.minx < ? AND b.maxx > ? AND b.miny < ? AND b.maxy > ? AND {where} ORDER BY r.z, r.y, r.x",
            (box[2], box[0], box[3], box[1], *args)).fetchall()
        return [StaleResult(*r) for r in rows]

    def stale_for_dem(self, layer: str, z: int, x: int, y: int) -> list[StaleResult]:
        """Cached results that the newest version of DEM tile z/x/y makes stale: those of the layer
        at zooms ``>= z`` whose window (tile plus halo) intersects the tile and that were shaded
        from an older DEM version."""
        z, x, y = grid.check_tile(z, x, y)
        newest = self._newest_dem("version", layer, z, x, y)
        if newest is None:
            return []
        v = newest[0]
        out: dict[str, StaleResult] = {}
        tb = tile_box(z, x, y)
        for b in (tb, _shift(tb, 2.0 * grid.ORIGIN_SHIFT), _shift(tb, -2.0 * grid.ORIGIN_SHIFT)):
            for r in self._stale("r.layer = ? AND r.z >= ? AND r.dem_version < ?", (layer, z, int(v)), b):
                out[r.key] = r  # windows stored past ±180° meet the tile's copy there
        return sorted(out.values(), key=lambda r: (r.z, r.y, r.x, r.key))

    def stale_for_blockers(self, scene: str, footprints: Iterable[Box],
                           shadows: Callable[[float, float], Iterable[Box]] | None = None) -> list[StaleResult]:
        """Cached results of ``scene`` shaded with an older blocker version whose windows a blocker
        change touches: its sky footprints (old and new), and for results shaded with a sun the
        boxes ``shadows(azimuth, elevation)`` where the changed spheres' shadows can fall."""
        v = self.blockers_head(scene)
        out: dict[str, StaleResult] = {}
        for box in footprints:
            for b in wrapped_boxes(box):
                for r in self._stale("r.scene = ? AND r.blockers_version < ?", (scene, v), b):
                    out[r.key] = r
        if shadows is not None:
            suns = self._conn().execute("SELECT sun_az, sun_el FROM results WHERE scene = ? AND sun_az IS NOT NULL "
                                        "GROUP BY sun_az, sun_el ORDER BY MAX(created) DESC LIMIT 256",
                                        (scene,)).fetchall()
            for az, el in suns:
                for box in shadows(float(az), float(el)):
                    for b in wrapped_boxes(box):
                        for r in self._stale("r.scene = ? AND r.blockers_version < ? AND r.sun_az = ? AND "
                                             "r.sun_el = ?", (scene, v, az, el), b):
                            out[r.key] = r
        return sorted(out.values(), key=lambda r: (r.z, r.y, r.x, r.key))

    def purge(self, keys: Iterable[str]) -> int:
        """Delete cached results by key; returns how many went."""
        n = 0
        with self._tx() as con:
            for k in keys:
                row = con.execute("SELECT id FROM results WHERE key = ?", (k,)).fetchone()
                if row is not None:
                    con.execute("DELETE FROM results WHERE id = ?", row)
                    con.execute("DELETE FROM results_box WHERE id = ?", row)
                    n += 1
        return n

    def result_count(self) -> int:
        """Number of cached results."""
        return int(self._conn().execute("SELECT COUNT(*) FROM results").fetchone()[0])

    # --- jobs -------------------------------------------------------------------------------

    def put_job(self, job_id: str, doc: dict) -> None:
        """Record a background job's state (JSON), so every process serving the store sees it."""
        with self._tx() as con:
            con.execute("INSERT OR REPLACE INTO jobs VALUES (?, ?, ?)", (job_id, json.dumps(doc), time.time()))

    def jobs(self, states: Iterable[str] | None = None) -> list[dict]:
        """Every recorded job (in ``states`` if given)."""
        docs = [json.loads(r[0]) for r in self._conn().execute("SELECT doc FROM jobs ORDER BY updated")]
        return docs if states is None else [d for d in docs if d.get("state") in set(states)]

    def get_job(self, job_id: str) -> dict | None:
        """A job's last recorded state, or None."""
        row = self._conn().execute("SELECT doc FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return None if row is None else json.loads(row[0])

    # --- per-tile arrays (HF log-SH, bands, clear renders) ---------------------------------

    def put_array(self, layer: str, z: int, x: int, y: int, phash: str, dem_version: int,
                  logsh: np.ndarray) -> None:
        """Cache a per-tile array at the DEM version it used, under a tag of what it is and its
        parameters (``phash``): the terrain's HF log-SH (band-major ``(16, size, size)``), a tile's
        float bands without blockers, its clear render (the SQL table keeps its first name, ``hf_logsh``)."""
        z, x, y = grid.check_tile(z, x, y)
        a = np.asarray(logsh, dtype=np.float32)
        if a.ndim != 3:
            raise ValueError(f"a cached tile array is (bands, rows, cols), got {a.shape}")
        blob = array_to_bytes(a)
        if len(blob) > MAX_ARRAY_BYTES:
            raise ValueError(f"a per-tile array of {len(blob)} bytes exceeds {MAX_ARRAY_BYTES >> 20} MiB")
        with self._tx() as con:
            con.execute("INSERT OR REPLACE INTO hf_logsh (layer, z, x, y, params_hash, dem_version, data, created) "
                        "VALUES (?, ?, ?, ?, ?, ?, ?, ?)", (layer, z, x, y, phash, int(dem_version), blob, time.time()))
        self._maybe_evict(len(blob))

    def get_array(self, layer: str, z: int, x: int, y: int, phash: str, dem_version: int) -> np.ndarray | None:
        """The cached per-tile array of ``phash`` if it was computed from ``dem_version``, else None."""
        row = self._conn().execute(
            "SELECT dem_version, data FROM hf_logsh WHERE layer = ? AND z = ? AND x = ? AND y = ? AND params_hash = ?",
            (layer, z, x, y, phash)).fetchone()
        if row is None or int(row[0]) != int(dem_version):
            return None
        self._touch("h", (layer, z, x, y, phash))
        return array_from_bytes(bytes(row[1]))


def _layer_args(name: str, tile_size: int, encoding: str) -> tuple[int, codecs.Encoding]:
    check_name(name, "layer")
    size = grid.check_size(tile_size)
    enc = codecs.resolve(encoding)
    if enc.name not in ("float32", "exr", "mapbox", "terrarium"):
        raise BadParameter(f"layers keep tiles as float32, exr, mapbox or terrarium, not {enc.name}")
    return size, enc


class _Bulk:
    """DEM writes inside one open transaction of :meth:`TileStore.bulk`."""

    def __init__(self, store: TileStore, con: sqlite3.Connection) -> None:
        self._store = store
        self._con = con
        self._layers: dict[str, Layer] = {}

    def create_layer(self, name: str, *, tile_size: int = 256, encoding: str = "float32",
                     attrs: dict | None = None, exist_ok: bool = False) -> None:
        """As :meth:`TileStore.create_layer`, inside the bulk transaction."""
        size, enc = _layer_args(name, tile_size, encoding)
        self._store._create_layer(self._con, name, size, enc.name, attrs, exist_ok)

    def put_dem(self, layer: str, z: int, x: int, y: int, data: bytes | np.ndarray, encoding: str | None = None,
                *, allow_nodata: bool = False, skip_unchanged: bool = False) -> int | None:
        """As :meth:`TileStore.put_dem`, inside the bulk transaction."""
        z, x, y = grid.check_tile(z, x, y)
        if layer not in self._layers:
            self._layers[layer] = self._store.layer(layer)
        lay = self._layers[layer]
        blob, digest, rng = self._store._prepare_dem(lay, data, encoding, allow_nodata)
        return self._store._insert_dem(self._con, layer, z, x, y, blob, digest, lay.encoding, skip_unchanged, rng)


def _lonlat_of(mx: float, my: float) -> tuple[float, float]:
    lon = mx / grid.ORIGIN_SHIFT * 180.0
    lat = float(np.degrees(2.0 * np.arctan(np.exp(my / grid.EARTH_A)) - 0.5 * np.pi))
    return (max(-180.0, min(180.0, lon)), lat)
