"""The tile store: DEM tiles, blocker sets, shading results, per-tile arrays and job records.

One store, five aggregates behind small interfaces (:mod:`tiles.store.interfaces`), each in its own
module: DEM layers and tiles (``dem.py``), blocker sets (``blockers.py``), cached results
(``results.py``), per-tile arrays (``arrays.py``) and job records (``jobs.py``), over one connection,
transaction and clock (``sqlite.py``). Records, names, keys and boxes are backend-free
(``model.py``). :class:`TileStore` is the embedded default: one SQLite file (WAL mode), no server.

Input versions of a window are *effective* versions: the newest DEM tile version (or blocker change)
whose box meets the window. A result therefore stays valid (same key) until something inside its
window changes, and the invalidation queries (:meth:`TileStore.stale_for_dem`,
:meth:`TileStore.stale_for_blockers`) return exactly the cached results whose windows a change touches.
"""

from __future__ import annotations

from typing import Any

from terrashade.tiles.store.arrays import SqlArrays
from terrashade.tiles.store.base import SCHEMA_VERSION, TOUCH_FLUSH
from terrashade.tiles.store.blockers import SqlBlockers
from terrashade.tiles.store.dem import SqlDemTiles
from terrashade.tiles.store.jobs import SqlJobs
from terrashade.tiles.store.model import (
    MAX_ARRAY_BYTES,
    Box,
    DemTile,
    Layer,
    StaleResult,
    array_from_bytes,
    array_to_bytes,
    check_name,
    content_hash,
    params_hash,
    result_key,
    sphere_box,
    tile_box,
    union_box,
    window_box,
    wrapped_boxes,
)
from terrashade.tiles.store.postgres import PgBase
from terrashade.tiles.store.sqlite import SqliteBase

__all__ = ["MAX_ARRAY_BYTES", "SCHEMA_VERSION", "TOUCH_FLUSH", "Box", "DemTile", "Layer", "PgStore", "SqliteStore",
           "StaleResult", "TileStore", "array_from_bytes", "array_to_bytes", "check_name", "content_hash",
           "is_database_url", "params_hash", "result_key", "sphere_box", "tile_box", "union_box", "window_box",
           "wrapped_boxes"]


def is_database_url(location: object) -> bool:
    """Whether a ``--store`` names a PostgreSQL database (``postgresql://…`` or ``postgres://…``)."""
    return isinstance(location, str) and location.startswith(("postgresql://", "postgres://"))


class TileStore(SqlDemTiles, SqlBlockers, SqlArrays, SqlJobs):
    """A tile store: every aggregate of :mod:`tiles.store.interfaces`, safe to share between threads.

    ``TileStore(location, ...)`` opens the engine the location names: a SQLite file at a path (the
    embedded default, :class:`SqliteStore`), a PostgreSQL database at a ``postgresql://`` URL
    (:class:`PgStore`, for replicas that share one store)."""

    def __new__(cls, location: Any, *args: Any, **options: Any) -> TileStore:
        """The engine's store of a location."""
        if cls is TileStore:
            cls = PgStore if is_database_url(location) else SqliteStore
        return super().__new__(cls)


class SqliteStore(SqliteBase, TileStore):
    """A tile store in one SQLite file (WAL mode, a connection per thread)."""


class PgStore(PgBase, TileStore):
    """A tile store in a PostgreSQL database (a connection pool; several processes and machines)."""
