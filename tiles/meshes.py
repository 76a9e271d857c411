"""Meshes (OBJ, PLY, STL, glTF/GLB through trimesh) to the interior points that fill them.

The sphere fit itself is pure geometry in :mod:`compute.blockers.fit`; this module does the file
side: loading, the closed-mesh check (with a convex-hull fallback on request) and the voxel
fill, cached per file (path, size, mtime), so each mesh is filled once per process.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from terrashade.tiles.errors import TileError
from terrashade.tiles.lru import Lru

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


def _refuse_cost(name: str, what: str, n: int, limit: int) -> None:
    if n > limit:
        raise MeshTooCostly(f"{name}: {what} {n}, more than {limit}: refused before loading (at most "
                            f"{MAX_FACES} triangles are fitted)")


_GLTF_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def gltf_cost(doc: dict, max_faces: int = MAX_FACES) -> int:
    """Triangles a glTF document expands to, from its JSON alone, before any buffer is read: every
    primitive's index (or position) count, times the instances of its mesh through the node graph
    (a node reached along many paths counts once per path; ``EXT_mesh_gpu_instancing`` multiplies).
    Refuses accessors that declare more elements than a mesh within the budget needs (one of 10⁸
    vertices with no data behind it took 6.6 GB), cycles, and an expansion past ``max_faces``."""
    acc = doc.get("accessors") or []
    limit = 3 * max_faces

    def count(i: object) -> int:
        if not isinstance(i, int) or not 0 <= i < len(acc) or not isinstance(acc[i], dict):
            raise UnsupportedMesh(f"the glTF upload names accessor {i!r}, which it does not have")
        n = acc[i].get("count", 0)
        if not isinstance(n, int) or n < 0:
            raise UnsupportedMesh(f"the glTF upload's accessor {i} has a bad count {n!r}")
        return n

    for i, a in enumerate(acc):
        if isinstance(a, dict):
            _refuse_cost("the glTF upload", f"accessor {i} declares elements:", count(i) *
                         _GLTF_COMPONENTS.get(str(a.get("type")), 16) // 3, limit)
    meshes = doc.get("meshes") or []
    tris: list[int] = []
    for m in meshes:
        t = 0
        for prim in (m.get("primitives") or []) if isinstance(m, dict) else []:
            if not isinstance(prim, dict):
                continue
            if "indices" in prim:
                t += count(prim["indices"]) // 3 + 1
            else:
                pos = (prim.get("attributes") or {}).get("POSITION")
                t += count(pos) // 3 + 1 if pos is not None else 0
        tris.append(t)
    nodes = doc.get("nodes") or []
    memo: dict[int, int] = {}

    def node_cost(i: object, depth: int) -> int:
        if not isinstance(i, int) or not 0 <= i < len(nodes) or not isinstance(nodes[i], dict):
            raise UnsupportedMesh(f"the glTF upload names node {i!r}, which it does not have")
        if depth > 64:
            raise UnsupportedMesh("the glTF upload's node graph is deeper than 64 (or has a cycle)")
        if i in memo:
            return memo[i]
        nd = nodes[i]
        own = 0
        if "mesh" in nd:
            mi = nd["mesh"]
            if not isinstance(mi, int) or not 0 <= mi < len(tris):
                raise UnsupportedMesh(f"the glTF upload names mesh {mi!r}, which it does not have")
            inst = 1
            ext = (nd.get("extensions") or {}).get("EXT_mesh_gpu_instancing")
            if isinstance(ext, dict):
                attrs = ext.get("attributes") or {}
                inst = max([count(v) for v in attrs.values()] or [1])
            own = tris[mi] * inst
        total = own + sum(node_cost(c, depth + 1) for c in (nd.get("children") or []))
        _refuse_cost("the glTF upload", "triangles once its instances are expanded:", total, max_faces)
        memo[i] = total
        return total

    scenes = doc.get("scenes") or []
    roots = [r for sc in scenes if isinstance(sc, dict) for r in (sc.get("nodes") or [])]
    if not roots:  # no scene: trimesh takes every mesh once
        total = sum(tris)
    else:
        total = sum(node_cost(r, 0) for r in roots)
    _refuse_cost("the glTF upload", "triangles once its instances are expanded:", total, max_faces)
    return total


def check_mesh_bytes(data: bytes, fmt: str, max_faces: int = MAX_FACES) -> None:
    """Refuse bytes that are not the declared mesh format, meshes that refer to other files (glTF
    buffers or images by URI, OBJ material libraries): uploads are read from memory alone, and
    meshes whose header or JSON declares more than ``max_faces`` triangles (or the vertices for
    them), before anything is expanded."""
    import json
    import re
    import struct

    fmt = fmt.lower().lstrip(".")
    head = bytes(data[:512]).lstrip()
    if fmt == "stl":
        binary = len(data) >= 84 and 84 + 50 * struct.unpack("<I", bytes(data[80:84]))[0] == len(data)
        if not binary and not head.lower().startswith(b"solid"):
            raise UnsupportedMesh("the upload is not an STL file (binary STL with a matching triangle count, or "
                                  "ASCII STL starting with 'solid')")
        n = struct.unpack("<I", bytes(data[80:84]))[0] if binary else bytes(data).lower().count(b"facet normal")
        _refuse_cost("the stl upload", "triangles", n, max_faces)
        return
    if fmt == "ply":
        if not bytes(data[:3]) == b"ply":
            raise UnsupportedMesh("the upload is not a PLY file (it must start with 'ply')")
        end = bytes(data[:65536]).find(b"end_header")
        if end < 0:
            raise UnsupportedMesh("the PLY upload has no end_header in its first 64 KiB")
        for kind, n in re.findall(rb"element\s+(\w+)\s+(\d+)", bytes(data[:end])):
            if kind == b"vertex":
                _refuse_cost("the ply upload", "vertices", int(n), 3 * max_faces)
            elif kind == b"face":
                _refuse_cost("the ply upload", "faces", int(n), max_faces)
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
        faces = sum(max(0, len(ln.split()) - 3) for ln in text.splitlines() if ln.lstrip().startswith("f "))
        _refuse_cost("the obj upload", "triangles", faces, max_faces)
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
        gltf_cost(doc, max_faces)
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
    check_mesh_bytes(data, fmt, max_faces)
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


_INTERIORS: Lru[tuple[str, str], tuple[np.ndarray, float]] = Lru(64)
"""Voxel fills of mesh files, by the file's content digest and the fill."""


def mesh_interior(path: str | os.PathLike[str], fill: str = "solid") -> tuple[np.ndarray, float]:
    """Voxel centres filling a closed mesh (its own frame) and the voxel pitch, cached per file content."""
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise UnsupportedMesh(f"mesh {p}: unsupported format {p.suffix!r}; expected one of {', '.join(FORMATS)}")
    if not p.is_file():
        raise UnsupportedMesh(f"mesh {p}: no such file")
    if fill not in ("solid", "hull"):
        raise UnsupportedMesh(f"mesh {p}: fill must be 'solid' or 'hull', got {fill!r}")
    digest = hashlib.sha256(p.read_bytes()).hexdigest()
    name = f"mesh {p.resolve()}"
    return _INTERIORS.get_or_make((digest, fill), lambda: interior_of(_load(str(p.resolve()), None, name, MAX_FACES),
                                                                       fill, name))
