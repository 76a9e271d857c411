"""Frames per second of the talk's three scenes (issue 17), beside the talk's GTX 480 rates.

Each scene (:mod:`service.jobs.showcase`) renders 30 animated frames at 960 × 540 after one warm-up
frame (program builds, the terrain's first lighting), twice: with the height field static (its lit
state kept) and with the height field changing every frame (every frame re-lights the terrain:
horizons, V, the light). Then the whole process, as a user runs it: ``terrashade render --showcase
cone-man`` to a 30-frame clip (start-up, imports, scene building, encoding).

    python tests/benchmarks/bench_render.py [--frames 30] [--size 960x540] [--scenes cone-man,...]
        [--baseline REF]

Targets on the 2-core CI machine through PoCL: Cone Man ≥ 5 Hz and Wrecking Ball ≥ 2 Hz, static HF.
``--baseline REF`` (default :data:`LANDED`; ``none`` to skip) then renders each scene's static run again
under that commit and under this tree, one beside the other in child processes
(:mod:`tests.benchmarks.baseline`), and prints both rates and their ratio with each one's stages.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

LANDED = "f0e6d6c"
"""main when issue 29's D5 was taken up (the renderer with issue 29's D1 to D4)."""
TALK_HZ = {"wrecking-ball": 15.0, "whale": 10.0, "cone-man": 68.0}
TARGET_HZ = {"wrecking-ball": 2.0, "cone-man": 5.0}
SPHERES = {"wrecking-ball": 402, "whale": 50, "cone-man": 25}


def _setup(name: str, folder: Path):  # noqa: ANN202 - a bench helper
    from terrashade.compute.pipeline.params import TerrainParams
    from terrashade.compute.render.frame import FrameRenderer
    from terrashade.compute.runtime.opencl import get_runtime
    from terrashade.compute.shading.lighting import Lighting, cie_sky
    from terrashade.compute.shading.shade import Material
    from terrashade.compute.shading.sun import SunPosition
    from terrashade.service.jobs import frames, showcase, views
    from terrashade.tiles.raster import DemReader

    path = showcase.build(name, folder)
    doc = views.RenderDocument.model_validate(json.loads(path.read_text()))
    with DemReader(folder / "dem.tif") as r:
        place = frames.raster_place(r)
    items = frames.bodies(doc, folder)
    sun = SunPosition(315.0, 45.0)
    light = Lighting(cie_sky(12, sun, 0.25), sun, np.ones(3))
    ren = FrameRenderer(place.heights, place.grid, light, Material(albedo=(0.3, 0.38, 0.22)),
                        TerrainParams(directions=16), get_runtime())
    return doc, place, items, ren


def _run(name: str, folder: Path, n: int, size: tuple[int, int], changing: bool) -> dict:
    from terrashade.service.jobs import frames, views

    doc, place, items, ren = _setup(name, folder)
    times = [min(i / doc.fps, doc.length_s) for i in range(n + 1)]
    h0 = np.array(place.heights, dtype=np.float32)
    x = np.arange(h0.shape[1])[None, :]
    stages: dict[str, float] = {}
    counts = np.zeros(3)
    t_all = 0.0
    for k, t in enumerate(times):
        t0 = time.perf_counter()
        if changing and k:
            ren.set_height(h0 + np.float32(0.3) * np.sin(x / 6.0 + 2.0 * t).astype(np.float32))
        f = ren.render(frames.camera_of(views.camera_at(doc.camera, t), place, size), frames.scene_at(items, place, t))
        dt = time.perf_counter() - t0
        if k:  # frame 0 warms up
            t_all += dt
            counts += np.bincount(f.gbuffer.kind, minlength=3)
            for s, v in f.timings.items():
                stages[s] = stages.get(s, 0.0) + v
    hz = n / t_all
    return {"hz": hz, "stages_ms": {s: round(1e3 * v / n, 1) for s, v in stages.items()},
            "coverage": float(1 - counts[0] / counts.sum()), "mesh_px": float(counts[2] / n)}


def _whole(n: int, size: str) -> float:
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "terrashade.service.cli", "render", "--showcase", "cone-man", "--workdir",
                        str(Path(d) / "w"), "-o", str(Path(d) / "clip.mp4"), "--size", size, "--frames", f"0:{n - 1}",
                        "-q"], check=True)
        return time.perf_counter() - t0


def paired(ref: str, scenes: list[str], n: int, size: tuple[int, int]) -> None:
    """Each scene's static rate under ``ref`` and under this tree, one child process beside the other."""
    from tests.benchmarks import baseline

    code = ("import json, tempfile; from pathlib import Path; from tests.benchmarks import bench_render as b\n"
            "with tempfile.TemporaryDirectory() as d:\n"
            f"    print(json.dumps(b._run({{name!r}}, Path(d) / 's', {n}, {size!r}, False)))")
    print(f"\npaired with {ref} ({baseline.resolve(ref)[:10]}), static HF, {n} frames at {size[0]} x {size[1]}:")
    for k, name in enumerate(scenes):
        runs = {}
        for which in ((None, ref) if k % 2 == 0 else (ref, None)):  # alternate who goes first
            runs[which] = baseline.run_json(which, code.replace("{name!r}", repr(name)))
        now, base = runs[None], runs[ref]
        print(f"  {name:<14} now {now['hz']:5.2f} Hz {now['stages_ms']}\n  {'':<14} {ref} {base['hz']:5.2f} Hz "
              f"{base['stages_ms']}\n  {'':<14} ratio {now['hz'] / base['hz']:.2f}x")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--size", default="960x540")
    ap.add_argument("--scenes", default="cone-man,whale,wrecking-ball")
    ap.add_argument("--no-whole", action="store_true", help="skip the whole-process run")
    ap.add_argument("--baseline", default=LANDED, help="a commit to pair the static rates with ('none': skip)")
    a = ap.parse_args()
    w, h = (int(v) for v in a.size.split("x"))
    from terrashade.compute.runtime.opencl import get_runtime

    print(f"device: {get_runtime().label}; {a.frames} frames at {w} x {h} after one warm-up frame")
    print(f"{'scene':<14} {'spheres':>7} {'cover':>6} {'static HF':>10} {'HF changing':>12} {'talk (GTX 480)':>15} "
          f"{'target':>7}  static stages (ms/frame)")
    with tempfile.TemporaryDirectory() as d:
        for name in a.scenes.split(","):
            s = _run(name, Path(d) / name, a.frames, (w, h), False)
            c = _run(name, Path(d) / name, a.frames, (w, h), True)
            target = TARGET_HZ.get(name)
            mark = "" if target is None else (" met" if s["hz"] >= target else " MISSED")
            print(f"{name:<14} {SPHERES[name]:>7} {s['coverage']:>6.0%} {s['hz']:>8.2f} Hz {c['hz']:>9.2f} Hz "
                  f"{TALK_HZ[name]:>12.0f} Hz {'' if target is None else f'{target:.0f} Hz':>7}{mark}  "
                  f"{s['stages_ms']}  (ratio to talk {s['hz'] / TALK_HZ[name]:.3f})")
    if a.baseline != "none":
        paired(a.baseline, a.scenes.split(","), a.frames, (w, h))
    if not a.no_whole:
        n = a.frames
        t = _whole(n, a.size)
        print(f"whole process: terrashade render --showcase cone-man, {n} frames at {a.size} to mp4: {t:.1f} s "
              f"({n / t:.2f} frames/s including start-up, scene building and encoding)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
