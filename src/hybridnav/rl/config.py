"""The training job's config: one YAML file whose keys map one-to-one onto these dataclasses.

Top-level keys are `TrainConfig` fields; the sections ``env``, ``policy``, ``ppo`` and
``imitation`` are `EnvConfig`, `PolicyConfig`, `PPOConfig` and `ImitationConfig`. Unknown
keys are an error naming them. ``--set section.key=value`` on the command line overrides any
key (the value is read as YAML: numbers, booleans, lists).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from hybridnav.configs import check_keys
from hybridnav.planners.neural.policy import PolicyConfig
from hybridnav.rl.ppo import PPOConfig, _from_dict
from hybridnav.shipped import config_path, config_presets
from hybridnav.sim.env import EnvConfig
from hybridnav.sim.render import CameraSpec

__all__ = ["ConfigError", "ImitationConfig", "TrainConfig", "load_train_config"]

SECTIONS = ("env", "policy", "ppo", "imitation")


class ConfigError(ValueError):
    """A config file or override that cannot be used, with the file and key named."""


@dataclass(frozen=True)
class ImitationConfig:
    """DAgger warm start from the oracle, before PPO. steps: env steps (all processes
    together) of imitation, 0 for none. The executed action is the teacher's with
    probability beta, decaying linearly from beta_start to beta_end over those steps, else
    the learner's own sample — so the labels cover the states the learner drives into.
    teacher: "oracle" (the shortest path on the true geodesic field: privileged, its
    choices depend on walls the learner has not seen) or "classical" (the classical
    planner, which sees what the learner sees: depth and odometry; the env needs the
    depth_metres and odometry sensors).
    hide_prev_action: the learner sees no previous action while imitating (every token is
    the start token; all actions' embeddings are kept equal to it), so that it cannot
    learn to repeat its last action — the "copycat" shortcut of behaviour cloning with
    history (Wen et al. 2020), which a run without it learned (issue 5). PPO then starts
    from a policy that ignores a_{t-1} and learns what it is worth.
    replay_steps: DAgger's aggregated dataset: the last this many labelled env steps (per
    process) are kept, and `replay_batches` minibatches drawn from them are trained on after
    each update's epochs on the fresh rollout (0: the fresh rollout only; see
    `hybridnav.rl.replay`).
    switch_margin (metres, ≥ 0; the switch's warm start only): 0 labels the proposal the
    true geodesic field prefers wherever the two differ in score. Above 0, π^n's proposal
    is the label only where it scores better by more than the margin, and the classical
    planner's is the label at every other step where they differ: the oracle switch with
    that margin (`OracleSwitch(margin=...)`). Near-ties are coin flips the switch cannot
    learn from its camera; labelling them classical teaches it to hand over only where it
    matters. switch_sticky: the margin protects the previous executed decision instead
    (`OracleSwitch(margin=..., sticky=True)`, classical at each episode's start): the label
    is the other planner only where it is better by more than the margin, else the previous
    decision, at every step. teacher "fallback" (the switch's warm start only): the
    `FallbackSwitch` rule — the classical planner for the first `fallback_after` steps of an
    episode, π^n after them (with fallback_beyond D > 0: only while the goal sensor's
    distance is above D metres, `FallbackSwitch(fallback_beyond=D)`) — as the label at every step;
    a switch that reads the clock
    (`policy.clock`) can learn it exactly, and PPO then starts from a switch that already
    beats both planners. clock_start_max (steps, needs `policy.clock`): while imitating,
    each episode's clock starts at a uniform random step in [0, clock_start_max] instead of
    0, so that the labels cover late-episode clocks in every kind of place: on the custom
    split the classical planner finishes almost every episode long before the fallback
    step, so with a clock from 0 the rule's second half is almost never seen."""

    steps: int = 0
    teacher: str = "oracle"
    beta_start: float = 1.0
    beta_end: float = 0.0
    lr: float = 1e-3
    bc_coef: float = 1.0
    epochs: int = 2
    hide_prev_action: bool = False
    replay_steps: int = 0
    replay_batches: int = 8
    switch_margin: float = 0.0
    switch_sticky: bool = False
    fallback_after: int = 250
    fallback_beyond: float = 0.0
    clock_start_max: int = 0

    def __post_init__(self) -> None:
        k = self.fallback_after
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ValueError(f"imitation.fallback_after must be a step count >= 0, got {k!r}")
        b = self.fallback_beyond
        if isinstance(b, bool) or not isinstance(b, int | float) or not 0 <= b < float("inf"):
            raise ValueError(f"imitation.fallback_beyond must be a distance >= 0 (metres), "
                             f"got {b!r}")  # fmt: skip
        k = self.clock_start_max
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ValueError(f"imitation.clock_start_max must be a step count >= 0, got {k!r}")
        if not isinstance(self.switch_sticky, bool):
            raise ValueError("imitation.switch_sticky must be true or false, got "
                             f"{self.switch_sticky!r}")
        m = self.switch_margin
        if isinstance(m, bool) or not isinstance(m, int | float) or not 0 <= m < float("inf"):
            raise ValueError(f"imitation.switch_margin must be a distance >= 0 (metres), got {m!r}")
        if not isinstance(self.hide_prev_action, bool):
            raise ValueError("imitation.hide_prev_action must be true or false, got "
                             f"{self.hide_prev_action!r}")
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 0:
            raise ValueError(f"imitation.steps must be an integer >= 0, got {self.steps!r}")
        for name in ("beta_start", "beta_end"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not 0 <= v <= 1:
                raise ValueError(f"imitation.{name} is a probability in [0, 1], got {v!r}")
        if not (isinstance(self.lr, int | float) and self.lr > 0):
            raise ValueError(f"imitation.lr must be > 0, got {self.lr!r}")
        if self.teacher not in ("oracle", "classical", "fallback"):
            raise ValueError("imitation.teacher must be oracle or classical (π^n), oracle or "
                             f"fallback (the switch), got {self.teacher!r}")  # fmt: skip
        if not (isinstance(self.bc_coef, int | float) and self.bc_coef > 0):
            raise ValueError(f"imitation.bc_coef must be > 0, got {self.bc_coef!r}")
        if isinstance(self.epochs, bool) or not isinstance(self.epochs, int) or self.epochs < 1:
            raise ValueError(f"imitation.epochs must be an integer >= 1, got {self.epochs!r}")
        for name in ("replay_steps", "replay_batches"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"imitation.{name} must be an integer >= 0, got {v!r}")


@dataclass(frozen=True)
class TrainConfig:
    """One training run. Episodes: the default `split` (train: sampled on the fly over its
    scenes), or `dataset` (a Habitat json.gz) with its `scenes` root. num_envs: envs per
    trainer process, in `workers` env processes (0: in the trainer's process);
    parent_steps: the trainer's process steps the first of those `workers` blocks itself
    (`VectorEnv(parent_steps=True)`: one process fewer on the cores, the same results).
    total_steps: env steps over all processes. torch_threads: PyTorch threads while the
    env workers step (1 on a 2-core machine: more fight the workers for the cores);
    update_threads: while updating, when the workers are idle (None: torch_threads).
    neural_weights: π^n's weights, for training the hybrid's switch (π^n stays frozen).
    resize_in_envs: the env workers average the images to the network's input size
    (`PolicyImages`; the same bits as the trainer doing it, with 16× less to send).
    init_weights: a weights file to start from instead of a random init (fine-tuning: the
    optimiser starts afresh, the policy must be the file's); the weights' metadata then
    counts its steps and commands as well.
    checkpoint_every: updates between
    checkpoints; every env restarts its episode there (seeded from the run seed and the
    update), which is what makes a resumed run identical to an uninterrupted one.
    snapshot_every: every N updates (a multiple of checkpoint_every; None: never) also
    write the policy as ``weights.update<U>.pt``. Rounds of PPO move SPL up or down, so
    the last weights are not always the best: snapshots let a run's own points be
    compared on a split it did not train on (custom for π^n; never val, which reports)."""

    seed: int = 0
    total_steps: int = 1_000_000
    num_envs: int = 8
    workers: int = 2
    parent_steps: bool = False
    split: str | None = "train"
    world: int = 2  # the split's world (hybridnav.scenes.procedural.world_config)
    dataset: str | None = None
    scenes: str | None = None
    data_dir: str | None = None
    out_dir: str = "runs/train_neural"
    checkpoint_every: int = 25
    snapshot_every: int | None = None
    device: str = "auto"
    torch_threads: int | None = None
    update_threads: int | None = None
    half_weights: bool = True
    neural_weights: str | None = None
    init_weights: str | None = None
    resize_in_envs: bool = True
    env: EnvConfig = field(default_factory=EnvConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    imitation: ImitationConfig = field(default_factory=ImitationConfig)

    def __post_init__(self) -> None:
        for name in ("total_steps", "num_envs", "checkpoint_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        k = self.snapshot_every
        if k is not None and (isinstance(k, bool) or not isinstance(k, int) or k < 1
                              or k % self.checkpoint_every):  # fmt: skip
            raise ValueError(f"snapshot_every must be null or a multiple of checkpoint_every "
                             f"({self.checkpoint_every}), got {k!r}")  # fmt: skip
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or not (
            0 <= self.workers <= self.num_envs
        ):
            raise ValueError(f"workers must be an integer in 0..num_envs, got {self.workers!r}")
        if not isinstance(self.resize_in_envs, bool):
            raise ValueError(f"resize_in_envs must be true or false, got {self.resize_in_envs!r}")
        if not isinstance(self.parent_steps, bool):
            raise ValueError(f"parent_steps must be true or false, got {self.parent_steps!r}")
        if self.dataset is None and self.split is None:
            raise ValueError("give a split (e.g. train) or a dataset with its scenes root")
        if isinstance(self.world, bool) or self.world not in (1, 2):
            raise ValueError(f"world must be 1 or 2 (the generator's worlds), got {self.world!r}")
        if self.dataset is not None and self.scenes is None:
            raise ValueError("a dataset needs its scenes root: set scenes: DIR")
        if self.device not in ("auto", "cpu", "cuda") and not str(self.device).startswith("cuda:"):
            raise ValueError(f"device must be auto, cpu or cuda[:N], got {self.device!r}")
        if self.ppo.num_minibatches > self.num_envs:
            raise ValueError(
                f"ppo.num_minibatches ({self.ppo.num_minibatches}) must not exceed num_envs "
                f"({self.num_envs}): a minibatch is whole env sequences"
            )
        k = self.imitation.clock_start_max
        if k and not self.policy.clock:
            raise ValueError("imitation.clock_start_max shifts the clock input: it needs "
                             "policy.clock: true")  # fmt: skip
        if k >= self.env.max_steps:
            raise ValueError(f"imitation.clock_start_max ({k}) must be below env.max_steps "
                             f"({self.env.max_steps})")  # fmt: skip
        if 0 < self.imitation.replay_steps < self.ppo.rollout_steps:
            raise ValueError(
                f"imitation.replay_steps ({self.imitation.replay_steps}) must be 0 or at least "
                f"ppo.rollout_steps ({self.ppo.rollout_steps}): it keeps whole rollout sequences"
            )

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in SECTIONS}
        env = dataclasses.asdict(self.env)
        env["sensors"] = list(self.env.sensors)  # a CameraSpec is already its mapping
        d.update(env=env, policy=self.policy.to_dict(), ppo=self.ppo.to_dict(),
                 imitation=dataclasses.asdict(self.imitation))  # fmt: skip
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrainConfig:
        d = check_keys(cls, d, "run")
        sec: dict[str, Any] = {}
        if "env" in d:
            env = dict(d.pop("env") or {})
            if "sensors" in env:
                env["sensors"] = tuple(env["sensors"])
            if isinstance(env.get("camera"), Mapping):
                env["camera"] = camera_from_mapping(env["camera"])
            sec["env"] = EnvConfig.from_dict(env)
        if "policy" in d:
            sec["policy"] = PolicyConfig.from_dict(d.pop("policy") or {})
        if "ppo" in d:
            sec["ppo"] = PPOConfig.from_dict(d.pop("ppo") or {})
        if "imitation" in d:
            sec["imitation"] = _from_dict(ImitationConfig, d.pop("imitation") or {}, "imitation")
        return cls(**d, **sec)


def camera_from_mapping(d: Mapping[str, Any]) -> CameraSpec:
    """A robot's own camera in a config (``env.camera: {width: 160, height: 120, hfov_deg:
    69}``, any CameraSpec field), so that π^n learns from the images that robot will see;
    a preset name stays a name."""
    try:
        return CameraSpec(**check_keys(CameraSpec, d, "env.camera"))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"env.camera: {exc}") from None


_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?")


def _numbers(v: Any) -> Any:
    """YAML 1.1 reads 1e-4 (no dot) as a string; every user means the number."""
    if isinstance(v, str) and _NUMBER.fullmatch(v.strip()):
        return float(v)
    if isinstance(v, dict):
        return {k: _numbers(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_numbers(x) for x in v]
    return v


def _apply_override(d: dict[str, Any], assignment: str) -> None:
    if "=" not in assignment:
        raise ConfigError(f"override {assignment!r} must look like key=value or section.key=value")
    key, raw = assignment.split("=", 1)
    parts = key.strip().split(".")
    if len(parts) > 2 or (len(parts) == 2 and parts[0] not in SECTIONS):
        raise ConfigError(f"override key {key!r}: use a top-level key or one of "
                          f"{', '.join(s + '.KEY' for s in SECTIONS)}")  # fmt: skip
    value = yaml.safe_load(raw)
    if len(parts) == 1:
        d[parts[0]] = value
    else:
        d.setdefault(parts[0], {})
        d[parts[0]] = dict(d[parts[0]] or {})
        d[parts[0]][parts[1]] = value


def load_train_config(
    path: str | Path | None, overrides: Sequence[str] = (), **fields_: Any
) -> TrainConfig:
    """The TrainConfig of a YAML file (None: the defaults), then `overrides`
    ("section.key=value") and `fields_` (top-level keys; None values are ignored)."""
    d: dict[str, Any] = {}
    if path is not None:
        p = config_path(path)
        if not p.is_file():
            raise ConfigError(f"config file {path} not found; give a path or a shipped preset's "
                              f"name ({', '.join(config_presets())})")
        try:
            d = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"config file {p} is not valid YAML: {exc}") from None
        if not isinstance(d, dict):
            raise ConfigError(f"config file {p} must be a mapping of keys to values")
    for a in overrides:
        _apply_override(d, a)
    d.update({k: v for k, v in fields_.items() if v is not None})
    d = _numbers(d)
    try:
        return TrainConfig.from_dict(d)
    except (TypeError, ValueError) as exc:
        where = f"config file {path}" if path is not None else "config"
        raise ConfigError(f"{where}: {exc}") from None
