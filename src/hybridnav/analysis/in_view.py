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

The same replay asks the question per failure mode of the scene (``failure_modes`` in the
result): the share of steps given to π^n while a site of the mode is in view, against the
steps with no site of any mode in view ("open floor" there), with the difference. "In
view" is geometric (`modes_in_view`), from the agent's true pose and the sites'
footprints: some of a site's footprint within `IN_VIEW_RANGE` of the camera and inside its
horizontal field of view. The images cannot tell most modes apart (a low obstacle, an
overhang or a tight passage are matte furniture and walls to the semantic and material
ids), so the geometry treats every mode alike; what it does not check is occlusion (a site
behind a wall or a cupboard within 3 m counts as in view) and the vertical field of view.
Only episodes on scenes that record sites count: a scan's "none in view" is not known.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hybridnav.eval.metrics import bootstrap_ratio_ci
from hybridnav.geometry import Pose2D
from hybridnav.scenes.failure_modes import MODES, FailureSite, sites_of
from hybridnav.scenes.scene import Material, SemanticClass
from hybridnav.sim.env import EnvConfig, PointNavEnv

__all__ = ["IN_VIEW_RANGE", "modes_in_view", "switch_in_view", "write_switch_analysis"]

IN_VIEW_RANGE = 3.0  # metres: a failure site this close, in the field of view, is "in view"
NO_SITE_IN_VIEW = "open floor"  # failure_modes' name for steps with no site in view
_ARC_POINTS = 16  # the view's arc as a polygon: at 3 m and 79° a few mm inside the arc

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


def _view_polygon(pose: Pose2D, hfov: float, max_range: float) -> np.ndarray:
    """The camera's top-down view as a convex polygon (x, z): the apex and its arc."""
    f = pose.forward()
    base = math.atan2(f[2], f[0])
    ang = base + np.linspace(-hfov / 2, hfov / 2, _ARC_POINTS)
    x, z = pose.position[0], pose.position[2]
    arc = np.column_stack([x + max_range * np.cos(ang), z + max_range * np.sin(ang)])
    return np.vstack([[x, z], arc])


def modes_in_view(
    sites: Sequence[FailureSite], pose: Pose2D, hfov: float, max_range: float = IN_VIEW_RANGE
) -> set[str]:
    """The modes of the sites whose footprint meets the camera's view (`hfov` radians wide,
    `max_range` metres deep) seen from above: a separating-axis test of each footprint
    against the view's polygon, both convex (the view is while `hfov` < 180°). A site the
    agent stands on is in view. Walls in between are not checked."""
    if not sites:
        return set()
    poly = _view_polygon(pose, hfov, max_range)
    r = np.array([s.rect for s in sites], np.float64)  # (n, 4): x0, z0, x1, z1
    corners = np.stack([r[:, [0, 1]], r[:, [2, 1]], r[:, [2, 3]], r[:, [0, 3]]], axis=1)
    edges = np.roll(poly, -1, axis=0) - poly
    axes = np.vstack([[1.0, 0.0], [0.0, 1.0], np.column_stack([-edges[:, 1], edges[:, 0]])])
    axes = axes[np.linalg.norm(axes, axis=1) > 1e-12]
    p_proj = poly @ axes.T  # (points, axes)
    c_proj = corners @ axes.T  # (n, 4, axes)
    apart = (c_proj.max(axis=1) < p_proj.min(axis=0)) | (c_proj.min(axis=1) > p_proj.max(axis=0))
    seen = ~apart.any(axis=1)
    return {s.mode for s, v in zip(sites, seen, strict=True) if v}


def _ratio_difference_ci(
    num_a: np.ndarray, den_a: np.ndarray, num_b: np.ndarray, den_b: np.ndarray,
    n_boot: int, seed: int, level: float = 0.95,
) -> tuple[float, float] | None:
    """Percentile-bootstrap interval of sum(num_a)/sum(den_a) − sum(num_b)/sum(den_b), the
    same episodes resampled for both rates (one entry per episode in each array): a mode in
    view and no site in view happen in the same episodes, so they are not independent.
    None where no resample holds steps of both (a handful of episodes)."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(num_a), size=(n_boot, len(num_a)))
    with np.errstate(invalid="ignore", divide="ignore"):
        a = num_a[idx].sum(axis=1) / den_a[idx].sum(axis=1)
        b = num_b[idx].sum(axis=1) / den_b[idx].sum(axis=1)
    d = (a - b)[np.isfinite(a - b)]
    if d.size == 0:
        return None
    tail = 100 * (1 - level) / 2
    return float(np.percentile(d, tail)), float(np.percentile(d, 100 - tail))


def _failure_mode_rates(
    per_ep: Sequence[dict[str, list[int]]], n_boot: int, seed: int
) -> dict[str, Any]:
    """{mode or NO_SITE_IN_VIEW: {steps, episodes, neural_rate, lo, hi}}, modes with the
    difference to no site in view (``minus_open_floor``, ``diff_lo``, ``diff_hi``)."""
    def col(label: str, i: int) -> np.ndarray:
        return np.array([t.get(label, [0, 0])[i] for t in per_ep], float)

    out: dict[str, Any] = {}
    open_steps, open_neural = col(NO_SITE_IN_VIEW, 0), col(NO_SITE_IN_VIEW, 1)
    for label in (NO_SITE_IN_VIEW, *MODES):
        steps, neural = col(label, 0), col(label, 1)
        if steps.sum() == 0:
            continue
        lo, hi = bootstrap_ratio_ci(neural, steps, n_boot=n_boot, seed=seed)
        row = {"steps": int(steps.sum()), "episodes": int((steps > 0).sum()),
               "neural_rate": float(neural.sum() / steps.sum()), "lo": float(lo),
               "hi": float(hi)}  # fmt: skip
        ci = None
        if label != NO_SITE_IN_VIEW and open_steps.sum() > 0:
            ci = _ratio_difference_ci(neural, steps, open_neural, open_steps, n_boot, seed)
        if ci is not None:
            row["minus_open_floor"] = row["neural_rate"] - float(open_neural.sum()
                                                                 / open_steps.sum())
            row["diff_lo"], row["diff_hi"] = ci
        out[label] = row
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
    agent's evaluation folder; ``failure_modes``: the same by failure mode in view
    (`modes_in_view`; see the module's docstring), over the episodes on scenes with
    sites."""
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
    per_ep_modes: list[dict[str, list[int]]] = []  # episodes on scenes with sites only
    hfov = config.camera_spec.hfov
    sites_by_scene: dict[str, list[FailureSite]] = {}
    env = PointNavEnv(config, episodes=run.episodes, scenes_root=run.scenes_root)
    try:
        for rec in recs:
            ep = run.episodes[int(rec["index"])]
            obs, _ = env.reset(seed=int(rec["seed"]), options={"episode": ep})
            if ep.scene_id not in sites_by_scene:
                sites_by_scene[ep.scene_id] = sites_of(env.scene)
            sites = sites_by_scene[ep.scene_id]
            tally: dict[str, list[int]] = {}
            modes: dict[str, list[int]] = {}
            for a, d in zip(rec["actions"], rec["decisions"], strict=True):
                for label in ["all", *_labels(obs["semantic"], obs["material"], min_fraction)]:
                    t = tally.setdefault(label, [0, 0])
                    t[0] += 1
                    t[1] += int(d)
                if sites:
                    seen = modes_in_view(sites, env.agent.pose, hfov)
                    for label in seen or (NO_SITE_IN_VIEW,):
                        t = modes.setdefault(label, [0, 0])
                        t[0] += 1
                        t[1] += int(d)
                obs, *_ = env.step(int(a))
            per_ep.append(tally)
            if sites:
                per_ep_modes.append(modes)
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
    out["failure_modes"] = {
        "range_m": IN_VIEW_RANGE, "hfov_deg": math.degrees(hfov),
        "episodes": len(per_ep_modes),  # on scenes that record failure sites
        "modes": _failure_mode_rates(per_ep_modes, n_boot, seed) if per_ep_modes else {},
    }  # fmt: skip
    return out


def write_switch_analysis(result: dict[str, Any], out: str | Path) -> dict[str, Path]:
    """switch_in_view.json, a Markdown table and a bar chart (PNG) of the rates."""
    from matplotlib.ticker import PercentFormatter

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = sorted(result["labels"].items(), key=lambda kv: -kv[1]["neural_rate"])
    paths = {"json": out / "switch_in_view.json", "md": out / "switch_in_view.md",
             "png": out / "switch_in_view.png"}  # fmt: skip
    paths["json"].write_text(json.dumps(result, indent=1) + "\n")
    md = ["| in view | steps | episodes | π^n chosen (%) | 95 % CI |", "|---|---|---|---|---|"]
    md += [f"| {k} | {v['steps']} | {v['episodes']} | {100 * v['neural_rate']:.1f} | "
           f"[{100 * v['lo']:.1f}, {100 * v['hi']:.1f}] |" for k, v in rows]  # fmt: skip
    fm = result.get("failure_modes") or {}
    if fm.get("modes"):
        md += ["", f"By failure mode in view (a site within {fm['range_m']:g} m in the "
               f"camera's {fm['hfov_deg']:.0f}° field of view, walls not checked; "
               f"{fm['episodes']} episodes on scenes with sites; intervals over episodes):",
               "", "| in view | steps | episodes | π^n chosen (%) | 95 % CI | "
               "minus open floor (points) |", "|---|---|---|---|---|---|"]  # fmt: skip
        for k, v in fm["modes"].items():
            diff = "" if "minus_open_floor" not in v else (
                f"{100 * v['minus_open_floor']:+.1f} [{100 * v['diff_lo']:+.1f}, "
                f"{100 * v['diff_hi']:+.1f}]")  # fmt: skip
            name = "no site in view (open floor)" if k == NO_SITE_IN_VIEW else k
            md.append(f"| {name} | {v['steps']} | {v['episodes']} | {100 * v['neural_rate']:.1f} "
                      f"| [{100 * v['lo']:.1f}, {100 * v['hi']:.1f}] | {diff} |")
    paths["md"].write_text("\n".join(md) + "\n")
    from hybridnav.eval.charts import figure, rgb, to_image
    from hybridnav.eval.viz import save_png

    fig, ax = figure(680, 90 + 22 * max(len(rows), 1))
    y = np.arange(len(rows))[::-1]
    rates = np.array([100 * v["neural_rate"] for _, v in rows])
    lo = rates - np.array([100 * v["lo"] for _, v in rows])
    hi = np.array([100 * v["hi"] for _, v in rows]) - rates
    ax.barh(y, rates, height=0.65, color=rgb((70, 130, 200)))
    ax.errorbar(rates, y, xerr=[lo, hi], fmt="none", ecolor="black", lw=1.2, capsize=3)
    ax.axvline(50, color="0.6", lw=0.8, ls="--")
    ax.set_yticks(y, [k[:40] for k, _ in rows])
    ax.set_xlim(0, 100)
    ax.xaxis.set_major_formatter(PercentFormatter())
    ax.set_xlabel(r"steps given to $\pi^n$ (95 % CI over episodes)", fontsize=8)
    ax.set_title("share of steps given to the neural planner, by what is in view", fontsize=9)
    ax.tick_params(labelsize=7)
    save_png(to_image(fig), paths["png"])
    return paths
