"""The store's records, names, keys and boxes: what every store backend shares, no SQL here."""

from __future__ import annotations

import hashlib
import io
import json
import re
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from terrashade.tiles import codecs, grid
from terrashade.tiles.errors import BadParameter

NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
MAX_ARRAY_BYTES = 256 << 20
"""The largest per-tile array a store keeps."""

Box = tuple[float, float, float, float]
"""``(minx, miny, maxx, maxy)`` in EPSG:3857 metres."""


@dataclass(frozen=True)
class Layer:
    """A DEM layer: its tile size and the encoding its tiles are kept in."""

    name: str
    tile_size: int
    encoding: str
    attrs: dict


@dataclass(frozen=True)
class DemTile:
    """A stored DEM tile: encoded bytes, their encoding and the tile's version."""

    z: int
    x: int
    y: int
    version: int
    encoding: str
    data: bytes

    def heights(self, size: int | None = None) -> np.ndarray:
        """Decoded heights, float32 metres (NaN = no data)."""
        return codecs.decode(self.data, self.encoding, size=size, allow_nodata=True)


@dataclass(frozen=True)
class StaleResult:
    """A cached result that a change makes stale."""

    key: str
    layer: str
    z: int
    x: int
    y: int
    product: str
    scene: str | None


def check_name(name: object, what: str) -> str:
    """A layer or scene name: 1–64 of letters, digits, ``_ . -``, starting alphanumeric."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise BadParameter(f"{what} name must be 1-64 letters, digits, '_', '.' or '-' (starting with a letter "
                         f"or digit), got {name!r}")
    return name


def params_hash(params: dict) -> str:
    """A stable hash of canonical JSON parameters (sorted keys, no spaces)."""
    text = json.dumps(params, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def result_key(layer: str, z: int, x: int, y: int, product: str, phash: str, inputs: dict,
               code_version: str) -> str:
    """The cache key of a result: a hash of every component."""
    parts = {"layer": layer, "z": z, "x": x, "y": y, "product": product, "params": phash, "inputs": inputs,
             "code": code_version}
    return hashlib.sha256(json.dumps(parts, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def tile_box(z: int, x: int, y: int) -> Box:
    """A tile's EPSG:3857 box."""
    return grid.xy_bounds(z, x, y)


def window_box(z: int, x: int, y: int, size: int, halo_px: int) -> Box:
    """The EPSG:3857 box of a tile grown by ``halo_px`` pixels (its shading window)."""
    minx, miny, maxx, maxy = grid.xy_bounds(z, x, y)
    pad = halo_px * grid.pixel_size_m(z, size)
    return (minx - pad, miny - pad, maxx + pad, maxy + pad)


def sphere_box(lon: float, lat: float, reach_m: float) -> Box:
    """The EPSG:3857 box of the ground a sphere can shade: ``reach_m`` around its centre.

    Web Mercator stretches ground distances by ``1/cos φ``; the box is grown accordingly.
    """
    r, c = grid.lonlat_to_global_pixel(0, np.array([lon]), np.array([lat]), 256)
    res = grid.pixel_size_m(0, 256)
    x = float(c[0]) * res - grid.ORIGIN_SHIFT
    y = grid.ORIGIN_SHIFT - float(r[0]) * res
    pad = reach_m / max(np.cos(np.radians(lat)), 1e-6) * 1.01
    return (x - pad, y - pad, x + pad, y + pad)


def shift_box(box: Box, dx: float) -> Box:
    """A box moved ``dx`` metres east."""
    return (box[0] + dx, box[1], box[2] + dx, box[3])


def wrapped_boxes(box: Box) -> list[Box]:
    """A box and, where it passes ±180°, its copy shifted by the world's width (Mercator x wraps)."""
    w = 2.0 * grid.ORIGIN_SHIFT
    out = [box]
    if box[0] < -grid.ORIGIN_SHIFT:
        out.append(shift_box(box, w))
    if box[2] > grid.ORIGIN_SHIFT:
        out.append(shift_box(box, -w))
    return out


def union_box(boxes: Iterable[Box]) -> Box | None:
    """The box around ``boxes`` (None when there are none)."""
    b = list(boxes)
    if not b:
        return None
    a = np.array(b, dtype=np.float64)
    return (float(a[:, 0].min()), float(a[:, 1].min()), float(a[:, 2].max()), float(a[:, 3].max()))


def content_hash(heights: np.ndarray) -> str:
    """SHA-256 of a tile's float32 heights (NaN canonical): equal heights, equal hash, whatever the
    encoder wrote around them."""
    a = np.ascontiguousarray(np.asarray(heights, dtype=np.float32))
    a = np.where(np.isnan(a), np.float32(np.nan), a)
    return hashlib.sha256(a.tobytes()).hexdigest()


def array_to_bytes(a: np.ndarray) -> bytes:
    """``.npy`` bytes of an array."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
    return buf.getvalue()


def array_from_bytes(b: bytes) -> np.ndarray:
    """The array of ``.npy`` bytes."""
    return np.load(io.BytesIO(b), allow_pickle=False)



def lonlat_of(mx: float, my: float) -> tuple[float, float]:
    """Degrees of an EPSG:3857 point (longitude clamped to ±180°)."""
    lon = mx / grid.ORIGIN_SHIFT * 180.0
    lat = float(np.degrees(2.0 * np.arctan(np.exp(my / grid.EARTH_A)) - 0.5 * np.pi))
    return (max(-180.0, min(180.0, lon)), lat)
