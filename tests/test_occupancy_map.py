"""Robot maps and floor plans as scenes: ROS map_server YAML + PGM, PNG and NPY grids."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from PIL import Image

from hybridnav.cli import main
from hybridnav.scenes.loaders import load_scene, save_scene
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.occupancy_map import (
    PIECE,
    MapFileError,
    OccupancyMap,
    map_to_scene,
    read_map,
    rectangles,
    scene_to_map,
    to_map,
    to_scene,
)
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.procedural import generate_scene, world_config
from hybridnav.scenes.scene import SceneMeta, SemanticClass


def _geodesics_agree(g, g2, n=20, seed=0):
    """Relative geodesic errors of the imported grid on n pairs sampled on the original's
    largest island (pairs the imported grid cannot stand on are redrawn)."""
    rng = np.random.default_rng(seed)
    island, errs = g.largest_island(), []
    for _ in range(2000):
        p, q = g.sample_navigable(rng, island), g.sample_navigable(rng, island)
        if g2.is_navigable(p) and g2.is_navigable(q):
            errs.append(g2.geodesic_distance(p, q) / g.geodesic_distance(p, q) - 1)
            if len(errs) == n:
                break
    assert len(errs) == n
    return np.abs(errs)


@pytest.mark.parametrize(("world", "index", "cell"), [(1, 1, 0.05), (2, 2, 0.025)])
def test_export_then_import_round_trips(tmp_path, capsys, world, index, cell):
    scene = generate_scene("val", index, config=world_config(world))
    glb = save_scene(scene, tmp_path / "orig.glb")
    assert main(["scenes", "export-map", str(glb), "--out", str(tmp_path / "m.yaml"),
                 "--cell", str(cell)]) == 0  # fmt: skip
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (tmp_path / "m.pgm").read_bytes().startswith(b"P5")
    assert info["resolution"] == cell
    assert main(["scenes", "import-map", str(tmp_path / "m.yaml"), "--out",
                 str(tmp_path / "back.glb")]) == 0  # fmt: skip
    g, g2 = build_navgrid(load_scene(glb)), build_navgrid(load_scene(tmp_path / "back.glb"))
    a, a2 = g.navigable.sum() * g.cell**2, g2.navigable.sum() * g2.cell**2
    assert abs(a2 / a - 1) < 0.05
    assert (_geodesics_agree(g, g2) < 0.05).all()


def test_frames_a_known_room_lands_where_the_robot_map_says():
    """A 4 x 3 m room with a table at scene x 1.0-1.6, z 1.0-1.4: in the map frame (x
    forward = -z, y left = -x) the table is at x -1.4..-1.0, y -1.6..-1.0."""
    b = box_room((4.0, 3.0))
    b.add_box((1.0, 0, 1.0), (1.6, 0.7, 1.4), SemanticClass.TABLE)
    m = scene_to_map(b.build(SceneMeta("room")), cell=0.05)
    h, w = m.shape
    ox, oy, _ = m.origin

    def pixel(x, y):  # map-frame point -> (row from the top, col)
        return int(h - 1 - math.floor((y - oy) / m.resolution)), int((x - ox) / m.resolution)

    assert m.occupied[pixel(-1.2, -1.3)]  # the table
    assert m.free[pixel(-0.5, -0.5)] and m.free[pixel(-2.9, -3.9)]  # inside the room
    assert not m.free[pixel(0.05, -2.0)]  # beyond the wall at scene z = 0 (map x = 0)
    np.testing.assert_allclose(to_scene(to_map(np.array([1.5, -2.0]))), [1.5, -2.0])
    np.testing.assert_allclose(to_scene(np.array([2.0, 1.0])), [-1.0, -2.0])


def test_a_hand_made_map_with_offset_and_yaw(tmp_path):
    """A 2 x 1 m free room drawn in an image whose lower-left corner sits at map (5, 3),
    turned by 90 degrees: its cells land in the scene where ROS says they are."""
    img = np.zeros((30, 50), np.uint8)  # 5 cm cells: 1.5 m tall, 2.5 m wide
    img[5:25, 5:45] = 254  # free: 1.0 m (rows) x 2.0 m (cols)
    Image.fromarray(img).save(tmp_path / "room.pgm")
    (tmp_path / "room.yaml").write_text(
        "image: room.pgm\nresolution: 0.05\norigin: [5.0, 3.0, 1.5707963]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    m = read_map(tmp_path / "room.yaml")
    assert m.free.sum() == 20 * 40 and m.occupied.sum() == 30 * 50 - 800
    scene = map_to_scene(m, wall_height=2.0)
    grid = build_navgrid(scene)
    # Image col u, row-from-bottom v at yaw 90 deg: map (5 - v, 3 + u). The room's centre
    # is at u = 1.25 m, v = 0.75 m: map (4.25, 4.25), scene (x, z) = (-4.25, -4.25).
    centre = to_scene(np.array([4.25, 4.25]))
    assert grid.is_navigable([centre[0], 0.0, centre[1]])
    assert not grid.is_navigable([-3.0, 0.0, -4.25])  # 1.25 m off along map y: a wall
    lo, hi = scene.bounds
    np.testing.assert_allclose([lo[1], hi[1]], [0.0, 2.0], atol=1e-6)


def test_extrusion_makes_no_long_slivers_and_no_hidden_faces():
    free = np.zeros((40, 100), bool)
    free[1:39, 1:99] = True  # a 4.9 x 1.9 m corridor at 5 cm, walls on the map's rim
    m = OccupancyMap(free, np.zeros_like(free), 0.05)
    scene = map_to_scene(m, wall_height=2.5)
    tri = scene.vertices[scene.faces].astype(float)
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    assert edges.max() <= PIECE * math.sqrt(2) + 1e-6
    walls = scene.face_class == SemanticClass.WALL
    wall_area = scene.face_areas()[walls].sum()
    np.testing.assert_allclose(wall_area, 2 * (4.9 + 1.9) * 2.5, rtol=1e-4)  # the room's inside
    # Every wall faces the walkable side: its normal points at the room's centre.
    centre = scene.vertices[scene.faces[scene.face_class == SemanticClass.FLOOR]].mean((0, 1))
    n = scene.face_normals()[walls]
    to_c = centre - tri[walls].mean(axis=1)
    assert ((n * to_c).sum(axis=1) > 0).all()
    floor = scene.face_class == SemanticClass.FLOOR
    assert (scene.face_normals()[floor][:, 1] > 0.99).all()
    assert (scene.face_normals()[scene.face_class == SemanticClass.CEILING][:, 1] < -0.99).all()


def test_rectangles_cover_exactly():
    rng = np.random.default_rng(0)
    mask = rng.random((30, 40)) < 0.6
    cover = np.zeros(mask.shape, int)
    for r0, r1, c0, c1 in rectangles(mask):
        cover[r0:r1, c0:c1] += 1
    assert (cover == mask).all()


def test_grids_png_npy_and_thresholds(tmp_path):
    grey = np.full((20, 20), 254, np.uint8)
    grey[:, :2] = 0
    grey[:2, :] = 205
    Image.fromarray(np.stack([grey] * 3, axis=-1)).save(tmp_path / "plan.png")
    m = read_map(tmp_path / "plan.png", cell=0.1)
    assert m.occupied[:, :2][2:].all() and m.unknown[:2, 2:].all() and m.free[2:, 2:].all()
    assert m.resolution == 0.1 and m.origin == (0.0, 0.0, 0.0)
    np.save(tmp_path / "nav.npy", grey == 254)
    assert (read_map(tmp_path / "nav.npy", cell=0.1).free == (grey == 254)).all()
    ros = np.where(grey == 254, 0, np.where(grey == 205, -1, 100)).astype(np.int8)
    np.save(tmp_path / "ros.npy", ros)
    r = read_map(tmp_path / "ros.npy", cell=0.1)
    assert (r.free == m.free).all() and (r.unknown == m.unknown).all()
    # negate: 1 reads white as occupied
    Image.fromarray(255 - grey).save(tmp_path / "neg.pgm")
    (tmp_path / "neg.yaml").write_text("image: neg.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n"
                                       "negate: 1\n")  # fmt: skip
    assert (read_map(tmp_path / "neg.yaml").free == m.free).all()


@pytest.mark.parametrize(
    ("name", "text", "cell", "match"),
    [
        ("a.png", None, None, "pass --cell"),
        ("a.yaml", "image: a.pgm\nresolution: 0.05\n", None, "missing origin"),
        ("a.yaml", "image: nope.pgm\nresolution: 0.05\norigin: [0,0,0]\n", None, "does not exist"),
        ("a.yaml", "image: a.pgm\nresolution: -1\norigin: [0,0,0]\n", None, "positive"),
        ("a.yaml", "image: a.pgm\nresolution: 0.05\norigin: [0,0]\n", None, r"\[x, y, yaw\]"),
        ("a.yaml", "image: a.pgm\nresolution: 0.05\norigin: [0,0,0]\nfree_thresh: 0.9\n", None,
         "free_thresh < occupied_thresh"),
        ("a.yaml", "image: a.pgm\nresolution: 0.05\norigin: [0,0,0]\n", 0.05, "drop --cell"),
        ("a.yaml", ": [", None, "not a readable YAML"),
        ("a.txt", "x", 0.05, "unknown map format"),
    ],
)
def test_bad_maps_name_the_file_and_the_fix(tmp_path, name, text, cell, match):
    Image.fromarray(np.full((5, 5), 254, np.uint8)).save(tmp_path / "a.pgm")
    p = tmp_path / name
    if text is not None:
        p.write_text(text)
    elif not p.exists():
        Image.fromarray(np.full((5, 5), 254, np.uint8)).save(p)
    with pytest.raises(MapFileError, match=match) as e:
        read_map(p, cell=cell)
    assert name in str(e.value)


def test_bad_npy_and_empty_maps(tmp_path, capsys):
    np.save(tmp_path / "v.npy", np.array([[0, 50], [100, 0]], np.int16))
    with pytest.raises(MapFileError, match="-1, 0, 100"):
        read_map(tmp_path / "v.npy", cell=0.05)
    np.save(tmp_path / "f.npy", np.array([[0.0, np.nan]]))
    with pytest.raises(MapFileError, match="no NaN"):
        read_map(tmp_path / "f.npy", cell=0.05)
    np.save(tmp_path / "w.npy", np.zeros((4, 4), bool))
    with pytest.raises(MapFileError, match="no free cell"):
        read_map(tmp_path / "w.npy", cell=0.05)
    assert main(["scenes", "import-map", str(tmp_path / "w.npy"), "--cell", "0.05",
                 "--out", str(tmp_path / "s.glb")]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "w.npy" in err and "Traceback" not in err


def test_import_furnished_keeps_the_plan_connected_and_is_seeded(tmp_path, capsys):
    import dataclasses

    bare = dataclasses.replace(world_config(1), furniture_density=0.0, max_clutter_per_room=0)
    plan = scene_to_map(generate_scene("val", 2, config=bare))
    img = np.where(plan.free, 254, np.where(plan.unknown, 205, 0)).astype(np.uint8)
    Image.fromarray(img).save(tmp_path / "plan.png")  # a floor plan with no furniture
    args = ["scenes", "import-map", str(tmp_path / "plan.png"), "--cell", "0.05"]
    assert main([*args, "--out", str(tmp_path / "bare.glb")]) == 0
    assert main([*args, "--furnish", "--out", str(tmp_path / "a.glb")]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert "living" in info["rooms_furnished"] and len(info["rooms_furnished"]) >= 2
    a = load_scene(tmp_path / "a.glb")
    assert {SemanticClass.SOFA, SemanticClass.TABLE} <= set(np.unique(a.face_class).tolist())
    g0, g1 = build_navgrid(load_scene(tmp_path / "bare.glb")), build_navgrid(a)
    island0 = g0.islands == g0.largest_island()
    still = island0 & g1.navigable
    assert (still & (g1.islands == g1.largest_island())).sum() >= 0.95 * still.sum()
    assert 0.7 * island0.sum() < still.sum() < island0.sum()  # furniture takes some room
    assert main([*args, "--furnish", "--out", str(tmp_path / "b.glb")]) == 0
    b = load_scene(tmp_path / "b.glb")
    np.testing.assert_array_equal(a.vertices, b.vertices)  # the same seed, the same flat
    assert main([*args, "--furnish", "--seed", "1", "--out", str(tmp_path / "c.glb")]) == 0
    assert load_scene(tmp_path / "c.glb").n_faces != a.n_faces
