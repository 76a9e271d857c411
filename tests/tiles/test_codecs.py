"""DEM tile codecs: golden decoding of a real Terrain-RGB tile, lossless round trips, bad input."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest
from hypothesis import given, settings, strategies as st

from terrashade.tiles import codecs, grid
from terrashade.tiles.errors import CorruptTile, HeightsOutOfRange, WrongPixelFormat, WrongTileShape
from tests.conftest import SHARED_DATA

FUJI = SHARED_DATA / "martini" / "fuji.png"
FUJI_TIF = SHARED_DATA / "martini" / "fuji_z10_906_404_decoded.tif"
needs_fuji = pytest.mark.skipif(not FUJI.exists(), reason="../shared/data/martini is absent")


def _png(tmp_path, px: np.ndarray, fmt: str = "uint8", name: str = "t.png") -> bytes:
    p = tmp_path / name
    spec = oiio.ImageSpec(px.shape[1], px.shape[0], px.shape[2], fmt)
    out = oiio.ImageOutput.create(str(p))
    out.open(str(p), spec)
    out.write_image(np.ascontiguousarray(px))
    out.close()
    return p.read_bytes()


@needs_fuji
def test_golden_decode_of_the_real_fuji_tile() -> None:
    h = codecs.decode(FUJI.read_bytes(), "mapbox", size=512)
    assert h.shape == (512, 512) and h.dtype == np.float32
    assert float(h.min()) == pytest.approx(13.7, abs=0.05) and float(h.max()) == pytest.approx(3751.0, abs=0.05)
    import rasterio

    with rasterio.open(FUJI_TIF) as ds:
        ref = ds.read(1)
    assert np.max(np.abs(h - ref)) < 1e-3
    # the summit: the highest pixel lies within a pixel (76 m) of 35.3606 N 138.7274 E
    f = grid.TileFrame.for_tile(10, 906, 404, 512)
    r, c = np.unravel_index(int(np.argmax(h)), h.shape)
    lon, lat = f.lonlat(np.array([float(r)]), np.array([float(c)]))
    from geographiclib.geodesic import Geodesic

    d = Geodesic.WGS84.Inverse(float(lat[0]), float(lon[0]), 35.3606, 138.7274)["s12"]
    assert d < 76.4


@needs_fuji
def test_fuji_re_encodes_to_the_same_heights_in_every_encoding() -> None:
    h = codecs.decode(FUJI.read_bytes(), "terrain-rgb")
    for enc, fmt in [("mapbox", "png"), ("mapbox", "webp"), ("terrarium", "png"), ("terrarium", "webp"),
                     ("gray16", None), ("float32", None), ("exr", None)]:
        got = codecs.decode(codecs.encode(h, enc, fmt=fmt), enc)
        e = codecs.resolve(enc, fmt)
        assert np.max(np.abs(got.astype(np.float64) - codecs.quantize(h, e))) < 1e-3, enc
        assert np.max(np.abs(got - h)) <= e.step / 2 + 1e-3, enc


def test_terrain_rgb_formula_by_hand(tmp_path) -> None:
    px = np.zeros((256, 256, 3), np.uint8)
    px[0, 0] = (1, 134, 160)  # (65536 + 134·256 + 160)·0.1 − 10000 = 0 m
    px[0, 1] = (1, 146, 46)  # (65536 + 37376 + 46)·0.1 − 10000 = 295.8 m
    h = codecs.decode(_png(tmp_path, px), "mapbox")
    assert h[0, 0] == pytest.approx(0.0, abs=1e-4) and h[0, 1] == pytest.approx(295.8, abs=1e-3)
    ter = np.zeros((256, 256, 3), np.uint8)
    ter[..., 0], ter[..., 1], ter[..., 2] = 128, 100, 128  # 32768 + 100 + 0.5 − 32768
    assert codecs.decode(_png(tmp_path, ter), "terrarium")[5, 5] == pytest.approx(100.5)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.sampled_from(["mapbox", "terrarium", "gray16", "float32", "exr"]), st.sampled_from([256, 512]),
       st.floats(-11000, 8000), st.floats(0.0, 900.0), st.integers(0, 2**31))
def test_round_trips_are_lossless_up_to_the_step(enc, size, base, relief, seed) -> None:
    rng = np.random.default_rng(seed)
    if enc == "mapbox":
        base = max(base, -10000.0)
    h = np.clip(base + relief * rng.random((size, size)), *codecs.VALID_RANGE).astype(np.float32)
    b = codecs.encode(h, enc)
    got = codecs.decode(b, enc, size=size)
    e = codecs.resolve(enc)
    assert np.array_equal(got, codecs.quantize(h, e).astype(np.float32))
    assert codecs.encode(got, enc) == b or enc in ("float32", "exr")  # a decoded tile re-encodes to its bytes


def test_nodata_as_transparency_and_nan(tmp_path) -> None:
    h = np.full((256, 256), 100.0, np.float32)
    h[:10] = np.nan
    for enc in ("mapbox", "terrarium", "float32", "exr"):
        with pytest.raises(HeightsOutOfRange):
            codecs.encode(h, enc)
        got = codecs.decode(codecs.encode(h, enc, allow_nodata=True), enc, allow_nodata=True)
        assert np.isnan(got[:10]).all() and np.all(got[10:] == 100.0)
        with pytest.raises(HeightsOutOfRange, match="transparent|NaN"):
            codecs.decode(codecs.encode(h, enc, allow_nodata=True), enc)


def _edge_tile() -> np.ndarray:
    """A tile cut from a raster's turned edge: a ramp of 1200 … 1710 m, NaN past a diagonal, and
    a hole."""
    r, c = np.meshgrid(np.arange(256.0), np.arange(256.0), indexing="ij")
    h = 1200.0 + 1.0 * r + 1.0 * c
    h[c > 40 + 0.8 * r] = np.nan
    h[100:110, 5:15] = np.nan
    return h.astype(np.float32)


def _channels(data: bytes, tmp_path) -> int:
    p = tmp_path / "t.png"
    p.write_bytes(data)
    i = oiio.ImageInput.open(str(p))
    n = i.spec().nchannels
    i.close()
    return n


@pytest.mark.parametrize("enc,fmt", [("mapbox", "png"), ("terrarium", "png"), ("mapbox", "webp"), ("gray16", None)])
def test_client_tiles_fill_no_data_with_a_flat_apron(enc, fmt, tmp_path) -> None:
    """No walls: nothing decodes below the valid minimum (transparent Terrain-RGB reads −10 000 m),
    the tile is opaque and decodes as a complete tile, valid pixels as ever; no ribs (issue 28 D8):
    every no-data pixel is the tile's lowest height, flat."""
    h = _edge_tile()
    ok = np.isfinite(h)
    b = codecs.encode_for_clients(h, enc, fmt=fmt)
    got = codecs.decode(b, enc)  # strict: no transparent pixel, no NaN
    e = codecs.resolve(enc, fmt)
    lo, hi = float(h[ok].min()), float(h[ok].max())
    assert got.min() >= lo - e.step and got.max() <= hi + e.step
    assert np.max(np.abs(got[ok] - codecs.quantize(h, e)[ok])) < 1e-3
    apron = got[~ok]
    assert np.ptp(apron) == 0 and abs(apron[0] - lo) <= e.step  # one height: nothing dragged outwards
    if fmt == "png":
        assert _channels(b, tmp_path) == (1 if enc == "gray16" else 3)
    if enc == "gray16":
        assert codecs.encode(got, "gray16") == b  # our gray16 tiles round-trip: no code is reserved


def test_fill_nodata() -> None:
    h = np.array([[np.nan, 1.0, np.nan, np.nan], [np.nan, np.nan, np.nan, 4.0]])
    assert np.array_equal(codecs.fill_nodata(h), [[1.0, 1.0, 1.0, 4.0], [1.0, 1.0, 4.0, 4.0]])
    assert np.isnan(codecs.fill_nodata(np.full((3, 3), np.nan))).all()
    full = np.arange(9.0).reshape(3, 3)
    assert np.array_equal(codecs.fill_nodata(full), full)


def test_float_client_tiles_keep_nan_and_empty_tiles_are_refused() -> None:
    h = _edge_tile()
    for enc in ("float32", "exr"):
        got = codecs.decode(codecs.encode_for_clients(h, enc), enc, allow_nodata=True)
        assert np.array_equal(np.isnan(got), np.isnan(h))
    for enc in ("mapbox", "terrarium", "gray16", "float32"):
        with pytest.raises(HeightsOutOfRange, match="every pixel"):
            codecs.encode_for_clients(np.full((256, 256), np.nan), enc)
    with pytest.raises(HeightsOutOfRange, match="infinite"):
        codecs.encode_for_clients(np.where(np.isnan(h), np.inf, h), "mapbox")


@pytest.mark.parametrize("value", [np.nan, np.inf, -12500.0, 9100.0])
def test_nan_and_absurd_heights_are_refused(value) -> None:
    h = np.zeros((256, 256), np.float32)
    h[3, 4] = value
    for enc in ("float32", "exr", "mapbox"):
        with pytest.raises(HeightsOutOfRange):
            codecs.encode(h, enc)
    if np.isfinite(value):
        ok = np.zeros((256, 256), np.float32)
        raw = codecs.encode(ok, "float32")
        # a float tile written by someone else with the bad value
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            from pathlib import Path

            data = _png(Path(d), h[..., None], "float", "t.tif")
        with pytest.raises(HeightsOutOfRange, match="outside"):
            codecs.decode(data, "float32")
        assert codecs.decode(raw, "float32").max() == 0.0


def test_terrain_rgb_beyond_the_valid_range_is_refused(tmp_path) -> None:
    px = np.full((256, 256, 3), 255, np.uint8)  # 1 667 721.5 m
    with pytest.raises(HeightsOutOfRange, match="outside"):
        codecs.decode(_png(tmp_path, px), "mapbox")
    with pytest.raises(HeightsOutOfRange, match="-10000 m"):
        codecs.encode(np.full((256, 256), -10500.0), "mapbox")


@needs_fuji
@pytest.mark.parametrize("cut", [100, 5000, 300000, -30])
def test_truncated_and_corrupt_bytes(cut) -> None:
    data = FUJI.read_bytes()
    data = data[:cut]
    with pytest.raises(CorruptTile):
        codecs.decode(data, "mapbox")


def test_garbage_and_wrong_types() -> None:
    with pytest.raises(CorruptTile, match="not a PNG"):
        codecs.decode(b"hello world" * 10, "mapbox")
    with pytest.raises(CorruptTile):
        codecs.decode(b"\x89PNG\r\n\x1a\n" + b"\0" * 100, "mapbox")
    with pytest.raises(CorruptTile, match="bytes"):
        codecs.decode("not bytes", "mapbox")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unknown DEM encoding"):
        codecs.decode(b"x", "jpeg-rgb")
    with pytest.raises(ValueError, match="lossless"):
        codecs.encode(np.zeros((256, 256)), "mapbox", fmt="jpg")


def test_wrong_sizes(tmp_path) -> None:
    with pytest.raises(WrongTileShape, match="300 x 300"):
        codecs.decode(_png(tmp_path, np.zeros((300, 300, 3), np.uint8)), "mapbox")
    with pytest.raises(WrongTileShape, match="square"):
        codecs.decode(_png(tmp_path, np.zeros((256, 512, 3), np.uint8)), "mapbox")
    with pytest.raises(WrongTileShape, match="512-pixel tiles were expected"):
        codecs.decode(_png(tmp_path, np.zeros((256, 256, 3), np.uint8)), "mapbox", size=512)
    with pytest.raises(WrongTileShape):
        codecs.encode(np.zeros((100, 100)), "float32")


def test_wrong_channels_and_bit_depths(tmp_path) -> None:
    with pytest.raises(WrongPixelFormat, match="8-bit RGB"):
        codecs.decode(_png(tmp_path, np.zeros((256, 256, 1), np.uint8)), "mapbox")
    with pytest.raises(WrongPixelFormat, match="8-bit RGB"):
        codecs.decode(_png(tmp_path, np.zeros((256, 256, 3), np.uint16), "uint16"), "terrarium")
    with pytest.raises(WrongPixelFormat, match="8-bit where 16-bit is needed"):
        codecs.decode(_png(tmp_path, np.zeros((256, 256, 1), np.uint8)), "gray16")
    with pytest.raises(WrongPixelFormat, match="TIFF"):
        codecs.decode(codecs.encode(np.zeros((256, 256)), "mapbox"), "float32")


def test_gray16_scale_and_offset_travel_with_the_tile() -> None:
    h = np.linspace(-400, 4000, 256 * 256, dtype=np.float32).reshape(256, 256)
    b = codecs.encode(h, "gray16", scale=0.1, offset=-500.0)
    got = codecs.decode(b, "gray16")
    assert np.max(np.abs(got - h)) <= 0.05 + 1e-3
    with pytest.raises(HeightsOutOfRange, match="do not fit"):
        codecs.encode(h + 5000, "gray16", scale=0.1, offset=-500.0)
    with pytest.raises(ValueError, match="gray16 tiles only"):
        codecs.encode(h, "mapbox", scale=0.1)


def test_half_float_exr_is_read(tmp_path) -> None:
    h = np.linspace(0, 2000, 256 * 256, dtype=np.float32).reshape(256, 256)
    data = _png(tmp_path, h.astype(np.float16)[..., None], "half", "t.exr")
    got = codecs.decode(data, "exr")
    assert np.max(np.abs(got - h)) <= 1.0  # half precision: 1 m steps at 2 km


def test_an_image_bomb_is_refused_before_decoding() -> None:
    """A 100-byte PNG that declares 30 000 x 30 000 pixels: refused from its header."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", 30_000, 30_000, 8, 2, 0, 0, 0)  # 2.7 GB if decoded
    bomb = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 1000))
            + chunk(b"IEND", b""))
    with pytest.raises((WrongTileShape, CorruptTile), match="30000 x 30000|malicious"):
        codecs.decode(bomb, "mapbox")  # OpenImageIO's own header check, or ours before any pixel is read
