"""terrashade files and tiles: DEM rasters in and out, tile math, DEM tile codecs, halos, the tile
store, raster ingest and tile outputs.

Imports neither :mod:`compute` nor :mod:`service`.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def demo_dem() -> Path:
    """Path of the bundled demo DEM (Sierra Nevada, 1100 × 1100 at 30 m; see tiles/data/README.md)."""
    return Path(str(resources.files("terrashade.tiles") / "data" / "sierra_30m.tif"))
