"""The routes from heights to products, written once over any backend's :class:`~compute.runtime.stages.Stages`.

* :func:`terrain_products`: horizons → svf, ao, horizon, logvis or vis, optionally with sphere blockers;
* :func:`render`: horizons → visibility V (primal, or ``sh_exp`` of the log-SH) → shaded radiance or
  diffuse transfer; the sun's shadow always comes from the exact hull-sweep horizon in the sun's
  azimuth (one more sweep), whatever the mode of the sky's horizons. Given a log-SH (``logvis``)
  the horizons are not computed: the log route from it (a tile cut from a larger window).

Blockers follow one rule in every route (:func:`compose_blockers`): the product as the terrain alone
gives it carries the blockers' shadow measured on the log route, with against without the spheres;
in the sky products (svf, ao) that shadow is the spheres' solid angle above the terrain's horizons in
closed form (:mod:`compute.blockers.sky`), not the SH route's.
The backend decides how a stage runs (:class:`~compute.runtime.stages.NumpyStages`,
:class:`~compute.runtime.stages.OpenCLStages`), never which stages run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrashade.compute.blockers import sky as skyblock
from terrashade.compute.blockers.spheres import terrain_points
from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import Grid
from terrashade.compute.horizon import visibility
from terrashade.compute.horizon.farfield import FarField
from terrashade.compute.horizon.sweeps import Block, receiver_block
from terrashade.compute.pipeline.params import TerrainParams, check_blocker_product, check_product, check_render_product
from terrashade.compute.runtime.layouts import CastOutput, VisDomain
from terrashade.compute.runtime.stages import A, Progress, Stages
from terrashade.compute.shading.lighting import Lighting
from terrashade.compute.shading.shade import Material

COMPOSE_MODES = ("ratio", "difference")
NO_SPHERES = np.zeros((0, 4))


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
        raise InvalidParameter(f"compose mode must be one of {', '.join(COMPOSE_MODES)}, got {mode!r}")
    if np.shape(shaded) != np.shape(clear) or np.shape(terrain) != np.shape(clear):
        raise InvalidParameter(f"terrain, shaded and clear must have one shape, got {np.shape(terrain)}, "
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


def _vis_domain(params: TerrainParams) -> VisDomain:
    """How ``vis`` is formed: primal, or the exponentiated log-SH."""
    return VisDomain.PRIMAL if params.vis_domain == "primal" else VisDomain.EXP


@dataclass(frozen=True)
class Receivers:
    """A block of receivers inside a raster: the block, its heights and the grid of its rows (for the per-pixel
    stages after the horizons, which only the block's pixels need)."""

    block: Block
    h: np.ndarray
    grid: Grid

    @classmethod
    def of(cls, receivers: Block, h: np.ndarray, grid: Grid) -> Receivers:
        """The block ``receivers`` of heights ``h`` on ``grid`` (checked)."""
        b = receiver_block(receivers, h.shape)
        r0, nr, c0, nc = b
        return cls(b, np.ascontiguousarray(h[r0:r0 + nr, c0:c0 + nc]), grid.block(r0, nr, c0))

    def cut(self, a: np.ndarray) -> np.ndarray:
        """The block's pixels of a ``(..., rows, cols)`` array over the raster."""
        r0, nr, c0, nc = self.block
        return np.ascontiguousarray(a[..., r0:r0 + nr, c0:c0 + nc])

    def normals(self, h: np.ndarray, grid: Grid) -> np.ndarray:
        """The raster's normals (:func:`~compute.horizon.visibility.normals`, local differences) at the block's
        pixels, from the block and its one-pixel ring only."""
        r0, nr, c0, nc = self.block
        a0, a1 = max(r0 - 1, 0), min(r0 + nr + 1, h.shape[0])
        b0, b1 = max(c0 - 1, 0), min(c0 + nc + 1, h.shape[1])
        n = visibility.normals(h[a0:a1, b0:b1], grid.block(a0, a1 - a0, b0))
        return np.ascontiguousarray(n[:, r0 - a0:r0 - a0 + nr, c0 - b0:c0 - b0 + nc])


# --- terrain products -----------------------------------------------------------------------------


def terrain_products(stages: Stages[A], height: np.ndarray, grid: Grid, product: str, params: TerrainParams,
                     progress: Progress | None = None, spheres: np.ndarray | None = None, *,
                     far: FarField | None = None, receivers: Block | None = None) -> np.ndarray:
    """A terrain product ``(bands, rows, cols)`` on the host.

    ``far`` (:class:`compute.horizon.farfield.FarField`) raises the horizons by what lies beyond the raster
    (the far field of a tile, read from coarser zooms). ``receivers`` ``(row0, rows, col0, cols)``: the
    product of that block only, the rest of the raster the terrain its rays cross (a tile inside its halo:
    the same values as the whole raster's product cut to the block, for a quarter of the work); not with
    ``spheres``.

    ``spheres`` (M, 4) ``[x, y, z, r]`` in the grid's local metres add sphere blockers: ``logvis`` is the
    log route (the terrain's log-SH plus the spheres' fitted log-ZH); ``vis`` (its SH vector, by
    ``difference``) follows :func:`compose_blockers`; ``ao`` and ``svf`` take what the spheres cover above
    the horizons in closed form (:func:`compute.blockers.sky.with_spheres`: no SH, independent of ε). A pixel
    that no sphere reaches keeps, bit for bit, the value it has without blockers, whatever
    ``params.vis_domain``.
    """
    if spheres is None:
        check_product(product)
    else:
        check_blocker_product(product)
    if params.azimuth_offset_deg and (product != "horizon" or spheres is not None):
        raise InvalidParameter("turned directions apply to the horizon product only (the sky products "
                               "integrate over the grid's directions)")
    h = stages.heights(height, grid)
    if receivers is not None and params.mode != "exact":  # the marches have no receivers: the whole raster, cut
        out = terrain_products(stages, h, grid, product, params, progress, spheres, far=far)
        return Receivers.of(receivers, h, grid).cut(out)
    if receivers is not None:
        if spheres is not None:
            raise InvalidParameter("receivers apply to products without sphere blockers")
        rec = Receivers.of(receivers, h, grid)
        t = stages.slopes(h, grid, params, progress, rec.block)
        if far is not None:
            t = stages.lift(t, far.within(rec.block[0], rec.block[2]), rec.h)
        nrm = rec.normals(h, grid) if product == "ao" else None
        return _terrain_product(stages, t, rec.h, rec.grid, product, params, nrm)
    t = stages.slopes(h, grid, params, progress)
    if far is not None:
        t = stages.lift(t, far, h)
    if spheres is None:
        return _terrain_product(stages, t, h, grid, product, params)
    nrm = visibility.normals(h, grid)
    if product in ("svf", "ao"):  # the spheres' solid angle above the horizons, in closed form (no SH, no ε)
        base = _terrain_product(stages, t, h, grid, product, params, nrm)
        pts = terrain_points(h, grid)
        return skyblock.with_spheres(base[0], pts, stages.to_host(t), spheres,
                                     nrm if product == "ao" else None)[None]
    log = stages.terrain_log(t, params.eps)
    if product == "logvis":  # the log route is the product itself: out of reach the spheres add exactly 0
        return stages.cast(h, grid, log, spheres, CastOutput.LOGVIS, nrm)
    # vis: the terrain's own route carries what the spheres remove on the log route
    shaded = stages.cast(h, grid, log, spheres, CastOutput.VIS, nrm)
    clear = stages.cast(h, grid, log, NO_SPHERES, CastOutput.VIS, nrm)
    return compose_blockers(_terrain_product(stages, t, h, grid, product, params, nrm), shaded, clear, "difference")


def _terrain_product(stages: Stages[A], t: A, h: np.ndarray, grid: Grid, product: str, params: TerrainParams,
                     nrm: np.ndarray | None = None) -> np.ndarray:
    """A product of the terrain alone from its horizons ``t``."""
    if product == "svf":
        return stages.svf(t)
    if product == "ao":
        return stages.ao(t, visibility.normals(h, grid) if nrm is None else nrm)
    if product == "horizon":
        return stages.horizon_degrees(t)
    if product == "logvis":
        return stages.to_host(stages.visibility(t, VisDomain.LOG, params.eps))
    return stages.to_host(stages.visibility(t, _vis_domain(params), params.eps))


# --- shaded radiance and transfer -----------------------------------------------------------------


def _check_given(logvis: np.ndarray, sun_slopes: np.ndarray | None, shape: tuple[int, ...], light: Lighting,
                 product: str) -> None:
    if np.shape(logvis) != (16, *shape):
        raise InvalidParameter(f"logvis must be (16, {shape[0]}, {shape[1]}), got {np.shape(logvis)}")
    if product == "shaded" and light.directional_sun and (sun_slopes is None or np.shape(sun_slopes) != shape):
        raise InvalidParameter("a directional sun needs sun_slopes (the exact horizon in its azimuth) "
                               "of the raster's shape")


def render(stages: Stages[A], height: np.ndarray, grid: Grid, product: str, params: TerrainParams,
           lighting: Lighting, material: Material, spheres: np.ndarray | None = None,
           progress: Progress | None = None, *, logvis: np.ndarray | None = None,
           sun_slopes: np.ndarray | None = None, nrm: np.ndarray | None = None, far: FarField | None = None,
           sun_far: FarField | None = None, receivers: Block | None = None) -> np.ndarray:
    """``(3, rows, cols)`` linear radiance (``shaded``) or ``(16, rows, cols)`` diffuse transfer (``transfer``).

    With ``spheres`` the picture follows the one rule for blockers: the route without them carries
    the spheres' shadow measured on the log route (with against without the spheres), so pixels
    out of their reach are exactly the picture without blockers. Given ``logvis`` (the log-SH
    visibility of every pixel, blockers included), the horizons are not computed and the log route
    is taken as it is: V = sh_exp(logvis); ``sun_slopes`` (the exact horizon slope in the sun's
    azimuth) and ``nrm`` then come from the caller too (a tile cut from a larger window). ``far`` and
    ``sun_far`` raise the sky's and the sun's horizons by a far field, and ``receivers`` limits the picture to
    a block (:func:`terrain_products`; not with ``spheres`` or a given ``logvis``).
    """
    check_render_product(product)
    if not isinstance(lighting, Lighting) or not isinstance(material, Material):
        raise InvalidParameter("render needs a compute.shading.lighting.Lighting and a compute.shading.shade.Material")
    h = stages.heights(height, grid)
    light = lighting.resolved()
    if receivers is not None and params.mode == "exact":
        if spheres is not None or logvis is not None:
            raise InvalidParameter("receivers apply to pictures without sphere blockers or a given logvis")
        rec = Receivers.of(receivers, h, grid)
        nrm = rec.normals(h, grid) if nrm is None else rec.cut(np.asarray(nrm, dtype=np.float64))
        return lit_terrain(stages, h, grid, product, params, light, material, progress, nrm=nrm, far=far,
                           sun_far=sun_far, keep_log=False, receivers=rec).out
    nrm = visibility.normals(h, grid) if nrm is None else np.asarray(nrm, dtype=np.float64)
    if receivers is not None:  # the marches have no receivers: the whole raster, cut (as terrain_products)
        out = render(stages, h, grid, product, params, lighting, material, spheres, progress, logvis=logvis,
                     sun_slopes=sun_slopes, nrm=nrm, far=far, sun_far=sun_far)
        return Receivers.of(receivers, h, grid).cut(out)
    if logvis is not None:
        _check_given(logvis, sun_slopes, h.shape, light, product)
        return _log_route(stages, h, grid, product, light, material, logvis, sun_slopes, nrm, spheres)
    lit = lit_terrain(stages, h, grid, product, params, light, material, progress, nrm=nrm, far=far,
                      sun_far=sun_far, keep_log=spheres is not None)
    return lit.out if spheres is None else with_blockers(stages, lit, grid, light, material, spheres)


@dataclass
class LitTerrain:
    """The height field's half of :func:`render`: what does not change while the heights and the light stay
    (the frame renderer keeps it between frames, :mod:`compute.render.frame`). ``out`` is the product without
    blockers; ``hf`` (the terrain's host log-SH) and ``sun`` (host sun slopes) feed :func:`with_blockers`,
    which keeps the log route without spheres in ``clear`` once computed."""

    h: np.ndarray
    nrm: np.ndarray
    product: str
    out: np.ndarray
    hf: np.ndarray | None
    sun: np.ndarray | None
    clear: np.ndarray | None = None

    def window(self, r0: int, r1: int, c0: int, c1: int) -> LitTerrain:
        """The same state over rows r0:r1 and columns c0:c1 (every stage of :func:`with_blockers` is per pixel)."""
        def cut(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else np.ascontiguousarray(a[..., r0:r1, c0:c1])

        return LitTerrain(np.ascontiguousarray(self.h[r0:r1, c0:c1]), cut(self.nrm), self.product,  # type: ignore[arg-type]
                          cut(self.out), cut(self.hf), cut(self.sun), cut(self.clear))  # type: ignore[arg-type]


def lit_terrain(stages: Stages[A], h: np.ndarray, grid: Grid, product: str, params: TerrainParams, light: Lighting,
                material: Material, progress: Progress | None = None, *, nrm: np.ndarray, far: FarField | None = None,
                sun_far: FarField | None = None, keep_log: bool = True,
                receivers: Receivers | None = None) -> LitTerrain:
    """Horizons → V → the product without blockers, and (``keep_log``) the log-SH and sun slopes the
    blockers' pass reads (:func:`render` for the arguments; ``light`` already resolved); over the block of
    ``receivers`` only when given (``nrm`` the block's)."""
    blk = None if receivers is None else receivers.block
    t = stages.slopes(h, grid, params, progress, blk)
    sun = light.directional
    st = None if sun is None else stages.sun_slopes(h, grid, sun.azimuth_deg, params.curvature, params.refraction,
                                                   blk)
    if receivers is not None:  # from here on, per pixel: the block's
        far = None if far is None else far.within(receivers.block[0], receivers.block[2])
        sun_far = None if sun_far is None else sun_far.within(receivers.block[0], receivers.block[2])
        h, grid = receivers.h, receivers.grid
        if np.ndim(material.albedo) == 3:  # an albedo raster over the whole raster
            material = material.with_albedo(receivers.cut(material.albedo))
    if far is not None:
        t = stages.lift(t, far, h)
    if st is not None and sun_far is not None:
        st = stages.lift(st, sun_far, h)
    vis = stages.visibility(t, _vis_domain(params), params.eps)
    if product == "transfer":
        out = stages.transfer(vis, nrm)
    else:
        glossy_log = material.has_specular and material.glossy == "log"
        logv = stages.visibility(t, VisDomain.LOG, params.eps) if glossy_log else None
        out = stages.shade(vis, nrm, light, material, logvis=logv, sun_slopes=st, h=h, grid=grid, spheres=None)
    if not keep_log:
        return LitTerrain(h, nrm, product, out, None, None)
    hf = stages.to_host(stages.visibility(t, VisDomain.LOG, params.eps))
    return LitTerrain(h, nrm, product, out, hf, None if st is None else stages.to_host(st))


def with_blockers(stages: Stages[A], lit: LitTerrain, grid: Grid, light: Lighting, material: Material,
                  spheres: np.ndarray) -> np.ndarray:
    """The product with sphere blockers by :func:`compose_blockers`, from a :class:`LitTerrain`."""
    if lit.hf is None:
        raise InvalidParameter("the terrain was lit without its log-SH (keep_log=False)")
    h, nrm, product = lit.h, lit.nrm, lit.product
    clear = clear_route(stages, lit, grid, light, material)
    with_ = _log_route(stages, h, grid, product, light, material,
                       stages.cast(h, grid, lit.hf, spheres, CastOutput.LOGVIS, nrm), lit.sun, nrm, spheres)
    return compose_blockers(lit.out, with_, clear, "ratio" if product == "shaded" else "difference")


def clear_route(stages: Stages[A], lit: LitTerrain, grid: Grid, light: Lighting, material: Material) -> np.ndarray:
    """The log route without spheres of a :class:`LitTerrain` (what :func:`with_blockers` composes against),
    computed once and kept in ``lit.clear``."""
    if lit.hf is None:
        raise InvalidParameter("the terrain was lit without its log-SH (keep_log=False)")
    if lit.clear is None:
        lit.clear = _log_route(stages, lit.h, grid, lit.product, light, material, lit.hf, lit.sun, lit.nrm, None)
    return lit.clear


def _log_route(stages: Stages[A], h: np.ndarray, grid: Grid, product: str, light: Lighting, material: Material,
               logvis: np.ndarray, sun_slopes: np.ndarray | None, nrm: np.ndarray,
               spheres: np.ndarray | None) -> np.ndarray:
    """The log route from a given host log-SH visibility (blockers already in it); ``spheres`` only
    shadow the sun here (their sky shadow is in ``logvis``)."""
    if product == "transfer":
        return stages.transfer(stages.exp(logvis), nrm)
    st = stages.upload(sun_slopes) if light.directional_sun and sun_slopes is not None else None
    return stages.shade(None, nrm, light, material, logvis=stages.upload(logvis), sun_slopes=st, h=h, grid=grid,
                        spheres=spheres)
