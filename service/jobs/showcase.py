"""The talk's three scenes, built here: a synthetic DEM, meshes, fitted spheres, an animation and a
camera path per scene, written as files that ``terrashade render`` reads like any user's.

``python -m terrashade.service.jobs.showcase NAME FOLDER`` (or ``terrashade render --showcase NAME``) writes
``dem.tif`` (UTM 32N, on the central meridian so grid north is true north), the meshes (PLY) and
``scene.json``. Everything is procedural (trimesh primitives, sums of sines): no downloads.

* ``wrecking-ball``: a wall of 100 bricks (4 spheres each), a ball on a cable (1 + 1): **402** spheres.
  The ball swings into the wall at 1 s; the bricks it reaches fly off ballistically and rest on the ground.
* ``whale``: a 12 m whale (body and flukes, **50** fitted spheres) breaching out of a wavy sea by a rocky
  island.
* ``cone-man``: a walking figure of a cone body (10 spheres), a head (1), arms (2 × 3) and legs (2 × 4):
  **25** spheres, walking a circle over hills.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

SCENES = ("wrecking-ball", "whale", "cone-man")
CRS = "EPSG:32632"
CENTRE_EN = (500_000.0, 5_150_000.0)
SIZE_PX = 320
SPACING_M = 0.5
FPS = 24.0


def _write_dem(folder: Path, fn: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> None:
    import rasterio
    from rasterio.transform import from_origin

    n = SIZE_PX
    xs = (np.arange(n) - (n - 1) / 2) * SPACING_M
    x, y = np.meshgrid(xs, -xs)
    h = fn(x, y).astype(np.float32)
    e0 = CENTRE_EN[0] - n / 2 * SPACING_M
    n0 = CENTRE_EN[1] + n / 2 * SPACING_M
    with rasterio.open(folder / "dem.tif", "w", driver="GTiff", width=n, height=n, count=1, dtype="float32",
                       crs=CRS, transform=from_origin(e0, n0, SPACING_M, SPACING_M)) as ds:
        ds.write(h, 1)


@lru_cache(maxsize=1)
def _transformer() -> Any:
    from pyproj import Transformer

    return Transformer.from_crs(CRS, "EPSG:4326", always_xy=True)


def _lonlat(x: float, y: float) -> tuple[float, float]:
    lon, lat = _transformer().transform(CENTRE_EN[0] + x, CENTRE_EN[1] + y)
    return float(lon), float(lat)


def _quat(axis: tuple[float, float, float], angle: float) -> list[float]:
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    s = math.sin(angle / 2)
    return [math.cos(angle / 2), *(float(v) * s for v in a)]


def _qmul(p: list[float], q: list[float]) -> list[float]:
    w1, x1, y1, z1 = p
    w2, x2, y2, z2 = q
    return [w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2]


def _rotate(q: list[float], v: np.ndarray) -> np.ndarray:
    from terrashade.compute.blockers.fit import quaternion_matrix

    return quaternion_matrix(q) @ np.asarray(v, float)


def _key(t: float, p: np.ndarray, q: list[float] | None = None) -> dict:
    lon, lat = _lonlat(p[0], p[1])
    k: dict[str, Any] = {"t": round(t, 4), "lon": lon, "lat": lat, "height_m": float(p[2])}
    if q is not None:
        k["orientation"] = [round(v, 6) for v in q]
    return k


def _mesh(folder: Path, name: str, m: Any) -> str:
    """Write a mesh (drawn as it is)."""
    m.export(folder / name)
    return name


def _fitted(m: Any, count: int) -> list[list[float]]:
    """``count`` spheres fitted to a closed mesh by the blockers' fitter (:func:`service.jobs.blockers.fit_mesh`),
    on a copy whose triangles are at most 1/24 of its size (the fitter's voxels are 1/48)."""
    import tempfile

    from terrashade.service.jobs.blockers import fit_mesh

    fine = m.subdivide_to_size(max_edge=float(max(m.extents)) / 24.0, max_iter=12)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "mesh.ply"
        fine.export(p)
        return [[round(float(v), 5) for v in s] for s in fit_mesh(p, count)]


def _blocker(mesh_file: str | None, p: np.ndarray, *, spheres: int | list | None = None, material: dict,
             keys: list[dict] | None = None, bid: str, kind: str = "mesh", radius: float | None = None) -> dict:
    lon, lat = _lonlat(p[0], p[1])
    b: dict = {"kind": kind, "id": bid, "lon": lon, "lat": lat, "height_m": float(p[2]), "material": material}
    if kind == "sphere":
        b["radius_m"] = radius
    else:
        if mesh_file:
            b["mesh_file"] = mesh_file
        if isinstance(spheres, list):
            b["spheres"] = spheres
        elif spheres is not None:
            b["sphere_count"] = spheres
    if keys:
        b["keyframes"] = keys
    return b


def _camera(keys: list[tuple[float, np.ndarray, np.ndarray]], fov: float = 50.0) -> list[dict]:
    out = []
    for t, p, target in keys:
        lon, lat = _lonlat(p[0], p[1])
        tl, ta = _lonlat(target[0], target[1])
        out.append({"t": t, "lon": lon, "lat": lat, "height_m": float(p[2]), "fov_deg": fov,
                    "look_at": {"lon": tl, "lat": ta, "height_m": float(target[2])}})
    return out


# --- wrecking ball -------------------------------------------------------------------------------------


def _ground_flat(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 100.0 + 0.6 * np.sin(x / 9.0) * np.cos(y / 11.0) + 0.002 * x * y / 10 + 3.0 * np.exp(
        -((x + 40) ** 2 + (y - 45) ** 2) / 300.0)


def _wrecking_ball(folder: Path) -> dict:
    import trimesh

    _write_dem(folder, _ground_flat)
    box = trimesh.creation.box(extents=(1.0, 0.5, 0.5))
    brick, brick_spheres = _mesh(folder, "brick.ply", box), _fitted(box, 4)
    ground = float(_ground_flat(np.array(0.0), np.array(0.0)))
    pivot = np.array([0.0, -0.3, ground + 12.0])  # the ball's lowest point dents the wall's face (y = 0.2)
    length, ball_r = 10.2, 0.8
    cable = trimesh.creation.cylinder(radius=0.05, height=length - ball_r, sections=12)
    cable.apply_translation((0, 0, -(length - ball_r) / 2))  # hangs down from its origin to the ball
    cable_file = _mesh(folder, "cable.ply", cable)
    impact_t, t_end = 1.0, 4.0
    times = np.arange(0.0, t_end + 1e-9, 1.0 / FPS)
    theta0, omega = -1.2, 1.2 / impact_t  # swing from -69 deg to the wall at 0 (then slowed by the wall)
    after = np.maximum(times - impact_t, 0.0)
    ang = np.where(times < impact_t, theta0 + omega * times, 0.4 * np.sin(1.6 * after) * np.exp(-0.5 * after))
    ball_keys, cable_keys = [], []
    for t, a in zip(times, ang, strict=True):
        c = pivot + length * np.array([0.0, math.sin(a), -math.cos(a)])
        ball_keys.append(_key(t, c))
        cable_keys.append(_key(t, pivot, _quat((1, 0, 0), a)))
    impact = pivot + length * np.array([0.0, 0.0, -1.0])
    blockers = [_blocker(None, pivot, kind="sphere", radius=ball_r, bid="ball", keys=ball_keys,
                         material={"albedo": [0.08, 0.08, 0.09], "specular": [0.5, 0.5, 0.5], "phong_exponent": 64}),
                _blocker(cable_file, pivot, spheres=[[0.0, 0.0, -(length - ball_r) / 2, 0.12]], bid="cable",
                         keys=cable_keys, material={"albedo": [0.2, 0.2, 0.2]})]
    rng = np.random.default_rng(7)
    for row in range(10):
        for col in range(10):
            off = 0.5 if row % 2 else 0.0
            p = np.array([(col - 4.5) * 1.0 + off - 0.25, 0.45, ground + 0.25 + 0.5 * row])
            tint = 0.45 + 0.1 * rng.random()
            keys = None
            d = p - impact
            if np.linalg.norm(d) < 2.6:
                keys = _flying_brick(p, d, impact_t, times, rng, ground)
            blockers.append(_blocker(brick, p, spheres=brick_spheres, bid=f"brick-{row}-{col}", keys=keys,
                                     material={"albedo": [tint + 0.15, tint * 0.55, tint * 0.4]}))
    cam = _camera([(0.0, np.array([-14.0, -16.0, ground + 7.0]), np.array([0.0, 0.0, ground + 2.5])),
                   (t_end, np.array([-6.0, -19.0, ground + 5.0]), np.array([0.0, 0.5, ground + 2.0]))])
    return {"blockers": blockers, "camera": cam, "fps": FPS, "duration_s": t_end}


def _flying_brick(p: np.ndarray, d: np.ndarray, t0: float, times: np.ndarray, rng: np.random.Generator,
                  ground: float) -> list[dict]:
    v = np.array([d[0] * 1.5, 4.0 + 2.0 * rng.random(), 1.5 + 2.0 * rng.random()])
    spin = rng.normal(0, 4.0, 3)
    out, rest_q, rest = [], [1.0, 0.0, 0.0, 0.0], None
    for t in times:
        s = max(0.0, t - t0)
        if rest is None:
            pos = p + v * s + np.array([0.0, 0.0, -4.9 * s * s])
            axis = (float(spin[0]), float(spin[1]), float(spin[2]))
            q = _quat(axis, float(np.linalg.norm(spin)) * s) if s > 0 else [1.0, 0.0, 0.0, 0.0]
            if pos[2] < ground + 0.3 and s > 0:
                rest, rest_q = np.array([pos[0], pos[1], ground + 0.3]), q
        if rest is not None:
            pos, q = rest, rest_q
        out.append(_key(t, pos, q))
    return out


# --- whale -----------------------------------------------------------------------------------------------


def _sea(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    waves = 0.25 * np.sin(0.35 * x + 0.2 * y) + 0.15 * np.sin(0.5 * y - 0.3 * x + 1.0)
    island = 14.0 * np.exp(-((x - 45) ** 2 + (y - 40) ** 2) / 500.0) * (1 + 0.2 * np.sin(x / 3) * np.cos(y / 4))
    return waves + np.maximum(island - 0.5, 0.0)


def _whale(folder: Path) -> dict:
    import trimesh

    _write_dem(folder, _sea)
    body = trimesh.creation.icosphere(subdivisions=3)
    body.apply_scale((6.0, 1.6, 1.5))
    fluke = trimesh.creation.box(extents=(1.2, 4.0, 0.3))
    fluke.apply_translation((-6.3, 0.0, 0.0))
    fin = trimesh.creation.box(extents=(1.0, 5.0, 0.2))
    fin.apply_translation((2.5, 0.0, -0.8))
    whale = trimesh.util.concatenate([body, fluke, fin])
    mesh = _mesh(folder, "whale.ply", whale)
    t_end = 5.0
    times = np.arange(0.0, t_end + 1e-9, 1.0 / (FPS / 2))
    keys = []
    for t in times:
        s = t / t_end
        x = -14.0 + 26.0 * s
        z = -2.5 + 6.5 * math.sin(math.pi * s)
        pitch = math.atan2(6.5 * math.pi * math.cos(math.pi * s), 26.0)
        roll = 0.4 * math.sin(2 * math.pi * s)
        q = _qmul(_quat((0, 1, 0), -pitch), _quat((1, 0, 0), roll))
        keys.append(_key(t, np.array([x, 2.0, z]), q))
    blockers = [_blocker(mesh, np.array([-14.0, 2.0, -2.5]), spheres=_fitted(whale, 50), bid="whale", keys=keys,
                         material={"albedo": [0.22, 0.25, 0.3], "specular": [0.15, 0.15, 0.15],
                                   "phong_exponent": 24})]
    cam = _camera([(0.0, np.array([-6.0, -26.0, 6.0]), np.array([-6.0, 2.0, 1.0])),
                   (t_end, np.array([10.0, -24.0, 5.0]), np.array([8.0, 2.0, 1.0]))])
    return {"blockers": blockers, "camera": cam, "fps": FPS, "duration_s": t_end}


# --- cone man ----------------------------------------------------------------------------------------------


def _hills(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return (200.0 + 1.2 * np.sin(x / 7.0) * np.cos(y / 9.0) + 0.5 * np.sin(x / 2.3 + y / 3.1)
            + 6.0 * np.exp(-((x - 12) ** 2 + (y - 14) ** 2) / 40.0))


def _cone_man(folder: Path) -> dict:
    import trimesh

    _write_dem(folder, _hills)
    cone = trimesh.creation.cone(radius=0.45, height=1.1)
    cone.apply_transform(trimesh.transformations.rotation_matrix(math.pi, (1, 0, 0)))  # point down
    cone.apply_translation((0, 0, 1.1))
    files = {"body": _mesh(folder, "body.ply", cone), "head": _mesh(folder, "head.ply", trimesh.creation.icosphere(
        subdivisions=2, radius=0.22))}
    arm = trimesh.creation.capsule(height=0.55, radius=0.08, count=[12, 12])
    arm.apply_translation((0, 0, -0.35))
    leg = trimesh.creation.capsule(height=0.7, radius=0.1, count=[12, 12])
    leg.apply_translation((0, 0, -0.45))
    files["arm"], files["leg"] = _mesh(folder, "arm.ply", arm), _mesh(folder, "leg.ply", leg)
    arm_s, leg_s = _fitted(arm, 3), _fitted(leg, 4)
    parts = {"body": ((0, 0, 0.9), _fitted(cone, 10), 0.0), "head": ((0, 0, 2.25), [[0, 0, 0, 0.22]], 0.0),
             "arm-l": ((-0.38, 0, 1.75), arm_s, 1.0), "arm-r": ((0.38, 0, 1.75), arm_s, -1.0),
             "leg-l": ((-0.16, 0, 0.92), leg_s, -1.0), "leg-r": ((0.16, 0, 0.92), leg_s, 1.0)}
    look: dict[str, dict] = {"body": {"albedo": [0.75, 0.35, 0.12], "specular": [0.2, 0.2, 0.2], "phong_exponent": 32},
            "head": {"albedo": [0.85, 0.7, 0.55]}, "arm": {"albedo": [0.75, 0.35, 0.12]},
            "leg": {"albedo": [0.15, 0.2, 0.45]}}
    t_end, radius = 4.0, 5.0
    times = np.arange(0.0, t_end + 1e-9, 1.0 / (FPS / 2))
    keys: dict[str, list[dict]] = {k: [] for k in parts}
    follow = []
    for t in times:
        a = 2 * math.pi * t / t_end * 0.5
        centre = np.array([radius * math.cos(a), radius * math.sin(a), 0.0])
        centre[2] = float(_hills(centre[:1], centre[1:2])[0])
        if abs(t * 2 - round(t * 2)) < 1e-9:  # a camera key every half second: outside the circle, ahead
            eye = np.array([(radius + 4.0) * math.cos(a + 0.5), (radius + 4.0) * math.sin(a + 0.5), 0.0])
            eye[2] = centre[2] + 1.8
            follow.append((t, eye, centre + np.array([0.0, 0.0, 1.1])))
        yaw = _quat((0, 0, 1), a)  # walking counter-clockwise: facing +tangent (the body's +y)
        swing = 0.5 * math.sin(2 * math.pi * 2.0 * t)
        for name, (off, _, sgn) in parts.items():
            q = _qmul(yaw, _quat((1, 0, 0), sgn * swing)) if sgn else yaw
            keys[name].append(_key(t, centre + _rotate(yaw, np.array(off, float)), q))
    blockers = []
    for name, (off, spheres, _) in parts.items():
        kind = name.split("-")[0]
        blockers.append(_blocker(files[kind], np.array(off, float), spheres=spheres, bid=name, keys=keys[name],
                                 material=look[kind]))
    cam = _camera(follow, fov=40.0)
    return {"blockers": blockers, "camera": cam, "fps": FPS, "duration_s": t_end}


BUILDERS = {"wrecking-ball": _wrecking_ball, "whale": _whale, "cone-man": _cone_man}


def build(name: str, folder: Path) -> Path:
    """Write scene ``name`` into ``folder``; the path of its ``scene.json``."""
    if name not in BUILDERS:
        raise ValueError(f"unknown scene {name!r}; choose one of {', '.join(SCENES)}")
    folder.mkdir(parents=True, exist_ok=True)
    doc = BUILDERS[name](folder)
    path = folder / "scene.json"
    path.write_text(json.dumps(doc, indent=1))
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m terrashade.service.jobs.showcase NAME FOLDER``."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2 or args[0] not in SCENES:
        print(f"usage: python -m terrashade.service.jobs.showcase {{{','.join(SCENES)}}} FOLDER", file=sys.stderr)
        return 2
    print(f"wrote {build(args[0], Path(args[1]))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
