"""Blockers of a layer: the REST API of dynamic spheres and meshes (one version per write)."""

from __future__ import annotations

import asyncio
import uuid
from collections.abc import Callable
from typing import Annotated, Literal, TypeVar, get_args

from fastapi import APIRouter, Path as PathParam, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ValidationError

from terrashade.service import facts, memory
from terrashade.service.http.body import read_body
from terrashade.service.http.caching import etag_matches, private_if
from terrashade.service.http.models import BatchDocument, BlockerDocument, BlockerEdit
from terrashade.service.http.state import Layer, Read, Store, Svc, Write, pooled
from terrashade.service.jobs import blocker_sets as sets, blockers as bl
from terrashade.service.jobs.blockers import BatchOp

router = APIRouter(tags=["blockers"])
BlockerId = Annotated[str, PathParam(min_length=1, max_length=64, description="blocker id")]
MeshFormat = Literal["obj", "ply", "stl", "glb", "gltf"]
assert set(get_args(MeshFormat)) == set(facts.MESH_FORMATS)
_SCHEMA = BlockerDocument.model_json_schema(ref_template="#/components/schemas/{model}")
_EDIT = BlockerEdit.model_json_schema(ref_template="#/components/schemas/{model}")
_BATCH = BatchDocument.model_json_schema(ref_template="#/components/schemas/{model}")
M = TypeVar("M", bound=BaseModel)


async def parsed(request: Request, model: type[M]) -> M:
    """A JSON body as ``model``, read within the upload limit and validated off the event loop (a
    million blockers took the loop for 22 s); a refusal names the fields, never echoes the input
    (it answered the whole 52 MB body back)."""
    body = await read_body(request)
    try:
        return await asyncio.to_thread(model.model_validate_json, body)
    except ValidationError as exc:
        raise RequestValidationError(exc.errors(include_url=False, include_context=False,
                                                include_input=False)) from None


async def _edit(st: Store, name: str, change: sets.Change, status: int = 200,
                extra: dict | None = None) -> JSONResponse:
    v, blockers, stale = await asyncio.to_thread(sets.edit_layer, st, name, change)
    return JSONResponse({"layer": name, "version": v, "count": len(blockers), "stale_tiles": stale, **(extra or {})},
                        status_code=status)


@router.get("/layers/{layer}/blockers", summary="the layer's blockers", dependencies=[Read])
async def get_blockers(st: Store, layer: Layer) -> dict:
    """The newest blocker set."""
    v, items = await asyncio.to_thread(sets.current, st, layer)
    return {"layer": layer, "version": v, "blockers": items}


@router.get("/layers/{layer}/spheres", dependencies=[Read],
            summary="the spheres the layer's tiles are shaded with (meshes placed), for clients' sun shadows",
            responses={200: {"content": {"application/json": {}}}, 304: {"description": "not modified"}})
async def get_spheres(request: Request, svc: Svc, st: Store, layer: Layer) -> Response:
    """Every sphere of the newest blocker set, ``[lon, lat, height_m, radius_m]`` (the relighting
    client tests them against the sun per pixel); versioned with the set, ETag and 304."""
    etag, body = await asyncio.to_thread(sets.spheres_body, st, layer)
    # (revalidated every time: the set changes under the same URL; a 304 costs no body)
    headers = {"ETag": etag, "Cache-Control": private_if("public, no-cache", svc.settings.read_token is not None)}
    if etag_matches(request.headers.get("if-none-match"), etag):
        return Response(status_code=304, headers=headers)
    return Response(body, media_type="application/json", headers=headers)


@router.post("/layers/{layer}/blockers", status_code=201, dependencies=[Write],
             summary="add blockers (JSON), or a mesh upload fitted with sphere_count spheres",
             openapi_extra={"requestBody": {"content": {
                 "application/json": {"schema": _SCHEMA},
                 "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}})
async def post_blockers(request: Request, svc: Svc, st: Store, layer: Layer,
                        sphere_count: int = Query(facts.SPHERE_COUNT, ge=1, le=facts.MAX_UPLOAD_FIT_SPHERES,
                                                  description="mesh upload: spheres to fit"),
                        mesh_format: MeshFormat | None = Query(
                            None, description="mesh upload: file format (the body is the file)"),
                        lon: float | None = Query(None, ge=facts.LON_RANGE[0], le=facts.LON_RANGE[1],
                                                  description="mesh upload: degrees"),
                        lat: float | None = Query(None, ge=facts.LAT_RANGE[0], le=facts.LAT_RANGE[1],
                                                  description="mesh upload: degrees"),
                        height_m: float | None = Query(None, ge=facts.HEIGHT_RANGE[0], le=facts.HEIGHT_RANGE[1],
                                                       description="mesh upload: origin height, metres"),
                        id: str | None = Query(None, min_length=1, max_length=64,
                                               description="mesh upload: identifier")) -> JSONResponse:
    """New blockers (their ids must be new)."""
    body = await read_body(request)
    if mesh_format is not None:
        if lon is None or lat is None or height_m is None:
            raise bl.BlockerError("a mesh upload needs lon, lat and height_m")
        def fit(stop: Callable[[], bool]) -> list[list[float]]:
            try:
                return bl.fit_mesh_bytes(body, mesh_format, sphere_count, svc.settings.max_mesh_faces, stop=stop)
            finally:
                memory.give_back()

        # stopped at its next k-means iteration once the client has gone (nobody else waits for a fit)
        spheres = await pooled(svc, f"mesh:{uuid.uuid4().hex}", fit, request, stoppable=True)
        items = [bl.check({"id": id, "kind": "mesh", "lon": lon, "lat": lat, "height_m": height_m,
                           "spheres": spheres})]
    else:
        try:
            doc = await asyncio.to_thread(BlockerDocument.model_validate_json, body)  # off the event loop
        except ValidationError as exc:
            errors = exc.errors(include_url=False, include_context=False, include_input=False)  # no raw bytes
            raise RequestValidationError(errors) from None
        items = [bl.stored(b) for b in doc.blockers]
    return await _edit(st, layer, sets.Change("add", tuple(items)), 201, {"ids": [b["id"] for b in items]})


@router.put("/layers/{layer}/blockers", dependencies=[Write], summary="replace every blocker",
            openapi_extra={"requestBody": {"required": True, "content": {"application/json": {"schema": _SCHEMA}}}})
async def put_blockers(request: Request, st: Store, layer: Layer) -> JSONResponse:
    """Every blocker replaced."""
    doc = await parsed(request, BlockerDocument)
    items = [bl.stored(b) for b in doc.blockers]
    return await _edit(st, layer, sets.Change("replace", tuple(items)))


@router.patch("/layers/{layer}/blockers/{blocker_id}", dependencies=[Write],
              summary="move or change one blocker (fields, translate_m, per-sphere updates)",
              openapi_extra={"requestBody": {"required": True, "content": {"application/json": {"schema": _EDIT}}}})
async def patch_blocker(request: Request, st: Store, layer: Layer, blocker_id: BlockerId) -> JSONResponse:
    """One blocker edited."""
    edit = await parsed(request, BlockerEdit)
    return await _edit(st, layer, sets.Change("ops", ops=(BatchOp(op="patch", id=blocker_id, edit=edit),)))


@router.delete("/layers/{layer}/blockers/{blocker_id}", dependencies=[Write], summary="remove one blocker")
async def delete_blocker(st: Store, layer: Layer, blocker_id: BlockerId) -> JSONResponse:
    """One blocker removed."""
    return await _edit(st, layer, sets.Change("ops", ops=(BatchOp(op="delete", id=blocker_id),)))


@router.post("/layers/{layer}/blockers:batch", dependencies=[Write],
             summary="many blocker updates as one version (a frame)",
             openapi_extra={"requestBody": {"required": True, "content": {"application/json": {"schema": _BATCH}}}})
async def batch_blockers(request: Request, st: Store, layer: Layer) -> JSONResponse:
    """Many updates, one version."""
    doc = await parsed(request, BatchDocument)
    return await _edit(st, layer, sets.Change("ops", ops=tuple(doc.ops)), extra={"ops": len(doc.ops)})
