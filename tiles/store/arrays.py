"""Per-tile float arrays (SQL both engines run) (the terrain's HF log-SH, a tile's bands without blockers, its clear
render), per tile and tag, at the DEM version they came from: a blocker change re-runs only the
blockers and the exponentiation. The SQL table keeps its first name, ``hf_logsh``; the arrays share
the results' byte budget (``results.py``)."""

from __future__ import annotations

import time

import numpy as np

from terrashade.tiles import grid
from terrashade.tiles.store.model import MAX_ARRAY_BYTES, array_from_bytes, array_to_bytes
from terrashade.tiles.store.results import SqlResults


class SqlArrays(SqlResults):
    """The array aggregate (:class:`tiles.store.interfaces.Arrays`) in the SQL both engines speak."""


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
            con.execute("INSERT INTO hf_logsh (layer, z, x, y, params_hash, dem_version, data, created) "
                        "VALUES (?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT (layer, z, x, y, params_hash) DO UPDATE SET "
                        "dem_version = excluded.dem_version, data = excluded.data, created = excluded.created, "
                        "used = NULL WHERE hf_logsh.dem_version <= excluded.dem_version",
                        (layer, z, x, y, phash, int(dem_version), blob, time.time()))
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
