"""What every engine's store shares: the options, the one clock, the read times of cached entries.

The aggregates (``dem.py``, ``blockers.py``, ``results.py``, ``arrays.py``, ``jobs.py``) are written once in
the SQL both engines speak (``?`` parameters, ``INSERT … ON CONFLICT``, ``RETURNING``); an engine gives them
a connection for reads (:meth:`StoreBase._conn`) and one transaction per write (:meth:`StoreBase._tx`):
SQLite in one file (``sqlite.py``), PostgreSQL for replicas that share one store (``postgres.py``).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterable
from contextlib import AbstractContextManager
from typing import Any, Protocol, Self

from terrashade.tiles.errors import BadParameter

SCHEMA_VERSION = 1
TOUCH_FLUSH = 1024
"""Reads of cached entries remembered in memory before their times are written (and at each eviction)."""


class Rows(Protocol):
    """What a statement answers: rows to fetch or iterate, and how many it changed."""

    @property
    def rowcount(self) -> int: ...

    def fetchone(self) -> Any: ...

    def fetchall(self) -> list[Any]: ...

    def __iter__(self) -> Any: ...


class Connection(Protocol):
    """A connection (or an open transaction) that runs the aggregates' SQL."""

    def execute(self, sql: str, parameters: Any = (), /) -> Rows: ...

    def executemany(self, sql: str, parameters: Iterable[Any], /) -> Any: ...


class StoreBase:
    """The options, the clock and the identity of a store; an engine supplies the connections."""

    location: str
    """Where the store is, for messages (a path, or a URL without its password)."""
    identity: str
    """A random id made with the store: part of every cache key and ETag, so a rebuilt store or another
    store never answers 304 for a tile it did not serve."""

    def _options(self, cache_mb: float | None, keep_blocker_versions: int, keep_dem_versions: int) -> None:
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

    def _conn(self) -> Connection:
        """A connection for reads (autocommit)."""
        raise NotImplementedError

    def _tx(self) -> AbstractContextManager[Connection]:
        """One write transaction: committed when the block succeeds, rolled back when it raises."""
        raise NotImplementedError

    def close(self) -> None:
        """Close the store's connections (of this thread, for SQLite)."""
        raise NotImplementedError

    def ping(self) -> bool:
        """Whether the store answers a query."""
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @staticmethod
    def _tick(con: Connection) -> int:
        """The next version of the one clock, inside a write (the clock's row stays locked until commit,
        so versions commit in order)."""
        (clock,) = con.execute("UPDATE meta SET value = CAST(CAST(value AS BIGINT) + 1 AS TEXT) WHERE key = 'clock' "
                               "RETURNING CAST(value AS BIGINT)").fetchone()
        return int(clock)

    @property
    def clock(self) -> int:
        """The newest version handed out."""
        return int(self._conn().execute("SELECT value FROM meta WHERE key = 'clock'").fetchone()[0])

    def kept_value(self, key: str, fresh: str) -> tuple[str, bool]:
        """A value kept in the store's metadata under ``key``: made from ``fresh`` by the first caller, the
        same for every process on the store after; and whether this call made it."""
        with self._tx() as con:
            made = con.execute("INSERT INTO meta VALUES (?, ?) ON CONFLICT (key) DO NOTHING", (key, fresh)).rowcount
            (value,) = con.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return str(value), made == 1

    def schema_version(self) -> int:
        """The store's schema version."""
        return int(self._conn().execute("SELECT value FROM meta WHERE key = 'schema'").fetchone()[0])

    def _read_identity(self) -> str:
        return str(self._conn().execute("SELECT value FROM meta WHERE key = 'identity'").fetchone()[0])
