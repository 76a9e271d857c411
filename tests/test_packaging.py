"""Issue 26 D8: one import name. Installing terrashade gives ``terrashade.compute``, ``terrashade.tiles`` and
``terrashade.service`` (the design card's top-level folders, mapped in ``pyproject.toml``) and nothing else:
``import compute`` fails in a user's environment, where a package of that name would have collided."""

from __future__ import annotations

import subprocess
import sys
import tomllib

from tests.conftest import ROOT

FOLDERS = ("compute", "tiles", "service")


def test_every_package_folder_is_installed_under_terrashade() -> None:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert cfg["package-dir"] == {f"terrashade.{f}": f for f in FOLDERS}
    on_disk = sorted("terrashade." + ".".join(p.parent.relative_to(ROOT).parts)
                     for f in FOLDERS for p in (ROOT / f).rglob("__init__.py"))
    assert sorted(cfg["packages"]) == on_disk


def test_the_folders_bare_names_are_not_importable(tmp_path) -> None:
    code = """
import importlib, sys
for bare in ("compute", "tiles", "service"):
    try:
        importlib.import_module(bare)
    except ModuleNotFoundError:
        continue
    sys.exit(f"import {bare} worked")
import terrashade.compute, terrashade.tiles, terrashade.service.cli
from terrashade.compute.runtime.opencl import kernel_dir
from terrashade.compute.blockers.spheres import TABLE
from terrashade.tiles import demo_dem
from terrashade.tiles.store.postgres import migrations
assert (kernel_dir() / "sh.cl").is_file() and TABLE.is_file() and demo_dem().is_file() and migrations()
print(terrashade.compute.__name__)
"""
    p = subprocess.run([sys.executable, "-I", "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert p.returncode == 0 and p.stdout.strip() == "terrashade.compute", p.stderr


def test_the_command_runs_where_the_folders_are_not_on_the_path(tmp_path) -> None:
    """The installed command from a clean directory (``-I``: no current directory on ``sys.path``): every
    resource is found through the import name (the demo DEM was looked up as ``tiles`` and failed)."""
    out = tmp_path / "svf.tif"
    p = subprocess.run([sys.executable, "-I", "-m", "terrashade.service.cli", "shade", "--demo", "-o", str(out),
                        "--product", "svf", "--directions", "4", "--radius", "300", "-q"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and out.is_file(), p.stderr
