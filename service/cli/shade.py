"""``terrashade shade``, ``points`` and ``devices``: products of a whole DEM raster, shaded points
above it, and the OpenCL devices. The work is the job layer's (:mod:`service.jobs.windows`,
:mod:`service.jobs.points`)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np

from terrashade.compute.geometry import Grid, check_directions
from terrashade.compute.horizon.multires import LINE_SCHEDULE, PIXEL_SCHEDULE, MarchSchedule
from terrashade.compute.horizon.visibility import EPS_HF
from terrashade.compute.pipeline.terrain import HORIZON_MODES, VIS_DOMAINS, TerrainParams, band_names
from terrashade.service import facts
from terrashade.service.cli import options as opt
from terrashade.service.errors import EXIT_OK, UsageError
from terrashade.service.jobs import windows
from terrashade.service.settings import Settings
from terrashade.tiles.errors import BadParameter, UnsupportedDEM
from terrashade.tiles.raster import DemReader

log = logging.getLogger("terrashade")


def add_parsers(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    """``shade``, ``points`` and ``devices``."""
    _add_shade(sub, common)
    _add_points(sub, common)
    sub.add_parser("devices", help="list OpenCL devices", parents=[common])


def _add_shade(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    sh = sub.add_parser("shade", help="compute a terrain product of a DEM raster", parents=[common],
                        description="Compute sky-view factor, ambient occlusion, horizons or SH visibility of "
                                    "a georeferenced DEM; the output has the same grid and georeference.")
    opt.add_source(sh)
    sh.add_argument("-o", "--output", type=Path, required=True,
                    help="output file: GeoTIFF (float32) for the terrain products; shaded: .png, .tif (RGB, "
                         "georeferenced), .exr (linear half) or .npy; transfer: .exr, .npy or .tif")
    sh.add_argument("--product", choices=facts.SHADE_PRODUCTS, default="svf",
                    help="svf: sky-view factor; ao: cosine-weighted visible fraction; horizon: elevation "
                         "angle per direction (deg); logvis / vis: 16-band SH visibility; shaded: RGB picture "
                         "under sun and sky; transfer: 16-band diffuse SH transfer (default: svf)")
    opt.add_directions(sh)
    sh.add_argument("--radius", type=opt.number, default=None, metavar="M",
                    help="horizon search radius in metres (multires marches to it; exact ignores it)")
    sh.add_argument("--horizon", choices=HORIZON_MODES, default="auto",
                    help="exact: hull sweep, unlimited range; multires: SN08 marching; auto (default)")
    sh.add_argument("--march", choices=("lines", "pixels"), default="lines",
                    help="multires variant: lines (1-D pyramids along the sweep lines; default) or pixels "
                         "(per-pixel march over a 2-D pyramid)")
    sh.add_argument("--samples-per-octave", type=opt.positive_int, default=None,
                    help="multires samples per octave of distance (default 2)")
    sh.add_argument("--level-offset", type=opt.number, default=None,
                    help="multires: read the pyramid this many levels finer than the distance needs "
                         "(default 2 for lines, 3 for pixels)")
    sh.add_argument("--pyramid", choices=("max", "mean", "blend"), default=None,
                    help="multires pyramid (default max; the pixel march also offers mean and blend)")
    opt.add_backend(sh)
    sh.add_argument("--curvature", action="store_true", help="account for Earth curvature and refraction")
    sh.add_argument("--north", choices=("true", "grid"), default=None,
                    help="horizon product: band k looks at 360k/D degrees from true north (default) or from the "
                         "raster's grid north (they differ by the meridian convergence of projected CRSs)")
    sh.add_argument("--refraction", type=opt.number, default=0.13, help="refraction coefficient k (default 0.13)")
    sh.add_argument("--eps", type=opt.number, default=None,
                    help=f"ε of the height-field log-visibility (default {EPS_HF}, calibrated on real DEMs)")
    sh.add_argument("--vis-domain", choices=VIS_DOMAINS, default="primal",
                    help="vis product: primal (no exponentiation) or log (sh_exp of logvis)")
    _add_blockers(sh)
    sh.add_argument("--pixel-size", type=opt.number, default=None, metavar="M",
                    help="pixel size in metres (required for rasters without georeference)")
    sh.add_argument("--band", type=opt.positive_int, default=1, help="raster band holding heights (default 1)")
    sh.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sh.add_argument("--scheduler", default=None,
                    help="shade the windows of a large raster on Dask: local (a LocalCluster), tcp://HOST:8786, "
                         "or sync (this process, the default; $DASK_SCHEDULER_ADDRESS is honoured)")
    sh.add_argument("--workers", type=opt.positive_int, default=None, help="local cluster workers (implies local)")
    opt.add_render_options(sh)


def _add_points(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    pt = sub.add_parser("points", help="shade 3-D points on meshes above a DEM", parents=[common],
                        description="SH visibility and ao of points (with normals) above a DEM: the terrain's "
                                    "cast shadow by offset marching plus sphere blockers; JSON in, JSON out.")
    pt.add_argument("dem", type=Path, help="input DEM raster")
    pt.add_argument("--points", type=Path, required=True, help="points JSON (see README)")
    _add_blockers(pt)
    pt.add_argument("-o", "--output", type=Path, required=True, help="output JSON")
    opt.add_directions(pt)
    pt.add_argument("--radius", type=opt.number, default=None, metavar="M",
                    help="terrain search radius in metres (default: the raster's diagonal)")
    pt.add_argument("--eps", type=opt.number, default=None, help=f"ε of the height-field log-visibility "
                                                                 f"(default {EPS_HF})")
    pt.add_argument("--curvature", action="store_true", help="account for Earth curvature and refraction")
    opt.add_backend(pt)
    pt.add_argument("--pixel-size", type=opt.number, default=None, metavar="M", help="pixel size in metres")


def _add_blockers(p: argparse.ArgumentParser) -> None:
    p.add_argument("--blockers", type=Path, default=None, metavar="SCENE.json",
                   help="blockers (a JSON scene: {\"blockers\": [...]} as over HTTP, see README) casting soft "
                        "shadows")
    p.add_argument("--allow-external-meshes", action="store_true",
                   help="read scene mesh files outside the scene's folder (refused by default)")


def _params(args: argparse.Namespace) -> TerrainParams:
    schedule = None
    if args.samples_per_octave is not None or args.level_offset is not None or args.pyramid is not None:
        base = LINE_SCHEDULE if args.march == "lines" else PIXEL_SCHEDULE
        if args.march == "lines" and args.pyramid not in (None, "max"):
            raise UsageError("the line march uses a max pyramid; --pyramid mean/blend needs --march pixels")
        schedule = MarchSchedule(args.samples_per_octave or base.samples_per_octave,
                                 base.level_offset if args.level_offset is None else args.level_offset,
                                 args.pyramid or base.pyramid)
    return TerrainParams(directions=args.directions, horizon=args.horizon, radius_m=args.radius,
                         curvature=args.curvature, refraction=args.refraction,
                         eps=EPS_HF if args.eps is None else args.eps, vis_domain=args.vis_domain, march=args.march,
                         schedule=schedule)


def _north(args: argparse.Namespace, params: TerrainParams, reader: DemReader) -> TerrainParams:
    """The horizon product's directions turned to true north (unless ``--north grid``)."""
    if args.product != "horizon":
        if args.north is not None:
            raise UsageError(f"--north applies to the horizon product, not {args.product}")
        return params
    offset = 0.0 if args.north == "grid" else -reader.grid_north_deg()
    if offset and params.mode != "exact":
        raise UsageError("true-north horizons need exact horizons (--horizon exact or auto); add --north grid for "
                         "the multires march")
    return replace(params, azimuth_offset_deg=offset)


def band_tags(args: argparse.Namespace, params: TerrainParams, reader: DemReader) -> list[dict[str, str]] | None:
    """Per-band metadata of the horizon product: the azimuth and which north it is from."""
    if args.product != "horizon":
        return None
    north = args.north or "true"
    g = reader.grid_north_deg()
    return [{"azimuth_deg": f"{360.0 * k / params.directions:g}", "north": north,
             "grid_north_deg": f"{g:.6f}",
             "convention": f"degrees clockwise from {north} north; elevation angle of the horizon, degrees"}
            for k in range(params.directions)]


def _checked(args: argparse.Namespace, dem: Path) -> bool:
    """Whether the product is lit; usage errors for options that do not go with it."""
    from terrashade.tiles.images import check_output

    render = args.product in facts.TILE_RENDER_PRODUCTS
    if render:
        try:
            check_output(args.output, args.product)
        except BadParameter as exc:
            raise UsageError(str(exc)) from None
    else:
        opt.refuse_render_options(args, args.product)
    if args.blockers is not None and args.product not in facts.BLOCKER_SHADE_PRODUCTS:
        allowed = facts.BLOCKER_SHADE_PRODUCTS
        raise UsageError(f"--blockers applies to the {', '.join(allowed[:-1])} and {allowed[-1]} products, not "
                         f"{args.product}")
    out = args.output
    if out.exists() and dem.exists() and out.resolve() == dem.resolve():
        raise UsageError(f"the output {out} would overwrite the input DEM")
    return render


def _context(args: argparse.Namespace, settings: Settings, dem: Path, reader: DemReader, params: TerrainParams,
             render: bool) -> tuple[windows.ShadeContext, list[str]]:
    scene = None
    if args.blockers is not None:
        from terrashade.service.jobs.scenes import scene_spheres

        scene = scene_spheres(args.blockers, reader, args.allow_external_meshes)
        log.info("%d sphere blockers", len(scene))
        warn_buried(scene, reader)
    lighting = material = albedo = None
    if render:
        lighting, material, albedo = opt.render_setup(args, reader)
        from terrashade.compute.pipeline.radiance import band_names as render_bands

        names = render_bands(args.product)
    else:
        names = band_names(args.product, params)
    whole = Grid.from_spacing(reader.dx, reader.dy)
    ctx = windows.ShadeContext(str(dem.resolve()), args.pixel_size, args.band, args.product, params, render,
                               lighting, material, None if albedo is None else str(albedo), scene,
                               whole.nominal_spacing, len(names), args.backend or settings.backend,
                               args.device or settings.device)
    return ctx, names


def cmd_shade(args: argparse.Namespace, settings: Settings) -> int:
    """``terrashade shade``."""
    from terrashade.tiles.images import ImageSink
    from terrashade.tiles.raster import RasterWriter

    dem = opt.source_path(args)
    render = _checked(args, dem)
    params = _params(args)
    backend = opt.backend(args, settings)
    log.info("backend: %s (%s)", backend.name, getattr(backend, "device", ""))
    with DemReader(dem, pixel_size=args.pixel_size, band=args.band) as reader:
        params = _north(args, params, reader)
        ctx, names = _context(args, settings, dem, reader, params, render)
        spacing = float(min(reader.dx.min(), reader.dy.min()))
        plan = windows.plan_shade(reader.shape, spacing, params, backend.name, len(names), render, settings.memory_mb)
        if plan.far_levels:
            from terrashade.service.jobs.raster_far import build_levels

            ctx = replace(ctx, levels=build_levels(reader, plan.far_levels), far_range_px=plan.far_range_px,
                          spacing_m=spacing, near_px=plan.halo_px)
            log.info("%d windows with a %d px halo, the rest of the range from %d coarser levels",
                     len(plan.windows), plan.halo_px, plan.far_levels)
        elif len(plan.windows) > 1:
            log.info("%d windows with a %.0f m halo", len(plan.windows), plan.radius_m)
        mode = params.mode
        log.info("horizons: %s, %d directions", mode, params.directions)
        engine = windows.shade_engine(args.scheduler, args.workers)
        bar = opt.progress(len(plan.windows) * params.directions, args.quiet)
        t0 = time.perf_counter()
        try:
            sink = (ImageSink(args.output, args.product, reader, names, args.exposure) if render
                    else RasterWriter(args.output, reader, len(names), names,
                                      band_tags=band_tags(args, params, reader)))
            with sink as writer:
                results: Iterator[tuple[windows.Window, np.ndarray | None]]
                if engine is None:
                    step = bar.update if bar is not None else None
                    results = ((w, windows.shade_window_task(ctx, w, reader, backend, step)) for w in plan.windows)
                else:
                    results = engine.map_windows(ctx, plan.windows, bar)
                if not windows.write_all(results, writer, len(names)):
                    raise UnsupportedDEM(f"{dem}: every pixel is nodata")
        finally:
            if bar is not None:
                bar.close()
            if engine is not None:
                engine.close()
    log.info("done in %.2f s", time.perf_counter() - t0)
    print(f"wrote {args.output} ({args.product}, {len(names)} band{'s' if len(names) > 1 else ''}, "
          f"{reader.shape[1]} x {reader.shape[0]}, {mode} horizons, {params.directions} directions, {backend.name})")
    return EXIT_OK


def warn_buried(spheres: np.ndarray, reader: DemReader, height: np.ndarray | None = None) -> None:
    """Warn (and go on) about spheres buried under the terrain."""
    if len(spheres) == 0:
        return
    from terrashade.service.jobs.scenes import below_terrain

    if height is None:
        r0, r1 = int(max(0, np.floor(spheres[:, 0].min()))), int(np.ceil(spheres[:, 0].max())) + 1
        c0, c1 = int(max(0, np.floor(spheres[:, 1].min()))), int(np.ceil(spheres[:, 1].max())) + 1
        rows, cols = reader.shape
        r1, c1 = min(r1, rows), min(c1, cols)
        if r0 >= r1 or c0 >= c1:
            return
        buried = below_terrain(spheres - np.array([r0, c0, 0.0, 0.0]), reader.read((r0, r1), (c0, c1)))
    else:
        buried = below_terrain(spheres, height)
    if buried:
        shown = ", ".join(str(i) for i in buried[:10]) + (" ..." if len(buried) > 10 else "")
        print(f"terrashade: warning: {len(buried)} sphere(s) lie entirely below the terrain and cast nothing "
              f"(sphere index {shown}; listed spheres first, then each mesh's)", file=sys.stderr)


def cmd_points(args: argparse.Namespace, settings: Settings) -> int:
    """``terrashade points``: through the backend, as the HTTP route (:mod:`service.jobs.points`)."""
    from terrashade.service.jobs import points as point_jobs
    from terrashade.tiles.images import atomic_path

    eps = EPS_HF if args.eps is None else args.eps
    if not 0.0 < eps < 1.0:
        raise BadParameter(f"eps must be in (0, 1), got {eps}")
    if args.radius is not None and not args.radius > 0:
        raise BadParameter(f"radius must be a positive number of metres, got {args.radius}")
    check_directions(args.directions)
    backend = opt.backend(args, settings)
    t0 = time.perf_counter()
    with DemReader(args.dem, pixel_size=args.pixel_size) as reader:
        got = point_jobs.shade_in_raster(backend, reader, args.points, args.blockers, args.allow_external_meshes,
                                         directions=args.directions, eps=eps, radius_m=args.radius,
                                         curvature=args.curvature)
        warn_buried(got.spheres, reader, got.heights)
    log.info("%d points in %.3f s", len(got.given), time.perf_counter() - t0)
    warning = got.shaded.warning(first=True)
    if warning:
        print(f"terrashade: warning: {warning}", file=sys.stderr)
    doc = {"conventions": point_jobs.CONVENTIONS,
           "points": [{"position": p, **row} for p, row in zip(got.given, got.shaded.rows(), strict=True)]}
    with atomic_path(args.output) as tmp:
        Path(tmp).write_text(json.dumps(doc))
    print(f"wrote {args.output} ({len(got.given)} points, {backend.name})")
    return EXIT_OK


def cmd_devices(args: argparse.Namespace, settings: Settings) -> int:
    """``terrashade devices``."""
    from terrashade.compute.errors import DeviceUnavailable
    from terrashade.compute.runtime.backend import DEVICE_ENV, devices

    found = devices()
    if not found:
        raise DeviceUnavailable("no OpenCL device found")
    for d in found:
        print(f"{'*' if d['default'] else ' '} {d['key']}  {d['label']}  (OpenCL {d['version']}, {d['units']} units, "
              f"{d['memory_mib']} MiB)")
    print(f"(* = default; choose with --device or {DEVICE_ENV})")
    return EXIT_OK


COMMANDS = {"shade": cmd_shade, "points": cmd_points, "devices": cmd_devices}
