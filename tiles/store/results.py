"""Cached results (SQL both engines run): encoded tiles keyed by :func:`tiles.store.model.result_key` (layer,
z/x/y, product, parameter hash, input versions, code version), each with the EPSG:3857 box of the
window it was shaded from in an R*Tree, so that the invalidation queries (:meth:`stale_for_dem`,
:meth:`stale_for_blockers`) return exactly the results whose windows a change touches. The results
and the per-tile arrays (``arrays.py``) share one byte budget, evicted least recently used first
(read times are remembered in memory and written in batches)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable

from terrashade.tiles import grid
from terrashade.tiles.store.base import TOUCH_FLUSH, StoreBase
from terrashade.tiles.store.model import Box, StaleResult, shift_box, tile_box, wrapped_boxes


class SqlResults(StoreBase):
    """The result aggregate (:class:`tiles.store.interfaces.Results`) and the cache budget."""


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
            got = con.execute(
                "INSERT INTO results (key, layer, z, x, y, product, params_hash, inputs, code_version, scene, "
                "dem_version, blockers_version, media_type, data, created, sun_az, sun_el) VALUES "
                "(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT (key) DO NOTHING RETURNING id",
                (key, layer, z, x, y, product, phash, json.dumps(inputs, sort_keys=True), code_version, scene,
                 int(inputs.get("dem", 0)), int(scene_version), media_type, bytes(data), time.time(),
                 *(sun if sun is not None else (None, None)))).fetchone()
            if got is None:  # another writer stored this key just now: the same result, by its key
                return
            con.execute("INSERT INTO results_box VALUES (?, ?, ?, ?, ?)",
                        (got[0], window[0], window[2], window[1], window[3]))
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
        con = self._conn()
        rows = [(float(t), int(n), "r", (rid,)) for rid, n, t in
                con.execute("SELECT id, length(data), COALESCE(used, created) FROM results").fetchall()]
        rows += [(float(t), int(n), "h", tuple(k)) for *k, n, t in con.execute(
            "SELECT layer, z, x, y, params_hash, length(data), COALESCE(used, created) FROM hf_logsh").fetchall()]
        drop_r: list[tuple] = []
        drop_h: list[tuple] = []
        for _, size, kind, ident in sorted(rows, key=lambda r: r[0]):
            if total <= target:
                break
            (drop_r if kind == "r" else drop_h).append(ident)
            total -= size
        with self._tx() as tx:
            tx.executemany("DELETE FROM results WHERE id = ?", drop_r)
            tx.executemany("DELETE FROM results_box WHERE id = ?", drop_r)
            tx.executemany("DELETE FROM hf_logsh WHERE layer = ? AND z = ? AND x = ? AND y = ? AND params_hash = ?",
                           drop_h)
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
        (v,) = self._conn().execute("SELECT MAX(version) FROM dem_tiles WHERE layer = ? AND z = ? AND x = ? AND y = ?",
                                    (layer, z, x, y)).fetchone()
        if v is None:
            return []
        out: dict[str, StaleResult] = {}
        tb = tile_box(z, x, y)
        for b in (tb, shift_box(tb, 2.0 * grid.ORIGIN_SHIFT), shift_box(tb, -2.0 * grid.ORIGIN_SHIFT)):
            for r in self._stale("r.layer = ? AND r.z >= ? AND r.dem_version < ?", (layer, z, int(v)), b):
                out[r.key] = r  # windows stored past ±180° meet the tile's copy there
        return sorted(out.values(), key=lambda r: (r.z, r.y, r.x, r.key))

    def stale_for_blockers(self, scene: str, footprints: Iterable[Box],
                           shadows: Callable[[float, float], Iterable[Box]] | None = None) -> list[StaleResult]:
        """Cached results of ``scene`` shaded with an older blocker version whose windows a blocker
        change touches: its sky footprints (old and new), and for results shaded with a sun the
        boxes ``shadows(azimuth, elevation)`` where the changed spheres' shadows can fall."""
        (v,) = self._conn().execute("SELECT COALESCE(MAX(version), 0) FROM blocker_sets WHERE scene = ?",
                                    (scene,)).fetchone()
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

