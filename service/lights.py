"""Compose the light and the material of a shading request from user options and the DEM.

The sun comes from angles or from a date and time at the DEM's centre (true north azimuths
turned to grid north with the CRS's meridian convergence); skies, environment maps and raw SH
coefficients add up to one SH light.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from compute import lighting as lt
from compute.shading import Material, view_direction
from compute.sun import SunPosition, parse_datetime, solar_position

log = logging.getLogger("terrashade")

DEFAULT_SUN = (315.0, 45.0)
"""Sun azimuth and elevation without ``--datetime`` (the cartographic north-west light)."""
DEFAULT_SKY = "cie:12"
DEFAULT_SKY_IRRADIANCE = 0.25
DEFAULT_SUN_IRRADIANCE = 1.0


@dataclass(frozen=True)
class LightOptions:
    """The user's lighting options (CLI flags or HTTP query parameters)."""

    sun_azimuth: float | None = None
    sun_elevation: float | None = None
    datetime: str | None = None
    sun_irradiance: object = DEFAULT_SUN_IRRADIANCE
    sun_mode: str = "directional"
    sky: str | None = None
    sky_irradiance: object = DEFAULT_SKY_IRRADIANCE
    envmap: Path | None = None
    envmap_scale: float = 1.0
    envmap_rotation: float = 0.0
    sh_light: Path | None = None


def parse_rgb(text: str, name: str) -> np.ndarray:
    """``"0.5"`` or ``"0.8,0.7,0.6"`` → RGB (validated non-negative and finite)."""
    try:
        vals = [float(x) for x in str(text).split(",")]
    except ValueError:
        raise ValueError(f"{name} must be a number or R,G,B, got {text!r}") from None
    return lt.check_rgb(vals, name)


def sun_position(opts: LightOptions, reader: object) -> SunPosition:
    """The sun in the DEM's grid frame."""
    north = reader.grid_north_deg()  # type: ignore[attr-defined]
    if opts.datetime is not None:
        if opts.sun_azimuth is not None or opts.sun_elevation is not None:
            raise ValueError("give either --datetime or --sun-azimuth/--sun-elevation, not both")
        centre = reader.centre_lonlat()  # type: ignore[attr-defined]
        if centre is None:
            raise ValueError("--datetime needs a georeferenced DEM (to place the sun); use --sun-azimuth and "
                             "--sun-elevation instead")
        when = parse_datetime(opts.datetime)
        lon, lat = centre
        rows, cols = reader.shape  # type: ignore[attr-defined]
        r, c = rows // 2, cols // 2
        patch = reader.read((max(0, r - 2), min(rows, r + 3)), (max(0, c - 2), min(cols, c + 3)))  # type: ignore[attr-defined]
        alt = float(np.nanmean(patch)) if np.isfinite(patch).any() else 0.0
        alt = min(max(alt, -1000.0), 12_000.0)
        sun = solar_position(when, lat, lon, alt)
        log.info("sun at %s from %.4f, %.4f, %.0f m: azimuth %.3f deg, elevation %.3f deg",
                 when.isoformat(), lat, lon, alt, sun.azimuth_deg, sun.elevation_deg)
    else:
        az = DEFAULT_SUN[0] if opts.sun_azimuth is None else opts.sun_azimuth
        el = DEFAULT_SUN[1] if opts.sun_elevation is None else opts.sun_elevation
        sun = SunPosition(az, el)
    return sun.rotated(-north)


def load_sh_light(path: Path) -> np.ndarray:
    """Raw SH radiance: a ``.npy`` array or a JSON list, 16 (grey) or 3 × 16 (RGB) numbers."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such SH light file")
    try:
        if p.suffix.lower() == ".npy":
            data = np.load(p, allow_pickle=False)
        else:
            doc = json.loads(p.read_text())
            data = np.asarray(doc["coefficients"] if isinstance(doc, dict) else doc, dtype=np.float64)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{p}: not an SH light (16 or 3 x 16 numbers as JSON or .npy): {exc}") from None
    try:
        return lt.raw_sh(data)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from None


def build_lighting(opts: LightOptions, reader: object) -> lt.Lighting:
    """The :class:`compute.lighting.Lighting` of the options on this DEM."""
    sun = sun_position(opts, reader)
    sky = opts.sky if opts.sky is not None else ("none" if (opts.envmap or opts.sh_light) else DEFAULT_SKY)
    kind, n = lt.parse_sky(sky)
    coeffs = np.zeros((3, 16))
    if kind == "uniform":
        coeffs += lt.uniform_sky(lt.check_rgb(opts.sky_irradiance, "sky irradiance"))
    elif kind == "cie":
        coeffs += lt.cie_sky(n, sun, lt.check_rgb(opts.sky_irradiance, "sky irradiance"))  # type: ignore[arg-type]
    if opts.envmap is not None:
        from tiles.images import read_envmap

        img = read_envmap(opts.envmap)
        try:
            coeffs += lt.envmap_sh(img, opts.envmap_scale, opts.envmap_rotation - reader.grid_north_deg())  # type: ignore[attr-defined]
        except ValueError as exc:
            raise ValueError(f"{opts.envmap}: {exc}") from None
    if opts.sh_light is not None:
        coeffs += load_sh_light(opts.sh_light)
    if opts.sun_mode not in ("directional", "sh", "none"):
        raise ValueError(f"sun mode must be directional, sh or none, got {opts.sun_mode!r}")
    irr = lt.check_rgb(opts.sun_irradiance, "sun irradiance")
    if opts.sun_mode == "none":
        irr = np.zeros(3)
    return lt.Lighting(coeffs, sun, irr, "sh" if opts.sun_mode == "sh" else "directional")


def build_material(albedo: str | None, specular: str | None, phong_exponent: float, view: str | None,
                   glossy: str, albedo_raster: np.ndarray | None = None) -> Material:
    """The :class:`compute.shading.Material` of the options (an albedo raster comes pre-read)."""
    alb: object = albedo_raster if albedo_raster is not None else parse_rgb(albedo or "0.5", "albedo")
    spec = parse_rgb(specular or "0", "specular colour")
    v = np.array([0.0, 0.0, 1.0])
    if view is not None:
        try:
            az, el = (float(x) for x in view.split(","))
        except ValueError:
            raise ValueError(f"--view must be AZIMUTH,ELEVATION in degrees, got {view!r}") from None
        v = view_direction(az, el)
    return Material(alb, spec, phong_exponent, v, glossy)


def is_raster_path(text: str | None) -> bool:
    """Whether an ``--albedo`` value names a file rather than a colour."""
    if text is None:
        return False
    try:
        [float(x) for x in text.split(",")]
        return False
    except ValueError:
        return True


def read_albedo_window(path: Path, shape: tuple[int, int], rows: tuple[int, int], cols: tuple[int, int]) -> np.ndarray:
    """Albedo raster window ``(3, rows, cols)`` in [0, 1] (8-bit rasters are divided by 255)."""
    import rasterio
    from rasterio.windows import Window

    try:
        with rasterio.open(path) as ds:
            if (ds.height, ds.width) != tuple(shape):
                raise ValueError(f"{path}: the albedo raster is {ds.width} x {ds.height}, the DEM "
                                 f"{shape[1]} x {shape[0]}")
            if ds.count not in (1, 3, 4):
                raise ValueError(f"{path}: an albedo raster has 1 or 3 bands (RGB), got {ds.count}")
            bands = [1, 2, 3] if ds.count >= 3 else [1]
            a = ds.read(bands, window=Window(cols[0], rows[0], cols[1] - cols[0], rows[1] - rows[0]), masked=True)
            scale = 255.0 if ds.dtypes[0] == "uint8" else 1.0
    except rasterio.errors.RasterioError as exc:
        raise ValueError(f"{path}: not a readable albedo raster ({str(exc).splitlines()[0]})") from None
    out = np.ma.filled(a.astype(np.float64) / scale, np.nan)
    if out.shape[0] == 1:
        out = np.repeat(out, 3, axis=0)
    ok = np.isfinite(out)
    if np.any(ok & ((out < 0) | (out > 1))):
        raise ValueError(f"{path}: albedo values must be within [0, 1] (or 0-255 for 8-bit rasters)")
    return out
