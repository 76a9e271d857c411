"""DEM layers and tiles (SQL both engines run), versioned.

Every write (a tile put or delete) takes the next value of the store-wide clock, so versions are
monotonic and comparable. A tile's history is kept (``prune`` drops old versions; each write keeps
the newest ``keep_dem_versions``); a delete is a tombstone version. The *effective* DEM version of a
window (:meth:`SqlDemTiles.dem_version`) is the newest tile version whose box meets it: a result
keyed by it stays valid until something inside its window changes.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from terrashade.tiles import codecs, grid
from terrashade.tiles.errors import BadParameter, TileNotFound, WrongTileShape
from terrashade.tiles.store.base import Connection, StoreBase
from terrashade.tiles.store.model import (
    Box,
    DemTile,
    Layer,
    check_name,
    content_hash,
    lonlat_of,
    tile_box,
    union_box,
    wrapped_boxes,
)

_DEM_COLUMNS = "layer, z, x, y, version, encoding, data, sha256, deleted, minx, miny, maxx, maxy, created, hmin, hmax"


class SqlDemTiles(StoreBase):
    """The DEM aggregate (:class:`tiles.store.interfaces.DemTiles`) in the SQL both engines speak."""


    def create_layer(self, name: str, *, tile_size: int = 256, encoding: str = "float32",
                     attrs: dict | None = None, exist_ok: bool = False) -> Layer:
        """Create a DEM layer (tiles of ``tile_size`` kept in ``encoding``)."""
        size, enc = _layer_args(name, tile_size, encoding)
        with self._tx() as con:
            self._create_layer(con, name, size, enc.name, attrs, exist_ok)
        return self.layer(name)

    @staticmethod
    def _create_layer(con: Connection, name: str, size: int, enc: str, attrs: dict | None,
                      exist_ok: bool) -> None:
        made = con.execute("INSERT INTO layers VALUES (?, ?, ?, ?, ?) ON CONFLICT (name) DO NOTHING",
                           (name, size, enc, json.dumps(attrs or {}), time.time())).rowcount
        if made != 1:  # there already (or made by another writer just now)
            row = con.execute("SELECT tile_size, encoding FROM layers WHERE name = ?", (name,)).fetchone()
            if not exist_ok:
                raise BadParameter(f"layer {name!r} exists")
            if (row[0], row[1]) != (size, enc):
                raise BadParameter(f"layer {name!r} exists with {row[0]}-px {row[1]} tiles, not {size}-px {enc}")

    def layer(self, name: str, con: Connection | None = None) -> Layer:
        """A layer, or :class:`TileNotFound` (read in the open transaction ``con`` if given)."""
        row = (con or self._conn()).execute("SELECT name, tile_size, encoding, attrs FROM layers WHERE name = ?",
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
            f"FROM ({self._LIVE}) AS live GROUP BY z", (name,)).fetchall()
        if not rows:
            return {"tiles": 0, "minzoom": None, "maxzoom": None, "bounds": None, "version": 0, "heights": None}
        box = union_box((r[1], r[2], r[3], r[4]) for r in rows)
        assert box is not None  # rows is not empty
        w, s = lonlat_of(box[0], box[1])
        e, n = lonlat_of(box[2], box[3])
        lo = [r[7] for r in rows if r[7] is not None]
        hi = [r[8] for r in rows if r[8] is not None]
        return {"tiles": sum(r[5] for r in rows), "minzoom": min(r[0] for r in rows),
                "maxzoom": max(r[0] for r in rows), "bounds": [w, s, e, n], "version": max(r[6] for r in rows),
                "heights": [float(min(lo)), float(max(hi))] if lo and hi else None}

    _LIVE = ("SELECT t.* FROM dem_tiles t WHERE t.layer = ? AND t.deleted = 0 AND t.version = "
             "(SELECT MAX(version) FROM dem_tiles u WHERE u.layer = t.layer AND u.z = t.z AND u.x = t.x AND u.y = t.y)")

    # DEM tiles

    def _newest_dem(self, cols: str, layer: str, z: int, x: int, y: int, version: int | None = None,
                    con: Connection | None = None) -> Any:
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

    def _insert_dem(self, con: Connection, layer: str, z: int, x: int, y: int, blob: bytes, digest: str,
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

    def _prune_dem(self, con: Connection, layer: str, z: int, x: int, y: int) -> None:
        """Delete a tile's versions older than its :attr:`keep_dem_versions` newest (the history is
        bounded: 300 alternating PUTs of one tile kept 409 versions). Every key of a cached result
        holds the newest version of its window, which stays."""
        con.execute("DELETE FROM dem_tiles WHERE layer = ? AND z = ? AND x = ? AND y = ? AND version < ("
                    "SELECT MIN(version) FROM (SELECT version FROM dem_tiles WHERE layer = ? AND z = ? AND x = ? "
                    "AND y = ? ORDER BY version DESC LIMIT ?) AS newest)",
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
        q = f"SELECT z, x, y FROM ({self._LIVE}) AS live"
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


def _layer_args(name: str, tile_size: int, encoding: str) -> tuple[int, codecs.Encoding]:
    check_name(name, "layer")
    size = grid.check_size(tile_size)
    enc = codecs.resolve(encoding)
    if enc.name not in ("float32", "exr", "mapbox", "terrarium"):
        raise BadParameter(f"layers keep tiles as float32, exr, mapbox or terrarium, not {enc.name}")
    return size, enc


class _Bulk:
    """DEM writes inside one open transaction of :meth:`SqlDemTiles.bulk`."""

    def __init__(self, store: SqlDemTiles, con: Connection) -> None:
        self._store = store
        self._con = con
        self._layers: dict[str, Layer] = {}

    def create_layer(self, name: str, *, tile_size: int = 256, encoding: str = "float32",
                     attrs: dict | None = None, exist_ok: bool = False) -> None:
        """As :meth:`SqlDemTiles.create_layer`, inside the bulk transaction."""
        size, enc = _layer_args(name, tile_size, encoding)
        self._store._create_layer(self._con, name, size, enc.name, attrs, exist_ok)

    def put_dem(self, layer: str, z: int, x: int, y: int, data: bytes | np.ndarray, encoding: str | None = None,
                *, allow_nodata: bool = False, skip_unchanged: bool = False) -> int | None:
        """As :meth:`SqlDemTiles.put_dem`, inside the bulk transaction."""
        z, x, y = grid.check_tile(z, x, y)
        if layer not in self._layers:
            self._layers[layer] = self._store.layer(layer, self._con)
        lay = self._layers[layer]
        blob, digest, rng = self._store._prepare_dem(lay, data, encoding, allow_nodata)
        return self._store._insert_dem(self._con, layer, z, x, y, blob, digest, lay.encoding, skip_unchanged, rng)


