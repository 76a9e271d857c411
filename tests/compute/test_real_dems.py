"""Accuracy on the real DEMs of ../shared/data (skipped when that folder is absent)."""

from __future__ import annotations

import numpy as np
import pytest

from terrashade.compute.geometry import Grid
from terrashade.compute.horizon import multires as mr, sweeps as hz, visibility as vis
from tests import tolerances as tol
from tests.terrain import bilinear_ray_horizons
from tests.truth import lines_brute_force, ray_march_oracle

DEMS = {
    "sierra": "topocalc/sierra_30m.tif",  # 30 m Albers, high Sierra
    "bigtujunga": "topotoolbox-dems/bigtujunga.tif",  # 30 m UTM, steep San Gabriels
    "pysheds": "pysheds/dem.tif",  # 3 arc-second geographic, flat Texas
    "sanfrancisco": "rio-rgbify/elev.tif",  # Web Mercator, non-square pixels
}


def crop(shared_data, name: str, size: int, r0: int = 100, c0: int = 100) -> tuple[np.ndarray, Grid]:
    from terrashade.tiles.raster import read_dem

    d = read_dem(shared_data / DEMS[name])
    r0, c0 = min(r0, d.shape[0] - size), min(c0, d.shape[1] - size)
    h = d.height[r0 : r0 + size, c0 : c0 + size]
    return h, Grid.from_spacing(d.dx[r0 : r0 + size], d.dy[r0 : r0 + size])


def deg(t: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan(t))


@pytest.mark.parametrize("name", ["sierra", "bigtujunga"])
def test_exact_vs_bilinear_ray_march(shared_data, name: str) -> None:
    """The sweep against an O(N²) ray march on the bilinear surface, at a 1.5 km range."""
    h, grid = crop(shared_data, name, 128)
    a = deg(lines_brute_force(h, grid, 8, radius_m=1500.0))
    b = deg(bilinear_ray_horizons(h, grid, 8, step_px=0.5, radius_m=1500.0))
    d = (a - b)[:, 4:-4, 4:-4]
    assert np.mean(np.abs(d)) < tol.EXACT_VS_BILINEAR_RAY_DEG


@pytest.mark.parametrize("name", ["sierra", "bigtujunga", "pysheds", "sanfrancisco"])
def test_exact_against_the_ray_oracle(shared_data, name: str) -> None:
    """Issue 24: every pixel and direction of a 96² crop, with curvature, against the independent
    per-pixel ray oracle (unlimited range inside the crop). Measured mean |Δσ| (16 directions, no
    curvature): sierra 0.058°, bigtujunga 0.038°."""
    h, grid = crop(shared_data, name, 96)
    a = deg(hz.exact_reference(h, grid, 8, curvature=True))
    b = deg(ray_march_oracle(h, grid, 8, curvature=True))
    assert np.array_equal(np.isnan(a), np.isnan(b))
    d = np.abs(a - b)
    assert np.nanmean(d) < tol.EXACT_VS_RAY_ORACLE_REAL_DEM_DEG, np.nanmean(d)


@pytest.mark.slow  # an accuracy study: 4 to 7 s a case on 2 cores
@pytest.mark.parametrize("march", ["lines", "pixels"])
@pytest.mark.parametrize("name", ["sierra", "bigtujunga"])
def test_multires_vs_exact_at_equal_radius(shared_data, name: str, march: str) -> None:
    """Issue 3: mean |error| ≤ 1.0°, bias ≤ 0.5°. Measured on 300² crops, lines: 0.29° / +0.08°
    and 0.42° / −0.01°; pixels: 0.42° / +0.09° and 0.56° / −0.02°."""
    h, grid = crop(shared_data, name, 200)
    fn = mr.multires_lines_reference if march == "lines" else mr.multires_reference
    m = deg(fn(h, grid, 16, radius_m=3000.0))
    e = deg(lines_brute_force(h, grid, 16, radius_m=3000.0))
    d = (m - e)[:, 10:-10, 10:-10]
    assert np.mean(np.abs(d)) <= tol.MULTIRES_MEAN_DEG
    assert abs(np.mean(d)) <= tol.MULTIRES_BIAS_DEG


@pytest.mark.slow  # an accuracy study: about 12 s a DEM on 2 cores
@pytest.mark.parametrize("name", ["sierra", "bigtujunga", "pysheds", "sanfrancisco"])
def test_svf_against_256_azimuth_ray_oracle(shared_data, name: str) -> None:
    """Issue 3: the default svf (exact, 16 directions) within RMS 0.005 of the per-pixel ray oracle at 256
    azimuths (issue 24; measured on 72² crops 0.0018 sierra, 0.0038 bigtujunga, 0.0003 pysheds, 0.0011
    San Francisco; the line-blended sweep's own 256-azimuth svf was 0.003–0.011 off this oracle)."""
    h, grid = crop(shared_data, name, 72)
    ours = vis.svf_reference(hz.exact_reference(h, grid, 16))
    ref = vis.svf_reference(ray_march_oracle(h, grid, 256))
    assert np.sqrt(np.nanmean((ours - ref) ** 2)) <= tol.SVF_RMS


@pytest.mark.slow  # 16 to 21 s per DEM on 2 cores
@pytest.mark.parametrize("name", list(DEMS))
def test_shading_against_exact_horizon_quadrature(shared_data, name: str) -> None:
    """Issue 5: sky plus sun on the real DEMs, mean relative error ≤ 5 % (numbers: compute/README.md)."""
    from tests.tolerances import SHADING_REAL_DEM_MEAN
    from tests.truth import shading_errors

    h, grid = crop(shared_data, name, 80)
    err = shading_errors(h, grid)
    assert err.mean() <= SHADING_REAL_DEM_MEAN
