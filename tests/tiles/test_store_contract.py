"""The store's contract: every backend behind :mod:`tiles.store.interfaces` passes this suite (the
SQLite default here; ``tests/stores.py`` lists the backends). What is particular to SQLite (WAL, file
locks, a killed writer, a full disk, a damaged file) is in ``test_store.py``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from terrashade.tiles import codecs, grid
from terrashade.tiles.errors import HeightsOutOfRange, TileNotFound, WrongTileShape
from terrashade.tiles.store import interfaces, params_hash, result_key, sphere_box, tile_box, window_box
from tests.stores import BACKENDS, StoreMaker


@pytest.fixture(params=BACKENDS)
def make(request, tmp_path) -> StoreMaker:
    """Opens this test's store of the backend (the same store at each call), closed after the test."""
    m = StoreMaker(request.param, tmp_path)
    yield m
    m.close()


@pytest.fixture
def store(make):
    s = make()
    s.create_layer("dem", tile_size=256)
    return s


def _tile(v: float) -> np.ndarray:
    return np.full((256, 256), v, np.float32) + np.arange(256, dtype=np.float32)[None, :] * 0.5


def test_a_store_is_every_aggregate(store) -> None:
    for aggregate in interfaces.AGGREGATES:
        assert isinstance(store, aggregate), aggregate.__name__


def test_one_clock_orders_every_write(store) -> None:
    """DEM writes and blocker changes take the next value of one clock; reads and cache writes do not."""
    v1 = store.put_dem("dem", 5, 3, 4, _tile(100))
    v2 = store.put_dem("dem", 5, 3, 4, _tile(200))
    b = store.put_blockers("air", [{"id": "a"}], [])
    v3 = store.put_dem("dem", 5, 4, 4, _tile(300))
    assert v1 < v2 < b < v3 == store.clock
    store.put_array("dem", 5, 3, 4, "p", v2, np.zeros((1, 4, 4), np.float32))
    store.put_job("j", {"state": "queued"})
    assert store.clock == v3
    assert store.get_dem("dem", 5, 3, 4).version == v2
    assert np.array_equal(store.dem_heights("dem", 5, 3, 4), _tile(200))
    assert np.array_equal(store.get_dem("dem", 5, 3, 4, version=v1).heights(), _tile(100))
    assert store.dem_tiles("dem") == [(5, 3, 4), (5, 4, 4)] and store.has_dem("dem", 5, 3, 4)
    assert not store.has_dem("dem", 5, 5, 4) and store.get_dem("dem", 5, 5, 4) is None


def test_effective_versions_of_windows_and_layers(store) -> None:
    """A window's DEM version is the newest write (deletes included) of a tile meeting it, at zooms up
    to ``max_zoom``; a layer's version moves with its own writes only."""
    store.create_layer("other")
    a = store.put_dem("dem", 8, 20, 20, _tile(1))
    b = store.put_dem("dem", 9, 40, 40, _tile(2))  # a child of 8/20/20
    store.put_dem("other", 8, 20, 20, _tile(3))
    box = tile_box(8, 20, 20)
    assert store.dem_version("dem", box) == b and store.dem_version("dem", box, max_zoom=8) == a
    assert store.dem_version("dem", tile_box(8, 22, 20)) == 0
    assert store.layer_version("dem") == b
    store.put_blockers("air", [], [])
    assert store.layer_version("dem") == b
    d = store.delete_dem("dem", 9, 40, 40)
    assert store.layer_version("dem") == d == store.dem_version("dem", box)
    assert store.dem_range("dem", 8, 20, 20) == (1.0, 1.0 + 255 * 0.5) and store.dem_range("dem", 9, 40, 40) == (0, 0)


def test_blocker_sets_are_versioned_and_bounded(make) -> None:
    s = make(keep_blocker_versions=2)
    assert s.get_blockers("air") == (0, []) and s.blockers_head("air") == 0
    v1 = s.put_blockers("air", [{"id": "a"}], [])
    v2, new = s.edit_blockers("air", lambda cur: ([*cur, {"id": "b"}], []))
    assert [b["id"] for b in new] == ["a", "b"] and s.get_blockers("air") == (v2, new)
    assert s.get_blockers("air", v1) == (v1, [{"id": "a"}])
    clock = s.clock
    with pytest.raises(RuntimeError):
        s.edit_blockers("air", lambda cur: (_ for _ in ()).throw(RuntimeError("no")))
    assert s.clock == clock and s.blockers_head("air") == v2  # a failed edit writes nothing
    v3 = s.put_blockers("air", [], [])
    assert s.blocker_versions("air") == 2 and s.blockers_head("air") == v3
    with pytest.raises(TileNotFound):
        s.get_blockers("air", v1)  # no longer kept


def test_job_records_are_shared(make) -> None:
    s = make()
    s.put_job("a", {"id": "a", "state": "running"})
    s.put_job("b", {"id": "b", "state": "done"})
    s.put_job("a", {"id": "a", "state": "failed"})
    other = make()
    assert other.get_job("a") == {"id": "a", "state": "failed"} and other.get_job("c") is None
    assert [j["id"] for j in other.jobs()] == ["b", "a"] and [j["id"] for j in other.jobs(["done"])] == ["b"]


def test_results_by_key(store) -> None:
    box = window_box(8, 20, 20, 256, 10)
    for data in (b"one", b"two"):  # a key written again holds the newest bytes, once
        store.put_result("k", layer="dem", z=8, x=20, y=20, product="svf", phash="p", inputs={"dem": 0},
                         code_version="c", media_type="image/png", data=data, window=box)
    assert store.get_result("k") == ("image/png", b"two") and store.result_count() == 1
    assert store.get_result("nope") is None and store.cache_bytes() >= 3
    with pytest.raises(ValueError):
        store.put_result("e", layer="dem", z=8, x=20, y=20, product="svf", phash="p", inputs={}, code_version="c",
                         media_type="image/png", data=b"", window=box)
    assert store.purge(["k", "nope"]) == 1 and store.get_result("k") is None


def test_identity_is_the_stores_own(make, tmp_path) -> None:
    a, again = make(), make()
    assert a.identity == again.identity and len(a.identity) >= 16 and a.ping()
    other = StoreMaker(make.backend, tmp_path / "other")
    try:
        assert other().identity != a.identity
    finally:
        other.close()


def test_delete_is_a_tombstone_version_and_prune_keeps_the_newest(store) -> None:
    for v in (1, 2, 3):
        store.put_dem("dem", 5, 3, 4, _tile(v))
    box = tile_box(5, 3, 4)
    before = store.dem_version("dem", box)
    assert store.prune("dem", keep=1) == 2
    assert store.dem_version("dem", box) == before
    dv = store.delete_dem("dem", 5, 3, 4)
    assert store.get_dem("dem", 5, 3, 4) is None and store.dem_version("dem", box) == dv > before
    assert store.dem_tiles("dem") == []
    with pytest.raises(TileNotFound):
        store.delete_dem("dem", 5, 3, 4)


def test_unchanged_heights_are_not_rewritten(store) -> None:
    v = store.put_dem("dem", 5, 3, 4, _tile(7))
    assert store.put_dem("dem", 5, 3, 4, _tile(7), skip_unchanged=True) is None
    # the same heights in another encoding: _tile(7) is a multiple of 0.5 m, which Terrain-RGB's
    # 0.1 m steps hold exactly, so the bytes decode to the heights stored and nothing is written
    b = codecs.encode(_tile(7), "mapbox")
    assert np.array_equal(codecs.decode(b, "mapbox"), _tile(7))
    assert store.put_dem("dem", 5, 3, 4, b, "mapbox", skip_unchanged=True) is None
    assert store.clock == v
    # heights that Terrain-RGB rounds (0.03 m off its steps) are a change: a new version
    off = _tile(7) + np.float32(0.03)
    w = store.put_dem("dem", 5, 3, 4, off)
    assert store.put_dem("dem", 5, 3, 4, codecs.encode(off, "mapbox"), "mapbox", skip_unchanged=True) == w + 1
    assert store.clock == w + 1 and np.array_equal(store.dem_heights("dem", 5, 3, 4), _tile(7))


@pytest.mark.parametrize("bad", [
    lambda: codecs.encode(_tile(1), "mapbox")[:500],
    lambda: b"not an image",
    lambda: codecs.encode(np.zeros((512, 512)), "mapbox"),
])
def test_bad_tiles_write_nothing(store, bad) -> None:
    clock = store.clock
    with pytest.raises((codecs.CorruptTile, WrongTileShape, codecs.HeightsOutOfRange, ValueError)):
        store.put_dem("dem", 5, 3, 4, bad(), "mapbox")
    assert store.clock == clock and store.dem_tiles("dem") == []


@pytest.mark.parametrize("value", [np.nan, 9500.0, -13000.0])
def test_bad_heights_write_nothing(store, value) -> None:
    h = _tile(0)
    h[10, 10] = value
    with pytest.raises(HeightsOutOfRange):
        store.put_dem("dem", 5, 3, 4, h)
    with pytest.raises(grid.TileOutOfGrid):
        store.put_dem("dem", 5, 32, 4, _tile(0))
    assert store.clock == 0 and store.dem_tiles("dem") == []


def test_a_failed_bulk_write_leaves_nothing(store) -> None:
    with pytest.raises(HeightsOutOfRange):
        with store.bulk() as w:
            w.put_dem("dem", 5, 3, 4, _tile(1))
            w.put_dem("dem", 5, 4, 4, _tile(np.nan))
    assert store.dem_tiles("dem") == [] and store.clock == 0


def _cache(store, layer, z, x, y, halo_px, *, scene=None, product="svf") -> str:
    box = window_box(z, x, y, 256, halo_px)
    inputs = {"dem": store.dem_version(layer, box, max_zoom=z), "blockers": 0}
    key = result_key(layer, z, x, y, product, params_hash({"p": 1}), inputs, "test")
    store.put_result(key, layer=layer, z=z, x=x, y=y, product=product, phash="p", inputs=inputs,
                     code_version="test", media_type="image/png", data=b"tile", window=box, scene=scene,
                     scene_version=store.blockers_head(scene) if scene else 0)
    return key


def test_dem_invalidation_is_exactly_the_windows_that_meet_the_tile(store) -> None:
    """Results at z = 8 (halo 100 px) and z = 9, 7; a change at 8/20/20 stales, by brute force, those
    at zoom >= 8 whose window box meets the tile's box, and nothing else."""
    for x in range(18, 23):
        for y in range(18, 23):
            store.put_dem("dem", 8, x, y, _tile(x + y))
    keys = {}
    for z, rng_ in ((8, range(17, 24)), (9, range(38, 44)), (7, range(9, 12))):
        for x in rng_:
            for y in rng_:
                keys[(z, x, y)] = _cache(store, "dem", z, x, y, 100)
    assert store.stale_for_dem("dem", 8, 20, 20) == []  # nothing shaded from older data yet
    store.put_dem("dem", 8, 20, 20, _tile(1000))
    got = {(r.z, r.x, r.y) for r in store.stale_for_dem("dem", 8, 20, 20)}
    tb = tile_box(8, 20, 20)
    want = set()
    for (z, x, y) in keys:
        wb = window_box(z, x, y, 256, 100)
        if z >= 8 and wb[0] < tb[2] and wb[2] > tb[0] and wb[1] < tb[3] and wb[3] > tb[1]:
            want.add((z, x, y))
    assert got == want and len(want) == 9 + 16  # 3 x 3 at z8 (100 px < a tile); at z9 the children and their ring
    # a fresh result keyed on the new version is a new key; the stale ones are purged
    new_key = _cache(store, "dem", 8, 20, 20, 100)
    assert new_key != keys[(8, 20, 20)] and store.get_result(new_key) is not None
    n = store.result_count()
    assert store.purge(r.key for r in store.stale_for_dem("dem", 8, 20, 20)) == len(want)
    assert store.result_count() == n - len(want)
    # untouched results keep their keys: same effective versions
    far = window_box(8, 17, 17, 256, 100)
    assert result_key("dem", 8, 17, 17, "svf", params_hash({"p": 1}),
                      {"dem": store.dem_version("dem", far, max_zoom=8), "blockers": 0}, "test") == keys[(8, 17, 17)]


def test_blocker_invalidation_uses_old_and_new_footprints(store) -> None:
    z = 12
    zz, x0, y0 = grid.tile_for(11.0, 47.0, z)
    keys = {(x, y): _cache(store, "dem", z, x, y, 50, scene="airport") for x in range(x0 - 3, x0 + 4)
            for y in range(y0 - 3, y0 + 4)}
    old = sphere_box(11.0, 47.0, 300.0)
    new = sphere_box(11.1, 47.0, 300.0)  # 7.6 km east
    store.put_blockers("airport", [{"id": "a1", "lon": 11.1, "lat": 47.0, "height_m": 900, "radius_m": 6}],
                       [old, new])
    got = {(r.x, r.y) for r in store.stale_for_blockers("airport", [old, new])}
    want = set()
    for (x, y) in keys:
        wb = window_box(z, x, y, 256, 50)
        if any(wb[0] < b[2] and wb[2] > b[0] and wb[1] < b[3] and wb[3] > b[1] for b in (old, new)):
            want.add((x, y))
    assert got == want and (x0, y0) in got
    _, nx, _ = grid.tile_for(11.1, 47.0, z)
    assert any(x == nx for x, _ in got)
    assert store.get_blockers("airport")[1][0]["id"] == "a1"
    assert store.stale_for_blockers("other", [old]) == []


def test_hf_logsh_cache_is_tied_to_the_dem_version(store) -> None:
    v = store.put_dem("dem", 5, 3, 4, _tile(1))
    a = np.random.default_rng(0).normal(size=(16, 256, 256)).astype(np.float32)
    store.put_array("dem", 5, 3, 4, "p", v, a)
    assert np.array_equal(store.get_array("dem", 5, 3, 4, "p", v), a)
    assert store.get_array("dem", 5, 3, 4, "p", v + 1) is None
    assert store.get_array("dem", 5, 3, 4, "q", v) is None
    with pytest.raises(ValueError, match="bands, rows, cols"):
        store.put_array("dem", 5, 3, 4, "p", v, a[0])


def test_threads_share_a_store(store) -> None:
    from concurrent.futures import ThreadPoolExecutor

    def put(i: int) -> int:
        return store.put_dem("dem", 6, i, 0, _tile(i))

    with ThreadPoolExecutor(4) as ex:
        versions = list(ex.map(put, range(16)))
    assert sorted(versions) == list(range(1, 17))
    assert len(store.dem_tiles("dem")) == 16


def test_layer_summary(store) -> None:
    assert store.layer_summary("dem") == {"tiles": 0, "minzoom": None, "maxzoom": None, "bounds": None,
                                          "version": 0, "heights": None}
    store.put_dem("dem", 8, 20, 20, _tile(1))
    v = store.put_dem("dem", 9, 40, 41, _tile(1))  # a child of 8/20/20: inside its bounds
    s = store.layer_summary("dem")
    assert s["tiles"] == 2 and (s["minzoom"], s["maxzoom"]) == (8, 9) and s["version"] == v
    w, so, e, n = grid.bounds(8, 20, 20)
    assert s["bounds"] == pytest.approx([w, so, e, n], abs=1e-9)
    h = _tile(1)
    assert s["heights"] == pytest.approx([float(np.nanmin(h)), float(np.nanmax(h))])  # the layer's relief
    assert json.loads(json.dumps(s)) == s  # JSON-ready for the service
    # deleted tiles leave the summary; the newest live version is reported
    store.delete_dem("dem", 9, 40, 41)
    s = store.layer_summary("dem")
    assert s["tiles"] == 1 and (s["minzoom"], s["maxzoom"]) == (8, 8) and s["version"] == v - 1
    with pytest.raises(TileNotFound):
        store.layer_summary("nope")


def test_the_caches_are_bounded_oldest_first(make) -> None:
    s = make(cache_mb=1.0)  # 1 MiB
    s.create_layer("dem")
    keys = []
    for i in range(40):
        box = window_box(8, 20 + i % 5, 20, 256, 10)
        k = result_key("dem", 8, 20 + i, 20, "svf", "p", {"dem": 0, "blockers": 0, "i": i}, "c")
        s.put_result(k, layer="dem", z=8, x=20 + i % 5, y=20, product="svf", phash="p", inputs={"dem": 0},
                     code_version="c", media_type="image/png", data=bytes([i]) * 60_000, window=box)
        keys.append(k)
    assert s.cache_bytes() <= 1 << 20
    assert s.get_result(keys[-1]) is not None and s.get_result(keys[0]) is None  # the oldest went first
    a = np.zeros((16, 256, 256), np.float32)
    s.put_array("dem", 8, 20, 20, "p", 1, a)  # 4 MiB, more than the whole cache: everything goes
    assert s.cache_bytes() <= 1 << 20 and s.get_array("dem", 8, 20, 20, "p", 1) is None
    assert s.evict(1 << 20) == 0
    with pytest.raises(ValueError, match="cache size"):
        make(cache_mb=-1)


def test_the_caches_keep_what_is_read(make) -> None:
    """Eviction went by creation time, so the most requested tiles, made first, went first and were
    shaded again (1.5 s warm answers in the soak). Reads now count: the least recently used go."""
    s = make(cache_mb=1.0)
    s.create_layer("dem")
    keys = []
    for i in range(40):
        k = result_key("dem", 8, 20 + i, 20, "svf", "p", {"dem": 0, "blockers": 0, "i": i}, "c")
        s.put_result(k, layer="dem", z=8, x=20 + i, y=20, product="svf", phash="p", inputs={"dem": 0},
                     code_version="c", media_type="image/png", data=bytes([i]) * 60_000,
                     window=window_box(8, 20 + i, 20, 256, 10))
        keys.append(k)
        assert s.get_result(keys[0]) is not None  # the first, read after every write: never evicted
    assert s.cache_bytes() <= 1 << 20 and s.get_result(keys[1]) is None
    s.flush_touches()
    other = make()  # another process's view: the read times are in the store, and its eviction goes by them
    assert other.evict(1 << 18) > 0
    assert other.get_result(keys[0]) is not None and other.get_result(keys[-4]) is None  # (3 of 60 kB kept)


def test_concurrent_writers_of_two_processes_lose_no_edit(make) -> None:
    """Blocker read-modify-writes from two handles (two replicas) at once keep every edit; the same
    result or layer written by both at once is no error (each engine's own locking)."""
    from concurrent.futures import ThreadPoolExecutor

    a, b = make(), make()
    a.create_layer("dem")
    box = window_box(8, 20, 20, 256, 10)

    def edits(s, tag: str) -> None:
        for i in range(15):
            s.edit_blockers("air", lambda cur, i=i: ([*cur, {"id": f"{tag}{i}"}], []))
            s.put_result("same", layer="dem", z=8, x=20, y=20, product="svf", phash="p", inputs={"dem": 0},
                         code_version="c", media_type="image/png", data=tag.encode() * 10, window=box)
            s.create_layer("dem", exist_ok=True)

    with ThreadPoolExecutor(2) as ex:
        list(ex.map(edits, (a, b), ("a", "b")))
    v, spheres = a.get_blockers("air")
    assert sorted(s["id"] for s in spheres) == sorted(f"{t}{i}" for t in "ab" for i in range(15))
    assert a.result_count() == 1 and a.get_result("same")[1] in (b"a" * 10, b"b" * 10)
