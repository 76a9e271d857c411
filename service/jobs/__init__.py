"""The job layer: what turns :mod:`compute` and :mod:`tiles` into the service's products, for
both edges (:mod:`service.http`, :mod:`service.cli`). No web or argparse code here.

* :mod:`~service.jobs.tiles`: a tile of a store's layer (halo, horizons, blockers, encoding, cache);
  :mod:`~service.jobs.tile_requests`: a tile request's job and look-ups; :mod:`~service.jobs.shadows`:
  where blockers can change tiles;
* :mod:`~service.jobs.windows`: the windows of a large raster (``terrashade shade``);
* :mod:`~service.jobs.batch`: tile pyramids of a raster on Dask;
* :mod:`~service.jobs.points`: shading points (HTTP and CLI);
* :mod:`~service.jobs.lighting`: lights, materials, and the one sun place of an area;
* :mod:`~service.jobs.blockers`: the one blocker model (HTTP body and CLI scene file),
  :mod:`~service.jobs.blocker_sets`: a layer's blocker edits and invalidation,
  :mod:`~service.jobs.scenes`: CLI scene files;
* :mod:`~service.jobs.layers`, :mod:`~service.jobs.ingest`: DEM layers, tiles and ingest jobs.

A new product goes into :mod:`service.facts` (its formats) and :mod:`service.jobs.tiles` (over a
compute stage).
"""

from __future__ import annotations

import hashlib
from functools import lru_cache
from importlib import metadata
from pathlib import Path

RESULT_SOURCES = (("compute", ("**/*.py", "kernels/*", "tables/*")), ("tiles", ("**/*.py",)),
                  ("service", ("jobs/*.py", "facts.py")))
"""Every file whose change can change a cached tile: the compute core (Python stages, kernels,
fitted tables), the tile side (halos, frames, codecs, images), the job layer (jobs, lighting,
materials, sun places, blockers) and the facts it takes its defaults from. The edges only parse:
what they hand a job (its light, its options) is in the job's key, so their code is not here
(``tests/service/test_trust.py`` checks that every module building a job or its light is listed).
Over-inclusive on purpose (a docstring edit in a job module re-keys every tile): a stale tile is
worse than a re-render."""


@lru_cache(maxsize=1)
def code_version() -> str:
    """terrashade's version plus a hash of every source that can change a result
    (:data:`RESULT_SOURCES`): part of every cache key and ETag."""
    try:
        v = metadata.version("terrashade")
    except metadata.PackageNotFoundError:
        v = "dev"
    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for pkg, patterns in RESULT_SOURCES:
        files = sorted({p for pat in patterns for p in (root / pkg).glob(pat) if p.is_file()})
        for p in files:
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return f"{v}+{h.hexdigest()[:12]}"
