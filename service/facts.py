"""The one source of the service's facts: products and their formats, defaults and limits.

The argparse options (:mod:`service.cli`), the pydantic fields (:mod:`service.http.models`,
:mod:`service.jobs.blockers`) and the settings (:mod:`service.settings`) take their values from
here; a default or a limit changes in this file only. The compute core keeps its own parameter
defaults (:class:`compute.pipeline.terrain.TerrainParams`); what the edges offer of them is read off it.
"""

from __future__ import annotations

from dataclasses import dataclass

from terrashade.compute.blockers.fit import MAX_SPHERES_PER_MESH
from terrashade.compute.errors import InvalidParameter
from terrashade.compute.pipeline.radiance import RENDER_PRODUCTS
from terrashade.compute.pipeline.terrain import BLOCKER_PRODUCTS, PRODUCTS as TERRAIN_RASTER_PRODUCTS
from terrashade.tiles.grid import TILE_SIZES

# --- products and formats -------------------------------------------------------------------

SHADE_PRODUCTS = TERRAIN_RASTER_PRODUCTS + RENDER_PRODUCTS
"""Products of ``terrashade shade`` (rasters of a whole DEM)."""
PACKED_FORMATS = ("png", "webp")
"""Formats of the packed client layouts (transfer, horizon)."""


@dataclass(frozen=True)
class TileProduct:
    """What every edge and job asks of a tile product: one row of :data:`TILES` (issue 26). Code reads
    the row; product names are compared only here and where the edges parse them."""

    name: str
    formats: tuple[str, ...]
    """The formats it is encoded as; the first is the default."""
    lit: bool = False
    """Lit by a light and a sun at the layer's place (the render products): needs lighting and a material."""
    horizon: str = "auto"
    """The horizon mode of its sweeps (:class:`compute.pipeline.terrain.TerrainParams`): ``exact`` or ``auto``."""
    vis_domain: str = "primal"
    """Its visibility route: ``log`` (blockers add their log-SH) or ``primal``."""
    blockers: str = "none"
    """How sphere blockers enter: ``none`` (the terrain's alone), ``sky`` (their solid angle above the
    window's own horizons, closed form: :mod:`compute.blockers.sky`), ``log`` (the log route itself),
    ``ratio`` or ``difference`` (the tile without blockers carries their shadow:
    :func:`compute.pipeline.terrain.compose_blockers`)."""
    sun_shadow: bool = False
    """Blockers cast the directional sun's shadow too (their reach includes the sun's direction)."""
    packed: str | None = None
    """Its packed client layout in :data:`PACKED_FORMATS` (:mod:`tiles.packed`), or None."""
    normals: bool = False
    """Its packed layout carries the tile's normals after its bands."""
    directions: int | None = None
    """Its own default number of directions, or None: the sky's (settings, CLI)."""
    picture: str | None = None
    """How it is drawn in png/webp when not packed: ``rgba`` (8-bit sRGB, exposure) or ``grey`` (0..1)."""
    channels: str | None = None
    """Its float channels' names: ``sh`` (the 16 SH bands), ``rgb``, or None (the product's name)."""

    def packs(self, fmt: str | None) -> bool:
        """Whether its tiles in ``fmt`` are the packed client layout."""
        return self.packed is not None and fmt in PACKED_FORMATS


HORIZON_DIRECTIONS = 32
"""Directions of ``horizon`` tiles (the client's sun test) when a request names none: measured on the
demo DEM (tests/benchmarks/bench_client.py), 16 directions leave p99 13/255 against the server's
exact sun horizon, 32 leave 3/255 (the issue's bar is 4) for 70 KB more per tile."""
TILES = {p.name: p for p in (
    TileProduct("svf", ("png", "webp", "tif", "npy"), blockers="sky", picture="grey"),
    TileProduct("ao", ("png", "webp", "tif", "npy"), blockers="sky", picture="grey"),
    TileProduct("vis", ("exr", "npy", "tif"), vis_domain="log", blockers="log"),
    TileProduct("logvis", ("exr", "npy", "tif"), vis_domain="log", blockers="log"),
    TileProduct("shaded", ("png", "webp", "jpg", "exr", "npy"), lit=True, blockers="ratio", sun_shadow=True,
                picture="rgba", channels="rgb"),
    TileProduct("transfer", ("exr", "npy", "tif", "png", "webp"), lit=True, blockers="difference",
                packed="transfer", normals=True, channels="sh"),
    TileProduct("horizon", ("webp", "png", "npy"), horizon="exact", packed="horizon",
                directions=HORIZON_DIRECTIONS),
)}
"""The tile products. ``png`` and ``webp`` transfer and horizon tiles are the client layouts of
:mod:`tiles.packed` (8-bit RGB cells a browser decodes); ``npy`` horizons are the full-size float
degrees."""
TILE_FORMATS: dict[str, tuple[str, ...]] = {p.name: p.formats for p in TILES.values()}
"""Tile products and the formats each can be encoded as (the first is the default)."""
PACKED_PRODUCTS = tuple(p.name for p in TILES.values() if p.packed)
"""Products with a packed client layout (:mod:`tiles.packed`) in :data:`PACKED_FORMATS`."""
TILE_PRODUCTS = tuple(TILES)
TILE_RENDER_PRODUCTS = tuple(p.name for p in TILES.values() if p.lit)
assert set(TILE_RENDER_PRODUCTS) <= set(RENDER_PRODUCTS)


def tile_product(name: str) -> TileProduct:
    """The row of a tile product; :class:`compute.errors.InvalidParameter` naming the choices otherwise."""
    try:
        return TILES[name]
    except KeyError:
        raise InvalidParameter(f"tile product must be one of {', '.join(TILES)}, got {name!r}") from None


BLOCKER_SHADE_PRODUCTS = (*BLOCKER_PRODUCTS, *RENDER_PRODUCTS)
"""Products ``terrashade shade --blockers`` makes with blocker shadows."""
MEDIA_TYPES = {"png": "image/png", "webp": "image/webp", "jpg": "image/jpeg", "exr": "image/x-exr",
               "npy": "application/x-npy", "tif": "image/tiff"}
"""Media type of each tile format."""
TILEJSON_FORMATS = ("png", "webp", "exr", "npy")
DEM_ENCODINGS = ("mapbox", "terrarium", "float", "float32", "gray16", "exr")
"""DEM tile encodings over HTTP (``float`` is ``float32``)."""
STORE_ENCODINGS = ("float32", "exr", "mapbox", "terrarium")
EXPORT_ENCODINGS = ("mapbox", "terrarium", "gray16", "float32", "exr")
MESH_FORMATS = ("obj", "ply", "stl", "glb", "gltf")
TMS_ID = "WebMercatorQuad"
MAP_DEM_ENCODINGS = ("mapbox", "terrarium")
"""DEM encodings MapLibre's ``raster-dem`` reads, spelled as it spells them (and as the DEM tiles take them)."""

# --- defaults -------------------------------------------------------------------------------

RADIUS_M = 5_000.0
"""Horizon range of raster batches (``terrashade tiles DEM``) when none is given, metres (tiles of a
store default to the horizon: :data:`REACH_SUN_ELEVATION_DEG`)."""
REACH_SUN_ELEVATION_DEG = 1.0
"""Store tiles' default range: as far as the layer's relief can rise above a sun this high (with Earth
curvature), so that sunrise and sunset shadows are whole (service.jobs.reach)."""
MAX_REACH_M = 300_000.0
"""Longest horizon range of a tile, metres (8 800 m of relief reaches 253 km at 1°)."""
CURVATURE_FROM_M = 10_000.0
"""Ranges past this take Earth curvature and refraction (the drop's angle d/2R is 0.04° at 10 km,
0.4° at 100 km)."""
DIRECTIONS = 16
"""Horizon directions (azimuths) of the sky's visibility."""
SUN = (315.0, 45.0)
"""Sun azimuth and elevation without a date (the cartographic north-west light), degrees."""
SKY = "cie:12"
SKY_PATTERN = r"^(none|uniform|cie:([1-9]|1[0-5]))$"
SUN_MODES = ("directional", "sh", "none")
"""directional: a sharp sun with horizon penumbra and sphere ray tests; sh: folded into the SH light; none."""
SKY_IRRADIANCE = 0.25
SUN_IRRADIANCE = 1.0
ALBEDO = 0.5
PHONG_EXPONENT = 32.0
EXPOSURE_EV = 0.0
SPHERE_COUNT = 32
"""Spheres fitted to a mesh by default."""
METATILE = 4
TILE_SIZE = 256
WINDOW_RADIUS_M = 10_000.0
"""Horizon range kept across window seams when a raster is too large for one pass and no
``--radius`` is given."""
HEADER_TIMEOUT_S = 10.0
"""A connection's request line and headers must arrive within this, from its opening or its previous
response (nginx's client_header_timeout is 60 s; a public tile server can be stricter)."""
KEEP_ALIVE_S = 5
"""Idle keep-alive connections are closed after this."""
MAX_HEAD_BYTES = 16 * 1024
"""Largest request line and headers (nginx: large_client_header_buffers 4 × 8k)."""
MEMORY_MB = 640.0
"""Memory budget of one ``terrashade shade`` process (or Dask worker), MiB: the whole process's peak
(its resident set), not only its windows."""
PROCESS_BASELINE_MB = 160.0
"""What a shading process holds besides its windows, MiB, taken from the budget before windows are sized:
the terrain products (Python, numpy, rasterio, pyopencl with PoCL and the built kernels; a 64² svf shade
peaks at 150 MiB measured)."""
RENDER_BASELINE_MB = 224.0
"""The same for ``shaded`` and ``transfer`` (OpenImageIO, the render kernels, the L∗H table: a 64² shaded
shade peaks at 210 MiB measured)."""
GDAL_CACHE_MB = 64
"""GDAL's raster block cache of the CLI (MiB) unless ``GDAL_CACHEMAX`` is set; taken from the budget too
(GDAL's default, 5 % of RAM, sits outside any budget)."""

# --- limits ---------------------------------------------------------------------------------

LON_RANGE = (-180.0, 180.0)
LAT_RANGE = (-85.05, 85.05)
"""Latitudes of blockers and points: WebMercatorQuad's (±85.0511°), rounded in."""
HEIGHT_RANGE = (-12_000.0, 60_000.0)
"""Blocker and point heights, from the deepest trench to the stratosphere (aircraft), metres."""
MAX_SPHERE_RADIUS_M = 5_000.0
MIN_SPHERE_RADIUS_M = 1e-3
MAX_MESH_EXTENT_M = 20_000.0
"""How far a mesh blocker's spheres may reach from its origin, once scaled."""
MAX_MESH_SCALE = 1_000.0
SPHERES_PER_MESH = MAX_SPHERES_PER_MESH
"""Most spheres of one mesh blocker, over HTTP and in scene files alike."""
MAX_UPLOAD_FIT_SPHERES = 256
"""Most spheres one mesh upload may be fitted with (a cost bound: the fit takes about a quarter of
a second per sphere on a 2-core machine, 60 s for 256; the fitted set may then be edited up to
:data:`SPHERES_PER_MESH`)."""
MAX_BLOCKERS = 10_000
"""Most blockers of one layer (or scene file)."""
MAX_SCENE_SPHERES = 100_000
"""Most spheres of one scene file, once its meshes are placed (as the first scene form's)."""
DIRECTIONS_RANGE = (4, 64)
"""Horizon directions a tile or points request may ask for."""
MAX_TILE_RADIUS_M = MAX_REACH_M
MAX_POINTS_RADIUS_M = 20_000.0
MAX_POINTS = 65_536
"""Most points of one HTTP points request."""
MAX_POINT_TILES = 16
"""Most tiles the points of one request may spread over."""
POINTS_BODY_BYTES = 8 << 20
"""Largest body of a points request (65 536 points fit in about 5 MiB of JSON)."""
BELOW_TERRAIN_M = 1.0
"""A shading point deeper than this under the terrain surface gets a warning."""
MAX_ZOOM = 24
TILE_SIZE_CHOICES = TILE_SIZES

# --- frames (terrashade render, GET /layers/{layer}/views.{fmt}) ---------------------------------------
RENDER_SIZE = (960, 540)
"""Default frame size (the talk's)."""
RENDER_FOV_DEG = 50.0
"""Default vertical field of view, degrees."""
RENDER_FPS = 24.0
MAX_RENDER_SECONDS = 3600.0
MAX_KEYFRAMES = 100_000
"""Most keyframes of one blocker or camera path."""
MAX_RENDER_DEM_PIXELS = 4096 * 4096
"""Largest DEM a render reads whole."""
MAX_VIEW_PIXELS = 1920 * 1080
"""Largest frame of one HTTP view."""
VIEW_FORMATS = ("png", "jpg", "exr")
VIEW_RANGE_M = 4_000.0
"""Default ground range of an HTTP view: heights within this of the camera."""
MAX_VIEW_RANGE_M = 10_000.0
"""The renderer maps a window's columns with its centre row's spacing: over 2 × 10 km of Web Mercator rows
at 45° the rows' spacing drifts 0.3 %, 16 m at the window's corners (50 km would be 390 m)."""
VIEW_WINDOW_PX = 1024
"""Side of the height window an HTTP view reads (the zoom is the finest that covers its range)."""
VIDEO_FORMATS = (".mp4", ".webm", ".mkv", ".mov")
MAX_VIEW_SPHERES = 4096
"""Most blocker spheres one HTTP view draws (each an icosphere of 320 triangles)."""
MAX_CACHED_VIEW_BYTES = 32 << 20
"""Largest encoded view kept in the store's result cache (keyed by every input: :mod:`service.jobs.view_requests`)."""
