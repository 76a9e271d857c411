"""What Python and the OpenCL kernels share: enum codes, constants and buffer layouts, declared once.

``python -m terrashade.compute.runtime.tables`` writes ``kernels/layouts.h`` from this module (``#define``s named
``<PREFIX>_<MEMBER>`` for the enums, ``<PREFIX>_<FIELD>`` element offsets and ``<PREFIX>_STRIDE``
for the layouts) and ``tests/compute/test_tables.py`` fails when the checked-in header is stale, so
a reordered enum or a changed layout cannot silently disagree with the kernels. Python code passes
the enums' values and fills buffers through the dtypes below instead of literal codes and tuple
positions.

A layout is a numpy structured dtype whose fields all share one element type (float32 or int32);
the kernels read such a buffer as a flat array, record ``k`` field ``F`` at
``buf[<PREFIX>_STRIDE * k + <PREFIX>_F]``.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag
from typing import Self

import numpy as np

from terrashade.compute.errors import InvalidParameter


class NamedCode(IntEnum):
    """An integer code the kernels receive, named in the API by its lower-case member name."""

    @property
    def label(self) -> str:
        """The API's name of the code (``VisDomain.LOG.label == "log"``)."""
        return self.name.lower()

    @classmethod
    def labels(cls) -> tuple[str, ...]:
        """Every member's API name, in code order."""
        return tuple(m.label for m in cls)

    @classmethod
    def parse(cls, label: str, what: str) -> Self:
        """The member named ``label``; :class:`~compute.errors.InvalidParameter` names ``what`` otherwise."""
        for m in cls:
            if m.label == label:
                return m
        raise InvalidParameter(f"{what} must be one of {', '.join(cls.labels())}, got {label!r}")


class VisDomain(NamedCode):
    """How ``visibility.cl:sh_visibility`` forms the SH visibility from the slices."""

    LOG = 0
    """``log ε · Σ_j A_j p(σ_j)``: the log-visibility."""
    PRIMAL = 1
    """``UNIT − Σ_j A_j p(σ_j)``: no exponentiation (terrain without blockers)."""
    EXP = 2
    """``sh_exp`` of the log-visibility."""


class ExpMethod(NamedCode):
    """The inner approximation of ``sh_exp_vec`` (``kernels/sh_exp.h``; numpy: :mod:`compute.sh.exp`)."""

    PS2 = 0
    OL = 1


class CastOutput(NamedCode):
    """What ``blockers.cl:cast_blockers`` writes (:func:`compute.blockers.spheres.cast_reference`'s ``output``)."""

    LOGVIS = 0
    VIS = 1
    AO = 2


class PyramidKind(NamedCode):
    """The 2x2 reduction of ``pyramid.cl:reduce_level`` (:mod:`compute.horizon.pyramid`)."""

    MAX = 0
    MEAN = 1
    BLEND = 2


class ShadeFlag(IntFlag):
    """The ``flags`` argument of ``shade.cl:shade``."""

    SPECULAR = 1
    GLOSSY_LOG = 2
    SUN = 4
    ALBEDO_RASTER = 8
    VIS_FROM_LOG = 16
    """V = sh_exp(V_log) in the kernel: the log route (with blockers)."""


NO_SLOPE = -3.0e38
"""The kernels' "no sample yet" horizon slope (a maximum starts there; still there means 0)."""
EDGE_PX = 1e-3
"""Samples count as inside the raster when more than this many pixels within its outer edge, so
that float32 and float64 agree on samples that land exactly on the edge (e.g. 60° at τ = 1)."""
SIN_MIN = 0.02
"""Spheres with r/d below this (θ_b < 1.15°, a shadow of < 0.01 % of the sky) are skipped."""

_F4, _I4 = np.float32, np.int32

SHADE_PARAMS = np.dtype([
    ("view", _F4, 3), ("spec", _F4, 3), ("lobe", _F4, 4), ("alpha", _F4), ("sun_dir", _F4, 3),
    ("sun_irr", _F4, 3), ("sun_rad", _F4), ("sun_elev_deg", _F4), ("sun_rad_deg", _F4),
])
"""``shade.cl``'s parameter block: view, specular colour, lobe ZH (log-BRDF or Phong), Phong exponent,
sun direction, sun irradiance, sun's angular radius (radians), elevation and radius (degrees)."""
MARCH_SAMPLE = np.dtype([("dist", _F4), ("level", _F4)])
"""One sample of the 2-D pyramid marches (``horizon_multires``, ``shade_points``): metres, level."""
LINE_SAMPLE = np.dtype([
    ("tau", _F4), ("dist", _F4), ("frac", _F4), ("scale", _F4), ("off0", _F4), ("len0", _F4),
    ("off1", _F4), ("len1", _F4), ("l0", _F4), ("l1", _F4),
])
"""One sample of the line march (``horizon_multires_lines``): τ (steps), distance (m), level fraction,
1/2^l0, (offset, length) of levels l0 and l1 = l0 + 1 (capped), l0 and l1."""
NEAR_SEGMENT = np.dtype([
    ("dj", _F4), ("di", _F4), ("pa", _F4), ("qa", _F4), ("pb", _F4), ("qb", _F4), ("ml2", _F4), ("ua", _F4),
    ("ub", _F4),
])
"""One piece of a pixel's own ray inside one cell (``horizon_near``, :func:`compute.horizon.sweeps.near_segments`):
the cell's corner offset from the pixel in (major, minor) steps, the piece's ends in the cell's local
(major, minor) coordinates, ``m·L²`` (the twist's factor in the quadratic) and the ends' ray parameters
(major steps from the pixel; the first piece starts at 0)."""
PYRAMID_LEVEL = np.dtype([("offset", _I4), ("rows", _I4), ("cols", _I4)])
"""One level of a flat height pyramid (:func:`compute.horizon.pyramid.layout`)."""
POINT_PIXEL = np.dtype([("col", _F4), ("row", _F4), ("dx", _F4)])
"""A shading point's fractional column and row and the east–west spacing there (``shade_points``)."""
VIEW_CAMERA = np.dtype([
    ("pos", _F4, 3), ("fwd", _F4, 3), ("right", _F4, 3), ("up", _F4, 3), ("ortho", _F4), ("cell", _F4, 4),
    ("hmax", _F4), ("hmin", _F4), ("max_steps", _F4),
])
"""``view.cl``'s camera (:mod:`compute.render.camera`): position, forward, right and up scaled by the screen's
half extents, 1 for orthographic, the cell frame (1/dx, 1/dy, (W−1)/2, ys[0]), the highest and lowest
heights and the march's step limit."""
VIEW_HIT = np.dtype([
    ("t_hf", _F4), ("u", _F4), ("v", _F4), ("t_mesh", _F4), ("face", _F4), ("b1", _F4), ("b2", _F4),
    ("steps", _F4),
])
"""``view.cl:primary``'s output per pixel: the height field's hit (−1: none) and its cell-space (u, v),
the nearest triangle's hit (−1: none), face and barycentrics, and the march's iterations."""
VIEW_MATERIAL = np.dtype([("albedo", _F4, 3), ("spec", _F4, 3), ("alpha", _F4), ("lobe", _F4, 4)])
"""A mesh's material (``view.cl:shade_mesh``): albedo, Phong colour and exponent, the Phong lobe's ZH."""
VIEW_SUN = np.dtype([
    ("dir", _F4, 3), ("irr", _F4, 3), ("rad", _F4), ("elev_deg", _F4), ("rad_deg", _F4), ("step", _F4, 2),
])
"""The directional sun of ``view.cl:shade_mesh``: unit direction, irradiance (0: none), angular radius
(radians), elevation and radius (degrees), and (sin, cos) of its compass azimuth."""

ENUMS: tuple[tuple[str, type[IntEnum] | type[IntFlag]], ...] = (
    ("VIS_DOMAIN", VisDomain),
    ("SH_EXP", ExpMethod),
    ("CAST_OUT", CastOutput),
    ("PYRAMID_KIND", PyramidKind),
    ("SHADE", ShadeFlag),
)
"""(C prefix, enum) of every enum in ``kernels/layouts.h``."""
CONSTANTS: tuple[tuple[str, float], ...] = (("NO_SLOPE", NO_SLOPE), ("EDGE_PX", EDGE_PX), ("SIN_MIN", SIN_MIN))
"""(C name, value) of every float constant in ``kernels/layouts.h``."""
LAYOUTS: tuple[tuple[str, np.dtype], ...] = (
    ("SHADE_P", SHADE_PARAMS),
    ("MARCH_SAMPLE", MARCH_SAMPLE),
    ("LINE_SAMPLE", LINE_SAMPLE),
    ("NEAR_SEG", NEAR_SEGMENT),
    ("PYRAMID_LEVEL", PYRAMID_LEVEL),
    ("POINT_PIXEL", POINT_PIXEL),
    ("VIEW_CAMERA", VIEW_CAMERA),
    ("VIEW_HIT", VIEW_HIT),
    ("VIEW_MATERIAL", VIEW_MATERIAL),
    ("VIEW_SUN", VIEW_SUN),
)
"""(C prefix, dtype) of every buffer layout in ``kernels/layouts.h``."""


def _fields(layout: np.dtype) -> dict[str, tuple[np.dtype, int]]:
    """``{name: (field dtype, byte offset)}`` of a structured dtype."""
    if layout.fields is None:
        raise TypeError(f"{layout} is not a structured dtype")
    return {name: (spec[0], spec[1]) for name, spec in layout.fields.items()}


def element_type(layout: np.dtype) -> np.dtype:
    """The one element type of a layout's fields (float32 or int32)."""
    bases = {dt.base for dt, _ in _fields(layout).values()}
    if len(bases) != 1:
        raise TypeError(f"layout {layout} mixes element types {sorted(map(str, bases))}")
    return bases.pop()


def offsets(layout: np.dtype) -> dict[str, int]:
    """Element offset of each field of a layout (what ``<PREFIX>_<FIELD>`` is in the header)."""
    size = element_type(layout).itemsize
    return {name: off // size for name, (_, off) in _fields(layout).items()}


def stride(layout: np.dtype) -> int:
    """Elements per record of a layout (``<PREFIX>_STRIDE``)."""
    return layout.itemsize // element_type(layout).itemsize


def pack(layout: np.dtype, **columns: object) -> np.ndarray:
    """A contiguous structured array of ``layout`` with one record per row of the columns (each field
    given once; scalars broadcast), ready to upload."""
    fields = _fields(layout)
    missing = set(fields) ^ set(columns)
    if missing:
        raise TypeError(f"pack: fields {sorted(missing)} missing or unknown for {layout}")
    n = max((len(np.atleast_1d(np.asarray(c))) for name, c in columns.items() if fields[name][0].shape == ()),
            default=1)
    out = np.zeros(n, layout)
    for name, col in columns.items():
        out[name] = col
    return out
