"""DEM layers of a tile store as the service offers them: summaries, TileJSON, DEM tiles in and out."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service import facts
from service.errors import OutsideData
from tiles import codecs, grid
from tiles.errors import TileNotFound
from tiles.store import DemTile as StoredDem
from tiles.store import TileStore


def describe(store: TileStore, name: str) -> dict:
    """A layer: tile size, encoding, bounds, zooms, tile count, versions."""
    lay = store.layer(name)
    s = store.layer_summary(name)
    v, _ = store.get_blockers(name)
    return {"name": name, "tile_size": lay.tile_size, "encoding": lay.encoding, **s, "blockers_version": v,
            "tilejson": f"/layers/{name}/tilejson.json"}


def describe_all(store: TileStore) -> dict:
    """Every layer."""
    return {"layers": [describe(store, lay.name) for lay in store.layers()]}


def tilejson(store: TileStore, name: str, base: str, fmt: str, query: str) -> dict:
    """TileJSON 3.0 of a layer's tiles (``query``: the tile URLs' query string)."""
    lay = store.layer(name)
    s = store.layer_summary(name)
    if not s["tiles"]:
        raise TileNotFound(f"layer {name!r} has no tiles")
    w, so, e, n = s["bounds"]
    tiles = f"{base}/layers/{name}/tiles/{facts.TMS_ID}/{{z}}/{{x}}/{{y}}.{fmt}" + (f"?{query}" if query else "")
    return {"tilejson": "3.0.0", "name": name, "scheme": "xyz", "tileSize": lay.tile_size, "tiles": [tiles],
            "minzoom": s["minzoom"], "maxzoom": s["maxzoom"], "bounds": [w, so, e, n],
            "center": [(w + e) / 2, (so + n) / 2, s["maxzoom"]], "attribution": "terrashade",
            "dem": {"tiles": [f"{base}/layers/{name}/dem/{{z}}/{{x}}/{{y}}?encoding=mapbox"], "encoding": "mapbox"}}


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
        same, stale = False, len(store.stale_for_dem(name, z, x, y))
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
        """The tile in its encoding (the stored bytes when they already are)."""
        t, enc = self.tile, self.encoding
        if enc.name == t.encoding and enc.container in ("tiff", "exr"):
            return t.data
        h = t.heights()
        nodata = bool(np.isnan(h).any())
        return codecs.encode(h, enc, allow_nodata=nodata and enc.name != "gray16")


def dem_tile(store: TileStore, name: str, z: int, x: int, y: int, encoding: str, fmt: str | None) -> DemTile:
    """A stored DEM tile in an encoding (404 a cache may keep when the layer has none there)."""
    t = store.get_dem(name, *grid.check_tile(z, x, y))
    if t is None:
        raise OutsideData(f"layer {name!r} has no DEM tile {z}/{x}/{y}")
    enc = codecs.resolve(_alias(encoding), fmt)
    return DemTile(f'"dem-{store.identity[:12]}-{t.version}-{enc.name}-{enc.container}"', enc.media_type, t, enc)
