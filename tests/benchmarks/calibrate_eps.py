"""Calibrate ε_HF of the height-field log-visibility on the real DEMs (technique §4.7, §9).

Run: ``python tests/benchmarks/calibrate_eps.py [--pixels 1500] [--directions 16]``.

Per DEM, random pixels of a 400² crop (skipping a 60-px border). Ground truth: exact horizons at
256 azimuths (unlimited range), the binary visibility above them, and the diffuse shading
``E = ∫ L(ω) v(ω) max(n·ω, 0)/π dω`` by quadrature (Gauss–Legendre in elevation above each
azimuth's horizon), under order-4 band-limited lights: a uniform sky, and sky + sun at 20°, 45°
and 70° elevation. Methods: ``oracle`` (the exact projection P[v] with the order-4 triple
product: the floor of any order-4 visibility), ``primal`` (UNIT − Σ A_j p, no exponentiation) and
``log ε`` (sh_exp(log ε Σ A_j p)) for a range of ε, all from D-direction exact horizons.
Prints the mean and p95 relative shading error per DEM and over all.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from terrashade.compute.horizon import (
    sweeps as hz,
    visibility,
)
from terrashade.compute.sh import (
    basis as sh,
    exp,
)
from terrashade.tiles.raster import read_dem
from tests.truth import oracle_visibility, reference_shading

DEMS = {
    "sierra": "topocalc/sierra_30m.tif",
    "bigtujunga": "topotoolbox-dems/bigtujunga.tif",
    "pysheds": "pysheds/dem.tif",
    "sanfrancisco": "rio-rgbify/elev.tif",
}
EPS = (0.1, 0.2, 0.3, 0.35, 0.4, 0.45, 0.5, 0.6)


def lights() -> dict[str, np.ndarray]:
    """Order-4 projections of a uniform sky and of sky + sun (a sharp lobe) at three elevations."""
    out = {"sky": sh.project(lambda d: np.ones(len(d)))}
    for elev in (20, 45, 70):
        e = math.radians(elev)
        s = np.array([math.cos(e) * math.cos(0.7), math.cos(e) * math.sin(0.7), math.sin(e)])
        out[f"sun{elev}"] = sh.project(lambda d, s=s: 0.3 + 8.0 * np.maximum(d @ s, 0.0) ** 32)
    return out


def shade(v: np.ndarray, nrm: np.ndarray, light: np.ndarray) -> np.ndarray:
    """Triple product ⟨L, V * H_n⟩ with H_n the clamped cosine / π about the normal."""
    hn = sh.rotate_zh(sh.clamped_cosine_zh() / math.pi, nrm.T)
    return sh.product(v, hn) @ light


def study(shared: Path, pixels: int, directions: int, rng: np.random.Generator) -> dict[str, dict[str, np.ndarray]]:
    """Relative shading errors per DEM and method, all lights pooled."""
    from terrashade.compute.runtime.backend import select

    be = select("auto")
    li = lights()
    results: dict[str, dict[str, list[np.ndarray]]] = {}
    for name, rel in DEMS.items():
        d = read_dem(shared / rel)
        size = min(400, *d.shape)
        h = d.height[:size, :size]
        grid = hz.Grid.from_spacing(d.dx[:size], d.dy[:size])
        t_ref = be_exact(be, h, grid, 256)
        t_d = be_exact(be, h, grid, directions)
        nrm = visibility.normals(h, grid)
        b = 60 if size > 200 else 10
        rr = rng.integers(b, size - b, pixels)
        cc = rng.integers(b, size - b, pixels)
        tr, td, nn = t_ref[:, rr, cc], t_d[:, rr, cc], nrm[:, rr, cc]
        ok = np.all(np.isfinite(tr), axis=0) & np.all(np.isfinite(td), axis=0) & np.isfinite(nn[2])
        tr, td, nn = tr[:, ok], td[:, ok], nn[:, ok]
        vis_sets = {"oracle": oracle_visibility(tr)}
        prim = visibility.sh_visibility_reference(td[:, :, None], domain="primal")[:, :, 0].T
        vis_sets["primal"] = prim
        for eps in EPS:
            logv = visibility.sh_visibility_reference(td[:, :, None], domain="log", eps=eps)[:, :, 0].T
            vis_sets[f"log {eps:g}"] = exp.sh_exp(logv)
        res = results.setdefault(name, {})
        for light in li.values():
            ref = reference_shading(tr, nn, light)
            for m, v in vis_sets.items():
                res.setdefault(m, []).append(np.abs(shade(v, nn, light) - ref) / np.maximum(np.abs(ref), 1e-6))
        print(f"  {name}: {int(ok.sum())} pixels, mean horizon {np.degrees(np.arctan(td)).mean():.1f} deg",
              file=sys.stderr)
    return {k: {m: np.concatenate(v) for m, v in r.items()} for k, r in results.items()}


def be_exact(be, h: np.ndarray, grid: hz.Grid, d: int) -> np.ndarray:
    """Exact horizons on the backend's device (OpenCL if present)."""
    if be.name == "opencl":
        return hz.exact_opencl(be.runtime, h, grid, d).astype(np.float64)
    return hz.exact_reference(h, grid, d)


def main() -> None:
    """Run the study and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pixels", type=int, default=1500)
    ap.add_argument("--directions", type=int, default=16)
    ap.add_argument("--shared", type=Path, default=ROOT.parent / "shared" / "data")
    args = ap.parse_args()
    if not args.shared.is_dir():
        sys.exit(f"real DEMs not found at {args.shared}")
    res = study(args.shared, args.pixels, args.directions, np.random.default_rng(0))
    methods = list(next(iter(res.values())))
    print(f"relative diffuse shading error, mean / p95 (%), D = {args.directions}, 4 lights, "
          f"{args.pixels} pixels per DEM")
    print(f"{'method':<10}" + "".join(f"{n:>18}" for n in res) + f"{'all':>18}")
    for m in methods:
        row = [res[n][m] for n in res]
        cells = [f"{100 * r.mean():8.2f} /{100 * np.percentile(r, 95):6.2f}" for r in [*row, np.concatenate(row)]]
        print(f"{m:<10}" + "".join(f"{c:>18}" for c in cells))


if __name__ == "__main__":
    main()
