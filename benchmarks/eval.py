"""Where an evaluation step's time goes, agent by agent: the env (render + noise + step +
sensors), the classical planner, π^n, the switch, and the episode resets, on val episodes
as `hybridnav evaluate` runs them (the same runner, one worker, one PyTorch thread).

    python benchmarks/eval.py                         # hybrid, 4 spread val episodes, Redwood+
    python benchmarks/eval.py --agents classical neural random-switch hybrid --episodes 6
    python benchmarks/eval.py --actuation locobot     # Table II's second setting

Prints ONE JSON object: per agent the steps run, the wall time per step (median over
episodes of an episode's time / its steps) and each part's mean ms per step, plus the
part of the step's time that no timed part covers ("other": the runner, recording), and a
reset's seconds (spread episodes change scene at every reset, which a full evaluation,
going through each scene's episodes in turn, mostly does not). A
full-val evaluation costs about episodes × steps × ms per step / workers, so this says
which part to make faster (or to batch across episodes: π^n and the switch run at batch
1 here). The machine is shared: compare parts within one run, not across days.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from typing import Any  # noqa: E402

import torch  # noqa: E402

from hybridnav.eval import runner  # noqa: E402
from hybridnav.sim.env import EnvConfig  # noqa: E402


def _timed(obj: Any, method: str, part: str, totals: dict[str, float]) -> None:
    """Wrap `obj.method` so that its wall time adds to `totals[part]`."""
    inner = getattr(obj, method)

    @functools.wraps(inner)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            totals[part] += time.perf_counter() - t

    setattr(obj, method, wrapper)


def _instrument(run: runner._Runner, totals: dict[str, float]) -> None:
    _timed(run.env, "step", "env_step", totals)
    _timed(run.env, "reset", "env_reset", totals)
    planner = run.planner
    parts = {"classical": "classical", "neural": "neural", "switch": "switch"}
    if all(hasattr(planner, k) for k in parts):  # a switch agent: its three parts
        for attr, part in parts.items():
            obj = getattr(planner, attr)
            _timed(obj, "decide" if attr == "switch" else "act", part, totals)
            if hasattr(obj, "observe"):
                _timed(obj, "observe", part, totals)
    else:  # a single planner
        name = type(planner).__name__.lower()
        part = "neural" if "neural" in name else "classical" if "classical" in name else "planner"
        _timed(planner, "act", part, totals)
        _timed(planner, "observe", part, totals)


def bench_agent(agent: str, config: EnvConfig, episodes: int, seed: int) -> dict[str, Any]:
    eps, root, _ = runner._source("val", None, None, None, False)
    positions = runner.select_episodes(len(eps), episodes, spread=True)
    entry = runner._agent(agent)  # the sensors the agent reads, as `evaluate` sets them
    if entry.sensors is not None:
        config = dataclasses.replace(config, sensors=entry.sensors)
    run = runner._Runner(agent, config, eps, root, seed, {})
    totals: dict[str, float] = defaultdict(float)
    _instrument(run, totals)
    run.run(positions[0])  # warm-up: scene upload, first network pass
    totals.clear()
    steps, per_step, wall = 0, [], 0.0
    for i in positions:
        t = time.perf_counter()
        rec = run.run(i)
        dt = time.perf_counter() - t
        wall += dt
        steps += int(rec["steps"])
        per_step.append(1000 * dt / max(int(rec["steps"]), 1))
    run.close()
    parts = {k: round(1000 * v / steps, 3) for k, v in sorted(totals.items())}
    parts["other"] = round(1000 * wall / steps - sum(parts.values()), 3)
    return {
        "episodes": len(positions),
        "steps": steps,
        "env_reset_s_per_episode": round(totals["env_reset"] / len(positions), 3),
        "ms_per_step_median": round(statistics.median(per_step), 3),
        "ms_per_step_mean": round(1000 * wall / steps, 3),
        "parts_ms_per_step": parts,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", nargs="+", default=["hybrid"])
    ap.add_argument("--episodes", type=int, default=4, help="val episodes, spread over it")
    ap.add_argument("--noise", default="redwood+")
    ap.add_argument("--actuation", default="none")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    config = EnvConfig(camera="sim-eval", depth_noise=args.noise, actuation_noise=args.actuation)
    out = {"noise": args.noise, "actuation": args.actuation, "camera": "sim-eval",
           "torch_threads": 1, "agents": {}}  # fmt: skip
    for agent in args.agents:
        out["agents"][agent] = bench_agent(agent, config, args.episodes, args.seed)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
