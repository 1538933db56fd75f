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
    "load_run",
    "parse_steps",
    "replay",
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
    scene and navigable grid it ran in."""

    record: dict[str, Any]
    episode: Episode
    positions: np.ndarray
    yaws: np.ndarray
    actions: list[int]
    collided: list[bool]
    estimates: np.ndarray
    snapshots: dict[int, EgomapSnapshot] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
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
        source.get("split"), source.get("dataset"), source.get("scenes"), data_dir, False
    )
    if runner._episodes_digest(episodes) != config.get("episodes_digest"):
        raise ValueError(
            f"the episodes of {source} are no longer those {path} was evaluated on (the "
            "dataset or the code that builds the split changed); re-run the evaluation to "
            "look at its episodes"
        )
    records = {int(r["index"]): r for r in runner.read_records(path / runner.RECORDS_FILE)}
    env_config = EnvConfig.from_dict(config["env_config"])
    return Run(path, config, records, episodes, root, env_config)


def parse_steps(text: str) -> list[int | str]:
    """'0,50,100,last' -> [0, 50, 100, 'last'] (clear error otherwise)."""
    out: list[int | str] = []
    for part in str(text).split(","):
        part = part.strip().lower()
        if part == "last":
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


def replay(
    run: Run,
    index: int,
    steps: Sequence[int | str] = (),
    on_step: Callable[[int, Trace, EgomapSnapshot | None], None] | None = None,
) -> Trace:
    """Run episode `index` of `run` again as the evaluation did (same env config, agent
    and seed), keeping snapshots of the agent's Egomap at `steps` (ints, 'last': the last
    decision). `on_step(step, trace, snapshot)` is called after each step (for
    animations). Raises when the replay does not take the recorded actions."""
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
    entry = runner._agent(run.config["agent"])
    config = run.env_config
    if entry.sensors is not None:
        config = dataclasses.replace(config, sensors=entry.sensors)
    # The run's agent options (weights paths) without what describe_options derived.
    options = {
        k: v
        for k, v in run.config.get("agent_options", {}).items()
        if not k.endswith("_sha256") and k != "switch_input"
    }
    env = PointNavEnv(config, episodes=[ep], scenes_root=run.scenes_root)
    try:
        planner = entry.make(env, **options)
        obs, info = env.reset(seed=int(rec["seed"]), options={"episode": ep})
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
        )
        positions, yaws, est = [pose.xyz], [pose.yaw], []
        last = None
        done, k = False, 0
        while not done:
            action = int(planner.act(obs))
            snap = _snapshot(k, planner)
            if snap is not None:
                est.append(snap.pose)
                if k in steps:
                    trace.snapshots[k] = snap
                last = snap
            obs, _r, term, trunc, info = env.step(action)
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
    finally:
        env.close()
    trace.info = info
    recorded = rec.get("actions")
    taken = "".join(str(a) for a in trace.actions)
    if (recorded is not None and recorded != taken) or info["steps"] != rec["steps"]:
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
    what = "success" if rec["success"] else f"FAILED ({failure_tag(rec)})"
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


def save_episode(
    run: Run,
    index: int,
    steps: Sequence[int | str],
    out_dir: Path,
    gif: bool = False,
    gif_every: int = 2,
) -> tuple[Trace, list[Path]]:
    """Replay episode `index` of `run` and write ``episode.png`` (and ``episode.gif``, one
    frame every `gif_every` steps: the true map so far | the Egomap) into `out_dir`."""
    frames: list[Image.Image] = []

    def frame(step: int, trace: Trace, snap: EgomapSnapshot | None) -> None:
        if step % gif_every == 0:
            panels = [true_map_picture(trace, scale=2, upto=step + 1)]
            if snap is not None:
                panels.append(egomap_picture(trace, snap, scale=2))
            frames.append(_titled(_row(panels, 300), f"step {step}"))

    trace = replay(run, index, steps, on_step=frame if gif else None)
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
    return trace, written


def save_failures(
    run: Run, out_dir: Path, limit: int | None = None, steps: Sequence[int | str] = ("last",)
) -> tuple[list[Path], list[dict]]:
    """One picture per failed episode of `run` (``failures/episode_XXXX.png``: the true
    map and the last Egomap) and a contact sheet of them all (``failures.png``); returns
    the paths and the failed records (with a 'tag')."""
    max_steps = int(run.env_config.max_steps)
    failed = [r for _i, r in sorted(run.records.items()) if not r["success"]]
    if limit is not None:
        failed = failed[:limit]
    thumbs, written, rows = [], [], []
    for rec in failed:
        trace = replay(run, int(rec["index"]), steps)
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
