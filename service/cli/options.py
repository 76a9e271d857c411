"""Option groups shared by the ``terrashade`` commands, written once; defaults from :mod:`service.facts`."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from terrashade.compute.runtime import backend as backend_mod
from terrashade.compute.runtime.backend import Backend
from terrashade.service import facts
from terrashade.service.errors import UsageError
from terrashade.service.settings import Settings


def positive_int(text: str) -> int:
    """An integer > 0."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {v}")
    return v


def number(text: str) -> float:
    """A finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return v


def store_location(text: str) -> str | Path:
    """A ``--store``: a ``postgresql://`` URL as given, else a SQLite file's path."""
    from terrashade.tiles.store import is_database_url

    return text if is_database_url(text) else Path(text)


def bbox(text: str) -> tuple[float, float, float, float]:
    """``west,south,east,north`` in degrees."""
    try:
        w, s, e, n = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"bbox must be west,south,east,north in degrees, got {text!r}") from None
    if not (-180 <= w < e <= 180 and -90 <= s < n <= 90):
        raise argparse.ArgumentTypeError(f"bbox must have west < east within ±180 and south < north within ±90, "
                                         f"got {text!r}")
    return (w, s, e, n)


def add_source(p: argparse.ArgumentParser, store: bool = False) -> None:
    """The DEM raster a command reads, or ``--demo`` (or, with ``store``, ``--store``)."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("dem", nargs="?", type=Path, help="input DEM raster (GeoTIFF, COG, any GDAL raster)")
    src.add_argument("--demo", action="store_true", help="use the bundled demo DEM (Sierra Nevada, 30 m)")
    if store:
        src.add_argument("--store", type=store_location, help="shade a tile store's layer instead of a raster")


def source_path(args: argparse.Namespace) -> Path:
    """The DEM raster of ``add_source``."""
    from terrashade.tiles import demo_dem

    return Path(demo_dem()) if args.demo else Path(args.dem)


def add_backend(p: argparse.ArgumentParser) -> None:
    """``--backend`` and ``--device``."""
    p.add_argument("--backend", choices=backend_mod.CHOICES, default=None,
                   help="compute backend (default: $TERRASHADE_BACKEND or auto)")
    p.add_argument("--device", default=None, help="OpenCL device, 'P:D' or a name substring (see `devices`)")


def backend(args: argparse.Namespace, settings: Settings) -> Backend:
    """The backend of ``add_backend``'s options, over the settings."""
    return backend_mod.select(args.backend or settings.backend, device=args.device or settings.device,
                              allow_fallback=settings.allow_numpy_fallback)


def add_directions(p: argparse.ArgumentParser, *, per_product: bool = False) -> None:
    """``--directions`` (``per_product``: None by default, for the command to resolve per product)."""
    if per_product:
        p.add_argument("--directions", type=positive_int, default=None,
                       help=f"number of azimuths (default {facts.DIRECTIONS}; {facts.HORIZON_DIRECTIONS} for horizon "
                            "tiles)")
    else:
        p.add_argument("--directions", type=positive_int, default=facts.DIRECTIONS,
                       help=f"number of azimuths (default {facts.DIRECTIONS})")


def add_render_options(p: argparse.ArgumentParser) -> None:
    """The lighting and material groups of the shaded and transfer products (``shade``, ``tiles``)."""
    lg = p.add_argument_group("lighting (shaded)")
    lg.add_argument("--sun-azimuth", type=number, default=None, metavar="DEG",
                    help=f"sun compass azimuth, clockwise from true north (default {facts.SUN[0]:g})")
    lg.add_argument("--sun-elevation", type=number, default=None, metavar="DEG",
                    help=f"sun elevation above the horizon (default {facts.SUN[1]:g}; below 0 is night)")
    lg.add_argument("--datetime", default=None, metavar="ISO-8601",
                    help="place the sun by date and time with a UTC offset (e.g. 2026-06-21T15:00+02:00), "
                         "seen from the DEM's centre (NREL SPA, refraction included)")
    lg.add_argument("--sun-irradiance", default=f"{facts.SUN_IRRADIANCE:g}", metavar="E|R,G,B",
                    help=f"sun irradiance at normal incidence (default {facts.SUN_IRRADIANCE:g})")
    lg.add_argument("--sun-mode", choices=facts.SUN_MODES, default="directional",
                    help="directional: sharp sun with horizon penumbra and sphere ray tests (default); sh: fold "
                         "the sun into the SH light (soft only); none: no sun")
    lg.add_argument("--sky", default=None, metavar="none|uniform|cie:N",
                    help="sky model: uniform, or the CIE standard general sky type N = 1..15 (1-5 overcast, "
                         f"6-10 partly cloudy, 11-15 clear; default {facts.SKY}, or none with --envmap/--sh-light)")
    lg.add_argument("--sky-irradiance", default=f"{facts.SKY_IRRADIANCE:g}", metavar="E|R,G,B",
                    help=f"horizontal irradiance of the unoccluded sky (default {facts.SKY_IRRADIANCE:g})")
    lg.add_argument("--envmap", type=Path, default=None, metavar="FILE",
                    help="lat-long HDR environment map (.hdr, .exr; centre column looks north, row 0 the zenith)")
    lg.add_argument("--envmap-scale", type=number, default=1.0, help="radiance scale of the environment map")
    lg.add_argument("--envmap-rotation", type=number, default=0.0, metavar="DEG",
                    help="compass azimuth the map's centre column looks at (default 0, north)")
    lg.add_argument("--sh-light", type=Path, default=None, metavar="FILE",
                    help="raw SH radiance: JSON list or .npy of 16 (grey) or 3 x 16 (RGB) coefficients")
    mt = p.add_argument_group("material and picture (shaded)")
    mt.add_argument("--albedo", default=None, metavar="A|R,G,B|RASTER",
                    help="diffuse albedo in [0, 1]: one number, R,G,B, or a raster on the DEM's grid (default "
                         f"{facts.ALBEDO:g})")
    mt.add_argument("--specular", default=None, metavar="K|R,G,B", help="Phong specular colour (default 0: none)")
    mt.add_argument("--phong-exponent", type=number, default=facts.PHONG_EXPONENT,
                    help=f"normalized Phong exponent (default {facts.PHONG_EXPONENT:g})")
    mt.add_argument("--glossy", choices=("log", "triple"), default="log",
                    help="glossy route: log (the talk's log-BRDF, DC-renormalized) or triple (triple product)")
    mt.add_argument("--view", default=None, metavar="AZ,EL", help="view direction (default: nadir, 0,90)")
    mt.add_argument("--exposure", type=number, default=facts.EXPOSURE_EV, metavar="EV",
                    help="exposure in stops for 8-bit outputs: sRGB(pi * 2^EV * radiance) (default 0)")
    p.set_defaults(render_defaults={a.dest: a.default for g in (lg, mt) for a in g._group_actions})


def render_options(args: argparse.Namespace) -> dict[str, bool]:
    """Which lighting and material options the user changed from their defaults."""
    return {dest: getattr(args, dest) != default for dest, default in args.render_defaults.items()}


def refuse_render_options(args: argparse.Namespace, what: str) -> None:
    """A usage error for lighting or material options given to a product that is not lit."""
    given = [f"--{k.replace('_', '-')}" for k, v in render_options(args).items() if v]
    if given:
        raise UsageError(f"{', '.join(given)} appl{'ies' if len(given) == 1 else 'y'} to the shaded and transfer "
                         f"products, not {what}")


def render_setup(args: argparse.Namespace, place: Any) -> tuple[Any, Any, Path | None]:
    """Lighting, material and albedo raster path of a shaded/transfer request at a sun place
    (:func:`service.jobs.lighting.light_setup` of the options), with the night picture's warning."""
    from terrashade.service.jobs import lighting

    light, material, albedo_path = lighting.light_setup(place, **{k: getattr(args, k) for k in lighting.SETUP_FIELDS})
    sun = light.sun
    if args.product == "shaded" and sun is not None and sun.below_horizon and args.sun_mode != "none":
        print(f"terrashade: warning: the sun is below the horizon (elevation {sun.elevation_deg:.2f} deg): "
              "a night picture", file=sys.stderr)
    return light, material, albedo_path


def progress(total: int, quiet: bool, unit: str = "dir", desc: str = "horizons") -> Any:
    """A progress bar on stderr (tqdm), or None when quiet."""
    if quiet:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, delay=1.0, leave=False, file=sys.stderr, desc=desc)
