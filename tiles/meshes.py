"""Meshes (OBJ, PLY, STL, glTF/GLB through trimesh) to the interior points that fill them.

The sphere fit itself is pure geometry in :mod:`compute.spherefit`; this module does the file
side: loading, the closed-mesh check (with a convex-hull fallback on request) and the voxel
fill, cached per file (path, size, mtime), so each mesh is filled once per process.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from .errors import TileError

FORMATS = (".obj", ".ply", ".stl", ".gltf", ".glb")
VOXELS_ALONG_LONGEST_SIDE = 48
"""Voxel resolution of the fill: fine enough for 32–256 spheres, a fraction of a second to fill."""


class UnsupportedMesh(TileError):
    """A mesh that does not load, is empty, or is not closed (without the hull fallback)."""


@lru_cache(maxsize=64)
def _interior_cached(path: str, size: int, mtime: float, fill: str) -> tuple[np.ndarray, float]:
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds; all mean "cannot load"
        raise UnsupportedMesh(f"mesh {path}: cannot load ({type(exc).__name__}: {exc})") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise UnsupportedMesh(f"mesh {path}: no triangles")
    if not mesh.is_watertight:
        if fill != "hull":
            raise UnsupportedMesh(f"mesh {path}: not closed (not watertight), so it has no inside; "
                                  'set "fill": "hull" to use its convex hull')
        mesh = mesh.convex_hull
    extent = float(np.max(mesh.extents))
    if not np.isfinite(extent) or extent <= 0:
        raise UnsupportedMesh(f"mesh {path}: degenerate extents {mesh.extents}")
    pitch = extent / VOXELS_ALONG_LONGEST_SIDE
    pts = mesh.voxelized(pitch=pitch).fill().points
    if len(pts) == 0:
        raise UnsupportedMesh(f"mesh {path}: the fill found no interior")
    return np.asarray(pts, dtype=np.float64), pitch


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
