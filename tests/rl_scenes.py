"""A trivial PointNav task for learning tests: a 3 x 3 m empty room, the goal 1 m straight
ahead of the start (four MOVE_FORWARD, then STOP), on disk as a scene + Habitat dataset."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hybridnav.geometry import yaw_to_quat
from hybridnav.scenes.loaders import save_scene
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import SceneMeta
from hybridnav.sim.episodes import Episode, write_dataset

TINY_POLICY = [
    "policy.rgb=false",
    "policy.input_size=[16,16]",
    "policy.base_width=4",
    "policy.blocks=[1,1,1,1]",
    "policy.compressed_size=64",
    "policy.visual_size=32",
    "policy.hidden_size=32",
    "policy.embed_size=8",
    "policy.head_hidden=32",
    "env.sensors=[depth, pointgoal_with_gps_compass]",
]


def write_trivial_task(root: Path, n: int = 16, seed: int = 0) -> tuple[Path, Path]:
    """(dataset path, scenes root) of `n` episodes facing a goal 1 m ahead."""
    root.mkdir(parents=True, exist_ok=True)
    scene = box_room((3.0, 3.0)).build(SceneMeta("trivial"))
    save_scene(scene, root / "trivial.glb")
    grid = build_navgrid(scene)
    rng = np.random.default_rng(seed)
    episodes = []
    while len(episodes) < n:
        start = np.array([rng.uniform(0.5, 2.5), 0.0, rng.uniform(0.5, 2.5)])
        yaw = rng.uniform(-math.pi, math.pi)
        goal = start + np.array([-math.sin(yaw), 0.0, -math.cos(yaw)])  # 1 m ahead (-z at yaw 0)
        if not (0.4 < goal[0] < 2.6 and 0.4 < goal[2] < 2.6):
            continue
        episodes.append(
            Episode(f"e{len(episodes)}", "trivial.glb", tuple(start), tuple(yaw_to_quat(yaw)),
                    tuple(goal), grid.geodesic_distance(start, goal), 1.0)  # fmt: skip
        )
    dataset = write_dataset(episodes, root / "trivial.json.gz")
    return dataset, root
