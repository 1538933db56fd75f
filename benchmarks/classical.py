"""Per-step time of the classical planner (map update + planning) on val episodes.

    python benchmarks/classical.py               # 8 val episodes per camera (~30 s)
    python benchmarks/classical.py --episodes 3  # quicker
    python benchmarks/classical.py --compare     # also: same actions as a fresh march? (~2 min)

Prints ONE JSON object: for the "locobot" (160x120) and "sim-eval" (256x256) cameras, the
median and 99th percentile of the wall time of `ClassicalPlanner.act` (Egomap update from
depth and odometry, field reuse or FMM, action choice), over every step of evenly spread
val episodes, rendering excluded; plus how often the FMM field was recomputed and the
episodes' Success / SPL. Targets (issue 4): median <= 3 ms, p99 <= 30 ms on one core.
Thread pools are pinned to one thread before numpy loads. The wall time counts whatever
else the machine runs meanwhile; "cpu_*" is the same from the thread's CPU clock, which
a busy shared machine disturbs less. With --compare, every episode is run again with
reuse="exact" and with reuse="none" (a fresh march every step, slow) and the share of
episodes whose actions are identical is reported per mode.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from hybridnav.planners.classical import CLASSICAL_SENSORS, ClassicalPlanner  # noqa: E402
from hybridnav.sim.env import EnvConfig, PointNavEnv  # noqa: E402


def _episode(env, planner, index, times=None, cpu=None) -> tuple[list[int], dict]:
    # Seeded per episode: dark surfaces drop out of the depth at random even without noise.
    obs, info = env.reset(seed=int(index), options={"episode": env.episodes[int(index)]})
    planner.reset(env.episode)
    actions, done = [], False
    while not done:
        t0, c0 = time.perf_counter(), time.thread_time()
        action = planner.act(obs)
        if times is not None:
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        actions.append(action)
        obs, _r, term, trunc, info = env.step(action)
        planner.observe(action)
        done = term or trunc
    return actions, info


def run(camera: str, n_episodes: int, data_dir: str | None, compare: bool) -> dict:
    config = EnvConfig(camera=camera, sensors=CLASSICAL_SENSORS, render_threads=1)
    env = PointNavEnv.from_split("val", config, data_dir=data_dir)
    episodes = env.episodes
    picks = np.linspace(0, len(episodes) - 1, n_episodes).round().astype(int)
    planner = ClassicalPlanner.for_env(env)
    times: list[float] = []
    cpu: list[float] = []
    success, spl, steps, runs = [], [], 0, []
    for i in picks:
        actions, info = _episode(env, planner, i, times, cpu)
        runs.append(actions)
        success.append(info["success"])
        spl.append(info["spl"])
        steps += info["steps"]
    ms, cpu_ms = np.array(times) * 1e3, np.array(cpu) * 1e3
    stats = {k: planner.stats[k] for k in ("fmm", "reused", "path_reused")}
    out = {
        "resolution": f"{env.camera.width}x{env.camera.height}",
        "episodes": int(len(picks)),
        "steps": int(steps),
        "median_ms": round(float(np.median(ms)), 3),
        "p99_ms": round(float(np.percentile(ms, 99)), 3),
        "max_ms": round(float(ms.max()), 3),
        "cpu_median_ms": round(float(np.median(cpu_ms)), 3),
        "cpu_p99_ms": round(float(np.percentile(cpu_ms, 99)), 3),
        "fmm_recomputed_share": round(stats["fmm"] / max(sum(stats.values()), 1), 3),
        "fallbacks": int(planner.stats["fallback"]),
        "success": round(float(np.mean(success)), 3),
        "spl": round(float(np.mean(spl)), 3),
    }
    if compare:
        fresh = ClassicalPlanner.for_env(env, reuse="none")
        exact = ClassicalPlanner.for_env(env, reuse="exact")
        same = {"path": 0, "exact": 0}
        for i, default in zip(picks, runs, strict=True):
            reference, _ = _episode(env, fresh, i)
            same["path"] += default == reference
            same["exact"] += _episode(env, exact, i)[0] == reference
        out["same_actions_as_fresh_march"] = {k: round(v / len(picks), 3) for k, v in same.items()}
    env.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=8, help="val episodes per camera")
    ap.add_argument("--data-dir", default=None, help="where the val split is cached")
    ap.add_argument(
        "--compare", action="store_true",
        help="also run reuse='exact' and a fresh march every step; report identical actions",
    )  # fmt: skip
    args = ap.parse_args()
    out = {"target": {"median_ms": 3.0, "p99_ms": 30.0}}
    for camera in ("locobot", "sim-eval"):
        out[camera] = run(camera, args.episodes, args.data_dir, args.compare)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
