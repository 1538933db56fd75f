"""Evaluation runs: an agent on a dataset's episodes, resumable, with metrics and intervals.

`evaluate` runs an agent (a name in `AGENTS`) on the episodes of a default split or of any
Habitat PointNav dataset with its scenes root, and leaves in `out_dir`:

* ``config.json``: what is being evaluated (agent, episodes' source, env config, seed),
  written first, so that a resume can refuse to mix two different evaluations;
* ``episodes.jsonl``: one record per finished episode (the env's final `info` plus the
  episode's index, seed and actions), appended, flushed and fsynced line by line as
  episodes end (the seed and actions let `hybridnav view` replay an episode exactly);
  each record also says which failure modes of the scene lay on the agent's way
  (`failure_keys`: ``failure_modes_near_path``, ``collision_modes``, ``failure_sites``);
* ``summary.json``: the metrics with 95 % bootstrap intervals, written atomically at the end.

A killed evaluation resumes where it stopped: episodes already in ``episodes.jsonl`` are
skipped (a last line cut off by the kill is dropped), and because every episode runs with
its own seed, derived from the run's seed and the episode id and not from what ran before
it, the resumed run ends with the same numbers as an uninterrupted one. The same holds for
any number of worker processes, which only change who runs an episode.

Agents are plain factories from a `PointNavEnv` to a `Planner`, listed in `AGENTS` with the
sensors they need (the oracle reads the simulator's state and needs no image, so nothing is
rendered for it).

Records written by an older version lack the failure-mode keys. They are never resumed
onto by this code: the resume check compares the run's config, whose ``code_digest``
covers this file, not the records' keys, so one run's records all come from one version.
Everything that reads records (the report, the analyses) takes a missing key as "not
known", never as "no failure mode".
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import hashlib
import json
import os
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hybridnav.eval.agents import (
    HYBRID_SENSORS,
    describe_options,
    make_fallback_switch,
    make_hybrid,
    make_neural,
    make_oracle_switch,
    make_random_switch,
)
from hybridnav.eval.metrics import MetricSummary, aggregate, bootstrap_ci
from hybridnav.planners.base import Planner, run_episode
from hybridnav.planners.classical import CLASSICAL_SENSORS, ClassicalPlanner
from hybridnav.planners.neural import NEURAL_SENSORS
from hybridnav.planners.oracle import OraclePlanner
from hybridnav.scenes.failure_modes import FailureSite, modes_near_path, nearest_site, sites_of
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import (
    SPLIT_EPISODES,
    Episode,
    ensure_split,
    episode_seed,
    read_dataset,
)

__all__ = [
    "AGENTS",
    "AgentEntry",
    "episode_seed",
    "evaluate",
    "failure_keys",
    "read_records",
    "select_episode_ids",
    "select_episodes",
    "summarise_records",
]

RECORDS_FILE = "episodes.jsonl"
SUMMARY_FILE = "summary.json"
CONFIG_FILE = "config.json"
RUN_FORMAT = "hybridnav-eval"
RUN_FORMAT_VERSION = 1
# EnvConfig fields that change speed, never results: a resume may differ in them.
_NO_EFFECT_ON_RESULTS = ("render_threads", "scene_cache")


@dataclass(frozen=True)
class AgentEntry:
    """How to build an agent: `make(env)` gives its Planner; `sensors` are the observation
    keys it needs (None: the env config's, e.g. for agents that see images)."""

    make: Callable[[PointNavEnv], Planner]
    sensors: tuple[str, ...] | None = None


AGENTS: dict[str, AgentEntry] = {
    "oracle": AgentEntry(OraclePlanner, ("pointgoal_with_gps_compass",)),
    "classical": AgentEntry(ClassicalPlanner.for_env, CLASSICAL_SENSORS),
    # these take options (weights paths, see hybridnav.eval.agents) through `agent_options`
    "neural": AgentEntry(make_neural, NEURAL_SENSORS),
    "hybrid": AgentEntry(make_hybrid, HYBRID_SENSORS),
    "random-switch": AgentEntry(make_random_switch, HYBRID_SENSORS),
    "oracle-switch": AgentEntry(make_oracle_switch, HYBRID_SENSORS),
    "fallback-switch": AgentEntry(make_fallback_switch, HYBRID_SENSORS),
}
# Per-episode figures of hybrid agents (HybridAgent.episode_stats) averaged in the summary.
_PLANNER_STATS = ("neural_share", "switches", "agreement")


def summarise_records(
    records: Sequence[Mapping[str, Any]], n_boot: int = 1000, seed: int = 0
) -> dict[str, MetricSummary]:
    """The metrics of a run's summary from its episode records: the task metrics
    (`aggregate`) and, where every record has them, the switch's statistics, each with its
    bootstrap CI. One function, so that a finished run's summary and the report of an
    unfinished one (`hybridnav report --partial`) cannot disagree."""
    metrics = aggregate(records, n_boot=n_boot, seed=seed)
    for name in _PLANNER_STATS:
        vals = [float(r[name]) for r in records if name in r]
        if vals and len(vals) == len(records):
            lo, hi = bootstrap_ci(np.asarray(vals), n_boot=n_boot, seed=seed)
            metrics[name] = MetricSummary(float(np.mean(vals)), lo, hi, len(vals))
    return metrics


def _agent(name: str) -> AgentEntry:
    if name not in AGENTS:
        raise ValueError(f"unknown agent {name!r}; known agents: {', '.join(sorted(AGENTS))}")
    return AGENTS[name]


def select_episodes(total: int, n: int | None, spread: bool = False) -> list[int]:
    """Dataset indices to evaluate: all, the first `n`, or (`spread`) `n` evenly spaced."""
    if n is None or n >= total:
        return list(range(total))
    if not spread or n == 1:
        return list(range(n))
    step = (total - 1) / (n - 1)  # >= 1, so the rounded indices are distinct
    return [round(k * step) for k in range(n)]


def select_episode_ids(episodes: Sequence[Episode], ids: Sequence[str], source: str) -> list[int]:
    """Dataset indices of the episodes with these ids, in dataset order; an id the dataset
    lacks is an error naming it (a list from another dataset, or a typo)."""
    if isinstance(ids, str) or not all(isinstance(i, str) for i in ids):
        raise ValueError(f"episode_ids must be a list of episode id strings, got {ids!r:.80}")
    wanted = set(ids)
    if not wanted:
        raise ValueError("episode_ids is empty: give at least one episode id")
    positions = [i for i, ep in enumerate(episodes) if ep.episode_id in wanted]
    missing = wanted - {episodes[i].episode_id for i in positions}
    if missing:
        shown = ", ".join(repr(m) for m in sorted(missing)[:5])
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise ValueError(
            f"{source}: no episode with id {shown}{more}; episode ids are the `episode_id` of "
            "the dataset's episodes (as in a run's episodes.jsonl on the same dataset)"
        )
    return positions


# -- the episodes' source ---------------------------------------------------------------------


def _source(
    split: str | None,
    dataset: str | Path | None,
    scenes: str | Path | None,
    data_dir: str | Path | None,
    progress: bool,
    world: int | None = None,
) -> tuple[list[Episode], Path, dict[str, Any]]:
    """(episodes in file order, scenes root, a description for config/summary). A split's
    description names its world unless it is world 1, whose runs were made before worlds
    had names (a saved source without "world" is world 1)."""
    if dataset is not None:
        if split is not None:
            raise ValueError("give either a split or a dataset (with its scenes), not both")
        if scenes is None:
            raise ValueError(
                f"dataset {dataset}: also give the folder holding its scenes (--scenes DIR); "
                "scene ids in a dataset are relative to a scenes root"
            )
        root = Path(scenes).expanduser()
        if not root.is_dir():
            raise FileNotFoundError(f"scenes folder {root} does not exist")
        episodes = read_dataset(Path(dataset).expanduser())  # FileNotFoundError / DatasetError
        desc = {"dataset": str(Path(dataset).expanduser().resolve()), "scenes": str(root.resolve())}
        return episodes, root, desc
    if split is None:
        raise ValueError("give a split (e.g. 'val') or a dataset with its scenes folder")
    no_dataset = ValueError(
        f"split {split!r} has no fixed episodes (they are sampled on the fly for training); "
        "evaluate on 'val' or 'custom', or on a dataset with --dataset/--scenes"
    )
    if SPLIT_EPISODES.get(split) == 0:  # checked first: building train's scenes takes long
        raise no_dataset
    from hybridnav.scenes.procedural import DEFAULT_WORLD

    world = DEFAULT_WORLD if world is None else int(world)
    data = ensure_split(split, data_dir, 0, progress=progress, world=world)  # names the splits
    if data.dataset_path is None:
        raise no_dataset
    desc: dict[str, Any] = {"split": split} if world == 1 else {"split": split, "world": world}
    return read_dataset(data.dataset_path), data.scenes_dir, desc


# -- the records file ---------------------------------------------------------------------------


def read_records(path: str | Path, repair: bool = False) -> list[dict[str, Any]]:
    """The records of an ``episodes.jsonl`` (empty if the file is missing).

    A last line without its newline is what a kill mid-write leaves: it is dropped (and,
    with `repair`, cut from the file so that appends start on a clean line). Any other line
    that is not a JSON object is an error naming the file and line."""
    p = Path(path)
    if not p.exists():
        return []
    data = p.read_bytes()
    records: list[dict[str, Any]] = []
    good = 0
    pieces = data.split(b"\n")
    for i, line in enumerate(pieces[:-1]):  # every piece but the last ended with a newline
        try:
            rec = json.loads(line.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            rec = None
        if not isinstance(rec, dict) or "episode_id" not in rec:
            raise ValueError(
                f"{p}: line {i + 1} is not an episode record; the file is damaged. Delete it "
                "or run without resume (--no-resume) to start the evaluation afresh"
            )
        records.append(rec)
        good += len(line) + 1
    if repair and good < len(data):
        with open(p, "r+b") as f:
            f.truncate(good)
            f.flush()
            os.fsync(f.fileno())
    return records


def _append(f: Any, record: dict[str, Any]) -> None:
    f.write(json.dumps(record, allow_nan=False) + "\n")
    f.flush()
    os.fsync(f.fileno())


def _write_json_atomic(path: Path, obj: Any) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=1, allow_nan=False)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _episodes_digest(episodes: Sequence[Episode]) -> str:
    """A fingerprint of a dataset's episodes: a split rebuilt by changed code, or a dataset
    file rewritten, under the same name must not resume onto the old records."""
    h = hashlib.sha256()
    for ep in episodes:
        h.update(json.dumps(ep.to_habitat(), sort_keys=True).encode("utf-8"))
    return h.hexdigest()[:16]


_CODE_DIGEST: str | None = None

# Where an evaluation starts: the worker processes import this module too, so every module
# an episode can run is in the import closure of this file.
_EVALUATION_ROOT = "eval/runner.py"


def code_digest() -> str:
    """A fingerprint of the installed hybridnav source that can change an episode's outcome.
    Records made by other code (a planner fixed since, a retuned default) must not be
    resumed onto: they would mix two agents' numbers under one name."""
    global _CODE_DIGEST
    if _CODE_DIGEST is None:
        _CODE_DIGEST = source_digest(Path(__file__).resolve().parents[1])
    return _CODE_DIGEST


def _hybridnav_imports(source: str) -> set[str]:
    """Every hybridnav module a source file names in an import, at module level or inside
    functions (lazy imports run in evaluations too); `from a import b` names a and a.b."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return {n for n in names if n.split(".")[0] == "hybridnav"}


def evaluation_modules(package_root: Path) -> list[str]:
    """The package's .py files (relative paths, sorted) that an evaluation can execute: the
    import closure of `eval/runner.py`, with the ``__init__.py`` of every package on the way
    (importing a.b.c runs a/__init__.py and a/b/__init__.py first). Everything else — the
    CLI, reports, pictures, the trainers — cannot change an episode's outcome."""
    root = Path(package_root)

    def files_of(module: str) -> list[Path]:
        parts = module.split(".")[1:]
        found = [root / "__init__.py"]
        found += [root.joinpath(*parts[:i], "__init__.py") for i in range(1, len(parts) + 1)]
        found.append(root.joinpath(*parts).with_suffix(".py"))
        return [f for f in found if f.is_file()]

    seen: set[Path] = set()
    todo = [root / _EVALUATION_ROOT, *files_of("hybridnav.eval")]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        for module in _hybridnav_imports(f.read_text(encoding="utf-8")):
            todo.extend(files_of(module))
    return sorted(f.relative_to(root).as_posix() for f in seen)


def source_digest(package_root: Path) -> str:
    """The SHA-256 (16 hex digits) of the names and bytes of `evaluation_modules`."""
    h = hashlib.sha256()
    for rel in evaluation_modules(package_root):
        h.update(rel.encode("utf-8") + b"\0")
        h.update((Path(package_root) / rel).read_bytes())
    return h.hexdigest()[:16]


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=str))


# -- running episodes -----------------------------------------------------------------------------


def _record(index: int, seed: int, info: dict[str, Any], seconds: float) -> dict[str, Any]:
    keep = (
        "episode_id", "scene_id", "success", "spl", "distance_to_goal", "path_length",
        "geodesic_distance", "collisions", "steps",
    )  # fmt: skip
    rec: dict[str, Any] = {"index": int(index), "seed": int(seed)}
    rec.update({k: info[k] for k in keep})
    rec["time_s"] = round(float(seconds), 4)
    return rec


# The record keys `failure_keys` adds; a record without them was made by an older version.
FAILURE_KEYS = ("failure_modes_near_path", "collision_modes", "failure_sites")


def failure_keys(
    sites: Sequence[FailureSite], path_xz: Any, collisions_xz: Any
) -> dict[str, Any]:
    """A record's failure-mode keys from the scene's sites and the agent's true top-down
    positions (x, z): ``failure_modes_near_path``, the modes with a site within
    `NEAR_PATH` of any position of the path, start included, in `MODES` order;
    ``collision_modes``, per collision in order, the mode of the site nearest to where the
    agent stood after it (its centre: what it touched is within its radius, well inside
    `NEAR_PATH`), or None where no site is that near; ``failure_sites``, how many sites the
    scene records. A scene without sites (a scan) gives empty lists and 0 sites: readers
    must take that as "not known", not as "no failure mode on the way"."""
    path = np.asarray(path_xz, np.float64).reshape(-1, 2)
    modes = []
    for x, z in np.asarray(collisions_xz, np.float64).reshape(-1, 2):
        site = nearest_site(sites, float(x), float(z))
        modes.append(None if site is None else site.mode)
    return {"failure_modes_near_path": modes_near_path(sites, path), "collision_modes": modes,
            "failure_sites": len(sites)}  # fmt: skip


class _Tracked:
    """The env as `run_episode` sees it, noting the agent's true top-down position at the
    start and after every step, and where the steps that collided left it: what the
    record's failure-mode keys are computed from. The planner gets the env itself, so this
    can change nothing it sees."""

    def __init__(self, env: PointNavEnv) -> None:
        self.env = env
        self.path: list[tuple[float, float]] = []
        self.collisions: list[tuple[float, float]] = []

    @property
    def episode(self) -> Episode | None:
        return self.env.episode

    def _xz(self) -> tuple[float, float]:
        p = self.env.agent.pose.position
        return float(p[0]), float(p[2])

    def reset(self, **kwargs: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.path, self.collisions = [self._xz()], []
        return obs, info

    def step(self, action: int) -> tuple[Any, ...]:
        out = self.env.step(action)
        xz = self._xz()
        self.path.append(xz)
        if out[4]["collided"]:
            self.collisions.append(xz)
        return out


class _Recording:
    """A planner that notes the actions it passes on (one digit each in the record)."""

    def __init__(self, planner: Planner, actions: list[int]) -> None:
        self.planner, self.actions = planner, actions

    def reset(self, episode: Episode | None = None) -> None:
        self.planner.reset(episode)

    def act(self, obs: Any) -> int:
        action = int(self.planner.act(obs))
        self.actions.append(action)
        return action

    def observe(self, executed_action: int) -> None:
        self.planner.observe(executed_action)


class _Runner:
    """One env and one agent, running episodes by index (in-process or in a worker)."""

    def __init__(
        self,
        agent: str,
        config: EnvConfig,
        episodes: Sequence[Episode],
        scenes_root: Path,
        seed: int,
        options: dict[str, Any] | None = None,
    ) -> None:
        self.env = PointNavEnv(config, episodes=episodes, scenes_root=scenes_root)
        self.planner = _agent(agent).make(self.env, **(options or {}))
        self.episodes = episodes
        self.seed = seed
        self._sites: dict[str, list[FailureSite]] = {}  # per scene id, read once

    def run(self, index: int) -> dict[str, Any]:
        ep = self.episodes[index]
        s = episode_seed(self.seed, ep.episode_id)
        t0 = time.perf_counter()
        actions: list[int] = []
        tracked = _Tracked(self.env)
        info = run_episode(tracked, _Recording(self.planner, actions), episode=ep, seed=s)
        rec = _record(index, s, info, time.perf_counter() - t0)
        rec["actions"] = "".join(str(a) for a in actions)  # lets `view` check its replay
        if ep.scene_id not in self._sites:
            self._sites[ep.scene_id] = sites_of(self.env.scene)
        rec.update(failure_keys(self._sites[ep.scene_id], tracked.path, tracked.collisions))
        stats = getattr(self.planner, "episode_stats", None)
        if stats is not None:  # the hybrid's share of steps per planner, switches, decisions
            rec.update(stats())
        return rec

    def close(self) -> None:
        self.env.close()


_WORKER: _Runner | None = None
_WORKER_FAILURE: BaseException | None = None


def _worker_init(*args: Any) -> None:
    """Build the worker's agent; a failure (missing weights, a bad option) is kept and
    raised by the worker's first episode, so that the parent sees the error itself and not
    a pool broken by a dead initializer."""
    global _WORKER, _WORKER_FAILURE
    try:
        _WORKER = _Runner(*args)
    except Exception as e:  # re-raised by `_worker_run`
        _WORKER_FAILURE = e


def _worker_run(index: int) -> dict[str, Any]:
    if _WORKER_FAILURE is not None:
        raise _WORKER_FAILURE
    assert _WORKER is not None
    return _WORKER.run(index)


def _run_all(
    todo: list[int],
    runner_args: tuple,
    workers: int,
    on_record: Callable[[dict[str, Any]], None],
) -> None:
    if not todo:
        return
    if workers == 1:
        runner = _Runner(*runner_args)
        try:
            for i in todo:
                on_record(runner.run(i))
        finally:
            runner.close()
        return
    import multiprocessing as mp

    episodes = runner_args[2]
    ex = ProcessPoolExecutor(
        max_workers=min(workers, len(todo)),
        mp_context=mp.get_context("spawn"),
        initializer=_worker_init,
        initargs=runner_args,
    )
    try:
        # A bounded window of submitted episodes, in order: workers stay busy on nearby
        # episodes (the same scene, cached), and a failure stops the run early.
        pending: dict[Any, int] = {}
        it = iter(todo)
        window = 4 * workers
        while True:
            while len(pending) < window:
                i = next(it, None)
                if i is None:
                    break
                pending[ex.submit(_worker_run, i)] = i
            if not pending:
                break
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                try:
                    rec = fut.result()
                except BrokenProcessPool:
                    ep = episodes[i]
                    raise RuntimeError(
                        f"an evaluation worker process died while running episode "
                        f"{ep.episode_id!r} of scene {ep.scene_id!r}; the episodes finished so "
                        "far are saved, rerun to resume (with --workers 1 to see the error)"
                    ) from None
                on_record(rec)
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


# -- the evaluation --------------------------------------------------------------------------------


def evaluate(
    agent: str,
    env_config: EnvConfig | None = None,
    *,
    split: str | None = None,
    dataset: str | Path | None = None,
    scenes: str | Path | None = None,
    out_dir: str | Path = "runs/eval",
    episodes: int | None = None,
    seed: int = 0,
    workers: int = 1,
    data_dir: str | Path | None = None,
    resume: bool = True,
    spread: bool = False,
    n_boot: int = 1000,
    progress: bool = True,
    agent_options: dict[str, Any] | None = None,
    restart_on_mismatch: bool = False,
    episode_ids: Sequence[str] | None = None,
    world: int | None = None,
) -> dict[str, Any]:
    """Evaluate `agent` on a split (`split` of `world`, None: the default world; built and
    cached under `data_dir` on first use) or on a Habitat PointNav `dataset` with its
    `scenes` root; returns the summary.

    `env_config` is the task and its noise (default ``EnvConfig()``; the sensors are the
    agent's). `episodes` takes the first N episodes of the dataset (all if None), or with
    `spread` N evenly spaced over it (the split's episodes come scene by scene, so the first
    N may all be in one scene); `episode_ids` takes just those episodes (dataset order),
    e.g. the ones another run failed, each with the same noise as in a full run (an
    episode's seed depends on its id only); records keep each episode's index. `seed`
    seeds every episode's env (noise) through `episode_seed`. `workers` > 1 spreads the
    episodes over that many spawned processes. With `resume`, episodes already recorded in
    ``out_dir/episodes.jsonl`` by the same evaluation are not rerun; without, the run starts
    afresh. The summary is what ``out_dir/summary.json`` holds, but for ``metrics`` whose
    values are `MetricSummary`s, plus ``ran`` (episodes run by this call). `agent_options`
    go to the agent's factory (e.g. ``{"weights": "weights/neural_cpu.pt"}``); they and the
    weights' SHA-256 are part of the run's identity, as is the code (`code_digest`): records
    of another evaluation in `out_dir` are an error, or with `restart_on_mismatch` (a cache
    such as the demo's folders) the run starts afresh."""
    entry = _agent(agent)
    agent_options = dict(agent_options or {})
    env_config = EnvConfig() if env_config is None else env_config
    if not isinstance(env_config, EnvConfig):
        raise ValueError(f"env_config must be an EnvConfig, got {type(env_config).__name__}")
    if episodes is not None and (
        isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1
    ):
        raise ValueError(f"episodes must be a positive integer or None (all), got {episodes!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    t_start = time.perf_counter()
    all_eps, scenes_root, source = _source(split, dataset, scenes, data_dir, progress, world)
    ids = [ep.episode_id for ep in all_eps]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise ValueError(
            f"{source}: episode id {dup!r} appears more than once; results are keyed by "
            "episode id, so ids must be unique"
        )
    if episode_ids is None:
        positions = select_episodes(len(all_eps), episodes, spread)
    else:
        if episodes is not None:
            raise ValueError("give either episodes (a count) or episode_ids, not both")
        positions = select_episode_ids(all_eps, episode_ids, str(source))
    selected = [all_eps[i] for i in positions]
    config = env_config
    if entry.sensors is not None:
        config = dataclasses.replace(env_config, sensors=entry.sensors)

    out = Path(out_dir).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    env_dict = {
        k: v for k, v in dataclasses.asdict(config).items() if k not in _NO_EFFECT_ON_RESULTS
    }
    run_config = _jsonable(
        {
            "format": RUN_FORMAT,
            "format_version": RUN_FORMAT_VERSION,
            "agent": agent,
            **({"agent_options": describe_options(agent_options)} if agent_options else {}),
            "source": source,
            "episodes_digest": _episodes_digest(all_eps),
            "code_digest": code_digest(),
            "env_config": env_dict,
            "seed": seed,
        }
    )
    records_path, config_path = out / RECORDS_FILE, out / CONFIG_FILE
    # A folder whose run failed before its first episode holds no records to protect.
    existing = read_records(records_path, repair=True)
    holds = bool(existing)
    if resume and holds:
        try:
            old = json.loads(config_path.read_text())
        except (OSError, ValueError):
            old = None
        if isinstance(old, dict) and isinstance(old.get("env_config"), dict):
            # keys added since the run was made, as that run had them (EnvConfig.from_saved)
            old["env_config"] = EnvConfig.saved_defaults(old["env_config"])
        if old != run_config:
            if not isinstance(old, dict):
                what = "no readable config.json"
            else:
                keys = [k for k in run_config if old.get(k) != run_config[k]]
                notes = {"episodes_digest": "episodes_digest (the dataset's episodes changed)",
                         "code_digest": "code_digest (hybridnav's code changed since)"}
                what = "differences in " + ", ".join(notes.get(k, k) for k in keys)
            if not restart_on_mismatch:
                raise ValueError(
                    f"{out} holds the records of another evaluation ({what}); use another "
                    "output folder, or --no-resume to overwrite it"
                )
            resume = False
    if not (resume and holds):
        existing = []
        for name in (RECORDS_FILE, SUMMARY_FILE):
            with contextlib.suppress(FileNotFoundError):
                (out / name).unlink()
    _write_json_atomic(config_path, run_config)

    wanted = {all_eps[i].episode_id: i for i in positions}
    by_id: dict[str, dict[str, Any]] = {}
    for rec in existing:
        if rec["episode_id"] in wanted:
            by_id.setdefault(rec["episode_id"], rec)
    resumed = len(by_id)
    todo = [i for i in positions if all_eps[i].episode_id not in by_id]

    from tqdm import tqdm

    bar = tqdm(
        total=len(selected), initial=resumed, desc=f"evaluate {agent}", unit="ep",
        disable=not progress, dynamic_ncols=True,
    )  # fmt: skip
    sums = {"success": 0.0, "spl": 0.0}
    for rec in by_id.values():
        sums["success"] += float(rec["success"])
        sums["spl"] += float(rec["spl"])

    ran = 0
    with open(records_path, "a", encoding="utf-8") as f:

        def on_record(rec: dict[str, Any]) -> None:
            nonlocal ran
            _append(f, rec)
            by_id[rec["episode_id"]] = rec
            ran += 1
            sums["success"] += float(rec["success"])
            sums["spl"] += float(rec["spl"])
            k = len(by_id)
            running = {"Success": f"{sums['success'] / k:.3f}", "SPL": f"{sums['spl'] / k:.3f}"}
            bar.set_postfix(running, refresh=False)
            bar.update(1)

        try:
            _run_all(todo, (agent, config, all_eps, scenes_root, seed, agent_options), workers,
                     on_record)  # fmt: skip
        except Exception:  # (a Ctrl-C keeps its folder: the same command resumes it)
            if not by_id:  # nothing done: leave no run behind that a rerun would trip on
                f.close()
                for path in (records_path, config_path):
                    with contextlib.suppress(FileNotFoundError):
                        path.unlink()
            raise
        finally:
            bar.close()

    records = [by_id[ep.episode_id] for ep in selected]
    metrics = summarise_records(records, n_boot=n_boot, seed=seed)
    from hybridnav import __version__

    summary: dict[str, Any] = {
        "format": RUN_FORMAT,
        "format_version": RUN_FORMAT_VERSION,
        "hybridnav_version": __version__,
        "agent": agent,
        **({"agent_options": run_config["agent_options"]} if agent_options else {}),
        **source,
        "episodes_digest": run_config["episodes_digest"],
        "env_config": _jsonable(dataclasses.asdict(config)),
        "seed": seed,
        "episodes_requested": episodes,
        "episodes_spread": bool(spread and episodes is not None),
        **({"episode_ids": [ep.episode_id for ep in selected]} if episode_ids is not None else {}),
        "n": len(records),
        "n_boot": n_boot,
        "metrics": {k: m.to_dict() for k, m in metrics.items()},
        "resumed": resumed,
        "ran": ran,
        "workers": workers,
        "wall_time_s": round(time.perf_counter() - t_start, 3),
        "episode_time_s": round(sum(float(r.get("time_s", 0.0)) for r in records), 3),
        "records": str(records_path),
        "summary": str(out / SUMMARY_FILE),
    }
    _write_json_atomic(out / SUMMARY_FILE, summary)
    result = dict(summary)
    result["metrics"] = {k: MetricSummary.from_dict(v) for k, v in summary["metrics"].items()}
    return result
