"""``terrashade render`` (issue 17): render scenes, their animation, the showcase, outputs and errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from terrashade.service.jobs import views
from tests.clirun import run
from tests.rasters import write_tif
from tests.terrain import fractal

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def dem(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("render")
    h = (fractal(np.random.default_rng(5), 96) * 0.3 + 500.0).astype(np.float32)
    return write_tif(d / "dem.tif", h, res=10.0)


def _lonlat(dem: Path, x: float, y: float) -> tuple[float, float]:
    """Degrees of the point x, y metres from the DEM's centre."""
    import rasterio
    from rasterio.warp import transform

    with rasterio.open(dem) as ds:
        cx = ds.bounds.left + (ds.bounds.right - ds.bounds.left) / 2 + x
        cy = ds.bounds.bottom + (ds.bounds.top - ds.bounds.bottom) / 2 + y
        lon, lat = transform(ds.crs, "EPSG:4326", [cx], [cy])
    return lon[0], lat[0]


def _scene(dem: Path, folder: Path) -> Path:
    lon, lat = _lonlat(dem, 0.0, 0.0)
    lon2, lat2 = _lonlat(dem, 40.0, 0.0)
    clon, clat = _lonlat(dem, -250.0, -250.0)
    doc = {"blockers": [
        {"kind": "sphere", "id": "ball", "lon": lon, "lat": lat, "height_m": 900.0, "radius_m": 25.0,
         "material": {"albedo": [0.8, 0.2, 0.1], "specular": [0.1, 0.1, 0.1], "phong_exponent": 20},
         "keyframes": [{"t": 0.0}, {"t": 1.0, "lon": lon2, "lat": lat2, "height_m": 950.0}]},
        {"kind": "mesh", "id": "pair", "lon": lon, "lat": lat, "height_m": 860.0,
         "spheres": [[-60.0, 0.0, 0.0, 10.0], [-80.0, 0.0, 0.0, 10.0]],
         "sphere_keys": [{"t": 0.0, "index": 1, "radius": 10.0}, {"t": 1.0, "index": 1, "radius": 20.0}]}],
        "camera": [{"t": 0.0, "lon": clon, "lat": clat, "height_m": 1000.0,
                    "look_at": {"lon": lon, "lat": lat, "height_m": 860.0}}],
        "fps": 4, "duration_s": 1.0}
    p = folder / "scene.json"
    p.write_text(json.dumps(doc))
    return p


def test_animation_interpolates_poses_spheres_and_cameras() -> None:
    b = views.RenderBlocker.model_validate({
        "kind": "mesh", "lon": 10.0, "lat": 45.0, "height_m": 100.0, "spheres": [[0, 0, 0, 1.0], [1, 0, 0, 1.0]],
        "keyframes": [{"t": 0.0, "height_m": 100.0}, {"t": 2.0, "height_m": 200.0, "orientation": [0, 0, 0, 1]}],
        "sphere_keys": [{"t": 1.0, "index": 1, "centre": [3, 0, 0]}]})
    p = views.pose_at(b, 1.0)
    assert p["height_m"] == pytest.approx(150.0) and p["lon"] == 10.0
    assert np.allclose(p["orientation"], [2**-0.5, 0, 0, 2**-0.5])  # from the base pose at t = 0
    assert views.pose_at(b, 5.0)["orientation"] == [0, 0, 0, 1]  # held after the last key
    s = views.spheres_at(b, np.asarray(b.spheres), 0.5)
    assert np.allclose(s[1], [2, 0, 0, 1.0]) and np.allclose(s[0], [0, 0, 0, 1])
    q = views._lerp([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], 0.5)
    assert np.allclose(q, [2**-0.5, 0, 0, 2**-0.5])
    keys = [views.CameraKey(t=0, lon=0, lat=0, height_m=10, heading_deg=350),
            views.CameraKey(t=1, lon=1, lat=0, height_m=20, heading_deg=10)]
    c = views.camera_at(keys, 0.5)
    assert c.lon == pytest.approx(0.5) and c.heading_deg == pytest.approx(0.0) and c.height_m == pytest.approx(15)


def test_render_a_scene_to_a_frame_a_sequence_and_a_video(dem, tmp_path, capsys) -> None:
    import imageio_ffmpeg

    from terrashade.tiles.images import read_oiio

    scene = _scene(dem, tmp_path)
    png = tmp_path / "f.png"
    code, out, err = run(capsys, "render", str(dem), "--scene", str(scene), "-o", str(png), "--size", "64x40", "-q")
    assert code == 0, err
    px, _, _ = read_oiio(png)
    assert px.shape[0] == 40 and px.shape[1] == 64 or px.shape[-2:] == (40, 64)
    exr = tmp_path / "f.exr"
    assert run(capsys, "render", str(dem), "--scene", str(scene), "-o", str(exr), "--size", "64x40", "--frames",
               "4:4", "-q")[0] == 0
    lin, _, _ = read_oiio(exr)
    assert np.isfinite(lin).all() and lin.max() > 0
    seq = tmp_path / "frames"
    assert run(capsys, "render", str(dem), "--scene", str(scene), "-o", str(seq), "--size", "32x20", "-q")[0] == 0
    assert sorted(p.name for p in seq.iterdir()) == [f"frame_{i:05d}.png" for i in range(5)]
    mp4 = tmp_path / "clip.mp4"
    code, out, err = run(capsys, "render", str(dem), "--scene", str(scene), "-o", str(mp4), "--size", "32x20",
                         "--frames", "0:2", "-q")
    assert code == 0, err
    gen = imageio_ffmpeg.read_frames(str(mp4))
    meta = next(gen)
    assert meta["size"] == (32, 20) and sum(1 for _ in gen) == 3


def test_render_from_a_camera_option(dem, tmp_path, capsys) -> None:
    clon, clat = _lonlat(dem, 0.0, -300.0)
    out = tmp_path / "cam.png"
    code, _, err = run(capsys, "render", str(dem), f"--camera={clon},{clat},900", "--heading", "0", "--pitch",
                       "-30", "-o", str(out), "--size", "48x32", "-q", "--sky", "uniform", "--sun-elevation", "30",
                       "--sun-azimuth", "200")
    assert code == 0 and out.is_file(), err


@pytest.mark.parametrize("args, words", [
    (["--size", "9x9"], "--size"),
    (["--frames", "0:3"], "one frame"),
    (["--camera", "1,2"], "LON,LAT,H"),
    (["--look-at", "1,2,3"], "--camera"),
])
def test_render_refuses_bad_options(dem, tmp_path, capsys, args, words) -> None:
    code, out, err = run(capsys, "render", str(dem), "--scene", str(_scene(dem, tmp_path)), "-o",
                         str(tmp_path / "x.png"), "-q", *args)
    assert code in (2, 3) and words in err and "Traceback" not in err
    assert not (tmp_path / "x.png").exists()


def test_render_refuses_a_camera_under_the_terrain_or_aimed_twice(dem, tmp_path, capsys) -> None:
    """Issue 29: the terrain here is 756-846 m; a camera at 700 m is refused with its depth, and a look-at
    with a heading or pitch is refused (one of them was silently ignored)."""
    clon, clat = _lonlat(dem, 0.0, -300.0)
    lon, lat = _lonlat(dem, 0.0, 0.0)
    out = tmp_path / "x.png"
    code, _, err = run(capsys, "render", str(dem), f"--camera={clon},{clat},700", "-o", str(out), "-q")
    assert code == 3 and "under the terrain" in err and "Traceback" not in err and not out.exists()
    code, _, err = run(capsys, "render", str(dem), f"--camera={clon},{clat},900", f"--look-at={lon},{lat},800",
                       "--heading", "10", "-o", str(out), "-q")
    assert code in (2, 3) and "--look-at" in err and not out.exists()
    with pytest.raises(ValueError, match="not both"):
        views.CameraKey(lon=0, lat=0, height_m=10, pitch_deg=-10, look_at={"lon": 0, "lat": 0.01, "height_m": 0})


def test_render_refuses_bad_scenes(dem, tmp_path, capsys) -> None:
    p = tmp_path / "bad.json"
    for doc, words in (({"blockers": [{"kind": "sphere", "lon": 0, "lat": 0, "height_m": 0}]}, "radius_m"),
                       ({"blockers": [], "camera": [{"lon": 0, "lat": 0, "height_m": 0, "fov_deg": 500}]}, "fov"),
                       ({"blockers": []}, "no camera")):
        p.write_text(json.dumps(doc))
        code, _, err = run(capsys, "render", str(dem), "--scene", str(p), "-o", str(tmp_path / "y.png"), "-q")
        assert code == 3 and words in err and "Traceback" not in err, err
    plain = write_tif(tmp_path / "plain.tif", np.zeros((16, 16), np.float32), crs=None)
    code, _, err = run(capsys, "render", str(plain), "--camera", "0,0,10", "-o", str(tmp_path / "z.png"), "-q")
    assert code == 3 and "georeferenced" in err


def test_the_showcase_scenes_build_with_the_talks_sphere_counts(tmp_path) -> None:
    from terrashade.service.jobs import frames, showcase

    for name, count in (("wrecking-ball", 402), ("whale", 50), ("cone-man", 25)):
        path = showcase.build(name, tmp_path / name)
        doc = views.RenderDocument.model_validate(json.loads(path.read_text()))
        items = frames.bodies(doc, path.parent)
        assert sum(len(b.spheres) for b in items) == count, name
        assert doc.frame_count > 24 and doc.camera


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cone-man", "whale", "wrecking-ball"])
def test_every_showcase_frame_has_finite_non_negative_radiance(name, cl_backend, tmp_path) -> None:
    """Issue 29 D1: every frame of every showcase, linear (as its EXR holds it), low sun and a clear sky:
    no negative or non-finite radiance (the Wrecking Ball's frame 64 had 26 pixels at -0.0042)."""
    from terrashade.compute.pipeline.params import TerrainParams
    from terrashade.compute.render.frame import FrameRenderer
    from terrashade.compute.shading.lighting import Lighting, cie_sky
    from terrashade.compute.shading.shade import Material
    from terrashade.compute.shading.sun import SunPosition
    from terrashade.service.jobs import frames, showcase
    from terrashade.tiles.raster import DemReader

    path = showcase.build(name, tmp_path)
    doc = views.RenderDocument.model_validate(json.loads(path.read_text()))
    with DemReader(tmp_path / "dem.tif") as r:
        place = frames.raster_place(r)
    items = frames.bodies(doc, tmp_path)
    sun = SunPosition(300.0, 12.0)
    ren = FrameRenderer(place.heights, place.grid, Lighting(cie_sky(12, sun, 0.25), sun, np.ones(3)),
                        Material(albedo=(0.3, 0.38, 0.22)), TerrainParams(directions=16), cl_backend.runtime)
    worst = np.inf
    for t in frames.frame_times(doc, None):
        f = ren.render(frames.camera_of(views.camera_at(doc.camera, t), place, (160, 90)),
                       frames.scene_at(items, place, t))
        assert np.isfinite(f.rgb).all(), (name, t)
        worst = min(worst, float(f.rgb.min()))
    assert worst >= 0.0, (name, worst)


@pytest.mark.slow
def test_a_showcase_renders_to_a_clip(tmp_path, capsys) -> None:
    out = tmp_path / "cone.mp4"
    code, stdout, err = run(capsys, "render", "--showcase", "cone-man", "--workdir", str(tmp_path / "w"), "-o",
                            str(out), "--size", "160x90", "--frames", "0:5", "-q")
    assert code == 0 and out.stat().st_size > 1000, err
    assert "6 frames" in stdout


def test_a_sequence_never_replaces_a_folder_of_other_files(dem, tmp_path, capsys) -> None:
    keep = tmp_path / "docs"
    keep.mkdir()
    (keep / "thesis.tex").write_text("precious")
    code, _, err = run(capsys, "render", str(dem), "--scene", str(_scene(dem, tmp_path)), "-o", str(keep), "-q",
                       "--size", "32x20")
    assert code == 3 and "not a folder of frame" in err and (keep / "thesis.tex").read_text() == "precious"


def test_render_a_tile_store_layer_and_its_blockers(tmp_path, capsys) -> None:
    store = tmp_path / "t.sqlite"
    assert run(capsys, "ingest", "--demo", "--store", str(store), "--layer", "sierra", "--zooms", "10-11")[0] == 0
    scene = tmp_path / "ball.json"
    scene.write_text(json.dumps({"blockers": [{"kind": "sphere", "lon": -119.25, "lat": 37.44, "height_m": 3300,
                                               "radius_m": 150}]}))
    out = tmp_path / "v.png"
    argv = ["render", "--store", str(store), "--layer", "sierra", "--camera=-119.27,37.43,3800",
            "--look-at=-119.25,37.44,3000", "-o", str(out), "--size", "48x32", "--range", "3000", "--directions", "8",
            "-q"]
    code, stdout, err = run(capsys, *argv, "--scene", str(scene))
    assert code == 0 and out.is_file() and "1 blockers" in stdout, err
    code, _, err = run(capsys, *[a for a in argv if a not in ("--layer", "sierra")])
    assert code in (2, 3) and "--layer" in err


def test_render_refuses_mesh_files_that_refer_to_other_files(dem, tmp_path, capsys) -> None:
    lon, lat = _lonlat(dem, 0.0, 0.0)
    (tmp_path / "m.obj").write_text("mtllib ../../secret.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "m.xyz").write_text("0 0 0\n")
    for name, words in (("m.obj", "refer to other files"), ("m.xyz", "not one of"), ("gone.ply", "no such file")):
        doc = {"blockers": [{"kind": "mesh", "lon": lon, "lat": lat, "height_m": 600.0, "mesh_file": name,
                             "spheres": [[0, 0, 0, 1.0]]}],
               "camera": [{"lon": lon, "lat": lat, "height_m": 900.0, "pitch_deg": -60}]}
        p = tmp_path / "s.json"
        p.write_text(json.dumps(doc))
        code, _, err = run(capsys, "render", str(dem), "--scene", str(p), "-o", str(tmp_path / "o.png"), "-q",
                           "--size", "32x20")
        assert code == 3 and words in err and "Traceback" not in err, (name, err)
