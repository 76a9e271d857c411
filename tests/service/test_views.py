"""Issue 29 D4: views behave like tiles: bad cameras are 422s, HEAD, a content-keyed result cache, ETags
that come back with their inputs, and a view lane in the compute pool that leaves tiles their threads."""

from __future__ import annotations

import asyncio
import time

import pytest

from terrashade.service.errors import QueueFull
from terrashade.service.http.pool import ComputePool
from terrashade.service.jobs import view_requests
from tests.service.conftest import AUTH

CAM = {"lon": -119.27, "lat": 37.43, "height_m": 3600, "look_lon": -119.25, "look_lat": 37.44,
       "look_height_m": 3000, "width": 64, "height": 48, "range_m": 3000, "directions": 8}
BALL = {"id": "ball", "lon": -119.25, "lat": 37.44, "height_m": 3300, "radius_m": 120}


def test_a_camera_under_the_terrain_is_a_422_with_the_depth(client) -> None:
    r = client.get("/layers/sierra/views.png", params={**CAM, "height_m": 100})
    assert r.status_code == 422, r.text
    assert "under the terrain" in r.json()["detail"] and "height_m" in r.json()["detail"]
    assert "etag" not in r.headers


@pytest.mark.parametrize("extra", [{"heading_deg": 90}, {"pitch_deg": -30}, {"heading_deg": 0, "pitch_deg": -15}])
def test_a_look_at_with_a_heading_or_pitch_is_a_422(client, extra) -> None:
    r = client.get("/layers/sierra/views.png", params={**CAM, **extra})
    assert r.status_code == 422 and "look_" in r.json()["detail"], r.text


def test_head_answers_gets_headers_and_renders_nothing(client, monkeypatch) -> None:
    cam = {**CAM, "width": 40}
    calls = []
    real = view_requests.render_view
    monkeypatch.setattr(view_requests, "render_view", lambda *a: calls.append(1) or real(*a))
    head = client.head("/layers/sierra/views.png", params=cam)
    assert head.status_code == 200 and head.content == b"" and not calls
    get = client.get("/layers/sierra/views.png", params=cam)
    assert get.status_code == 200 and len(calls) == 1
    for k in ("etag", "cache-control", "content-type", "vary"):
        assert head.headers[k] == get.headers[k], k
    again = client.head("/layers/sierra/views.png", params=cam)
    assert again.headers["content-length"] == str(len(get.content)) and len(calls) == 1


def test_an_identical_view_comes_from_the_result_cache(client, monkeypatch) -> None:
    cam = {**CAM, "width": 48}
    first = client.get("/layers/sierra/views.png", params=cam)
    assert first.status_code == 200

    def no_work(*_a, **_k):
        raise AssertionError("an identical view was rendered again")

    monkeypatch.setattr(view_requests, "store_place", no_work)
    t = time.perf_counter()
    second = client.get("/layers/sierra/views.png", params=cam)
    took = time.perf_counter() - t
    assert second.status_code == 200 and second.content == first.content
    assert second.headers["etag"] == first.headers["etag"]
    print(f"identical view from the result cache: {took * 1000:.1f} ms")
    # a parameter that changes the picture is another entry
    monkeypatch.undo()
    other = client.get("/layers/sierra/views.png", params={**cam, "exposure": 1})
    assert other.status_code == 200 and other.headers["etag"] != first.headers["etag"]


def test_a_views_etag_comes_back_when_its_blocker_is_removed(client) -> None:
    client.put("/layers/sierra/blockers", json={"blockers": []}, headers=AUTH)
    before = client.get("/layers/sierra/views.png", params=CAM)
    client.put("/layers/sierra/blockers", json={"blockers": [BALL]}, headers=AUTH)
    with_ball = client.get("/layers/sierra/views.png", params=CAM)
    assert with_ball.headers["etag"] != before.headers["etag"] and with_ball.content != before.content
    client.put("/layers/sierra/blockers", json={"blockers": []}, headers=AUTH)
    after = client.get("/layers/sierra/views.png", params=CAM)
    assert after.headers["etag"] == before.headers["etag"] and after.content == before.content
    # a blocker far from the window changes nothing either
    far = {**BALL, "id": "far", "lon": -118.0, "lat": 36.0}
    client.put("/layers/sierra/blockers", json={"blockers": [far]}, headers=AUTH)
    assert client.get("/layers/sierra/views.png", params=CAM).headers["etag"] == before.headers["etag"]
    client.put("/layers/sierra/blockers", json={"blockers": []}, headers=AUTH)


def test_a_burst_of_views_leaves_tiles_their_threads() -> None:
    """Two threads, a view lane of one: three slow views and then a tile; the tile runs at once on the
    thread the views may not take, and ends first."""
    done: list[str] = []

    def job(name: str, s: float):
        def run():
            time.sleep(s)
            done.append(name)
            return name
        return run

    async def main() -> None:
        pool = ComputePool(2, 8, lanes={"view": 1})
        try:
            views = [asyncio.create_task(pool.run(f"v{i}", job(f"view{i}", 0.4), lane="view")) for i in range(3)]
            await asyncio.sleep(0.05)
            assert pool.lane_waiting["view"] == 2
            await pool.run("t", job("tile", 0.05))
            assert done == ["tile"], done
            await asyncio.gather(*views)
        finally:
            pool.close()
        assert done == ["tile", "view0", "view1", "view2"]

    asyncio.run(main())


def test_a_full_view_lane_refuses_at_once() -> None:
    async def main() -> None:
        pool = ComputePool(2, 2, lanes={"view": 1})
        try:
            runs = [asyncio.create_task(pool.run(f"v{i}", lambda: time.sleep(0.3), lane="view")) for i in range(3)]
            await asyncio.sleep(0.05)
            with pytest.raises(QueueFull):
                await pool.run("v9", lambda: None, lane="view")
            await asyncio.gather(*runs)
        finally:
            pool.close()

    asyncio.run(main())


@pytest.mark.parametrize("path", [
    "/layers", "/layers/sierra", "/layers/sierra/tilejson.json", "/layers/sierra/dem/tilejson.json",
    "/layers/sierra/style.json", "/layers/sierra/wmts/1.0.0/WMTSCapabilities.xml",
    "/layers/sierra/wmts?service=WMTS&request=GetCapabilities", "/layers/sierra/cesium/layer.json",
    "/layers/sierra/dem/12/691/1587?encoding=mapbox", "/layers/sierra/spheres", "/healthz",
])
def test_every_get_answers_head_with_its_headers(client, path) -> None:
    """Every door answers HEAD (it was 405 on the JSON and XML documents and the DEM tiles)."""
    get = client.get(path, headers={"Origin": "https://example.org"})
    head = client.head(path, headers={"Origin": "https://example.org"})
    assert head.status_code == get.status_code == 200, (path, head.status_code, get.status_code)
    assert head.content == b""
    for k in ("etag", "cache-control", "content-type", "access-control-allow-origin", "vary"):
        assert head.headers.get(k) == get.headers.get(k), (path, k)
