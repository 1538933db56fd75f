"""Recurrent PPO (Schulman et al. 2017) with an optional imitation term, one update at a time.

`ppo_update` reads top to bottom like CleanRL's loop body: for each epoch, for each
minibatch of whole env sequences, replay the GRU from the stored hidden state, then

    loss = -min(r·A, clip(r, 1±ε)·A) + c_v·value_loss - c_e·entropy + c_bc·CE(teacher)

with r the probability ratio to the acting policy, A the normalised GAE advantage, and the
value loss clipped as in habitat-baselines. The imitation term (cross-entropy to the
teacher's actions where the rollout has them) is what the DAgger warm start trains with
(`policy_coef=0` there: no policy gradient, the critic still learns the returns, so PPO
starts with a value function that fits the warm-started policy).

Gradients go through `reduce_grads` before the step: identity on one process, the
all-reduce mean of DD-PPO on many.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from hybridnav.configs import check_keys
from hybridnav.planners.neural.policy import MASKED_LOGIT
from hybridnav.rl.replay import SequenceReplay
from hybridnav.rl.rollouts import RolloutStorage

__all__ = ["PPOConfig", "ppo_update", "replay_update"]


def _labelled(teacher: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
    """Where the teacher gave a label the policy may take: a label the policy masks (a STOP
    farther than `policy.stop_within`, from a teacher that stops by another rule) would add
    a constant 1e4 to the loss and teach nothing, so it is left out."""
    has = teacher >= 0
    own = logits.gather(-1, teacher.clamp(min=0)[..., None]).squeeze(-1)
    return has & (own > MASKED_LOGIT / 2)


@dataclass(frozen=True)
class PPOConfig:
    """habitat-baselines' PointNav PPO defaults."""

    rollout_steps: int = 128
    epochs: int = 4
    num_minibatches: int = 2
    lr: float = 2.5e-4
    eps: float = 1e-5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    value_coef: float = 0.5
    entropy_coef: float = 0.01
    max_grad_norm: float = 0.5
    clip_value_loss: bool = True
    normalize_advantages: bool = True
    linear_lr_decay: bool = False

    def __post_init__(self) -> None:
        for name in ("rollout_steps", "epochs", "num_minibatches"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ppo.{name} must be an integer >= 1, got {v!r}")
        for name in ("lr", "eps", "clip", "max_grad_norm"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not v > 0:
                raise ValueError(f"ppo.{name} must be a number > 0, got {v!r}")
        for name in ("gamma", "gae_lambda"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not 0 <= v <= 1:
                raise ValueError(f"ppo.{name} must lie in [0, 1], got {v!r}")
        for name in ("value_coef", "entropy_coef"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or v < 0:
                raise ValueError(f"ppo.{name} must be a number >= 0, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PPOConfig:
        return _from_dict(cls, d, "ppo")


def _from_dict(cls: Any, d: dict[str, Any], section: str) -> Any:
    return cls(**check_keys(cls, d, section))


def ppo_update(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    storage: RolloutStorage,
    config: PPOConfig,
    *,
    policy_coef: float = 1.0,
    bc_coef: float = 0.0,
    generator: torch.Generator | None = None,
    reduce_grads: Callable[[nn.Module], None] | None = None,
    epochs: int | None = None,
) -> dict[str, float]:
    """One PPO update over `storage` (its returns already computed); mean losses.
    `epochs` overrides config.epochs (the imitation phase uses its own)."""
    adv = storage.advantages
    if config.normalize_advantages:
        adv = (adv - adv.mean()) / (adv.std() + 1e-5)
    storage.advantages = adv
    totals = {"policy_loss": 0.0, "value_loss": 0.0, "entropy": 0.0, "bc_loss": 0.0,
              "approx_kl": 0.0, "clip_fraction": 0.0}  # fmt: skip
    count = 0
    params = [p for p in model.parameters() if p.requires_grad]
    for _ in range(config.epochs if epochs is None else epochs):
        for mb in storage.minibatches(config.num_minibatches, generator):
            logp, values, entropy, logits = model.evaluate_actions(
                mb.image, mb.goal, mb.prev_tokens, mb.masks, mb.hidden0, mb.actions
            )
            ratio = torch.exp(logp - mb.logp)
            surr = torch.min(
                ratio * mb.advantages,
                torch.clamp(ratio, 1 - config.clip, 1 + config.clip) * mb.advantages,
            )
            policy_loss = -surr.mean()
            if config.clip_value_loss:
                v_clip = mb.values + (values - mb.values).clamp(-config.clip, config.clip)
                value_loss = 0.5 * torch.max(
                    (values - mb.returns) ** 2, (v_clip - mb.returns) ** 2
                ).mean()
            else:
                value_loss = 0.5 * ((values - mb.returns) ** 2).mean()
            ent = entropy.mean()
            loss = (
                policy_coef * policy_loss
                + config.value_coef * value_loss
                - policy_coef * config.entropy_coef * ent
            )
            bc_loss = torch.zeros(())
            labelled = _labelled(mb.teacher, logits)
            if bc_coef > 0 and bool(labelled.any()):
                bc_loss = nn.functional.cross_entropy(logits[labelled], mb.teacher[labelled])
                loss = loss + bc_coef * bc_loss
            optimizer.zero_grad(set_to_none=False)
            loss.backward()
            if reduce_grads is not None:
                reduce_grads(model)
            nn.utils.clip_grad_norm_(params, config.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                log_ratio = logp - mb.logp
                kl = ((ratio - 1) - log_ratio).mean()
                clipped = ((ratio - 1).abs() > config.clip).float().mean()
            totals["policy_loss"] += policy_loss.item()
            totals["value_loss"] += value_loss.item()
            totals["entropy"] += ent.item()
            totals["bc_loss"] += bc_loss.item()
            totals["approx_kl"] += float(kl)
            totals["clip_fraction"] += float(clipped)
            count += 1
    return {k: v / count for k, v in totals.items()}


def replay_update(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    replay: SequenceReplay,
    *,
    batches: int,
    sequences: int,
    max_grad_norm: float,
    bc_coef: float = 1.0,
    generator: torch.Generator | None = None,
    reduce_grads: Callable[[nn.Module], None] | None = None,
    device: torch.device | str = "cpu",
) -> dict[str, float]:
    """`batches` imitation steps on DAgger's aggregated dataset, each on `sequences` whole
    sequences drawn from `replay`: cross-entropy to the teacher only (the critic learns from
    the fresh rollout, whose returns belong to the current policy). Mean loss and the
    learner's agreement with its teacher (argmax) on the replayed labels."""
    params = [p for p in model.parameters() if p.requires_grad]
    loss_sum = agree = labels = 0.0
    for _ in range(batches):
        mb = replay.sample(sequences, generator, device)
        _, _, _, logits = model.evaluate_actions(
            mb.image, mb.goal, mb.prev_tokens, mb.masks, mb.hidden0, mb.actions
        )
        labelled = _labelled(mb.teacher, logits)
        if bool(labelled.any()):
            loss = nn.functional.cross_entropy(logits[labelled], mb.teacher[labelled])
        else:  # still a (zero) step, so that DD-PPO's processes all-reduce in lock-step
            loss = logits.sum() * 0.0
        optimizer.zero_grad(set_to_none=False)
        (bc_coef * loss).backward()
        if reduce_grads is not None:
            reduce_grads(model)
        nn.utils.clip_grad_norm_(params, max_grad_norm)
        optimizer.step()
        loss_sum += loss.item()
        with torch.no_grad():
            agree += float((logits[labelled].argmax(-1) == mb.teacher[labelled]).sum())
            labels += float(labelled.sum())
    return {"replay_bc_loss": loss_sum / max(1, batches),
            "replay_agreement": agree / labels if labels else float("nan")}  # fmt: skip
