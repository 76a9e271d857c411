"""Height pyramids for multi-resolution horizon marching (SN08), NaN-aware.

Level 0 is the raster; level ℓ+1 reduces 2×2 texels of level ℓ (odd edges padded with NaN)
to their maximum, their mean, or a blend ``w·max + (1−w)·mean`` (technique §4.2: a max pyramid
is unbiased with the δ = 2 schedule, a blend has the lowest error). NaN texels are ignored; a
texel whose four children are all NaN is NaN. Level ℓ's texel i covers level-0 pixels
``[i·2^ℓ, (i+1)·2^ℓ)``.
"""

from __future__ import annotations

import warnings

import numpy as np

KINDS = ("max", "mean", "blend")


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
        raise ValueError(f"pyramid kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if not 0.0 <= weight <= 1.0:
        raise ValueError(f"blend weight must be in [0, 1], got {weight}")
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


def build_opencl(runtime: object, d_height: object, shape: tuple[int, int], levels: int, kind: str = "max",
                 weight: float = 0.5) -> tuple[object, list[tuple[int, int, int]]]:
    """Build the pyramid on the device (``kernels/pyramid.cl:reduce_level``) from a device raster.

    Returns the flat device buffer of all levels and its :func:`layout`.
    """
    import pyopencl as cl

    if kind not in KINDS:
        raise ValueError(f"pyramid kind must be one of {', '.join(KINDS)}, got {kind!r}")
    rt = runtime
    ctx, q = rt.context, rt.queue  # type: ignore[attr-defined]
    lay = layout(shape, levels)
    total = lay[-1][0] + lay[-1][1] * lay[-1][2]
    d_pyr = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, total * 4)
    cl.enqueue_copy(q, d_pyr, d_height, byte_count=shape[0] * shape[1] * 4)
    kern = rt.kernel("pyramid", "reduce_level")  # type: ignore[attr-defined]
    code = KINDS.index(kind)
    for (o0, r0, c0), (o1, r1, c1) in zip(lay[:-1], lay[1:], strict=True):
        kern(q, (c1, r1), None, d_pyr, np.int32(o0), np.int32(r0), np.int32(c0), np.int32(o1), np.int32(r1),
             np.int32(c1), np.int32(code), np.float32(weight))
    return d_pyr, lay
