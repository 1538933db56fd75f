"""Decision latency on a robot's computer: the wall time of one `RobotAgent.act` with the
shipped weights (the hybrid: classical planner, π^n and the switch; π^n alone; the
classical planner alone), frames excluded.

    python benchmarks/robot.py               # 4 val episodes (~1-2 minutes)
    python benchmarks/robot.py --episodes 2  # quicker

Prints ONE JSON object: per agent, the median, 90th and 99th percentile milliseconds per
decision and the decisions timed. The frames are those a PointNavEnv renders along the
hybrid's own path on evenly spread val episodes (sim-eval camera, Redwood+ depth noise),
rendered first and then fed to every agent, so only the agents' own work is timed: what
a robot's control loop waits for between taking an image and moving. PyTorch and BLAS run
one thread (`--threads`), as the evaluation does.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from hybridnav.eval.agents import HYBRID_SENSORS  # noqa: E402
from hybridnav.robot import RobotAgent  # noqa: E402
from hybridnav.sim.env import EnvConfig, PointNavEnv  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _frames(n_episodes: int, data_dir: str | None) -> list[list[dict]]:
    """Per episode, the observations along the shipped hybrid's path (at most 150 steps)."""
    config = EnvConfig(camera="sim-eval", depth_noise="redwood+", sensors=HYBRID_SENSORS,
                       render_threads=0)  # fmt: skip
    env = PointNavEnv.from_split("val", config, data_dir=data_dir)
    picks = np.linspace(0, len(env.episodes) - 1, n_episodes).round().astype(int)
    agent = RobotAgent.load(REPO / "weights/neural_cpu.pt", REPO / "weights/hybrid_cpu.pt")
    out = []
    for i in picks:
        ep = env.episodes[int(i)]
        obs, _ = env.reset(seed=int(i), options={"episode": ep})
        agent.reset(ep.episode_id)
        frames = []
        for _ in range(150):
            frames.append({k: np.array(v) for k, v in obs.items()})
            a = agent.act(**_inputs(obs)).action
            obs, _, term, trunc, _ = env.step(a)
            if term or trunc:
                break
        out.append(frames)
    env.close()
    return out


def _inputs(obs: dict) -> dict:
    return {"rgb": obs["rgb"], "depth": obs["depth_metres"],
            "goal": obs["pointgoal_with_gps_compass"], "odometry": obs["odometry"]}  # fmt: skip


def _time(agent: RobotAgent, episodes: list[list[dict]]) -> dict:
    """Feeds each episode's frames in order (the agent's own actions may differ from the
    recorded path's: the map and states still see a real sequence of views)."""
    ms = []
    for k, frames in enumerate(episodes):
        agent.reset(str(k))
        for obs in frames:
            t0 = time.perf_counter()
            step = agent.act(**_inputs(obs))
            ms.append(1e3 * (time.perf_counter() - t0))
            if step.action == 0:
                agent.reset(str(k))
    q = np.percentile(ms, [50, 90, 99])
    return {"ms_median": round(float(q[0]), 2), "ms_p90": round(float(q[1]), 2),
            "ms_p99": round(float(q[2]), 2), "decisions": len(ms)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1, help="PyTorch threads")
    ap.add_argument("--data-dir", default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    load = [round(x, 2) for x in os.getloadavg()]
    episodes = _frames(args.episodes, args.data_dir)
    weights = (REPO / "weights/neural_cpu.pt", REPO / "weights/hybrid_cpu.pt")
    agents = {
        "hybrid": RobotAgent.load(*weights),
        "neural": RobotAgent.load(weights[0], None),
        "classical": RobotAgent.classical(RobotAgent.load(weights[0], None).camera),
    }
    out = {"camera": "sim-eval 256x256", "torch_threads": args.threads,
           "episodes": len(episodes), "load_average_at_start": load}  # fmt: skip
    for name, agent in agents.items():
        _time(agent, episodes[:1])  # warm-up: first calls allocate
        out[name] = _time(agent, episodes)
    out["load_average_at_end"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
