"""Compose the light and the material of a shading request from user options and a place.

The sun comes from angles or from a date and time at a place (:class:`SunPlace`: a DEM raster's centre, or
the centre of a tile area; true north azimuths turned to grid north with the CRS's meridian convergence);
skies, environment maps and raw SH coefficients add up to one SH light. Both edges build their lighting here.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.shading import lighting as lt
from terrashade.compute.shading.shade import Material, view_direction
from terrashade.compute.shading.sun import VALID_YEARS, SunPosition, parse_datetime, solar_position
from terrashade.service import facts
from terrashade.tiles.errors import TileNotFound
from terrashade.tiles.lru import Lru

log = logging.getLogger("terrashade")


class SunPlace(Protocol):
    """Where a sun is placed: a DEM raster (:class:`tiles.raster.DemReader`) or a :class:`TilePlace`."""

    shape: tuple[int, ...]

    def grid_north_deg(self) -> float:
        """Compass azimuth of the grid's up direction at the centre, degrees."""
        ...

    def centre_lonlat(self) -> tuple[float, float] | None:
        """Longitude and latitude of the centre (None without a georeference)."""
        ...

    def read(self, rows: tuple[int, int], cols: tuple[int, int]) -> np.ndarray:
        """Heights of a window."""
        ...


@dataclass(frozen=True)
class LightOptions:
    """The user's lighting options (CLI flags or HTTP query parameters)."""

    sun_azimuth: float | None = None
    sun_elevation: float | None = None
    datetime: str | None = None
    sun_irradiance: Any = facts.SUN_IRRADIANCE
    sun_mode: str = "directional"
    sky: str | None = None
    sky_irradiance: Any = facts.SKY_IRRADIANCE
    envmap: Path | None = None
    envmap_scale: float = 1.0
    envmap_rotation: float = 0.0
    sh_light: Path | None = None


def parse_rgb(text: str, name: str) -> np.ndarray:
    """``"0.5"`` or ``"0.8,0.7,0.6"`` → RGB (validated non-negative and finite)."""
    try:
        vals = [float(x) for x in str(text).split(",")]
    except ValueError:
        raise InvalidParameter(f"{name} must be a number or R,G,B, got {text!r}") from None
    return lt.check_rgb(vals, name)


def sun_position(opts: LightOptions, reader: SunPlace) -> SunPosition:
    """The sun in the DEM's grid frame."""
    north = reader.grid_north_deg()
    if opts.datetime is not None:
        if opts.sun_azimuth is not None or opts.sun_elevation is not None:
            raise InvalidParameter("give either <datetime> or <sun_azimuth>/<sun_elevation>, not both")
        centre = reader.centre_lonlat()
        if centre is None:
            raise InvalidParameter("<datetime> needs a georeferenced DEM (to place the sun); use <sun_azimuth> "
                                   "and <sun_elevation> instead")
        when = parse_datetime(opts.datetime)
        lon, lat = centre
        alt = altitude_m(reader)
        sun = solar_position(when, lat, lon, alt)
        log.info("sun at %s from %.4f, %.4f, %.0f m: azimuth %.3f deg, elevation %.3f deg",
                 when.isoformat(), lat, lon, alt, sun.azimuth_deg, sun.elevation_deg)
    else:
        az = facts.SUN[0] if opts.sun_azimuth is None else opts.sun_azimuth
        el = facts.SUN[1] if opts.sun_elevation is None else opts.sun_elevation
        sun = SunPosition(az, el)
    return sun.rotated(-north)


def load_sh_light(path: Path) -> np.ndarray:
    """Raw SH radiance: a ``.npy`` array or a JSON list, 16 (grey) or 3 × 16 (RGB) numbers."""
    p = Path(path)
    if not p.is_file():
        raise InvalidParameter(f"{p}: no such SH light file")
    try:
        if p.suffix.lower() == ".npy":
            data = np.load(p, allow_pickle=False)
        else:
            doc = json.loads(p.read_text())
            data = np.asarray(doc["coefficients"] if isinstance(doc, dict) else doc, dtype=np.float64)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InvalidParameter(f"{p}: not an SH light (16 or 3 x 16 numbers as JSON or .npy): {exc}") from None
    try:
        return lt.raw_sh(data)
    except ValueError as exc:
        raise InvalidParameter(f"{p}: {exc}") from None


def build_lighting(opts: LightOptions, reader: SunPlace) -> lt.Lighting:
    """The :class:`compute.shading.lighting.Lighting` of the options on this DEM."""
    sun = sun_position(opts, reader)
    sky = opts.sky if opts.sky is not None else ("none" if (opts.envmap or opts.sh_light) else facts.SKY)
    kind, n = lt.parse_sky(sky)
    coeffs = np.zeros((3, 16))
    if kind == "uniform":
        coeffs += lt.uniform_sky(lt.check_rgb(opts.sky_irradiance, "sky irradiance"))
    elif kind == "cie":
        assert n is not None
        coeffs += lt.cie_sky(n, sun, lt.check_rgb(opts.sky_irradiance, "sky irradiance"))
    if opts.envmap is not None:
        from terrashade.tiles.images import read_envmap

        img = read_envmap(opts.envmap)
        try:
            coeffs += lt.envmap_sh(img, opts.envmap_scale, opts.envmap_rotation - reader.grid_north_deg())
        except ValueError as exc:
            raise InvalidParameter(f"{opts.envmap}: {exc}") from None
    if opts.sh_light is not None:
        coeffs += load_sh_light(opts.sh_light)
    if opts.sun_mode not in facts.SUN_MODES:
        raise InvalidParameter(f"sun mode must be {', '.join(facts.SUN_MODES)}, got {opts.sun_mode!r}")
    irr = lt.check_rgb(opts.sun_irradiance, "sun irradiance")
    if opts.sun_mode == "none":
        irr = np.zeros(3)
    return lt.Lighting(coeffs, sun, irr, "sh" if opts.sun_mode == "sh" else "directional")


def build_material(albedo: str | None, specular: str | None, phong_exponent: float, view: str | None,
                   glossy: str, albedo_raster: np.ndarray | None = None) -> Material:
    """The :class:`compute.shading.shade.Material` of the options (an albedo raster comes pre-read)."""
    alb: Any = albedo_raster if albedo_raster is not None else parse_rgb(albedo or str(facts.ALBEDO), "albedo")
    spec = parse_rgb(specular or "0", "specular colour")
    v = np.array([0.0, 0.0, 1.0])
    if view is not None:
        try:
            az, el = (float(x) for x in view.split(","))
        except ValueError:
            raise InvalidParameter(f"<view> must be AZIMUTH,ELEVATION in degrees, got {view!r}") from None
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
                raise InvalidParameter(f"{path}: the albedo raster is {ds.width} x {ds.height}, the DEM "
                                       f"{shape[1]} x {shape[0]}")
            if ds.count not in (1, 3, 4):
                raise InvalidParameter(f"{path}: an albedo raster has 1 or 3 bands (RGB), got {ds.count}")
            bands = [1, 2, 3] if ds.count >= 3 else [1]
            a = ds.read(bands, window=Window(cols[0], rows[0], cols[1] - cols[0], rows[1] - rows[0]), masked=True)
            scale = 255.0 if ds.dtypes[0] == "uint8" else 1.0
    except rasterio.errors.RasterioError as exc:
        raise InvalidParameter(f"{path}: not a readable albedo raster ({str(exc).splitlines()[0]})") from None
    out = np.ma.filled(a.astype(np.float64) / scale, np.nan)
    if out.shape[0] == 1:
        out = np.repeat(out, 3, axis=0)
    ok = np.isfinite(out)
    if np.any(ok & ((out < 0) | (out > 1))):
        raise InvalidParameter(f"{path}: albedo values must be within [0, 1] (or 0-255 for 8-bit rasters)")
    return out


def altitude_m(place: SunPlace) -> float:
    """The sun's observer altitude at a place: the mean height of the 5 × 5 pixels at its centre,
    metres (0 without data), clamped to −1 000 … 12 000 m."""
    rows, cols = place.shape[:2]
    r, c = rows // 2, cols // 2
    patch = place.read((max(0, r - 2), min(rows, r + 3)), (max(0, c - 2), min(cols, c + 3)))
    alt = float(np.nanmean(patch)) if np.isfinite(patch).any() else 0.0
    return min(max(alt, -1000.0), 12_000.0)


class TilePlace:
    """The place a tile job's sun is computed for: the centre of the job's area (one sun for every
    tile, so neighbouring tiles never differ in lighting), on a north-up grid."""

    def __init__(self, lon: float, lat: float, heights: np.ndarray) -> None:
        self._lonlat = (lon, lat)
        self._h = heights
        self.shape: tuple[int, ...] = heights.shape

    def grid_north_deg(self) -> float:
        """Web Mercator grids are north-up: no meridian convergence."""
        return 0.0

    def centre_lonlat(self) -> tuple[float, float]:
        """Longitude and latitude of the area's centre."""
        return self._lonlat

    def read(self, rows: tuple[int, int], cols: tuple[int, int]) -> np.ndarray:
        """Heights around the centre (for the sun's altitude)."""
        return self._h[rows[0]:rows[1], cols[0]:cols[1]]

    def key(self) -> tuple[float, float, float]:
        """What of the place decides the sun: rounded longitude, latitude and altitude."""
        return round(self._lonlat[0], 6), round(self._lonlat[1], 6), round(altitude_m(self), 1)


def place_in_store(store: Any, layer: str, box: tuple[float, float, float, float], zoom: int,
                   fallback: tuple[int, int, int] | None = None) -> TilePlace:
    """The one sun place of a tile area: the centre of its lon/lat ``box``, with the heights of the
    layer's tile there at ``zoom`` (else of the ``fallback`` tile, else none) for the altitude."""
    from terrashade.tiles import grid

    w, s, e, n = box
    lon, lat = (w + e) / 2, (s + n) / 2
    h = store.dem_heights(layer, *grid.tile_for(lon, max(min(lat, 85.0), -85.0), zoom))
    if h is None and fallback is not None:
        h = store.dem_heights(layer, *fallback)
    return TilePlace(lon, lat, h if h is not None else np.zeros((4, 4), np.float32))


_PLACES: Lru[tuple, TilePlace] = Lru(256)  # layers' sun places, by store and layer version


def layer_place(store: Any, layer: str) -> TilePlace:
    """The one sun place of a layer, whichever edge shades it: the centre of its bounds, with the heights
    of its tile there at its deepest zoom (:func:`place_in_store`), kept per layer version."""
    def make() -> TilePlace:
        s = store.layer_summary(layer)
        if not s["tiles"]:
            raise TileNotFound(f"layer {layer!r} has no tiles")
        return place_in_store(store, layer, tuple(s["bounds"]), s["maxzoom"])

    return _PLACES.get_or_make((store.identity, store.location, layer, store.layer_version(layer)), make)


def place_in_raster(ds: Any, band: int) -> TilePlace:
    """The one sun place of a raster's tile pyramid: the centre of its lon/lat bounds."""
    from rasterio.warp import transform

    from terrashade.tiles.ingest import lonlat_bounds

    w, s, e, n = lonlat_bounds(ds)
    lon, lat = (w + e) / 2, (s + n) / 2
    xs, ys = transform("EPSG:4326", ds.crs, [lon], [lat])
    r, c = ds.index(xs[0], ys[0])
    win = ((max(r - 2, 0), max(r - 2, 0) + 5), (max(c - 2, 0), max(c - 2, 0) + 5))
    patch = ds.read(band, window=win, masked=True).astype(np.float32).filled(np.nan)
    return TilePlace(lon, lat, patch if np.isfinite(patch).any() else np.zeros((4, 4), np.float32))


@dataclass(frozen=True)
class TileLight:
    """The lighting options a tile request may give (HTTP query parameters)."""

    sun_azimuth: float | None = None
    sun_elevation: float | None = None
    datetime: str | None = None
    sky: str = facts.SKY
    sky_irradiance: float = facts.SKY_IRRADIANCE
    sun_irradiance: float = facts.SUN_IRRADIANCE
    albedo: float = facts.ALBEDO


@lru_cache(maxsize=256)
def tile_lighting(light: TileLight, place: tuple[float, float, float]) -> tuple[lt.Lighting, Material]:
    """Lighting and material of a tile request at a place ``(lon, lat, altitude)`` (memoised: every
    tile of an area shares them)."""
    opts = LightOptions(sun_azimuth=light.sun_azimuth, sun_elevation=light.sun_elevation, datetime=light.datetime,
                        sun_irradiance=np.full(3, light.sun_irradiance), sky=light.sky,
                        sky_irradiance=np.full(3, light.sky_irradiance))
    lon, lat, alt = place
    lighting = build_lighting(opts, TilePlace(lon, lat, np.full((5, 5), alt, np.float32)))
    return lighting, build_material(str(light.albedo), None, facts.PHONG_EXPONENT, None, "log")


LIGHT_CONVENTIONS = (
    "8-bit sRGB = round(255 * srgb(clamp(2^exposure * albedo * (sum_i sh[c][i] * T_i + sun.irradiance[c] * "
    "s_vis * max(n . sun.direction, 0)), 0, 1))) per channel c, where T is the transfer tile and n its normal, "
    "s_vis = 1 - (acos d - d sqrt(1 - d^2)) / pi with d = clamp((sun.elevation_deg - horizon_deg) / "
    "sun.angular_radius_deg, -1, 1), horizon_deg the horizon tile at sun.azimuth_deg (linear between directions). "
    "The sun term counts when sun.mode is directional and elevation_deg + angular_radius_deg > 0 (some of the "
    "disc above the horizontal plane; sun.irradiance is the nominal one, day and night, so interpolated lights "
    "switch the sun where the server does). The same formula the server's shaded product uses: radiance = "
    "albedo / pi * irradiance, shown as srgb(pi * 2^exposure * radiance).")
"""How a client turns the light document and the transfer and horizon tiles into the shaded picture."""


def light_document(light: TileLight, place: tuple[float, float, float], exposure: float = facts.EXPOSURE_EV) -> dict:
    """Exactly the light of the server's ``shaded`` tiles for ``light`` at ``place`` (JSON-ready):
    the SH radiance of the sky (3 × 16, RGB; basis and index of compute/README.md), the sun (grid
    and true-north azimuths, elevation, disc radius, direction, irradiance), albedo and exposure."""
    lighting, material = tile_lighting(light, place)
    sun = lighting.sun
    assert sun is not None
    lon, lat, alt = place
    return {
        "sh": np.asarray(lighting.resolved().sh, dtype=np.float64).round(9).tolist(),
        "sun": {"azimuth_deg": sun.azimuth_deg, "azimuth_true_deg": sun.azimuth_deg,
                "elevation_deg": sun.elevation_deg, "angular_radius_deg": sun.angular_radius_deg,
                "direction": np.round(sun.direction, 12).tolist(),
                "irradiance": np.asarray(lighting.sun_irradiance, dtype=np.float64).tolist(),
                "mode": lighting.sun_mode, "above_horizon": not sun.below_horizon},
        "albedo": float(np.asarray(material.albedo, dtype=np.float64).ravel()[0]),
        "exposure": float(exposure),
        "place": {"lon": lon, "lat": lat, "altitude_m": alt},
        "request": {"datetime": light.datetime, "sun_azimuth": light.sun_azimuth, "sun_elevation": light.sun_elevation,
                    "sky": light.sky, "sky_irradiance": light.sky_irradiance, "sun_irradiance": light.sun_irradiance},
        "basis": "real orthonormal SH, order 4, index l(l+1)+m, no Condon-Shortley phase; direction (east, north, "
                 "up); Web Mercator grids are north-up, so grid and true azimuths agree",
        "conventions": LIGHT_CONVENTIONS,
    }


STEP_MINUTES = (5, 120)
"""Steps of a day of lights, minutes (at most 289 lights)."""


@lru_cache(maxsize=64)
def day_of_lights(light: TileLight, place: tuple[float, float, float], date: str, step_minutes: int,
                  exposure: float = facts.EXPOSURE_EV) -> dict:
    """The lights of one day at a place, every ``step_minutes`` of its local mean solar time
    (UTC + longitude / 15 h) from 00:00 to 24:00: a client scrubs the time without a request."""
    import datetime as dt

    try:
        day = dt.date.fromisoformat(date)
    except ValueError as exc:
        raise InvalidParameter(f"date: {exc}") from None
    if not VALID_YEARS[0] <= day.year <= VALID_YEARS[1]:  # (before any date arithmetic: year 1 overflows)
        raise InvalidParameter(f"date: {date} is outside the years {VALID_YEARS[0]}-{VALID_YEARS[1]} of the sun model")
    if not STEP_MINUTES[0] <= step_minutes <= STEP_MINUTES[1]:
        raise InvalidParameter(f"step_minutes must be within {STEP_MINUTES[0]} … {STEP_MINUTES[1]}, got {step_minutes}")
    lon = place[0]
    midnight = dt.datetime(day.year, day.month, day.day, tzinfo=dt.UTC) - dt.timedelta(hours=lon / 15.0)
    lights = []
    for k in range(24 * 60 // step_minutes + 1):
        when = midnight + dt.timedelta(minutes=k * step_minutes)
        doc = light_document(TileLight(None, None, when.isoformat(timespec="seconds"), light.sky, light.sky_irradiance,
                                       light.sun_irradiance, light.albedo), place, exposure)
        lights.append({"solar_minutes": k * step_minutes, "utc": when.isoformat(timespec="seconds"),
                       "sh": doc["sh"], "sun": doc["sun"]})
    return {"date": day.isoformat(), "step_minutes": step_minutes, "time": "local mean solar time",
            "utc_offset_hours": lon / 15.0, "lights": lights,
            **{k: doc[k] for k in ("albedo", "exposure", "place", "basis", "conventions")}}


SETUP_FIELDS = ("sun_azimuth", "sun_elevation", "datetime", "sun_irradiance", "sun_mode", "sky", "sky_irradiance",
                "envmap", "envmap_scale", "envmap_rotation", "sh_light", "albedo", "specular", "phong_exponent",
                "view", "glossy")
"""The lighting and material options :func:`light_setup` takes (the command line's, by name)."""


def light_setup(place: Any, *, sun_azimuth: float | None, sun_elevation: float | None, datetime: str | None,
                sun_irradiance: str, sun_mode: str, sky: str | None, sky_irradiance: str, envmap: Path | None,
                envmap_scale: float, envmap_rotation: float, sh_light: Path | None, albedo: str | None,
                specular: str | None, phong_exponent: float, view: str | None,
                glossy: str) -> tuple[lt.Lighting, Material, Path | None]:
    """Lighting, material and albedo raster path of a shaded/transfer job at a sun place, from the
    options as written (irradiances and albedo ``E`` or ``R,G,B``; an albedo may name a raster,
    whose size and values are checked before the horizons run)."""
    opts = LightOptions(sun_azimuth=sun_azimuth, sun_elevation=sun_elevation, datetime=datetime,
                        sun_irradiance=parse_rgb(sun_irradiance, "sun irradiance"), sun_mode=sun_mode, sky=sky,
                        sky_irradiance=parse_rgb(sky_irradiance, "sky irradiance"), envmap=envmap,
                        envmap_scale=envmap_scale, envmap_rotation=envmap_rotation, sh_light=sh_light)
    light = build_lighting(opts, place)
    albedo_path = Path(albedo) if albedo is not None and is_raster_path(albedo) else None
    if albedo_path is not None and not albedo_path.is_file():
        raise InvalidParameter(f"<albedo> {albedo}: neither a number, R,G,B nor an existing raster")
    material = build_material(None if albedo_path else albedo, specular, phong_exponent, view, glossy)
    if albedo_path is not None:
        rows, cols = place.shape
        read_albedo_window(albedo_path, (rows, cols), (0, min(rows, 1)), (0, min(cols, 1)))
    return light, material, albedo_path

