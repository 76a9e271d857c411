"""Cesium terrain: a layer's DEM as quantized-mesh-1.0 tiles with a ``layer.json``, for CesiumJS
(``CesiumTerrainProvider``) and the flight and navigation apps built on it.

**Tiles.** Web Mercator (``projection: EPSG:3857``, one tile at level 0) in the XYZ rows the rest
of the service uses (``scheme: slippyMap``), every level from 0 to the layer's finest zoom: Cesium
starts at level 0 and descends, so the levels coarser than the stored ones are made from the
coarsest stored zoom (its nearest pixel at each vertex), down to :data:`COARSE_LEVELS` levels
coarser (16 × 16 stored tiles a tile at most); coarser tiles are the ellipsoid. A tile's mesh is the layer's heights on
the ``(size + 1)²`` lattice of pixel corners (2 × 2 means of the tile with a one-pixel halo, so
neighbours share their edge heights), simplified by Delatin (:mod:`pydelatin`: greedy insertion of
the worst lattice point, Garland and Heckbert's, until none is off by more than :func:`max_error_m`
metres: a bound at every lattice point, which Martini's midpoint errors are not: 25 m against 15 m
measured); Cesium adds skirts along the edges. No data is a flat apron at the tile's lowest height (as the DEM tiles),
a tile without data the ellipsoid. Vertex normals (``octvertexnormals``) come with every tile.

**Encoding** by :mod:`quantized_mesh_encoder`: 15-bit u, v over the tile's lon/lat box (Cesium
interpolates latitude linearly in v, so each vertex is put at its own latitude) and 15-bit heights
over the tile's range; both steps are far below the mesh error (checked in the tests).

**Versioned like the DEM**: a tile's ETag names the DEM version of its window (the stored zooms
down to it), the mesh error and the code.
"""

from __future__ import annotations

import hashlib
import io
import math

import numpy as np

from terrashade.service.jobs.webmap import Pairs, extent, tile_cover, token_pairs, with_query
from terrashade.tiles import grid, halo
from terrashade.tiles.lru import Lru
from terrashade.tiles.store import TileStore

MEDIA_TYPE = "application/vnd.quantized-mesh;extensions=octvertexnormals"
COARSE_LEVELS = 4
"""Levels coarser than the stored ones made from them: a tile of level ``minzoom − 4`` reads at most
16 × 16 stored tiles; coarser tiles are the ellipsoid (a bound on a request's cost)."""
ERROR_PER_PIXEL = 0.5
"""A mesh's largest height error as a share of its tile's ground pixel (at the tile's centre): half
a pixel is 15 m at z12 on the demo, below the geometric error Cesium budgets for a level (its
level-0 estimate for quantized meshes over 2^z: 38 m at level 12), and makes 20–50 KB tiles
there (a tenth of a pixel: 190–340 KB)."""
MIN_ERROR_M = 0.5
"""The smallest stated mesh error, metres (finer than the DEMs' own: 0.1 m Terrain-RGB steps)."""


def max_error_m(z: int, y: int, size: int) -> float:
    """The largest height error of tile z/?/y's mesh at any lattice point, metres: half its ground
    pixel (:data:`ERROR_PER_PIXEL`), at least :data:`MIN_ERROR_M`."""
    lat = float(grid.row_latitude(z, np.array([(y + 0.5) * size]), size)[0])
    px = grid.pixel_size_m(z, size) * math.cos(math.radians(lat))
    return max(MIN_ERROR_M, ERROR_PER_PIXEL * px)


def _ranges(store: TileStore, name: str) -> tuple[int, int, int, tuple[float, float, float, float]]:
    ext = extent(store, name)
    return ext.minzoom, ext.maxzoom, store.layer(name).tile_size, ext.bounds


def _runs(tiles: list[tuple[int, int]]) -> list[tuple[int, int, int]]:
    """``(row, first column, last column)`` of each run of consecutive columns of ``(row, column)`` tiles."""
    out: list[tuple[int, int, int]] = []
    for r, c in sorted(tiles):
        if out and out[-1][0] == r and out[-1][2] == c - 1:
            out[-1] = (r, out[-1][1], c)
        else:
            out.append((r, c, c))
    return out


def layer_json(store: TileStore, name: str, base: str, pairs: Pairs) -> dict:
    """The ``layer.json`` of a layer's terrain (every level 0…maxzoom available where the data is;
    Cesium reads ``available`` rows bottom-up, TMS-style, whatever the scheme)."""
    minz, maxz, size, bounds = _ranges(store, name)
    version = store.layer_version(name)
    available, errors = [], {}
    stored: dict[int, list[tuple[int, int]]] = {}
    for tz, tx, ty in store.dem_tiles(name):
        stored.setdefault(tz, []).append((ty, tx))
    for z in range(maxz + 1):
        x0, y0, x1, y1 = tile_cover(z, bounds, size)
        n = 1 << z
        if z in stored:  # the stored tiles exactly: runs of columns per row
            available.append([{"startX": a, "endX": b, "startY": n - 1 - r, "endY": n - 1 - r}
                              for r, a, b in _runs(stored[z])])
        else:  # (coarser than the stored zooms: made from them, wherever the data is)
            available.append([{"startX": x0, "endX": x1, "startY": n - 1 - y1, "endY": n - 1 - y0}])
        errors[str(z)] = round(max_error_m(z, (y0 + y1) // 2, size), 3)  # (at the data's middle row)
    tiles = with_query(f"{base}/layers/{name}/cesium/{{z}}/{{x}}/{{y}}.terrain",
                       [("v", str(version)), *token_pairs(pairs)])
    return {"tilejson": "2.1.0", "name": f"{name} terrain", "version": "1.0.0", "format": "quantized-mesh-1.0",
            "scheme": "slippyMap", "projection": "EPSG:3857", "tiles": [tiles], "minzoom": 0, "maxzoom": maxz,
            "bounds": list(bounds), "available": available, "extensions": ["octvertexnormals"],
            "attribution": "terrashade",
            "terrashade": {"stored_zooms": [minz, maxz], "tile_size": size, "lattice": size + 1,
                           "max_error_m": errors}}


def _coarse_lattice(store: TileStore, name: str, z: int, x: int, y: int, size: int, zoom: int) -> np.ndarray:
    """Heights of tile z/x/y's corner lattice from the stored tiles of a finer ``zoom`` (nearest pixel)."""
    k = 1 << (zoom - z)
    idx = np.arange(size + 1)
    gc = np.minimum((x * size + idx) * k, (size << zoom) - 1)  # global pixels of the finer zoom
    gr = np.minimum((y * size + idx) * k, (size << zoom) - 1)
    out = np.full((size + 1, size + 1), np.nan, dtype=np.float64)
    have = {(tx, ty) for _, tx, ty in store.dem_tiles(name, zoom)}
    tcol, trow = gc // size, gr // size
    for ty in np.unique(trow):
        rows = trow == ty
        for tx in np.unique(tcol):
            if (int(tx), int(ty)) not in have:
                continue
            h = store.dem_heights(name, zoom, int(tx), int(ty))
            if h is None:
                continue
            cols = tcol == tx
            out[np.ix_(rows, cols)] = h[np.ix_(gr[rows] % size, gc[cols] % size)]
    return out


def lattice(store: TileStore, name: str, z: int, x: int, y: int) -> np.ndarray:
    """``(size + 1, size + 1)`` heights at tile z/x/y's pixel corners, no data filled (module doc)."""
    minz, _, size, _ = _ranges(store, name)
    if z >= minz:
        h = halo.assemble(store.fetcher(name), z, x, y, size=size, radius_px=1).heights.astype(np.float64)
        blocks = np.stack([h[:-1, :-1], h[1:, :-1], h[:-1, 1:], h[1:, 1:]])
        ok = np.isfinite(blocks)
        with np.errstate(invalid="ignore"):
            out = np.where(ok, blocks, 0.0).sum(axis=0) / ok.sum(axis=0)
    elif minz - z <= COARSE_LEVELS:
        out = _coarse_lattice(store, name, z, x, y, size, minz)
    else:  # (a tile of more than 16 x 16 stored tiles: the ellipsoid, as Cesium shows it from afar)
        out = np.full((size + 1, size + 1), np.nan)
    bad = ~np.isfinite(out)
    if bad.all():
        return np.zeros_like(out)
    return np.where(bad, np.nanmin(out), out)


def etag(store: TileStore, name: str, z: int, x: int, y: int) -> str:
    """A terrain tile's ETag: the DEM version of its window, the mesh error, the code."""
    from terrashade.service.jobs import code_version

    minz, maxz, size, _ = _ranges(store, name)
    if z > maxz or (z >= minz and not store.has_dem(name, z, x, y)):  # (GET and HEAD alike: 404 before the work)
        from terrashade.tiles.errors import TileNotFound

        raise TileNotFound(f"layer {name!r} has no terrain tile {z}/{x}/{y} (down to zoom {maxz}, where its DEM is)")
    x0, y0, x1, y1 = grid.xy_bounds(z, x, y)
    pad = (x1 - x0) / size  # (the one-pixel halo; every zoom: coarser levels are made from finer ones)
    v = store.dem_version(name, (x0 - pad, y0 - pad, x1 + pad, y1 + pad))
    key = f"{store.identity}:{name}:{z}/{x}/{y}:{v}:{max_error_m(z, y, size)}:{code_version()}:{maxz}"
    return '"qm-' + hashlib.sha256(key.encode()).hexdigest()[:24] + '"'


_TILES: Lru[str, bytes] = Lru(512)
"""Terrain tiles by ETag (content-keyed: the DEM version of the window, the error, the code)."""


def kept_tile(tag: str) -> bytes | None:
    """The terrain tile of an ETag, if it is kept."""
    return _TILES.get(tag)


def cached_tile(store: TileStore, name: str, z: int, x: int, y: int, tag: str) -> bytes:
    """:func:`terrain_tile`, kept by its ETag (:func:`etag`)."""
    return _TILES.get_or_make(tag, lambda: terrain_tile(store, name, z, x, y))


def terrain_tile(store: TileStore, name: str, z: int, x: int, y: int) -> bytes:
    """A quantized-mesh-1.0 tile (with octvertexnormals) of tile z/x/y (XYZ rows)."""
    from quantized_mesh_encoder import encode
    from quantized_mesh_encoder.extensions import VertexNormalsExtension

    z, x, y = grid.check_tile(z, x, y)
    _, maxz, size, _ = _ranges(store, name)
    if z > maxz:
        from terrashade.tiles.errors import TileNotFound

        raise TileNotFound(f"layer {name!r} has terrain down to zoom {maxz}, not {z}")
    from pydelatin import Delatin

    h = lattice(store, name, z, x, y)
    mesh = Delatin(h.astype(np.float32), width=size + 1, height=size + 1, max_error=max_error_m(z, y, size))
    col = np.rint(mesh.vertices[:, 0]).astype(np.int64)
    row = size - np.rint(mesh.vertices[:, 1]).astype(np.int64)  # (Delatin's y counts up from the last row)
    triangles = np.asarray(mesh.triangles, dtype=np.int64)
    # vertices in the order the triangles first name them: the format's high-water-mark index code
    # needs it (Delatin numbers them as it inserts; out of order, the indices decode as garbage)
    flat = triangles.ravel()
    _, first = np.unique(flat, return_index=True)
    order = flat[np.sort(first)]
    new = np.empty(len(order), np.int64)
    new[order] = np.arange(len(order))
    col, row, triangles = col[order], row[order], new[triangles].astype(np.uint32)
    lon = grid.col_longitude(z, (x * size + col).astype(np.float64), size)
    lat = grid.row_latitude(z, (y * size + row).astype(np.float64), size)
    positions = np.stack([lon, lat, h[row, col]], axis=1)
    w, s, e, n = grid.bounds(z, x, y)
    out = io.BytesIO()
    # the encoder works in float32: its box must too, or edge vertices fall a step inside it
    w32, s32, e32, n32 = (float(np.float32(v)) for v in (w, s, e, n))
    with np.errstate(divide="ignore", invalid="ignore"):  # (a level-0 tile has no horizon occlusion point)
        encode(out, positions, triangles, bounds=(w32, s32, e32, n32),
               extensions=(VertexNormalsExtension(indices=triangles, positions=positions),))
    return out.getvalue()
