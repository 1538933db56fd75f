"""What world 2's mirrors cost the renderer: frames of a val scene with its mirrors against
the same scene with every mirror face made matte, the same poses in turn.

    python benchmarks/mirrors.py [--scene 11] [--poses 300] [--camera locobot]

Prints ONE JSON object: the median frame time (ms) with mirrors and without, their ratio
over all poses, over the poses with a mirror pass and over those without, and the share
of poses that drew a reflected pass (`Renderer.mirror_passes`). Poses are random
navigable points and headings of world 2's val scene `--scene` (seeded). Interleaving the
two renderers frame by frame keeps the machine's drift out of the ratio.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.procedural import generate_scene
from hybridnav.scenes.scene import Material, Scene
from hybridnav.sim.render import CameraSpec, Renderer


def _matte_copy(scene: Scene) -> Scene:
    mats = scene.face_material.copy()
    mats[mats == Material.MIRROR] = Material.MATTE
    return Scene(scene.vertices, scene.faces, scene.face_class, mats, scene.vertex_colors,
                 scene.meta, scene.uv, scene.textures, scene.face_texture)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", type=int, default=11, help="world 2 val scene index")
    ap.add_argument("--poses", type=int, default=300)
    ap.add_argument("--camera", default="locobot")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    scene = generate_scene("val", a.scene, 0)
    if not (scene.face_material == Material.MIRROR).any():
        raise SystemExit(f"val scene {a.scene} of world 2 has no mirror; pick another --scene")
    grid = build_navgrid(scene)
    rng = np.random.default_rng(a.seed)
    rows, cols = np.nonzero(grid.navigable)
    pick = rng.choice(len(rows), a.poses)
    xz = grid.cell_to_world(rows[pick], cols[pick])[:, [0, 2]]
    yaws = rng.uniform(-math.pi, math.pi, a.poses)
    cam = CameraSpec.preset(a.camera)
    with_m, without = Renderer(cam), Renderer(cam)
    with_m.set_scene(scene)
    without.set_scene(_matte_copy(scene))
    outputs = ("rgb", "depth")
    for r in (with_m, without):  # warm up: contexts, uploads, compiled shaders
        r.render(np.array([xz[0, 0], 0.88, xz[0, 1]]), 0.0, outputs=outputs)
    t_m, t_0, passed = [], [], []
    for (x, z), yaw in zip(xz, yaws, strict=True):
        eye = np.array([x, 0.88, z])
        before = with_m.mirror_passes
        t = time.perf_counter()
        with_m.render(eye, float(yaw), outputs=outputs)
        t_m.append(time.perf_counter() - t)
        passed.append(with_m.mirror_passes > before)
        t = time.perf_counter()
        without.render(eye, float(yaw), outputs=outputs)
        t_0.append(time.perf_counter() - t)
    t_m, t_0, passed = np.array(t_m), np.array(t_0), np.array(passed)

    def ratio(mask: np.ndarray) -> float | None:
        return round(float(np.median(t_m[mask]) / np.median(t_0[mask])), 3) if mask.any() else None

    print(json.dumps({
        "scene": scene.meta.name, "camera": a.camera, "poses": a.poses,
        "median_ms_with_mirrors": round(1e3 * float(np.median(t_m)), 3),
        "median_ms_mirrors_matte": round(1e3 * float(np.median(t_0)), 3),
        "ratio_all": ratio(np.ones_like(passed)),
        "ratio_mirror_pass": ratio(passed),
        "ratio_no_mirror_pass": ratio(~passed),
        "share_with_mirror_pass": round(float(passed.mean()), 3),
    }))  # fmt: skip
    with_m.close()
    without.close()


if __name__ == "__main__":
    main()
