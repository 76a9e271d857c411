"""Headless Chromium for the browser tests: Debian's chromium and chromedriver, WebGL2 on SwiftShader."""

from __future__ import annotations

import shutil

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
    """The page's console errors."""
    return [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
