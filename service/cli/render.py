"""``terrashade render``: perspective frames of a DEM and animated meshes (:mod:`compute.render.frame`).

The scene is a render scene file (:mod:`service.jobs.views`) or one of the talk's three scenes
(``--showcase``, built by :mod:`service.jobs.showcase`); the camera comes from the scene's path or
from ``--camera``/``--look-at``; the light as ``terrashade shade --product shaded`` takes it.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path
from typing import Any

from terrashade.service import facts
from terrashade.service.cli import options as opt
from terrashade.service.errors import EXIT_OK
from terrashade.service.settings import Settings
from terrashade.tiles.errors import BadParameter

log = logging.getLogger("terrashade")


def add_parsers(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    """The ``render`` parser."""
    from terrashade.service.jobs.showcase import SCENES

    p = sub.add_parser("render", parents=[common], help="render perspective frames of a DEM and animated meshes",
                       description="Frames of a DEM with animated mesh blockers: soft sky and sun shadows of the "
                                   "terrain and the meshes on each other (the EGSR 2015 renderer).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("dem", nargs="?", type=Path, help="a georeferenced DEM raster")
    src.add_argument("--showcase", choices=SCENES, help="build and render one of the talk's scenes")
    src.add_argument("--store", type=opt.store_location,
                     help="render a tile store's layer (with --layer) and its blockers")
    p.add_argument("--layer", default=None, help="the store's layer (with --store)")
    p.add_argument("--range", type=opt.number, default=facts.VIEW_RANGE_M, metavar="M",
                   help=f"with --store: terrain read around the first camera (default {facts.VIEW_RANGE_M:g} m, "
                        f"at most {facts.MAX_VIEW_RANGE_M:g})")
    p.add_argument("-o", "--output", type=Path, required=True,
                   help="a frame (.png, .jpg, .exr linear), a video (.mp4, .webm, .mkv, .mov) or a folder of PNGs")
    p.add_argument("--scene", type=Path, default=None, help="render scene JSON (blockers, animation, camera path)")
    p.add_argument("--allow-external-meshes", action="store_true", help="let the scene read meshes outside its folder")
    cam = p.add_argument_group("camera (overrides the scene's path)")
    cam.add_argument("--camera", default=None, metavar="LON,LAT,H", help="camera position, degrees and metres")
    cam.add_argument("--look-at", default=None, metavar="LON,LAT,H", help="the point the camera looks at")
    cam.add_argument("--heading", type=opt.number, default=None, metavar="DEG",
                     help="compass heading (true north; default 0; not with --look-at)")
    cam.add_argument("--pitch", type=opt.number, default=None, metavar="DEG",
                     help="pitch, negative down (default -15; not with --look-at)")
    cam.add_argument("--fov", type=opt.number, default=facts.RENDER_FOV_DEG, metavar="DEG", help="vertical fov")
    cam.add_argument("--size", default=f"{facts.RENDER_SIZE[0]}x{facts.RENDER_SIZE[1]}", metavar="WxH")
    tm = p.add_argument_group("time")
    tm.add_argument("--frames", default=None, metavar="FIRST:LAST",
                    help="frame range (default: all; frame 0 for an image)")
    tm.add_argument("--fps", type=opt.number, default=None, help="frames per second (default: the scene's)")
    p.add_argument("--workdir", type=Path, default=None, help="where --showcase writes its scene (default: a cache)")
    opt.add_directions(p)
    opt.add_render_options(p)
    opt.add_backend(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def _triple(text: str, name: str) -> tuple[float, float, float]:
    try:
        a, b, c = (float(v) for v in text.split(","))
    except ValueError:
        raise BadParameter(f"{name} must be LON,LAT,H (three numbers), got {text!r}") from None
    return a, b, c


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise BadParameter(f"--size must be WxH, got {text!r}") from None
    from terrashade.compute.render.camera import MAX_PIXELS

    if not (16 <= w <= 8192 and 16 <= h <= 8192 and w * h <= MAX_PIXELS):
        raise BadParameter(f"--size must be 16..8192 on each side and at most {MAX_PIXELS} pixels, got {w}x{h}")
    return w, h


def _frames(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        a, _, b = text.partition(":")
        return int(a), int(b or a)
    except ValueError:
        raise BadParameter(f"--frames must be FIRST:LAST, got {text!r}") from None


def _scene(args: argparse.Namespace) -> tuple[Any, Path, Path | None]:
    """(document, its folder, the DEM)."""
    from pydantic import ValidationError

    from terrashade.service.jobs import showcase
    from terrashade.service.jobs.blockers import BlockerError, message
    from terrashade.service.jobs.views import RenderDocument
    from terrashade.tiles.scene import read_json

    if args.store is not None:
        path, dem = args.scene, None
        folder = path.parent if path is not None else Path(".")
    elif args.showcase:
        cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "terrashade" / "showcase"
        folder = args.workdir or cache / args.showcase
        path = args.scene or showcase.build(args.showcase, folder)
        dem = folder / "dem.tif"
    else:
        path, dem = args.scene, args.dem
        folder = path.parent if path is not None else Path(".")
    raw = read_json(path, "scene", "blockers") if path is not None else {"blockers": []}
    try:
        doc = RenderDocument.model_validate(raw)
    except ValidationError as exc:
        raise BlockerError(f"scene {path}: {message(exc)}") from None
    if args.fps is not None:
        doc = doc.model_copy(update={"fps": args.fps})
    return doc, folder, dem


def _cameras(args: argparse.Namespace, doc: Any) -> list:
    from terrashade.service.jobs.views import CameraKey, Target

    if args.camera is None:
        if args.look_at is not None:
            raise BadParameter("--look-at needs --camera")
        return doc.camera
    lon, lat, h = _triple(args.camera, "--camera")
    look = None
    if args.look_at is not None:
        a, b, c = _triple(args.look_at, "--look-at")
        look = Target(lon=a, lat=b, height_m=c)
    aim = {k: v for k, v in (("heading_deg", args.heading), ("pitch_deg", args.pitch)) if v is not None}
    if look is not None and aim:
        raise BadParameter("--look-at aims the camera; leave out --heading and --pitch with it")
    return [CameraKey(lon=lon, lat=lat, height_m=h, fov_deg=args.fov, look_at=look, **aim)]


def _open(dem: Path) -> Any:
    """The DEM, refused with the render's reason when it has no georeference."""
    from terrashade.tiles.errors import UnsupportedDEM
    from terrashade.tiles.raster import DemReader
    from terrashade.tiles.scene import UnsupportedScene

    try:
        return DemReader(dem)
    except UnsupportedDEM as exc:
        if "no georeference" in str(exc):
            raise UnsupportedScene(f"{dem}: a render places its camera and blockers in degrees, which needs a "
                                   "georeferenced DEM") from None
        raise


def _store_place(args: argparse.Namespace, doc: Any, cams: list) -> tuple[Any, Any, Any]:
    """A store layer's window around the first camera, the scene with the layer's blockers added, and the
    sun's place (the window's centre)."""
    import numpy as np

    from terrashade.service.jobs import view_requests
    from terrashade.service.jobs.lighting import TileLight, TilePlace
    from terrashade.service.jobs.views import RenderBlocker
    from terrashade.tiles.store import TileStore

    if args.layer is None:
        raise BadParameter("--store needs --layer")
    if not 0 < args.range <= facts.MAX_VIEW_RANGE_M:
        raise BadParameter(f"--range must be within (0, {facts.MAX_VIEW_RANGE_M:g}] metres, got {args.range}")
    if not cams:
        raise BadParameter("no camera: give --camera (or a look-at) or a camera path in the scene")
    if isinstance(args.store, Path) and not args.store.is_file():
        raise BadParameter(f"--store {args.store}: no such tile store")
    c = cams[0]
    store = TileStore(args.store, create=False)
    req = view_requests.ViewRequest(c.lon, c.lat, c.height_m, c.heading_deg, c.pitch_deg, c.fov_deg, None, 16, 16,
                                    float(args.range), True, args.directions, 0.0, "png", TileLight())
    prep = view_requests.prepare(store, args.layer, req, "cli")
    place, _ = view_requests.store_place(store, args.layer, req, prep)
    extra = [RenderBlocker.model_validate(b) for b in prep.blockers]
    alt = float(np.nanmean(place.heights))
    return place, doc.model_copy(update={"blockers": [*doc.blockers, *extra]}), TilePlace(c.lon, c.lat, np.full(
        (5, 5), alt, np.float32))


def cmd_render(args: argparse.Namespace, settings: Settings) -> int:
    """``terrashade render``."""
    from terrashade.compute.pipeline.params import TerrainParams
    from terrashade.service.jobs import footage, frames

    args.product = "shaded"
    size = _size(args.size)
    doc, folder, dem = _scene(args)
    image = args.output.suffix.lower() in footage.IMAGE_FORMATS
    times = frames.frame_times(doc, _frames(args.frames) or ((0, 0) if image else None))
    footage.output_kind(args.output, len(times))
    backend = opt.backend(args, settings)
    t0 = time.perf_counter()
    cams = _cameras(args, doc)
    if dem is None:
        place, doc, sun_place = _store_place(args, doc, cams)
        lighting, material, albedo = opt.render_setup(args, sun_place)
        items = frames.bodies(doc, folder, args.allow_external_meshes)
    else:
        with _open(dem) as reader:
            place = frames.raster_place(reader)
            lighting, material, albedo = opt.render_setup(args, reader)
            items = frames.bodies(doc, folder, args.allow_external_meshes)
    if albedo is not None:
        raise BadParameter("--albedo: a render takes one albedo (a number or R,G,B), not a raster")
    renderer = backend.renderer(place.heights, place.grid, lighting, material,
                                TerrainParams(directions=args.directions))
    bar = opt.progress(len(times), args.quiet, unit="frame", desc="render")
    seq = frames.render_frames(renderer, items, place, cams, times, size)

    def ticking() -> Any:
        for f in seq:
            if bar is not None:
                bar.update(1)
            yield f

    try:
        n = footage.write_frames(args.output, ticking(), len(times), doc.fps, args.exposure)
    finally:
        if bar is not None:
            bar.close()
    dt = time.perf_counter() - t0
    log.info("%s", json.dumps({"frames": n, "seconds": round(dt, 3)}))
    print(f"wrote {args.output} ({n} frame{'s' if n > 1 else ''}, {size[0]} x {size[1]}, {len(doc.blockers)} blockers, "
          f"{renderer.backend}, {n / dt:.2f} frames/s)")
    return EXIT_OK


COMMANDS = {"render": cmd_render}
