"""What an agent does when it bumps into something: `collision_behaviour`.

Why: Success and SPL say that a learned planner fails, not how. A planner that cannot tell
it is blocked keeps pushing forward into the obstacle (a blocked step leaves its view as it
was); one that notices turns away. This replays an evaluation's recorded actions in the
same env (same seed: the same trajectory, actuation noise included; no network runs again,
and no image is rendered) and tallies, per episode, the forward steps that collided and the
action taken right after each collision. For a hybrid run, every count is split by the
planner that chose the step. Intervals are a bootstrap over *episodes*. A replay whose
collisions differ from the recorded ones is an error, never a silently different number.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from hybridnav.eval.metrics import bootstrap_ratio_ci
from hybridnav.sim.agent import Action
from hybridnav.sim.env import PointNavEnv

__all__ = ["collision_behaviour", "write_collision_behaviour"]

_NAMES = {int(a): a.name.lower() for a in Action}
_FIELDS = ("steps", "collided", "forward", "forward_collided", "after_collision",
           "forward_after_collision")


def _rate(num: np.ndarray, den: np.ndarray, n_boot: int, seed: int) -> dict[str, Any]:
    """The pooled rate num/den over episodes, with its interval (None where den is 0)."""
    total = float(den.sum())
    if total == 0:
        return {"n": 0, "rate": None, "lo": None, "hi": None}
    lo, hi = bootstrap_ratio_ci(num, den, n_boot=n_boot, seed=seed)
    return {"n": int(total), "rate": float(num.sum()) / total, "lo": lo, "hi": hi}


def collision_behaviour(
    run_dir: str | Path,
    data_dir: str | Path | None = None,
    max_episodes: int | None = None,
    n_boot: int = 1000,
    seed: int = 0,
) -> dict[str, Any]:
    """Collision statistics of an evaluation folder (any agent): the share of steps that
    are forward, of forward steps that collide, and of forward steps right after a
    collision, with the actions taken after collisions; per planner for a hybrid run."""
    from hybridnav.eval.view import load_run  # the run's episodes, found again and checked

    run = load_run(run_dir, data_dir)
    recs = [run.records[i] for i in sorted(run.records)]
    if max_episodes is not None:
        recs = recs[:max_episodes]
    if not recs:
        raise ValueError(f"{run_dir} has no finished episodes to replay")
    config = dataclasses.replace(run.env_config, sensors=("pointgoal_with_gps_compass",))
    hybrid = all("decisions" in r for r in recs)
    groups = ("all", "classical", "neural") if hybrid else ("all",)
    # counts[group][field] -> one number per episode
    counts = {g: {f: np.zeros(len(recs)) for f in _FIELDS} for g in groups}
    after = {g: dict.fromkeys(_NAMES.values(), 0) for g in groups}
    env = PointNavEnv(config, episodes=run.episodes, scenes_root=run.scenes_root)
    try:
        for e, rec in enumerate(recs):
            ep = run.episodes[int(rec["index"])]
            env.reset(seed=int(rec["seed"]), options={"episode": ep})
            chosen = rec.get("decisions") or "0" * len(rec["actions"])
            bumped, n_coll = False, 0
            for a_char, d in zip(rec["actions"], chosen, strict=True):
                a = int(a_char)
                keys = ("all", "neural" if d == "1" else "classical") if hybrid else ("all",)
                _, _, term, trunc, info = env.step(a)
                collided = bool(info["collided"])
                n_coll += collided
                for g in keys:
                    c = counts[g]
                    c["steps"][e] += 1
                    c["collided"][e] += collided  # a turn may collide under actuation noise
                    c["forward"][e] += a == Action.MOVE_FORWARD
                    c["forward_collided"][e] += collided and a == Action.MOVE_FORWARD
                    if bumped:
                        c["after_collision"][e] += 1
                        c["forward_after_collision"][e] += a == Action.MOVE_FORWARD
                        after[g][_NAMES[a]] += 1
                bumped = collided
                if term or trunc:
                    break
            if n_coll != int(rec["collisions"]):
                raise ValueError(
                    f"{run_dir}: replaying episode {rec['episode_id']} gave {n_coll} collisions "
                    f"where the run recorded {rec['collisions']}; the records were made by other "
                    "code or settings: evaluate again into a new --out"
                )
    finally:
        env.close()
    out: dict[str, Any] = {"run": str(run_dir), "episodes": len(recs), "planners": {}}
    for g in groups:
        c = counts[g]
        out["planners"][g] = {
            "steps": int(c["steps"].sum()),
            "collisions": int(c["collided"].sum()),
            "forward_share": _rate(c["forward"], c["steps"], n_boot, seed),
            "forward_collides": _rate(c["forward_collided"], c["forward"], n_boot, seed),
            "forward_after_collision": _rate(c["forward_after_collision"],
                                             c["after_collision"], n_boot, seed),  # fmt: skip
            "actions_after_collision": after[g],
        }
    return out


def write_collision_behaviour(result: dict[str, Any], out: str | Path) -> dict[str, Path]:
    """collisions.json and a Markdown table."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "collisions.json", "md": out / "collisions.md"}
    paths["json"].write_text(json.dumps(result, indent=1) + "\n")

    def pct(r: dict[str, Any]) -> str:
        if r["rate"] is None:
            return "—"
        return f"{100 * r['rate']:.1f} [{100 * r['lo']:.1f}, {100 * r['hi']:.1f}] (n {r['n']})"

    md = ["| steps chosen by | steps | collisions | forward (%) | forward steps that collide (%) | "
          "forward right after a collision (%) | after a collision: stop / forward / left / "
          "right |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for g, v in result["planners"].items():
        a = " / ".join(str(n) for n in v["actions_after_collision"].values())
        rates = " | ".join(pct(v[k]) for k in ("forward_share", "forward_collides",
                                                 "forward_after_collision"))  # fmt: skip
        md.append(f"| {g} | {v['steps']} | {v['collisions']} | {rates} | {a} |")
    paths["md"].write_text("\n".join(md) + "\n")
    return paths
