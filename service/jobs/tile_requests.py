"""Tile requests of every edge: the one job builder (:func:`tile_job`) that HTTP tiles, ``terrashade
tiles`` (from a store or a raster) and batch pyramids call, and every store look-up a request needs
before anything is shaded, in one worker-thread hop (:func:`look_up`)."""

from __future__ import annotations

from collections.abc import Container
from dataclasses import astuple, dataclass

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.pipeline.terrain import TerrainParams
from terrashade.compute.shading.lighting import Lighting
from terrashade.compute.shading.shade import Material
from terrashade.service import facts
from terrashade.service.errors import OutsideData
from terrashade.service.jobs.lighting import TileLight, TilePlace, layer_place, tile_lighting
from terrashade.service.jobs.reach import reach
from terrashade.service.jobs.tile_task import TileJob, TileTask, tile_task
from terrashade.tiles.errors import TileNotFound
from terrashade.tiles.store import TileStore


def tile_params(product: str, directions: int) -> TerrainParams:
    """The terrain parameters of a tile job: its product's visibility route and horizon mode
    (:data:`service.facts.TILES`)."""
    spec = facts.tile_product(product)
    return TerrainParams(directions=directions, vis_domain=spec.vis_domain, horizon=spec.horizon)


def tile_job(product: str, fmt: str | None, *, light: TileLight | None, place: TilePlace | None, backend_id: str,
             directions: int = facts.DIRECTIONS, radius_m: float | None = None, exposure: float = facts.EXPOSURE_EV,
             custom: tuple[Lighting, Material, dict] | None = None) -> TileJob:
    """The job of a tile, whichever edge asks: the render products lit by ``light`` with the one sun
    of the layer (or raster) at ``place``. ``custom``: lighting, material and their canonical
    description for options a :class:`TileLight` cannot say (the command line's environment maps,
    RGB irradiances, specular); the same options give the same job, key and bytes from every edge."""
    params = tile_params(product, directions)
    lighting = material = None
    describe: dict = {}
    if facts.tile_product(product).lit:
        if place is None:
            raise InvalidParameter(f"the {product} product needs a sun place")
        where = place.key()
        if custom is not None:
            lighting, material, said = custom
            describe = {"lighting": said, "place": list(where)}
        else:
            lighting, material = tile_lighting(light or TileLight(), where)
            describe = {"light": list(astuple(light or TileLight())), "place": list(where)}
    describe["backend"] = backend_id
    return TileJob(product, params, lighting, material, radius_m=radius_m, fmt=fmt, exposure=exposure,
                   describe=describe)


@dataclass(frozen=True)
class TileAsk:
    """A tile request in domain words, as an edge parses it (the HTTP query, the command line's flags):
    what :func:`look_up` needs to build the job, the task and the key."""

    product: str
    fmt: str | None = None
    light: TileLight | None = None
    directions: int = facts.DIRECTIONS
    radius_m: float | None = None
    exposure: float = facts.EXPOSURE_EV
    blockers: bool = True
    """Whether the layer's blockers shadow the tile."""
    tilesize: int | None = None
    """The tile size the client expects (None: the layer's)."""


@dataclass(frozen=True)
class Found:
    """A tile request looked up: the store clock it was read at, its task and ETag, and the cached
    result (None when not cached, or when the client holds the ETag already)."""

    clock: int
    task: TileTask
    etag: str
    hit: tuple[str, bytes] | None

    @property
    def job(self) -> TileJob:
        """The task's job."""
        return self.task.job


def look_up(store: TileStore, layer: str, z: int, x: int, y: int, ask: TileAsk, *, backend_id: str, max_work: int,
            held: Container[str] = ()) -> Found | None:
    """Every store look-up of a tile request, nothing shaded (one worker-thread hop): None when the
    layer has no DEM tile there. A job whose halo × directions passes ``max_work`` is refused; the
    cached result is read once, unless the client holds its ETag (``held``)."""
    clock = store.clock
    try:
        lay = store.layer(layer)
    except TileNotFound as exc:
        raise OutsideData(str(exc)) from None
    if ask.tilesize is not None and ask.tilesize != lay.tile_size:
        raise InvalidParameter(f"tilesize: layer {layer!r} has {lay.tile_size}-px tiles, not {ask.tilesize}")
    if not store.has_dem(layer, z, x, y):
        return None
    place = layer_place(store, layer) if facts.tile_product(ask.product).lit else None
    job = tile_job(ask.product, ask.fmt, light=ask.light, place=place, backend_id=backend_id,
                   directions=ask.directions, radius_m=ask.radius_m, exposure=ask.exposure)
    rch = reach(store, layer, z, x, y, job.radius_m, job.params)
    work = rch.work(job.params.directions)
    if work > max_work:
        raise InvalidParameter(f"radius_m/directions: a {rch.reach_m:.0f} m range at zoom {z} with "
                               f"{job.params.directions} directions is {work} pixel-directions, more than the "
                               f"{max_work} a tile may shade (TERRASHADE_MAX_TILE_WORK)")
    t = tile_task(store, layer, z, x, y, job, layer if ask.blockers else None, reach=rch)
    etag = f'"{t.key[:40]}"'
    return Found(clock, t, etag, None if etag in held else store.get_result(t.key))
