"""`hybridnav curves`: the training curves of real (tiny) runs as one picture."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from hybridnav.cli import main
from hybridnav.eval.curves import COLOURS, read_metrics, running_mean, write_curves
from hybridnav.rl.config import load_train_config
from hybridnav.rl.trainer import NeuralTrainer
from rl_scenes import TINY_POLICY, write_trivial_task


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two tiny runs on the trivial task: 2 imitation updates then 2 of PPO, and PPO only."""
    root = tmp_path_factory.mktemp("curves")
    dataset, scenes = write_trivial_task(root / "task")
    out = []
    for name, extra in (("dagger", ["imitation.steps=64"]), ("ppo", [])):
        cfg = load_train_config(
            None, [*TINY_POLICY, "ppo.rollout_steps=8", *extra], seed=0, total_steps=128,
            num_envs=4, workers=0, split=None, dataset=str(dataset), scenes=str(scenes),
            out_dir=str(root / name), checkpoint_every=100, torch_threads=1,
        )  # fmt: skip
        NeuralTrainer(cfg, progress=False).train()
        out.append(root / name)
    return out


def test_picture_has_a_panel_per_logged_figure_and_the_runs_last_numbers(runs, tmp_path):
    res = write_curves(runs, tmp_path / "c.png", smooth=3)
    img = np.asarray(Image.open(tmp_path / "c.png").convert("RGB"))
    assert img.shape[:2] == res["size"][::-1]
    rows = read_metrics(runs[0])
    assert [r["phase"] for r in rows] == ["imitation"] * 2 + ["ppo"] * 2
    last = res["runs"]["dagger"]
    assert last["updates"] == 4 and last["env_steps"] == 128 and last["phase"] == "ppo"
    assert last["spl"] == rows[-1]["spl"]
    assert last["success_mean"] == pytest.approx(np.mean([r["success"] for r in rows[-3:]]))
    # both runs' colours are drawn, and the imitation phase is shaded
    for colour in COLOURS[:2]:
        assert (img == colour).all(axis=2).sum() > 50, colour
    assert (img == (236, 236, 236)).all(axis=2).sum() > 1000


def test_a_torn_last_line_is_dropped_and_a_damaged_one_is_an_error(runs, tmp_path):
    lines = (runs[1] / "metrics.jsonl").read_text().splitlines()
    (tmp_path / "metrics.jsonl").write_text("\n".join(lines) + '\n{"update": 9, "succ')
    assert len(read_metrics(tmp_path)) == len(lines)
    (tmp_path / "metrics.jsonl").write_text("\n".join([lines[0], "{oops", *lines[1:]]))
    with pytest.raises(ValueError, match=r"metrics.jsonl:2 is not a JSON line"):
        read_metrics(tmp_path)
    with pytest.raises(FileNotFoundError, match="give a training run folder"):
        read_metrics(tmp_path / "nothing")
    with pytest.raises(ValueError, match="ending in .png"):
        write_curves(runs, tmp_path / "c.jpg")


def test_running_mean_skips_gaps():
    m = running_mean([1.0, float("nan"), 3.0, 5.0], 2)
    np.testing.assert_allclose(m, [1.0, 1.0, 3.0, 4.0])


def test_cli_draws_and_prints_each_run(runs, tmp_path, capsys):
    out = tmp_path / "c.png"
    assert main(["curves", *map(str, runs), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert out.is_file() and "dagger: 4 updates" in text and "ppo: 4 updates" in text
    rows = [json.loads(x) for x in (runs[1] / "metrics.jsonl").read_text().splitlines()]
    assert f"SPL {rows[-1]['spl']:.3f}" in text
