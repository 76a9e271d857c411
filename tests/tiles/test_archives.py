"""PMTiles, MBTiles and z/x/y outputs."""

from __future__ import annotations

import sqlite3

import pytest

from tiles import archives

TILES = {(3, 1, 2): b"a" * 10, (3, 2, 2): b"bb", (4, 5, 5): b"a" * 10, (2, 0, 1): b"cc"}


@pytest.mark.parametrize("name", ["out.pmtiles", "out.mbtiles", "tree"])
def test_round_trip_in_any_order(tmp_path, name) -> None:
    p = tmp_path / name
    with archives.open_writer(p, "png", {"name": "t", "encoding": "mapbox", "tileSize": 256}) as w:
        for (z, x, y), d in sorted(TILES.items(), reverse=True):
            w.write(z, x, y, d)
    for (z, x, y), d in TILES.items():
        assert archives.read_tile(p, z, x, y) == d
    assert archives.read_tile(p, 3, 0, 0) is None
    md = archives.read_metadata(p)
    assert md["format"] == "png" and md["encoding"] == "mapbox"
    assert int(md["minzoom"]) == 2 and int(md["maxzoom"]) == 4
    assert not [q for q in tmp_path.rglob("*") if q.name.startswith(".")]  # no temporaries left


def test_mbtiles_rows_are_tms(tmp_path) -> None:
    p = tmp_path / "o.mbtiles"
    with archives.open_writer(p, "png", {}) as w:
        w.write(3, 1, 2, b"x")
    con = sqlite3.connect(p)
    assert con.execute("SELECT zoom_level, tile_column, tile_row FROM tiles").fetchall() == [(3, 1, 5)]
    md = dict(con.execute("SELECT name, value FROM metadata"))
    assert md["bounds"].count(",") == 3 and md["center"].endswith(",3")


def test_pmtiles_header_is_clustered(tmp_path) -> None:
    from pmtiles.reader import MmapSource, Reader

    p = tmp_path / "o.pmtiles"
    with archives.open_writer(p, "webp", {}) as w:
        for (z, x, y), d in TILES.items():
            w.write(z, x, y, d)
    with open(p, "rb") as f:
        h = Reader(MmapSource(f)).header()
    assert h["clustered"] and h["min_zoom"] == 2 and h["max_zoom"] == 4
    assert h["addressed_tiles_count"] == 4 and h["tile_contents_count"] == 3  # identical payloads shared


@pytest.mark.parametrize("name", ["out.pmtiles", "out.mbtiles"])
def test_a_failed_run_leaves_no_archive(tmp_path, name) -> None:
    p = tmp_path / name
    with pytest.raises(RuntimeError):
        with archives.open_writer(p, "png", {}) as w:
            w.write(3, 1, 2, b"x")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_bad_writes(tmp_path) -> None:
    with pytest.raises(archives.ArchiveError, match="format"):
        archives.open_writer(tmp_path / "a.pmtiles", "gif", {})
    with pytest.raises(archives.ArchiveError, match="folder"):
        archives.open_writer(tmp_path / "no" / "a.mbtiles", "png", {})
    with archives.open_writer(tmp_path / "b.mbtiles", "png", {}) as w:
        w.write(1, 0, 0, b"x")
        with pytest.raises(archives.ArchiveError, match="twice"):
            w.write(1, 0, 0, b"y")
        with pytest.raises(Exception, match="outside"):
            w.write(1, 2, 0, b"y")
    with pytest.raises(archives.ArchiveError, match="no tiles"):
        with archives.open_writer(tmp_path / "c.pmtiles", "png", {}):
            pass


def test_directory_tree_is_resumable(tmp_path) -> None:
    p = tmp_path / "tree"
    w = archives.open_writer(p, "png", {})
    w.write(3, 1, 2, b"x")
    w.abort()  # interrupted: the tile written stays, complete; no tilejson yet
    assert (p / "3" / "1" / "2.png").read_bytes() == b"x" and not (p / "tilejson.json").exists()
    with archives.open_writer(p, "png", {}) as w2:
        assert w2.exists(3, 1, 2) and not w2.exists(3, 1, 3)
        w2.write(3, 1, 3, b"y")
    assert archives.read_metadata(p)["tiles"] == ["{z}/{x}/{y}.png"]
