"""A layer's web-map documents: TileJSON 3.0 of its product tiles and of its DEM tiles (what a
MapLibre ``raster-dem`` source reads), and a ready MapLibre style (spec v8) that drapes the shaded
tiles over the DEM as 3D terrain.

Every URL is absolute, built from the ``base`` the edge hands in; a query carried into a URL is
percent-encoded again (a ``+`` of a UTC offset stays a plus sign, not a space). ``bounds`` are the
data's own (:func:`tiles.extent.layer_extent`): a client asks for no tile the layer cannot have.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from urllib.parse import quote, urlencode

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.service import facts
from terrashade.service.jobs.encoding import packed_layout
from terrashade.tiles import grid
from terrashade.tiles.errors import TileNotFound
from terrashade.tiles.extent import LayerExtent, layer_extent
from terrashade.tiles.store import TileStore

TILEJSON_VERSION = "3.0.0"
ATTRIBUTION = "terrashade"
VIEW_PX = (1024, 768)
"""The view a default centre and zoom fit the data into, CSS pixels."""
STYLE_PRODUCTS = ("shaded", "svf", "ao")
"""Products a style can show as they are: pictures (transfer and horizon PNGs are packed data for shaders)."""
TERRAIN_DELTA_ZOOM = 1
"""MapLibre's terrain asks for DEM tiles this many zooms coarser than the map's (TerrainSourceCache.deltaZoom)."""
BACKGROUND = "#e8e4dc"
SKY = {"sky-color": "#88c6fc", "horizon-color": "#e6eef5", "fog-color": "#e6eef5", "sky-horizon-blend": 0.6,
       "horizon-fog-blend": 0.6, "fog-ground-blend": 1.0}
"""The style's atmosphere (MapLibre ``sky``): fog only at the horizon, so it never veils the shading."""

Pairs = Iterable[tuple[str, str]]


def query_string(pairs: Pairs) -> str:
    """``pairs`` as a URL query, every key and value percent-encoded (``:`` kept, it is legal in a query)."""
    return urlencode(list(pairs), quote_via=quote, safe=":")


def with_query(url: str, pairs: Pairs) -> str:
    """``url`` with the query of ``pairs`` (none: the URL alone)."""
    qs = query_string(pairs)
    return f"{url}?{qs}" if qs else url


def token_pairs(pairs: Pairs) -> list[tuple[str, str]]:
    """The access token of a query (a page without headers reads a protected layer with it)."""
    return [(k, v) for k, v in pairs if k == "access_token"]


def check_format(product: str, fmt: str | None) -> str:
    """The format of a product's tiles in a TileJSON: ``fmt``, else the product's first that a
    TileJSON offers (422 when the product has no tiles in it, as its tiles would answer)."""
    formats = facts.TILE_FORMATS[product]
    fmt = fmt or next((f for f in formats if f in facts.TILEJSON_FORMATS), formats[0])
    if fmt not in formats:
        raise InvalidParameter(f"format: {product} tiles are {', '.join(formats)}, not {fmt}")
    return fmt


def check_style_product(product: str) -> None:
    """A product a style shows as a raster layer of PNG tiles (422 otherwise)."""
    if product not in STYLE_PRODUCTS:
        raise InvalidParameter(f"product: a style shows {', '.join(STYLE_PRODUCTS)} tiles, not {product}")
    check_format(product, "png")


def extent(store: TileStore, name: str) -> LayerExtent:
    """A layer's extent (404 when it has no tiles)."""
    ext = layer_extent(store, name)
    if ext is None:
        raise TileNotFound(f"layer {name!r} has no tiles")
    return ext


def fit_zoom(bounds: tuple[float, float, float, float], tile_px: int, view: tuple[int, int] = VIEW_PX) -> float:
    """The zoom, in levels of ``tile_px``-pixel tiles, at which ``bounds`` just fit ``view`` pixels."""
    w, s, e, n = bounds

    def merc(lat: float) -> float:
        lat = max(-85.0511, min(85.0511, lat))
        return math.log(math.tan(math.pi / 4 + math.radians(lat) / 2)) / (2 * math.pi)

    fx = max((e - w) / 360.0, 1e-12)  # fractions of the world's width and height
    fy = max(merc(n) - merc(s), 1e-12)
    return math.log2(min(view[0] / (tile_px * fx), view[1] / (tile_px * fy)))


def _centre(ext: LayerExtent, tile_size: int) -> list[float]:
    """TileJSON's ``center``: the middle of the bounds, at the (integer) zoom that shows them all."""
    w, s, e, n = ext.bounds
    z = min(ext.maxzoom, max(ext.minzoom, math.floor(fit_zoom(ext.bounds, tile_size))))
    return [round((w + e) / 2, 6), round((s + n) / 2, 6), z]


def _tileset(ext: LayerExtent, name: str, tile_size: int, tiles: str) -> dict:
    """The members every TileJSON of a layer shares."""
    return {"tilejson": TILEJSON_VERSION, "name": name, "scheme": "xyz", "tiles": [tiles], "tileSize": tile_size,
            "minzoom": ext.minzoom, "maxzoom": ext.maxzoom, "bounds": list(ext.bounds),
            "center": _centre(ext, tile_size), "attribution": ATTRIBUTION}


def tile_cover(z: int, bounds: tuple[float, float, float, float], size: int) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)``: the XYZ tiles of zoom z a lon/lat box touches (inclusive)."""
    w, s, e, n = bounds
    (r0, r1), (c0, c1) = (v / size for v in grid.lonlat_to_global_pixel(z, np.array([w, e]), np.array([n, s]), size))
    last = (1 << z) - 1
    return (max(0, math.floor(c0)), max(0, math.floor(r0)), min(last, math.ceil(c1) - 1), min(last, math.ceil(r1) - 1))


def dem_url(base: str, name: str, encoding: str, pairs: Pairs) -> str:
    """The URL of a layer's DEM TileJSON."""
    return with_query(f"{base}/layers/{name}/dem/tilejson.json", [("encoding", encoding), *token_pairs(pairs)])


def dem_tiles(base: str, name: str, encoding: str, pairs: Pairs) -> str:
    """The URL template of a layer's DEM tiles in an encoding."""
    return with_query(f"{base}/layers/{name}/dem/{{z}}/{{x}}/{{y}}", [("encoding", encoding), *token_pairs(pairs)])


def tilejson(store: TileStore, name: str, base: str, product: str, fmt: str, pairs: Pairs,
             directions: int = facts.DIRECTIONS) -> dict:
    """TileJSON 3.0 of a layer's tiles of a product; the tile URLs carry the query ``pairs``. The
    packed client products (transfer, horizon as png/webp) carry their layout (:mod:`tiles.packed`)."""
    pairs = list(pairs)
    ext, size = extent(store, name), store.layer(name).tile_size
    tiles = with_query(f"{base}/layers/{name}/tiles/{facts.TMS_ID}/{{z}}/{{x}}/{{y}}.{fmt}", pairs)
    dem = {"url": dem_url(base, name, "mapbox", pairs), "tiles": [dem_tiles(base, name, "mapbox", pairs)],
           "encoding": "mapbox", "tileSize": size}
    light = with_query(f"{base}/layers/{name}/light", token_pairs(pairs))
    spheres = with_query(f"{base}/layers/{name}/spheres", token_pairs(pairs))
    member: dict = {"product": product, "format": fmt, "light": light, "spheres": spheres}
    layout = packed_layout(product, fmt, size, directions)
    if layout is not None:
        member["layout"] = layout
        member["client"] = f"{base}/static/terrashade/relight.js"
    return {**_tileset(ext, name, size, tiles), "dem": dem, "terrashade": member}


def dem_tilejson(store: TileStore, name: str, base: str, encoding: str, pairs: Pairs) -> dict:
    """TileJSON 3.0 of a layer's DEM tiles in a MapLibre encoding (``mapbox`` or ``terrarium``)."""
    ext, size = extent(store, name), store.layer(name).tile_size
    return {**_tileset(ext, f"{name} DEM", size, dem_tiles(base, name, encoding, pairs)), "encoding": encoding}


def style(store: TileStore, name: str, base: str, pairs: Pairs) -> dict:
    """A MapLibre style (v8): the shaded tiles (the product TileJSON of PNG tiles with the query
    ``pairs``: the lighting) over a background, on the DEM as terrain, centred on the data."""
    pairs = [(k, v) for k, v in pairs if k != "format"]
    if not any(k == "product" for k, _ in pairs):
        pairs.insert(0, ("product", "shaded"))
    ext, size = extent(store, name), store.layer(name).tile_size
    w, s, e, n = ext.bounds
    shift = math.log2(size / 512)  # MapLibre's zoom is in 512-px levels: 256-px tiles of z12 show at 11
    # (and its terrain loads DEM tiles one zoom coarser than it draws: below minzoom + shift + 1, none)
    zoom = min(ext.maxzoom + shift, max(ext.minzoom + shift + TERRAIN_DELTA_ZOOM, fit_zoom(ext.bounds, 512), 0.0))
    return {
        "version": 8, "name": f"terrashade {name}",
        "metadata": {"terrashade:layer": name},
        "center": [round((w + e) / 2, 6), round((s + n) / 2, 6)], "zoom": round(zoom, 2),
        "sources": {
            "dem": {"type": "raster-dem", "url": dem_url(base, name, "mapbox", pairs), "encoding": "mapbox",
                    "tileSize": size},
            "shaded": {"type": "raster", "url": with_query(f"{base}/layers/{name}/tilejson.json",
                                                          [*pairs, ("format", "png")]), "tileSize": size},
        },
        "terrain": {"source": "dem", "exaggeration": 1},
        "sky": dict(SKY),
        "layers": [{"id": "background", "type": "background", "paint": {"background-color": BACKGROUND}},
                   {"id": "shaded", "type": "raster", "source": "shaded"}],
    }
