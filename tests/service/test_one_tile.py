"""Issue 26: one tile job for every edge. The same tile of a layer from the HTTP server and from
``terrashade tiles --store`` is the same bytes, for every product, with and without the layer's
blockers (the CLI dropped the blockers and took the primal route for ``vis``: 78 levels of
``shaded`` and 1.13 of ``vis`` apart)."""

from __future__ import annotations

import pytest

from terrashade.service import facts
from terrashade.tiles import archives, grid
from tests.clirun import run
from tests.service.conftest import AUTH, make_client

Z, X, Y = 12, 691, 1587
DT = "2026-12-13T10:00-08:00"
DIRECTIONS, RADIUS = 8, 2000


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    d = tmp_path_factory.mktemp("one")
    with make_client(d) as c:
        yield c, d / "s.sqlite", d


def _cli_tile(capsys, store, out, product: str, *extra: str) -> bytes:
    w, s, e, n = grid.bounds(Z, X, Y)
    dx, dy = (e - w) / 4, (n - s) / 4
    argv = ["tiles", "--store", str(store), "--layer", "sierra", "-o", str(out), "--product", product, "--zooms",
            str(Z), f"--bbox={w + dx},{s + dy},{e - dx},{n - dy}", "--directions", str(DIRECTIONS), "--radius",
            str(RADIUS), "--no-cache", "-q", *extra]
    if product in facts.TILE_RENDER_PRODUCTS:
        argv += ["--datetime", DT]
    code, _, err = run(capsys, *argv)
    assert code == 0, err
    data = archives.read_tile(out, Z, X, Y)
    assert data is not None
    return data


def _http_tile(client, product: str, **q: object) -> bytes:
    fmt = facts.TILE_FORMATS[product][0]
    params: dict = {"product": product, "directions": DIRECTIONS, "radius_m": RADIUS, **q}
    if product in facts.TILE_RENDER_PRODUCTS:
        params["datetime"] = DT
    r = client.get(f"/layers/sierra/tiles/WebMercatorQuad/{Z}/{X}/{Y}.{fmt}", params=params)
    assert r.status_code == 200, r.text
    return r.content


def test_the_server_and_the_command_line_make_the_same_tile(capsys, served) -> None:
    client, store, d = served
    bare = {}
    for p in facts.TILE_PRODUCTS:
        bare[p] = _http_tile(client, p)
        assert _cli_tile(capsys, store, d / f"{p}.mbtiles", p) == bare[p], p
    w, s, e, n = grid.bounds(Z, X, Y)
    ball = {"id": "ball", "lon": (w + e) / 2, "lat": (s + n) / 2, "height_m": 3300.0, "radius_m": 150.0}
    assert client.put("/layers/sierra/blockers", json={"blockers": [ball]}, headers=AUTH).status_code == 200
    try:
        for p in facts.TILE_PRODUCTS:
            served_tile = _http_tile(client, p)
            assert _cli_tile(capsys, store, d / f"{p}-b.mbtiles", p) == served_tile, p
            if p != "horizon":  # horizons are the terrain's alone
                assert served_tile != bare[p], f"{p}: the blocker changed nothing"
            assert _cli_tile(capsys, store, d / f"{p}-nb.mbtiles", p, "--no-blockers") == bare[p], p
            assert _http_tile(client, p, blockers="false") == bare[p], p
    finally:
        client.put("/layers/sierra/blockers", json={"blockers": []}, headers=AUTH)


def test_a_cli_lighting_the_server_cannot_say_keeps_its_own_key(capsys, served) -> None:
    """An RGB irradiance is beyond a tile request: the job carries the command line's own lighting and a
    key of its own, never the server's."""
    from terrashade.service.cli import tile_commands

    client, store, d = served
    a = _cli_tile(capsys, store, d / "grey.mbtiles", "shaded", "--sun-irradiance", "3,3,3")
    b = _cli_tile(capsys, store, d / "warm.mbtiles", "shaded", "--sun-irradiance", "3,2.5,2")
    assert a == _http_tile(client, "shaded", sun_irradiance=3) and b != a
    import argparse

    from terrashade.service.cli import build_parser

    ns = build_parser().parse_args(["tiles", "--store", str(store), "--layer", "sierra", "-o", "x.pmtiles",
                                    "--sun-irradiance", "3,2.5,2"])
    assert tile_commands._tile_light(ns) is None and isinstance(ns, argparse.Namespace)


def test_views_and_tiles_at_once_equal_their_serial_selves(tmp_path) -> None:
    """Views and tiles share the compute pool and one device; a view's renderer goes through the
    backend (its lock), so frames and tiles made at once are the bytes each makes alone."""
    from concurrent.futures import ThreadPoolExecutor

    cam = {"lon": -119.27, "lat": 37.43, "look_lon": -119.25, "look_lat": 37.44, "look_height_m": 3000,
           "width": 96, "height": 64, "range_m": 3000, "directions": 8}
    asks = [("/layers/sierra/views.png", {**cam, "height_m": 3600 + 40 * i}) for i in range(3)]
    asks += [(f"/layers/sierra/tiles/WebMercatorQuad/12/{x}/1587.png", {"datetime": DT, "directions": DIRECTIONS})
             for x in (690, 691, 692)]
    order = [asks[i // 2 + (i % 2) * 3] for i in range(6)]  # view, tile, view, tile, ...

    def fetch(c, path: str, q: dict) -> bytes:  # noqa: ANN001
        r = c.get(path, params=q)
        assert r.status_code == 200, r.text
        return r.content

    for d in ("serial", "together"):
        (tmp_path / d).mkdir()
    with make_client(tmp_path / "serial") as a:
        alone = [fetch(a, p, q) for p, q in order]
    with make_client(tmp_path / "together") as b, ThreadPoolExecutor(6) as ex:
        together = list(ex.map(lambda pq: fetch(b, *pq), order))
    assert together == alone


@pytest.mark.parametrize("product", ["shaded", "vis", "svf"])
def test_a_cold_tile_computes_its_reach_once_and_reads_the_cache_once(served, monkeypatch, product) -> None:
    """Issue 26 D3: one TileTask per request. A cold tile with a blocker in reach plans its reach once
    (it was 3, up to 9 with blockers) and reads the result cache once (it was twice); a warm one the same."""
    from terrashade.service.jobs import reach as reach_mod, tile_requests, tile_task
    from terrashade.tiles.store import TileStore

    client, _, _ = served
    w, s, e, n = grid.bounds(Z, X, Y)
    ball = {"id": "ball", "lon": (w + e) / 2, "lat": (s + n) / 2, "height_m": 3300.0, "radius_m": 150.0}
    calls = {"reach": 0, "get_result": 0}

    def counted(name, fn):
        def f(*a, **k):
            calls[name] += 1
            return fn(*a, **k)
        return f

    monkeypatch.setattr(tile_requests, "reach", counted("reach", reach_mod.reach))
    monkeypatch.setattr(tile_task, "tile_reach", counted("reach", reach_mod.reach))
    monkeypatch.setattr(TileStore, "get_result", counted("get_result", TileStore.get_result))
    try:
        assert client.put("/layers/sierra/blockers", json={"blockers": [ball]}, headers=AUTH).status_code == 200
        for warm in (False, True):
            calls.update(reach=0, get_result=0)
            params = {"exposure": 0.25 if product == "shaded" else None}  # (a key no other test made)
            params["junk"] = "warm" if warm else None  # (past the in-memory hot tiles, to the store)
            body = _http_tile(client, product, **{k: v for k, v in params.items() if v is not None},
                              **({"radius_m": RADIUS + 1} if product != "shaded" else {}))
            assert body
            assert calls == {"reach": 1, "get_result": 1}, (warm, calls)
    finally:
        client.put("/layers/sierra/blockers", json={"blockers": []}, headers=AUTH)
