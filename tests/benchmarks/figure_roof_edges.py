"""Figure: sun shadows of turned flat-roofed blocks at a 10° sun, from the exact horizons before issue 24
(the line-blended sweep, loaded from git), now, and from the per-pixel ray oracle.

Run: ``python tests/benchmarks/figure_roof_edges.py [-o docs/images/roof_edges.png]``. A pixel is in
shadow when the horizon in the sun's azimuth rises above the sun (its disc's centre); roofs are drawn
light, ground mid-grey, shadows dark, and pixels that differ from the oracle red.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from terrashade.compute.geometry import Grid
from terrashade.compute.horizon import sweeps as hz
from tests.benchmarks.bench_exact import before_module
from tests.truth import ray_march_oracle

SUN_AZIMUTH_DEG, SUN_ELEVATION_DEG = 120.0, 10.0
OTHER_SUNS_DEG = (135.0, 160.0)
"""Azimuths also counted (not drawn): at 135° the sweep lines run through pixel centres, where the old
sweep with its midpoints was exact and the new one misses the bilinear bulges of cells crossed
diagonally beyond its near field (a ray passing a roof's corner)."""


def blocks(n: int = 160) -> np.ndarray:
    """An 18 m high block turned 0°, 17°, 30° and 45° in each quarter of an n × n, 1 m grid."""
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float64)
    h = np.zeros((n, n))
    q = n // 4
    for k, ang in enumerate((0.0, 17.0, 30.0, 45.0)):
        cy, cx = q + (k // 2) * 2 * q, q + (k % 2) * 2 * q
        a = math.radians(ang)
        u = (xx - cx) * math.cos(a) + (yy - cy) * math.sin(a)
        v = -(xx - cx) * math.sin(a) + (yy - cy) * math.cos(a)
        h[(np.abs(u) <= 16) & (np.abs(v) <= 10)] = 18.0
    return h


def picture(h: np.ndarray, t: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """RGB uint8: roofs light, ground grey, shadow dark; red where the shadow differs from the truth's."""
    shadow = np.degrees(np.arctan(t)) > SUN_ELEVATION_DEG
    wrong = shadow != (np.degrees(np.arctan(truth)) > SUN_ELEVATION_DEG)
    base = np.where(h > 0, 225, 170).astype(np.float64)
    grey = np.where(shadow, base * 0.35, base)
    rgb = np.stack([grey, grey, grey], axis=-1)
    rgb[wrong] = (220, 30, 30)
    return rgb.astype(np.uint8)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=ROOT / "docs" / "images" / "roof_edges.png")
    args = ap.parse_args()
    h = blocks()
    grid = Grid.regular(h.shape[0], 1.0)
    az = np.array([SUN_AZIMUTH_DEG])
    truth = ray_march_oracle(h, grid, azimuths=az)[0]
    now = hz.exact_reference(h, grid, azimuths=az)[0]
    old = before_module()
    panels = [picture(h, now, truth), picture(h, truth, truth)]
    if old is not None:
        panels.insert(0, picture(h, old.exact_reference(h, grid, azimuths=az)[0], truth))
    gap = np.full((h.shape[0], 6, 3), 255, np.uint8)
    img = np.concatenate([p for pair in zip(panels, [gap] * len(panels), strict=True) for p in pair][:-1], axis=1)
    img = np.repeat(np.repeat(img, 2, axis=0), 2, axis=1)
    import OpenImageIO as oiio

    args.output.parent.mkdir(parents=True, exist_ok=True)
    buf = oiio.ImageBuf(oiio.ImageSpec(img.shape[1], img.shape[0], 3, oiio.UINT8))
    buf.set_pixels(oiio.ROI(0, img.shape[1], 0, img.shape[0]), np.ascontiguousarray(img))
    if not buf.write(str(args.output)):
        raise SystemExit(f"cannot write {args.output}: {buf.geterror()}")
    for sun in (SUN_AZIMUTH_DEG, *OTHER_SUNS_DEG):
        a = np.array([sun])
        ref = ray_march_oracle(h, grid, azimuths=a)[0]
        for name, fn in (("before", None if old is None else old.exact_reference), ("now", hz.exact_reference)):
            if fn is None:
                continue
            t = fn(h, grid, azimuths=a)[0]
            bad = (np.degrees(np.arctan(t)) > SUN_ELEVATION_DEG) != (np.degrees(np.arctan(ref)) > SUN_ELEVATION_DEG)
            print(f"sun {sun:g}°, {SUN_ELEVATION_DEG:g}° up, {name}: {bad.sum()} pixels ({100 * bad.mean():.2f} %) "
                  f"shadowed differently from the oracle, {(bad & (h > 0)).sum()} of them on roofs")
    print(f"wrote {args.output} (panels: {'before, ' if old is not None else ''}now, oracle)")


if __name__ == "__main__":
    main()
