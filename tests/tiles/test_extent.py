"""A layer's data extent: the box of its valid heights at its finest zoom, decoding few tiles, kept per version."""

from __future__ import annotations

import numpy as np
import pytest

from terrashade.tiles import extent, grid
from terrashade.tiles.store import TileStore


def _brute(tiles, size, boxes):
    got = [(x * size + b[0], y * size + b[1], x * size + b[2], y * size + b[3])
           for x, y in tiles if (b := boxes.get((x, y))) is not None]
    if not got:
        return None
    a = np.array(got)
    return (a[:, 0].min(), a[:, 1].min(), a[:, 2].max(), a[:, 3].max())


@pytest.mark.parametrize("seed", range(20))
def test_data_box_matches_every_tile_decoded_and_decodes_few(seed) -> None:
    rng = np.random.default_rng(seed)
    size, n = 16, 12
    tiles = [(x, y) for x in range(n) for y in range(n) if rng.random() < 0.7]
    boxes = {}
    for t in tiles:
        if rng.random() < 0.2:
            boxes[t] = None  # all no-data
        else:
            c0, r0 = rng.integers(0, size, 2)
            boxes[t] = (int(c0), int(r0), int(rng.integers(c0 + 1, size + 1)), int(rng.integers(r0 + 1, size + 1)))
    calls = []

    def box_of(x, y):
        calls.append((x, y))
        return boxes[(x, y)]

    assert extent.data_pixel_box(tiles, size, box_of) == _brute(tiles, size, boxes)
    assert len(calls) == len(set(calls)) < len(tiles)  # once each, and not every tile


def test_no_valid_height_anywhere() -> None:
    assert extent.data_pixel_box([(0, 0), (1, 0)], 8, lambda x, y: None) is None
    assert extent.data_pixel_box([], 8, lambda x, y: (0, 0, 1, 1)) is None
    assert extent.valid_pixel_box(np.full((4, 4), np.nan)) is None and extent.valid_pixel_box(None) is None
    h = np.full((4, 4), np.nan)
    h[1, 2] = h[2, 3] = 1.0
    assert extent.valid_pixel_box(h) == (2, 1, 4, 3)


def test_layer_extent_is_the_valid_box_and_kept_per_version(tmp_path, monkeypatch) -> None:
    st = TileStore(tmp_path / "s.sqlite")
    st.create_layer("d", tile_size=256)
    h = np.full((256, 256), np.nan, np.float32)
    h[64:, 128:] = 100.0  # data in the lower right of the tile only
    st.put_dem("d", 12, 691, 1587, h, allow_nodata=True)
    st.put_dem("d", 11, 345, 793, np.full((256, 256), 50.0, np.float32))  # a coarser tile: its box is wider
    ext = extent.layer_extent(st, "d")
    assert ext is not None and (ext.minzoom, ext.maxzoom, ext.tiles) == (11, 12, 2)
    w, s, e, n = grid.bounds(12, 691, 1587)
    assert ext.bounds == pytest.approx((w + (e - w) / 2, s, e, float(grid.row_latitude(12, [1587 * 256 + 64])[0])),
                                       abs=2e-6)
    assert ext.cover[0] < ext.bounds[0] and ext.cover[3] > ext.bounds[3]  # the cover is the z11 tile's
    calls = []
    monkeypatch.setattr(st, "dem_heights", lambda *a: calls.append(a) or None)
    assert extent.layer_extent(st, "d") == ext and not calls  # kept: nothing decoded again
    monkeypatch.undo()
    st.put_dem("d", 12, 690, 1587, np.full((256, 256), 1.0, np.float32))  # a new version: computed again
    grown = extent.layer_extent(st, "d")
    assert grown is not None and grown.bounds[0] == pytest.approx(grid.bounds(12, 690, 1587)[0], abs=2e-6)
    st.delete_dem("d", 12, 690, 1587)  # a delete is a version too
    assert extent.layer_extent(st, "d") == ext.__class__(**{**ext.__dict__, "version": st.clock})
