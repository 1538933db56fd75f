"""What the switch learned: how often π^h picks each planner when a class or material is
in view — beyond the paper, which could only conjecture.

An evaluation of a hybrid agent records, per episode, its seed, the actions executed and
the decisions d_t (one digit per step). `switch_in_view` replays each episode's recorded
actions in the same env (same seed: the same trajectory, noise included) with the
renderer's semantic and material images turned on — no network runs again — and tallies,
for every class and material, the steps at which it covers at least `min_fraction` of the
image and the share of those steps given to the neural planner. Intervals are a bootstrap
over *episodes* (steps of one episode are not independent). Two situations are derived from
the images: "open floor" (floor and carpet cover at least half of the view) and "doorway"
(a door frame in view).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from hybridnav.eval.metrics import bootstrap_ratio_ci
from hybridnav.scenes.scene import Material, SemanticClass
from hybridnav.sim.env import EnvConfig, PointNavEnv

__all__ = ["switch_in_view", "write_switch_analysis"]

OPEN_FLOOR = "open floor"
DOORWAY = "doorway"
_THIN = (SemanticClass.TABLE, SemanticClass.CHAIR, SemanticClass.HIGH_STOOL)


def _labels(sem: np.ndarray, mat: np.ndarray, min_fraction: float) -> list[str]:
    n = sem.size
    counts = np.bincount(sem.ravel(), minlength=len(SemanticClass)) / n
    mcounts = np.bincount(mat.ravel(), minlength=len(Material)) / n
    out = [f"class:{SemanticClass(i).name.lower()}" for i, c in enumerate(counts)
           if c >= min_fraction and i != SemanticClass.UNKNOWN]  # fmt: skip
    out += [f"material:{Material(i).name.lower()}" for i, c in enumerate(mcounts)
            if c >= min_fraction and i != Material.MATTE]  # fmt: skip
    if counts[SemanticClass.FLOOR] + counts[SemanticClass.CARPET] >= 0.5:
        out.append(OPEN_FLOOR)
    if counts[SemanticClass.DOOR_FRAME] >= min_fraction:
        out.append(DOORWAY)
    if sum(counts[c] for c in _THIN) >= min_fraction:
        out.append("thin-legged furniture")
    return out


def switch_in_view(
    run_dir: str | Path,
    data_dir: str | Path | None = None,
    min_fraction: float = 0.02,
    max_episodes: int | None = None,
    n_boot: int = 1000,
    seed: int = 0,
) -> dict[str, Any]:
    """{label: {steps, episodes, neural_rate, lo, hi}} plus the overall rate, from a hybrid
    agent's evaluation folder."""
    from hybridnav.eval.view import load_run  # the run's episodes, found again and checked

    run = load_run(run_dir, data_dir)
    recs = [run.records[i] for i in sorted(run.records)]
    recs = [r for r in recs if "decisions" in r]
    if not recs:
        raise ValueError(f"{run_dir} has no per-step decisions: evaluate a hybrid agent "
                         "(hybrid, random-switch, oracle-switch, fallback-switch)")  # fmt: skip
    if max_episodes is not None:
        recs = recs[:max_episodes]
    config: EnvConfig = dataclasses.replace(
        run.env_config, sensors=("semantic", "material", "pointgoal_with_gps_compass")
    )
    # per episode and label: [steps with the label in view, of which neural]
    per_ep: list[dict[str, list[int]]] = []
    env = PointNavEnv(config, episodes=run.episodes, scenes_root=run.scenes_root)
    try:
        for rec in recs:
            ep = run.episodes[int(rec["index"])]
            obs, _ = env.reset(seed=int(rec["seed"]), options={"episode": ep})
            tally: dict[str, list[int]] = {}
            for a, d in zip(rec["actions"], rec["decisions"], strict=True):
                for label in ["all", *_labels(obs["semantic"], obs["material"], min_fraction)]:
                    t = tally.setdefault(label, [0, 0])
                    t[0] += 1
                    t[1] += int(d)
                obs, *_ = env.step(int(a))
            per_ep.append(tally)
    finally:
        env.close()
    labels = sorted({k for t in per_ep for k in t})
    out: dict[str, Any] = {"run": str(run_dir), "episodes": len(per_ep),
                           "min_fraction": min_fraction, "labels": {}}  # fmt: skip
    for label in labels:
        steps = np.array([t.get(label, [0, 0])[0] for t in per_ep], float)
        neural = np.array([t.get(label, [0, 0])[1] for t in per_ep], float)
        if steps.sum() == 0:
            continue
        rate = float(neural.sum() / steps.sum())
        lo, hi = bootstrap_ratio_ci(neural, steps, n_boot=n_boot, seed=seed)
        out["labels"][label] = {"steps": int(steps.sum()), "episodes": int((steps > 0).sum()),
                                "neural_rate": rate, "lo": float(lo), "hi": float(hi)}  # fmt: skip
    return out


def write_switch_analysis(result: dict[str, Any], out: str | Path) -> dict[str, Path]:
    """switch_in_view.json, a Markdown table and a bar chart (PNG) of the rates."""
    from PIL import Image, ImageDraw

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = sorted(result["labels"].items(), key=lambda kv: -kv[1]["neural_rate"])
    paths = {"json": out / "switch_in_view.json", "md": out / "switch_in_view.md",
             "png": out / "switch_in_view.png"}  # fmt: skip
    paths["json"].write_text(json.dumps(result, indent=1) + "\n")
    md = ["| in view | steps | episodes | π^n chosen (%) | 95 % CI |", "|---|---|---|---|---|"]
    md += [f"| {k} | {v['steps']} | {v['episodes']} | {100 * v['neural_rate']:.1f} | "
           f"[{100 * v['lo']:.1f}, {100 * v['hi']:.1f}] |" for k, v in rows]  # fmt: skip
    paths["md"].write_text("\n".join(md) + "\n")
    w, bar_h, left = 640, 18, 220
    img = Image.new("RGB", (w, 30 + bar_h * len(rows)), "white")
    dr = ImageDraw.Draw(img)
    dr.text((8, 6), "share of steps given to the neural planner, by what is in view",
            fill="black")  # fmt: skip
    span = w - left - 20
    x50 = left + span // 2
    for i, (k, v) in enumerate(rows):
        y = 26 + i * bar_h
        dr.text((8, y + 3), k[:34], fill="black")
        dr.rectangle([left, y + 3, left + int(span * v["neural_rate"]), y + bar_h - 3],
                     fill=(70, 130, 200))  # fmt: skip
        dr.line([left + int(span * v["lo"]), y + bar_h // 2, left + int(span * v["hi"]),
                 y + bar_h // 2], fill="black", width=2)  # fmt: skip
    dr.line([x50, 24, x50, img.height], fill=(160, 160, 160))
    img.save(paths["png"])
    return paths
