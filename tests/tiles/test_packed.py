"""Packed client tiles (tiles.packed): the layout, exact round trips within a code's step, and the
client's numpy reference against an independent evaluation of the shading formula."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrashade.tiles import packed
from terrashade.tiles.errors import BadParameter


def _transfer(size: int = 16, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo = np.array([c[0] for c in packed.TRANSFER_RANGES])
    hi = np.array([c[1] for c in packed.TRANSFER_RANGES])
    t = lo[:, None, None] + (hi - lo)[:, None, None] * rng.random((16, size, size))
    n = rng.normal(size=(3, size, size))
    n[2] = np.abs(n[2]) + 0.5
    return t, n / np.linalg.norm(n, axis=0)


def test_layout_is_the_documented_grid() -> None:
    t = packed.layout("transfer", 256)
    assert (t["cell"], t["columns"], t["cells"], t["width"], t["height"]) == (256, 3, 6, 768, 512)
    assert [c["name"] for c in t["channels"]] == [f"T{i}" for i in range(16)] + ["n_e", "n_n"]
    h = packed.layout("horizon", 512, 32)
    assert (h["cell"], h["cells"], h["width"], h["height"]) == (256, 11, 768, 1024)
    assert h["azimuths_deg"][:3] == [0.0, 11.25, 22.5]
    for c in t["channels"] + h["channels"]:  # code 1 is the low end, the top code the high end
        top = (1 << c["bits"]) - 1
        assert c["offset"] + c["scale"] == pytest.approx(c["low"])
        assert c["offset"] + c["scale"] * top == pytest.approx(c["high"])
    with pytest.raises(BadParameter, match="packed products"):
        packed.layout("svf", 256)


def test_transfer_round_trip_within_half_a_code() -> None:
    t, n = _transfer()
    t[:, 3, 4] = np.nan  # a no-data pixel: every channel 0
    img = packed.pack_transfer(t, n)
    assert img.shape == (3, 32, 48) and img.dtype == np.uint8
    back = packed.unpack(img, "transfer", 16)
    assert np.isnan(back[:, 3, 4]).all() and not np.isnan(np.delete(back.reshape(18, -1), 3 * 16 + 4, axis=1)).any()
    for i, c in enumerate(packed.transfer_channels()):
        want = (t[i] if i < 16 else n[i - 16])
        err = np.nanmax(np.abs(back[i] - np.where(np.isnan(t[0]), np.nan, want)))
        assert err <= c.scale / 2 + 1e-9, (c.name, err, c.scale)


def test_out_of_range_values_clamp_to_the_end_codes() -> None:
    t, n = _transfer(4)
    t[5] = 9.0
    back = packed.unpack(packed.pack_transfer(t, n), "transfer", 4)
    assert np.allclose(back[5], packed.TRANSFER_RANGES[5][1])


def test_horizons_are_half_size_means_with_no_data_filled() -> None:
    rng = np.random.default_rng(1)
    h = rng.uniform(-5, 60, size=(8, 16, 16))
    h[:, :4, :4] = np.nan  # two half-size texels' worth of no data
    img = packed.pack_horizon(h)
    back = packed.unpack(img, "horizon", 16, 8)
    assert back.shape == (8, 8, 8) and np.isfinite(back).all()
    step = packed.horizon_channels(8)[0].scale
    means = h.reshape(8, 8, 2, 8, 2).mean(axis=(2, 4))
    assert np.nanmax(np.abs(back - means)) <= step / 2 + 1e-9
    near = [back[:, 1, 2], back[:, 2, 1]]  # texel (1, 1) had no data: it takes a nearest valid texel's value
    assert any(np.array_equal(back[:, 1, 1], v) for v in near)
    with pytest.raises(BadParameter, match="even"):
        packed.pack_horizon(np.zeros((4, 15, 15)))


def test_horizon_sampling_is_bilinear_between_half_size_centres() -> None:
    small = np.arange(16.0).reshape(1, 4, 4)
    full = packed.horizon_at(small, 8)
    assert full[0, 0, 0] == 0.0 and full[0, 7, 7] == 15.0  # clamped at the edges
    # pixel 1 sits a quarter texel past texel centre 0: 0.75 of texel 0 and 0.25 of texel 1, each axis
    assert full[0, 1, 1] == pytest.approx(0.75 * 0.75 * 0 + 0.75 * 0.25 * 1 + 0.25 * 0.75 * 4 + 0.25 * 0.25 * 5)
    # texel centres of the half-size grid fall between full pixels 2k and 2k+1: their mean is the texel
    assert np.allclose((full[0, 2:6:2, 2:6:2] + full[0, 3:7:2, 3:7:2]) / 2, small[0, 1:3, 1:3])


def _independent(t: np.ndarray, n: np.ndarray, hz: np.ndarray, light: dict) -> np.ndarray:
    """The shading formula of the light document, written out per pixel (no array tricks)."""
    sun = light["sun"]
    rows, cols = t.shape[1:]
    out = np.zeros((3, rows, cols))
    d_ = len(hz)
    for i in range(rows):
        for j in range(cols):
            f = sun["azimuth_deg"] / 360 * d_
            k = int(f) % d_
            h = hz[k, i, j] + (hz[(k + 1) % d_, i, j] - hz[k, i, j]) * (f - int(f))
            gap = (sun["elevation_deg"] - h) / sun["angular_radius_deg"]
            dd = min(max(gap, -1.0), 1.0)
            vis = 1 - (math.acos(dd) - dd * math.sqrt(1 - dd * dd)) / math.pi
            cosi = max(0.0, sum(a * b for a, b in zip(sun["direction"], n[:, i, j], strict=True)))
            for c in range(3):
                sky = max(sum(light["sh"][c][q] * t[q, i, j] for q in range(16)), 0.0)  # (never negative light)
                e = sky + sun["irradiance"][c] * vis * cosi
                x = min(max(2 ** light["exposure"] * light["albedo"] * e, 0.0), 1.0)
                s = 12.92 * x if x <= 0.0031308 else 1.055 * x ** (1 / 2.4) - 0.055
                out[c, i, j] = round(s * 255)
    return out


def test_the_client_reference_is_the_shading_formula() -> None:
    t, n = _transfer(8, seed=3)
    rng = np.random.default_rng(4)
    hz_half = rng.uniform(-5, 40, size=(16, 4, 4))
    az, el = math.radians(100), math.radians(20)
    light = {"sh": (rng.normal(size=(3, 16)) * 0.1 + np.eye(1, 16)[0] * 0.8).tolist(), "albedo": 0.5, "exposure": 0.3,
             "sun": {"azimuth_deg": 100.0, "elevation_deg": 20.0, "angular_radius_deg": 0.27,
                     "direction": [math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)],
                     "irradiance": [1.0, 0.9, 0.8], "mode": "directional"}}
    rgb_t = packed.pack_transfer(t, n)
    rgb_h = packed.pack_horizon(np.repeat(np.repeat(hz_half, 2, 1), 2, 2))
    got = packed.relight_reference(rgb_t, rgb_h, light, 8, 16)
    dec = packed.unpack(rgb_t, "transfer", 8)
    nrm = np.stack([dec[16], dec[17], np.sqrt(np.clip(1 - dec[16] ** 2 - dec[17] ** 2, 0, None))])
    hz = packed.horizon_at(packed.unpack(rgb_h, "horizon", 8, 16), 8)
    want = _independent(dec[:16], nrm, hz, light)
    assert np.abs(got[:3].astype(int) - want).max() <= 1 and (got[3] == 255).all()
