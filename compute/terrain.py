"""Terrain products of a height field: the pipeline from heights to svf, ao, horizons and SH visibility.

:func:`shade_terrain` runs on any :class:`compute.backend.Backend`; the numpy backend uses the
float64 references, the OpenCL backend keeps the slopes on the device between the stages.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import exp as _exp
from . import horizon as hz
from . import visibility
from .horizon import Grid

PRODUCTS = ("svf", "ao", "horizon", "logvis", "vis")
HORIZON_MODES = ("auto", "exact", "multires")
MARCHES = hz.MARCHES
VIS_DOMAINS = ("primal", "log")


@dataclass(frozen=True)
class TerrainParams:
    """Parameters of the height-field stage, range-checked on construction.

    ``radius_m`` limits the horizon search (``multires`` marches to it; ``exact`` is unlimited
    within the raster and ignores it). ``march`` picks the multires variant: ``lines`` (along
    the sweep lines, 1-D pyramids: the default, faster on CPUs and more accurate) or ``pixels``
    (SN08's per-pixel march over the 2-D pyramid, the talk's GPU setting). ``vis_domain``
    chooses how ``vis`` is formed: ``primal``
    (``UNIT − Σ A_j p``, no exponentiation: terrain without blockers) or ``log``
    (``sh_exp(logvis)``, the route that composes with blockers).
    """

    directions: int = 16
    horizon: str = "auto"
    radius_m: float | None = None
    curvature: bool = False
    refraction: float = hz.REFRACTION_COEFFICIENT
    eps: float = visibility.EPS_HF
    vis_domain: str = "primal"
    march: str = "lines"
    schedule: hz.MarchSchedule | None = None
    """Multires sample schedule; None takes the march's calibrated default."""

    def __post_init__(self) -> None:
        hz.check_directions(self.directions)
        if self.horizon not in HORIZON_MODES:
            raise ValueError(f"horizon mode must be one of {', '.join(HORIZON_MODES)}, got {self.horizon!r}")
        if self.radius_m is not None and not (math.isfinite(self.radius_m) and self.radius_m > 0):
            raise ValueError(f"radius must be a positive number of metres, got {self.radius_m}")
        hz.effective_radius(self.refraction)
        if not 0.0 < self.eps < 1.0:
            raise ValueError(f"eps must be in (0, 1), got {self.eps}")
        if self.schedule is not None and not isinstance(self.schedule, hz.MarchSchedule):
            raise ValueError("schedule must be a compute.horizon.MarchSchedule")
        if self.march not in MARCHES:
            raise ValueError(f"march must be one of {', '.join(MARCHES)}, got {self.march!r}")
        if self.vis_domain not in VIS_DOMAINS:
            raise ValueError(f"vis domain must be one of {', '.join(VIS_DOMAINS)}, got {self.vis_domain!r}")


def band_names(product: str, params: TerrainParams) -> list[str]:
    """Band descriptions of a product's raster."""
    if product in ("svf", "ao"):
        return [product]
    if product == "horizon":
        d = params.directions
        return [f"horizon_deg_az{360.0 * k / d:g}" for k in range(d)]
    from .sh import band_of

    return [f"{product}_l{band_of(i)[0]}_m{band_of(i)[1]}" for i in range(16)]


def product_bands(product: str, params: TerrainParams) -> int:
    """Number of bands of a product."""
    return len(band_names(product, params))


def resolve_mode(params: TerrainParams, backend_name: str) -> str:
    """The horizon mode ``auto`` stands for on a backend (see compute/README.md, 'Horizon modes')."""
    if params.horizon != "auto":
        return params.horizon
    return "exact"


BLOCKER_PRODUCTS = ("logvis", "vis", "ao", "svf")
"""Products that sphere blockers change (horizon is a property of the terrain alone). ``ao`` and
``svf`` follow the one rule (:func:`compose_blockers`): the exact terrain value times the blockers'
share of it on the log route (for svf, of the visible sky: the DC of V)."""


def _check_blockers(product: str, spheres: np.ndarray | None) -> bool:
    if spheres is None:
        return False
    if product not in BLOCKER_PRODUCTS:
        raise ValueError(f"blockers apply to the {', '.join(BLOCKER_PRODUCTS)} products, not {product!r}")
    return True


def shade_terrain_reference(
    height: np.ndarray,
    grid: Grid,
    product: str,
    params: TerrainParams,
    progress: Callable[[int], None] | None = None,
    spheres: np.ndarray | None = None,
) -> np.ndarray:
    """Float64 numpy route: slopes by the reference horizon, then the product; ``(bands, rows, cols)``.

    ``spheres`` (M, 4) ``[x, y, z, r]`` in the grid's local metres add sphere blockers: the
    terrain's log-SH plus the spheres' fitted log-ZH, exponentiated (:mod:`compute.blockers`).
    """
    if _check_blockers(product, spheres):
        from . import blockers

        t = _slopes_reference(height, grid, params, progress)
        hf = _finish_reference(t, height, grid, "logvis", params)
        if product not in ("ao", "svf"):
            return blockers.cast_reference(height, grid, hf, spheres, product)  # type: ignore[arg-type]
        nrm = visibility.normals(height, grid)
        out = "ao" if product == "ao" else "vis"
        shaded = blockers.cast_reference(height, grid, hf, spheres, out, nrm)[:1]  # type: ignore[arg-type]
        clear = blockers.cast_reference(height, grid, hf, np.zeros((0, 4)), out, nrm)[:1]
        return compose_blockers(_finish_reference(t, height, grid, product, params), shaded, clear)
    if product not in PRODUCTS:
        raise ValueError(f"unknown product {product!r}; expected one of {', '.join(PRODUCTS)}")
    return _finish_reference(_slopes_reference(height, grid, params, progress), height, grid, product, params)


COMPOSE_MODES = ("ratio", "difference")


def compose_blockers(terrain: np.ndarray, shaded: np.ndarray, clear: np.ndarray, mode: str = "ratio") -> np.ndarray:
    """A product with blockers, by the one rule every product follows: the terrain's own result
    (the route it takes without blockers) carries the blockers' shadow measured on the log route.

    ``shaded`` and ``clear`` are the log-route results with and without the spheres (the same
    inputs but the spheres' log-SH). ``ratio`` (scalar pictures: svf, ao, shaded radiance per
    channel) multiplies by ``clear``'s share left by the blockers, clamped to [0, 1]; ``difference``
    (SH vectors: transfer) subtracts what the blockers remove. Pixels out of every blocker's reach
    have ``shaded == clear`` bit for bit and keep the terrain's value exactly, and with ``ratio`` no
    pixel gets brighter.
    """
    if mode not in COMPOSE_MODES:
        raise ValueError(f"compose mode must be one of {', '.join(COMPOSE_MODES)}, got {mode!r}")
    if np.shape(shaded) != np.shape(clear) or np.shape(terrain) != np.shape(clear):
        raise ValueError(f"terrain, shaded and clear must have one shape, got {np.shape(terrain)}, "
                         f"{np.shape(shaded)}, {np.shape(clear)}")
    if mode == "difference":
        return (terrain + (shaded - clear)).astype(terrain.dtype, copy=False)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(clear > 1e-6, np.clip(shaded / clear, 0.0, 1.0), 1.0)
    return (terrain * ratio).astype(terrain.dtype, copy=False)


def blocker_ao(terrain_ao: np.ndarray, shaded: np.ndarray, clear: np.ndarray) -> np.ndarray:
    """ao with blockers: the terrain's exact ao times the SH ratio of the blockers' shadow
    (:func:`compose_blockers`, ``ratio``)."""
    return compose_blockers(terrain_ao, shaded, clear, "ratio")


def _slopes_reference(height: np.ndarray, grid: Grid, params: TerrainParams,
                      progress: Callable[[int], None] | None) -> np.ndarray:
    if resolve_mode(params, "numpy") == "exact":
        t = hz.exact_reference(
            height, grid, params.directions, curvature=params.curvature, refraction=params.refraction
        )
    else:
        march = hz.multires_lines_reference if params.march == "lines" else hz.multires_reference
        t = march(
            height, grid, params.directions, radius_m=_radius(params, grid), schedule=params.schedule,
            curvature=params.curvature, refraction=params.refraction,
        )
    if progress is not None:
        progress(params.directions)
    return t


def _finish_reference(t: np.ndarray, height: np.ndarray, grid: Grid, product: str, params: TerrainParams) -> np.ndarray:
    if product == "svf":
        return visibility.svf_reference(t)[None]
    if product == "ao":
        return visibility.ao_reference(t, visibility.normals(height, grid))[None]
    if product == "horizon":
        return visibility.horizon_degrees(t)
    if product == "logvis":
        return visibility.sh_visibility_reference(t, domain="log", eps=params.eps)
    if params.vis_domain == "primal":
        return visibility.sh_visibility_reference(t, domain="primal")
    return exp_bands(visibility.sh_visibility_reference(t, domain="log", eps=params.eps))


def exp_bands(logvis: np.ndarray) -> np.ndarray:
    """``sh_exp`` of band-major log vectors ``(16, rows, cols)``; NaN pixels stay NaN."""
    out = np.full_like(logvis, np.nan)
    ok = np.all(np.isfinite(logvis), axis=0)
    out[:, ok] = np.moveaxis(_exp.sh_exp(np.moveaxis(logvis[:, ok], 0, -1)), -1, 0)
    return out


def _radius(params: TerrainParams, grid: Grid) -> float:
    """The march radius: the parameter, else the default of technique §4.2 (128 texels)."""
    if params.radius_m is not None:
        return params.radius_m
    return 128.0 * float(min(np.min(grid.dx), abs(grid.mean_dy)))


def _slopes_opencl(runtime: object, h: np.ndarray, grid: Grid, params: TerrainParams,
                   progress: Callable[[int], None] | None) -> object:
    d = params.directions
    if resolve_mode(params, "opencl") == "exact":
        return hz.exact_opencl_buffer(
            runtime, h, grid, d, curvature=params.curvature, refraction=params.refraction, progress=progress
        )
    march = hz.multires_lines_opencl_buffer if params.march == "lines" else hz.multires_opencl_buffer
    return march(
        runtime, h, grid, d, radius_m=_radius(params, grid), schedule=params.schedule,
        curvature=params.curvature, refraction=params.refraction, progress=progress,
    )


def shade_terrain_opencl(
    runtime: object,
    height: np.ndarray,
    grid: Grid,
    product: str,
    params: TerrainParams,
    progress: Callable[[int], None] | None = None,
    spheres: np.ndarray | None = None,
) -> np.ndarray:
    """Float32 OpenCL route, slopes kept on the device; ``(bands, rows, cols)``; ``spheres`` as in
    :func:`shade_terrain_reference` (binned, ``kernels/blockers.cl``)."""
    import pyopencl as cl

    if _check_blockers(product, spheres):
        from . import blockers

        h = hz.check_height(height, grid)
        d_t = _slopes_opencl(runtime, h, grid, params, progress)
        nrm = visibility.normals(h, grid)
        kw = {"slopes": d_t, "directions": params.directions, "eps": params.eps, "nrm": nrm}
        if product not in ("ao", "svf"):
            return blockers.cast_opencl(runtime, h, grid, None, spheres, product, **kw)  # type: ignore[arg-type]
        out = "ao" if product == "ao" else "vis"
        shaded = blockers.cast_opencl(runtime, h, grid, None, spheres, out, **kw)[:1]  # type: ignore[arg-type]
        clear = blockers.cast_opencl(runtime, h, grid, None, np.zeros((0, 4)), out, **kw)[:1]
        exact = visibility.products_opencl(runtime, d_t, (params.directions, *h.shape), product,
                                           nrm=nrm if product == "ao" else None)
        return compose_blockers(np.asarray(exact), shaded, clear)

    if product not in PRODUCTS:
        raise ValueError(f"unknown product {product!r}; expected one of {', '.join(PRODUCTS)}")
    h = hz.check_height(height, grid)
    d = params.directions
    d_t = _slopes_opencl(runtime, h, grid, params, progress)
    shape = (d, *h.shape)
    if product == "horizon":
        t = np.empty(shape, np.float32)
        cl.enqueue_copy(runtime.queue, t, d_t)  # type: ignore[attr-defined]
        return np.degrees(np.arctan(t))
    if product in ("svf", "ao"):
        nrm = visibility.normals(h, grid) if product == "ao" else None
        return visibility.products_opencl(runtime, d_t, shape, product, nrm=nrm)
    if product == "logvis":
        return visibility.products_opencl(runtime, d_t, shape, "sh", domain="log", eps=params.eps)
    dom = "primal" if params.vis_domain == "primal" else "exp"
    return visibility.products_opencl(runtime, d_t, shape, "sh", domain=dom, eps=params.eps)
