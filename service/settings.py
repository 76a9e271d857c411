"""The one settings object of terrashade: environment variables with the prefix ``TERRASHADE_``
(or a ``.env`` file), read by the HTTP service and the CLI alike; the command line's options
override them (``serve --host/--port/--store``, ``--backend``/``--device`` of every command).
Defaults and limits come from :mod:`service.facts`."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from terrashade.compute.runtime.backend import flag
from terrashade.service import facts


class Settings(BaseSettings):
    """Every knob (env ``TERRASHADE_<NAME>``): compute, the HTTP service, batches."""

    model_config = SettingsConfigDict(env_prefix="TERRASHADE_", env_file=".env", extra="ignore", env_ignore_empty=True)

    host: str = Field("127.0.0.1", description="address to listen on")
    port: int = Field(8000, ge=0, le=65535, description="port to listen on (0: any free port)")
    store: str | Path = Field(Path("terrashade.sqlite"), description="tile store: a SQLite file (created if absent) "
                                                                     "or a postgresql:// URL (replicas share it)")
    demo: bool = Field(True, description="ingest the bundled demo DEM as layer 'sierra' when the store has no layer")
    write_token: str | None = Field(None, description="bearer token every write needs; a random one is made and "
                                                      "printed at start when unset")
    read_token: str | None = Field(None, description="bearer token reads need (reads are public when unset)")
    cors_origins: list[str] = Field(["*"], description="allowed CORS origins (JSON list)")
    cors_methods: list[str] = Field(["GET", "HEAD", "PUT", "POST", "PATCH", "DELETE"],
                                    description="allowed CORS methods")
    cache_control: str = Field("public, max-age=60, must-revalidate",
                               description="Cache-Control of tiles (they also carry an ETag; revalidation gets 304)")
    missing_cache_control: str = Field("public, max-age=300",
                                       description="Cache-Control of 404s for tiles outside the data (other errors: "
                                                   "no-store)")
    public_url: str | None = Field(None, pattern=r"^https?://[^\s/?#]+(/[^\s?#]*)?$",
                                   description="the service's public base URL, e.g. https://tiles.example.com "
                                               "(TileJSON's tile URLs); unset: the request's Host when it is one of "
                                               "allowed_hosts")
    allowed_hosts: list[str] = Field(["localhost", "127.0.0.1", "[::1]"],
                                     description="Host headers TileJSON may build URLs from when public_url is unset "
                                                 "(JSON list; '*' trusts any, for use behind a proxy that checks "
                                                 "Host); the listen address is added when it is not a wildcard")
    max_upload_mb: float = Field(64.0, gt=0, description="largest request body accepted, MiB")
    max_ingest_tiles: int = Field(1024, ge=1, description="most DEM tiles one GeoTIFF upload may make (all zooms, "
                                                          "256 KiB of memory each while it runs); "
                                                          "larger ingests are refused before they start (413)")
    max_mesh_faces: int = Field(100_000, ge=4, description="most triangles of an uploaded mesh")
    max_point_work: int = Field(262_144, ge=1, description="most points x directions of one points request")
    max_tile_work: int = Field(1 << 28, ge=1, description="most window pixels x directions one tile request may "
                                                        "shade (4 bytes each of horizon slopes); larger radius_m or "
                                                        "directions for the zoom get 422")
    max_wait_s: float = Field(20.0, gt=0, description="longest a job may wait in the queue: requests that would "
                                                      "wait longer get 503 at once, and a job not started by then "
                                                      "is dropped")
    keep_blocker_versions: int = Field(16, ge=1, description="blocker sets kept per layer (the newest; older "
                                                             "ones are deleted)")
    keep_dem_versions: int = Field(16, ge=1, description="versions kept per DEM tile (the newest; older ones are "
                                                         "deleted with each write)")
    cache_mb: float = Field(4096.0, gt=0, description="MiB the store's tile and HF log-SH caches may hold; "
                                                      "the oldest entries go first")
    hot_cache_mb: float = Field(64.0, gt=0, description="MiB of warm tile bodies held in memory (one body per "
                                                        "ETag, whatever the query; the oldest go first)")
    max_connections: int = Field(512, ge=8, description="connections and requests served at once (more get 503): "
                                                          "keep it below the open-file limit")
    compute_threads: int = Field(2, ge=1, le=64, description="threads running tile jobs (one OpenCL context)")
    view_threads: int | None = Field(None, ge=1, le=64,
                                     description="compute threads views may hold at once (default half, at least "
                                                 "one: tiles keep the rest)")
    queue_size: int = Field(64, ge=1, description="tile jobs waiting or running before requests get 503")
    retry_after_s: int = Field(2, ge=1, description="Retry-After of a 503 when the queue is full")
    backend: Literal["auto", "opencl", "numpy"] | None = Field(None, description="compute backend: auto, opencl or "
                                                                                 "numpy (default auto)")
    allow_numpy_fallback: bool | None = Field(None, description="auto: fall back to numpy without a usable OpenCL "
                                                                "device (default: yes, with a warning)")
    device: str | None = Field(None, description="OpenCL device ('P:D' or a name substring)")
    radius_m: float | None = Field(None, gt=0, le=facts.MAX_TILE_RADIUS_M,
                                   description="default horizon range of tiles, metres (default: as far as the "
                                               "layer's relief rises above a 1 degree sun)")
    directions: int = Field(facts.DIRECTIONS, ge=facts.DIRECTIONS_RANGE[0], le=facts.DIRECTIONS_RANGE[1],
                            description="horizon directions of the tile pipeline")
    memory_mb: float = Field(facts.MEMORY_MB, gt=0, description="memory budget of one `terrashade shade` process "
                                                                "or Dask worker, MiB (larger rasters go in windows)")
    debug: bool = Field(False, description="CLI: show the traceback of an unexpected error")

    @field_validator("allow_numpy_fallback", "debug", mode="before")
    @classmethod
    def _flag(cls, v: object) -> object:
        """Flags read as compute reads them (:func:`compute.runtime.backend.flag`)."""
        return flag(v) if isinstance(v, str) else v

    @field_validator("backend", mode="before")
    @classmethod
    def _backend(cls, v: object) -> object:
        return v.strip().lower() or None if isinstance(v, str) else v

    def uvicorn_options(self) -> dict[str, Any]:
        """uvicorn's options for these settings: the guarded protocol (a deadline on request heads,
        :class:`service.http.server.GuardedH11`, named by its import path), at most
        ``max_connections`` connections and requests at once (more get 503), idle keep-alive
        connections closed after :data:`facts.KEEP_ALIVE_S` and heads bounded to :data:`facts.MAX_HEAD_BYTES`."""
        return {"http": "terrashade.service.http.server:GuardedH11", "limit_concurrency": self.max_connections,
                "timeout_keep_alive": facts.KEEP_ALIVE_S, "h11_max_incomplete_event_size": facts.MAX_HEAD_BYTES}

    @property
    def max_upload_bytes(self) -> int:
        """The upload limit in bytes."""
        return int(self.max_upload_mb * (1 << 20))
