"""DAgger's aggregated dataset: the labelled rollouts of the warm start, kept and replayed.

DAgger (Ross et al. 2011) trains on every state the learner has visited so far, not on the
last rollout only. Trained on the fresh rollout alone (2 epochs, 2 minibatches), a 600k-step
warm start made about 4,700 gradient steps and each label was used twice, which left the
CPU learner far from its teacher (issue 5). This buffer keeps the last `capacity` env steps
as whole (T,) sequences of one env, with the recurrent state they started from, so that a
minibatch replays the GRU as PPO's do. The stored state was computed by an older network
(R2D2's "stored state"); over a 64-step sequence that matters for its first steps only.

Images are kept as uint8 (round(255·x)): the prepared inputs are in [0, 1], and a step of
1/255 (4 cm of depth at 10 m) is well below what the learner resolves, at a quarter of the
memory of float32 — 64k steps of 4×60×80 take 1.2 GB.
"""

from __future__ import annotations

from pathlib import Path

import torch

from hybridnav.rl.rollouts import Minibatch, RolloutStorage

__all__ = ["SequenceReplay"]

_FIELDS = ("image", "goal", "prev_tokens", "masks", "hidden0", "teacher")


class SequenceReplay:
    """A FIFO of labelled env sequences: `add(storage)` after a rollout, `sample(n)` to train."""

    def __init__(
        self,
        capacity_steps: int,
        seq_len: int,
        image_shape: tuple[int, ...],
        hidden_shape: tuple[int, int],  # (num_layers, hidden_size)
        goal_size: int = 3,
    ) -> None:
        if seq_len < 1 or capacity_steps < seq_len:
            raise ValueError(
                f"replay of {capacity_steps} steps cannot hold one sequence of {seq_len} steps; "
                f"raise imitation.replay_steps to at least ppo.rollout_steps"
            )
        self.capacity = capacity_steps // seq_len  # sequences
        self.seq_len = seq_len
        c, t = self.capacity, seq_len
        self.image = torch.zeros(c, t, *image_shape, dtype=torch.uint8)
        self.goal = torch.zeros(c, t, goal_size)
        self.prev_tokens = torch.zeros(c, t, dtype=torch.long)
        self.masks = torch.zeros(c, t)
        self.hidden0 = torch.zeros(c, *hidden_shape)
        self.teacher = torch.full((c, t), -1, dtype=torch.long)
        self.size = 0  # sequences held
        self.next = 0  # the slot written next

    def __len__(self) -> int:
        return self.size * self.seq_len

    def add(self, storage: RolloutStorage) -> None:
        """Append each env's sequence of a full rollout (the oldest ones make room)."""
        if storage.steps != self.seq_len:
            raise ValueError(f"rollout of {storage.steps} steps, replay holds {self.seq_len}")
        for i in range(storage.num_envs):
            k = self.next
            self.image[k] = storage.image[:, i].mul(255).round_().clamp_(0, 255).to(torch.uint8)
            self.goal[k] = storage.goal[:, i]
            self.prev_tokens[k] = storage.prev_tokens[:, i]
            self.masks[k] = storage.masks[:, i]
            self.hidden0[k] = storage.hidden0[:, i]
            self.teacher[k] = storage.teacher[:, i]
            self.next = (k + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def sample(
        self, n: int, generator: torch.Generator | None = None,
        device: torch.device | str = "cpu",
    ) -> Minibatch:  # fmt: skip
        """`n` sequences drawn uniformly (with replacement), time-major like PPO's minibatch;
        the fields PPO alone needs (log-probs, values, returns) are zeros."""
        if self.size == 0:
            raise RuntimeError("the replay is empty; add a rollout first")
        idx = torch.randint(self.size, (n,), generator=generator)
        t = self.seq_len
        image = self.image[idx].transpose(0, 1).float().div_(255.0)  # (T, n, C, h, w)
        zeros = torch.zeros(t, n, device=device)
        return Minibatch(
            image=image.reshape(t * n, *image.shape[2:]).to(device),
            goal=self.goal[idx].transpose(0, 1).reshape(t * n, -1).to(device),
            prev_tokens=self.prev_tokens[idx].T.to(device),
            masks=self.masks[idx].T.to(device),
            hidden0=self.hidden0[idx].transpose(0, 1).contiguous().to(device),
            actions=torch.zeros(t, n, dtype=torch.long, device=device),
            logp=zeros, values=zeros, advantages=zeros, returns=zeros,
            teacher=self.teacher[idx].T.to(device),
        )  # fmt: skip

    # -- with the checkpoint, so that a resumed warm start replays what it would have -----------
    def state_dict(self) -> dict[str, torch.Tensor | int]:
        s = self.size
        return {**{f: getattr(self, f)[:s].clone() for f in _FIELDS}, "size": s,
                "next": self.next}  # fmt: skip

    def load_state_dict(self, state: dict[str, torch.Tensor | int], source: Path | str) -> None:
        s = int(state["size"])
        if s > self.capacity or tuple(state["image"].shape[1:]) != tuple(self.image.shape[1:]):
            raise ValueError(f"{source}: the replay does not fit this config's sizes; resume "
                             "with the run's own config")  # fmt: skip
        for f in _FIELDS:
            getattr(self, f)[:s] = state[f]
        self.size, self.next = s, int(state["next"])
