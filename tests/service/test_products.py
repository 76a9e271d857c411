"""Issue 26: the tile products are one table (``service.facts.TILES``) that code asks, not strings it
compares."""

from __future__ import annotations

import ast

import pytest

from terrashade.service import facts
from tests.conftest import ROOT

BLOCKER_RULES = {"none", "sky", "log", "ratio", "difference"}


def test_every_row_is_whole() -> None:
    from terrashade.compute.pipeline.radiance import RENDER_PRODUCTS

    for p in facts.TILES.values():
        assert p.formats and set(p.formats) <= set(facts.MEDIA_TYPES), p.name
        assert p.blockers in BLOCKER_RULES and p.horizon in ("auto", "exact") and p.vis_domain in ("log", "primal")
        assert not p.lit or p.name in RENDER_PRODUCTS
        assert p.packed is None or set(facts.PACKED_FORMATS) <= set(p.formats), p.name
        assert not p.normals or p.packed, p.name
        assert (p.vis_domain == "log") == (p.blockers == "log"), p.name  # the log route is how they compose
        assert not p.sun_shadow or p.lit, p.name
    assert facts.TILES["horizon"].directions == facts.HORIZON_DIRECTIONS
    assert facts.TILE_RENDER_PRODUCTS == ("shaded", "transfer") and facts.PACKED_PRODUCTS == ("transfer", "horizon")
    with pytest.raises(ValueError, match="must be one of"):
        facts.tile_product("hillshade")


def _string_comparisons(path) -> list[str]:  # noqa: ANN001
    """Comparisons of a name or attribute called ``product`` with tile product names, in a file."""
    names = set(facts.TILE_PRODUCTS)
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Compare):
            continue
        sides = [node.left, *node.comparators]
        named = any(isinstance(s, (ast.Name, ast.Attribute)) and "product" in ast.unparse(s) for s in sides)
        consts = {c.value for s in sides for c in ast.walk(s) if isinstance(c, ast.Constant)}
        if named and consts & names:
            found.append(f"{path.name}:{node.lineno}: {ast.unparse(node)}")
    return found


def test_jobs_and_the_http_room_ask_the_table() -> None:
    files = sorted((ROOT / "service" / "jobs").glob("*.py")) + sorted((ROOT / "service" / "http").rglob("*.py"))
    assert [hit for f in files for hit in _string_comparisons(f)] == []


def test_the_scan_finds_a_comparison(tmp_path) -> None:
    f = tmp_path / "x.py"
    f.write_text('if job.product in ("vis", "logvis"):\n    pass\nif q.product != "shaded":\n    pass\n')
    assert len(_string_comparisons(f)) == 2
