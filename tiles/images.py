"""Image files: shaded pictures (PNG, EXR), SH transfer (EXR, .npy) and lat-long environment maps.

PNG and EXR go through OpenImageIO, GeoTIFF through rasterio (:mod:`tiles.raster`). Every write
goes to a temporary file beside the target, renamed into place on success.

* 8-bit outputs are sRGB-encoded: ``srgb(π · 2^exposure · L)`` clipped to [0, 1], so a white
  Lambertian surface under unit irradiance is white at exposure 0; nodata pixels get alpha 0.
* EXR outputs are linear half floats: ``R, G, B`` (+ ``A``) radiance, or the 16 transfer
  coefficients in channels ``sh00_l0_m0`` … ``sh15_l3_m3`` (names sort in SH index order),
  with the basis written into the header (``terrashade:basis``).

A write that meets a full disk (``ENOSPC``) raises :class:`tiles.errors.DiskFull` naming the file.
"""

from __future__ import annotations

import errno
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from terrashade.tiles.errors import BadParameter, DiskFull, TileError, disk_full_as_error

if TYPE_CHECKING:
    import OpenImageIO

    from terrashade.tiles.raster import DemReader, HeightField, RasterWriter

SH_BASIS_NOTE = ("real orthonormal SH, order 4 (16 coefficients), index l(l+1)+m, no Condon-Shortley phase; "
                 "theta from +z (up), phi from +x (east) towards +y (north); coefficients of "
                 "T = V * max(n.w, 0), so that irradiance = sum_i L_i T_i for SH radiance L in the same basis")
MAX_ENVMAP_PIXELS = 1 << 26
"""Largest environment map read (64 Mpx; a 16k x 8k lat-long map is 128 Mpx: downsample it first)."""


class ImageError(TileError):
    """An image that cannot be read or written as asked (the message names the file and why)."""


def transfer_channel_names() -> list[str]:
    """EXR channel names of the transfer coefficients, sorting in SH index order."""
    names = []
    for i in range(16):
        l = int(math.isqrt(i))
        names.append(f"sh{i:02d}_l{l}_m{i - l * (l + 1)}")
    return names


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer function of values in [0, 1] (IEC 61966-2-1)."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def check_exposure(exposure: float) -> float:
    """An exposure in stops: finite, within ±64."""
    if not math.isfinite(exposure) or abs(exposure) > 64:
        raise BadParameter(f"exposure must be a finite number of stops within ±64, got {exposure}")
    return float(exposure)


def to_8bit(rgb: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Linear radiance ``(3, rows, cols)`` → ``(4, rows, cols)`` uint8 sRGB plus alpha (0 on NaN)."""
    check_exposure(exposure)
    ok = np.all(np.isfinite(rgb), axis=0)
    scaled = np.where(ok, np.asarray(rgb, dtype=np.float32) * np.float32(math.pi * 2.0**exposure), np.float32(0))
    out = np.empty((4, *rgb.shape[1:]), np.uint8)
    out[:3] = np.round(srgb_encode(scaled) * 255.0).astype(np.uint8)
    out[3] = np.where(ok, 255, 0).astype(np.uint8)
    return out


@contextmanager
def atomic_path(path: Path) -> Iterator[str]:
    """A temporary path beside ``path`` (same suffix) that replaces it when the block succeeds;
    a full disk met here or in the block raises :class:`DiskFull` naming ``path``."""
    with disk_full_as_error(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".part{path.suffix}", dir=path.parent)
        os.close(fd)
        try:
            yield tmp
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(tmp, 0o666 & ~mask)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise


def _oiio_spec(path: Path, cols: int, rows: int, channel_names: list[str], dtype: np.dtype, *, half: bool,
               attributes: dict[str, str] | None) -> OpenImageIO.ImageSpec:
    """The OpenImageIO spec of an image file: uint8, or float written as half or float."""
    import OpenImageIO as oiio

    fmt = oiio.UINT8 if dtype == np.uint8 else (oiio.HALF if half else oiio.FLOAT)
    spec = oiio.ImageSpec(cols, rows, len(channel_names), fmt)
    spec.channelnames = tuple(channel_names)
    if "A" in channel_names:
        spec.alpha_channel = channel_names.index("A")
    for k, v in (attributes or {}).items():
        spec.attribute(k, v)
    if path.suffix.lower() == ".exr":
        spec.attribute("compression", "zip")
    if path.suffix.lower() == ".png":
        spec.attribute("png:compressionLevel", 3)  # 2-3x faster than zlib's default 6, ~10 % larger
    return spec


def write_oiio(path: str | os.PathLike[str], pixels: np.ndarray, channel_names: list[str], *, half: bool,
               attributes: dict[str, str] | None = None) -> None:
    """Write ``pixels (channels, rows, cols)`` (uint8, or float written as half/float) with OpenImageIO."""
    a = np.asarray(pixels)
    with ScanlineWriter(Path(path), a.shape[1], a.shape[2], channel_names, np.uint8 if a.dtype == np.uint8
                        else np.float32, half=half, attributes=attributes) as out:
        out.write(a, 0, 0)


class ScanlineWriter:
    """An image file written by OpenImageIO in scanline order while its windows arrive in any order.

    A row is held until every column of it has come; then it and the complete rows after it go out
    (PNG and OpenEXR take scanlines in order), so memory holds only the rows not yet complete, not
    the picture. Atomic: nothing appears at ``path`` unless every row was written and the block
    succeeded (:func:`atomic_path`).
    """

    def __init__(self, path: Path, rows: int, cols: int, channel_names: list[str], dtype: type, *,
                 half: bool = False, attributes: dict[str, str] | None = None) -> None:
        self.path, self.rows, self.cols = Path(path), rows, cols
        self.channels = len(channel_names)
        self.dtype = np.dtype(dtype)
        self._spec = _oiio_spec(self.path, cols, rows, channel_names, self.dtype, half=half, attributes=attributes)
        self._pending: dict[int, np.ndarray] = {}
        self._filled = np.zeros(rows, np.int64)
        self._next = 0
        self._stack: ExitStack | None = None
        self._out: object = None

    def __enter__(self) -> ScanlineWriter:
        import OpenImageIO as oiio

        stack = ExitStack()
        try:
            tmp = stack.enter_context(atomic_path(self.path))
            out = oiio.ImageOutput.create(tmp)
            if out is None:
                raise ImageError(f"{self.path}: cannot create the image ({oiio.geterror()})")
            stack.callback(out.close)
            if not out.open(tmp, self._spec):
                raise ImageError(f"{self.path}: cannot open for writing ({out.geterror()})")
        except BaseException:
            stack.close()
            raise
        self._stack, self._out = stack, out
        return self

    def write(self, pixels: np.ndarray, row0: int, col0: int) -> None:
        """``pixels (channels, rows, cols)`` with its top-left pixel at (row0, col0)."""
        a = np.asarray(pixels, dtype=self.dtype)
        ch, h, w = a.shape
        if ch != self.channels or row0 < 0 or col0 < 0 or row0 + h > self.rows or col0 + w > self.cols:
            raise ImageError(f"{self.path}: a window {a.shape} at ({row0}, {col0}) outside the image "
                             f"({self.channels}, {self.rows}, {self.cols})")
        for r in range(h):
            row = self._pending.get(row0 + r)
            if row is None:
                row = self._pending[row0 + r] = np.zeros((self.cols, ch), self.dtype)
            row[col0 : col0 + w] = a[:, r, :].T
            self._filled[row0 + r] += w
        self._flush()

    def _flush(self) -> None:
        start = self._next
        while self._next < self.rows and self._filled[self._next] >= self.cols:
            self._next += 1
        if self._next > start:
            block = np.stack([self._pending.pop(r) for r in range(start, self._next)])
            if not self._out.write_scanlines(start, self._next, 0, block):  # type: ignore[attr-defined]
                raise ImageError(f"{self.path}: writing failed ({self._out.geterror()})")  # type: ignore[attr-defined]

    def __exit__(self, exc_type: object, exc: BaseException | None = None, tb: object = None) -> None:
        assert self._stack is not None
        if exc_type is None and self._next < self.rows:
            exc = ImageError(f"{self.path}: rows {self._next}… were never written")
            self._stack.__exit__(type(exc), exc, None)
            raise exc
        self._stack.__exit__(exc_type, exc, tb)  # type: ignore[arg-type]


class NpyWriter:
    """A float32 ``.npy`` array ``(bands, rows, cols)`` written window by window at its place in the file
    (no copy of the array in memory); atomic like :class:`ScanlineWriter`."""

    def __init__(self, path: Path, shape: tuple[int, int, int]) -> None:
        self.path, self.shape = Path(path), shape
        self._stack: ExitStack | None = None
        self._written = 0

    def __enter__(self) -> NpyWriter:
        stack = ExitStack()
        try:
            tmp = stack.enter_context(atomic_path(self.path))
            f = stack.enter_context(open(tmp, "wb"))
            np.lib.format.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False, "shape": self.shape})
            self._offset = f.tell()
            f.truncate(self._offset + 4 * int(np.prod(self.shape)))
        except BaseException:
            stack.close()
            raise
        self._stack, self._f = stack, f
        return self

    def write(self, bands: np.ndarray, row0: int, col0: int) -> None:
        """``bands (bands, rows, cols)`` with its top-left pixel at (row0, col0)."""
        a = np.asarray(bands, dtype="<f4")
        nb, rows, cols = self.shape
        _, h, w = a.shape
        for b in range(nb):
            for r in range(h):
                self._f.seek(self._offset + 4 * ((b * rows + row0 + r) * cols + col0))
                self._f.write(a[b, r].tobytes())
        self._written += h * w

    def __exit__(self, exc_type: object, exc: BaseException | None = None, tb: object = None) -> None:
        assert self._stack is not None
        if exc_type is None and self._written < self.shape[1] * self.shape[2]:
            err = ImageError(f"{self.path}: {self.shape[1] * self.shape[2] - self._written} pixels were never written")
            self._stack.__exit__(type(err), err, None)
            raise err
        self._stack.__exit__(exc_type, exc, tb)  # type: ignore[arg-type]


def encode_image(pixels: np.ndarray, fmt: str, channel_names: list[str], *, half: bool = False,
                 attributes: dict[str, str] | None = None) -> tuple[str, bytes]:
    """``(media type, bytes)`` of ``pixels (channels, rows, cols)`` as a ``png``, ``webp`` (lossless),
    ``exr`` or ``tif`` image in memory, the same bytes for the same pixels (no time of writing)."""
    media = {"png": "image/png", "webp": "image/webp", "jpg": "image/jpeg", "exr": "image/x-exr", "tif": "image/tiff"}
    if fmt not in media:
        raise ImageError(f"cannot encode an image as {fmt!r}; use {', '.join(media)}")
    attrs = dict(attributes or {})
    attrs.setdefault("DateTime", "")  # no time of writing in the file: one tile, one byte string, whenever made
    if fmt == "webp":
        attrs["compression"] = "lossless"
    try:
        with tempfile.TemporaryDirectory(prefix="terrashade-img-") as d:
            p = Path(d) / f"tile.{fmt}"
            write_oiio(p, pixels, channel_names, half=half, attributes=attrs)
            return media[fmt], p.read_bytes()
    except OSError as exc:  # DiskFull too: name the temporary folder, not a scratch file in it
        if isinstance(exc, DiskFull) or exc.errno == errno.ENOSPC:
            raise DiskFull(f"the temporary folder {tempfile.gettempdir()}",
                           exc.detail if isinstance(exc, DiskFull) else str(exc)) from exc
        raise


def write_npy(path: str | os.PathLike[str], array: np.ndarray) -> None:
    """Save a float32 array as ``.npy``, atomically."""
    p = Path(path)
    with atomic_path(p) as tmp, open(tmp, "wb") as f:
        np.save(f, np.asarray(array, dtype=np.float32))


ENVMAP_FORMATS = {".hdr": ("hdr", b"#?"), ".exr": ("openexr", b"\x76\x2f\x31\x01")}
"""The environment-map formats read: extension → (OpenImageIO format, magic bytes)."""


def read_envmap(path: str | os.PathLike[str]) -> np.ndarray:
    """A lat-long HDR environment map (Radiance ``.hdr`` or OpenEXR ``.exr``, checked by content) as float32
    ``(rows, cols, channels)`` linear radiance. Raises :class:`ImageError` when it is unreadable
    or not lat-long (width = 2 × height)."""
    import OpenImageIO as oiio

    p = Path(path)
    if not p.is_file():
        raise ImageError(f"{p}: no such environment map")
    with open(p, "rb") as f:
        head = f.read(4)
    kind = ENVMAP_FORMATS.get(p.suffix.lower())
    if kind is None or not head.startswith(kind[1]):
        raise ImageError(f"{p}: environment maps are Radiance .hdr or OpenEXR .exr files (by name and content)")
    inp = oiio.ImageInput.open(str(p))
    if inp is None:
        raise ImageError(f"{p}: not a readable image ({oiio.geterror().strip() or 'unknown format'})")
    try:
        spec = inp.spec()
        w, h = spec.width, spec.height
        if w * h > MAX_ENVMAP_PIXELS:
            raise ImageError(f"{p}: {w} x {h} pixels is more than the {MAX_ENVMAP_PIXELS >> 20} Mpx read; "
                             "downsample the map")
        if w != 2 * h:
            raise ImageError(f"{p}: an environment map must be lat-long (width = 2 x height), got {w} x {h}")
        data = inp.read_image(0, 0, 0, min(spec.nchannels, 3), oiio.FLOAT)
        if data is None:
            raise ImageError(f"{p}: cannot decode the pixels ({inp.geterror().strip()})")
    finally:
        inp.close()
    arr = np.asarray(data, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    return arr


def read_oiio(path: str | os.PathLike[str]) -> tuple[np.ndarray, list[str], Callable[[str], object]]:
    """Pixels ``(channels, rows, cols)`` float32, channel names and a header attribute getter (tests, tools)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise ImageError(f"{path}: not a readable image ({oiio.geterror().strip()})")
    try:
        spec = inp.spec()
        data = np.asarray(inp.read_image(oiio.FLOAT), dtype=np.float32)
        names = list(spec.channelnames)
        attrs = {a.name: a.value for a in spec.extra_attribs}
    finally:
        inp.close()
    if data.ndim == 2:
        data = data[:, :, None]
    return np.moveaxis(data, -1, 0), names, attrs.get


OUTPUT_FORMATS = {
    "shaded": (".png", ".tif", ".tiff", ".exr", ".npy"),
    "transfer": (".exr", ".npy", ".tif", ".tiff"),
}
"""File types each render product can be written as, chosen by the output's extension."""


def check_output(path: Path, product: str) -> str:
    """The output format of ``path`` for ``product`` (its lower-case suffix), or a ValueError."""
    ext = path.suffix.lower()
    allowed = OUTPUT_FORMATS.get(product, (".tif", ".tiff"))
    if ext not in allowed:
        raise BadParameter(f"cannot write the {product} product as {ext or 'a file without extension'}: "
                         f"use {', '.join(allowed)}")
    return ext


class ImageSink:
    """Writes a render product window by window as its extension asks, streaming: GeoTIFF through
    :class:`tiles.raster.RasterWriter` (8-bit RGBA for ``shaded``, float32 for ``transfer``), PNG and
    OpenEXR in scanline order (:class:`ScanlineWriter`: only rows not yet complete are held), ``.npy``
    at each window's place in the file (:class:`NpyWriter`). Nothing appears at ``path`` unless the
    block succeeds.
    """

    def __init__(self, path: Path, product: str, like: DemReader | HeightField, names: list[str],
                 exposure: float = 0.0) -> None:
        self.path, self.product, self.like, self.names = Path(path), product, like, names
        self.ext = check_output(self.path, product)
        self.exposure = check_exposure(exposure)
        self._writer: RasterWriter | ScanlineWriter | NpyWriter | None = None

    def __enter__(self) -> ImageSink:
        from terrashade.tiles.raster import RasterWriter

        rows, cols = self.like.shape
        w: RasterWriter | ScanlineWriter | NpyWriter
        if self.ext in (".tif", ".tiff"):
            if self.product == "shaded":
                w = RasterWriter(self.path, self.like, 4, ["red", "green", "blue", "alpha"], rgb=True)
            else:
                w = RasterWriter(self.path, self.like, len(self.names), self.names)
        elif self.ext == ".npy":
            w = NpyWriter(self.path, (len(self.names), rows, cols))
        elif self.ext == ".png":
            w = ScanlineWriter(self.path, rows, cols, ["R", "G", "B", "A"], np.uint8)
        elif self.product == "shaded":
            w = ScanlineWriter(self.path, rows, cols, ["R", "G", "B", "A"], np.float32, half=True,
                               attributes={"terrashade:units": "linear radiance"})
        else:
            w = ScanlineWriter(self.path, rows, cols, transfer_channel_names(), np.float32, half=True,
                               attributes={"terrashade:basis": SH_BASIS_NOTE})
        w.__enter__()
        self._writer = w
        return self

    def write(self, bands: np.ndarray, row0: int, col0: int) -> None:
        """Write linear ``bands (count, rows, cols)`` with its top-left pixel at (row0, col0)."""
        assert self._writer is not None
        if self.ext in (".tif", ".tiff", ".png") and self.product == "shaded":
            data = to_8bit(bands, self.exposure)
        elif self.ext == ".exr" and self.product == "shaded":
            alpha = np.all(np.isfinite(bands), axis=0)[None].astype(np.float32)
            data = np.concatenate([np.nan_to_num(bands, nan=0.0) * alpha, alpha])
        else:
            data = bands
        self._writer.write(data, row0, col0)

    def __exit__(self, exc_type: object, *rest: object) -> None:
        assert self._writer is not None
        self._writer.__exit__(exc_type, *rest)  # type: ignore[arg-type]
