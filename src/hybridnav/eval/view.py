"""Pictures of evaluated episodes: the path walked on the true map, the agent's Egomap.

An evaluation keeps one light record per episode (its seed and the actions taken) and no
images. Every episode of a run is reproducible from its seed (the env's noise, the dark
surfaces' dropouts) and the agent is deterministic, so `replay` runs the episode again,
keeps what the pictures need (true poses, actions, collisions, the Egomap at chosen steps)
and checks that the replay took the recorded actions, i.e. that it shows what the
evaluation did (code or data changed since would show as a divergence, and is refused).

`episode_picture` draws, left to right: the true top-down map with the path walked (start
green, goal red with its success radius, collisions orange, the end as an arrow), then
the allocentric Egomap (start frame: the start at the centre facing up) at each chosen
step, with the estimated path in blue and the true one in green, so odometry drift shows.
`failure_sheet` lays one small picture per failed episode on a contact sheet.

`rollout_picture` is the paper's Fig. 6: one column per chosen step, rows RGB, depth (what
the agent sensed, noise included, colour-mapped), the true map with the path so far, and
the allocentric Egomap (for agents that keep one: classical and the hybrids, whose
classical planner maps every step; a neural run has no map, and its figure has no Egomap
row rather than a map the agent never had). A hybrid's column titles say which planner
acted at that step. `save_episode(..., gif=True)` is the whole-episode animation (true
map | Egomap, one frame every few steps); `mp4=True` writes the same frames as an mp4 where
imageio-ffmpeg is installed (an optional extra, not a dependency).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from hybridnav.eval import runner
from hybridnav.eval.viz import save_png, topdown_classes, topdown_map
from hybridnav.geometry import Pose2D
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import Episode

__all__ = [
    "EgomapSnapshot",
    "Trace",
    "episode_picture",
    "failure_sheet",
    "failure_tag",
    "load_replayable",
    "load_run",
    "parse_steps",
    "replay",
    "rollout_layout",
    "rollout_picture",
    "save_rollout",
]

_START, _GOAL, _HIT = (30, 160, 60), (220, 30, 30), (255, 140, 0)
_EST, _TRUE = (30, 60, 220), (20, 150, 40)


@dataclass
class EgomapSnapshot:
    """The planner's map when it chose the action of `step`: obstacles/explored (start
    frame), the grid's origin and cell, its pose and goal estimates (x, z, yaw / x, z)."""

    step: int
    obstacles: np.ndarray
    explored: np.ndarray
    origin: np.ndarray
    cell: float
    pose: tuple[float, float, float]
    goal: tuple[float, float] | None


@dataclass
class Trace:
    """One replayed episode: true poses (T + 1, after each of T actions), actions,
    per-step collisions, the planner's pose estimates (start frame; empty for planners
    without a map), Egomap snapshots by step, the final info, the run's record, and the
    scene and navigable grid it ran in; with `replay(frames=True)` also the RGB and depth
    (metres, as sensed) by step, and for a hybrid its decisions (one digit a step); the
    steps asked for and the depth range (for the pictures)."""

    record: dict[str, Any]
    episode: Episode
    positions: np.ndarray
    yaws: np.ndarray
    actions: list[int]
    collided: list[bool]
    estimates: np.ndarray
    snapshots: dict[int, EgomapSnapshot] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    frames: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    decisions: str = ""
    requested: tuple[int | str, ...] = ()
    max_depth: float = 10.0
    max_steps: int = 500
    scene: Any = None
    grid: Any = None
    _maps: dict[Any, Any] = field(default_factory=dict, repr=False)

    @property
    def start_pose(self) -> Pose2D:
        return Pose2D(tuple(float(v) for v in self.positions[0]), float(self.yaws[0]))


@dataclass
class Run:
    """An evaluation's folder read back: its config, records (by index), episodes and
    scenes root, and the env config it ran with."""

    path: Path
    config: dict[str, Any]
    records: dict[int, dict[str, Any]]
    episodes: list[Episode]
    scenes_root: Path
    env_config: EnvConfig


def load_run(run_dir: str | Path, data_dir: str | Path | None = None) -> Run:
    """Read an evaluation folder (``config.json``, ``episodes.jsonl``) and find its
    episodes again; refuses when the dataset's episodes are not those it ran on."""
    path = Path(run_dir).expanduser()
    cfg_path = path / runner.CONFIG_FILE
    if not cfg_path.is_file():
        raise FileNotFoundError(
            f"{path} is not an evaluation folder (no {runner.CONFIG_FILE}); give the --out "
            "folder of a `hybridnav evaluate` run"
        )
    config = json.loads(cfg_path.read_text())
    if config.get("format") != runner.RUN_FORMAT:
        raise ValueError(f"{cfg_path} is not a hybridnav evaluation config")
    source = config["source"]
    episodes, root, _desc = runner._source(
        source.get("split"), source.get("dataset"), source.get("scenes"), data_dir, False,
        source.get("world", 1),
    )
    if runner._episodes_digest(episodes) != config.get("episodes_digest"):
        raise ValueError(
            f"the episodes of {source} are no longer those {path} was evaluated on (the "
            "dataset or the code that builds the split changed); re-run the evaluation to "
            "look at its episodes"
        )
    records = {int(r["index"]): r for r in runner.read_records(path / runner.RECORDS_FILE)}
    env_config = EnvConfig.from_saved(config["env_config"])  # as the run was made
    return Run(path, config, records, episodes, root, env_config)


def load_replayable(
    run_dir: str | Path, data_dir: str | Path | None = None, max_episodes: int | None = None
) -> tuple[Run, list[dict[str, Any]]]:
    """`load_run` and its records in index order (the first `max_episodes`), for the
    analyses that replay them; refuses a run with none."""
    run = load_run(run_dir, data_dir)
    recs = [run.records[i] for i in sorted(run.records)]
    if max_episodes is not None:
        recs = recs[:max_episodes]
    if not recs:
        raise ValueError(f"{run_dir} has no finished episodes to replay")
    return run, recs


def parse_steps(text: str) -> list[int | str]:
    """'0,50,100,last' -> [0, 50, 100, 'last'] ('end' is 'last' too; clear error otherwise)."""
    out: list[int | str] = []
    for part in str(text).split(","):
        part = part.strip().lower()
        if part in ("last", "end"):
            out.append("last")
        elif part.isdigit():
            out.append(int(part))
        else:
            raise ValueError(
                f"--steps {text!r}: give step numbers and 'last' separated by commas, "
                "e.g. 0,50,100,last"
            )
    if not out:
        raise ValueError("--steps is empty; e.g. 0,50,100,last")
    return out


def _map_planner(planner: Any) -> Any:
    """The planner that keeps an Egomap: the agent itself, or a hybrid's classical one."""
    if getattr(planner, "egomap", None) is not None:
        return planner
    inner = getattr(planner, "classical", None)
    return inner if getattr(inner, "egomap", None) is not None else None


def _snapshot(step: int, planner: Any) -> EgomapSnapshot | None:
    planner = _map_planner(planner)
    if planner is None:
        return None
    em = planner.egomap
    goal = getattr(planner, "goal", None)
    return EgomapSnapshot(
        step,
        em.obstacles.copy(),
        em.explored.copy(),
        np.asarray(em.origin, float).copy(),
        float(em.cell),
        (float(em.pose.position[0]), float(em.pose.position[2]), float(em.pose.yaw)),
        None if goal is None else (float(goal[0]), float(goal[1])),
    )


def _sensed_depth(obs: dict[str, np.ndarray], config: EnvConfig) -> np.ndarray | None:
    """The depth the agent sensed, in metres (0: no return), from its observation."""
    if "depth_metres" in obs:
        return np.asarray(obs["depth_metres"], np.float32)[..., 0].copy()
    if "depth" in obs:
        norm = np.asarray(obs["depth"], np.float32)[..., 0]
        metres = config.min_depth + norm * (config.max_depth - config.min_depth)
        return np.where(norm > 0, metres, 0.0).astype(np.float32)
    return None


def replay(
    run: Run,
    index: int,
    steps: Sequence[int | str] = (),
    on_step: Callable[[int, Trace, EgomapSnapshot | None], None] | None = None,
    frames: bool = False,
    rerun: bool = True,
    instrument: Callable[[Any], None] | None = None,
) -> Trace:
    """Run episode `index` of `run` again as the evaluation did (same env config, agent
    and seed), keeping snapshots of the agent's Egomap at `steps` (ints, 'last': the last
    decision). `on_step(step, trace, snapshot)` is called after each step (for
    animations). Raises when the replay does not take the recorded actions.

    `frames`: also keep the RGB and depth the agent saw at `steps` (an RGB camera is added
    where the agent has none: it draws no noise, so nothing else changes). `rerun=False`
    runs no network: it executes the recorded actions, and a classical planner fed the
    same observations (what a hybrid's classical planner does at every step, whoever
    acts) keeps the Egomap; the check is then that the episode ends as recorded. Pictures
    of learned agents' episodes cost seconds instead of a network pass per step.

    `instrument(planner)` is called with the agent once it is built (with `rerun`), before
    the episode starts: the analyses that look inside an agent hook in there."""
    if index not in run.records:
        have = sorted(run.records)
        raise ValueError(
            f"{run.path} has no record of episode index {index}; it holds "
            f"{len(have)} episodes" + (f", indices {have[0]}..{have[-1]}" if have else "")
        )
    rec = run.records[index]
    ep = run.episodes[index]
    if ep.episode_id != rec["episode_id"]:
        raise ValueError(
            f"episode index {index} of the dataset is {ep.episode_id!r}, but the record is of "
            f"{rec['episode_id']!r}; the dataset changed since the evaluation"
        )
    recorded = rec.get("actions")
    if instrument is not None and not rerun:
        raise ValueError("instrument needs the agent: replay it with rerun=True")
    if not rerun and recorded is None:
        raise ValueError(
            f"{run.path}: episode {index} has no recorded actions to replay without the agent; "
            "re-run the evaluation with this hybridnav (it records them)"
        )
    entry = runner._agent(run.config["agent"])
    config = run.env_config
    if entry.sensors is not None:
        config = dataclasses.replace(config, sensors=entry.sensors)
    if frames and "rgb" not in config.sensors:
        config = dataclasses.replace(config, sensors=(*config.sensors, "rgb"))
    # The run's agent options (weights paths) without what describe_options derived.
    options = {
        k: v
        for k, v in run.config.get("agent_options", {}).items()
        if not k.endswith("_sha256") and k != "switch_input"
    }
    env = PointNavEnv(config, episodes=[ep], scenes_root=run.scenes_root)
    try:
        if rerun:
            planner = entry.make(env, **options)
            if instrument is not None:
                instrument(planner)
        else:
            from hybridnav.planners.classical import CLASSICAL_SENSORS, ClassicalPlanner

            has_map = set(CLASSICAL_SENSORS) <= set(config.sensors)
            planner = ClassicalPlanner.for_env(env) if has_map else None
        obs, info = env.reset(seed=int(rec["seed"]), options={"episode": ep})
        if planner is not None:
            planner.reset(env.episode)
        pose = env.agent.pose
        trace = Trace(
            rec,
            ep,
            np.array([pose.xyz]),
            np.array([pose.yaw]),
            [],
            [],
            np.zeros((0, 3)),
            scene=env.scene,
            grid=env.grid,
            requested=tuple(steps),
            max_depth=float(config.max_depth),
            max_steps=int(config.max_steps),
        )
        positions, yaws, est = [pose.xyz], [pose.yaw], []
        last = None
        last_frame: tuple[int, dict[str, np.ndarray]] | None = None
        done, k = False, 0
        while not done:
            if frames:
                frame = {"rgb": np.asarray(obs["rgb"]).copy(), "depth": _sensed_depth(obs, config)}
                if k in steps:
                    trace.frames[k] = frame
                last_frame = (k, frame)
            if rerun:
                action = int(planner.act(obs))
            else:
                if k >= len(recorded):
                    break  # the episode outlives its record: the check below says so
                if planner is not None:
                    planner.act(obs)  # maps as the agent's classical planner did
                action = int(recorded[k])
            snap = None if planner is None else _snapshot(k, planner)
            if snap is not None:
                est.append(snap.pose)
                if k in steps:
                    trace.snapshots[k] = snap
                last = snap
            obs, _r, term, trunc, info = env.step(action)
            if planner is not None:
                planner.observe(action)
            trace.actions.append(action)
            trace.collided.append(bool(info["collided"]))
            pose = env.agent.pose
            positions.append(pose.xyz)
            yaws.append(pose.yaw)
            trace.positions, trace.yaws = np.array(positions), np.array(yaws)
            trace.estimates = np.array(est) if est else np.zeros((0, 3))
            if on_step is not None:
                on_step(k, trace, snap)
            done = term or trunc
            k += 1
        if "last" in steps and last is not None:
            trace.snapshots[last.step] = last
        if "last" in steps and last_frame is not None:
            trace.frames[last_frame[0]] = last_frame[1]
    finally:
        env.close()
    trace.info = info
    decisions = getattr(planner, "decisions", None) if rerun else None
    trace.decisions = (
        "".join(str(int(d)) for d in decisions)
        if decisions is not None
        else str(rec.get("decisions", ""))
    )
    taken = "".join(str(a) for a in trace.actions)
    ends = info["steps"] == rec["steps"] and bool(info["success"]) == bool(rec["success"])
    if (recorded is not None and recorded != taken) or not ends:
        at = next(
            (i for i, (a, b) in enumerate(zip(recorded or "", taken, strict=False)) if a != b), None
        )
        raise RuntimeError(
            f"the replay of episode {ep.episode_id!r} (index {index}) does not take the "
            f"recorded actions ({info['steps']} steps, recorded {rec['steps']}"
            + (f"; first difference at step {at}" if at is not None else "")
            + "): the code or the data changed since the evaluation; re-run it"
        )
    return trace


# -- drawing -------------------------------------------------------------------------------


def failure_tag(record: dict[str, Any], max_steps: int = 500) -> str:
    """A coarse reason for a failed episode, from its record: 'timeout' (ran out of
    steps), 'stopped short' (called STOP away from the goal), with ', collisions' when
    it collided on more than a tenth of its steps."""
    if record.get("success"):
        return "success"
    tag = "timeout" if int(record["steps"]) >= max_steps else "stopped short"
    if int(record.get("collisions", 0)) > 0.1 * max(int(record["steps"]), 1):
        tag += ", collisions"
    return tag


def _font() -> ImageFont.ImageFont:
    return ImageFont.load_default()


def _arrow(
    draw: ImageDraw.ImageDraw,
    x: float,
    y: float,
    heading: float,
    size: float,
    fill: tuple[int, int, int],
) -> None:
    """A triangle at (x, y) pointing along `heading` (radians, 0 = up, positive left)."""
    fx, fy = -math.sin(heading), -math.cos(heading)
    lx, ly = -fy, fx
    tip = (x + fx * size, y + fy * size)
    a = (x - fx * size * 0.6 + lx * size * 0.6, y - fy * size * 0.6 + ly * size * 0.6)
    b = (x - fx * size * 0.6 - lx * size * 0.6, y - fy * size * 0.6 - ly * size * 0.6)
    draw.polygon([tip, a, b], fill=fill, outline=(0, 0, 0))


def _disc(draw: ImageDraw.ImageDraw, x: float, y: float, r: float, fill, outline=None) -> None:
    draw.ellipse([x - r, y - r, x + r, y + r], fill=fill, outline=outline)


_CLASSES: dict[tuple, np.ndarray] = {}


def _classes(scene: Any, grid: Any) -> np.ndarray:
    """The scene's top-down classes, once per scene (sampling every triangle takes
    seconds; a gallery of failures draws the same few scenes again and again)."""
    key = (scene.meta.name, scene.n_faces, grid.navigable.shape, grid.origin)
    if key not in _CLASSES:
        if len(_CLASSES) >= 8:
            _CLASSES.pop(next(iter(_CLASSES)))
        _CLASSES[key] = topdown_classes(scene, grid)
    return _CLASSES[key]


def true_map_picture(trace: Trace, scale: int = 4, upto: int | None = None) -> Image.Image:
    """The true top-down map with the path walked (up to step `upto`), start, goal and
    success radius, collisions and the agent's final (or `upto`) pose."""
    grid = trace.grid
    n = len(trace.positions) if upto is None else min(upto + 1, len(trace.positions))
    path = trace.positions[:n]
    if scale not in trace._maps:
        classes = _classes(trace.scene, grid)
        trace._maps[scale] = topdown_map(trace.scene, grid, scale, legend=False, classes=classes)
    img = trace._maps[scale].copy()
    draw = ImageDraw.Draw(img)
    if len(path) > 1:
        rc = grid.world_to_cell(path)
        draw.line(
            [((c + 0.5) * scale, (r + 0.5) * scale) for r, c in rc],
            fill=_EST,
            width=max(1, scale // 2),
        )

    def xy(p: np.ndarray) -> tuple[float, float]:
        r, c = grid.world_to_cell(np.asarray(p, float))
        return (c + 0.5) * scale, (r + 0.5) * scale

    goal = np.asarray(trace.episode.goal_position, float)
    gx, gy = xy(goal)
    rad = trace.episode.goal_radius / grid.cell * scale
    draw.ellipse([gx - rad, gy - rad, gx + rad, gy + rad], outline=_GOAL, width=2)
    _disc(draw, gx, gy, max(3, scale), _GOAL)
    sx, sy = xy(path[0])
    _disc(draw, sx, sy, max(4, 1.5 * scale), _START, (0, 0, 0))
    for i, hit in enumerate(trace.collided[: n - 1]):
        if hit:
            hx, hy = xy(trace.positions[i + 1])
            s = max(3, scale)
            draw.line([hx - s, hy - s, hx + s, hy + s], fill=_HIT, width=max(2, scale // 2))
            draw.line([hx - s, hy + s, hx + s, hy - s], fill=_HIT, width=max(2, scale // 2))
    ex, ey = xy(path[-1])
    _arrow(draw, ex, ey, float(trace.yaws[n - 1]), max(4, scale * 1.5), (40, 40, 230))
    return img


def egomap_picture(trace: Trace, snap: EgomapSnapshot, scale: int = 4) -> Image.Image:
    """The Egomap of one snapshot, put into the world by the true start pose so that it
    lies over the true map: obstacles black, explored grey, unknown white (the true
    navigable area faint green, for reference); the estimated
    path blue, the true one green, the goal estimate red, the agent (estimate) an arrow."""
    grid = trace.grid
    start = trace.start_pose
    nz, nx = grid.navigable.shape
    local = trace._maps.get("local")
    if local is None:  # every true cell's centre in the start frame the Egomap is kept in
        cols, rows = np.meshgrid(np.arange(nx), np.arange(nz))
        local = start.world_to_agent(grid.cell_to_world(rows, cols))
        trace._maps["local"] = local
    er = np.floor((local[..., 2] - snap.origin[1]) / snap.cell).astype(np.int64)
    ec = np.floor((local[..., 0] - snap.origin[0]) / snap.cell).astype(np.int64)
    inside = (er >= 0) & (er < snap.obstacles.shape[0]) & (ec >= 0) & (ec < snap.obstacles.shape[1])
    rgb = np.full((nz, nx, 3), 255, np.uint8)
    rgb[grid.navigable] = (232, 244, 232)  # the true free space, faintly, where unknown
    seen = np.zeros((nz, nx), bool)
    obst = np.zeros((nz, nx), bool)
    seen[inside] = snap.explored[er[inside], ec[inside]]
    obst[inside] = snap.obstacles[er[inside], ec[inside]]
    rgb[seen] = (215, 215, 215)
    rgb[obst] = (20, 20, 20)
    img = Image.fromarray(rgb).resize((nx * scale, nz * scale), Image.NEAREST)
    draw = ImageDraw.Draw(img)

    def xy(points: np.ndarray) -> list[tuple[float, float]]:
        rc = grid.world_to_cell(np.asarray(points, float).reshape(-1, 3))
        return [((c + 0.5) * scale, (r + 0.5) * scale) for r, c in rc]

    def from_start(x: np.ndarray, z: np.ndarray) -> np.ndarray:
        return start.agent_to_world(np.stack([x, np.zeros_like(x), z], axis=-1))

    n = snap.step + 1
    if n > 1:
        draw.line(xy(trace.positions[:n]), fill=_TRUE, width=max(1, scale // 2))
    est = trace.estimates[:n]
    if len(est) > 1:
        draw.line(xy(from_start(est[:, 0], est[:, 1])), fill=_EST, width=max(1, scale // 2))
    if snap.goal is not None:
        ((gx, gy),) = xy(from_start(np.array([snap.goal[0]]), np.array([snap.goal[1]])))
        _disc(draw, gx, gy, max(3, scale), _GOAL)
    ((sx, sy),) = xy(trace.positions[:1])
    _disc(draw, sx, sy, max(3, scale), _START, (0, 0, 0))
    ((ax, ay),) = xy(from_start(np.array([snap.pose[0]]), np.array([snap.pose[1]])))
    _arrow(draw, ax, ay, snap.pose[2] + start.yaw, max(5, 2 * scale), _EST)
    return img


def _titled(img: Image.Image, title: str) -> Image.Image:
    out = Image.new("RGB", (img.width, img.height + 16), "white")
    out.paste(img, (0, 16))
    ImageDraw.Draw(out).text((3, 2), title, fill="black", font=_font())
    return out


def _row(images: Sequence[Image.Image], height: int, titles: Sequence[str] = (),
         gap: int = 6) -> Image.Image:  # fmt: skip
    """The images scaled to one height, side by side, each under its title (if any)."""
    scaled = [
        im.resize((max(1, round(im.width * height / im.height)), height), Image.BILINEAR)
        for im in images
    ]
    if titles:
        scaled = [_titled(im, t) for im, t in zip(scaled, titles, strict=True)]
    width = sum(i.width for i in scaled) + gap * (len(scaled) - 1)
    out = Image.new("RGB", (width, scaled[0].height), "white")
    x = 0
    for im in scaled:
        out.paste(im, (x, 0))
        x += im.width + gap
    return out


def caption(trace: Trace) -> str:
    rec = trace.record
    what = "success" if rec["success"] else f"FAILED ({failure_tag(rec, trace.max_steps)})"
    return (
        f"episode {rec['index']} ({rec['episode_id']}, {Path(rec['scene_id']).stem}): {what}; "
        f"SPL {rec['spl']:.2f}, {rec['steps']} steps, {rec['collisions']} collisions, "
        f"{rec['distance_to_goal']:.2f} m left of {rec['geodesic_distance']:.2f} m"
    )


def episode_picture(trace: Trace, height: int = 420) -> Image.Image:
    """True map with the path, then the Egomap at each snapshot, side by side, captioned."""
    panels = [true_map_picture(trace)]
    titles = ["true map, path walked"]
    for step in sorted(trace.snapshots):
        panels.append(egomap_picture(trace, trace.snapshots[step]))
        titles.append(f"Egomap at step {step}")
    body = _row(panels, height, titles)
    out = Image.new("RGB", (max(body.width, 700), body.height + 34), "white")
    d = ImageDraw.Draw(out)
    d.text((4, 3), caption(trace), fill="black", font=_font())
    d.text(
        (4, 17),
        "true map: path walked blue, start green, goal red (circle: success radius), "
        "collisions orange x. Egomap (placed by the true start pose): estimated path blue, "
        "true path green, obstacles black, explored grey, unseen free space faint green",
        fill=(90, 90, 90),
        font=_font(),
    )
    out.paste(body, (0, 34))
    return out


def compact_picture(trace: Trace, height: int = 300) -> Image.Image:
    """The true map with the path and the last Egomap, side by side (for contact sheets)."""
    panels = [true_map_picture(trace)]
    if trace.snapshots:
        panels.append(egomap_picture(trace, trace.snapshots[max(trace.snapshots)]))
    return _row(panels, height)


def failure_sheet(
    pictures: Sequence[tuple[str, Image.Image]],
    columns: int = 3,
    cell: tuple[int, int] = (600, 300),
) -> Image.Image:
    """A contact sheet: one thumbnail (fitted into `cell`, width x height) per picture,
    with its caption underneath."""
    if not pictures:
        img = Image.new("RGB", (400, 40), "white")
        ImageDraw.Draw(img).text((6, 12), "no failed episodes", fill="black", font=_font())
        return img
    cols = max(1, min(columns, len(pictures)))
    rows = math.ceil(len(pictures) / cols)
    cw, ch = cell
    cap = 28
    sheet = Image.new("RGB", (cols * cw, rows * (ch + cap)), "white")
    d = ImageDraw.Draw(sheet)
    for i, (text, img) in enumerate(pictures):
        thumb = img.copy()
        thumb.thumbnail((cw - 6, ch - 6))
        x, y = (i % cols) * cw, (i // cols) * (ch + cap)
        sheet.paste(thumb, (x + 3, y + 3))
        for j, line in enumerate(_wrap(text, cw // 6)[:2]):
            d.text((x + 3, y + ch + j * 12), line, fill="black", font=_font())
    return sheet


def _wrap(text: str, width: int) -> list[str]:
    lines, cur = [], ""
    for word in text.split():
        if cur and len(cur) + 1 + len(word) > width:
            lines.append(cur)
            cur = word
        else:
            cur = f"{cur} {word}".strip()
    return lines + ([cur] if cur else [])


_PLANNER_NAMES = {"0": "classical", "1": "neural"}
_ROLLOUT_LABEL_W, _ROLLOUT_HEAD, _ROLLOUT_TITLE, _ROLLOUT_GAP = 64, 34, 16, 4


@dataclass(frozen=True)
class RolloutLayout:
    """Where each panel of a rollout figure lies: `boxes[(row, column)]` = (x0, y0, x1, y1)
    in pixels, rows named 'rgb', 'depth', 'true map', 'egomap'; `steps` by column;
    `zoom`: the integer factor by which RGB and depth are enlarged (nearest neighbour, so
    every camera pixel is a zoom x zoom block); `size`: the figure's (width, height)."""

    steps: tuple[int, ...]
    rows: tuple[str, ...]
    boxes: dict[tuple[str, int], tuple[int, int, int, int]]
    zoom: int
    size: tuple[int, int]


def _rollout_steps(trace: Trace) -> tuple[list[int], list[int | str]]:
    """(the steps the figure shows, in order; the requested ones past the episode's end)."""
    have = sorted(trace.frames)
    last = len(trace.actions) - 1
    past = [s for s in trace.requested if isinstance(s, int) and s > last]
    return have, past


def rollout_layout(trace: Trace, min_height: int = 200) -> RolloutLayout:
    """The rollout figure's grid for `trace` (one column per step with frames): RGB and
    depth at an integer zoom of at least `min_height` pixels high, maps fitted below."""
    steps, _ = _rollout_steps(trace)
    if not steps:
        raise ValueError("the trace holds no frames: replay it with frames=True and some steps")
    h, w = trace.frames[steps[0]]["rgb"].shape[:2]
    zoom = max(1, math.ceil(min_height / h))
    cw, ch = w * zoom, h * zoom
    nz, nx = trace.grid.navigable.shape
    mh = min(round(cw * nz / nx), 2 * cw)  # a tall map is fitted into twice the width
    rows = ["rgb", "depth", "true map"] + (["egomap"] if trace.snapshots else [])
    heights = {"rgb": ch, "depth": ch, "true map": mh, "egomap": mh}
    boxes = {}
    y = _ROLLOUT_HEAD + _ROLLOUT_TITLE
    for row in rows:
        for j in range(len(steps)):
            x = _ROLLOUT_LABEL_W + j * (cw + _ROLLOUT_GAP)
            boxes[(row, j)] = (x, y, x + cw, y + heights[row])
        y += heights[row] + _ROLLOUT_GAP
    width = _ROLLOUT_LABEL_W + len(steps) * (cw + _ROLLOUT_GAP)
    return RolloutLayout(tuple(steps), tuple(rows), boxes, zoom, (width, y))


def _fit(img: Image.Image, size: tuple[int, int]) -> Image.Image:
    """`img` scaled to fit `size` (aspect kept), centred on white."""
    out = Image.new("RGB", size, "white")
    im = img.copy()
    im.thumbnail(size, Image.BILINEAR)
    out.paste(im, ((size[0] - im.width) // 2, (size[1] - im.height) // 2))
    return out


def rollout_picture(trace: Trace, max_depth: float | None = None) -> Image.Image:
    """The paper's Fig. 6 from a trace replayed with frames: a column per step (titled
    with the step and, for a hybrid, the planner that acted), rows RGB, depth (metres,
    colour-mapped, black where no return), true map with the path so far, and the Egomap
    at that step (when the agent keeps one)."""
    from hybridnav.eval.viz import depth_to_rgb

    lay = rollout_layout(trace)
    max_depth = float(max_depth or trace.max_depth)
    fig = Image.new("RGB", lay.size, "white")
    d = ImageDraw.Draw(fig)
    font = _font()
    d.text((4, 3), caption(trace), fill="black", font=font)
    _, past = _rollout_steps(trace)
    note = (
        f"depth 0-{max_depth:g} m (dark blue near, yellow far, black no return); true map: "
        "path so far blue; Egomap: estimated path blue, true green"
    )
    if past:
        note += f"; steps past the end ({len(trace.actions)} steps) left out: " + ", ".join(
            map(str, past)
        )
    d.text((4, 17), note, fill=(90, 90, 90), font=font)
    labels = {"rgb": "RGB", "depth": "depth", "true map": "true map", "egomap": "Egomap"}
    for row in lay.rows:
        y0 = lay.boxes[(row, 0)][1]
        d.text((4, y0 + 4), labels[row], fill="black", font=font)
    for j, step in enumerate(lay.steps):
        title = f"step {step}"
        if trace.decisions and step < len(trace.decisions):
            title += f": {_PLANNER_NAMES.get(trace.decisions[step], '?')} acts"
        x0, y0 = lay.boxes[(lay.rows[0], j)][:2]
        d.text((x0 + 2, y0 - _ROLLOUT_TITLE + 2), title, fill="black", font=font)
        frame = trace.frames[step]
        panels: dict[str, Image.Image] = {
            "rgb": Image.fromarray(np.asarray(frame["rgb"], np.uint8)[..., :3]),
            "true map": true_map_picture(trace, upto=step),
        }
        if frame["depth"] is not None:
            panels["depth"] = Image.fromarray(depth_to_rgb(frame["depth"], max_depth))
        if "egomap" in lay.rows and step in trace.snapshots:
            panels["egomap"] = egomap_picture(trace, trace.snapshots[step])
        for row, img in panels.items():
            x0, y0, x1, y1 = lay.boxes[(row, j)]
            if row in ("rgb", "depth"):  # exact pixels, enlarged
                img = img.resize((x1 - x0, y1 - y0), Image.NEAREST)
            else:
                img = _fit(img, (x1 - x0, y1 - y0))
            fig.paste(img, (x0, y0))
    return fig


def save_rollout(
    run: Run, index: int, steps: Sequence[int | str], out_dir: Path, rerun: bool = True
) -> tuple[Trace, Path]:
    """Replay episode `index` with its frames at `steps` and write ``rollout.png``."""
    trace = replay(run, index, steps, frames=True, rerun=rerun)
    return trace, save_png(rollout_picture(trace), Path(out_dir) / "rollout.png")


def _ffmpeg() -> Any:
    """imageio_ffmpeg, or an error saying how to get it (an optional extra)."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise RuntimeError(
            "an mp4 needs the optional imageio-ffmpeg (pip install imageio-ffmpeg); "
            "--gif writes the same animation without it"
        ) from None
    return imageio_ffmpeg


def _write_mp4(frames: Sequence[Image.Image], path: Path, fps: int = 8) -> Path:
    """The frames as an H.264 mp4, through imageio-ffmpeg (optional)."""
    imageio_ffmpeg = _ffmpeg()
    w, h = frames[0].size
    w, h = w - w % 2, h - h % 2  # H.264 wants even sizes
    tmp = path.with_name(path.stem + ".tmp.mp4")
    writer = imageio_ffmpeg.write_frames(str(tmp), (w, h), fps=fps, macro_block_size=1)
    writer.send(None)
    for f in frames:
        writer.send(np.ascontiguousarray(np.asarray(f.convert("RGB").resize((w, h)))))
    writer.close()
    tmp.replace(path)
    return path


def save_episode(
    run: Run,
    index: int,
    steps: Sequence[int | str],
    out_dir: Path,
    gif: bool = False,
    gif_every: int = 2,
    mp4: bool = False,
) -> tuple[Trace, list[Path]]:
    """Replay episode `index` of `run` and write ``episode.png`` and, with `gif`, the
    whole episode's animation ``episode.gif`` (one frame every `gif_every` steps: the true
    map so far | the Egomap); `mp4`: the same frames as ``episode.mp4`` (needs the
    optional imageio-ffmpeg)."""
    if mp4:
        _ffmpeg()  # say it is missing before the replay, not after
    frames: list[Image.Image] = []
    animate = gif or mp4

    def frame(step: int, trace: Trace, snap: EgomapSnapshot | None) -> None:
        if step % gif_every == 0:
            panels = [true_map_picture(trace, scale=2, upto=step + 1)]
            if snap is not None:
                panels.append(egomap_picture(trace, snap, scale=2))
            frames.append(_titled(_row(panels, 300), f"step {step}"))

    trace = replay(run, index, steps, on_step=frame if animate else None)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [save_png(episode_picture(trace), out_dir / "episode.png")]
    if gif and frames:
        path = out_dir / "episode.gif"
        tmp = path.with_name(path.name + ".tmp")
        frames[0].save(
            tmp, format="GIF", save_all=True, append_images=frames[1:], duration=120, loop=0
        )
        tmp.replace(path)
        written.append(path)
    if mp4 and frames:
        written.append(_write_mp4(frames, out_dir / "episode.mp4"))
    return trace, written


def save_failures(
    run: Run,
    out_dir: Path,
    limit: int | None = None,
    steps: Sequence[int | str] = ("last",),
    rerun: bool = True,
) -> tuple[list[Path], list[dict]]:
    """One picture per failed episode of `run` (``failures/episode_XXXX.png``: the true
    map and the last Egomap) and a contact sheet of them all (``failures.png``); returns
    the paths and the failed records (with a 'tag'). `rerun=False`: see `replay`."""
    max_steps = int(run.env_config.max_steps)
    failed = [r for _i, r in sorted(run.records.items()) if not r["success"]]
    if limit is not None:
        failed = failed[:limit]
    thumbs, written, rows = [], [], []
    for rec in failed:
        trace = replay(run, int(rec["index"]), steps, rerun=rerun)
        img = episode_picture(trace)
        written.append(save_png(img, out_dir / "failures" / f"episode_{rec['index']:04d}.png"))
        tag = failure_tag(rec, max_steps)
        rows.append({**rec, "tag": tag})
        text = (
            f"#{rec['index']} ({Path(rec['scene_id']).stem}) {tag}, "
            f"{rec['distance_to_goal']:.1f} m left of {rec['geodesic_distance']:.1f} m, "
            f"{rec['collisions']} collisions"
        )
        thumbs.append((text, compact_picture(trace)))
    written.append(save_png(failure_sheet(thumbs), out_dir / "failures.png"))
    return written, rows
