"""Image files: a full disk is DiskFull naming the file, and nothing is left behind."""

from __future__ import annotations

import errno
import os
import tempfile

import numpy as np
import pytest

from tiles import images
from tiles.errors import DiskFull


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
    from tiles.raster import HeightField

    hf = HeightField(np.zeros((4, 4), np.float32), np.ones(4), np.ones(4))
    out = tmp_path / "t.npy"
    monkeypatch.setattr(np, "save", _no_space)
    with pytest.raises(DiskFull) as info, images.ImageSink(out, "transfer", hf, ["a"]) as sink:
        sink.write(np.ones((1, 4, 4), np.float32), 0, 0)
    assert info.value.path == str(out) and list(tmp_path.iterdir()) == []


def test_a_full_temporary_folder_encoding_a_tile_names_the_folder(monkeypatch) -> None:
    monkeypatch.setattr(images, "write_oiio", _no_space)
    with pytest.raises(DiskFull) as info:
        images.encode_image(np.zeros((3, 4, 4), np.uint8), "png", ["R", "G", "B"])
    assert info.value.path == f"the temporary folder {tempfile.gettempdir()}"
    assert "terrashade-img-" not in str(info.value)  # no scratch file named
