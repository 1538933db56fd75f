"""The switch learns *where* to trust each planner: a tiny HybridTrainer run on a scene of two
parts, each built so that a different low-level planner is clearly better there.

The neural planner is a real tiny ActorCritic with hand-set weights: its actor head's last
layer is zero with a +20 bias on MOVE_FORWARD, so it always walks straight on
(`region_scenes.write_forward_weights`, saved with `save_weights`). The classical planner is
the real one with its default config. The scene (`region_scenes.write_region_task`):

* part A: the goal 2 m straight ahead, beyond a beam at 0.90-0.97 m that the 0.88 m agent
  walks under but the classical map counts as a wall (its obstacle band reaches 10 cm above
  the camera): π^c turns on the spot, straight on reaches the goal;
* part B: the goal about 1 m behind the agent: straight on leads away, π^c turns round.

Both parts' episodes are in one training run; the switch can tell them apart by the goal
vector and the depth image. Everything is real: env, rendering, networks, PPO.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from hybridnav.planners.base import run_episode
from hybridnav.planners.classical import ClassicalPlanner
from hybridnav.planners.hybrid import HybridAgent, LearnedSwitch
from hybridnav.planners.neural import ActorCritic, NeuralPlanner, load_weights
from hybridnav.rl.config import load_train_config
from hybridnav.rl.hybrid import HybridTrainer
from hybridnav.sim.agent import Action
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import read_dataset
from region_scenes import write_forward_weights, write_region_task
from rl_scenes import TINY_POLICY

SENSORS = ["depth", "pointgoal_with_gps_compass", "depth_metres", "odometry"]
MAX_STEPS = 30  # part A takes 9 steps, part B about 22 (18 turns to face the goal)


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """One PyTorch thread (as the trainer's torch_threads=1): on a busy 2-core machine a
    second one makes the tiny network's steps ~100x slower."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def task(tmp_path_factory):
    root = tmp_path_factory.mktemp("regions")
    dataset, scenes = write_region_task(root)
    policy = load_train_config(None, TINY_POLICY).policy
    return dataset, scenes, write_forward_weights(root / "forward.pt", policy)


@pytest.fixture(scope="module")
def env(task):
    dataset, scenes, _ = task
    e = PointNavEnv(EnvConfig(sensors=tuple(SENSORS), max_steps=MAX_STEPS),
                    episodes=read_dataset(dataset), scenes_root=scenes)  # fmt: skip
    yield e
    e.close()


def _by_part(env: PointNavEnv, make_agent, seed: int = 0) -> dict[str, dict[str, float]]:
    """Per part ("A", "B"): success rate, and the neural planner's share of all steps (for a
    hybrid agent), over the part's episodes."""
    out: dict[str, dict[str, list]] = {}
    for ep in env.episodes:
        agent = make_agent()
        info = run_episode(env, agent, episode=ep, seed=seed)
        r = out.setdefault(ep.episode_id[0], {"success": [], "decisions": [], "dist": []})
        r["success"].append(float(info["success"]))
        r["dist"].append(float(info["distance_to_goal"]))
        r["decisions"] += list(getattr(agent, "decisions", []))
    return {p: {"success": float(np.mean(r["success"])), "max_dist": float(np.max(r["dist"])),
                "neural_share": float(np.mean(r["decisions"])) if r["decisions"] else np.nan}
            for p, r in out.items()}  # fmt: skip


def _hybrid(
    env: PointNavEnv, weights: Path, model: ActorCritic, deterministic: bool
) -> Callable[[], HybridAgent]:
    return lambda: HybridAgent(
        ClassicalPlanner.for_env(env),
        NeuralPlanner.for_env(env, weights),
        LearnedSwitch(model, deterministic=deterministic, seed=1),
    )


def test_each_planner_fails_in_one_part(env, task):
    """The scene's premise: π^c never reaches A's goal; straight on reaches it (it cannot
    STOP, so it ends there without success) but never B's; π^c solves B."""
    weights = task[2]
    classical = _by_part(env, lambda: ClassicalPlanner.for_env(env))
    neural = _by_part(env, lambda: NeuralPlanner.for_env(env, weights))
    assert classical["A"]["success"] == 0.0 and classical["B"]["success"] >= 0.75, classical
    assert neural["A"]["max_dist"] < env.config.success_radius, neural
    assert neural["B"]["success"] == 0.0, neural


def test_switch_learns_a_different_planner_in_each_part(env, task, tmp_path):
    """After 4096 steps of PPO over both parts, the deterministic switch gives π^n most
    steps in A and π^c most in B, where the untrained one (actor logits ~0) drew about
    50/50 in both; and the hybrid then solves both parts, which neither planner does alone.
    (2048 steps learnt it for some seeds and CPUs and not others: on 2026-12-22's CPU seed 0
    solved A but not B, seed 2 B but not A; at 4096 seeds 0-3 all solve both, π^n given
    0.68-0.89 of A's steps: where both planners walk forward either may be picked.)"""
    dataset, scenes, weights = task
    cfg = load_train_config(
        None,
        [*TINY_POLICY, f"env.sensors=[{', '.join(SENSORS)}]", f"env.max_steps={MAX_STEPS}",
         "ppo.rollout_steps=32", "ppo.lr=0.005"],
        seed=0, total_steps=4096, num_envs=4, workers=0, split=None, dataset=str(dataset),
        scenes=str(scenes), out_dir=str(tmp_path / "h"), checkpoint_every=100, torch_threads=1,
        neural_weights=str(weights),
    )  # fmt: skip
    trainer = HybridTrainer(cfg, progress=False)
    before = _by_part(env, _hybrid(env, weights, trainer.model.eval(), deterministic=False))
    trainer.train()
    metrics = [json.loads(x) for x in (tmp_path / "h" / "metrics.jsonl").open()]
    assert len(metrics) == 32 and all(0 <= m["neural_share"] <= 1 for m in metrics)
    model, _ = load_weights(tmp_path / "h" / "weights.pt")
    assert model.num_actions == 2
    after = _by_part(env, _hybrid(env, weights, model, deterministic=True))
    share = {k: {p: r["neural_share"] for p, r in v.items()}
             for k, v in (("before", before), ("after", after))}  # fmt: skip
    assert all(abs(s - 0.5) < 0.15 for s in share["before"].values()), share
    assert share["after"]["A"] >= 0.6 and share["after"]["B"] <= 0.3, share
    gap = {k: v["A"] - v["B"] for k, v in share.items()}
    assert gap["after"] - gap["before"] >= 0.4, share
    assert after["A"]["success"] >= 0.75 and after["B"]["success"] >= 0.75, after
    assert all(not p.requires_grad for p in trainer.neural.parameters())
    forward_bias = trainer.neural.actor[-1].bias[int(Action.MOVE_FORWARD)]
    torch.testing.assert_close(forward_bias, torch.tensor(20.0))  # π^n: the hand-set one
