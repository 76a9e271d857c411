"""``terrashade shade --product shaded|transfer`` end to end: formats, light options, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import rasterio

from terrashade.tiles import images
from tests.clirun import run
from tests.conftest import window_budget_mb
from tests.rasters import write_tif
from tests.terrain import fractal


@pytest.fixture
def dem(tmp_path):
    h = fractal(np.random.default_rng(3), 64).astype(np.float32)
    h[30:33, 20:22] = -9999
    return write_tif(tmp_path / "dem.tif", h, nodata=-9999)


@pytest.mark.parametrize("ext", [".png", ".tif", ".exr", ".npy"])
def test_shaded_formats(capsys, tmp_path, dem, ext: str) -> None:
    out = tmp_path / f"shaded{ext}"
    code, stdout, err = run(capsys, "shade", str(dem), "-o", str(out), "--product", "shaded", "--backend", "numpy",
                            "--directions", "8", "-q")
    assert code == 0, err
    if ext == ".tif":
        with rasterio.open(out) as ds, rasterio.open(dem) as src:
            assert ds.count == 4 and ds.dtypes[0] == "uint8" and ds.transform == src.transform and ds.crs == src.crs
            a = ds.read()
        assert np.all(a[3, 30:33, 20:22] == 0) and np.all(a[3, :30] == 255) and a[:3, :30].std() > 5
    elif ext == ".npy":
        a = np.load(out)
        assert a.shape == (3, 64, 64) and np.isnan(a[:, 30:33, 20:22]).all() and np.isfinite(a[:, :30]).all()
    else:
        a, names, _ = images.read_oiio(out)
        assert names == ["R", "G", "B", "A"] and a.shape == (4, 64, 64)
        assert np.all(a[3, 30:33, 20:22] == 0) and np.all(a[3, :30] == 1)


def test_transfer_exr_relights(capsys, tmp_path, dem) -> None:
    out = tmp_path / "t.exr"
    code, _, err = run(capsys, "shade", str(dem), "-o", str(out), "--product", "transfer", "--backend", "numpy",
                       "--directions", "8", "-q")
    assert code == 0, err
    t, names, attr = images.read_oiio(out)
    assert names == images.transfer_channel_names() and "Condon-Shortley" in attr("terrashade:basis")
    npy = tmp_path / "t.npy"
    assert run(capsys, "shade", str(dem), "-o", str(npy), "--product", "transfer", "--backend", "numpy",
               "--directions", "8", "-q")[0] == 0
    ref = np.load(npy)
    ok = np.isfinite(ref)
    assert np.allclose(t[ok.reshape(t.shape)], ref[ok], rtol=2e-3, atol=2e-3)  # half floats
    # a client relights: irradiance under a uniform radiance 1 is ⟨(√4π, 0, ...), T⟩ ≤ π
    e = ref[0] * math.sqrt(4 * math.pi)
    assert np.nanmax(e) <= math.pi * 1.03 and np.nanmin(e) > 0


def test_datetime_and_light_options(capsys, tmp_path, dem) -> None:
    out = tmp_path / "a.npy"
    sh = tmp_path / "light.json"
    sh.write_text(json.dumps([0.5] + [0.0] * 15))
    code, _, err = run(capsys, "shade", str(dem), "-o", str(out), "--product", "shaded", "--backend", "numpy",
                       "--directions", "8", "--datetime", "2026-06-21T12:00:00+01:00", "--sky", "cie:3",
                       "--sh-light", str(sh), "--albedo", "0.3,0.4,0.5", "--specular", "0.1", "--phong-exponent",
                       "40", "--view", "180,60", "-q")
    assert code == 0, err
    assert np.isfinite(np.load(out)[:, :30]).all()


def test_night_picture(capsys, tmp_path, dem) -> None:
    out = tmp_path / "night.npy"
    code, _, err = run(capsys, "shade", str(dem), "-o", str(out), "--product", "shaded", "--backend", "numpy",
                       "--directions", "8", "--sun-elevation", "-20", "-q")
    assert code == 0 and "night" in err
    assert np.nanmax(np.load(out)) == 0.0


def test_envmap_and_albedo_raster(capsys, tmp_path, dem) -> None:
    env = tmp_path / "sky.exr"
    images.write_oiio(env, np.ones((3, 16, 32), np.float32), ["R", "G", "B"], half=True)
    alb = write_tif(tmp_path / "albedo.tif", np.full((64, 64), 0.5, np.float32))
    out = tmp_path / "e.npy"
    code, _, err = run(capsys, "shade", str(dem), "-o", str(out), "--product", "shaded", "--backend", "numpy",
                       "--directions", "8", "--envmap", str(env), "--sun-mode", "none", "--albedo", str(alb), "-q")
    assert code == 0, err
    a = np.load(out)
    assert np.nanmax(a) <= 0.5 * 1.03 and np.nanmin(a) > 0.1  # radiance 1 all round, albedo 0.5 (+ SH ringing)


@pytest.mark.parametrize(("args", "code", "match"), [
    (["--sky", "foggy"], 3, "unknown sky"),
    (["--sky", "cie:22"], 3, "CIE sky type"),
    (["--sun-irradiance", "-1"], 3, "sun irradiance"),
    (["--sky-irradiance", "nan"], 3, "sky irradiance"),
    (["--albedo", "1.7"], 3, "albedo"),
    (["--datetime", "2026-06-21T12:00"], 3, "UTC offset"),
    (["--datetime", "2026-06-21T12:00Z", "--sun-elevation", "10"], 3, "not both"),
    (["--envmap", "MISSING.exr"], 3, "no such environment map"),
    (["--exposure", "inf"], 2, "exposure"),  # not a finite number: usage
    (["--albedo", "nothere.tif"], 3, "neither a number"),
])
def test_bad_light_input(capsys, tmp_path, dem, args: list[str], code: int, match: str) -> None:
    out = tmp_path / "x.png"
    got, _, err = run(capsys, "shade", str(dem), "-o", str(out), "--product", "shaded", "--backend", "numpy", "-q",
                      *args)
    assert got == code and match in err and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob(".x*"))


def test_bad_envmap_is_named(capsys, tmp_path, dem) -> None:
    env = tmp_path / "square.exr"
    images.write_oiio(env, np.ones((3, 16, 16), np.float32), ["R", "G", "B"], half=True)
    junk = tmp_path / "junk.hdr"
    junk.write_bytes(b"not an image")
    for path, match in ((env, "lat-long"), (junk, "Radiance .hdr or OpenEXR .exr")):
        code, _, err = run(capsys, "shade", str(dem), "-o", str(tmp_path / "x.png"), "--product", "shaded",
                           "--backend", "numpy", "--envmap", str(path), "-q")
        assert code == 3 and match in err and str(path) in err


def test_wrong_extension_and_options(capsys, tmp_path, dem) -> None:
    code, _, err = run(capsys, "shade", str(dem), "-o", str(tmp_path / "t.png"), "--product", "transfer", "-q")
    assert code == 2 and "cannot write the transfer product as .png" in err
    code, _, err = run(capsys, "shade", str(dem), "-o", str(tmp_path / "s.tif"), "--product", "svf",
                       "--sun-elevation", "10", "-q")
    assert code == 2 and "--sun-elevation applies to the shaded and transfer products" in err


def test_shaded_windows_are_seamless(capsys, tmp_path, monkeypatch) -> None:
    dem = write_tif(tmp_path / "big.tif", fractal(np.random.default_rng(4), 128).astype(np.float32))
    whole, parts = tmp_path / "whole.npy", tmp_path / "parts.npy"
    args = ["--product", "shaded", "--backend", "numpy", "--directions", "8", "--radius", "600", "-q"]
    assert run(capsys, "shade", str(dem), "-o", str(whole), *args)[0] == 0
    # 2 x 2 windows of 74 px with a 20-px halo
    monkeypatch.setenv("TERRASHADE_MEMORY_MB", window_budget_mb(3, render=True))
    assert run(capsys, "shade", str(dem), "-o", str(parts), *args)[0] == 0
    d = np.abs(np.load(whole) - np.load(parts)) * math.pi  # display units (white = 1)
    # the halo keeps 600 m of horizon: farther occluders differ at a few pixels, unseen at 8 bits
    assert np.isfinite(d).all() and d.mean() < 2e-3 and np.percentile(d, 99) < 0.02
