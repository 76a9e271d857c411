"""The client guide's pictures (docs/clients.md), one per client, made from the demo (``make clients``).

Run: ``python docs/clients.py [--out docs/images] [--width 640] [--only viewer,maplibre,cesium,gdal]``.
Starts ``terrashade serve`` on the demo DEM with one sphere blocker (900 m, 600 m over the ridge at
the centre), then:

* **viewer**: the built-in viewer at ``/``, relit in the browser at 10:00 solar time on 2026-12-21
  (the sphere's sun shadow drawn by relight.js from ``/layers/sierra/spheres``);
* **maplibre**: the MapLibre GL JS example page, 3-D terrain from the DEM tiles, the relit picture draped;
* **cesium**: the CesiumJS example page, our quantized-mesh terrain with the shaded tiles draped;
* **gdal**: the shaded layer as GDAL's WMTS driver (QGIS's) reads it from the capabilities document,
  at the data's extent, written as an image (what a desktop GIS shows).

The browsers are Debian's headless Chromium (WebGL on SwiftShader); MapLibre GL JS and CesiumJS are
the versions the pages pin, installed from npm into the test cache. Each picture is scaled to
``--width`` and saved as WebP (quality 88) in ``--out``.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "docs"))

from gallery import BALL, small  # noqa: E402

NAMES = ("viewer", "maplibre", "cesium", "gdal")
AUTH = {"Authorization": "Bearer clients"}


def _pin(page: str, name: str) -> str:
    m = re.search(rf'const {name} = "([^"]+)"', (ROOT / "service" / "static" / page).read_text())
    assert m, f"{page} pins no {name}"
    return m.group(1)


def _wait(driver, script: str, seconds: float = 240) -> None:  # noqa: ANN001
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        if driver.execute_script(script):
            return
        time.sleep(0.5)
    raise SystemExit(f"the page was not ready in {seconds:.0f} s: {script}")


def viewer(driver, base: str, shot: Path) -> None:  # noqa: ANN001
    """The viewer, zoomed onto the sphere, relit at 10:00 solar time on the winter solstice."""
    driver.get(f"{base}/")
    _wait(driver, "return window.terrashade && window.terrashade.loadEvents > 0 && window.terrashade.spheres > 0")
    loads = driver.execute_script("return window.terrashade.loadEvents")
    driver.execute_script("window.terrashade.map.setView([arguments[0], arguments[1]], 12)", BALL["lat"] - 0.01,
                          BALL["lon"] + 0.01)
    _wait(driver, f"return window.terrashade.loadEvents > {loads} && window.terrashade.tilesMissing === 0")
    driver.execute_script("const d = document.getElementById('date'); d.value = '2026-12-21';"
                          "d.dispatchEvent(new Event('change'));")
    time.sleep(2)
    driver.execute_script("const s = document.getElementById('time'); s.value = '600';"
                          "s.dispatchEvent(new Event('input'));")
    time.sleep(2)
    driver.save_screenshot(str(shot))


def maplibre(driver, base: str, shot: Path, lib: str) -> None:  # noqa: ANN001
    """The MapLibre example page, once its map has loaded every tile."""
    driver.get(f"{base}/static/terrashade/maplibre.html?maplibre={lib}&date=2026-12-21&time=09:00")
    _wait(driver, "const s = window.terrashadeMap; return s && (s.ready || s.errors.length > 0)")
    _wait(driver, "const m = window.terrashadeMap.map; return m.loaded() && m.areTilesLoaded()")
    time.sleep(2)
    driver.save_screenshot(str(shot))


def cesium(driver, base: str, shot: Path, lib: str) -> None:  # noqa: ANN001
    """The CesiumJS example page, once its globe has loaded its tiles."""
    driver.get(f"{base}/static/terrashade/cesium.html?cesium={lib}&datetime=2026-12-21T09:30-08:00")
    _wait(driver, "const s = window.terrashadeCesium; return s && (s.ready || s.errors.length > 0)")
    time.sleep(3)
    driver.save_screenshot(str(shot))


def gdal(base: str, shot: Path) -> None:
    """The shaded layer as GDAL's WMTS driver reads it, at the data's extent, two overviews down."""
    import numpy as np
    import OpenImageIO as oiio
    import rasterio
    from rasterio.windows import from_bounds

    caps = f"{base}/layers/sierra/wmts/1.0.0/WMTSCapabilities.xml?datetime=2026-12-21T09:30-08:00"
    with rasterio.Env(GDAL_HTTP_TIMEOUT="300"), rasterio.open(f"WMTS:{caps},layer=sierra-shaded") as ds:
        ov = ds.overviews(1)[1]  # (z10: the whole demo in 1 000 px)
        w, s, e, n = ds.bounds
        win = from_bounds(w, s, e, n, ds.transform)
        a = ds.read(out_shape=(ds.count, int(win.height // ov), int(win.width // ov)), window=win)
    rgb = np.where(a[3:4] > 0, a[:3], 232).astype(np.uint8)
    out = oiio.ImageBuf(oiio.ImageSpec(rgb.shape[2], rgb.shape[1], 3, "uint8"))
    out.set_pixels(oiio.ROI(0, rgb.shape[2], 0, rgb.shape[1]), np.ascontiguousarray(np.moveaxis(rgb, 0, -1)))
    if not out.write(str(shot)):
        raise SystemExit(out.geterror())


def main() -> None:
    """Take the pictures (``--only`` some)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--only", default=",".join(NAMES))
    args = ap.parse_args()
    only = [n for n in args.only.split(",") if n]
    import httpx

    from tests.browser import MISSING, chromium, npm_install
    from tests.served import server_process
    from tests.service.test_maplibre import _static

    with tempfile.TemporaryDirectory() as d, \
            server_process(Path(d) / "s.sqlite", {"TERRASHADE_WRITE_TOKEN": "clients"}) as (_, base):
        r = httpx.put(f"{base}/layers/sierra/blockers", headers=AUTH, timeout=60,
                      json={"blockers": [{"kind": "sphere", **BALL}]})
        r.raise_for_status()
        for name in only:
            shot = Path(d) / f"{name}.png"
            t0 = time.monotonic()
            if name == "gdal":
                gdal(base, shot)
            else:
                if MISSING:
                    print(f"{name}: skipped ({MISSING})")
                    continue
                lib = None
                if name == "maplibre":
                    lib = npm_install("maplibre-gl", _pin("maplibre.html", "MAPLIBRE_VERSION")) / "dist"
                elif name == "cesium":
                    home = npm_install("cesium", _pin("cesium.html", "CESIUM_VERSION"), "npm-cesium")
                    lib = home / "Build" / "Cesium"
                driver = chromium(size=(1024, 640))
                try:
                    if lib is None:
                        viewer(driver, base, shot)
                    else:
                        with _static(lib) as url:
                            (maplibre if name == "maplibre" else cesium)(driver, base, shot, url)
                finally:
                    driver.quit()
            small(shot, args.out / f"client-{name}.webp", args.width, lossless=False)
            print(f"{name}: {args.out / f'client-{name}.webp'} ({time.monotonic() - t0:.0f} s)")


if __name__ == "__main__":
    main()
