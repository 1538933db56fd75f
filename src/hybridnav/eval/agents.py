"""Agents that need weights: factories from a PointNavEnv (+ options) to a Planner.

The evaluation runner builds every agent in the process that runs its episodes, from a name
and a dict of options (the weights' paths, sampling), both written to the run's
config.json so that a resume cannot mix two different agents. Weights are identified there
by their SHA-256 too: a file retrained under the same name is a different agent.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hybridnav.planners.base import Planner
from hybridnav.planners.classical import CLASSICAL_SENSORS
from hybridnav.planners.hybrid import load_hybrid
from hybridnav.planners.neural import NEURAL_SENSORS, NeuralPlanner
from hybridnav.planners.neural.weights import file_sha256
from hybridnav.sim.env import PointNavEnv

__all__ = [
    "DEFAULT_NEURAL_WEIGHTS",
    "DEFAULT_SWITCH_WEIGHTS",
    "HYBRID_SENSORS",
    "PAIRS",
    "make_fallback_switch",
    "make_hybrid",
    "make_neural",
    "make_oracle_switch",
    "make_random_switch",
    "weights_digest",
]

# The (π^n, π^h) pair trained in each world: a split is evaluated with its own world's pair
# (world 1's ran the committed results/val_*); world 2's is the default elsewhere.
PAIRS = {1: ("weights/neural_cpu.pt", "weights/hybrid_cpu.pt"),
         2: ("weights/neural_world2.pt", "weights/hybrid_world2_paper.pt")}  # fmt: skip
DEFAULT_NEURAL_WEIGHTS, DEFAULT_SWITCH_WEIGHTS = PAIRS[2]
HYBRID_SENSORS = tuple(dict.fromkeys(NEURAL_SENSORS + CLASSICAL_SENSORS))


def weights_digest(path: str | Path) -> str:
    """SHA-256 of a weights file (what config.json records beside its path)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"weights file {p} not found; train one with `hybridnav train` "
                                "or pass the shipped weights/*.pt")  # fmt: skip
    return file_sha256(p)


def torch_threads() -> int:
    """PyTorch threads for an agent's network: $HYBRIDNAV_TORCH_THREADS, default 1. A batch
    of one gains little from two, and two threads become far slower whenever another job
    (a worker, a training run) holds a core (docs/benchmarks.md)."""
    import os

    import torch

    n = int(os.environ.get("HYBRIDNAV_TORCH_THREADS", "1"))
    torch.set_num_threads(n)
    return n


def make_neural(env: PointNavEnv, weights: str = DEFAULT_NEURAL_WEIGHTS,
                deterministic: bool = False, seed: int = 0,
                temperature: float = 1.0) -> Planner:  # fmt: skip
    torch_threads()
    return NeuralPlanner.for_env(env, weights, deterministic=deterministic, seed=seed,
                                 temperature=temperature)  # fmt: skip


def make_hybrid(
    env: PointNavEnv,
    weights: str = DEFAULT_NEURAL_WEIGHTS,
    switch_weights: str = DEFAULT_SWITCH_WEIGHTS,
    seed: int = 0,
    deterministic: bool = False,
) -> Planner:
    """`deterministic`: the switch's most likely decision (π^n still samples its actions)."""
    torch_threads()
    return load_hybrid(env, weights, "learned", switch_weights, seed=seed,
                       deterministic_switch=deterministic)  # fmt: skip


def make_random_switch(env: PointNavEnv, weights: str = DEFAULT_NEURAL_WEIGHTS,
                       seed: int = 0) -> Planner:  # fmt: skip
    torch_threads()
    return load_hybrid(env, weights, "random", seed=seed)


def make_oracle_switch(env: PointNavEnv, weights: str = DEFAULT_NEURAL_WEIGHTS,
                       seed: int = 0, oracle_margin: float = 0.0,
                       oracle_sticky: bool = False) -> Planner:  # fmt: skip
    torch_threads()
    return load_hybrid(env, weights, "oracle", seed=seed, oracle_margin=oracle_margin,
                       oracle_sticky=oracle_sticky)  # fmt: skip


def make_fallback_switch(env: PointNavEnv, weights: str = DEFAULT_NEURAL_WEIGHTS,
                         seed: int = 0, fallback_after: int = 250,
                         fallback_beyond: float = 0.0) -> Planner:  # fmt: skip
    torch_threads()
    return load_hybrid(env, weights, "fallback", seed=seed, fallback_after=fallback_after,
                       fallback_beyond=fallback_beyond)  # fmt: skip


def switch_input(policy: dict[str, Any]) -> str:
    """The switch's input variant, as the ablation names it: rgb-d, rgb-d+egomap*, egomap*
    (and "+proposals" where it also reads the planners' proposals, "+clock" where it reads
    the steps taken: neither is in the paper)."""
    seen = "-".join(x for x, on in (("rgb", policy.get("rgb")), ("d", policy.get("depth"))) if on)
    seen = {"rgb-d": "rgb-d", "rgb": "rgb", "d": "depth"}.get(seen, seen)
    if policy.get("egomap"):
        seen = f"{seen}+egomap*" if seen else "egomap*"
    seen = f"{seen}+proposals" if policy.get("proposals") else seen
    return f"{seen}+clock" if policy.get("clock") else seen


def describe_options(options: dict[str, Any]) -> dict[str, Any]:
    """`options` with a digest beside every weights path (for config.json), and the
    switch's input variant for a hybrid."""
    out = dict(options)
    for k, v in options.items():
        if k.endswith("weights") and v is not None:
            out[f"{k}_sha256"] = weights_digest(v)
    if options.get("switch_weights"):
        from hybridnav.planners.neural.weights import load_weights

        _, info = load_weights(options["switch_weights"])
        out["switch_input"] = switch_input(info.get("policy", {}))
    return out
