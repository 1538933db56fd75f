"""PointNavEnv throughput: env steps/s (render + noise + step + sensors, random moves) with
Redwood+ depth noise at both camera presets, for one env in-process and for two worker
processes (VectorEnv), beside the renderer's own rate on the same scene and poses.

    python benchmarks/env.py              # full run (~11 minutes on 2 cores)
    python benchmarks/env.py --quick      # about 4 minutes
    python benchmarks/env.py --profile    # adds where an in-process step spends its time

Prints ONE JSON object. The scene is the generated val scene 0 (`generate_scene("val", 0)`);
episodes are sampled on the fly (a reset every 500 steps, included in the time; the rate
without the resets' time is printed beside it, since a reset is mostly the goal's geodesic
field, which training can share between episodes: `EnvConfig.episodes_per_goal`). Actions are
seeded random MOVE_FORWARD / TURN_LEFT / TURN_RIGHT (no STOP, which would end an episode
every few steps and measure episode sampling instead of stepping).

All set-ups of a preset stay alive side by side and are timed in turns, one chunk each per
round, so that every ratio compares rates measured under the same machine load (on a
shared machine the load moves a lot); each rate is the median over the rounds, and each
ratio the median of the per-round ratios.

The speed-up of 2 workers (the target) is then measured again on identical work for two
set-ups, the fastest of the rounds and ``2+6_parent_any`` (the set-up recommended for
barrier-free callers; if it was the fastest, the rounds' second), and the better of the
two is reported: in
`--pairs` pairs, a chunk of the set-up (its envs reset with a fresh seed, every move
logged) and right after it a replica process, whose envs were reset with the same seeds,
takes exactly the same env steps, env by env (the same frames, resets and draws; one
more step of every env on both sides checks that their observations agree).
``speedup_2_workers`` is the median of those ratios. Why not against the env child's own
walk: an env step's cost depends on what the camera sees (800-step stretches of one
random walk cost 350-620 us per step at 160x120, each measured twice, in two processes
at once), so a 1.5 s chunk of one env measures its walk's views as much as the machine
(those ratios, ``speedup_2_workers_vs_one_env``, went from 1.14 to 2.48 in one run, the
identical-work ones from 1.53 to 1.73). The rounds pair
each set-up with an env chunk up to ~20 s away, and picking the best of many set-ups from
the same rounds flatters it (that figure is kept as ``speedup_2_workers_in_rounds``);
the better of two medians of 10 identical-work pairs is flattered by about their noise
(the pairs of one set-up spread ~0.05 around their median), both are printed.

* ``env``: one PointNavEnv stepped in a child process (its own GL context), and right after
  each env chunk the bare `Renderer.render` of the poses that chunk visited, with the
  outputs Habitat's sensors need (rgb + depth) and with what the env reads back (rgb +
  the "sensor" image, the opaque depth signed by dark surfaces with glass marked in the
  colour's alpha, when the scene has such surfaces: the material effects apply in every
  noise setting);
* ``vector_in_process``: the same through ``VectorEnv(in_process=True)``;
* ``cull_back_faces``: a second env child (and its bare renderer) with
  ``EnvConfig(cull_back_faces=True)``, the renderer skipping the opaque faces turned away
  from the camera (~1 pixel in 40,000 differs, so it is not the default), and its speed-ups
  over the default, round by round;
* ``workers``: VectorEnv with 2 workers x 1 env, 2 x 2 and 2 x 4 (a trainer's 8 envs on two
  cores: the per-step messaging is shared by more env steps), shared memory or pickled, and
  ``_parent``: 2 blocks of 1 or 4 envs of which the parent steps one (`parent_steps=True`),
  and ``_groups``: 2 workers x 2 or 4 envs stepped double-buffered, two groups of envs in
  flight (`VectorEnv.env_groups`; `step_async(envs=)`), so that no worker waits for the
  other or for the parent, and ``2x4_parent_groups``, the same with the parent stepping
  its half of each group (two processes on two cores, each with a group of slack);
  ``_pinned``: the same with each worker process pinned to a core of its own
  (`pin_workers=True`; with the parent stepping, the first core is left to it), so that a
  worker that sleeps while the parent works wakes on the core whose caches hold its envs;
* ``_any``: barrier-free, 2 workers x 4 or 8 envs, each worker's block in two groups and
  every group sent again as soon as `VectorEnv.step_wait_any` gives it back, whichever
  worker finished it, so no worker waits for the other; ``2x4_parent_any``: the parent
  steps its block, in groups of one env, whenever the worker has no reply ready (two
  processes on two cores); ``2+6_parent_any``: uneven blocks
  (`VectorEnv(block_sizes=[2, 6])`), the parent stepping its 2 envs one by one and the
  worker its 6 in two groups of 3 (`env_groups([2, 2], within_workers=True)`): the parent
  also batches every reply, so it steps fewer envs and gets a reply per 3 of the worker's
  env steps, and the worker's queue of 6 lasts longer through a reset of one of the
  parent's envs (~11 ms, some 20 env steps) that keeps the parent from answering. For
  callers that act on each group as it comes (a policy that needs all envs at once gains
  nothing over ``_groups``);
* ``independent``: two processes each stepping its own env with nothing between them,
  the ceiling for two workers on this machine at that moment.
"""

from __future__ import annotations

import argparse
import cProfile
import functools
import json
import multiprocessing as mp
import os
import pstats
import statistics
import time

import numpy as np

from hybridnav.scenes.procedural import generate_scene
from hybridnav.scenes.scene import Material
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.vector import VectorEnv, derive_seeds

NOISE = "redwood+"
PRESETS = ("locobot", "sim-eval")
MOVES = (1, 2, 3)  # MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
RECOMMENDED = "2+6_parent_any"  # always measured on identical work (see `_measure_preset`)
# groups per block of the barrier-free set-ups (`env_groups(..., within_workers=True)`)
ANY_GROUPS: dict[str, int | list[int]] = {"2x4_parent_any": 4, "2+6_parent_any": [2, 2]}


def _scene():
    return generate_scene("val", 0)


def _env_outputs(scene) -> tuple[str, ...]:
    """What PointNavEnv reads back per frame: depth as the "sensor" image (the opaque depth
    signed by dark, glass in the colour's alpha: the material effects) where the scene has
    glass or dark faces."""
    mats = scene.face_material
    if np.any(mats == Material.DARK) or np.any(mats == Material.GLASS):
        return ("rgb", "sensor")
    return ("rgb", "depth")


def _config(preset: str, threads: int | None, cull: bool = False) -> EnvConfig:
    return EnvConfig(camera=preset, depth_noise=NOISE, render_threads=threads,
                     cull_back_faces=cull)  # fmt: skip


def _timed(step, seconds: float, every: int = 25) -> tuple[int, float]:
    n, t0 = 0, time.perf_counter()
    while n % every or time.perf_counter() - t0 < seconds:
        step(n)
        n += 1
    return n, time.perf_counter() - t0


# -- set-ups living in child processes ----------------------------------------------------
def _serve(
    conn, kind: str, preset: str, threads: int | None, seed: int, barrier, cull: bool = False
) -> None:
    """A child process that times chunks on request: ("chunk", seconds) -> rates dict."""
    from hybridnav.sim.render import Renderer

    scene = _scene()
    cfg = _config(preset, threads, cull)
    rng = np.random.default_rng(seed)
    env = PointNavEnv(cfg, scenes=[scene])
    env.reset(seed=seed)
    cam = cfg.camera_spec
    lift = np.array([0.0, cam.sensor_height, 0.0])
    renderer = vec = None
    env_outputs = _env_outputs(scene)
    if kind == "env":
        renderer = Renderer(cam, threads=threads, cull_back_faces=cull)
        renderer.set_scene(scene)
        vec = VectorEnv([functools.partial(PointNavEnv, cfg, scenes=[scene])], in_process=True)
        vec.reset(seed=seed)

    def env_chunk(secs: float) -> tuple[float, list, float]:
        poses, acts, resets = [], rng.choice(MOVES, size=1_000_000), [0.0]

        def one(n: int) -> None:
            _, _, term, trunc, _ = env.step(int(acts[n]))
            poses.append(env.agent.pose)
            if term or trunc:
                t0 = time.perf_counter()
                env.reset()
                resets[0] += time.perf_counter() - t0

        n, dt = _timed(one, secs)
        return n / dt, poses, n / (dt - resets[0])

    def render_chunk(poses: list, outputs: tuple[str, ...]) -> float:
        t0 = time.perf_counter()
        for p in poses:
            renderer.render(p.xyz + lift, p.yaw, outputs=outputs)
        return len(poses) / (time.perf_counter() - t0)

    def vec_chunk(secs: float) -> float:
        acts = rng.choice(MOVES, size=(1_000_000, 1))
        n, dt = _timed(lambda k: vec.step(acts[k]), secs)
        return n / dt

    _, warm, _ = env_chunk(0.3)
    if kind == "env":
        render_chunk(warm, env_outputs)
        vec_chunk(0.3)
    conn.send(list(env_outputs))
    while True:
        cmd = conn.recv()
        if cmd is None:
            break
        if isinstance(cmd, tuple):  # ("env", seconds): the env's rate alone
            conn.send(env_chunk(cmd[1])[0])
            continue
        secs = cmd
        if kind == "solo":
            barrier.wait()
            conn.send({"env": env_chunk(secs)[0]})
            continue
        rate, poses, without_resets = env_chunk(secs)
        conn.send(
            {
                "env": rate,
                "env_without_resets": without_resets,
                "rgbd": render_chunk(poses, ("rgb", "depth")),
                "env_outputs": render_chunk(poses, env_outputs),
                "vector": vec_chunk(secs),
            }
        )
    env.close()
    if vec is not None:
        vec.close()
        renderer.close()


class _Child:
    def __init__(
        self, ctx, kind: str, preset: str, threads, seed: int, barrier=None, cull: bool = False
    ) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_serve, args=(child, kind, preset, threads, seed, barrier, cull), daemon=True
        )
        self.proc.start()
        self.outputs = self.conn.recv()

    def close(self) -> None:
        self.conn.send(None)
        self.proc.join(10)


class _Moves:
    """Seeded random moves for one chunk's env steps, handed out env by env; with `log`,
    each env's moves in order, so that a replica of the envs can take the same steps."""

    def __init__(self, rng: np.random.Generator, n_envs: int, log: bool = False) -> None:
        self.rng, self.flat, self.p = rng, [], 0
        self.log: list[list[int]] | None = [[] for _ in range(n_envs)] if log else None
        self.in_flight = 0  # steps per env still pending when the chunk's timer stopped

    def take(self, envs) -> list[int]:
        k = len(envs)
        if self.p + k > len(self.flat):  # a list of ints: slicing it is the cheapest draw
            self.flat, self.p = self.rng.choice(MOVES, size=20_000).tolist(), 0
        out = self.flat[self.p : self.p + k]
        self.p += k
        if self.log is not None:
            for i, a in zip(envs, out, strict=True):
                self.log[i].append(a)
        return out


def _vector_chunk(vec: VectorEnv, moves: _Moves, secs: float) -> float:
    envs = range(vec.num_envs)
    n, dt = _timed(lambda k: vec.step(moves.take(envs)), secs, every=10)
    return n * vec.num_envs / dt


def _grouped_chunk(vec: VectorEnv, moves: _Moves, secs: float) -> float:
    """Double-buffered: two groups of envs in flight; wait for the oldest, send it again."""
    groups = vec.env_groups(2)
    for g in groups:
        vec.step_async(moves.take(g), envs=g)

    def one(k: int) -> None:
        g = groups[k % 2]
        vec.step_wait(envs=g)
        vec.step_async(moves.take(g), envs=g)

    n, dt = _timed(one, secs, every=10)
    moves.in_flight = 1
    for _ in groups:  # the two steps still in flight are not counted
        vec.step_wait()
    return n * vec.num_envs / 2 / dt


def _any_chunk(vec: VectorEnv, moves: _Moves, secs: float, per_block: int | list = 2) -> float:
    """Barrier-free: each worker's block in `per_block` groups (or one count per block),
    every group sent again as soon as `step_wait_any` gives it back, whichever worker (or
    the parent's block) did it."""
    groups = vec.env_groups(per_block, within_workers=True)
    for g in groups:
        vec.step_async(moves.take(g), envs=g)
    done = [0]

    def one(_: int) -> None:
        envs = vec.step_wait_any()[0]
        done[0] += len(envs)
        vec.step_async(moves.take(envs), envs=envs)

    _, dt = _timed(one, secs, every=10)
    moves.in_flight = 1
    for _ in groups:  # the steps still in flight are not counted
        vec.step_wait()
    return done[0] / dt


def _replica(conn, preset: str, n: int, seed: int) -> None:
    """A child process with replicas of a VectorEnv's n envs (reset with its seeds): it
    takes the steps the VectorEnv's envs took, env by env, timing all but the last
    `in_flight` of each (those not counted in the VectorEnv's chunk either)."""
    scene = _scene()
    envs = [PointNavEnv(_config(preset, 0), scenes=[scene]) for _ in range(n)]
    for env, s in zip(envs, derive_seeds(seed, n), strict=True):
        env.reset(seed=s)
    goal = [None] * n

    def steps(j: int, actions: list[int]) -> None:
        env = envs[j]
        for a in actions:
            obs, _, term, trunc, _ = env.step(a)
            if term or trunc:
                obs, _ = env.reset()
            goal[j] = obs["pointgoal_with_gps_compass"]

    conn.send("ready")
    while (msg := conn.recv()) is not None:
        log, in_flight = msg
        cut = [len(acts) - in_flight for acts in log]
        t0 = time.perf_counter()
        for j, acts in enumerate(log):
            steps(j, acts[: cut[j]])
        dt = time.perf_counter() - t0
        for j, acts in enumerate(log):
            steps(j, acts[cut[j] :])
        conn.send((sum(cut) / dt, [None if g is None else g.tolist() for g in goal]))
    for env in envs:
        env.close()


def _measure_preset(preset: str, secs: float, rounds: int, seed: int, pairs: int) -> dict:
    ctx = mp.get_context("spawn")
    scene = _scene()
    fn = functools.partial(PointNavEnv, _config(preset, 0), scenes=[scene])
    rng = np.random.default_rng(seed)
    env_child = _Child(ctx, "env", preset, 0, seed)
    # the same with the renderer skipping back faces (`EnvConfig.cull_back_faces`)
    cull_child = _Child(ctx, "env", preset, 0, seed, cull=True)
    barrier = ctx.Barrier(2)
    solos = [_Child(ctx, "solo", preset, 0, seed + 1 + i, barrier) for i in range(2)]
    vecs = {
        "2x1_shm": VectorEnv([fn] * 2, num_workers=2),
        "2x1_pickle": VectorEnv([fn] * 2, num_workers=2, shared_memory=False),
        "2x2_shm": VectorEnv([fn] * 4, num_workers=2),
        "2x4_shm": VectorEnv([fn] * 8, num_workers=2),  # a trainer's 8 envs on 2 cores
        # the parent steps block 0 itself: one worker process, two blocks
        "2x1_parent": VectorEnv([fn] * 2, num_workers=2, parent_steps=True),
        "2x4_parent": VectorEnv([fn] * 8, num_workers=2, parent_steps=True),
        # double-buffered: 2 groups of 1 or 2 envs per worker in flight (`env_groups`)
        "2x2_groups": VectorEnv([fn] * 4, num_workers=2),
        "2x4_groups": VectorEnv([fn] * 8, num_workers=2),
        # both: the parent steps its half of each group while the worker has the next queued
        "2x4_parent_groups": VectorEnv([fn] * 8, num_workers=2, parent_steps=True),
        # each worker process pinned to its own core (`pin_workers=True`)
        "2x4_parent_pinned": VectorEnv(
            [fn] * 8, num_workers=2, parent_steps=True, pin_workers=True
        ),
        "2x4_groups_pinned": VectorEnv([fn] * 8, num_workers=2, pin_workers=True),
        "2x4_parent_groups_pinned": VectorEnv(
            [fn] * 8, num_workers=2, parent_steps=True, pin_workers=True
        ),
        # barrier-free (`step_wait_any`): each group inside one block, no worker waits
        "2x4_any": VectorEnv([fn] * 8, num_workers=2),
        "2x8_any": VectorEnv([fn] * 16, num_workers=2),
        "2x4_parent_any": VectorEnv([fn] * 8, num_workers=2, parent_steps=True),
        # uneven blocks (`block_sizes`): the parent, which also batches every reply, steps
        # 2 envs, the worker 6 (in two groups of 3, `ANY_GROUPS`), whose queue then lasts
        # longer through the parent's resets
        "2+6_parent_any": VectorEnv(
            [fn] * 8, num_workers=2, parent_steps=True, block_sizes=[2, 6]
        ),
    }

    def chunk(key: str, secs: float, moves: _Moves | None = None) -> float:
        moves = moves or _Moves(rng, vecs[key].num_envs)
        if "any" in key:  # with the parent stepping, its envs one by one: it looks at the
            # worker's replies after each env it steps, so the worker's queue never runs dry
            # (2+6: the worker's 6 in two groups of 3, fewer messages and batches)
            return _any_chunk(vecs[key], moves, secs, ANY_GROUPS.get(key, 2))
        fn = _grouped_chunk if "groups" in key else _vector_chunk
        return fn(vecs[key], moves, secs)

    for key, v in vecs.items():
        v.reset(seed=seed)
        chunk(key, 0.3)
    samples: dict[str, list[float]] = {}

    def add(key: str, value: float) -> None:
        samples.setdefault(key, []).append(value)

    try:
        for _ in range(rounds):
            env_child.conn.send(secs)
            for k, v in env_child.conn.recv().items():
                add(k, v)
            cull_child.conn.send(secs)
            for k, v in cull_child.conn.recv().items():
                add("cull_" + k, v)
            for key in vecs:
                add("workers_" + key, chunk(key, secs))
            for s in solos:
                s.conn.send(secs)
            add("independent", sum(s.conn.recv()["env"] for s in solos))
        med = {k: statistics.median(v) for k, v in samples.items()}
        workers = {k[8:]: v for k, v in med.items() if k.startswith("workers_")}
        # Two set-ups on identical work: the fastest of the rounds and the one the docs
        # recommend for barrier-free callers (RECOMMENDED; else the rounds' second): the
        # rounds compare set-ups of different envs (8 or 16, each on its own walk), so
        # their order there is partly the views' luck; the faster of the two on identical
        # work is reported.
        ranked = sorted(workers, key=workers.get, reverse=True)
        ranked = [ranked[0], RECOMMENDED if ranked[0] != RECOMMENDED else ranked[1]]
        paired = {
            key: _pairs(ctx, preset, vecs[key], chunk, key, env_child, secs, pairs, seed)
            for key in ranked
        }
        best = max(ranked, key=lambda key: statistics.median(paired[key][0]))
        same, vs_env = paired[best]
    finally:
        for v in vecs.values():
            v.close()
        for c in (env_child, cull_child, *solos):
            c.close()

    def ratio(a: str, b: str) -> float:
        """Median over the rounds of a / b, each round's pair timed back to back."""
        both = zip(samples[a], samples[b], strict=True)
        return round(statistics.median(x / y for x, y in both), 3)

    workers = {k: round(v, 1) for k, v in workers.items()}
    return {
        "env_steps_per_s_in_process": round(med["env"], 1),
        "env_steps_per_s_in_process_without_resets": round(med["env_without_resets"], 1),
        "vector_in_process_steps_per_s": round(med["vector"], 1),
        "renderer_fps_rgbd": round(med["rgbd"], 1),
        "renderer_fps_env_outputs": round(med["env_outputs"], 1),
        "renderer_outputs_env_reads": env_child.outputs,
        "env_vs_renderer_rgbd": ratio("env", "rgbd"),
        "env_vs_renderer_env_outputs": ratio("env", "env_outputs"),
        "workers_steps_per_s": workers,
        "best_workers": best,
        "paired_setups": ranked,  # the fastest of the rounds, then RECOMMENDED or the second
        # each of the two on identical work (median over the pairs)
        "speedup_2_workers_by_setup": {
            key: round(statistics.median(paired[key][0]), 3) for key in ranked
        },
        # the best set-up against one process taking the same env steps, env by env, right
        # after it (median of `pairs` ratios): the target
        "speedup_2_workers": round(statistics.median(same), 3),
        "speedup_2_workers_pairs": [round(x, 3) for x in same],
        # the same chunks against one env on its own walk, back to back (order swapped
        # every pair): each ratio also measures how dear that walk's views were
        "speedup_2_workers_vs_one_env": round(statistics.median(vs_env), 3),
        "speedup_2_workers_vs_one_env_pairs": [round(x, 3) for x in vs_env],
        "speedup_2_workers_in_rounds": ratio("workers_" + best, "env"),
        "two_independent_processes_steps_per_s": round(med["independent"], 1),
        "speedup_2_independent_processes": ratio("independent", "env"),
        "workers_vs_independent": ratio("workers_" + best, "independent"),
        # the least loaded round of each rate: on a shared machine, the nearest to its
        # rate on a quiet one (medians above are what a run under that load gets)
        "best_round_steps_per_s": {
            "env": round(max(samples["env"]), 1),
            "renderer_rgbd": round(max(samples["rgbd"]), 1),
            "workers_" + best: round(max(samples["workers_" + best]), 1),
            "independent": round(max(samples["independent"]), 1),
        },
        # `EnvConfig(cull_back_faces=True)`: the env and the renderer without back faces
        # (~1 pixel in 40,000 differs), and their ratios to the default's, round by round
        "cull_back_faces": {
            "env_steps_per_s_in_process": round(med["cull_env"], 1),
            "renderer_fps_env_outputs": round(med["cull_env_outputs"], 1),
            "env_vs_renderer_env_outputs": ratio("cull_env", "cull_env_outputs"),
            "env_speedup": ratio("cull_env", "env"),
            "renderer_speedup": ratio("cull_env_outputs", "env_outputs"),
        },
        "env_samples": [round(x, 1) for x in samples["env"]],
        "workers_best_samples": [round(x, 1) for x in samples["workers_" + best]],
    }


def _pairs(ctx, preset, vec, chunk, key, env_child, secs, pairs, seed):
    """The speed-up of set-up `key` (VectorEnv `vec`) in `pairs` pairs of chunks: its own,
    then a replica process taking exactly the same env steps env by env (the same frames,
    the same resets: the work of one env in-process, without the luck of the views); and
    against the env child's own walk, before or after (swapped every pair)."""
    conn, child = ctx.Pipe()
    proc = ctx.Process(target=_replica, args=(child, preset, vec.num_envs, seed + 1000),
                       daemon=True)  # fmt: skip
    proc.start()
    rng = np.random.default_rng(seed + 1000)
    try:
        vec.reset(seed=seed + 1000)
        conn.recv()
        same, vs_env = [], []

        def env_rate() -> float:
            env_child.conn.send(("env", secs))
            return env_child.conn.recv()

        for i in range(pairs + 1):  # the first pair warms both up and is not counted
            before = env_rate() if i % 2 == 1 else None
            moves = _Moves(rng, vec.num_envs, log=True)
            rate = chunk(key, secs if i else 0.3, moves)
            conn.send((moves.log, moves.in_flight))
            replica_rate, _ = conn.recv()
            # one more step of every env on both sides: the same observations, or the
            # replica did not take the same steps
            last = _Moves(rng, vec.num_envs, log=True)
            got = vec.step(last.take(range(vec.num_envs)))[0]["pointgoal_with_gps_compass"]
            conn.send((last.log, 0))
            if not np.array_equal(np.asarray(conn.recv()[1], np.float32), got):
                raise RuntimeError("the replica's envs did not take the VectorEnv's steps")
            if i:
                same.append(rate / replica_rate)
                vs_env.append(rate / (before if before is not None else env_rate()))
    finally:
        conn.send(None)
        proc.join(10)
    return same, vs_env


# -- extras ---------------------------------------------------------------------------------
def _random_stepper(env: PointNavEnv, seed: int):
    """A callable stepping `env` with seeded random moves, resetting at episode ends."""
    acts = np.random.default_rng(seed).choice(MOVES, size=1_000_000)

    def one(n: int) -> None:
        _, _, term, trunc, _ = env.step(int(acts[n]))
        if term or trunc:
            env.reset()

    return one


def _threads_default_rate(preset: str, secs: float, seed: int) -> float:
    """One env with Mesa's default rasteriser threads (one per core), in a fresh process."""
    env = PointNavEnv(_config(preset, None), scenes=[_scene()])
    env.reset(seed=seed)
    one = _random_stepper(env, seed)
    _timed(one, 0.3)
    n, dt = _timed(one, secs)
    env.close()
    return n / dt


def _profile(preset: str, seconds: float, seed: int) -> list[dict]:
    """Top functions (own time) of in-process env steps, in ms per step and share."""
    env = PointNavEnv(_config(preset, 0), scenes=[_scene()])
    env.reset(seed=seed)
    one = _random_stepper(env, seed)
    _timed(one, 0.3)
    prof = cProfile.Profile()
    prof.enable()
    n, _ = _timed(one, seconds)
    prof.disable()
    env.close()
    stats = pstats.Stats(prof)
    total = sum(v[2] for v in stats.stats.values())
    rows = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:12]
    return [
        {
            "function": f"{os.path.basename(f)}:{line}({name})",
            "ms_per_step": round(1e3 * tt / n, 4),
            "share": round(tt / total, 3),
        }
        for (f, line, name), (_, _, tt, _, _) in rows
    ]


def _in_child(fn, *args):
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(fn, args)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run (about a minute)")
    ap.add_argument("--seconds", type=float, default=None, help="seconds per timed chunk")
    ap.add_argument("--rounds", type=int, default=None, help="timed rounds per preset")
    ap.add_argument(
        "--pairs",
        type=int,
        default=None,
        help="identical-work pairs (set-up chunk, replica) per set-up for the speed-up",
    )
    ap.add_argument("--profile", action="store_true", help="add a cProfile of in-process steps")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    secs = args.seconds if args.seconds is not None else (0.5 if args.quick else 1.5)
    rounds = args.rounds if args.rounds is not None else (3 if args.quick else 5)
    pairs = args.pairs if args.pairs is not None else (4 if args.quick else 10)
    if pairs < 1 or rounds < 1 or not secs > 0:
        ap.error("--pairs and --rounds must be >= 1 and --seconds > 0")
    scene = _scene()
    out: dict = {
        "scene": scene.meta.name,
        "triangles": int(scene.n_faces),
        "depth_noise": NOISE,
        "cpu_count": os.cpu_count(),
        "render_threads": 0,
        "load_average_at_start": [round(x, 2) for x in os.getloadavg()],
        "seconds_per_chunk": secs,
        "rounds": rounds,
        "pairs": pairs,
        "presets": {},
    }
    for preset in PRESETS:
        r = _measure_preset(preset, secs, rounds, args.seed, pairs)
        r["env_steps_per_s_in_process_threads_default"] = round(
            _in_child(_threads_default_rate, preset, secs, args.seed), 1
        )
        out["presets"][preset] = r
    loco = out["presets"]["locobot"]
    out["targets"] = {
        "locobot_in_process_ge_800": loco["env_steps_per_s_in_process"] >= 800,
        "locobot_in_process_ge_800_culling_back_faces": (
            loco["cull_back_faces"]["env_steps_per_s_in_process"] >= 800
        ),
        "locobot_env_ge_70pct_of_renderer_rgbd": loco["env_vs_renderer_rgbd"] >= 0.7,
        "speedup_2_workers_ge_1.7": {
            p: out["presets"][p]["speedup_2_workers"] >= 1.7 for p in PRESETS
        },
    }
    if args.profile:
        out["profile_locobot_in_process"] = _in_child(_profile, "locobot", 2 * secs, args.seed)
    out["load_average_at_end"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
