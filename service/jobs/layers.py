"""DEM layers of a tile store as the service offers them: summaries, DEM tiles in and out (their
TileJSON and styles: :mod:`service.jobs.webmap`)."""

from __future__ import annotations

from dataclasses import dataclass

from terrashade.service.errors import OutsideData
from terrashade.tiles import codecs, grid
from terrashade.tiles.errors import TileNotFound
from terrashade.tiles.extent import layer_extent
from terrashade.tiles.store import DemTile as StoredDem, TileStore


def describe(store: TileStore, name: str) -> dict:
    """A layer: tile size, encoding, bounds, zooms, tile count, versions."""
    lay = store.layer(name)
    s = store.layer_summary(name)
    v, _ = store.get_blockers(name)
    ext = layer_extent(store, name)  # one bounds convention (TileJSON, archives): the data's, the tiles' beside
    s = {**s, "bounds": list(ext.bounds), "tile_bounds": list(ext.cover)} if ext is not None else \
        {**s, "tile_bounds": s.get("bounds")}
    return {"name": name, "tile_size": lay.tile_size, "encoding": lay.encoding, **s, "blockers_version": v,
            "tilejson": f"/layers/{name}/tilejson.json", "dem_tilejson": f"/layers/{name}/dem/tilejson.json",
            "style": f"/layers/{name}/style.json"}


def describe_all(store: TileStore) -> dict:
    """Every layer."""
    return {"layers": [describe(store, lay.name) for lay in store.layers()]}


def _alias(encoding: str) -> str:
    """The HTTP encoding names: ``float`` is ``float32``."""
    return "float32" if encoding == "float" else encoding


def _has_layer(store: TileStore, name: str) -> bool:
    try:
        store.layer(name)
        return True
    except TileNotFound:
        return False


def put_dem(store: TileStore, name: str, z: int, x: int, y: int, body: bytes, encoding: str) -> tuple[dict, bool]:
    """Store a DEM tile (the layer is made on first upload): the answer and whether the tile is new.
    The same heights again make no new version and nothing goes stale."""
    grid.check_tile(z, x, y)
    enc = _alias(encoding)
    heights = codecs.decode(body, enc)  # validated before anything is created
    if not _has_layer(store, name):
        store.create_layer(name, tile_size=heights.shape[0], exist_ok=True)
    old = store.get_dem(name, z, x, y)
    v = store.put_dem(name, z, x, y, body, enc, skip_unchanged=True)
    if v is None:
        assert old is not None
        v, same, stale = old.version, True, 0
    else:
        # the results the new version outdates can never be served again: they go now, not at eviction
        same, stale = False, store.purge(r.key for r in store.stale_for_dem(name, z, x, y))
    return ({"layer": name, "z": z, "x": x, "y": y, "version": v, "unchanged": same, "stale_results": stale},
            old is None)


@dataclass(frozen=True)
class DemTile:
    """A stored DEM tile to serve in an encoding: its ETag, and the bytes on demand."""

    etag: str
    media_type: str
    tile: StoredDem
    encoding: codecs.Encoding

    def data(self) -> bytes:
        """The tile in its encoding (the stored bytes when they already are): no data filled with
        a flat apron at the tile's lowest height in mapbox, terrarium and gray16, NaN in float32 and exr."""
        t, enc = self.tile, self.encoding
        if enc.name == t.encoding and enc.container in ("tiff", "exr"):
            return t.data
        return codecs.encode_for_clients(t.heights(), enc)


def dem_tile(store: TileStore, name: str, z: int, x: int, y: int, encoding: str, fmt: str | None) -> DemTile:
    """A stored DEM tile in an encoding (404 a cache may keep when the layer has none there); its
    ETag names the code version too, as the encoding of the same heights can change with it."""
    from terrashade.service.jobs import code_version

    t = store.get_dem(name, *grid.check_tile(z, x, y))
    if t is None:
        raise OutsideData(f"layer {name!r} has no DEM tile {z}/{x}/{y}")
    enc = codecs.resolve(_alias(encoding), fmt)
    code = code_version().rsplit("+", 1)[-1]
    return DemTile(f'"dem-{store.identity[:12]}-{t.version}-{code}-{enc.name}-{enc.container}"', enc.media_type, t,
                   enc)
