"""A z-up mesh read as y-up is caught: a warning on show, a refusal on episodes generate."""

from __future__ import annotations

import numpy as np
import trimesh

from hybridnav.cli import main
from hybridnav.eval.runner import read_records
from hybridnav.scenes.loaders import load_scene, save_scene
from hybridnav.scenes.procedural import generate_scene, world_config
from hybridnav.scenes.up_axis import other_axis_fits


def _z_up_copy(glb, out):
    mesh = trimesh.load(glb, force="mesh")
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    mesh.export(out)  # what a z-up tool writes: the floor's normal along +z
    return out


def test_z_up_scan_read_as_y_up_is_warned_and_refused(tmp_path, capsys):
    y_up = save_scene(generate_scene("val", 1, config=world_config(2)), tmp_path / "f.glb")
    z_dir = tmp_path / "z"
    z_dir.mkdir()
    z_up = _z_up_copy(y_up, z_dir / "f.ply")
    assert other_axis_fits(load_scene(y_up), "y") is None
    assert other_axis_fits(load_scene(z_up, up="z"), "z") is None
    assert "--up z" in other_axis_fits(load_scene(z_up), "y")

    assert main(["scenes", "show", str(z_up), "--out", str(tmp_path / "t.png")]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "f.ply" in err and "--up z" in err
    assert main(["scenes", "show", str(y_up), "--out", str(tmp_path / "t.png")]) == 0
    assert "warning" not in capsys.readouterr().err
    assert main(["scenes", "show", str(z_up), "--up", "y", "--out", str(tmp_path / "t.png")]) == 0
    assert "warning" not in capsys.readouterr().err  # an explicit --up is the user's word

    data = tmp_path / "eps.json.gz"
    base = ["episodes", "generate", "--scenes", str(z_dir), "--per-scene", "2", "--quiet"]
    assert main([*base, "--out", str(data)]) == 2
    err = capsys.readouterr().err
    assert "f.ply" in err and "--up z" in err and "Traceback" not in err
    assert not data.exists()
    assert main([*base, "--out", str(data), "--up", "z"]) == 0
    # The dataset remembers the axis, so evaluation loads the scan the same way up.
    assert main(["evaluate", "--agent", "oracle", "--dataset", str(data), "--scenes",
                 str(z_dir), "--out", str(tmp_path / "run"), "--quiet"]) == 0  # fmt: skip
    recs = read_records(tmp_path / "run" / "episodes.jsonl")
    assert len(recs) == 2 and all(r["success"] for r in recs)


def test_open_floor_plan_with_long_walls_is_not_flagged(tmp_path):
    """An extruded plan has no ceiling and more wall area than floor: still y-up."""
    parts = [trimesh.creation.box(extents=(16, 0.02, 8))]  # the floor
    for x in np.arange(-8, 8.1, 2.0):  # many parallel walls: wall area well above floor area
        parts.append(trimesh.creation.box(extents=(0.1, 2.5, 8), transform=trimesh.transformations
                                          .translation_matrix((x, 1.25, 0))))  # fmt: skip
    trimesh.util.concatenate(parts).export(tmp_path / "plan.obj")
    assert other_axis_fits(load_scene(tmp_path / "plan.obj"), "y") is None
    # Read the other way it is 16 m tall and 2.5 m deep: flagged.
    assert "--up y" in other_axis_fits(load_scene(tmp_path / "plan.obj", up="z"), "z")
