"""`analyze --spl`: where an evaluation's SPL is lost, from replays of its records."""

from __future__ import annotations

import json
import math

import pytest
from PIL import Image

from hybridnav.cli import main
from hybridnav.eval import runner
from hybridnav.eval.runner import AgentEntry, evaluate, read_records
from hybridnav.geometry import yaw_to_quat
from hybridnav.scenes.loaders import save_scene
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import SceneMeta
from hybridnav.sim.env import EnvConfig
from hybridnav.sim.episodes import Episode, write_dataset

FORWARD, LEFT = "1", "2"
# In a 6 m x 3 m room, facing a goal 3 m ahead (+x): turn about, walk 1 m away, turn back,
# walk the 4 m to the goal and STOP (5 m walked for 3: SPL 0.6, all of the loss in the 1 m
# away); walk straight there; or turn on the spot until the time runs out.
SCRIPTS = {
    "detour": LEFT * 18 + FORWARD * 4 + LEFT * 18 + FORWARD * 16 + "0",
    "straight": FORWARD * 12 + "0",
    "spin": LEFT * 1000,
}


class Scripted:
    """A fixed action script per episode id: paths whose SPL loss is known by hand."""

    def reset(self, episode=None) -> None:
        self.script, self.k = SCRIPTS[episode.episode_id], 0

    def act(self, obs) -> int:
        self.k += 1
        return int(self.script[self.k - 1])

    def observe(self, executed_action: int) -> None:
        pass


@pytest.fixture
def scripted_run(tmp_path, monkeypatch):
    scene = box_room((6.0, 3.0)).build(SceneMeta("long"))
    save_scene(scene, tmp_path / "long.glb")
    grid = build_navgrid(scene)
    start, goal = (2.0, 0.0, 1.5), (5.0, 0.0, 1.5)
    eps = [Episode(name, "long.glb", start, tuple(yaw_to_quat(-math.pi / 2)), goal,
                   grid.geodesic_distance(start, goal), 1.0) for name in SCRIPTS]  # fmt: skip
    dataset = write_dataset(eps, tmp_path / "long.json.gz")
    monkeypatch.setitem(runner.AGENTS, "scripted",
                        AgentEntry(lambda env: Scripted(), ("pointgoal_with_gps_compass",)))
    ev = tmp_path / "ev"
    evaluate("scripted", EnvConfig(max_steps=80), dataset=dataset, scenes=tmp_path, out_dir=ev,
             progress=False, n_boot=50)  # fmt: skip
    return ev, {r["episode_id"]: r for r in read_records(ev / "episodes.jsonl")}


def test_spl_breakdown_puts_a_detour_away_from_the_goal(scripted_run, tmp_path, capsys):
    ev, recs = scripted_run
    assert recs["detour"]["success"] and recs["straight"]["success"]
    assert recs["detour"]["spl"] == pytest.approx(0.6, abs=0.02)
    assert not recs["spin"]["success"] and recs["spin"]["steps"] == 80
    assert main(["analyze", str(ev), "--spl", "--out", str(tmp_path / "an")]) == 0
    assert "steps away from the goal" in capsys.readouterr().out
    res = json.loads((tmp_path / "an" / "spl.json").read_text())
    with Image.open(tmp_path / "an" / "spl.png") as img:
        assert img.width >= 600
    lost = {k: v["value"] for k, v in res["lost"].items()}
    spl = sum(r["spl"] for r in recs.values()) / 3
    assert res["spl"]["value"] == pytest.approx(spl)
    assert sum(lost.values()) == pytest.approx(1.0 - spl, abs=1e-9)  # the parts add up
    assert lost["timeout"] == pytest.approx(1 / 3) and lost["stopped_short"] == 0.0
    # the detour's loss is its metre away from the goal (the rest is the FMM field's
    # few centimetres of slack), the straight walk loses next to nothing
    assert 3 * lost["away"] == pytest.approx(1.0 - recs["detour"]["spl"], abs=0.03)
    assert lost["sideways"] + lost["near_goal"] < 0.01
    solved = res["solved"]
    assert solved["episodes"] == 2
    assert solved["excess_m"]["away"] == pytest.approx(1.0, abs=0.05)  # 2 m over 2 episodes
    assert solved["path_m"] == pytest.approx((5.0 + 3.0) / 2, abs=0.01)
    t = res["timeouts"]  # spinning on the spot: the goal stayed 3 m away
    assert t["episodes"] == 1 and t["came_within_near"] == 0
    assert t["closest_m"]["median"] == pytest.approx(3.0, abs=0.1)
    # within --near metres of the goal every step is the approach, whatever its direction
    assert main(["analyze", str(ev), "--spl", "--near", "4", "--out", str(tmp_path / "n4")]) == 0
    res4 = json.loads((tmp_path / "n4" / "spl.json").read_text())["lost"]
    assert res4["away"]["value"] == 0.0
    assert res4["near_goal"]["value"] == pytest.approx(lost["away"] + lost["near_goal"], abs=0.01)


def test_spl_breakdown_refuses_records_its_replay_does_not_reproduce(scripted_run, tmp_path,
                                                                     capsys):  # fmt: skip
    ev, _ = scripted_run
    lines = (ev / "episodes.jsonl").read_text().splitlines()
    first = json.loads(lines[0])
    first["spl"] = 0.5 * first["spl"] + 0.1
    (ev / "episodes.jsonl").write_text("\n".join([json.dumps(first), *lines[1:]]) + "\n")
    assert main(["analyze", str(ev), "--spl", "--out", str(tmp_path / "an")]) == 2
    assert "evaluate again" in capsys.readouterr().err
    assert main(["analyze", str(ev), "--spl", "--near", "-1"]) == 2
    assert "near must be a positive number" in capsys.readouterr().err
    assert main(["analyze", str(ev), "--spl", "--collisions"]) == 2
