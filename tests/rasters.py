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
