"""One val apartment saved as a scenes root with a few short episodes on it (a Habitat
PointNav dataset file): the evaluation tests' stand-in for a user's own data."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hybridnav.scenes.loaders import save_scene
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.procedural import generate_scene
from hybridnav.sim.episodes import sample_episodes, write_dataset


def write_apartment_task(root: Path, n: int, seed: int) -> tuple[Path, Path]:
    """(dataset path, scenes root): `n` episodes of at most 6 m on val apartment 1."""
    scenes = root / "scenes"
    scenes.mkdir(parents=True)
    scene = generate_scene("val", 1)
    save_scene(scene, scenes / f"{scene.meta.name}.glb")
    eps = sample_episodes(
        scene, build_navgrid(scene), n, np.random.default_rng(seed), max_geodesic=6.0
    )
    return write_dataset(eps, root / "tiny.json.gz"), scenes
