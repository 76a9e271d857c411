"""Shaded radiance and diffuse transfer of a height field: the pipeline from heights to pictures.

Horizons (the terrain mode of :class:`compute.terrain.TerrainParams`) → visibility V (primal
without blockers, ``sh_exp`` of the log-SH with them) → :mod:`compute.shading`. The sun's shadow
always comes from the exact hull-sweep horizon in the sun's azimuth (one more sweep), whatever
the mode of the sky's horizons.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from . import horizon as hz
from . import shading, visibility
from .horizon import Grid
from .lighting import Lighting
from .shading import Material
from .terrain import TerrainParams, _slopes_opencl, _slopes_reference, exp_bands

RENDER_PRODUCTS = ("shaded", "transfer")


def band_names(product: str) -> list[str]:
    """Band names of a render product: R, G, B radiance or the 16 transfer coefficients."""
    if product == "shaded":
        return ["R", "G", "B"]
    if product == "transfer":
        from .sh import band_of

        return [f"transfer_l{band_of(i)[0]}_m{band_of(i)[1]}" for i in range(16)]
    raise ValueError(f"unknown render product {product!r}; expected one of {', '.join(RENDER_PRODUCTS)}")


def _check(product: str, lighting: Lighting, material: Material) -> None:
    band_names(product)
    if not isinstance(lighting, Lighting) or not isinstance(material, Material):
        raise ValueError("render needs a compute.lighting.Lighting and a compute.shading.Material")


def _check_given(logvis: np.ndarray, sun_slopes: np.ndarray | None, shape: tuple[int, int], light: Lighting,
                 product: str) -> None:
    if np.shape(logvis) != (16, *shape):
        raise ValueError(f"logvis must be (16, {shape[0]}, {shape[1]}), got {np.shape(logvis)}")
    if product == "shaded" and light.directional_sun and (sun_slopes is None or np.shape(sun_slopes) != shape):
        raise ValueError("a directional sun needs sun_slopes (the exact horizon in its azimuth) of the raster's shape")


def _given_reference(h: np.ndarray, grid: Grid, product: str, light: Lighting, material: Material, logvis: np.ndarray,
                     sun_slopes: np.ndarray | None, nrm: np.ndarray, spheres: np.ndarray | None) -> np.ndarray:
    """The log route from a given log-SH visibility (blockers already in it)."""
    vis = exp_bands(np.asarray(logvis, dtype=np.float64))
    if product == "transfer":
        return shading.transfer_reference(vis, nrm)
    sun_vis = None
    if light.directional_sun:
        sun_vis = shading.sun_visibility_reference(np.asarray(sun_slopes, np.float64), light.sun,  # type: ignore[arg-type]
                                                   shading.pixel_positions(h, grid), spheres)
    return shading.shade_reference(vis, nrm, light, material, logvis=logvis, sun_vis=sun_vis)


def _compose(product: str, terrain: np.ndarray, shaded: np.ndarray, clear: np.ndarray) -> np.ndarray:
    """Blockers on a render product by the one rule (:func:`compute.terrain.compose_blockers`)."""
    from .terrain import compose_blockers

    return compose_blockers(terrain, shaded, clear, "ratio" if product == "shaded" else "difference")


def render_reference(
    height: np.ndarray,
    grid: Grid,
    product: str,
    params: TerrainParams,
    lighting: Lighting,
    material: Material,
    spheres: np.ndarray | None = None,
    progress: Callable[[int], None] | None = None,
    *,
    logvis: np.ndarray | None = None,
    sun_slopes: np.ndarray | None = None,
    nrm: np.ndarray | None = None,
) -> np.ndarray:
    """Float64 numpy route: ``(3, rows, cols)`` linear radiance (``shaded``) or ``(16, rows, cols)`` (``transfer``).

    With ``spheres`` the picture follows the one rule for blockers: the route without them carries
    the spheres' shadow measured on the log route (with against without the spheres), so pixels
    out of their reach are exactly the picture without blockers. Given ``logvis`` (the log-SH
    visibility of every pixel, blockers included), the horizons are not computed and the log route
    is taken as it is: V = sh_exp(logvis); ``sun_slopes`` (the exact horizon slope in the sun's
    azimuth) and ``nrm`` then come from the caller too (a tile cut from a larger window).
    """
    _check(product, lighting, material)
    h = hz.check_height(height, grid).astype(np.float64)
    nrm = visibility.normals(h, grid) if nrm is None else np.asarray(nrm, dtype=np.float64)
    light = lighting.resolved()
    if logvis is not None:
        _check_given(logvis, sun_slopes, h.shape, light, product)
        return _given_reference(h, grid, product, light, material, logvis, sun_slopes, nrm, spheres)
    t = _slopes_reference(h, grid, params, progress)
    st = None
    if light.directional_sun:
        st = hz.exact_reference(h, grid, azimuths=np.array([light.sun.azimuth_deg]),  # type: ignore[union-attr]
                                curvature=params.curvature, refraction=params.refraction)[0]
    logvis = None
    vis = visibility.sh_visibility_reference(t, domain=params.vis_domain, eps=params.eps)
    if params.vis_domain == "log":
        logvis, vis = vis, exp_bands(vis)
    elif product == "shaded" and material.has_specular and material.glossy == "log":
        logvis = visibility.sh_visibility_reference(t, domain="log", eps=params.eps)
    if product == "transfer":
        out = shading.transfer_reference(vis, nrm)
    else:
        sun_vis = None if st is None else shading.sun_visibility_reference(st, light.sun,  # type: ignore[arg-type]
                                                                           shading.pixel_positions(h, grid))
        out = shading.shade_reference(vis, nrm, light, material, logvis=logvis, sun_vis=sun_vis)
    if spheres is None:
        return out
    from . import blockers

    hf = visibility.sh_visibility_reference(t, domain="log", eps=params.eps)
    with_ = _given_reference(h, grid, product, light, material, blockers.cast_reference(h, grid, hf, spheres, "logvis"),
                             st, nrm, spheres)
    return _compose(product, out, with_, _given_reference(h, grid, product, light, material, hf, st, nrm, None))


def _given_opencl(runtime: object, h: np.ndarray, grid: Grid, product: str, light: Lighting, material: Material,
                  logvis: np.ndarray, sun_slopes: np.ndarray | None, nrm: np.ndarray,
                  spheres: np.ndarray | None) -> np.ndarray:
    """:func:`_given_reference` on the device."""
    import pyopencl as cl

    rows, cols = h.shape
    ro = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
    lv = np.ascontiguousarray(logvis, dtype=np.float32)
    if product == "transfer":
        vis = exp_bands(lv.astype(np.float64)).astype(np.float32)
        d_vis = cl.Buffer(runtime.context, ro, hostbuf=np.ascontiguousarray(vis))  # type: ignore[attr-defined]
        return shading.transfer_opencl(runtime, d_vis, (rows, cols), nrm)
    d_logvis = cl.Buffer(runtime.context, ro, hostbuf=lv)  # type: ignore[attr-defined]
    d_sun = None
    if light.directional_sun:
        d_sun = cl.Buffer(runtime.context, ro,  # type: ignore[attr-defined]
                          hostbuf=np.ascontiguousarray(sun_slopes, dtype=np.float32))
    return shading.shade_opencl(runtime, None, (rows, cols), nrm, light, material, d_logvis=d_logvis,
                                d_sun_slopes=d_sun, height=h, grid=grid, spheres=spheres)


def render_opencl(
    runtime: object,
    height: np.ndarray,
    grid: Grid,
    product: str,
    params: TerrainParams,
    lighting: Lighting,
    material: Material,
    spheres: np.ndarray | None = None,
    progress: Callable[[int], None] | None = None,
    *,
    logvis: np.ndarray | None = None,
    sun_slopes: np.ndarray | None = None,
    nrm: np.ndarray | None = None,
) -> np.ndarray:
    """Float32 OpenCL route of :func:`render_reference`; slopes, V and V_log stay on the device."""
    import pyopencl as cl

    _check(product, lighting, material)
    h = hz.check_height(height, grid)
    rows, cols = h.shape
    nrm = visibility.normals(h, grid) if nrm is None else np.asarray(nrm)
    light = lighting.resolved()
    if logvis is not None:
        _check_given(logvis, sun_slopes, h.shape, light, product)
        return _given_opencl(runtime, h, grid, product, light, material, logvis, sun_slopes, nrm, spheres)
    d = params.directions
    d_t = _slopes_opencl(runtime, h, grid, params, progress)
    shape = (d, rows, cols)
    d_logvis = None
    dom = "primal" if params.vis_domain == "primal" else "exp"
    d_vis = visibility.products_opencl(runtime, d_t, shape, "sh", domain=dom, eps=params.eps, on_device=True)
    if product == "shaded" and material.has_specular and material.glossy == "log":
        d_logvis = visibility.products_opencl(runtime, d_t, shape, "sh", domain="log", eps=params.eps, on_device=True)
    d_sun = None
    if light.directional_sun:
        d_sun = hz.exact_opencl_buffer(runtime, h, grid, azimuths=np.array([light.sun.azimuth_deg]),  # type: ignore[union-attr]
                                       curvature=params.curvature, refraction=params.refraction)
    if product == "transfer":
        out = shading.transfer_opencl(runtime, d_vis, (rows, cols), nrm)
    else:
        out = shading.shade_opencl(runtime, d_vis, (rows, cols), nrm, light, material, d_logvis=d_logvis,
                                   d_sun_slopes=d_sun, height=h, grid=grid)
    if spheres is None:
        return out
    from . import blockers

    hf = np.asarray(visibility.products_opencl(runtime, d_t, shape, "sh", domain="log", eps=params.eps))
    st = None
    if d_sun is not None:
        st = np.empty((rows, cols), np.float32)
        cl.enqueue_copy(runtime.queue, st, d_sun)  # type: ignore[attr-defined]
    lv = blockers.cast_opencl(runtime, h, grid, hf, spheres, "logvis", nrm=nrm)  # type: ignore[arg-type]
    with_ = _given_opencl(runtime, h, grid, product, light, material, lv, st, nrm, spheres)
    clear = _given_opencl(runtime, h, grid, product, light, material, hf, st, nrm, None)
    return _compose(product, np.asarray(out), np.asarray(with_), np.asarray(clear))
