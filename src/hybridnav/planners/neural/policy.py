"""The neural planner's network: h_t = GRU(h_{t-1}, [v(o_t), e(a_{t-1})]), p(a_t) = π(h_t, G_t).

This is the paper's formulation: the recurrent state integrates what was seen and what was
*done* (the executed previous action, whoever proposed it), and the action distribution and
the value read the state together with the goal vector G_t = (rho, cos phi, sin phi).
Because a_{t-1} enters only as an input, the hybrid agent can feed π^n the classical
planner's actions and keep its state consistent with the path really walked.

Shapes: images (B, C, h, w) float in [0, 1] (RGB / 255 then depth, already resized by
`prepare`); previous-action tokens (B,) long, 0 = start of episode, a + 1 otherwise;
masks (B,) float, 0 where an episode starts (the hidden state is zeroed there);
hidden (num_layers, B, hidden_size). Sequences for PPO are (T, N) in time-major order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.distributions import Categorical

from hybridnav.configs import check_keys
from hybridnav.planners.neural.encoders import ResNetEncoder
from hybridnav.sim.privileged import EGOMAP_KEY

__all__ = ["ActorCritic", "MASKED_LOGIT", "PolicyConfig", "START_TOKEN", "prepare_observations"]

NUM_ACTIONS = 4
STOP = 0  # the action id of STOP (DESIGN.md), which `stop_within` masks
# A masked logit: finite, so that PPO's ratios and the entropy stay finite where an executed
# action was masked, yet its probability is exactly 0 in float32 (exp(-1e4) underflows).
MASKED_LOGIT = -1.0e4
START_TOKEN = 0  # previous-action token at the start of an episode; action a is a + 1
GOAL_KEY = "pointgoal_with_gps_compass"
PROPOSALS_KEY = "proposals"  # (a^c_t, a^n_t), for a switch with `proposals`
ODOMETRY_KEY = "odometry"  # the env sensor: (dx, dz, dyaw) of the last step
CLOCK_KEY = "clock"  # steps taken / the episode's step limit, for a policy with `clock`
MEMORY_KEY = "memory_ring"  # `hybridnav.planners.neural.memory`'s input
_METRES_SCALE, _RADIANS_SCALE = 4.0, 18.0 / math.pi  # one unit: a 0.25 m step, a 10° turn


@dataclass(frozen=True)
class PolicyConfig:
    """The network's shape. `input_size` (h, w): images are area-resized to it first (None:
    the camera's size); the paper's preset uses 128×128 from the 256×256 sim-eval camera,
    as habitat-baselines halves its input. `egomap`: also (or, without rgb and depth, only)
    the privileged Egomap* (`hybridnav.sim.privileged`), resized to `input_size` and stacked
    as one more channel — the switch's ablation inputs. `goal_in_rnn`: also feed an
    embedding of G_t to the GRU, as habitat-baselines' PointNav net does (the paper's formula
    reads G_t in the heads only, the default). The goal's change from step to step then tells
    the state what the agent just did when a_{t-1} is hidden from it (DAgger with
    `imitation.hide_prev_action`). On the CPU preset it did not cure the learner's dithering
    (docs/neural_planner.md); it is kept as an option, not a default.
    `proposals` (switches only; not in the paper): the heads also read the two planners'
    proposals (a^c_t, a^n_t), one-hot beside G_t, so that π^h can refuse one proposal of a
    planner it otherwise trusts (a STOP short of the goal); the paper's π^h sees neither.
    `depth_scan` (not in the paper; 0: off): the nearest depth in each of that many vertical
    strips of the image — a virtual laser scan — embedded beside v(o_t) in the GRU's input.
    Why: a bias-free convolution followed by GroupNorm is blind to the scale of its input,
    so the trunk sees a wall at 0.3 m and one at 3 m alike (exactly so for depth alone,
    `test_depth_scan_sees_what_groupnorm_cannot`); the scan keeps the distances. Depth 0
    (no return: a dark surface's dropout) counts as far, not as touching.
    `odometry` (not in the paper; off by default): how far the last step moved and how far
    it turned, as the robot's odometry measured them (the env's ``odometry`` sensor), join
    G_t. Why: a blocked forward step leaves the image unchanged, and a learner that does not
    see a_{t-1} (`imitation.hide_prev_action`) cannot tell it bumped into something outside
    its 56° view; wheel odometry tells it, as it tells a real robot. Unsigned, so that it
    does not hand back a_{t-1}'s turn direction (the copycat shortcut).
    `memory_ring` (not in the paper; 0: off): that many sectors of the robot's own map of
    what is around it (`hybridnav.planners.neural.memory`: the nearest obstacle mapped in
    each direction, from its depth and odometry), embedded into both the GRU's input and the
    heads. Why: many of a CPU-trained learner's collisions are with what is beside its body,
    out of view; the ring remembers it for the network.
    `stop_within` (not in the paper; 0: off; π^n only): STOP is masked (probability 0, in
    training and at evaluation) wherever the goal sensor reads the goal farther than this, in
    metres. Set it to the success radius (0.2): the sensor's ρ is Euclidean and success is
    geodesic ≤ 0.2 m, so the mask never forbids a STOP that would succeed. Why: a CPU-trained
    π^n with the memory ring gets near the goal, but many of its failures are STOPs short
    of it (docs/neural_planner.md); the classical planner stops by the same sensor.
    `clock` (not in the paper; off by default): the share of the episode's step budget
    already spent (steps taken / max_steps, in [0, 1]) joins G_t — what a robot's clock
    tells it. Why: the classical planner's failures are episodes it wanders through until
    the step limit, and a switch that hands π^n the rest of any episode after half the
    budget (`FallbackSwitch`) beats both planners in world 1 (docs/results.md), a rule
    a switch can only learn if it knows the time. The planners and the switch trainer count
    the steps themselves (`NeuralPlanner`, `NeuralTrainer`), so no env sensor is needed."""

    rgb: bool = True
    depth: bool = True
    egomap: bool = False
    input_size: tuple[int, int] | None = (128, 128)
    base_width: int = 32
    blocks: tuple[int, ...] = (2, 2, 2, 2)
    compressed_size: int = 2048
    visual_size: int = 512
    hidden_size: int = 512
    num_layers: int = 2
    embed_size: int = 32
    head_hidden: int = 128
    goal_in_rnn: bool = False
    proposals: bool = False
    depth_scan: int = 0
    odometry: bool = False
    memory_ring: int = 0
    stop_within: float = 0.0
    clock: bool = False

    def __post_init__(self) -> None:
        if not (self.rgb or self.depth or self.egomap):
            raise ValueError("PolicyConfig needs rgb, depth or egomap as input")
        r = self.stop_within
        if isinstance(r, bool) or not isinstance(r, int | float) or not 0 <= r < math.inf:
            raise ValueError("PolicyConfig.stop_within must be a distance in metres >= 0 "
                             f"(0: STOP is never masked), got {r!r}")  # fmt: skip
        object.__setattr__(self, "stop_within", float(r))
        if not isinstance(self.odometry, bool):
            raise ValueError(f"PolicyConfig.odometry must be true or false, got {self.odometry!r}")
        if not isinstance(self.clock, bool):
            raise ValueError(f"PolicyConfig.clock must be true or false, got {self.clock!r}")
        m = self.memory_ring
        if isinstance(m, bool) or not isinstance(m, int) or m < 0:
            raise ValueError(f"PolicyConfig.memory_ring must be an integer >= 0, got {m!r}")
        if m and not self.depth:
            raise ValueError("PolicyConfig.memory_ring needs the depth input (depth: true)")
        k = self.depth_scan
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ValueError(f"PolicyConfig.depth_scan must be an integer >= 0, got {k!r}")
        if k and not self.depth:
            raise ValueError("PolicyConfig.depth_scan needs the depth input (depth: true)")
        if self.input_size is not None:
            size = tuple(int(v) for v in self.input_size)
            if len(size) != 2 or min(size) < 1:
                raise ValueError(
                    f"PolicyConfig.input_size must be (height, width) >= 1, got {self.input_size}"
                )
            object.__setattr__(self, "input_size", size)
        object.__setattr__(self, "blocks", tuple(int(b) for b in self.blocks))
        for name in (
            "base_width", "compressed_size", "visual_size", "hidden_size", "num_layers",
            "embed_size",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"PolicyConfig.{name} must be an integer >= 1, got {v!r}")
        if isinstance(self.head_hidden, bool) or not isinstance(self.head_hidden, int) or (
            self.head_hidden < 0
        ):
            raise ValueError("PolicyConfig.head_hidden must be an integer >= 0 (0: linear heads)")

    @property
    def channels(self) -> int:
        return 3 * self.rgb + self.depth + self.egomap

    @property
    def goal_size(self) -> int:
        """The width of the vector beside the image: G_t, the proposals' one-hots, the
        odometry, the clock, the memory ring (last)."""
        return (3 + 2 * NUM_ACTIONS * self.proposals + 2 * self.odometry + self.clock
                + self.memory_ring)  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["blocks"] = list(self.blocks)
        d["input_size"] = None if self.input_size is None else list(self.input_size)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PolicyConfig:
        d = check_keys(cls, d, "policy")
        for k in ("blocks", "input_size"):
            if d.get(k) is not None:
                d[k] = tuple(d[k])
        return cls(**d)


def _area_resize(image: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``F.interpolate(image, size, mode="area")``, bit for bit; where the size divides the
    image's, as the average pool it then is, which runs faster on CPU (the per-step
    resize of 256x256 frames was a large share of a sim-eval training step)."""
    (h, w), (th, tw) = image.shape[-2:], size
    if th > 0 and tw > 0 and h % th == 0 and w % tw == 0:
        return F.avg_pool2d(image, (h // th, w // tw))
    return F.interpolate(image, size=size, mode="area")


# An image part the env has already averaged to the network's input size (the trainer's
# envs do it in their worker processes: `hybridnav.planners.neural.images.PolicyImages`).
SMALL_KEYS = {"rgb": "rgb_small", "depth": "depth_small"}


def image_part(
    obs: Mapping[str, Any], name: str, size: tuple[int, int] | None,
    device: torch.device | str = "cpu",
) -> torch.Tensor:  # fmt: skip
    """One image part ("rgb" or "depth") of batched observations as the network reads it:
    (B, c, h, w) float32, rgb in [0, 1], area-averaged to `size` (None: as rendered). Read
    from ``obs[SMALL_KEYS[name]]`` where an env has done this already (the same bits: the
    average is per image), else computed from the raw sensor."""
    small = obs.get(SMALL_KEYS[name]) if size is not None else None
    if small is not None:
        x = torch.as_tensor(np.asarray(small), device=device, dtype=torch.float32)
        if tuple(x.shape[-2:]) != tuple(size):
            raise ValueError(f"obs[{SMALL_KEYS[name]!r}] is {tuple(x.shape[-2:])}, the network "
                             f"reads {tuple(size)}: the env's PolicyImages has another size")
        return x
    if name not in obs:
        raise KeyError(f"the policy needs the {name!r} sensor; add it to the env's sensors")
    if name == "rgb":
        rgb = torch.as_tensor(np.asarray(obs["rgb"]), device=device)
        x = rgb.permute(0, 3, 1, 2).contiguous().float().div_(255.0)
    else:
        depth = torch.as_tensor(np.asarray(obs["depth"]), device=device, dtype=torch.float32)
        if depth.ndim == 3:
            depth = depth[..., None]
        x = depth.permute(0, 3, 1, 2).contiguous()
    if size is not None and tuple(x.shape[-2:]) != tuple(size):
        # each part on its own: the pool is per channel, and the concatenation then copies
        # 16x fewer values
        x = _area_resize(x, size)
    return x


def prepare_observations(
    obs: Mapping[str, Any], config: PolicyConfig, device: torch.device | str = "cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched env observations -> (images (B, C, h, w) float32, goal (B, 3) float32).

    `obs` holds numpy arrays or tensors with a leading batch axis: ``rgb`` (B, H, W, 3) uint8,
    ``depth`` (B, H, W, 1) normalised to [0, 1], ``pointgoal_with_gps_compass`` (B, 2).
    Images are area-averaged to `config.input_size` (an exact mean when the size divides).
    """
    size = config.input_size
    parts = [image_part(obs, name, size, device)
             for name, on in (("rgb", config.rgb), ("depth", config.depth)) if on]  # fmt: skip
    if parts:
        image = parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)
        # after the resize, fewer values to check: a NaN or inf pixel leaves its mean NaN
        # or inf
        if not torch.isfinite(image).all():
            raise ValueError("observation images contain NaN or inf; check the depth sensor")
        size = tuple(image.shape[-2:])
    if config.egomap:
        if EGOMAP_KEY not in obs:
            raise KeyError(f"the policy needs the {EGOMAP_KEY!r} input (Egomap*); wrap the env "
                           "in hybridnav.sim.privileged.PrivilegedEgomap")  # fmt: skip
        m = torch.as_tensor(np.asarray(obs[EGOMAP_KEY]), device=device, dtype=torch.float32)
        m = m.permute(0, 3, 1, 2)
        if size is not None and tuple(m.shape[-2:]) != size:
            m = F.interpolate(m, size=size, mode="area")
        image = m if not parts else torch.cat([image, m], dim=1)
    if GOAL_KEY not in obs:
        raise KeyError(f"the policy needs the {GOAL_KEY!r} sensor; add it to the env's sensors")
    g = torch.as_tensor(np.asarray(obs[GOAL_KEY]), device=device, dtype=torch.float32)
    goal = torch.stack([g[:, 0], torch.cos(g[:, 1]), torch.sin(g[:, 1])], dim=1)
    if config.proposals:
        if PROPOSALS_KEY not in obs:
            raise KeyError(f"this switch reads the planners' proposals: give obs[{PROPOSALS_KEY!r}]"
                           " = (a_c, a_n) (the hybrid agent and its trainer do)")  # fmt: skip
        p = torch.as_tensor(np.asarray(obs[PROPOSALS_KEY]), device=device, dtype=torch.long)
        hot = F.one_hot(p.view(-1, 2), NUM_ACTIONS).to(torch.float32).flatten(1)
        goal = torch.cat([goal, hot], dim=1)
    if config.odometry:
        if ODOMETRY_KEY not in obs:
            raise KeyError(f"the policy reads the {ODOMETRY_KEY!r} sensor; add it to the env's "
                           "sensors")  # fmt: skip
        odo = torch.as_tensor(np.asarray(obs[ODOMETRY_KEY]), device=device, dtype=torch.float32)
        odo = odo.view(-1, 3)
        moved = torch.hypot(odo[:, 0], odo[:, 1]) * _METRES_SCALE
        turned = odo[:, 2].abs() * _RADIANS_SCALE
        goal = torch.cat([goal, moved[:, None], turned[:, None]], dim=1)
    if config.clock:
        if CLOCK_KEY not in obs:
            raise KeyError(f"the policy reads the {CLOCK_KEY!r} input (steps taken / max_steps); "
                           f"NeuralPlanner and the trainers count it, or give obs[{CLOCK_KEY!r}]")
        clock = torch.as_tensor(np.asarray(obs[CLOCK_KEY]), device=device, dtype=torch.float32)
        clock = clock.reshape(-1, 1)
        if not torch.isfinite(clock).all():
            raise ValueError(f"obs[{CLOCK_KEY!r}] contains NaN or inf")
        goal = torch.cat([goal, clock], dim=1)
    if config.memory_ring:
        if MEMORY_KEY not in obs:
            raise KeyError(f"the policy reads the {MEMORY_KEY!r} input; wrap the env in "
                           "hybridnav.planners.neural.memory.MemoryRingSensor (NeuralPlanner "
                           "keeps its own ring)")  # fmt: skip
        ring = torch.as_tensor(np.asarray(obs[MEMORY_KEY]), device=device, dtype=torch.float32)
        ring = ring.reshape(-1, config.memory_ring)
        if not torch.isfinite(ring).all():
            raise ValueError(f"obs[{MEMORY_KEY!r}] contains NaN or inf")
        goal = torch.cat([goal, ring], dim=1)
    return image.contiguous(), goal


def _head(in_size: int, hidden: int, out: int, gain: float) -> nn.Module:
    last = nn.Linear(hidden if hidden else in_size, out)
    nn.init.orthogonal_(last.weight, gain=gain)
    nn.init.zeros_(last.bias)
    if not hidden:
        return last
    first = nn.Linear(in_size, hidden)
    nn.init.orthogonal_(first.weight, gain=math.sqrt(2))
    nn.init.zeros_(first.bias)
    return nn.Sequential(first, nn.ReLU(), last)


class ActorCritic(nn.Module):
    """v (ResNet) -> GRU over [v, e(a_{t-1})] -> actor and critic heads on [h_t, e(G_t)]."""

    def __init__(
        self, config: PolicyConfig, camera_hw: tuple[int, int], num_actions: int = NUM_ACTIONS
    ) -> None:
        super().__init__()
        if config.stop_within and num_actions != NUM_ACTIONS:
            raise ValueError(f"PolicyConfig.stop_within masks π^n's STOP; this network has "
                             f"{num_actions} outputs (a switch), set it to 0")  # fmt: skip
        self.config = config
        self.num_actions = num_actions
        self.camera_hw = (int(camera_hw[0]), int(camera_hw[1]))
        h, w = config.input_size or self.camera_hw
        self.visual = ResNetEncoder(
            (config.channels, h, w),
            base_width=config.base_width,
            blocks=config.blocks,
            compressed_size=config.compressed_size,
            output_size=config.visual_size,
        )
        self.action_embedding = nn.Embedding(num_actions + 1, config.embed_size)
        self.goal_embedding = nn.Linear(config.goal_size, config.embed_size)
        rnn_in = config.visual_size + config.embed_size
        self.scan_embedding = None
        if config.depth_scan:
            if config.depth_scan > w:
                raise ValueError(f"PolicyConfig.depth_scan ({config.depth_scan}) is more strips "
                                 f"than the image is wide ({w} pixels)")  # fmt: skip
            self.scan_embedding = nn.Sequential(
                nn.Linear(config.depth_scan, config.embed_size), nn.ReLU()
            )
            rnn_in += config.embed_size
        self.ring_embedding = None
        head_extra = 0
        if config.memory_ring:
            self.ring_embedding = nn.Sequential(
                nn.Linear(config.memory_ring, config.embed_size), nn.ReLU()
            )
            rnn_in += config.embed_size
            head_extra = config.embed_size
        self.rnn_goal_embedding = None
        if config.goal_in_rnn:
            self.rnn_goal_embedding = nn.Linear(config.goal_size, config.embed_size)
            rnn_in += config.embed_size
        self.rnn = nn.GRU(rnn_in, config.hidden_size, num_layers=config.num_layers)
        for name, p in self.rnn.named_parameters():
            if "weight" in name:
                nn.init.orthogonal_(p)
            else:
                nn.init.zeros_(p)
        head_in = config.hidden_size + config.embed_size + head_extra
        self.actor = _head(head_in, config.head_hidden, num_actions, gain=0.01)
        self.critic = _head(head_in, config.head_hidden, 1, gain=1.0)

    # -- pieces ---------------------------------------------------------------------------------
    def initial_hidden(self, batch: int, device: torch.device | str = "cpu") -> torch.Tensor:
        return torch.zeros(self.config.num_layers, batch, self.config.hidden_size, device=device)

    def prepare(self, obs: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        return prepare_observations(obs, self.config, next(self.parameters()).device)

    def _recurrent(
        self,
        x: torch.Tensor,  # (T, N, D)
        masks: torch.Tensor,  # (T, N)
        hidden: torch.Tensor,  # (L, N, H)
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the GRU over a (T, N) sequence, zeroing each env's state where its mask is 0.

        The sequence is cut at the steps where any env starts an episode, so that cuDNN /
        MKL run whole chunks; the outputs equal a step-by-step loop."""
        t_len = x.shape[0]
        starts = (masks[1:] == 0).any(dim=1).nonzero().flatten().add(1).tolist()
        bounds = [0, *starts, t_len]
        outs = []
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            hidden = hidden * masks[a].view(1, -1, 1)
            out, hidden = self.rnn(x[a:b], hidden)
            outs.append(out)
        return torch.cat(outs, dim=0), hidden

    def depth_scan(self, image: torch.Tensor) -> torch.Tensor:
        """(N, depth_scan): the nearest normalised depth in each vertical strip of the
        prepared images (N, C, h, w); 0 (no return) reads as 1 (far)."""
        d = image[:, 3 * self.config.rgb]
        d = torch.where(d > 0, d, torch.ones_like(d))
        return -F.adaptive_max_pool2d(-d[:, None], (1, self.config.depth_scan)).flatten(1)

    def _ring(self, goal: torch.Tensor) -> torch.Tensor:
        """The memory ring's embedding, from the last entries of the goal vector."""
        return self.ring_embedding(goal[..., -self.config.memory_ring :])

    def _heads(self, h: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        parts = [h, self.goal_embedding(goal)]
        if self.ring_embedding is not None:
            parts.append(self._ring(goal))
        z = torch.cat(parts, dim=-1)
        logits = self.actor(z)
        if self.config.stop_within:
            far = goal[..., :1] > self.config.stop_within  # goal[..., 0]: ρ in metres
            stop = logits[..., STOP : STOP + 1].masked_fill(far, MASKED_LOGIT)
            logits = torch.cat([logits[..., :STOP], stop, logits[..., STOP + 1 :]], dim=-1)
        return logits, self.critic(z).squeeze(-1)

    # -- the two ways PPO calls it --------------------------------------------------------------
    def forward(
        self,
        image: torch.Tensor,  # (T*N, C, h, w)
        goal: torch.Tensor,  # (T*N, goal_size)
        prev_tokens: torch.Tensor,  # (T, N)
        masks: torch.Tensor,  # (T, N)
        hidden: torch.Tensor,  # (L, N, H)
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Logits (T, N, A), values (T, N) and the final hidden state for a sequence."""
        t_len, n = prev_tokens.shape
        v = self.visual(image).view(t_len, n, -1)
        goal = goal.view(t_len, n, -1)
        parts = [v, self.action_embedding(prev_tokens)]
        if self.scan_embedding is not None:
            parts.append(self.scan_embedding(self.depth_scan(image)).view(t_len, n, -1))
        if self.ring_embedding is not None:
            parts.append(self._ring(goal))
        if self.rnn_goal_embedding is not None:
            parts.append(self.rnn_goal_embedding(goal))
        h, hidden = self._recurrent(torch.cat(parts, dim=-1), masks, hidden)
        logits, values = self._heads(h, goal)
        return logits, values, hidden

    @torch.no_grad()
    def act(
        self,
        image: torch.Tensor,
        goal: torch.Tensor,
        prev_tokens: torch.Tensor,  # (N,)
        masks: torch.Tensor,  # (N,)
        hidden: torch.Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step for N envs: (actions (N,), log-probs (N,), values (N,), new hidden)."""
        logits, values, hidden = self(image, goal, prev_tokens[None], masks[None], hidden)
        logits, values = logits[0], values[0]
        if deterministic:
            actions = logits.argmax(dim=-1)
        else:
            probs = torch.softmax(logits, dim=-1)
            actions = torch.multinomial(probs, 1, generator=generator).squeeze(-1)
        logp = torch.log_softmax(logits, dim=-1).gather(-1, actions[:, None]).squeeze(-1)
        return actions, logp, values, hidden

    def evaluate_actions(
        self,
        image: torch.Tensor,
        goal: torch.Tensor,
        prev_tokens: torch.Tensor,
        masks: torch.Tensor,
        hidden: torch.Tensor,
        actions: torch.Tensor,  # (T, N)
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(log-probs (T, N), values (T, N), entropy (T, N), logits (T, N, A)) of `actions`."""
        logits, values, _ = self(image, goal, prev_tokens, masks, hidden)
        dist = Categorical(logits=logits)
        return dist.log_prob(actions), values, dist.entropy(), logits


def count_parameters(module: nn.Module, names: Sequence[str] | None = None) -> int:
    """Number of parameters of `module` (or of its named children)."""
    mods = [module] if names is None else [getattr(module, n) for n in names]
    return sum(p.numel() for m in mods for p in m.parameters())
