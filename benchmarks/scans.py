"""Scan-sized meshes: load + navigability + first frame, time and peak memory.

    python benchmarks/scans.py                      # 0.1, 0.5 and 1 M faces (~2 min)
    python benchmarks/scans.py --faces 100000       # one size

Real scans (Gibson, MP3D, HM3D) hold 0.1-2 M small, noisy triangles over 50-1,000 m²,
with holes. This makes one like them from a procedural apartment: every triangle is cut
into many small ones (midpoint subdivision), each vertex is moved by a few millimetres of
noise, and small patches are cut out as holes; the result is written as a .ply, as a scan
would be. Each size runs in a fresh process, so its peak resident memory is its own.

Prints ONE JSON object: per size, the faces, seconds to load the file (`load_scene`), to
build the navigable grid (`build_navgrid`), to render the first frame (context, upload
and draw, `Renderer`) in a process that only does that, their total, the navigable area
and the process's peak RSS in MB;
plus the seconds per million faces of each size, whose spread says whether the cost is
linear in faces. Targets (issue 45): 1 M faces in <= 30 s and <= 4 GB on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import tempfile
import time
from pathlib import Path

import numpy as np


def scan_like(target_faces: int, seed: int = 0):
    """A procedural apartment remeshed into about `target_faces` noisy triangles with
    holes, as a trimesh.Trimesh (no labels: a scan has none)."""
    import trimesh

    from hybridnav.scenes.procedural import generate_scene, world_config

    scene = generate_scene("val", 0, config=world_config(2))
    v = scene.vertices.astype(np.float64)
    f = scene.faces.astype(np.int64)
    # Cut the largest faces first, so triangles end up of similar size, as a scan's are.
    rng = np.random.default_rng(seed)
    while len(f) < target_faces:
        tri = v[f]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        n_split = min(len(f), (target_faces - len(f) + 2) // 3)
        big = np.argsort(-area, kind="stable")[:n_split]
        m = tri[big][:, [0, 1, 2]]
        mids = 0.5 * (m + m[:, [1, 2, 0]])  # edge midpoints ab, bc, ca
        base = len(v)
        v = np.vstack([v, mids.reshape(-1, 3)])
        ab, bc, ca = (base + 3 * np.arange(n_split)[:, None] + np.arange(3)).T
        a, b, c = f[big].T
        new = np.concatenate(
            [np.c_[a, ab, ca], np.c_[ab, b, bc], np.c_[ca, bc, c], np.c_[ab, bc, ca]]
        )
        keep = np.ones(len(f), bool)
        keep[big] = False
        f = np.vstack([f[keep], new])
    v = v + rng.normal(0.0, 0.003, v.shape)  # a depth sensor's few millimetres
    centres = v[f].mean(axis=1)
    holes = centres[rng.choice(len(f), 40, replace=False)]
    far = np.ones(len(f), bool)
    for h in holes:  # 40 holes of 15 cm
        far &= np.linalg.norm(centres - h, axis=1) > 0.15
    colours = np.tile(np.array([170, 160, 150, 255], np.uint8), (len(v), 1))
    return trimesh.Trimesh(v, f[far], vertex_colors=colours, process=False)


def _measure(path: str, queue) -> None:  # noqa: ANN001
    from hybridnav.scenes.loaders import load_scene
    from hybridnav.scenes.navmesh import build_navgrid
    from hybridnav.sim.render import CameraSpec, Renderer

    t0 = time.perf_counter()
    scene = load_scene(path)
    t1 = time.perf_counter()
    grid = build_navgrid(scene)
    t2 = time.perf_counter()
    renderer = Renderer(CameraSpec.preset("locobot"), threads=0)
    renderer.set_scene(scene)
    eye = grid.sample_navigable(np.random.default_rng(0)) + np.array([0.0, 0.6, 0.0])
    renderer.render(eye, 0.0)
    t3 = time.perf_counter()
    queue.put({
        "faces": int(scene.n_faces), "load_s": round(t1 - t0, 2), "navgrid_s": round(t2 - t1, 2),
        "first_frame_s": round(t3 - t2, 2), "total_s": round(t3 - t0, 2),
        "navigable_m2": round(float(grid.navigable.sum()) * grid.cell**2, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 0),
    })  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, nargs="+", default=[100_000, 500_000, 1_000_000])
    args = ap.parse_args()
    ctx = mp.get_context("spawn")
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for n in args.faces:
            path = Path(d) / f"scan_{n}.ply"
            scan_like(n).export(path)  # made here, so the child's memory is only its own
            q = ctx.Queue()
            p = ctx.Process(target=_measure, args=(str(path), q))
            p.start()
            rows.append(q.get())
            p.join()
    per_m = [r["total_s"] / (r["faces"] / 1e6) for r in rows]
    print(json.dumps({"sizes": rows, "seconds_per_million_faces": [round(x, 1) for x in per_m],
                      "machine_cores": mp.cpu_count()}, indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
