"""`hybridnav episodes hard`: a dataset of the episodes real evaluation runs found hard."""

from __future__ import annotations

from pathlib import Path

import pytest

from apartment_task import write_apartment_task
from hybridnav.analysis.curriculum import hard_dataset
from hybridnav.cli import main
from hybridnav.eval.runner import evaluate, read_records
from hybridnav.sim.env import EnvConfig
from hybridnav.sim.episodes import read_dataset, write_dataset

# 45 steps: the oracle needs 28-55 on these episodes, so it solves some and runs out on others
SHORT = EnvConfig(sensors=("pointgoal_with_gps_compass",), max_steps=45)


@pytest.fixture(scope="module")
def task(tmp_path_factory):
    root = tmp_path_factory.mktemp("hard")
    dataset, scenes = write_apartment_task(root, 10, seed=5)
    run = root / "run"
    evaluate("oracle", SHORT, dataset=dataset, scenes=scenes, out_dir=run, progress=False)
    return dataset, scenes, run, read_records(run / "episodes.jsonl")


def test_failed_episodes_are_repeated_beside_the_rest(task, tmp_path):
    dataset, _scenes, run, records = task
    failed = [r["episode_id"] for r in records if not r["success"]]
    assert 0 < len(failed) < len(records), records  # the premise: some of each
    res = hard_dataset([run], tmp_path / "c.json.gz", repeat=3)
    assert res["hard"] == failed and res["evaluated"] == 10
    out = read_dataset(tmp_path / "c.json.gz")
    source = read_dataset(dataset)
    assert len(out) == res["episodes"] == 10 + 2 * len(failed)
    assert out[:10] == source  # the whole dataset once, in order, then the copies
    by_id = {ep.episode_id: ep for ep in source}
    for ep in out[10:]:
        base, k = ep.episode_id.split("~")
        assert base in failed and k in ("1", "2")
        assert ep.start_position == by_id[base].start_position
        assert ep.goal_position == by_id[base].goal_position
    assert Path(res["scenes"]).resolve() == Path(task[1]).resolve()


def test_low_spl_successes_count_with_max_spl_and_only_hard_drops_the_rest(task, tmp_path):
    _dataset, _scenes, run, records = task
    bar = max(r["spl"] for r in records if r["success"])  # every success but the best
    hard = [r["episode_id"] for r in records if not r["success"] or r["spl"] < bar]
    res = hard_dataset([run], tmp_path / "h.json.gz", repeat=2, max_spl=bar, only_hard=True)
    n_failed = sum(not r["success"] for r in records)
    assert res["hard"] == hard and n_failed < len(hard) < 10
    ids = [ep.episode_id for ep in read_dataset(tmp_path / "h.json.gz")]
    assert ids == hard + [f"{i}~1" for i in hard]


def test_runs_of_two_datasets_and_bad_values_are_clear_errors(task, tmp_path):
    dataset, scenes, run, _ = task
    three = write_dataset(read_dataset(dataset)[:3], tmp_path / "three.json.gz")
    other = tmp_path / "other"
    evaluate("oracle", SHORT, dataset=three, scenes=scenes, out_dir=other, progress=False)
    with pytest.raises(ValueError, match="different episodes"):
        hard_dataset([run, other], tmp_path / "x.json.gz")
    with pytest.raises(ValueError, match="repeat must be"):
        hard_dataset([run], tmp_path / "x.json.gz", repeat=0)
    with pytest.raises(ValueError, match=r"max_spl must be in \(0, 1\]"):
        hard_dataset([run], tmp_path / "x.json.gz", max_spl=1.5)
    with pytest.raises(FileNotFoundError, match="not an evaluation folder"):
        hard_dataset([tmp_path], tmp_path / "x.json.gz")
    assert not (tmp_path / "x.json.gz").exists()


def test_cli_writes_the_dataset_and_says_how_to_train_on_it(task, tmp_path, capsys):
    _dataset, _scenes, run, records = task
    out = tmp_path / "c.json.gz"
    assert main(["episodes", "hard", str(run), "--out", str(out), "--repeat", "2"]) == 0
    text = capsys.readouterr().out
    n_failed = sum(not r["success"] for r in records)
    assert f"{n_failed} of 10 evaluated episodes failed" in text
    assert f"--set dataset={out}" in text and len(read_dataset(out)) == 10 + n_failed
    assert "--out runs/hybrid_c\n" in text  # its own run folder, not the config's default
    assert main(["episodes", "hard", str(run), "--out", str(tmp_path / "c.json")]) != 0
    assert "ending in .json.gz" in capsys.readouterr().err
