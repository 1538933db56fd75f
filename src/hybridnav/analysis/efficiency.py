"""Where an agent's SPL goes: `spl_breakdown`.

Why: SPL = (1/N) Σ S_i l_i / max(p_i, l_i) mixes two failings: episodes not solved (each
costs 1/N of SPL) and solved episodes walked the long way ((p_i − l_i) / p_i each). A planner
that solves 90 % of its episodes at SPL 0.70 loses 0.10 to the first and 0.20 to the second;
what to change depends on which, and on *where* the extra metres are walked. This replays an
evaluation's recorded actions in the same env (same seed: the same trajectory, actuation
noise included; only the goal sensor is on, so nothing is rendered and no network runs),
reads the geodesic distance to the goal after every step, and gives each step an *excess*:
the metres it walked beyond the progress it made, m + Δd (0 for a step down the geodesic, 2m
for one straight away from the goal, m for one that gained nothing). A solved episode's loss
is shared over its steps in proportion to their excess, by kind of step:

* ``near_goal``: any step begun within `near` metres (geodesic, default 1) of the goal: the
  approach and the circling before STOP;
* ``away``: other steps that left the agent farther from the goal (Δd > 0): detours,
  wrong turns, backtracking;
* ``sideways``: other steps that gained less than they walked: zig-zags, curves wider than
  the geodesic's, steps that bumped into something.

A failed episode's whole 1/N goes to ``timeout`` (it ran out of steps) or ``stopped_short``.
The five parts sum to 1 − SPL exactly, each with a bootstrap interval over episodes. For a
hybrid run a step's part also goes to the planner that chose it. For the time-outs it says
how near the goal they came: an agent lost far away needs other help than one that circles
the goal without calling STOP.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from hybridnav.eval.metrics import bootstrap_ci
from hybridnav.sim.env import PointNavEnv

__all__ = ["PARTS", "quartiles", "spl_breakdown", "spl_budget_markdown", "write_spl_breakdown"]

PARTS = ("timeout", "stopped_short", "away", "sideways", "near_goal")
_STEP_PARTS = ("away", "sideways", "near_goal")
NEAR = 1.0  # metres (geodesic) from the goal within which a step counts as the approach


def _check_near(near: Any) -> float:
    if isinstance(near, bool) or not isinstance(near, int | float) or not 0 < near < 1e6:
        raise ValueError(f"near must be a positive number of metres, got {near!r}")
    return float(near)


def _interval(x: np.ndarray, n_boot: int, seed: int) -> dict[str, float]:
    lo, hi = bootstrap_ci(x, n_boot=n_boot, seed=seed)
    return {"value": float(x.mean()), "lo": lo, "hi": hi}


def quartiles(values: list[float]) -> dict[str, float] | None:
    """Quartiles (q1, median, q3) of `values`; None for none."""
    if not values:
        return None
    q = np.quantile(np.asarray(values), [0.25, 0.5, 0.75])
    return {"q1": float(q[0]), "median": float(q[1]), "q3": float(q[2])}


def spl_breakdown(
    run_dir: str | Path,
    data_dir: str | Path | None = None,
    max_episodes: int | None = None,
    near: float = NEAR,
    n_boot: int = 1000,
    seed: int = 0,
) -> dict[str, Any]:
    """1 − SPL of an evaluation folder (any agent) split into the parts of `PARTS` (see
    the module docstring), with the metres of excess per solved episode and how near the
    time-outs came to the goal; per planner for a hybrid run."""
    near = _check_near(near)
    from hybridnav.eval.view import failure_tag, load_replayable  # episodes found, checked

    run, recs = load_replayable(run_dir, data_dir, max_episodes)
    if any("actions" not in r for r in recs):
        raise ValueError(f"{run_dir}: its records hold no actions to replay; evaluate again "
                         "with this hybridnav (it records them)")  # fmt: skip
    hybrid = all("decisions" in r for r in recs)
    planners = ("classical", "neural") if hybrid else ()
    n = len(recs)
    part = {k: np.zeros(n) for k in PARTS}  # SPL lost per episode, by part
    by_planner = {p: {k: np.zeros(n) for k in _STEP_PARTS} for p in planners}
    excess_m = {k: [] for k in _STEP_PARTS}  # metres, per solved episode
    solved_path, solved_geo, spl = [], [], np.zeros(n)
    closest_timeout: list[float] = []
    max_steps = int(run.env_config.max_steps)
    config = dataclasses.replace(run.env_config, sensors=("pointgoal_with_gps_compass",))
    env = PointNavEnv(config, episodes=run.episodes, scenes_root=run.scenes_root)
    try:
        for e, rec in enumerate(recs):
            env.reset(seed=int(rec["seed"]), options={"episode": run.episodes[int(rec["index"])]})
            chosen = rec.get("decisions") or "0" * len(rec["actions"])
            d, walked = env.distance_to_goal, 0.0
            closest = d
            kinds, owners, excess = [], [], []
            info: dict[str, Any] = {}
            for a_char, who in zip(rec["actions"], chosen, strict=True):
                _, _, term, trunc, info = env.step(int(a_char))
                m = float(info["path_length"]) - walked
                walked = float(info["path_length"])
                d_next = env.distance_to_goal
                gain = d - d_next
                kind = "near_goal" if d < near else ("away" if gain < 0 else "sideways")
                kinds.append(kind)
                owners.append("neural" if who == "1" else "classical")
                excess.append(max(m - gain, 0.0))
                d = d_next
                closest = min(closest, d)
                if term or trunc:
                    break
            if (int(info.get("steps", 0)) != int(rec["steps"])
                    or bool(info["success"]) != bool(rec["success"])
                    or abs(float(info["spl"]) - float(rec["spl"])) > 1e-6):  # fmt: skip
                raise ValueError(
                    f"{run_dir}: replaying episode {rec['episode_id']} gave {info.get('steps')} "
                    f"steps and SPL {float(info.get('spl', float('nan'))):.4f} where the run "
                    f"recorded {rec['steps']} and {float(rec['spl']):.4f}; the records were "
                    "made by other code or settings: evaluate again into a new --out"
                )
            spl[e] = float(rec["spl"])
            if not rec["success"]:
                timed_out = failure_tag(rec, max_steps).startswith("timeout")
                part["timeout" if timed_out else "stopped_short"][e] = 1.0
                if timed_out:
                    closest_timeout.append(float(closest))
                continue
            loss = 1.0 - spl[e]
            ex = np.asarray(excess)
            total = float(ex.sum())
            solved_path.append(walked)
            solved_geo.append(float(rec["geodesic_distance"]))
            kind_of = np.asarray(kinds)
            for k in _STEP_PARTS:
                excess_m[k].append(float(ex[kind_of == k].sum()))
            if total <= 0:  # no step walked beyond its progress: share the rounding evenly
                ex, total = np.ones_like(ex), float(len(ex))
            for x, k, who in zip(ex, kinds, owners, strict=True):
                share = loss * float(x) / total
                part[k][e] += share
                if hybrid:
                    by_planner[who][k][e] += share
    finally:
        env.close()
    out: dict[str, Any] = {
        "run": str(run_dir),
        "agent": run.config.get("agent"),
        "episodes": n,
        "near_m": near,
        "spl": _interval(spl, n_boot, seed),
        "success": float(np.mean([bool(r["success"]) for r in recs])),
        "lost": {k: _interval(part[k], n_boot, seed) for k in PARTS},
        "solved": {
            "episodes": len(solved_path),
            "path_m": float(np.mean(solved_path)) if solved_path else None,
            "geodesic_m": float(np.mean(solved_geo)) if solved_geo else None,
            "excess_m": {k: (float(np.mean(v)) if v else None) for k, v in excess_m.items()},
        },
        "timeouts": {
            "episodes": len(closest_timeout),
            "came_within_near": int(sum(c < near for c in closest_timeout)),
            "closest_m": quartiles(closest_timeout),
        },
    }
    if hybrid:
        out["lost_by_planner"] = {
            p: {k: _interval(v, n_boot, seed) for k, v in parts.items()}
            for p, parts in by_planner.items()
        }
    return out


_LABELS = {
    "timeout": "failed: ran out of steps",
    "stopped_short": "failed: STOP away from the goal",
    "away": "solved: steps away from the goal",
    "sideways": "solved: steps that gained less than they walked",
    "near_goal": "solved: steps within {near:g} m of the goal",
}


_COLOURS = {
    "spl": (60, 150, 80),
    "timeout": (200, 60, 50),
    "stopped_short": (240, 150, 40),
    "away": (70, 110, 200),
    "sideways": (140, 170, 230),
    "near_goal": (170, 120, 200),
}


def _picture(result: dict[str, Any], path: Path) -> None:
    """One bar of 100 points: the SPL kept, then each part lost, each with its bootstrap
    interval in the legend."""
    from hybridnav.eval.charts import figure, rgb, to_image
    from hybridnav.eval.viz import save_png

    parts = [("spl", result["spl"], "SPL kept")] + [
        (k, result["lost"][k], "lost: " + _LABELS[k].format(near=result["near_m"]))
        for k in PARTS
    ]
    fig, ax = figure(760, 230)
    left = 0.0
    for key, c, label in parts:
        v = 100 * max(c["value"], 0.0)
        ax.barh([0], [v], left=left, height=0.6, color=rgb(_COLOURS[key]),
                label=f"{label}: {v:.1f} [{100 * c['lo']:.1f}, {100 * c['hi']:.1f}]")  # fmt: skip
        left += v
    ax.set_xlim(0, 100)
    ax.set_yticks([])
    ax.set_xlabel("points of SPL (100: every episode solved on its geodesic; 95 % CI)",
                  fontsize=8)  # fmt: skip
    ax.set_title(f"where the SPL goes: {result['agent']}, {result['episodes']} episodes",
                 fontsize=9)  # fmt: skip
    ax.tick_params(labelsize=7)
    fig.legend(loc="outside lower center", ncol=2, fontsize=8, frameon=False)
    save_png(to_image(fig), path)


def write_spl_breakdown(result: dict[str, Any], out: str | Path) -> dict[str, Path]:
    """spl.json, spl.md (the table of parts, then what solved episodes and time-outs
    walked) and spl.png (the same as one bar)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "spl.json", "md": out / "spl.md", "png": out / "spl.png"}
    _picture(result, paths["png"])
    paths["json"].write_text(json.dumps(result, indent=1) + "\n")

    def pts(c: dict[str, float]) -> str:
        return f"{100 * c['value']:.1f} [{100 * c['lo']:.1f}, {100 * c['hi']:.1f}]"

    near = result["near_m"]
    planners = list(result.get("lost_by_planner", {}))
    head = "| SPL lost to | points of SPL (95 % CI) |" + "".join(
        f" of it, steps of the {p} planner |" for p in planners)
    sp = result["spl"]
    md = [f"{result['run']} ({result['agent']}, {result['episodes']} episodes): SPL "
          f"{sp['value']:.3f} [{sp['lo']:.3f}, {sp['hi']:.3f}], Success "
          f"{100 * result['success']:.1f} %; 1 − SPL in points:", "",
          head, "|---|---|" + "---|" * len(planners)]  # fmt: skip
    for k in PARTS:
        cells = "".join(
            f" {pts(result['lost_by_planner'][p][k])} |" if k in _STEP_PARTS else " — |"
            for p in planners
        )
        md.append(f"| {_LABELS[k].format(near=near)} | {pts(result['lost'][k])} |{cells}")
    s, t = result["solved"], result["timeouts"]
    if s["episodes"]:
        ex = s["excess_m"]
        md += ["", f"Solved episodes ({s['episodes']}): {s['path_m']:.2f} m walked for "
               f"{s['geodesic_m']:.2f} m of geodesic on average; excess per episode "
               f"{ex['away']:.2f} m away from the goal, {ex['sideways']:.2f} m sideways, "
               f"{ex['near_goal']:.2f} m within {near:g} m of it."]  # fmt: skip
    if t["episodes"]:
        q = t["closest_m"]
        md += ["", f"Time-outs ({t['episodes']}): {t['came_within_near']} came within {near:g} m "
               f"of the goal; closest approach {q['q1']:.2f} / {q['median']:.2f} / "
               f"{q['q3']:.2f} m (quartiles)."]  # fmt: skip
    paths["md"].write_text("\n".join(md) + "\n")
    return paths


def spl_budget_markdown(results: dict[str, dict[str, Any]]) -> str:
    """One table row per run (`results`: label -> `spl_breakdown` result): its SPL and
    the points each part took; for reports that set several agents side by side."""
    if not results:
        return ""
    near = {r["near_m"] for r in results.values()}
    head = ["run", "episodes", "SPL", *(_LABELS[k].format(near=min(near)) for k in PARTS)]
    md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, r in results.items():
        cells = [label, str(r["episodes"]), f"{r['spl']['value']:.3f}"]
        cells += [f"{100 * r['lost'][k]['value']:.1f}" for k in PARTS]
        md.append("| " + " | ".join(cells) + " |")
    return "\n".join(md) + "\n"
