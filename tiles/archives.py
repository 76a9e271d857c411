"""Tile outputs: PMTiles v3 archives, MBTiles 1.3 databases and plain ``{z}/{x}/{y}.{ext}`` trees.

All three take tiles in any order through one writer (``write(z, x, y, data)``) and appear only
when complete: PMTiles and MBTiles are built in a temporary file beside the target and renamed
into place on a clean close (an exception leaves the old file, or nothing); a directory tree
writes each tile atomically (temporary name, then rename) and its ``tilejson.json`` last, so a
tree can be resumed (``exists``) after an interruption. MBTiles rows are TMS (``tile_row =
2^z − 1 − y``); PMTiles tiles are sorted by tile id (Hilbert order) before writing, so the
archive is clustered. Metadata follows TileJSON 3.0 (``bounds``, ``center``, ``minzoom``,
``maxzoom``, ``attribution``) plus ``encoding`` for DEM tiles (``mapbox``/``terrarium``, what
MapLibre's ``raster-dem`` source reads) and ``tileSize``.

A write that meets a full disk raises :class:`tiles.errors.DiskFull` naming the output.
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
import tempfile
from pathlib import Path
from typing import Any

from terrashade.tiles import grid
from terrashade.tiles.errors import TileError, disk_full_as_error

KINDS = ("pmtiles", "mbtiles", "dir")
GENERATOR = "terrashade"
"""The ``generator`` metadata of every output, by which a rerun knows an output is its own."""
FORMATS = ("png", "webp", "jpg", "tif", "exr", "npy")


class ArchiveError(TileError):
    """An output that cannot be written or read."""


def kind_of(path: str | Path) -> str:
    """``pmtiles``, ``mbtiles`` or ``dir`` from a path's suffix."""
    suffix = Path(path).suffix.lower()
    return {".pmtiles": "pmtiles", ".mbtiles": "mbtiles"}.get(suffix, "dir")


class _Base:
    def __init__(self, path: Path, fmt: str, metadata: dict) -> None:
        if fmt not in FORMATS:
            raise ArchiveError(f"tile format must be one of {', '.join(FORMATS)}, got {fmt!r}")
        self.path, self.fmt, self.metadata = path, fmt, dict(metadata)
        self.count = 0
        self.zooms: set[int] = set()
        self.boxes: list[tuple[float, float, float, float]] = []
        if not path.parent.exists():
            raise ArchiveError(f"the folder of {path} does not exist")

    def _note(self, z: int, x: int, y: int, data: bytes) -> None:
        grid.check_tile(z, x, y)
        if not isinstance(data, bytes | bytearray) or not data:
            raise ArchiveError(f"tile {z}/{x}/{y}: tile data must be non-empty bytes")
        self.count += 1
        self.zooms.add(z)
        self.boxes.append(grid.bounds(z, x, y))

    def tilejson(self) -> dict:
        """TileJSON-style metadata of what was written."""
        md: dict[str, Any] = {"tilejson": "3.0.0", "format": self.fmt, "generator": GENERATOR, **self.metadata}
        if self.boxes:
            box = [f(b[i] for b in self.boxes) for i, f in enumerate((min, min, max, max))]
            md["tile_bounds"] = box  # beside the data's, on the pixels (GDAL takes an MBTiles' bounds as its extent)
            md["bounds"] = grid.on_pixels(md.get("bounds", box), max(self.zooms), md.get("tileSize", 256), tuple(box))
            w, s, e, n = md["bounds"]
            md["minzoom"], md["maxzoom"] = min(self.zooms), max(self.zooms)
            md.setdefault("center", [(w + e) / 2, (s + n) / 2, min(self.zooms)])
        return md

    def write(self, z: int, x: int, y: int, data: bytes) -> None:  # pragma: no cover - overridden
        """Add a tile."""
        raise NotImplementedError

    def __enter__(self) -> _Base:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> None:  # pragma: no cover - overridden
        """Finish the output."""

    def abort(self) -> None:  # pragma: no cover - overridden
        """Drop what was written."""


def _temp_beside(path: Path, suffix: str) -> Path:
    """A temporary file next to ``path`` with the permissions a plain ``open`` would give."""
    from terrashade.tiles.raster import _umask

    with disk_full_as_error(path):
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    finally:
        os.close(fd)
    return Path(tmp)


class PMTilesWriter(_Base):
    """A PMTiles v3 archive (the ``pmtiles`` package); tiles spooled to disk, sorted on close."""

    def __init__(self, path: Path, fmt: str, metadata: dict) -> None:
        super().__init__(path, fmt, metadata)
        with disk_full_as_error(path):
            self._spool = tempfile.TemporaryFile(dir=path.parent)
        self._index: list[tuple[int, int, int]] = []  # (tileid, offset, length)
        self._offset = 0

    def write(self, z: int, x: int, y: int, data: bytes) -> None:
        """Add a tile."""
        from pmtiles.tile import zxy_to_tileid

        self._note(z, x, y, data)
        with disk_full_as_error(self.path):
            self._spool.write(data)
        self._index.append((zxy_to_tileid(z, x, y), self._offset, len(data)))
        self._offset += len(data)

    def close(self) -> None:
        """Sort, write the archive beside the target, rename it into place."""
        from pmtiles.tile import Compression, TileType
        from pmtiles.writer import Writer

        if not self.count:
            self.abort()
            raise ArchiveError(f"{self.path}: no tiles to write")
        md = self.tilejson()
        w, s, e, n = md["bounds"]
        tile_type = {"png": TileType.PNG, "webp": TileType.WEBP, "jpg": TileType.JPEG}.get(self.fmt, TileType.UNKNOWN)
        header = {
            "tile_type": tile_type, "tile_compression": Compression.NONE,
            "min_lon_e7": int(w * 1e7), "min_lat_e7": int(s * 1e7), "max_lon_e7": int(e * 1e7),
            "max_lat_e7": int(n * 1e7), "center_zoom": int(md["center"][2]),
            "center_lon_e7": int(md["center"][0] * 1e7), "center_lat_e7": int(md["center"][1] * 1e7),
        }
        tmp = _temp_beside(self.path, ".pmtiles")
        try:
            with disk_full_as_error(self.path), open(tmp, "wb") as f:
                wr = Writer(f)
                seen: set[int] = set()
                for tileid, off, length in sorted(self._index, key=lambda t: t[0]):
                    if tileid in seen:
                        raise ArchiveError(f"{self.path}: a tile was written twice (tile id {tileid})")
                    seen.add(tileid)
                    self._spool.seek(off)
                    wr.write_tile(tileid, self._spool.read(length))
                wr.finalize(header, md)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        finally:
            self._spool.close()
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)

    def abort(self) -> None:
        """Drop the spool."""
        self._spool.close()


class MBTilesWriter(_Base):
    """An MBTiles 1.3 SQLite database (TMS rows), built beside the target and renamed in."""

    def __init__(self, path: Path, fmt: str, metadata: dict) -> None:
        super().__init__(path, fmt, metadata)
        self._tmp = _temp_beside(path, ".mbtiles")
        self._con = sqlite3.connect(self._tmp)
        try:
            with disk_full_as_error(path):
                self._con.executescript(
                    "CREATE TABLE metadata (name TEXT, value TEXT);"
                    "CREATE TABLE tiles (zoom_level INTEGER, tile_column INTEGER, tile_row INTEGER, tile_data BLOB);"
                    "CREATE UNIQUE INDEX tile_index ON tiles (zoom_level, tile_column, tile_row);"
                    "CREATE UNIQUE INDEX name ON metadata (name);")
        except BaseException:
            self.abort()
            raise

    def write(self, z: int, x: int, y: int, data: bytes) -> None:
        """Add a tile."""
        self._note(z, x, y, data)
        try:
            with disk_full_as_error(self.path):
                self._con.execute("INSERT INTO tiles VALUES (?, ?, ?, ?)", (z, x, (1 << z) - 1 - y, bytes(data)))
        except sqlite3.IntegrityError as exc:
            raise ArchiveError(f"{self.path}: tile {z}/{x}/{y} written twice") from exc

    def close(self) -> None:
        """Write the metadata, commit and rename into place."""
        if not self.count:
            self.abort()
            raise ArchiveError(f"{self.path}: no tiles to write")
        md = self.tilejson()
        rows = {"name": md.get("name", self.path.stem), "format": self.fmt, "type": md.get("type", "baselayer"),
                "version": str(md.get("version", "1")), "bounds": ",".join(f"{v:.8f}" for v in md["bounds"]),
                "tile_bounds": ",".join(f"{v:.8f}" for v in md["tile_bounds"]),
                "center": ",".join(f"{v:.8f}" for v in md["center"][:2]) + f",{int(md['center'][2])}",
                "minzoom": str(md["minzoom"]), "maxzoom": str(md["maxzoom"])}
        for k, v in md.items():
            if k not in rows and k not in ("tilejson", "center", "bounds"):
                rows[k] = v if isinstance(v, str) else json.dumps(v)
        with disk_full_as_error(self.path):
            self._con.executemany("INSERT INTO metadata VALUES (?, ?)", sorted(rows.items()))
            self._con.commit()
        self._con.close()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Drop the temporary database."""
        self._con.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self._tmp)


class DirWriter(_Base):
    """A ``{z}/{x}/{y}.{fmt}`` tree (XYZ rows) with ``tilejson.json``; each tile written atomically."""

    def __init__(self, path: Path, fmt: str, metadata: dict) -> None:
        super().__init__(path, fmt, metadata)
        if path.exists() and not path.is_dir():
            raise ArchiveError(f"{path} exists and is not a folder")

    def tile_path(self, z: int, x: int, y: int) -> Path:
        """Where a tile goes."""
        return self.path / str(z) / str(x) / f"{y}.{self.fmt}"

    def exists(self, z: int, x: int, y: int) -> bool:
        """Whether a tile is already there (for resuming)."""
        return self.tile_path(z, x, y).is_file()

    def write(self, z: int, x: int, y: int, data: bytes) -> None:
        """Write a tile (replacing one already there)."""
        self._note(z, x, y, data)
        p = self.tile_path(z, x, y)
        with disk_full_as_error(p):
            p.parent.mkdir(parents=True, exist_ok=True)
        _write_atomically(p, bytes(data))

    def close(self) -> None:
        """Write ``tilejson.json`` (tiles template relative to the tree)."""
        self.path.mkdir(parents=True, exist_ok=True)
        md = self.tilejson() if self.count else {"tilejson": "3.0.0", "format": self.fmt, "generator": GENERATOR,
                                                 **self.metadata}
        md.setdefault("tiles", [f"{{z}}/{{x}}/{{y}}.{self.fmt}"])
        _write_atomically(self.path / "tilejson.json", json.dumps(md, indent=1).encode())

    def abort(self) -> None:
        """Tiles already written stay (each is complete); no tilejson is written."""


def _write_atomically(path: Path, data: bytes) -> None:
    """Write ``path`` through a temporary file beside it (removed when the write fails)."""
    tmp = _temp_beside(path, ".part")
    try:
        with disk_full_as_error(path):
            tmp.write_bytes(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def open_writer(path: str | Path, fmt: str, metadata: dict | None = None, kind: str | None = None) -> _Base:
    """A writer for ``path`` (kind from its suffix unless given): use as a context manager."""
    p = Path(path)
    k = kind or kind_of(p)
    cls = {"pmtiles": PMTilesWriter, "mbtiles": MBTilesWriter, "dir": DirWriter}.get(k)
    if cls is None:
        raise ArchiveError(f"output kind must be one of {', '.join(KINDS)}, got {k!r}")
    return cls(p, fmt, metadata or {})


def read_tile(path: str | Path, z: int, x: int, y: int) -> bytes | None:
    """A tile of a PMTiles, MBTiles or directory output (None when absent)."""
    p = Path(path)
    k = kind_of(p)
    if k == "pmtiles":
        from pmtiles.reader import MmapSource, Reader

        with open(p, "rb") as f:
            return Reader(MmapSource(f)).get(z, x, y)
    if k == "mbtiles":
        con = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
        try:
            row = con.execute("SELECT tile_data FROM tiles WHERE zoom_level = ? AND tile_column = ? AND tile_row = ?",
                              (z, x, (1 << z) - 1 - y)).fetchone()
        finally:
            con.close()
        return None if row is None else bytes(row[0])
    files = list((p / str(z) / str(x)).glob(f"{y}.*"))
    return files[0].read_bytes() if files else None


def read_metadata(path: str | Path) -> dict:
    """The metadata of an output (PMTiles JSON metadata, MBTiles metadata table, tilejson.json)."""
    p = Path(path)
    k = kind_of(p)
    if k == "pmtiles":
        from pmtiles.reader import MmapSource, Reader

        with open(p, "rb") as f:
            return dict(Reader(MmapSource(f)).metadata())
    if k == "mbtiles":
        con = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
        try:
            return dict(con.execute("SELECT name, value FROM metadata").fetchall())
        finally:
            con.close()
    return json.loads((p / "tilejson.json").read_text())


def is_ours(path: str | Path) -> bool:
    """Whether an existing output was written by terrashade (an empty folder counts as ours)."""
    p = Path(path)
    if kind_of(p) == "dir":
        if not p.is_dir():
            return False
        if not any(p.iterdir()):
            return True
    try:
        return read_metadata(p).get("generator") == GENERATOR
    except Exception:  # noqa: BLE001 - anything unreadable is not ours
        return False


class Journal:
    """The tiles of a batch staged beside its output (SQLite, WAL): what is done survives an
    interruption, and the output is built from it once, at the end.

    ``signature`` names the job (source, parameters, zooms); a resumed journal must match it.
    Tiles are inserted, never replaced, so no tile can be written twice. A full disk raises
    :class:`tiles.errors.DiskFull` naming the journal; what was journalled before stays.
    """

    def __init__(self, output: str | Path, signature: str, *, resume: bool) -> None:
        out = Path(output)
        self.path = out.with_name(out.name + ".journal")
        if self.path.exists() and not resume:
            self._remove()
        self._con = sqlite3.connect(self.path, isolation_level=None)
        try:
            with disk_full_as_error(self.path):
                self._con.execute("PRAGMA journal_mode=WAL")
                self._con.execute("PRAGMA synchronous=NORMAL")
                self._con.executescript(
                    "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);"
                    "CREATE TABLE IF NOT EXISTS tiles (z INTEGER, x INTEGER, y INTEGER, data BLOB, "
                    "PRIMARY KEY (z, x, y));"
                    "CREATE TABLE IF NOT EXISTS empty (z INTEGER, x INTEGER, y INTEGER, PRIMARY KEY (z, x, y));")
                row = self._con.execute("SELECT value FROM meta WHERE key = 'signature'").fetchone()
                if row is None:
                    self._con.execute("INSERT INTO meta VALUES ('signature', ?)", (signature,))
        except BaseException:
            self._con.close()
            raise
        if row is not None and row[0] != signature:
            self._con.close()
            raise ArchiveError(f"{self.path} belongs to a different job (other source, parameters or zooms); "
                               "run without <resume> to start over")
        self.empty: set[tuple[int, int, int]] = {(int(z), int(x), int(y)) for z, x, y in
                                                  self._con.execute("SELECT z, x, y FROM empty")}

    def _remove(self) -> None:
        for suffix in ("", "-wal", "-shm"):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(f"{self.path}{suffix}")

    def done(self) -> set[tuple[int, int, int]]:
        """Tiles already journalled."""
        return {(int(z), int(x), int(y)) for z, x, y in self._con.execute("SELECT z, x, y FROM tiles")}

    def count(self) -> int:
        """How many tiles hold data."""
        return int(self._con.execute("SELECT COUNT(*) FROM tiles").fetchone()[0])

    def record(self, tiles: list[tuple[int, int, int, bytes]], empty: list[tuple[int, int, int]]) -> None:
        """Journal a task's tiles (and the ones without data) in one transaction: all, or none."""
        with disk_full_as_error(self.path):
            self._con.execute("BEGIN IMMEDIATE")
            try:
                self._con.executemany("INSERT INTO tiles VALUES (?, ?, ?, ?)", tiles)
                self._con.executemany("INSERT OR IGNORE INTO empty VALUES (?, ?, ?)", empty)
                self._con.execute("COMMIT")
            except BaseException:
                with contextlib.suppress(sqlite3.Error):  # SQLite may have rolled back already (a full disk)
                    self._con.rollback()
                raise
        self.empty.update(empty)


    def finish(self, writer: _Base) -> int:
        """Write every journalled tile to ``writer`` (closed here), then drop the journal."""
        n = 0
        with writer:
            for z, x, y, data in self._con.execute("SELECT z, x, y, data FROM tiles ORDER BY z, y, x"):
                writer.write(z, x, y, bytes(data))
                n += 1
        self.close()
        self._remove()
        return n

    def close(self) -> None:
        """Close the journal (it stays on disk for --resume)."""
        self._con.close()
