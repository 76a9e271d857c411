"""Height pyramids for multi-resolution horizon marching (SN08), NaN-aware.

Level 0 is the raster; level ℓ+1 reduces 2×2 texels of level ℓ (odd edges padded with NaN)
to their maximum, their mean, or a blend ``w·max + (1−w)·mean`` (technique §4.2: a max pyramid
is unbiased with the δ = 2 schedule, a blend has the lowest error). NaN texels are ignored; a
texel whose four children are all NaN is NaN. Level ℓ's texel i covers level-0 pixels
``[i·2^ℓ, (i+1)·2^ℓ)``.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.runtime import layouts
from terrashade.compute.runtime.layouts import PyramidKind

if TYPE_CHECKING:
    import pyopencl as cl

    from terrashade.compute.runtime.opencl import CLRuntime

KINDS = PyramidKind.labels()
"""``("max", "mean", "blend")``, the names of :class:`compute.runtime.layouts.PyramidKind`."""


def n_levels(shape: tuple[int, int]) -> int:
    """Levels until the coarser side is one texel."""
    return int(np.ceil(np.log2(max(shape)))) + 1 if max(shape) > 1 else 1


def _reduce(level: np.ndarray, kind: str, weight: float) -> np.ndarray:
    r, c = level.shape
    pad = np.full((r + r % 2, c + c % 2), np.nan, dtype=np.float64)
    pad[:r, :c] = level
    q = np.stack([pad[0::2, 0::2], pad[0::2, 1::2], pad[1::2, 0::2], pad[1::2, 1::2]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN blocks stay NaN
        mx = np.nanmax(q, axis=0)
        mn = np.nanmean(q, axis=0)
    if kind == "max":
        return mx
    if kind == "mean":
        return mn
    return weight * mx + (1.0 - weight) * mn


def build_reference(height: np.ndarray, kind: str = "max", weight: float = 0.5, levels: int | None = None) -> list[
    np.ndarray
]:
    """The pyramid as a list of float64 arrays, level 0 first.

    For ``blend`` each level blends the max and mean of the level below (max and mean are
    not carried separately), which the kernel mirrors.
    """
    if kind not in KINDS:
        raise InvalidParameter(f"pyramid kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if not 0.0 <= weight <= 1.0:
        raise InvalidParameter(f"blend weight must be in [0, 1], got {weight}")
    h = np.asarray(height, dtype=np.float64)
    n = n_levels(h.shape) if levels is None else max(1, min(levels, n_levels(h.shape)))
    out = [h]
    for _ in range(n - 1):
        out.append(_reduce(out[-1], kind, weight))
    return out


def layout(shape: tuple[int, int], levels: int) -> list[tuple[int, int, int]]:
    """``(offset, rows, cols)`` of each level in one flat float32 buffer."""
    out = []
    off = 0
    r, c = shape
    for _ in range(levels):
        out.append((off, r, c))
        off += r * c
        r, c = (r + 1) // 2, (c + 1) // 2
    return out


def build_opencl(runtime: CLRuntime, d_height: cl.Buffer, shape: tuple[int, int], levels: int, kind: str = "max",
                 weight: float = 0.5) -> tuple[cl.Buffer, list[tuple[int, int, int]]]:
    """Build the pyramid on the device (``kernels/pyramid.cl:reduce_level``) from a device raster.

    Returns the flat device buffer of all levels and its :func:`layout`.
    """
    import pyopencl as cl

    code = PyramidKind.parse(kind, "pyramid kind")
    ctx, q = runtime.context, runtime.queue
    lay = layout(shape, levels)
    total = lay[-1][0] + lay[-1][1] * lay[-1][2]
    d_pyr = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, total * 4)
    cl.enqueue_copy(q, d_pyr, d_height, byte_count=shape[0] * shape[1] * 4)
    kern = runtime.kernel("pyramid", "reduce_level")
    for (o0, r0, c0), (o1, r1, c1) in zip(lay[:-1], lay[1:], strict=True):
        kern(q, (c1, r1), None, d_pyr, np.int32(o0), np.int32(r0), np.int32(c0), np.int32(o1), np.int32(r1),
             np.int32(c1), np.int32(code), np.float32(weight))
    return d_pyr, lay


def layout_table(lay: list[tuple[int, int, int]]) -> np.ndarray:
    """The :func:`layout` as the kernels read it (:data:`compute.runtime.layouts.PYRAMID_LEVEL` records)."""
    return np.array(lay, dtype=layouts.PYRAMID_LEVEL)


# --- sampling (numpy; the kernels' twin is kernels/pyramid_sample.h) -----------------------------


def bilinear(level: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """NaN-aware bilinear sample of ``level`` at (col u, row v) texel coordinates; NaN where no tap."""
    rows, cols = level.shape
    c0 = np.floor(u).astype(np.int64)
    r0 = np.floor(v).astype(np.int64)
    fu, fv = u - c0, v - r0
    acc = np.zeros(u.shape)
    wsum = np.zeros(u.shape)
    for dr, wr in ((0, 1 - fv), (1, fv)):
        for dc, wc in ((0, 1 - fu), (1, fu)):
            rr, cc = r0 + dr, c0 + dc
            inside = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
            val = np.where(inside, level[np.clip(rr, 0, rows - 1), np.clip(cc, 0, cols - 1)], np.nan)
            w = wr * wc * np.isfinite(val)
            acc += np.where(w > 0, w * np.nan_to_num(val), 0.0)
            wsum += w
    return np.where(wsum > 0, acc / np.maximum(wsum, 1e-30), np.nan)


def trilinear(pyr: list[np.ndarray], col: np.ndarray, row: np.ndarray, lev: float) -> np.ndarray:
    """NaN-aware sample of a pyramid at fractional level ``lev`` of the level-0 position (col, row):
    :func:`bilinear` within levels l0 and l0 + 1, linear between them (either alone where the other is NaN)."""
    l0 = int(math.floor(lev))
    f = lev - l0
    vals = []
    for li in (l0, min(l0 + 1, len(pyr) - 1)):
        s = 2.0**li
        vals.append(bilinear(pyr[li], (col + 0.5) / s - 0.5, (row + 0.5) / s - 0.5))
    a, b = vals
    if f == 0.0:
        return a
    return np.where(np.isnan(a), b, np.where(np.isnan(b), a, (1 - f) * a + f * b))
