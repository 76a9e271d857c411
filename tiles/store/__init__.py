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

from terrashade.tiles.store.arrays import SqliteArrays
from terrashade.tiles.store.blockers import SqliteBlockers
from terrashade.tiles.store.dem import SqliteDemTiles
from terrashade.tiles.store.jobs import SqliteJobs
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
from terrashade.tiles.store.sqlite import SCHEMA_VERSION, TOUCH_FLUSH

__all__ = ["MAX_ARRAY_BYTES", "SCHEMA_VERSION", "TOUCH_FLUSH", "Box", "DemTile", "Layer", "StaleResult", "TileStore",
           "array_from_bytes", "array_to_bytes", "check_name", "content_hash", "params_hash",
           "result_key", "sphere_box", "tile_box", "union_box", "window_box", "wrapped_boxes"]


class TileStore(SqliteDemTiles, SqliteBlockers, SqliteArrays, SqliteJobs):
    """A tile store in one SQLite file; safe to share between threads (a connection per thread).
    Every aggregate of :mod:`tiles.store.interfaces`."""
