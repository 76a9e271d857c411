"""The terrashade command line, end to end: products, bad input, exit codes, windows."""

from __future__ import annotations

import ast
import json
import re

import numpy as np
import pytest
import rasterio

from terrashade.compute.errors import InvalidParameter
from terrashade.service import cli
from terrashade.service.jobs import windows
from tests.clirun import run
from tests.conftest import window_budget_mb
from tests.rasters import write_tif
from tests.terrain import fractal


@pytest.fixture
def dem(tmp_path):
    h = fractal(np.random.default_rng(3), 96).astype(np.float32)
    h[40:44, 50:53] = -9999
    return write_tif(tmp_path / "dem.tif", h, nodata=-9999)


@pytest.mark.parametrize(("product", "bands"), [("svf", 1), ("ao", 1), ("horizon", 8), ("logvis", 16), ("vis", 16)])
def test_products(capsys, tmp_path, dem, product: str, bands: int) -> None:
    out = tmp_path / f"{product}.tif"
    code, stdout, _ = run(capsys, "shade", str(dem), "-o", str(out), "--product", product, "--directions", "8",
                          "--backend", "numpy", "-q")
    assert code == 0 and "wrote" in stdout
    with rasterio.open(out) as ds, rasterio.open(dem) as src:
        assert ds.count == bands and ds.transform == src.transform and ds.crs == src.crs
        a = ds.read()
    assert np.all(np.isnan(a[:, 40:44, 50:53])) and np.isfinite(a[:, :40]).all()
    if product in ("svf", "ao"):
        assert 0.3 < np.nanmin(a) and np.nanmax(a) <= 1.0 + 1e-6


def test_opencl_matches_numpy_through_the_cli(capsys, tmp_path, dem) -> None:
    from tests.conftest import OPENCL_DEVICES

    if not OPENCL_DEVICES:
        pytest.skip("no OpenCL device (install pyopencl[pocl])")
    for b in ("numpy", "opencl"):
        assert run(capsys, "shade", str(dem), "-o", str(tmp_path / f"{b}.tif"), "--backend", b, "-q")[0] == 0
    a, c = (rasterio.open(tmp_path / f"{b}.tif").read(1) for b in ("numpy", "opencl"))
    assert np.nanmax(np.abs(a - c)) < 1e-5


def test_windows_have_no_seams(capsys, tmp_path, monkeypatch, caplog) -> None:
    """A small memory budget forces windows; the pixel march out to R with an aligned halo of R is
    identical to the whole raster; the line march differs only at the level of interpolation (its
    1-D pyramids start where each window does). The exact sweep: test_horizon.py::test_windows_*."""
    dem = write_tif(tmp_path / "big.tif", fractal(np.random.default_rng(8), 200).astype(np.float32))
    args = ["--backend", "numpy", "--horizon", "multires", "--march", "pixels", "--radius", "600",
            "--directions", "8", "-q"]
    whole = tmp_path / "whole.tif"
    assert run(capsys, "shade", str(dem), "-o", str(whole), *args)[0] == 0
    # 2 MiB for the windows: ~90 px, a 20 + 16-px halo, aligned to 16 px
    monkeypatch.setenv("TERRASHADE_MEMORY_MB", window_budget_mb(2))
    tiled = tmp_path / "tiled.tif"
    with caplog.at_level("INFO", logger="terrashade"):
        assert run(capsys, "shade", str(dem), "-o", str(tiled), *args)[0] == 0
    assert re.search(r"\b([2-9]|\d\d+) windows", caplog.text)
    assert np.allclose(rasterio.open(whole).read(), rasterio.open(tiled).read(), equal_nan=True, atol=1e-9)
    for extra in (["--horizon", "multires", "--march", "lines"],):
        a = ["--backend", "numpy", "--radius", "600", "--directions", "8", "-q", *extra]
        monkeypatch.delenv("TERRASHADE_MEMORY_MB")
        assert run(capsys, "shade", str(dem), "-o", str(whole), *a)[0] == 0
        monkeypatch.setenv("TERRASHADE_MEMORY_MB", window_budget_mb(2))
        assert run(capsys, "shade", str(dem), "-o", str(tiled), *a)[0] == 0
        d = np.abs(rasterio.open(whole).read(1) - rasterio.open(tiled).read(1))
        assert d.mean() < 2e-3 and d.max() < 0.03, extra  # svf: invisible at 8 bits (1/255 = 0.004)


def test_plan_windows_cover_everything() -> None:
    ws = windows.plan_windows((250, 130), 100, 100 * 100 * 100, 10)
    cover = np.zeros((250, 130), int)
    for w in ws:
        r0, r1, c0, c1 = w.core
        cover[r0:r1, c0:c1] += 1
        p = w.padded
        assert p[0] <= r0 and p[1] >= r1 and p[2] <= c0 and p[3] >= c1
    assert np.all(cover == 1) and len(ws) > 1
    with pytest.raises(InvalidParameter, match="memory budget"):
        windows.plan_windows((5000, 5000), 100, 100 * 100 * 100, 200)


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (["--directions", "0"], 2, "directions"),  # a usage error: argparse's positive_int
        (["--directions", "100000"], 3, "directions"),
        (["--radius", "0"], 3, "radius"),
        (["--radius", "-30"], 3, "radius"),
        (["--radius", "nan"], 2, "radius"),  # not a finite number: usage
        (["--eps", "2"], 3, "eps"),
        (["--horizon", "multires", "--level-offset", "-1"], 3, "level offset"),
        (["--horizon", "multires", "--samples-per-octave", "99"], 3, "samples per octave"),
        (["--horizon", "multires", "--pyramid", "mean"], 2, "needs --march pixels"),  # options that do not go together
    ],
)
def test_bad_parameters(capsys, tmp_path, dem, args, code: int, message: str) -> None:
    out = tmp_path / "o.tif"
    c, _, err = run(capsys, "shade", str(dem), "-o", str(out), *args)
    assert c == code and message in err and "Traceback" not in err
    assert not out.exists()


def test_bad_inputs(capsys, tmp_path) -> None:
    junk = tmp_path / "junk.tif"
    junk.write_text("hello")
    nogeo = write_tif(tmp_path / "nogeo.tif", np.zeros((8, 8), np.float32), crs=None)
    allnan = write_tif(tmp_path / "nan.tif", np.full((8, 8), np.nan, np.float32))
    for path, message in ((junk, "cannot read DEM"), (tmp_path / "none.tif", "no such file"),
                          (nogeo, "--pixel-size"), (allnan, "every pixel is nodata")):
        out = tmp_path / "o.tif"
        c, _, err = run(capsys, "shade", str(path), "-o", str(out), "--backend", "numpy")
        assert c == 3 and message in err and "Traceback" not in err
        assert not out.exists() and not list(tmp_path.glob(".o.tif.*"))
    assert run(capsys, "shade", str(nogeo), "-o", str(tmp_path / "ok.tif"), "--pixel-size", "10", "-q",
               "--backend", "numpy")[0] == 0


def test_schedule_options_change_the_march(capsys, tmp_path, dem) -> None:
    outs = []
    for extra in ([], ["--samples-per-octave", "4", "--level-offset", "3"],
                  ["--march", "pixels", "--pyramid", "blend"]):
        out = tmp_path / f"m{len(outs)}.tif"
        code = run(capsys, "shade", str(dem), "-o", str(out), "--horizon", "multires", "--radius", "900",
                   "--backend", "numpy", "--directions", "8", "-q", *extra)[0]
        assert code == 0
        outs.append(rasterio.open(out).read(1))
    assert not np.allclose(outs[0], outs[1], equal_nan=True) and not np.allclose(outs[0], outs[2], equal_nan=True)
    assert np.nanmax(np.abs(outs[0] - outs[1])) < 0.05  # a different schedule, the same horizons roughly


def test_refuses_to_overwrite_input(capsys, dem) -> None:
    c, _, err = run(capsys, "shade", str(dem), "-o", str(dem))
    assert c == 2 and "overwrite the input" in err


def test_usage_errors(capsys) -> None:
    with pytest.raises(SystemExit) as e:
        cli.main(["shade", "--product", "nope", "x.tif", "-o", "y.tif"])
    assert e.value.code == 2
    with pytest.raises(SystemExit):
        cli.main(["shade", "x.tif"])  # no -o


def test_device_unavailable_exit_code(capsys, tmp_path, dem, monkeypatch) -> None:
    from terrashade.compute.runtime import opencl as cl_runtime

    monkeypatch.setattr(cl_runtime, "list_devices", lambda: [])
    c, _, err = run(capsys, "shade", str(dem), "-o", str(tmp_path / "o.tif"), "--backend", "opencl")
    assert c == 4 and "pyopencl[pocl]" in err


def test_devices_command(capsys) -> None:
    from tests.conftest import OPENCL_DEVICES

    code, out, _ = run(capsys, "devices")
    assert (code == 0 and "0:0" in out) if OPENCL_DEVICES else code == 4


def test_blockers_darken_and_match_across_backends(capsys, tmp_path, dem) -> None:
    from tests.conftest import OPENCL_DEVICES

    with rasterio.open(dem) as ds:
        x, y = ds.xy(48, 48)
        z = float(ds.read(1)[48, 48]) + 150.0
    s = tmp_path / "scene.json"
    s.write_text(json.dumps({"spheres": [{"center": [x, y, z], "radius": 60.0}]}))
    outs = {}
    for b in ["numpy", *(["opencl"] if OPENCL_DEVICES else [])]:
        for with_b in (False, True):
            out = tmp_path / f"{b}{with_b}.tif"
            extra = ["--blockers", str(s)] if with_b else []
            assert run(capsys, "shade", str(dem), "-o", str(out), "--product", "vis", "--vis-domain", "log",
                       "--backend", b, "-q", *extra)[0] == 0
            outs[b, with_b] = rasterio.open(out).read(1)  # the DC band: mean visibility
    dark = outs["numpy", False] - outs["numpy", True]
    assert dark[48, 48] > 0.05 and np.nanmin(dark) > -1e-9 and dark[0, 0] == pytest.approx(0.0, abs=1e-9)
    if OPENCL_DEVICES:
        assert np.nanmax(np.abs(outs["numpy", True] - outs["opencl", True])) < 1e-4


def test_buried_spheres_warn_and_go_on(capsys, tmp_path, dem) -> None:
    with rasterio.open(dem) as ds:
        x, y = ds.xy(20, 20)
        z = float(ds.read(1)[20, 20])
    s = tmp_path / "s.json"
    s.write_text(json.dumps({"spheres": [{"center": [x, y, z + 100], "radius": 10},
                                         {"center": [x, y, z - 50], "radius": 10}]}))
    c, out, err = run(capsys, "shade", str(dem), "-o", str(tmp_path / "o.tif"), "--product", "ao", "--blockers",
                      str(s), "--backend", "numpy", "-q")
    assert c == 0 and "1 sphere(s) lie entirely below the terrain" in err and "index 1" in err


def test_blockers_errors(capsys, tmp_path, dem) -> None:
    s = tmp_path / "bad.json"
    s.write_text(json.dumps({"spheres": [{"center": [0, 0, 0], "radius": 0}]}))
    c, _, err = run(capsys, "shade", str(dem), "-o", str(tmp_path / "o.tif"), "--product", "ao", "--blockers", str(s))
    assert c == 3 and "spheres[0]" in err and not (tmp_path / "o.tif").exists()
    c, _, err = run(capsys, "shade", str(dem), "-o", str(tmp_path / "o.tif"), "--product", "horizon",
                    "--blockers", str(s))
    assert c == 2 and "applies to the logvis, vis, ao, svf, shaded and transfer" in err


def test_points_command(capsys, tmp_path, dem) -> None:
    from tests.conftest import OPENCL_DEVICES

    with rasterio.open(dem) as ds:
        xy = [ds.xy(r, c) for r, c in ((10, 10), (30, 60), (80, 20))]
        z = [float(ds.read(1)[r, c]) + 2.0 for r, c in ((10, 10), (30, 60), (80, 20))]
    pts = tmp_path / "pts.json"
    pts.write_text(json.dumps({"points": [{"position": [x, y, zz], "normal": [0, 0, 1]}
                                          for (x, y), zz in zip(xy, z, strict=True)]}))
    res = {}
    for b in ["numpy", *(["opencl"] if OPENCL_DEVICES else [])]:
        out = tmp_path / f"{b}.json"
        code, stdout, _ = run(capsys, "points", str(dem), "--points", str(pts), "-o", str(out), "--backend", b)
        assert code == 0 and "3 points" in stdout
        doc = json.loads(out.read_text())
        assert len(doc["points"]) == 3 and len(doc["points"][0]["vis"]) == 16
        res[b] = np.array([q["ao"] for q in doc["points"]])
    assert np.all((res["numpy"] > 0.3) & (res["numpy"] <= 1.0 + 1e-6))
    if OPENCL_DEVICES:
        assert np.abs(res["numpy"] - res["opencl"]).max() < 1e-4


def test_points_under_the_terrain_warn(capsys, tmp_path, dem) -> None:
    with rasterio.open(dem) as ds:
        x, y = ds.xy(30, 60)
        h = float(ds.read(1)[30, 60])
    pts = tmp_path / "pts.json"
    pts.write_text(json.dumps({"points": [{"position": [x, y, h - 389.0], "normal": [0, 0, 1]},
                                          {"position": [x, y, h + 2.0], "normal": [0, 0, 1]}]}))
    out = tmp_path / "o.json"
    code, _, err = run(capsys, "points", str(dem), "--points", str(pts), "-o", str(out), "--backend", "numpy",
                       "--directions", "8")
    assert code == 0 and "1 point(s) lie more than 1 m under the terrain" in err, err
    doc = json.loads(out.read_text())
    assert doc["points"][0]["below_terrain_m"] == pytest.approx(389.0, abs=1.0)
    assert "below_terrain_m" not in doc["points"][1]


def test_points_bad_input(capsys, tmp_path, dem) -> None:
    pts = tmp_path / "pts.json"
    pts.write_text(json.dumps({"points": [{"position": [0, 0, 0], "normal": [0, 0, 0]}]}))
    c, _, err = run(capsys, "points", str(dem), "--points", str(pts), "-o", str(tmp_path / "o.json"))
    assert c == 3 and "points[0]" in err and not (tmp_path / "o.json").exists()


def test_mesh_blocker_through_the_cli(capsys, tmp_path, dem) -> None:
    """A box mesh hovering over the DEM darkens the ground under it like its spheres should."""
    import trimesh

    trimesh.creation.box(extents=[200, 120, 60]).export(tmp_path / "box.glb")
    with rasterio.open(dem) as ds:
        x, y = ds.xy(48, 48)
        z = float(ds.read(1)[48, 48]) + 200.0
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"meshes": [{"path": "box.glb", "position": [x, y, z], "spheres": 16,
                                             "orientation": [0.9239, 0, 0, 0.3827], "scale": 1.5}]}))
    outs = []
    for extra in ([], ["--blockers", str(scene)]):
        out = tmp_path / f"ao{len(outs)}.tif"
        assert run(capsys, "shade", str(dem), "-o", str(out), "--product", "ao", "--backend", "numpy", "-q",
                   *extra)[0] == 0
        outs.append(rasterio.open(out).read(1))
    dark = outs[0] - outs[1]
    assert dark[48, 48] > 0.1 and dark[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert np.nanmin(dark) >= -1e-7  # a blocker never brightens a pixel
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"meshes": [{"path": "missing.obj", "position": [x, y, z]}]}))
    c, _, err = run(capsys, "shade", str(dem), "-o", str(tmp_path / "x.tif"), "--product", "ao", "--blockers",
                    str(bad))
    assert c == 3 and "missing.obj" in err and "no such file" in err


def test_horizon_bands_look_from_true_north(capsys, tmp_path) -> None:
    """Issue 16: on a projected raster (UTM, 0.6° of meridian convergence here) horizon band k looks at
    360k/D degrees from true north unless ``--north grid``, and its tags say which."""
    from terrashade.compute.geometry import Grid
    from terrashade.compute.horizon import sweeps as hz
    from terrashade.tiles.raster import DemReader

    h = fractal(np.random.default_rng(6), 80).astype(np.float32)
    path = write_tif(tmp_path / "utm.tif", h)
    common = ["--product", "horizon", "--directions", "8", "--backend", "numpy", "-q"]
    assert run(capsys, "shade", str(path), "-o", str(tmp_path / "t.tif"), *common)[0] == 0
    assert run(capsys, "shade", str(path), "-o", str(tmp_path / "g.tif"), "--north", "grid", *common)[0] == 0
    with DemReader(path) as r:
        north, grid = r.grid_north_deg(), Grid.from_spacing(r.dx, r.dy)
    assert abs(north) > 0.3
    with rasterio.open(tmp_path / "t.tif") as ds:
        true_bands, tags = ds.read(), ds.tags(2)
    with rasterio.open(tmp_path / "g.tif") as ds:
        grid_bands, gtags = ds.read(), ds.tags(2)
    assert tags["north"] == "true" and tags["azimuth_deg"] == "45" and gtags["north"] == "grid"
    turned = (360.0 * np.arange(8) / 8 - north) % 360.0
    want = np.degrees(np.arctan(hz.exact_reference(h, grid, azimuths=turned)))
    assert np.allclose(true_bands, want, atol=1e-4, equal_nan=True)
    assert np.allclose(grid_bands, np.degrees(np.arctan(hz.exact_reference(h, grid, 8))), atol=1e-4, equal_nan=True)
    assert not np.allclose(true_bands, grid_bands, atol=1e-3, equal_nan=True)
    code, _, err = run(capsys, "shade", str(path), "-o", str(tmp_path / "s.tif"), "--north", "true", "-q")
    assert code == 2 and "--north applies to the horizon product" in err


def test_version_answers_before_the_pipeline_is_imported(capsys) -> None:
    """Issue 24: ``terrashade --version`` prints the installed version and imports none of numpy, pydantic or
    the compute package (start-up stays at the interpreter's)."""
    import subprocess
    import sys

    code = ("import sys; from service.cli import main; rc = main(['--version']); "
            "print(sorted(m for m in ('numpy', 'pydantic', 'terrashade.compute') if m in sys.modules)); sys.exit(rc)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    first, loaded = p.stdout.strip().splitlines()
    assert first.startswith("terrashade ") and loaded == "[]"


def test_exact_windows_read_the_far_field_from_coarser_levels(capsys, tmp_path, monkeypatch, caplog) -> None:
    """Issue 24: a raster larger than the memory budget shades with the defaults, in windows of a small
    full-resolution halo whose exact horizons are raised by the raster's coarser levels (not a halo of
    the whole range): within 0.01° mean (p99 0.2°) of the whole raster's horizons."""
    dem = write_tif(tmp_path / "big.tif", fractal(np.random.default_rng(8), 400, rms_slope=0.3).astype(np.float32))
    args = ["--product", "horizon", "--directions", "8", "--north", "grid", "-q"]
    whole, tiled = tmp_path / "whole.tif", tmp_path / "tiled.tif"
    assert run(capsys, "shade", str(dem), "-o", str(whole), *args)[0] == 0
    monkeypatch.setenv("TERRASHADE_MEMORY_MB", window_budget_mb(20))
    with caplog.at_level("INFO", logger="terrashade"):
        assert run(capsys, "shade", str(dem), "-o", str(tiled), *args, "-v")[0] == 0
    assert re.search(r"\b\d+ windows with a \d+ px halo, the rest of the range from [1-9] coarser levels", caplog.text)
    d = np.abs(rasterio.open(whole).read() - rasterio.open(tiled).read())
    assert np.nanmean(d) < 0.01 and np.nanpercentile(d, 99) < 0.2


def test_raster_levels_are_nan_aware_block_means() -> None:
    from terrashade.service.jobs.raster_far import halve, level_count

    h = np.arange(15, dtype=np.float32).reshape(3, 5)
    h[0, 0] = np.nan
    out, dx, dy = halve(h, np.full(3, 2.0), np.full(3, 3.0))
    assert np.allclose(out, [[4.0, 5.0, 6.5], [10.5, 12.5, 14.0]])
    assert np.allclose(dx, 4.0) and np.allclose(dy, 6.0)
    assert level_count((2001, 2001), float("inf"), 256) == 4  # 256 · 2^4 = 4096 ≥ the diagonal, 2830
    assert level_count((2001, 2001), 200.0, 256) == 0


def test_top_level_help_is_the_parsers_and_imports_nothing(capsys) -> None:
    """Issue 24: ``terrashade --help`` prints what the whole parser prints, from the light table of
    commands (so it stays at the interpreter's start-up: no numpy, pydantic or compute)."""
    import subprocess
    import sys

    from terrashade.service.cli import build_parser, help_parser

    assert help_parser().format_help() == build_parser().format_help()
    code = ("import sys; from service.cli import main; rc = main(['--help']); "
            "print(sorted(m for m in ('numpy', 'pydantic', 'terrashade.compute') if m in sys.modules)); sys.exit(rc)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "render perspective frames" in p.stdout and p.stdout.strip().splitlines()[-1] == "[]"


def test_a_raster_whose_far_field_exceeds_the_budget_is_refused_before_any_work() -> None:
    """A 60 000² raster's coarser copies alone (4.6 GiB) exceed 640 MiB: a clear error naming the options
    that act, raised while planning (it was a ValueError from a negative window budget)."""
    from terrashade.compute.pipeline.terrain import TerrainParams
    from terrashade.service.errors import in_words_of

    with pytest.raises(InvalidParameter, match=r"TERRASHADE_MEMORY_MB.*<radius_m>") as exc:
        windows.plan_shade((60000, 60000), 1.0, TerrainParams(directions=16), "opencl", 3, True, 640)
    assert "--radius" in in_words_of(str(exc.value), "cli")  # (the job names the parameter; the edge, its flag)
    small = windows.plan_shade((60000, 60000), 1.0, TerrainParams(directions=16, radius_m=200.0), "opencl", 3, True,
                               640)
    assert small.far_levels == 0 and small.halo_px == 200


def test_the_budget_is_the_whole_processs(monkeypatch) -> None:
    """Issue 24 D6: the memory budget is the process's peak: what it holds before its first window and
    GDAL's block cache come off before windows are sized, and a budget they exhaust is refused by name."""
    from terrashade.compute.pipeline.terrain import TerrainParams
    from terrashade.service import facts

    monkeypatch.setenv("GDAL_CACHEMAX", "64")
    assert windows.gdal_cache_mb() == 64.0
    monkeypatch.setenv("GDAL_CACHEMAX", str(128 << 20))  # bytes
    assert windows.gdal_cache_mb() == 128.0
    monkeypatch.setenv("GDAL_CACHEMAX", "64")
    with pytest.raises(InvalidParameter, match=r"leaves nothing for windows.*TERRASHADE_MEMORY_MB"):
        windows.plan_shade((4000, 4000), 1.0, TerrainParams(directions=16), "opencl", 3, True, 150)
    p = TerrainParams(directions=16, radius_m=100.0)
    one = windows.plan_shade((1000, 1000), 1.0, p, "opencl", 3, True, facts.RENDER_BASELINE_MB + 64 + 400)
    two = windows.plan_shade((1000, 1000), 1.0, p, "opencl", 3, True, 400)
    assert len(one.windows) == 1 and len(two.windows) > 1


def test_levels_built_from_strips_equal_the_whole_rasters() -> None:
    """Issue 24 D6: every level is built from strips of the one before (a 10 000² DSM's second level made
    float64 temporaries of the whole first level); the same values as halving whole rasters."""
    from terrashade.service.jobs import raster_far

    rng = np.random.default_rng(4)
    h = rng.normal(size=(2 * raster_far.STRIP_ROWS + 301, 517)).astype(np.float32)
    h[5:9, 100:104] = np.nan

    class Reader:
        shape = h.shape
        dx = np.linspace(1.0, 1.2, h.shape[0])
        dy = np.full(h.shape[0], 1.5)

        def read(self, rows):
            return h[rows[0] : rows[1]]

    lv = raster_far.build_levels(Reader(), 3)
    want, dx, dy = h, Reader.dx, Reader.dy
    for k in range(3):
        want, dx, dy = raster_far.halve(want, dx, dy)
        assert np.array_equal(lv.heights[k], want, equal_nan=True)
        assert np.allclose(lv.dx[k], dx) and np.allclose(lv.dy[k], dy)


def test_domain_errors_name_parameters_and_each_edge_spells_them() -> None:
    """Issue 26 D6: the jobs raise in domain words (``<sun_azimuth>``); the command line says its flag and
    the HTTP API its parameter, and no message in the jobs, the core or the tiles names a CLI flag."""
    from pathlib import Path

    from terrashade.service.errors import in_words_of

    msg = "give either <datetime> or <sun_azimuth>/<sun_elevation>; limit the range with <radius_m>; a < b"
    assert in_words_of(msg, "cli") == ("give either --datetime or --sun-azimuth/--sun-elevation; limit the range "
                                       "with --radius; a < b")
    assert in_words_of(msg, "http") == "give either datetime or sun_azimuth/sun_elevation; limit the range with " \
                                       "radius_m; a < b"
    root = Path(__file__).resolve().parents[2]
    flag = re.compile(r"(?<![\w-])--[a-z]")
    for folder in ("compute", "tiles", "service/jobs"):
        for f in (root / folder).rglob("*.py"):
            for text in _message_strings(ast.parse(f.read_text())):
                assert not flag.search(text), f"{f.relative_to(root)} names a CLI flag: {text!r}"


def _message_strings(tree: ast.AST) -> list[str]:
    """The string constants of a module that are not docstrings nor argparse declarations."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr) \
                and isinstance(body[0].value, ast.Constant):
            skip.add(id(body[0].value))
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument":
            skip.update(id(n) for n in ast.walk(node))
    return [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
            and id(n) not in skip]

