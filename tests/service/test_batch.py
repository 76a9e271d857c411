"""Batch pyramids on Dask: identical to one process, worker loss, resume, bad input."""

from __future__ import annotations

import os
import signal
import time

import pytest

from terrashade.compute.pipeline.terrain import TerrainParams
from terrashade.service.jobs import batch, tiles as tilejobs
from terrashade.tiles import archives, demo_dem
from tests.clirun import run
from tests.conftest import window_budget_mb

ZOOMS = (11, 12)
ARGS = ["--zoom", "11-12", "--product", "svf", "--radius", "2000", "--directions", "8", "-q"]


def _job() -> batch.BatchJob:
    return batch.BatchJob(str(demo_dem()), tilejobs.TileJob("svf", TerrainParams(directions=8), radius_m=2000.0))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The pyramid shaded in this process."""
    out = tmp_path_factory.mktemp("ref") / "ref.pmtiles"
    from terrashade.service import cli

    assert cli.main(["tiles", "--demo", "-o", str(out), "--scheduler", "sync", *ARGS]) == 0
    return out


@pytest.mark.slow  # a LocalCluster: processes, start-up, tens of seconds on 2 cores
def test_local_cluster_is_byte_identical_to_one_process(capsys, tmp_path, reference) -> None:
    out = tmp_path / "dask.pmtiles"
    code, stdout, err = run(capsys, "tiles", "--demo", "-o", str(out), "--workers", "2", *ARGS)
    assert code == 0, err
    assert "Dask, 2 workers" in stdout and "tiles/s" in stdout
    assert out.read_bytes() == reference.read_bytes()
    assert not (tmp_path / "dask.pmtiles.journal").exists()


@pytest.mark.slow  # a LocalCluster: processes, start-up, tens of seconds on 2 cores
def test_a_killed_worker_does_not_lose_tiles(tmp_path, reference) -> None:
    from distributed import Client, LocalCluster

    tasks = batch.plan(demo_dem(), ZOOMS, metatile=2)
    assert len(tasks) >= 6
    out = tmp_path / "k.pmtiles"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      host="127.0.0.1") as cluster, Client(cluster) as client:
        pids = list(client.run(os.getpid).values())
        killed = []

        def kill_one(k: int) -> None:
            if k == 0 and not killed:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        journal = archives.Journal(out, "sig", resume=False)
        rep = batch.run(_job(), tasks, journal, batch.Engine(client=client), on_result=kill_one)
        assert killed and rep["tasks"] == len(tasks)
        journal.finish(archives.open_writer(out, "png", {"name": "k"}))
    ref_journal = archives.Journal(tmp_path / "r.pmtiles", "sig", resume=False)
    batch.run(_job(), tasks, ref_journal, batch.Engine("sync"))
    ref = {(z, x, y): d for z, x, y, d in ref_journal._con.execute("SELECT z, x, y, data FROM tiles")}
    ref_journal.close()
    for key, data in ref.items():
        assert archives.read_tile(out, *key) == data, key


def test_resume_after_an_interrupt_writes_each_tile_once(tmp_path) -> None:
    tasks = batch.plan(demo_dem(), ZOOMS, metatile=2)
    out = tmp_path / "r.mbtiles"
    journal = archives.Journal(out, "sig", resume=False)

    def stop(k: int) -> None:
        if k == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        batch.run(_job(), tasks, journal, batch.Engine("sync"), on_result=stop)
    staged = journal.count()
    journal.close()
    assert staged > 0 and not out.exists()
    with pytest.raises(archives.ArchiveError, match="different job"):
        archives.Journal(out, "other", resume=True)
    journal = archives.Journal(out, "sig", resume=True)
    rep = batch.run(_job(), tasks, journal, batch.Engine("sync"))
    assert rep["tiles_skipped"] >= staged and rep["tasks"] < len(tasks)
    n = journal.finish(archives.open_writer(out, "png", {"name": "r"}))
    assert n == staged + rep["tiles_written"]  # journal rows are inserted once: a second write would fail
    import sqlite3

    con = sqlite3.connect(out)
    assert con.execute("SELECT COUNT(*) FROM tiles").fetchone()[0] == n
    con.close()


def test_resume_from_the_cli_and_idempotent_reruns(capsys, tmp_path, reference) -> None:
    out = tmp_path / "tree"
    code, stdout, err = run(capsys, "tiles", "--demo", "-o", str(out), "--scheduler", "sync", *ARGS)
    assert code == 0, err
    first = {p.relative_to(out): p.read_bytes() for p in out.rglob("*.png")}
    code, stdout, err = run(capsys, "tiles", "--demo", "-o", str(out), "--scheduler", "sync", "--resume", *ARGS)
    assert code == 0 and {p.relative_to(out): p.read_bytes() for p in out.rglob("*.png")} == first
    assert len(first) == len(_pm(reference))


def _pm(path) -> list:
    from pmtiles.reader import MmapSource, all_tiles

    with open(path, "rb") as f:
        return list(all_tiles(MmapSource(f)))


def test_bad_batches(capsys, tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(batch, "CONNECT_TIMEOUT_S", 1.0)  # (5 s in use; the message is the point here)
    t0 = time.perf_counter()
    code, out, err = run(capsys, "tiles", "--demo", "-o", str(tmp_path / "a.pmtiles"), "--scheduler",
                         "tcp://127.0.0.1:9", *ARGS)
    assert code == 1 and "cannot reach the Dask scheduler" in err and time.perf_counter() - t0 < 30
    foreign = tmp_path / "foreign.mbtiles"
    foreign.write_bytes(b"someone else's data")
    code, out, err = run(capsys, "tiles", "--demo", "-o", str(foreign), "--scheduler", "sync", *ARGS)
    assert code == 2 and "--overwrite" in err and foreign.read_bytes() == b"someone else's data"
    code, out, err = run(capsys, "tiles", "--demo", "-o", str(tmp_path / "z.pmtiles"), "--scheduler", "sync",
                         "--zoom", "15", "--bbox=-119.25,37.44,-119.245,37.445", "--product", "svf", "-q",
                         "--directions", "8", "--radius", "500")
    assert code == 0 and "finer than the data" in err


@pytest.mark.slow  # a LocalCluster: processes, start-up, tens of seconds on 2 cores
def test_shade_windows_on_a_local_cluster_equal_one_process(capsys, tmp_path, monkeypatch) -> None:
    """A raster too large for the memory budget: its windows (with halos) shaded on 2 workers give the
    same raster as in this process."""
    import numpy as np
    import rasterio

    monkeypatch.setenv("TERRASHADE_MEMORY_MB", window_budget_mb(12))  # 1100² x 68 B/px = 82 MB: 16 windows
    outs = []
    for extra in ([], ["--workers", "2"]):
        out = tmp_path / f"svf{len(extra)}.tif"
        code, stdout, err = run(capsys, "shade", "--demo", "-o", str(out), "--radius", "1500", "--directions", "8",
                                "-q", *extra)
        assert code == 0, err
        with rasterio.open(out) as ds:
            outs.append(ds.read(1))
    assert np.array_equal(outs[0], outs[1], equal_nan=True)


def test_a_full_disk_stops_cleanly_and_resumes(capsys, tmp_path, monkeypatch, reference) -> None:
    from terrashade.tiles.errors import DiskFull

    calls = {"n": 0}
    real_record = archives.Journal.record

    def record(self, tiles, empty):
        calls["n"] += 1
        if calls["n"] == 2:
            raise DiskFull(self.path, "database or disk is full")
        return real_record(self, tiles, empty)

    monkeypatch.setattr(archives.Journal, "record", record)
    out = tmp_path / "full.pmtiles"
    code, stdout, err = run(capsys, "tiles", "--demo", "-o", str(out), "--scheduler", "sync", *ARGS)
    assert code == 1 and "disk is full" in err and "--resume" in err and "Traceback" not in err
    assert not out.exists() and (tmp_path / "full.pmtiles.journal").exists()
    monkeypatch.setattr(archives.Journal, "record", real_record)
    code, stdout, err = run(capsys, "tiles", "--demo", "-o", str(out), "--scheduler", "sync", "--resume", *ARGS)
    assert code == 0, err
    assert out.read_bytes() == reference.read_bytes()


def test_raster_batches_take_the_far_field_from_a_pyramid_built_once(tmp_path, cl_backend, monkeypatch) -> None:
    """Issue 16: ``terrashade tiles DEM`` reads the far field from the source's coarser zooms, built once
    into a store, as the tile server reads its layer's: a batch tile equals the server's tile."""
    from terrashade.tiles.ingest import ingest
    from terrashade.tiles.store import TileStore, array_from_bytes

    job = tilejobs.TileJob("svf", TerrainParams(directions=8), radius_m=30_000.0, fmt="npy")
    t = (12, 691, 1587)
    mt = next(m for m in batch.plan(demo_dem(), (12, 12), metatile=1) if t in m.tiles)
    zooms = batch.far_zooms([mt], 256, job.radius_m)
    assert zooms is not None and zooms[1] == 11 and zooms[0] <= 9
    pyr = batch.build_pyramid(demo_dem(), tmp_path / "p.sqlite", zooms, 256, 1)
    monkeypatch.setattr(batch, "backend_here", lambda b: cl_backend)
    got = batch.shade_metatile(batch.BatchJob(str(demo_dem()), job, pyramid=pyr), mt)
    tile = array_from_bytes(next(d for z, x, y, d in got if (z, x, y) == t))
    st = TileStore(tmp_path / "s.sqlite")
    ingest(demo_dem(), st, "sierra", zooms=(zooms[0], 12))
    task = tilejobs.tile_task(st, "sierra", *t, job)
    served = array_from_bytes(tilejobs.render_tile(task, cl_backend, use_cache=False).data)
    assert abs(float(tile.mean()) - float(served.mean())) < 1e-3 and float(abs(tile - served).max()) < 0.02
    # without the pyramid the whole 30 km is read at full resolution (the old way): the same tile, slower
    old = batch.shade_metatile(batch.BatchJob(str(demo_dem()), job), mt)
    assert float(abs(array_from_bytes(old[0][3]) - tile).mean()) < 5e-3
