"""Exceptions raised by :mod:`tiles`."""

from __future__ import annotations

import contextlib
import errno
import sqlite3
from collections.abc import Iterator


class TileError(Exception):
    """Root of every error raised by :mod:`tiles`."""


class UnreadableDEM(TileError):
    """The file is missing, not a raster, or its data cannot be decoded."""

    def __init__(self, path: object, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"cannot read DEM {self.path}: {reason}")


class UnsupportedDEM(TileError):
    """A readable raster that cannot serve as a DEM (no georeference, all nodata, empty, ...)."""


class IngestTooLarge(UnsupportedDEM):
    """An ingest past its budget (tiles or declared pixels), refused before the work starts."""


class TileOutOfGrid(TileError, ValueError):
    """A z/x/y (or tile size) outside the WebMercatorQuad grid."""


class BadTileData(TileError, ValueError):
    """DEM tile bytes or heights that cannot be accepted; ``problem`` names the check that failed."""

    problem = "bad tile data"

    def __init__(self, message: str) -> None:
        super().__init__(f"{self.problem}: {message}")


class CorruptTile(BadTileData):
    """Bytes that do not decode as an image of the declared container (truncated, garbage)."""

    problem = "corrupt tile image"


class WrongTileShape(BadTileData):
    """An image that is not a square 256- or 512-pixel tile (or not the size asked for)."""

    problem = "wrong tile size"


class WrongPixelFormat(BadTileData):
    """Wrong channel count or bit depth for the encoding (8-bit where 16-bit is needed, ...)."""

    problem = "wrong pixel format"


class HeightsOutOfRange(BadTileData):
    """NaN, infinite, transparent or absurd heights (outside −12 000 m … 9 000 m)."""

    problem = "invalid heights"


class TileNotFound(TileError, LookupError):
    """A tile (or layer, or version) that the store does not hold."""


class StoreError(TileError):
    """The tile store cannot be opened or written (not a store, newer schema, locked, ...)."""


class StoreBusy(StoreError):
    """The tile store cannot be read or written now: another connection holds its lock past the
    busy timeout, or the file (or its folder) is read-only. Retrying later may succeed."""


class DiskFull(TileError, OSError):
    """No space is left on the device for a write (``ENOSPC``, SQLite's "database or disk is full").

    ``path`` names the file being written (a tile store, an archive, an image, a journal). An
    :class:`OSError` with ``errno == ENOSPC`` too, so handlers of full disks that predate it still
    catch it.
    """

    def __init__(self, path: object, detail: str = "") -> None:
        self.path = str(path)
        self.detail = detail
        message = f"{self.path}: the disk is full" + (f" ({detail})" if detail else "")
        super().__init__(errno.ENOSPC, message, self.path)

    def __str__(self) -> str:
        return str(self.strerror)

    def __reduce__(self) -> tuple[type[DiskFull], tuple[str, str]]:
        return (type(self), (self.path, self.detail))


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` says the disk is full: :class:`DiskFull`, an :class:`OSError` with
    ``errno == ENOSPC``, or SQLite's ``SQLITE_FULL`` ("database or disk is full")."""
    if isinstance(exc, DiskFull):
        return True
    if isinstance(exc, sqlite3.Error):
        code = getattr(exc, "sqlite_errorcode", None)
        if isinstance(code, int):
            return code & 0xFF == sqlite3.SQLITE_FULL
        return "database or disk is full" in str(exc)
    return isinstance(exc, OSError) and exc.errno == errno.ENOSPC


@contextlib.contextmanager
def disk_full_as_error(path: object) -> Iterator[None]:
    """Raise :class:`DiskFull` naming ``path`` for a full disk met in the block (other errors pass)."""
    try:
        yield
    except (OSError, sqlite3.Error) as exc:
        if isinstance(exc, DiskFull) or not is_disk_full(exc):
            raise
        raise DiskFull(path, str(exc)) from exc


class BadParameter(TileError, ValueError):
    """A parameter outside what :mod:`tiles` accepts (a zoom range, an encoding name, a radius, ...)."""
