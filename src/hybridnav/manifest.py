"""Shipping weights: copy a run's weights and write the manifest beside them.

A manifest (``NAME.json`` next to ``NAME.pt``) says how the weights came to be and what
they reach: the exact training command lines (one per start or resume), the seed, env
steps (imitation among them), wall time and processes — all read from the weights' own
metadata, never typed by hand — the file's SHA-256, and the summaries of the evaluations
given (split, camera, noise, n, Success / SPL / SPL^succ with their 95 % intervals, and the
command that reproduces each).
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hybridnav.planners.neural.weights import load_weights
from hybridnav.sim.actuation import format_multiplier

__all__ = ["describe_weights", "export_weights", "format_weights", "not_in_paper"]


def _evaluation(run: Path, weights_name: str) -> dict[str, Any]:
    s = json.loads((run / "summary.json").read_text())
    env = s.get("env_config", {})
    metrics = {k: s["metrics"][k] for k in ("success", "spl", "spl_succ") if k in s["metrics"]}
    split = s.get("split")
    src = f"--split {split}" if split else "--dataset ..."
    from hybridnav.eval.report import camera_label

    cmd = (f"hybridnav evaluate --agent {s['agent']} {src} "
           f"--camera {camera_label(env.get('camera')).rstrip('°')} "
           f"--noise {env.get('depth_noise', 'none')}")
    if env.get("actuation_noise", "none") != "none":
        cmd += f" --actuation {env['actuation_noise']}"
        mult = float(env.get("actuation_noise_multiplier", 1.0))
        if mult != 1.0:  # e.g. Habitat Challenge 2020's 0.5; written exactly, so it reproduces
            cmd += f" --actuation-multiplier {format_multiplier(mult)}"
    if env.get("cull_back_faces"):  # the renderer's opt-in: a rare pixel differs
        cmd += " --cull-back-faces"
    opts = s.get("agent_options", {})
    if "switch_weights" in opts:  # a hybrid: these weights are its switch
        cmd += f" --weights {opts.get('weights')} --switch-weights weights/{weights_name}"
    else:
        cmd += f" --weights weights/{weights_name}"
    if s.get("episodes_requested"):
        cmd += f" --episodes {s['episodes_requested']}"
        if s.get("episodes_spread"):
            cmd += " --spread"
    if s.get("episode_ids"):
        cmd += " --episode-ids " + ",".join(s["episode_ids"])
    return {"agent": s["agent"], "split": split, "camera": env.get("camera"),
            "depth_noise": env.get("depth_noise"), "actuation_noise": env.get("actuation_noise"),
            "actuation_noise_multiplier": env.get("actuation_noise_multiplier", 1.0),
            **({"cull_back_faces": True} if env.get("cull_back_faces") else {}),
            "seed": s.get("seed"), "n": s.get("n"), "metrics": metrics, "command": cmd,
            "run": str(run)}  # fmt: skip


# The network's options that the paper does not have, and what each changes
# (docs/training.md); a manifest lists those a shipped file uses, so its numbers are not quoted
# as the paper's method.
_NOT_IN_PAPER = {
    "goal_in_rnn": "G_t is also fed to the GRU (habitat-baselines' way)",
    "proposals": "the switch's heads also read the two planners' proposals",
    "depth_scan": "the nearest depth of each of that many image strips joins the GRU's input",
    "odometry": "the last step's measured motion (distance, angle) joins G_t",
    "memory_ring": "the nearest obstacle of its own depth-and-odometry map in that many "
                   "directions joins the GRU's input and the heads",
    "stop_within": "STOP is masked where the goal sensor reads the goal farther than this "
                   "(metres), in training and at evaluation",
    "clock": "the share of the episode's step budget already spent joins G_t",
}


# The warm start's options, when set (the weights' meta keeps them; older files do not).
_IMITATION_NOT_IN_PAPER = {
    "hide_prev_action": "the learner saw no previous action while imitating",
    "switch_margin": "the switch's labels hand π^n a step only where it scores better by "
                     "more than this (metres)",
    "switch_sticky": "the switch's labels keep the previous decision unless the other "
                     "planner is better by more than the margin (hysteresis)",
    "clock_start_max": "while imitating, each episode's clock started at a random step up "
                       "to this one, so the labels covered late-episode clocks",
}


def not_in_paper(
    policy: dict[str, Any], imitation_steps: int | None,
    imitation: dict[str, Any] | None = None,
) -> dict[str, str]:  # fmt: skip
    """`option=value: what it does` for each non-paper option a network uses, and, with a
    warm start, the `imitation` options it was trained with."""
    def value(v: Any) -> str:  # as a config file (and --set) writes it
        return str(v).lower() if isinstance(v, bool) else str(v)

    out = {f"policy.{k}={value(policy[k])}": why for k, why in _NOT_IN_PAPER.items()
           if policy.get(k)}  # fmt: skip
    if imitation_steps:
        teacher = (imitation or {}).get("teacher")
        by = f" ({teacher})" if teacher else ""
        out[f"imitation.steps={imitation_steps}"] = (
            f"a DAgger warm start from a teacher{by} before PPO (the issue allows it; PPO "
            "follows)"
        )
        for k, why in _IMITATION_NOT_IN_PAPER.items():
            if k.startswith("switch_") and teacher == "fallback":
                continue  # the margin and hysteresis shape the oracle switch's labels only
            if (imitation or {}).get(k):
                out[f"imitation.{k}={value(imitation[k])}"] = why
        if teacher == "fallback":
            k = (imitation or {}).get("fallback_after")
            out[f"imitation.fallback_after={k}"] = (
                "the switch's labels: the classical planner for this many steps of an "
                "episode, π^n after them (FallbackSwitch's rule)"
            )
            d = (imitation or {}).get("fallback_beyond")
            if d:
                out[f"imitation.fallback_beyond={d}"] = (
                    "after those steps π^n only while the goal sensor reads the goal farther "
                    "than this (metres): FallbackSwitch(fallback_beyond=...)"
                )
    return out


def export_weights(
    weights: str | Path, out: str | Path, evaluations: Sequence[str | Path] = ()
) -> Path:
    """Copy `weights` (a run's weights.pt or checkpoint.pt) to `out` and write the manifest
    `out` with suffix .json; returns the manifest's path."""
    weights, out = Path(weights), Path(out)
    _, info = load_weights(weights)  # refuses anything that is not a weights file
    out.parent.mkdir(parents=True, exist_ok=True)
    if weights.resolve() != out.resolve():
        shutil.copyfile(weights, out)
    meta = dict(info.get("meta", {}))
    evals = []
    for run in evaluations:
        run = Path(run)
        if not (run / "summary.json").exists():
            raise FileNotFoundError(f"{run} has no summary.json: finish the evaluation first")
        evals.append(_evaluation(run, out.name))
    manifest = {
        "file": out.name,
        "sha256": hashlib.sha256(out.read_bytes()).hexdigest(),
        "size_bytes": out.stat().st_size,
        "trained_by": meta.get("commands", []),
        "seed": meta.get("seed"),
        "env_steps": meta.get("env_steps"),
        "imitation_steps": meta.get("imitation_steps"),
        "updates": meta.get("updates"),
        "wall_s": meta.get("wall_s"),
        "processes": meta.get("world_size"),
        "policy": info.get("policy"),
        "not_in_paper": not_in_paper(info.get("policy") or {}, meta.get("imitation_steps"),
                                     meta.get("imitation")),
        "num_actions": info.get("num_actions", 4),
        "camera": info.get("camera"),
        **({"neural_sha256": meta["neural_sha256"]} if meta.get("neural_sha256") else {}),
        # a fine-tune: the file it started from (trained_by and the counts include its run)
        **({"init_weights": meta["init_weights"]} if meta.get("init_weights") else {}),
        "evaluations": evals,
    }
    path = out.with_suffix(".json")
    path.write_text(json.dumps(manifest, indent=1, ensure_ascii=False) + "\n")
    return path


def describe_weights(path: str | Path) -> dict[str, Any]:
    """What a weights file is and needs, from its own metadata (and its manifest, where one
    lies beside it): the kind of network, the camera and task it was trained for (what a
    robot must match), the options not in the paper, how it was trained, and the switch's
    π^n. `hybridnav weights show` prints it."""
    from hybridnav.planners.neural.policy import count_parameters
    from hybridnav.planners.neural.weights import WeightsInfo, file_sha256
    from hybridnav.shipped import shipped_path

    path = shipped_path(path)
    model, info = load_weights(path)  # refuses anything that is not a weights file
    wi = WeightsInfo.from_info(info, path)
    meta, env, cam = wi.meta, wi.env, wi.camera
    out: dict[str, Any] = {
        "file": str(path),
        "sha256": file_sha256(path),
        "size_bytes": path.stat().st_size,
        "kind": wi.kind,
        "num_actions": model.num_actions,
        "parameters": count_parameters(model),
        "camera": {"width": cam.width, "height": cam.height, "hfov_deg": cam.hfov_deg,
                   "vfov_deg": round(math.degrees(cam.vfov), 2),
                   "sensor_height": cam.sensor_height,
                   "preset": wi.preset},
        "task": {k: env[k] for k in ("forward_step", "turn_angle", "min_depth", "max_depth",
                                     "success_radius", "max_steps", "depth_noise",
                                     "actuation_noise", "cull_back_faces") if k in env},
        "policy": info.get("policy"),
        "not_in_paper": not_in_paper(info.get("policy") or {}, meta.get("imitation_steps"),
                                     meta.get("imitation")),
        "training": {k: meta.get(k) for k in ("seed", "env_steps", "imitation_steps", "updates",
                                              "wall_s", "world_size")},
        "trained_by": list(meta.get("commands") or []),
    }  # fmt: skip
    if meta.get("neural_sha256"):
        out["neural_sha256"] = meta["neural_sha256"]
    if meta.get("init_weights"):
        out["init_weights"] = meta["init_weights"]
    manifest = path.with_suffix(".json")
    if manifest.is_file():
        try:
            m = json.loads(manifest.read_text())
            out["manifest"] = {"path": str(manifest), "sha256_matches": m.get("sha256")
                               == out["sha256"], "evaluations": m.get("evaluations", [])}
        except (ValueError, AttributeError):
            out["manifest"] = {"path": str(manifest), "error": "not a JSON manifest"}
    return out


def format_weights(d: dict[str, Any]) -> str:
    """`describe_weights` as the lines `hybridnav weights show` prints."""
    c, t, tr = d["camera"], d["task"], d["training"]
    what = ("the switch π^h (2 actions: classical, neural)" if d["kind"] == "switch"
            else f"a neural planner π^n ({d['num_actions']} actions)")  # fmt: skip
    lines = [
        f"{d['file']}: {what}, {d['parameters']:,} parameters, {d['size_bytes'] / 1e6:.1f} MB, "
        f"SHA-256 {d['sha256'][:12]}…",
        f"camera: {c['width']}x{c['height']}, HFOV {c['hfov_deg']:g}°, VFOV {c['vfov_deg']:g}°, "
        f"mounted {c['sensor_height']:g} m up" + (f" (preset {c['preset']})" if c["preset"]
                                                  else " (a camera of its own)"),
    ]  # fmt: skip
    if t:
        lines.append(
            f"task: forward {t.get('forward_step', '?')} m, turns {t.get('turn_angle', '?')}°, "
            f"depth {t.get('min_depth', '?')}–{t.get('max_depth', '?')} m, success within "
            f"{t.get('success_radius', '?')} m, {t.get('max_steps', '?')} steps; trained with "
            f"depth noise {t.get('depth_noise', '?')}, actuation noise "
            f"{t.get('actuation_noise', '?')}"
            + ("; rendered without back faces (evaluate it with --cull-back-faces)"
               if t.get("cull_back_faces") else "")
        )  # fmt: skip
    if tr.get("env_steps") is not None:
        wall = tr.get("wall_s")
        lines.append(f"training: {tr['env_steps']:,} env steps ({tr.get('imitation_steps') or 0:,}"
                     f" of them imitation), {tr.get('updates')} updates, seed {tr.get('seed')}"
                     + (f", {wall / 60:.0f} min" if wall else ""))  # fmt: skip
    for cmd in d["trained_by"]:
        lines.append(f"  {cmd}")
    for opt, why in d["not_in_paper"].items():
        lines.append(f"not in the paper: {opt}: {why}")
    if "neural_sha256" in d:
        lines.append(f"trained beside the π^n with SHA-256 {d['neural_sha256'][:12]}…")
    m = d.get("manifest")
    if m and "error" not in m:
        ok = "" if m["sha256_matches"] else " (for another file: its SHA-256 differs)"
        lines.append(f"manifest {m['path']}{ok}:")
        for e in m["evaluations"]:
            ms = e.get("metrics", {})

            def pct(k: str, ms: dict = ms) -> str:
                v = ms.get(k) or {}
                return "?" if "mean" not in v else f"{v['mean']:.3f}"

            lines.append(f"  {e.get('agent')} on {e.get('split')} ({e.get('n')} episodes, "
                         f"noise {e.get('depth_noise')}, actuation {e.get('actuation_noise')}): "
                         f"Success {pct('success')}, SPL {pct('spl')}")  # fmt: skip
    elif m:
        lines.append(f"manifest {m['path']}: {m['error']}")
    return "\n".join(lines)
