"""Failure modes in the evaluation: which modes lay on an episode's path and at its
collisions (the runner's records), who fails where (the report) and what the switch picks
with a mode in view (the analysis) — on a real room whose sites are set by hand."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from hybridnav.analysis.in_view import NO_SITE_IN_VIEW, modes_in_view, switch_in_view
from hybridnav.cli import main
from hybridnav.eval import runner
from hybridnav.eval.report import (
    FAILURE_COLUMNS,
    build_report,
    load_runs,
    paired_differences,
    write_report,
)
from hybridnav.eval.runner import AgentEntry, evaluate, failure_keys, read_records
from hybridnav.geometry import Pose2D, yaw_to_quat
from hybridnav.scenes.failure_modes import MODES, FailureSite
from hybridnav.scenes.loaders import load_scene, save_scene
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import SceneMeta, SemanticClass
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import Episode, read_dataset, write_dataset
from test_view import write_tiny_weights  # noqa: E402

# A 6 x 3 m room cut by a cabinet from the south wall, leaving a 1 m gap at the north: any
# path from the west half to the east half passes within 1 m of it. A mirror sits in the
# south-west corner, away from every path below; a glass pane on the east wall.
CABINET = (2.7, 0.0, 3.3, 2.0)
SITES = [
    FailureSite("low_obstacle", "cabinet", CABINET, (0.0, 0.6)),
    FailureSite("mirror", "mirror", (0.0, 0.0, 0.05, 0.1), (0.5, 1.8)),
    FailureSite("glass", "pane", (5.95, 1.2, 6.0, 1.8), (0.0, 2.0)),
]
EAST, WEST = -math.pi / 2, math.pi / 2  # yaw facing +x / -x (forward is -z at yaw 0)
# (start x, z, yaw, goal x, z); the last starts by the cabinet, so that even an agent that
# stops at once passes it
EPISODES = [(0.8, 1.2, EAST, 5.4, 1.0), (0.8, 2.5, EAST, 5.4, 2.5),
            (1.0, 1.5, WEST, 5.0, 0.6), (4.5, 0.5, EAST, 1.2, 1.6),
            (2.2, 1.0, WEST, 0.8, 2.5)]  # fmt: skip


def write_site_task(root: Path) -> tuple[Path, Path]:
    """(dataset, scenes root): the room above saved as a .glb with its sites in the
    sidecar, as a procedural scene carries them, and the four episodes."""
    b = box_room((6.0, 3.0))
    b.add_box((CABINET[0], 0.0, CABINET[1]), (CABINET[2], 0.6, CABINET[3]), SemanticClass.CABINET)
    extra = {"failure_modes": [s.to_dict() for s in SITES]}
    scene = b.build(SceneMeta("sites", extra=extra))
    root.mkdir(parents=True, exist_ok=True)
    save_scene(scene, root / "sites.glb")
    grid = build_navgrid(scene)
    eps = []
    for i, (x, z, yaw, gx, gz) in enumerate(EPISODES):
        start, goal = (x, 0.0, z), (gx, 0.0, gz)
        d = grid.geodesic_distance(np.array(start), np.array(goal))
        assert math.isfinite(d)
        eps.append(Episode(f"s{i}", "sites.glb", start, tuple(yaw_to_quat(yaw)), goal, d, 0.2))
    return write_dataset(eps, root / "sites.json.gz"), root


class _Forward:
    """A planner that walks straight ahead: it bumps into whatever it faces, so the test
    knows where its collisions are."""

    def reset(self, episode=None):
        pass

    def act(self, obs):
        return 1  # MOVE_FORWARD, until the step limit

    def observe(self, executed_action):
        pass


@pytest.fixture(scope="module")
def task(tmp_path_factory):
    return write_site_task(tmp_path_factory.mktemp("sites"))


def _replay(task, rec, config):
    """The true top-down positions (start included) and collided flags of a recorded
    episode, stepped again in the env from its seed and actions."""
    dataset, scenes = task
    eps = read_dataset(dataset)
    env = PointNavEnv(config, episodes=eps, scenes_root=scenes)
    try:
        env.reset(seed=rec["seed"], options={"episode": eps[rec["index"]]})
        path, hits = [env.agent.pose.position], []
        for a in rec["actions"]:
            info = env.step(int(a))[4]
            path.append(env.agent.pose.position)
            if info["collided"]:
                hits.append(env.agent.pose.position)
    finally:
        env.close()
    return [(p[0], p[2]) for p in path], [(p[0], p[2]) for p in hits]


def _distance(rect, x, z):
    x0, z0, x1, z1 = rect
    return math.hypot(max(x0 - x, 0, x - x1), max(z0 - z, 0, z - z1))


def test_a_loaded_scene_keeps_its_sites(task):
    scene = load_scene(task[1] / "sites.glb")
    assert scene.meta.extra["failure_modes"] == [s.to_dict() for s in SITES]


def test_failure_keys_name_the_modes_near_the_path_and_at_each_collision():
    path = [(1.0, 1.0), (1.5, 1.0), (2.2, 1.0)]  # 0.5 m from the cabinet at its end
    keys = failure_keys(SITES, path, [(2.2, 1.0), (0.3, 2.9), (5.5, 1.5)])
    assert keys["failure_modes_near_path"] == ["low_obstacle"]  # the mirror is 1.2 m away
    assert keys["collision_modes"] == ["low_obstacle", None, "glass"]
    assert keys["failure_sites"] == 3
    # the start alone counts; the order is MODES', not the sites'
    assert failure_keys(SITES, [(0.3, 0.5)], [])["failure_modes_near_path"] == ["mirror"]
    far = failure_keys(list(reversed(SITES)), [(2.0, 0.5), (5.5, 1.0)], [])
    assert far["failure_modes_near_path"] == [m for m in MODES if m in ("glass", "low_obstacle")]
    assert failure_keys([], path, [(2.2, 1.0)]) == {
        "failure_modes_near_path": [], "collision_modes": [None], "failure_sites": 0}


def test_records_hold_the_modes_of_the_agents_true_path_and_collisions(task, tmp_path,
                                                                      monkeypatch):
    """Against a replay of each episode and a brute-force distance: the oracle walks
    around the cabinet (on a noisy body), the forward walker runs into it (and into the
    west wall, where no site is)."""
    monkeypatch.setitem(runner.AGENTS, "forward",
                        AgentEntry(lambda env: _Forward(), ("pointgoal_with_gps_compass",)))
    config = EnvConfig(actuation_noise="locobot", max_steps=30)
    dataset, scenes = task
    for agent in ("oracle", "forward"):
        out = tmp_path / agent
        evaluate(agent, config, dataset=dataset, scenes=scenes, out_dir=out, progress=False,
                 n_boot=10)  # fmt: skip
        recs = read_records(out / "episodes.jsonl")
        assert len(recs) == len(EPISODES)
        replay_config = EnvConfig(actuation_noise="locobot", max_steps=30,
                                  sensors=("pointgoal_with_gps_compass",))  # fmt: skip
        for rec in recs:
            path, hits = _replay(task, rec, replay_config)
            assert len(hits) == rec["collisions"]
            near = {s.mode for s in SITES if min(_distance(s.rect, x, z) for x, z in path) <= 1}
            assert rec["failure_modes_near_path"] == [m for m in MODES if m in near]
            expect = []
            for x, z in hits:
                d, site = min((_distance(s.rect, x, z), s.mode) for s in SITES)
                expect.append(site if d <= 1.0 else None)
            assert rec["collision_modes"] == expect
            assert rec["failure_sites"] == 3
        by_id = {r["episode_id"]: r for r in recs}
        if agent == "oracle":  # every path but the westward start's crosses the gap
            for e in ("s0", "s1", "s3", "s4"):
                assert "low_obstacle" in by_id[e]["failure_modes_near_path"]
            assert all("mirror" not in r["failure_modes_near_path"] for r in recs)
        else:
            assert by_id["s0"]["collisions"] > 5
            assert set(by_id["s0"]["collision_modes"]) == {"low_obstacle"}
            assert by_id["s2"]["collisions"] > 5 and set(by_id["s2"]["collision_modes"]) == {None}


# -- modes in view --------------------------------------------------------------------------


def _at(x, z, yaw):
    return Pose2D((x, 0.0, z), yaw)


def test_a_site_is_in_view_when_part_of_it_lies_in_the_field_of_view_within_range():
    hfov = math.radians(79)

    def seen(rect, pose):
        return bool(modes_in_view([FailureSite("glass", "x", rect)], pose, hfov))

    me = _at(0.0, 0.0, EAST)  # facing +x
    assert seen((2.0, -0.1, 2.2, 0.1), me)  # 2 m ahead
    assert not seen((3.2, -0.1, 3.4, 0.1), me)  # beyond 3 m
    assert not seen((-2.2, -0.1, -2.0, 0.1), me)  # behind
    edge = math.tan(math.radians(39.5))  # the edge of the view at x = 1: z = ±0.824
    assert seen((0.95, edge - 0.02, 1.0, edge + 0.3), me)
    assert not seen((0.95, edge + 0.03, 1.0, edge + 0.3), me)
    assert seen((-0.5, -0.5, 0.5, 0.5), me)  # standing on it (a glossy floor)
    # a long wall across the view, every corner of it outside: the edges count, not corners
    assert seen((1.5, -5.0, 1.6, 5.0), me)
    # the narrower locobot camera does not see what the wider one sees at 30°
    side = (1.0, math.tan(math.radians(30)) - 0.01, 1.02, math.tan(math.radians(30)) + 0.01)
    assert seen(side, me) and not bool(
        modes_in_view([FailureSite("glass", "x", side)], me, math.radians(56)))
    assert modes_in_view(SITES, _at(2.0, 1.0, EAST), hfov) == {"low_obstacle"}
    assert modes_in_view(SITES, _at(4.0, 1.5, EAST), hfov) == {"glass"}
    assert modes_in_view(SITES, _at(1.0, 0.5, WEST), hfov) == {"mirror"}
    assert modes_in_view(SITES, _at(1.0, 1.0, WEST), hfov) == set()  # 43° off: outside
    assert modes_in_view([], me, hfov) == set()


# -- report and analysis on real planners ----------------------------------------------------


@pytest.fixture(scope="module")
def agents(task, tmp_path_factory):
    """Classical, neural, hybrid and random switch (untrained tiny networks) on the four
    episodes of the room with sites."""
    root = tmp_path_factory.mktemp("site_runs")
    weights, switch = write_tiny_weights(root)
    options = {"classical": None, "neural": {"weights": str(weights)},
               "hybrid": {"weights": str(weights), "switch_weights": str(switch), "seed": 0},
               "random-switch": {"weights": str(weights), "seed": 0}}  # fmt: skip
    dirs = {}
    for agent, opts in options.items():
        dirs[agent] = root / "runs" / agent
        evaluate(agent, EnvConfig(max_steps=40), dataset=task[0], scenes=task[1],
                 out_dir=dirs[agent], progress=False, n_boot=50, agent_options=opts)  # fmt: skip
    return dirs


def _recs(d):
    return {r["episode_id"]: r for r in read_records(d / "episodes.jsonl")}


def test_who_fails_where_against_the_records(agents, tmp_path):
    runs = load_runs([agents[a] for a in agents])
    paths = write_report(runs, tmp_path / "rep")
    with paths["failure_modes"].open() as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == FAILURE_COLUMNS
        rows = list(reader)
    recs = {a: _recs(d) for a, d in agents.items()}
    seen = {m for rs in recs.values() for r in rs.values() for m in r["failure_modes_near_path"]}
    assert "low_obstacle" in seen
    assert {(r["agent"], r["mode"]) for r in rows} == {(a, m) for a in agents for m in seen}
    numbers = {(n["agent"], n["mode"]): n for n in build_report(runs)["failure_modes_numbers"]}
    for row in rows:
        own = recs[row["agent"]].values()
        near = [r for r in own if row["mode"] in r["failure_modes_near_path"]]
        far = [r for r in own if row["mode"] not in r["failure_modes_near_path"]]
        assert (int(row["episodes near"]), int(row["episodes not near"])) == (len(near),
                                                                              len(far))
        for side, rs in (("near", near), ("not near", far)):
            want = "—" if not rs else f"{100 * np.mean([r['success'] for r in rs]):.1f}"
            assert row[f"Success {side}"] == want
            want = "—" if not rs else f"{np.mean([r['collisions'] for r in rs]):.2f}"
            assert row[f"collisions/ep {side}"] == want
        assert int(row["collisions at mode"]) == sum(
            r["collision_modes"].count(row["mode"]) for r in own)
        # paired on the episodes where the mode was near either agent's path
        refs = {"classical": (), "neural": ("classical",)}.get(row["agent"],
                                                               ("classical", "neural"))
        for ref in ("classical", "neural"):
            if ref not in refs:
                assert row[f"Success vs {ref}"] == "" and row[f"n paired vs {ref}"] == ""
                continue
            union = {e for e in recs[ref] if row["mode"] in
                     recs[ref][e]["failure_modes_near_path"]
                     + recs[row["agent"]][e]["failure_modes_near_path"]}  # fmt: skip
            assert int(row[f"n paired vs {ref}"]) == len(union)
            want = paired_differences([r for r in runs if r.agent == row["agent"]],
                                      next(r for r in runs if r.agent == ref), episodes=union)
            got = numbers[(row["agent"], row["mode"])]["paired"][ref]
            if want is None:
                assert got is None and row[f"Success vs {ref}"] == "—"
                continue
            assert got == want
            d = want["success"]
            word = "above" if d["lo"] > 0 else "below" if d["hi"] < 0 else "level"
            assert row[f"Success vs {ref}"] == f"{word} ({100 * d['mean']:+.1f})"
            assert row[f"ΔSPL vs {ref}"].startswith(f"{100 * want['spl']['mean']:+.1f} [")
    md = paths["md"].read_text()
    assert "## Who fails where" in md and "| hybrid | low_obstacle |" in md
    # the verdicts keep their format: a row per learned switch, its words against the two
    # planners and the random switch
    with paths["verdicts"].open() as f:
        verdicts = list(csv.DictReader(f))
    assert [v["switch"] for v in verdicts] == ["hybrid"]
    assert list(verdicts[0]) == ["noise", "switch", "Success vs classical", "SPL vs classical",
                                 "Success vs neural", "SPL vs neural",
                                 "Success vs random-switch", "SPL vs random-switch"]
    assert all(c.split(" ")[0] in ("above", "below", "level")
               for k, c in verdicts[0].items() if " vs " in k)  # fmt: skip


def test_records_without_the_keys_are_not_known_not_free_of_modes(agents, tmp_path, capsys):
    """Runs of the previous version (their records lack the keys) give no failure rows and
    do not count as 'not near' in a pair; the CSV keeps its header."""
    old = tmp_path / "old-classical"
    shutil.copytree(agents["classical"], old)
    lines = [json.loads(x) for x in (old / "episodes.jsonl").read_text().splitlines()]
    for r in lines:
        for k in runner.FAILURE_KEYS:
            r.pop(k)
    (old / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    assert main(["report", str(old), "--out", str(tmp_path / "r0"), "--pictures", "0"]) == 0
    assert (tmp_path / "r0" / "failure_modes.csv").read_text().splitlines() == [
        ",".join(FAILURE_COLUMNS)]
    assert "no run records which failure modes" in (tmp_path / "r0" / "report.md").read_text()
    # beside a hybrid that knows its modes: its own rows, no pair with the old classical
    rep = build_report(load_runs([old, agents["hybrid"]]))
    rows = rep["failure_modes"]
    assert rows and {r["agent"] for r in rows} == {"hybrid"}
    # the old classical's episodes are not known: none paired (the neural run is absent)
    assert all(r["n paired vs classical"] == "0" and r["Success vs classical"] == "—"
               and r["n paired vs neural"] == "" for r in rows)  # fmt: skip
    capsys.readouterr()


def test_the_analysis_gives_the_switchs_choices_by_failure_mode_in_view(agents, task, tmp_path):
    res = switch_in_view(agents["hybrid"], n_boot=50)
    fm = res["failure_modes"]
    assert fm["episodes"] == len(EPISODES) and fm["range_m"] == 3.0
    assert fm["hfov_deg"] == pytest.approx(EnvConfig().camera_spec.hfov_deg)
    # against a tally of our own along a replay of the recorded actions
    recs = sorted(_recs(agents["hybrid"]).values(), key=lambda r: r["index"])
    eps = read_dataset(task[0])
    env = PointNavEnv(EnvConfig(max_steps=40, sensors=("pointgoal_with_gps_compass",)),
                      episodes=eps, scenes_root=task[1])  # fmt: skip
    tally: dict[str, list[int]] = {}
    try:
        for rec in recs:
            env.reset(seed=rec["seed"], options={"episode": eps[rec["index"]]})
            for a, d in zip(rec["actions"], rec["decisions"], strict=True):
                hfov = EnvConfig().camera_spec.hfov
                for m in modes_in_view(SITES, env.agent.pose, hfov) or {NO_SITE_IN_VIEW}:
                    t = tally.setdefault(m, [0, 0])
                    t[0] += 1
                    t[1] += int(d)
                env.step(int(a))
    finally:
        env.close()
    assert "low_obstacle" in tally and NO_SITE_IN_VIEW in tally
    assert set(fm["modes"]) == set(tally)
    for m, (steps, neural) in tally.items():
        v = fm["modes"][m]
        assert v["steps"] == steps and v["neural_rate"] == pytest.approx(neural / steps)
        assert v["lo"] <= v["neural_rate"] <= v["hi"]
        if m != NO_SITE_IN_VIEW:
            open_rate = tally[NO_SITE_IN_VIEW][1] / tally[NO_SITE_IN_VIEW][0]
            assert v["minus_open_floor"] == pytest.approx(neural / steps - open_rate)
            assert v["diff_lo"] <= v["minus_open_floor"] <= v["diff_hi"]
    assert main(["analyze", str(agents["hybrid"]), "--out", str(tmp_path / "a")]) == 0
    md = (tmp_path / "a" / "switch_in_view.md").read_text()
    assert "By failure mode in view" in md and "| low_obstacle |" in md
    saved = json.loads((tmp_path / "a" / "switch_in_view.json").read_text())
    assert saved["failure_modes"]["modes"]["low_obstacle"]["steps"] == tally["low_obstacle"][0]
