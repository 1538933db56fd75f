"""PointNav episodes: sampling on a navigable grid, Habitat's json.gz format, default splits.

Datasets are Habitat PointNav-v1 files, so they move between hybridnav and Habitat: a gzip
JSON object ``{"episodes": [...]}`` whose entries hold exactly the keyword arguments of
Habitat's ``NavigationEpisode`` (``episode_id``, ``scene_id``, ``start_position``,
``start_rotation`` as [x, y, z, w], ``info``, ``goals: [{"position", "radius"}]``,
``shortest_paths``, ``start_room``); Habitat's reader calls ``NavigationEpisode(**episode)``,
so no other key may appear at that level. Extra figures go into ``info``.

Scene ids are paths relative to a *scenes root* (``"val_0_000.glb"``), as Habitat's are
relative to its ``scenes_dir``; `resolve_scene_id` finds the file by that path, else by
file name or stem under the root, so Habitat ids like ``"gibson/Adrian.glb"`` find a user's
``Adrian.glb`` scan.

Sampling follows Habitat's PointNav generator (habitat-lab,
``habitat/datasets/pointnav/pointnav_generator.py``): draw a goal, then up to 10 starts
for it; keep a pair when both lie on the same floor (height difference <= 0.5 m), the
geodesic distance is finite and within [1, 30] m, the island is not tiny (radius >= 1.5 m),
and, when geodesic / euclidean < 1.1, only with probability 20 * (ratio - 0.98)**2.
Starts face a heading drawn uniformly in [0, 2 pi). Two differences, both deliberate: both
ends are drawn on the largest island only (Habitat draws anywhere and rejects pairs on
different islands, which on our one-island apartments changes nothing but wasted draws), and
no action-level shortest path is stored (``shortest_paths`` is null; the oracle follows the
geodesic field instead). A goal whose pair is farther apart in a straight line than the
maximum is rejected before its geodesic field is computed (geodesic >= euclidean).

`ensure_split` builds the default scenes and dataset of a split once per machine and caches
them under a data directory (``data_dir``, else ``$HYBRIDNAV_DATA``, else
``~/.cache/hybridnav``), so that every machine evaluates on the same episodes. A manifest
records the format version, a fingerprint of the code that makes scenes and episodes, the
seed and the counts; the cache is used only when all match and every listed file is there
with its recorded size.
"""

from __future__ import annotations

import contextlib
import gzip
import hashlib
import json
import math
import os
import shutil
import tempfile
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hybridnav.geometry import yaw_to_quat
from hybridnav.scenes.navmesh import AgentSpec, NavGrid, NavLevels
from hybridnav.scenes.scene import Scene

DATASET_SUFFIX = ".json.gz"
DEFAULT_GOAL_RADIUS = 0.2  # metres: Habitat's PointNav success distance
# Habitat's generator constants (pointnav_generator.py): ISLAND_RADIUS_LIMIT, the same-floor
# height check in is_compatible_episode, closest/furthest_dist_limit, the ratio threshold
# geodesic_to_euclid_min_ratio and number_retries_per_target.
ISLAND_RADIUS_LIMIT = 1.5
SAME_FLOOR_HEIGHT = 0.5
MIN_GEODESIC = 1.0
MAX_GEODESIC = 30.0
RATIO_THRESHOLD = 1.1
RETRIES_PER_TARGET = 10
# Default datasets: the sizes of the paper's Gibson splits (train is sampled on the fly).
SPLIT_EPISODES: dict[str, int] = {"train": 0, "custom": 1036, "val": 994}
SPLIT_FORMAT = "hybridnav-split"
SPLIT_FORMAT_VERSION = 1
# Modules whose code decides what a cached split contains: a change to any of them rebuilds.
_SPLIT_CODE = (
    "hybridnav.scenes.procedural",
    "hybridnav.scenes.layout",
    "hybridnav.scenes.furnish",
    "hybridnav.scenes.furniture",
    "hybridnav.scenes.hazards",
    "hybridnav.scenes.failure_modes",
    "hybridnav.scenes.scene",
    "hybridnav.scenes.textures",
    "hybridnav.scenes.primitives",
    "hybridnav.scenes.navmesh",
    "hybridnav.scenes.loaders",
    "hybridnav.sim.episodes",
)
_REQUIRED = ("episode_id", "scene_id", "start_position", "start_rotation", "goals")


class DatasetError(ValueError):
    """An episode dataset could not be read or written; the message names the file, the
    episode and the field, and says what to do."""


# -- episodes ---------------------------------------------------------------------------------


@dataclass
class Episode:
    """One PointNav task: where the agent starts, facing where, and where it must go.

    Positions are world metres (x, y, z) with y up; `start_rotation` is a unit quaternion
    [x, y, z, w] (Habitat's order). `geodesic_distance` is the shortest walking distance,
    which SPL divides by; `info` keeps any other figures of the file's ``info`` dict."""

    episode_id: str
    scene_id: str
    start_position: tuple[float, float, float]
    start_rotation: tuple[float, float, float, float]
    goal_position: tuple[float, float, float]
    geodesic_distance: float
    euclidean_distance: float
    goal_radius: float = DEFAULT_GOAL_RADIUS
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # One representation (tuples of Python floats), so that equality and round trips
        # do not depend on whether a caller passed lists or numpy arrays.
        self.episode_id = str(self.episode_id)
        self.start_position = tuple(float(v) for v in self.start_position)  # type: ignore[assignment]
        self.start_rotation = tuple(float(v) for v in self.start_rotation)  # type: ignore[assignment]
        self.goal_position = tuple(float(v) for v in self.goal_position)  # type: ignore[assignment]
        self.geodesic_distance = float(self.geodesic_distance)
        self.euclidean_distance = float(self.euclidean_distance)
        self.goal_radius = float(self.goal_radius)

    def to_habitat(self) -> dict[str, Any]:
        """The episode as Habitat's PointNav-v1 json entry (NavigationEpisode's kwargs)."""
        info = dict(self.info)
        if math.isfinite(self.geodesic_distance):  # an unrecorded one stays unrecorded
            info["geodesic_distance"] = float(self.geodesic_distance)
        info["euclidean_distance"] = float(self.euclidean_distance)
        return {
            "episode_id": str(self.episode_id),
            "scene_id": str(self.scene_id),
            "start_position": [float(v) for v in self.start_position],
            "start_rotation": [float(v) for v in self.start_rotation],
            "info": info,
            "goals": [
                {
                    "position": [float(v) for v in self.goal_position],
                    "radius": float(self.goal_radius),
                }
            ],
            "shortest_paths": None,
            "start_room": None,
        }

    @classmethod
    def from_habitat(cls, d: Any, where: str = "episode") -> Episode:
        """Parse one Habitat PointNav entry; DatasetError naming `where` and the field that
        is missing or wrong. Only the first goal is used (PointNav has one); a null radius
        gets Habitat's default 0.2 m; a missing euclidean distance is computed."""
        if not isinstance(d, dict):
            raise DatasetError(f"{where}: must be a JSON object, got {type(d).__name__}")
        for key in _REQUIRED:
            if key not in d:
                raise DatasetError(f"{where}: missing field {key!r}")
        eid = d["episode_id"]
        if isinstance(eid, bool) or not isinstance(eid, str | int):
            raise DatasetError(f"{where}: 'episode_id' must be a string, got {eid!r}")
        sid = d["scene_id"]
        if not isinstance(sid, str) or not sid:
            raise DatasetError(f"{where}: 'scene_id' must be a non-empty string, got {sid!r}")
        start = _vector(d["start_position"], 3, f"{where}: 'start_position'")
        rot = _vector(d["start_rotation"], 4, f"{where}: 'start_rotation'")
        norm = math.sqrt(sum(v * v for v in rot))
        if abs(norm - 1.0) > 1e-2:
            raise DatasetError(
                f"{where}: 'start_rotation' {list(rot)} is not a unit quaternion [x, y, z, w] "
                f"(norm {norm:.4f})"
            )
        goals = d["goals"]
        if not isinstance(goals, list) or not goals:
            raise DatasetError(f"{where}: 'goals' must be a non-empty list, got {goals!r}")
        goal = goals[0]
        if not isinstance(goal, dict) or "position" not in goal:
            raise DatasetError(f"{where}: missing field 'goals[0].position'")
        gpos = _vector(goal["position"], 3, f"{where}: 'goals[0].position'")
        radius = goal.get("radius")
        if radius is None:
            radius = DEFAULT_GOAL_RADIUS
        radius = _number(radius, f"{where}: 'goals[0].radius'")
        if radius <= 0:
            raise DatasetError(f"{where}: 'goals[0].radius' must be > 0 m, got {radius}")
        info = d.get("info")
        if info is None:  # habitat-lab accepts it: the geodesic is measured at reset anyway
            info = {}
        if not isinstance(info, dict):
            raise DatasetError(f"{where}: 'info' must be an object or null, got {info!r}")
        geo = math.nan  # not recorded: the env measures it (SPL uses its own)
        if info.get("geodesic_distance") is not None:
            geo = _number(info["geodesic_distance"], f"{where}: 'info.geodesic_distance'")
            if geo < 0:
                raise DatasetError(f"{where}: 'info.geodesic_distance' must be >= 0, got {geo}")
        if "euclidean_distance" in info:
            euc = _number(info["euclidean_distance"], f"{where}: 'info.euclidean_distance'")
        else:
            euc = float(np.linalg.norm(np.subtract(gpos, start)))
        extra = {
            k: v for k, v in info.items() if k not in ("geodesic_distance", "euclidean_distance")
        }
        return cls(
            episode_id=str(eid),
            scene_id=sid,
            start_position=start,  # type: ignore[arg-type]
            start_rotation=rot,  # type: ignore[arg-type]
            goal_position=gpos,  # type: ignore[arg-type]
            geodesic_distance=geo,
            euclidean_distance=euc,
            goal_radius=radius,
            info=extra,
        )


def _number(v: Any, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise DatasetError(f"{what} must be a number, got {v!r}")
    if not math.isfinite(v):
        raise DatasetError(f"{what} must be finite, got {v!r}")
    return float(v)


def _vector(v: Any, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(v, list | tuple) or len(v) != n:
        raise DatasetError(f"{what} must be a list of {n} numbers, got {v!r}")
    return tuple(_number(x, f"{what} [{i}]") for i, x in enumerate(v))


# -- reading and writing ------------------------------------------------------------------------


def _check_suffix(path: Path) -> None:
    if not path.name.endswith(DATASET_SUFFIX):
        raise DatasetError(
            f"{path}: episode datasets are gzip JSON files named *{DATASET_SUFFIX} "
            "(Habitat's PointNav format); give a path ending in .json.gz"
        )


def write_dataset(episodes: Sequence[Episode], path: str | Path) -> Path:
    """Write `episodes` as a Habitat PointNav-v1 ``.json.gz``; returns the path.

    Written to a temporary file in the same folder and moved into place with `os.replace`,
    so a killed writer never leaves a truncated dataset that a later run would trust.
    Episode ids must be unique (Habitat's iterators and our results key on them)."""
    p = Path(path)
    _check_suffix(p)
    if not p.parent.is_dir():
        raise DatasetError(f"{p}: folder {p.parent} does not exist; create it first")
    seen: dict[str, int] = {}
    entries = []
    for i, ep in enumerate(episodes):
        if not isinstance(ep, Episode):
            raise DatasetError(f"{p}: item {i} is a {type(ep).__name__}, not an Episode")
        entry = ep.to_habitat()
        Episode.from_habitat(entry, where=f"{p}: episode {i} (id {ep.episode_id!r})")
        if entry["episode_id"] in seen:
            raise DatasetError(
                f"{p}: episode id {entry['episode_id']!r} is used by episodes "
                f"{seen[entry['episode_id']]} and {i}; ids must be unique"
            )
        seen[entry["episode_id"]] = i
        entries.append(entry)
    text = json.dumps({"episodes": entries}, allow_nan=False, separators=(",", ":"))
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as raw:
            with gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as gz:
                gz.write(text.encode("utf-8"))
            raw.flush()
            os.fsync(raw.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return p


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _load_json_gz(p: Path) -> Any:
    if not p.exists():
        raise FileNotFoundError(f"episode dataset {p} does not exist")
    if p.is_dir():
        raise DatasetError(f"{p} is a folder; give the dataset's .json.gz file")
    try:
        with gzip.open(p, "rb") as f:
            raw = f.read()
    except (gzip.BadGzipFile, EOFError, OSError) as e:
        raise DatasetError(
            f"{p}: not a readable gzip file ({e}); PointNav datasets are gzip-compressed JSON"
        ) from None
    try:
        return json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise DatasetError(f"{p}: not UTF-8 JSON inside the gzip ({e})") from None
    except json.JSONDecodeError as e:
        raise DatasetError(
            f"{p}: bad JSON inside the gzip at line {e.lineno} column {e.colno}: {e.msg}"
        ) from None


def read_dataset(path: str | Path) -> list[Episode]:
    """Episodes of a Habitat PointNav ``.json.gz`` (ours or Habitat's).

    Habitat's per-scene layout (an empty top-level list plus ``content/*.json.gz`` next to
    the file) is read too, in sorted file order. Every problem is a DatasetError (or
    FileNotFoundError) naming the file, the episode index and the field."""
    p = Path(path)
    _check_suffix(p)
    data = _load_json_gz(p)
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise DatasetError(
            f"{p}: missing field 'episodes': a PointNav dataset is a JSON object "
            '{"episodes": [...]}'
        )
    sources = [(p, data["episodes"])]
    content = p.parent / "content"
    if not data["episodes"] and content.is_dir():
        for q in sorted(content.glob(f"*{DATASET_SUFFIX}")):
            part = _load_json_gz(q)
            if not isinstance(part, dict) or not isinstance(part.get("episodes"), list):
                raise DatasetError(f"{q}: missing field 'episodes'")
            sources.append((q, part["episodes"]))
    episodes = []
    for src, entries in sources:
        for i, entry in enumerate(entries):
            episodes.append(Episode.from_habitat(entry, where=f"{src}: episode {i}"))
    return episodes


# -- scene ids ----------------------------------------------------------------------------------


def list_scene_files(scenes_root: str | Path) -> list[Path]:
    """Every scene file (.glb/.gltf/.obj/.ply) under `scenes_root`, recursively, sorted;
    hidden files and folders (temporary files of a writer) are skipped. FileNotFoundError
    if the folder is missing or holds no scene file."""
    from hybridnav.scenes.loaders import SCENE_EXTENSIONS

    root = Path(scenes_root)
    if not root.is_dir():
        raise FileNotFoundError(f"scenes folder {root} does not exist")
    files = sorted(
        q
        for q in root.rglob("*")
        if q.is_file()
        and q.suffix.lower() in SCENE_EXTENSIONS
        and not any(part.startswith(".") for part in q.relative_to(root).parts)
    )
    if not files:
        raise FileNotFoundError(
            f"scenes folder {root} holds no scene file ({', '.join(SCENE_EXTENSIONS)}); "
            "write some with `hybridnav scenes generate --out DIR`"
        )
    return files


def resolve_scene_id(scene_id: str, scenes_root: str | Path) -> Path:
    """The scene file of `scene_id` under `scenes_root`.

    Tried in order: the id as a path relative to the root (or as an absolute path); the
    scene files under the root whose file name equals the id's (so Habitat's
    ``gibson/Adrian.glb`` finds ``ROOT/Adrian.glb``); those whose stem equals the id's stem
    (``Adrian`` or ``Adrian.glb`` finds ``Adrian.obj``). FileNotFoundError naming the id and
    the root if nothing matches, ValueError if several files match equally well."""
    root = Path(scenes_root)
    if not root.is_dir():
        raise FileNotFoundError(f"scenes root {root} is not a folder (looking for {scene_id!r})")
    direct = Path(scene_id)
    direct = direct if direct.is_absolute() else root / direct
    if direct.is_file():
        return direct
    from hybridnav.scenes.loaders import SCENE_EXTENSIONS

    name = Path(scene_id.replace("\\", "/")).name
    stem = Path(name).stem if Path(name).suffix.lower() in SCENE_EXTENSIONS else name
    try:
        files = list_scene_files(root)
    except FileNotFoundError:
        files = []
    for matches in (
        [q for q in files if q.name == name],
        [q for q in files if q.stem == stem],
    ):
        if len(matches) == 1:
            return matches[0]
        if len(matches) > 1:
            listed = ", ".join(str(q.relative_to(root)) for q in matches[:5])
            raise ValueError(
                f"scene id {scene_id!r} matches {len(matches)} files under {root} ({listed}); "
                "use the relative path as the scene id"
            )
    raise FileNotFoundError(
        f"scene id {scene_id!r} not found under scenes root {root} (tried the relative path, "
        f"then file name {name!r} and stem {stem!r} among {len(files)} scene files); "
        "pass the folder that holds the dataset's scenes"
    )


# -- sampling -----------------------------------------------------------------------------------


def ratio_keep_probability(ratio: float, threshold: float = RATIO_THRESHOLD) -> float:
    """Chance that an episode with geodesic/euclidean `ratio` below `threshold` is kept.

    Habitat's ``_ratio_sample_rate``: 20 * (ratio - 0.98)**2, i.e. 0.008 at ratio 1 and
    0.288 at 1.1 (its docstring says 0.144; the formula is what runs). At or above the
    threshold every episode is kept."""
    return 1.0 if ratio >= threshold else min(1.0, 20.0 * (ratio - 0.98) ** 2)


def island_radius(grid: NavGrid, island: int) -> float:
    """Radius of the island around its centroid (Habitat's ``island_radius``: the largest
    distance from the island's centroid to its points), in metres (`NavGrid.island_radius`)."""
    return grid.island_radius(island)


def _scene_id_of(scene: Scene | str) -> str:
    return scene if isinstance(scene, str) else f"{scene.meta.name}.glb"


def sample_episodes(
    scene: Scene | str,
    grid: NavGrid,
    n: int,
    rng: np.random.Generator,
    *,
    min_geodesic: float = MIN_GEODESIC,
    max_geodesic: float = MAX_GEODESIC,
    ratio_threshold: float = RATIO_THRESHOLD,
    goal_radius: float = DEFAULT_GOAL_RADIUS,
    retries_per_target: int = RETRIES_PER_TARGET,
    max_targets: int | None = None,
    first_id: int = 0,
    per_target: int = 1,
) -> list[Episode]:
    """`n` PointNav episodes on the largest island of `grid`, drawn from `rng`, Habitat's way.

    `scene` gives the episodes' scene id: a string is used as is, a Scene becomes
    ``NAME.glb`` (the file `save_scene`/`ensure_split` write). Ids are ``str(first_id + k)``.
    At most `max_targets` goals are tried (default 100 * n + 100); if fewer than `n`
    episodes pass by then, ValueError says which scene and what was rejected why.

    per_target: episodes kept per goal (Habitat: 1). More than one shares each goal's
    geodesic field among that many episodes, which makes on-the-fly training episodes
    several times cheaper (the field is most of a sample's cost); the starts of one goal
    are then drawn from `retries_per_target * per_target` tries. With 1 the draws are
    exactly Habitat's (and the default datasets')."""
    scene_id = _scene_id_of(scene)
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise ValueError(f"n must be a non-negative integer, got {n!r}")
    if not (0 <= min_geodesic < max_geodesic and math.isfinite(max_geodesic)):
        raise ValueError(
            f"need 0 <= min_geodesic < max_geodesic (finite), got {min_geodesic}, {max_geodesic}"
        )
    if not ratio_threshold >= 1.0:
        raise ValueError(f"ratio_threshold must be >= 1, got {ratio_threshold}")
    if not goal_radius > 0:
        raise ValueError(f"goal_radius must be > 0 m, got {goal_radius}")
    if retries_per_target < 1:
        raise ValueError(f"retries_per_target must be >= 1, got {retries_per_target}")
    if isinstance(per_target, bool) or not isinstance(per_target, int) or per_target < 1:
        raise ValueError(f"per_target must be an integer >= 1, got {per_target!r}")
    max_targets = 100 * int(n) + 100 if max_targets is None else int(max_targets)
    if n == 0:
        return []
    island = grid.largest_island()
    if island == 0:
        raise ValueError(f"scene {scene_id!r} has no navigable area to sample episodes on")
    radius = island_radius(grid, island)
    if radius < ISLAND_RADIUS_LIMIT:
        raise ValueError(
            f"scene {scene_id!r}: its largest navigable island has radius {radius:.2f} m, "
            f"below Habitat's limit of {ISLAND_RADIUS_LIMIT} m; no episode can be sampled"
        )
    rejected = {"too short": 0, "too long": 0, "unreachable": 0, "height": 0, "straight": 0}
    episodes: list[Episode] = []
    targets = 0
    while len(episodes) < n and targets < max_targets:
        targets += 1
        goal = grid.sample_navigable(rng, island)
        kept = 0
        for _retry in range(retries_per_target * per_target):
            if kept == per_target or len(episodes) == n:
                break
            start = grid.sample_navigable(rng, island)
            euclid = float(np.linalg.norm(start - goal))
            if abs(start[1] - goal[1]) > SAME_FLOOR_HEIGHT:
                rejected["height"] += 1
                continue
            if euclid > max_geodesic:  # geodesic >= euclidean: no field needed
                rejected["too long"] += 1
                continue
            geo = grid.geodesic_distance(start, goal)
            if not math.isfinite(geo):
                rejected["unreachable"] += 1
                continue
            if geo < min_geodesic or euclid == 0.0:
                rejected["too short"] += 1
                continue
            if geo > max_geodesic:
                rejected["too long"] += 1
                continue
            ratio = geo / euclid
            # Habitat: `ratio < threshold and np.random.rand() > _ratio_sample_rate(...)`
            # rejects; the draw is made only for near-straight pairs.
            if ratio < ratio_threshold and rng.random() > ratio_keep_probability(
                ratio, ratio_threshold
            ):
                rejected["straight"] += 1
                continue
            yaw = float(rng.uniform(0.0, 2.0 * math.pi))
            episodes.append(
                Episode(
                    episode_id=str(first_id + len(episodes)),
                    scene_id=scene_id,
                    start_position=tuple(start),  # type: ignore[arg-type]
                    start_rotation=tuple(yaw_to_quat(yaw)),  # type: ignore[arg-type]
                    goal_position=tuple(goal),  # type: ignore[arg-type]
                    geodesic_distance=geo,
                    euclidean_distance=euclid,
                    goal_radius=float(goal_radius),
                )
            )
            kept += 1
    if len(episodes) < n:
        why = ", ".join(f"{k} {v}" for k, v in rejected.items())
        raise ValueError(
            f"scene {scene_id!r}: only {len(episodes)} of {n} episodes with geodesic distance "
            f"in [{min_geodesic}, {max_geodesic}] m after {targets} goals x "
            f"{retries_per_target} starts (rejected: {why}); the scene is probably too small "
            "for this range: lower min_geodesic or ask for fewer episodes"
        )
    return episodes


def validate_episode(ep: Episode, grid: NavGrid, rel_tol: float = 0.05) -> float:
    """Check `ep` against the scene's grid; returns our geodesic distance.

    ValueError naming the episode if the start (or goal) is off the navigable area (more
    than about a cell away, or more than 0.5 m above or below the floor), the goal cannot
    be reached from the start, or the stored geodesic distance differs from ours by more
    than `rel_tol` (plus one cell): any of those would make Success and SPL meaningless."""
    what = f"episode {ep.episode_id!r} of scene {ep.scene_id!r}"
    for name, pos in (("start", ep.start_position), ("goal", ep.goal_position)):
        if not all(math.isfinite(float(v)) for v in pos):
            raise ValueError(f"{what}: {name} position {list(pos)} is not finite")
        if abs(float(pos[1]) - grid.floor_y) > SAME_FLOOR_HEIGHT:
            raise ValueError(
                f"{what}: {name} position {list(pos)} is {float(pos[1]) - grid.floor_y:+.2f} m "
                f"from the floor at y = {grid.floor_y:.3f}; is it on another level, or is the "
                "up axis wrong?"
            )
    try:
        geo = grid.geodesic_distance(ep.start_position, ep.goal_position)
    except ValueError as e:
        raise ValueError(f"{what}: {e}") from None
    if not math.isfinite(geo):
        raise ValueError(
            f"{what}: the goal {list(ep.goal_position)} cannot be reached from the start "
            f"{list(ep.start_position)} (they lie on different navigable islands)"
        )
    if abs(geo - ep.geodesic_distance) > rel_tol * geo + grid.cell:
        raise ValueError(
            f"{what}: stored geodesic distance {ep.geodesic_distance:.3f} m disagrees with the "
            f"scene's {geo:.3f} m (more than {rel_tol:.0%}); the dataset was made for another "
            "scene or agent"
        )
    return geo


# -- seeds ---------------------------------------------------------------------------------------


def episode_seed(seed: int, episode_id: str) -> int:
    """The env seed of one episode in an evaluation: from the run's seed and the episode id
    only, so an episode's noise is the same whatever ran before it (resume, workers,
    --episodes), and a simulated robot (`hybridnav ros sim`) replays it exactly."""
    key = zlib.crc32(str(episode_id).encode("utf-8"))
    ss = np.random.SeedSequence(entropy=int(seed), spawn_key=(key,))
    return int(ss.generate_state(1, np.uint32)[0])


def scene_rng(seed: int, scene_id: str) -> np.random.Generator:
    """The generator for one scene's episodes: keyed by the scene id, so adding, removing or
    reordering other scenes never changes this scene's episodes."""
    key = zlib.crc32(scene_id.encode("utf-8"))
    return np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=(key,)))


def split_counts(total: int, n_scenes: int) -> list[int]:
    """`total` episodes spread over `n_scenes` scenes: equal shares, the first `total %
    n_scenes` scenes one more, so the total is exact (1036 = 14 x 74, 994 = 14 x 71)."""
    if n_scenes < 1:
        raise ValueError(f"need at least one scene, got {n_scenes}")
    q, r = divmod(int(total), int(n_scenes))
    return [q + (1 if i < r else 0) for i in range(n_scenes)]


def generate_for_scenes(
    scenes: Iterable[tuple[str, Scene]],
    counts: Sequence[int],
    seed: int,
    agent: AgentSpec | None = None,
    **sample_kw: Any,
) -> list[Episode]:
    """Episodes for (scene_id, scene) pairs, `counts[i]` on scene i, ids unique over all.

    The one sampling path of `ensure_split` and ``hybridnav episodes generate``, so the
    command run on a split's scenes folder reproduces the split's dataset. `scenes` may be
    a lazy iterable (each scene is dropped once sampled)."""
    episodes: list[Episode] = []
    for (scene_id, scene), count in zip(scenes, counts, strict=True):
        if count == 0:
            continue
        levels = NavLevels(scene, agent)
        grids = [levels.grid(i) for i in range(len(levels))]
        # a multi-storey scan: each level's share by its largest island's area
        shares = _by_area([g.island_area(g.largest_island()) for g in grids], int(count))
        rng = scene_rng(seed, scene_id)
        for grid, n in zip(grids, shares, strict=True):
            if n:
                episodes += sample_episodes(
                    scene_id, grid, n, rng, first_id=len(episodes), **sample_kw
                )
    return episodes


def _by_area(areas: Sequence[float], total: int) -> list[int]:
    """`total` split in proportion to `areas`, largest remainders first; sums exactly."""
    a = np.asarray(areas, np.float64)
    raw = total * a / a.sum()
    out = np.floor(raw).astype(int)
    for i in np.argsort(-(raw - out), kind="stable")[: total - int(out.sum())]:
        out[i] += 1
    return out.tolist()


# -- default splits --------------------------------------------------------------------------------


@dataclass(frozen=True)
class SplitData:
    """Where a split's cached scenes and dataset live (`dataset_path` None for train)."""

    split: str
    scenes_dir: Path
    dataset_path: Path | None
    scene_paths: tuple[Path, ...]


def default_data_dir() -> Path:
    """``$HYBRIDNAV_DATA`` if set, else ``~/.cache/hybridnav``."""
    env = os.environ.get("HYBRIDNAV_DATA")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "hybridnav"


def _code_fingerprint() -> str:
    import importlib

    h = hashlib.sha256()
    for mod in _SPLIT_CODE:
        src = getattr(importlib.import_module(mod), "__file__", None)
        if src:
            h.update(mod.encode())
            h.update(Path(src).read_bytes())
    return h.hexdigest()[:16]


def _expected_manifest(
    split: str, seed: int, count: int, per_scene: list[int], world: int = 1
) -> dict:
    from hybridnav import __version__
    from hybridnav.scenes.procedural import world_config

    cfg = world_config(world)
    agent = AgentSpec(cfg.agent_radius, cfg.agent_height, cfg.agent_max_step)
    world_keys = {} if world == 1 else {"world": int(world)}  # world 1's manifest as it was
    return {
        **world_keys,
        "format": SPLIT_FORMAT,
        "format_version": SPLIT_FORMAT_VERSION,
        "hybridnav_version": __version__,
        "code": _code_fingerprint(),
        "split": split,
        "seed": int(seed),
        "scene_count": int(count),
        "episodes_per_scene": per_scene,
        "episodes": int(sum(per_scene)),
        "agent": asdict(agent),
        "sampler": {
            "min_geodesic": MIN_GEODESIC,
            "max_geodesic": MAX_GEODESIC,
            "ratio_threshold": RATIO_THRESHOLD,
            "goal_radius": DEFAULT_GOAL_RADIUS,
        },
    }


def _cached(target: Path, expected: dict) -> SplitData | None:
    """The cached split at `target` if its manifest matches and every file it lists is there
    with the recorded size; None otherwise (then it is rebuilt)."""
    try:
        manifest = json.loads((target / "manifest.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(manifest, dict) or {k: manifest.get(k) for k in expected} != expected:
        return None
    files = manifest.get("files")
    if not isinstance(files, dict):
        return None
    for rel, size in files.items():
        q = target / rel
        if not q.is_file() or q.stat().st_size != size:
            return None
    scenes = tuple(target / rel for rel in manifest.get("scenes", []))
    ds = manifest.get("dataset")
    return SplitData(expected["split"], target / "scenes", target / ds if ds else None, scenes)


def ensure_split(
    split: str,
    data_dir: str | Path | None = None,
    seed: int = 0,
    *,
    scene_count: int | None = None,
    episodes_per_scene: int | None = None,
    progress: bool = True,
    world: int | None = None,
) -> SplitData:
    """The default scenes (and, but for train, the dataset) of `split`, built on first use.

    `world` picks the generator (`hybridnav.scenes.procedural.world_config`; None: the
    default world, 2); world 1 is the first releases' apartments, kept so that their
    committed results stay reproducible. Scenes are `generate_scene(split, i, seed,
    world_config(world))` saved as ``NAME.glb``; episodes are
    `SPLIT_EPISODES[split]` spread over them with `split_counts`, sampled with a generator
    per scene (`scene_rng`). The result lives in ``DATA_DIR/splits/SPLIT-seedS/`` (DATA_DIR:
    `data_dir`, else ``$HYBRIDNAV_DATA``, else ``~/.cache/hybridnav``) with a manifest of
    the code fingerprint, seed and counts; a later call whose manifest matches reuses it,
    anything else rebuilds. The build happens in a temporary folder that replaces the old
    one only when complete, under a lock, so a killed build is never trusted.
    `scene_count` / `episodes_per_scene` override the sizes (tests, quick looks); such
    splits get their own folder."""
    from hybridnav.scenes.loaders import save_scene
    from hybridnav.scenes.procedural import (
        DEFAULT_WORLD,
        SPLITS,
        generate_scene,
        scene_seed,
        world_config,
    )

    world = DEFAULT_WORLD if world is None else world
    gen_config = world_config(world)  # validates the world
    scene_seed(split, 0, seed)  # validates split and seed before any work
    count = SPLITS[split] if scene_count is None else scene_count
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"scene_count must be a positive integer, got {scene_count!r}")
    if episodes_per_scene is not None:
        if (
            isinstance(episodes_per_scene, bool)
            or not isinstance(episodes_per_scene, int)
            or (episodes_per_scene < 0)
        ):
            raise ValueError(
                f"episodes_per_scene must be a non-negative integer, got {episodes_per_scene!r}"
            )
        per_scene = [episodes_per_scene] * count
    else:
        per_scene = (
            split_counts(SPLIT_EPISODES[split], count) if SPLIT_EPISODES[split] else [0] * count
        )
    root = Path(data_dir).expanduser() if data_dir is not None else default_data_dir()
    name = f"{split}-seed{seed}" if world == 1 else f"{split}-w{world}-seed{seed}"
    if scene_count is not None or episodes_per_scene is not None:
        name += f"-{count}x{episodes_per_scene if episodes_per_scene is not None else 'default'}"
    target = root / "splits" / name
    expected = _expected_manifest(split, seed, count, per_scene, world)
    hit = _cached(target, expected)
    if hit is not None:
        return hit

    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(
            f"cannot create the data directory {target.parent} ({e}); pass data_dir or set "
            "HYBRIDNAV_DATA to a writable folder"
        ) from None
    with _lock(target.with_name(name + ".lock")):
        hit = _cached(target, expected)  # another process may have built it meanwhile
        if hit is not None:
            return hit
        from tqdm import tqdm

        # Left by a build that was killed (we hold the lock, so nobody is using them).
        for stale in target.parent.glob(f".{name}.*"):
            shutil.rmtree(stale, ignore_errors=True)
        tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{name}.build-"))
        try:
            (tmp / "scenes").mkdir()
            names: list[str] = []
            generator: list[str | None] = []

            def build_scenes() -> Iterator[tuple[str, Scene]]:
                for i in tqdm(
                    range(count), desc=f"{split} split", unit="scene", disable=not progress
                ):
                    scene = generate_scene(split, i, seed=seed, config=gen_config)
                    path = save_scene(scene, tmp / "scenes" / f"{scene.meta.name}.glb")
                    names.append(scene.meta.name)
                    generator.append(scene.meta.extra.get("generator"))
                    yield path.name, scene

            episodes = generate_for_scenes(build_scenes(), per_scene, seed)
            files = [Path("scenes") / f"{n}{ext}" for n in names for ext in (".glb", ".scene.json")]
            dataset_rel = None
            if sum(per_scene) > 0:
                dataset_rel = Path(f"{split}{DATASET_SUFFIX}")
                write_dataset(episodes, tmp / dataset_rel)
                files.append(dataset_rel)
            manifest = dict(expected)
            manifest["files"] = {str(f): (tmp / f).stat().st_size for f in files}
            manifest["scenes"] = [f"scenes/{n}.glb" for n in names]
            manifest["dataset"] = str(dataset_rel) if dataset_rel else None
            manifest["generator"] = generator[0]
            (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
            old = None
            if target.exists():
                old = target.with_name(f".{name}.old-{os.getpid()}")
                os.replace(target, old)
            os.replace(tmp, target)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    hit = _cached(target, expected)
    assert hit is not None  # just written
    return hit


@contextlib.contextmanager
def _lock(path: Path) -> Iterator[None]:
    """An exclusive lock file (POSIX flock), so concurrent first uses build a split once."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows: no lock, the atomic rename still holds
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def load_split_episodes(
    split: str, data_dir: str | Path | None = None, seed: int = 0, world: int | None = None
) -> list[Episode]:
    """The default dataset of `split` in `world` (built and cached on first use)."""
    data = ensure_split(split, data_dir, seed, world=world)
    if data.dataset_path is None:
        raise ValueError(
            f"split {split!r} has no fixed dataset: its episodes are sampled on the fly"
        )
    return read_dataset(data.dataset_path)


__all__ = [
    "DATASET_SUFFIX",
    "SPLIT_EPISODES",
    "DatasetError",
    "Episode",
    "SplitData",
    "default_data_dir",
    "ensure_split",
    "generate_for_scenes",
    "island_radius",
    "list_scene_files",
    "load_split_episodes",
    "ratio_keep_probability",
    "read_dataset",
    "resolve_scene_id",
    "sample_episodes",
    "scene_rng",
    "split_counts",
    "validate_episode",
    "write_dataset",
]
