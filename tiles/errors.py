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
