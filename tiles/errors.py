"""Exceptions raised by :mod:`tiles`."""

from __future__ import annotations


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
