"""Image files: a full disk is DiskFull naming the file, and nothing is left behind."""

from __future__ import annotations

import errno
import os
import tempfile

import numpy as np
import pytest

from terrashade.tiles import images
from terrashade.tiles.errors import DiskFull


def _no_space(*args: object, **kwargs: object) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_full_disk_writing_an_array_is_disk_full(tmp_path, monkeypatch) -> None:
    out = tmp_path / "t.npy"
    monkeypatch.setattr(np, "save", _no_space)
    with pytest.raises(DiskFull, match="disk is full") as info:
        images.write_npy(out, np.zeros((2, 2)))
    assert info.value.path == str(out) and info.value.errno == errno.ENOSPC
    assert list(tmp_path.iterdir()) == []  # no output, no temporary


def test_a_full_disk_in_a_sink_is_disk_full(tmp_path, monkeypatch) -> None:
    from terrashade.tiles.raster import HeightField

    hf = HeightField(np.zeros((4, 4), np.float32), np.ones(4), np.ones(4))
    out = tmp_path / "t.npy"
    monkeypatch.setattr(images.NpyWriter, "write", _no_space)
    with pytest.raises(DiskFull) as info, images.ImageSink(out, "transfer", hf, ["a"]) as sink:
        sink.write(np.ones((1, 4, 4), np.float32), 0, 0)
    assert info.value.path == str(out) and list(tmp_path.iterdir()) == []


def test_a_full_temporary_folder_encoding_a_tile_names_the_folder(monkeypatch) -> None:
    monkeypatch.setattr(images, "write_oiio", _no_space)
    with pytest.raises(DiskFull) as info:
        images.encode_image(np.zeros((3, 4, 4), np.uint8), "png", ["R", "G", "B"])
    assert info.value.path == f"the temporary folder {tempfile.gettempdir()}"
    assert "terrashade-img-" not in str(info.value)  # no scratch file named


@pytest.mark.parametrize("ext", [".png", ".exr", ".npy", ".tif"])
def test_sinks_stream_windows_in_any_order_to_the_whole_picture(tmp_path, ext) -> None:
    """Issue 24 D6: PNG and EXR go out in scanline order as rows complete, .npy at each window's place;
    windows arriving out of order give the picture written whole, and only incomplete rows are held."""
    import OpenImageIO as oiio

    from terrashade.tiles.raster import HeightField

    rows, cols = 37, 50
    rng = np.random.default_rng(5)
    rgb = rng.uniform(0, 0.3, (3, rows, cols)).astype(np.float32)
    rgb[:, 3, 4] = np.nan
    hf = HeightField(np.zeros((rows, cols), np.float32), np.ones(rows), np.ones(rows))
    wins = [(r0, c0) for r0 in range(0, rows, 16) for c0 in range(0, cols, 20)]
    out = tmp_path / f"a{ext}"
    sink = images.ImageSink(out, "shaded", hf, ["r", "g", "b"])
    with sink:
        for r0, c0 in reversed(wins):
            sink.write(rgb[:, r0 : r0 + 16, c0 : c0 + 20], r0, c0)
            if ext in (".png", ".exr"):
                assert isinstance(sink._writer, images.ScanlineWriter)
                assert len(sink._writer._pending) <= rows  # rows go out as they complete
        if ext in (".png", ".exr"):
            assert not sink._writer._pending  # type: ignore[union-attr]
    assert [p.name for p in tmp_path.iterdir()] == [out.name]
    if ext == ".npy":
        got = np.load(out)
        assert np.array_equal(got, rgb, equal_nan=True)
        return
    if ext == ".tif":
        import rasterio

        with rasterio.open(out) as ds:
            got = ds.read()
    else:
        inp = oiio.ImageInput.open(str(out))
        got = np.moveaxis(inp.read_image("uint8" if ext == ".png" else "float"), -1, 0)
        inp.close()
    if ext == ".exr":
        alpha = np.all(np.isfinite(rgb), axis=0)
        assert np.allclose(got[:3], np.nan_to_num(rgb) * alpha, atol=1e-3) and np.array_equal(got[3], alpha)
    else:
        want = images.to_8bit(rgb)
        assert np.array_equal(got, want)


def test_a_scanline_image_with_a_missing_window_is_refused_and_leaves_nothing(tmp_path) -> None:
    out = tmp_path / "a.png"
    with pytest.raises(images.ImageError, match="never written"), \
            images.ScanlineWriter(out, 8, 8, ["R", "G", "B", "A"], np.uint8) as w:
        w.write(np.zeros((4, 4, 8), np.uint8), 0, 0)
    assert list(tmp_path.iterdir()) == []


def test_an_encoded_tile_is_the_same_bytes_whenever_made() -> None:
    """OpenEXR and TIFF carried the time of writing: one tile encoded a second apart was two byte
    strings under one ETag (a cached tile unequal to a fresh one)."""
    import time as _time

    import numpy as np

    from terrashade.tiles.images import encode_image

    px = np.random.default_rng(1).random((3, 8, 8)).astype(np.float32)
    for fmt, kw in (("exr", {"half": True}), ("tif", {})):
        a = encode_image(px, fmt, ["R", "G", "B"], **kw)[1]
        _time.sleep(1.05)
        assert encode_image(px, fmt, ["R", "G", "B"], **kw)[1] == a, fmt
