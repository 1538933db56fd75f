"""The main job (`hybridnav demo`): classical, neural and hybrid agents on val with
Redwood+ noise, the paper's Table II, and a report with trajectory pictures.

`run_demo` evaluates each agent of `DEMO_AGENTS` on `episodes` val episodes spread evenly
over the split (`evaluate(spread=True)`: the split lists its episodes scene by scene)
(resumable run folders under `out/runs/`), writes `out/report.md` with the tables of
`hybridnav.eval.report`, and draws for a few episodes the top-down paths of the classical,
neural and hybrid agents on the same episode, the hybrid's coloured by the planner chosen
at each step (the paper's Fig. 4). Paths come from replaying each run's recorded actions
with its seed (no network runs again). For the hybrid it adds one episode step by step (the
paper's Fig. 6: RGB, depth, true map, Egomap, which planner acted) and a gallery of its
first few failures; both replay the recorded actions with the classical planner mapping
alongside (`view.replay(rerun=False)`), so they cost seconds, not network passes.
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
from hybridnav.eval.viz import DECISION_COLOURS, save_png, topdown_map
from hybridnav.sim.env import EnvConfig, PointNavEnv

__all__ = [
    "DEMO_AGENTS",
    "pictures_for_runs",
    "report_pictures",
    "run_demo",
    "trajectories_picture",
]

DEMO_AGENTS = ("classical", "neural", "random-switch", "hybrid", "oracle-switch")
# The single planners' paths in colours of their own; the hybrid's, thicker, in the colour
# of the planner chosen at each step (orange classical, blue neural).
COLOURS = {"classical": (200, 40, 160), "neural": (0, 160, 160), "hybrid": (30, 30, 30)}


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
                draw.line(xy, fill=(255, 255, 255), width=6)  # a casing, so it stands out
                for k, d in enumerate(rec["decisions"]):
                    draw.line([xy[k], xy[k + 1]], fill=DECISION_COLOURS[int(d)], width=4)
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
    d.text((4, img.height + 2), f"episode {ep.episode_id} ({ep.scene_id}); classical magenta, "
           "neural teal; hybrid (thick): orange = classical chose, blue = neural chose",
           fill="black")  # fmt: skip
    for k, line in enumerate(legend, start=1):
        d.text((4, img.height + 2 + 14 * k), line, fill="black")
    return out


def run_demo(
    out: str | Path,
    episodes: int | None = 20,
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
    failures: int = 3,
    actuation: str = "none",
    random_seeds: int = 1,
    world: int = 1,
) -> dict[str, Any]:
    """Evaluate `agents` (`episodes` None: all of them), write the report and pictures in
    `out` (`pictures` trajectory pictures; for the hybrid a rollout figure and its first
    `failures` failures); returns the report. The random switch runs with `random_seeds`
    seeds from `seed` on (the paper reports it as mean ± std over 5), so that with
    ``episodes=None, random_seeds=5`` this is the whole of Table II in one setting.
    `world` is the split's world: the shipped pair's by default (world 1, until a pair
    trained in world 2 ships)."""
    if random_seeds < 1:
        raise ValueError(f"random_seeds must be at least 1, got {random_seeds}")
    out = Path(out)
    config = EnvConfig(camera=camera, depth_noise=noise, actuation_noise=actuation)
    jobs: list[tuple[str, str, int]] = []  # (agent, run folder name, seed)
    for agent in agents:
        if agent == "random-switch" and random_seeds > 1:
            jobs += [(agent, f"{agent}-s{s}", s) for s in range(seed, seed + random_seeds)]
        else:
            jobs.append((agent, agent, seed))
    run_dirs: dict[str, Path] = {}
    for agent, name, agent_seed in jobs:
        options: dict[str, Any] = {}
        if agent != "classical":
            options = {"weights": neural_weights, "seed": agent_seed}
        if agent == "hybrid":
            options["switch_weights"] = switch_weights
        d = out / "runs" / name
        res = evaluate(agent, config, split=None if dataset else split, dataset=dataset,
                       scenes=scenes, out_dir=d, episodes=episodes, spread=episodes is not None,
                       seed=agent_seed, workers=workers, progress=progress,
                       agent_options=options, restart_on_mismatch=True,
                       world=world)  # fmt: skip
        if progress:
            print(f"\n{name}:\n" + format_table(res["metrics"], ["success", "spl", "spl_succ"]))
        run_dirs[name] = d
    runs = load_runs(list(run_dirs.values()))
    paths = write_report(runs, out)
    md, pics = report_pictures(run_dirs, out, pictures=pictures, failures=failures)
    paths["md"].write_text(paths["md"].read_text() + spl_budget_section(run_dirs) + md)
    return {"report": build_report(runs), "paths": paths, "pictures": pics}


def spl_budget_section(run_dirs: dict[str, Path]) -> str:
    """The report's "where the SPL goes" table (`hybridnav analyze --spl` of each run:
    seconds, nothing is rendered), so that a reader sees whether an agent loses SPL to
    failures or to long paths, and where on them."""
    from hybridnav.analysis.efficiency import spl_breakdown, spl_budget_markdown

    results = {label: spl_breakdown(d, n_boot=200) for label, d in run_dirs.items()}
    return ("\n## Where the SPL goes (points of SPL lost, `hybridnav analyze RUN --spl`)\n\n"
            + spl_budget_markdown(results))  # fmt: skip


def report_pictures(
    run_dirs: dict[str, Path], out: str | Path, pictures: int = 3, failures: int = 3,
    prefix: str = "",
) -> tuple[str, list[Path]]:  # fmt: skip
    """The report's pictures for evaluations on the same episodes (`run_dirs`: agent ->
    run folder): the first `pictures` episodes' paths of classical / neural / hybrid (Fig.
    4), and for a hybrid one episode step by step (Fig. 6) and its first `failures`
    failures. Files go to `out`; returns (Markdown linking them as `prefix` + name, files)."""
    from hybridnav.eval.view import load_run

    trio = {k: Path(v) for k, v in run_dirs.items() if k in ("classical", "neural", "hybrid")}
    if not trio:
        return "", []
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    first = load_run(next(iter(trio.values())))
    pics = []
    for i in sorted(first.records)[:pictures]:
        img = trajectories_picture(trio, i, first.episodes, first.scenes_root, first.env_config)
        pics.append(save_png(img, out / f"trajectories_{i:03d}.png"))
    md = "\n## Trajectories (the paper's Fig. 4)\n\n" + "\n".join(
        f"![{p.stem}]({prefix}{p.name})" for p in pics) + "\n"  # fmt: skip
    if "hybrid" in trio:
        extra, more = _hybrid_pictures(trio["hybrid"], out, failures, prefix)
        md += extra
        pics += more
    return md, pics


def pictures_for_runs(runs: Sequence[Any], out: str | Path, pictures: int = 3
                      ) -> tuple[str, list[Path]]:  # fmt: skip
    """`report_pictures` for every group of classical / neural / hybrid runs (report `Run`s)
    on the same episodes and setting, into ``out/pictures/<setting>/``; (Markdown, files)."""
    groups: dict[tuple, dict[str, Path]] = {}
    for r in runs:
        if r.agent in ("classical", "neural", "hybrid"):
            key = (r.noise, r.camera, r.seed, r.summary.get("episodes_digest"), r.n)
            groups.setdefault(key, {})[r.agent] = r.path
    md, files = "", []
    for (noise, camera, seed, _, n), dirs in groups.items():
        slug = f"{noise}-{camera}-s{seed}-n{n}".replace(" + ", "+").replace(" ", "_")
        text, written = report_pictures(dirs, Path(out) / "pictures" / slug, pictures=pictures,
                                        failures=pictures, prefix=f"pictures/{slug}/")
        md += f"\n# Pictures: {', '.join(dirs)} · {noise} · {camera} · {n} episodes\n{text}"
        files += written
    return md, files


def _rollout_episode(records: dict[int, dict[str, Any]]) -> int:
    """The episode to show step by step: the first in which both planners act (the
    switch at work), else the first."""
    for i, r in sorted(records.items()):
        if {"0", "1"} <= set(str(r.get("decisions", ""))):
            return i
    return min(records)


def _hybrid_pictures(
    run_dir: Path, out: Path, failures: int, prefix: str = ""
) -> tuple[str, list[Path]]:
    """The hybrid's rollout figure (four steps spread over one episode) and a gallery of
    its first `failures` failures: (the report's Markdown for them, the files written)."""
    from hybridnav.eval.view import failure_tag, load_run, save_failures, save_rollout

    run = load_run(run_dir)
    if not run.records:
        return "", []
    i = _rollout_episode(run.records)
    n = int(run.records[i]["steps"])
    steps = sorted({0, n // 3, (2 * n) // 3}) + ["last"]
    trace, fig = save_rollout(run, i, steps, out, rerun=False)
    md = ("\n## The hybrid step by step (the paper's Fig. 6)\n\n"
          f"Episode {i} ({trace.record['episode_id']}): columns are steps, titled with the planner "
          "the switch chose; rows RGB, depth, the true map with the path so far, the "
          f"Egomap.\n\n![rollout]({prefix}{fig.name})\n")  # fmt: skip
    written = [fig]
    if failures > 0:
        pics, rows = save_failures(run, out / "hybrid_failures", limit=failures, rerun=False)
        written += pics
        n_failed = sum(not r["success"] for r in run.records.values())
        md += f"\n## Hybrid failures (the first {len(rows)} of {n_failed})\n\n"
        if rows:
            max_steps = int(run.env_config.max_steps)
            md += ("| episode | scene | why | left (m) | steps | collisions |\n"
                   "|---|---|---|---|---|---|\n")  # fmt: skip
            md += "".join(
                f"| {r['index']} | {Path(r['scene_id']).stem} | {failure_tag(r, max_steps)} | "
                f"{r['distance_to_goal']:.2f} | {r['steps']} | {r['collisions']} |\n"
                for r in rows
            )
            md += f"\n![hybrid failures]({prefix}hybrid_failures/{pics[-1].name})\n"
        else:
            md += "_no failed episodes_\n"
    return md, written
