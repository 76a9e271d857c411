"""DEM tile codecs: heights in metres <-> the bytes clients exchange, through OpenImageIO.

================  =======================================================  ============  =========
encoding          heights                                                  container     step
================  =======================================================  ============  =========
``mapbox``        ``h = −10000 + (R·65536 + G·256 + B)·0.1``                PNG, WebP     0.1 m
``terrarium``     ``h = R·256 + G + B/256 − 32768``                          PNG, WebP     1/256 m
``gray16``        ``h = v·scale + offset`` (16-bit grey; default 0.5, −12000) PNG           ``scale``
``float32``       native float32, one channel                              TIFF (zip)    exact
``exr``           native float32, one channel ``Z``                        OpenEXR (zip) exact
================  =======================================================  ============  =========

Every container is lossless (WebP is written in its lossless mode); RGB encodings are never
resampled after encoding. ``gray16`` tiles carry their scale and offset as PNG text
(``terrashade:scale``, ``terrashade:offset``), read back when the caller gives none.

Tiles are square, 256 or 512 pixels. Decoding refuses, with a typed :class:`tiles.errors.BadTileData`
naming the problem: bytes that are not a complete image of a known container, wrong sizes,
wrong channel counts or bit depths (8-bit where 16-bit is needed), NaN, infinite or transparent
pixels, and heights outside :data:`VALID_RANGE`. ``allow_nodata=True`` (used for tiles cut
from a raster's edge) lets NaN through as "no data": float encodings store NaN, RGB encodings
store transparent pixels. That is how the tile store keeps them (:func:`encode`), not what
clients get.

**No data in client tiles** (:func:`encode_for_clients`: the DEM tiles served over HTTP and
written by ``terrashade export``): ``mapbox``, ``terrarium`` and ``gray16`` tiles have no pixel
without a height. No-data pixels are filled with the tile's lowest valid height, flat (a
nearest-height fill drew ribs past the data edge in 3-D: every edge pixel's height dragged
outwards; a flat apron at the tile's floor is plainly no terrain, and depends on the tile alone,
so its ETag still names everything) and the tiles are opaque: a web map reads a transparent pixel as the
encoding's zero (−10 000 m, −32 768 m: 3-D terrain on walls, a hillshade line along the data
edge), and browsers premultiply alpha, so the RGB under alpha 0 would not survive anyway.
``float32`` and ``exr`` tiles keep NaN. ``gray16`` reserves no code value: all 65 536 are
heights, and decoding a gray16 tile of ours gives back exactly what it encodes (the filled
heights included).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from terrashade.tiles.errors import BadParameter, CorruptTile, HeightsOutOfRange, WrongPixelFormat, WrongTileShape
from terrashade.tiles.grid import TILE_SIZES

VALID_RANGE = (-12_000.0, 9_000.0)
"""Heights outside this interval (metres) are refused as absurd."""
ENCODINGS = ("mapbox", "terrarium", "gray16", "float32", "exr")
ALIASES = {"terrain-rgb": "mapbox", "terrainrgb": "mapbox", "mapzen": "terrarium", "tif": "float32",
           "tiff": "float32"}
GRAY16_SCALE = 0.5
GRAY16_OFFSET = -12_000.0
MAX_TILE_BYTES = 64 << 20
"""Refuse encoded tiles larger than this before decoding (a 512² float32 tile is 1 MiB raw)."""

_MAGIC = {
    "png": (b"\x89PNG\r\n\x1a\n",),
    "webp": (b"RIFF",),
    "tiff": (b"II*\x00", b"MM\x00*"),
    "exr": (b"\x76\x2f\x31\x01",),
}
_CONTAINERS = {"mapbox": ("png", "webp"), "terrarium": ("png", "webp"), "gray16": ("png",),
               "float32": ("tiff",), "exr": ("exr",)}
_EXT = {"png": ".png", "webp": ".webp", "tiff": ".tif", "exr": ".exr"}
MEDIA_TYPES = {"png": "image/png", "webp": "image/webp", "tiff": "image/tiff", "exr": "image/x-exr"}


@dataclass(frozen=True)
class Encoding:
    """A resolved encoding: its name, container and (``gray16``) scale and offset."""

    name: str
    container: str
    scale: float = 1.0
    offset: float = 0.0

    @property
    def media_type(self) -> str:
        """The HTTP media type of encoded tiles."""
        return MEDIA_TYPES[self.container]

    @property
    def step(self) -> float:
        """Height quantum, metres (0 for float encodings)."""
        return {"mapbox": 0.1, "terrarium": 1.0 / 256.0, "gray16": self.scale}.get(self.name, 0.0)


def resolve(encoding: str | Encoding, fmt: str | None = None, *, scale: float | None = None,
            offset: float | None = None) -> Encoding:
    """An :class:`Encoding` from a name (``mapbox``, ``terrarium``, ``gray16``, ``float32``, ``exr``)
    and an optional container (``png``/``webp``); ``ValueError`` on unknown names."""
    if isinstance(encoding, Encoding):
        return encoding
    name = ALIASES.get(str(encoding).lower(), str(encoding).lower())
    if name not in ENCODINGS:
        raise BadParameter(f"unknown DEM encoding {encoding!r}; expected one of {', '.join(ENCODINGS)}")
    allowed = _CONTAINERS[name]
    container = (fmt or allowed[0]).lower()
    container = "tiff" if container in ("tif", "tiff") else container
    if container not in allowed:
        raise BadParameter(f"{name} tiles are stored as {' or '.join(allowed)}, not {fmt!r} (lossless containers only)")
    if name == "gray16":
        s = GRAY16_SCALE if scale is None else float(scale)
        o = GRAY16_OFFSET if offset is None else float(offset)
        if not (np.isfinite(s) and s > 0 and np.isfinite(o)):
            raise BadParameter(f"gray16 scale must be a positive number and offset finite, got {scale}, {offset}")
        return Encoding(name, container, s, o)
    if scale is not None or offset is not None:
        raise BadParameter(f"scale and offset apply to gray16 tiles only, not {name}")
    return Encoding(name, container)


def sniff(data: bytes) -> str | None:
    """The container of encoded bytes from their magic number, or None."""
    for name, magics in _MAGIC.items():
        if any(data.startswith(m) for m in magics):
            if name == "webp" and data[8:12] != b"WEBP":
                continue
            return name
    return None


@contextlib.contextmanager
def _scratch(suffix: str) -> Iterator[str]:
    fd, path = tempfile.mkstemp(suffix=suffix, prefix="terrashade-tile-")
    os.close(fd)
    try:
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)


def _read_image(data: bytes, container: str) -> tuple[np.ndarray, Any]:  # (pixels, an oiio.ImageSpec)
    import OpenImageIO as oiio

    with _scratch(_EXT[container]) as path:
        with open(path, "wb") as f:
            f.write(data)
        cfg = oiio.ImageSpec()
        cfg.attribute("oiio:UnassociatedAlpha", 1)  # raw RGB under alpha: no premultiplication
        inp = oiio.ImageInput.open(path, cfg)
        if inp is None:
            why = " ".join((oiio.geterror() or "unknown error").split("\n")[0].split()).replace(str(path), "the tile")
            raise CorruptTile(f"not a readable {container.upper()} image ({why})")
        try:
            spec = inp.spec()
            if spec.depth > 1:
                raise WrongPixelFormat("volume images are not DEM tiles")
            _check_shape((spec.height, spec.width), None)  # before decoding: no image bombs
            if spec.nchannels > 4:
                raise WrongPixelFormat(f"{spec.nchannels} channels; DEM tiles have at most 4")
            px = inp.read_image(0, 0, 0, spec.nchannels, spec.format)
            err = (inp.geterror() or "").replace(str(path), "the tile")
        finally:
            inp.close()
    if px is None or err:
        why = " ".join((err or "no pixels").split("\n")[0].split())
        raise CorruptTile(f"the {container.upper()} data is truncated or damaged ({why})")
    px = np.asarray(px)
    if px.ndim == 2:
        px = px[:, :, None]
    return px, spec


def _check_shape(shape: tuple[int, ...], size: int | None) -> None:
    if len(shape) < 2 or shape[0] != shape[1] or shape[0] not in TILE_SIZES:
        raise WrongTileShape(f"got {shape[1] if len(shape) > 1 else '?'} x {shape[0]} pixels; "
                             f"DEM tiles are square, {' or '.join(map(str, TILE_SIZES))} pixels")
    if size is not None and shape[0] != size:
        raise WrongTileShape(f"got {shape[0]}-pixel tiles where {size}-pixel tiles were expected")


def check_heights(h: np.ndarray, *, allow_nodata: bool = False) -> None:
    """:class:`HeightsOutOfRange` unless every height is finite (NaN allowed with ``allow_nodata``)
    and within :data:`VALID_RANGE`."""
    h = np.asarray(h)
    lo, hi = VALID_RANGE
    finite = np.isfinite(h)
    bad_nan = np.isnan(h) if allow_nodata else ~finite
    if not allow_nodata and np.any(bad_nan):
        raise HeightsOutOfRange(f"{int(np.count_nonzero(bad_nan))} pixel(s) are NaN or infinite")
    if np.any(np.isinf(h)):
        raise HeightsOutOfRange(f"{int(np.count_nonzero(np.isinf(h)))} pixel(s) are infinite")
    v = h[finite]
    if v.size and (v.min() < lo or v.max() > hi):
        raise HeightsOutOfRange(f"heights span {float(v.min()):.1f} … {float(v.max()):.1f} m, outside "
                                f"{lo:.0f} … {hi:.0f} m")
    if allow_nodata and not v.size:
        raise HeightsOutOfRange("every pixel is no data")


def decode(data: bytes, encoding: str | Encoding, *, size: int | None = None, scale: float | None = None,
           offset: float | None = None, allow_nodata: bool = False) -> np.ndarray:
    """Heights in metres, float32 ``(size, size)``, from an encoded DEM tile.

    The container is read from the bytes (PNG, WebP, TIFF, EXR) and must suit the encoding.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise CorruptTile(f"tile data must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) > MAX_TILE_BYTES:
        raise CorruptTile(f"{len(data)} bytes exceed the {MAX_TILE_BYTES >> 20} MiB limit of a DEM tile")
    found = sniff(data)
    name = ALIASES.get(str(encoding).lower(), str(encoding).lower()) if not isinstance(encoding, Encoding) \
        else encoding.name
    if name not in ENCODINGS:
        raise BadParameter(f"unknown DEM encoding {encoding!r}; expected one of {', '.join(ENCODINGS)}")
    if found is None:
        raise CorruptTile(f"{len(data)} bytes are not a PNG, WebP, TIFF or EXR image")
    if found not in _CONTAINERS[name]:
        raise WrongPixelFormat(f"{name} tiles come as {' or '.join(c.upper() for c in _CONTAINERS[name])}, "
                               f"got {found.upper()}")
    px, spec = _read_image(data, found)
    _check_shape(px.shape, size)
    nch = px.shape[2]
    if name in ("mapbox", "terrarium"):
        if px.dtype != np.uint8 or nch not in (3, 4):
            raise WrongPixelFormat(f"{name} needs 8-bit RGB or RGBA, got {nch} channel(s) of {px.dtype}")
        v = px[:, :, :3].astype(np.float64)
        if name == "mapbox":
            h = -10000.0 + (v[..., 0] * 65536.0 + v[..., 1] * 256.0 + v[..., 2]) * 0.1
        else:
            h = v[..., 0] * 256.0 + v[..., 1] + v[..., 2] / 256.0 - 32768.0
        if nch == 4:
            clear = px[:, :, 3] == 0
            if np.any(clear) and not allow_nodata:
                raise HeightsOutOfRange(f"{int(np.count_nonzero(clear))} transparent (no data) pixel(s)")
            h[clear] = np.nan
    elif name == "gray16":
        if nch != 1:
            raise WrongPixelFormat(f"gray16 needs one grey channel, got {nch}")
        if px.dtype != np.uint16:
            raise WrongPixelFormat(f"gray16 needs 16-bit samples, got {px.dtype} (8-bit where 16-bit is needed)"
                                   if px.dtype == np.uint8 else f"gray16 needs 16-bit samples, got {px.dtype}")
        if scale is None:
            scale = _float_attr(spec, "terrashade:scale")
        if offset is None:
            offset = _float_attr(spec, "terrashade:offset")
        enc = resolve("gray16", scale=scale, offset=offset)
        h = px[:, :, 0].astype(np.float64) * enc.scale + enc.offset
    else:
        ok_types = (np.float32, np.float16) if name == "exr" else (np.float32,)
        if nch != 1 or px.dtype not in ok_types:
            raise WrongPixelFormat(f"{name} needs one float32 channel{' (or half)' if name == 'exr' else ''}, "
                                   f"got {nch} channel(s) of {px.dtype}")
        h = px[:, :, 0].astype(np.float64)
    check_heights(h, allow_nodata=allow_nodata)
    return h.astype(np.float32)


def _float_attr(spec: Any, name: str) -> float | None:  # spec: an oiio.ImageSpec (OpenImageIO has no types)
    v = spec.getattribute(name)
    if v is None:
        return None
    try:
        return float(v)
    except (TypeError, ValueError) as exc:
        raise CorruptTile(f"PNG text {name}={v!r} is not a number") from exc


def quantize(heights: np.ndarray, encoding: str | Encoding) -> np.ndarray:
    """The heights an encoding stores (what :func:`decode` of :func:`encode` gives back), float64."""
    enc = resolve(encoding)
    h = np.asarray(heights, dtype=np.float64)
    if enc.name == "mapbox":
        return np.round((h + 10000.0) * 10.0) * 0.1 - 10000.0
    if enc.name == "terrarium":
        return np.round((h + 32768.0) * 256.0) / 256.0 - 32768.0
    if enc.name == "gray16":
        return np.round((h - enc.offset) / enc.scale) * enc.scale + enc.offset
    return h.astype(np.float32).astype(np.float64)


def fill_nodata(heights: np.ndarray) -> np.ndarray:
    """Heights with every NaN replaced by the nearest (Euclidean, in pixels) valid height, float64;
    unchanged when none or every pixel is NaN."""
    h = np.array(heights, dtype=np.float64)
    nodata = np.isnan(h)
    if nodata.any() and not nodata.all():
        from scipy.ndimage import distance_transform_edt

        idx = distance_transform_edt(nodata, return_distances=False, return_indices=True)
        h = h[tuple(idx)]
    return h


def encode_for_clients(heights: np.ndarray, encoding: str | Encoding, *, fmt: str | None = None,
                       scale: float | None = None, offset: float | None = None) -> bytes:
    """Tile bytes for web-map clients (:func:`encode`, ``allow_nodata`` implied): ``mapbox``,
    ``terrarium`` and ``gray16`` tiles with their no-data pixels at the tile's lowest valid height
    (a flat apron, see the module doc), opaque; ``float32`` and ``exr`` tiles with NaN there. A tile
    without any valid pixel is refused (:class:`HeightsOutOfRange`), as by :func:`encode`."""
    enc = resolve(encoding, fmt, scale=scale, offset=offset)
    h = np.asarray(heights, dtype=np.float64)
    nodata = np.isnan(h)
    if enc.name in ("mapbox", "terrarium", "gray16") and nodata.any() and not nodata.all():
        h = np.where(nodata, np.nanmin(h), h)
    return encode(h, enc, allow_nodata=True)


def encode(heights: np.ndarray, encoding: str | Encoding, *, fmt: str | None = None, scale: float | None = None,
           offset: float | None = None, allow_nodata: bool = False) -> bytes:
    """Encoded tile bytes of heights in metres (square 256 or 512 px), losslessly contained.

    ``fmt`` picks the container of RGB encodings (``png``, default, or ``webp``). With
    ``allow_nodata`` NaN is stored as NaN or a transparent pixel (the store's form; clients get
    :func:`encode_for_clients`).
    """
    import OpenImageIO as oiio

    enc = resolve(encoding, fmt, scale=scale, offset=offset)
    h = np.asarray(heights, dtype=np.float64)
    if h.ndim != 2:
        raise WrongTileShape(f"heights must be a 2-D array, got shape {h.shape}")
    _check_shape(h.shape, None)
    check_heights(h, allow_nodata=allow_nodata)
    nodata = np.isnan(h)
    n = h.shape[0]
    attrs: dict[str, object] = {}
    if enc.name in ("mapbox", "terrarium"):
        hh = np.where(nodata, 0.0, h)
        if enc.name == "mapbox":
            if hh.min() < -10000.0:
                raise HeightsOutOfRange(f"Terrain-RGB starts at -10000 m; the lowest height is {hh.min():.1f} m "
                                        "(use terrarium or a float encoding)")
            v = np.round((hh + 10000.0) * 10.0).astype(np.int64)
            rgb = np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], axis=-1)
        else:
            v = np.round((hh + 32768.0) * 256.0).astype(np.int64)
            rgb = np.stack([v >> 16, (v >> 8) & 255, v & 255], axis=-1)
        px: np.ndarray = rgb.astype(np.uint8)
        if np.any(nodata):
            px = np.concatenate([px, np.where(nodata, 0, 255).astype(np.uint8)[..., None]], axis=-1)
            px[nodata, :3] = 0
        fmt_type = "uint8"
    elif enc.name == "gray16":
        if np.any(nodata):
            raise HeightsOutOfRange("gray16 tiles cannot hold no-data pixels (encode_for_clients fills them)")
        v = np.round((h - enc.offset) / enc.scale)
        if v.min() < 0 or v.max() > 65535:
            raise HeightsOutOfRange(f"heights {h.min():.1f} … {h.max():.1f} m do not fit gray16 with scale "
                                    f"{enc.scale} and offset {enc.offset}")
        px = v.astype(np.uint16)[..., None]
        fmt_type = "uint16"
        attrs = {"terrashade:scale": repr(enc.scale), "terrashade:offset": repr(enc.offset)}
    else:
        px = h.astype(np.float32)[..., None]
        fmt_type = "float"
    spec = oiio.ImageSpec(n, n, px.shape[2], fmt_type)
    if px.shape[2] == 4:
        spec.channelnames = ("R", "G", "B", "A")
        spec.alpha_channel = 3
        spec.attribute("oiio:UnassociatedAlpha", 1)
    elif enc.name in ("float32", "exr"):
        spec.channelnames = ("Z",) if enc.name == "exr" else ("height",)
    spec.attribute("compression", {"png": "zip:6", "webp": "lossless", "tiff": "zip", "exr": "zip"}[enc.container])
    if enc.container == "tiff":
        spec.attribute("tiff:Predictor", 3)  # floating-point predictor
    for k, val in attrs.items():
        spec.attribute(k, str(val))
    with _scratch(_EXT[enc.container]) as path:
        out = oiio.ImageOutput.create(path)
        if out is None or not out.open(path, spec):
            raise OSError(f"cannot encode a {enc.container} tile: {oiio.geterror()}")
        ok = out.write_image(np.ascontiguousarray(px))
        out.close()
        if not ok:
            raise OSError(f"cannot encode a {enc.container} tile: {out.geterror()}")
        with open(path, "rb") as f:
            return f.read()
