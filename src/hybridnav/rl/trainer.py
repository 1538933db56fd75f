"""`NeuralTrainer`: recurrent PPO (with an optional DAgger warm start) for the neural planner.

The loop reads top to bottom: collect a rollout of `ppo.rollout_steps` from `num_envs`
vectorised envs, compute GAE, update, log, checkpoint. With torchrun it is DD-PPO: each
process runs this loop on its own envs and the gradients are averaged (`rl.ddppo`).

Out directory: ``config.yaml`` (the resolved config), ``checkpoint.pt`` (model, optimiser,
update counter; written atomically every `checkpoint_every` updates and at the end; it is
also a weights file), ``metrics.jsonl`` (one line per update), ``tb/`` (TensorBoard), and
``weights.pt`` (the final weights, float16 if `half_weights`).

Resume. Every `checkpoint_every` updates, right where a checkpoint is taken, every env
restarts with a seed derived from (run seed, rank, update) and the recurrent states are
cleared; all randomness of an update (action sampling, DAgger mixing, minibatch order)
comes from a generator seeded from (run seed, rank, update). A resumed run therefore
replays exactly what the uninterrupted run did from that checkpoint on, and ends with the
same weights (on CPU; GPU kernels may not be bitwise deterministic). The price is that
episodes in flight at a checkpoint are cut short (their returns are still bootstrapped
correctly: the cut comes after the rollout's GAE).
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import yaml

from hybridnav.planners.neural.policy import CLOCK_KEY, START_TOKEN, ActorCritic
from hybridnav.planners.neural.weights import (
    FORMAT,
    VERSION,
    WeightsInfo,
    atomic_torch_save,
    save_weights,
)
from hybridnav.rl.checkpoint import (
    CHECKPOINT,
    METRICS,
    RESUMABLE,
    RESUMABLE_PPO,
    WEIGHTS,
    config_diff,
    replay_path,
    truncate_metrics,
)
from hybridnav.rl.config import TrainConfig
from hybridnav.rl.ddppo import DistContext, init_distributed
from hybridnav.rl.ppo import ppo_update, replay_update
from hybridnav.rl.replay import SequenceReplay
from hybridnav.rl.rollouts import RolloutStorage
from hybridnav.rl.teacher import TeacherInfo
from hybridnav.sim.env import PointNavEnv
from hybridnav.sim.episodes import ensure_split, read_dataset
from hybridnav.sim.vector import VectorEnv

__all__ = ["NeuralTrainer", "make_train_env"]

_WINDOW = 10  # updates in the running means that are logged
# The warm start's options that change what is learned: the weights' meta keeps them, so that
# a manifest can say which ones a shipped file was trained with.
_IMITATION_META = ("teacher", "hide_prev_action", "switch_margin", "switch_sticky",
                   "fallback_after", "fallback_beyond", "clock_start_max")  # fmt: skip


def policy_images_for(policies: list[Any], enabled: bool = True) -> dict[str, Any] | None:
    """`make_train_env`'s `policy_images` for networks that all read the env's observations:
    the parts any of them reads, at their common input size; None where they read the
    images as rendered or at different sizes (then the trainer averages them itself)."""
    sizes = {None if p.input_size is None else tuple(p.input_size) for p in policies}
    if not enabled or len(sizes) != 1 or None in sizes:
        return None
    parts = [name for name in ("rgb", "depth") if any(getattr(p, name) for p in policies)]
    return {"size": list(sizes.pop()), "parts": parts} if parts else None


def _seed(*parts: int) -> int:
    ss = np.random.SeedSequence(entropy=[int(p) for p in parts])
    return int(ss.generate_state(1, np.uint32)[0])


def make_train_env(
    env_config: dict[str, Any],
    scenes: list[str] | None = None,
    dataset: str | None = None,
    scenes_root: str | None = None,
    teacher: bool = True,
    classical: bool = False,
    egomap: bool = False,
    scores: bool = False,
    memory_ring: int = 0,
    policy_images: dict[str, Any] | None = None,
) -> gym.Env:
    """One training env (module-level so that spawned workers can build it): with the
    oracle's labels (`teacher`), or with the classical planner's proposals (`classical`, and
    the oracle switch's action `scores` for the switch's warm start); `memory_ring`: that
    many sectors of `MemoryRingSensor`, for a π^n that reads them; `policy_images`
    (``size``, ``parts``): `PolicyImages`, the images averaged to the network's size here."""
    from hybridnav.rl.config import TrainConfig  # the EnvConfig round trip through a dict

    cfg = TrainConfig.from_dict({"env": env_config}).env
    if dataset is not None:
        env = PointNavEnv(cfg, episodes=read_dataset(dataset), scenes_root=scenes_root,
                          shuffle=True)  # fmt: skip
    else:
        env = PointNavEnv(cfg, scenes=scenes)
    if egomap:
        from hybridnav.sim.privileged import PrivilegedEgomap

        env = PrivilegedEgomap(env)
    if memory_ring:
        from hybridnav.planners.neural.memory import MemoryRingSensor

        env = MemoryRingSensor(env, memory_ring)
    if classical:
        from hybridnav.rl.proposals import ClassicalProposals

        env = ClassicalProposals(env, scores=scores)
    else:
        env = TeacherInfo(env, enabled=teacher)
    if policy_images:
        from hybridnav.planners.neural.images import PolicyImages

        env = PolicyImages(env, policy_images["size"], policy_images["parts"])
    return env


class NeuralTrainer:
    """Build with a TrainConfig, then `train()`; `resume=True` continues from the out dir."""

    progress_desc = "train neural"

    def __init__(
        self,
        config: TrainConfig,
        *,
        resume: bool = False,
        progress: bool = True,
        on_update: Callable[[dict[str, Any]], None] | None = None,
        command: str | None = None,
    ) -> None:
        self.config = config
        # The command lines that produced the run (one per start or resume): the manifest
        # of shipped weights quotes them.
        self.commands: list[str] = [] if command is None else [command]
        self.resume = resume
        self._window: deque[np.ndarray] = deque(maxlen=_WINDOW)  # per-update episode sums
        self.progress = progress
        self.on_update = on_update
        self.out = Path(config.out_dir)
        if config.device == "auto":
            dev = "cuda" if torch.cuda.is_available() else "cpu"
        else:
            dev = config.device
        self.dist: DistContext = init_distributed(torch.device(dev))
        if dev == "cuda" and self.dist.enabled:
            dev = f"cuda:{self.dist.local_rank}"
        self.device = torch.device(dev)
        if config.torch_threads is not None:
            torch.set_num_threads(config.torch_threads)
        cam = config.env.camera_spec
        self.camera = {"width": cam.width, "height": cam.height, "hfov_deg": cam.hfov_deg}
        torch.manual_seed(_seed(config.seed, 0))  # the same initial weights on every rank
        self.model = self._build_model((cam.height, cam.width)).to(self.device)
        # A fine-tune's starting point (on a resume too, for the metadata; the checkpoint's
        # weights then replace these).
        self._init = None if config.init_weights is None else self._load_init(config.init_weights)
        self.dist.broadcast_parameters(self.model)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.ppo.lr,
                                          eps=config.ppo.eps)  # fmt: skip
        self._wrapper()  # the env wrappers' needs are checked before any work
        self.update = 0
        self._clock_draws: torch.Generator | None = None  # see _clock_starts
        self.wall_s = 0.0
        self.episodes_done = 0
        self.replay = self._build_replay()
        if resume:
            self._load_checkpoint()
        elif (self.out / CHECKPOINT).exists():
            raise FileExistsError(
                f"{self.out / CHECKPOINT} exists: pass --resume to continue that run, or choose "
                f"another --out"
            )

    # -- sizes ----------------------------------------------------------------------------------
    @property
    def steps_per_update(self) -> int:
        c = self.config
        return c.ppo.rollout_steps * c.num_envs * self.dist.world_size

    @property
    def num_updates(self) -> int:
        return math.ceil(self.config.total_steps / self.steps_per_update)

    def _imitating(self, update: int) -> bool:
        return update * self.steps_per_update < self.config.imitation.steps

    def _beta(self, update: int) -> float:
        im = self.config.imitation
        frac = min(1.0, update * self.steps_per_update / max(1, im.steps))
        return im.beta_start + (im.beta_end - im.beta_start) * frac

    # -- what a subclass (the hybrid's trainer) changes ----------------------------------------
    def _build_model(self, camera_hw: tuple[int, int]) -> ActorCritic:
        if self.config.policy.proposals:
            raise ValueError("policy.proposals is for the switch, which reads the planners' "
                             "proposals: train it with `hybridnav train hybrid`")  # fmt: skip
        if self.config.imitation.switch_margin or self.config.imitation.switch_sticky:
            raise ValueError("imitation.switch_margin and switch_sticky label the switch's "
                             "warm start: train the switch with `hybridnav train hybrid`, or "
                             "leave them at 0 and false")  # fmt: skip
        return ActorCritic(self.config.policy, camera_hw)

    def _wrapper(self) -> dict[str, Any]:
        """How `make_train_env` wraps each env (here: the teacher's labels for DAgger)."""
        im = self.config.imitation
        if im.steps > 0 and im.teacher == "fallback":
            raise ValueError("imitation.teacher fallback is the switch's warm start "
                             "(`hybridnav train hybrid`); π^n imitates oracle or classical")
        if im.steps > 0 and im.teacher == "classical":
            missing = [s for s in ("depth_metres", "odometry") if s not in self.config.env.sensors]
            if missing:
                raise ValueError(f"imitation.teacher classical needs the env sensors {missing}")
            return {"teacher": False, "classical": True, "egomap": self.config.policy.egomap,
                    "memory_ring": self.config.policy.memory_ring}  # fmt: skip
        return {"teacher": im.steps > 0, "egomap": self.config.policy.egomap,
                "memory_ring": self.config.policy.memory_ring}  # fmt: skip

    def _policy_obs(
        self, obs: Any, infos: list[dict[str, Any]], gen: torch.Generator
    ) -> Any:  # fmt: skip
        """What the policy being trained reads of the current step: the observation, and
        the clock (steps taken / max_steps) for a policy that reads it."""
        if not self.config.policy.clock:
            return obs
        max_steps = self.config.env.max_steps  # a shifted clock (clock_start_max) stops at 1
        clock = self._clock.clamp(max=max_steps).float() / max_steps
        return {**obs, CLOCK_KEY: clock[:, None]}

    def _teacher_off(self, envs: VectorEnv) -> None:
        """The warm start is over: the envs stop labelling."""
        envs.call("set_teacher", False)

    def _labels(
        self, teacher: torch.Tensor, obs: Any, infos: list[dict[str, Any]],
        gen: torch.Generator,
    ) -> torch.Tensor:  # fmt: skip
        """The imitation labels of the current step, just before the teacher's actions are
        mixed in (here: the envs' labels as they came)."""
        return teacher

    def _start_episodes(self, n: int) -> None:
        """Every env starts a new episode (at a checkpoint boundary)."""
        self._clock = self._clock_starts(n)  # steps taken in each env's episode

    def _clock_starts(self, n: int) -> torch.Tensor:
        """Where n new episodes' clocks start: at 0, or while imitating with
        `imitation.clock_start_max`, at uniform random steps up to it (from the update's
        seeded generator, so a resumed run draws the same)."""
        if self._clock_draws is None:
            return torch.zeros(n, dtype=torch.long)
        k = self.config.imitation.clock_start_max
        return torch.randint(0, k + 1, (n,), generator=self._clock_draws)

    def _env_actions(
        self, actions: torch.Tensor, obs: Any, infos: list[dict[str, Any]],
        gen: torch.Generator,
    ) -> torch.Tensor:  # fmt: skip
        """The env actions for the policy's outputs (here they are the same)."""
        return actions

    def _after_step(self, env_actions: torch.Tensor, done: torch.Tensor) -> None:
        """After every env step, with what was executed and which episodes ended."""
        self._clock = torch.where(done, self._clock_starts(done.numel()), self._clock + 1)

    def _update_metrics(self) -> dict[str, Any]:
        """Extra figures of the update just collected, for metrics.jsonl and TensorBoard."""
        return {}

    # -- envs -----------------------------------------------------------------------------------
    def _policy_images(self) -> dict[str, Any] | None:
        """What `PolicyImages` averages in the env workers for the network(s) read here
        (`resize_in_envs`); None where they read the images as rendered."""
        return policy_images_for([self.model.config], self.config.resize_in_envs)

    def _env_kwargs(self) -> list[dict[str, Any]]:
        c = self.config
        env = c.to_dict()["env"]
        wrap = {**self._wrapper(), "policy_images": self._policy_images()}
        n, rank, world = c.num_envs, self.dist.rank, self.dist.world_size
        if c.dataset is not None:
            return [dict(env_config=env, dataset=c.dataset, scenes_root=c.scenes, **wrap)
                    for _ in range(n)]  # fmt: skip
        data = ensure_split(c.split, c.data_dir, 0, world=c.world)
        if data.dataset_path is not None:
            return [dict(env_config=env, dataset=str(data.dataset_path),
                         scenes_root=str(data.scenes_dir), **wrap)
                    for _ in range(n)]  # fmt: skip
        scenes = [str(p) for p in data.scene_paths]
        total = n * world
        out = []
        for i in range(n):
            g = rank * n + i  # each env of the whole job samples from its own share of scenes
            share = scenes[g::total] if total <= len(scenes) else [scenes[g % len(scenes)]]
            env_i = dict(env, scene_cache=max(int(env.get("scene_cache", 4)), len(share)))
            out.append(dict(env_config=env_i, scenes=share, **wrap))
        return out

    def _make_envs(self) -> VectorEnv:
        kwargs = self._env_kwargs()
        return VectorEnv((make_train_env, kwargs), num_workers=self.config.workers or 0,
                         in_process=self.config.workers == 0,
                         parent_steps=self.config.parent_steps)  # fmt: skip

    # -- checkpoints ----------------------------------------------------------------------------
    def _checkpoint_obj(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": VERSION,
            "policy": self.config.policy.to_dict(),
            "num_actions": self.model.num_actions,
            "camera": self.camera,
            "env": self.config.to_dict()["env"],
            "state_dict": self.model.state_dict(),
            "meta": self._meta(),
            "optimizer": self.optimizer.state_dict(),
            "update": self.update,
            "wall_s": self.wall_s,
            "episodes_done": self.episodes_done,
            # the logged curves' running window, so a resumed run logs what an unbroken one does
            "window": [np.asarray(w).tolist() for w in self._window],
            "commands": list(self.commands),  # this run's own; meta's has the lineage
            "config": self.config.to_dict(),
        }

    def _meta(self) -> dict[str, Any]:
        steps = self.update * self.steps_per_update
        meta = {
            "seed": self.config.seed,
            "updates": self.update,
            "env_steps": steps,
            "imitation_steps": min(self.config.imitation.steps, steps),
            "wall_s": round(self.wall_s, 1),
            "world_size": self.dist.world_size,
            "commands": list(self.commands),
            "imitation": {k: getattr(self.config.imitation, k) for k in _IMITATION_META},
        }
        if self._init is not None:  # a fine-tune: the whole lineage, and where it started
            init = self._init
            meta["commands"] = [*init["commands"], *self.commands]
            for k in ("updates", "env_steps", "imitation_steps", "wall_s"):
                meta[k] = round(meta[k] + init[k], 1) if k == "wall_s" else meta[k] + init[k]
            if init["imitation"]:  # the warm start that shaped the starting point
                meta["imitation"] = init["imitation"]
            meta["init_weights"] = {k: init[k] for k in
                                    ("path", "sha256", "env_steps", "updates")}  # fmt: skip
        return meta

    def _load_init(self, path: str) -> dict[str, Any]:
        """Load `path` into the fresh model (a fine-tune's start) and return what its metadata
        says about how it was trained. The network must be this config's, to the key: a
        fine-tune that silently changed the architecture would not be one."""
        from hybridnav.planners.neural.policy import PolicyConfig
        from hybridnav.planners.neural.weights import file_sha256, load_weights

        model, info = load_weights(path, self.device)  # clear errors for a missing/bad file
        theirs = PolicyConfig.from_dict(info.get("policy") or {}).to_dict()
        ours = self.model.config.to_dict()
        diff = sorted(k for k in ours.keys() | theirs.keys() if ours.get(k) != theirs.get(k))
        if diff or model.num_actions != self.model.num_actions:
            what = ", ".join(f"policy.{k}: file {theirs.get(k)!r}, config {ours.get(k)!r}"
                             for k in diff) or (f"{model.num_actions} actions, the config's "
                                                f"{self.model.num_actions}")  # fmt: skip
            raise ValueError(f"init_weights {path} is another network than the config's ({what}); "
                             "set the same policy keys (the weights' manifest lists them)")
        cam = WeightsInfo.from_info(info, path).camera
        if (cam.width, cam.height) != (self.camera["width"], self.camera["height"]):
            raise ValueError(f"init_weights {path} was trained with a {cam.width}x{cam.height} "
                             f"camera, the config's is {self.camera['width']}x"
                             f"{self.camera['height']}: set env.camera to the weights' camera")
        self.model.load_state_dict(model.state_dict())
        meta = info.get("meta") or {}
        return {
            "path": str(path),
            "sha256": file_sha256(path),
            "commands": list(meta.get("commands") or []),
            "updates": int(meta.get("updates") or 0),
            "env_steps": int(meta.get("env_steps") or 0),
            "imitation_steps": int(meta.get("imitation_steps") or 0),
            "wall_s": float(meta.get("wall_s") or 0.0),
            "imitation": meta.get("imitation") if meta.get("imitation_steps") else None,
        }

    def _build_replay(self) -> SequenceReplay | None:
        c = self.config
        if c.imitation.steps == 0 or c.imitation.replay_steps == 0:
            return None
        h, w = c.policy.input_size or (self.camera["height"], self.camera["width"])
        return SequenceReplay(c.imitation.replay_steps, c.ppo.rollout_steps,
                              (c.policy.channels, h, w),
                              (c.policy.num_layers, c.policy.hidden_size),
                              goal_size=c.policy.goal_size)  # fmt: skip

    def _replay_path(self, update: int) -> Path:
        return replay_path(self.out, self.dist.rank, update)

    def _save_checkpoint(self) -> None:
        keep = None
        if self.replay is not None and self._imitating(self.update - 1):
            keep = self._replay_path(self.update)
            atomic_torch_save(self.replay.state_dict(), keep)
        if self.dist.is_main:
            atomic_torch_save(self._checkpoint_obj(), self.out / CHECKPOINT)
        self.dist.barrier()
        if self.replay is not None:  # older datasets (all of them once imitation is over)
            for p in self.out.glob(f"replay.rank{self.dist.rank}.update*.pt"):
                if p != keep:
                    p.unlink(missing_ok=True)

    def _write_weights(self, path: Path, **meta: Any) -> None:
        save_weights(self.model, path, camera=self.camera, env=self.config.to_dict()["env"],
                     meta={**self._meta(), **meta}, half=self.config.half_weights)  # fmt: skip

    def snapshot_path(self, update: int) -> Path:
        """Where `snapshot_every` writes the policy after `update` updates."""
        return self.out / f"weights.update{update:06d}.pt"

    def _save_snapshot(self) -> None:
        """The policy as a weights file beside the checkpoint (`snapshot_every`); right after
        a checkpoint, so a resumed run writes the same files from there on."""
        if self.dist.is_main:
            self._write_weights(self.snapshot_path(self.update))

    def _load_checkpoint(self) -> None:
        path = self.out / CHECKPOINT
        if not path.exists():
            raise FileNotFoundError(f"--resume: no checkpoint at {path}; start without --resume")
        obj = torch.load(path, map_location=self.device, weights_only=True)
        # the commands in the weights' metadata record each change a resume makes
        diff = config_diff(obj.get("config") or {}, self.config)
        if diff:
            allowed = [*RESUMABLE, *(f"ppo.{k}" for k in RESUMABLE_PPO)]
            raise ValueError(
                f"--resume: the config differs from the checkpoint's in {diff}; resume with the "
                f"same config (only {', '.join(allowed)} may change)"
            )
        self.model.load_state_dict(obj["state_dict"])
        self.optimizer.load_state_dict(obj["optimizer"])
        self.update = int(obj["update"])
        self.wall_s = float(obj.get("wall_s", 0.0))
        self.episodes_done = int(obj.get("episodes_done", 0))
        self._window = deque((np.asarray(w) for w in obj.get("window", [])), maxlen=_WINDOW)
        own = obj.get("commands", obj.get("meta", {}).get("commands", []))
        self.commands = list(own) + self.commands
        if self.replay is not None and self._imitating(self.update):
            path = self._replay_path(self.update)
            if not path.exists():
                raise FileNotFoundError(
                    f"--resume: {path} (the DAgger dataset of the checkpoint's update) is "
                    f"missing; it cannot be rebuilt, so start the run afresh"
                )
            self.replay.load_state_dict(torch.load(path, weights_only=True), path)

    def _truncate_metrics(self) -> None:
        truncate_metrics(self.out / METRICS, self.update)

    # -- the loop -------------------------------------------------------------------------------
    def train(self) -> dict[str, Any]:
        c = self.config
        if self.dist.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.yaml").write_text(yaml.safe_dump(c.to_dict(), sort_keys=False))
            self._truncate_metrics()
        writer = self._writer()
        image_shape = (c.policy.channels, *(c.policy.input_size or (
            self.camera["height"], self.camera["width"])))  # fmt: skip
        n = c.num_envs
        storage = RolloutStorage(c.ppo.rollout_steps, n, image_shape,
                                 (c.policy.num_layers, c.policy.hidden_size), self.device,
                                 goal_size=c.policy.goal_size)  # fmt: skip
        window = self._window
        bar = None
        if self.progress and self.dist.is_main:
            from tqdm import tqdm

            bar = tqdm(total=self.num_updates * self.steps_per_update, unit="step",
                       initial=self.update * self.steps_per_update, dynamic_ncols=True,
                       desc=self.progress_desc)  # fmt: skip
        last: dict[str, Any] = {}
        envs = self._make_envs()
        try:
            teacher_on = c.imitation.steps > 0
            obs = tokens = masks = hidden = teacher = None
            while self.update < self.num_updates:
                u = self.update
                t0 = time.perf_counter()
                gen = torch.Generator().manual_seed(_seed(c.seed, self.dist.rank, u))
                shift = c.imitation.clock_start_max and self._imitating(u)
                self._clock_draws = gen if shift else None
                if teacher_on and not self._imitating(u):  # labels no longer needed
                    self._teacher_off(envs)
                    teacher_on = False
                if u % c.checkpoint_every == 0 or obs is None:
                    obs, infos = envs.reset(seed=_seed(c.seed, self.dist.rank, u, 1))
                    tokens = torch.full((n,), START_TOKEN, dtype=torch.long)
                    masks = torch.zeros(n)
                    hidden = self.model.initial_hidden(n, self.device)
                    teacher = self._teacher(infos)
                    self._start_episodes(n)
                imitating = self._imitating(u)
                beta = self._beta(u) if imitating else 0.0
                hide = imitating and c.imitation.hide_prev_action
                if hide:
                    self._tie_action_embedding()
                    tokens = torch.full_like(tokens, START_TOKEN)
                storage.step = 0
                storage.hidden0.copy_(hidden)
                stats = np.zeros(5)  # episodes, successes, spl, return, length
                self.model.eval()
                t_policy = t_envs = 0.0  # where the collection's time goes
                for _ in range(c.ppo.rollout_steps):
                    t1 = time.perf_counter()
                    image, goal = self.model.prepare(self._policy_obs(obs, infos, gen))
                    d_tokens, d_masks = tokens.to(self.device), masks.to(self.device)
                    actions, logp, values, hidden = self.model.act(
                        image, goal, d_tokens, d_masks, hidden, generator=None
                        if self.device.type != "cpu" else gen)  # fmt: skip
                    actions = actions.cpu()
                    t_policy += time.perf_counter() - t1
                    if imitating:
                        teacher = self._labels(teacher, obs, infos, gen)
                        mix = (torch.rand(n, generator=gen) < beta) & (teacher >= 0)
                        actions = torch.where(mix, teacher, actions)
                    env_actions = self._env_actions(actions, obs, infos, gen)
                    t1 = time.perf_counter()
                    obs, rewards, term, trunc, infos = envs.step(env_actions.numpy())
                    t_envs += time.perf_counter() - t1
                    done = torch.as_tensor(term | trunc)
                    self._after_step(env_actions, done)
                    storage.insert(image, goal, d_tokens, d_masks, actions.to(self.device),
                                   logp, values, torch.as_tensor(rewards, dtype=torch.float32,
                                   device=self.device), done.float().to(self.device),
                                   teacher.to(self.device) if imitating else None)  # fmt: skip
                    teacher = self._teacher(infos)
                    tokens = torch.where(done | hide, torch.full_like(actions, START_TOKEN),
                                         actions + 1)  # fmt: skip
                    masks = (~done).float()
                    for i in np.flatnonzero(done.numpy()):
                        fin, ep = infos[i]["final_info"], infos[i]["episode"]
                        stats += (1, float(fin["success"]), float(fin["spl"]), ep["r"], ep["l"])
                with torch.no_grad():
                    image, goal = self.model.prepare(self._policy_obs(obs, infos, gen))
                    _, _, last_values, _ = self.model.act(
                        image, goal, tokens.to(self.device), masks.to(self.device), hidden,
                        deterministic=True)  # fmt: skip
                storage.compute_returns(last_values, c.ppo.gamma, c.ppo.gae_lambda)
                t_collect = time.perf_counter() - t0
                self.model.train()
                if c.update_threads is not None:
                    torch.set_num_threads(c.update_threads)
                lr = self._set_lr(u, imitating)
                losses = ppo_update(
                    self.model, self.optimizer, storage, c.ppo,
                    policy_coef=0.0 if imitating else 1.0,
                    bc_coef=c.imitation.bc_coef if imitating else 0.0,
                    generator=gen, reduce_grads=self.dist.reduce_grads,
                    epochs=c.imitation.epochs if imitating else None,
                )  # fmt: skip
                if imitating and self.replay is not None:
                    self.replay.add(storage)
                    losses.update(replay_update(
                        self.model, self.optimizer, self.replay,
                        batches=c.imitation.replay_batches,
                        sequences=max(1, n // c.ppo.num_minibatches),
                        max_grad_norm=c.ppo.max_grad_norm, bc_coef=c.imitation.bc_coef,
                        generator=gen, reduce_grads=self.dist.reduce_grads, device=self.device,
                    ))  # fmt: skip
                if c.update_threads is not None:
                    torch.set_num_threads(c.torch_threads or c.update_threads)
                if hide:
                    self._tie_action_embedding()
                stats = np.asarray(self.dist.sum(stats.tolist()))
                window.append(stats)
                self.episodes_done += int(stats[0])
                self.update += 1
                dt = time.perf_counter() - t0
                self.wall_s += dt
                w = np.sum(window, axis=0)
                last = {
                    "update": self.update,
                    "env_steps": self.update * self.steps_per_update,
                    "phase": "imitation" if imitating else "ppo",
                    "beta": round(beta, 4),
                    "lr": lr,
                    "episodes": self.episodes_done,
                    "success": float(w[1] / w[0]) if w[0] else None,
                    "spl": float(w[2] / w[0]) if w[0] else None,
                    "episode_return": float(w[3] / w[0]) if w[0] else None,
                    "episode_length": float(w[4] / w[0]) if w[0] else None,
                    "steps_per_s": self.steps_per_update / dt,
                    "collect_s": t_collect,
                    "collect_policy_s": t_policy,  # prepare + act of the rollout's steps
                    "collect_envs_s": t_envs,  # waiting for the envs to step
                    "update_s": dt - t_collect,
                    "wall_s": self.wall_s,
                    **losses,
                    **self._update_metrics(),
                }
                if self.dist.is_main:
                    with open(self.out / METRICS, "a") as f:
                        f.write(json.dumps(last) + "\n")
                    self._log_tb(writer, last)
                    if bar is not None:
                        bar.update(self.steps_per_update)
                        bar.set_postfix(
                            phase=last["phase"][:3],
                            succ=f"{last['success']:.2f}" if last["success"] is not None else "-",
                            spl=f"{last['spl']:.2f}" if last["spl"] is not None else "-",
                            sps=f"{last['steps_per_s']:.0f}",
                        )
                if self.on_update is not None:
                    self.on_update(last)
                if self.update % c.checkpoint_every == 0 or self.update == self.num_updates:
                    self._save_checkpoint()
                if c.snapshot_every and self.update % c.snapshot_every == 0:
                    self._save_snapshot()
        finally:
            envs.close()
            if bar is not None:
                bar.close()
            if writer is not None:
                writer.close()
        in_sync = self.dist.check_in_sync(self.model)
        if not in_sync:
            raise RuntimeError("DD-PPO processes ended with different weights")
        if self.dist.is_main:
            self._write_weights(self.out / WEIGHTS, in_sync=in_sync)
        return {**last, "in_sync": in_sync, "world_size": self.dist.world_size}

    @torch.no_grad()
    def _tie_action_embedding(self) -> None:
        """Every action's embedding := the start token's (imitation.hide_prev_action): the
        policy is then the same whatever a_{t-1} was, in every checkpoint of the warm start,
        and PPO begins from it unchanged."""
        emb = self.model.action_embedding.weight
        emb.copy_(emb[START_TOKEN].expand_as(emb))

    def _teacher(self, infos: list[dict[str, Any]]) -> torch.Tensor:
        key = "classical_action" if self.config.imitation.teacher == "classical" else (
            "teacher_action")  # fmt: skip
        return torch.tensor([int(i.get(key, -1)) for i in infos], dtype=torch.long)

    def _set_lr(self, update: int, imitating: bool) -> float:
        c = self.config
        lr = c.imitation.lr if imitating else c.ppo.lr
        if c.ppo.linear_lr_decay and not imitating:
            lr *= max(0.0, 1.0 - update / self.num_updates)
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        return lr

    def _writer(self) -> Any:
        if not self.dist.is_main:
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # TensorBoard is optional for the library; metrics.jsonl is not
            return None
        return SummaryWriter(str(self.out / "tb"), purge_step=self.update + 1)

    def _log_tb(self, writer: Any, rec: dict[str, Any]) -> None:
        if writer is None:
            return
        step = rec["env_steps"]
        for k, v in rec.items():
            if isinstance(v, int | float) and not isinstance(v, bool) and k != "env_steps":
                writer.add_scalar(f"train/{k}", v, step)
        writer.flush()
