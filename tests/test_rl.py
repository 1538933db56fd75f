"""The trainer: GAE, rollout minibatches, a PPO run that learns, resume, DD-PPO, configs."""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from hybridnav.planners.base import run_episode
from hybridnav.planners.neural import NeuralPlanner, load_weights
from hybridnav.rl.config import ConfigError, load_train_config
from hybridnav.rl.rollouts import RolloutStorage, compute_gae
from hybridnav.rl.trainer import NeuralTrainer
from hybridnav.sim.env import EnvConfig, PointNavEnv
from hybridnav.sim.episodes import read_dataset
from rl_scenes import TINY_POLICY, write_trivial_task


@pytest.fixture(scope="module")
def trivial(tmp_path_factory):
    return write_trivial_task(tmp_path_factory.mktemp("trivial"))


def _config(trivial, out, total_steps, *extra, **fields):
    dataset, scenes = trivial
    fields = {"seed": 0, "total_steps": total_steps, "num_envs": 4, "workers": 0,
              "split": None, "dataset": str(dataset), "scenes": str(scenes),
              "out_dir": str(out), "checkpoint_every": 5, "torch_threads": 1,
              **fields}  # fmt: skip
    return load_train_config(None, [*TINY_POLICY, *extra], **fields)


def test_gae_matches_a_hand_computed_case():
    # 3 steps of one env, the episode ends at step 1; gamma 0.5, lambda 0.5.
    r = torch.tensor([[1.0], [2.0], [3.0]])
    v = torch.tensor([[0.5], [1.0], [2.0]])
    done = torch.tensor([[0.0], [1.0], [0.0]])
    last = torch.tensor([4.0])
    adv, ret = compute_gae(r, v, done, last, gamma=0.5, lam=0.5)
    d2 = 3 + 0.5 * 4 - 2  # 3.0
    d1 = 2 - 1.0  # done: no bootstrap -> 1.0
    d0 = 1 + 0.5 * 1.0 - 0.5  # 1.0
    a2, a1 = d2, d1  # the done at step 1 cuts the trace from step 2
    a0 = d0 + 0.25 * a1
    assert torch.allclose(adv[:, 0], torch.tensor([a0, a1, a2]))
    assert torch.allclose(ret, adv + v)


def test_minibatches_are_whole_env_sequences():
    s = RolloutStorage(5, 4, (1, 2, 2), (2, 3))
    for t in range(5):
        s.insert(torch.full((4, 1, 2, 2), float(t)), torch.zeros(4, 3), torch.zeros(4).long(),
                 torch.ones(4), torch.arange(4), torch.zeros(4), torch.zeros(4), torch.zeros(4),
                 torch.zeros(4))  # fmt: skip
    s.hidden0 = torch.arange(4.0).view(1, 4, 1).expand(2, 4, 3).clone()
    s.compute_returns(torch.zeros(4), 0.99, 0.95)
    seen = []
    for mb in s.minibatches(2, torch.Generator().manual_seed(0)):
        assert mb.actions.shape == (5, 2)
        envs = mb.actions[0].tolist()
        assert (mb.actions == mb.actions[0]).all()  # every step of the same envs
        assert mb.hidden0[0, :, 0].tolist() == envs  # their own initial states
        assert mb.image.shape == (10, 1, 2, 2)
        assert mb.image.view(5, 2, 4)[:, 0, 0].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]
        seen += envs
    assert sorted(seen) == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="num_minibatches"):
        next(s.minibatches(5))


def _success_rate(weights: Path, trivial) -> float:
    dataset, scenes = trivial
    env = PointNavEnv(EnvConfig(sensors=("depth", "pointgoal_with_gps_compass")),
                      episodes=read_dataset(dataset), scenes_root=scenes)  # fmt: skip
    planner = NeuralPlanner.from_weights(weights, deterministic=True)
    wins = [run_episode(env, planner, episode=ep, seed=0)["success"] for ep in env.episodes]
    env.close()
    return float(np.mean(wins))


def test_tiny_ppo_run_learns_the_trivial_task(trivial, tmp_path):
    cfg = _config(trivial, tmp_path / "run", 2560, "ppo.rollout_steps=32", "ppo.lr=0.001",
                  checkpoint_every=100)  # fmt: skip
    NeuralTrainer(cfg, progress=False).train()
    metrics = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").open()]
    assert len(metrics) == 20 and metrics[-1]["env_steps"] == 2560
    assert metrics[-1]["entropy"] < metrics[0]["entropy"] - 0.3
    for m in metrics:  # the collection's split: the policy's passes and the envs' steps
        assert 0 < m["collect_policy_s"] and 0 < m["collect_envs_s"]
        assert m["collect_policy_s"] + m["collect_envs_s"] <= m["collect_s"]
    torch.manual_seed(0)
    untrained = NeuralTrainer(_config(trivial, tmp_path / "u", 128), progress=False)
    from hybridnav.planners.neural.weights import save_weights

    cam = untrained.camera
    save_weights(untrained.model, tmp_path / "u.pt", camera=cam, env={"max_depth": 10.0})
    before = _success_rate(tmp_path / "u.pt", trivial)
    after = _success_rate(tmp_path / "run" / "weights.pt", trivial)
    assert before <= 0.2 and after >= 0.6, (before, after)


def test_resumed_run_ends_with_the_same_weights(trivial, tmp_path):
    extra = ("ppo.rollout_steps=16", "imitation.steps=128")  # imitation, then PPO
    full = NeuralTrainer(_config(trivial, tmp_path / "a", 512, *extra, checkpoint_every=2,
                                 snapshot_every=4), progress=False)  # fmt: skip
    full.train()
    part = _config(trivial, tmp_path / "b", 192, *extra, checkpoint_every=2)
    NeuralTrainer(part, progress=False).train()  # "killed" after update 3 (checkpoint at 2)
    ckpt = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    assert ckpt["update"] == 3
    # a kill between checkpoints: roll the checkpoint back to update 2 by re-running to it
    NeuralTrainer(_config(trivial, tmp_path / "c", 128, *extra, checkpoint_every=2,
                          snapshot_every=4), progress=False).train()  # fmt: skip
    with open(tmp_path / "c" / "metrics.jsonl", "a") as f:
        f.write('{"update": 3, "partial": tr')  # a line cut by the kill
    resumed = NeuralTrainer(_config(trivial, tmp_path / "c", 512, *extra, checkpoint_every=2,
                                    snapshot_every=4), resume=True, progress=False)  # fmt: skip
    assert resumed.update == 2
    at_resume = {k: v.clone() for k, v in resumed.model.state_dict().items()}
    resumed.train()
    a, b = full.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    lines = [json.loads(x) for x in (tmp_path / "c" / "metrics.jsonl").read_text().splitlines()]
    assert [x["update"] for x in lines] == list(range(1, 9))
    # The logged curves too: the running window travels in the checkpoint.
    unbroken = [json.loads(x) for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    for key in ("episodes", "success", "spl", "episode_return", "episode_length"):
        assert [x[key] for x in lines] == [x[key] for x in unbroken], key
    assert [x["phase"] for x in lines][:2] == ["imitation", "imitation"]
    assert lines[-1]["phase"] == "ppo"
    # The resumed run trained on from update 2 (so the equality above is not vacuous).
    assert not all(torch.equal(at_resume[k], b[k]) for k in b)
    # snapshot_every: the policy every 4 updates, the same files whether or not killed
    snaps = sorted(p.name for p in (tmp_path / "a").glob("weights.update*.pt"))
    assert snaps == ["weights.update000004.pt", "weights.update000008.pt"]
    assert sorted(p.name for p in (tmp_path / "c").glob("weights.update*.pt")) == snaps
    for name in snaps:
        sa = torch.load(tmp_path / "a" / name, weights_only=False)["state_dict"]
        sc = torch.load(tmp_path / "c" / name, weights_only=False)["state_dict"]
        assert all(torch.equal(sa[k], sc[k]) for k in sa)
    last = torch.load(tmp_path / "a" / "weights.pt", weights_only=False)["state_dict"]
    first = torch.load(tmp_path / "a" / snaps[0], weights_only=False)["state_dict"]
    assert all(torch.equal(sa[k], last[k]) for k in sa)  # update 8 is the end
    assert not all(torch.equal(first[k], last[k]) for k in last)
    with pytest.raises(ValueError, match="snapshot_every"):
        _config(trivial, tmp_path / "d", 128, checkpoint_every=2, snapshot_every=3)


def test_parent_stepping_its_block_trains_the_same_weights(trivial, tmp_path):
    """`parent_steps`: the trainer's process steps 2 of the 4 envs, one worker the other 2;
    the weights are those of a run stepping all four in-process."""
    extra = ("ppo.rollout_steps=16",)
    local = NeuralTrainer(_config(trivial, tmp_path / "l", 128, *extra), progress=False)
    local.train()
    mixed = NeuralTrainer(_config(trivial, tmp_path / "m", 128, *extra, workers=2,
                                  parent_steps=True), progress=False)  # fmt: skip
    mixed.train()
    a, b = local.model.state_dict(), mixed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_images_averaged_in_the_env_workers_train_the_same_weights(trivial, tmp_path):
    """`resize_in_envs` (the default): the worker processes average RGB-D to the network's
    size (`PolicyImages`) and the weights are those of the trainer doing it itself."""
    extra = ("ppo.rollout_steps=16", "policy.rgb=true",
             "env.sensors=[rgb, depth, pointgoal_with_gps_compass]")  # fmt: skip
    parent = NeuralTrainer(_config(trivial, tmp_path / "p", 128, *extra, resize_in_envs=False),
                           progress=False)  # fmt: skip
    assert parent._policy_images() is None
    parent.train()
    workers = NeuralTrainer(_config(trivial, tmp_path / "w", 128, *extra, workers=2),
                            progress=False)  # fmt: skip
    assert workers._policy_images() == {"size": [16, 16], "parts": ["rgb", "depth"]}
    workers.train()
    a, b = parent.model.state_dict(), workers.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_refuses_a_changed_config_and_fresh_run_refuses_an_existing_dir(trivial, tmp_path):
    NeuralTrainer(_config(trivial, tmp_path / "r", 64, "ppo.rollout_steps=16"),
                  progress=False).train()  # fmt: skip
    with pytest.raises(FileExistsError, match="--resume"):
        NeuralTrainer(_config(trivial, tmp_path / "r", 64, "ppo.rollout_steps=16"))
    with pytest.raises(ValueError, match=r"\['ppo.clip'\]"):
        NeuralTrainer(_config(trivial, tmp_path / "r", 64, "ppo.rollout_steps=16", "ppo.clip=0.1"),
                      resume=True)  # fmt: skip
    # the learning-rate schedule may change on resume (annealing a long run from there on)
    annealed = _config(trivial, tmp_path / "r", 128, "ppo.rollout_steps=16", "ppo.lr=0.1",
                       "ppo.linear_lr_decay=true")  # fmt: skip
    NeuralTrainer(annealed, resume=True, progress=False).train()
    lines = [json.loads(x) for x in (tmp_path / "r" / "metrics.jsonl").read_text().splitlines()]
    n, first = len(lines), len(lines) // 2  # the resumed half
    assert [x["lr"] for x in lines[:first]] == [pytest.approx(2.5e-4)] * first
    assert [x["lr"] for x in lines[first:]] == [
        pytest.approx(0.1 * (1 - u / n)) for u in range(first, n)
    ]


def test_fine_tune_starts_from_the_weights_and_keeps_their_lineage(trivial, tmp_path):
    """`init_weights`: the run starts from the file's parameters (not a random init), and its
    weights' metadata counts the file's steps and commands before its own, once each, also
    after a resume."""
    from hybridnav.planners.neural.weights import file_sha256

    extra = ("ppo.rollout_steps=16",)
    NeuralTrainer(_config(trivial, tmp_path / "a", 128, *extra, "imitation.steps=64"),
                  progress=False, command="train A").train()  # fmt: skip
    start = tmp_path / "a" / "weights.pt"
    base, base_info = load_weights(start)
    fresh = NeuralTrainer(_config(trivial, tmp_path / "f", 64, *extra), progress=False)
    tuned = NeuralTrainer(_config(trivial, tmp_path / "b", 64, *extra, "ppo.lr=1e-3",
                                  init_weights=str(start), checkpoint_every=2),
                          progress=False, command="train B")  # fmt: skip
    a, b, f = base.state_dict(), tuned.model.state_dict(), fresh.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], f[k]) for k in a)
    tuned.train()
    NeuralTrainer(_config(trivial, tmp_path / "b", 128, *extra, "ppo.lr=1e-3",
                          init_weights=str(start), checkpoint_every=2),
                  resume=True, progress=False, command="train B --resume").train()  # fmt: skip
    model, info = load_weights(tmp_path / "b" / "weights.pt")
    assert not all(torch.equal(a[k], model.state_dict()[k]) for k in a)  # it trained on
    meta, before = info["meta"], base_info["meta"]
    assert before["commands"] == ["train A"] and before["env_steps"] == 128
    assert meta["commands"] == ["train A", "train B", "train B --resume"]
    assert meta["env_steps"] == 128 + 128 and meta["updates"] == before["updates"] + 2 == 4
    assert meta["imitation_steps"] == 64 and meta["imitation"] == before["imitation"]
    assert meta["init_weights"]["sha256"] == file_sha256(start)
    assert meta["init_weights"]["env_steps"] == 128
    # another network than the file's is refused, naming the key
    with pytest.raises(ValueError, match=r"policy\.hidden_size: file 32, config 16"):
        NeuralTrainer(_config(trivial, tmp_path / "c", 64, *extra, "policy.hidden_size=16",
                              init_weights=str(start)))  # fmt: skip


def test_ddppo_two_processes_stay_in_sync(trivial, tmp_path):
    dataset, scenes = trivial
    cfg = _config(trivial, tmp_path / "dd", 256, "ppo.rollout_steps=16").to_dict()
    cfg["num_envs"] = 2
    cfg["ppo"]["num_minibatches"] = 1
    (tmp_path / "dd.yaml").write_text(yaml.safe_dump(cfg))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
         "-m", "hybridnav", "train", "neural", "--config", str(tmp_path / "dd.yaml"), "--quiet"],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-6000:]
    assert "2 process(es)" in proc.stdout
    metrics = [json.loads(line) for line in (tmp_path / "dd" / "metrics.jsonl").open()]
    assert [m["env_steps"] for m in metrics] == [64, 128, 192, 256]  # 16 steps x 2 envs x 2
    _, info = load_weights(tmp_path / "dd" / "weights.pt")
    assert info["meta"]["world_size"] == 2 and info["meta"]["in_sync"] is True


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_train_config(tmp_path / "nope.yaml")
    (tmp_path / "bad.yaml").write_text("ppo:\n  lrr: 1\n")
    with pytest.raises(ConfigError, match="lrr"):
        load_train_config(tmp_path / "bad.yaml")
    with pytest.raises(ConfigError, match="num_minibatches"):
        load_train_config(None, ["ppo.num_minibatches=9"], num_envs=4)
    with pytest.raises(ConfigError, match="key=value"):
        load_train_config(None, ["ppo.lr"])
    with pytest.raises(ConfigError, match="depth_noise"):
        load_train_config(None, ["env.depth_noise=redwod"])
    with pytest.raises(ConfigError, match="parent_steps must be true or false"):
        load_train_config(None, ["parent_steps=yes please"])
    cfg = load_train_config("configs/neural_cpu.yaml", ["ppo.lr=1e-4"], seed=7)
    assert cfg.ppo.lr == 1e-4 and cfg.seed == 7 and cfg.policy.base_width == 4
    assert cfg.env.cull_back_faces and cfg.policy.memory_ring == 16


def test_the_speed_preset_is_the_first_recipe_with_its_overrides():
    """configs/neural_cpu.yaml is configs/neural_cpu_v1.yaml (the file the shipped π^n's and
    the candidates' commands ran with) plus the speed-sized candidate's --set overrides and
    back-face culling: the preset's header quotes that candidate's results."""
    assert "configs/neural_cpu_v1.yaml" in json.loads(
        Path("weights/candidates/neural_cpu_fast.json").read_text())["trained_by"][2]
    m = json.loads(Path("weights/candidates/neural_cpu_fast.json").read_text())
    first = shlex.split(m["trained_by"][2])  # the run the fine-tunes started from
    sets = [first[i + 1] for i, a in enumerate(first) if a == "--set"]
    sets = [s for s in sets if not s.startswith("total_steps=")] + ["total_steps=2000000"]
    v1 = load_train_config("configs/neural_cpu_v1.yaml", [*sets, "env.cull_back_faces=true"])
    now = load_train_config("configs/neural_cpu.yaml")
    assert v1.to_dict() == now.to_dict()


def test_the_classical_planner_can_be_the_imitation_teacher(trivial, tmp_path):
    """DAgger from the classical planner (which sees what the learner sees): with beta = 1
    the classical planner drives, so the rollouts succeed, and the labels are learned."""
    cfg = _config(trivial, tmp_path / "ct", 512, "ppo.rollout_steps=32", "imitation.steps=256",
                  "imitation.teacher=classical", "imitation.beta_end=1.0", "imitation.lr=0.003",
                  "imitation.epochs=4",
                  "env.sensors=[depth, pointgoal_with_gps_compass, depth_metres, odometry]",
                  checkpoint_every=100)  # fmt: skip
    NeuralTrainer(cfg, progress=False).train()
    metrics = [json.loads(line) for line in (tmp_path / "ct" / "metrics.jsonl").open()]
    assert [m["phase"] for m in metrics] == ["imitation"] * 2 + ["ppo"] * 2
    assert metrics[1]["success"] > 0.9 and metrics[1]["bc_loss"] < metrics[0]["bc_loss"]
    with pytest.raises(ConfigError, match="teacher"):
        _config(trivial, tmp_path / "x", 64, "imitation.teacher=human")
    with pytest.raises(ValueError, match="depth_metres"):
        NeuralTrainer(_config(trivial, tmp_path / "y", 64, "imitation.steps=64",
                              "imitation.teacher=classical"), progress=False)  # fmt: skip


def test_hidden_previous_action_while_imitating(trivial, tmp_path):
    """imitation.hide_prev_action: the warm start never shows a_{t-1} (no copycat shortcut):
    its checkpoints act the same whatever a_{t-1} was; PPO then learns to tell actions apart."""
    out = tmp_path / "hide"
    cfg = _config(trivial, out, 512, "ppo.rollout_steps=32", "imitation.steps=256",
                  "imitation.hide_prev_action=true", "imitation.lr=0.003", checkpoint_every=2)
    trainer = NeuralTrainer(cfg, progress=False)
    seen: list[torch.Tensor] = []
    trainer.on_update = lambda rec: seen.append(trainer.model.action_embedding.weight.clone())
    trainer.train()
    metrics = [json.loads(line) for line in (out / "metrics.jsonl").open()]
    assert [m["phase"] for m in metrics] == ["imitation"] * 2 + ["ppo"] * 2
    for emb in seen[:2]:  # after each imitation update: one embedding for every token
        assert torch.equal(emb, emb[:1].expand_as(emb))
    assert not torch.equal(seen[0][0], seen[1][0])  # ... which did learn
    final = seen[-1]
    assert not torch.equal(final, final[:1].expand_as(final))  # PPO made them differ
    model, _ = load_weights(out / "weights.pt")  # shipped in fp16
    assert torch.allclose(model.action_embedding.weight, final, atol=2e-3)
    with pytest.raises(ConfigError, match="hide_prev_action"):
        _config(trivial, tmp_path / "x", 64, "imitation.hide_prev_action=maybe")


def test_dagger_replay_keeps_the_latest_sequences_and_replays_them():
    """The aggregated dataset: whole env sequences with their start state, oldest out first,
    images within uint8 rounding of what the policy saw."""
    from hybridnav.rl.replay import SequenceReplay

    t, n = 4, 3
    replay = SequenceReplay(2 * n * t, t, (2, 3, 5), (2, 7))  # room for two rollouts
    gen = torch.Generator().manual_seed(0)
    stores = []
    for r in range(3):
        s = RolloutStorage(t, n, (2, 3, 5), (2, 7))
        s.image.uniform_(0, 1, generator=gen)
        s.goal.fill_(float(r))
        s.hidden0.normal_(generator=gen)
        s.teacher.random_(0, 4, generator=gen)
        s.step = t
        replay.add(s)
        stores.append(s)
    assert len(replay) == 2 * n * t  # the first rollout was pushed out
    mb = replay.sample(64, generator=gen)
    assert mb.image.shape == (t * 64, 2, 3, 5) and mb.teacher.shape == (t, 64)
    assert set(mb.goal[:, 0].tolist()) == {1.0, 2.0}
    for j in range(64):  # every drawn sequence is one env's rollout, intact
        r = int(mb.goal[j, 0])  # goal rows of sequence j are (T*64) rows j, 64+j, ...
        img = mb.image.view(t, 64, 2, 3, 5)[:, j]
        match = [i for i in range(n) if torch.equal(mb.hidden0[:, j], stores[r].hidden0[:, i])]
        assert len(match) == 1
        i = match[0]
        assert torch.equal(mb.teacher[:, j], stores[r].teacher[:, i])
        assert (img - stores[r].image[:, i]).abs().max() <= 0.5 / 255 + 1e-6
    state = replay.state_dict()
    other = SequenceReplay(2 * n * t, t, (2, 3, 5), (2, 7))
    other.load_state_dict(state, "x")
    assert torch.equal(other.image, replay.image) and other.next == replay.next
    with pytest.raises(ValueError, match="does not fit"):
        SequenceReplay(n * t, t, (2, 3, 5), (2, 7)).load_state_dict(state, "replay.pt")


def test_resumed_dagger_with_replay_ends_with_the_same_weights(trivial, tmp_path):
    """A warm start killed mid-imitation resumes its aggregated dataset too; without the
    replay the same run ends elsewhere (so the replay is used)."""
    extra = ("ppo.rollout_steps=16", "imitation.steps=256", "imitation.replay_steps=96",
             "imitation.replay_batches=2")  # fmt: skip
    full = NeuralTrainer(_config(trivial, tmp_path / "a", 384, *extra, checkpoint_every=2),
                         progress=False)  # fmt: skip
    full.train()
    assert not list((tmp_path / "a").glob("replay*"))  # gone once imitation is over
    NeuralTrainer(_config(trivial, tmp_path / "b", 128, *extra, checkpoint_every=2),
                  progress=False).train()  # fmt: skip
    assert [p.name for p in (tmp_path / "b").glob("replay*")] == ["replay.rank0.update2.pt"]
    resumed = NeuralTrainer(_config(trivial, tmp_path / "b", 384, *extra, checkpoint_every=2),
                            resume=True, progress=False)  # fmt: skip
    assert len(resumed.replay) == 96
    resumed.train()
    a, b = full.model.state_dict(), resumed.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    metrics = [json.loads(x) for x in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert all(0 <= m["replay_agreement"] <= 1 for m in metrics[:4])
    plain = NeuralTrainer(_config(trivial, tmp_path / "c", 384, *extra[:2], checkpoint_every=2),
                          progress=False)  # fmt: skip
    plain.train()
    assert not all(torch.equal(a[k], plain.model.state_dict()[k]) for k in a)
    # a replay file lost: the resume says so rather than training on an empty dataset
    NeuralTrainer(_config(trivial, tmp_path / "d", 128, *extra, checkpoint_every=2),
                  progress=False).train()  # fmt: skip
    (tmp_path / "d" / "replay.rank0.update2.pt").unlink()
    with pytest.raises(FileNotFoundError, match="DAgger dataset"):
        NeuralTrainer(_config(trivial, tmp_path / "d", 384, *extra, checkpoint_every=2),
                      resume=True, progress=False)  # fmt: skip
    with pytest.raises(ConfigError, match="replay_steps"):
        _config(trivial, tmp_path / "x", 64, "ppo.rollout_steps=16", "imitation.replay_steps=8")


def test_imitation_learns_the_oracle_with_the_memory_ring_and_stop_mask(trivial, tmp_path):
    """DAgger from the oracle: with beta ~ 1 the oracle drives, and its labels are learned
    fast. With `policy.memory_ring` the trainer's envs carry the ring (`MemoryRingSensor`),
    and the weights drive through `NeuralPlanner.for_env`, which keeps its own ring. With
    `policy.stop_within` the weights keep the mask, and no episode ends in a STOP short of
    the goal (in this open room geodesic and Euclidean distance agree)."""
    sensors = "env.sensors=[depth, pointgoal_with_gps_compass, odometry]"
    cfg = _config(trivial, tmp_path / "ring", 2048, sensors, "policy.memory_ring=8",
                  "policy.stop_within=0.2",
                  "ppo.rollout_steps=32", "imitation.steps=2048", "imitation.lr=0.003",
                  "imitation.epochs=4", checkpoint_every=100)  # fmt: skip
    trainer = NeuralTrainer(cfg, progress=False)
    assert trainer.model.ring_embedding is not None
    trainer.train()
    metrics = [json.loads(line) for line in (tmp_path / "ring" / "metrics.jsonl").open()]
    assert all(m["phase"] == "imitation" for m in metrics)
    assert metrics[0]["success"] > 0.9  # beta ~ 1: the oracle drives
    assert metrics[-1]["bc_loss"] < 0.3 * metrics[0]["bc_loss"], [m["bc_loss"] for m in metrics]
    model, info = load_weights(tmp_path / "ring" / "weights.pt")
    assert info["meta"]["imitation_steps"] == 2048
    assert model.config.memory_ring == 8
    dataset, scenes = trivial
    env = PointNavEnv(EnvConfig(sensors=("depth", "pointgoal_with_gps_compass", "odometry")),
                      episodes=read_dataset(dataset), scenes_root=scenes)  # fmt: skip
    planner = NeuralPlanner.for_env(env, tmp_path / "ring" / "weights.pt", deterministic=True)
    ends = [run_episode(env, planner, episode=ep, seed=0) for ep in env.episodes]
    env.close()
    assert planner.ring is not None and planner.ring.last.shape == (8,)
    assert model.config.stop_within == 0.2
    assert np.mean([e["success"] for e in ends]) >= 0.8
    assert all(e["success"] or e["steps"] >= env.config.max_steps for e in ends)


def test_resume_rules_let_the_schedule_and_the_machine_change_and_nothing_else(tmp_path):
    """`config_diff`: a checkpoint's config against the resumed run's, through TrainConfig
    (fields added since are no difference); `truncate_metrics` drops what a kill left past
    the checkpoint."""
    from hybridnav.rl.checkpoint import config_diff, truncate_metrics

    base = load_train_config(None, [], seed=0, total_steps=64, split=None)
    saved = base.to_dict()
    assert config_diff(saved, base) == []
    moved = load_train_config(None, ["ppo.lr=1e-5", "ppo.linear_lr_decay=true"], seed=0,
                              total_steps=128, workers=3, split=None)  # fmt: skip
    assert config_diff(saved, moved) == []  # a longer, annealed run on another machine
    other = load_train_config(None, ["ppo.clip=0.1", "policy.hidden_size=64"], seed=1,
                              total_steps=64, split=None)  # fmt: skip
    assert config_diff(saved, other) == ["policy", "seed", "ppo.clip"]
    old = {k: v for k, v in saved.items() if k != "world"}  # before worlds: world 1
    assert config_diff(old, base) == ([] if base.world == 1 else ["world"])
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"update": 1}\n{"update": 2}\n{"update": 3}\n{"upd')
    truncate_metrics(path, 2)
    assert path.read_text() == '{"update": 1}\n{"update": 2}\n'
