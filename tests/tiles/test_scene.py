"""Blocker scene files: schema, coordinates, errors naming the entry."""

from __future__ import annotations

import json

import numpy as np
import pytest

from terrashade.tiles.raster import DemReader
from terrashade.tiles.scene import UnsupportedScene, load_scene, spheres_local
from tests.rasters import write_tif


@pytest.fixture
def dem(tmp_path):
    return write_tif(tmp_path / "d.tif", np.zeros((50, 60), np.float32), origin=(500000.0, 4000000.0), res=10.0)


def scene(tmp_path, doc) -> object:
    p = tmp_path / "s.json"
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return p


def test_dem_crs_coordinates_to_pixels(tmp_path, dem) -> None:
    p = scene(tmp_path, {"spheres": [{"center": [500105.0, 3999795.0, 40.0], "radius": 5}]})
    with DemReader(dem) as r:
        s = load_scene(p, r)
    assert np.allclose(s, [[20.0, 10.0, 40.0, 5.0]])  # row 20, col 10 (pixel centres at integers)


def test_lonlat_coordinates(tmp_path, dem) -> None:
    from rasterio.warp import transform

    lon, lat = transform("EPSG:32611", "EPSG:4326", [500105.0], [3999795.0])
    p = scene(tmp_path, {"crs": "EPSG:4979", "spheres": [{"center": [lon[0], lat[0], 40.0], "radius": 5}]})
    with DemReader(dem) as r:
        s = load_scene(p, r)
    assert np.allclose(s[0, :2], [20.0, 10.0], atol=1e-6)


def test_local_frame(tmp_path, dem) -> None:
    from terrashade.compute.geometry import Grid

    with DemReader(dem) as r:
        grid = Grid.from_spacing(r.dx, r.dy)
    loc = spheres_local(np.array([[24.5, 29.5, 7.0, 2.0], [-3.0, 29.5, 0.0, 1.0]]), grid, (0, 0), (50, 60))
    assert np.allclose(loc[0], [0.0, 0.0, 7.0, 2.0], atol=1e-6)  # the raster's centre
    assert loc[1, 1] == pytest.approx(grid.ys[0] + 3 * 10.0 * 0.9996 ** -1, rel=1e-3)  # above row 0


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ("{not json", "not valid JSON"),
        ([1, 2], "top level must be an object"),
        ({"spheres": {}}, "'spheres' must be a list"),
        ({"spheres": [], "lights": []}, "unknown key"),
        ({"meshes": [{"path": "a.stl"}]}, r"meshes\[0\]: must be an object with at least"),
        ({"meshes": [{"path": "a.stl", "position": [0, 0, 0], "scale": -1}]}, r"meshes\[0\]: 'scale'"),
        ({"meshes": [{"path": "a.stl", "position": [0, 0, 0], "orientation": [0, 0, 0, 0]}]}, "quaternion"),
        ({"meshes": [{"path": "a.stl", "position": [0, 0, 0], "spheres": 0}]}, r"'spheres' must be an integer"),
        ({"meshes": [{"path": "a.stl", "position": [0, 0, 0], "updates": [{"sphere": 99, "radius": 1}]}]},
         r"updates\[0\]: 'sphere' must be an index"),
        ({"spheres": [{"center": [0, 0], "radius": 1}]}, r"spheres\[0\]: 'center'"),
        ({"spheres": [{"center": [0, 0, 0], "radius": 1}, {"center": [0, 0, 0], "radius": -2}]},
         r"spheres\[1\].*radius positive"),
        ({"spheres": [{"center": [0, 0, 0], "radius": "big"}]}, r"spheres\[0\]: 'radius'"),
        ({"spheres": [{"centre": [0, 0, 0], "radius": 1}]}, r"spheres\[0\]: must be an object"),
        ({"crs": "EPSG:999999", "spheres": [{"center": [0, 0, 0], "radius": 1}]}, "unknown crs"),
    ],
)
def test_bad_scenes(tmp_path, dem, doc, match: str) -> None:
    with DemReader(dem) as r, pytest.raises(UnsupportedScene, match=match):
        load_scene(scene(tmp_path, doc), r)


def test_too_many_spheres(tmp_path, dem, monkeypatch) -> None:
    from terrashade.tiles import scene as mod

    monkeypatch.setattr(mod, "MAX_SPHERES", 2)
    doc = {"spheres": [{"center": [0, 0, 0], "radius": 1}] * 3}
    with DemReader(dem) as r, pytest.raises(UnsupportedScene, match="exceed the limit of 2"):
        load_scene(scene(tmp_path, doc), r)
