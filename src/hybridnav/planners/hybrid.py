"""The hybrid agent: two low-level planners and a switch that picks whom to trust each step.

Every step both planners see the observation and propose an action, a^c_t (classical) and
a^n_t (neural); the switch gives d_t ∈ {0, 1} and the agent executes
a_t = d_t·a^n_t + (1 − d_t)·a^c_t. Both planners are then told a_t (`observe`): the neural
planner's GRU takes a_t as its previous action, the classical planner's map moves by the
odometry of a_t — each stays consistent with the path really walked, whoever chose it.

Switches (the `Switch` protocol: reset, decide(obs, a_c, a_n) -> d, observe(d)):
* `LearnedSwitch`: π^h, an ActorCritic with two actions (its GRU takes the previous
  *decision*), trained with PPO by `hybridnav.rl.hybrid`;
* `RandomSwitch`: d_t ~ Bernoulli(p), the paper's random baseline;
* `OracleSwitch` (not in the paper): whichever proposal the true geodesic field prefers —
  a greedy, one-step look at the headroom of switching. It is not an upper bound: a step
  that is locally better can cost later (a turn that breaks the classical planner's plan),
  and in the demo it scored below the classical planner alone on SPL;
* `FallbackSwitch` (not in the paper): the classical planner until step K, π^n after it
  (optionally only while the goal is farther than D metres) — the plainest rule a learned
  switch has to beat (the classical planner's failures are mostly episodes it wanders
  through until the step limit).
"""

from __future__ import annotations

import math
import warnings
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from hybridnav.planners.base import Observation, Planner
from hybridnav.planners.neural.planner import NeuralPlanner
from hybridnav.planners.neural.policy import GOAL_KEY, PROPOSALS_KEY, ActorCritic
from hybridnav.planners.oracle import OracleController
from hybridnav.sim.agent import Action
from hybridnav.sim.episodes import Episode

if TYPE_CHECKING:
    from hybridnav.sim.env import PointNavEnv

__all__ = [
    "CLASSICAL",
    "NEURAL",
    "FallbackSwitch",
    "HybridAgent",
    "LearnedSwitch",
    "OracleSwitch",
    "PairingWarning",
    "RandomSwitch",
    "Switch",
    "check_pairing",
    "fallback_late",
    "load_hybrid",
    "preferred_planner",
    "proposal_scores",
    "switch_model_from",
]

CLASSICAL, NEURAL = 0, 1  # d_t


class Switch(Protocol):
    def reset(self, episode: Episode | None = None) -> None: ...

    def decide(self, obs: Observation, classical_action: int, neural_action: int) -> int: ...

    def observe(self, decision: int) -> None: ...


def _episode_seed(seed: int, episode: Episode | None) -> int:
    key = zlib.crc32(str(getattr(episode, "episode_id", "")).encode())
    return int(np.random.SeedSequence(entropy=int(seed), spawn_key=(key,)).generate_state(1)[0])


class RandomSwitch:
    """d_t ~ Bernoulli(p): each planner's share without any judgement (seeded per episode)."""

    def __init__(self, p: float = 0.5, seed: int = 0) -> None:
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"RandomSwitch p is a probability in [0, 1], got {p!r}")
        self.p, self.seed = float(p), int(seed)
        self.reset()

    def reset(self, episode: Episode | None = None) -> None:
        self._rng = np.random.default_rng(_episode_seed(self.seed, episode))

    def decide(self, obs: Observation, classical_action: int, neural_action: int) -> int:
        return NEURAL if self._rng.random() < self.p else CLASSICAL

    def observe(self, decision: int) -> None:
        pass


def fallback_late(steps: Any, goal_distance: Any, fallback_after: int,
                  fallback_beyond: float = 0.0) -> Any:  # fmt: skip
    """The fallback rule, for one episode (numbers) or a batch (arrays, tensors): True
    where π^n takes over, from step `fallback_after` on and, with `fallback_beyond` > 0,
    only while the goal sensor reads the goal farther than that (metres). `FallbackSwitch`
    decides by it and the switch trainer's "fallback" teacher labels by it."""
    late = steps >= fallback_after
    if fallback_beyond > 0:
        late = late & (goal_distance > fallback_beyond)
    return late


class FallbackSwitch:
    """The classical planner for the first `fallback_after` steps of an episode, π^n for
    the rest: a watchdog that hands over when the classical planner has taken too long. It
    needs no training and sees nothing but the step count (a robot's clock) and, with
    `fallback_beyond` > 0, the goal sensor's distance: after the clock, π^n only while the
    goal is farther than `fallback_beyond` metres. A late episode that has come near the
    goal is more often one the classical planner still finishes; its failures are mostly far
    from the goal at the hand-over. (Under actuation noise, D = 5 m did worse than the
    classical planner: near D the two planners take turns; docs/experiments.md.)"""

    def __init__(self, fallback_after: int = 250, fallback_beyond: float = 0.0) -> None:
        k, d = fallback_after, fallback_beyond
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 0:
            raise ValueError(f"FallbackSwitch fallback_after is a step count >= 0, got {k!r}")
        if isinstance(d, bool) or not isinstance(d, int | float | np.floating) \
                or not 0 <= d < math.inf:  # fmt: skip
            raise ValueError(f"FallbackSwitch fallback_beyond is a distance >= 0 (metres), got "
                             f"{d!r}")  # fmt: skip
        self.fallback_after, self.fallback_beyond = int(k), float(d)
        self.reset()

    def reset(self, episode: Episode | None = None) -> None:
        self._steps = 0

    def decide(self, obs: Observation, classical_action: int, neural_action: int) -> int:
        distance = math.inf
        if self.fallback_beyond > 0 and self._steps >= self.fallback_after:
            if GOAL_KEY not in obs:
                raise ValueError(f"FallbackSwitch(fallback_beyond={self.fallback_beyond}) reads "
                                 f"the goal sensor: add {GOAL_KEY} to the env's sensors")
            distance = float(np.asarray(obs[GOAL_KEY]).reshape(-1)[0])
        late = fallback_late(self._steps, distance, self.fallback_after, self.fallback_beyond)
        return NEURAL if late else CLASSICAL

    def observe(self, decision: int) -> None:
        self._steps += 1


class LearnedSwitch:
    """π^h behind the Switch protocol: a two-action ActorCritic in a NeuralPlanner (whose
    previous-action input is then the previous decision). A switch that reads Egomap*
    (the ablation's privileged input) gets it from `env` each step."""

    def __init__(self, model: ActorCritic, *, deterministic: bool = False, seed: int = 0,
                 info: dict[str, Any] | None = None,
                 env: PointNavEnv | None = None) -> None:  # fmt: skip
        if model.num_actions != 2:
            raise ValueError(f"a switch model has 2 actions (classical, neural), not "
                             f"{model.num_actions}")  # fmt: skip
        if model.config.egomap and env is None:
            raise ValueError("this switch reads Egomap*: give it the env (privileged input)")
        self.env = env if model.config.egomap else None
        max_steps = env.config.max_steps if env is not None else 500
        self.planner = NeuralPlanner(model, deterministic=deterministic, seed=seed, info=info,
                                     max_steps=max_steps)  # fmt: skip

    def reset(self, episode: Episode | None = None) -> None:
        self.planner.reset(episode)

    def decide(self, obs: Observation, classical_action: int, neural_action: int) -> int:
        if self.env is not None:
            from hybridnav.sim.privileged import EGOMAP_KEY, egomap_star

            obs = {**obs, EGOMAP_KEY: egomap_star(self.env.grid, self.env.agent.pose)}
        if self.planner.model.config.proposals:
            obs = {**obs, PROPOSALS_KEY: np.array([classical_action, neural_action])}
        return self.planner.act(obs)

    def observe(self, decision: int) -> None:
        self.planner.observe(decision)


def proposal_scores(
    controller: OracleController, env: PointNavEnv, turn_cost: float = 0.01
) -> np.ndarray:
    """How good each of the four actions is now, on the true geodesic field (lower is better):
    the oracle switch's criterion, also the label of the switch's imitation warm start.

    A forward step is scored by the distance where it ends (a collision costs extra); a
    turn by the best distance reachable by turning that way and stepping; STOP by 0 inside
    the success radius and +inf outside."""
    d, ahead = controller.lookahead(env.grid, env.agent.pose, env.goal)
    pen = controller.collision_penalty
    scores = np.full(4, math.inf)
    if d <= env.config.success_radius:
        scores[Action.STOP] = 0.0
    v, collided, _ = ahead[0]
    scores[Action.MOVE_FORWARD] = v + (pen if collided else 0.0)
    for action, side in ((Action.TURN_LEFT, 1), (Action.TURN_RIGHT, -1)):
        scores[action] = min(
            (dist + (pen if hit else 0.0) + turn_cost * abs(k)
             for k, (dist, hit, _) in ahead.items() if k * side > 0),
            default=math.inf,
        )  # fmt: skip
    return scores


def preferred_planner(
    sc: float, sn: float, margin: float = 0.0, tie: int = NEURAL, sticky: bool = False
) -> int:
    """The decision for proposals scored `sc` (classical) and `sn` (neural), lower better:
    NEURAL where ``sn + margin < sc``, CLASSICAL where ``sn + margin > sc``, else `tie`.
    `sticky`: the margin protects `tie` (the last decision) instead of the classical
    planner — the other planner takes over only where it is better by more than it."""
    if sticky:
        other = NEURAL if tie == CLASSICAL else CLASSICAL
        s_tie, s_other = (sn, sc) if tie == NEURAL else (sc, sn)
        return other if s_other + margin < s_tie else tie
    if sn + margin < sc:
        return NEURAL
    if sn + margin > sc:
        return CLASSICAL
    return tie


class OracleSwitch:
    """Executes whichever proposal leads closer to the goal on the true geodesic field
    (`proposal_scores`). Equal proposals keep the last decision.

    `margin` (metres, ≥ 0) biases it towards the classical planner: π^n's proposal is taken
    only where it scores better by more than `margin`. A switch that hands over only where
    it matters leaves fewer of π^n's mistakes to imitate (and makes fewer itself).

    `sticky`: the margin protects whichever planner drives (the classical one at the start
    of an episode) — hysteresis. Without it, two planners that disagree on which way to
    turn can be picked in turn, step after step, and the agent turns back and forth on the
    spot until it times out (with a 0.05 m margin this happened on val episodes)."""

    def __init__(self, env: PointNavEnv, turn_cost: float = 0.01, margin: float = 0.0,
                 sticky: bool = False) -> None:  # fmt: skip
        cfg = env.config
        if not (math.isfinite(margin) and margin >= 0.0):
            raise ValueError(f"the oracle switch's margin must be finite and ≥ 0, got {margin}")
        self.env = env
        self.controller = OracleController(cfg.agent_config, success_radius=cfg.success_radius)
        self.turn_cost = float(turn_cost)
        self.margin = float(margin)
        self.sticky = bool(sticky)
        self._last = self._first

    @property
    def _first(self) -> int:
        return CLASSICAL if self.sticky else NEURAL

    def reset(self, episode: Episode | None = None) -> None:
        self._last = self._first

    def decide(self, obs: Observation, classical_action: int, neural_action: int) -> int:
        if classical_action == neural_action:
            return self._last
        env = self.env
        scores = proposal_scores(self.controller, env, self.turn_cost)
        sc, sn = scores[int(classical_action)], scores[int(neural_action)]
        return preferred_planner(sc, sn, self.margin, self._last, self.sticky)

    def observe(self, decision: int) -> None:
        self._last = int(decision)


class HybridAgent:
    """A Planner that runs both low-level planners every step and executes the switch's pick.

    After an episode, `episode_stats()` gives the share of steps given to each planner, the
    number of switches and how often the two proposals agreed."""

    def __init__(self, classical: Planner, neural: Planner, switch: Switch) -> None:
        self.classical, self.neural, self.switch = classical, neural, switch
        self.decisions: list[int] = []
        self.agreed = 0
        self._pending: tuple[int, int, int] | None = None

    def reset(self, episode: Episode | None = None) -> None:
        self.classical.reset(episode)
        self.neural.reset(episode)
        self.switch.reset(episode)
        self.decisions, self.agreed, self._pending = [], 0, None

    def act(self, obs: Observation) -> int:
        a_c = int(self.classical.act(obs))
        a_n = int(self.neural.act(obs))
        d = int(self.switch.decide(obs, a_c, a_n))
        if d not in (CLASSICAL, NEURAL):
            raise ValueError(f"switch decision must be 0 (classical) or 1 (neural), got {d!r}")
        self._pending = (a_c, a_n, d)
        return a_n if d == NEURAL else a_c

    @property
    def last_proposals(self) -> tuple[int, int, int] | None:
        """(a^c_t, a^n_t, d_t) of the last `act`."""
        return self._pending

    def observe(self, executed_action: int) -> None:
        a = int(executed_action)
        self.classical.observe(a)
        self.neural.observe(a)
        if self._pending is not None:
            a_c, a_n, d = self._pending
            self.switch.observe(d)
            self.decisions.append(d)
            self.agreed += int(a_c == a_n)
        self._pending = None

    def episode_stats(self) -> dict[str, Any]:
        n = len(self.decisions)
        dec = np.asarray(self.decisions, dtype=int)
        return {
            "neural_share": float(dec.mean()) if n else 0.0,
            "classical_share": float(1 - dec.mean()) if n else 0.0,
            "switches": int(np.count_nonzero(np.diff(dec))) if n > 1 else 0,
            "agreement": self.agreed / n if n else 0.0,
            "decisions": "".join(str(x) for x in dec),
        }


def switch_model_from(neural: ActorCritic, config: Any | None = None) -> ActorCritic:
    """π^h with the architecture of π^n (or `config`) and two actions, its visual encoder
    initialised from π^n's trained one (the paper's v' ← v, then fine-tuned). Where the
    input channels differ (Egomap* added), the first convolution takes π^n's weights for
    the channels both have; tensors of other shapes keep their fresh initialisation."""
    cfg = neural.config if config is None else config
    model = ActorCritic(cfg, neural.camera_hw, num_actions=2)
    mine, theirs = model.visual.state_dict(), neural.visual.state_dict()
    for k, v in theirs.items():
        if k not in mine:
            continue
        if mine[k].shape == v.shape:
            mine[k] = v.clone()
        elif k == "trunk.0.weight" and mine[k].shape[2:] == v.shape[2:]:
            c = min(mine[k].shape[1], v.shape[1])
            if cfg.rgb == neural.config.rgb and cfg.depth == neural.config.depth:
                mine[k][:, :c] = v[:, :c]
    model.visual.load_state_dict(mine)
    return model


class PairingWarning(UserWarning):
    """A learned switch evaluated beside another π^n than the one it was trained with."""


def check_pairing(switch_weights: str | Path, info: dict[str, Any],
                  neural_weights: str | Path) -> bool:  # fmt: skip
    """Warn (`PairingWarning`) when the switch at `switch_weights` was trained beside another
    π^n than `neural_weights`: its decisions were learned for that planner's proposals and
    hidden state, so the numbers are those of an untested pair, not the trained agent.
    Returns True where the pair is the trained one or unknown (no record)."""
    from hybridnav.planners.neural.weights import file_sha256, paired_neural_sha256

    expected = paired_neural_sha256(switch_weights, info)
    if expected is None or not Path(neural_weights).is_file():
        return True
    actual = file_sha256(neural_weights)
    if actual == expected:
        return True
    warnings.warn(
        f"the switch {switch_weights} was trained beside the π^n with SHA-256 {expected[:12]}…, "
        f"but {neural_weights} is {actual[:12]}…: this evaluates an untested pair. Pass the "
        "π^n it was trained with (--weights), or train the switch beside this one "
        f"(`hybridnav train hybrid --neural {neural_weights}`)",
        PairingWarning,
        stacklevel=3,
    )
    return False


def load_hybrid(
    env: PointNavEnv,
    neural_weights: str | Path,
    switch: str = "learned",
    switch_weights: str | Path | None = None,
    seed: int = 0,
    oracle_margin: float = 0.0,
    deterministic_switch: bool = False,
    oracle_sticky: bool = False,
    fallback_after: int = 250,
    fallback_beyond: float = 0.0,
) -> HybridAgent:
    """The HybridAgent for `env` with the classical planner, π^n from `neural_weights` and a
    switch: "learned" (π^h from `switch_weights`; `deterministic_switch` takes its most
    likely decision instead of sampling one), "random", "oracle" (`OracleSwitch` with
    `oracle_margin` and `oracle_sticky`) or "fallback" (`FallbackSwitch` after
    `fallback_after` steps, beyond `fallback_beyond` metres from the goal)."""
    from hybridnav.planners.classical import ClassicalPlanner
    from hybridnav.planners.neural.weights import load_weights

    classical = ClassicalPlanner.for_env(env)
    neural = NeuralPlanner.for_env(env, neural_weights, seed=seed)
    if switch == "random":
        sw: Switch = RandomSwitch(0.5, seed=seed)
    elif switch == "oracle":
        sw = OracleSwitch(env, margin=oracle_margin, sticky=oracle_sticky)
    elif switch == "fallback":
        sw = FallbackSwitch(fallback_after, fallback_beyond)
    elif switch == "learned":
        if switch_weights is None:
            raise ValueError("the learned switch needs switch weights (weights/hybrid_cpu.pt)")
        model, info = load_weights(switch_weights)
        check_pairing(switch_weights, info, neural_weights)
        sw = LearnedSwitch(model, deterministic=deterministic_switch, seed=seed, info=info,
                           env=env)
    else:
        raise ValueError(f"unknown switch {switch!r}: learned, random, oracle or fallback")
    return HybridAgent(classical, neural, sw)
