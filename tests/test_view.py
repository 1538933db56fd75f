"""`hybridnav view`: evaluated episodes replayed exactly and drawn (path, Egomaps, failures,
the rollout figure)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from apartment_task import write_apartment_task
from hybridnav.cli import main
from hybridnav.eval.runner import evaluate, read_records
from hybridnav.eval.view import (
    failure_tag,
    load_run,
    parse_steps,
    replay,
    rollout_layout,
    save_episode,
    save_failures,
    save_rollout,
)
from hybridnav.eval.viz import depth_to_rgb
from hybridnav.planners.classical import CLASSICAL_SENSORS
from hybridnav.sim.env import EnvConfig, PointNavEnv


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A classical evaluation with depth noise (so the seeds matter) of 3 short episodes
    of one val apartment; max_steps 60, so that some fail by running out of steps."""
    root = tmp_path_factory.mktemp("view")
    dataset, scenes = write_apartment_task(root, 3, seed=11)
    out = root / "run"
    evaluate(
        "classical", EnvConfig(depth_noise="redwood", max_steps=60), dataset=dataset,
        scenes=scenes, out_dir=out, progress=False, n_boot=50,
    )  # fmt: skip
    return out


def write_tiny_weights(root: Path, camera: str = "locobot") -> tuple[Path, Path]:
    """(π^n, π^h) weights of untrained tiny networks (depth only, 16x16 input): real
    networks whose near-uniform choices make a hybrid that really switches."""
    import torch

    from hybridnav.planners.hybrid import switch_model_from
    from hybridnav.planners.neural.policy import ActorCritic, PolicyConfig
    from hybridnav.planners.neural.weights import save_weights
    from hybridnav.sim.render import CameraSpec

    cam = CameraSpec.preset(camera)
    torch.manual_seed(0)
    cfg = PolicyConfig(rgb=False, input_size=(16, 16), base_width=4, blocks=(1, 1, 1, 1),
                       compressed_size=64, visual_size=32, hidden_size=32, embed_size=8,
                       head_hidden=32)  # fmt: skip
    neural = ActorCritic(cfg, (cam.height, cam.width))
    meta = {"camera": {"height": cam.height, "width": cam.width, "hfov_deg": cam.hfov_deg},
            "env": {"max_depth": 10.0}}  # fmt: skip
    paths = save_weights(neural, root / "neural.pt", **meta), root / "switch.pt"
    save_weights(switch_model_from(neural), paths[1], **meta)
    return paths


@pytest.fixture(scope="module")
def hybrid_dir(run_dir, tmp_path_factory):
    """A hybrid (untrained tiny networks) on the same 3 episodes as `run_dir`."""
    root = tmp_path_factory.mktemp("view_hybrid")
    cfg = json.loads((run_dir / "config.json").read_text())["source"]
    weights, switch = write_tiny_weights(root)
    out = root / "run"
    evaluate(
        "hybrid", EnvConfig(depth_noise="redwood", max_steps=60), dataset=cfg["dataset"],
        scenes=cfg["scenes"], out_dir=out, progress=False, n_boot=50,
        agent_options={"weights": str(weights), "switch_weights": str(switch), "seed": 0},
    )  # fmt: skip
    return out


def test_replay_takes_the_recorded_actions_and_keeps_the_chosen_egomaps(run_dir):
    run = load_run(run_dir)
    rec = run.records[0]
    assert len(rec["actions"]) == rec["steps"]
    trace = replay(run, 0, [0, 5, "last"])
    assert "".join(map(str, trace.actions)) == rec["actions"]
    assert trace.info["spl"] == pytest.approx(rec["spl"])
    last = rec["steps"] - 1
    assert sorted(trace.snapshots) == [0, 5, last]
    # The map only grows: what was an obstacle at step 5 still is at the end (same cell
    # grid once aligned by the origins), and the end knows more.
    s5, s_end = trace.snapshots[5], trace.snapshots[last]
    off = np.round((s5.origin - s_end.origin) / s5.cell).astype(int)
    r, c = np.nonzero(s5.obstacles)
    assert s_end.obstacles[r + off[1], c + off[0]].all()
    assert s_end.explored.sum() > s5.explored.sum() > 0
    assert len(trace.positions) == rec["steps"] + 1 and len(trace.estimates) == rec["steps"]
    # Without actuation noise the pose estimate is the true pose in the start frame.
    local = trace.start_pose.world_to_agent(trace.positions[:-1])
    assert np.allclose(trace.estimates[:, 0], local[:, 0], atol=1e-4)
    assert np.allclose(trace.estimates[:, 1], local[:, 2], atol=1e-4)


def test_a_replay_that_diverges_from_the_record_is_refused(run_dir):
    run = load_run(run_dir)
    rec = dict(run.records[1])
    flipped = {"1": "2", "2": "3", "3": "2", "0": "1"}[rec["actions"][0]]
    run.records[1] = {**rec, "actions": flipped + rec["actions"][1:]}
    with pytest.raises(RuntimeError, match="first difference at step 0"):
        replay(run, 1)
    with pytest.raises(ValueError, match="no record of episode index 7"):
        replay(run, 7)


def test_episode_picture_and_gif_are_written(run_dir, tmp_path):
    run = load_run(run_dir)
    trace, written = save_episode(run, 0, parse_steps("0,last"), tmp_path, gif=True, gif_every=5)
    names = sorted(p.name for p in written)
    assert names == ["episode.gif", "episode.png"]
    img = Image.open(tmp_path / "episode.png")
    assert img.width > 2 * img.height  # the true map and two Egomaps side by side
    px = np.asarray(img.convert("RGB")).reshape(-1, 3)
    assert (px == (220, 30, 30)).all(axis=1).any()  # the goal is drawn
    gif = Image.open(tmp_path / "episode.gif")
    assert gif.n_frames == (len(trace.actions) + 4) // 5


def test_failures_get_a_picture_each_and_a_contact_sheet(run_dir, tmp_path):
    run = load_run(run_dir)
    failed = [r for r in read_records(run_dir / "episodes.jsonl") if not r["success"]]
    written, rows = save_failures(run, tmp_path)
    assert len(written) == len(failed) + 1 and written[-1].name == "failures.png"
    assert [r["index"] for r in rows] == [r["index"] for r in failed]
    for r in rows:
        assert r["tag"] == failure_tag(r, 60)
        assert r["tag"].startswith("timeout" if r["steps"] >= 60 else "stopped short")
    assert Image.open(written[-1]).width > 0


def test_view_command_line(run_dir, capsys):
    assert main(["view", str(run_dir / "episode_0002"), "--steps", "0,last"]) == 0
    out = capsys.readouterr().out
    assert "episode 2" in out and (run_dir / "episode_0002" / "episode.png").is_file()
    assert main(["view", str(run_dir)]) == 2  # which episode?
    assert "--failures" in capsys.readouterr().err
    assert main(["view", str(run_dir), "--episode", "0", "--steps", "0,soon"]) == 2
    assert "0,50,100,last" in capsys.readouterr().err
    assert main(["view", str(run_dir.parent), "--episode", "0"]) == 2
    assert "not an evaluation folder" in capsys.readouterr().err


def test_a_changed_dataset_is_refused(run_dir, tmp_path):
    cfg = json.loads((run_dir / "config.json").read_text())
    cfg["episodes_digest"] = "0" * 16
    other = tmp_path / "run"
    other.mkdir()
    (other / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="no longer those"):
        load_run(other)


def _observations(run, index: int, sensors: tuple[str, ...]) -> list[dict]:
    """What the env renders at each step of episode `index` when the recorded actions are
    executed with the record's seed (the test's own env, not the replay's)."""
    rec = run.records[index]
    ep = run.episodes[index]
    env = PointNavEnv(dataclasses.replace(run.env_config, sensors=sensors), episodes=[ep],
                      scenes_root=run.scenes_root)  # fmt: skip
    try:
        obs, _ = env.reset(seed=int(rec["seed"]), options={"episode": ep})
        out = [obs]
        for a in rec["actions"][:-1]:
            obs = env.step(int(a))[0]
            out.append(obs)
    finally:
        env.close()
    return out


def test_rollout_figure_shows_what_the_env_rendered_at_each_step(run_dir, tmp_path):
    run = load_run(run_dir)
    rec = run.records[0]
    last = rec["steps"] - 1
    trace, path = save_rollout(run, 0, parse_steps("0,5,end,999"), tmp_path)
    assert path.name == "rollout.png"
    lay = rollout_layout(trace)
    assert lay.steps == (0, 5, last)  # 999 lies past the end: left out, and said so
    assert lay.rows == ("rgb", "depth", "true map", "egomap")
    assert len(lay.boxes) == 4 * 3
    fig = np.asarray(Image.open(path).convert("RGB"))
    assert (fig.shape[1], fig.shape[0]) == lay.size
    obs = _observations(run, 0, (*CLASSICAL_SENSORS, "rgb"))
    for j, step in enumerate(lay.steps):
        x0, y0, x1, y1 = lay.boxes[("rgb", j)]
        panel = fig[y0:y1, x0:x1][:: lay.zoom, :: lay.zoom]
        assert np.array_equal(panel, obs[step]["rgb"][..., :3])
        x0, y0, x1, y1 = lay.boxes[("depth", j)]
        panel = fig[y0:y1, x0:x1][:: lay.zoom, :: lay.zoom]
        assert np.array_equal(panel, depth_to_rgb(obs[step]["depth_metres"][..., 0], 10.0))
    # the columns differ: the agent moved (and the map shows the path so far)
    a, b = (lay.boxes[("true map", j)] for j in (0, 2))
    assert not np.array_equal(fig[a[1] : a[3], a[0] : a[2]], fig[b[1] : b[3], b[0] : b[2]])


def test_hybrid_rollout_and_the_replay_without_networks(hybrid_dir, tmp_path, capsys):
    run = load_run(hybrid_dir)
    i = max(run.records, key=lambda k: run.records[k]["steps"])
    rec = run.records[i]
    assert rec["steps"] > 4 and set(rec["decisions"]) == {"0", "1"}  # it really switches
    full = replay(run, i, [0, 3, "last"], frames=True)
    assert full.decisions == rec["decisions"]
    fast = replay(run, i, [0, 3, "last"], frames=True, rerun=False)
    # The classical planner maps every step whoever acts, so without the networks the
    # Egomaps, poses and frames are those of the evaluation's hybrid.
    assert fast.actions == full.actions and np.array_equal(fast.positions, full.positions)
    assert sorted(fast.snapshots) == sorted(full.snapshots) == [0, 3, rec["steps"] - 1]
    for k, snap in full.snapshots.items():
        assert np.array_equal(fast.snapshots[k].obstacles, snap.obstacles)
        assert np.array_equal(fast.frames[k]["rgb"], full.frames[k]["rgb"])
    assert fast.decisions == rec["decisions"]
    # the depth shown is what the classical planner sensed (noise and dropouts included)
    obs = _observations(run, i, (*CLASSICAL_SENSORS, "rgb"))
    assert np.array_equal(full.frames[3]["depth"], obs[3]["depth_metres"][..., 0])
    assert main(["view", str(hybrid_dir / f"episode_{i:04d}"), "--steps", "0,3,end", "--rollout",
                 "--out", str(tmp_path)]) == 0  # fmt: skip
    assert "rollout.png" in capsys.readouterr().out
    assert rollout_layout(full).rows[-1] == "egomap"


def test_mp4_needs_the_optional_ffmpeg(run_dir, tmp_path):
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        with pytest.raises(RuntimeError, match="imageio-ffmpeg"):
            save_episode(load_run(run_dir), 0, ["last"], tmp_path, mp4=True)
    else:
        _, written = save_episode(load_run(run_dir), 0, ["last"], tmp_path, mp4=True)
        assert written[-1].name == "episode.mp4" and written[-1].stat().st_size > 0


def test_a_neural_rollout_has_no_egomap_row(run_dir, hybrid_dir, tmp_path):
    cfg = json.loads((run_dir / "config.json").read_text())["source"]
    weights = Path(json.loads((hybrid_dir / "config.json").read_text())["agent_options"]["weights"])
    out = tmp_path / "neural"
    evaluate(
        "neural", EnvConfig(depth_noise="redwood", max_steps=20), dataset=cfg["dataset"],
        scenes=cfg["scenes"], out_dir=out, progress=False, n_boot=20, episodes=1,
        agent_options={"weights": str(weights)},
    )  # fmt: skip
    run = load_run(out)
    trace, path = save_rollout(run, 0, ["last"], tmp_path)
    lay = rollout_layout(trace)
    assert lay.rows == ("rgb", "depth", "true map") and not trace.snapshots
    fig = np.asarray(Image.open(path).convert("RGB"))
    obs = _observations(run, 0, ("rgb", "depth", "pointgoal_with_gps_compass"))[lay.steps[0]]
    x0, y0, x1, y1 = lay.boxes[("depth", 0)]
    norm = obs["depth"][..., 0]
    metres = np.where(norm > 0, 10.0 * norm, 0.0)  # what it sensed, over 0-10 m
    assert np.array_equal(fig[y0:y1, x0:x1][:: lay.zoom, :: lay.zoom], depth_to_rgb(metres, 10.0))
