"""Halo assembly: the neighbourhood a tile (or a block of tiles) needs to shade without seams.

For a march radius of R pixels the window is the block grown by R on every side, in zoom-z
global pixels (:class:`tiles.grid.TileFrame`), filled in two layers, in the spirit of SN08's
multi-resolution sampling (detail near, coarse far):

* **near**: same-zoom tiles out to ``near_rings`` tiles around the block, at full resolution;
* **far**: the rest of the window from zoom ``z − k`` with ``k = max(1, ⌈log₂(R / size)⌉)``
  (one coarse tile spans at least R), upsampled bilinearly to zoom z. ``k`` depends on R and
  the tile size only, so every tile of a zoom reads the same far field.

Missing data rule (reported in :attr:`Halo.meta`):

1. a missing same-zoom tile is filled from its nearest ancestor present within
   ``max_fallback`` zooms, upsampled (``meta["filled"]``);
2. a missing far-field tile likewise;
3. what is still missing, and rows past the poles, stay NaN (``meta["missing"]``,
   ``meta["beyond_pole"]``): no data, which the compute core treats like the world beyond a
   raster's edge (never occludes; slopes one-sided).

x wraps around the antimeridian. The block's own tiles must exist (:class:`TileNotFound`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from terrashade.tiles import grid
from terrashade.tiles.errors import BadParameter, TileNotFound

Fetch = Callable[[int, int, int], "np.ndarray | None"]
"""``fetch(z, x, y)`` → float32 heights ``(size, size)`` (NaN = no data) or None when absent."""
MAX_HALO_PX = 4096
"""Most pixels of one window's halo at full resolution (the near field; a far level's window side)."""
NEAR_PX = 128
"""The near field: full-resolution pixels around a tile whose horizons are exact at the tile's own
resolution; farther terrain comes from coarser zooms (:func:`far_plan`)."""


@dataclass
class Halo:
    """An assembled window: heights, their frame, where the block sits and how it was filled."""

    heights: np.ndarray
    frame: grid.TileFrame
    inner: tuple[slice, slice]
    meta: dict = field(default_factory=dict)

    def crop(self, bands: np.ndarray) -> np.ndarray:
        """The block's pixels of a ``(..., rows, cols)`` array over the window."""
        return bands[..., self.inner[0], self.inner[1]]

    @property
    def block(self) -> tuple[int, int, int, int]:
        """The block inside the window as ``(row0, rows, col0, cols)``: the receivers of its horizons."""
        rs, cs = self.inner
        return rs.start, rs.stop - rs.start, cs.start, cs.stop - cs.start


def far_zoom_step(radius_px: int, size: int, near_rings: int = 1) -> int:
    """``k`` of the far field (0 when the near rings reach R)."""
    if radius_px <= near_rings * size:
        return 0
    return max(1, math.ceil(math.log2(radius_px / size)))


@lru_cache(maxsize=4096)
def min_spacing(z: int, y: int, size: int, ny: int = 1) -> float:
    """The finest ground spacing of tile rows y … y + ny − 1, metres (what pixel radii are counted in)."""
    dx, dy = grid.rows_spacing(z, y * size, ny * size, size)
    return float(min(dx.min(), dy.min()))


def reach_pixels(radius_m: float, z: int, y: int, size: int, ny: int = 1) -> int:
    """A horizon range in metres as pixels of zoom z around tile row y (no cap: see :func:`far_plan`)."""
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise BadParameter(f"radius must be a positive number of metres, got {radius_m}")
    return math.ceil(radius_m / min_spacing(z, y, size, ny))


def near_pixels(reach_px: int, near_px: int = NEAR_PX) -> int:
    """The near field's halo for a range of ``reach_px``: the whole range while it is within 1.5 times
    ``near_px`` (one far level would cost more than the extra full-resolution ring), else ``near_px``."""
    return reach_px if reach_px <= 1.5 * near_px else near_px


def halo_pixels(radius_m: float, z: int, y: int, size: int) -> int:
    """R in pixels for a march radius in metres around tile row y (the finest row spacing rules),
    for a window that holds the whole range at full resolution (capped at :data:`MAX_HALO_PX`)."""
    r = reach_pixels(radius_m, z, y, size)
    if r > MAX_HALO_PX:
        raise BadParameter(f"a radius of {radius_m:.0f} m is {r} px at zoom {z}, over the {MAX_HALO_PX}-px halo limit; "
                         "shade at a coarser zoom or lower the radius")
    return r


def _bilinear(src: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """NaN-aware bilinear samples of ``src`` at rows ``u`` × cols ``v`` (texel centres at integers)."""
    rows, cols = src.shape
    r0 = np.floor(u).astype(np.int64)
    c0 = np.floor(v).astype(np.int64)
    fr, fc = (u - r0)[:, None], (v - c0)[None, :]
    acc = np.zeros((len(u), len(v)))
    wsum = np.zeros_like(acc)
    for dr, wr in ((0, 1 - fr), (1, fr)):
        rr = r0 + dr
        rok = (rr >= 0) & (rr < rows)
        rr = np.clip(rr, 0, rows - 1)
        for dc, wc in ((0, 1 - fc), (1, fc)):
            cc = c0 + dc
            cok = (cc >= 0) & (cc < cols)
            val = src[rr[:, None], np.clip(cc, 0, cols - 1)[None, :]]
            ok = rok[:, None] & cok[None, :] & np.isfinite(val)
            w = np.where(ok, wr * wc, 0.0)
            acc += w * np.where(ok, val, 0.0)
            wsum += w
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(wsum > 1e-12, acc / np.maximum(wsum, 1e-300), np.nan)


class _Source:
    """Tiles by zoom with ancestor fallback, wrapping x."""

    def __init__(self, fetch: Fetch, size: int, max_fallback: int) -> None:
        self.fetch = fetch
        self.size = size
        self.max_fallback = max_fallback
        self.filled: list[dict] = []
        self.missing: list[list[int]] = []
        self._memo: dict[tuple[int, int, int], np.ndarray | None] = {}

    def raw(self, z: int, x: int, y: int) -> np.ndarray | None:
        key = (z, x, y)
        if key not in self._memo:
            a = self.fetch(z, x, y)
            if a is not None:
                a = np.asarray(a, dtype=np.float32)
                if a.shape != (self.size, self.size):
                    raise BadParameter(f"tile {z}/{x}/{y} is {a.shape}, not {self.size} x {self.size}")
            self._memo[key] = a
        return self._memo[key]

    def tile(self, z: int, x: int, y: int, *, record: bool = True) -> np.ndarray | None:
        """Heights of z/x/y at its own resolution, from an ancestor when absent."""
        a = self.raw(z, x, y)
        if a is not None:
            return a
        for up in range(1, min(self.max_fallback, z) + 1):
            pz, px, py = z - up, x >> up, y >> up
            p = self.raw(pz, px, py)
            if p is None:
                continue
            s = self.size
            f = 1 << up
            sub = (np.arange(s) + 0.5) / f - 0.5  # child pixel centres in ancestor texels
            u = (y - (py << up)) * s / f + sub
            v = (x - (px << up)) * s / f + sub
            if record:
                self.filled.append({"tile": [z, x, y], "from_zoom": pz})
            return _bilinear(p, u, v).astype(np.float32)
        if record:
            self.missing.append([z, x, y])
        return None


def assemble(fetch: Fetch, z: int, x: int, y: int, *, size: int = 256, radius_px: int,
             near_rings: int = 1, nx: int = 1, ny: int = 1, max_fallback: int = 8) -> Halo:
    """The window of the ``nx`` × ``ny`` block of tiles whose top-left tile is z/x/y, grown by
    ``radius_px`` (see the module doc for the fill rule)."""
    z, x, y = grid.check_tile(z, x, y)
    size = grid.check_size(size)
    n = 1 << z
    if not (isinstance(radius_px, int | np.integer) and 0 <= radius_px <= MAX_HALO_PX):
        raise ValueError(f"halo radius must be an integer number of pixels in 0..{MAX_HALO_PX}, got {radius_px!r}")
    if near_rings < 0 or nx < 1 or ny < 1 or y + ny > n or nx > n:
        raise ValueError(f"bad block: {nx} x {ny} tiles from {z}/{x}/{y} with {near_rings} near ring(s)")
    r = int(radius_px)
    frame = grid.TileFrame(z, y * size - r, x * size - r, ny * size + 2 * r, nx * size + 2 * r, size)
    src = _Source(fetch, size, max_fallback)
    out = np.full((frame.rows, frame.cols), np.nan, dtype=np.float32)
    k = min(far_zoom_step(r, size, near_rings), z)
    meta: dict = {"zoom": z, "tile_size": size, "radius_px": r, "near_rings": near_rings, "far_zoom": None,
                  "beyond_pole": bool(frame.row0 < 0 or frame.row0 + frame.rows > n * size)}
    if k > 0:
        meta["far_zoom"] = z - k
        _fill_far(out, frame, src, z - k)
    # near: same-zoom tiles (the block and its rings) overwrite the far field
    t_r0 = math.floor(frame.row0 / size)
    t_c0 = math.floor(frame.col0 / size)
    t_r1 = math.floor((frame.row0 + frame.rows - 1) / size)
    t_c1 = math.floor((frame.col0 + frame.cols - 1) / size)
    for ty in range(max(t_r0, y - near_rings), min(t_r1, y + ny - 1 + near_rings) + 1):
        for tx in range(max(t_c0, x - near_rings), min(t_c1, x + nx - 1 + near_rings) + 1):
            if not 0 <= ty < n:
                continue
            inside = y <= ty < y + ny and x <= tx < x + nx
            tz = (z, tx % n, ty)
            a = src.raw(*tz) if inside else src.tile(*tz)
            if a is None:
                if inside:
                    raise TileNotFound(f"no DEM tile {z}/{tx % n}/{ty}")
                continue
            _paste(out, frame, a, ty * size, tx * size)
    meta["filled"] = src.filled
    meta["missing"] = src.missing
    meta["complete"] = not (src.filled or src.missing or meta["beyond_pole"])
    inner = (slice(r, r + ny * size), slice(r, r + nx * size))
    return Halo(out, frame, inner, meta)


def _paste(out: np.ndarray, frame: grid.TileFrame, a: np.ndarray, g_row: int, g_col: int) -> None:
    """Copy ``a`` (whose top-left is global pixel g_row, g_col) into the window where they overlap."""
    r0 = max(g_row, frame.row0)
    r1 = min(g_row + a.shape[0], frame.row0 + frame.rows)
    c0 = max(g_col, frame.col0)
    c1 = min(g_col + a.shape[1], frame.col0 + frame.cols)
    if r0 < r1 and c0 < c1:
        out[r0 - frame.row0:r1 - frame.row0, c0 - frame.col0:c1 - frame.col0] = \
            a[r0 - g_row:r1 - g_row, c0 - g_col:c1 - g_col]


def _fill_far(out: np.ndarray, frame: grid.TileFrame, src: _Source, zc: int) -> None:
    """The whole window from zoom ``zc``, upsampled (near tiles then overwrite their part)."""
    size = src.size
    f = 1 << (frame.z - zc)
    # coarse global pixel range covering the window, one texel of margin for the bilinear taps
    cr0 = math.floor(frame.row0 / f) - 1
    cr1 = math.ceil((frame.row0 + frame.rows) / f) + 1
    cc0 = math.floor(frame.col0 / f) - 1
    cc1 = math.ceil((frame.col0 + frame.cols) / f) + 1
    coarse = _frame_heights(src, grid.TileFrame(zc, cr0, cc0, cr1 - cr0, cc1 - cc0, size))
    u = (frame.row0 + np.arange(frame.rows) + 0.5) / f - 0.5 - cr0
    v = (frame.col0 + np.arange(frame.cols) + 0.5) / f - 0.5 - cc0
    out[...] = _bilinear(coarse, u, v)


# --- the far field: coarser zooms for farther annuli --------------------------------------------


@dataclass(frozen=True)
class FarLevel:
    """One annulus of a block's far field, read from zoom ``frame.z`` at its own resolution.

    Receivers are the block's pixels seen at this zoom (``region`` of the window, one pixel of
    margin for the bilinear taps); the annulus starts ``min_dist_m`` from them, where the previous
    level (or the near field) ends, and the window reaches the next level's start (or the range).
    """

    frame: grid.TileFrame
    factor: int
    """Zoom-z pixels per pixel of this zoom along each axis (2^ℓ)."""
    region: tuple[int, int, int, int]
    """``(row0, row1, col0, col1)`` of the receivers in the window, ends exclusive."""
    min_dist_m: float

    def maps(self, g_row0: int, g_col0: int) -> tuple[tuple[float, float], tuple[float, float]]:
        """``((a_r, b_r), (a_c, b_c))``: zoom-z pixel i of global row ``g_row0 + i`` (column likewise) has
        its centre at ``a·i + b`` in the region's pixel coordinates (region pixel 0's centre at 0)."""
        f = float(self.factor)
        return ((1.0 / f, (g_row0 + 0.5) / f - 0.5 - (self.frame.row0 + self.region[0])),
                (1.0 / f, (g_col0 + 0.5) / f - 0.5 - (self.frame.col0 + self.region[2])))

    def coords(self, g_row0: int, rows: int, g_col0: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
        """Zoom-z pixel centres of global rows/cols ``g_row0 …`` in the region's pixel coordinates."""
        (ar, br), (ac, bc) = self.maps(g_row0, g_col0)
        return ar * np.arange(rows) + br, ac * np.arange(cols) + bc


def _block_span(p0: int, n: int, f: int) -> tuple[int, int]:
    """First and last pixel of zoom z − ℓ (inclusive) whose texels the block's pixel centres p0 … p0+n−1 read."""
    return math.floor((p0 + 0.5) / f - 0.5), math.ceil((p0 + n - 0.5) / f - 0.5)


def far_plan(z: int, x: int, y: int, size: int, *, near_px: int, reach_px: int, nx: int = 1, ny: int = 1,
             minzoom: int = 0, data_box: Callable[[int], tuple[int, int, int, int] | None] | None = None
             ) -> list[FarLevel]:
    """The far field of a block whose near window reaches ``near_px`` pixels, out to ``reach_px``
    (both in zoom-z pixels of the block's finest row spacing).

    Level ℓ (zoom z − ℓ, down to ``minzoom``) starts at ``a_ℓ = near_px · 2^(ℓ−1)`` pixels and its
    window reaches ``2 a_ℓ``, the next level's start: every annulus is about ``near_px / 2`` of its
    own pixels from the receivers, so a far pixel spans at most 2 / near_px of its distance. The
    coarsest level reaches the whole range. ``data_box(zoom)`` (global pixels ``(row0, row1, col0,
    col1)``, inclusive, or None) lets windows stop where the layer's data does; a window side is at
    most :data:`MAX_HALO_PX` (the range is shortened there).
    """
    if reach_px <= near_px or z <= minzoom:
        return []
    s = min_spacing(z, y, size, ny)
    a_m, reach_m = near_px * s, reach_px * s
    out: list[FarLevel] = []
    for lev in range(1, z - minzoom + 1):
        zc, f = z - lev, 1 << lev
        last = zc == minzoom or 2.0 * a_m >= reach_m
        halo_c = math.ceil((reach_m if last else 2.0 * a_m) / (f * s)) + 2
        br0, br1 = _block_span(y * size, ny * size, f)
        bc0, bc1 = _block_span(x * size, nx * size, f)
        cap = max((MAX_HALO_PX - (br1 - br0 + 1)) // 2, 1)
        hr = min(halo_c, cap)
        r0, r1 = max(br0 - hr, 0), min(br1 + hr, (size << zc) - 1)
        c0, c1 = bc0 - min(halo_c, cap), bc1 + min(halo_c, cap)
        box = data_box(zc) if data_box is not None else None
        if box is not None:  # no data beyond the layer's: stop the window there (never inside the block)
            r0, r1 = max(r0, min(box[0] - 2, br0)), min(r1, max(box[1] + 2, br1))
            if box[3] - box[2] + 1 < (size << zc) - 4:  # (a cover around the world wraps: no column clip)
                c0, c1 = max(c0, min(box[2] - 2, bc0)), min(c1, max(box[3] + 2, bc1))
        frame = grid.TileFrame(zc, r0, c0, r1 - r0 + 1, c1 - c0 + 1, size)
        out.append(FarLevel(frame, f, (br0 - r0, br1 - r0 + 1, bc0 - c0, bc1 - c0 + 1), a_m))
        if last:
            break
        a_m *= 2.0
    return out


def assemble_frame(fetch: Fetch, frame: grid.TileFrame, max_fallback: int = 8) -> np.ndarray:
    """Heights of a frame of any zoom from its tiles (ancestors fill missing ones; NaN where none
    and past the poles; x wraps)."""
    return _frame_heights(_Source(fetch, frame.size, max_fallback), frame)


def _frame_heights(src: _Source, frame: grid.TileFrame) -> np.ndarray:
    """A frame's heights pasted from ``src``'s tiles of its zoom (NaN where none; x wraps)."""
    size = frame.size
    out = np.full((frame.rows, frame.cols), np.nan, dtype=np.float32)
    n = 1 << frame.z
    ty0, ty1 = max(math.floor(frame.row0 / size), 0), min(math.floor((frame.row0 + frame.rows - 1) / size), n - 1)
    for ty in range(ty0, ty1 + 1):
        for tx in range(math.floor(frame.col0 / size), math.floor((frame.col0 + frame.cols - 1) / size) + 1):
            a = src.tile(frame.z, tx % n, ty)
            if a is not None:
                _paste(out, frame, a, ty * size, tx * size)
    return out
