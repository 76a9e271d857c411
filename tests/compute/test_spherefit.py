"""Meshes to spheres: volume coverage of the fit, rigid and per-sphere updates, mesh formats."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from terrashade.compute.blockers.fit import SphereSet, fit_spheres, quaternion_matrix
from terrashade.tiles.meshes import UnsupportedMesh, mesh_interior

SHAPES = {
    "box": (lambda: trimesh.creation.box(extents=[20, 8, 5]),
            lambda p: (np.abs(p[:, 0]) <= 10) & (np.abs(p[:, 1]) <= 4) & (np.abs(p[:, 2]) <= 2.5)),
    "ball": (lambda: trimesh.creation.icosphere(3, 6.0), lambda p: (p**2).sum(1) <= 36),
    "torus": (lambda: trimesh.creation.torus(10, 3),
              lambda p: (np.hypot(p[:, 0], p[:, 1]) - 10) ** 2 + p[:, 2] ** 2 <= 9),
}


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_fit_covers_the_volume(tmp_path, name: str) -> None:
    """32 spheres cover ≥ 96% of the solid with ≤ 42% of their union outside it (measured:
    box 0.975 / 0.31, ball 0.972 / 0.18, torus 0.985 / 0.39)."""
    make, inside = SHAPES[name]
    mesh = make()
    path = tmp_path / f"{name}.stl"
    mesh.export(path)
    pts, pitch = mesh_interior(path)
    c, r = fit_spheres(pts, 32, pitch)
    assert c.shape == (32, 3) and np.all(r > 0)
    lo, hi = mesh.bounds
    p = np.random.default_rng(0).uniform(lo - 3, hi + 3, (30000, 3))
    ins = inside(p)
    union = (((p[:, None] - c[None]) ** 2).sum(-1) <= r**2).any(1)
    assert union[ins].mean() >= 0.96
    assert (union & ~ins).sum() / union.sum() <= 0.42


@pytest.mark.parametrize("fmt", ["stl", "obj", "ply", "glb"])
def test_formats_load_the_same_solid(tmp_path, fmt: str) -> None:
    path = tmp_path / f"box.{fmt}"
    trimesh.creation.box(extents=[4, 2, 1]).export(path)
    pts, pitch = mesh_interior(path)
    assert abs(len(pts) * pitch**3 - 8.0) / 8.0 < 0.25  # voxel volume of the 4×2×1 box


def test_open_mesh_needs_the_hull_fallback(tmp_path) -> None:
    m = trimesh.creation.box(extents=[2, 2, 2])
    m.update_faces(np.arange(len(m.faces) - 2))  # drop two triangles: not closed
    path = tmp_path / "open.stl"
    m.export(path)
    with pytest.raises(UnsupportedMesh, match="not closed"):
        mesh_interior(path)
    pts, _ = mesh_interior(path, fill="hull")
    assert len(pts) > 0


def test_bad_mesh_files(tmp_path) -> None:
    (tmp_path / "junk.stl").write_text("solid nothing\nendsolid\n")
    with pytest.raises(UnsupportedMesh):
        mesh_interior(tmp_path / "junk.stl")
    with pytest.raises(UnsupportedMesh, match="unsupported format"):
        mesh_interior(tmp_path / "model.fbx")
    with pytest.raises(UnsupportedMesh, match="no such file"):
        mesh_interior(tmp_path / "none.obj")


def test_rigid_and_per_sphere_updates() -> None:
    s = SphereSet(np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]]), np.array([0.5, 1.0]))
    q = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # 90° about z (east → north)
    w = s.placed([10.0, 20.0, 30.0], q, 2.0)
    assert np.allclose(w, [[10.0, 22.0, 30.0, 1.0], [6.0, 20.0, 30.0, 2.0]])
    moved = s.updated(1, [0.0, 0.0, 5.0], 0.25)
    assert np.allclose(moved.placed()[1], [0.0, 0.0, 5.0, 0.25]) and np.allclose(s.placed()[1], [0, 2, 0, 1])
    assert np.allclose(quaternion_matrix([2.0, 0, 0, 0]), np.eye(3))
    for bad in (lambda: s.placed(scale=0), lambda: s.updated(5), lambda: quaternion_matrix([0, 0, 0, 0]),
                lambda: fit_spheres(np.zeros((0, 3))), lambda: fit_spheres(np.zeros((5, 3)), 0)):
        with pytest.raises(ValueError):
            bad()
