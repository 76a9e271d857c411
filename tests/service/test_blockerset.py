"""Blocker sets: validation, placement on the ellipsoid, edits, footprints."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geographiclib.geodesic import Geodesic

from terrashade.service.jobs import blockers as bs


def test_a_sphere_is_checked_and_kept() -> None:
    b = bs.check({"lon": 11.0, "lat": 47.0, "height_m": 900, "radius_m": 5})
    assert b["kind"] == "sphere" and len(b["id"]) == 12
    assert bs.flatten([b]) == [{"lon": 11.0, "lat": 47.0, "height_m": 900.0, "radius_m": 5.0}]


@pytest.mark.parametrize("bad,field", [
    ({"lon": 200, "lat": 0, "height_m": 0, "radius_m": 1}, "lon"),
    ({"lon": 0, "lat": 89, "height_m": 0, "radius_m": 1}, "lat"),
    ({"lon": 0, "lat": 0, "height_m": float("nan"), "radius_m": 1}, "height_m"),
    ({"lon": 0, "lat": 0, "height_m": 0, "radius_m": 0}, "radius_m"),
    ({"lon": 0, "lat": 0, "height_m": 0, "radius_m": 1, "colour": "red"}, "unknown"),
    ({"kind": "cube", "lon": 0, "lat": 0, "height_m": 0}, "kind"),
    ({"kind": "mesh", "lon": 0, "lat": 0, "height_m": 0, "spheres": [[0, 0, 0, -1]]}, "r > 0"),
    ({"kind": "mesh", "lon": 0, "lat": 0, "height_m": 0, "spheres": [[0, 0, 0, 1]], "orientation": [0, 0, 0, 0]},
     "quaternion"),
])
def test_bad_blockers_name_the_field(bad, field) -> None:
    with pytest.raises(bs.BlockerError, match=field):
        bs.check(bad)


def test_mesh_spheres_are_placed_with_orientation_and_scale() -> None:
    """A sphere 100 m along the mesh's x axis, the mesh yawed 90° counter-clockwise (x → north)."""
    q = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]
    b = bs.check({"kind": "mesh", "lon": 11.0, "lat": 47.0, "height_m": 1000, "orientation": q, "scale": 2.0,
                  "spheres": [[50.0, 0.0, 10.0, 3.0]]})
    (s,) = bs.flatten([b])
    g = Geodesic.WGS84.Inverse(47.0, 11.0, s["lat"], s["lon"])
    assert g["s12"] == pytest.approx(100.0, abs=1e-6)
    assert abs(((g["azi1"] + 180) % 360) - 180) < 1e-6  # due north
    assert s["height_m"] == pytest.approx(1020.0) and s["radius_m"] == pytest.approx(6.0)


def test_edits() -> None:
    b = bs.check({"id": "a", "lon": 11.0, "lat": 47.0, "height_m": 900, "radius_m": 5})
    moved = bs.patch(b, {"translate_m": [0.0, 1000.0, 50.0]})
    g = Geodesic.WGS84.Inverse(47.0, 11.0, moved["lat"], moved["lon"])
    assert g["s12"] == pytest.approx(1000.0, abs=1e-6) and moved["height_m"] == 950.0 and moved["id"] == "a"
    with pytest.raises(bs.BlockerError, match="mesh"):
        bs.patch(b, {"sphere_updates": [{"index": 0, "radius": 1.0}]})
    m = bs.check({"id": "m", "kind": "mesh", "lon": 11.0, "lat": 47.0, "height_m": 900,
                  "spheres": [[0, 0, 0, 1], [5, 0, 0, 1]]})
    m2 = bs.patch(m, {"sphere_updates": [{"index": 1, "centre": [6, 0, 0], "radius": 2.0}]})
    assert m2["spheres"][1] == [6.0, 0.0, 0.0, 2.0]
    with pytest.raises(bs.BlockerError, match="outside"):
        bs.patch(m, {"sphere_updates": [{"index": 7, "radius": 2.0}]})


def test_footprints_reach_fifty_radii() -> None:
    from terrashade.compute.blockers.spheres import SIN_MIN
    from terrashade.tiles import grid

    b = bs.check({"lon": 11.0, "lat": 47.0, "height_m": 900, "radius_m": 10})
    (box,) = bs.footprints([b])
    reach = 10 / SIN_MIN
    # the box is at least the reach on the ground in every direction
    r, c = grid.lonlat_to_global_pixel(0, np.array([11.0]), np.array([47.0]))
    width_ground = (box[2] - box[0]) * math.cos(math.radians(47.0))
    assert width_ground >= 2 * reach and box[0] < (c[0] * grid.pixel_size_m(0) - grid.ORIGIN_SHIFT) < box[2]


def test_fit_mesh(tmp_path) -> None:
    import trimesh

    p = tmp_path / "box.stl"
    p.write_bytes(trimesh.creation.box(extents=(20.0, 4.0, 4.0)).export(file_type="stl"))
    s = np.array(bs.fit_mesh(str(p), 6))
    assert s.shape == (6, 4) and np.all(s[:, 3] > 0) and np.ptp(s[:, 0]) > 10
    with pytest.raises(bs.BlockerError, match="sphere_count"):
        bs.fit_mesh(str(p), 0)
