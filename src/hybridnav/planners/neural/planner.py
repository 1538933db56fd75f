"""NeuralPlanner: the trained ActorCritic behind the Planner protocol (reset / act / observe).

`act(obs)` advances the recurrent state with the current observation and the previous
*executed* action, and samples (or, if deterministic, takes the most likely) action;
`observe(a)` records the action really executed, which becomes the next step's a_{t-1}. In
the hybrid agent that is often the classical planner's action: the state then follows the
path really walked, exactly as if the network had chosen it.
"""

from __future__ import annotations

import math
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from hybridnav.planners.base import Observation
from hybridnav.planners.neural.memory import MemoryRing
from hybridnav.planners.neural.policy import CLOCK_KEY, MEMORY_KEY, START_TOKEN, ActorCritic
from hybridnav.planners.neural.weights import load_weights
from hybridnav.sim.episodes import Episode

if TYPE_CHECKING:
    from hybridnav.sim.env import PointNavEnv
    from hybridnav.sim.render import CameraSpec

__all__ = ["NeuralPlanner"]


class NeuralPlanner:
    """A Planner around an ActorCritic (one env, batch of one).

    deterministic: take argmax actions instead of sampling (sampling is what it was trained
    with and is the default). temperature: sample from softmax(logits / T) (not in the
    paper; 1, the trained policy, by default): below 1 it sharpens the policy towards its
    argmax while still sampling, so it can get off a wall that the argmax pushes into.
    seed: the sampling stream, re-derived per episode from (seed, episode id) so an
    episode's actions do not depend on what ran before it.
    A network that reads the memory ring (`PolicyConfig.memory_ring`) gets it from a
    `MemoryRing` this planner keeps, when the observation does not carry one; `for_env`
    builds it for the env's camera and depth range (else see `attach_ring`). A network that
    reads the clock (`PolicyConfig.clock`) gets steps taken / `max_steps` counted here
    (`for_env` takes the env's step limit).
    """

    def __init__(
        self,
        model: ActorCritic,
        *,
        deterministic: bool = False,
        seed: int = 0,
        info: dict[str, Any] | None = None,
        max_steps: int = 500,
        temperature: float = 1.0,
    ) -> None:
        if isinstance(temperature, bool) or not isinstance(temperature, int | float) or not (
            math.isfinite(temperature) and temperature > 0
        ):
            raise ValueError(f"temperature must be a number > 0, got {temperature!r} (1: the "
                             "trained policy; --deterministic for its argmax)")
        self.temperature = float(temperature)
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be an integer >= 1, got {max_steps!r}")
        self.max_steps = max_steps
        self.model = model.eval()
        self.deterministic = bool(deterministic)
        self.seed = int(seed)
        self.info = info or {}
        self._device = next(model.parameters()).device
        self._generator = torch.Generator(device=self._device)
        self.ring: MemoryRing | None = None
        self.reset()

    def attach_ring(self, camera: CameraSpec, min_depth: float, max_depth: float,
                    forward_step: float) -> None:  # fmt: skip
        """Keep the network's memory ring here, for this camera and depth range."""
        sectors = self.model.config.memory_ring
        if sectors:
            self.ring = MemoryRing(camera, sectors, min_depth=min_depth, max_depth=max_depth,
                                   forward_step=forward_step)  # fmt: skip

    @classmethod
    def from_weights(cls, path: str | Path, **kwargs: Any) -> NeuralPlanner:
        model, info = load_weights(path)
        return cls(model, info=info, **kwargs)

    @classmethod
    def for_env(cls, env: PointNavEnv, weights: str | Path, **kwargs: Any) -> NeuralPlanner:
        """The planner for `env`, refusing a camera or depth range other than the one the
        network was trained with (a silent domain shift would give wrong numbers)."""
        planner = cls.from_weights(weights, **kwargs)
        cam, trained = env.camera, planner.info.get("camera", {})
        if trained and not math.isclose(float(trained["hfov_deg"]), cam.hfov_deg, abs_tol=0.5):
            raise ValueError(
                f"weights {weights} were trained with a {trained['hfov_deg']}° camera but the "
                f"env's camera has {cam.hfov_deg}°; evaluate with the training camera "
                f"(--camera) or retrain"
            )
        if trained and {"width", "height"} <= set(trained):
            want = float(trained["height"]) / float(trained["width"])
            have = cam.height / cam.width
            if abs(have / want - 1.0) > 0.02:  # the same hfov, another vertical field of view
                half = math.tan(math.radians(cam.hfov_deg) / 2)
                vf, vt = (math.degrees(2 * math.atan(half * r)) for r in (have, want))
                raise ValueError(
                    f"weights {weights} were trained on {trained['width']}x{trained['height']} "
                    f"images but the env's camera is {cam.width}x{cam.height} (vertical field "
                    f"of view {vf:.0f}° against {vt:.0f}°); evaluate with the training "
                    "camera's aspect ratio (--camera) or retrain"
                )
        max_depth = planner.info.get("env", {}).get("max_depth")
        if max_depth is not None and not math.isclose(max_depth, env.config.max_depth):
            raise ValueError(
                f"weights {weights} saw depth normalised over 0–{max_depth} m but the env's "
                f"max_depth is {env.config.max_depth} m; use the same max_depth"
            )
        cfg = env.config
        planner.attach_ring(env.camera, cfg.min_depth, cfg.max_depth, cfg.forward_step)
        planner.max_steps = cfg.max_steps
        return planner

    # -- Planner protocol ---------------------------------------------------------------------
    def reset(self, episode: Episode | None = None) -> None:
        self.hidden = self.model.initial_hidden(1, self._device)
        self._prev_token = START_TOKEN
        self._mask = 0.0
        self._pending = False
        self._steps = 0  # executed steps of this episode (the clock input)
        key = zlib.crc32(str(getattr(episode, "episode_id", "")).encode())
        ss = np.random.SeedSequence(entropy=self.seed, spawn_key=(key,))
        self._generator.manual_seed(int(ss.generate_state(1, np.uint32)[0]))
        self.last_probs: np.ndarray | None = None
        self.last_value: float | None = None
        if self.ring is not None:
            self.ring.reset()

    def act(self, obs: Observation) -> int:
        if self._pending:
            raise RuntimeError("NeuralPlanner.act called twice without observe(executed_action)")
        batch = {k: np.asarray(v)[None] for k, v in obs.items()}
        if self.model.config.memory_ring and MEMORY_KEY not in obs:
            batch[MEMORY_KEY] = self._ring_reading(obs)[None]
        if self.model.config.clock and CLOCK_KEY not in obs:
            batch[CLOCK_KEY] = np.array([[self._steps / self.max_steps]], np.float32)
        image, goal = self.model.prepare(batch)
        with torch.no_grad():
            logits, values, self.hidden = self.model(
                image,
                goal,
                torch.tensor([[self._prev_token]], device=self._device),
                torch.tensor([[self._mask]], device=self._device),
                self.hidden,
            )
            logits = logits[0, 0]
            if self.temperature != 1.0:
                logits = logits / self.temperature
            probs = torch.softmax(logits, dim=-1)
            if self.deterministic:
                action = int(probs.argmax())
            else:
                action = int(torch.multinomial(probs, 1, generator=self._generator))
        self.last_probs = probs.cpu().numpy()
        self.last_value = float(values[0, 0])
        self._pending = True
        return action

    def observe(self, executed_action: int) -> None:
        a = int(executed_action)
        if not 0 <= a < self.model.num_actions:
            raise ValueError(f"executed_action must be an action id 0..3, got {executed_action!r}")
        self._prev_token = a + 1
        self._mask = 1.0
        self._pending = False
        self._steps += 1
        if self.ring is not None:
            self.ring.observe(a)

    def _ring_reading(self, obs: Observation) -> np.ndarray:
        if self.ring is None:
            raise ValueError("this network reads a memory ring: build the planner with "
                             "NeuralPlanner.for_env(env, weights), or call attach_ring")
        for key in ("depth", "odometry"):
            if key not in obs:
                raise KeyError(f"the memory ring needs the {key!r} sensor; add it to the env's "
                               "sensors")  # fmt: skip
        first = self._mask == 0.0  # no step since the episode began: no odometry yet
        return self.ring.update(obs["depth"], None if first else obs["odometry"])
