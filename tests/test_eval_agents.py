"""Learned agents in the evaluation runner, and shipping weights with a manifest."""

from __future__ import annotations

import json
import math

import pytest

from hybridnav.analysis.collisions import nearest_in_view
from hybridnav.cli import main
from hybridnav.eval.runner import evaluate, read_records
from hybridnav.geometry import Pose2D
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import SceneMeta, SemanticClass
from hybridnav.sim.env import EnvConfig
from hybridnav.sim.render import CameraSpec, Renderer
from rl_scenes import TINY_POLICY, write_trivial_task
from test_view import write_tiny_weights  # noqa: E402


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("agents")
    dataset, scenes = write_trivial_task(root / "task", n=4)
    args = ["train", "neural", "--config", "configs/neural_cpu.yaml", "--out", str(root / "run"),
            "--total-steps", "128", "--workers", "0", "--quiet",
            "--set", "split=null", "--set", f"dataset={dataset}", "--set", f"scenes={scenes}",
            "--set", "num_envs=2", "--set", "ppo.rollout_steps=32", "--set", "imitation.steps=0",
            "--set", "torch_threads=1", "--set", "update_threads=1",
            # the paper's inputs only (the preset adds a depth scan, odometry, a memory ring
            # and the STOP mask)
            "--set", "policy.depth_scan=0", "--set", "policy.odometry=false",
            "--set", "policy.memory_ring=0", "--set", "policy.stop_within=0",
            *[x for kv in TINY_POLICY for x in ("--set", kv)]]  # fmt: skip
    assert main(args) == 0
    return root, dataset, scenes, root / "run" / "weights.pt", args


def test_neural_and_switch_agents_evaluate_with_their_weights(trained, tmp_path):
    root, dataset, scenes, weights, _ = trained
    cfg = EnvConfig(sensors=("depth", "pointgoal_with_gps_compass"))
    res = evaluate("neural", cfg, dataset=dataset, scenes=scenes, out_dir=tmp_path / "n",
                   progress=False, n_boot=50, agent_options={"weights": str(weights)})  # fmt: skip
    assert res["n"] == 4
    conf = json.loads((tmp_path / "n" / "config.json").read_text())
    assert len(conf["agent_options"]["weights_sha256"]) == 64
    rs = evaluate("random-switch", EnvConfig(), dataset=dataset, scenes=scenes,
                  out_dir=tmp_path / "r", progress=False, n_boot=50,
                  agent_options={"weights": str(weights), "seed": 0})  # fmt: skip
    recs = read_records(tmp_path / "r" / "episodes.jsonl")
    assert all(0.0 < r["neural_share"] < 1.0 for r in recs)
    assert rs["metrics"]["neural_share"].mean == pytest.approx(
        sum(r["neural_share"] for r in recs) / 4)
    for r in recs:  # the decisions string is one digit per executed action
        assert len(r["decisions"]) == len(r["actions"]) == r["steps"]
    # the same folder with other weights is another evaluation: no silent mixing
    with pytest.raises(ValueError, match="another evaluation"):
        evaluate("neural", cfg, dataset=dataset, scenes=scenes, out_dir=tmp_path / "n",
                 progress=False, agent_options={"weights": str(weights.parent / "checkpoint.pt")})
    with pytest.raises(FileNotFoundError, match="not found"):
        evaluate("neural", cfg, dataset=dataset, scenes=scenes, out_dir=tmp_path / "m",
                 progress=False, agent_options={"weights": str(tmp_path / "missing.pt")})


def test_export_writes_a_manifest_from_the_weights_metadata(trained, tmp_path, capsys):
    root, dataset, scenes, weights, args = trained
    ev = tmp_path / "ev"
    assert main(["evaluate", "--agent", "neural", "--dataset", str(dataset), "--scenes",
                 str(scenes), "--weights", str(weights), "--out", str(ev), "--quiet"]) == 0
    out = tmp_path / "ship" / "neural_tiny.pt"
    assert main(["weights", "export", str(root / "run"), "--out", str(out), "--eval",
                 str(ev), "--eval", str(ev)]) == 0  # fmt: skip
    m = json.loads(out.with_suffix(".json").read_text())
    assert len(m["evaluations"]) == 2  # a repeated --eval adds, it does not replace
    assert m["env_steps"] == 128 and m["seed"] == 0 and m["processes"] == 1
    assert m["trained_by"] and "train neural" in m["trained_by"][0]
    assert "--total-steps 128" in m["trained_by"][0]
    summary = json.loads((ev / "summary.json").read_text())
    assert m["evaluations"][0]["metrics"]["success"] == summary["metrics"]["success"]
    assert m["evaluations"][0]["n"] == 4
    assert "--weights weights/neural_tiny.pt" in m["evaluations"][0]["command"]
    assert m["not_in_paper"] == {}  # the tiny run uses none of the non-paper options
    assert main(["weights", "export", str(tmp_path), "--out", str(tmp_path / "x.pt")]) == 2
    assert "not found" in capsys.readouterr().err


def test_manifest_command_reproduces_a_scaled_actuation_noise(tmp_path):
    """A run under Habitat Challenge 2020's ×0.5 LoCoBot noise, rendered with back faces
    culled: the manifest's command carries --actuation-multiplier 0.5 and --cull-back-faces,
    and running it gives the same env config and episodes."""
    import shlex

    from hybridnav.manifest import export_weights

    dataset, scenes = write_trivial_task(tmp_path / "task", n=2)
    weights, _ = write_tiny_weights(tmp_path)
    ev = tmp_path / "ev"
    assert main(["evaluate", "--agent", "neural", "--dataset", str(dataset), "--scenes",
                 str(scenes), "--weights", str(weights), "--actuation", "locobot",
                 "--actuation-multiplier", "0.5", "--cull-back-faces", "--out", str(ev),
                 "--quiet"]) == 0  # fmt: skip
    ship = tmp_path / "ship" / "neural_tiny.pt"
    m = json.loads(export_weights(weights, ship, [ev]).read_text())["evaluations"][0]
    assert m["actuation_noise_multiplier"] == 0.5 and m["cull_back_faces"] is True
    argv = shlex.split(m["command"])
    assert argv[:2] == ["hybridnav", "evaluate"]
    assert argv[argv.index("--actuation-multiplier") + 1] == "0.5"
    assert "--cull-back-faces" in argv
    argv = argv[1:]
    argv[argv.index("...")] = f"{dataset}"  # the manifest does not know the dataset's path
    argv[argv.index("weights/neural_tiny.pt")] = str(ship)
    again = tmp_path / "again"
    assert main([*argv, "--scenes", str(scenes), "--out", str(again), "--quiet"]) == 0
    env = [json.loads((d / "config.json").read_text())["env_config"] for d in (ev, again)]
    assert env[0] == env[1] and env[1]["actuation_noise_multiplier"] == 0.5
    assert env[1]["cull_back_faces"] is True
    walked = [[{k: v for k, v in r.items() if k != "time_s"}  # all but the wall time
               for r in read_records(d / "episodes.jsonl")] for d in (ev, again)]  # fmt: skip
    assert walked[0] == walked[1]


def test_switch_analysis_replays_the_decisions(trained, tmp_path, capsys):
    root, dataset, scenes, weights, _ = trained
    ev = tmp_path / "rs"
    evaluate("random-switch", EnvConfig(), dataset=dataset, scenes=scenes, out_dir=ev,
             progress=False, n_boot=50, agent_options={"weights": str(weights), "seed": 1})
    recs = read_records(ev / "episodes.jsonl")
    assert main(["analyze", str(ev), "--out", str(tmp_path / "an")]) == 0
    res = json.loads((tmp_path / "an" / "switch_in_view.json").read_text())
    labels = res["labels"]
    total = sum(len(r["decisions"]) for r in recs)
    neural = sum(r["decisions"].count("1") for r in recs)
    assert labels["all"]["steps"] == total
    assert labels["all"]["neural_rate"] == pytest.approx(neural / total)
    assert 0 < labels["class:wall"]["steps"] <= total
    assert all(v["steps"] <= total for v in labels.values())
    assert "class:glass_partition" not in labels  # the empty room has none
    assert (tmp_path / "an" / "switch_in_view.png").stat().st_size > 0
    capsys.readouterr()
    ev2 = tmp_path / "cl"
    evaluate("classical", EnvConfig(), dataset=dataset, scenes=scenes, out_dir=ev2,
             progress=False, n_boot=50)
    assert main(["analyze", str(ev2)]) == 2
    assert "no per-step decisions" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_runs_table2_in_a_setting_with_the_random_switch_over_seeds(trained, tmp_path):
    """`demo --actuation locobot --random-seeds 2`: the random switch once per seed (each
    its own run), every run under the actuation noise asked for, the report's row the mean
    ± std over the seeds."""
    from hybridnav.demo import run_demo

    root, dataset, scenes, weights, _ = trained
    res = run_demo(tmp_path / "demo", episodes=2, workers=1, neural_weights=str(weights),
                   agents=("classical", "random-switch"), split=None, dataset=dataset,
                   scenes=scenes, pictures=0, progress=False, seed=3, actuation="locobot",
                   random_seeds=2)  # fmt: skip
    runs = tmp_path / "demo" / "runs"
    assert sorted(p.name for p in runs.iterdir()) == [
        "classical", "random-switch-s3", "random-switch-s4"]
    for name, seed in (("random-switch-s3", 3), ("random-switch-s4", 4), ("classical", 3)):
        conf = json.loads((runs / name / "config.json").read_text())
        assert conf["seed"] == seed
        assert conf["env_config"]["actuation_noise"] == "locobot"
    rows = {r["agent"]: r for r in res["report"]["table2"]}
    assert set(rows) == {"classical", "random-switch (2 seeds)"}
    s3, s4 = (read_records(runs / n / "episodes.jsonl") for n in ("random-switch-s3",
                                                                    "random-switch-s4"))
    assert [r["decisions"] for r in s3] != [r["decisions"] for r in s4]  # the seeds differ
    assert "±" in rows["random-switch (2 seeds)"]["Success"]


@pytest.mark.slow
def test_demo_pipeline_runs_every_agent_and_draws_trajectories(trained, tmp_path):
    from hybridnav.demo import DEMO_AGENTS, run_demo
    from hybridnav.rl.config import load_train_config
    from hybridnav.rl.hybrid import HybridTrainer

    root, dataset, scenes, weights, _ = trained
    cfg = load_train_config(
        None, [*TINY_POLICY, "env.sensors=[depth, pointgoal_with_gps_compass, depth_metres, "
               "odometry]", "ppo.rollout_steps=16"],
        total_steps=32, num_envs=2, workers=0, split=None, dataset=str(dataset),
        scenes=str(scenes), out_dir=str(tmp_path / "sw"), torch_threads=1,
        neural_weights=str(weights),
    )  # fmt: skip
    HybridTrainer(cfg, progress=False).train()
    res = run_demo(tmp_path / "demo", episodes=2, noise="redwood+", workers=1,
                   neural_weights=str(weights), switch_weights=str(tmp_path / "sw" / "weights.pt"),
                   split=None, dataset=dataset, scenes=scenes, pictures=1,
                   progress=False)  # fmt: skip
    agents = [r["agent"] for r in res["report"]["table2"]]
    assert agents == ["classical", "neural", "random-switch", "hybrid", "oracle-switch"]
    assert set(DEMO_AGENTS) == set(agents)
    md = (tmp_path / "demo" / "report.md").read_text()
    assert "Table II" in md and "trajectories_000.png" in md
    # where each agent's SPL went: a row per agent whose parts add up to 1 - SPL
    budget = md.split("## Where the SPL goes")[1].split("\n## ")[0]
    rows = [r.split("|")[1:-1] for r in budget.splitlines() if r.startswith("| ")][1:]
    assert [r[0].strip() for r in rows] == list(DEMO_AGENTS)
    for r in rows:
        spl, lost = float(r[2]), [float(x) for x in r[3:]]
        assert len(lost) == 5 and abs(100 * spl + sum(lost) - 100) < 0.6
    assert (tmp_path / "demo" / "trajectories_000.png").stat().st_size > 1000
    # the hybrid with its switch's most likely decisions, and the sticky oracle switch
    from hybridnav.planners.hybrid import load_hybrid
    from hybridnav.sim.env import PointNavEnv

    base = ["evaluate", "--dataset", str(dataset), "--scenes", str(scenes), "--episodes", "1",
            "--weights", str(weights), "--camera", "locobot"]  # fmt: skip
    sw = str(tmp_path / "sw" / "weights.pt")
    for agent, extra in (("hybrid", ["--switch-weights", sw, "--deterministic"]),
                         ("oracle-switch", ["--oracle-margin", "0.05", "--oracle-sticky"])):
        out = tmp_path / agent
        assert main([*base, "--agent", agent, *extra, "--out", str(out)]) == 0
        options = json.loads((out / "config.json").read_text())["agent_options"]
        assert options.get("deterministic", options.get("oracle_sticky")) is True, options
    # the fallback switch: the classical planner for 3 steps, then π^n
    out = tmp_path / "fallback"
    assert main([*base, "--agent", "fallback-switch", "--fallback-after", "3",
                 "--out", str(out)]) == 0  # fmt: skip
    assert json.loads((out / "config.json").read_text())["agent_options"]["fallback_after"] == 3
    rec = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert rec["decisions"].startswith("000") and set(rec["decisions"][3:]) <= {"1"}
    for agent, flag in (("classical", "--deterministic"), ("classical", "--oracle-sticky"),
                        ("random-switch", "--deterministic")):
        assert main([*base, "--agent", agent, flag, "--out", str(tmp_path / "x")]) == 2
    # π^n sampled at a temperature: recorded (and so labelled in reports); wrong uses refused
    out = tmp_path / "neural-t05"
    assert main([*base, "--agent", "neural", "--temperature", "0.5", "--out", str(out)]) == 0
    assert json.loads((out / "config.json").read_text())["agent_options"]["temperature"] == 0.5
    for agent, extra in (("hybrid", ["--switch-weights", sw, "--temperature", "0.5"]),
                         ("neural", ["--temperature", "0"]),
                         ("neural", ["--temperature", "0.5", "--deterministic"])):
        assert main([*base, "--agent", agent, *extra, "--out", str(tmp_path / "x")]) == 2
    for agent, value in (("hybrid", "3"), ("fallback-switch", "-1")):
        assert main([*base, "--agent", agent, "--fallback-after", value,
                     "--out", str(tmp_path / "x")]) == 2  # fmt: skip
    # beyond a distance: π^n only while the goal is farther than D (here: never)
    out = tmp_path / "fallback-beyond"
    assert main([*base, "--agent", "fallback-switch", "--fallback-after", "0",
                 "--fallback-beyond", "1e6", "--out", str(out)]) == 0  # fmt: skip
    assert json.loads((out / "config.json").read_text())["agent_options"]["fallback_beyond"] == 1e6
    assert set(json.loads((out / "episodes.jsonl").read_text().splitlines()[0])["decisions"]) \
        == {"0"}  # fmt: skip
    for agent, value in (("classical", "2"), ("fallback-switch", "-1"),
                         ("fallback-switch", "nan")):
        assert main([*base, "--agent", agent, "--fallback-beyond", value,
                     "--out", str(tmp_path / "x")]) == 2  # fmt: skip
    from hybridnav.sim.episodes import read_dataset

    env = PointNavEnv(EnvConfig(sensors=("depth", "pointgoal_with_gps_compass", "depth_metres",
                                         "odometry")),
                      episodes=read_dataset(dataset), scenes_root=scenes)  # fmt: skip
    hybrid = load_hybrid(env, weights, "learned", sw, deterministic_switch=True)
    assert hybrid.switch.planner.deterministic
    assert not load_hybrid(env, weights, "learned", sw).switch.planner.deterministic
    env.close()


def test_collision_analysis_replays_the_bumps(trained, tmp_path, capsys):
    """`analyze --collisions` replays a noisy hybrid run: its tallies add up to the recorded
    steps and collisions, split by the planner that chose each step, and records that the
    replay does not reproduce are refused."""
    root, dataset, scenes, weights, _ = trained
    ev = tmp_path / "rs"
    evaluate("random-switch", EnvConfig(actuation_noise="locobot"), dataset=dataset,
             scenes=scenes, out_dir=ev, progress=False, n_boot=50,
             agent_options={"weights": str(weights), "seed": 2})  # fmt: skip
    recs = read_records(ev / "episodes.jsonl")
    assert main(["analyze", str(ev), "--collisions", "--out", str(tmp_path / "an")]) == 0
    assert "forward right after a collision" in capsys.readouterr().out
    res = json.loads((tmp_path / "an" / "collisions.json").read_text())["planners"]
    steps = sum(len(r["actions"]) for r in recs)
    forward = sum(r["actions"].count("1") for r in recs)
    assert res["all"]["steps"] == steps == res["classical"]["steps"] + res["neural"]["steps"]
    assert res["all"]["forward_share"]["n"] == steps
    assert res["all"]["forward_collides"]["n"] == forward
    assert res["all"]["collisions"] == sum(r["collisions"] for r in recs) > 0
    assert res["all"]["collisions"] == res["classical"]["collisions"] + res["neural"]["collisions"]
    assert res["all"]["forward_collides"]["rate"] * forward <= res["all"]["collisions"]
    neural = sum(r["decisions"].count("1") for r in recs)
    assert res["neural"]["steps"] == neural
    after = res["all"]["actions_after_collision"]
    assert sum(after.values()) == res["all"]["forward_after_collision"]["n"]
    # every collision's frame was rendered again and judged in view or not
    assert res["all"]["collisions_out_of_view"]["n"] == res["all"]["collisions"]
    q = res["all"]["nearest_in_view_at_collision_m"]
    assert 0 < q["q1"] <= q["median"] <= q["q3"]
    # where its SPL went, split by the planner that chose each step
    assert main(["analyze", str(ev), "--spl", "--out", str(tmp_path / "spl")]) == 0
    spl = json.loads((tmp_path / "spl" / "spl.json").read_text())
    assert set(spl["lost_by_planner"]) == {"classical", "neural"}
    for part in ("away", "sideways", "near_goal"):
        mine = [spl["lost_by_planner"][p][part]["value"] for p in ("classical", "neural")]
        assert sum(mine) == pytest.approx(spl["lost"][part]["value"], abs=1e-12)
    assert sum(v["value"] for v in spl["lost"].values()) == pytest.approx(
        1.0 - sum(r["spl"] for r in recs) / len(recs), abs=1e-9)
    # a record the replay cannot reproduce is an error, not a quietly different tally
    lines = (ev / "episodes.jsonl").read_text().splitlines()
    first = json.loads(lines[0])
    first["collisions"] += 1
    (ev / "episodes.jsonl").write_text("\n".join([json.dumps(first), *lines[1:]]) + "\n")
    assert main(["analyze", str(ev), "--collisions", "--out", str(tmp_path / "an2")]) == 2
    assert "evaluate again" in capsys.readouterr().err


@pytest.mark.parametrize("height", [0.3, 1.5])
def test_a_low_obstacle_close_ahead_is_out_of_the_frame(height):
    """What `analyze --collisions` calls out of view: a box 0.45 m ahead of the robot is in
    the frame when tall; when 0.3 m high it is not in the LoCoBot preset's frame at all (the
    nearest thing seen is the floor, from `floor_visible_from` on), and only its far edge is
    in the wider sim-eval frame."""
    b = box_room((4.0, 3.0))
    b.add_box((1.45, 0.0, 1.2), (1.8, height, 1.8), SemanticClass.TABLE)
    scene = b.build(SceneMeta("low_box"))
    pose = Pose2D((1.0, 0.0, 1.5), -math.pi / 2)  # facing +x, the box straight ahead
    seen = {}
    for preset in ("locobot", "sim-eval"):
        cam = CameraSpec.preset(preset)
        with Renderer(cam) as r:
            seen[preset] = nearest_in_view(r, scene, pose), cam.floor_visible_from
    if height > 0.88:  # its face, at the optical axis
        assert seen["locobot"][0] == pytest.approx(0.45, abs=0.02)
        assert seen["sim-eval"][0] == pytest.approx(0.45, abs=0.02)
    else:
        assert seen["locobot"][0] == pytest.approx(seen["locobot"][1], abs=0.05)
        assert seen["locobot"][1] > 2.1
        # sim-eval: the box's top shows from (0.88 - 0.3) / tan(39.5°) = 0.70 m on
        assert 0.66 < seen["sim-eval"][0] < 0.8 < seen["sim-eval"][1]


def test_manifest_discloses_the_options_that_are_not_the_papers(tmp_path):
    """A shipped π^n with the memory ring, the STOP mask and a DAgger warm start says so in
    its manifest, so its numbers are not read as the paper's method."""
    import torch

    from hybridnav.manifest import export_weights
    from hybridnav.planners.neural import ActorCritic, PolicyConfig, save_weights

    cfg = PolicyConfig(rgb=False, input_size=(16, 16), base_width=4, blocks=(1, 1, 1, 1),
                       compressed_size=64, visual_size=32, hidden_size=32, embed_size=8,
                       memory_ring=8, stop_within=0.2)  # fmt: skip
    torch.manual_seed(0)
    w = save_weights(ActorCritic(cfg, (120, 160)), tmp_path / "w.pt",
                     camera={"width": 160, "height": 120, "hfov_deg": 56.0},
                     env={"max_depth": 10.0}, meta={"imitation_steps": 4096})  # fmt: skip
    m = json.loads(export_weights(w, tmp_path / "ship" / "n.pt").read_text())
    assert sorted(m["not_in_paper"]) == ["imitation.steps=4096", "policy.memory_ring=8",
                                         "policy.stop_within=0.2"]  # fmt: skip
    assert "STOP is masked" in m["not_in_paper"]["policy.stop_within=0.2"]
    assert m["policy"]["stop_within"] == 0.2
    # a switch whose warm start used the sticky, held-back labels says so too
    sw = PolicyConfig(rgb=False, input_size=(16, 16), base_width=4, blocks=(1, 1, 1, 1),
                      compressed_size=64, visual_size=32, hidden_size=32, embed_size=8,
                      proposals=True)  # fmt: skip
    imitation = {"teacher": "oracle", "hide_prev_action": False, "switch_margin": 0.05,
                 "switch_sticky": True}  # fmt: skip
    w = save_weights(ActorCritic(sw, (120, 160), num_actions=2), tmp_path / "s.pt",
                     camera={"width": 160, "height": 120, "hfov_deg": 56.0},
                     env={"max_depth": 10.0},
                     meta={"imitation_steps": 512, "imitation": imitation})  # fmt: skip
    m = json.loads(export_weights(w, tmp_path / "ship" / "s.pt").read_text())
    assert sorted(m["not_in_paper"]) == ["imitation.steps=512", "imitation.switch_margin=0.05",
                                         "imitation.switch_sticky=true",
                                         "policy.proposals=true"]  # fmt: skip
    assert "hysteresis" in m["not_in_paper"]["imitation.switch_sticky=true"]
    # with the fallback teacher the margin and hysteresis shape nothing: not listed
    imitation = {**imitation, "teacher": "fallback", "fallback_after": 250,
                 "clock_start_max": 400}  # fmt: skip
    w = save_weights(ActorCritic(sw, (120, 160), num_actions=2), tmp_path / "f.pt",
                     camera={"width": 160, "height": 120, "hfov_deg": 56.0},
                     env={"max_depth": 10.0},
                     meta={"imitation_steps": 512, "imitation": imitation})  # fmt: skip
    m = json.loads(export_weights(w, tmp_path / "ship" / "f.pt").read_text())
    assert sorted(m["not_in_paper"]) == ["imitation.clock_start_max=400",
                                         "imitation.fallback_after=250", "imitation.steps=512",
                                         "policy.proposals=true"]  # fmt: skip
    imitation = {**imitation, "fallback_beyond": 5.0}  # and beyond a distance: listed
    w = save_weights(ActorCritic(sw, (120, 160), num_actions=2), tmp_path / "g.pt",
                     camera={"width": 160, "height": 120, "hfov_deg": 56.0},
                     env={"max_depth": 10.0},
                     meta={"imitation_steps": 512, "imitation": imitation})  # fmt: skip
    m = json.loads(export_weights(w, tmp_path / "ship" / "g.pt").read_text())
    assert "imitation.fallback_beyond=5.0" in m["not_in_paper"]
