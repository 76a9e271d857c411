"""Primary visibility of the frame renderer: camera rays against the height field and the meshes.

The height field is the DEM's **bilinear surface**, the one the exact horizons sweep: cell (i, j)
spans pixel centres i..i+1 (columns) and j..j+1 (rows), its height the bilinear blend of the four
corner pixels, so a ray meets it where a quadratic in the ray's parameter crosses zero
(:func:`_patch_roots`). The ray lives in *cell space*: u = x/dx_c + (W−1)/2 (columns),
v = (ys[0] − y)/dy (rows), z metres, with dx_c the east–west spacing at the centre row: exact for
projected DEMs; for geographic rasters and Web Mercator windows, whose rows' spacing changes with
latitude, the terrain drifts by x·(dx[r]/dx_c − 1) against the blockers, which are placed with each
row's spacing (0.04 % of x over 5 km at 45°, 0.3 % over 20 km).

* :func:`hf_hits_reference` (numpy float64) walks every cell a ray crosses (DDA) and solves the patch
  in each: O(cells crossed);
* ``kernels/view.cl:primary`` (:func:`primary_opencl`) skips empty space with a max pyramid of the
  cells (SN08's multi-resolution pyramid, here as a quadtree march: a texel of level ℓ is skipped
  whole when the ray stays above its maximum, otherwise the march descends), and solves the same
  patch at level 0; the meshes' triangles are ray cast in the same work-item from the 16 × 16-pixel
  screen bin of the pixel (:func:`bin_boxes`), and the nearer hit wins.

Triangles (:class:`Meshes`) are hit by Möller–Trumbore; :func:`mesh_hits_reference` tests every
triangle (brute force). A hit's normal is the barycentric blend of the vertex normals, turned to face
the ray.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import Grid, check_height
from terrashade.compute.horizon.pyramid import build_reference, layout, layout_table, n_levels
from terrashade.compute.render.camera import Camera
from terrashade.compute.runtime import layouts

if TYPE_CHECKING:
    from terrashade.compute.runtime.opencl import CLRuntime

BIN_PX = 16
LX, LY = 4, 4
"""Work-group of the primary kernel (PoCL, Cone Man at 960 × 540: 4 × 4 0.21 s, 8 × 8 0.25 s, 1 × 1 0.22 s)."""
START_LEVEL = 4
"""The level the march starts at (it climbs while the ray leaves coarser texels: a low camera gains nothing
from the top levels; measured on Cone Man, 18.8 → 14.8 steps per ray)."""
"""Screen bins of the triangle and sphere lists, pixels."""
MAX_TRIANGLES = 2_000_000
EDGE_CELLS = 1e-4
"""A ray parallel to an axis within this many cells outside the raster's edge still meets it (the pixel
centres of a top-down orthographic camera lie on the edge)."""
SKY, TERRAIN, MESH = 0, 1, 2
"""Pixel kinds of a :class:`GBuffer`."""


@dataclass(frozen=True)
class Meshes:
    """Triangle meshes in local metres: vertices ``(V, 3)``, faces ``(T, 3)`` into them, unit vertex
    normals ``(V, 3)`` and the mesh each face belongs to ``(T,)``."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    mesh_of_face: np.ndarray

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        n = np.asarray(self.normals, dtype=np.float64).reshape(-1, 3)
        m = np.asarray(self.mesh_of_face, dtype=np.int64).reshape(-1)
        if n.shape != v.shape or m.shape != (len(f),):
            raise InvalidParameter("meshes need one normal per vertex and one mesh index per face")
        if len(f) > MAX_TRIANGLES:
            raise InvalidParameter(f"{len(f)} triangles exceed the limit of {MAX_TRIANGLES}")
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise InvalidParameter("mesh faces index vertices that do not exist")
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(n))):
            raise InvalidParameter("mesh vertices and normals must be finite")
        for name, a in (("vertices", v), ("faces", f), ("normals", n), ("mesh_of_face", m)):
            object.__setattr__(self, name, a)

    @classmethod
    def empty(cls) -> Meshes:
        """No meshes."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3)), np.zeros(0, np.int64))

    @classmethod
    def concat(cls, parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> Meshes:
        """Meshes from ``(vertices, faces, normals)`` per mesh, numbered in order."""
        if not parts:
            return cls.empty()
        vs, fs, ns, ms, off = [], [], [], [], 0
        for k, (v, f, n) in enumerate(parts):
            vs.append(np.asarray(v, np.float64))
            fs.append(np.asarray(f, np.int64) + off)
            ns.append(np.asarray(n, np.float64))
            ms.append(np.full(len(f), k, np.int64))
            off += len(v)
        return cls(np.concatenate(vs), np.concatenate(fs), np.concatenate(ns), np.concatenate(ms))

    @property
    def triangles(self) -> np.ndarray:
        """``(T, 3, 3)`` corner positions."""
        return self.vertices[self.faces]


@dataclass(frozen=True)
class GBuffer:
    """What each pixel sees, flat row-major ``(H·W,)`` arrays: ``kind`` (:data:`SKY`, :data:`TERRAIN`,
    :data:`MESH`), ray distance ``t`` (metres, NaN on the sky), the hit's cell-space ``(u, v)`` (terrain),
    the face and mesh (meshes; −1 elsewhere) and unit normal ``(H·W, 3)`` (meshes; facing the ray)."""

    kind: np.ndarray
    t: np.ndarray
    u: np.ndarray
    v: np.ndarray
    face: np.ndarray
    mesh: np.ndarray
    normal: np.ndarray


# --- the height field in cell space ----------------------------------------------------------------


@dataclass(frozen=True)
class CellFrame:
    """The linear map between the grid's local metres and cell space (see the module docstring)."""

    dx: float
    dy: float
    y0: float
    cols: int
    rows: int

    @classmethod
    def of(cls, grid: Grid, shape: tuple[int, int]) -> CellFrame:
        """The frame of a raster."""
        rows, cols = shape
        if rows < 2 or cols < 2:
            raise InvalidParameter(f"the renderer needs a DEM of at least 2 x 2 pixels, got {rows} x {cols}")
        dx = float(np.interp(0.5 * (rows - 1), np.arange(rows, dtype=np.float64), grid.dx))
        return cls(dx, float(abs(grid.mean_dy)), float(grid.ys[0]), cols, rows)

    def to_cells(self, p: np.ndarray) -> np.ndarray:
        """Local metres ``(N, 3)`` to ``(u, v, z)``."""
        p = np.asarray(p, dtype=np.float64)
        return np.stack([p[:, 0] / self.dx + 0.5 * (self.cols - 1), (self.y0 - p[:, 1]) / self.dy, p[:, 2]], axis=1)

    def rates(self, d: np.ndarray) -> np.ndarray:
        """Directions ``(N, 3)`` (per metre of ray) in cell space."""
        d = np.asarray(d, dtype=np.float64)
        return np.stack([d[:, 0] / self.dx, -d[:, 1] / self.dy, d[:, 2]], axis=1)

    def to_local(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell-space (u, v) to local (x, y) metres."""
        return (np.asarray(u) - 0.5 * (self.cols - 1)) * self.dx, self.y0 - np.asarray(v) * self.dy


def cell_max(height: np.ndarray) -> np.ndarray:
    """``(rows−1, cols−1)`` maximum of each cell's four corners (NaN where any corner is NaN: a hole)."""
    h = np.asarray(height, dtype=np.float64)
    return np.maximum(np.maximum(h[:-1, :-1], h[:-1, 1:]), np.maximum(h[1:, :-1], h[1:, 1:]))


def _entry(o: np.ndarray, d: np.ndarray, cols: int, rows: int, hmax: float) -> tuple[np.ndarray, np.ndarray]:
    """Slab clip of cell-space rays to u ∈ [0, W−1], v ∈ [0, H−1], z ≤ hmax: (t_in, t_out), t_in > t_out if none."""
    t0 = np.zeros(len(o))
    t1 = np.full(len(o), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k, hi in ((0, cols - 1.0), (1, rows - 1.0)):
            a, b = (0.0 - o[:, k]) / d[:, k], (hi - o[:, k]) / d[:, k]
            lo_t, hi_t = np.minimum(a, b), np.maximum(a, b)
            flat = d[:, k] == 0
            inside = (o[:, k] >= -EDGE_CELLS) & (o[:, k] <= hi + EDGE_CELLS)
            lo_t = np.where(flat, np.where(inside, -np.inf, np.inf), lo_t)
            hi_t = np.where(flat, np.where(inside, np.inf, -np.inf), hi_t)
            t0, t1 = np.maximum(t0, lo_t), np.minimum(t1, hi_t)
        tz = (hmax - o[:, 2]) / d[:, 2]
        t0 = np.where(d[:, 2] < 0, np.maximum(t0, tz), t0)
        t1 = np.where(d[:, 2] > 0, np.minimum(t1, tz), t1)
        t1 = np.where((d[:, 2] == 0) & (o[:, 2] > hmax), -np.inf, t1)
    return t0, t1


def _patch_roots(c0: np.ndarray, c1: np.ndarray, c2: np.ndarray, length: np.ndarray) -> np.ndarray:
    """The first s in [0, length] where c0 + c1 s + c2 s² falls to zero (c0 > 0), NaN if none; 0 where c0 ≤ 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        lin = np.where(c1 < 0, -c0 / c1, np.nan)
        disc = c1 * c1 - 4.0 * c2 * c0
        sq = np.sqrt(np.maximum(disc, 0.0))
        q = -0.5 * (c1 + np.where(c1 >= 0, sq, -sq))
        r1, r2 = q / c2, c0 / q
        r1 = np.where((r1 >= 0) & (r1 <= length), r1, np.nan)
        r2 = np.where((r2 >= 0) & (r2 <= length), r2, np.nan)
        quad = np.where(disc >= 0, np.fmin(r1, r2), np.nan)
        small = np.abs(c2) * length <= 1e-12 * (np.abs(c1) + 1e-300)
        s = np.where(small, lin, quad)
    s = np.where((s >= 0) & (s <= length), s, np.nan)
    return np.where(c0 <= 0, 0.0, s)


def patch_hit(h: np.ndarray, i: np.ndarray, j: np.ndarray, o: np.ndarray, d: np.ndarray, t: np.ndarray,
              length: np.ndarray) -> np.ndarray:
    """Ray parameter of the first crossing of cell (i, j)'s bilinear patch on [t, t + length], NaN if none."""
    h00, h10 = h[j, i], h[j, i + 1]
    h01, h11 = h[j + 1, i], h[j + 1, i + 1]
    a0 = o[:, 0] + d[:, 0] * t - i
    b0 = o[:, 1] + d[:, 1] * t - j
    z0 = o[:, 2] + d[:, 2] * t
    bb, cc, dd = h10 - h00, h01 - h00, h00 - h10 - h01 + h11
    c0 = z0 - (h00 + bb * a0 + cc * b0 + dd * a0 * b0)  # the ray's height above the surface
    c1 = d[:, 2] - (bb * d[:, 0] + cc * d[:, 1] + dd * (a0 * d[:, 1] + b0 * d[:, 0]))
    c2 = -dd * d[:, 0] * d[:, 1]
    s = _patch_roots(c0, c1, c2, length)
    return np.where(np.isnan(h00 + h10 + h01 + h11), np.nan, t + s)


def hf_hits_reference(height: np.ndarray, grid: Grid, origins: np.ndarray,
                      dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First hits of rays (local metres, unit directions) on the bilinear surface: ``(t, u, v)``, NaN on a miss.

    Numpy float64 reference of the height-field part of ``view.cl:primary``: a DDA over every cell a ray
    crosses, each patch solved exactly (:func:`patch_hit`).
    """
    h = check_height(height, grid).astype(np.float64)
    fr = CellFrame.of(grid, h.shape)
    o, d = fr.to_cells(origins), fr.rates(dirs)
    n = len(o)
    t_in, t_out = _entry(o, d, fr.cols, fr.rows, float(np.nanmax(h)) if np.isfinite(h).any() else -np.inf)
    t_hit = np.full(n, np.nan)
    act = np.nonzero(t_in <= t_out)[0]
    t = t_in[act].copy()
    eps = 1e-9
    while len(act):
        oa, da = o[act], d[act]
        p = oa + da * t[:, None]
        i = np.clip(np.floor(p[:, 0] + np.sign(da[:, 0]) * eps), 0, fr.cols - 2).astype(np.int64)
        j = np.clip(np.floor(p[:, 1] + np.sign(da[:, 1]) * eps), 0, fr.rows - 2).astype(np.int64)
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(da[:, 0] > 0, (i + 1 - oa[:, 0]) / da[:, 0],
                          np.where(da[:, 0] < 0, (i - oa[:, 0]) / da[:, 0], np.inf))
            ty = np.where(da[:, 1] > 0, (j + 1 - oa[:, 1]) / da[:, 1],
                          np.where(da[:, 1] < 0, (j - oa[:, 1]) / da[:, 1], np.inf))
        tn = np.minimum(np.minimum(tx, ty), t_out[act])
        tn = np.maximum(tn, t)
        hit = patch_hit(h, i, j, oa, da, t, tn - t)
        got = np.isfinite(hit)
        t_hit[act[got]] = hit[got]
        step = np.maximum(tn, t + 1e-9 * (1.0 + np.abs(t)))
        keep = ~got & (step < t_out[act])
        act, t = act[keep], step[keep]
    u = o[:, 0] + d[:, 0] * t_hit
    v = o[:, 1] + d[:, 1] * t_hit
    return t_hit, u, v


# --- triangles -----------------------------------------------------------------------------------------

def triangle_hits(tri: np.ndarray, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Möller–Trumbore of rays ``(N, 3)`` against triangles ``(T, 3, 3)``: ``(t, b1, b2)`` of shape (N, T),
    t = inf where a ray misses (hits behind the origin too)."""
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    pv = np.cross(d[:, None, :], e2[None])
    det = np.einsum("tk,ntk->nt", e1, pv)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tv = o[:, None, :] - tri[None, :, 0]
        b1 = np.einsum("ntk,ntk->nt", tv, pv) * inv
        qv = np.cross(tv, e1[None])
        b2 = np.einsum("nk,ntk->nt", d, qv) * inv
        t = np.einsum("tk,ntk->nt", e2, qv) * inv
        ok = (np.abs(det) > 1e-12) & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 0)
    return np.where(ok, t, np.inf), b1, b2


def mesh_hits_reference(meshes: Meshes, origins: np.ndarray, dirs: np.ndarray,
                        chunk: int = 2048) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest triangle of every ray, brute force: ``(t, face, normal)``, t = NaN and face −1 on a miss;
    the normal is the vertex normals' barycentric blend, unit, turned to face the ray."""
    n = len(origins)
    t_best = np.full(n, np.inf)
    face = np.full(n, -1, np.int64)
    bary = np.zeros((n, 2))
    tri = meshes.triangles
    for a in range(0, n, chunk):
        o, d = origins[a:a + chunk], dirs[a:a + chunk]
        for b in range(0, len(tri), 512):
            t, b1, b2 = triangle_hits(tri[b:b + 512], o, d)
            k = np.argmin(t, axis=1)
            tk = t[np.arange(len(o)), k]
            better = tk < t_best[a:a + chunk]
            idx = np.nonzero(better)[0]
            t_best[a + idx] = tk[idx]
            face[a + idx] = b + k[idx]
            bary[a + idx, 0] = b1[idx, k[idx]]
            bary[a + idx, 1] = b2[idx, k[idx]]
    return np.where(face >= 0, t_best, np.nan), face, blend_normals(meshes, face, bary, dirs)


def blend_normals(meshes: Meshes, face: np.ndarray, bary: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Unit normals at hits (barycentric blend of vertex normals), facing the ray; NaN where face < 0."""
    out = np.full((len(face), 3), np.nan)
    hit = face >= 0
    if not hit.any():
        return out
    vn = meshes.normals[meshes.faces[face[hit]]]
    b1, b2 = bary[hit, 0:1], bary[hit, 1:2]
    nrm = (1 - b1 - b2) * vn[:, 0] + b1 * vn[:, 1] + b2 * vn[:, 2]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    flip = np.einsum("nk,nk->n", nrm, dirs[hit]) > 0
    nrm[flip] *= -1
    out[hit] = nrm
    return out


# --- screen bins -------------------------------------------------------------------------------------------


def bin_boxes(boxes: np.ndarray, width: int, height: int, bin_px: int = BIN_PX) -> tuple[np.ndarray, np.ndarray,
                                                                                        int]:
    """CSR lists of the items whose screen box ``(N, 4)`` [col0, row0, col1, row1] (pixel units, may be
    infinite: the whole screen) covers each ``bin_px`` bin: ``(start (bins+1,), items, bins_x)``."""
    bx, by = -(-width // bin_px), -(-height // bin_px)
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    with np.errstate(invalid="ignore"):
        c0 = np.clip(np.floor(np.nan_to_num(b[:, 0], nan=-np.inf, neginf=-1e9, posinf=1e9) / bin_px), 0, bx - 1)
        r0 = np.clip(np.floor(np.nan_to_num(b[:, 1], nan=-np.inf, neginf=-1e9, posinf=1e9) / bin_px), 0, by - 1)
        c1 = np.clip(np.floor(np.nan_to_num(b[:, 2], nan=np.inf, neginf=-1e9, posinf=1e9) / bin_px), 0, bx - 1)
        r1 = np.clip(np.floor(np.nan_to_num(b[:, 3], nan=np.inf, neginf=-1e9, posinf=1e9) / bin_px), 0, by - 1)
    visible = (b[:, 2] >= 0) & (b[:, 0] < width) & (b[:, 3] >= 0) & (b[:, 1] < height)
    visible |= ~np.isfinite(b).all(axis=1)
    c0, r0, c1, r1 = (a.astype(np.int64) for a in (c0, r0, c1, r1))
    nx = np.where(visible, c1 - c0 + 1, 0)
    ny = np.where(visible, r1 - r0 + 1, 0)
    cnt = nx * ny
    item = np.repeat(np.arange(len(b)), cnt)
    k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    nxr = np.maximum(np.repeat(nx, cnt), 1)
    bins = (np.repeat(r0, cnt) + k // nxr) * bx + np.repeat(c0, cnt) + k % nxr
    order = np.argsort(bins, kind="stable")
    start = np.zeros(bx * by + 1, np.int64)
    np.add.at(start, bins + 1, 1)
    return np.cumsum(start).astype(np.int32), item[order].astype(np.int32), bx


def triangle_boxes(camera: Camera, meshes: Meshes) -> np.ndarray:
    """Conservative screen boxes ``(T, 4)`` of the triangles (the whole screen where one crosses behind the camera)."""
    tri = meshes.triangles
    if len(tri) == 0:
        return np.zeros((0, 4))
    col, row, z = camera.project(tri.reshape(-1, 3))
    col, row, z = col.reshape(-1, 3), row.reshape(-1, 3), z.reshape(-1, 3)
    boxes = np.stack([col.min(1) - 1, row.min(1) - 1, col.max(1) + 1, row.max(1) + 1], axis=1)
    if camera.projection == "perspective":
        behind = (z <= 1e-3).any(axis=1)
        boxes[behind] = [-np.inf, -np.inf, np.inf, np.inf]
        boxes[(z <= 1e-3).all(axis=1)] = [np.nan, np.nan, -np.inf, -np.inf]
    return boxes


# --- primary visibility -------------------------------------------------------------------------------------


def _gbuffer(t_hf: np.ndarray, u: np.ndarray, v: np.ndarray, t_m: np.ndarray, face: np.ndarray, nrm: np.ndarray,
             meshes: Meshes) -> GBuffer:
    """The nearer of the terrain and mesh hits per pixel (``nrm`` NaN but at mesh hits)."""
    mesh_first = np.isfinite(t_m)
    mesh_first[mesh_first] = ~(t_hf[mesh_first] <= t_m[mesh_first])
    terrain = np.isfinite(t_hf)
    terrain[mesh_first] = False
    kind = np.zeros(len(t_hf), np.int32)
    kind[terrain] = TERRAIN
    kind[mesh_first] = MESH
    t = np.where(mesh_first, t_m, t_hf)
    f = np.full(len(t_hf), -1, np.int64)
    f[mesh_first] = face[mesh_first]
    mesh = np.full(len(t_hf), -1, np.int64)
    mesh[mesh_first] = meshes.mesh_of_face[f[mesh_first]]
    hidden = (face >= 0) & ~mesh_first
    if hidden.any():
        nrm = nrm.copy()
        nrm[hidden] = np.nan
    u, v = np.array(u, dtype=np.float64), np.array(v, dtype=np.float64)
    u[~terrain] = np.nan
    v[~terrain] = np.nan
    return GBuffer(kind, t, u, v, f, mesh, nrm)


def primary_reference(height: np.ndarray, grid: Grid, camera: Camera, meshes: Meshes | None = None) -> GBuffer:
    """Numpy float64 primary visibility of every pixel (:func:`hf_hits_reference`, :func:`mesh_hits_reference`)."""
    meshes = meshes or Meshes.empty()
    o, d = camera.rays()
    t_hf, u, v = hf_hits_reference(height, grid, o, d)
    if len(meshes.faces):
        t_m, face, nrm = mesh_hits_reference(meshes, o, d)
    else:
        t_m, face, nrm = np.full(len(o), np.nan), np.full(len(o), -1), np.full((len(o), 3), np.nan)
    return _gbuffer(t_hf, u, v, t_m, face, nrm, meshes)


def primary_opencl(runtime: CLRuntime, height: np.ndarray, grid: Grid, camera: Camera,
                   meshes: Meshes | None = None, *, cache: dict | None = None) -> GBuffer:
    """:func:`primary_reference` on the device (``kernels/view.cl:primary``), float32.

    ``cache`` (a dict the caller keeps while the height field does not change) holds the cell-max
    pyramid and the heights on the device between frames.
    """
    import pyopencl as cl

    meshes = meshes or Meshes.empty()
    ctx, q = runtime.context, runtime.queue
    mf = cl.mem_flags
    h32 = check_height(height, grid)
    fr = CellFrame.of(grid, h32.shape)
    dev = cache if cache is not None else {}
    if "pyr" not in dev:
        cm = cell_max(h32.astype(np.float64))
        nl = n_levels(cm.shape)
        pyr = build_reference(cm, "max", levels=nl)
        lay = layout(cm.shape, nl)
        flat = np.concatenate([p.ravel() for p in pyr]).astype(np.float32)
        dev["pyr"] = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=flat)
        dev["lay"] = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=layout_table(lay))
        dev["h"] = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=h32)
        dev["levels"] = nl
        dev["hmax"] = float(np.nanmax(h32)) if np.isfinite(h32).any() else -1e30
        dev["hmin"] = float(np.nanmin(h32)) if np.isfinite(h32).any() else -1e30
    w, hgt = camera.width, camera.height
    f, r, u = camera.basis()
    sx, sy = camera.half_extents()
    cam = layouts.pack(layouts.VIEW_CAMERA, pos=camera.position, fwd=f, right=r * sx, up=u * sy,
                       ortho=1.0 if camera.projection == "orthographic" else 0.0,
                       cell=(1.0 / fr.dx, 1.0 / fr.dy, 0.5 * (fr.cols - 1), fr.y0), hmax=dev["hmax"],
                       hmin=dev["hmin"], max_steps=4 * (fr.rows + fr.cols) + 32 * dev["levels"])
    start, items, bins_x = bin_boxes(triangle_boxes(camera, meshes), w, hgt)
    tri = meshes.triangles.astype(np.float32).reshape(-1, 9) if len(meshes.faces) else np.zeros((1, 9), np.float32)

    def buf(a: np.ndarray) -> cl.Buffer:
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))

    npx = w * hgt
    hit = np.empty(npx, layouts.VIEW_HIT)
    d_out = cl.Buffer(ctx, mf.WRITE_ONLY, hit.nbytes)
    items = items if len(items) else np.zeros(1, np.int32)
    runtime.kernel("view", "primary", {"START_LEVEL": START_LEVEL})(
        q, (-(-w // LX) * LX, -(-hgt // LY) * LY), (LX, LY), dev["h"], dev["pyr"], dev["lay"], np.int32(dev["levels"]),
        np.int32(fr.rows), np.int32(fr.cols), buf(cam), buf(tri), buf(start), buf(items), np.int32(bins_x),
        np.int32(BIN_PX), d_out, np.int32(w), np.int32(hgt))
    cl.enqueue_copy(q, hit, d_out)
    dev["hits"], dev["camera"] = d_out, buf(cam)
    t_hf = np.where((hit["t_hf"] >= 0) & np.isfinite(hit["u"]), hit["t_hf"], np.nan).astype(np.float64)
    t_m = np.where(hit["t_mesh"] >= 0, hit["t_mesh"], np.nan).astype(np.float64)
    face = np.where(np.isfinite(t_m), hit["face"], -1).astype(np.int64)
    nrm = np.full((npx, 3), np.nan)
    at = np.nonzero(face >= 0)[0]
    if len(at):
        bary = np.stack([hit["b1"][at], hit["b2"][at]], axis=1).astype(np.float64)
        nrm[at] = blend_normals(meshes, face[at], bary, camera.rays(at)[1])
    return _gbuffer(t_hf, hit["u"].astype(np.float64), hit["v"].astype(np.float64), t_m, face, nrm, meshes)
