"""Headless Chromium for the browser tests: Debian's chromium and chromedriver, WebGL2 on SwiftShader."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
from pathlib import Path

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
MISSING = None if (CHROMIUM and CHROMEDRIVER) else "Debian chromium and chromium-driver are not installed"
WEBGL_FLAGS = ("--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist")
"""WebGL without a GPU: ANGLE on SwiftShader (what CI and a headless server have)."""


def chromium(*, webgl: bool = True, size: tuple[int, int] = (1280, 800)):  # noqa: ANN201 - a selenium driver
    """A headless Chromium driver (WebGL2 on SwiftShader unless ``webgl`` is False)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service as ChromeService

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", f"--window-size={size[0]},{size[1]}", "--disable-dev-shm-usage",
              *(WEBGL_FLAGS if webgl else ("--disable-gpu",))):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=ChromeService(CHROMEDRIVER), options=opts)
    driver.set_script_timeout(300)
    driver.set_page_load_timeout(60)
    return driver


def severe(driver) -> list[dict]:  # noqa: ANN001
    """The page's console errors, but Chromium's line for each 404 it was answered: a tile where a
    layer has no data is a 404, as web maps expect, and the pages treat it as empty."""
    return [e for e in driver.get_log("browser") if e["level"] == "SEVERE"
            and not (e.get("source") == "network" and "status of 404" in e["message"])]


NPM = shutil.which("npm")
CACHE = Path(os.environ.get("TERRASHADE_TEST_CACHE", "~/.cache/terrashade-test")).expanduser()
"""Where client libraries from npm are installed once, for every test session on the machine."""


def npm_install(package: str, version: str, folder: str = "npm") -> Path:
    """``node_modules/PACKAGE`` of ``package@version`` from the npm registry, installed once into the test
    cache (one install at a time: parallel sessions share it); the test skips without npm or the registry."""
    import pytest

    if not NPM:
        pytest.skip(f"npm is not installed (it installs {package} for the page)")
    prefix = CACHE / folder
    home = prefix / "node_modules" / package

    def installed() -> bool:
        try:
            return json.loads((home / "package.json").read_text()).get("version") == version
        except (OSError, ValueError):
            return False

    if installed():
        return home
    prefix.mkdir(parents=True, exist_ok=True)
    with open(prefix / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not installed():
            cmd = [NPM, "install", "--no-save", "--no-audit", "--no-fund", "--loglevel=error", "--fetch-retries=1",
                   "--fetch-retry-mintimeout=2000", "--fetch-retry-maxtimeout=5000", "--prefix", str(prefix),
                   f"{package}@{version}"]
            try:
                r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
            except subprocess.TimeoutExpired:
                pytest.skip(f"npm install {package}@{version} took over 300 s (no network to the npm registry?)")
            if r.returncode != 0 or not installed():
                said = " / ".join(line for line in (r.stderr or r.stdout).splitlines()[:3] if line.strip())
                pytest.skip(f"npm install {package}@{version} failed (no network to the npm registry?): {said}")
    return home
