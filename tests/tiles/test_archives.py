"""PMTiles, MBTiles and z/x/y outputs."""

from __future__ import annotations

import errno
import os
import sqlite3
from pathlib import Path

import pytest

from terrashade.tiles import archives
from terrashade.tiles.errors import DiskFull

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


def _no_space(*args: object, **kwargs: object) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _limit_pages(con: sqlite3.Connection, extra: int) -> None:
    """Let SQLite grow the file by ``extra`` pages at most: past them it answers SQLITE_FULL, as on a full disk."""
    (pages,) = con.execute("PRAGMA page_count").fetchone()
    con.execute(f"PRAGMA max_page_count = {pages + extra}").fetchone()


@pytest.mark.parametrize("name", ["out.pmtiles", "out.mbtiles", "tree"])
def test_a_full_disk_is_disk_full_naming_the_output_and_leaves_nothing(tmp_path, monkeypatch, name) -> None:
    p = tmp_path / name
    with pytest.raises(DiskFull, match="disk is full") as info:
        with archives.open_writer(p, "png", {}) as w:
            if name.endswith(".pmtiles"):
                monkeypatch.setattr(os, "fsync", _no_space)  # the archive is written on close
            elif name.endswith(".mbtiles"):
                _limit_pages(w._con, 1)
            else:
                monkeypatch.setattr(Path, "write_bytes", _no_space)
            w.write(3, 1, 2, b"x" * 100_000)
    err = info.value
    want = p / "3" / "1" / "2.png" if name == "tree" else p
    assert err.path == str(want) and err.errno == errno.ENOSPC and isinstance(err, OSError)
    assert [q.name for q in tmp_path.rglob("*") if q.is_file()] == []  # no output, no temporaries


def test_other_os_errors_are_not_disk_full(tmp_path, monkeypatch) -> None:
    def denied(*args: object, **kwargs: object) -> None:
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(Path, "write_bytes", denied)
    w = archives.open_writer(tmp_path / "tree", "png", {})
    with pytest.raises(PermissionError) as info:
        w.write(3, 1, 2, b"x")
    assert not isinstance(info.value, DiskFull)


def test_a_full_disk_stops_the_journal_with_what_was_done_kept(tmp_path) -> None:
    j = archives.Journal(tmp_path / "o.pmtiles", "sig", resume=False)
    j.record([(3, 1, 2, b"a")], [(3, 1, 3)])
    j.record([(3, 2, 2, b"b")], [])
    _limit_pages(j._con, 0)
    with pytest.raises(DiskFull, match="disk is full") as info:
        j.record([(3, 3, 2, b"c" * 100_000)], [(3, 3, 3)])
    assert info.value.path == str(j.path)
    assert j.done() == {(3, 1, 2), (3, 2, 2)} and j.empty == {(3, 1, 3)} and j.count() == 2
    j.close()
    again = archives.Journal(tmp_path / "o.pmtiles", "sig", resume=True)
    assert again.done() == {(3, 1, 2), (3, 2, 2)} and again.empty == {(3, 1, 3)}
    again.close()
