"""The README's pictures, made from the demo DEM by terrashade itself (``make gallery``).

Run: ``python docs/gallery.py [--out docs/images] [--width 480]``. Each picture is one ``terrashade``
command on ``tiles/data/sierra_30m.tif`` (the demo: 1100² of the Sierra Nevada at 30 m), written full
size to a temporary folder, then scaled to ``--width`` pixels and saved as WebP (lossless for the
greys, quality 88 for colour) in ``--out``; the viewer is a headless Chromium screenshot of
``terrashade serve``. Nothing is downloaded; the commands are printed as they run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEM = ROOT / "tiles" / "data" / "sierra_30m.tif"
BALL = {"id": "balloon", "lon": -119.25, "lat": 37.44, "height_m": 3600.0, "radius_m": 450.0}
"""A 900 m sphere 600 m over the ridge at the demo's centre (its soft shadow under a low sun)."""

PICTURES = [
    ("shaded", "Shaded relief: CIE clear sky and the sun at 315°/45°, soft sky shadows of the terrain",
     ["shade", str(DEM), "--product", "shaded"]),
    ("svf", "Sky-view factor: the share of the sky each pixel sees (black 0.5, white 1)",
     ["shade", str(DEM), "--product", "svf"]),
    ("sunrise", "A winter sunrise (2026-12-21 07:30 PST): long shadows from the exact horizons",
     ["shade", str(DEM), "--product", "shaded", "--datetime", "2026-12-21T07:30-08:00"]),
    ("blocker", "A 900 m sphere blocker's shadow, sun and sky, in a 9.6 km window (the sun at 135°/20°)",
     ["shade", str(DEM), "--product", "shaded", "--sun-azimuth", "135", "--sun-elevation", "20",
      "--blockers", "{scene}"]),
    ("frame", "A frame of the renderer: the terrain from 3 600 m with the sphere and its shadows",
     ["render", str(DEM), "--scene", "{scene}", "--camera=-119.31,37.40,3900", "--look-at=-119.25,37.44,3100",
      "--size", "960x540", "--frames", "0:0", "--datetime", "2026-06-21T17:00-07:00", "--albedo", "0.3,0.38,0.22"]),
]
CROPS = {"blocker": (300, 285, 320, 320)}
"""Full-size windows (x, y, width, height) shown instead of the whole picture: the sphere's shadow."""


def terrashade(*argv: str) -> None:
    """Run ``terrashade ARGV`` (this interpreter, this tree), printing the command."""
    cmd = [sys.executable, "-m", "terrashade.service.cli", *argv]
    print("terrashade " + " ".join(a if " " not in a else repr(a) for a in argv), flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True, env={**os.environ, "PYTHONPATH": str(ROOT)})


def small(src: Path, dst: Path, width: int, lossless: bool, crop: tuple[int, int, int, int] | None = None) -> None:
    """``src`` (its ``crop`` window) scaled to ``width`` pixels wide, as WebP."""
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(src))
    if crop is not None:
        x, y, w, h = crop
        buf = oiio.ImageBufAlgo.cut(buf, oiio.ROI(x, x + w, y, y + h, 0, 1, 0, buf.nchannels))
    spec = buf.spec()
    if spec.nchannels <= 2:  # grey (and alpha): grey as RGB, WebP's least
        buf = oiio.ImageBufAlgo.channels(buf, (0, 0, 0))
    elif spec.nchannels == 4:
        buf = oiio.ImageBufAlgo.channels(buf, (0, 1, 2))
    h = round(spec.height * width / spec.width)
    out = oiio.ImageBufAlgo.resize(buf, roi=oiio.ROI(0, width, 0, h, 0, 1, 0, buf.nchannels))
    out.specmod().attribute("compression", "webp:100" if lossless else "webp:88")
    if lossless:
        out.specmod().attribute("webp:lossless", 1)
    if not out.write(str(dst), "uint8"):
        raise SystemExit(f"cannot write {dst}: {out.geterror()}")


def viewer_screenshot(path: Path) -> None:
    """The viewer of ``terrashade serve`` on the demo, in headless Chromium."""
    sys.path.insert(0, str(ROOT))
    from tests.browser import MISSING, chromium
    from tests.served import server_process

    if MISSING:
        print(f"viewer: skipped ({MISSING})")
        return
    with tempfile.TemporaryDirectory() as d, \
            server_process(Path(d) / "s.sqlite", {"TERRASHADE_WRITE_TOKEN": "gallery"}) as (_, base):
        driver = chromium(size=(960, 640))
        try:
            driver.get(f"{base}/")
            time.sleep(25)  # the first tiles shade (cold) and load
            driver.save_screenshot(str(path))
        finally:
            driver.quit()
        print(f"viewer: screenshot of {base}/")


def main() -> None:
    """Make every picture (or ``--only`` some)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--only", default=None, help="comma-separated names (of " +
                    ", ".join([p[0] for p in PICTURES] + ["viewer"]) + ")")
    args = ap.parse_args()
    only = set(args.only.split(",")) if args.only else None
    args.out.mkdir(parents=True, exist_ok=True)
    captions = {}
    with tempfile.TemporaryDirectory() as d:
        scene = Path(d) / "scene.json"
        scene.write_text(json.dumps({"blockers": [BALL]}))
        for name, caption, argv in PICTURES:
            if only and name not in only:
                continue
            full = Path(d) / f"{name}.png"
            terrashade(*[a.replace("{scene}", str(scene)) for a in argv], "-o", str(full), "-q")
            small(full, args.out / f"{name}.webp", args.width, lossless=name == "svf", crop=CROPS.get(name))
            captions[name] = caption
        if not only or "viewer" in only:
            shot = Path(d) / "viewer.png"
            viewer_screenshot(shot)
            if shot.exists():
                small(shot, args.out / "viewer.webp", args.width, lossless=False)
                captions["viewer"] = "The viewer at / (Leaflet, offline): the shaded layer, a product switch, " \
                                     "date and time sliders"
    for name, caption in captions.items():
        f = args.out / f"{name}.webp"
        print(f"{f.relative_to(ROOT) if f.is_relative_to(ROOT) else f}  {f.stat().st_size // 1024} KiB  {caption}")


if __name__ == "__main__":
    main()
