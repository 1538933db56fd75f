"""Multi-storey scans: navigability per level, episodes on each, `scenes show --level`."""

from __future__ import annotations

import json

import numpy as np
import trimesh

from hybridnav.cli import main
from hybridnav.eval.runner import read_records
from hybridnav.scenes.loaders import load_scene, save_scene
from hybridnav.scenes.navmesh import NavLevels, build_navgrid, detect_levels
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import SceneMeta, SemanticClass
from hybridnav.sim.episodes import read_dataset


def _two_storeys(tmp_path):
    """A 6 x 4 m storey at y = 0 and another at y = 3, each a closed room (floor slab,
    walls, ceiling slab), written as an unlabelled OBJ as a scan would be; a table stands
    upstairs only, at x 1-2, z 1-2."""
    down = box_room((6.0, 4.0)).build(SceneMeta("down"))
    b = box_room((6.0, 4.0))
    b.add_box((1.0, 0.0, 1.0), (2.0, 0.75, 2.0), SemanticClass.TABLE)
    up = b.build(SceneMeta("up"))
    meshes = [trimesh.Trimesh(down.vertices, down.faces, process=False),
              trimesh.Trimesh(up.vertices + [0.0, 3.0, 0.0], up.faces, process=False)]  # fmt: skip
    path = tmp_path / "scans" / "house.obj"
    path.parent.mkdir()
    trimesh.util.concatenate(meshes).export(path, include_color=False, include_texture=False)
    return path


def test_levels_are_the_floors_not_the_slabs_between_them(tmp_path):
    scene = load_scene(_two_storeys(tmp_path))
    np.testing.assert_allclose(detect_levels(scene), [0.0, 3.0], atol=1e-6)
    levels = NavLevels(scene)
    lower, upper = levels.grid(0), levels.grid(1)
    assert levels.nearest(2.9) is upper and levels.nearest(0.2) is lower
    table = [1.5, 3.0, 1.5]
    assert upper.is_navigable([4.5, 3.0, 3.0]) and lower.is_navigable([1.5, 0.0, 1.5])
    assert not upper.is_navigable(table)  # the table is upstairs only
    a0, a1 = lower.navigable.sum(), upper.navigable.sum()
    assert a1 < a0  # the table takes room
    # A single closed room (its roof slab faces up, nothing over it) is one level.
    room = box_room((6.0, 4.0)).build(SceneMeta("r"))
    trimesh.Trimesh(room.vertices, room.faces).export(tmp_path / "r.obj")
    assert detect_levels(load_scene(tmp_path / "r.obj")) == [0.0]


def test_episodes_use_every_storey_and_evaluate(tmp_path, capsys):
    path = _two_storeys(tmp_path)
    top = tmp_path / "up.png"
    assert main(["scenes", "show", str(path), "--level", "1", "--out", str(top)]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["levels_y"] == [0.0, 3.0] and info["level"] == 1
    assert main(["scenes", "show", str(path), "--level", "2"]) == 2
    assert "2 level(s)" in capsys.readouterr().err
    data = tmp_path / "eps.json.gz"
    assert main(["episodes", "generate", "--scenes", str(path.parent), "--per-scene", "6",
                 "--out", str(data), "--quiet"]) == 0  # fmt: skip
    heights = sorted(round(e.start_position[1], 3) for e in read_dataset(data))
    assert heights.count(0.0) >= 2 and heights.count(3.0) >= 2 and len(heights) == 6
    for e in read_dataset(data):
        assert e.goal_position[1] == e.start_position[1]
    assert main(["evaluate", "--agent", "oracle", "--dataset", str(data), "--scenes",
                 str(path.parent), "--out", str(tmp_path / "run"), "--quiet"]) == 0  # fmt: skip
    recs = read_records(tmp_path / "run" / "episodes.jsonl")
    assert len(recs) == 6 and all(r["success"] for r in recs)
    # The single-storey path is unchanged: the default grid is the one level's.
    scene = load_scene(save_scene(box_room().build(SceneMeta("b")), tmp_path / "b.glb"))
    assert NavLevels(scene).grid(0).navigable.sum() == build_navgrid(scene).navigable.sum()
