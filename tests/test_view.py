"""`hybridnav view`: evaluated episodes replayed exactly and drawn (path, Egomaps, failures)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from hybridnav.cli import main
from hybridnav.eval.runner import evaluate, read_records
from hybridnav.eval.view import (
    failure_tag,
    load_run,
    parse_steps,
    replay,
    save_episode,
    save_failures,
)
from hybridnav.sim.env import EnvConfig

sys.path.insert(0, str(Path(__file__).parent))
from apartment_task import write_apartment_task  # noqa: E402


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
