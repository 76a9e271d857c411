"""The ``terrashade`` command line.

Exit codes: 0 success, 2 bad usage, 3 bad input data (unreadable or unsupported DEM, out-of-range
parameter), 4 no usable OpenCL device, 1 anything else (with a one-line message; set
``TERRASHADE_DEBUG=1`` for the traceback). Outputs are written atomically: a failed run leaves
no file behind.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sqlite3
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_INPUT, EXIT_DEVICE = 0, 1, 2, 3, 4
MEMORY_ENV = "TERRASHADE_MEMORY_MB"
DEFAULT_MEMORY_MB = 640
GDAL_CACHEMAX_MB = "256"
"""GDAL's raster block cache (MB) unless ``GDAL_CACHEMAX`` is set."""
WINDOW_RADIUS_M = 10_000.0
"""Horizon range kept across window seams when a raster is too large for one pass and no
``--radius`` is given."""

log = logging.getLogger("terrashade")


class CLIError(Exception):
    """A user-facing failure with its exit code."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    return v


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def add_render_options(p: argparse.ArgumentParser) -> None:
    """The lighting and material groups of the shaded and transfer products (``shade``, ``tiles``)."""
    lg = p.add_argument_group("lighting (shaded)")
    lg.add_argument("--sun-azimuth", type=_float, default=None, metavar="DEG",
                    help="sun compass azimuth, clockwise from true north (default 315)")
    lg.add_argument("--sun-elevation", type=_float, default=None, metavar="DEG",
                    help="sun elevation above the horizon (default 45; below 0 is night)")
    lg.add_argument("--datetime", default=None, metavar="ISO-8601",
                    help="place the sun by date and time with a UTC offset (e.g. 2026-06-21T15:00+02:00), "
                         "seen from the DEM's centre (NREL SPA, refraction included)")
    lg.add_argument("--sun-irradiance", default="1", metavar="E|R,G,B",
                    help="sun irradiance at normal incidence (default 1)")
    lg.add_argument("--sun-mode", choices=("directional", "sh", "none"), default="directional",
                    help="directional: sharp sun with horizon penumbra and sphere ray tests (default); sh: fold "
                         "the sun into the SH light (soft only); none: no sun")
    lg.add_argument("--sky", default=None, metavar="none|uniform|cie:N",
                    help="sky model: uniform, or the CIE standard general sky type N = 1..15 (1-5 overcast, "
                         "6-10 partly cloudy, 11-15 clear; default cie:12, or none with --envmap/--sh-light)")
    lg.add_argument("--sky-irradiance", default=str(0.25), metavar="E|R,G,B",
                    help="horizontal irradiance of the unoccluded sky (default 0.25)")
    lg.add_argument("--envmap", type=Path, default=None, metavar="FILE",
                    help="lat-long HDR environment map (.hdr, .exr; centre column looks north, row 0 the zenith)")
    lg.add_argument("--envmap-scale", type=_float, default=1.0, help="radiance scale of the environment map")
    lg.add_argument("--envmap-rotation", type=_float, default=0.0, metavar="DEG",
                    help="compass azimuth the map's centre column looks at (default 0, north)")
    lg.add_argument("--sh-light", type=Path, default=None, metavar="FILE",
                    help="raw SH radiance: JSON list or .npy of 16 (grey) or 3 x 16 (RGB) coefficients")
    mt = p.add_argument_group("material and picture (shaded)")
    mt.add_argument("--albedo", default=None, metavar="A|R,G,B|RASTER",
                    help="diffuse albedo in [0, 1]: one number, R,G,B, or a raster on the DEM's grid (default 0.5)")
    mt.add_argument("--specular", default=None, metavar="K|R,G,B", help="Phong specular colour (default 0: none)")
    mt.add_argument("--phong-exponent", type=_float, default=32.0, help="normalized Phong exponent (default 32)")
    mt.add_argument("--glossy", choices=("log", "triple"), default="log",
                    help="glossy route: log (the talk's log-BRDF, DC-renormalized) or triple (triple product)")
    mt.add_argument("--view", default=None, metavar="AZ,EL", help="view direction (default: nadir, 0,90)")
    mt.add_argument("--exposure", type=_float, default=0.0, metavar="EV",
                    help="exposure in stops for 8-bit outputs: sRGB(pi * 2^EV * radiance) (default 0)")
    p.set_defaults(render_defaults={a.dest: a.default for g in (lg, mt) for a in g._group_actions})


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for the docs and the tests)."""
    from compute.render import RENDER_PRODUCTS
    from compute.terrain import HORIZON_MODES, PRODUCTS, VIS_DOMAINS

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    ap = argparse.ArgumentParser(prog="terrashade", description="Soft terrain shadowing with log-SH visibility.",
                                 parents=[common])
    sub = ap.add_subparsers(dest="command", required=True)

    sh = sub.add_parser("shade", help="compute a terrain product of a DEM raster", parents=[common],
                        description="Compute sky-view factor, ambient occlusion, horizons or SH visibility of "
                                    "a georeferenced DEM; the output has the same grid and georeference.")
    src = sh.add_mutually_exclusive_group(required=True)
    src.add_argument("dem", nargs="?", type=Path, help="input DEM raster (GeoTIFF, COG, any GDAL raster)")
    src.add_argument("--demo", action="store_true", help="use the bundled demo DEM (Sierra Nevada, 30 m)")
    sh.add_argument("-o", "--output", type=Path, required=True,
                    help="output file: GeoTIFF (float32) for the terrain products; shaded: .png, .tif (RGB, "
                         "georeferenced), .exr (linear half) or .npy; transfer: .exr, .npy or .tif")
    sh.add_argument("--product", choices=PRODUCTS + RENDER_PRODUCTS, default="svf",
                    help="svf: sky-view factor; ao: cosine-weighted visible fraction; horizon: elevation "
                         "angle per direction (deg); logvis / vis: 16-band SH visibility; shaded: RGB picture "
                         "under sun and sky; transfer: 16-band diffuse SH transfer (default: svf)")
    sh.add_argument("--directions", type=_positive_int, default=16, help="number of azimuths (default 16)")
    sh.add_argument("--radius", type=_float, default=None, metavar="M",
                    help="horizon search radius in metres (multires marches to it; exact ignores it)")
    sh.add_argument("--horizon", choices=HORIZON_MODES, default="auto",
                    help="exact: hull sweep, unlimited range; multires: SN08 marching; auto (default)")
    sh.add_argument("--march", choices=("lines", "pixels"), default="lines",
                    help="multires variant: lines (1-D pyramids along the sweep lines; default) or pixels "
                         "(per-pixel march over a 2-D pyramid)")
    sh.add_argument("--samples-per-octave", type=_positive_int, default=None,
                    help="multires samples per octave of distance (default 2)")
    sh.add_argument("--level-offset", type=_float, default=None,
                    help="multires: read the pyramid this many levels finer than the distance needs "
                         "(default 2 for lines, 3 for pixels)")
    sh.add_argument("--pyramid", choices=("max", "mean", "blend"), default=None,
                    help="multires pyramid (default max; the pixel march also offers mean and blend)")
    sh.add_argument("--backend", choices=("auto", "opencl", "numpy"), default=None,
                    help="compute backend (default: $TERRASHADE_BACKEND or auto)")
    sh.add_argument("--device", default=None, help="OpenCL device, 'P:D' or a name substring (see `devices`)")
    sh.add_argument("--curvature", action="store_true", help="account for Earth curvature and refraction")
    sh.add_argument("--refraction", type=_float, default=0.13, help="refraction coefficient k (default 0.13)")
    sh.add_argument("--eps", type=_float, default=None,
                    help="ε of the height-field log-visibility (default 0.4, calibrated on real DEMs)")
    sh.add_argument("--vis-domain", choices=VIS_DOMAINS, default="primal",
                    help="vis product: primal (no exponentiation) or log (sh_exp of logvis)")
    sh.add_argument("--blockers", type=Path, default=None, metavar="SCENE.json",
                    help="sphere blockers (JSON scene, see README) casting soft shadows; for logvis, vis, ao")
    sh.add_argument("--allow-external-meshes", action="store_true",
                      help="read scene mesh files outside the scene's folder (refused by default)")
    sh.add_argument("--pixel-size", type=_float, default=None, metavar="M",
                    help="pixel size in metres (required for rasters without georeference)")
    sh.add_argument("--band", type=_positive_int, default=1, help="raster band holding heights (default 1)")
    sh.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sh.add_argument("--scheduler", default=None,
                    help="shade the windows of a large raster on Dask: local (a LocalCluster), tcp://HOST:8786, "
                         "or sync (this process, the default; $DASK_SCHEDULER_ADDRESS is honoured)")
    sh.add_argument("--workers", type=_positive_int, default=None, help="local cluster workers (implies local)")
    add_render_options(sh)

    pt = sub.add_parser("points", help="shade 3-D points on meshes above a DEM", parents=[common],
                        description="SH visibility and ao of points (with normals) above a DEM: the terrain's "
                                    "cast shadow by offset marching plus sphere blockers; JSON in, JSON out.")
    pt.add_argument("dem", type=Path, help="input DEM raster")
    pt.add_argument("--points", type=Path, required=True, help="points JSON (see README)")
    pt.add_argument("--blockers", type=Path, default=None, help="sphere blockers scene JSON")
    pt.add_argument("--allow-external-meshes", action="store_true",
                      help="read scene mesh files outside the scene's folder (refused by default)")
    pt.add_argument("-o", "--output", type=Path, required=True, help="output JSON")
    pt.add_argument("--directions", type=_positive_int, default=16, help="number of azimuths (default 16)")
    pt.add_argument("--radius", type=_float, default=None, metavar="M",
                    help="terrain search radius in metres (default: the raster's diagonal)")
    pt.add_argument("--eps", type=_float, default=None, help="ε of the height-field log-visibility (default 0.4)")
    pt.add_argument("--curvature", action="store_true", help="account for Earth curvature and refraction")
    pt.add_argument("--backend", choices=("auto", "opencl", "numpy"), default=None, help="compute backend")
    pt.add_argument("--device", default=None, help="OpenCL device, 'P:D' or a name substring")
    pt.add_argument("--pixel-size", type=_float, default=None, metavar="M", help="pixel size in metres")

    sub.add_parser("devices", help="list OpenCL devices", parents=[common])
    from service import tilecli

    tilecli.add_parsers(sub, common)
    return ap


@dataclass(frozen=True)
class Window:
    """A processing window: core rows/cols written out, and the halo-padded rows/cols read."""

    core: tuple[int, int, int, int]
    padded: tuple[int, int, int, int]


def plan_windows(shape: tuple[int, int], bytes_per_pixel: int, budget: int, halo: int, align: int = 1) -> list[Window]:
    """Cover the raster with square windows whose padded size fits ``budget`` bytes.

    Padded windows start on multiples of ``align`` pixels, so that a height pyramid built on a
    window has the same texels as the whole raster's (multires marching is then seamless).
    """
    rows, cols = shape
    if rows * cols * bytes_per_pixel <= budget:
        return [Window((0, rows, 0, cols), (0, rows, 0, cols))]
    side = int(math.sqrt(budget / bytes_per_pixel)) - 2 * halo - align
    if side < 64:
        raise CLIError(f"the memory budget ({budget / (1 << 20):.1f} MiB, ${MEMORY_ENV}) is too small for a window "
                       f"with a halo of {halo} px; raise it or lower --radius", EXIT_INPUT)
    out = []
    for r0 in range(0, rows, side):
        for c0 in range(0, cols, side):
            r1, c1 = min(rows, r0 + side), min(cols, c0 + side)
            pr0 = max(0, (r0 - halo) // align * align)
            pc0 = max(0, (c0 - halo) // align * align)
            out.append(Window((r0, r1, c0, c1), (pr0, min(rows, r1 + halo), pc0, min(cols, c1 + halo))))
    return out


def _progress(total: int, quiet: bool):  # noqa: ANN202 - tqdm or a no-op
    if quiet:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="dir", delay=1.0, leave=False, file=sys.stderr, desc="horizons")


def multires_alignment(radius_px: float) -> int:
    """Pixels per texel of the coarsest pyramid level the march reads, times 4 (tap reach)."""
    from compute.horizon import PIXEL_SCHEDULE as sched

    level = float(sched.levels(sched.taus(max(radius_px, 1.0)), 64).max())
    return 1 << (int(math.ceil(level)) + 2)


@dataclass(frozen=True)
class ShadeContext:
    """Everything a window of ``terrashade shade`` needs, picklable for Dask workers."""

    dem: str
    pixel_size: float | None
    band: int
    product: str
    params: object
    render: bool
    lighting: object
    material: object
    albedo_path: str | None
    scene: np.ndarray | None
    line_spacing: tuple[float, float]
    bands: int
    backend: str | None
    device: str | None


_READERS: dict[tuple, object] = {}


def _reader(ctx: ShadeContext) -> object:
    """This process's open DEM (opened once per worker)."""
    from tiles.raster import DemReader

    key = (ctx.dem, ctx.pixel_size, ctx.band)
    if key not in _READERS:
        _READERS[key] = DemReader(ctx.dem, pixel_size=ctx.pixel_size, band=ctx.band)
    return _READERS[key]


def shade_window_task(ctx: ShadeContext, w: Window, reader: object = None, backend: object = None,
                      progress: object = None) -> np.ndarray | None:
    """The core of one window (``None`` when its padded window holds no data)."""
    from compute.horizon import Grid
    from service import lights
    from tiles.scene import spheres_local

    reader = reader or _reader(ctx)
    if backend is None:
        from service.batch import _backend_here

        backend = _backend_here(ctx)
    pr0, pr1, pc0, pc1 = w.padded
    h = reader.read((pr0, pr1), (pc0, pc1))  # type: ignore[attr-defined]
    r0, r1, c0, c1 = w.core
    if not np.isfinite(h).any():
        if progress is not None:
            progress(ctx.params.directions)  # type: ignore[attr-defined, operator]
        return None
    grid = Grid.from_spacing(reader.dx[pr0:pr1], reader.dy[pr0:pr1], origin=(pr0, pc0),  # type: ignore[attr-defined]
                             line_spacing=ctx.line_spacing)
    spheres = None if ctx.scene is None else spheres_local(ctx.scene, grid, (pr0, pc0), h.shape)
    if ctx.render:
        mat = ctx.material
        if ctx.albedo_path is not None:
            mat = mat.with_albedo(lights.read_albedo_window(Path(ctx.albedo_path), reader.shape,  # type: ignore[attr-defined]
                                                            (pr0, pr1), (pc0, pc1)))
        res = backend.render(h, grid, ctx.product, ctx.params, ctx.lighting, mat, spheres, progress)  # type: ignore[attr-defined]
    else:
        res = backend.terrain(h, grid, ctx.product, ctx.params, progress, spheres)  # type: ignore[attr-defined]
    return np.ascontiguousarray(res[:, r0 - pr0 : r1 - pr0, c0 - pc0 : c1 - pc0], dtype=np.float32)


class _ShadeEngine:
    """Windows of ``terrashade shade`` on Dask (:meth:`service.batch.Engine.stream`)."""

    def __init__(self, scheduler: str, workers: int | None) -> None:
        from service.batch import Engine

        self._engine = Engine(scheduler, workers).__enter__()

    def map_windows(self, ctx: ShadeContext, windows: list[Window], bar: object):  # noqa: ANN201 - generator
        """``(window, core)`` as they complete, one worker's worth in flight."""
        from service.batch import OpenCLPlugin

        for w, res in self._engine.stream(shade_window_task, ctx, windows, lambda w: f"window-{w.core[0]}-{w.core[2]}",
                                          OpenCLPlugin(ctx.backend, ctx.device), self._engine.n_workers()):
            if bar is not None:
                bar.update(ctx.params.directions)  # type: ignore[attr-defined]
            yield w, res

    def close(self) -> None:
        """Stop the local cluster (if ours)."""
        self._engine.__exit__(None, None, None)


def _shade_engine(args: argparse.Namespace) -> _ShadeEngine | None:
    from service.batch import BatchError

    sched = args.scheduler or ("local" if args.workers else None) or os.environ.get("DASK_SCHEDULER_ADDRESS")
    if sched in (None, "sync"):
        return None
    try:
        return _ShadeEngine(sched, args.workers)
    except BatchError as exc:
        raise CLIError(str(exc), EXIT_FAILURE) from None


def cmd_shade(args: argparse.Namespace) -> int:
    """``terrashade shade``."""
    from compute import backend as backend_mod
    from compute import render as render_mod
    from compute.horizon import LINE_SCHEDULE, PIXEL_SCHEDULE, Grid, MarchSchedule
    from compute.terrain import TerrainParams, band_names, resolve_mode
    from compute.visibility import EPS_HF
    from service.scene import scene_spheres
    from tiles import demo_dem
    from tiles.images import ImageSink, check_output
    from tiles.raster import DemReader, RasterWriter

    dem = demo_dem() if args.demo else args.dem
    render = args.product in render_mod.RENDER_PRODUCTS
    if render:
        try:
            check_output(args.output, args.product)
        except ValueError as exc:
            raise CLIError(str(exc), EXIT_USAGE) from exc
    else:
        given = [f"--{k.replace('_', '-')}" for k, v in _render_options(args).items() if v]
        if given:
            raise CLIError(f"{', '.join(given)} appl{'ies' if len(given) == 1 else 'y'} to the shaded and transfer "
                           f"products, not {args.product}", EXIT_USAGE)
    try:
        schedule = None
        if args.samples_per_octave is not None or args.level_offset is not None or args.pyramid is not None:
            base = LINE_SCHEDULE if args.march == "lines" else PIXEL_SCHEDULE
            if args.march == "lines" and args.pyramid not in (None, "max"):
                raise ValueError("the line march uses a max pyramid; --pyramid mean/blend needs --march pixels")
            schedule = MarchSchedule(
                args.samples_per_octave or base.samples_per_octave,
                base.level_offset if args.level_offset is None else args.level_offset,
                args.pyramid or base.pyramid,
            )
        params = TerrainParams(
            directions=args.directions, horizon=args.horizon, radius_m=args.radius, curvature=args.curvature,
            refraction=args.refraction, eps=EPS_HF if args.eps is None else args.eps, vis_domain=args.vis_domain,
            march=args.march, schedule=schedule,
        )
    except ValueError as exc:
        raise CLIError(str(exc), EXIT_INPUT) from exc
    out = args.output
    if out.exists() and dem.exists() and out.resolve() == dem.resolve():
        raise CLIError(f"the output {out} would overwrite the input DEM", EXIT_USAGE)
    backend = backend_mod.select(args.backend, device=args.device)
    log.info("backend: %s (%s)", backend.name, getattr(backend, "device", ""))
    with DemReader(dem, pixel_size=args.pixel_size, band=args.band) as reader:
        scene = None
        if args.blockers is not None:
            from compute.terrain import BLOCKER_PRODUCTS

            allowed = (*BLOCKER_PRODUCTS, *render_mod.RENDER_PRODUCTS)
            if args.product not in allowed:
                raise CLIError(f"--blockers applies to the {', '.join(allowed[:-1])} and {allowed[-1]} products, not "
                               f"{args.product}", EXIT_USAGE)
            scene = scene_spheres(args.blockers, reader, args.allow_external_meshes)
            log.info("%d sphere blockers", len(scene))
            _warn_below(scene, reader)
        albedo_path = None
        if render:
            lighting, material, albedo_path = _render_setup(args, reader)
            names = render_mod.band_names(args.product)
        else:
            names = band_names(args.product, params)
        budget = int(float(os.environ.get(MEMORY_ENV, DEFAULT_MEMORY_MB)) * (1 << 20))
        bpp = 4 * (params.directions + len(names) + 6) + 8 + (4 * 40 if render else 0)
        spacing = float(min(reader.dx.min(), reader.dy.min()))
        radius = params.radius_m if params.radius_m is not None else WINDOW_RADIUS_M
        halo, align = int(math.ceil(radius / spacing)), 1
        if resolve_mode(params, backend.name) == "multires" and params.march == "pixels":
            align = multires_alignment(radius / spacing)  # texels of the 2-D pyramid match the whole raster's
            halo += align  # bilinear taps of the coarsest texel reach past the sample
        engine = _shade_engine(args)
        # the same windows on every engine, so results do not depend on it; the budget is per worker
        windows = plan_windows(reader.shape, bpp, budget, halo, align)
        if len(windows) > 1:
            log.info("%d windows with a %.0f m halo", len(windows), radius)
        mode = resolve_mode(params, backend.name)
        log.info("horizons: %s, %d directions", mode, params.directions)
        whole = Grid.from_spacing(reader.dx, reader.dy)
        ctx = ShadeContext(str(Path(dem).resolve()), args.pixel_size, args.band, args.product, params, render,
                           lighting if render else None, material if render else None,
                           None if albedo_path is None else str(albedo_path), scene, whole.nominal_spacing,
                           len(names), args.backend, args.device)
        bar = _progress(len(windows) * params.directions, args.quiet)
        seen_data = False
        t0 = time.perf_counter()
        try:
            sink = (ImageSink(out, args.product, reader, names, args.exposure) if render
                    else RasterWriter(out, reader, len(names), names))
            with sink as writer:
                if engine is None:
                    step = bar.update if bar is not None else None
                    results = ((w, shade_window_task(ctx, w, reader, backend, step)) for w in windows)
                else:
                    results = engine.map_windows(ctx, windows, bar)
                for w, res in results:
                    r0, r1, c0, c1 = w.core
                    if res is None:
                        res = np.full((len(names), r1 - r0, c1 - c0), np.nan, np.float32)
                    else:
                        seen_data = True
                    writer.write(res, r0, c0)
                if not seen_data:
                    raise CLIError(f"{dem}: every pixel is nodata", EXIT_INPUT)
        finally:
            if bar is not None:
                bar.close()
            if engine is not None:
                engine.close()
    log.info("done in %.2f s", time.perf_counter() - t0)
    print(f"wrote {out} ({args.product}, {len(names)} band{'s' if len(names) > 1 else ''}, "
          f"{reader.shape[1]} x {reader.shape[0]}, {mode} horizons, {params.directions} directions, "
          f"{backend.name})")
    return EXIT_OK


def _render_options(args: argparse.Namespace) -> dict[str, bool]:
    """Which lighting and material options the user changed from their argparse defaults."""
    return {dest: getattr(args, dest) != default for dest, default in args.render_defaults.items()}


def _render_setup(args: argparse.Namespace, reader: object) -> tuple[object, object, Path | None]:
    """Lighting, material and albedo raster path of a shaded/transfer request."""
    from service import lights

    opts = lights.LightOptions(
        sun_azimuth=args.sun_azimuth, sun_elevation=args.sun_elevation, datetime=args.datetime,
        sun_irradiance=lights.parse_rgb(args.sun_irradiance, "sun irradiance"), sun_mode=args.sun_mode,
        sky=args.sky, sky_irradiance=lights.parse_rgb(args.sky_irradiance, "sky irradiance"),
        envmap=args.envmap, envmap_scale=args.envmap_scale, envmap_rotation=args.envmap_rotation,
        sh_light=args.sh_light,
    )
    lighting = lights.build_lighting(opts, reader)
    albedo_path = Path(args.albedo) if lights.is_raster_path(args.albedo) else None
    if albedo_path is not None and not albedo_path.is_file():
        raise CLIError(f"--albedo {args.albedo}: neither a number, R,G,B nor an existing raster", EXIT_INPUT)
    material = lights.build_material(None if albedo_path else args.albedo, args.specular, args.phong_exponent,
                                     args.view, args.glossy)
    if albedo_path is not None:  # validate the raster's size and values before the horizons run
        rows, cols = reader.shape  # type: ignore[attr-defined]
        lights.read_albedo_window(albedo_path, (rows, cols), (0, min(rows, 1)), (0, min(cols, 1)))
    sun = lighting.sun
    if args.product == "shaded" and sun is not None and sun.below_horizon and args.sun_mode != "none":
        print(f"terrashade: warning: the sun is below the horizon (elevation {sun.elevation_deg:.2f} deg): "
              "a night picture", file=sys.stderr)
    if args.product == "shaded" and sun is not None:
        log.info("sun: azimuth %.2f deg (grid), elevation %.2f deg, radius %.4f deg, %s", sun.azimuth_deg,
                 sun.elevation_deg, sun.angular_radius_deg, lighting.sun_mode)
    return lighting, material, albedo_path


def _warn_below(spheres: np.ndarray, reader: object, height: np.ndarray | None = None) -> None:
    """Warn (and go on) about spheres buried under the terrain."""
    from service.scene import below_terrain

    if len(spheres) == 0:
        return
    if height is None:
        r0, r1 = int(max(0, np.floor(spheres[:, 0].min()))), int(np.ceil(spheres[:, 0].max())) + 1
        c0, c1 = int(max(0, np.floor(spheres[:, 1].min()))), int(np.ceil(spheres[:, 1].max())) + 1
        rows, cols = reader.shape  # type: ignore[attr-defined]
        r1, c1 = min(r1, rows), min(c1, cols)
        if r0 >= r1 or c0 >= c1:
            return
        part = reader.read((r0, r1), (c0, c1))  # type: ignore[attr-defined]
        shifted = spheres - np.array([r0, c0, 0.0, 0.0])
        buried = below_terrain(shifted, part)
    else:
        buried = below_terrain(spheres, height)
    if buried:
        shown = ", ".join(str(i) for i in buried[:10]) + (" ..." if len(buried) > 10 else "")
        print(f"terrashade: warning: {len(buried)} sphere(s) lie entirely below the terrain and cast nothing "
              f"(sphere index {shown}; listed spheres first, then each mesh's)", file=sys.stderr)


BELOW_TERRAIN_M = 1.0
"""A shading point deeper than this under the terrain gets a warning (as over HTTP)."""


def cmd_points(args: argparse.Namespace) -> int:
    """``terrashade points``."""
    import json
    import tempfile

    from compute import backend as backend_mod
    from compute import points as pts_mod
    from compute.horizon import Grid, check_directions
    from compute.visibility import EPS_HF
    from service.scene import scene_spheres
    from tiles.raster import DemReader
    from tiles.scene import load_points, spheres_local

    eps = EPS_HF if args.eps is None else args.eps
    if not 0.0 < eps < 1.0:
        raise CLIError(f"eps must be in (0, 1), got {eps}", EXIT_INPUT)
    if args.radius is not None and not (math.isfinite(args.radius) and args.radius > 0):
        raise CLIError(f"radius must be a positive number of metres, got {args.radius}", EXIT_INPUT)
    check_directions(args.directions)
    backend = backend_mod.select(args.backend, device=args.device)
    with DemReader(args.dem, pixel_size=args.pixel_size) as reader:
        h = reader.read()
        if not np.isfinite(h).any():
            raise CLIError(f"{args.dem}: every pixel is nodata", EXIT_INPUT)
        grid = Grid.from_spacing(reader.dx, reader.dy)
        pix, normals, given = load_points(args.points, reader)
        spheres = None
        if args.blockers is not None:
            pix_s = scene_spheres(args.blockers, reader, args.allow_external_meshes)
            _warn_below(pix_s, reader, h)
            spheres = spheres_local(pix_s, grid, (0, 0), h.shape)
    local = spheres_local(pix, grid, (0, 0), h.shape)[:, :3]
    kw = {"directions": args.directions, "eps": eps, "radius_m": args.radius, "curvature": args.curvature}
    t0 = time.perf_counter()
    if backend.name == "opencl":
        vis, ao = pts_mod.shade_opencl(backend.runtime, h, grid, local, normals, spheres, **kw)  # type: ignore[attr-defined]
    else:
        vis, ao = pts_mod.shade_reference(h, grid, local, normals, spheres, **kw)
    log.info("%d points in %.3f s", len(local), time.perf_counter() - t0)
    below = np.nan_to_num(pts_mod.below_terrain(h, grid, local), nan=0.0)
    deep = below > BELOW_TERRAIN_M
    if deep.any():
        print(f"terrashade: warning: {int(deep.sum())} point(s) lie more than {BELOW_TERRAIN_M:g} m under the "
              f"terrain (up to {float(below.max()):.1f} m, first: point {int(np.argmax(deep))}); their vis and ao are "
              "those of a buried point", file=sys.stderr)
    doc = {
        "conventions": "vis: order-4 real SH (16, index l(l+1)+m, no Condon-Shortley phase, x east, y north, z up); "
                       "ao: cosine-weighted visible fraction about the normal",
        "points": [{"position": g, "vis": [round(float(x), 7) for x in v], "ao": round(float(a), 7),
                    **({"below_terrain_m": round(float(d), 2)} if d > BELOW_TERRAIN_M else {})}
                   for g, v, a, d in zip(given, vis, ao, below, strict=True)],
    }
    out = args.output
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(doc, f)
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    print(f"wrote {out} ({len(local)} points, {backend.name})")
    return EXIT_OK


def cmd_devices(args: argparse.Namespace) -> int:
    """``terrashade devices``."""
    from compute.cl_runtime import DEVICE_ENV, choose_device, list_devices

    devices = list_devices()
    if not devices:
        raise CLIError("no OpenCL device found", EXIT_DEVICE)
    default = choose_device()
    for key, label, dev in devices:
        mark = "*" if dev == default else " "
        print(f"{mark} {key}  {label}  (OpenCL {dev.version.split()[1]}, {dev.max_compute_units} units, "
              f"{dev.global_mem_size >> 20} MiB)")
    print(f"(* = default; choose with --device or {DEVICE_ENV})")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``terrashade`` console script."""
    from compute.errors import DeviceUnavailable, KernelBuildError
    from tiles.errors import TileError

    # GDAL's block cache defaults to 5 % of RAM (1.2 GB on 24 GB), outside any budget of ours
    os.environ.setdefault("GDAL_CACHEMAX", GDAL_CACHEMAX_MB)
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="terrashade: %(message)s")
    logging.getLogger("pyopencl").setLevel(logging.WARNING)
    try:
        from service import tilecli

        commands = {"shade": cmd_shade, "points": cmd_points, "devices": cmd_devices, **tilecli.COMMANDS}
        return commands[args.command](args)
    except CLIError as exc:
        print(f"terrashade: error: {exc}", file=sys.stderr)
        return exc.code
    except DeviceUnavailable as exc:
        print(f"terrashade: error: {exc}", file=sys.stderr)
        return EXIT_DEVICE
    except (TileError, ValueError) as exc:
        print(f"terrashade: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("terrashade: interrupted; no output written", file=sys.stderr)
        return 130
    except sqlite3.Error as exc:
        if os.environ.get("TERRASHADE_DEBUG"):
            raise
        print(f"terrashade: error: tile store: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except (KernelBuildError, OSError, MemoryError) as exc:
        if os.environ.get("TERRASHADE_DEBUG"):
            raise
        print(f"terrashade: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    raise SystemExit(main())
