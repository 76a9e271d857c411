"""Terrain products of a height field: svf, ao, horizons and SH visibility, optionally with blockers.

The route is :func:`compute.pipeline.routes.terrain_products`; the two functions here run it on the numpy
references (:func:`shade_terrain_reference`) or on an OpenCL device (:func:`shade_terrain_opencl`,
slopes kept on the device between the stages). :class:`~compute.pipeline.params.TerrainParams` and the product
names are re-exported from :mod:`compute.pipeline.params`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.geometry import Grid
from terrashade.compute.pipeline import routes as pipeline
from terrashade.compute.pipeline.params import (
    BLOCKER_PRODUCTS,
    HORIZON_MODES,
    MARCHES,
    PRODUCTS,
    VIS_DOMAINS,
    TerrainParams,
    resolve_mode,
)
from terrashade.compute.pipeline.routes import COMPOSE_MODES, blocker_ao, compose_blockers
from terrashade.compute.runtime.stages import NumpyStages, OpenCLStages, Progress
from terrashade.compute.sh.basis import band_of

if TYPE_CHECKING:
    from terrashade.compute.runtime.opencl import CLRuntime

__all__ = [
    "BLOCKER_PRODUCTS",
    "COMPOSE_MODES",
    "HORIZON_MODES",
    "MARCHES",
    "PRODUCTS",
    "VIS_DOMAINS",
    "TerrainParams",
    "band_names",
    "blocker_ao",
    "compose_blockers",
    "product_bands",
    "resolve_mode",
    "shade_terrain_opencl",
    "shade_terrain_reference",
]


def band_names(product: str, params: TerrainParams) -> list[str]:
    """Band descriptions of a product's raster."""
    if product in ("svf", "ao"):
        return [product]
    if product == "horizon":  # which north the azimuths are from is in the bands' tags (terrashade shade)
        d = params.directions
        return [f"horizon_deg_az{360.0 * k / d:g}" for k in range(d)]
    return [f"{product}_l{band_of(i)[0]}_m{band_of(i)[1]}" for i in range(16)]


def product_bands(product: str, params: TerrainParams) -> int:
    """Number of bands of a product."""
    return len(band_names(product, params))


def shade_terrain_reference(
    height: np.ndarray,
    grid: Grid,
    product: str,
    params: TerrainParams,
    progress: Progress | None = None,
    spheres: np.ndarray | None = None,
) -> np.ndarray:
    """Float64 numpy route: slopes by the reference horizon, then the product; ``(bands, rows, cols)``.

    ``spheres`` (M, 4) ``[x, y, z, r]`` in the grid's local metres add sphere blockers: the
    terrain's log-SH plus the spheres' fitted log-ZH, exponentiated (:mod:`compute.blockers.spheres`).
    """
    return pipeline.terrain_products(NumpyStages(), height, grid, product, params, progress, spheres)


def shade_terrain_opencl(
    runtime: CLRuntime,
    height: np.ndarray,
    grid: Grid,
    product: str,
    params: TerrainParams,
    progress: Progress | None = None,
    spheres: np.ndarray | None = None,
) -> np.ndarray:
    """Float32 OpenCL route, slopes kept on the device; ``(bands, rows, cols)``; ``spheres`` as in
    :func:`shade_terrain_reference` (binned, ``kernels/blockers.cl``)."""
    return pipeline.terrain_products(OpenCLStages(runtime), height, grid, product, params, progress, spheres)
