"""The `hybridnav` command line.

Every sub-command is a thin layer over a library function so that what a user runs
and what a test calls are the same code. Errors about the user's input are printed
as one clear line (set HYBRIDNAV_DEBUG=1 for the traceback).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from hybridnav.scenes.scene import Scene
    from hybridnav.sim.env import EnvConfig
    from hybridnav.sim.render import CameraSpec


def _cmd_scenes_generate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hybridnav.scenes.loaders import save_scene
    from hybridnav.scenes.procedural import SPLITS, generate_scene, scene_seed, world_config

    count = args.count if args.count is not None else SPLITS[args.split]
    if count < 1:
        raise ValueError(f"--count must be at least 1, got {count}")
    scene_seed(args.split, 0, args.seed)  # validates the split name before any work
    gen_config = world_config(args.world)
    out = Path(args.out if args.out else f"data/scenes/{args.split}")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for i in tqdm(range(count), desc=f"scenes {args.split}", unit="scene", disable=args.quiet):
        scene = generate_scene(args.split, i, seed=args.seed, config=gen_config)
        path = save_scene(scene, out / f"{scene.meta.name}.glb")
        written.append(path)
    if not args.quiet:
        print(f"wrote {len(written)} scenes to {out}/")
    return 0


def _cmd_scenes_show(args: argparse.Namespace) -> int:
    from hybridnav.eval.viz import save_png, topdown_map
    from hybridnav.scenes.navmesh import NavLevels, build_navgrid

    scene = _load_with_up_check(args.scene, args.up, refuse=False)
    levels = NavLevels(scene, cell=args.cell, default=build_navgrid(scene, cell=args.cell))
    level = args.level if args.level is not None else levels.heights.index(levels.main)
    grid = levels.grid(level)
    out = Path(args.out) if args.out else Path(args.scene).with_suffix(".top.png")
    from hybridnav.scenes.failure_modes import sites_of

    sites = [] if args.no_sites else sites_of(scene)
    save_png(topdown_map(scene, grid, scale=args.scale, sites=sites), out)
    if args.frames:
        frames_out = out.with_name(out.stem + ".frames.png")
        _render_frames(scene, grid, args.frames, args.camera, args.seed, frames_out)
        print(f"wrote {frames_out}")
    island = grid.largest_island()
    print(
        json.dumps(
            {
                "scene": scene.meta.name,
                "faces": scene.n_faces,
                "bounds_m": np.round(scene.bounds, 2).tolist(),
                "levels_y": [round(h, 3) for h in levels.heights],
                "level": level,
                "navigable_m2": round(float(grid.navigable.sum()) * grid.cell**2, 2),
                "largest_island_m2": round(grid.island_area(island), 2) if island else 0.0,
                "failure_sites": len(sites_of(scene)),
                "picture": str(out),
            }
        )
    )
    return 0


def _cmd_scenes_import_map(args: argparse.Namespace) -> int:
    from hybridnav.scenes.loaders import save_scene
    from hybridnav.scenes.navmesh import build_navgrid
    from hybridnav.scenes.occupancy_map import map_to_scene, read_map

    if Path(args.out).suffix.lower() != ".glb":
        raise ValueError(f"--out {args.out}: the scene is written as a .glb")
    is_yaml = Path(args.map).suffix.lower() in (".yaml", ".yml")
    if is_yaml and tuple(args.origin) != (0.0, 0.0, 0.0):
        raise ValueError(f"{args.map}: a map YAML gives its own origin; drop --origin")
    m = read_map(args.map, cell=args.cell, origin=tuple(args.origin))
    make = map_to_scene
    if args.furnish:
        from hybridnav.scenes.map_furnish import furnished_map_scene as make
    scene = make(
        m, args.wall_height, unknown_is_wall=args.unknown == "wall", name=Path(args.out).stem,
        seed=args.seed, source=str(args.map),
    )  # fmt: skip
    path = save_scene(scene, args.out)
    grid = build_navgrid(scene)
    island = grid.island_area(grid.largest_island())
    print(json.dumps({
        "scene": str(path), "map_cells": list(m.shape), "resolution": m.resolution,
        "faces": scene.n_faces, "largest_island_m2": round(island, 2),
        "rooms_furnished": [r["type"] for r in scene.meta.extra.get("rooms", []) if r["kept"]],
        "navigable_m2": round(float(grid.navigable.sum()) * grid.cell**2, 2),
    }))  # fmt: skip
    return 0


def _cmd_scenes_export_map(args: argparse.Namespace) -> int:
    from hybridnav.scenes.occupancy_map import scene_to_map, write_map

    scene = _load_with_up_check(args.scene, args.up, refuse=False)
    m = scene_to_map(scene, cell=args.cell)
    path = write_map(m, args.out)
    print(json.dumps({"map": str(path), "image": str(path.with_suffix(".pgm")),
                      "cells": list(m.shape), "resolution": m.resolution,
                      "origin": list(m.origin), "free_m2": round(float(m.free.sum()) *
                      m.resolution**2, 2)}))  # fmt: skip
    return 0


def _ros_episode(args: argparse.Namespace):  # noqa: ANN202 - (env, episode)
    """The env and the episode `ros sim` plays, from --split/--world or --dataset/--scenes."""
    import dataclasses

    from hybridnav.sim.env import PointNavEnv
    from hybridnav.sim.episodes import ensure_split, read_dataset

    if args.dataset is not None:
        if args.scenes is None:
            raise ValueError("--dataset goes with --scenes (the dataset's scenes root)")
        episodes, root = read_dataset(args.dataset), Path(args.scenes)
    else:
        data = ensure_split(args.split, args.data_dir, world=args.world)
        if data.dataset_path is None:
            raise ValueError(f"split {args.split!r} has no fixed episodes; use val or custom")
        episodes, root = read_dataset(data.dataset_path), data.scenes_dir
    if args.episode_id is not None:
        found = [e for e in episodes if e.episode_id == args.episode_id]
        if not found:
            first, last = episodes[0].episode_id, episodes[-1].episode_id
            raise ValueError(f"no episode with id {args.episode_id!r} ({len(episodes)} "
                             f"episodes, ids {first}..{last})")  # fmt: skip
        episode = found[0]
    else:
        if not 0 <= args.episode < len(episodes):
            raise ValueError(f"--episode {args.episode}: there are {len(episodes)} episodes "
                             f"(0..{len(episodes) - 1})")  # fmt: skip
        episode = episodes[args.episode]
    args.camera = args.camera or "locobot"
    sensors = ("rgb", "depth_metres", "pointgoal_with_gps_compass")
    config = dataclasses.replace(_env_config(args), sensors=sensors)
    return PointNavEnv(config, episodes=[episode], scenes_root=root), episode


def _cmd_ros_sim(args: argparse.Namespace) -> int:
    from hybridnav.ros import require_ros

    require_ros()
    from hybridnav.ros.sim_node import run_sim

    env, episode = _ros_episode(args)
    print(json.dumps({"episode_id": episode.episode_id, "scene_id": episode.scene_id,
                      "geodesic_distance": episode.geodesic_distance}), flush=True)  # fmt: skip
    out = run_sim(env, episode, seed=args.seed, mode=args.mode, timeout=args.timeout)
    env.close()
    if out is None:
        print("hybridnav ros sim: the episode did not end (no agent drove it?)", file=sys.stderr)
        return 2
    print(json.dumps(out), flush=True)
    return 0


def _cmd_ros_agent(args: argparse.Namespace) -> int:
    from hybridnav.ros import require_ros

    require_ros()
    import rclpy

    from hybridnav.ros.agent_node import AgentNode
    from hybridnav.ros.params import TOPICS, AgentParams
    from hybridnav.sim.render import CameraSpec

    if args.classical:
        cam = _camera_arg(args.camera or "locobot")
        agent = _robot_agent(args, cam if isinstance(cam, CameraSpec) else CameraSpec.preset(cam))
    else:
        agent = _robot_agent(args)
    topics = {k: getattr(args, f"{k}_topic") for k in TOPICS if getattr(args, f"{k}_topic")}
    params = AgentParams(mode=args.mode, name=args.name, max_age=args.max_age,
                         hfov_deg=args.hfov, bumper=args.bumper or "",
                         linear_speed=args.linear_speed, angular_speed=args.angular_speed,
                         record=args.record or "", **topics)  # fmt: skip
    import time

    rclpy.init()
    node = AgentNode(agent, params)
    t0 = time.monotonic()
    try:
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.05)
            if args.exit_on_stop and node.done:
                for _ in range(20):  # let the last messages go out
                    rclpy.spin_once(node, timeout_sec=0.01)
                break
            if args.timeout is not None and time.monotonic() - t0 > args.timeout:
                node.stop(f"timeout: {args.timeout:g} s")
                break
    except KeyboardInterrupt:
        pass
    finally:
        node.stop("shutting down")
        counters = node.counters
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps({"done": node.done, **counters}), flush=True)
    return 0


def _robot_agent(args: argparse.Namespace, classical_camera: CameraSpec | None = None):  # noqa: ANN202
    """The `ros agent` / `ros replay` agent: the classical planner on `classical_camera`
    when one is given, else π^n (--weights) with the switch (--switch-weights) unless
    --neural-only, world 2's shipped pair by default."""
    from hybridnav.eval.agents import PAIRS
    from hybridnav.robot import RobotAgent

    if classical_camera is not None:
        return RobotAgent.classical(classical_camera)
    neural, switch = PAIRS[2]
    switch_weights = None if args.neural_only else (args.switch_weights or switch)
    return RobotAgent.load(args.weights or neural, switch_weights, seed=args.seed)


def _cmd_ros_replay(args: argparse.Namespace) -> int:
    from hybridnav.ros import require_ros

    require_ros()
    from hybridnav.ros.agent_node import replay
    from hybridnav.ros.bag import about
    from hybridnav.sim.render import CameraSpec

    info = about(args.bag) if (Path(args.bag) / "hybridnav.json").is_file() else {}
    weights_given = bool(args.weights or args.switch_weights)
    classical = args.classical or (info.get("kind") == "classical" and not weights_given)
    agent = _robot_agent(args, CameraSpec(**info["camera"]) if classical else None)
    res = replay(args.bag, agent)
    print(json.dumps(res, indent=1))
    return 0 if res["same"] == res["recorded"] == res["replayed"] else 1


def _load_with_up_check(path: str | Path, up: str | None, refuse: bool) -> Scene:
    """Load a mesh; when no --up was given and the other axis fits it far better, warn
    (`refuse` False) or refuse: a z-up scan read y-up is silently half a scene."""
    from hybridnav.scenes.loaders import load_scene
    from hybridnav.scenes.up_axis import other_axis_fits

    scene = load_scene(path, up=up or "y")
    if up is None and (why := other_axis_fits(scene, "y")) is not None:
        if refuse:
            raise ValueError(f"{path}: {why}")
        print(f"hybridnav: warning: {path}: {why}", file=sys.stderr)
    return scene


def _render_frames(scene, grid, n: int, camera: str, seed: int, out: Path) -> Path:
    """Render `n` views from random navigable poses and save RGB|depth|semantic rows."""
    from hybridnav.eval.viz import frame_strip, save_png
    from hybridnav.sim.render import CameraSpec, Renderer

    rng = np.random.default_rng(seed)
    cam = CameraSpec.preset(camera)
    island = grid.largest_island()
    frames = []
    with Renderer(cam) as renderer:
        renderer.set_scene(scene)
        for _ in range(n):
            p = grid.sample_navigable(rng, island=island)
            # Face another navigable point a few metres away: random yaws mostly show a
            # wall at arm's length, which tells a viewer little about the scene.
            for _try in range(20):
                q = grid.sample_navigable(rng, island=island)
                if np.hypot(q[0] - p[0], q[2] - p[2]) > 3.0:
                    break
            yaw = float(np.arctan2(-(q[0] - p[0]), -(q[2] - p[2])))
            eye = np.array([p[0], p[1] + cam.sensor_height, p[2]])
            frames.append(renderer.render(eye, yaw))
    return save_png(frame_strip(frames), out)


def _dataset_out(path: str) -> Path:
    """An --out path for a dataset: it must end in .json.gz (Habitat's gzip JSON)."""
    from hybridnav.sim.episodes import DATASET_SUFFIX

    out = Path(path)
    if not out.name.endswith(DATASET_SUFFIX):
        raise ValueError(f"--out {out}: the dataset is gzip JSON, give a path ending in .json.gz")
    return out


def _cmd_episodes_generate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hybridnav.sim.episodes import (
        generate_for_scenes,
        list_scene_files,
        write_dataset,
    )

    if args.per_scene < 1:
        raise ValueError(f"--per-scene must be at least 1, got {args.per_scene}")
    out = _dataset_out(args.out)
    root = Path(args.scenes)
    files = list_scene_files(root)  # clear errors for a missing or empty folder
    scenes = (
        (path.relative_to(root).as_posix(), _load_with_up_check(path, args.up, refuse=True))
        for path in tqdm(files, desc="episodes", unit="scene", disable=args.quiet)
    )
    episodes = generate_for_scenes(scenes, [args.per_scene] * len(files), args.seed)
    if args.up == "z":  # so that evaluate and train load the scans the same way up
        for e in episodes:
            e.info["up"] = "z"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_dataset(episodes, out)
    geo = np.array([e.geodesic_distance for e in episodes])
    print(
        f"wrote {len(episodes)} episodes over {len(files)} scenes to {out} "
        f"(geodesic distance mean {geo.mean():.2f} m, min {geo.min():.2f} m, max {geo.max():.2f} m)"
    )
    return 0


def _cmd_episodes_hard(args: argparse.Namespace) -> int:
    from hybridnav.analysis.curriculum import hard_dataset
    from hybridnav.sim.episodes import DATASET_SUFFIX

    res = hard_dataset(args.runs, _dataset_out(args.out), repeat=args.repeat, max_spl=args.max_spl,
                       only_hard=args.only_hard, data_dir=args.data_dir)  # fmt: skip
    bar = "failed" if args.max_spl is None else f"failed or SPL < {args.max_spl:g}"
    rest = res["source_episodes"] - len(res["hard"])
    print(
        f"{len(res['hard'])} of {res['evaluated']} evaluated episodes {bar}; wrote "
        f"{res['episodes']} episodes to {res['dataset']} (each hard one {args.repeat}x"
        f"{'' if args.only_hard else f', the other {rest} once'})"
    )
    # A folder of its own: the config's out_dir is the plain run's, which --resume would mix.
    run_name = Path(res["dataset"]).name.removesuffix(DATASET_SUFFIX)
    print(
        "train on it: hybridnav train hybrid --config configs/hybrid_cpu.yaml --neural "
        f"weights/neural_cpu.pt --set split=null --set dataset={res['dataset']} --set "
        f"scenes={res['scenes']} --out runs/hybrid_{run_name}"
    )
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    """The main job: classical / neural / hybrid on val with Redwood+ and the report; with
    --tour a tour of the simulator instead. Missing weights are an error, never the tour."""
    from hybridnav.eval import agents
    from hybridnav.robot import shipped_path

    neural, switch = agents.PAIRS[args.world]
    args.weights = str(shipped_path(args.weights or neural))
    args.switch_weights = str(shipped_path(args.switch_weights or switch))
    weights = [Path(args.weights), Path(args.switch_weights)]
    if not args.tour:
        missing = [str(w) for w in weights if not w.is_file()]
        if missing:
            raise FileNotFoundError(
                f"weights {', '.join(missing)} not found; give --weights/--switch-weights, "
                "train them (the manifests' commands), or run the simulator tour with --tour"
            )
        from hybridnav.demo import run_demo

        res = run_demo(args.out, episodes=args.episodes, noise=args.noise,
                       camera=_default_camera(args.camera, args.weights),
                       workers=args.workers,
                       neural_weights=args.weights,
                       switch_weights=args.switch_weights, seed=args.seed,
                       actuation=args.actuation, random_seeds=args.random_seeds,
                       world=args.world)  # fmt: skip
        table = res["report"]["table2"]
        cols = ["agent", "Success", "SPL", "SPL^succ", "π^n share"]
        print("\n" + " | ".join(cols))
        for row in table:
            print(" | ".join(row.get(c, "") for c in cols))
        print(f"report: {res['paths']['md']} (tables, trajectories, a rollout, failures); "
              f"runs in {args.out}/runs/")
        return 0
    from tqdm import tqdm

    from hybridnav.eval.viz import save_png, topdown_map
    from hybridnav.scenes.loaders import save_scene
    from hybridnav.scenes.navmesh import build_navgrid
    from hybridnav.scenes.procedural import generate_scene

    out = Path(args.out)
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    rows = []
    for i in tqdm(range(args.scenes), desc="demo", unit="scene"):
        scene = generate_scene("val", i, seed=args.seed)
        save_scene(scene, out / "scenes" / f"{scene.meta.name}.glb")
        grid = build_navgrid(scene)
        save_png(topdown_map(scene, grid), out / f"{scene.meta.name}.top.png")
        _render_frames(
            scene, grid, args.frames, args.camera or "sim-eval", args.seed + i,
            out / f"{scene.meta.name}.frames.png",
        )
        rows.append(
            {
                "scene": scene.meta.name,
                "rooms": len(scene.meta.extra.get("rooms", [])),
                "faces": scene.n_faces,
                "navigable_m2": round(float(grid.navigable.sum()) * grid.cell**2, 1),
            }
        )
    print(f"{'scene':<16}{'rooms':>6}{'faces':>9}{'navigable m²':>14}")
    for r in rows:
        print(f"{r['scene']:<16}{r['rooms']:>6}{r['faces']:>9}{r['navigable_m2']:>14}")
    print(f"pictures in {out}/ (top-down maps *.top.png, rendered RGB|depth|semantic *.frames.png)")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from hybridnav.eval.metrics import format_table
    from hybridnav.eval.runner import evaluate

    if args.dataset is not None and args.split is not None:
        raise ValueError("give either --split or --dataset (with --scenes), not both")
    if args.scenes is not None and args.dataset is None:
        raise ValueError("--scenes goes with --dataset FILE.json.gz (the dataset's scenes root)")
    split = args.split if args.split is not None or args.dataset is not None else "val"
    options = _agent_options(args)
    args.camera = _default_camera(args.camera, options.get("weights"))
    config = _env_config(args)
    res = evaluate(
        args.agent,
        config,
        split=split,
        dataset=args.dataset,
        scenes=args.scenes,
        out_dir=args.out,
        episodes=args.episodes,
        spread=args.spread,
        episode_ids=_episode_ids(args.episode_ids),
        seed=args.seed,
        workers=args.workers,
        data_dir=args.data_dir,
        resume=args.resume,
        progress=not args.quiet,
        agent_options=options,
        world=args.world,
    )
    source = (
        f"split {split} (world {args.world})" if args.dataset is None else f"dataset {args.dataset}"
    )
    print(
        f"agent {args.agent} · {source} · noise {args.noise} · actuation "
        f"{_actuation_label(args.actuation, config.actuation_noise_multiplier)} · "
        f"camera {_camera_label(args.camera)} · seed {args.seed} · {res['n']} episodes"
        + (f" ({res['resumed']} from an earlier run)" if res["resumed"] else "")
    )
    print(format_table(res["metrics"]))
    if "neural_share" in res["metrics"]:
        m = res["metrics"]
        print(f"share of steps given to the neural planner {m['neural_share'].mean:.3f} "
              f"[{m['neural_share'].lo:.3f}, {m['neural_share'].hi:.3f}]; switches per "
              f"episode {m['switches'].mean:.1f}")  # fmt: skip
    print(f"n = {res['n']}; per-episode records in {res['records']}, summary in {res['summary']}")
    return 0


def _episode_ids(value: str | None) -> list[str] | None:
    """`evaluate --episode-ids`: "a,b,c" or "@FILE" (one id per line, blank lines and
    #-comments skipped) as a list of ids; None when not given."""
    if value is None:
        return None
    if value.startswith("@"):
        path = Path(value[1:]).expanduser()
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as e:
            raise ValueError(f"--episode-ids {value}: cannot read {path} ({e.strerror}); give "
                             "a file with one episode id per line") from None
        ids = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
    else:
        ids = [i.strip() for i in value.split(",")]
    ids = [i for i in ids if i]
    if not ids:
        raise ValueError(f"--episode-ids {value!r} names no episode id")
    return ids


def _episodes_or_all(text: str) -> int | None:
    """argparse type of `demo --episodes`: a positive count, or 'all' (None)."""
    if text.strip().lower() == "all":
        return None
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give a positive number of episodes or 'all'")
    return n


def _positive_float(text: str) -> float:
    """argparse type of sizes in metres: a finite number above 0."""
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{text!r}: give a positive number of metres")
    return v


def _default_camera(camera: str | None, weights: str | None) -> str | CameraSpec:
    """`camera` if given (a preset name or WxH@HFOV), else the camera the evaluated weights
    were trained with (another field of view would be refused): a preset's name, or a
    robot's own camera; else the LoCoBot camera."""
    if camera:
        return _camera_arg(camera)
    from hybridnav.shipped import shipped_path

    if weights and shipped_path(weights).is_file():  # a shipped name from any folder too
        from hybridnav.planners.neural.weights import weights_info

        info = weights_info(weights)
        return info.preset or info.camera
    return "locobot"


def _camera_arg(text: str) -> str | CameraSpec:
    """--camera: a preset ("locobot", "sim-eval") or a pinhole camera as WxH@HFOV
    ("160x120@69": 160 by 120 pixels, 69° wide)."""
    from hybridnav.sim.render import CameraSpec

    m = re.fullmatch(r"(\d+)x(\d+)@(\d+(?:\.\d*)?)°?", text.strip())
    if m is None:
        if text not in CameraSpec.preset_names():
            presets = ", ".join(CameraSpec.preset_names())
            raise ValueError(f"--camera {text!r}: give a preset ({presets}) or a pinhole "
                             "camera as WxH@HFOV, e.g. 160x120@69")
        return text
    return CameraSpec(width=int(m[1]), height=int(m[2]), hfov_deg=float(m[3]))


def _camera_label(camera: str | CameraSpec) -> str:
    from hybridnav.eval.report import camera_label

    return camera_label(camera if isinstance(camera, str) else vars(camera))


def _env_config(args: argparse.Namespace) -> EnvConfig:
    """The evaluated task's EnvConfig from the flags; a multiplier without a noise model to
    scale is refused rather than silently ignored."""
    import math

    from hybridnav.sim.env import EnvConfig

    mult = args.actuation_multiplier
    if not (math.isfinite(mult) and mult >= 0):
        raise ValueError(f"--actuation-multiplier must be a finite number >= 0, got {mult} "
                         "(1 is PyRobot's full LoCoBot noise; Habitat Challenge 2020 uses 0.5)")
    if str(args.actuation).strip().lower() == "none" and mult != 1.0:
        raise ValueError(f"--actuation-multiplier {mult:g} scales the actuation noise, so it "
                         "needs --actuation locobot (or another noise model), not none")
    fit = getattr(args, "redwood_fit", None)
    return EnvConfig(camera=args.camera, depth_noise=args.noise, actuation_noise=args.actuation,
                     actuation_noise_multiplier=mult,
                     cull_back_faces=bool(getattr(args, "cull_back_faces", False)),
                     **({"redwood_fit": fit} if fit else {}))  # fmt: skip


def _actuation_label(actuation: str, multiplier: float) -> str:
    """`locobot`, or `locobot×0.5` when the noise is scaled."""
    from hybridnav.sim.actuation import format_multiplier

    return actuation + ("" if multiplier == 1.0 else f"×{format_multiplier(multiplier)}")


@dataclass(frozen=True)
class _AgentFlag:
    """An evaluated agent's option that a flag sets: the factory keyword `key` (which agents
    take it is read from their factories, hybridnav.eval.runner.AGENTS, so that it cannot
    fall out of step), the flag's type (None: a switch), its help, what a value must be
    (`ok`, said as `must`) and the value that is the plain run (left out of the options,
    so unlabelled)."""

    key: str
    type: Any
    metavar: str | None
    help: str
    ok: Any = None
    must: str | None = None
    plain: Any = None

    @property
    def flag(self) -> str:
        return "--" + self.key.replace("_", "-")


_AGENT_FLAGS = (
    _AgentFlag("deterministic", None, None,
               "neural agent: argmax actions instead of sampling; hybrid: the switch's most "
               "likely decision (π^n still samples)", plain=False),
    _AgentFlag("temperature", float, "T",
               "neural agent: sample from softmax(logits / T) (not in the paper; default 1, "
               "the trained policy; below 1 nearer its argmax)",
               lambda v: math.isfinite(v) and v > 0, "> 0 (1: the trained policy)", 1.0),
    _AgentFlag("oracle_margin", float, "M",
               "oracle-switch agent: take π^n's proposal only where it is better by more than "
               "M metres on the true geodesic field (default 0)",
               lambda v: math.isfinite(v) and v >= 0, "a distance >= 0 (metres)"),
    _AgentFlag("fallback_after", int, "K",
               "fallback-switch agent: the classical planner for the first K steps, π^n after "
               "them (default 250, half the step limit)", lambda v: v >= 0, "a step count >= 0"),
    _AgentFlag("fallback_beyond", float, "D",
               "fallback-switch agent: after the K steps, π^n only while the goal is farther "
               "than D metres (the goal sensor's distance; default 0: always)",
               lambda v: math.isfinite(v) and v >= 0, "a distance >= 0 (metres)", 0.0),
    _AgentFlag("oracle_sticky", None, None,
               "oracle-switch agent: the margin protects whichever planner drives "
               "(hysteresis; the classical one first)", plain=False),
)  # fmt: skip


def _add_agent_flags(parser: argparse.ArgumentParser) -> None:
    for f in _AGENT_FLAGS:
        if f.type is None:
            parser.add_argument(f.flag, action="store_true", help=f.help)
        else:
            parser.add_argument(f.flag, type=f.type, default=None, metavar=f.metavar,
                                help=f.help)  # fmt: skip


def _takers(key: str) -> list[str]:
    """The agents whose factory takes option `key`."""
    import inspect

    from hybridnav.eval.runner import AGENTS

    return [name for name, entry in AGENTS.items()
            if key in inspect.signature(entry.make).parameters]  # fmt: skip


def _not_for(flag: str, key: str, agent: str) -> ValueError:
    takers = _takers(key)
    names = " and ".join(takers) if len(takers) < 3 else ", ".join(takers)
    return ValueError(f"{flag} is for the {names} agent{'s' if len(takers) > 1 else ''}, "
                      f"not {agent}")


def _agent_options(args: argparse.Namespace) -> dict:
    """The evaluated agent's options from the flags: each flag checked against the agents
    that take it and against its range, before any run folder exists."""
    from hybridnav.eval import agents

    flags = {f.key: f for f in _AGENT_FLAGS}
    given = {k: getattr(args, k, None) for k in flags}
    given = {k: v for k, v in given.items() if v is not None and v is not False}
    if "temperature" in given and "deterministic" in given:
        raise ValueError("--temperature samples; --deterministic takes the argmax: "
                         "give one of them")  # fmt: skip
    for key, value in given.items():
        f = flags[key]
        if args.agent not in _takers(key):
            raise _not_for(f.flag, key, args.agent)
        if f.ok is not None and not f.ok(value):
            raise ValueError(f"{f.flag} must be {f.must}, got {value}")
    classical = _classical_options(getattr(args, "classical_option", None) or [], args.agent)
    for key in ("weights", "switch_weights"):
        if getattr(args, key, None) and args.agent not in _takers(key):
            raise _not_for(f"--{key.replace('_', '-')}", key, args.agent)
    if args.agent not in _takers("weights"):
        return classical
    # a split is evaluated with the pair trained in its world, a --dataset with world 2's
    world = 2 if getattr(args, "dataset", None) is not None else getattr(args, "world", 2)
    neural, switch = agents.PAIRS[world]
    options: dict = {"weights": args.weights or neural, "seed": args.seed}
    if args.agent in _takers("switch_weights"):
        options["switch_weights"] = args.switch_weights or switch
    options.update({k: v for k, v in given.items() if v != flags[k].plain})
    _check_weights(options, getattr(args, "allow_camera_mismatch", False))
    return options


def _check_weights(options: dict, allow_camera_mismatch: bool) -> None:
    """Refuse before the run starts what would fail mid-run or run silently wrong: a switch
    file as π^n (or a π^n as the switch), and a switch trained on another camera than its
    π^n (it would see frames it never trained on) unless asked for."""
    from hybridnav.planners.neural import load_weights
    from hybridnav.robot import check_role, trained_camera_spec
    from hybridnav.shipped import shipped_path

    w, s = options.get("weights"), options.get("switch_weights")
    info = None
    if w and shipped_path(w).is_file():  # shipped names resolve from any folder, as they load
        _, info = load_weights(w)
        check_role(w, info, 4, "π^n (--weights)")
    if s and shipped_path(s).is_file():
        _, sinfo = load_weights(s)
        check_role(s, sinfo, 2, "a switch π^h (--switch-weights)")
        if info is not None and not allow_camera_mismatch:
            cn, cs = trained_camera_spec(info, w), trained_camera_spec(sinfo, s)
            if cn != cs:
                raise ValueError(
                    f"{s} was trained on camera {_camera_label(cs)}, {w} on "
                    f"{_camera_label(cn)}: the switch would see frames it never trained on; "
                    "train the switch beside this π^n, or pass --allow-camera-mismatch"
                )


def _classical_options(pairs: list[str], agent: str) -> dict:
    """`--classical-option KEY=VALUE` pairs: ClassicalConfig fields for the classical
    agent (values read as YAML: 0.2, true, all), checked by building the config."""
    if not pairs:
        return {}
    import dataclasses

    import yaml

    from hybridnav.planners.classical import ClassicalConfig

    if agent != "classical":
        raise ValueError(f"--classical-option is for the classical agent, not {agent}")
    fields = sorted(f.name for f in dataclasses.fields(ClassicalConfig) if f.name != "egomap")
    out: dict = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or key not in fields:
            raise ValueError(f"--classical-option {pair!r}: give KEY=VALUE with KEY one of "
                             f"{', '.join(fields)}")  # fmt: skip
        out[key] = yaml.safe_load(text)
    ClassicalConfig(**out)  # a bad value is the config's clear error, before any episode
    return out


def _command_line(args: argparse.Namespace) -> list[str]:
    """The arguments this command was started with (for manifests)."""
    import shlex

    argv = getattr(args, "argv", None)
    return [shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv)]


def _cmd_train_neural(args: argparse.Namespace) -> int:
    from hybridnav.rl.config import load_train_config
    from hybridnav.rl.hybrid import HybridTrainer
    from hybridnav.rl.trainer import NeuralTrainer

    hybrid = args.train_command == "hybrid"
    config = load_train_config(
        args.config, args.set, out_dir=args.out, seed=args.seed, total_steps=args.total_steps,
        workers=args.workers, neural_weights=getattr(args, "neural", None),
    )  # fmt: skip
    cls = HybridTrainer if hybrid else NeuralTrainer
    command = " ".join(["hybridnav", *(_command_line(args))])
    trainer = cls(config, resume=args.resume, progress=not args.quiet, command=command)
    res = trainer.train()
    if trainer.dist.is_main:
        succ = "-" if res.get("success") is None else f"{res['success']:.3f}"
        spl = "-" if res.get("spl") is None else f"{res['spl']:.3f}"
        print(
            f"trained {res.get('env_steps', 0)} env steps ({res.get('update', 0)} updates, "
            f"{res.get('world_size', 1)} process(es)); last {res.get('phase', '-')} window: "
            f"success {succ}, SPL {spl}; weights in {Path(config.out_dir) / 'weights.pt'}"
        )
    trainer.dist.close()
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    import re

    from hybridnav.eval import view
    from hybridnav.eval.view import load_run, parse_steps, save_episode, save_failures

    path = Path(args.path)
    index = args.episode
    m = re.fullmatch(r"episode_(\d+)", path.name)
    if m and not (path / "config.json").exists() and (path.parent / "config.json").exists():
        if index is not None and index != int(m.group(1)):
            raise ValueError(f"{path} names episode {int(m.group(1))} but --episode is {index}")
        path, index = path.parent, int(m.group(1))
    if index is None and not args.failures:
        raise ValueError(
            f"say which episode of {path} to draw: RUN_DIR/episode_0012, --episode 12, or "
            "--failures for every failed one"
        )
    run = load_run(path, args.data_dir)
    steps = parse_steps(args.steps)
    if args.failures:
        out = Path(args.out) if args.out else path
        written, rows = save_failures(run, out, limit=args.limit, steps=steps)
        for r in rows:
            print(
                f"#{r['index']:<5} {r['episode_id']:<10} {Path(r['scene_id']).stem:<14} "
                f"{r['tag']:<24} {r['distance_to_goal']:5.2f} m left, {r['steps']} steps, "
                f"{r['collisions']} collisions"
            )
        print(f"{len(rows)} failed episodes drawn; contact sheet {written[-1]}")
    if index is not None:
        out = Path(args.out) if args.out and not args.failures else path / f"episode_{index:04d}"
        if args.rollout:
            trace, fig = view.save_rollout(run, index, steps, out)
            written = [fig]
            if args.gif or args.mp4:
                written += save_episode(run, index, steps, out, gif=args.gif, mp4=args.mp4)[1]
        else:
            trace, written = save_episode(run, index, steps, out, gif=args.gif, mp4=args.mp4)
        from hybridnav.eval.view import caption

        print(caption(trace))
        print("wrote " + ", ".join(str(w) for w in written))
    return 0


def _cmd_weights_export(args: argparse.Namespace) -> int:
    from hybridnav.manifest import export_weights

    src = Path(args.run)
    if src.is_dir():
        src = src / "weights.pt"
    path = export_weights(src, args.out, args.eval)
    m = json.loads(path.read_text())
    print(f"wrote {args.out} ({m['size_bytes'] / 1e6:.1f} MB, {m['env_steps']} env steps) and "
          f"{path} with {len(m['evaluations'])} evaluation(s)")  # fmt: skip
    return 0


def _cmd_weights_show(args: argparse.Namespace) -> int:
    from hybridnav.manifest import describe_weights, format_weights
    from hybridnav.shipped import shipped_path

    path = shipped_path(args.weights)
    if not path.is_file():
        raise FileNotFoundError(f"weights file {path} not found (the shipped ones are "
                                "weights/neural_world2.pt, weights/hybrid_world2_paper.pt, ...)")
    d = describe_weights(path)
    print(json.dumps(d, indent=1, ensure_ascii=False) if args.json else format_weights(d))
    return 0


def _cmd_curves(args: argparse.Namespace) -> int:
    from hybridnav.eval.curves import write_curves

    def num(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    res = write_curves(args.runs, args.out, smooth=args.smooth)
    for name, r in res["runs"].items():
        print(f"{name}: {r['updates']} updates, {r['env_steps']} env steps, last {r['phase']}: "
              f"Success {num(r['success'])} (mean of the last {args.smooth} "
              f"{num(r['success_mean'])}), SPL {num(r['spl'])} ({num(r['spl_mean'])})")  # fmt: skip
    print(f"wrote {res['path']}")
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from hybridnav.analysis.in_view import switch_in_view, write_switch_analysis

    if args.collisions + args.spl + args.attribution > 1:
        raise ValueError("analyze takes one of --collisions, --spl, --attribution: run it "
                         "once for each")
    if args.attribution:
        from hybridnav.analysis.attribution import switch_attribution, write_attribution

        res = switch_attribution(args.run, args.data_dir, max_episodes=args.episodes,
                                 every=args.every, min_steps=args.min_steps,
                                 spread=args.spread)  # fmt: skip
        paths = write_attribution(res, args.out or Path(args.run) / "analysis")
        print(paths["md"].read_text().rstrip())
        print(f"{res['episodes']} episodes; wrote {paths['md']}, {paths['png']}, "
              f"{paths['episode_png']}, {paths['json']}")
        return 0
    if args.spl:
        from hybridnav.analysis.efficiency import spl_breakdown, write_spl_breakdown

        res = spl_breakdown(args.run, args.data_dir, max_episodes=args.episodes, near=args.near)
        paths = write_spl_breakdown(res, args.out or Path(args.run) / "analysis")
        print(paths["md"].read_text().rstrip())
        print(f"{res['episodes']} episodes; wrote {paths['md']}, {paths['png']}, {paths['json']}")
        return 0
    if args.collisions:
        from hybridnav.analysis.collisions import collision_behaviour, write_collision_behaviour

        res = collision_behaviour(args.run, args.data_dir, max_episodes=args.episodes)
        paths = write_collision_behaviour(res, args.out or Path(args.run) / "analysis")
        print(paths["md"].read_text().rstrip())
        print(f"{res['episodes']} episodes; wrote {paths['md']}, {paths['json']}")
        return 0
    res = switch_in_view(args.run, args.data_dir, min_fraction=args.min_fraction,
                         max_episodes=args.episodes)  # fmt: skip
    paths = write_switch_analysis(res, args.out or Path(args.run) / "analysis")
    print(paths["md"].read_text().rstrip())
    print(f"{res['episodes']} episodes; wrote {paths['md']}, {paths['png']}, {paths['json']}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from hybridnav.eval.report import build_report, load_runs, write_report

    runs = load_runs(args.runs, partial=args.partial)
    paths = write_report(runs, args.out)
    rep = build_report(runs)
    n_pics = 0
    if args.pictures > 0:
        from hybridnav.demo import pictures_for_runs

        md, files = pictures_for_runs(runs, args.out, args.pictures)
        paths["md"].write_text(paths["md"].read_text() + md)
        n_pics = len(files)
    if args.spl:
        from hybridnav.demo import spl_budget_section

        section = spl_budget_section({str(r.path): Path(r.path) for r in runs})
        paths["md"].write_text(paths["md"].read_text() + section)
    print(f"{len(runs)} runs: Table I {len(rep['table1'])} rows, Table II {len(rep['table2'])}, "
          f"hand-over {len(rep['handover'])}, Table III {len(rep['table3'])}, variants paired "
          f"{len(rep['variants_paired'])}, scene types {len(rep['scene_types'])}, failure modes "
          f"{len(rep['failure_modes'])}; wrote "
          f"{paths['md']} (+ .json, *.csv, {n_pics} pictures)")
    for v in rep["verdicts"]:  # the paired table in words: is each switch above its baselines?
        print(f"  {v['switch']} ({v['noise']}): "
              + ", ".join(f"{k} {c}" for k, c in v.items() if " vs " in k))
    if rep["unused"]:
        print("runs in no table: " + ", ".join(rep["unused"]))
    return 0


def _scenes_parser(sub: argparse._SubParsersAction) -> None:
    scenes = sub.add_parser("scenes", help="generate and inspect scenes")
    ssub = scenes.add_subparsers(dest="scenes_command", required=True)
    g = ssub.add_parser("generate", help="write procedural scenes (.glb + .json sidecar)")
    g.add_argument("--split", default="val", help="train, custom or val (disjoint seed streams)")
    g.add_argument("--count", type=int, default=None, help="number of scenes (default: split size)")
    g.add_argument("--world", type=int, default=2, choices=(1, 2),
                   help="2: the failure modes real robots meet (default); 1: the first world")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--out", default=None, help="output folder (default data/scenes/SPLIT)")
    g.add_argument("--quiet", action="store_true")
    g.set_defaults(func=_cmd_scenes_generate)

    s = ssub.add_parser("show", help="draw a scene's top-down map (classes, navigable area)")
    s.add_argument("scene", help="a .glb/.gltf/.obj/.ply file")
    s.add_argument("--out", default=None, help="PNG path (default SCENE.top.png)")
    s.add_argument("--up", default=None, choices=["y", "z"],
                   help="the mesh's up axis (default y, with a warning when z fits far better)")
    s.add_argument("--scale", type=int, default=4, help="pixels per grid cell")
    s.add_argument("--cell", type=_positive_float, default=0.05,
                   help="grid cell in metres (default 0.05; coarser for very large meshes)")
    s.add_argument("--level", type=int, default=None,
                   help="draw storey N of a multi-storey scan (0 the lowest; default: the "
                   "main floor)")
    s.add_argument("--frames", type=int, default=0, help="also render N views to OUT.frames.png")
    s.add_argument("--camera", default="sim-eval", help="camera preset: locobot or sim-eval")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--no-sites", action="store_true",
                   help="do not outline the failure-mode sites the scene records")
    s.set_defaults(func=_cmd_scenes_show)

    im = ssub.add_parser("import-map", help="a robot's map or a floor plan as a scene: a ROS "
                         "map_server / Nav2 YAML, or a PNG/PGM/NPY grid with --cell")  # fmt: skip
    im.add_argument("map", help="MAP.yaml (its image beside it), or a .png/.pgm/.npy grid")
    im.add_argument("--out", required=True, help="the scene to write (.glb)")
    im.add_argument("--cell", type=_positive_float, default=None,
                    help="metres per pixel of a PNG/PGM/NPY grid (a YAML gives its own)")
    im.add_argument("--origin", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                    metavar=("X", "Y", "YAW"), help="map-frame pose of a grid's lower-left "
                    "corner (default 0 0 0; a YAML gives its own)")  # fmt: skip
    im.add_argument("--wall-height", type=_positive_float, default=2.5,
                    help="metres (default 2.5)")
    im.add_argument("--unknown", choices=["wall", "free"], default="wall",
                    help="what unknown cells (ROS 205, -1) become (default wall)")
    im.add_argument("--furnish", action="store_true",
                    help="furnish the rooms found in the free space as the procedural "
                    "generator does (openings kept clear; never cuts the free space apart)")
    im.add_argument("--seed", type=int, default=0, help="seeds the textures and furniture")
    im.set_defaults(func=_cmd_scenes_import_map)
    ex = ssub.add_parser("export-map", help="a scene's free space as a ROS map_server / "
                         "Nav2 map (YAML + PGM) in the scene frame")  # fmt: skip
    ex.add_argument("scene", help="a .glb/.gltf/.obj/.ply file")
    ex.add_argument("--out", required=True, help="MAP.yaml (MAP.pgm is written beside it)")
    ex.add_argument("--cell", type=_positive_float, default=0.05,
                    help="map resolution in metres (default 0.05)")
    ex.add_argument("--up", default=None, choices=["y", "z"],
                    help="the mesh's up axis (default y, with a warning when z fits far better)")
    ex.set_defaults(func=_cmd_scenes_export_map)


def _ros_parser(sub: argparse._SubParsersAction) -> None:
    ros = sub.add_parser("ros", help="ROS 2: the agent as a node, the simulator as a robot "
                         "(pip install -e '.[ros]')")  # fmt: skip
    rsub = ros.add_subparsers(dest="ros_command", required=True)
    rs = rsub.add_parser("sim", help="one episode as a ROS 2 robot: camera, depth, odometry, "
                         "goal; executes actions from /hybridnav/action")  # fmt: skip
    rs.add_argument("--split", default="val")
    rs.add_argument("--world", type=int, default=2, choices=(1, 2))
    rs.add_argument("--dataset", default=None)
    rs.add_argument("--scenes", default=None)
    rs.add_argument("--episode", type=int, default=0, help="the episode's index")
    rs.add_argument("--episode-id", default=None, help="or its id")
    rs.add_argument("--noise", default="none", help="depth noise: none, redwood or redwood+")
    rs.add_argument("--actuation", default="none")
    rs.add_argument("--actuation-multiplier", type=float, default=1.0)
    rs.add_argument("--camera", default=None, help="preset or WxH@HFOV (default locobot)")
    rs.add_argument("--cull-back-faces", action="store_true")
    rs.add_argument("--seed", type=int, default=0, help="the evaluation's run seed")
    rs.add_argument("--mode", default="action", choices=("action", "cmd_vel"),
                    help="execute discrete actions from /hybridnav/action (default: the "
                    "evaluation's actions, exactly), or integrate /cmd_vel twists")
    rs.add_argument("--timeout", type=float, default=None, help="seconds before giving up")
    rs.add_argument("--data-dir", default=None)
    rs.set_defaults(func=_cmd_ros_sim)
    ra = rsub.add_parser("agent", help="the trained agent as a ROS 2 node (docs/robot.md)")
    ra.add_argument("--weights", default=None, help="π^n (default weights/neural_world2.pt)")
    ra.add_argument("--switch-weights", default=None,
                    help="π^h (default weights/hybrid_world2_paper.pt)")
    ra.add_argument("--neural-only", action="store_true", help="π^n alone")
    ra.add_argument("--classical", action="store_true", help="the classical planner alone")
    ra.add_argument("--camera", default=None, help="with --classical: the depth camera")
    ra.add_argument("--mode", default="cmd_vel", choices=("cmd_vel", "action"),
                    help="twists on /cmd_vel (default), or the raw action on /hybridnav/action")
    ra.add_argument("--max-age", type=_positive_float, default=1.0,
                    help="seconds an input may be old (default 1)")
    ra.add_argument("--hfov", type=float, default=None,
                    help="the camera's horizontal FOV in degrees (default: from CameraInfo)")
    ra.add_argument("--bumper", default=None, help="a std_msgs/Bool bumper topic")
    ra.add_argument("--linear-speed", type=_positive_float, default=0.2,
                    help="m/s of a forward step with --mode cmd_vel (default 0.2)")
    ra.add_argument("--angular-speed", type=_positive_float, default=0.5,
                    help="rad/s of a turn with --mode cmd_vel (default 0.5)")
    ra.add_argument("--name", default="", help="keys the sampling (an episode id: repeatable)")
    from hybridnav.ros.params import topic_defaults

    for k, default in topic_defaults().items():
        ra.add_argument(f"--{k.replace('_', '-')}-topic", default=None, metavar="TOPIC",
                        help=f"default {default}")
    ra.add_argument("--seed", type=int, default=0)
    ra.add_argument("--exit-on-stop", action="store_true", help="exit when the agent stops")
    ra.add_argument("--record", default=None, metavar="DIR",
                    help="write a rosbag2 of the inputs and decisions to a new folder DIR")
    ra.add_argument("--timeout", type=float, default=None)
    ra.set_defaults(func=_cmd_ros_agent)
    rp = rsub.add_parser("replay", help="re-run an agent on a recording (`ros agent --record`) "
                         "and report where its decisions differ")  # fmt: skip
    rp.add_argument("bag", help="the recording's folder")
    rp.add_argument("--weights", default=None)
    rp.add_argument("--switch-weights", default=None)
    rp.add_argument("--neural-only", action="store_true")
    rp.add_argument("--classical", action="store_true")
    rp.add_argument("--seed", type=int, default=0)
    rp.set_defaults(func=_cmd_ros_replay)


def _episodes_parser(sub: argparse._SubParsersAction) -> None:
    episodes = sub.add_parser("episodes", help="sample PointNav episode datasets")
    esub = episodes.add_subparsers(dest="episodes_command", required=True)
    e = esub.add_parser("generate", help="sample episodes on every scene in a folder")
    e.add_argument("--scenes", required=True, help="folder of .glb/.gltf/.obj/.ply scenes")
    e.add_argument("--per-scene", type=int, required=True, help="episodes per scene")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--out", required=True, help="dataset path ending in .json.gz (Habitat format)")
    e.add_argument("--up", default=None, choices=["y", "z"],
                   help="the meshes' up axis (default y; a mesh that fits z far better is "
                   "refused until --up is given)")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.set_defaults(func=_cmd_episodes_generate)
    h = esub.add_parser(
        "hard",
        help="a dataset of the episodes evaluation runs failed, repeated, for training on them",
    )
    h.add_argument("runs", nargs="+", help="`hybridnav evaluate` run folders on one dataset")
    h.add_argument("--out", required=True, help="dataset path ending in .json.gz")
    h.add_argument("--repeat", type=int, default=4,
                   help="how many times each hard episode appears (default 4)")  # fmt: skip
    h.add_argument("--max-spl", type=float, default=None,
                   help="also count successes with an SPL below this as hard")  # fmt: skip
    h.add_argument("--only-hard", action="store_true",
                   help="the hard episodes alone, not the whole dataset with them "
                        "repeated")  # fmt: skip
    h.add_argument("--data-dir", default=None, help="where default splits are cached")
    h.set_defaults(func=_cmd_episodes_hard)


def _evaluate_parser(sub: argparse._SubParsersAction) -> None:
    v = sub.add_parser("evaluate", help="run an agent on a split or dataset; Success, SPL, ...")
    v.add_argument("--agent", required=True, help="agent, e.g. oracle (a wrong name lists all)")
    v.add_argument("--split", default=None, help="default split: val or custom (default val)")
    v.add_argument("--dataset", default=None, help="a Habitat PointNav .json.gz instead of a split")
    v.add_argument("--world", type=int, default=2, choices=(1, 2),
                   help="the split's world: 2 (default, docs/failure_modes.md) or 1 (the first)")
    v.add_argument("--scenes", default=None, help="the scenes root of --dataset")
    v.add_argument("--episodes", type=int, default=None, help="the first N episodes (default all)")
    v.add_argument("--spread", action="store_true",
                   help="with --episodes N: N episodes evenly spaced over the dataset (all its "
                        "scenes) instead of the first N")  # fmt: skip
    v.add_argument("--episode-ids", default=None, metavar="IDS",
                   help="only these episodes: ids separated by commas, or @FILE with one id "
                        "per line (e.g. the failures of another run on the same dataset); "
                        "each has the noise it has in a full run")  # fmt: skip
    v.add_argument("--noise", default="none", help="depth noise: none, redwood or redwood+")
    v.add_argument("--redwood-fit", default=None, choices=("fit-v1", "fit-v2"),
                   help="the built-in Redwood table fit (default fit-v2; fit-v1: what runs "
                        "made before it used)")  # fmt: skip
    v.add_argument("--actuation", default="none", help="actuation noise: none or locobot")
    v.add_argument("--actuation-multiplier", type=float, default=1.0, metavar="X",
                   help="scales the actuation noise (1: PyRobot's LoCoBot noise; Habitat "
                        "Challenge 2020: 0.5); needs --actuation locobot")  # fmt: skip
    v.add_argument("--camera", default=None,
                   help="camera preset (locobot, sim-eval) or WxH@HFOV, e.g. 160x120@69 "
                        "(default: the one the weights were trained with; locobot for agents "
                        "without weights)")  # fmt: skip
    v.add_argument("--cull-back-faces", action="store_true",
                   help="render generated scenes without their opaque back faces (a cheaper "
                        "frame; a rare pixel differs, so results differ from runs "
                        "without it; as `env.cull_back_faces` in training)")  # fmt: skip
    v.add_argument("--out", default="runs/eval", help="run folder (episodes.jsonl, summary.json)")
    v.add_argument("--seed", type=int, default=0, help="seeds every episode's noise")
    v.add_argument("--workers", type=int, default=1, help="worker processes")
    v.add_argument("--data-dir", default=None, help="where default splits are cached")
    v.add_argument(
        "--resume", action=argparse.BooleanOptionalAction, default=True,
        help="skip episodes already in OUT/episodes.jsonl (default); --no-resume starts afresh",
    )  # fmt: skip
    v.add_argument("--weights", default=None,
                   help="π^n weights for neural / hybrid agents (default weights/neural_world2.pt; "
                        "with --world 1: weights/neural_cpu.pt)")
    v.add_argument("--switch-weights", default=None,
                   help="π^h weights for the hybrid agent (default weights/hybrid_world2_paper.pt; "
                        "with --world 1: weights/hybrid_cpu.pt)")
    v.add_argument("--allow-camera-mismatch", action="store_true",
                   help="hybrid: run a switch trained on another camera than its π^n (an "
                   "experiment; refused by default)")
    v.add_argument("--classical-option", action="append", default=None, metavar="KEY=VALUE",
                   help="classical agent: a ClassicalConfig setting (repeatable), e.g. "
                        "collision_marks=all (every blocked step marked, the earlier "
                        "default)")  # fmt: skip
    _add_agent_flags(v)
    v.add_argument("--quiet", action="store_true", help="no progress bar")
    v.set_defaults(func=_cmd_evaluate)


def _train_parser(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser("train", help="train π^n or the switch π^h (PPO; DD-PPO under torchrun)")
    tsub = t.add_subparsers(dest="train_command", required=True)
    for name, what, config in (
        ("neural", "π^n: recurrent PPO (+ optional DAgger warm start)", "neural_cpu"),
        ("hybrid", "π^h, the switch: PPO with π^n frozen (on the custom split)", "hybrid_cpu"),
    ):
        tn = tsub.add_parser(name, help=what)
        tn.add_argument("--config", default=f"configs/{config}.yaml",
                        help="a YAML config file, or a shipped preset by name (e.g. {config})")
        tn.add_argument("--out", default=None, help="run folder (default: the config's out_dir)")
        tn.add_argument("--seed", type=int, default=None)
        tn.add_argument("--total-steps", type=int, default=None, help="env steps, all processes")
        tn.add_argument("--workers", type=int, default=None, help="env worker processes")
        if name == "hybrid":
            tn.add_argument("--neural", default=None, help="π^n's weights (neural_weights)")
        tn.add_argument(
            "--set", action="append", default=[], metavar="KEY=VALUE",
            help="override a config key, e.g. --set ppo.lr=1e-4 (repeatable)",
        )  # fmt: skip
        tn.add_argument("--resume", action="store_true", help="continue the run in --out")
        tn.add_argument("--quiet", action="store_true", help="no progress bar")
        tn.set_defaults(func=_cmd_train_neural)


def _view_parser(sub: argparse._SubParsersAction) -> None:
    w = sub.add_parser("view", help="pictures of evaluated episodes: path, Egomaps, failures")
    w.add_argument("path", help="RUN_DIR/episode_0012, or RUN_DIR with --episode / --failures")
    w.add_argument("--episode", type=int, default=None, help="the episode's index in the run")
    w.add_argument("--steps", default="0,50,100,last",
                   help="steps to draw (Egomaps; --rollout's columns), e.g. 0,50,100,last")
    w.add_argument("--rollout", action="store_true",
                   help="rollout.png (the paper's Fig. 6): RGB, depth, true map, Egomap by step")
    w.add_argument("--gif", action="store_true",
                   help="also episode.gif, an animation of the whole episode")
    w.add_argument("--mp4", action="store_true",
                   help="also episode.mp4 (needs the optional imageio-ffmpeg)")
    w.add_argument("--failures", action="store_true", help="one picture per failed episode")
    w.add_argument("--limit", type=int, default=None, help="with --failures: the first N")
    w.add_argument("--out", default=None, help="output folder (default: in RUN_DIR)")
    w.add_argument("--data-dir", default=None, help="where default splits are cached")
    w.set_defaults(func=_cmd_view)


def _weights_parser(sub: argparse._SubParsersAction) -> None:
    wp = sub.add_parser("weights", help="ship trained weights with their manifest")
    wsub = wp.add_subparsers(dest="weights_command", required=True)
    we = wsub.add_parser("export", help="copy a run's weights and write NAME.json beside them")
    we.add_argument("run", help="a training run folder (its weights.pt) or a weights file")
    we.add_argument("--out", required=True, help="e.g. weights/neural_cpu.pt")
    we.add_argument("--eval", nargs="+", action="extend", default=[],
                    help="evaluation run folders to quote (several, or the flag repeated)")
    we.set_defaults(func=_cmd_weights_export)
    ws = wsub.add_parser("show", help="what a weights file is and needs: its camera (what a "
                                      "robot must match), task, options, training, numbers")
    ws.add_argument("weights", help="a weights file (.pt) or a training checkpoint")
    ws.add_argument("--json", action="store_true", help="print the description as JSON")
    ws.set_defaults(func=_cmd_weights_show)


def _curves_parser(sub: argparse._SubParsersAction) -> None:
    cu = sub.add_parser("curves", help="training curves of runs (metrics.jsonl) as one PNG")
    cu.add_argument("runs", nargs="+", help="training run folders (`hybridnav train --out`)")
    cu.add_argument("--out", default="curves.png", help="the picture (.png)")
    cu.add_argument("--smooth", type=int, default=5,
                    help="running mean of success and SPL over N updates (default 5)")  # fmt: skip
    cu.set_defaults(func=_cmd_curves)


def _analyze_parser(sub: argparse._SubParsersAction) -> None:
    an = sub.add_parser("analyze", help="what the switch learned: its choices by what is in "
                        "view; with --collisions / --spl, how any agent bumps / loses SPL")
    an.add_argument("run", help="evaluation folder of a hybrid / random-switch / oracle-switch / "
                    "fallback-switch (any agent with --collisions or --spl)")
    an.add_argument("--out", default=None, help="output folder (default RUN/analysis)")
    an.add_argument("--min-fraction", type=float, default=0.02,
                    help="share of the image a class must cover to count as in view")
    an.add_argument("--episodes", type=int, default=None, help="the first N episodes only")
    an.add_argument("--spread", action="store_true",
                    help="with --attribution --episodes N: N episodes spread over the run, "
                    "not the first N (a split's first episodes are all one scene's)")
    an.add_argument("--collisions", action="store_true",
                    help="instead: what the agent does after bumping into something (any "
                         "agent; per planner for a hybrid)")  # fmt: skip
    an.add_argument("--spl", action="store_true",
                    help="instead: where SPL is lost (failures, and the metres solved episodes "
                         "walk away from, beside or near the goal; any agent)")  # fmt: skip
    an.add_argument("--attribution", action="store_true",
                    help="instead: which inputs move the learned switch's log-odds for π^n "
                         "since the episode's start (integrated gradients; --agent hybrid)")
    an.add_argument("--every", type=int, default=10,
                    help="with --attribution: explain every N-th step (and every hand-over)")
    an.add_argument("--min-steps", type=int, default=0,
                    help="with --attribution: only episodes of at least N steps (the switch "
                         "hands over in long ones)")
    an.add_argument("--near", type=float, default=1.0,
                    help="with --spl: metres from the goal that count as its approach")
    an.add_argument("--data-dir", default=None, help="where default splits are cached")
    an.set_defaults(func=_cmd_analyze)


def _report_parser(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("report", help="the paper's tables from evaluation run folders")
    r.add_argument("runs", nargs="+", help="run folders of `hybridnav evaluate` (or their parent)")
    r.add_argument("--out", default="runs/report", help="folder for report.md, .json, .csv")
    r.add_argument("--partial", action="store_true",
                   help="also unfinished evaluations (no summary.json yet), over the episodes "
                        "they have recorded: a look at a long run while it goes on")  # fmt: skip
    r.add_argument("--spl", action="store_true",
                   help="add where each run's SPL goes (`analyze --spl` of every run, which "
                        "takes a while on long runs)")  # fmt: skip
    r.add_argument("--pictures", type=int, default=3,
                   help="episodes drawn per setting (Fig. 4 paths; a hybrid's Fig. 6 rollout "
                        "and its failures); 0: tables only")  # fmt: skip
    r.set_defaults(func=_cmd_report)


def _demo_parser(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser("demo", help="the main job: agents on val with Redwood+, table, report")
    d.add_argument("--out", default="out/demo")
    d.add_argument("--episodes", type=_episodes_or_all, default=20,
                   help="val episodes per agent, evenly spaced over the 14 scenes; 'all': "
                        "the 994 of val (Table II; hours on 2 cores)")  # fmt: skip
    d.add_argument("--noise", default="redwood+", help="depth noise: none, redwood, redwood+")
    d.add_argument("--actuation", default="none",
                   help="actuation noise: none, locobot (Table II's second setting)")
    d.add_argument("--random-seeds", type=int, default=1,
                   help="seeds of the random switch (the paper's Table II: 5, mean ± std)")
    d.add_argument("--workers", type=int, default=2, help="worker processes")
    d.add_argument("--weights", default=None,
                   help="π^n weights (default weights/neural_world2.pt; with --world 1: "
                        "weights/neural_cpu.pt)")  # fmt: skip
    d.add_argument("--switch-weights", default=None,
                   help="π^h weights (default weights/hybrid_world2_paper.pt; with --world 1: "
                        "weights/hybrid_cpu.pt)")  # fmt: skip
    d.add_argument("--tour", action="store_true", help="only the simulator tour")
    d.add_argument("--scenes", type=int, default=2, help="tour: number of val scenes")
    d.add_argument("--frames", type=int, default=4, help="tour: rendered views per scene")
    d.add_argument("--camera", default=None,
                   help="camera (default: the one π^n's weights were trained with; tour: "
                        "sim-eval)")  # fmt: skip
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--world", type=int, default=2, choices=(1, 2),
                   help="the val split's world: 2 (default) or 1, each with the pair trained "
                        "in it")  # fmt: skip
    d.set_defaults(func=_cmd_demo)


def build_parser() -> argparse.ArgumentParser:
    """The command line: one function per command adds its parser (and its subcommands)."""
    p = argparse.ArgumentParser(
        prog="hybridnav",
        description="PointGoal navigation that learns whom to trust (classical vs neural).",
    )
    sub = p.add_subparsers(dest="command", required=True)
    for add in (_scenes_parser, _ros_parser, _episodes_parser, _evaluate_parser, _train_parser,
                _view_parser, _weights_parser, _curves_parser, _analyze_parser, _report_parser,
                _demo_parser):  # fmt: skip
        add(sub)
    return p


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    """Our own warnings (a scene file half-read) as one line; others as Python shows them."""
    from hybridnav.scenes.loaders import SceneFileWarning

    out = file or sys.stderr
    if issubclass(category, SceneFileWarning):
        print(f"hybridnav: warning: {message}", file=out)
    else:
        out.write(warnings.formatwarning(message, category, filename, lineno, line))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return int(args.func(args))
    except KeyboardInterrupt:
        print(f"hybridnav: interrupted{_resume_hint(args)}", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, FileExistsError, RuntimeError, OSError) as exc:
        if os.environ.get("HYBRIDNAV_DEBUG"):
            raise
        print(f"hybridnav: error: {_one_line(exc)}", file=sys.stderr)
        return 2


def _one_line(exc: BaseException) -> str:
    """An error as one line; the OS's own ("[Errno 13] Permission denied: 'x'") said with
    the path and what to do."""
    if isinstance(exc, OSError) and exc.errno is not None and exc.filename is not None:
        what = {
            "FileExistsError": "a file of that name is in the way",
            "NotADirectoryError": "a part of the path is a file, not a folder",
            "IsADirectoryError": "it is a folder; name a file",
            "PermissionError": "no permission to write there",
        }.get(type(exc).__name__, exc.strerror or str(exc))
        return f"cannot write {exc.filename}: {what}; choose another --out"
    return str(exc)


def _resume_hint(args: argparse.Namespace) -> str:
    out = getattr(args, "out", None)
    if args.func is _cmd_evaluate:
        return f"; the episodes done are in {out}/episodes.jsonl: the same command resumes"
    if getattr(args, "command", None) == "train":
        return "; its last checkpoint is in the run folder: add --resume to go on"
    return ""


if __name__ == "__main__":
    sys.exit(main())
