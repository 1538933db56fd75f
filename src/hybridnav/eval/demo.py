"""The README's main job: classical, neural and hybrid agents on val with Redwood+ noise,
the paper's Table II, and a report with trajectory pictures.

`run_demo` evaluates each agent of `DEMO_AGENTS` on the first `episodes` val episodes
(resumable run folders under `out/runs/`), writes `out/report.md` with the tables of
`hybridnav.eval.report`, and draws for a few episodes the top-down paths of the classical,
neural and hybrid agents on the same episode, the hybrid's coloured by the planner chosen
at each step (the paper's Fig. 4). Paths come from replaying each run's recorded actions
with its seed (no network runs again).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from hybridnav.eval.agents import DEFAULT_NEURAL_WEIGHTS, DEFAULT_SWITCH_WEIGHTS
from hybridnav.eval.metrics import format_table
from hybridnav.eval.report import build_report, load_runs, write_report
from hybridnav.eval.runner import evaluate, read_records
from hybridnav.eval.viz import save_png, topdown_map
from hybridnav.sim.env import EnvConfig, PointNavEnv

__all__ = ["DEMO_AGENTS", "run_demo", "trajectories_picture"]

DEMO_AGENTS = ("classical", "neural", "random-switch", "hybrid", "oracle-switch")
COLOURS = {"classical": (220, 120, 20), "neural": (40, 90, 220), "hybrid": (30, 30, 30)}
DECISION_COLOURS = {0: (220, 120, 20), 1: (40, 90, 220)}  # classical orange, neural blue


def _replay_positions(env: PointNavEnv, rec: dict[str, Any], episode: Any) -> np.ndarray:
    env.reset(seed=int(rec["seed"]), options={"episode": episode})
    pts = [env.agent.pose.xyz]
    for a in rec["actions"]:
        env.step(int(a))
        pts.append(env.agent.pose.xyz)
    return np.array(pts)


def trajectories_picture(
    run_dirs: dict[str, Path], index: int, episodes: Sequence[Any], scenes_root: Path,
    env_config: EnvConfig, scale: int = 4,
) -> Image.Image:  # fmt: skip
    """The true map with each agent's path on episode `index`; the hybrid's path is drawn
    in the colour of the planner chosen at each step."""
    ep = episodes[index]
    cfg = dataclasses.replace(env_config, sensors=("pointgoal_with_gps_compass",))
    env = PointNavEnv(cfg, episodes=[ep], scenes_root=scenes_root)
    try:
        env.reset(seed=0, options={"episode": ep})
        img = topdown_map(env.scene, env.grid, scale=scale, legend=False).convert("RGB")
        grid = env.grid
        draw = ImageDraw.Draw(img)

        def px(p: np.ndarray) -> tuple[float, float]:
            r, c = grid.world_to_cell(np.asarray(p, float))
            return (float(c) * scale + scale / 2, float(r) * scale + scale / 2)

        legend = []
        for name, run in run_dirs.items():
            recs = {int(r["index"]): r for r in read_records(run / "episodes.jsonl")}
            if index not in recs:
                continue
            rec = recs[index]
            pts = _replay_positions(env, rec, ep)
            xy = [px(p) for p in pts]
            if "decisions" in rec and name == "hybrid":
                for k, d in enumerate(rec["decisions"]):
                    draw.line([xy[k], xy[k + 1]], fill=DECISION_COLOURS[int(d)], width=3)
            else:
                draw.line(xy, fill=COLOURS.get(name, (120, 120, 120)), width=2)
            legend.append(f"{name}: {'success' if rec['success'] else 'failure'}, "
                          f"SPL {rec['spl']:.2f}")  # fmt: skip
        s, g = px(ep.start_position), px(ep.goal_position)
        draw.ellipse([s[0] - 5, s[1] - 5, s[0] + 5, s[1] + 5], fill=(40, 170, 60))
        draw.ellipse([g[0] - 5, g[1] - 5, g[0] + 5, g[1] + 5], fill=(210, 30, 30))
    finally:
        env.close()
    out = Image.new("RGB", (img.width, img.height + 14 * (len(legend) + 2)), "white")
    out.paste(img, (0, 0))
    d = ImageDraw.Draw(out)
    d.text((4, img.height + 2), f"episode {ep.episode_id} ({ep.scene_id}); hybrid: orange = "
           "classical chose, blue = neural chose", fill="black")  # fmt: skip
    for k, line in enumerate(legend, start=1):
        d.text((4, img.height + 2 + 14 * k), line, fill="black")
    return out


def run_demo(
    out: str | Path,
    episodes: int = 20,
    noise: str = "redwood+",
    camera: str = "locobot",
    workers: int = 2,
    neural_weights: str = DEFAULT_NEURAL_WEIGHTS,
    switch_weights: str = DEFAULT_SWITCH_WEIGHTS,
    agents: Sequence[str] = DEMO_AGENTS,
    split: str | None = "val",
    dataset: str | Path | None = None,
    scenes: str | Path | None = None,
    pictures: int = 3,
    progress: bool = True,
    seed: int = 0,
) -> dict[str, Any]:
    """Evaluate `agents`, write the report and pictures in `out`; returns the report."""
    out = Path(out)
    config = EnvConfig(camera=camera, depth_noise=noise)
    run_dirs: dict[str, Path] = {}
    for agent in agents:
        options: dict[str, Any] = {}
        if agent != "classical":
            options = {"weights": neural_weights, "seed": seed}
        if agent == "hybrid":
            options["switch_weights"] = switch_weights
        d = out / "runs" / agent
        res = evaluate(agent, config, split=None if dataset else split, dataset=dataset,
                       scenes=scenes, out_dir=d, episodes=episodes, seed=seed, workers=workers,
                       progress=progress, agent_options=options)  # fmt: skip
        if progress:
            print(f"\n{agent}:\n" + format_table(res["metrics"], ["success", "spl", "spl_succ"]))
        run_dirs[agent] = d
    runs = load_runs(list(run_dirs.values()))
    paths = write_report(runs, out)
    from hybridnav.eval.view import load_run

    first = load_run(next(iter(run_dirs.values())))
    pics = []
    for i in range(min(pictures, episodes)):
        img = trajectories_picture({k: v for k, v in run_dirs.items()
                                    if k in ("classical", "neural", "hybrid")}, i,
                                   first.episodes, first.scenes_root, config)  # fmt: skip
        pics.append(save_png(img, out / f"trajectories_{i:03d}.png"))
    md = paths["md"].read_text()
    md += "\n## Trajectories (the paper's Fig. 4)\n\n" + "\n".join(
        f"![episode {i}]({p.name})" for i, p in enumerate(pics)) + "\n"  # fmt: skip
    paths["md"].write_text(md)
    return {"report": build_report(runs), "paths": paths, "pictures": pics}
