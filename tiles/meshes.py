"""Meshes (OBJ, PLY, STL, glTF/GLB through trimesh) to the interior points that fill them.

The sphere fit itself is pure geometry in :mod:`compute.spherefit`; this module does the file
side: loading, the closed-mesh check (with a convex-hull fallback on request) and the voxel
fill, cached per file (path, size, mtime), so each mesh is filled once per process.
"""

from __future__ import annotations

import io
import os
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import TileError

if TYPE_CHECKING:
    from trimesh import Trimesh

FORMATS = (".obj", ".ply", ".stl", ".gltf", ".glb")
VOXELS_ALONG_LONGEST_SIDE = 48
"""Voxel resolution of the fill: fine enough for 32–256 spheres, a fraction of a second to fill."""


class UnsupportedMesh(TileError):
    """A mesh that does not load, is empty, or is not closed (without the hull fallback)."""


MAX_FILL_FACES = 1_000_000
"""Triangles the voxel fill may subdivide a mesh into (each face is split until its edges are
under half a voxel): the fill's memory and time grow with this, so a mesh past it is refused."""
MAX_FACES = 100_000
"""Triangles a mesh may have."""


class MeshTooCostly(UnsupportedMesh):
    """A mesh whose fill would pass the budget (:data:`MAX_FACES`, :data:`MAX_FILL_FACES`)."""


def check_mesh_bytes(data: bytes, fmt: str) -> None:
    """Refuse bytes that are not the declared mesh format, and meshes that refer to other files
    (glTF buffers or images by URI, OBJ material libraries): uploads are read from memory alone."""
    import json
    import struct

    fmt = fmt.lower().lstrip(".")
    head = bytes(data[:512]).lstrip()
    if fmt == "stl":
        binary = len(data) >= 84 and 84 + 50 * struct.unpack("<I", bytes(data[80:84]))[0] == len(data)
        if not binary and not head.lower().startswith(b"solid"):
            raise UnsupportedMesh("the upload is not an STL file (binary STL with a matching triangle count, or "
                                  "ASCII STL starting with 'solid')")
        return
    if fmt == "ply":
        if not bytes(data[:3]) == b"ply":
            raise UnsupportedMesh("the upload is not a PLY file (it must start with 'ply')")
        return
    if fmt == "obj":
        try:
            text = bytes(data).decode("utf-8")
        except UnicodeDecodeError:
            raise UnsupportedMesh("the upload is not an OBJ file (OBJ is UTF-8 text)") from None
        for line in text.splitlines():
            if line.lstrip().startswith(("mtllib", "call ", "csh ")):
                raise UnsupportedMesh("OBJ uploads may not refer to other files (mtllib, call, csh): "
                                      "remove those lines; materials play no part in the fit")
        return
    if fmt in ("gltf", "glb"):
        if fmt == "glb":
            if len(data) < 20 or bytes(data[:4]) != b"glTF":
                raise UnsupportedMesh("the upload is not a GLB file (it must start with 'glTF')")
            n, kind = struct.unpack("<II", bytes(data[12:20]))
            if kind != 0x4E4F534A:
                raise UnsupportedMesh("the GLB file's first chunk is not its JSON")
            raw = bytes(data[20:20 + n])
        else:
            raw = bytes(data)
        try:
            doc = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError):
            raise UnsupportedMesh(f"the upload is not a {fmt} file (its JSON does not parse)") from None
        if not isinstance(doc, dict):
            raise UnsupportedMesh(f"the upload is not a {fmt} file")
        for what in ("buffers", "images"):
            for item in doc.get(what) or []:
                uri = item.get("uri") if isinstance(item, dict) else None
                if uri is not None and not str(uri).startswith("data:"):
                    raise UnsupportedMesh(f"glTF uploads may not refer to other files ({what} uri {str(uri)[:60]!r});"
                                          " embed them (GLB, or data: URIs)")
        return
    raise UnsupportedMesh(f"unsupported mesh format {fmt!r}; expected one of {', '.join(f[1:] for f in FORMATS)}")


def _load(source: str | Path | io.BytesIO, file_type: str | None, name: str, max_faces: int) -> Trimesh:
    """A triangle mesh from a path or a file object, with trimesh's errors as :class:`UnsupportedMesh`
    and the face budget checked."""
    import trimesh

    try:
        mesh = trimesh.load(source, file_type=file_type, force="mesh")
    except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds; all mean "cannot load"
        raise UnsupportedMesh(f"{name}: cannot load ({type(exc).__name__})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise UnsupportedMesh(f"{name}: no triangles")
    if len(mesh.faces) > max_faces:
        raise MeshTooCostly(f"{name}: {len(mesh.faces)} triangles; at most {max_faces} are fitted")
    return mesh


def mesh_from_bytes(data: bytes, fmt: str, max_faces: int = MAX_FACES) -> Trimesh:
    """A mesh from uploaded bytes of a declared format (:func:`check_mesh_bytes`), never touching
    the file system."""
    check_mesh_bytes(data, fmt)
    return _load(io.BytesIO(bytes(data)), fmt.lower().lstrip("."), f"the {fmt} upload", max_faces)


def fill_cost(mesh: Trimesh, pitch: float) -> int:
    """Triangles the voxel fill subdivides ``mesh`` into at ``pitch`` (trimesh splits a face in four
    until every edge is under ``pitch / 2``)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    tri = v[f]
    edge = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.ceil(np.log2(np.maximum(edge / (pitch / 2.0), 1.0)))
    k = np.minimum(np.nan_to_num(k, nan=30.0), 30.0)
    return int(np.sum(4.0 ** k))


def interior_of(mesh: Trimesh, fill: str = "solid", name: str = "the mesh") -> tuple[np.ndarray, float]:
    """Voxel centres filling a closed mesh (its own frame) and the voxel pitch, within the fill budget."""
    import trimesh

    if not mesh.is_watertight:
        if fill != "hull":
            raise UnsupportedMesh(f"{name}: not closed (not watertight), so it has no inside; "
                                  'set "fill": "hull" to use its convex hull')
        mesh = mesh.convex_hull
    if not isinstance(mesh, trimesh.Trimesh):
        raise UnsupportedMesh(f"{name}: not a triangle mesh")
    extent = float(np.max(mesh.extents))
    if not np.isfinite(extent) or extent <= 0:
        raise UnsupportedMesh(f"{name}: degenerate extents {mesh.extents}")
    pitch = extent / VOXELS_ALONG_LONGEST_SIDE
    cost = fill_cost(mesh, pitch)
    if cost > MAX_FILL_FACES:
        raise MeshTooCostly(f"{name}: filling it would take {cost} subdivided triangles, more than the budget of "
                            f"{MAX_FILL_FACES}; use a mesh with smaller triangles relative to its size")
    pts = mesh.voxelized(pitch=pitch).fill().points
    if len(pts) == 0:
        raise UnsupportedMesh(f"{name}: the fill found no interior")
    return np.asarray(pts, dtype=np.float64), pitch


@lru_cache(maxsize=64)
def _interior_cached(path: str, size: int, mtime: float, fill: str) -> tuple[np.ndarray, float]:
    return interior_of(_load(path, None, f"mesh {path}", MAX_FACES), fill, f"mesh {path}")


def mesh_interior(path: str | os.PathLike[str], fill: str = "solid") -> tuple[np.ndarray, float]:
    """Voxel centres filling a closed mesh (its own frame) and the voxel pitch, cached per file."""
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise UnsupportedMesh(f"mesh {p}: unsupported format {p.suffix!r}; expected one of {', '.join(FORMATS)}")
    if not p.is_file():
        raise UnsupportedMesh(f"mesh {p}: no such file")
    if fill not in ("solid", "hull"):
        raise UnsupportedMesh(f"mesh {p}: fill must be 'solid' or 'hull', got {fill!r}")
    st = p.stat()
    return _interior_cached(str(p.resolve()), st.st_size, st.st_mtime, fill)
