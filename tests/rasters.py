"""Small rasters written on the fly for I/O and CLI tests."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import rasterio
from rasterio.transform import from_origin


def write_tif(path: Path, data: np.ndarray, *, crs: str | None = "EPSG:32611", res: float = 30.0,
              nodata: float | None = None, origin: tuple[float, float] = (400000.0, 4000000.0),
              transform=None) -> Path:
    """Write ``data`` (rows, cols) as a one-band GeoTIFF."""
    kw = {}
    if crs is not None:
        kw["crs"] = crs
        kw["transform"] = transform or from_origin(origin[0], origin[1], res, res)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
        _write(path, data, nodata, kw)
    return path


def _write(path: Path, data: np.ndarray, nodata: float | None, kw: dict) -> None:
    with rasterio.open(path, "w", driver="GTiff", width=data.shape[1], height=data.shape[0], count=1,
                       dtype=data.dtype, nodata=nodata, **kw) as ds:
        ds.write(data[None])


def decode_rgb(content: bytes) -> np.ndarray:
    """``(channels, rows, cols)`` uint8 of a PNG or WebP (OpenImageIO, from a scratch file): packed
    client tiles are not square DEM tiles, which the codecs' reader insists on."""
    import tempfile

    import OpenImageIO as oiio

    suffix = ".png" if content[:4] == b"\x89PNG" else ".webp"
    with tempfile.NamedTemporaryFile(suffix=suffix) as f:
        f.write(content)
        f.flush()
        inp = oiio.ImageInput.open(f.name)
        assert inp is not None, oiio.geterror()
        px = inp.read_image(format="uint8")
        inp.close()
    return np.moveaxis(np.atleast_3d(px), -1, 0)
