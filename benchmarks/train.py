"""End-to-end PPO training speed of the CPU preset, and the paper preset's inference time.

    python benchmarks/train.py              # 5 + 6 updates of configs/neural_cpu.yaml (~1 min)
    python benchmarks/train.py --updates 3  # quicker
    python benchmarks/train.py --init none  # from an untrained policy (500-step episodes)
    python benchmarks/train.py --resize-ab --set env.camera=sim-eval ...  # both image paths

Prints ONE JSON object:
* "cpu_preset": env steps per second of `NeuralTrainer` with configs/neural_cpu.yaml on the
  train split (16 envs in 2 worker processes, PPO phase, no imitation labels), the median
  over updates after the first five (which load scenes), and the split of an update's time
  between collecting the rollout (the policy's forward passes, the wait for the envs) and
  the PPO update. Target (issue 5): >= 500 on 2 cores. The policy starts from the preset's
  trained weights (`--init`, default weights/candidates/neural_cpu_fast.pt), so that its
  episodes are as long as in a run: an untrained policy never STOPs where STOP is masked
  (500-step episodes, few resets) and STOPs every few steps where it is not (resets, a new
  goal's geodesic field or a scene upload, then take most of the time).
  `--set KEY=VALUE` changes the preset (e.g. the shipped π^n's recipe: its manifest's
  policy and camera keys on configs/neural_cpu_v1.yaml, with `--init none` or its weights);
  `--resize-ab` runs it twice, with the images averaged by the trainer
  (`resize_in_envs=false`) and by the env workers (the default), one after the other.
* "paper_preset": milliseconds of one ActorCritic step (batch 1: prepare 256x256 RGB-D,
  ResNet18 width 32, 2-layer GRU-512, heads) on the CPU, median of 50, with 1 and with all
  threads, and its parameter count.
The machine is shared: read the medians, and compare figures from the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
import time

import numpy as np
import torch

from hybridnav.planners.neural.policy import ActorCritic, count_parameters
from hybridnav.rl.config import load_train_config
from hybridnav.rl.trainer import NeuralTrainer

WARMUP = 5  # updates while every env loads its share of the 72 train scenes


PRESET = "configs/neural_cpu.yaml"
TRAINED = "weights/candidates/neural_cpu_fast.pt"  # the preset's recipe, trained


def cpu_preset(updates: int, overrides: tuple[str, ...] = (), config: str = PRESET) -> dict:
    out = tempfile.mkdtemp(prefix="hybridnav-bench-train-")
    rates, collect, update, lengths, policy, envs = [], [], [], [], [], []

    def note(rec: dict) -> None:
        rates.append(rec["steps_per_s"])
        collect.append(rec["collect_s"])
        policy.append(rec["collect_policy_s"])
        envs.append(rec["collect_envs_s"])
        update.append(rec["update_s"])
        lengths.append(rec["episode_length"])  # None: no episode ended in the window

    fixed = ["imitation.steps=0", "checkpoint_every=1000", "snapshot_every=null"]
    cfg = load_train_config(config, [*fixed, *overrides], out_dir=out)
    steps = cfg.ppo.rollout_steps * cfg.num_envs
    cfg = load_train_config(config, [*fixed, *overrides], out_dir=out,
                            total_steps=steps * (updates + WARMUP))  # fmt: skip
    try:
        NeuralTrainer(cfg, progress=False, on_update=note).train()
    finally:
        shutil.rmtree(out, ignore_errors=True)
    steady = slice(WARMUP, None)
    ended = [x for x in lengths[steady] if x is not None]
    return {
        "config": config,
        "overrides": list(overrides),
        "resize_in_envs": cfg.resize_in_envs,
        "num_envs": cfg.num_envs,
        "workers": cfg.workers,
        "steps_per_update": steps,
        "steps_per_s_median": round(statistics.median(rates[steady]), 1),
        "steps_per_s_all": [round(r, 1) for r in rates],
        "collect_s_median": round(statistics.median(collect[steady]), 3),
        # of which: the policy's forward passes in the trainer, and waiting for the envs
        "collect_policy_s_median": round(statistics.median(policy[steady]), 3),
        "collect_envs_s_median": round(statistics.median(envs[steady]), 3),
        "update_s_median": round(statistics.median(update[steady]), 3),
        # an untrained policy STOPs a quarter of the time, so its episodes are a few steps
        # long and env resets (a new goal's geodesic field, a scene upload) dominate the
        # collection; a warm-started run's episodes are 100-200 steps long
        "episode_length_median": round(statistics.median(ended), 1) if ended else None,
        "target_steps_per_s": 500,
    }


def paper_preset() -> dict:
    cfg = load_train_config("configs/neural_paper.yaml")
    model = ActorCritic(cfg.policy, (256, 256)).eval()
    rng = np.random.default_rng(0)
    obs = {
        "rgb": rng.integers(0, 255, (1, 256, 256, 3), dtype=np.uint8),
        "depth": rng.random((1, 256, 256, 1), dtype=np.float32),
        "pointgoal_with_gps_compass": np.array([[3.0, 0.5]], np.float32),
    }
    res = {"parameters": count_parameters(model)}
    for threads in sorted({1, os.cpu_count() or 1}):
        torch.set_num_threads(threads)
        hidden = model.initial_hidden(1)
        times = []
        with torch.no_grad():
            for i in range(55):
                t0 = time.perf_counter()
                image, goal = model.prepare(obs)
                _, _, hidden = model(image, goal, torch.ones(1, 1, dtype=torch.long),
                                     torch.ones(1, 1), hidden)  # fmt: skip
                if i >= 5:
                    times.append(time.perf_counter() - t0)
        res[f"step_ms_median_{threads}_threads"] = round(1e3 * statistics.median(times), 2)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=6, help="measured updates (after 5 warm-up)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of the config (repeatable)")
    ap.add_argument("--config", default=PRESET, help=f"the training config (default {PRESET})")
    ap.add_argument("--init", default=TRAINED,
                    help=f"weights the policy starts from (default {TRAINED}); none: untrained")
    ap.add_argument("--resize-ab", action="store_true",
                    help="measure with resize_in_envs false, then true")
    args = ap.parse_args()
    init = () if args.init.lower() == "none" else (f"init_weights={args.init}",)
    sets = (*init, *args.set)
    if args.resize_ab:
        off = cpu_preset(args.updates, (*sets, "resize_in_envs=false"), args.config)
        on = cpu_preset(args.updates, (*sets, "resize_in_envs=true"), args.config)
        res = {"cpu_preset_resize_in_trainer": off, "cpu_preset": on,
               "resize_in_envs_speedup": round(on["steps_per_s_median"]
                                               / off["steps_per_s_median"], 3)}  # fmt: skip
    else:
        res = {"cpu_preset": cpu_preset(args.updates, sets, args.config)}
    res.update({"paper_preset": paper_preset(), "cpus": os.cpu_count(),
                "load_average_1min": round(os.getloadavg()[0], 2)})  # fmt: skip
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
