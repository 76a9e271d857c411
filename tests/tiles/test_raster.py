"""DEM raster I/O: metric spacing, nodata, bad files, atomic writes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import rasterio
from rasterio.transform import from_origin

from terrashade.tiles import demo_dem
from terrashade.tiles.errors import UnreadableDEM, UnsupportedDEM
from terrashade.tiles.raster import DemReader, RasterWriter, read_dem, write_raster
from tests.rasters import write_tif


def test_demo_dem_is_bundled() -> None:
    hf = read_dem(demo_dem())
    assert hf.shape == (1100, 1100)
    assert 820 < np.nanmin(hf.height) < 830 and 3370 < np.nanmax(hf.height) < 3380
    # Albers at 37.4 N: ground spacing within 1% of the nominal 30 m
    assert np.allclose(hf.dx, 30.0, rtol=0.01) and np.allclose(hf.dy, 30.0, rtol=0.01)


def test_utm_spacing_is_ground_distance(tmp_path) -> None:
    """UTM's scale factor at the central meridian is 0.9996: 30 m of grid is 30.012 m of ground."""
    p = write_tif(tmp_path / "a.tif", np.zeros((10, 10), np.float32), origin=(500000.0 - 150.0, 4000000.0))
    hf = read_dem(p)
    assert hf.dx[5] == pytest.approx(30.0 / 0.9996, rel=2e-4)


def test_geographic_spacing_from_geodesics(tmp_path) -> None:
    """3 arc-second pixels at 60 N: dx = 92.9 m · cos-ish (GeographicLib), dy ≈ 92.8 m."""
    res = 3 / 3600
    p = write_tif(tmp_path / "g.tif", np.zeros((4, 4), np.int16), crs="EPSG:4326",
                  transform=from_origin(10.0, 60.0 + 2 * res, res, res))
    hf = read_dem(p)
    assert hf.geographic
    assert hf.dx[2] == pytest.approx(46.48, rel=2e-3)  # 111.6 km/deg of longitude · cos(60°) / 1200
    assert hf.dy[2] == pytest.approx(92.83, rel=2e-3)


def test_web_mercator_scale_is_removed() -> None:
    """rio-rgbify's San Francisco tile: 6.72 Mercator metres are 5.31 m on the ground at 37.8 N."""
    from tests.conftest import SHARED_DATA

    path = SHARED_DATA / "rio-rgbify" / "elev.tif"
    if not path.exists():
        pytest.skip(f"real DEMs not available: {path} is absent")
    hf = read_dem(path)
    assert hf.dx[256] == pytest.approx(6.7218 * math.cos(math.radians(37.79)), rel=5e-3)


def test_nodata_becomes_nan(tmp_path) -> None:
    a = np.arange(16, dtype=np.int16).reshape(4, 4)
    a[1, 2] = -32768
    hf = read_dem(write_tif(tmp_path / "n.tif", a, nodata=-32768))
    assert np.isnan(hf.height[1, 2]) and np.isfinite(hf.height).sum() == 15
    f = np.ones((3, 3), np.float32)
    f[0, 0] = np.inf
    assert np.isnan(read_dem(write_tif(tmp_path / "inf.tif", f)).height[0, 0])


@pytest.mark.parametrize(
    ("make", "err", "match"),
    [
        (lambda d: d / "missing.tif", UnreadableDEM, "no such file"),
        (lambda d: d, UnreadableDEM, "directory"),
        (lambda d: (d / "junk.tif").write_bytes(b"not a raster at all" * 10) and d / "junk.tif", UnreadableDEM, None),
        (lambda d: write_tif(d / "nogeo.tif", np.zeros((4, 4), np.float32), crs=None), UnsupportedDEM, "<pixel_size>"),
        (lambda d: write_tif(d / "allnan.tif", np.full((4, 4), -9999, np.float32), nodata=-9999), UnsupportedDEM,
         "every pixel is nodata"),
    ],
)
def test_bad_files(tmp_path, make, err, match: str) -> None:
    with pytest.raises(err, match=match):
        read_dem(make(tmp_path))


def test_truncated_file(tmp_path) -> None:
    p = write_tif(tmp_path / "t.tif", np.random.default_rng(0).normal(size=(300, 300)).astype(np.float32))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises((UnreadableDEM, UnsupportedDEM)):
        read_dem(p)


def test_pixel_size_override(tmp_path) -> None:
    p = write_tif(tmp_path / "nogeo.tif", np.zeros((4, 4), np.float32), crs=None)
    assert np.all(read_dem(p, pixel_size=2.5).dx == 2.5)
    with pytest.raises(UnsupportedDEM, match="positive"):
        read_dem(p, pixel_size=-1.0)


def test_windowed_read(tmp_path) -> None:
    a = np.arange(60, dtype=np.float32).reshape(6, 10)
    with DemReader(write_tif(tmp_path / "w.tif", a)) as r:
        assert np.array_equal(r.read((1, 3), (4, 7)), a[1:3, 4:7])


def test_write_keeps_grid_and_is_atomic(tmp_path) -> None:
    src = read_dem(write_tif(tmp_path / "src.tif", np.ones((5, 7), np.float32)))
    out = tmp_path / "sub" / "o.tif"
    write_raster(out, np.stack([src.height, 2 * src.height]), src, descriptions=["a", "b"])
    with rasterio.open(out) as ds:
        assert ds.count == 2 and ds.descriptions == ("a", "b") and ds.crs == src.crs and ds.transform == src.transform
    with pytest.raises(RuntimeError), RasterWriter(tmp_path / "fail.tif", src, 1) as w:
        w.write(src.height)
        raise RuntimeError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["src.tif", "sub"]
