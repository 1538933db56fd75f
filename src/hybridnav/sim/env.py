"""PointNavEnv: the PointGoal navigation task with Gymnasium's API.

One env owns one agent in one scene at a time: the scene, its `NavGrid` and a `Renderer`
(its GL context made lazily, in the process that steps the env), the noise models, and the
task's bookkeeping (reward, success, SPL, path length, collisions). Everything a planner,
trainer or evaluation needs goes through `reset` / `step`, so that they all measure the
same task the same way, Habitat's way:

* reward ``r_t = success_reward * 1[success] - (d_t - d_{t-1}) + slack_reward``, d the
  geodesic distance from the agent's true position to the goal;
* an episode ends when the agent calls STOP (``terminated``; success iff d <= success
  radius at that moment) or after `max_steps` actions (``truncated``);
* SPL = S * l / max(p, l), l the geodesic start-goal distance on this env's grid (what
  Habitat's SPL measure takes at reset), p the path length walked.

Observations are Habitat's by default (``rgb``, ``depth`` normalised to [0, 1] over
[min_depth, max_depth], ``pointgoal_with_gps_compass``); map-building planners may add
``depth_metres`` and ``odometry``, analysis and privileged baselines ``semantic``,
``material`` and ``pose``: all chosen by `EnvConfig.sensors`, so the default dict stays
what a Habitat-trained policy expects. With no image sensor the env renders nothing (the
oracle and metric tests run at thousands of steps per second).

Depth goes through the sensor's stages in order: materials (glass shows what lies
behind it, dark surfaces and polished floors seen at grazing incidence drop out; in every
noise setting), then the depth noise model,
then normalisation. All random draws (noise, actuation noise, episode order, on-the-fly
sampling) come from the env's `np_random`, seeded by ``reset(seed=...)``; within an
episode the body (actuation noise) and the sensors draw from two streams split off it at
reset, so turning a sensor on or off never changes a trajectory.

Episodes come from a list (a dataset, in order or shuffled; scene ids resolved against
the given scenes and/or a scenes root) or are sampled on the fly over a list of scenes
(the train split). Loaded scenes and grids are kept in a small LRU, so consecutive
episodes of one scene cost no reload.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from hybridnav.configs import check_keys
from hybridnav.geometry import Pose2D, quat_to_yaw
from hybridnav.scenes.navmesh import NavGrid, NavLevels, build_navgrid
from hybridnav.scenes.scene import Material, Scene
from hybridnav.sim.actuation import ACTUATION_NOISE_NAMES, Motion, actuation_noise
from hybridnav.sim.agent import (
    ODOMETRY_MODES,
    Action,
    Agent,
    AgentConfig,
    Odometry,
)
from hybridnav.sim.episodes import (
    SAME_FLOOR_HEIGHT,
    Episode,
    ensure_split,
    list_scene_files,
    read_dataset,
    resolve_scene_id,
    sample_episodes,
)
from hybridnav.sim.noise import (
    DEPTH_NOISE_NAMES,
    REDWOOD_FITS,
    SensorMaterials,
    make_depth_noise,
)
from hybridnav.sim.render import CameraSpec, Frame, Renderer

__all__ = [
    "HABITAT_SENSORS",
    "PRIVILEGED_SENSORS",
    "SENSORS",
    "EnvConfig",
    "PointNavEnv",
]

HABITAT_SENSORS = ("rgb", "depth", "pointgoal_with_gps_compass")
MAP_SENSORS = ("depth_metres", "odometry")
PRIVILEGED_SENSORS = ("semantic", "material", "pose")
SENSORS = HABITAT_SENSORS + MAP_SENSORS + PRIVILEGED_SENSORS
_DEPTH_SENSORS = frozenset({"depth", "depth_metres"})
_IMAGE_SENSORS = frozenset({"rgb", "semantic", "material"}) | _DEPTH_SENSORS
_F32_MAX = float(np.finfo(np.float32).max)


def _number(v: object) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


@dataclass(frozen=True)
class EnvConfig:
    """Everything that defines the task and its sensors (degrees for turns, metres else).

    sensors: observation keys, any of `SENSORS`; the default is Habitat's PointNav dict.
    depth_noise: "none" | "redwood" | "redwood+"; redwood_table: the original distortion
    table (.npy) instead of the built-in fit; redwood_fit: that built-in fit, "fit-v2" or
    "fit-v1" (the one runs made before fit-v2 used; `from_saved` reads a saved config
    without the key as that), ignored when redwood_table is set. actuation_noise: "none" |
    "locobot" (and "locobot-ilqr", "locobot-movebase"). odometry: what the ``odometry``
    sensor reports, "true" (the pose change really made) or "dead_reckoning" (the
    commanded one). dark_dropout / glass_dropout / glossy_dropout: the IR sensor's
    material effects (`hybridnav.sim.noise.SensorMaterials`): the chance that a dark pixel,
    a pixel behind glass, or a polished floor's pixel at grazing incidence gives no return.
    success_radius: Habitat's task success distance, used for every episode (an episode's
    own ``goals[0].radius`` is kept in the dataset but, as in Habitat, not used for success).
    render_threads: llvmpipe rasteriser threads (None: Mesa's default; 0 with one env
    per core). cull_back_faces: the renderer skips opaque faces turned away from the camera
    in generated scenes (`Renderer(cull_back_faces=True)`: a cheaper frame; a rare pixel
    differs, so off by default, and results replay exactly only with the setting
    they were made with). scene_cache: loaded scenes (+ grids) kept per env. episodes_per_goal: for
    episodes sampled on the fly (training), how many share one goal and so one geodesic
    field (1: Habitat's sampling; 8 makes a reset several times cheaper).
    """

    camera: str | CameraSpec = "locobot"
    sensors: tuple[str, ...] = HABITAT_SENSORS
    min_depth: float = 0.0
    max_depth: float = 10.0
    depth_noise: str = "none"
    depth_noise_multiplier: float = 1.0
    redwood_table: str | None = None
    redwood_fit: str = "fit-v2"
    actuation_noise: str = "none"
    actuation_noise_multiplier: float = 1.0
    dark_dropout: float = 0.5
    glass_dropout: float = 0.0
    glossy_dropout: float = 0.9
    max_steps: int = 500
    success_radius: float = 0.2
    success_reward: float = 2.5
    slack_reward: float = -0.01
    sliding: bool = False
    forward_step: float = 0.25
    turn_angle: float = 10.0
    odometry: str = "true"
    render_threads: int | None = None
    cull_back_faces: bool = False
    scene_cache: int = 4
    episodes_per_goal: int = 1

    def __post_init__(self) -> None:
        def bad(name: str, what: str) -> ValueError:
            return ValueError(f"EnvConfig.{name} {what}, got {getattr(self, name)!r}")

        if isinstance(self.camera, str):
            CameraSpec.preset(self.camera)  # ValueError naming the presets
        elif not isinstance(self.camera, CameraSpec):
            raise bad("camera", 'must be a preset name ("locobot", "sim-eval") or a CameraSpec')
        sensors = self.sensors
        if isinstance(sensors, str) or not isinstance(sensors, Sequence):
            raise bad("sensors", f"must be a list of sensor names from {list(SENSORS)}")
        sensors = tuple(sensors)
        unknown = [s for s in sensors if s not in SENSORS]
        if unknown or len(set(sensors)) != len(sensors) or not sensors:
            raise bad("sensors", f"must be distinct names from {list(SENSORS)} (at least one)")
        object.__setattr__(self, "sensors", sensors)
        for name in ("min_depth", "max_depth"):
            v = getattr(self, name)
            if not (_number(v) and math.isfinite(v) and v >= 0):
                raise bad(name, "must be a finite number of metres >= 0")
        if not self.max_depth > self.min_depth:
            raise ValueError(
                f"EnvConfig needs min_depth < max_depth, got {self.min_depth} and {self.max_depth}"
            )
        if str(self.depth_noise).strip().lower() not in DEPTH_NOISE_NAMES:
            raise bad(
                "depth_noise", f"is not a known depth noise; choose one of {DEPTH_NOISE_NAMES}"
            )
        if self.redwood_fit not in REDWOOD_FITS:
            raise bad(
                "redwood_fit", f"is not a built-in Redwood table fit; choose one of {REDWOOD_FITS}"
            )
        if str(self.actuation_noise).strip().lower() not in ACTUATION_NOISE_NAMES:
            raise bad(
                "actuation_noise",
                f"is not a known actuation noise; choose one of {ACTUATION_NOISE_NAMES}",
            )
        for name in ("depth_noise_multiplier", "actuation_noise_multiplier"):
            v = getattr(self, name)
            if not (_number(v) and math.isfinite(v) and v >= 0):
                raise bad(name, "must be a finite number >= 0")
        for name in ("dark_dropout", "glass_dropout", "glossy_dropout"):
            v = getattr(self, name)
            if not (_number(v) and 0.0 <= v <= 1.0):
                raise bad(name, "is a probability and must lie in [0, 1]")
        for name in ("max_steps", "scene_cache", "episodes_per_goal"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise bad(name, "must be an integer >= 1")
        if not (_number(self.success_radius) and 0 < self.success_radius < math.inf):
            raise bad("success_radius", "must be a positive number of metres")
        for name in ("success_reward", "slack_reward"):
            if not (_number(getattr(self, name)) and math.isfinite(getattr(self, name))):
                raise bad(name, "must be a finite number")
        if self.odometry not in ODOMETRY_MODES:
            raise bad("odometry", f"must be one of {ODOMETRY_MODES}")
        t = self.render_threads
        if t is not None and (isinstance(t, bool) or not isinstance(t, int) or t < 0):
            raise bad("render_threads", "must be None or an integer >= 0")
        if not isinstance(self.cull_back_faces, bool):
            raise bad("cull_back_faces", "must be true or false")
        self.agent_config  # noqa: B018 - AgentConfig validates the action amounts

    @property
    def camera_spec(self) -> CameraSpec:
        return CameraSpec.preset(self.camera) if isinstance(self.camera, str) else self.camera

    @property
    def agent_config(self) -> AgentConfig:
        return AgentConfig(self.forward_step, self.turn_angle, self.sliding)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EnvConfig:
        """From a config file's mapping; unknown keys are an error naming them."""
        return cls(**check_keys(cls, d, "env"))

    @staticmethod
    def saved_defaults(d: Mapping[str, Any]) -> dict[str, Any]:
        """A saved env mapping (a run's config.json, a checkpoint's or weights file's
        ``env``) as a dict with the fields added since it was written set to what that run
        used, where their default has since changed what a run does (`_SAVED_DEFAULTS`):
        compare or rebuild saved configs through this, new ones through `from_dict`."""
        out = dict(d)
        for key, value in _SAVED_DEFAULTS.items():
            out.setdefault(key, value)
        return out

    @classmethod
    def from_saved(cls, d: Mapping[str, Any]) -> EnvConfig:
        """`from_dict` of a saved env mapping (`saved_defaults`), so that an old run
        resumes and replays as it was made: no ``redwood_fit`` means "fit-v1"."""
        return cls.from_dict(cls.saved_defaults(d))


# Fields whose default changed what a run does, and the value a saved config without them
# was made with (`EnvConfig.saved_defaults`).
_SAVED_DEFAULTS: dict[str, Any] = {"redwood_fit": "fit-v1", "glossy_dropout": 0.0}


@dataclass
class _Loaded:
    """A scene ready to run episodes in."""

    scene: Scene
    grid: NavGrid  # the default level's; an episode's own is `levels.nearest(start y)`
    needs_materials: bool  # the scene has glass, dark or glossy faces
    has_glass: bool
    levels: NavLevels


SceneSource = Scene | str | Path


class PointNavEnv(gym.Env):
    """PointGoal navigation (Gymnasium API): Discrete(4) actions, a Dict of observations.

    Give either `episodes` (a dataset; scene ids resolve against `scenes` and then
    `scenes_root`) or only `scenes` (Scenes or scene files) or only a `scenes_root`:
    episodes are then sampled on the fly (Habitat's rules, `sample_episodes`) on a scene
    drawn uniformly per reset. ``reset(options={"episode": ep})`` runs a given episode.
    ``reset(seed=s)`` reseeds everything and restarts the episode order, so
    the same seed gives the same episodes and observations.

    ``step`` returns Gymnasium's (obs, reward, terminated, truncated, info); `info` (also
    from ``reset``) holds success, spl, distance_to_goal, path_length, collisions (count
    so far), collided (this step), steps, episode_id, scene_id and geodesic_distance (the
    start's, SPL's l). Stepping a finished episode raises RuntimeError.

    Privileged state for oracles and analysis: `grid`, `scene`, `agent`, `goal`,
    `episode`, `distance_to_goal`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        config: EnvConfig = EnvConfig(),
        *,
        episodes: Sequence[Episode] | None = None,
        scenes: Sequence[SceneSource] | None = None,
        scenes_root: str | Path | None = None,
        shuffle: bool = False,
        render_mode: str | None = None,
    ) -> None:
        if not isinstance(config, EnvConfig):
            raise ValueError(f"config must be an EnvConfig, got {type(config).__name__}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported; use None or 'rgb_array'"
            )
        self.config = config
        self.render_mode = render_mode
        self.camera = config.camera_spec
        self._shuffle = bool(shuffle)
        self._scenes_root = None if scenes_root is None else Path(scenes_root)
        self._sources: dict[str, SceneSource] = {}
        self._up: dict[str, str] = {}  # scene id -> the up axis of its file, where not y
        for src in scenes or ():
            self._sources[self._source_id(src)] = src
        if episodes is not None:
            episodes = list(episodes)
            if not episodes:
                raise ValueError("episodes is empty; pass at least one Episode (or scenes only)")
            for i, ep in enumerate(episodes):
                if not isinstance(ep, Episode):
                    raise ValueError(f"episodes[{i}] is a {type(ep).__name__}, not an Episode")
            for sid in dict.fromkeys(ep.scene_id for ep in episodes):
                self._scene_key(sid)  # fails now, naming the scene id, rather than mid-run
            # A z-up scan's episodes say so (`episodes generate --up z` writes info.up).
            self._up = {ep.scene_id: str(ep.info["up"]) for ep in episodes if "up" in ep.info}
        elif not self._sources and self._scenes_root is not None:
            root = self._scenes_root  # sample over every scene file under the root
            for path in list_scene_files(root):
                self._sources[path.relative_to(root).as_posix()] = path
        elif not self._sources:
            raise ValueError(
                "PointNavEnv needs episodes (a dataset), or scenes or a scenes_root to sample "
                "episodes on"
            )
        self._episodes = episodes
        self._order: np.ndarray | None = None
        self._cursor = 0
        self._sampled = 0
        self._pending: list[Episode] = []  # sampled on the fly, not yet run

        self.action_space = spaces.Discrete(len(Action))
        self.observation_space = self._make_observation_space()
        self._depth_noise = make_depth_noise(
            config.depth_noise,
            config.depth_noise_multiplier,
            config.max_depth,
            config.redwood_table,
            table=config.redwood_fit,
        )
        self._actuation = actuation_noise(config.actuation_noise, config.actuation_noise_multiplier)
        sensors = set(config.sensors)
        outputs = set()
        if "rgb" in sensors:
            outputs.add("rgb")
        if sensors & _DEPTH_SENSORS:
            outputs.add("depth")
        outputs |= sensors & {"semantic", "material"}
        self._outputs = frozenset(outputs)
        self._renders = bool(sensors & _IMAGE_SENSORS)
        # What to render, by whether the scene has glass or dark faces: where it has, depth
        # comes as the renderer's "sensor" images, which carry what the material effects
        # need (dark pixels marked by sign in the depth target, glass by the colour's
        # alpha) in one float target and the colour's readback.
        self._render_outputs = {
            False: frozenset(outputs),
            True: frozenset(outputs - {"depth"} | {"sensor"} if "depth" in outputs else outputs),
        }
        self._materials = SensorMaterials(
            config.dark_dropout, config.glass_dropout, config.glossy_dropout, self.camera
        )
        # `_observe` fills the depth sensors first, then the others in config order; the
        # dict is reordered to the config's order only where that differs.
        self._plain_sensors = tuple(s for s in config.sensors if s not in _DEPTH_SENSORS)
        filled = [k for k in ("depth_metres", "depth") if k in sensors]
        self._obs_in_order = tuple(filled) + self._plain_sensors == config.sensors
        self._wants_odometry = "odometry" in sensors
        # Deterministic by default: seeded with 0 until reset(seed=...) says otherwise.
        self._np_random, self._np_random_seed = seeding.np_random(0)

        self._cache: OrderedDict[str, _Loaded] = OrderedDict()
        self._renderer: Renderer | None = None
        self._loaded: _Loaded | None = None
        self._grid: NavGrid | None = None  # the current episode's level
        self.episode: Episode | None = None
        self.agent: Agent | None = None
        self.goal: np.ndarray | None = None
        self._odometry = Odometry(config.odometry, config.agent_config)
        self._done = True
        self._last_frame_rgb: np.ndarray | None = None

    # -- construction helpers ---------------------------------------------------------------
    @classmethod
    def from_split(
        cls,
        split: str,
        config: EnvConfig = EnvConfig(),
        data_dir: str | Path | None = None,
        seed: int = 0,
        world: int | None = None,
        **kwargs: Any,
    ) -> PointNavEnv:
        """The env of a default split of `world` (None: the default world; built and cached
        on first use): the dataset of "val"/"custom", on-the-fly episodes over the scenes
        of "train"."""
        data = ensure_split(split, data_dir, seed, world=world)
        if data.dataset_path is None:
            return cls(config, scenes=list(data.scene_paths), **kwargs)
        return cls(
            config,
            episodes=read_dataset(data.dataset_path),
            scenes_root=data.scenes_dir,
            **kwargs,
        )

    def _make_observation_space(self) -> spaces.Dict:
        h, w = self.camera.height, self.camera.width
        big = _F32_MAX
        make = {
            "rgb": lambda: spaces.Box(0, 255, (h, w, 3), np.uint8),
            "depth": lambda: spaces.Box(0.0, 1.0, (h, w, 1), np.float32),
            "pointgoal_with_gps_compass": lambda: spaces.Box(
                np.array([0.0, -np.pi], np.float32), np.array([big, np.pi], np.float32)
            ),
            "depth_metres": lambda: spaces.Box(0.0, big, (h, w, 1), np.float32),
            "odometry": lambda: spaces.Box(-big, big, (3,), np.float32),
            "semantic": lambda: spaces.Box(0, 255, (h, w), np.uint8),
            "material": lambda: spaces.Box(0, 255, (h, w), np.uint8),
            "pose": lambda: spaces.Box(-big, big, (3,), np.float32),
        }
        return spaces.Dict({name: make[name]() for name in self.config.sensors})

    # -- scenes -----------------------------------------------------------------------------
    @staticmethod
    def _source_id(src: SceneSource) -> str:
        if isinstance(src, Scene):
            return f"{src.meta.name}.glb"  # the id sample_episodes / ensure_split give it
        if isinstance(src, str | Path):
            return Path(src).name
        raise ValueError(f"scenes must hold Scenes or scene file paths, got {type(src).__name__}")

    def _scene_key(self, scene_id: str) -> str:
        """The key in `_sources` serving `scene_id` (added from the scenes root if needed)."""
        if scene_id in self._sources:
            return scene_id
        name = Path(scene_id.replace("\\", "/")).name
        stem = name.split(".")[0]
        for match in (lambda k: k == name, lambda k: k.split(".")[0] == stem):
            keys = [k for k in self._sources if match(k)]
            if len(keys) == 1:
                return keys[0]
        if self._scenes_root is None:
            raise FileNotFoundError(
                f"scene id {scene_id!r} matches none of the {len(self._sources)} scenes given "
                f"({', '.join(list(self._sources)[:5])}); pass its Scene in scenes= or the "
                "folder of scene files as scenes_root="
            )
        path = resolve_scene_id(scene_id, self._scenes_root)  # FileNotFoundError names it
        self._sources[scene_id] = path
        return scene_id

    def _load(self, scene_id: str) -> _Loaded:
        key = self._scene_key(scene_id)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        src = self._sources[key]
        if isinstance(src, Scene):
            scene = src
        else:
            from hybridnav.scenes.loaders import load_scene

            scene = load_scene(src, up=self._up.get(scene_id, "y"))
        grid = build_navgrid(scene)
        mats = scene.face_material
        has_glass = bool(np.any(mats == Material.GLASS))
        special = np.isin(mats, (Material.GLASS, Material.DARK, Material.GLOSSY)).any()
        loaded = _Loaded(scene, grid, bool(special), has_glass, NavLevels(scene, default=grid))
        self._cache[key] = loaded
        while len(self._cache) > self.config.scene_cache:
            self._cache.popitem(last=False)
        return loaded

    # -- episodes ---------------------------------------------------------------------------
    def _next_episode(self) -> tuple[Episode, _Loaded]:
        rng = self.np_random
        if self._episodes is None:
            if not self._pending:
                keys = list(self._sources)
                key = keys[int(rng.integers(len(keys)))]
                k = self.config.episodes_per_goal
                self._pending = sample_episodes(
                    key, self._load(key).grid, k, rng, first_id=self._sampled, per_target=k
                )
                self._sampled += k
            ep = self._pending.pop(0)
            return ep, self._load(ep.scene_id)
        n = len(self._episodes)
        if self._order is None or self._cursor >= n:
            self._order = rng.permutation(n) if self._shuffle else np.arange(n)
            self._cursor = 0
        ep = self._episodes[int(self._order[self._cursor])]
        self._cursor += 1
        return ep, self._load(ep.scene_id)

    def _place(self, ep: Episode, loaded: _Loaded) -> None:
        """Put the agent at the episode's start; ValueError naming the episode if the start
        is off the navigable area or the goal cannot be reached from it."""
        what = f"episode {ep.episode_id!r} of scene {ep.scene_id!r}"
        start = np.asarray(ep.start_position, dtype=float)
        goal = np.asarray(ep.goal_position, dtype=float)
        grid = loaded.grid
        if np.isfinite(start[1]) and abs(start[1] - grid.floor_y) > SAME_FLOOR_HEIGHT:
            grid = loaded.levels.nearest(float(start[1]))  # a multi-storey scan's other floor
        for name, p in (("start", start), ("goal", goal)):
            if not np.all(np.isfinite(p)):
                raise ValueError(f"{what}: {name} position {p.tolist()} is not finite")
            if abs(p[1] - grid.floor_y) > SAME_FLOOR_HEIGHT:
                raise ValueError(
                    f"{what}: {name} position {p.tolist()} is {p[1] - grid.floor_y:+.2f} m from "
                    f"the floor at y = {grid.floor_y:.3f}; is it on another level, or the scene "
                    "loaded with the wrong up axis?"
                )
        if not grid.is_navigable(start):
            try:  # a dataset made on another navmesh may be a few cm off ours
                start = grid.snap(start, max_dist=grid.snap_tolerance)
            except ValueError:
                raise ValueError(
                    f"{what}: start position {start.tolist()} is not on the navigable area "
                    f"(nothing navigable within {grid.snap_tolerance:.3f} m); the dataset was "
                    "made for another scene or agent, or the start is inside furniture"
                ) from None
        try:
            yaw = quat_to_yaw(ep.start_rotation)
            d0 = grid.geodesic_distance(start, goal)
        except ValueError as e:
            raise ValueError(f"{what}: {e}") from None
        if not math.isfinite(d0):
            raise ValueError(
                f"{what}: the goal {goal.tolist()} cannot be reached from the start "
                f"{start.tolist()} (they lie on different navigable islands)"
            )
        self.agent = Agent(grid, self.config.agent_config, self._actuation)
        self.agent.reset(Pose2D(tuple(float(v) for v in start), yaw))
        self.goal = goal
        self.episode = ep
        self._loaded = loaded
        self._grid = grid
        self._start_distance = d0
        self._distance = d0

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._order, self._cursor, self._sampled = None, 0, 0
            self._pending = []
        options = dict(options or {})
        ep = options.pop("episode", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; the only one is 'episode'")
        if ep is None:
            ep, loaded = self._next_episode()
        elif isinstance(ep, Episode):
            loaded = self._load(ep.scene_id)
        else:
            raise ValueError(f"options['episode'] must be an Episode, got {type(ep).__name__}")
        self._place(ep, loaded)
        # Separate streams for the body and the sensors, drawn per episode: the trajectory
        # under actuation noise is then the same whichever sensors are on.
        motion_seed, sensor_seed = self.np_random.integers(0, 2**63, size=2)
        self._motion_rng = np.random.default_rng(int(motion_seed))
        self._sensor_rng = np.random.default_rng(int(sensor_seed))
        self._steps = 0
        self._path_length = 0.0
        self._collisions = 0
        self._touching = False  # `drive`: in contact after the last increment
        self._success = False
        self._called_stop = False
        self._done = False
        self._odometry.reset(self.agent.pose)
        obs = self._observe(np.zeros(3, np.float32) if self._wants_odometry else None)
        return obs, self._info(collided=False)

    def step(
        self, action: int | np.integer
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError(
                "the episode is over (STOP or max_steps); call reset() before step()"
                if self.agent is not None
                else "call reset() before step()"
            )
        a = _check_action(action)
        agent = self.agent
        prev = agent.pose
        collided = False
        if a is Action.STOP:
            self._called_stop = True
        else:
            result = agent.step(a, self._motion_rng)
            collided = result.collided
            self._path_length += result.moved_distance
            self._collisions += int(collided)
        self._steps += 1
        d = self._geodesic(agent.pose)
        cfg = self.config
        terminated = a is Action.STOP
        self._success = terminated and d <= cfg.success_radius
        reward = cfg.slack_reward - (d - self._distance)
        if self._success:
            reward += cfg.success_reward
        self._distance = d
        truncated = not terminated and self._steps >= cfg.max_steps
        self._done = terminated or truncated
        odometry = None
        if self._wants_odometry:  # the estimate is only this sensor's
            delta = self._odometry.update(a, prev, agent.pose)
            odometry = np.array([delta.dx, delta.dz, delta.dyaw], np.float32)
        obs = self._observe(odometry)
        return obs, float(reward), terminated, truncated, self._info(collided)

    def drive(self, forward: float, turn: float) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Move the body `forward` metres along its heading, then turn by `turn` radians (+
        left), through the collision model: one small increment of a continuous controller
        (`hybridnav ros sim` integrates /cmd_vel twists with it). Path length, collisions
        (counted once per contact, not per increment) and the distance to the goal are kept
        as `step` keeps them; the step count is not, for a control tick is not an action.
        Returns the observation there and the info."""
        if self._done or self.agent is None:
            raise RuntimeError("drive() needs an episode under way: reset() first")
        if not (math.isfinite(forward) and math.isfinite(turn)):
            raise ValueError(f"drive needs finite amounts, got forward={forward}, turn={turn}")
        result = self.agent.move(Motion(float(forward), 0.0, float(turn)))
        collided = result.collided
        self._path_length += result.moved_distance
        self._collisions += int(collided and not self._touching)
        self._touching = collided
        self._distance = self._geodesic(self.agent.pose)
        return self._observe(None), self._info(collided)

    def render(self) -> np.ndarray | None:
        """The current RGB view (render_mode "rgb_array"), None otherwise."""
        if self.render_mode != "rgb_array" or self.agent is None:
            return None
        if self._last_frame_rgb is not None:
            return self._last_frame_rgb.copy()
        return self._render(frozenset({"rgb"})).rgb

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._cache.clear()
        self._loaded = None
        self._grid = None

    def __getstate__(self) -> dict:
        # Shipped to a worker: no GL context and no loaded scenes travel.
        state = self.__dict__.copy()
        state.update(_renderer=None, _cache=OrderedDict(), _loaded=None, _grid=None,
                     _last_frame_rgb=None)  # fmt: skip
        state.update(agent=None, episode=None, goal=None, _done=True)
        return state

    # -- privileged state -------------------------------------------------------------------
    @property
    def grid(self) -> NavGrid:
        """The current scene's navigable grid (after reset)."""
        if self._grid is None:
            raise RuntimeError("no scene yet: call reset() first")
        return self._grid

    @property
    def scene(self) -> Scene:
        if self._loaded is None:
            raise RuntimeError("no scene yet: call reset() first")
        return self._loaded.scene

    @property
    def episodes(self) -> tuple[Episode, ...] | None:
        """The dataset's episodes in file order; None when episodes are sampled on the fly."""
        return None if self._episodes is None else tuple(self._episodes)

    @property
    def distance_to_goal(self) -> float:
        """Geodesic metres from the agent's true position to the goal."""
        return self._distance

    # -- internals --------------------------------------------------------------------------
    def _geodesic(self, pose: Pose2D) -> float:
        d = self._grid.geodesic_distance(pose.position, self.goal)
        if not math.isfinite(d):  # pragma: no cover - the agent never leaves its island
            raise RuntimeError(
                f"episode {self.episode.episode_id!r}: the agent at {pose.xyz.tolist()} lost "
                "its way to the goal (left the goal's island); this is a simulator bug"
            )
        return d

    def _info(self, collided: bool) -> dict[str, Any]:
        shortest, p = self._start_distance, self._path_length
        spl = (1.0 if shortest <= 0 else shortest / max(p, shortest)) if self._success else 0.0
        return {
            "success": bool(self._success),
            "spl": float(spl),
            "distance_to_goal": float(self._distance),
            "path_length": float(p),
            "collisions": int(self._collisions),
            "collided": bool(collided),
            "steps": int(self._steps),
            "episode_id": self.episode.episode_id,
            "scene_id": self.episode.scene_id,
            "geodesic_distance": float(shortest),
        }

    def _render(self, outputs: frozenset[str]) -> Frame:
        if self._renderer is None:
            self._renderer = Renderer(self.camera, threads=self.config.render_threads,
                                      cull_back_faces=self.config.cull_back_faces)  # fmt: skip
        scene = self._loaded.scene
        if self._renderer.scene is not scene:
            self._renderer.set_scene(scene)
        pose = self.agent.pose
        eye = pose.xyz + np.array([0.0, self.camera.sensor_height, 0.0])
        return self._renderer.render(eye, pose.yaw, outputs=outputs)

    def _observe(self, odometry: np.ndarray | None) -> dict[str, np.ndarray]:
        cfg, sensors = self.config, self.config.sensors
        pose = self.agent.pose
        frame = None
        loaded = self._loaded
        if self._renders:
            frame = self._render(self._render_outputs[loaded.needs_materials])
            self._last_frame_rgb = frame.rgb
        obs: dict[str, np.ndarray] = {}
        if "depth" in self._outputs:
            rng = self._sensor_rng
            if loaded.needs_materials:  # apply_materials' numbers and draws, from one image
                depth = self._materials(frame.sensor, frame.sensor_alpha, rng)
            else:
                depth = frame.depth
            if "depth_metres" in sensors:
                depth = self._depth_noise(depth, rng)
                obs["depth_metres"] = depth.reshape(depth.shape + (1,))
                if "depth" in sensors:
                    obs["depth"] = _normalise_depth(depth, cfg.min_depth, cfg.max_depth)[..., None]
            else:  # the noise model writes the normalised depth straight away
                norm = self._depth_noise(depth, rng, normalise_to=(cfg.min_depth, cfg.max_depth))
                obs["depth"] = norm[..., None]
        for name in self._plain_sensors:
            if name == "rgb":
                obs[name] = frame.rgb
            elif name == "pointgoal_with_gps_compass":
                obs[name] = np.array(_pointgoal(pose, self.goal), np.float32)
            elif name == "odometry":
                obs[name] = odometry
            elif name in ("semantic", "material"):
                obs[name] = np.ascontiguousarray(getattr(frame, name))
            elif name == "pose":
                obs[name] = np.array([pose.position[0], pose.position[2], pose.yaw], np.float32)
        return obs if self._obs_in_order else {name: obs[name] for name in sensors}


def _normalise_depth(depth: np.ndarray, min_depth: float, max_depth: float) -> np.ndarray:
    """Habitat's depth sensor: metres -> [0, 1] over [min_depth, max_depth], a new array."""
    lo, hi = np.float32(min_depth), np.float32(max_depth)
    norm = np.clip(depth, lo, hi)
    norm -= lo
    norm *= np.float32(1.0 / (max_depth - min_depth))
    return np.minimum(norm, np.float32(1.0), out=norm)


def _pointgoal(pose: Pose2D, goal: np.ndarray) -> tuple[float, float]:
    """`pointgoal_polar` in plain floats (a fifth of the cost): the goal in the agent frame,
    ``(goal - position) @ yaw_matrix(yaw)``, written out. The float64 results may differ
    from the matrix product's in the last bit (summation order); the float32 observation
    was identical in 200,000 random cases."""
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    dx = float(goal[0]) - pose.position[0]
    dz = float(goal[2]) - pose.position[2]
    lx = dx * c + dz * -s
    lz = dx * s + dz * c
    return math.hypot(lx, lz), math.atan2(-lx, -lz)


_ACTIONS = tuple(Action)  # by id


def _check_action(action: object) -> Action:
    if isinstance(action, int | np.integer) and not isinstance(action, bool):
        if 0 <= action < len(_ACTIONS):  # the usual case, without building an enum
            return _ACTIONS[action]
    if isinstance(action, np.ndarray) and action.shape == ():
        action = action.item()
    if isinstance(action, bool) or not isinstance(action, int | np.integer):
        raise ValueError(
            f"action must be an integer id, got {action!r}; actions are "
            + ", ".join(f"{a.name}={int(a)}" for a in Action)
        )
    if not 0 <= int(action) < len(Action):
        raise ValueError(
            f"unknown action {int(action)}; actions are "
            + ", ".join(f"{a.name}={int(a)}" for a in Action)
        )
    return Action(int(action))


def make_env(
    split: str = "val",
    world: int | None = None,
    data_dir: str | Path | None = None,
    seed: int = 0,
    render_mode: str | None = None,
    **config: Any,
) -> PointNavEnv:
    """The entry point of `gymnasium.make("hybridnav/PointNav-v0", ...)`: a default split's
    env with EnvConfig fields as keyword arguments (camera="locobot", depth_noise=...)."""
    return PointNavEnv.from_split(split, EnvConfig(**config), data_dir=data_dir, seed=seed,
                                  world=world, render_mode=render_mode)  # fmt: skip
