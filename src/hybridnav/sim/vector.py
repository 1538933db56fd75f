"""Many envs in worker processes, stepped as one batch: `VectorEnv`.

Why our own and not Gymnasium's AsyncVectorEnv: every worker must be *spawned* (a GL
context does not survive fork, see `hybridnav.sim.render`), a worker may host several envs
(one process per core, not per env), and a failure must say which worker, which env and
which scene, where a dead worker in AsyncVectorEnv shows up as a bare EOFError or a hang.

Batches. ``reset`` and ``step`` return observations as a dict of stacked arrays (key ->
``(num_envs, ...)``; a plain array for a non-Dict observation space), rewards ``(n,)``
float64, terminated / truncated ``(n,)`` bool, and a list of one info dict per env.
Arrays are the caller's own (copies), so they may be kept across steps.

Auto-reset (Gymnasium's "same-step" convention). When env i's episode ends in a step, the
worker resets it at once: ``obs[i]`` is the new episode's first observation, while
``rewards[i]``, ``terminated[i]`` and ``truncated[i]`` are those of the step that ended the
episode, and ``infos[i]`` is the new episode's reset info plus

* ``"final_info"``: the info of the episode's last step (success, spl, ... for PointNav);
* ``"final_observation"``: the episode's last observation (a dict of single-env arrays);
* ``"episode"``: ``{"r": return, "l": length}`` (the keys of Gymnasium's
  RecordEpisodeStatistics).

Seeds. ``reset(seed=s)`` gives env i the seed ``derive_seeds(s, num_envs)[i]``
(`numpy.random.SeedSequence(s).spawn`), whatever the number of workers, so the same seed and
actions give the same batch stream in workers or in-process. Auto-resets draw from each
env's own generator and stay deterministic.

Transport. Box observations (rgb, depth, ...) travel through one shared-memory buffer per
key that every worker writes its envs' rows into; the rest (rewards, infos, non-Box keys)
is pickled over a Pipe (integer actions as plain ints, far cheaper to pickle than a numpy
slice). ``shared_memory=False`` pickles everything (slower for images; see
benchmarks/env.py). The parent waits on a poll object per worker, made once. Workers run
as SCHED_BATCH tasks (Linux): woken by the parent's first "step" message, a normal task
would preempt the parent before it had sent the other workers theirs, and those would start
late, which costs a good share of the batch rate with small frames and little with large
ones (benchmarks/env.py). ``HYBRIDNAV_WORKER_BATCH=0`` keeps the normal policy.

The parent's own block. ``parent_steps=True`` keeps block 0 in the calling process: it is
stepped there after the other workers have their messages, so the parent works instead of
waiting, and one process fewer shares the cores (on 2 cores: the parent and one worker).
Its observations go straight into the batch (copied once, not through the shared rows).
Its results are the same; its errors are `WorkerError`s that say "in-process".

Who uses which mode. The trainer and the evaluation runner step in lock-step (`step`,
optionally with `parent_steps`): a recurrent policy acts on the whole batch at once. Double
buffering and barrier-free stepping (below) are for callers that act on part of the batch
while the rest is stepped: asynchronous samplers, per-env agents, and benchmarks/env.py,
which measures them against lock-step.

Double buffering. In lock-step every worker waits for the slowest one (a reset's goal
field, a frame with more to draw) and all of them for the caller. ``step_async(actions,
envs=g)`` steps only the envs `g`, and several such steps may be in flight at once when
their envs are disjoint; `step_wait` collects them oldest first. With two groups from
`env_groups(2)` (each holds half of every worker's block) the caller waits for group 0,
sends it its next actions, then waits for group 1, ...: each worker always has the other
group's message queued, so it never idles while the caller works or another worker lags.
Each env's stream is the same as in lock-step (it sees only its own actions and draws).

Barrier-free stepping. Double buffering still makes each group wait for its slowest
worker: a reset's goal field (it costs many env steps) stalls the other
worker once its group of slack is used up. `step_wait_any` returns whichever pending step
is complete first: with groups that each lie inside one worker's block, sent again as
soon as they come back, no worker ever waits for another, and with `parent_steps=True`
the parent steps its own block's groups whenever no worker has a reply ready. On 2 cores
(2 x 4 envs, the parent stepping one block in groups of one env) this was faster in
benchmarks/env.py than the best double-buffered set-up (docs/benchmarks.md, "Env step").
Uneven blocks went further: ``block_sizes=[2, 6]``, the parent's two envs one by one and
the worker's six in two groups of three (``env_groups([2, 2], within_workers=True)``). The
parent, which also batches every reply, steps fewer envs and gets one reply per three of
the worker's steps, and the worker's queue outlasts more of a reset of one of the
parent's envs, during which the parent answers no one: faster again than 4 + 4 one by
one (docs/benchmarks.md, "Env step").

Failures never hang the caller: an exception in an env comes back as `WorkerError` naming the
worker, the env and its scene, with the worker's traceback; a worker that dies (killed,
segfault, out of memory) is seen through its process sentinel while waiting for its reply
and raised as `WorkerError` with its exit code and last scene; a worker that does not answer
within `timeout` seconds is a `WorkerError` too (seconds this process ran: a job stopped
with Ctrl-Z and continued with ``fg`` carries on). After a `WorkerError` the VectorEnv is
broken: close it (``with VectorEnv(...)`` does) and make a new one.

Workers are spawned, so env factories must be picklable (cloudpickle: module-level functions,
classes, `functools.partial`, also lambdas) and a script that makes a VectorEnv needs the
``if __name__ == "__main__":`` guard. With one env per core, build envs with llvmpipe's
rasteriser in the calling thread (``EnvConfig(render_threads=0)``).
"""

from __future__ import annotations

import contextlib
import functools
import math
import multiprocessing as mp
import os
import select
import signal
import time
import traceback
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from multiprocessing import shared_memory as shm_module
from multiprocessing.connection import Connection, wait
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

try:  # Gymnasium depends on cloudpickle; it ships lambdas and closures to spawned workers
    import cloudpickle as _pickler
except ImportError:  # pragma: no cover
    import pickle as _pickler

__all__ = ["VectorEnv", "WorkerError", "derive_seeds", "worker_cpus"]

EnvFn = Callable[[], gym.Env]
_JOIN_S = 3.0  # grace period for a worker to exit after "close"
_STARTUP_S = 120.0  # at least this long for a spawned worker to import and build its envs
_SLICE_S = 1.0  # a reply is waited for in polls of at most this long ...
_STALL_S = 0.5  # ... and a poll that overran by more was a stall of this process


class WorkerError(RuntimeError):
    """An env in a worker raised, or a worker died or stopped answering.

    worker: the worker's index; env_index: the env's index in the batch (None when a worker
    hosting several envs died); scene: the env's last scene id (None if the env has none);
    exitcode: the process's exit code if it died (negative: killed by that signal);
    remote_traceback: the traceback text from the worker, if it raised.
    """

    def __init__(
        self,
        message: str,
        *,
        worker: int,
        env_index: int | None = None,
        scene: str | None = None,
        exitcode: int | None = None,
        remote_traceback: str | None = None,
    ) -> None:
        super().__init__(message)
        self.worker = worker
        self.env_index = env_index
        self.scene = scene
        self.exitcode = exitcode
        self.remote_traceback = remote_traceback


def derive_seeds(seed: int, n: int) -> list[int]:
    """`n` independent env seeds (63-bit ints) from one run seed, by SeedSequence.spawn."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    children = np.random.SeedSequence(int(seed)).spawn(n)
    return [int(c.generate_state(1, np.uint64)[0] >> np.uint64(1)) for c in children]


# -- the envs of one worker -----------------------------------------------------------------


def _scene_of(env: gym.Env) -> str | None:
    """The scene id an env is in: PointNavEnv's episode.scene_id, or a `scene_id` attribute."""
    u = getattr(env, "unwrapped", env)
    sid = getattr(getattr(u, "episode", None), "scene_id", None)
    if sid is None:
        sid = getattr(u, "scene_id", None)
    return None if sid is None else str(sid)


class _EnvFailure(Exception):
    """Raised by `_Runner` around an env's exception, with the env's place."""

    def __init__(self, local: int, scene: str | None, exc: BaseException) -> None:
        super().__init__(str(exc))
        self.local, self.scene, self.exc = local, scene, exc
        self.text = "".join(traceback.format_exception(exc))


def _call(env: gym.Env, name: str, args: tuple, kwargs: dict) -> Any:
    # Down the wrapper stack (gymnasium's Wrapper no longer forwards attributes): a method
    # of an inner wrapper (a trainer's `set_teacher`) is found under an outer one.
    get = getattr(env, "get_wrapper_attr", None)
    attr = get(name) if get is not None else getattr(env, name)
    return attr(*args, **kwargs) if callable(attr) else attr


class _Runner:
    """The envs hosted by one worker and the commands on them. The same code runs in a
    worker process and in-process, so both give the same results."""

    def __init__(self, fns: Sequence[EnvFn]) -> None:
        self.envs: list[gym.Env] = []
        for j, fn in enumerate(fns):
            try:
                env = fn()
                if not isinstance(env, gym.Env):
                    raise TypeError(
                        f"the env factory returned a {type(env).__name__}, not a gymnasium.Env"
                    )
            except Exception as e:
                self.close()
                raise _EnvFailure(j, None, e) from e
            self.envs.append(env)
        n = len(self.envs)
        self.returns = np.zeros(n)
        self.lengths = np.zeros(n, np.int64)
        self.scenes: list[str | None] = [None] * n

    def spaces(self) -> tuple[gym.Space, gym.Space]:
        obs, act = self.envs[0].observation_space, self.envs[0].action_space
        for j, env in enumerate(self.envs[1:], 1):
            if env.observation_space != obs or env.action_space != act:
                raise _EnvFailure(
                    j,
                    None,
                    ValueError(
                        "all envs of a VectorEnv must have the same observation and action "
                        f"spaces; env {j} of this worker differs from its env 0"
                    ),
                )
        return obs, act

    def _guard(self, j: int, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except Exception as e:
            raise _EnvFailure(j, _scene_of(self.envs[j]) or self.scenes[j], e) from e

    def _note_scene(self, j: int, info: Mapping[str, Any]) -> None:
        sid = info.get("scene_id") if isinstance(info, Mapping) else None
        self.scenes[j] = str(sid) if sid is not None else _scene_of(self.envs[j])

    def reset(
        self, seeds: Sequence[int | None], options: Sequence[Mapping | None]
    ) -> tuple[list, list[dict]]:
        obs, infos = [], []
        for j, env in enumerate(self.envs):
            o, info = self._guard(j, env.reset, seed=seeds[j], options=options[j])
            self.returns[j], self.lengths[j] = 0.0, 0
            self._note_scene(j, info)
            obs.append(o)
            infos.append(info)
        return obs, infos

    def step(
        self, actions: Sequence[Any], which: Sequence[int] | None = None
    ) -> tuple[list, list, list, list, list[dict]]:
        """Step the envs `which` (local indices, all by default), actions in that order."""
        obs, rewards, terms, truncs, infos = [], [], [], [], []
        for k, j in enumerate(range(len(self.envs)) if which is None else which):
            env = self.envs[j]
            o, r, term, trunc, info = self._guard(j, env.step, actions[k])
            self.returns[j] += float(r)
            self.lengths[j] += 1
            if term or trunc:
                episode = {"r": float(self.returns[j]), "l": int(self.lengths[j])}
                final_obs, final_info = o, info
                o, info = self._guard(j, env.reset)
                info = dict(info)
                info.update(final_info=final_info, final_observation=final_obs, episode=episode)
                self.returns[j], self.lengths[j] = 0.0, 0
            self._note_scene(j, info)
            obs.append(o)
            rewards.append(float(r))
            terms.append(bool(term))
            truncs.append(bool(trunc))
            infos.append(info)
        return obs, rewards, terms, truncs, infos

    def call(self, name: str, args: tuple, kwargs: dict) -> list:
        return [self._guard(j, _call, env, name, args, kwargs) for j, env in enumerate(self.envs)]

    def get_attr(self, name: str) -> list:
        return [self._guard(j, getattr, env, name) for j, env in enumerate(self.envs)]

    def close(self) -> None:
        for env in self.envs:
            try:
                env.close()
            except Exception:  # best effort: closing must not hide the error that led here
                pass
        self.envs = []


# -- observation layout ---------------------------------------------------------------------


def _obs_keys(space: gym.Space) -> list[Any]:
    """Keys of the observation dict; [None] for a non-Dict space."""
    return list(space.spaces) if isinstance(space, spaces.Dict) else [None]


def _subspace(space: gym.Space, key: Any) -> gym.Space:
    return space if key is None else space.spaces[key]


def _get(obs: Any, key: Any) -> Any:
    return obs if key is None else obs[key]


def _shm_layout(space: gym.Space) -> dict[Any, tuple[tuple[int, ...], np.dtype]]:
    """The keys that can live in shared memory: fixed-shape Box arrays."""
    out = {}
    for key in _obs_keys(space):
        sub = _subspace(space, key)
        if isinstance(sub, spaces.Box):
            out[key] = (tuple(sub.shape), np.dtype(sub.dtype))
    return out


def _write_row(buf: np.ndarray, row: int, value: Any, key: Any, env_index: int) -> None:
    a = np.asarray(value)
    if a.shape != buf.shape[1:] or a.dtype != buf.dtype:
        name = "the observation" if key is None else f"observation {key!r}"
        raise ValueError(
            f"env {env_index} returned {name} with shape {a.shape} and dtype {a.dtype}, but its "
            f"observation_space says {buf.shape[1:]} {buf.dtype}; fix the env or its space"
        )
    buf[row] = a


# -- worker process -------------------------------------------------------------------------


def _error_payload(f: _EnvFailure | None, exc: BaseException) -> dict[str, Any]:
    """What a worker sends back about an exception (the parent builds the WorkerError)."""
    text = f.text if f is not None else "".join(traceback.format_exception(exc))
    inner = f.exc if f is not None else exc
    return {
        "local": None if f is None else f.local,
        "scene": None if f is None else f.scene,
        "type": type(inner).__name__,
        "message": str(inner),
        "traceback": text,
    }


def _serve(runner: _Runner, bufs: Mapping[Any, np.ndarray], first: int, cmd: str, arg: Any) -> Any:
    """The reply to one command on a block of envs, the same in a worker and in the parent:
    Box observations go into the shared rows `bufs` (from row `first` on), the rest back."""
    if cmd in ("reset", "step", "step_some"):
        which = None
        if cmd == "reset":
            obs, infos = runner.reset(*arg)
            rest: tuple = (infos,)
        elif cmd == "step":
            obs, *rest = runner.step(arg)
        else:  # ([local env indices], [their actions])
            which, acts = arg
            obs, *rest = runner.step(acts, which)
        pipe_obs = []
        for k, o in enumerate(obs):
            j = k if which is None else which[k]
            try:
                for key, buf in bufs.items():
                    _write_row(buf, first + j, _get(o, key), key, first + j)
            except ValueError as e:  # an observation off its space: name the env
                raise _EnvFailure(j, runner.scenes[j], e) from e
            if None in bufs:
                o = None
            elif bufs:
                o = {k: v for k, v in o.items() if k not in bufs}
            pipe_obs.append(o)
        return (pipe_obs, *rest, list(runner.scenes))
    if cmd == "call":
        return runner.call(*arg)
    if cmd == "get_attr":
        return runner.get_attr(arg)
    raise RuntimeError(f"unknown worker command {cmd!r}")  # pragma: no cover - a VectorEnv bug


class _Pending:
    """One `step_async` in flight: its envs (None: all), actions, the workers it went to, and
    the replies already taken off their pipes (by `step_wait_any`, in any order)."""

    __slots__ = ("idx", "acts", "workers", "replies")

    def __init__(self, idx: tuple[int, ...] | None, acts: np.ndarray, workers: list[int]) -> None:
        self.idx, self.acts, self.workers = idx, acts, workers
        self.replies: dict[int, Any] = {}

    def done(self) -> bool:
        return len(self.replies) == len(self.workers)


class _ParentBlock:
    """Block 0 of the envs, stepped by the parent itself (``VectorEnv(parent_steps=True)``).

    Why: in lock-step the parent only waits while the workers step; on 2 cores two workers
    and a parent that wakes for every batch make three processes for two cores. With this
    block the parent steps envs too and one process fewer is scheduled. It speaks the
    workers' protocol: a message is kept and run when its reply is asked for, i.e. after the
    messages to the real workers are out, so that it runs while they do. Messages queue up
    as in a pipe, so double-buffered groups work here too: while the parent steps its part
    of one group, the workers step theirs and have the next group's queued."""

    def __init__(self, fns: Sequence[EnvFn]) -> None:
        self._msgs: deque[tuple] = deque()
        try:
            self.runner: _Runner | None = _Runner(fns)
            self._reply: tuple = ("ok", self.runner.spaces())
        except _EnvFailure as f:
            self.runner = None
            self._reply = ("error", _error_payload(f, f.exc))
        self.bufs: dict[Any, np.ndarray] = {}

    def send(self, msg: tuple) -> None:
        self._msgs.append(msg)

    def recv(self) -> tuple:
        if not self._msgs:  # the start-up reply
            return self._reply
        cmd, arg = self._msgs.popleft()
        try:
            if cmd == "attach":
                self.bufs = dict(arg)
                return ("ok", None)
            return ("ok", _serve(self.runner, self.bufs, 0, cmd, arg))
        except _EnvFailure as f:
            return ("error", _error_payload(f, f.exc))
        except Exception as e:
            return ("error", _error_payload(None, e))

    def close(self) -> None:
        self.bufs = {}  # views of the shared memory: it cannot be closed while they live
        if self.runner is not None:
            self.runner.close()
            self.runner = None


def worker_cpus(num_workers: int, parent_steps: bool = False) -> list[int | None]:
    """The CPU each worker is pinned to by ``VectorEnv(pin_workers=True)``: worker w on the
    w-th CPU this process may use, or None for all where there are more processes than
    CPUs (then the scheduler must balance them) or the OS cannot pin. With `parent_steps`,
    block 0 is this process: it is not pinned, and the first CPU is left to it."""
    if not hasattr(os, "sched_getaffinity"):
        return [None] * num_workers
    allowed = sorted(os.sched_getaffinity(0))
    if num_workers > len(allowed):
        return [None] * num_workers
    return [None if (w == 0 and parent_steps) else allowed[w] for w in range(num_workers)]


def _worker_main(
    worker: int, conn: Connection, payload: bytes, first: int, cpu: int | None = None
) -> None:
    """Entry point of a spawned worker: build the envs, then serve commands until "close"."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    if cpu is not None:  # before the envs: llvmpipe's threads, if any, inherit it
        with contextlib.suppress(OSError):  # a sandbox may forbid it: then only slower
            os.sched_setaffinity(0, {cpu})
    if os.environ.get("HYBRIDNAV_WORKER_BATCH", "1") != "0" and hasattr(os, "SCHED_BATCH"):
        with contextlib.suppress(OSError):  # a sandbox may forbid it: then only slower
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    runner: _Runner | None = None
    shms: list[shm_module.SharedMemory] = []
    bufs: dict[Any, np.ndarray] = {}

    def fail(f: _EnvFailure | None, exc: BaseException) -> None:
        conn.send(("error", _error_payload(f, exc)))

    try:
        try:
            runner = _Runner(_pickler.loads(payload))
            conn.send(("ok", runner.spaces()))
        except _EnvFailure as f:
            fail(f, f.exc)
            return
        except Exception as e:
            fail(None, e)
            return
        while True:
            try:
                cmd, arg = conn.recv()
            except (EOFError, OSError):  # the parent is gone
                return
            try:
                if cmd == "attach":
                    for key, (name, shape, dtype) in arg.items():
                        shm = shm_module.SharedMemory(name=name)
                        shms.append(shm)
                        bufs[key] = np.ndarray(shape, dtype, buffer=shm.buf)
                    reply: Any = None
                elif cmd == "close":
                    runner.close()
                    conn.send(("ok", None))
                    return
                else:
                    reply = _serve(runner, bufs, first, cmd, arg)
                conn.send(("ok", reply))
            except _EnvFailure as f:
                fail(f, f.exc)
            except Exception as e:
                fail(None, e)
    finally:
        bufs.clear()
        for shm in shms:
            try:
                shm.close()
            except Exception:
                pass
        if runner is not None:
            runner.close()
        try:
            conn.close()
        except Exception:
            pass


# -- the vector env -------------------------------------------------------------------------


def _env_fns(
    env_fns: Sequence[EnvFn] | tuple[Callable[..., gym.Env], Sequence[Mapping[str, Any]]],
) -> list[EnvFn]:
    if (
        isinstance(env_fns, tuple)
        and len(env_fns) == 2
        and callable(env_fns[0])
        and not callable(env_fns[1])
    ):
        factory, kwargs_list = env_fns
        if isinstance(kwargs_list, Mapping) or not isinstance(kwargs_list, Sequence):
            raise ValueError(
                "VectorEnv((factory, kwargs_list)) needs a list of keyword dicts, one per env, "
                f"got {type(kwargs_list).__name__}"
            )
        fns = []
        for i, kw in enumerate(kwargs_list):
            if not isinstance(kw, Mapping):
                raise ValueError(f"kwargs_list[{i}] is a {type(kw).__name__}, not a dict")
            fns.append(functools.partial(factory, **kw))
        env_fns = fns
    if isinstance(env_fns, str | bytes) or not isinstance(env_fns, Sequence):
        raise ValueError(
            "env_fns must be a list of zero-argument env factories or a (factory, list of "
            f"kwargs) pair, got {type(env_fns).__name__}"
        )
    env_fns = list(env_fns)
    if not env_fns:
        raise ValueError("env_fns is empty; give at least one env factory")
    for i, fn in enumerate(env_fns):
        if not callable(fn):
            raise ValueError(f"env_fns[{i}] is a {type(fn).__name__}, not a callable")
    return env_fns


def _blocks(n: int, num_blocks: int | None, sizes: Sequence[int] | None) -> list[range]:
    """Contiguous blocks of the env indices: as even as can be, or of the given `sizes`
    (`num_blocks` of them; None: any number)."""
    if sizes is None:
        return [range(int(b[0]), int(b[-1]) + 1) for b in np.array_split(np.arange(n), num_blocks)]
    if isinstance(sizes, str | bytes) or not isinstance(sizes, Sequence):
        raise ValueError(f"block_sizes must be a list of env counts, got {sizes!r}")
    sizes = list(sizes)
    if any(isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1 for k in sizes):
        raise ValueError(f"block_sizes must be integers >= 1 (envs per block), got {sizes}")
    if sum(sizes) != n:
        raise ValueError(f"block_sizes {sizes} add up to {sum(sizes)} envs, not the {n} given")
    if num_blocks is not None and len(sizes) != num_blocks:
        raise ValueError(
            f"block_sizes has {len(sizes)} blocks but the VectorEnv has {num_blocks} "
            f"(num_workers); give one size per worker"
        )
    ends = np.cumsum([0, *sizes])
    return [range(int(a), int(b)) for a, b in zip(ends[:-1], ends[1:], strict=True)]


def _per_env(value: Any, n: int, what: str) -> list:
    if value is None or isinstance(value, int | np.integer | Mapping):
        return [value] * n
    value = list(value)
    if len(value) != n:
        raise ValueError(f"{what} has {len(value)} entries for {n} envs")
    return value


class VectorEnv:
    """`num_envs` envs stepped as one batch, in spawned worker processes or in-process.

    `env_fns`: zero-argument factories, one per env, or a ``(factory, [kwargs, ...])`` pair.
    `num_workers`: processes (default: one per CPU core, at most one per env); envs are split
    into contiguous blocks, so worker w hosts envs ``worker_envs[w]``. `in_process=True` or
    ``num_workers=0`` steps the envs in this process (same interface; for debugging and
    single-env runs). `parent_steps=True`: this process steps block 0 itself, while the
    other ``num_workers - 1`` blocks run in spawned workers (one process fewer for the same
    split; results are the same). `shared_memory`: Box observations through shared memory
    (faster for images). `timeout`: seconds to wait for a worker's reply (None: as long as it
    lives; start-up gets at least 120 s). `pin_workers`: each worker process on a CPU of its
    own (`worker_cpus`; Linux), so that a worker that slept while the parent worked wakes
    where its envs' caches are; off where there are more processes than CPUs.
    `block_sizes`: the number of envs of each block, one per worker (default: as even as can
    be; `num_workers` defaults to their count). Uneven blocks suit barrier-free stepping
    with `parent_steps=True`: the parent, which also batches every reply, steps fewer envs,
    and the worker has more queued to go on with while the parent resets one of its own
    (see the module docstring). Lock-step waits for the largest block: keep them even
    there. In-process the sizes are checked and have no effect (results never depend on
    the blocks).
    """

    def __init__(
        self,
        env_fns: Sequence[EnvFn] | tuple[Callable[..., gym.Env], Sequence[Mapping[str, Any]]],
        num_workers: int | None = None,
        in_process: bool = False,
        *,
        parent_steps: bool = False,
        shared_memory: bool = True,
        timeout: float | None = 600.0,
        pin_workers: bool = False,
        block_sizes: Sequence[int] | None = None,
    ) -> None:
        fns = _env_fns(env_fns)
        n = len(fns)
        if block_sizes is not None:  # checked first: it may give num_workers
            block_sizes = [b.stop - b.start for b in _blocks(n, None, block_sizes)]
            if num_workers is None and not in_process:
                num_workers = len(block_sizes)
        if num_workers is not None and (
            isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 0
        ):
            raise ValueError(f"num_workers must be None or an integer >= 0, got {num_workers!r}")
        if num_workers is not None and num_workers > n:
            raise ValueError(f"num_workers={num_workers} is more than the {n} envs to host")
        if timeout is not None and not timeout > 0:
            raise ValueError(f"timeout must be None or > 0 seconds, got {timeout!r}")
        if not isinstance(pin_workers, bool):
            raise ValueError(f"pin_workers must be True or False, got {pin_workers!r}")
        if in_process or num_workers == 0:
            num_workers = 0
        elif num_workers is None:
            num_workers = min(n, os.cpu_count() or 1)
        self.num_envs = n
        self.num_workers = num_workers
        self.in_process = num_workers == 0
        self.parent_steps = bool(parent_steps) and not self.in_process
        self.pin_workers = pin_workers and not self.in_process
        self.timeout = timeout
        self.closed = False
        self._broken: str | None = None
        self._pending: deque[_Pending] = deque()  # steps sent, oldest first
        self._busy: set[int] = set()  # their envs
        self._complete: deque[_Pending] = deque()  # those with every reply taken
        self._has_reset = False
        self._scenes: list[str | None] = [None] * n
        self.env_seeds: list[int | None] = [None] * n
        self._procs: list[mp.process.BaseProcess | None] = []  # None: block 0 in the parent
        self._conns: list[Connection | _ParentBlock] = []
        self._pollers: list[Any] = []  # select.poll per worker, where the OS has poll
        self._poll_all: Any = None  # one select.poll over every worker
        self._fd_worker: dict[int, int] = {}
        self._shms: list[shm_module.SharedMemory] = []
        self._bufs: dict[Any, np.ndarray] = {}
        self._runner: _Runner | None = None
        if self.in_process:
            block_sizes = None
        self.worker_envs: list[range] = _blocks(n, max(num_workers, 1), block_sizes)
        # per worker, the steps sent to it whose reply is still on its pipe, oldest first
        self._owed: list[deque[_Pending]] = [deque() for _ in self.worker_envs]
        try:
            if self.in_process:
                try:
                    self._runner = _Runner(fns)
                    obs_space, act_space = self._runner.spaces()
                except _EnvFailure as f:
                    raise self._env_error(0, f.local, f.scene, type(f.exc).__name__, str(f.exc),
                                          f.text) from f.exc  # fmt: skip
            else:
                obs_space, act_space = self._start(fns, shared_memory)
        except BaseException:
            self.close()
            raise
        self.single_observation_space = obs_space
        self.single_action_space = act_space
        self.observation_space = batch_space(obs_space, n)
        self.action_space = batch_space(act_space, n)
        self._keys = _obs_keys(obs_space)

    # -- start-up ---------------------------------------------------------------------------
    def _start(self, fns: list[EnvFn], use_shm: bool) -> tuple[gym.Space, gym.Space]:
        ctx = mp.get_context("spawn")
        cpus = (
            worker_cpus(self.num_workers, self.parent_steps)
            if self.pin_workers
            else [None] * self.num_workers
        )
        for w, block in enumerate(self.worker_envs):
            if w == 0 and self.parent_steps:  # built below, once the workers are starting
                self._procs.append(None)
                self._conns.append(None)
                continue
            try:
                payload = _pickler.dumps([fns[i] for i in block])
            except Exception as e:
                raise ValueError(
                    f"the env factories of envs {list(block)} cannot be pickled for a spawned "
                    f"worker ({type(e).__name__}: {e}); use module-level functions, classes or "
                    "functools.partial, or in_process=True"
                ) from e
            parent, child = ctx.Pipe(duplex=True)
            proc = ctx.Process(
                target=_worker_main,
                args=(w, child, payload, block.start, cpus[w]),
                name=f"hybridnav-vector-{w}",
                daemon=True,
            )
            proc.start()
            child.close()
            self._procs.append(proc)
            self._conns.append(parent)
        if self.parent_steps:
            self._conns[0] = _ParentBlock([fns[i] for i in self.worker_envs[0]])
        if hasattr(select, "poll"):
            # wait() builds a selector per call; a poll object per worker is made once
            for conn, proc in zip(self._conns, self._procs, strict=True):
                if proc is None:
                    self._pollers.append(None)
                    continue
                poller = select.poll()
                poller.register(conn.fileno(), select.POLLIN)
                poller.register(proc.sentinel, select.POLLIN)
                self._pollers.append(poller)
            # and one over all workers, for `step_wait_any`: file descriptor -> worker
            self._poll_all = select.poll()
            for w, (conn, proc) in enumerate(zip(self._conns, self._procs, strict=True)):
                if proc is not None:
                    for fd in (conn.fileno(), proc.sentinel):
                        self._poll_all.register(fd, select.POLLIN)
                        self._fd_worker[fd] = w
        startup = None if self.timeout is None else max(self.timeout, _STARTUP_S)
        got = [self._recv(w, "building its envs", startup) for w in range(self.num_workers)]
        obs_space, act_space = got[0]
        for w, (o, a) in enumerate(got[1:], 1):
            if o != obs_space or a != act_space:
                raise ValueError(
                    "all envs of a VectorEnv must have the same observation and action spaces; "
                    f"worker {w}'s envs differ from worker 0's"
                )
        if use_shm:
            layout = {}
            for key, (shape, dtype) in _shm_layout(obs_space).items():
                full = (self.num_envs, *shape)
                size = max(int(np.prod(full)) * dtype.itemsize, 1)
                shm = shm_module.SharedMemory(create=True, size=size)
                self._shms.append(shm)
                self._bufs[key] = np.ndarray(full, dtype, buffer=shm.buf)
                layout[key] = (shm.name, full, dtype)
            if layout:
                # the parent's own block hands its observations over as they are (`_batch`)
                spawned = [w for w in range(self.num_workers) if self._procs[w] is not None]
                for w in spawned:
                    self._send(w, ("attach", layout), "attaching shared memory")
                for w in spawned:
                    self._recv(w, "attaching shared memory", startup)
        return obs_space, act_space

    # -- messaging ----------------------------------------------------------------------------
    def _send(self, w: int, msg: tuple, doing: str) -> None:
        try:
            self._conns[w].send(msg)
        except (BrokenPipeError, EOFError, OSError):
            raise self._dead_error(w, doing) from None

    def _recv(
        self, w: int, doing: str, timeout: float | None = -1.0, ready: bool = False
    ) -> Any:
        """Worker w's next reply. `ready`: a poll has just seen its pipe (or its end), so
        it is read without polling again (one poll less per reply in `step_wait_any`)."""
        conn = self._conns[w]
        if isinstance(conn, _ParentBlock):  # runs the block's command here and now
            status, payload = conn.recv()
        elif ready:
            try:
                status, payload = conn.recv()
            except (EOFError, OSError):
                raise self._dead_error(w, doing) from None
        else:
            status, payload = self._wait_reply(w, doing, timeout)
        if status == "error":
            p = payload
            local = p["local"]
            env = None if local is None else self.worker_envs[w].start + local
            raise self._env_error(w, env, p["scene"], p["type"], p["message"], p["traceback"])
        return payload

    def _wait_reply(self, w: int, doing: str, timeout: float | None) -> tuple[str, Any]:
        """Worker w's next (status, payload), seeing its death and the timeout."""
        conn, proc = self._conns[w], self._procs[w]
        timeout = self.timeout if timeout == -1.0 else timeout
        deadline = None if timeout is None else time.monotonic() + timeout
        poller = self._pollers[w] if self._pollers else None
        while True:
            # Waited in slices of at most _SLICE_S: a slice that overran by more than
            # _STALL_S means this process was not running (stopped by Ctrl-Z / SIGSTOP,
            # a frozen VM), and such a slice does not count: it moves the deadline on.
            # Else a training run suspended for longer than the timeout and resumed
            # would die at once, before its (also resumed) workers could answer.
            left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            ask = _SLICE_S if left is None else min(left, _SLICE_S)
            t0 = time.monotonic()
            if poller is not None:  # one syscall on a registered poll object
                events = poller.poll(math.ceil(ask * 1000.0))
                ready = [conn if fd == conn.fileno() else proc.sentinel for fd, _ in events]
            else:
                ready = wait([conn, proc.sentinel], timeout=ask)
            took = time.monotonic() - t0
            if deadline is not None and took > ask + _STALL_S:
                deadline += took
            if conn in ready or (ready and conn.poll(0)):
                try:
                    return conn.recv()
                except (EOFError, OSError):
                    raise self._dead_error(w, doing) from None
            if ready:  # only the sentinel: the process has ended
                raise self._dead_error(w, doing)
            if deadline is not None and time.monotonic() >= deadline:
                raise self._timeout_error(w, doing, timeout)

    def _timeout_error(self, w: int, doing: str, timeout: float) -> WorkerError:
        self._broken = f"worker {w} did not answer within {timeout} s"
        return WorkerError(
            f"worker {w} (pid {self._procs[w].pid}, envs {list(self.worker_envs[w])}, last "
            f"scene {self._worker_scene(w)}) did not answer within {timeout} s while "
            f"{doing}; raise VectorEnv(timeout=...) if its envs are just slow",
            worker=w,
            env_index=self._sole_env(w),
            scene=self._worker_scene_id(w),
        )

    def _ready_workers(self, ws: Sequence[int], block: bool) -> list[int]:
        """Those of the spawned workers `ws` with a reply (or an end) to read: at once, or
        (`block`) waiting for the first, with `_wait_reply`'s timeout and stall rules."""
        objs: dict[Any, int] = {}
        if self._poll_all is None:
            for w in ws:
                objs[self._conns[w]] = w
                objs[self._procs[w].sentinel] = w

        def poll(secs: float) -> list[int]:
            if self._poll_all is None:
                return sorted({objs[o] for o in wait(list(objs), secs)})
            got = {self._fd_worker[fd] for fd, _ in self._poll_all.poll(math.ceil(secs * 1e3))}
            for w in got.difference(ws):  # nothing asked of it: only its end can wake us
                raise self._dead_error(w, "stepping")
            return sorted(got)

        if not block:
            return poll(0.0)
        deadline = None if self.timeout is None else time.monotonic() + self.timeout
        while True:
            left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            ask = _SLICE_S if left is None else min(left, _SLICE_S)
            t0 = time.monotonic()
            ready = poll(ask)
            took = time.monotonic() - t0
            if ready:
                return ready
            if deadline is not None and took > ask + _STALL_S:
                deadline += took
            if deadline is not None and time.monotonic() >= deadline:
                raise self._timeout_error(min(ws), "stepping", self.timeout)

    def _sole_env(self, w: int) -> int | None:
        block = self.worker_envs[w]
        return block.start if len(block) == 1 else None

    def _worker_scene_id(self, w: int) -> str | None:
        scenes = [self._scenes[i] for i in self.worker_envs[w]]
        return scenes[0] if len(scenes) == 1 else None

    def _worker_scene(self, w: int) -> str:
        block = self.worker_envs[w]
        if len(block) == 1:
            return repr(self._scenes[block.start])
        return ", ".join(f"env {i}: {self._scenes[i]!r}" for i in block)

    def _env_error(
        self, w: int, env: int | None, scene: str | None, typ: str, message: str, tb: str
    ) -> WorkerError:
        if self.in_process or self._procs[w] is None:
            where = "in-process"
        else:
            where = f"worker {w}"
        what = f"env {env}" if env is not None else f"envs {list(self.worker_envs[w])}"
        if scene is None and env is not None:
            scene = self._scenes[env]
        if scene is not None:
            what += f", scene {scene!r}"
        self._broken = f"{where} raised {typ}"
        return WorkerError(
            f"{where} ({what}) raised {typ}: {message}\n"
            f"--- traceback in {where} ---\n{tb.rstrip()}",
            worker=w,
            env_index=env,
            scene=scene,
            remote_traceback=tb,
        )

    def _dead_error(self, w: int, doing: str) -> WorkerError:
        proc = self._procs[w]
        proc.join(1.0)
        code = proc.exitcode
        if code is None:
            how = "closed its pipe"
        elif code < 0:
            try:
                how = f"was killed by {signal.Signals(-code).name}"
            except ValueError:
                how = f"was killed by signal {-code}"
        else:
            how = f"exited with code {code}"
        self._broken = f"worker {w} {how}"
        return WorkerError(
            f"worker {w} (pid {proc.pid}, envs {list(self.worker_envs[w])}) {how} while "
            f"{doing}; last scene {self._worker_scene(w)}",
            worker=w,
            env_index=self._sole_env(w),
            scene=self._worker_scene_id(w),
            exitcode=code,
        )

    def _check_usable(self) -> None:
        if self.closed:
            raise RuntimeError("this VectorEnv is closed")
        if self._broken is not None:
            raise RuntimeError(
                f"this VectorEnv is unusable after an earlier WorkerError ({self._broken}); "
                "close it and make a new one"
            )

    def _broadcast(self, msgs: Sequence[tuple], doing: str) -> list:
        """Send one message per worker, then gather the replies in worker order."""
        for w, msg in enumerate(msgs):
            self._send(w, msg, doing)
        return [self._recv(w, doing) for w in range(self.num_workers)]

    # -- batching -----------------------------------------------------------------------------
    def _batch(
        self, pipe_obs: list, idx: tuple[int, ...] | None = None, local: int = 0
    ) -> Any:
        """The batch of observations: Box keys from the shared rows `idx` (all: None), the
        rest from `pipe_obs`, one entry per row. The first `local` rows are the parent's own
        block's, whose entries are whole observations, never written to the shared rows:
        one copy of them, not two."""
        out = {}
        n = len(pipe_obs)
        for key in self._keys:
            if key in self._bufs:
                buf = self._bufs[key]
                if local == n:  # the parent's rows only
                    a = np.empty((n, *buf.shape[1:]), buf.dtype)
                elif idx is None:
                    a = buf.copy()
                elif idx[-1] - idx[0] + 1 == len(idx):  # ascending and distinct: contiguous
                    a = buf[idx[0] : idx[-1] + 1].copy()
                else:  # a fancy index copies too; a slice's copy is quicker
                    a = buf[list(idx)]
                for r in range(local):  # checked as a worker checks its rows
                    env = r if idx is None else idx[r]
                    try:
                        _write_row(a, r, _get(pipe_obs[r], key), key, env)
                    except ValueError as e:
                        tb = "".join(traceback.format_exception(e))
                        raise self._env_error(0, env, None, "ValueError", str(e), tb) from None
                out[key] = a
            elif n == 1 and not local:  # unpickled, so no one else's: no copy needed
                out[key] = np.asarray(_get(pipe_obs[0], key))[None]
            else:  # a copy: an env may reuse the arrays it returned
                out[key] = np.stack([np.asarray(_get(o, key)) for o in pipe_obs])
        return out[None] if self._keys == [None] else out

    def _gather(
        self,
        replies: list,
        n_rest: int,
        workers: Sequence[int] | None = None,
        idx: tuple[int, ...] | None = None,
    ) -> tuple:
        pipe_obs: list = []
        rest: list[list] = [[] for _ in range(n_rest)]
        workers = range(self.num_workers) if workers is None else workers
        local = 0
        for w, (obs, *more, scenes) in zip(workers, replies, strict=True):
            if self._procs[w] is None:  # block 0 is first in worker order
                local = len(obs)
            pipe_obs.extend(obs)
            for k in range(n_rest):
                rest[k].extend(more[k])
            for i, s in zip(self.worker_envs[w], scenes, strict=True):
                self._scenes[i] = s
        return self._batch(pipe_obs, idx, local), rest

    # -- public API ---------------------------------------------------------------------------
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: Mapping[str, Any] | Sequence[Mapping[str, Any] | None] | None = None,
    ) -> tuple[Any, list[dict]]:
        """Reset every env. `seed`: one run seed (env seeds derived by `derive_seeds`) or one
        seed per env; None continues each env's generator. `options`: one dict for all envs
        or one per env (e.g. ``[{"episode": ep}, ...]`` for PointNavEnv)."""
        self._check_usable()
        self._check_idle("reset()")
        n = self.num_envs
        if seed is None or isinstance(seed, int | np.integer):
            seeds = [None] * n if seed is None else derive_seeds(int(seed), n)
        else:
            seeds = _per_env(seed, n, "seed")
        opts = _per_env(options, n, "options")
        if seed is not None:
            self.env_seeds = list(seeds)
        if self.in_process:
            obs, infos = self._local(lambda: self._runner.reset(seeds, opts))
            self._note_scenes()
            batch = self._stack(obs)
        else:
            replies = self._broadcast(
                [
                    ("reset", ([seeds[i] for i in b], [opts[i] for i in b]))
                    for b in self.worker_envs
                ],
                "resetting",
            )
            batch, (infos,) = self._gather(replies, 1)
        self._has_reset = True
        return batch, infos

    def env_groups(
        self, groups: int | Sequence[int], *, within_workers: bool = False
    ) -> list[list[int]]:
        """`groups` disjoint lists of env indices that cover every env, each with an equal
        share (within one) of every worker's block: the halves of double-buffered stepping
        (``step_async(a, envs=g)`` for each group, then wait for the oldest and send it
        again; see the module docstring). `within_workers`: instead every worker's block
        split in `groups` parts (``num_workers * groups`` lists, worker by worker), each
        inside one worker, for barrier-free stepping with `step_wait_any`; there `groups`
        may also give one count per worker (uneven blocks: e.g. ``[2, 2]`` for blocks of
        2 and 6 envs, the parent's envs one by one and the worker's in two threes)."""
        if within_workers and not isinstance(groups, int | str | bytes) and isinstance(
            groups, Sequence
        ):
            counts = list(groups)
            if len(counts) != len(self.worker_envs):
                raise ValueError(
                    f"groups has {len(counts)} counts for {len(self.worker_envs)} workers"
                )
            for k, b in zip(counts, self.worker_envs, strict=True):
                if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= len(b):
                    raise ValueError(
                        f"groups {counts}: each count must be an integer from 1 to the envs "
                        f"of its worker ({[len(b) for b in self.worker_envs]})"
                    )
            return [
                [int(i) for i in part]
                for k, b in zip(counts, self.worker_envs, strict=True)
                for part in np.array_split(np.arange(b.start, b.stop), k)
            ]
        most = min(len(b) for b in self.worker_envs)
        if isinstance(groups, bool) or not isinstance(groups, int) or not 1 <= groups <= most:
            raise ValueError(
                f"groups must be an integer from 1 to {most} (the fewest envs of a worker), "
                f"got {groups!r}"
            )
        if within_workers:
            return [
                [int(i) for i in part]
                for b in self.worker_envs
                for part in np.array_split(np.arange(b.start, b.stop), groups)
            ]
        out: list[list[int]] = [[] for _ in range(groups)]
        for b in self.worker_envs:
            for g, part in enumerate(np.array_split(np.arange(b.start, b.stop), groups)):
                out[g].extend(int(i) for i in part)
        return out

    def _subset(self, envs: Sequence[int]) -> tuple[int, ...]:
        try:
            idx = tuple(int(i) for i in envs)
        except (TypeError, ValueError):
            raise ValueError(f"envs must be a sequence of env indices, got {envs!r}") from None
        # ascending, not sorted here: the actions come in the caller's order of `envs`
        ok = all(a < b for a, b in zip(idx, idx[1:], strict=False))
        if not idx or not ok or idx[0] < 0 or idx[-1] >= self.num_envs:
            raise ValueError(
                f"envs must be distinct env indices in [0, {self.num_envs}) in ascending order, "
                f"got {list(envs)!r}"
            )
        return idx

    def _check_idle(self, doing: str) -> None:
        if self._pending:
            raise RuntimeError(f"{doing} while a step_async() is pending; call step_wait() first")

    def step_async(self, actions: Any, envs: Sequence[int] | None = None) -> None:
        """Send one action per env to the workers; `step_wait` collects the results.

        `envs`: step only these envs (actions in ascending env order); several such steps
        may be in flight at once if their envs are disjoint, and `step_wait` collects them
        oldest first. This is double buffering: while the caller works on one group's
        results, the workers step the other group, so that no worker waits for the
        slowest one or for the caller (`env_groups` makes the groups)."""
        self._check_usable()
        if not self._has_reset:
            raise RuntimeError("call reset() before step()")
        idx = None if envs is None else self._subset(envs)
        new = range(self.num_envs) if idx is None else idx
        if self._busy and not self._busy.isdisjoint(new):
            raise RuntimeError(
                "step_async() for envs whose previous step is still pending; call step_wait() "
                "first" + ("" if envs is not None else " (or step disjoint groups with envs=)")
            )
        n = self.num_envs if idx is None else len(idx)
        acts = np.asarray(actions)
        if acts.ndim == 0 or len(acts) != n:
            raise ValueError(f"step needs one action per env ({n}), got shape {acts.shape}")
        entry = _Pending(idx, acts, [])
        if not self.in_process:
            # Integer actions (Discrete) travel as Python ints: pickling a numpy slice per
            # worker and step costs far more than a list of ints. Other actions go as arrays.
            send = acts.tolist() if acts.ndim == 1 and acts.dtype.kind in "iu" else acts
            for w, b in enumerate(self.worker_envs):
                if idx is None:
                    msg: tuple = ("step", send[b.start : b.stop])
                else:
                    mine = [k for k, i in enumerate(idx) if b.start <= i < b.stop]
                    if not mine:
                        continue
                    part = [send[k] for k in mine] if isinstance(send, list) else send[mine]
                    msg = ("step_some", ([idx[k] - b.start for k in mine], part))
                self._send(w, msg, "stepping")
                entry.workers.append(w)
                self._owed[w].append(entry)
        self._pending.append(entry)
        self._busy.update(new)

    def step_wait(
        self, envs: Sequence[int] | None = None
    ) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """(observations, rewards, terminated, truncated, infos) of the oldest pending
        `step_async`: all envs, or the rows of its `envs` in ascending order. `envs`, if
        given, must be that step's (a check that the caller waits in order)."""
        self._check_usable()
        if not self._pending:
            raise RuntimeError("step_wait() without a pending step_async()")
        entry = self._pending[0]
        idx, acts, workers = entry.idx, entry.acts, entry.workers
        if envs is not None and self._subset(envs) != (
            tuple(range(self.num_envs)) if idx is None else idx
        ):
            raise RuntimeError(
                f"step_wait(envs={list(envs)}) but the oldest pending step is of envs "
                f"{'all' if idx is None else list(idx)}: steps are collected in the order sent"
            )
        self._pending.popleft()
        self._busy.difference_update(range(self.num_envs) if idx is None else idx)
        if self.in_process:
            which = None if idx is None else list(idx)
            obs, rewards, terms, truncs, infos = self._local(lambda: self._runner.step(acts, which))
            self._note_scenes()
            batch = self._stack(obs)
        else:
            # the oldest step is each of its workers' oldest: a reply not taken yet by
            # `step_wait_any` is the next one on that worker's pipe
            for w in workers:
                if w not in entry.replies:
                    self._take(w)
            if self._complete and self._complete[0] is entry:
                self._complete.popleft()
            elif entry in self._complete:
                self._complete.remove(entry)
            replies = [entry.replies[w] for w in workers]
            batch, (rewards, terms, truncs, infos) = self._gather(replies, 4, workers, idx)
        return (
            batch,
            np.asarray(rewards, np.float64),
            np.asarray(terms, bool),
            np.asarray(truncs, bool),
            infos,
        )

    def step_wait_any(
        self,
    ) -> tuple[tuple[int, ...], Any, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """(envs, observations, rewards, terminated, truncated, infos) of whichever pending
        `step_async` is complete first, its rows in `envs`' order.

        Barrier-free stepping: with groups that each lie in one worker's block (e.g. halves
        of every block) and every group sent again as soon as it is back, no worker waits
        for another, however uneven their steps (a reset's goal field, a frame with more to
        draw): each has its next group queued while the caller works. With
        `parent_steps=True` the parent steps its own block's groups whenever no worker has
        a reply ready, so both cores of a 2-core machine stay busy. It suits callers that
        act on each group as it comes (random or per-env agents, asynchronous samplers);
        a policy that needs every env's observation at once gains nothing over
        double-buffered `step_wait`. Each env's stream is the same as in lock-step."""
        self._check_usable()
        if not self._pending:
            raise RuntimeError("step_wait_any() without a pending step_async()")
        if self.in_process:
            first = self._pending[0].idx
            return (tuple(range(self.num_envs)) if first is None else first, *self.step_wait())
        while not self._complete:
            spawned = [w for w, q in enumerate(self._owed) if q and self._procs[w] is not None]
            ready = self._ready_workers(spawned, block=False) if spawned else []
            if not ready and self.parent_steps and self._owed[0]:
                ready = [0]  # the parent's own block works while the workers do
            if not ready:
                ready = self._ready_workers(spawned, block=True)
            for w in ready:
                self._take(w, ready=True)
        entry = self._complete.popleft()
        if self._pending[0] is entry:
            self._pending.popleft()
        else:
            self._pending.remove(entry)
        idx, workers = entry.idx, entry.workers
        self._busy.difference_update(range(self.num_envs) if idx is None else idx)
        replies = [entry.replies[w] for w in workers]
        batch, (rewards, terms, truncs, infos) = self._gather(replies, 4, workers, idx)
        return (
            tuple(range(self.num_envs)) if idx is None else idx,
            batch,
            np.asarray(rewards, np.float64),
            np.asarray(terms, bool),
            np.asarray(truncs, bool),
            infos,
        )

    def _take(self, w: int, ready: bool = False) -> None:
        """Worker w's next reply, onto the oldest step it owes one (queued once complete)."""
        reply = self._recv(w, "stepping", ready=ready)
        entry = self._owed[w].popleft()
        entry.replies[w] = reply
        if entry.done():
            self._complete.append(entry)

    def step(self, actions: Any) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """Step every env with its action; finished episodes are reset at once (see the
        module docstring for where the final step's info and observation go)."""
        self.step_async(actions)
        return self.step_wait()

    def call(self, name: str, *args: Any, **kwargs: Any) -> list:
        """``env.name(*args, **kwargs)`` (or the attribute, if not callable) in every env;
        one result per env, pickled back from the workers."""
        self._check_usable()
        self._check_idle("call()")
        if self.in_process:
            return self._local(lambda: self._runner.call(name, args, kwargs))
        replies = self._broadcast([("call", (name, args, kwargs))] * self.num_workers, "calling")
        return [r for rs in replies for r in rs]

    def get_attr(self, name: str) -> list:
        """The attribute `name` of every env (e.g. "episode", "distance_to_goal")."""
        self._check_usable()
        self._check_idle("get_attr()")
        if self.in_process:
            return self._local(lambda: self._runner.get_attr(name))
        replies = self._broadcast([("get_attr", name)] * self.num_workers, "getting " + name)
        return [r for rs in replies for r in rs]

    @property
    def worker_pids(self) -> list[int]:
        """Process ids of the workers (empty in-process)."""
        return [p.pid for p in self._procs if p is not None]

    @property
    def scene_ids(self) -> list[str | None]:
        """Each env's current scene id, as of the last reset/step."""
        return list(self._scenes)

    def close(self) -> None:
        """Stop the workers (politely, then terminate, then kill) and free shared memory.
        Safe to call twice, after a WorkerError, and from ``__del__``."""
        if getattr(self, "closed", True):
            return
        self.closed = True
        if getattr(self, "_runner", None) is not None:
            self._runner.close()
            self._runner = None
        procs, conns = getattr(self, "_procs", []), getattr(self, "_conns", [])
        deadline = time.monotonic() + _JOIN_S
        for conn in conns:
            if isinstance(conn, _ParentBlock):
                conn.close()
        conns = [c for c, p in zip(conns, procs, strict=False) if p is not None]
        procs = [p for p in procs if p is not None]
        owed = getattr(self, "_owed", [])
        live = [w for w, p in enumerate(getattr(self, "_procs", [])) if p is not None]
        for w, proc, conn in zip(live, procs, conns, strict=False):
            # Every live worker gets "close", even after a WorkerError (one that raised is
            # back in its loop); one with replies in flight is drained first so that it is
            # not left blocked on a full pipe. Whatever does not exit in time is terminated.
            try:
                in_flight = len(owed[w]) if w < len(owed) else 0
                for _ in range(in_flight if self._broken is None else 0):
                    if not wait([conn, proc.sentinel], max(deadline - time.monotonic(), 0.0)):
                        break
                    if not conn.poll(0):
                        break
                    conn.recv()
                if proc.is_alive():
                    conn.send(("close", None))
            except Exception:
                pass
        for proc in procs:
            proc.join(max(deadline - time.monotonic(), 0.0))
        for proc in procs:
            # On a loaded machine a GL process takes seconds to tear down even after a
            # signal: wait for it (SIGKILL always ends it), or it outlives close() as a
            # stray child (CI has seen one linger after kill beside an evaluation).
            if proc.is_alive():
                proc.terminate()
                proc.join(5.0)
            if proc.is_alive():  # pragma: no cover - a worker stuck in uninterruptible code
                proc.kill()
                proc.join(30.0)
        for conn in conns:
            try:
                conn.close()
            except Exception:
                pass
        for proc in procs:
            try:
                proc.close()
            except Exception:  # pragma: no cover - still alive after kill
                pass
        self._bufs = {}
        for shm in getattr(self, "_shms", []):
            try:
                shm.close()
                shm.unlink()
            except Exception:
                pass
        self._shms = []

    def __enter__(self) -> VectorEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        if self.in_process:
            where = "in-process"
        elif self.parent_steps:
            k = self.num_workers - 1
            where = f"the parent + {k} worker{'s' if k != 1 else ''}"
        else:
            where = f"{self.num_workers} workers"
        sizes = [len(b) for b in self.worker_envs]
        if max(sizes) - min(sizes) > 1:  # set by block_sizes
            where += f", blocks of {sizes} envs"
        return f"VectorEnv({self.num_envs} envs, {where})"

    # -- in-process helpers -----------------------------------------------------------------
    def _local(self, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except _EnvFailure as f:
            raise self._env_error(
                0, f.local, f.scene, type(f.exc).__name__, str(f.exc), f.text
            ) from f.exc

    def _note_scenes(self) -> None:
        self._scenes = list(self._runner.scenes)

    def _stack(self, obs: list) -> Any:
        out = {key: np.stack([np.asarray(_get(o, key)) for o in obs]) for key in self._keys}
        return out[None] if self._keys == [None] else out
