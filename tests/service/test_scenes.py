"""One blocker schema for both edges: a CLI scene file is the HTTP body ({"blockers": [...]}, lon/lat/
height_m), validated by the same model; the first scene form still reads, with a deprecation note."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from terrashade.service.jobs import blockers as bl
from terrashade.service.jobs.scenes import scene_spheres
from terrashade.tiles import demo_dem
from terrashade.tiles.raster import DemReader
from tests.service.conftest import AUTH

SPHERE = {"id": "s", "lon": -119.25, "lat": 37.45, "height_m": 3200.0, "radius_m": 40.0}


@pytest.fixture(scope="module")
def dem():
    with DemReader(demo_dem()) as r:
        yield r


def _scene(tmp_path, doc: dict, name: str = "scene.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def test_a_scene_in_the_http_form_places_spheres_as_the_first_form_does(tmp_path, dem, caplog) -> None:
    new = scene_spheres(_scene(tmp_path, {"blockers": [SPHERE]}), dem)
    with caplog.at_level(logging.WARNING, logger="terrashade"):
        old = scene_spheres(_scene(tmp_path, {"crs": "EPSG:4979", "spheres": [
            {"center": [SPHERE["lon"], SPHERE["lat"], SPHERE["height_m"]], "radius": SPHERE["radius_m"]}]}, "old.json"),
            dem)
    assert "deprecated" in caplog.text
    np.testing.assert_allclose(new, old, rtol=0, atol=1e-9)
    assert new.shape == (1, 4) and new[0, 2] == 3200.0 and new[0, 3] == 40.0


def test_a_mesh_blocker_in_a_scene_is_placed_as_over_http(tmp_path, dem) -> None:
    q = [np.cos(np.pi / 8), 0.0, 0.0, np.sin(np.pi / 8)]
    mesh = {"id": "m", "kind": "mesh", "lon": -119.25, "lat": 37.45, "height_m": 3000.0, "orientation": q,
            "scale": 2.0, "spheres": [[0, 0, 0, 5.0], [30.0, 0, 10.0, 4.0]]}
    pix = scene_spheres(_scene(tmp_path, {"blockers": [mesh]}), dem)
    flat = bl.flatten([bl.check(mesh)])  # what the HTTP side stores and shades
    assert len(pix) == len(flat) == 2
    assert [p[2] for p in pix] == pytest.approx([s["height_m"] for s in flat])
    assert [p[3] for p in pix] == pytest.approx([10.0, 8.0])
    row_dist = np.hypot(*(pix[1, :2] - pix[0, :2])) * float(dem.dx.mean())
    assert row_dist == pytest.approx(np.hypot(60.0, 0.0), rel=0.02)  # 30 m x scale 2 apart on the ground


def test_scene_mesh_files_are_fitted_and_stay_in_the_scene_folder(tmp_path, dem) -> None:
    import trimesh

    (tmp_path / "box.stl").write_bytes(trimesh.creation.box(extents=(20.0, 4.0, 4.0)).export(file_type="stl"))
    entry = {"kind": "mesh", "lon": -119.25, "lat": 37.45, "height_m": 3000.0, "mesh_file": "box.stl",
             "sphere_count": 6, "sphere_updates": [{"index": 0, "radius": 3.0}]}
    pix = scene_spheres(_scene(tmp_path, {"blockers": [entry]}), dem)
    assert pix.shape == (6, 4) and pix[0, 3] == 3.0
    outside = tmp_path / "sub"
    outside.mkdir()
    p = _scene(outside, {"blockers": [{**entry, "mesh_file": "../box.stl"}]})
    with pytest.raises(Exception, match="leaves the scene's folder"):
        scene_spheres(p, dem)
    assert len(scene_spheres(p, dem, allow_external=True)) == 6


@pytest.mark.parametrize(("bad", "field"), [
    ({"blockers": [{**SPHERE, "lat": 89.0}]}, "lat"),
    ({"blockers": [{**SPHERE, "colour": "red"}]}, "unknown field"),
    ({"blockers": [{"kind": "mesh", "lon": 0, "lat": 0, "height_m": 0}]}, "either spheres"),
    ({"blockers": [SPHERE], "spheres": []}, "unknown field"),
])
def test_scene_errors_are_the_models_errors(tmp_path, dem, bad, field) -> None:
    with pytest.raises(bl.BlockerError, match=field):
        scene_spheres(_scene(tmp_path, bad), dem)


def test_the_http_body_is_the_same_model_and_refuses_mesh_files(client) -> None:
    spec = client.get("/openapi.json").json()
    body = spec["paths"]["/layers/{layer}/blockers"]["put"]["requestBody"]["content"]["application/json"]["schema"]
    assert body["$ref"].endswith("/BlockerDocument")
    r = client.put("/layers/sierra/blockers", headers=AUTH, json={"blockers": [
        {"kind": "mesh", "lon": -119.25, "lat": 37.45, "height_m": 3000.0, "mesh_file": "/etc/passwd"}]})
    assert r.status_code == 422 and "mesh_file" in r.text  # a field of scene files only: unknown over HTTP
    r = client.put("/layers/sierra/blockers", headers=AUTH, json={"blockers": [SPHERE]})
    assert r.status_code == 200 and client.get("/layers/sierra/blockers").json()["blockers"] == [
        {"kind": "sphere", **SPHERE}]
    assert client.put("/layers/sierra/blockers", headers=AUTH, json={"blockers": []}).status_code == 200
