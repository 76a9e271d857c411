"""``terrashade ingest | export | tiles`` end to end, and their errors."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest

from terrashade.tiles import archives, codecs
from terrashade.tiles.extent import layer_extent
from terrashade.tiles.store import TileStore
from tests.clirun import run
from tests.rasters import write_tif


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    from terrashade.service import cli

    assert cli.main(["ingest", "--demo", "--store", str(d / "s.sqlite"), "--layer", "sierra", "--zooms", "11-12"]) == 0
    return d / "s.sqlite"


def _png_pixels(data: bytes, tmp_path) -> np.ndarray:
    p = tmp_path / "t.png"
    p.write_bytes(data)
    i = oiio.ImageInput.open(str(p))
    a = i.read_image("uint8")
    i.close()
    return a


def test_ingest_reports_and_re_ingest_is_a_no_op(capsys, store) -> None:
    code, out, err = run(capsys, "ingest", "--demo", "--store", str(store), "--layer", "sierra", "--zooms", "11-12")
    assert code == 0 and "0 written" in out, err


@pytest.mark.parametrize("name,enc,fmt,z", [("dem.pmtiles", "mapbox", "png", 12),
                                            ("dem.mbtiles", "terrarium", "webp", 11), ("demtree", "float32", None, 12)])
def test_export_dem_tiles(capsys, tmp_path, store, name, enc, fmt, z) -> None:
    """(Lossless WebP of real terrain takes about 0.8 s a tile here: that case exports the coarser zoom.)"""
    out = tmp_path / name
    argv = ["export", "--store", str(store), "--layer", "sierra", "-o", str(out), "--encoding", enc, "--zooms", str(z)]
    code, stdout, err = run(capsys, *argv, *(["--format", fmt] if fmt else []))
    assert code == 0, err
    md = archives.read_metadata(out)
    assert md["encoding"] == enc and int(md["minzoom"]) == z
    s = TileStore(store)
    x, y = 691 >> (12 - z), 1587 >> (12 - z)
    h = s.dem_heights("sierra", z, x, y)
    got = codecs.decode(archives.read_tile(out, z, x, y), enc, allow_nodata=True)
    ok = np.isfinite(h)
    no_data = ~ok if enc == "float32" else np.zeros_like(ok)  # RGB: filled (see the test below)
    assert ok.mean() > 0.5 and np.array_equal(np.isnan(got), no_data)
    assert np.max(np.abs(got[ok] - codecs.quantize(h, enc)[ok])) < 1e-3


@pytest.fixture(scope="module")
def hill(tmp_path_factory):
    """A store with a small raster's zooms 9-11 (a few tiles, every one with no data past the raster)."""
    d = tmp_path_factory.mktemp("hill")
    r, c = np.meshgrid(np.arange(96.0), np.arange(96.0), indexing="ij")
    dem = write_tif(d / "hill.tif", (1500.0 + 300.0 * np.exp(-((r - 48) ** 2 + (c - 48) ** 2) / 600.0))
                    .astype(np.float32))
    from terrashade.service import cli

    assert cli.main(["ingest", str(dem), "--store", str(d / "s.sqlite"), "--layer", "hill", "--zooms", "9-11"]) == 0
    return d / "s.sqlite"


@pytest.mark.parametrize("name,enc", [("dem.pmtiles", "mapbox"), ("dem.mbtiles", "terrarium"), ("dem", "gray16")])
def test_export_writes_every_zoom_and_fills_no_data(capsys, tmp_path, hill, name, enc) -> None:
    """By default every stored zoom; edge tiles complete and opaque (no data: a flat apron at the
    tile's lowest height), nothing below the valid minimum; gray16 as well (it used to refuse edge tiles)."""
    out = tmp_path / name
    code, stdout, err = run(capsys, "export", "--store", str(hill), "--layer", "hill", "-o", str(out),
                            "--encoding", enc)
    assert code == 0, err
    md = archives.read_metadata(out)
    assert (int(md["minzoom"]), int(md["maxzoom"])) == (9, 11) and "zooms 9-11" in stdout
    s = TileStore(hill)
    ext = layer_extent(s, "hill")  # the bounds of the TileJSON and /layers (issue 28 D8), the tiles' beside
    as_list = (lambda v: [float(t) for t in v.split(",")]) if isinstance(md["bounds"], str) else list
    px = 360.0 / (256 << 11)  # (grown to whole pixels of the finest zoom: GDAL takes them as the raster's extent)
    assert as_list(md["bounds"]) == pytest.approx(list(ext.bounds), abs=px)
    assert as_list(md["tile_bounds"]) == pytest.approx(list(ext.cover), abs=1e-6)
    for z, x, y in s.dem_tiles("hill"):
        h = s.dem_heights("hill", z, x, y)
        ok = np.isfinite(h)
        assert 0 < ok.mean() < 1
        got = codecs.decode(archives.read_tile(out, z, x, y), enc)  # strict: no transparent pixel
        assert got.min() >= h[ok].min() - 0.5 and got.max() <= h[ok].max() + 0.5
        assert np.max(np.abs(got[ok] - codecs.quantize(h, codecs.resolve(enc))[ok])) < 1e-3
        assert np.ptp(got[~ok]) == 0  # (no ribs past the data edge)


def test_tiles_shades_every_stored_zoom_by_default(capsys, tmp_path, hill) -> None:
    stored = TileStore(hill).dem_tiles("hill")
    out = tmp_path / "svf.pmtiles"
    argv = ["--store", str(hill), "--layer", "hill", "--product", "svf", "--radius", "500", "--directions", "4", "-q",
            "--no-cache"]
    code, stdout, err = run(capsys, "tiles", "-o", str(out), *argv)
    assert code == 0, err
    md = archives.read_metadata(out)
    assert (int(md["minzoom"]), int(md["maxzoom"])) == (9, 11) and f"({len(stored)} svf tiles" in stdout
    assert all(archives.read_tile(out, *t) is not None for t in stored)
    code, stdout, err = run(capsys, "tiles", "-o", str(tmp_path / "z10"), *argv, "--zooms", "10")
    assert code == 0 and [p.name for p in (tmp_path / "z10").iterdir() if p.is_dir()] == ["10"], err


def test_packed_client_tiles_carry_their_layout(capsys, tmp_path, hill) -> None:
    """Packed horizon tiles from the CLI: 32 directions by default, the layout in the archive's
    metadata (a reader decodes them as it would from the TileJSON), WebP tiles."""
    from terrashade.tiles import packed

    out = tmp_path / "hz.pmtiles"
    code, _, err = run(capsys, "tiles", "--store", str(hill), "--layer", "hill", "--product", "horizon", "--format",
                       "webp", "--radius", "500", "--zooms", "11", "-q", "--no-cache", "-o", str(out))
    assert code == 0, err
    layout = archives.read_metadata(out)["terrashade"]["layout"]
    assert layout == packed.layout("horizon", 256, 32)
    z, x, y = next(t for t in TileStore(hill).dem_tiles("hill") if t[0] == 11)
    data = archives.read_tile(out, z, x, y)
    assert data is not None and data[:4] == b"RIFF"


def test_tiles_shaded_then_cached(capsys, tmp_path, store) -> None:
    out = tmp_path / "shaded.pmtiles"
    argv = ["tiles", "--store", str(store), "--layer", "sierra", "-o", str(out), "--datetime",
            "2026-12-13T10:00-08:00", "--radius", "3000", "--directions", "8", "-q",
            "--bbox=-119.30,37.40,-119.20,37.47"]
    code, stdout, err = run(capsys, *argv)
    assert code == 0, err
    assert "0 from the cache" in stdout
    px = _png_pixels(archives.read_tile(out, 12, 691, 1587), tmp_path)
    assert px.shape == (256, 256, 4) and px[..., 3].min() == 255 and 20 < px[..., :3].mean() < 230
    code, stdout, err = run(capsys, *argv[:5], "-o", str(tmp_path / "again.mbtiles"), *argv[7:])
    n = int(stdout.split("(")[1].split()[0])
    assert code == 0 and f"{n} from the cache" in stdout


def test_tiles_svf_to_a_tree(capsys, tmp_path, store) -> None:
    out = tmp_path / "svf"
    code, stdout, err = run(capsys, "tiles", "--store", str(store), "--layer", "sierra", "-o", str(out), "--product",
                            "svf", "--zooms", "11", "--radius", "2000", "--directions", "8", "-q", "--no-cache")
    assert code == 0, err
    assert (out / "tilejson.json").exists() and list((out / "11").rglob("*.png"))


@pytest.mark.parametrize("argv,code,msg", [
    (["tiles", "--layer", "nope", "-o", "x.pmtiles"], 3, "no DEM layer"),
    (["tiles", "--layer", "sierra", "-o", "x.pmtiles", "--zooms", "3-5"], 3, "none in 3-5"),
    (["tiles", "--layer", "sierra", "-o", "x.pmtiles", "--product", "svf", "--sun-elevation", "20"], 2,
     "applies to the shaded"),
    (["tiles", "--layer", "sierra", "-o", "x.pmtiles", "--product", "vis", "--format", "png"], 3, "encoded as"),
    (["tiles", "--layer", "sierra", "-o", "x.pmtiles", "--bbox=10,10,11,11"], 3, "no stored tiles"),
])
def test_tile_command_errors(capsys, tmp_path, store, argv, code, msg) -> None:
    argv = [a if a != "x.pmtiles" and a != "x.mbtiles" else str(tmp_path / a) for a in argv]
    got, out, err = run(capsys, argv[0], "--store", str(store), *argv[1:])
    assert got == code and msg in err, err
    assert "Traceback" not in err and not list(tmp_path.iterdir())


def test_ingest_errors(capsys, tmp_path) -> None:
    bad = write_tif(tmp_path / "bad.tif", np.full((32, 32), 15000.0, np.float32))
    s = tmp_path / "s.sqlite"
    code, out, err = run(capsys, "ingest", str(bad), "--store", str(s), "--layer", "x", "--zooms", "10-11")
    assert code == 3 and "invalid heights" in err
    assert TileStore(s).layers() == []
    code, out, err = run(capsys, "ingest", str(tmp_path / "none.tif"), "--store", str(s), "--layer", "x")
    assert code == 3 and "no such file" in err
    code, out, err = run(capsys, "ingest", "--demo", "--store", str(s), "--layer", "../x")
    assert code == 3 and "name" in err
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"junk" * 1000)
    code, out, err = run(capsys, "export", "--store", str(junk), "--layer", "x", "-o", str(tmp_path / "o.pmtiles"))
    assert code == 3 and "not a terrashade tile store" in err
    code, out, err = run(capsys, "export", "--store", str(tmp_path / "missing.sqlite"), "--layer", "x",
                         "-o", str(tmp_path / "o.pmtiles"))
    assert code == 3 and "no tile store" in err and not (tmp_path / "missing.sqlite").exists()
