"""VectorEnv: batched PointNavEnvs in spawned workers, seeding, auto-reset, failures, close."""

from __future__ import annotations

import contextlib
import functools
import math
import multiprocessing as mp
import os
import signal
import subprocess
import time

import gymnasium as gym
import numpy as np
import pytest

from hybridnav.geometry import yaw_to_quat
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import SceneMeta, SemanticClass
from hybridnav.sim.agent import Action
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import Episode, sample_episodes
from hybridnav.sim.vector import VectorEnv, WorkerError, derive_seeds, worker_cpus

MAX_STEPS = 6
CFG = EnvConfig(camera="locobot", depth_noise="redwood+", max_steps=MAX_STEPS, render_threads=0)
STOP, FWD, LEFT, RIGHT = (int(a) for a in (Action.STOP, Action.MOVE_FORWARD, Action.TURN_LEFT,
                                           Action.TURN_RIGHT))  # fmt: skip


def _scenes():
    a = box_room((4.0, 3.0)).build(SceneMeta("room_a"))
    b = box_room((5.0, 3.5))
    b.add_box((2.0, 0.0, 1.0), (2.6, 0.8, 1.8), SemanticClass.TABLE, color=(150, 90, 40))
    return a, b.build(SceneMeta("room_b"))


SCENE_A, SCENE_B = _scenes()


def env_fns(cfg: EnvConfig = CFG) -> list:
    """Env 0 samples episodes in room_a, env 1 in room_b."""
    return [functools.partial(PointNavEnv, cfg, scenes=[s]) for s in (SCENE_A, SCENE_B)]


def actions(n_steps: int, seed: int = 3) -> np.ndarray:
    """Random moves for 2 envs, with a STOP for env 1 at step 2 (an early termination)."""
    a = np.random.default_rng(seed).integers(FWD, RIGHT + 1, size=(n_steps, 2))
    a[2, 1] = STOP
    return a


def rollout(vec: VectorEnv, seed: int, acts: np.ndarray) -> list:
    obs, _ = vec.reset(seed=seed)
    stream = [obs]
    for a in acts:
        obs, rew, term, trunc, _ = vec.step(a)
        stream.append({**obs, "reward": rew, "done": term | trunc})
    return stream


def assert_same_stream(s1: list, s2: list) -> None:
    assert len(s1) == len(s2)
    for t, (b1, b2) in enumerate(zip(s1, s2, strict=True)):
        assert b1.keys() == b2.keys()
        for k in b1:
            np.testing.assert_array_equal(b1[k], b2[k], err_msg=f"step {t}, key {k}")


@contextlib.contextmanager
def deadline(seconds: int):
    """Fail (instead of hanging the suite) if the block takes longer than `seconds`."""

    def boom(*_):
        raise TimeoutError(f"no answer within {seconds} s: the VectorEnv hangs")

    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def assert_all_gone(pids: list[int]) -> None:
    assert pids
    live = {p.pid for p in mp.active_children()}
    for pid in pids:
        assert pid not in live
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)  # reaped, not a zombie


@pytest.fixture(scope="module")
def vec2():
    with deadline(60):
        vec = VectorEnv(env_fns(), num_workers=2)
    with vec:
        yield vec


def test_batched_shapes_dtypes_and_spaces(vec2):
    assert vec2.num_envs == 2 and vec2.num_workers == 2 and len(set(vec2.worker_pids)) == 2
    assert os.getpid() not in vec2.worker_pids
    obs, infos = vec2.reset(seed=0)
    space = vec2.single_observation_space
    assert set(obs) == {"rgb", "depth", "pointgoal_with_gps_compass"}
    for k, sub in space.spaces.items():
        assert obs[k].shape == (2, *sub.shape) and obs[k].dtype == sub.dtype
        assert vec2.observation_space[k].contains(obs[k])
    assert obs["rgb"].shape == (2, 120, 160, 3) and obs["depth"].shape == (2, 120, 160, 1)
    assert [i["scene_id"] for i in infos] == ["room_a.glb", "room_b.glb"]
    assert vec2.scene_ids == ["room_a.glb", "room_b.glb"]
    # two different rooms seen through real rendering: different images
    assert not np.array_equal(obs["rgb"][0], obs["rgb"][1])
    assert obs["rgb"].std() > 1.0 and 0.0 < obs["depth"].mean() < 1.0
    obs2, rew, term, trunc, infos = vec2.step([FWD, LEFT])
    assert rew.shape == (2,) and rew.dtype == np.float64
    assert term.dtype == bool and trunc.dtype == bool and term.shape == trunc.shape == (2,)
    assert len(infos) == 2 and all(i["steps"] == 1 for i in infos)
    # returned arrays are the caller's: a later step does not overwrite them
    kept = obs2["rgb"].copy()
    vec2.step([LEFT, LEFT])
    np.testing.assert_array_equal(obs2["rgb"], kept)


def test_auto_reset_matches_a_single_env_run(vec2):
    """Env 1 STOPs at step 2 (terminated), env 0 runs out of steps (truncated); both come back
    reset, with the final step under final_info / final_observation / episode, exactly as a
    plain PointNavEnv with the derived seed sees it."""
    seed, acts = 11, actions(MAX_STEPS + 2)
    obs, _ = vec2.reset(seed=seed)
    ref = PointNavEnv(CFG, scenes=[SCENE_B])
    ref_obs, _ = ref.reset(seed=derive_seeds(seed, 2)[1])
    np.testing.assert_array_equal(obs["depth"][1], ref_obs["depth"])
    ret = 0.0
    for t in range(3):
        obs, rew, term, trunc, infos = vec2.step(acts[t])
        ref_obs, ref_r, ref_term, *_ = ref.step(int(acts[t, 1]))
        ret += ref_r
        assert rew[1] == ref_r
    assert term.tolist() == [False, True] and not trunc.any()
    info = infos[1]
    assert info["steps"] == 0 and info["episode_id"] == "1"  # the new episode's reset info
    assert info["final_info"]["steps"] == 3 and info["final_info"]["episode_id"] == "0"
    assert info["episode"] == {"r": pytest.approx(ret), "l": 3}
    for k in ref_obs:
        np.testing.assert_array_equal(info["final_observation"][k], ref_obs[k])
    new_obs, _ = ref.reset()  # the auto-reset draws from the env's own generator
    for k in new_obs:
        np.testing.assert_array_equal(obs[k][1], new_obs[k])
    assert "final_info" not in infos[0]
    for t in range(3, MAX_STEPS):
        obs, rew, term, trunc, infos = vec2.step(acts[t])
    assert trunc.tolist() == [True, False] and not term.any()
    assert infos[0]["final_info"]["steps"] == MAX_STEPS and infos[0]["episode"]["l"] == MAX_STEPS
    assert infos[0]["steps"] == 0 and infos[1]["steps"] == MAX_STEPS - 3
    ref.close()


def test_same_seed_same_stream_in_workers_and_in_process(vec2):
    """2 workers x 1 env, 1 worker x 2 envs (pickled, no shared memory) and in-process give
    the same batch stream for the same seed; another seed gives another."""
    acts = actions(MAX_STEPS + 3)
    s_workers = rollout(vec2, 5, acts)
    assert s_workers[3]["done"][1]  # the stream goes through an auto-reset
    with VectorEnv(env_fns(), num_workers=1, shared_memory=False) as one:
        assert one.num_workers == 1 and list(one.worker_envs[0]) == [0, 1]
        s_one = rollout(one, 5, acts)
    with VectorEnv(env_fns(), in_process=True) as local:
        assert local.worker_pids == [] and local.in_process
        s_local = rollout(local, 5, acts)
        s_other = rollout(local, 6, acts)
    assert_same_stream(s_workers, s_one)
    assert_same_stream(s_workers, s_local)
    assert_same_stream(s_workers, rollout(vec2, 5, acts))  # again, after other episodes
    assert not np.array_equal(s_other[0]["pointgoal_with_gps_compass"],
                              s_local[0]["pointgoal_with_gps_compass"])  # fmt: skip
    seeds = derive_seeds(5, 2)
    assert seeds == derive_seeds(5, 2) and seeds[0] != seeds[1]


def _episodes_with_a_bad_one(scene) -> list[Episode]:
    grid = build_navgrid(scene)
    good = sample_episodes(scene, grid, 1, np.random.default_rng(0))
    bad = Episode(
        episode_id="bad",
        scene_id=f"{scene.meta.name}.glb",
        start_position=(-3.0, 0.0, -3.0),  # outside the room
        start_rotation=tuple(yaw_to_quat(0.0)),
        goal_position=good[0].goal_position,
        geodesic_distance=1.0,
        euclidean_distance=1.0,
    )
    return [*good, bad]


def test_a_worker_that_raises_names_worker_env_and_scene():
    fns = [
        functools.partial(PointNavEnv, CFG, scenes=[SCENE_A]),
        functools.partial(PointNavEnv, CFG, episodes=_episodes_with_a_bad_one(SCENE_B),
                          scenes=[SCENE_B]),
    ]  # fmt: skip
    with deadline(60):
        vec = VectorEnv(fns, num_workers=2)
        pids = vec.worker_pids
        vec.reset(seed=0)
        with pytest.raises(WorkerError) as err:
            vec.step([FWD, STOP])  # env 1's auto-reset reaches the bad episode
        e = err.value
        assert (e.worker, e.env_index, e.scene, e.exitcode) == (1, 1, "room_b.glb", None)
        msg = str(e)
        assert "worker 1" in msg and "env 1" in msg and "room_b.glb" in msg
        assert "ValueError" in msg and "not on the navigable area" in msg
        assert "Traceback" in e.remote_traceback and "_place" in e.remote_traceback
        with pytest.raises(RuntimeError, match="unusable after an earlier WorkerError"):
            vec.step([FWD, FWD])
        vec.close()
    assert_all_gone(pids)


def test_a_factory_that_raises_fails_the_constructor():
    fns = env_fns()
    fns[1] = functools.partial(PointNavEnv, CFG, episodes=_episodes_with_a_bad_one(SCENE_B))
    before = set(mp.active_children())
    with deadline(60), pytest.raises(WorkerError, match=r"worker 1 \(env 1\) raised FileNotFound"):
        VectorEnv(fns, num_workers=2)  # episodes of a scene it was not given
    assert set(mp.active_children()) <= before  # both workers, the good one too, are gone


def test_parent_steps_its_own_block_with_the_same_stream_and_errors():
    """`parent_steps=True`: block 0 runs in this process and block 1 in one worker; the
    batch stream is that of two workers, and an error in either block names its env and
    scene (the parent's block as "in-process")."""
    acts = actions(MAX_STEPS + 3)
    with deadline(60), VectorEnv(env_fns(), num_workers=2) as ref:
        s_ref = rollout(ref, 5, acts)
    has_shm = os.path.isdir("/dev/shm")  # Linux: where shared memory blocks are seen
    shm_before = set(os.listdir("/dev/shm")) if has_shm else set()
    with deadline(60), VectorEnv(env_fns(), num_workers=2, parent_steps=True) as mixed:
        pids = mixed.worker_pids
        assert len(pids) == 1 and mixed.parent_steps and "parent + 1 worker" in repr(mixed)
        assert_same_stream(s_ref, rollout(mixed, 5, acts))
        dist = mixed.get_attr("distance_to_goal")
        assert len(dist) == 2 and dist == mixed.call("distance_to_goal")
    assert_all_gone(pids)
    if has_shm:  # the shared buffers the parent's block wrote into are freed too
        assert set(os.listdir("/dev/shm")) <= shm_before
    bad = functools.partial(PointNavEnv, CFG, episodes=_episodes_with_a_bad_one(SCENE_B),
                            scenes=[SCENE_B])  # fmt: skip
    good = functools.partial(PointNavEnv, CFG, scenes=[SCENE_A])
    for fns, where, env in (([bad, good], "in-process", 0), ([good, bad], "worker 1", 1)):
        with deadline(60), VectorEnv(fns, num_workers=2, parent_steps=True) as vec:
            vec.reset(seed=0)
            with pytest.raises(WorkerError) as err:
                vec.step([STOP, STOP] if env == 0 else [FWD, STOP])
            assert (err.value.env_index, err.value.scene) == (env, "room_b.glb")
            msg = str(err.value)
            assert where in msg and f"env {env}" in msg and "not on the navigable area" in msg


def test_in_process_errors_are_worker_errors_too():
    fns = [functools.partial(PointNavEnv, CFG, episodes=_episodes_with_a_bad_one(SCENE_A),
                             scenes=[SCENE_A])]  # fmt: skip
    with VectorEnv(fns, in_process=True) as vec:
        vec.reset(seed=0)
        with pytest.raises(WorkerError, match="in-process.*env 0.*room_a.glb") as err:
            vec.step([STOP])
        assert isinstance(err.value.__cause__, ValueError)


def test_a_killed_worker_is_an_error_not_a_hang():
    vec = VectorEnv(env_fns(), num_workers=2)
    pids = vec.worker_pids
    try:
        vec.reset(seed=0)
        vec.step([FWD, FWD])
        os.kill(pids[0], signal.SIGKILL)
        t0 = time.monotonic()
        with deadline(30), pytest.raises(WorkerError) as err:
            for _ in range(3):  # the first step after the kill must already fail
                vec.step([FWD, FWD])
        assert time.monotonic() - t0 < 10
        e = err.value
        assert (e.worker, e.env_index, e.scene) == (0, 0, "room_a.glb")
        assert e.exitcode == -signal.SIGKILL
        assert "SIGKILL" in str(e) and "worker 0" in str(e) and "room_a.glb" in str(e)
    finally:
        with deadline(30):
            vec.close()
    assert_all_gone(pids)
    vec.close()  # twice is fine


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="SCHED_BATCH is Linux's")
def test_workers_run_as_batch_tasks_so_they_do_not_preempt_the_parent(vec2):
    """Woken by the parent's first "step", a worker would take the parent's core before it
    sent the others theirs; as SCHED_BATCH tasks they wait for the parent's slice."""
    assert os.sched_getscheduler(os.getpid()) != os.SCHED_BATCH
    assert [os.sched_getscheduler(p) for p in vec2.worker_pids] == [os.SCHED_BATCH] * 2


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="CPU affinity is Linux's")
def test_pinned_workers_each_keep_one_cpu_and_the_same_stream(vec2):
    """`pin_workers=True`: each worker on its own CPU of those this process may use (with
    `parent_steps`, the first left to the parent, which stays unpinned); results unchanged;
    more workers than CPUs are not pinned."""
    allowed = sorted(os.sched_getaffinity(0))
    acts = actions(MAX_STEPS + 2)
    s_ref = rollout(vec2, 7, acts)
    for parent_steps in (False, True):
        with deadline(60), VectorEnv(env_fns(), num_workers=2, parent_steps=parent_steps,
                                     pin_workers=True) as vec:  # fmt: skip
            got = [os.sched_getaffinity(p) for p in vec.worker_pids]
            if len(allowed) >= 2:
                assert got == ([{allowed[1]}] if parent_steps else [{allowed[0]}, {allowed[1]}])
            else:
                assert got == [set(allowed)] * (2 - parent_steps)
            assert os.sched_getaffinity(0) == set(allowed)  # the parent is never pinned
            assert_same_stream(s_ref, rollout(vec, 7, acts))
    assert worker_cpus(len(allowed) + 1) == [None] * (len(allowed) + 1)
    assert worker_cpus(1, parent_steps=True) == [None]
    with pytest.raises(ValueError, match="pin_workers must be True or False"):
        VectorEnv(env_fns(), num_workers=2, pin_workers="yes")


def test_close_leaves_no_children_and_rejects_use(vec2):
    with VectorEnv(env_fns(), num_workers=2) as vec:
        pids = vec.worker_pids
        vec.reset(seed=1)
        vec.step_async([FWD, FWD])  # closing with a step in flight is fine too
    assert_all_gone(pids)
    with pytest.raises(RuntimeError, match="closed"):
        vec.reset()


def test_bad_input_is_a_clear_error(vec2):
    vec2.reset(seed=0)  # (run alone, the shared fixture has not been reset yet)
    with pytest.raises(ValueError, match="one action per env"):
        vec2.step([FWD])
    with pytest.raises(ValueError, match="more than the 2 envs"):
        VectorEnv(env_fns(), num_workers=3)
    with pytest.raises(ValueError, match=r"env_fns\[1\] is a int"):
        VectorEnv([env_fns()[0], 3])
    with pytest.raises(ValueError, match="empty"):
        VectorEnv([])
    with pytest.raises(ValueError, match="seed has 3 entries for 2 envs"):
        vec2.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="non-negative"):
        derive_seeds(-1, 2)


def test_factory_and_kwargs_form():
    kw = [{"scenes": [SCENE_A]}, {"scenes": [SCENE_B]}]
    with VectorEnv((functools.partial(PointNavEnv, CFG), kw), in_process=True) as vec:
        _, infos = vec.reset(seed=0)
        assert [i["scene_id"] for i in infos] == ["room_a.glb", "room_b.glb"]
        assert vec.get_attr("distance_to_goal") == [i["distance_to_goal"] for i in infos]
        assert all(math.isfinite(d) for d in vec.call("distance_to_goal"))


class Sleepy(gym.Env):
    """A tiny non-Dict env whose step takes `delay` seconds (for the reply timeout)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, delay: float) -> None:
        self.delay = delay

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), {}

    def step(self, action):
        if action:
            time.sleep(self.delay)
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), 0.0, False, False, {}


def test_plain_box_observations_and_a_reply_timeout():
    vec = VectorEnv((Sleepy, [{"delay": 0.0}, {"delay": 5.0}]), num_workers=2, timeout=0.5)
    pids = vec.worker_pids
    try:
        obs, _ = vec.reset(seed=2)
        assert obs.shape == (2, 3) and obs.dtype == np.float32
        ref, _ = Sleepy(0.0).reset(seed=derive_seeds(2, 2)[1])
        np.testing.assert_array_equal(obs[1], ref)
        obs, *_ = vec.step([0, 0])
        assert obs.shape == (2, 3)
        t0 = time.monotonic()
        with deadline(30), pytest.raises(WorkerError, match=r"worker 1 .*within 0.5 s") as err:
            vec.step([1, 1])  # env 1 now sleeps 5 s
        assert time.monotonic() - t0 < 3 and err.value.worker == 1
    finally:
        vec.close()
    assert_all_gone(pids)


class Busy(Sleepy):
    """Sleepy, but a step takes `cpu` seconds of its own CPU time: the work still to do
    after a SIGSTOP stays to do after SIGCONT (a sleep's end would have passed)."""

    def __init__(self, cpu: float) -> None:
        super().__init__(0.0)
        self.cpu = cpu

    def step(self, action):
        end = time.process_time() + self.cpu
        while time.process_time() < end:
            pass
        return super().step(action)


def test_a_run_stopped_for_longer_than_the_timeout_goes_on_when_continued():
    """Ctrl-Z on a training job (SIGSTOP to the parent and its workers) for longer than the
    reply timeout, then `fg`: the step in flight completes; the stopped time is nobody's."""
    vec = VectorEnv((Busy, [{"cpu": 0.3}, {"cpu": 0.3}]), num_workers=2, timeout=1.5)
    pids = vec.worker_pids
    try:
        vec.reset(seed=0)
        job = " ".join(str(p) for p in [os.getpid(), *pids])
        helper = subprocess.Popen(["sh", "-c", f"sleep 0.1; kill -STOP {job}; sleep 3; "
                                   f"kill -CONT {job}"])  # fmt: skip
        t0 = time.monotonic()
        with deadline(30):
            obs, *_ = vec.step([1, 1])
        assert helper.wait(10) == 0
        assert obs.shape == (2, 3) and time.monotonic() - t0 > 2.5  # it was stopped
    finally:
        vec.close()
    assert_all_gone(pids)


class Pusher(gym.Env):
    """Box actions: the observation is the action it was given, as the env received it."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        assert isinstance(action, np.ndarray) and action.shape == (2,), type(action)
        return action.astype(np.float32), float(action.sum()), False, False, {}


class Reuser(gym.Env):
    """Returns one array of its own every step, overwritten with the step count (as envs
    with preallocated buffers do): a batch must not change when the env steps again."""

    observation_space = gym.spaces.Dict(
        {"count": gym.spaces.Box(0.0, 1e6, (2, 3), np.float32),
         "id": gym.spaces.Box(0.0, 1e6, (1,), np.float32)}
    )  # fmt: skip
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.buf, self.n = np.zeros((2, 3), np.float32), 0
        self.ident = np.array([self.np_random.integers(1000)], np.float32)
        return {"count": self.buf, "id": self.ident}, {}

    def step(self, action):
        self.n += 1
        self.buf[:] = self.n
        return {"count": self.buf, "id": self.ident}, 0.0, False, False, {}


@pytest.mark.parametrize("parent_steps", [False, True])
def test_batches_are_copies_even_of_envs_that_reuse_their_arrays(parent_steps):
    """The parent's own block hands its observations over without the shared rows: still
    copies, in lock-step and barrier-free batches, and each row the right env's."""
    with deadline(60), VectorEnv([Reuser] * 4, num_workers=2, parent_steps=parent_steps) as vec:
        first, _ = vec.reset(seed=1)
        ids = [Reuser().reset(seed=s)[0]["id"][0] for s in derive_seeds(1, 4)]
        np.testing.assert_array_equal(first["id"][:, 0], ids)
        one, *_ = vec.step([0] * 4)
        two, *_ = vec.step([0] * 4)
        assert (one["count"] == 1).all() and (two["count"] == 2).all()
        assert (first["count"] == 0).all()
        got = {}
        for g in vec.env_groups(2, within_workers=True):
            vec.step_async([0] * len(g), envs=g)
        for _ in range(4):
            envs, obs, *_ = vec.step_wait_any()
            got[envs] = obs
        for envs, obs in got.items():
            assert (obs["count"] == 3).all() and obs["count"].shape == (len(envs), 2, 3)
            np.testing.assert_array_equal(obs["id"][:, 0], [ids[i] for i in envs])
        for g in vec.env_groups(2, within_workers=True):
            vec.step_async([0] * len(g), envs=g)
            vec.step_wait()
        assert all((obs["count"] == 3).all() for obs in got.values())  # not overwritten


class Misfit(Reuser):
    """Reuser whose step returns a count of the wrong shape for its observation space."""

    def step(self, action):
        obs, *rest = super().step(action)
        return {**obs, "count": np.zeros(6, np.float32)}, *rest


@pytest.mark.parametrize("parent_steps", [False, True])
def test_an_observation_off_its_space_is_a_worker_error_in_either_block(parent_steps):
    where = "in-process" if parent_steps else "worker 0"
    with deadline(60), VectorEnv([Misfit, Reuser], num_workers=2,
                                 parent_steps=parent_steps) as vec:  # fmt: skip
        vec.reset(seed=0)
        with pytest.raises(WorkerError, match="observation 'count' with shape") as err:
            vec.step([0, 0])
        assert where in str(err.value) and err.value.env_index == 0
        assert "observation_space says (2, 3)" in str(err.value)


def test_box_actions_reach_the_workers_envs_as_arrays():
    # (integer actions travel as plain ints: every PointNavEnv test above steps with them)
    with VectorEnv([Pusher] * 2, num_workers=2) as vec:
        vec.reset(seed=0)
        acts = np.array([[0.25, -0.5], [0.75, 0.125]], np.float32)
        obs, rewards, *_ = vec.step(acts)
        np.testing.assert_array_equal(obs, acts)
        np.testing.assert_allclose(rewards, acts.sum(axis=1))


def _four_env_case(
    act_seed: int, stop_env: int, run_seed: int
) -> tuple[list, int, np.ndarray, list]:
    """Four envs (0, 2 in room_a; 1, 3 in room_b), seeded random moves with one STOP at step
    2 of `stop_env`, and the lock-step stream of them in-process: what grouped runs match."""
    fns = env_fns() * 2
    n_steps = MAX_STEPS + 3
    acts = np.random.default_rng(act_seed).integers(FWD, RIGHT + 1, size=(n_steps, 4))
    acts[2, stop_env] = STOP
    with VectorEnv(fns, in_process=True) as ref:
        want = rollout(ref, run_seed, acts)
    return fns, n_steps, acts, want


def _stream_of_rows(obs0: dict, rows: dict[int, list], n_steps: int) -> list:
    """Per-env rows (obs, reward, done) collected group by group, as a lock-step stream."""
    n = len(rows)
    return [obs0] + [
        {
            **{key: np.stack([rows[i][t][0][key] for i in range(n)]) for key in obs0},
            "reward": np.array([rows[i][t][1] for i in range(n)]),
            "done": np.array([rows[i][t][2] for i in range(n)]),
        }
        for t in range(n_steps)
    ]


@pytest.mark.parametrize("parent_steps", [False, True])
def test_double_buffered_groups_give_each_env_its_own_stream(parent_steps):
    """Two groups in flight at once (`env_groups`, `step_async(envs=)`), in two workers or in
    the parent and one worker: every env sees the same observations, rewards and auto-resets
    as in a plain lock-step run; out-of-order waits, overlapping steps and commands while
    steps are pending are clear errors."""
    fns, n_steps, acts, want = _four_env_case(4, 1, 9)
    with deadline(60), VectorEnv(fns, num_workers=2, parent_steps=parent_steps) as vec:
        groups = vec.env_groups(2)
        assert groups == [[0, 2], [1, 3]]  # a share of each worker's block in each group
        obs, _ = vec.reset(seed=9)
        for g in groups:
            vec.step_async(acts[0, g], envs=g)
        with pytest.raises(RuntimeError, match="still pending"):
            vec.step_async(acts[1, groups[0]], envs=groups[0])
        with pytest.raises(RuntimeError, match="pending"):
            vec.get_attr("distance_to_goal")
        with pytest.raises(RuntimeError, match="order sent"):
            vec.step_wait(envs=groups[1])
        rows: dict[int, list] = {i: [] for i in range(4)}
        sent = [1, 1]
        while min(len(r) for r in rows.values()) < n_steps:
            for gi, g in enumerate(groups):
                o, rew, term, trunc, _ = vec.step_wait(envs=g)
                for k, i in enumerate(g):
                    rows[i].append(({key: o[key][k] for key in o}, rew[k], term[k] | trunc[k]))
                if sent[gi] < n_steps:
                    vec.step_async(acts[sent[gi], g], envs=g)
                    sent[gi] += 1
        got = _stream_of_rows(obs, rows, n_steps)
        assert want[3]["done"][1]  # the stream goes through an auto-reset
        assert_same_stream(want, got)
        pids = vec.worker_pids
        for g in groups:  # closing with both groups in flight drains them
            vec.step_async(acts[0, g], envs=g)
        with pytest.raises(RuntimeError, match="reset.*pending"):
            vec.reset()
        with pytest.raises(ValueError, match="groups must be an integer from 1 to 2"):
            vec.env_groups(3)
        with pytest.raises(ValueError, match="groups must be an integer from 1 to 2"):
            vec.env_groups(3, within_workers=True)
        assert vec.env_groups(1, within_workers=True) == [[0, 1], [2, 3]]  # the blocks
        with pytest.raises(ValueError, match="distinct env indices"):
            vec.step_async([FWD], envs=[7])
        with pytest.raises(ValueError, match="ascending order"):  # actions follow envs' order
            vec.step_async([FWD, LEFT], envs=[2, 0])
    assert_all_gone(pids)


@pytest.mark.parametrize("parent_steps", [False, True])
def test_step_wait_any_gives_each_env_its_own_stream(parent_steps):
    """Barrier-free stepping: each group (half of one worker's block) is sent again as soon
    as it comes back from `step_wait_any`, in whatever order the workers finish; every env
    still sees the observations, rewards and auto-resets of a plain lock-step run."""
    fns, n_steps, acts, want = _four_env_case(5, 3, 11)  # blocks [0, 1] and [2, 3]
    with deadline(60), VectorEnv(fns, num_workers=2, parent_steps=parent_steps) as vec:
        groups = vec.env_groups(2, within_workers=True)
        assert groups == [[0], [1], [2], [3]]  # halves of blocks [0, 1] and [2, 3]
        obs, _ = vec.reset(seed=11)
        with pytest.raises(RuntimeError, match="without a pending"):
            vec.step_wait_any()
        rows: dict[int, list] = {i: [] for i in range(4)}
        for g in groups:
            vec.step_async(acts[0, g], envs=g)
        while vec._pending:
            envs, o, rew, term, trunc, infos = vec.step_wait_any()
            assert len(infos) == len(envs) == len(rew)
            for k, i in enumerate(envs):
                rows[i].append(({key: o[key][k] for key in o}, rew[k], term[k] | trunc[k]))
                if len(rows[i]) < n_steps:
                    vec.step_async(acts[len(rows[i]), [i]], envs=[i])
        got = _stream_of_rows(obs, rows, n_steps)
        assert want[3]["done"][3]  # the stream goes through an auto-reset
        assert_same_stream(want, got)
        # a mix: step_wait after step_wait_any has taken some replies off the pipes
        vec.step_async(acts[0, [0, 2]], envs=[0, 2])  # spans both blocks
        vec.step_async(acts[1, [1, 3]], envs=[1, 3])
        envs, *_ = vec.step_wait_any()
        assert envs in ((0, 2), (1, 3))
        _, rew, *_ = vec.step_wait()
        assert rew.shape == (2,)
        assert not vec._pending


@pytest.mark.parametrize("parent_steps", [False, True])
def test_uneven_blocks_give_each_env_its_own_stream(parent_steps):
    """`block_sizes=[1, 3]`: worker 0 (or the parent) hosts env 0, worker 1 envs 1-3 (the
    number of workers follows from the sizes); lock-step and barrier-free stepping in
    groups of a count per block give the in-process stream, and an env of the large block
    that raises is named by its own index."""
    fns, n_steps, acts, want = _four_env_case(6, 2, 13)
    with deadline(60), VectorEnv(fns, parent_steps=parent_steps, block_sizes=[1, 3]) as vec:
        assert vec.num_workers == 2 and vec.worker_envs == [range(0, 1), range(1, 4)]
        assert len(vec.worker_pids) == 2 - parent_steps and "blocks of [1, 3] envs" in repr(vec)
        assert_same_stream(want, rollout(vec, 13, acts))
        groups = vec.env_groups([1, 2], within_workers=True)
        assert groups == [[0], [1, 2], [3]]  # block 0 whole, block 1 in two parts
        obs, _ = vec.reset(seed=13)
        rows: dict[int, list] = {i: [] for i in range(4)}
        for g in groups:
            vec.step_async(acts[0, g], envs=g)
        while vec._pending:
            envs, o, rew, term, trunc, _ = vec.step_wait_any()
            for k, i in enumerate(envs):
                rows[i].append(({key: o[key][k] for key in o}, rew[k], term[k] | trunc[k]))
            if len(rows[envs[0]]) < n_steps:
                vec.step_async(acts[len(rows[envs[0]]), list(envs)], envs=list(envs))
        assert want[3]["done"][2]  # env 2, in the large block, goes through an auto-reset
        assert_same_stream(want, _stream_of_rows(obs, rows, n_steps))
        with pytest.raises(ValueError, match="groups must be an integer from 1 to 1"):
            vec.env_groups(2, within_workers=True)  # the smallest block has one env
        with pytest.raises(ValueError, match=r"from 1 to the envs of its worker \(\[1, 3\]\)"):
            vec.env_groups([2, 2], within_workers=True)
        with pytest.raises(ValueError, match="3 counts for 2 workers"):
            vec.env_groups([1, 1, 1], within_workers=True)
        vec.reset(seed=0)
        with pytest.raises(WorkerError, match="worker 1.*env 3.*room_b.glb"):
            vec.step([FWD, FWD, FWD, 9])  # not an action: env 3 raises
    for bad, msg in (
        ([2, 1], "add up to 3 envs, not the 4 given"),
        ([4, 0], "integers >= 1"),
        ([2.0, 2], "integers >= 1"),
        ("22", "a list of env counts"),
    ):
        with pytest.raises(ValueError, match=msg):
            VectorEnv(fns, block_sizes=bad)
    with pytest.raises(ValueError, match="2 blocks but the VectorEnv has 3"):
        VectorEnv(fns, num_workers=3, block_sizes=[1, 3])
    with VectorEnv(fns, in_process=True, block_sizes=[1, 3]) as local:  # checked, no effect
        assert local.worker_envs == [range(0, 4)] and local.worker_pids == []


def test_step_wait_any_does_not_wait_for_a_slow_worker():
    """One worker's step takes 0.4 s, the other's none: the fast worker's groups come back
    many times before the slow one's first (lock-step would pair them one to one)."""
    fns = (Sleepy, [{"delay": 0.4}, {"delay": 0.4}, {"delay": 0.0}, {"delay": 0.0}])
    with deadline(60), VectorEnv(fns, num_workers=2) as vec:
        vec.reset(seed=0)
        groups = vec.env_groups(2, within_workers=True)
        assert groups == [[0], [1], [2], [3]]
        for g in groups:
            vec.step_async([1] * len(g), envs=g)
        order = []
        while not order or order[-1][0] != 0:
            envs, obs, *_ = vec.step_wait_any()
            assert obs.shape == (len(envs), 3)
            order.append(envs)
            if envs[0] != 0:
                vec.step_async([1], envs=list(envs))
        assert order.count((2,)) + order.count((3,)) >= 10, order
        while vec._pending:
            vec.step_wait()


def test_step_wait_any_sees_a_killed_worker_and_an_env_error():
    vec = VectorEnv(env_fns(), num_workers=2)
    pids = vec.worker_pids
    try:
        vec.reset(seed=0)
        os.kill(pids[1], signal.SIGKILL)
        with deadline(30), pytest.raises(WorkerError) as err:
            vec.step_async([FWD], envs=[0])
            vec.step_async([FWD], envs=[1])  # (may already see the broken pipe)
            for _ in range(3):  # worker 0's reply may come first; then the dead one
                vec.step_wait_any()
        assert err.value.worker == 1 and err.value.exitcode == -signal.SIGKILL
        with pytest.raises(RuntimeError, match="unusable"):
            vec.step_wait_any()
    finally:
        with deadline(30):
            vec.close()
    assert_all_gone(pids)
    with VectorEnv(env_fns(), num_workers=2) as vec, deadline(30):
        vec.reset(seed=0)
        vec.step_async([9], envs=[1])  # not an action: env 1 raises in its worker
        with pytest.raises(WorkerError, match="worker 1.*env 1.*room_b.glb"):
            vec.step_wait_any()
