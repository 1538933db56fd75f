"""Navigability and geodesic-field timings on this machine.

    python benchmarks/navmesh.py            # 7 builds, 40 fields (~15 s on 2 cores)
    python benchmarks/navmesh.py --quick    # a few seconds

Prints ONE JSON object with median timings. Targets: building the grid of a 15 x 15 m scene
in <= 2 s, one geodesic field on a 300 x 300 grid in <= 30 ms. The target scene is a
15 x 15 m apartment built here with MeshBuilder: a 3 x 3 grid of rooms with door gaps, a
table with four 2.5 cm legs and a high stool in every room, some clutter boxes, a carpet.
When `hybridnav.scenes.procedural.generate_scene` exists and works, its first val scene is
timed as well (under "procedural").
The field is timed twice: on that scene (FMM runs over the goal island's bounding box) and
on an open room whose navigable area is 15 x 15 m, 300 x 300 cells (the worst case).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from hybridnav.scenes.navmesh import NavGrid, build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import Scene, SceneMeta, SemanticClass


def apartment(size: float = 15.0, rooms: int = 3, seed: int = 0) -> Scene:
    """A size x size m block of rooms x rooms rooms, every inner wall with a 0.9 m door."""
    rng = np.random.default_rng(seed)
    b = box_room((size, size), height=2.6, name="bench_apartment")
    step = size / rooms
    wall, door = 0.1, 0.9
    for i in range(1, rooms):
        w = i * step
        for j in range(rooms):  # walls at x = w and at z = w, one door per room side
            a, c = j * step, (j + 1) * step
            d0 = a + rng.uniform(0.4, step - door - 0.4)
            for lo, hi in ((a, d0), (d0 + door, c)):
                b.add_box((w - wall / 2, 0, lo), (w + wall / 2, 2.6, hi), SemanticClass.WALL)
                b.add_box((lo, 0, w - wall / 2), (hi, 2.6, w + wall / 2), SemanticClass.WALL)
    for i in range(rooms):
        for j in range(rooms):
            x0, z0 = i * step, j * step
            tx, tz = x0 + rng.uniform(0.8, step - 2.0), z0 + rng.uniform(0.8, step - 2.0)
            b.add_box((tx, 0.72, tz), (tx + 1.2, 0.75, tz + 0.8), SemanticClass.TABLE)
            for lx in (tx + 0.05, tx + 1.15):
                for lz in (tz + 0.05, tz + 0.75):
                    b.add_cylinder((lx, lz), 0.0, 0.72, 0.0125, SemanticClass.TABLE)
            sx, sz = x0 + rng.uniform(0.6, step - 0.6), z0 + rng.uniform(0.6, step - 0.6)
            b.add_cylinder((sx, sz), 0.0, 0.7, 0.015, SemanticClass.HIGH_STOOL)
            b.add_cylinder((sx, sz), 0.7, 0.74, 0.175, SemanticClass.HIGH_STOOL, segments=16)
            cx, cz = x0 + rng.uniform(0.5, step - 0.9), z0 + rng.uniform(0.5, step - 0.9)
            b.add_box((cx, 0, cz), (cx + 0.4, 0.2, cz + 0.4), SemanticClass.CLUTTER)
    b.add_box((1.0, 0.0, 1.0), (3.0, 0.01, 3.0), SemanticClass.CARPET)
    return b.build(SceneMeta("bench_apartment", seed=seed, source="benchmark"))


def procedural_scene() -> Scene | None:
    """The parallel generator's first val scene, if that module exists and works."""
    try:
        from hybridnav.scenes.procedural import generate_scene

        return generate_scene("val", 0, seed=0)
    except Exception:  # not written yet or broken: the builder scene still gives the figures
        return None


def time_build(scene: Scene, n: int) -> tuple[NavGrid, float]:
    times = []
    for _ in range(n):
        t = time.perf_counter()
        grid = build_navgrid(scene)
        times.append(time.perf_counter() - t)
    return grid, statistics.median(times)


def time_fields(grid: NavGrid, n: int, seed: int) -> list[float]:
    """Wall-clock seconds per distance_field call, each for a fresh goal (a cache miss)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        goal = grid.sample_navigable(rng, grid.largest_island())
        t = time.perf_counter()
        grid.distance_field(goal)
        out.append(time.perf_counter() - t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    args = ap.parse_args()
    n_build, n_field = (3, 10) if args.quick else (7, 40)

    scene = apartment()
    ext = scene.bounds[1] - scene.bounds[0]
    grid, build_s = time_build(scene, n_build)
    fields = time_fields(grid, n_field, seed=0)

    open_room = build_navgrid(box_room((15.36, 15.36)).build(SceneMeta("open_15m")))
    open_fields = time_fields(open_room, n_field, seed=1)
    isl = open_room.islands == open_room.largest_island()
    rows, cols = np.nonzero(isl)

    rng = np.random.default_rng(2)
    goal = grid.sample_navigable(rng, grid.largest_island())
    grid.distance_field(goal)
    starts = [grid.sample_navigable(rng, grid.largest_island()) for _ in range(200)]
    t = time.perf_counter()
    for s in starts:
        grid.geodesic_distance(s, goal)
    query = (time.perf_counter() - t) / len(starts)

    result = {
        "benchmark": "navmesh",
        "scene": "apartment(): 15 x 15 m, 9 rooms, MeshBuilder",
        "scene_extent_m": [round(float(ext[0]), 2), round(float(ext[2]), 2)],
        "faces": int(scene.n_faces),
        "grid_shape": list(grid.shape),
        "cell_m": grid.cell,
        "navigable_m2": round(float(grid.navigable.sum()) * grid.cell**2, 2),
        "islands": grid.n_islands,
        "build_s_median": round(build_s, 4),
        "build_target_s": 2.0,
        "field_ms_median_scene": round(1000 * statistics.median(fields), 2),
        "field_ms_median_open_300": round(1000 * statistics.median(open_fields), 2),
        "open_room_navigable_bbox_cells": [
            int(rows.max() - rows.min() + 1),
            int(cols.max() - cols.min() + 1),
        ],
        "field_target_ms": 30.0,
        "geodesic_query_cached_us": round(1e6 * query, 1),
        "repeats": {"build": n_build, "field": n_field},
    }
    proc = procedural_scene()
    if proc is not None:
        pgrid, pbuild = time_build(proc, n_build)
        pext = proc.bounds[1] - proc.bounds[0]
        result["procedural"] = {
            "scene": "procedural.generate_scene('val', 0, seed=0)",
            "scene_extent_m": [round(float(pext[0]), 2), round(float(pext[2]), 2)],
            "faces": int(proc.n_faces),
            "grid_shape": list(pgrid.shape),
            "build_s_median": round(pbuild, 4),
            "field_ms_median": round(1000 * statistics.median(time_fields(pgrid, n_field, 3)), 2),
        }
    result["meets_targets"] = bool(
        result["build_s_median"] <= 2.0 and result["field_ms_median_open_300"] <= 30.0
    )
    print(json.dumps(result))


if __name__ == "__main__":
    main()
