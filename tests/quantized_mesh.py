"""A quantized-mesh-1.0 decoder for the tests, written from the format's specification
(github.com/CesiumGS/quantized-mesh), sharing nothing with the encoder the service uses."""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np


@dataclass
class Mesh:
    """A decoded tile: header fields, vertices ``u, v`` (0…32767) and heights (metres), triangles,
    edge vertex lists and extensions ``{id: bytes}``."""

    header: dict
    u: np.ndarray
    v: np.ndarray
    height: np.ndarray
    triangles: np.ndarray
    edges: dict
    extensions: dict


def _zigzag_deltas(raw: np.ndarray) -> np.ndarray:
    z = raw.astype(np.int64)
    return np.cumsum((z >> 1) ^ -(z & 1))


def _indices(buf: bytes, pos: int, count: int, wide: bool) -> tuple[np.ndarray, int]:
    dt = np.dtype("<u4" if wide else "<u2")
    return np.frombuffer(buf, dt, count, pos).astype(np.int64), pos + count * dt.itemsize


def decode(buf: bytes) -> Mesh:
    """Decode a tile's bytes."""
    names = ("centerX", "centerY", "centerZ", "minimumHeight", "maximumHeight", "boundingSphereCenterX",
             "boundingSphereCenterY", "boundingSphereCenterZ", "boundingSphereRadius", "horizonOcclusionPointX",
             "horizonOcclusionPointY", "horizonOcclusionPointZ")
    header = dict(zip(names, struct.unpack_from("<3d2f4d3d", buf, 0), strict=True))
    pos = 88
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    raw = np.frombuffer(buf, "<u2", 3 * n, pos)
    pos += 6 * n
    u, v, h = (_zigzag_deltas(raw[k * n:(k + 1) * n]) for k in range(3))
    wide = n > 65536
    if pos % (4 if wide else 2):
        pos += (4 if wide else 2) - pos % (4 if wide else 2)
    (t,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    codes, pos = _indices(buf, pos, 3 * t, wide)
    highest, tri = 0, np.empty(3 * t, np.int64)
    for i, c in enumerate(codes):  # high-water-mark encoding
        tri[i] = highest - c
        if c == 0:
            highest += 1
    edges = {}
    for side in ("west", "south", "east", "north"):
        (k,) = struct.unpack_from("<I", buf, pos)
        pos += 4
        edges[side], pos = _indices(buf, pos, k, wide)
    ext = {}
    while pos < len(buf):
        eid, length = struct.unpack_from("<BI", buf, pos)
        pos += 5
        ext[eid] = buf[pos:pos + length]
        pos += length
    lo, hi = header["minimumHeight"], header["maximumHeight"]
    return Mesh(header, u, v, lo + (hi - lo) * h / 32767.0, tri.reshape(-1, 3), edges, ext)


def interpolate(mesh: Mesh, size: int) -> np.ndarray:
    """The mesh's heights ``(size + 1, size + 1)`` at the lattice points ``u, v ≈ 32767 · (i / size)``
    (rows north to south), linear in each triangle; NaN where no triangle covers a point."""
    out = np.full((size + 1, size + 1), np.nan)
    px = np.rint(mesh.u / 32767.0 * size)  # (our vertices are lattice points, 15-bit u, v a hundredth px off)
    py = np.rint((1.0 - mesh.v / 32767.0) * size)  # (v grows northwards)
    for a, b, c in mesh.triangles:
        xs, ys = px[[a, b, c]], py[[a, b, c]]
        c0, c1 = int(np.floor(xs.min() - 1e-6)), int(np.ceil(xs.max() + 1e-6))
        r0, r1 = int(np.floor(ys.min() - 1e-6)), int(np.ceil(ys.max() + 1e-6))
        gx, gy = np.meshgrid(np.arange(max(c0, 0), min(c1, size) + 1), np.arange(max(r0, 0), min(r1, size) + 1))
        d = (ys[1] - ys[2]) * (xs[0] - xs[2]) + (xs[2] - xs[1]) * (ys[0] - ys[2])
        if abs(d) < 1e-12:
            continue
        w0 = ((ys[1] - ys[2]) * (gx - xs[2]) + (xs[2] - xs[1]) * (gy - ys[2])) / d
        w1 = ((ys[2] - ys[0]) * (gx - xs[2]) + (xs[0] - xs[2]) * (gy - ys[2])) / d
        w2 = 1 - w0 - w1
        inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
        hh = w0 * mesh.height[a] + w1 * mesh.height[b] + w2 * mesh.height[c]
        out[gy[inside], gx[inside]] = hh[inside]
    return out
