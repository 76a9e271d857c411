"""What a caller asks the pipeline for: the product names and the height-field parameters.

:class:`TerrainParams` is range-checked on construction; :mod:`compute.pipeline.routes` reads it, the
stages (:mod:`compute.runtime.stages`) carry it out. ``compute.pipeline.terrain`` re-exports these names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import REFRACTION_COEFFICIENT, Grid, check_directions, effective_radius
from terrashade.compute.horizon.multires import MARCHES, MarchSchedule
from terrashade.compute.horizon.visibility import EPS_HF

PRODUCTS = ("svf", "ao", "horizon", "logvis", "vis")
"""Terrain products (:func:`compute.pipeline.routes.terrain_products`)."""
HORIZON_MODES = ("auto", "exact", "multires")
VIS_DOMAINS = ("primal", "log")
BLOCKER_PRODUCTS = ("logvis", "vis", "ao", "svf")
"""Products that sphere blockers change (horizon is a property of the terrain alone). ``ao`` and
``svf`` follow the one rule (:func:`compute.pipeline.routes.compose_blockers`): the exact terrain value times
the blockers' share of it on the log route (for svf, of the visible sky: the DC of V)."""
RENDER_PRODUCTS = ("shaded", "transfer")
"""Render products (:func:`compute.pipeline.routes.render`)."""

__all__ = [
    "BLOCKER_PRODUCTS",
    "HORIZON_MODES",
    "MARCHES",
    "PRODUCTS",
    "RENDER_PRODUCTS",
    "VIS_DOMAINS",
    "TerrainParams",
    "check_blocker_product",
    "check_product",
    "check_render_product",
    "resolve_mode",
]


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
    refraction: float = REFRACTION_COEFFICIENT
    eps: float = EPS_HF
    vis_domain: str = "primal"
    march: str = "lines"
    schedule: MarchSchedule | None = None
    """Multires sample schedule; None takes the march's calibrated default."""
    azimuth_offset_deg: float = 0.0
    """Direction k looks at grid azimuth ``360°·k/D + offset`` (the ``horizon`` product only, exact
    sweeps): ``−grid_north_deg`` makes its bands look at true azimuths 360°·k/D."""

    def __post_init__(self) -> None:
        check_directions(self.directions)
        if self.horizon not in HORIZON_MODES:
            raise InvalidParameter(f"horizon mode must be one of {', '.join(HORIZON_MODES)}, got {self.horizon!r}")
        if self.radius_m is not None and not (math.isfinite(self.radius_m) and self.radius_m > 0):
            raise InvalidParameter(f"radius must be a positive number of metres, got {self.radius_m}")
        effective_radius(self.refraction)
        if not 0.0 < self.eps < 1.0:
            raise InvalidParameter(f"eps must be in (0, 1), got {self.eps}")
        if self.schedule is not None and not isinstance(self.schedule, MarchSchedule):
            raise InvalidParameter("schedule must be a compute.horizon.multires.MarchSchedule")
        if self.march not in MARCHES:
            raise InvalidParameter(f"march must be one of {', '.join(MARCHES)}, got {self.march!r}")
        if not (math.isfinite(self.azimuth_offset_deg) and abs(self.azimuth_offset_deg) <= 360.0):
            raise InvalidParameter(f"azimuth offset must be finite degrees within ±360, got {self.azimuth_offset_deg}")
        if self.azimuth_offset_deg and self.mode != "exact":
            raise InvalidParameter("turned directions (true-north horizons) need exact horizons")
        if self.vis_domain not in VIS_DOMAINS:
            raise InvalidParameter(f"vis domain must be one of {', '.join(VIS_DOMAINS)}, got {self.vis_domain!r}")

    @property
    def azimuths_deg(self) -> np.ndarray | None:
        """The grid azimuths of the directions when turned (None: 360°·k/D)."""
        if not self.azimuth_offset_deg:
            return None
        return (360.0 * np.arange(self.directions) / self.directions + self.azimuth_offset_deg) % 360.0

    @property
    def mode(self) -> str:
        """The horizon mode the stages run: ``exact`` or ``multires`` (``auto`` resolved)."""
        return resolve_mode(self)

    def march_radius(self, grid: Grid) -> float:
        """The multires march radius: ``radius_m``, else the default of technique §4.2 (128 texels)."""
        if self.radius_m is not None:
            return self.radius_m
        return 128.0 * float(min(np.min(grid.dx), abs(grid.mean_dy)))


def resolve_mode(params: TerrainParams, backend_name: str | None = None) -> str:
    """The horizon mode ``auto`` stands for (see compute/README.md, 'Horizon modes'): ``exact`` on every
    backend measured so far. ``backend_name`` is ignored; it stays only for callers outside compute
    that still pass it."""
    if params.horizon != "auto":
        return params.horizon
    return "exact"


def check_product(product: str) -> None:
    """Raise :class:`~compute.errors.InvalidParameter` unless ``product`` is a terrain product."""
    if product not in PRODUCTS:
        raise InvalidParameter(f"unknown product {product!r}; expected one of {', '.join(PRODUCTS)}")


def check_blocker_product(product: str) -> None:
    """Raise :class:`~compute.errors.InvalidParameter` unless sphere blockers apply to ``product``."""
    if product not in BLOCKER_PRODUCTS:
        raise InvalidParameter(f"blockers apply to the {', '.join(BLOCKER_PRODUCTS)} products, not {product!r}")


def check_render_product(product: str) -> None:
    """Raise :class:`~compute.errors.InvalidParameter` unless ``product`` is a render product."""
    if product not in RENDER_PRODUCTS:
        raise InvalidParameter(f"unknown render product {product!r}; expected one of {', '.join(RENDER_PRODUCTS)}")
