"""A landed version of terrashade beside the working tree, for benchmarks that pair the two in one run.

``package_path(ref)`` exports the commit ``ref`` (``git archive``, no worktree is registered) once into
``~/.cache/terrashade-bench/trees/<sha>/`` and returns the folder to put first on ``PYTHONPATH``: there,
``terrashade`` is that commit's three top-level folders, as the editable install maps this tree's. A
benchmark then runs the same measuring code (its own, from this tree's ``tests``) in a child process
under each version, one beside the other, so both see the same machine load (this VM's speed drifts by up
to 1.8x within minutes: figures from different runs do not compare).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CACHE = Path.home() / ".cache" / "terrashade-bench" / "trees"
FOLDERS = ("compute", "tiles", "service")
"""The folders that make the ``terrashade`` import name (pyproject.toml)."""


def resolve(ref: str) -> str:
    """The full commit id of ``ref`` in this repository."""
    return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", f"{ref}^{{commit}}"], check=True,
                          capture_output=True, text=True).stdout.strip()


def package_path(ref: str) -> Path:
    """The folder whose ``terrashade`` is commit ``ref`` (exported once, then reused)."""
    sha = resolve(ref)
    top = CACHE / sha
    pkg = top / "pkg" / "terrashade"
    if pkg.is_dir():
        return top / "pkg"
    top.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=top) as tmp:
        tar = Path(tmp) / "src.tar"
        subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", "-o", str(tar), sha, *FOLDERS],
                       check=True, capture_output=True)
        staged = Path(tmp) / "terrashade"
        staged.mkdir()
        with tarfile.open(tar) as tf:
            tf.extractall(staged, filter="data")
        (top / "pkg").mkdir(exist_ok=True)
        os.replace(staged, pkg)
    return top / "pkg"


def run_json(ref: str | None, code: str, timeout_s: float = 1800.0) -> dict:
    """Run ``code`` (Python that prints one JSON object last) in a child process under commit ``ref``
    (None: this working tree), with this tree's ``tests`` importable; the object it printed."""
    env = dict(os.environ)
    if ref is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(package_path(ref)), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    prelude = f"import sys; sys.path.insert(1, {str(ROOT)!r})\n"
    p = subprocess.run([sys.executable, "-c", prelude + code], env=env, capture_output=True, text=True,
                       timeout=timeout_s, check=False)
    if p.returncode != 0:
        raise RuntimeError(f"the run under {ref or 'this tree'} failed: {p.stderr.strip()[-800:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])
