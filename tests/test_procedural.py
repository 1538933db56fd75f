"""The procedural apartment generator, on real generated scenes (no mocks)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from hybridnav.scenes.navmesh import AgentSpec, build_navgrid
from hybridnav.scenes.procedural import (
    SPLITS,
    GeneratorConfig,
    generate_scene,
    generate_split,
    scene_seed,
    world_config,
)
from hybridnav.scenes.scene import Material, Scene, SemanticClass

C = SemanticClass
# World 1's generator: what these tests claim is its content (tests/test_world2.py checks
# world 2's failure modes on top of the same code).
W1 = world_config(1)
# Six flats covering the room-count range, drawn from the training stream.
SAMPLE = [("train", i, n) for i, n in enumerate([2, 3, 4, 5, 6, 8])]


@pytest.fixture(scope="module")
def scenes() -> list[Scene]:
    return [generate_scene(split, i, config=W1, n_rooms=n) for split, i, n in SAMPLE]


@pytest.fixture(scope="module")
def big_scene(scenes: list[Scene]) -> Scene:
    return scenes[-1]


def _arrays(s: Scene) -> list[np.ndarray]:
    return [
        s.vertices,
        s.faces,
        s.face_class,
        s.face_material,
        s.vertex_colors,
        s.uv,
        s.face_texture,
        *s.textures,
    ]


# -- determinism and splits ------------------------------------------------------------------


def test_same_inputs_give_bit_identical_scenes(scenes: list[Scene]):
    again = generate_scene(*SAMPLE[2][:2], config=W1, n_rooms=SAMPLE[2][2])
    first = scenes[2]
    assert len(_arrays(first)) == len(_arrays(again))
    for a, b in zip(_arrays(first), _arrays(again), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.tobytes() == b.tobytes()
    assert first.meta == again.meta


def test_different_index_or_seed_gives_a_different_scene():
    a = generate_scene("val", 0, config=W1)
    b = generate_scene("val", 1, config=W1)
    c = generate_scene("val", 0, seed=1, config=W1)
    assert a.meta.name == "val_0_000" and b.meta.name == "val_0_001" and c.meta.name == "val_1_000"
    for other in (b, c):
        assert a.vertices.shape != other.vertices.shape or not np.array_equal(
            a.vertices, other.vertices
        )


def test_split_seed_streams_are_disjoint():
    seeds = {split: [scene_seed(split, i) for i in range(n)] for split, n in SPLITS.items()}
    assert SPLITS == {"train": 72, "custom": 14, "val": 14}
    all_seeds = [s for v in seeds.values() for s in v]
    assert len(set(all_seeds)) == len(all_seeds)  # no repeats, within or across splits
    assert all(0 <= s < 2**64 for s in all_seeds)
    assert scene_seed("train", 0, seed=1) not in all_seeds
    # Same index in different splits: different flats, not just different names.
    first = {
        split: generate_scene(split, 0, config=GeneratorConfig(nav_check=False)) for split in SPLITS
    }
    names = {s.meta.split for s in first.values()}
    assert names == set(SPLITS)
    extras = [json.dumps(s.meta.extra["rooms"]) for s in first.values()]
    assert len(set(extras)) == 3
    assert first["train"].meta.seed == scene_seed("train", 0)


def test_generate_split_yields_the_indexed_scenes():
    cfg = replace(W1, nav_check=False)
    got = list(generate_split("custom", count=2, config=cfg))
    assert [s.meta.name for s in got] == ["custom_0_000", "custom_0_001"]
    ref = generate_scene("custom", 1, config=cfg)
    assert np.array_equal(got[1].vertices, ref.vertices)


# -- content ---------------------------------------------------------------------------------


def test_every_class_and_special_material_appears(scenes: list[Scene]):
    classes = set().union(*(np.unique(s.face_class).tolist() for s in scenes))
    world2 = {C.MIRROR, C.RAILING, C.ARTIFACT, C.LOW_OBSTACLE, C.POLE}  # its failure modes
    missing = {c.name for c in SemanticClass if c != C.UNKNOWN and c not in classes | world2}
    assert not missing
    assert not classes & world2
    mats = set().union(*(np.unique(s.face_material).tolist() for s in scenes))
    assert {Material.GLASS, Material.DARK, Material.TEXTURED_FLOOR} <= mats
    for s in scenes:  # glass is on windows and partitions only; every flat has textures
        glass = s.face_material == Material.GLASS
        assert set(np.unique(s.face_class[glass]).tolist()) <= {C.WINDOW, C.GLASS_PARTITION}
        assert (s.face_texture >= 0).any() and s.uv is not None


def test_layout_figures_are_in_range_and_match_the_geometry(scenes: list[Scene]):
    for s in scenes:
        e = s.meta.extra
        json.dumps(e)  # sidecar-ready
        assert 2 <= e["n_rooms"] <= 8
        assert e["n_rooms"] == sum(r["type"] != "corridor" for r in e["rooms"])
        w, d = e["footprint"]
        assert 5.0 <= w <= 25.0 and 5.0 <= d <= 25.0
        h = e["wall_height"]
        assert 2.4 <= h <= 3.0
        assert len(e["doors"]) >= len(e["rooms"]) - 1  # at least a spanning tree
        for door in e["doors"]:
            assert 0.8 <= door["width"] <= 1.2
            assert 2.0 <= door["top"] <= 2.1 < h
        # Geometry agrees with the record: walls go from the floor to one height, the
        # outer walls enclose the footprint, door frames top out at the lintel.
        walls = s.vertices[s.faces[s.face_class == C.WALL]].reshape(-1, 3)
        assert walls[:, 1].min() == pytest.approx(0.0, abs=1e-6)
        assert walls[:, 1].max() == pytest.approx(h, abs=1e-5)
        t = e["wall_thickness"]
        assert walls[:, 0].min() == pytest.approx(-t, abs=1e-5)
        assert walls[:, 2].max() == pytest.approx(d + t, abs=1e-5)
        frames = s.vertices[s.faces[s.face_class == C.DOOR_FRAME]].reshape(-1, 3)
        assert 2.0 <= frames[:, 1].max() <= 2.1
        floor = s.face_normals()[:, 1] > 0.9
        floor_top = s.vertices[s.faces[floor & (s.face_class == C.FLOOR)]][:, :, 1]
        assert np.allclose(floor_top, 0.0, atol=1e-6)
        ceiling = s.vertices[s.faces[s.face_class == C.CEILING]][:, :, 1]
        assert ceiling.min() == pytest.approx(h, abs=1e-5)
        for win in e["windows"]:
            assert 0.8 <= win["sill"] <= 1.0 and win["top"] < h
        carpets = s.vertices[s.faces[s.face_class == C.CARPET]][:, :, 1]
        assert carpets.size == 0 or carpets.max() <= 0.011


def _slice_parts(s: Scene, cls: SemanticClass, y: float) -> list[tuple[float, float]]:
    """(x, z) extents of the separate parts of class `cls` cut by the plane at height y."""
    tri = s.vertices[s.faces[s.face_class == cls]].astype(np.float64)
    tri = tri[(tri[:, :, 1].min(1) < y) & (tri[:, :, 1].max(1) > y)]
    pts, segs = {}, []
    for t in tri:
        cut = []
        for a, b in ((0, 1), (1, 2), (2, 0)):
            ya, yb = t[a, 1] - y, t[b, 1] - y
            if ya * yb < 0:
                p = t[a] + (t[b] - t[a]) * (ya / (ya - yb))
                cut.append((round(p[0], 4), round(p[2], 4)))
        if len(cut) == 2:
            segs.append([pts.setdefault(c, len(pts)) for c in cut])
    parent = list(range(len(pts)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i] = parent[parent[i]]
        return i

    for a, b in segs:
        parent[root(a)] = root(b)
    xy = np.array(list(pts.keys()))
    labels = np.array([root(i) for i in range(len(pts))])
    return [tuple(np.ptp(xy[labels == lab], axis=0)) for lab in np.unique(labels)]


def test_legs_of_tables_chairs_and_stools_are_thin(scenes: list[Scene]):
    """30 cm above the floor a table, a chair or a high stool is only its legs or pole."""
    seen = {C.TABLE: 0, C.CHAIR: 0, C.HIGH_STOOL: 0}
    for s in scenes:
        for cls in seen:
            parts = _slice_parts(s, cls, 0.3)
            seen[cls] += len(parts)
            assert all(dx < 0.05 and dz < 0.05 for dx, dz in parts), (s.meta.name, cls, parts)
    assert all(n >= 3 for n in seen.values()), seen


def test_furniture_record_matches_the_mesh(scenes: list[Scene]):
    for s in scenes:
        f = s.meta.extra["furniture"]
        present = set(np.unique(s.face_class).tolist())
        assert (f.get("high_stool", 0) > 0) == (C.HIGH_STOOL in present)
        assert (f.get("carpet", 0) > 0) == (C.CARPET in present)
        assert (f.get("clutter", 0) > 0) == (C.CLUTTER in present)
        # clutter lies on the floor and is 5-30 cm tall
        clutter = s.vertices[s.faces[s.face_class == C.CLUTTER]][:, :, 1]
        if clutter.size:
            assert clutter.min() >= 0.0 and clutter.max() <= 0.3 + 1e-6


def test_scene_budget(scenes: list[Scene]):
    for s in scenes:
        assert s.n_faces < 60_000
        assert sum(t.nbytes for t in s.textures) < 1_000_000


# -- navigability ----------------------------------------------------------------------------


def test_one_dominant_navigable_region_reaching_every_door(scenes: list[Scene]):
    for s in scenes[1::2]:
        g = build_navgrid(s, AgentSpec(), cell=0.05)
        lab = g.largest_island()
        total = g.navigable.sum() * g.cell**2
        assert g.island_area(lab) >= 0.9 * total
        assert s.meta.extra["nav"]["checked"] and s.meta.extra["nav"]["fraction"] >= 0.9
        for door in s.meta.extra["doors"]:
            assert g.island_of(tuple(door["center"])) == lab, (s.meta.name, door)
        for room in s.meta.extra["rooms"]:  # each room is reachable
            x0, z0, x1, z1 = room["rect"]
            rows, cols = np.nonzero(g.islands == lab)
            xz = g.cell_to_world(rows, cols)[:, [0, 2]]
            inside = (xz[:, 0] > x0) & (xz[:, 0] < x1) & (xz[:, 1] > z0) & (xz[:, 1] < z1)
            assert inside.sum() * g.cell**2 > 0.5, (s.meta.name, room["name"])


def test_large_scene_has_long_geodesics(big_scene: Scene):
    g = build_navgrid(big_scene, AgentSpec(), cell=0.05)
    lab = g.largest_island()
    rows, cols = np.nonzero(g.islands == lab)
    start = g.cell_to_world(rows[0], cols[0])
    field = g.distance_field(start)
    far = np.unravel_index(np.argmax(np.where(np.isfinite(field), field, -1.0)), field.shape)
    goal = g.cell_to_world(*far)
    dist = g.geodesic_distance(start, goal)
    assert math.isfinite(dist) and dist >= 10.0
    assert dist >= math.dist(start, goal) - 1e-6


def test_strict_check_removes_the_furniture_that_cuts_off_floor():
    """With no stray floor allowed, the generator drops the pieces that enclose pockets until
    the navigable area is a single island, and says how many it dropped."""
    strict = GeneratorConfig(max_stray_area=0.0, min_nav_fraction=1.0)
    s = generate_scene("train", 0, config=strict)
    assert build_navgrid(s).n_islands == 1  # with the scene's own robot
    assert s.meta.extra["nav"]["fraction"] == 1.0
    raw = generate_scene("train", 0, config=GeneratorConfig(nav_check=False))
    assert raw.meta.extra["nav"] == {"checked": False, "removed_pieces": 0}
    if s.meta.extra["attempt"] == raw.meta.extra["attempt"] == 0:  # same draw, fewer pieces
        kept = sum(s.meta.extra["furniture"].values())
        assert kept + s.meta.extra["nav"]["removed_pieces"] == sum(
            raw.meta.extra["furniture"].values()
        )


# -- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"min_rooms": 5, "max_rooms": 3}, "min_rooms"),
        ({"min_footprint": 4.0}, "min_footprint"),
        ({"max_footprint": 4.5}, "max_footprint"),
        ({"min_wall_height": 3.2, "max_wall_height": 3.0}, "min_wall_height"),
        ({"window_prob": 1.5}, "window_prob"),
    ],
)
def test_bad_config_names_the_field(kwargs: dict, field: str):
    with pytest.raises(ValueError, match=f"GeneratorConfig.{field}"):
        GeneratorConfig(**kwargs)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="unknown split 'test'.*train, custom, val"):
        generate_scene("test", 0)
    with pytest.raises(ValueError, match="unknown split"):
        scene_seed("training", 0)
    with pytest.raises(ValueError, match="index"):
        scene_seed("train", -1)
    with pytest.raises(ValueError, match="n_rooms=9"):
        generate_scene("train", 0, n_rooms=9)
    with pytest.raises(ValueError, match="unknown split"):
        generate_split("Val")
    with pytest.raises(ValueError, match="count"):
        generate_split("val", count=-2)
