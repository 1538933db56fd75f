"""Episode sampling, Habitat PointNav json.gz read/write, scene ids and the cached splits,
on small real scenes (MeshBuilder rooms and procedural apartments)."""

from __future__ import annotations

import gzip
import json
import math
import os

import numpy as np
import pytest
from scipy import stats

from hybridnav.cli import main
from hybridnav.geometry import quat_to_yaw
from hybridnav.scenes.loaders import load_scene, save_scene
from hybridnav.scenes.navmesh import NavGrid, build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.procedural import generate_scene
from hybridnav.scenes.scene import Scene, SceneMeta, SemanticClass
from hybridnav.sim.episodes import (
    DatasetError,
    Episode,
    ensure_split,
    island_radius,
    ratio_keep_probability,
    read_dataset,
    resolve_scene_id,
    sample_episodes,
    scene_rng,
    split_counts,
    validate_episode,
    write_dataset,
)

# Keyword arguments Habitat's NavigationEpisode / NavigationGoal accept (habitat-lab
# habitat/core/dataset.py Episode + habitat/tasks/nav/nav.py); its PointNav reader calls
# NavigationEpisode(**entry) and NavigationGoal(**goal), so a key outside these breaks it.
HABITAT_EPISODE_FIELDS = {
    "episode_id",
    "scene_id",
    "scene_dataset_config",
    "additional_obj_config_paths",
    "start_position",
    "start_rotation",
    "info",
    "goals",
    "start_room",
    "shortest_paths",
}
HABITAT_GOAL_FIELDS = {"position", "radius"}


def two_rooms(name: str = "two_rooms") -> Scene:
    """8 x 4 m, split at x = 4 by a wall with a 1 m door at z in [3, 4]: cross-room
    episodes bend through the door, same-room ones are straight."""
    b = box_room((8.0, 4.0), name=name)
    b.add_box((3.95, 0.0, 0.0), (4.05, 2.5, 3.0), SemanticClass.WALL)
    return b.build(SceneMeta(name))


def two_islands() -> Scene:
    """Two closed 4 x 3 m rooms side by side, no door: two navigable islands."""
    b = box_room((8.0, 3.0), name="islands")
    b.add_box((3.95, 0.0, 0.0), (4.05, 2.5, 3.0), SemanticClass.WALL)
    return b.build(SceneMeta("islands"))


@pytest.fixture(scope="module")
def rooms() -> tuple[Scene, NavGrid]:
    s = two_rooms()
    return s, build_navgrid(s)


@pytest.fixture(scope="module")
def apartment() -> tuple[Scene, NavGrid]:
    s = generate_scene("val", 0, seed=0)
    return s, build_navgrid(s)


def episode_at(grid: NavGrid, start, goal, eid: str = "e0") -> Episode:
    start = (float(start[0]), grid.floor_y, float(start[1]))
    goal = (float(goal[0]), grid.floor_y, float(goal[1]))
    return Episode(
        episode_id=eid,
        scene_id="two_rooms.glb",
        start_position=start,
        start_rotation=(0.0, 0.0, 0.0, 1.0),
        goal_position=goal,
        geodesic_distance=grid.geodesic_distance(start, goal),
        euclidean_distance=math.dist(start, goal),
    )


# -- sampling ---------------------------------------------------------------------------------


def test_sampling_is_seeded_and_ids_unique(rooms):
    scene, grid = rooms
    a = sample_episodes(scene, grid, 25, np.random.default_rng(7))
    b = sample_episodes(scene, grid, 25, np.random.default_rng(7))
    c = sample_episodes(scene, grid, 25, np.random.default_rng(8))
    assert a == b
    assert a != c
    assert [e.episode_id for e in a] == [str(i) for i in range(25)]
    e = a[0]
    listed = Episode(int(e.episode_id), e.scene_id, list(e.start_position),
                     np.array(e.start_rotation), list(e.goal_position),
                     np.float32(e.geodesic_distance), e.euclidean_distance)  # fmt: skip
    assert listed.episode_id == e.episode_id and listed.start_rotation == e.start_rotation
    assert type(listed.geodesic_distance) is float
    assert {e.scene_id for e in a} == {"two_rooms.glb"}  # a Scene becomes NAME.glb
    d = sample_episodes("x/y.obj", grid, 3, np.random.default_rng(7), first_id=100)
    assert [e.episode_id for e in d] == ["100", "101", "102"] and d[0].scene_id == "x/y.obj"
    # per-scene generators are keyed by the scene id, not by the order of scenes
    assert scene_rng(0, "a.glb").random() == scene_rng(0, "a.glb").random()
    assert scene_rng(0, "a.glb").random() != scene_rng(0, "b.glb").random()
    assert scene_rng(0, "a.glb").random() != scene_rng(1, "a.glb").random()


def test_episodes_are_valid_and_in_range(apartment):
    scene, grid = apartment
    eps = sample_episodes(scene, grid, 80, np.random.default_rng(0), max_geodesic=12.0)
    island = grid.largest_island()
    for e in eps:
        assert 1.0 <= e.geodesic_distance <= 12.0
        assert grid.island_of(e.start_position) == island == grid.island_of(e.goal_position)
        assert e.start_position[1] == grid.floor_y == e.goal_position[1]
        assert e.euclidean_distance == pytest.approx(math.dist(e.start_position, e.goal_position))
        assert e.geodesic_distance >= e.euclidean_distance
        assert e.goal_radius == 0.2
        assert validate_episode(e, grid) == pytest.approx(e.geodesic_distance)
        x, y, z, w = e.start_rotation
        assert x == 0.0 and z == 0.0 and math.hypot(y, w) == pytest.approx(1.0)
    # heading uniform in [0, 2 pi): Habitat's [0, sin(a/2), 0, cos(a/2)], a from 2*atan2
    angles = np.array([2.0 * math.atan2(e.start_rotation[1], e.start_rotation[3]) for e in eps])
    assert np.all((angles >= 0) & (angles < 2 * math.pi))
    assert stats.kstest(angles / (2 * math.pi), "uniform").pvalue > 1e-3
    yaws = [quat_to_yaw(e.start_rotation) for e in eps]
    assert np.ptp(yaws) > 5.0  # spread over the circle, not all one way
    # both ends drawn over the whole island, not one corner
    starts = np.array([e.start_position for e in eps])
    assert np.ptp(starts[:, 0]) > 4.0 and np.ptp(starts[:, 2]) > 4.0


def test_ratio_rule_matches_habitat_probability(rooms):
    """With one start per goal, Habitat's rule is plain rejection sampling: the share of
    near-straight episodes must equal what the keep probability predicts from the
    candidates (sampled with the rule off)."""
    assert ratio_keep_probability(1.0) == pytest.approx(0.008)
    assert ratio_keep_probability(1.0999) == pytest.approx(20 * (1.0999 - 0.98) ** 2)
    assert ratio_keep_probability(1.1) == 1.0 and ratio_keep_probability(1.5) == 1.0
    scene, grid = rooms
    off = sample_episodes(
        scene, grid, 300, np.random.default_rng(1), ratio_threshold=1.0, retries_per_target=1
    )
    on = sample_episodes(scene, grid, 200, np.random.default_rng(2), retries_per_target=1)
    r_off = np.array([e.geodesic_distance / e.euclidean_distance for e in off])
    r_on = np.array([e.geodesic_distance / e.euclidean_distance for e in on])
    assert (r_off < 1.1).mean() > 0.4  # the scene has plenty of straight candidates
    keep = np.array([ratio_keep_probability(r) for r in r_off])
    straight = r_off < 1.1
    expected = keep[straight].sum() / (keep[straight].sum() + (~straight).sum())
    observed = (r_on < 1.1).mean()
    # binomial sd of the observed share plus the estimate's own; 4 sigma
    sd = math.sqrt(expected * (1 - expected) * (1 / len(on) + 1 / len(off)))
    assert abs(observed - expected) < 4 * sd + 0.01, (observed, expected)
    assert observed < 0.5 * (r_off < 1.1).mean()  # the rule really removes straight ones
    # ... and keeps them by ratio: kept near-straight episodes lean towards 1.1 as the
    # weight 20 * (r - 0.98)**2 predicts, not like the candidates (a constant keep rate)
    w, r = keep[straight], r_off[straight]
    mean_w = (w * r).sum() / w.sum()
    sd_w = math.sqrt((w * (r - mean_w) ** 2).sum() / w.sum())
    kept = r_on[r_on < 1.1]
    assert abs(kept.mean() - mean_w) < 3 * sd_w / math.sqrt(len(kept)) + 0.005
    assert mean_w - r.mean() > 0.03  # the test can tell the two apart on this scene


def test_sampling_bad_scenes_and_arguments():
    tiny = box_room((2.0, 2.0), name="tiny").build(SceneMeta("tiny"))
    g = build_navgrid(tiny)
    assert island_radius(g, g.largest_island()) < 1.5
    with pytest.raises(ValueError, match=r"tiny\.glb.*radius"):
        sample_episodes(tiny, g, 5, np.random.default_rng(0))
    room = box_room((4.0, 3.0), name="small").build(SceneMeta("small"))
    g = build_navgrid(room)
    with pytest.raises(ValueError, match=r"'small\.glb': only 0 of 3 .*too short \d+"):
        sample_episodes(room, g, 3, np.random.default_rng(0), min_geodesic=10.0, max_targets=30)
    with pytest.raises(ValueError, match="min_geodesic"):
        sample_episodes(room, g, 3, np.random.default_rng(0), min_geodesic=5, max_geodesic=2)
    with pytest.raises(ValueError, match="n must be"):
        sample_episodes(room, g, -1, np.random.default_rng(0))


# -- validation -------------------------------------------------------------------------------


def test_validate_episode_errors(rooms):
    scene, grid = rooms
    good = episode_at(grid, (1.0, 1.0), (6.0, 1.0))
    assert good.geodesic_distance > good.euclidean_distance + 1.0  # through the door
    assert validate_episode(good, grid) == pytest.approx(good.geodesic_distance)
    in_wall = episode_at(grid, (1.0, 1.0), (6.0, 1.0), eid="w")
    in_wall.start_position = (4.0, 0.0, 1.0)  # inside the partition wall
    with pytest.raises(ValueError, match=r"episode 'w'.*not on the navigable area"):
        validate_episode(in_wall, grid)
    outside = episode_at(grid, (1.0, 1.0), (6.0, 1.0), eid="o")
    outside.start_position = (-3.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="episode 'o'"):
        validate_episode(outside, grid)
    high = episode_at(grid, (1.0, 1.0), (6.0, 1.0), eid="h")
    high.start_position = (1.0, 1.2, 1.0)
    with pytest.raises(ValueError, match=r"episode 'h'.*from the floor"):
        validate_episode(high, grid)
    wrong = episode_at(grid, (1.0, 1.0), (6.0, 1.0), eid="g")
    wrong.geodesic_distance *= 0.8
    with pytest.raises(ValueError, match=r"episode 'g'.*disagrees"):
        validate_episode(wrong, grid)
    g2 = build_navgrid(two_islands())
    assert g2.n_islands == 2
    cut = Episode("u", "islands.glb", (1.0, 0.0, 1.5), (0, 0, 0, 1), (6.0, 0.0, 1.5), 5.0, 5.0)
    with pytest.raises(ValueError, match=r"episode 'u'.*cannot be reached"):
        validate_episode(cut, g2)


# -- the dataset format -----------------------------------------------------------------------


def test_round_trip_and_habitat_format(rooms, tmp_path):
    scene, grid = rooms
    eps = sample_episodes(scene, grid, 12, np.random.default_rng(3))
    eps[0].info["difficulty"] = "easy"
    path = write_dataset(eps, tmp_path / "ds.json.gz")
    assert read_dataset(path) == eps
    assert not [p for p in tmp_path.iterdir() if p.name != "ds.json.gz"]  # no temp file left

    with gzip.open(path, "rt") as f:
        data = json.load(f)
    assert set(data) == {"episodes"} and len(data["episodes"]) == 12
    for e, d in zip(eps, data["episodes"], strict=True):
        assert set(d) <= HABITAT_EPISODE_FIELDS
        assert set(d) == {"episode_id", "scene_id", "start_position", "start_rotation", "info",
                          "goals", "shortest_paths", "start_room"}  # fmt: skip
        assert isinstance(d["episode_id"], str) and d["episode_id"] == e.episode_id
        assert isinstance(d["scene_id"], str) and d["scene_id"] == "two_rooms.glb"
        for key, n in (("start_position", 3), ("start_rotation", 4)):
            assert isinstance(d[key], list) and len(d[key]) == n
            assert all(type(v) is float for v in d[key])
        assert d["start_position"] == list(e.start_position)
        assert d["start_rotation"] == list(e.start_rotation)
        assert isinstance(d["goals"], list) and len(d["goals"]) == 1
        goal = d["goals"][0]
        assert set(goal) == HABITAT_GOAL_FIELDS
        assert goal["position"] == list(e.goal_position) and goal["radius"] == 0.2
        assert all(type(v) is float for v in goal["position"])
        assert isinstance(d["info"], dict)
        assert type(d["info"]["geodesic_distance"]) is float
        assert d["info"]["geodesic_distance"] == e.geodesic_distance
        assert d["info"]["euclidean_distance"] == e.euclidean_distance
        assert d["shortest_paths"] is None and d["start_room"] is None
    assert data["episodes"][0]["info"]["difficulty"] == "easy"
    # Habitat's reader joins scenes_dir and scene_id: that must be the scene file
    save_scene(scene, tmp_path / "two_rooms.glb")
    assert os.path.isfile(os.path.join(str(tmp_path), data["episodes"][0]["scene_id"]))
    # deterministic bytes (gzip header without a timestamp): same episodes, same file
    again = write_dataset(eps, tmp_path / "again.json.gz")
    assert again.read_bytes() == path.read_bytes()


def test_reads_habitat_gibson_style_entries(tmp_path):
    """An entry as Habitat's Gibson v1 files hold it: null radius, a difficulty, no
    euclidean distance, a scene path under data/scene_datasets."""
    entry = {
        "episode_id": "0",
        "scene_id": "data/scene_datasets/gibson/Adrian.glb",
        "start_position": [1.0, 0.1, -2.0],
        "start_rotation": [0, 0.6, 0, 0.8],
        "info": {"geodesic_distance": 6.5, "difficulty": "medium"},
        "goals": [{"position": [4.0, 0.1, 2.0], "radius": None}],
        "shortest_paths": None,
        "start_room": None,
    }
    p = tmp_path / "gibson.json.gz"
    with gzip.open(p, "wt") as f:
        json.dump({"episodes": [entry]}, f)
    (e,) = read_dataset(p)
    assert e.goal_radius == 0.2 and e.euclidean_distance == pytest.approx(5.0)
    assert e.info == {"difficulty": "medium"} and e.start_rotation == (0.0, 0.6, 0.0, 0.8)
    # Habitat's split-per-scene layout: empty top-level list plus content/*.json.gz
    split = tmp_path / "val"
    (split / "content").mkdir(parents=True)
    with gzip.open(split / "val.json.gz", "wt") as f:
        json.dump({"episodes": []}, f)
    for name in ("Adrian", "Bolton"):
        with gzip.open(split / "content" / f"{name}.json.gz", "wt") as f:
            json.dump({"episodes": [entry, dict(entry, episode_id="1")]}, f)
    assert len(read_dataset(split / "val.json.gz")) == 4


def _write_raw(path, text: str | bytes, compress: bool = True):
    data = text.encode() if isinstance(text, str) else text
    path.write_bytes(gzip.compress(data) if compress else data)
    return path


def _entry(**change):
    e = {
        "episode_id": "0",
        "scene_id": "a.glb",
        "start_position": [1.0, 0.0, 1.0],
        "start_rotation": [0.0, 0.0, 0.0, 1.0],
        "info": {"geodesic_distance": 3.0},
        "goals": [{"position": [3.0, 0.0, 1.0], "radius": 0.2}],
    }
    for k, v in change.items():
        if v is None:
            del e[k]
        else:
            e[k] = v
    return e


def test_info_null_is_read_as_habitat_lab_reads_it(tmp_path):
    """No recorded geodesic (info null, or no geodesic_distance in it): NaN, measured by
    the env at reset; written back, it stays unrecorded."""
    null = {**_entry(), "info": None}
    p = _write_raw(tmp_path / "n.json.gz", json.dumps({"episodes": [
        null, _entry(episode_id="1", info={"difficulty": "easy"})]}))  # fmt: skip
    a, b = read_dataset(p)
    assert math.isnan(a.geodesic_distance) and math.isnan(b.geodesic_distance)
    assert b.info == {"difficulty": "easy"}
    back = read_dataset(write_dataset([a, b], tmp_path / "back.json.gz"))
    assert math.isnan(back[0].geodesic_distance) and back[1].info == {"difficulty": "easy"}


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        (_entry(scene_id=None), r"episode 1: missing field 'scene_id'"),
        (_entry(goals=None), r"episode 1: missing field 'goals'"),
        (_entry(start_rotation=None), r"episode 1: missing field 'start_rotation'"),
        (_entry(info=[3.0]), r"episode 1: 'info' must be an object or null"),
        (_entry(goals=[{"radius": 0.2}]), r"episode 1: missing field 'goals\[0\].position'"),
        (_entry(goals=[]), r"episode 1: 'goals' must be a non-empty list"),
        (_entry(start_position="1,0,1"), r"episode 1: 'start_position' must be a list of 3"),
        (_entry(start_position=[1.0, 0.0]), r"episode 1: 'start_position' must be a list of 3"),
        (_entry(start_position=[1.0, "0", 1.0]), r"'start_position' \[1\] must be a number"),
        (_entry(episode_id=[0]), r"episode 1: 'episode_id' must be a string"),
        (_entry(start_rotation=[0, 0, 0, 2]), r"episode 1: 'start_rotation'.*not a unit"),
        (_entry(goals=[{"position": [3, 0, 1], "radius": "big"}]), r"radius' must be a number"),
        (_entry(info={"geodesic_distance": -1.0}), r"geodesic_distance' must be >= 0"),
    ],
)
def test_read_rejects_bad_entries(tmp_path, entry, message):
    p = _write_raw(tmp_path / "bad.json.gz", json.dumps({"episodes": [_entry(), entry]}))
    with pytest.raises(DatasetError, match=message) as err:
        read_dataset(p)
    assert "bad.json.gz" in str(err.value)


def test_read_rejects_bad_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.json.gz"):
        read_dataset(tmp_path / "nope.json.gz")
    with pytest.raises(DatasetError, match=r"ds\.json.*\.json\.gz"):
        read_dataset(_write_raw(tmp_path / "ds.json", "{}", compress=False))
    plain = _write_raw(tmp_path / "plain.json.gz", json.dumps({"episodes": []}), compress=False)
    with pytest.raises(DatasetError, match=r"plain\.json\.gz: not a readable gzip"):
        read_dataset(plain)
    broken = _write_raw(tmp_path / "broken.json.gz", '{"episodes": [{"episode_id": "0",')
    with pytest.raises(DatasetError, match=r"broken\.json\.gz: bad JSON .*line 1"):
        read_dataset(broken)
    noeps = _write_raw(tmp_path / "noeps.json.gz", json.dumps({"data": []}))
    with pytest.raises(DatasetError, match=r"noeps\.json\.gz: missing field 'episodes'"):
        read_dataset(noeps)
    # Python's json reads NaN tokens: they must not slip through as positions
    nan = json.dumps({"episodes": [_entry(start_position=[float("nan"), 0.0, 1.0])]})
    assert "NaN" in nan
    with pytest.raises(DatasetError, match=r"episode 0: 'start_position' \[0\] must be finite"):
        read_dataset(_write_raw(tmp_path / "nan.json.gz", nan))


def test_write_rejects_bad_input(rooms, tmp_path):
    scene, grid = rooms
    eps = sample_episodes(scene, grid, 3, np.random.default_rng(0))
    with pytest.raises(DatasetError, match=r"out\.json: .*\.json\.gz"):
        write_dataset(eps, tmp_path / "out.json")
    with pytest.raises(DatasetError, match="does not exist"):
        write_dataset(eps, tmp_path / "missing" / "out.json.gz")
    dup = [eps[0], eps[1], Episode(**{**eps[2].__dict__, "episode_id": eps[0].episode_id})]
    with pytest.raises(DatasetError, match=r"episode id '0' is used by episodes 0 and 2"):
        write_dataset(dup, tmp_path / "dup.json.gz")
    bad = Episode(**{**eps[1].__dict__, "goal_position": (1.0, float("nan"), 2.0)})
    with pytest.raises(DatasetError, match=r"episode 1 .*goals\[0\].position.*finite"):
        write_dataset([eps[0], bad], tmp_path / "nan.json.gz")
    assert list(tmp_path.iterdir()) == []  # nothing written, no temp files


# -- scene ids --------------------------------------------------------------------------------


def test_scene_id_resolution(tmp_path):
    root = tmp_path / "scenes"
    (root / "gibson").mkdir(parents=True)
    a = save_scene(two_rooms("Adrian"), root / "gibson" / "Adrian.glb")
    b = root / "Bolton.obj"
    b.write_text("v 0 0 0\n")
    assert resolve_scene_id("gibson/Adrian.glb", root) == a  # relative path
    assert resolve_scene_id(str(a), root) == a  # absolute
    assert resolve_scene_id("data/scene_datasets/gibson/Adrian.glb", root) == a  # file name
    assert resolve_scene_id("Bolton.glb", root) == b  # stem, other extension
    assert resolve_scene_id("Bolton", root) == b
    dotted = root / "flat.v2.ply"
    dotted.write_text("ply\n")
    assert resolve_scene_id("scans/flat.v2.glb", root) == dotted
    assert resolve_scene_id("flat.v2", root) == dotted
    with pytest.raises(
        FileNotFoundError, match=r"'Castle\.glb' not found under scenes root .*scenes"
    ):
        resolve_scene_id("Castle.glb", root)
    (root / "Bolton.ply").write_text("ply\n")
    with pytest.raises(ValueError, match=r"'Bolton' matches 2 files"):
        resolve_scene_id("Bolton", root)
    with pytest.raises(FileNotFoundError, match="not a folder"):
        resolve_scene_id("Adrian.glb", tmp_path / "nowhere")


# -- default splits ---------------------------------------------------------------------------


def test_split_counts_are_exact():
    assert split_counts(1036, 14) == [74] * 14
    assert split_counts(994, 14) == [71] * 14
    c = split_counts(100, 14)
    assert sum(c) == 100 and max(c) - min(c) == 1 and c == sorted(c, reverse=True)


def test_ensure_split_builds_once_then_reuses(tmp_path, monkeypatch):
    kw = {"scene_count": 2, "episodes_per_scene": 5, "progress": False}
    # what a killed build leaves behind: a half-filled temporary folder, never trusted
    stale = tmp_path / "d1" / "splits" / ".val-w2-seed0-2x5.build-dead"  # world 2: the default
    (stale / "scenes").mkdir(parents=True)
    (stale / "manifest.json").write_text("{}")
    data = ensure_split("val", data_dir=tmp_path / "d1", **kw)
    assert not stale.exists()
    assert [p.name for p in data.scene_paths] == ["w2_val_0_000.glb", "w2_val_0_001.glb"]
    assert data.dataset_path is not None and data.dataset_path.name == "val.json.gz"
    w1 = ensure_split("val", data_dir=tmp_path / "d1", world=1, **kw)  # world 1 as it was
    assert w1.scenes_dir.parent.name == "val-seed0-2x5"
    assert [p.name for p in w1.scene_paths] == ["val_0_000.glb", "val_0_001.glb"]
    assert json.loads((w1.scenes_dir.parent / "manifest.json").read_text())["agent"][
        "max_step"] == 0.1  # fmt: skip
    eps = read_dataset(data.dataset_path)
    assert len(eps) == 10 and len({e.episode_id for e in eps}) == 10
    grids = {}
    for e in eps:  # every id resolves under the scenes dir and is valid on the saved scene
        path = resolve_scene_id(e.scene_id, data.scenes_dir)
        if path not in grids:
            grids[path] = build_navgrid(load_scene(path))
        validate_episode(e, grids[path])
    assert len(grids) == 2

    files = [*data.scene_paths, data.dataset_path, data.scenes_dir.parent / "manifest.json"]
    stamps = [p.stat().st_mtime_ns for p in files]
    again = ensure_split("val", data_dir=tmp_path / "d1", **kw)
    assert again == data
    assert [p.stat().st_mtime_ns for p in files] == stamps  # reused, not rebuilt

    # a damaged cache (a truncated dataset, as a killed copy might leave) is rebuilt
    data.dataset_path.write_bytes(data.dataset_path.read_bytes()[:50])
    ensure_split("val", data_dir=tmp_path / "d1", **kw)
    assert read_dataset(data.dataset_path) == eps
    # a missing scene too
    data.scene_paths[1].unlink()
    ensure_split("val", data_dir=tmp_path / "d1", **kw)
    assert data.scene_paths[1].is_file()
    assert not [p for p in (tmp_path / "d1" / "splits").iterdir() if p.name.startswith(".")]

    # the command line on the split's scenes reproduces the split's dataset exactly
    out = tmp_path / "cli.json.gz"
    assert main(["episodes", "generate", "--scenes", str(data.scenes_dir), "--per-scene", "5",
                 "--seed", "0", "--out", str(out), "--quiet"]) == 0  # fmt: skip
    assert out.read_bytes() == data.dataset_path.read_bytes()

    # the same split on another machine (another folder, via $HYBRIDNAV_DATA): same bytes
    monkeypatch.setenv("HYBRIDNAV_DATA", str(tmp_path / "d2"))
    other = ensure_split("val", **kw)
    assert other.dataset_path.is_relative_to(tmp_path / "d2")
    assert other.dataset_path.read_bytes() == data.dataset_path.read_bytes()
    # another seed gives other scenes and episodes
    seed1 = ensure_split("val", seed=1, **kw)
    assert read_dataset(seed1.dataset_path) != eps


def test_ensure_split_bad_input(tmp_path):
    with pytest.raises(ValueError, match="unknown split 'test'"):
        ensure_split("test", data_dir=tmp_path)
    with pytest.raises(ValueError, match="scene_count"):
        ensure_split("val", data_dir=tmp_path, scene_count=0)
    with pytest.raises(ValueError, match="episodes_per_scene"):
        ensure_split("val", data_dir=tmp_path, scene_count=1, episodes_per_scene=-2)
    assert not (tmp_path / "splits").exists()  # nothing built
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(ValueError, match=r"cannot create the data directory .*HYBRIDNAV_DATA"):
        ensure_split("val", data_dir=blocker, scene_count=1, episodes_per_scene=1)


def test_train_split_has_no_dataset(tmp_path):
    data = ensure_split("train", data_dir=tmp_path, scene_count=1, progress=False)
    assert data.dataset_path is None and len(data.scene_paths) == 1


# -- command line -----------------------------------------------------------------------------


def test_cli_episodes_generate(tmp_path, capsys):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    save_scene(two_rooms("r1"), scenes / "r1.glb")
    (scenes / "more").mkdir()
    save_scene(two_rooms("r2"), scenes / "more" / "r2.glb")
    out = tmp_path / "out" / "eps.json.gz"
    args = ["episodes", "generate", "--scenes", str(scenes), "--per-scene", "6", "--seed", "3"]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    summary = capsys.readouterr().out
    eps = read_dataset(out)
    assert len(eps) == 12 and len({e.episode_id for e in eps}) == 12
    assert sorted({e.scene_id for e in eps}) == ["more/r2.glb", "r1.glb"]
    geo = [e.geodesic_distance for e in eps]
    assert "wrote 12 episodes over 2 scenes" in summary
    assert f"mean {np.mean(geo):.2f} m, min {min(geo):.2f} m, max {max(geo):.2f} m" in summary
    # the same command again: the same file
    first = out.read_bytes()
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    assert out.read_bytes() == first
    # bad input: one clear line, no traceback
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "eps.json")]) == 2
    err = capsys.readouterr().err
    assert "eps.json" in err and ".json.gz" in err and "Traceback" not in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["episodes", "generate", "--scenes", str(empty), "--per-scene", "2",
                 "--out", str(out)]) == 2  # fmt: skip
    assert "holds no scene file" in capsys.readouterr().err
