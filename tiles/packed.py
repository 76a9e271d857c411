"""Browser-decodable client tiles: SH transfer and horizons packed into 8-bit RGB images.

A browser decodes PNG and lossless WebP natively, into 8 bits per channel; these layouts put the
float products a relighting client needs into such images, with fixed, documented quantization
(no per-tile metadata to carry, so PMTiles archives and plain ``<img>`` decoding keep everything).

**Cells.** An image is a grid of *cells* of ``cell`` × ``cell`` pixels, ``columns`` cells across,
filled row by row from the top left. Cell ``k`` carries channels ``3k, 3k + 1, 3k + 2`` in its R,
G and B. Every image is opaque (no alpha: browsers premultiply it).

**Codes.** A channel's byte ``q`` decodes as ``offset + scale · q`` for ``q ≥ 1``; ``q = 0`` is
*no data* (every channel of a nodata pixel is 0; spare channels are 0). Codes use ``bits`` bits
(``1 … 2^bits − 1``), chosen per channel by measurement of the relit result
(tests/benchmarks/bench_client.py; the transfer's higher bands need fewer).

* ``transfer``: 18 channels at the tile's size, 6 cells in 3 columns (``768 × 512`` for 256-px
  tiles): ``T_0 … T_15`` (SH index ``l(l+1)+m``, compute/README.md; irradiance ``E = Σ L_i T_i``)
  then the unit normal's east and north components ``n_e, n_n`` (``n_u = √(1 − n_e² − n_n²)``).
* ``horizon``: ``D`` channels of horizon elevation, degrees, in the compass azimuths
  ``360° · k / D`` clockwise from north (Web Mercator grids are north-up), at **half** the tile's
  size (``cell = size / 2``; texel centres at the 2 × 2 blocks' centres: sample bilinearly),
  ``ceil(D / 3)`` cells in 3 columns. Half-size texels without data take the nearest valid one's
  horizon (the transfer tile marks no data), so plain bilinear filtering is right everywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from terrashade.tiles.errors import BadParameter

COLUMNS = 3
"""Cells across every packed image."""
_A1 = 2.0 * math.pi / 3.0 * math.sqrt(3.0 / (4.0 * math.pi))
"""Largest ``|T_1m|`` (a fully lit cosine lobe along the axis): ``Â_1 · max |Y_1m|``."""
TRANSFER_RANGES = ((0.0, math.sqrt(math.pi) / 2.0),) + ((-_A1, _A1),) * 3 + ((-0.75, 0.75),) * 5 + ((-0.5, 0.5),) * 7
"""``(low, high)`` of each transfer coefficient: ``T_0 ≤ √π/2`` (a fully lit flat pixel), the
l = 1 bound of a fully lit lobe; l = 2, 3 from the real DEMs' transfer with margin (clamped)."""
TRANSFER_BITS = (8, 7, 7, 7) + (6,) * 5 + (5,) * 7
HORIZON_RANGE = (-10.0, 90.0)
"""Horizon elevations kept, degrees (lower ones are clamped: a sun 10° below the horizontal plane
lights nothing)."""
HORIZON_BITS = 8
NORMAL_BITS = 8


@dataclass(frozen=True)
class Channel:
    """One packed channel: its name, and how its codes decode (``offset + scale · q``, ``q ≥ 1``)."""

    name: str
    low: float
    high: float
    bits: int

    @property
    def top(self) -> int:
        """The largest code."""
        return (1 << self.bits) - 1

    @property
    def scale(self) -> float:
        """Value step of one code."""
        return (self.high - self.low) / (self.top - 1)

    @property
    def offset(self) -> float:
        """The value of code 0, were it not nodata (so code q is ``offset + scale · q``)."""
        return self.low - self.scale

    def encode(self, values: np.ndarray) -> np.ndarray:
        """Codes of float values (NaN → 0)."""
        v = np.asarray(values, dtype=np.float64)
        ok = np.isfinite(v)
        q = 1 + np.round((np.clip(np.where(ok, v, self.low), self.low, self.high) - self.low) / self.scale)
        return np.where(ok, q, 0).astype(np.uint8)

    def decode(self, codes: np.ndarray) -> np.ndarray:
        """Float values of codes (0 → NaN)."""
        q = np.asarray(codes, dtype=np.float64)
        return np.where(q > 0, self.offset + self.scale * q, np.nan)


def transfer_channels() -> list[Channel]:
    """The 18 channels of a packed transfer tile."""
    pairs = zip(TRANSFER_RANGES, TRANSFER_BITS, strict=True)
    out = [Channel(f"T{i}", lo, hi, b) for i, ((lo, hi), b) in enumerate(pairs)]
    return out + [Channel(n, -1.0, 1.0, NORMAL_BITS) for n in ("n_e", "n_n")]


def horizon_channels(directions: int) -> list[Channel]:
    """The ``D`` channels of a packed horizon tile (compass azimuth ``360 k / D``)."""
    return [Channel(f"h{k}", *HORIZON_RANGE, HORIZON_BITS) for k in range(directions)]


def layout(product: str, size: int, directions: int = 16) -> dict:
    """The documented layout of a packed product for tiles of ``size`` pixels (JSON-ready)."""
    if product == "transfer":
        chans, cell = transfer_channels(), size
    elif product == "horizon":
        chans, cell = horizon_channels(directions), size // 2
    else:
        raise BadParameter(f"no packed layout for {product!r}; packed products are transfer, horizon")
    cells = math.ceil(len(chans) / 3)
    rows = math.ceil(cells / COLUMNS)
    doc: dict = {"product": product, "cell": cell, "columns": COLUMNS, "cells": cells,
                 "width": COLUMNS * cell, "height": rows * cell, "tile_size": size, "nodata_code": 0,
                 "decode": "value = offset + scale * code for code >= 1; code 0 is no data",
                 "channels": [{"name": c.name, "cell": i // 3, "rgb": "RGB"[i % 3], "offset": c.offset,
                               "scale": c.scale, "bits": c.bits, "low": c.low, "high": c.high}
                              for i, c in enumerate(chans)]}
    if product == "horizon":
        doc["azimuths_deg"] = [360.0 * k / directions for k in range(directions)]
        doc["units"] = "degrees above the horizontal plane, compass azimuths clockwise from north"
    return doc


def _atlas(codes: np.ndarray) -> np.ndarray:
    """``(3, height, width)`` RGB image of ``(channels, cell, cell)`` codes, 3 channels per cell."""
    n, cell = codes.shape[0], codes.shape[1]
    cells = math.ceil(n / 3)
    c = np.zeros((cells * 3, cell, cell), np.uint8)
    c[:n] = codes
    rows = math.ceil(cells / COLUMNS)
    out = np.zeros((3, rows * cell, COLUMNS * cell), np.uint8)
    for k in range(cells):
        r, col = divmod(k, COLUMNS)
        out[:, r * cell:(r + 1) * cell, col * cell:(col + 1) * cell] = c[3 * k:3 * k + 3]
    return out


def _cells(image: np.ndarray, n: int, cell: int) -> np.ndarray:
    """The inverse of :func:`_atlas`: ``(n, cell, cell)`` codes."""
    out = np.zeros((n, cell, cell), np.uint8)
    for i in range(n):
        r, col = divmod(i // 3, COLUMNS)
        out[i] = image[i % 3, r * cell:(r + 1) * cell, col * cell:(col + 1) * cell]
    return out


def pack_transfer(transfer: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """RGB image of a transfer tile: ``transfer (16, s, s)``, unit ``normals (3, s, s)`` (e, n, u)."""
    t = np.asarray(transfer)
    if t.shape[0] != 16 or np.shape(normals)[1:] != t.shape[1:]:
        raise BadParameter(f"transfer must be (16, s, s) with normals (3, s, s), got {t.shape}, {np.shape(normals)}")
    data = np.concatenate([t, np.asarray(normals)[:2]])
    bad = ~np.all(np.isfinite(data), axis=0)
    codes = np.stack([c.encode(np.where(bad, np.nan, d)) for c, d in zip(transfer_channels(), data, strict=True)])
    return _atlas(codes)


def half(values: np.ndarray) -> np.ndarray:
    """NaN-aware 2 × 2 means ``(bands, s/2, s/2)`` (NaN where the block has no data)."""
    b, s = values.shape[0], values.shape[1]
    blocks = np.asarray(values, dtype=np.float64).reshape(b, s // 2, 2, s // 2, 2)
    ok = np.isfinite(blocks)
    n = ok.sum(axis=(2, 4))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(ok, blocks, 0.0).sum(axis=(2, 4)) / np.maximum(n, 1), np.nan)


def pack_horizon(horizon_deg: np.ndarray) -> np.ndarray:
    """RGB image of a horizon tile: ``(D, s, s)`` elevations in degrees, kept at half size."""
    h = np.asarray(horizon_deg)
    if h.ndim != 3 or h.shape[1] != h.shape[2] or h.shape[1] % 2:
        raise BadParameter(f"horizons must be (D, s, s) with an even s, got {h.shape}")
    from terrashade.tiles.codecs import fill_nodata

    small = np.stack([fill_nodata(b) for b in half(h)])  # (the transfer tile marks no data)
    return _atlas(np.stack([c.encode(v) for c, v in zip(horizon_channels(h.shape[0]), small, strict=True)]))


def unpack(image: np.ndarray, product: str, size: int, directions: int = 16) -> np.ndarray:
    """Float channels of a packed ``(3, height, width)`` image (the reference decoder; NaN = no data)."""
    doc = layout(product, size, directions)
    chans = transfer_channels() if product == "transfer" else horizon_channels(directions)
    if tuple(np.shape(image)) != (3, doc["height"], doc["width"]):
        raise BadParameter(f"a packed {product} tile of {size}-px tiles is 3 x {doc['height']} x {doc['width']}, "
                           f"got {np.shape(image)}")
    codes = _cells(np.asarray(image, dtype=np.uint8), len(chans), doc["cell"])
    return np.stack([c.decode(q) for c, q in zip(chans, codes, strict=True)])


def horizon_at(horizon_half: np.ndarray, size: int) -> np.ndarray:
    """Full-size horizons ``(D, size, size)`` from the half-size channels, sampled as the client's
    texture unit does: bilinear between the half-size texel centres, clamped at the edges."""
    h = np.asarray(horizon_half, dtype=np.float64)
    hp = (np.arange(size) + 0.5) * 0.5 - 0.5
    f0 = np.floor(hp)
    t = hp - f0
    i0 = np.clip(f0.astype(int), 0, h.shape[1] - 1)
    i1 = np.clip(f0.astype(int) + 1, 0, h.shape[1] - 1)
    rows = h[:, i0] * (1 - t)[None, :, None] + h[:, i1] * t[None, :, None]
    return rows[:, :, i0] * (1 - t)[None, None, :] + rows[:, :, i1] * t[None, None, :]


def tile_positions(z: int, x: int, y: int, heights: np.ndarray) -> np.ndarray:
    """Pixel centres ``(3, size, size)`` of tile z/x/y in its own frame's metres (east, north, height):
    the frame the server casts sphere shadows in (:class:`tiles.grid.TileFrame`)."""
    from terrashade.tiles.grid import TileFrame

    h = np.asarray(heights, dtype=np.float64)
    f = TileFrame.for_tile(z, x, y, h.shape[0])
    cols = (np.arange(h.shape[1]) - 0.5 * (h.shape[1] - 1))[None, :]
    return np.stack([cols * f.dx[:, None], np.broadcast_to(f.ys[:, None], h.shape), h])


def tile_spheres(z: int, x: int, y: int, size: int, spheres: list) -> np.ndarray:
    """``(N, 4)`` ``[x, y, z, r]`` of spheres ``[lon, lat, height_m, radius_m]`` (GET …/spheres) in
    tile z/x/y's frame."""
    from terrashade.tiles.grid import TileFrame

    a = np.asarray(spheres, dtype=np.float64).reshape(-1, 4)
    if not len(a):
        return np.zeros((0, 4))
    return np.concatenate([TileFrame.for_tile(z, x, y, size).to_local(a[:, 0], a[:, 1], a[:, 2]), a[:, 3:]], axis=1)


def _disc_overlap(d: np.ndarray, r: float, b: np.ndarray) -> np.ndarray:
    """Part of a disc of angular radius ``r`` that a disc of radius ``b`` at angle ``d`` covers (radians,
    flat): relight.js's ``overlap``, the server's :func:`compute.shading.sun.disc_overlap_fraction`."""
    with np.errstate(invalid="ignore", divide="ignore"):
        c1 = np.clip((d * d + r * r - b * b) / (2 * d * r), -1.0, 1.0)
        c2 = np.clip((d * d + b * b - r * r) / (2 * d * b), -1.0, 1.0)
        k = np.sqrt(np.maximum((-d + r + b) * (d + r - b) * (d - r + b) * (d + r + b), 0.0))
        lens = (r * r * np.arccos(c1) + b * b * np.arccos(c2) - 0.5 * k) / (math.pi * r * r)
    within = np.where(b >= r, 1.0, (b / r) ** 2)
    return np.where(d >= b + r, 0.0, np.where(d <= np.abs(b - r), within, lens))


def sphere_sun_cover(positions: np.ndarray, spheres: np.ndarray, direction: np.ndarray,
                     radius_deg: float) -> np.ndarray:
    """The part of the sun's disc ``(rows, cols)`` that spheres ``(N, 4)`` hide from points
    ``(3, rows, cols)`` (one frame's metres): ``1 − Π (1 − overlap)``, each sphere a disc of angular
    radius ``asin(r / d)`` at angle γ from the sun (the server's rule; a point inside a sphere sees none)."""
    p = np.asarray(positions, dtype=np.float64)
    s = np.asarray(direction, dtype=np.float64)
    keep = np.ones(p.shape[1:])
    for cx, cy, cz, r in np.asarray(spheres, dtype=np.float64).reshape(-1, 4):
        d = np.stack([cx - p[0], cy - p[1], cz - p[2]])
        dist = np.linalg.norm(d, axis=0)
        along = np.einsum("k...,k->...", d, s)
        across = np.linalg.norm(np.cross(d, s, axis=0), axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            beta = np.arcsin(np.clip(r / dist, 0.0, 1.0))
        cover = np.where(dist <= r, 1.0, _disc_overlap(np.arctan2(across, along), math.radians(radius_deg), beta))
        keep = keep * (1.0 - cover)
    return 1.0 - keep


def relight_reference(transfer_rgb: np.ndarray, horizon_rgb: np.ndarray, light: dict, size: int,
                      directions: int, *, positions: np.ndarray | None = None,
                      spheres: np.ndarray | None = None) -> np.ndarray:
    """The relighting client (service/static/relight.js) in numpy: ``(4, size, size)`` 8-bit sRGB and
    alpha of packed tiles under a light document (``sh``, ``sun``, ``albedo``, ``exposure``). With
    ``positions`` (:func:`tile_positions`, from the DEM tile) and ``spheres`` in the tile's frame
    (:func:`tile_spheres`), the spheres' sun shadows too."""
    t = unpack(transfer_rgb, "transfer", size)
    hz = np.nan_to_num(horizon_at(unpack(horizon_rgb, "horizon", size, directions), size), nan=-90.0)
    ok = np.isfinite(t[0])
    sh = np.asarray(light["sh"], dtype=np.float64)
    irr = np.maximum(np.einsum("ck,kij->cij", sh, np.nan_to_num(t[:16])), 0.0)  # (the server's clamp)
    sun = light["sun"]
    on = sun.get("mode", "directional") == "directional" and sun["elevation_deg"] + sun["angular_radius_deg"] > 0
    e_sun = np.asarray(sun["irradiance"], dtype=np.float64) if on else np.zeros(3)  # (the server's rule)
    ne, nn = np.nan_to_num(t[16]), np.nan_to_num(t[17])
    n = np.stack([ne, nn, np.sqrt(np.clip(1 - ne * ne - nn * nn, 0, None))])
    cosi = np.maximum(np.einsum("k,kij->ij", np.asarray(sun["direction"], dtype=np.float64), n), 0.0)
    f = sun["azimuth_deg"] / 360.0 * directions
    k0 = int(math.floor(f)) % directions
    k1 = (k0 + 1) % directions
    h = hz[k0] + (hz[k1] - hz[k0]) * (f - math.floor(f))
    d = np.clip((sun["elevation_deg"] - h) / sun["angular_radius_deg"], -1.0, 1.0)
    vis = 1.0 - (np.arccos(d) - d * np.sqrt(1.0 - d * d)) / math.pi
    if on and positions is not None and spheres is not None and len(spheres):
        vis = vis * (1.0 - sphere_sun_cover(positions, spheres, np.asarray(sun["direction"]),
                                            sun["angular_radius_deg"]))
    irr = irr + np.asarray(e_sun)[..., None, None] * (vis * cosi)[None]
    lin = np.clip(2.0 ** light.get("exposure", 0.0) * light["albedo"] * irr, 0.0, 1.0)
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)
    out = np.zeros((4, size, size), np.uint8)
    out[:3] = np.where(ok, np.round(srgb * 255), 0).astype(np.uint8)
    out[3] = np.where(ok, 255, 0)
    return out
