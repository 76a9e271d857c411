"""Shaded radiance and diffuse transfer of a height field: the pipeline from heights to pictures.

Horizons (the terrain mode of :class:`compute.pipeline.params.TerrainParams`) → visibility V (primal
without blockers, ``sh_exp`` of the log-SH with them) → :mod:`compute.shading.shade`. The sun's shadow
always comes from the exact hull-sweep horizon in the sun's azimuth (one more sweep), whatever
the mode of the sky's horizons. The route is :func:`compute.pipeline.routes.render`; the two functions
here run it on the numpy references or on an OpenCL device.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.geometry import Grid
from terrashade.compute.pipeline import routes as pipeline
from terrashade.compute.pipeline.params import RENDER_PRODUCTS, TerrainParams, check_render_product
from terrashade.compute.runtime.stages import NumpyStages, OpenCLStages, Progress
from terrashade.compute.sh.basis import band_of
from terrashade.compute.shading.lighting import Lighting
from terrashade.compute.shading.shade import Material

if TYPE_CHECKING:
    from terrashade.compute.runtime.opencl import CLRuntime

__all__ = ["RENDER_PRODUCTS", "band_names", "render_opencl", "render_reference"]


def band_names(product: str) -> list[str]:
    """Band names of a render product: R, G, B radiance or the 16 transfer coefficients."""
    check_render_product(product)
    if product == "shaded":
        return ["R", "G", "B"]
    return [f"transfer_l{band_of(i)[0]}_m{band_of(i)[1]}" for i in range(16)]


def render_reference(
    height: np.ndarray,
    grid: Grid,
    product: str,
    params: TerrainParams,
    lighting: Lighting,
    material: Material,
    spheres: np.ndarray | None = None,
    progress: Progress | None = None,
    *,
    logvis: np.ndarray | None = None,
    sun_slopes: np.ndarray | None = None,
    nrm: np.ndarray | None = None,
) -> np.ndarray:
    """Float64 numpy route of :func:`compute.pipeline.routes.render`: ``(3, rows, cols)`` linear radiance
    (``shaded``) or ``(16, rows, cols)`` (``transfer``); ``logvis``, ``sun_slopes`` and ``nrm`` given
    by the caller take the log route from them (see there)."""
    return pipeline.render(NumpyStages(), height, grid, product, params, lighting, material, spheres, progress,
                           logvis=logvis, sun_slopes=sun_slopes, nrm=nrm)


def render_opencl(
    runtime: CLRuntime,
    height: np.ndarray,
    grid: Grid,
    product: str,
    params: TerrainParams,
    lighting: Lighting,
    material: Material,
    spheres: np.ndarray | None = None,
    progress: Progress | None = None,
    *,
    logvis: np.ndarray | None = None,
    sun_slopes: np.ndarray | None = None,
    nrm: np.ndarray | None = None,
) -> np.ndarray:
    """Float32 OpenCL route of :func:`render_reference`; slopes, V and V_log stay on the device."""
    return pipeline.render(OpenCLStages(runtime), height, grid, product, params, lighting, material, spheres,
                           progress, logvis=logvis, sun_slopes=sun_slopes, nrm=nrm)
