"""DEM ingest jobs of the HTTP service: an uploaded GeoTIFF checked and planned before its job
starts, then cut into the layer's tile pyramid in a thread, with progress and a heartbeat kept in
the store (a job whose process stopped is reported failed, not left running forever).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid

from terrashade.compute.errors import InvalidParameter
from terrashade.service import memory
from terrashade.tiles.errors import IngestTooLarge, TileError
from terrashade.tiles.ingest import ingest, native_zoom, open_upload, parse_zooms, plan_tiles
from terrashade.tiles.store import TileStore

log = logging.getLogger("terrashade")

JOB_STALE_S = 120.0
"""A queued or running job whose heartbeat is older than this is reported failed (its process died)."""
HEARTBEAT_S = 5.0


def _proc_stat(pid: int) -> tuple[str, str] | None:
    """``(state, start time)`` of a process from ``/proc`` (Linux), None where unknown."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read().decode("latin-1")
    except OSError:
        return None
    fields = stat[stat.rfind(")") + 2:].split()  # after the command name, which may hold spaces
    return (fields[0], fields[19]) if len(fields) > 19 else None


def owner() -> dict:
    """Who runs a job: host and process (with its start time, so a reused pid is not taken for it), and
    a first heartbeat."""
    st = _proc_stat(os.getpid())
    return {"owner": f"{socket.gethostname()}:{os.getpid()}", "owner_start": st[1] if st else None,
            "heartbeat": time.time()}


def process_gone(pid: int, start: str | None) -> bool:
    """Whether process ``pid`` of this host has stopped: no such process, a zombie (killed, not yet reaped
    by its parent), or another process that has since taken its pid."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        pass
    st = _proc_stat(pid)
    if st is None:
        return False
    return st[0] in ("Z", "X") or (start is not None and st[1] != start)


def orphaned(job: dict, at_start: bool = False) -> bool:
    """Whether a queued or running job has lost its process: a dead pid on this host, or no heartbeat."""
    if job.get("state") not in ("queued", "running"):
        return False
    host, _, pid = str(job.get("owner", "")).rpartition(":")
    if at_start and host == socket.gethostname() and pid.isdigit() and int(pid) != os.getpid() \
            and process_gone(int(pid), job.get("owner_start")):
        return True
    return time.time() - float(job.get("heartbeat", 0.0)) > JOB_STALE_S


def fail_orphan(st: TileStore, job: dict) -> dict:
    """Mark a job failed because its process stopped."""
    job = {**job, "state": "failed", "error": "interrupted: the process running it stopped (a restart?); "
                                               "upload again"}
    st.put_job(job["id"], job)
    return job


def scrub(message: str) -> str:
    """A message without the server's paths or GDAL's temporary names (``/vsimem/…``, ``/tmp/…``)."""
    import re

    return re.sub(r"(/vsimem/|/vsi\w+/|/tmp/|/var/|/home/|/root/|/work/)[^\s'\",:)]*", "<upload>", message)


def fail_orphans(st: TileStore) -> int:
    """Mark failed every queued or running job whose process is gone; returns how many."""
    n = 0
    for job in st.jobs(states=("queued", "running")):
        if orphaned(job, at_start=True):
            fail_orphan(st, job)
            n += 1
    return n


def plan_upload(body: bytes, zooms: tuple[int, int] | None, tile_size: int, max_tiles: int) -> int:
    """Check an upload before its job starts: a GeoTIFF (GTiff driver only) within the tile budget."""
    with open_upload(body) as ds:
        zr = zooms if zooms is not None else parse_zooms(None, native_zoom(ds, tile_size))
        n = plan_tiles(ds, zr)
    eq = n * (tile_size // 256) ** 2
    if eq > max_tiles:
        raise IngestTooLarge(f"zooms {zr[0]}-{zr[1]} of this raster would make up to {n} tiles ({eq} of 256 px), "
                             f"more than the limit of {max_tiles} (TERRASHADE_MAX_INGEST_TILES); ingest fewer or "
                             "coarser zooms")
    return n


def run(st: TileStore, job: dict, body: bytes, zooms: tuple[int, int] | None, tile_size: int, max_tiles: int) -> None:
    """Run an ingest job (in its own thread): progress and a heartbeat in the store, the result or
    the error in the job."""

    job["state"] = "running"
    st.put_job(job["id"], job)
    last = [time.monotonic()]
    lock = threading.Lock()
    done = threading.Event()

    def beat() -> None:
        while not done.wait(HEARTBEAT_S):
            with lock:
                job["heartbeat"] = time.time()
                st.put_job(job["id"], job)

    threading.Thread(target=beat, daemon=True).start()
    try:
        def progress(n: int) -> None:
            job["progress"] += n
            if time.monotonic() - last[0] > 0.5:
                last[0] = time.monotonic()
                with lock:
                    job["heartbeat"] = time.time()
                    st.put_job(job["id"], job)

        with open_upload(body) as ds:
            rep = ingest(ds, st, job["layer"], zooms=zooms, tile_size=tile_size, progress=progress,
                         max_tiles=max_tiles, name="the upload")
        job["total"] = job["progress"]
        job["result"] = {"minzoom": rep.minzoom, "maxzoom": rep.maxzoom, "tiles": rep.tiles, "written": rep.written,
                         "unchanged": rep.unchanged, "bounds": list(rep.bounds)}
        job["state"] = "done"
    except (TileError, InvalidParameter, OSError) as exc:
        job["state"] = "failed"
        job["error"] = scrub(str(exc))
    except Exception as exc:  # noqa: BLE001 - a job reports, never crashes the server
        from rasterio.errors import RasterioError

        if isinstance(exc, RasterioError):  # the data behind a valid header: truncated, lying strip sizes
            job["state"] = "failed"
            job["error"] = f"the upload's raster data cannot be read ({scrub(str(exc))[:200]})"
            return
        log.exception("ingest job %s failed", job["id"])
        job["state"] = "failed"
        job["error"] = f"internal error ({type(exc).__name__})"
    finally:
        done.set()
        with lock:
            job["heartbeat"] = time.time()
            st.put_job(job["id"], job)
        memory.give_back()  # the upload's arrays, freed, go back to the system


def start(st: TileStore, layer: str, body: bytes, zooms: tuple[int, int] | None, tile_size: int,
          max_tiles: int) -> dict:
    """Check and plan an upload, record its job and start it: the job as first recorded."""
    planned = plan_upload(body, zooms, tile_size, max_tiles)
    job_id = uuid.uuid4().hex[:16]
    job = {"id": job_id, "layer": layer, "state": "queued", "progress": 0, "total": planned, "result": None,
           "error": None, **owner()}
    st.put_job(job_id, job)
    threading.Thread(target=run, args=(st, dict(job), body, zooms, tile_size, max_tiles),
                     daemon=True).start()
    return job


def status(st: TileStore, job_id: str) -> dict | None:
    """A job as it stands (an orphan is marked failed first), or None."""
    job = st.get_job(job_id) if len(job_id) <= 64 else None
    if job is not None and orphaned(job):
        job = fail_orphan(st, job)
    return job
