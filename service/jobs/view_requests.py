"""Views of a tile-store layer (``GET /layers/{layer}/views.{fmt}``): a frame from a camera over the
layer's heights and blockers, for simulator previews and flight planning.

The heights are one window of the layer around the camera, at the finest zoom whose
:data:`~service.facts.VIEW_WINDOW_PX`-px window holds ``range_m`` on each side; blockers are the
layer's (each sphere drawn as an icosphere, a mesh's spheres owned by it). The ETag is a digest of
every input: the DEM versions under the window, the blockers that reach it (their content, so the ETag
comes back when a blocker added is removed), the request and the code. Rendered views are kept in the
store's result cache under that digest (shared by replicas, evicted with the tiles).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from terrashade.compute.pipeline.params import TerrainParams
from terrashade.compute.render.frame import MeshMaterial, Scene
from terrashade.compute.render.view import Meshes
from terrashade.compute.runtime.backend import Backend
from terrashade.service import facts
from terrashade.service.jobs import code_version
from terrashade.service.jobs.blockers import flatten
from terrashade.service.jobs.frames import Place, sphere_parts
from terrashade.service.jobs.lighting import TileLight, tile_lighting
from terrashade.service.jobs.tiles import frame_grid, spheres_in_frame
from terrashade.service.jobs.views import CameraKey, Target
from terrashade.tiles import grid, halo
from terrashade.tiles.errors import BadParameter, TileNotFound
from terrashade.tiles.store import TileStore, window_box

NUMPY_VIEW_PIXELS = 128 * 128
"""Largest view the numpy backend renders (the references are slow)."""


@dataclass(frozen=True)
class ViewRequest:
    """A view's camera, frame, light and options (the HTTP query)."""

    lon: float
    lat: float
    height_m: float
    heading_deg: float
    pitch_deg: float
    fov_deg: float
    look_at: tuple[float, float, float] | None
    width: int
    height: int
    range_m: float
    blockers: bool
    directions: int
    exposure: float
    fmt: str
    light: TileLight

    def camera_key(self) -> CameraKey:
        """The camera as a render scene's key."""
        look = None if self.look_at is None else Target(lon=self.look_at[0], lat=self.look_at[1],
                                                         height_m=self.look_at[2])
        if look is not None:
            return CameraKey(lon=self.lon, lat=self.lat, height_m=self.height_m, fov_deg=self.fov_deg, look_at=look)
        return CameraKey(lon=self.lon, lat=self.lat, height_m=self.height_m, heading_deg=self.heading_deg,
                         pitch_deg=self.pitch_deg, fov_deg=self.fov_deg)


@dataclass(frozen=True)
class Prepared:
    """What a view reads (found by store look-ups only, nothing rendered): zoom, tile, halo, the blockers
    that reach it, its content key and ETag."""

    zoom: int
    x: int
    y: int
    radius_px: int
    size: int
    etag: str
    blockers_version: int
    box: tuple[float, float, float, float]
    blockers: tuple[dict, ...] = ()
    dem_version: int = 0

    @property
    def key(self) -> str:
        """The view's result-cache key (its ETag's digest: every input)."""
        return "view:" + self.etag.strip('"')


def view_zoom(lat: float, range_m: float, minzoom: int, maxzoom: int, size: int) -> int:
    """The finest zoom (within the layer's) whose window of :data:`facts.VIEW_WINDOW_PX` px spans
    ``2·range_m`` at the latitude."""
    for z in range(maxzoom, minzoom - 1, -1):
        if 2.0 * range_m <= facts.VIEW_WINDOW_PX * grid.pixel_size_m(z, size) * math.cos(math.radians(lat)):
            return z
    return minzoom


def prepare(store: TileStore, layer: str, req: ViewRequest, backend_id: str) -> Prepared:
    """The view's window, blockers and ETag: 404 when the layer has no DEM under the camera. The ETag is a
    digest of the inputs' content (the blockers that reach the window, not the layer's blocker version),
    so a view's ETag comes back when its inputs do."""
    lay = store.layer(layer)
    s = store.layer_summary(layer)
    if not s["tiles"]:
        raise TileNotFound(f"layer {layer!r} has no tiles")
    z = view_zoom(req.lat, req.range_m, s["minzoom"], s["maxzoom"], lay.tile_size)
    _, x, y = grid.tile_for(req.lon, req.lat, z)
    if not store.has_dem(layer, z, x, y):
        raise TileNotFound(f"layer {layer!r} has no DEM tile under the camera ({z}/{x}/{y})")
    size = lay.tile_size
    # the range on every side of the camera, wherever it stands in its tile
    r = int(math.ceil(req.range_m / (grid.pixel_size_m(z, size) * math.cos(math.radians(req.lat)))))
    r = min(max(r, 1), facts.VIEW_WINDOW_PX // 2)
    box = window_box(z, x, y, size, r)
    version = store.blockers_head(layer) if req.blockers else 0
    near = tuple(near_blockers(store, layer, version, box)) if req.blockers else ()
    dem = store.dem_version(layer, box, max_zoom=z)
    drawn = [{k: v for k, v in b.items() if k != "id"} for b in near]  # (an id changes no pixel)
    inputs = {"dem": dem, "store": store.identity, "blockers": drawn, "zoom": z, "tile": [x, y, r],
              "request": asdict(req), "backend": backend_id, "code": code_version()}
    digest = hashlib.sha256(json.dumps(inputs, sort_keys=True, default=str).encode()).hexdigest()
    return Prepared(z, x, y, r, size, f'"{digest[:40]}"', version, box, near, dem)


def cached_view(store: TileStore, prep: Prepared) -> tuple[str, bytes] | None:
    """``(media type, bytes)`` of a view already rendered with these inputs (the store's result cache)."""
    return store.get_result(prep.key)


def kept_or_checked(store: TileStore, layer: str, req: ViewRequest, prep: Prepared) -> tuple[str, bytes] | None:
    """The kept view (:func:`cached_view`), else None once the camera is known to stand above the terrain
    (422 otherwise: refused before any work, never a grey picture rendered and cached). Only views that
    were rendered are kept, so a kept view needs no check, and warm views read no DEM tile."""
    from terrashade.service.jobs.frames import bilinear_height, check_above_ground

    kept = cached_view(store, prep)
    if kept is not None:
        return kept
    under = store.dem_heights(layer, prep.zoom, prep.x, prep.y)
    if under is not None:
        size = prep.size
        gr, gc = grid.lonlat_to_global_pixel(prep.zoom, np.array([req.lon]), np.array([req.lat]), size)
        check_above_ground(req.height_m, bilinear_height(under, float(gr[0]) - prep.y * size - 0.5,
                                                         float(gc[0]) - prep.x * size - 0.5))
    return None


def _scene(frame: grid.TileFrame, prep: Prepared) -> Scene:
    """The blockers the ETag names, as a scene: every sphere an icosphere, a mesh's spheres owned by it."""
    bl = list(prep.blockers)
    parts, spheres, owner = [], [], []
    for k, b in enumerate(bl):
        s = spheres_in_frame(frame, flatten([b]))
        spheres.append(s)
        owner.append(np.full(len(s), k))
        parts.append(sphere_parts(s))
    if not bl:
        return Scene()
    return Scene(Meshes.concat(parts), (MeshMaterial(),) * len(bl), np.concatenate(spheres), np.concatenate(owner))


def store_place(store: TileStore, layer: str, req: ViewRequest, prep: Prepared) -> tuple[Place, grid.TileFrame]:
    """The layer's heights in the view's window, as a place (Web Mercator: grid north is true north)."""
    w = halo.assemble(store.fetcher(layer), prep.zoom, prep.x, prep.y, size=prep.size, radius_px=prep.radius_px)
    g = frame_grid(w.frame)
    return Place(w.heights, g, 0.0, lambda lon, lat, h: w.frame.to_local(lon, lat, h)), w.frame


def near_blockers(store: TileStore, layer: str, version: int, box: tuple[float, float, float, float]) -> list[dict]:
    """The layer's blockers (at ``version``) that can reach the window ``box``, as render-scene blockers:
    at most :data:`facts.MAX_VIEW_SPHERES` spheres (refused before any work)."""
    from terrashade.compute.runtime.layouts import SIN_MIN
    from terrashade.tiles.store import sphere_box

    _, every = store.get_blockers(layer, version or None)
    x0, y0, x1, y1 = box

    def near(b: dict) -> bool:
        return any(bx0 < x1 and bx1 > x0 and by0 < y1 and by1 > y0 for bx0, by0, bx1, by1 in (
            sphere_box(s["lon"], s["lat"], s["radius_m"] / SIN_MIN) for s in flatten([b])))

    out = [b for b in every if near(b)]
    count = sum(len(flatten([b])) for b in out)
    if count > facts.MAX_VIEW_SPHERES:
        raise BadParameter(f"blockers: {count} spheres reach this view, more than the {facts.MAX_VIEW_SPHERES} one "
                           "view draws; narrow range_m or ask with blockers=false")
    keys = ("kind", "id", "lon", "lat", "height_m", "radius_m", "orientation", "scale", "spheres")
    return [{k: b[k] for k in keys if k in b} for b in out]


def render_view(store: TileStore, layer: str, req: ViewRequest, prep: Prepared, backend: Backend) -> tuple[str, bytes]:
    """``(media type, bytes)`` of the view."""
    from terrashade.service.jobs.footage import pixels_8bit
    from terrashade.service.jobs.frames import camera_of
    from terrashade.tiles.images import encode_image

    if backend.name == "numpy" and req.width * req.height > NUMPY_VIEW_PIXELS:
        raise BadParameter(f"width x height: the numpy backend renders views of at most {NUMPY_VIEW_PIXELS} pixels")
    kept = cached_view(store, prep)
    if kept is not None:  # (rendered meanwhile by an identical request, here or in another replica)
        return kept
    place, frame = store_place(store, layer, req, prep)
    lighting, material = tile_lighting(req.light, (req.lon, req.lat, float(np.nanmean(place.heights))))
    renderer = backend.renderer(place.heights, place.grid, lighting, material, TerrainParams(directions=req.directions))
    f = renderer.render(camera_of(req.camera_key(), place, (req.width, req.height)),
                        _scene(frame, prep) if req.blockers else Scene())
    if req.fmt == "exr":
        rgb = np.nan_to_num(f.rgb.astype(np.float32) * np.float32(2.0**req.exposure))
        media, data = encode_image(rgb, "exr", ["R", "G", "B"])
    else:
        media, data = encode_image(np.ascontiguousarray(pixels_8bit(f, req.exposure).transpose(2, 0, 1)), req.fmt,
                                   ["R", "G", "B"], attributes={"Compression": "jpeg:90"} if req.fmt == "jpg" else None)
    if len(data) <= facts.MAX_CACHED_VIEW_BYTES:
        store.put_result(prep.key, layer=layer, z=prep.zoom, x=prep.x, y=prep.y, product="view", phash=prep.key,
                         inputs={"dem": prep.dem_version}, code_version=code_version(), media_type=media, data=data,
                         window=prep.box)
    return media, data
