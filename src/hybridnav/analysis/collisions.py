"""What an agent does when it bumps into something: `collision_behaviour`.

Why: Success and SPL say that a learned planner fails, not how. A planner that cannot tell
it is blocked keeps pushing forward into the obstacle (a blocked step leaves its view as it
was); one that notices turns away. This replays an evaluation's recorded actions in the
same env (same seed: the same trajectory, actuation noise included; no network runs again,
and only the frames before collisions are rendered, see below) and tallies, per episode,
the forward steps that collided and the action taken right after each collision. For a
hybrid run, every count is split by the planner that chose the step. Intervals are a
bootstrap over *episodes*. A replay whose collisions differ from the recorded ones is an
error, never a silently different number.

It also asks whether the agent *could have seen* what it hit: the frame it acted on is
rendered again (noiseless depth, only before steps that collided) and a collision counts as
"out of view" where nothing in that frame was nearer than `near` metres (default 0.5: a
forward step is 0.25 m and the body's radius 0.18 m, so anything that blocks the step lies
nearer than that where it is in view at all). A camera at 0.88 m with a narrow vertical
field of view sees no floor near the robot (`CameraSpec.floor_visible_from`: 2.2 m for the
LoCoBot preset), so low furniture and door frames beside the body vanish from the frame just
before they are hit; a planner without a map or memory of them cannot avoid them.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from hybridnav.analysis.efficiency import quartiles
from hybridnav.eval.metrics import bootstrap_ratio_ci
from hybridnav.geometry import Pose2D
from hybridnav.scenes.scene import Scene
from hybridnav.sim.agent import Action
from hybridnav.sim.env import PointNavEnv
from hybridnav.sim.render import Renderer

__all__ = ["collision_behaviour", "nearest_in_view", "write_collision_behaviour"]

_NAMES = {int(a): a.name.lower() for a in Action}
_FIELDS = ("steps", "collided", "forward", "forward_collided", "after_collision",
           "forward_after_collision", "collided_out_of_view")
NEAR = 0.5  # metres: an obstacle that blocks the next step is nearer than this when in view


def _rate(num: np.ndarray, den: np.ndarray, n_boot: int, seed: int) -> dict[str, Any]:
    """The pooled rate num/den over episodes, with its interval (None where den is 0)."""
    total = float(den.sum())
    if total == 0:
        return {"n": 0, "rate": None, "lo": None, "hi": None}
    lo, hi = bootstrap_ratio_ci(num, den, n_boot=n_boot, seed=seed)
    return {"n": int(total), "rate": float(num.sum()) / total, "lo": lo, "hi": hi}


def nearest_in_view(renderer: Renderer, scene: Scene, pose: Pose2D) -> float:
    """The nearest surface (noiseless depth along the optical axis, metres) in the frame of
    `renderer`'s camera from an agent at `pose` in `scene`; inf when nothing is in view."""
    if renderer.scene is not scene:
        renderer.set_scene(scene)
    eye = pose.xyz + np.array([0.0, renderer.camera.sensor_height, 0.0])
    depth = renderer.render(eye, pose.yaw, outputs=("depth",)).depth
    hit = depth[depth > 0]
    return float(hit.min()) if hit.size else float("inf")


def collision_behaviour(
    run_dir: str | Path,
    data_dir: str | Path | None = None,
    max_episodes: int | None = None,
    n_boot: int = 1000,
    seed: int = 0,
    near: float = NEAR,
) -> dict[str, Any]:
    """Collision statistics of an evaluation folder (any agent): the share of steps that
    are forward, of forward steps that collide, and of forward steps right after a
    collision, with the actions taken after collisions, and the share of collisions with
    nothing nearer than `near` metres in the frame acted on; per planner for a hybrid run."""
    if not (isinstance(near, int | float) and 0 < near < float("inf")):
        raise ValueError(f"near must be a positive number of metres, got {near!r}")
    from hybridnav.eval.view import load_replayable  # the run's episodes, found, checked

    run, recs = load_replayable(run_dir, data_dir, max_episodes)
    config = dataclasses.replace(run.env_config, sensors=("pointgoal_with_gps_compass",))
    hybrid = all("decisions" in r for r in recs)
    groups = ("all", "classical", "neural") if hybrid else ("all",)
    # counts[group][field] -> one number per episode
    counts = {g: {f: np.zeros(len(recs)) for f in _FIELDS} for g in groups}
    after = {g: dict.fromkeys(_NAMES.values(), 0) for g in groups}
    seen = {g: [] for g in groups}  # nearest depth in view before each collision
    env = PointNavEnv(config, episodes=run.episodes, scenes_root=run.scenes_root)
    renderer: Renderer | None = None
    try:
        for e, rec in enumerate(recs):
            ep = run.episodes[int(rec["index"])]
            env.reset(seed=int(rec["seed"]), options={"episode": ep})
            chosen = rec.get("decisions") or "0" * len(rec["actions"])
            bumped, n_coll = False, 0
            for a_char, d in zip(rec["actions"], chosen, strict=True):
                a = int(a_char)
                keys = ("all", "neural" if d == "1" else "classical") if hybrid else ("all",)
                pose = env.agent.pose
                _, _, term, trunc, info = env.step(a)
                collided = bool(info["collided"])
                n_coll += collided
                nearest = float("inf")
                if collided:  # render what the agent saw when it chose this step
                    renderer = renderer or Renderer(env.camera)
                    nearest = nearest_in_view(renderer, env.scene, pose)
                for g in keys:
                    c = counts[g]
                    c["steps"][e] += 1
                    c["collided"][e] += collided  # a turn may collide under actuation noise
                    c["forward"][e] += a == Action.MOVE_FORWARD
                    c["forward_collided"][e] += collided and a == Action.MOVE_FORWARD
                    if collided:
                        c["collided_out_of_view"][e] += nearest > near
                        seen[g].append(nearest)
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
        if renderer is not None:
            renderer.close()
    cam = run.env_config.camera_spec
    out: dict[str, Any] = {
        "run": str(run_dir),
        "episodes": len(recs),
        "camera": {"hfov_deg": cam.hfov_deg, "vfov_deg": float(np.degrees(cam.vfov)),
                   "sensor_height": cam.sensor_height,
                   "floor_visible_from_m": cam.floor_visible_from},  # fmt: skip
        "near_m": float(near),
        "planners": {},
    }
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
            "collisions_out_of_view": _rate(c["collided_out_of_view"], c["collided"], n_boot,
                                            seed),  # fmt: skip
            "nearest_in_view_at_collision_m": quartiles(seen[g]),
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

    def metres(q: dict[str, float] | None) -> str:
        return "—" if q is None else " / ".join(f"{q[k]:.2f}" for k in ("q1", "median", "q3"))

    near = result["near_m"]
    md = ["| steps chosen by | steps | collisions | forward (%) | forward steps that collide (%) | "
          "forward right after a collision (%) | after a collision: stop / forward / left / "
          f"right | collisions with nothing nearer than {near:g} m in view (%) | nearest in "
          "view before a collision, m (quartiles) |",
          "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for g, v in result["planners"].items():
        a = " / ".join(str(n) for n in v["actions_after_collision"].values())
        rates = " | ".join(pct(v[k]) for k in ("forward_share", "forward_collides",
                                                 "forward_after_collision"))  # fmt: skip
        md.append(f"| {g} | {v['steps']} | {v['collisions']} | {rates} | {a} | "
                  f"{pct(v['collisions_out_of_view'])} | "
                  f"{metres(v['nearest_in_view_at_collision_m'])} |")  # fmt: skip
    cam = result["camera"]
    md.append("")
    md.append(f"Camera: HFOV {cam['hfov_deg']:.0f}°, VFOV {cam['vfov_deg']:.1f}°, at "
              f"{cam['sensor_height']:.2f} m: no floor nearer than "
              f"{cam['floor_visible_from_m']:.2f} m is in view, so low obstacles close to the "
              "robot are out of the frame.")  # fmt: skip
    paths["md"].write_text("\n".join(md) + "\n")
    return paths
