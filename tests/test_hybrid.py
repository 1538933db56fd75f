"""The hybrid agent: action mixing, both planners kept consistent, baselines, a tiny switch run."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from hybridnav.planners.base import run_episode
from hybridnav.planners.classical import ClassicalPlanner
from hybridnav.planners.hybrid import (
    CLASSICAL,
    NEURAL,
    FallbackSwitch,
    HybridAgent,
    OracleSwitch,
    RandomSwitch,
    preferred_planner,
)
from hybridnav.planners.neural import ActorCritic, NeuralPlanner, save_weights
from hybridnav.planners.neural.policy import GOAL_KEY, PolicyConfig
from hybridnav.rl.config import load_train_config
from hybridnav.rl.hybrid import HybridTrainer
from hybridnav.sim.agent import Action
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import read_dataset
from rl_scenes import TINY_POLICY, write_trivial_task

TINY = PolicyConfig(rgb=False, input_size=(16, 16), base_width=4, blocks=(1, 1, 1, 1),
                    compressed_size=64, visual_size=32, hidden_size=32, embed_size=8,
                    head_hidden=32)  # fmt: skip
SENSORS = ("depth", "pointgoal_with_gps_compass", "depth_metres", "odometry")


@pytest.fixture(scope="module")
def trivial(tmp_path_factory):
    return write_trivial_task(tmp_path_factory.mktemp("trivial_h"))


@pytest.fixture(scope="module")
def neural_weights(tmp_path_factory):
    torch.manual_seed(0)
    model = ActorCritic(TINY, (120, 160))
    path = tmp_path_factory.mktemp("w") / "neural.pt"
    return save_weights(model, path, camera={"width": 160, "height": 120, "hfov_deg": 56.0},
                        env={"max_depth": 10.0})  # fmt: skip


@pytest.fixture(scope="module")
def env(trivial):
    dataset, scenes = trivial
    e = PointNavEnv(EnvConfig(sensors=SENSORS), episodes=read_dataset(dataset), scenes_root=scenes)
    yield e
    e.close()


class _Recorder:
    """Wraps a HybridAgent to keep (a_c, a_n, d, executed) and the observations."""

    def __init__(self, agent):
        self.agent, self.rows, self.obs = agent, [], []

    def reset(self, episode=None):
        self.agent.reset(episode)
        self.rows, self.obs = [], []

    def act(self, obs):
        self.obs.append({k: np.array(v) for k, v in obs.items()})
        a = self.agent.act(obs)
        self.rows.append((*self.agent.last_proposals, a))
        return a

    def observe(self, a):
        self.agent.observe(a)


def _hybrid(env, weights, switch):
    return HybridAgent(ClassicalPlanner.for_env(env), NeuralPlanner.for_env(env, weights), switch)


@pytest.mark.parametrize("p", [0.0, 0.5, 1.0])
def test_executed_action_is_the_chosen_planners(env, neural_weights, p):
    rec = _Recorder(_hybrid(env, neural_weights, RandomSwitch(p, seed=1)))
    run_episode(env, rec, episode=env.episodes[0], seed=0)
    rows = np.array(rec.rows)
    assert len(rows) > 0
    for a_c, a_n, d, a in rows:
        assert a == (a_n if d == NEURAL else a_c)
    stats = rec.agent.episode_stats()
    assert stats["neural_share"] == pytest.approx(rows[:, 2].mean())
    if p in (0.0, 1.0):
        assert set(rows[:, 2]) == {int(p)}
    assert stats["switches"] == int(np.count_nonzero(np.diff(rows[:, 2])))


def test_fallback_switch_walks_the_classical_path_until_its_step_then_hands_over(
    env, neural_weights
):
    """The first K steps are the classical planner's own episode (same seed, same actions);
    from step K on every decision is π^n's."""
    ep, k = env.episodes[1], 3
    classical = _Recorder(_hybrid(env, neural_weights, RandomSwitch(0.0)))
    run_episode(env, classical, episode=ep, seed=4)
    rec = _Recorder(_hybrid(env, neural_weights, FallbackSwitch(k)))
    run_episode(env, rec, episode=ep, seed=4)
    assert len(classical.rows) > k and len(rec.rows) > k
    assert [r[3] for r in rec.rows[:k]] == [r[3] for r in classical.rows[:k]]
    decisions = [r[2] for r in rec.rows]
    assert decisions == [CLASSICAL] * k + [NEURAL] * (len(decisions) - k)
    assert rec.agent.episode_stats()["switches"] == 1
    rec.agent.reset(ep)  # a new episode starts with the classical planner again
    assert rec.agent.switch.decide({}, 1, 2) == CLASSICAL
    assert FallbackSwitch(0).decide({}, 1, 2) == NEURAL
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="fallback_after"):
            FallbackSwitch(bad)


def test_fallback_switch_beyond_a_distance_hands_over_only_far_from_the_goal(
    env, neural_weights
):
    """With `fallback_beyond`, after the clock π^n drives only while the goal sensor says the
    goal is farther than that; nearer (or before the clock) the classical planner does. Beyond the
    whole episode's distances it is the classical planner's own episode."""
    sw = FallbackSwitch(2, fallback_beyond=3.0)
    far, near = {GOAL_KEY: np.array([3.5, 0.2])}, {GOAL_KEY: np.array([2.5, -1.0])}
    decided = []
    for obs in (far, far, far, near, far, near):
        decided.append(sw.decide(obs, 1, 2))
        sw.observe(decided[-1])
    assert decided == [CLASSICAL, CLASSICAL, NEURAL, CLASSICAL, NEURAL, CLASSICAL]
    with pytest.raises(ValueError, match=GOAL_KEY):
        FallbackSwitch(0, fallback_beyond=1.0).decide({}, 1, 2)
    for bad in (-0.5, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match="beyond"):
            FallbackSwitch(1, fallback_beyond=bad)
    ep = env.episodes[1]
    classical = _Recorder(_hybrid(env, neural_weights, RandomSwitch(0.0)))
    run_episode(env, classical, episode=ep, seed=4)
    rec = _Recorder(_hybrid(env, neural_weights, FallbackSwitch(0, fallback_beyond=1e6)))
    run_episode(env, rec, episode=ep, seed=4)
    assert [r[3] for r in rec.rows] == [r[3] for r in classical.rows]
    assert {r[2] for r in rec.rows} == {CLASSICAL}


def test_both_planners_follow_the_executed_path(env, neural_weights):
    """π^n's state equals feeding it the executed actions; π^c's map equals running it alone
    along the same path."""
    rec = _Recorder(_hybrid(env, neural_weights, RandomSwitch(0.5, seed=3)))
    run_episode(env, rec, episode=env.episodes[1], seed=5)
    executed = [r[3] for r in rec.rows]
    assert len({r[2] for r in rec.rows}) == 2  # both planners were chosen at some step
    # π^n fed the executed actions directly
    alone = NeuralPlanner.for_env(env, neural_weights)
    alone.reset(env.episode)
    for o, a in zip(rec.obs, executed, strict=True):
        alone.act(o)
        alone.observe(a)
    assert torch.allclose(alone.hidden, rec.agent.neural.hidden, atol=1e-6)
    # π^c alone, on the same path (same seed -> same observations)
    classical = ClassicalPlanner.for_env(env)
    obs, _ = env.reset(seed=5, options={"episode": env.episodes[1]})
    classical.reset(env.episode)
    for a in executed:
        classical.act(obs)
        obs, *_ = env.step(a)
        classical.observe(a)
    mine, theirs = classical.egomap, rec.agent.classical.egomap
    assert np.array_equal(mine.obstacles, theirs.obstacles)
    assert np.array_equal(mine.explored, theirs.explored)
    assert mine.pose == theirs.pose


def test_oracle_switch_is_at_least_as_good_as_either_planner(env, neural_weights):
    def success(switch_or_none, which=None):
        wins = []
        for ep in env.episodes[:6]:
            if which == "classical":
                agent = ClassicalPlanner.for_env(env)
            elif which == "neural":
                agent = NeuralPlanner.for_env(env, neural_weights)
            else:
                agent = _hybrid(env, neural_weights, OracleSwitch(env))
            wins.append(run_episode(env, agent, episode=ep, seed=0)["success"])
        return np.mean(wins)

    oracle = success(None)
    assert oracle >= success(None, "classical") and oracle >= success(None, "neural")
    assert oracle >= 0.8


def test_oracle_switch_margin_leans_on_the_classical_planner(env, neural_weights):
    """With a margin, π^n's proposal is taken only where it is better by more than it: an
    infinite-like margin drives exactly as the classical planner alone."""
    assert preferred_planner(1.0, 0.5, 0.0) == NEURAL
    assert preferred_planner(1.0, 0.5, 0.6) == CLASSICAL
    assert preferred_planner(1.0, 0.5, 0.5, tie=CLASSICAL) == CLASSICAL
    assert preferred_planner(float("inf"), float("inf"), 0.1, tie=NEURAL) == NEURAL
    ep = env.episodes[0]
    alone = _Recorder(ClassicalPlanner.for_env(env))
    alone.agent.last_proposals = ()  # a plain planner: record its actions only
    run_episode(env, alone, episode=ep, seed=0)
    rec = _Recorder(_hybrid(env, neural_weights, OracleSwitch(env, margin=1e6)))
    run_episode(env, rec, episode=ep, seed=0)
    assert [r[-1] for r in rec.rows] == [r[-1] for r in alone.rows]
    assert all(d == CLASSICAL for _, _, d, _ in rec.rows)
    # the goal is straight ahead: a forward step beats a turn by about 0.01-0.02 m
    obs, _ = env.reset(seed=0, options={"episode": ep})
    turn, forward = int(Action.TURN_LEFT), int(Action.MOVE_FORWARD)
    picks = [OracleSwitch(env, margin=m).decide(obs, turn, forward) for m in (0.0, 0.005, 0.1)]
    assert picks == [NEURAL, NEURAL, CLASSICAL]
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="margin"):
            OracleSwitch(env, margin=bad)


def test_switch_warm_start_imitates_the_oracle_switch(trivial, neural_weights, env, tmp_path):
    """DAgger from the oracle switch: labels only where the proposals differ and the true
    geodesic field prefers one, exactly the oracle switch's choice; with beta ~ 1 it drives
    (the rollouts succeed) and the switch learns its labels; PPO follows."""
    from hybridnav.planners.hybrid import proposal_scores
    from hybridnav.planners.oracle import OracleController
    from hybridnav.rl.proposals import ClassicalProposals

    dataset, scenes = trivial
    cfg = load_train_config(
        None,
        [*TINY_POLICY, "env.sensors=[depth, pointgoal_with_gps_compass, depth_metres, odometry]",
         "ppo.rollout_steps=32", "imitation.steps=1024", "imitation.lr=0.003",
         "imitation.epochs=4"],
        seed=0, total_steps=1280, num_envs=4, workers=0, split=None, dataset=str(dataset),
        scenes=str(scenes), out_dir=str(tmp_path / "h"), checkpoint_every=100, torch_threads=1,
        neural_weights=str(neural_weights),
    )  # fmt: skip
    trainer = HybridTrainer(cfg, progress=False)
    # the labels, against scores computed here on the same env state
    wrapped = ClassicalProposals(env, scores=True)
    obs, info = wrapped.reset(seed=3)
    controller = OracleController(env.config.agent_config, success_radius=env.config.success_radius)
    assert np.array_equal(info["action_scores"], proposal_scores(controller, env))
    trainer._start_episodes(1)
    batch = {k: np.asarray(v)[None] for k, v in obs.items()}
    label = int(trainer._labels(torch.tensor([-1]), batch, [info], torch.Generator())[0])
    a_c, a_n = (int(a[0]) for a in trainer._pending)
    sc, sn = info["action_scores"][a_c], info["action_scores"][a_n]
    assert label == (NEURAL if sn < sc else CLASSICAL if sc < sn else -1)
    # the sticky labels' previous decision: the executed one, classical after an episode ends
    assert trainer._last_decision.tolist() == [CLASSICAL]
    executed = trainer._env_actions(torch.tensor([NEURAL]), batch, [info], torch.Generator())
    assert executed.tolist() == [a_n]
    trainer._after_step(executed, torch.tensor([False]))
    assert trainer._last_decision.tolist() == [NEURAL]
    trainer._env_actions(torch.tensor([NEURAL]), batch, [info], torch.Generator())
    trainer._after_step(executed, torch.tensor([True]))
    assert trainer._last_decision.tolist() == [CLASSICAL]
    trainer._start_episodes(4)
    trainer.train()
    metrics = [json.loads(x) for x in (tmp_path / "h" / "metrics.jsonl").open()]
    assert [m["phase"] for m in metrics] == ["imitation"] * 8 + ["ppo"] * 2
    assert metrics[0]["success"] >= 0.8  # the oracle switch drives at beta ~ 1
    assert metrics[7]["bc_loss"] < 0.7 * metrics[0]["bc_loss"], [m["bc_loss"] for m in metrics]
    # the weights keep the warm start's options, and a manifest names the teacher
    from hybridnav.manifest import export_weights

    m = json.loads(export_weights(tmp_path / "h" / "weights.pt", tmp_path / "s.pt").read_text())
    assert list(m["not_in_paper"]) == ["imitation.steps=1024"]
    assert "(oracle)" in m["not_in_paper"]["imitation.steps=1024"]
    with pytest.raises(ValueError, match="oracle switch"):
        HybridTrainer(load_train_config(
            None, [*TINY_POLICY, "imitation.steps=64", "imitation.teacher=classical",
                   "env.sensors=[depth, pointgoal_with_gps_compass, depth_metres, odometry]"],
            split=None, dataset=str(dataset), scenes=str(scenes), out_dir=str(tmp_path / "x"),
            workers=0, num_envs=2, torch_threads=1, neural_weights=str(neural_weights)))


def test_switch_label_margin_is_the_oracle_switch_with_that_margin(env, trivial, tmp_path):
    """`imitation.switch_margin`: π^n is the label only where it is better by more than the
    margin, the classical planner at every other step where the proposals differ; with
    `switch_sticky`, the previous decision unless the other is better by more. The oracle
    switch with that margin (sticky or not) makes the same decisions."""
    from hybridnav.planners.hybrid import proposal_scores
    from hybridnav.planners.oracle import OracleController
    from hybridnav.rl.hybrid import switch_labels
    from hybridnav.rl.trainer import NeuralTrainer

    obs, _ = env.reset(seed=0, options={"episode": env.episodes[0]})
    for a in [int(Action.MOVE_FORWARD)] * 3 + [int(Action.TURN_LEFT)] * 4:
        obs, *_ = env.step(a)  # off the straight line: turns and steps score differently
    controller = OracleController(env.config.agent_config, success_radius=env.config.success_radius)
    scores = torch.as_tensor(proposal_scores(controller, env))
    pairs = [(c, n) for c in range(4) for n in range(4)]
    a_c = torch.tensor([c for c, _ in pairs])
    a_n = torch.tensor([n for _, n in pairs])
    table = scores[None].repeat(len(pairs), 1)
    plain = switch_labels(a_c, a_n, table, 0.0)
    assert (plain[a_c == a_n] == -1).all()
    for m in (0.005, 0.1):
        labels = switch_labels(a_c, a_n, table, m)
        assert (labels[a_c == a_n] == -1).all()
        for (c, n), label in zip(pairs, labels.tolist(), strict=True):
            if c != n:
                assert label == OracleSwitch(env, margin=m).decide(obs, c, n)
        # the margin only ever moves labels from π^n to the classical planner
        assert ((labels == NEURAL) <= (plain == NEURAL)).all()
    assert (switch_labels(a_c, a_n, table, 0.1) == NEURAL).sum() < (plain == NEURAL).sum()
    # sticky: the margin protects the previous decision, whichever planner made it
    for m in (0.0, 0.1):
        for last in (CLASSICAL, NEURAL):
            labels = switch_labels(a_c, a_n, table, m, torch.full_like(a_c, last))
            assert (labels[a_c == a_n] == last).all()  # agreeing: the rule keeps its planner
            oracle = OracleSwitch(env, margin=m, sticky=True)
            oracle.observe(last)
            for (c, n), label in zip(pairs, labels.tolist(), strict=True):
                assert label == oracle.decide(obs, c, n)
            if m:  # big differences still switch; small ones keep the last decision
                assert (labels == 1 - last).any() and (labels == last).sum() > (
                    switch_labels(a_c, a_n, table, 0.0, torch.full_like(a_c, last)) == last).sum()
    assert OracleSwitch(env, sticky=True)._last == CLASSICAL  # the classical planner first
    dataset, scenes = trivial
    base = dict(split=None, dataset=str(dataset), scenes=str(scenes), out_dir=str(tmp_path),
                workers=0, num_envs=2, torch_threads=1)  # fmt: skip
    for bad in ("-0.1", "nan", "inf", "true"):
        with pytest.raises(ValueError, match="switch_margin"):
            load_train_config(None, [f"imitation.switch_margin={bad}"], **base)
    with pytest.raises(ValueError, match="switch_sticky"):
        load_train_config(None, ["imitation.switch_sticky=3"], **base)
    with pytest.raises(ValueError, match="switch_margin"):
        NeuralTrainer(load_train_config(None, [*TINY_POLICY, "imitation.switch_margin=0.05"],
                                        **base), progress=False)  # fmt: skip


def test_hybrid_trainer_refuses_bad_configs(trivial, tmp_path):
    dataset, scenes = trivial
    base = dict(split=None, dataset=str(dataset), scenes=str(scenes), out_dir=str(tmp_path),
                workers=0, num_envs=2, torch_threads=1)  # fmt: skip
    with pytest.raises(ValueError, match="neural_weights"):
        HybridTrainer(load_train_config(None, TINY_POLICY, **base))
    with pytest.raises(ValueError, match="depth_metres"):
        HybridTrainer(load_train_config(None, TINY_POLICY, neural_weights="x.pt", **base))
    assert CLASSICAL == 0 and NEURAL == 1


def test_egomap_star_is_the_true_free_space_ahead():
    from hybridnav.geometry import Pose2D
    from hybridnav.scenes.navmesh import build_navgrid
    from hybridnav.scenes.primitives import box_room
    from hybridnav.scenes.scene import SceneMeta
    from hybridnav.sim.privileged import egomap_star

    grid = build_navgrid(box_room((4.0, 3.0)).build(SceneMeta("r")))
    # at (1, 1.5) facing -z the wall z=0 is 1.5 m ahead: free up to 1.5 - 0.18 m
    col = egomap_star(grid, Pose2D((1.0, 0.0, 1.5), 0.0), size=40, cell=0.1)[:, 20, 0]
    assert col[-13:].sum() == 0 and col[:-14].min() == 1
    # turned left (facing -x) the wall x=0 is 1.0 m ahead
    col = egomap_star(grid, Pose2D((1.0, 0.0, 1.5), np.pi / 2), size=40, cell=0.1)[:, 20, 0]
    assert col[-8:].sum() == 0 and col[:-9].min() == 1


@pytest.mark.parametrize("inputs", [["policy.egomap=true"],
                                    ["policy.egomap=true", "policy.depth=false"]])
def test_switch_with_egomap_star_trains_and_evaluates(trivial, neural_weights, tmp_path, inputs,
                                                      env):  # fmt: skip
    from hybridnav.eval.agents import switch_input
    from hybridnav.planners.hybrid import load_hybrid
    from hybridnav.planners.neural import load_weights

    dataset, scenes = trivial
    cfg = load_train_config(
        None,
        [*TINY_POLICY, *inputs, "policy.input_size=[16,16]",
         "env.sensors=[depth, pointgoal_with_gps_compass, depth_metres, odometry]",
         "ppo.rollout_steps=16"],
        total_steps=64, num_envs=2, workers=0, split=None, dataset=str(dataset),
        scenes=str(scenes), out_dir=str(tmp_path / "h"), torch_threads=1,
        neural_weights=str(neural_weights),
    )  # fmt: skip
    trainer = HybridTrainer(cfg, progress=False)
    # π^n's first convolution seeds the depth channel of the switch's where both have it
    w_n = trainer.neural.visual.trunk[0].weight
    w_h = trainer.model.visual.trunk[0].weight
    if cfg.policy.depth:
        assert w_h.shape[1] == 2 and torch.equal(w_h[:, :1].detach(), w_n.detach())
    trainer.train()
    _, info = load_weights(tmp_path / "h" / "weights.pt")
    assert switch_input(info["policy"]) == ("depth+egomap*" if cfg.policy.depth else "egomap*")
    assert switch_input({"rgb": True, "depth": True}) == "rgb-d"
    assert switch_input({"rgb": True, "depth": True, "proposals": True,
                         "clock": True}) == "rgb-d+proposals+clock"  # fmt: skip
    agent = load_hybrid(env, neural_weights, "learned", tmp_path / "h" / "weights.pt")
    info = run_episode(env, agent, episode=env.episodes[2], seed=0)
    assert info["steps"] == len(agent.decisions) > 0


def test_a_switch_names_its_planner_and_flags_another(trivial, neural_weights, env, tmp_path):
    """The switch's weights record the π^n they were trained beside (and the manifest of a
    shipped one does); evaluating the switch beside another π^n warns, beside its own not."""
    import hashlib
    import warnings

    from hybridnav.manifest import export_weights
    from hybridnav.planners.hybrid import PairingWarning, load_hybrid
    from hybridnav.planners.neural import load_weights

    dataset, scenes = trivial
    cfg = load_train_config(
        None,
        [*TINY_POLICY, "policy.input_size=[16,16]", "ppo.rollout_steps=16",
         "env.sensors=[depth, pointgoal_with_gps_compass, depth_metres, odometry]"],
        total_steps=32, num_envs=2, workers=0, split=None, dataset=str(dataset),
        scenes=str(scenes), out_dir=str(tmp_path / "h"), torch_threads=1,
        neural_weights=str(neural_weights),
    )  # fmt: skip
    HybridTrainer(cfg, progress=False).train()
    switch = tmp_path / "h" / "weights.pt"
    sha = hashlib.sha256(Path(neural_weights).read_bytes()).hexdigest()
    _, info = load_weights(switch)
    assert info["meta"]["neural_sha256"] == sha
    # another π^n: the same network, saved again with other metadata (other bytes)
    model, n_info = load_weights(neural_weights)
    other = save_weights(model, tmp_path / "other.pt", camera=n_info["camera"],
                         env=n_info["env"], meta={"note": "retrained"})  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("error", PairingWarning)
        load_hybrid(env, neural_weights, "learned", switch)  # its own: silent
    with pytest.warns(PairingWarning, match="untested pair"):
        load_hybrid(env, other, "learned", switch)
    # a switch whose metadata lacks the record (shipped before it): the manifest beside it
    manifest = export_weights(switch, tmp_path / "ship" / "sw.pt")
    assert json.loads(manifest.read_text())["neural_sha256"] == sha
    obj = torch.load(tmp_path / "ship" / "sw.pt", weights_only=True)
    del obj["meta"]["neural_sha256"]
    torch.save(obj, tmp_path / "ship" / "sw.pt")
    with pytest.warns(PairingWarning):
        load_hybrid(env, other, "learned", tmp_path / "ship" / "sw.pt")
    manifest.unlink()  # no record anywhere: nothing to check against
    with warnings.catch_warnings():
        warnings.simplefilter("error", PairingWarning)
        load_hybrid(env, other, "learned", tmp_path / "ship" / "sw.pt")


def test_switch_that_reads_the_proposals(trivial, neural_weights, env, tmp_path):
    """policy.proposals: π^h's heads also read (a^c, a^n); the trainer and the agent give
    them, a switch given other proposals decides otherwise, and π^n cannot have it."""
    from hybridnav.eval.agents import switch_input
    from hybridnav.planners.hybrid import load_hybrid
    from hybridnav.planners.neural import load_weights

    dataset, scenes = trivial
    cfg = load_train_config(
        None,
        [*TINY_POLICY, "policy.proposals=true",
         "env.sensors=[depth, pointgoal_with_gps_compass, depth_metres, odometry]",
         "ppo.rollout_steps=16", "imitation.steps=32"],
        total_steps=64, num_envs=2, workers=0, split=None, dataset=str(dataset),
        scenes=str(scenes), out_dir=str(tmp_path / "h"), torch_threads=1,
        neural_weights=str(neural_weights),
    )  # fmt: skip
    trainer = HybridTrainer(cfg, progress=False)
    trainer.train()
    model, info = load_weights(tmp_path / "h" / "weights.pt")
    assert info["policy"]["proposals"] and switch_input(info["policy"]) == "depth+proposals"
    obs, _ = env.reset(seed=0)
    batch = {k: np.repeat(np.asarray(v)[None], 16, axis=0) for k, v in obs.items()}
    batch["proposals"] = np.array([[c, n] for c in range(4) for n in range(4)])
    image, goal = model.prepare(batch)
    logits, _, _ = model(image, goal, torch.zeros(1, 16, dtype=torch.long), torch.zeros(1, 16),
                         model.initial_hidden(16))  # fmt: skip
    assert logits[0].std(dim=0).min() > 0  # the same view, other proposals: other odds
    with pytest.raises(KeyError, match="proposals"):
        model.prepare({k: v for k, v in batch.items() if k != "proposals"})
    agent = load_hybrid(env, neural_weights, "learned", tmp_path / "h" / "weights.pt")
    run = run_episode(env, agent, episode=env.episodes[1], seed=0)
    assert run["steps"] == len(agent.decisions) > 0
    with pytest.raises(ValueError, match="switch"):
        from hybridnav.rl.trainer import NeuralTrainer

        NeuralTrainer(load_train_config(None, [*TINY_POLICY, "policy.proposals=true"],
                                        split=None, dataset=str(dataset), scenes=str(scenes),
                                        out_dir=str(tmp_path / "n"), workers=0, num_envs=2))


def test_a_switch_with_a_clock_learns_the_fallback_rule(trivial, neural_weights, tmp_path):
    """`policy.clock` + the fallback teacher: the trainer's clock is steps taken / max_steps
    (0 after each reset), the labels are FallbackSwitch's rule, and the trained switch,
    counting the steps itself at evaluation, follows the rule."""
    from hybridnav.planners.hybrid import load_hybrid

    dataset, scenes = trivial
    sensors = "env.sensors=[depth, pointgoal_with_gps_compass, depth_metres, odometry]"
    cfg = load_train_config(
        None,
        [*TINY_POLICY, sensors, "policy.clock=true", "env.max_steps=8", "ppo.rollout_steps=16",
         "imitation.steps=1536", "imitation.teacher=fallback", "imitation.fallback_after=4",
         "imitation.lr=0.01", "imitation.epochs=4", "imitation.beta_end=1.0"],
        seed=0, total_steps=1536, num_envs=4, workers=0, split=None, dataset=str(dataset),
        scenes=str(scenes), out_dir=str(tmp_path / "h"), checkpoint_every=100, torch_threads=1,
        neural_weights=str(neural_weights),
    )  # fmt: skip
    trainer = HybridTrainer(cfg, progress=False)
    trainer._start_episodes(2)
    for done in ([False, False], [False, True], [False, False], [False, False]):
        trainer._after_step(torch.zeros(2, dtype=torch.long), torch.tensor(done))
    assert trainer._clock.tolist() == [4, 2]
    assert trainer._labels(torch.tensor([-1, -1]), {}, [{}, {}], torch.Generator()).tolist() == [
        NEURAL, CLASSICAL]  # fmt: skip
    # beyond a distance: late but near the goal is the classical planner's step
    plain = trainer.config
    trainer.config = dataclasses.replace(plain, imitation=dataclasses.replace(
        plain.imitation, fallback_beyond=2.0))
    goal = {"pointgoal_with_gps_compass": np.array([[1.5, 0.0], [3.0, 0.0]], np.float32)}
    assert trainer._labels(torch.tensor([-1, -1]), goal, [{}, {}], torch.Generator()).tolist() \
        == [CLASSICAL, CLASSICAL]  # fmt: skip
    goal["pointgoal_with_gps_compass"][0, 0] = 2.5
    assert trainer._labels(torch.tensor([-1, -1]), goal, [{}, {}], torch.Generator()).tolist() \
        == [NEURAL, CLASSICAL]  # fmt: skip
    trainer.config = plain
    for bad in ("-1", ".inf", "true"):
        with pytest.raises(ValueError, match="fallback_beyond"):
            load_train_config(None, [f"imitation.fallback_beyond={bad}"], split=None,
                              dataset=str(dataset), scenes=str(scenes))  # fmt: skip
    clock = trainer._policy_obs({"x": 1}, [{}, {}], torch.Generator())["clock"]
    assert clock.flatten().tolist() == [0.5, 0.25]
    trainer._start_episodes(4)
    trainer.train()
    env = PointNavEnv(EnvConfig(sensors=SENSORS, max_steps=8), episodes=read_dataset(dataset),
                      scenes_root=scenes)  # fmt: skip
    agree = total = 0
    lengths = []
    try:
        hybrid = load_hybrid(env, neural_weights, "learned", tmp_path / "h" / "weights.pt",
                             deterministic_switch=True)  # fmt: skip
        for ep in env.episodes[:8]:
            run_episode(env, hybrid, episode=ep, seed=1)
            dec = hybrid.episode_stats()["decisions"]
            rule = "".join("1" if t >= 4 else "0" for t in range(len(dec)))
            agree += sum(a == b for a, b in zip(dec, rule, strict=True))
            total += len(dec)
            lengths.append(len(dec))
    finally:
        env.close()
    late = sum(max(0, n - 4) for n in lengths)  # steps the rule gives π^n
    assert total > 16 and late >= 0.3 * total and agree >= 0.9 * total, (agree, late, total)
    with pytest.raises(KeyError, match="clock"):
        ActorCritic(PolicyConfig(rgb=False, input_size=(16, 16), clock=True), (16, 16)).prepare(
            {"depth": np.zeros((1, 16, 16, 1), np.float32),
             "pointgoal_with_gps_compass": np.zeros((1, 2), np.float32)})  # fmt: skip
    with pytest.raises(ValueError, match="fallback"):
        from hybridnav.rl.trainer import NeuralTrainer

        NeuralTrainer(load_train_config(
            None, [*TINY_POLICY, "imitation.steps=64", "imitation.teacher=fallback"],
            split=None, dataset=str(dataset), scenes=str(scenes), out_dir=str(tmp_path / "x"),
            workers=0, num_envs=2, torch_threads=1))  # fmt: skip


def test_a_shifted_clock_starts_episodes_late_and_labels_by_the_shifted_clock(
    trivial, neural_weights, tmp_path
):
    """`imitation.clock_start_max`: while imitating, new episodes' clocks start at seeded
    random steps in [0, K] (the same for the same seed), the fallback labels follow that
    clock, the input stops at 1; it needs `policy.clock` and K below max_steps."""
    dataset, scenes = trivial
    sensors = "env.sensors=[depth, pointgoal_with_gps_compass, depth_metres, odometry]"

    def trainer(*extra: str) -> HybridTrainer:
        return HybridTrainer(load_train_config(
            None, [*TINY_POLICY, sensors, "env.max_steps=8", "imitation.steps=64",
                   "imitation.teacher=fallback", "imitation.fallback_after=4", *extra],
            seed=0, num_envs=2, workers=0, split=None, dataset=str(dataset),
            scenes=str(scenes), out_dir=str(tmp_path / "h"), torch_threads=1,
            neural_weights=str(neural_weights)), progress=False)  # fmt: skip

    t = trainer("policy.clock=true", "imitation.clock_start_max=6")
    t._start_episodes(64)
    assert t._clock.tolist() == [0] * 64  # no generator: outside imitation, from 0
    starts = []
    for _ in range(2):
        t._clock_draws = torch.Generator().manual_seed(3)
        t._start_episodes(64)
        starts.append(t._clock.tolist())
    assert starts[0] == starts[1] and set(starts[0]) == set(range(7)), starts
    t._clock_draws = torch.Generator().manual_seed(4)
    t._start_episodes(2)
    t._clock = torch.tensor([6, 1])
    t._after_step(torch.zeros(2, dtype=torch.long), torch.tensor([False, False]))
    t._after_step(torch.zeros(2, dtype=torch.long), torch.tensor([False, False]))
    assert t._clock.tolist() == [8, 3]
    assert t._labels(torch.tensor([-1, -1]), {}, [{}, {}], torch.Generator()).tolist() == [
        NEURAL, CLASSICAL]  # fmt: skip
    t._after_step(torch.zeros(2, dtype=torch.long), torch.tensor([False, False]))
    clock = t._policy_obs({"x": 1}, [{}, {}], torch.Generator())["clock"]
    assert clock.flatten().tolist() == [1.0, 0.5]  # 9 steps on a clock of 8 reads 1
    ends = []
    for _ in range(40):  # an ended episode's clock restarts at a draw in [0, 6]
        t._after_step(torch.zeros(2, dtype=torch.long), torch.tensor([True, False]))
        ends.append(int(t._clock[0]))
    assert set(ends) <= set(range(7)) and len(set(ends)) > 3, ends
    with pytest.raises(ValueError, match="policy.clock"):
        trainer("imitation.clock_start_max=6")
    with pytest.raises(ValueError, match="below env.max_steps"):
        trainer("policy.clock=true", "imitation.clock_start_max=8")


def test_a_planner_with_a_clock_counts_its_own_steps(neural_weights, env, tmp_path):
    """NeuralPlanner feeds a clock-reading network steps taken / max_steps: the same
    outputs as handing it that clock explicitly, and a clock that changes them."""
    torch.manual_seed(1)
    model = ActorCritic(dataclasses.replace(TINY, clock=True), (120, 160))
    assert model.config.goal_size == TINY.goal_size + 1
    own = NeuralPlanner(model, max_steps=10)
    told = NeuralPlanner(model, max_steps=10)
    obs, _ = env.reset(seed=0, options={"episode": env.episodes[0]})
    own.reset(env.episode)
    told.reset(env.episode)
    for t in range(4):
        own.act(obs)
        told.act({**obs, "clock": np.array([t / 10], np.float32)})
        assert np.allclose(own.last_probs, told.last_probs, atol=1e-6), t
        own.observe(1)
        told.observe(1)
    late = NeuralPlanner(model, max_steps=10)
    late.reset(env.episode)
    late.act({**obs, "clock": np.array([0.9], np.float32)})
    first = NeuralPlanner(model, max_steps=10)
    first.reset(env.episode)
    first.act(obs)
    assert not np.allclose(late.last_probs, first.last_probs)
    with pytest.raises(ValueError, match="max_steps"):
        NeuralPlanner(model, max_steps=0)
