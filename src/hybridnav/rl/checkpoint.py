"""A training run's files and the rules of resuming it, apart from the training loop.

A run folder holds `CHECKPOINT` (everything an unbroken run would have in memory: weights,
optimizer, update, the logged curves' window, the config), `WEIGHTS`, `METRICS` (one JSON
line per update) and, during DAgger, one replay dataset per process and checkpoint. A kill
can land anywhere; these rules make the resumed run the unbroken one:

* the config must be the checkpoint's, except `RESUMABLE` keys (where the run goes on
  from, how long, on what machine) and the PPO learning-rate schedule (`RESUMABLE_PPO`);
* metrics lines past the checkpoint's update are dropped (logged, then killed);
* each replay dataset is written before its checkpoint and the older ones removed after
  it, so the one the checkpoint on disk needs always exists.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hybridnav.rl.config import TrainConfig
from hybridnav.sim.env import EnvConfig

__all__ = ["CHECKPOINT", "METRICS", "RESUMABLE", "RESUMABLE_PPO", "WEIGHTS", "config_diff",
           "replay_path", "truncate_metrics"]  # fmt: skip

CHECKPOINT = "checkpoint.pt"
WEIGHTS = "weights.pt"
METRICS = "metrics.jsonl"
# Run settings a resume may change: how long it goes on, where it writes, and the machine.
RESUMABLE = ("total_steps", "out_dir", "workers", "parent_steps", "device", "torch_threads",
             "update_threads", "data_dir", "resize_in_envs")  # fmt: skip
# PPO settings a resume may change: the learning-rate schedule (lr x (1 - update / updates)
# with linear_lr_decay), e.g. to anneal a long run from the update it resumes on
RESUMABLE_PPO = ("lr", "linear_lr_decay")


def config_diff(saved: Mapping[str, Any], now: TrainConfig) -> list[str]:
    """The keys in which `now` differs from a checkpoint's saved config, other than those a
    resume may change. The saved one goes through TrainConfig first, so that fields added
    since the checkpoint (at their defaults) are no difference."""
    raw = dict(saved or {})
    raw["env"] = EnvConfig.saved_defaults(raw.get("env") or {})  # e.g. redwood_fit: v1
    raw.setdefault("world", 1)  # a checkpoint from before worlds trained on world 1
    old, new = TrainConfig.from_dict(raw).to_dict(), now.to_dict()
    diff = sorted(k for k in new if k not in RESUMABLE and k != "ppo" and old.get(k) != new[k])
    ppo_old, ppo_new = dict(old.get("ppo") or {}), dict(new.get("ppo") or {})
    for name in RESUMABLE_PPO:
        ppo_old.pop(name, None)
        ppo_new.pop(name, None)
    diff += sorted(f"ppo.{k}" for k in ppo_new.keys() | ppo_old.keys()
                   if ppo_old.get(k) != ppo_new.get(k))  # fmt: skip
    return diff


def replay_path(out: Path, rank: int, update: int) -> Path:
    """Process `rank`'s DAgger dataset at the checkpoint after `update` updates."""
    return Path(out) / f"replay.rank{rank}.update{update}.pt"


def truncate_metrics(path: Path, update: int) -> None:
    """Drop the metrics lines past `update` (an update logged after the checkpoint, then
    killed) and a line cut by the kill."""
    path = Path(path)
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            break  # a line cut by the kill
        if rec.get("update", 0) <= update:
            keep.append(line)
    path.write_text("".join(k + "\n" for k in keep))
