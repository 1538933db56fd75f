"""Rollout storage for recurrent PPO: T steps of N envs, GAE, minibatches of whole sequences.

Layout (time-major, as the GRU wants it): step t of env i is row [t, i]. What is stored at
row t is what the policy saw and did at step t: the prepared image and goal, the previous
action token and the mask (0 where step t starts an episode), the action, its log-prob and
value, then the reward and `done` of the step. `hidden0` is each env's recurrent state
before step 0, which is all a minibatch of whole env sequences needs to replay the GRU.

GAE (Schulman et al. 2016) with the episode boundaries: a done step does not bootstrap from
the next one. The trainer passes a time-limit truncation as done too (as habitat-baselines
does), so a truncated episode's last step does not bootstrap either; `last_values` only
closes the rollout's open episodes.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch

__all__ = ["Minibatch", "RolloutStorage", "compute_gae"]


def compute_gae(
    rewards: torch.Tensor,  # (T, N)
    values: torch.Tensor,  # (T, N)
    dones: torch.Tensor,  # (T, N) 1.0 where the step ended its episode
    last_values: torch.Tensor,  # (N,) value of the observation after step T-1
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(advantages, returns), both (T, N): A_t = Σ (γλ)^k δ_{t+k}, δ_t = r_t + γ V_{t+1} (1 -
    done_t) - V_t; returns = A + V."""
    t_len = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    gae = torch.zeros_like(last_values)
    for t in reversed(range(t_len)):
        next_v = last_values if t == t_len - 1 else values[t + 1]
        keep = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_v * keep - values[t]
        gae = delta + gamma * lam * keep * gae
        adv[t] = gae
    return adv, adv + values


@dataclass
class Minibatch:
    """Whole sequences of a subset of envs: (T, n) rows, images flattened to (T*n, C, h, w)."""

    image: torch.Tensor
    goal: torch.Tensor
    prev_tokens: torch.Tensor
    masks: torch.Tensor
    hidden0: torch.Tensor
    actions: torch.Tensor
    logp: torch.Tensor
    values: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    teacher: torch.Tensor


class RolloutStorage:
    """Fixed-size buffers for one rollout of `steps` × `num_envs`."""

    def __init__(
        self,
        steps: int,
        num_envs: int,
        image_shape: tuple[int, ...],
        hidden_shape: tuple[int, int],  # (num_layers, hidden_size)
        device: torch.device | str = "cpu",
        goal_size: int = 3,
    ) -> None:
        t, n = steps, num_envs
        self.steps, self.num_envs = t, n
        z = lambda *s, dt=torch.float32: torch.zeros(*s, dtype=dt, device=device)  # noqa: E731
        self.image = z(t, n, *image_shape)
        self.goal = z(t, n, goal_size)
        self.prev_tokens = z(t, n, dt=torch.long)
        self.masks = z(t, n)
        self.hidden0 = z(hidden_shape[0], n, hidden_shape[1])
        self.actions = z(t, n, dt=torch.long)
        self.logp = z(t, n)
        self.values = z(t, n)
        self.rewards = z(t, n)
        self.dones = z(t, n)
        self.teacher = torch.full((t, n), -1, dtype=torch.long, device=device)
        self.advantages = z(t, n)
        self.returns = z(t, n)
        self.step = 0

    def insert(
        self,
        image: torch.Tensor,
        goal: torch.Tensor,
        prev_tokens: torch.Tensor,
        masks: torch.Tensor,
        actions: torch.Tensor,
        logp: torch.Tensor,
        values: torch.Tensor,
        rewards: torch.Tensor,
        dones: torch.Tensor,
        teacher: torch.Tensor | None = None,
    ) -> None:
        t = self.step
        if t >= self.steps:
            raise RuntimeError("RolloutStorage is full; call compute_returns and start a new one")
        self.image[t] = image
        self.goal[t] = goal
        self.prev_tokens[t] = prev_tokens
        self.masks[t] = masks
        self.actions[t] = actions
        self.logp[t] = logp
        self.values[t] = values
        self.rewards[t] = rewards
        self.dones[t] = dones
        if teacher is not None:
            self.teacher[t] = teacher
        self.step += 1

    def compute_returns(self, last_values: torch.Tensor, gamma: float, lam: float) -> None:
        if self.step != self.steps:
            raise RuntimeError(f"rollout has {self.step} of {self.steps} steps")
        self.advantages, self.returns = compute_gae(
            self.rewards, self.values, self.dones, last_values, gamma, lam
        )

    def minibatches(
        self, num_minibatches: int, generator: torch.Generator | None = None
    ) -> Iterator[Minibatch]:
        """Split the envs into `num_minibatches` random groups; each is whole sequences."""
        n = self.num_envs
        if not 1 <= num_minibatches <= n:
            raise ValueError(f"num_minibatches must be in 1..num_envs ({n}), got {num_minibatches}")
        perm = torch.randperm(n, generator=generator)
        for idx in perm.chunk(num_minibatches):
            t = self.steps
            yield Minibatch(
                image=self.image[:, idx].reshape(t * len(idx), *self.image.shape[2:]),
                goal=self.goal[:, idx].reshape(t * len(idx), self.goal.shape[-1]),
                prev_tokens=self.prev_tokens[:, idx],
                masks=self.masks[:, idx],
                hidden0=self.hidden0[:, idx],
                actions=self.actions[:, idx],
                logp=self.logp[:, idx],
                values=self.values[:, idx],
                advantages=self.advantages[:, idx],
                returns=self.returns[:, idx],
                teacher=self.teacher[:, idx],
            )
