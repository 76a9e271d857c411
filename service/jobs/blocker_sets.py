"""A layer's blocker sets: edits as new versions (add, replace, patch, delete, batches) and the
tiles each edit makes stale (the touched blockers' sky footprints and sun shadows); the newest set
flattened to spheres for the tile jobs."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from terrashade.service import facts
from terrashade.service.jobs.blockers import BatchOp, BlockerError, flatten, patch, stored
from terrashade.service.jobs.shadows import SceneSpheres, blocker_footprints, shadow_boxes
from terrashade.tiles.errors import TileNotFound
from terrashade.tiles.lru import Lru
from terrashade.tiles.store import TileStore, union_box


def current(store: TileStore, layer: str) -> tuple[int, list[dict]]:
    """The newest blocker set of a layer: ``(version, blockers)``."""
    store.layer(layer)
    return store.get_blockers(layer)


def spheres_document(store: TileStore, layer: str) -> dict:
    """The layer's blockers as the spheres the server shades with (meshes placed, every sphere
    ``[lon, lat, height_m, radius_m]``), for clients that cast their sun shadows themselves."""
    store.layer(layer)
    ss = scene_spheres(store, layer)
    rows = [] if ss is None else ss.lonlat.tolist()
    return {"layer": layer, "version": 0 if ss is None else ss.version, "count": len(rows),
            "fields": ["lon", "lat", "height_m", "radius_m"], "spheres": rows}


_SPHERE_BODIES: Lru[tuple, tuple[str, bytes]] = Lru(16)
"""The spheres document's ETag and JSON body, by store and blocker-set version."""


def spheres_body(store: TileStore, layer: str) -> tuple[str, bytes]:
    """``(ETag, JSON bytes)`` of :func:`spheres_document`: the ETag from the set's version alone (one
    clock read; a 304 serialises nothing), the body made once per version."""
    import hashlib
    import json

    store.layer(layer)
    v = store.blockers_head(layer)
    key = (store.identity, store.location, layer, v)
    tag = '"spheres-' + hashlib.sha256(repr(key).encode()).hexdigest()[:24] + '"'

    def make() -> tuple[str, bytes]:
        return tag, json.dumps(spheres_document(store, layer), separators=(",", ":"), allow_nan=False).encode()

    return tag, _SPHERE_BODIES.get_or_make(key, make)[1]


def apply_ops(cur: list[dict], ops: Iterable[BatchOp]) -> tuple[list[dict], list[dict]]:
    """Batch operations on a blocker list: the new list and the blockers touched (old and new)."""
    by_id = {b["id"]: b for b in cur}
    order = [b["id"] for b in cur]
    touched: list[dict] = []
    for op in ops:
        if op.op == "upsert":
            if op.blocker is None:
                raise BlockerError("upsert needs a blocker")
            b = stored(op.blocker)
            if b["id"] in by_id:
                touched.append(by_id[b["id"]])
            else:
                order.append(b["id"])
            by_id[b["id"]] = b
            touched.append(b)
            continue
        if op.id is None or op.id not in by_id:
            raise TileNotFound(f"no blocker {op.id!r}")
        old = by_id[op.id]
        touched.append(old)
        if op.op == "delete":
            del by_id[op.id]
            order.remove(op.id)
        else:
            if op.edit is None:
                raise BlockerError("patch needs an edit")
            by_id[op.id] = patch(old, op.edit)
            touched.append(by_id[op.id])
    _check_count(len(by_id))
    return [by_id[i] for i in order], touched


def _check_count(n: int) -> None:
    if n > facts.MAX_BLOCKERS:
        raise BlockerError(f"a layer holds at most {facts.MAX_BLOCKERS} blockers")


def added(cur: list[dict], new_items: list[dict]) -> tuple[list[dict], list[dict]]:
    """Blockers added to a list (their ids must be new)."""
    ids = {b["id"] for b in cur}
    dup = [b["id"] for b in new_items if b["id"] in ids]
    if dup or len({b["id"] for b in new_items}) != len(new_items):
        raise BlockerError(f"blocker id(s) already exist: {sorted(set(dup))}; use PUT or PATCH")
    _check_count(len(cur) + len(new_items))
    return cur + new_items, new_items


def replaced(cur: list[dict], items: list[dict]) -> tuple[list[dict], list[dict]]:
    """Every blocker replaced (ids must be unique)."""
    if len({b["id"] for b in items}) != len(items):
        raise BlockerError("blocker ids must be unique")
    return items, cur + items


@dataclass(frozen=True)
class Change:
    """An edit of a layer's blockers, as data (each edge parses its request into one): ``add`` new
    blockers (their ids must be new), ``replace`` them all, or apply batch ``ops`` as one version."""

    kind: Literal["add", "replace", "ops"]
    blockers: tuple[dict, ...] = ()
    ops: tuple[BatchOp, ...] = ()

    def apply(self, cur: list[dict]) -> tuple[list[dict], list[dict]]:
        """The new list and the blockers touched (old and new)."""
        if self.kind == "add":
            return added(cur, list(self.blockers))
        if self.kind == "replace":
            return replaced(cur, list(self.blockers))
        return apply_ops(cur, self.ops)


def edit_layer(store: TileStore, layer: str, change: Change) -> tuple[int, list[dict], int]:
    """Read-modify-write of a layer's blockers, in the store's transaction:
    ``(version, blockers, stale tiles)``, the stale tiles counted from the touched blockers' sky
    footprints and sun shadows."""
    store.layer(layer)
    touched: list[dict] = []

    def edit(cur: list[dict]) -> tuple[list[dict], list]:
        new, changed = change.apply(cur)
        touched.extend(flatten(changed))
        return new, blocker_footprints(touched)

    v, new = store.edit_blockers(layer, edit)
    if not touched:
        return v, new, 0

    def shadows(az: float, el: float) -> list:  # one box per sun: one stale query each
        b = union_box(shadow_boxes(touched, az, el))
        return [] if b is None else [b]

    # results shaded with the old blockers where they changed: dropped now (a blocker moved back is shaded again)
    return v, new, store.purge(r.key for r in store.stale_for_blockers(layer, blocker_footprints(touched), shadows))


_SCENES: Lru[tuple, SceneSpheres] = Lru(64)
"""Flattened blocker sets, by store and scene version."""


def scene_spheres(store: TileStore, scene: str | None) -> SceneSpheres | None:
    """The newest blocker set of a scene (a layer's), flattened to spheres (memoised per version), or None."""
    if scene is None:
        return None
    v = store.blockers_head(scene)
    if v == 0:
        return None
    hit = _SCENES.get((store.identity, store.location, scene, v))
    if hit is not None:
        return hit
    v, bl = store.get_blockers(scene)  # the newest set in one read (version v may be pruned by now)
    out = SceneSpheres.of(v, flatten(bl))
    _SCENES.put((store.identity, store.location, scene, v), out)
    return out
