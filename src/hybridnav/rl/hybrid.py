"""`HybridTrainer`: PPO for the high-level switch π^h, with π^n frozen and π^c fixed.

The neural trainer's loop, reused (not copied): the policy being trained is π^h, whose two
actions are the decisions d_t; the hooks of `NeuralTrainer` turn decisions into env actions,
a_t = d_t·a^n_t + (1 − d_t)·a^c_t, where a^c_t comes from the classical planner running in
each env (`ClassicalProposals`) and a^n_t from the frozen π^n, batched here, whose recurrent
state is fed the executed a_t. Train it on the **custom** split: π^n never saw it.

Optional warm start (`imitation.steps > 0`): teacher "fallback", the `FallbackSwitch` rule
(classical planner, then π^n from step `imitation.fallback_after` — beyond
`imitation.fallback_beyond` metres from the goal where that is set; with `policy.clock` the
switch can learn it), or teacher "oracle": DAgger from the oracle switch
(`hybridnav.planners.hybrid.OracleSwitch`). Where the two proposals differ and the true
geodesic field prefers one (`proposal_scores`, computed in the envs), that planner is the
label; elsewhere there is none. PPO alone settles on "always classical" (docs/experiments.md),
although the oracle switch shows the headroom of trusting π^n at the right steps.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from hybridnav.planners.classical import CLASSICAL_SENSORS
from hybridnav.planners.hybrid import CLASSICAL, NEURAL, fallback_late, switch_model_from
from hybridnav.planners.neural.policy import GOAL_KEY, PROPOSALS_KEY, START_TOKEN, ActorCritic
from hybridnav.planners.neural.weights import file_sha256, load_weights
from hybridnav.rl.trainer import NeuralTrainer, policy_images_for

__all__ = ["HybridTrainer", "switch_labels"]


def switch_labels(
    a_c: torch.Tensor, a_n: torch.Tensor, scores: torch.Tensor, margin: float = 0.0,
    last: torch.Tensor | None = None,
) -> torch.Tensor:  # fmt: skip
    """Imitation labels for the switch from the proposals (a^c, a^n) and each env's action
    scores (lower is better): NEURAL, CLASSICAL, or -1 (no label: the proposals are the
    same action, or, with no margin, equally good). With `last` (each env's previous
    executed decision), the sticky oracle switch's decisions: the other planner where it is
    better by more than the margin, else `last` — also where the proposals agree, since
    the decision made there is what the rule sticks to next."""
    sc = scores.gather(1, a_c[:, None]).squeeze(1)
    sn = scores.gather(1, a_n[:, None]).squeeze(1)
    labels = torch.full_like(a_c, -1)
    differ = a_c != a_n
    if last is not None:
        s_last = torch.where(last == NEURAL, sn, sc)
        s_other = torch.where(last == NEURAL, sc, sn)
        labels = torch.where(differ & (s_other + margin < s_last), 1 - last, last)
    elif margin > 0:
        labels[differ] = CLASSICAL
        labels[differ & (sn + margin < sc)] = NEURAL
    else:
        labels[sn < sc] = NEURAL
        labels[sc < sn] = CLASSICAL
    return labels


class HybridTrainer(NeuralTrainer):
    """Build with a TrainConfig whose `neural_weights` names π^n; `policy` is π^h's shape
    (default: π^n's, and then π^h's visual encoder starts from π^n's)."""

    progress_desc = "train hybrid"

    def _build_model(self, camera_hw: tuple[int, int]) -> ActorCritic:
        c = self.config
        if c.neural_weights is None:
            raise ValueError("training the switch needs neural_weights: the frozen π^n "
                             "(e.g. --neural weights/neural_cpu.pt)")  # fmt: skip
        if c.imitation.steps and c.imitation.teacher not in ("oracle", "fallback"):
            raise ValueError("the switch's teacher is the oracle switch or the fallback rule: "
                             "set imitation.teacher to oracle or fallback (or imitation.steps "
                             "to 0)")  # fmt: skip
        missing = [s for s in CLASSICAL_SENSORS if s not in c.env.sensors]
        if missing:
            raise ValueError(f"the classical planner needs the env sensors {missing}; add them "
                             "to env.sensors")  # fmt: skip
        neural, info = load_weights(c.neural_weights, self.device)
        self._neural_sha256 = file_sha256(c.neural_weights)
        cam = info.get("camera", {})
        if cam and (int(cam["height"]), int(cam["width"])) != tuple(camera_hw):
            raise ValueError(f"π^n was trained with a {cam['width']}x{cam['height']} camera, the "
                             f"config's is {camera_hw[1]}x{camera_hw[0]}: use the same camera")
        for p in neural.parameters():
            p.requires_grad_(False)
        self.neural = neural.eval()
        return switch_model_from(neural, c.policy)

    def _policy_images(self) -> dict[str, Any] | None:
        # π^n (frozen) reads the same observations as the switch
        return policy_images_for([self.neural.config, self.model.config],
                                 self.config.resize_in_envs)  # fmt: skip

    def _meta(self) -> dict[str, Any]:
        # The π^n this switch is trained beside, so that an evaluation with another one is
        # flagged (`planners.hybrid.check_pairing`).
        return {**super()._meta(), "neural_sha256": self._neural_sha256}

    def _wrapper(self) -> dict[str, Any]:
        return {"teacher": False, "classical": True, "egomap": self.config.policy.egomap,
                "scores": self.config.imitation.steps > 0
                and self.config.imitation.teacher == "oracle",
                "memory_ring": self.neural.config.memory_ring}  # fmt: skip

    def _teacher_off(self, envs: Any) -> None:
        envs.call("set_scores", False)  # the classical proposals go on

    def _teacher(self, infos: list[dict[str, Any]]) -> torch.Tensor:
        return torch.full((len(infos),), -1, dtype=torch.long)  # labelled in `_labels`

    def _proposals(
        self, obs: Any, infos: list[dict[str, Any]], gen: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(a^c, a^n) for the current observation; π^n's step is taken once per env step
        (by whichever of the switch's input, its labels or the env actions asks first)."""
        if self._pending is not None:
            return self._pending
        a_c = torch.tensor([int(i["classical_action"]) for i in infos], dtype=torch.long)
        if bool((a_c < 0).any()):
            raise RuntimeError("an env gave no classical proposal for its current observation")
        image, goal = self.neural.prepare(obs)
        a_n, _, _, self._n_hidden = self.neural.act(
            image, goal, self._n_tokens.to(self.device), self._n_masks.to(self.device),
            self._n_hidden, generator=gen if self.device.type == "cpu" else None,
        )  # fmt: skip
        self._pending = (a_c, a_n.cpu())
        return self._pending

    def _policy_obs(
        self, obs: Any, infos: list[dict[str, Any]], gen: torch.Generator
    ) -> Any:  # fmt: skip
        """With `policy.proposals` the switch also reads (a^c, a^n)."""
        obs = super()._policy_obs(obs, infos, gen)
        if not self.config.policy.proposals:
            return obs
        a_c, a_n = self._proposals(obs, infos, gen)
        return {**obs, PROPOSALS_KEY: torch.stack([a_c, a_n], dim=1).numpy()}

    def _labels(
        self, teacher: torch.Tensor, obs: Any, infos: list[dict[str, Any]],
        gen: torch.Generator,
    ) -> torch.Tensor:  # fmt: skip
        """The oracle switch's decision where the proposals differ and it prefers one (with
        `imitation.switch_margin` m > 0: π^n where it is better by more than m, else the
        classical planner wherever the proposals differ; with `imitation.switch_sticky`,
        the previous decision unless the other planner is better by more than m)."""
        im = self.config.imitation
        if im.teacher == "fallback":  # FallbackSwitch's rule, at every step
            distance = (torch.as_tensor(obs[GOAL_KEY][:, 0]) if im.fallback_beyond > 0
                        else None)  # what the switch sees too  # fmt: skip
            late = fallback_late(self._clock, distance, im.fallback_after, im.fallback_beyond)
            return torch.where(late, NEURAL, CLASSICAL)
        a_c, a_n = self._proposals(obs, infos, gen)
        scores = torch.as_tensor(np.stack([i["action_scores"] for i in infos]))
        return switch_labels(a_c, a_n, scores, im.switch_margin,
                             self._last_decision if im.switch_sticky else None)  # fmt: skip

    def _start_episodes(self, n: int) -> None:
        super()._start_episodes(n)
        self._n_hidden = self.neural.initial_hidden(n, self.device)
        self._n_tokens = torch.full((n,), START_TOKEN, dtype=torch.long)
        self._n_masks = torch.zeros(n)
        self._update_counts = [0, 0]  # decisions for the neural planner, all decisions
        self._pending = None  # (a^c, a^n) already computed for the current step
        self._last_decision = torch.full((n,), CLASSICAL, dtype=torch.long)  # sticky labels
        self._decision = self._last_decision.clone()

    def _env_actions(
        self, actions: torch.Tensor, obs: Any, infos: list[dict[str, Any]],
        gen: torch.Generator,
    ) -> torch.Tensor:  # fmt: skip
        a_c, a_n = self._proposals(obs, infos, gen)
        self._update_counts[0] += int((actions == NEURAL).sum())
        self._update_counts[1] += len(actions)
        self._decision = actions.clone()
        return torch.where(actions == NEURAL, a_n, a_c)

    def _update_metrics(self) -> dict[str, Any]:
        """The share of this update's steps given to the neural planner (all processes)."""
        k, n = self.dist.sum(list(self._update_counts))
        self._update_counts = [0, 0]
        return {"neural_share": k / n if n else None}

    def _after_step(self, env_actions: torch.Tensor, done: torch.Tensor) -> None:
        super()._after_step(env_actions, done)
        self._pending = None  # a new observation
        self._last_decision = torch.where(done, torch.full_like(self._decision, CLASSICAL),
                                          self._decision)  # fmt: skip
        self._n_tokens = torch.where(done, torch.full_like(env_actions, START_TOKEN),
                                     env_actions + 1)  # fmt: skip
        self._n_masks = (~done).float()
