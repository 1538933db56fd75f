"""Evaluation runs end to end on a tiny dataset: the oracle's numbers, resume, errors, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from apartment_task import write_apartment_task
from hybridnav.cli import main
from hybridnav.eval.runner import code_digest, episode_seed, evaluate, read_records
from hybridnav.sim.env import EnvConfig
from hybridnav.sim.episodes import read_dataset, write_dataset

NOISY = EnvConfig(actuation_noise="locobot")  # makes the per-episode seeds matter


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One val apartment saved as a scenes root, and 10 short episodes on it (a Habitat
    PointNav dataset file), as a user would evaluate on their own data."""
    return write_apartment_task(tmp_path_factory.mktemp("tiny"), 10, seed=5)


def run(tiny, out, **kw):
    dataset, scenes = tiny
    kw.setdefault("progress", False)
    return evaluate(
        "oracle", kw.pop("config", None), dataset=dataset, scenes=scenes, out_dir=out, **kw
    )


def metric_means(res):
    return {k: (m.mean, m.lo, m.hi, m.n) for k, m in res["metrics"].items()}


def test_oracle_evaluation_writes_records_and_summary(tiny, tmp_path):
    res = run(tiny, tmp_path / "run")
    m = res["metrics"]
    assert res["n"] == 10 and res["ran"] == 10 and res["resumed"] == 0
    assert m["success"].mean >= 0.9
    assert m["spl"].mean >= 0.85
    assert m["spl"].lo <= m["spl"].mean <= m["spl"].hi
    records = read_records(tmp_path / "run" / "episodes.jsonl")
    ids = [ep.episode_id for ep in read_dataset(tiny[0])]
    assert [r["episode_id"] for r in records] == ids  # one per episode, in order (1 worker)
    for r in records:
        assert r["seed"] == episode_seed(0, r["episode_id"])
        assert r["distance_to_goal"] <= 0.2 or not r["success"]
    # The env's own SPL and the metrics' recomputation agree.
    assert m["spl"].mean == pytest.approx(np.mean([r["spl"] for r in records]), abs=1e-12)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["agent"] == "oracle" and summary["n"] == 10
    assert summary["metrics"]["spl_succ"]["n"] == sum(r["success"] for r in records)
    assert summary["metrics"]["success"]["mean"] == m["success"].mean
    assert summary["env_config"]["sensors"] == ["pointgoal_with_gps_compass"]  # no rendering
    assert summary["wall_time_s"] > 0
    # A second call finds everything done: nothing reruns, same numbers.
    again = run(tiny, tmp_path / "run")
    assert again["ran"] == 0 and again["resumed"] == 10
    assert metric_means(again) == metric_means(res)


def test_episodes_takes_the_first_n(tiny, tmp_path):
    res = run(tiny, tmp_path / "run", episodes=3)
    ids = [r["episode_id"] for r in read_records(tmp_path / "run" / "episodes.jsonl")]
    assert res["n"] == 3 and ids == [ep.episode_id for ep in read_dataset(tiny[0])[:3]]
    # Extending the same run to more episodes reruns only the new ones.
    res = run(tiny, tmp_path / "run", episodes=5)
    assert res["n"] == 5 and res["ran"] == 2 and res["resumed"] == 3


def test_spread_takes_n_evenly_spaced_episodes_and_keeps_their_dataset_index(tiny, tmp_path):
    """--spread: the split's episodes come scene by scene, so the first N would often all be
    in one scene; N evenly spaced ones are each recorded under its index in the dataset,
    and each is the same episode, with the same result, as in a run over all of them."""
    eps = read_dataset(tiny[0])
    res = run(tiny, tmp_path / "spread", episodes=4, spread=True)
    recs = list(read_records(tmp_path / "spread" / "episodes.jsonl"))
    assert res["n"] == 4 and sorted(r["index"] for r in recs) == [0, 3, 6, 9]
    assert all(r["episode_id"] == eps[r["index"]].episode_id for r in recs)
    full = {r["episode_id"]: r for r in (run(tiny, tmp_path / "all") and
                                         read_records(tmp_path / "all" / "episodes.jsonl"))}
    for r in recs:
        assert (r["spl"], r["steps"], r["index"]) == (
            full[r["episode_id"]]["spl"], full[r["episode_id"]]["steps"],
            full[r["episode_id"]]["index"])  # fmt: skip
    assert json.loads((tmp_path / "spread" / "summary.json").read_text())["episodes_spread"]


def test_episode_ids_rerun_just_those_episodes_with_their_full_run_noise(tiny, tmp_path, capsys):
    """--episode-ids: a chosen subset (say, another run's failures) in dataset order, each
    episode walking the path it walks in a run over all of them (actuation noise on, so a
    reseeded episode would walk another), and an id the dataset lacks is an error."""
    eps = read_dataset(tiny[0])
    full = {r["episode_id"]: r for r in (run(tiny, tmp_path / "all", config=NOISY) and
                                         read_records(tmp_path / "all" / "episodes.jsonl"))}
    pick = [eps[7].episode_id, eps[2].episode_id, eps[7].episode_id]  # unordered, repeated
    res = run(tiny, tmp_path / "some", config=NOISY, episode_ids=pick)
    recs = read_records(tmp_path / "some" / "episodes.jsonl")
    assert res["n"] == 2 and [r["index"] for r in recs] == [2, 7]
    for r in recs:
        f = full[r["episode_id"]]
        assert (r["path_length"], r["steps"], r["seed"]) == (f["path_length"], f["steps"],
                                                              f["seed"])  # fmt: skip
    summary = json.loads((tmp_path / "some" / "summary.json").read_text())
    assert summary["episode_ids"] == [eps[2].episode_id, eps[7].episode_id]
    with pytest.raises(ValueError, match=r"no episode with id 'nosuch'"):
        run(tiny, tmp_path / "bad", episode_ids=[eps[0].episode_id, "nosuch"])
    with pytest.raises(ValueError, match="not both"):
        run(tiny, tmp_path / "bad", episode_ids=[eps[0].episode_id], episodes=3)
    with pytest.raises(ValueError, match="empty"):
        run(tiny, tmp_path / "bad", episode_ids=[])
    # The CLI: ids from a file (one a line, comments skipped), as a jq one-liner writes them.
    ids = tmp_path / "ids.txt"
    ids.write_text(f"# the ones to rerun\n{eps[4].episode_id}\n\n{eps[1].episode_id}\n")
    dataset, scenes = tiny
    base = ["evaluate", "--agent", "oracle", "--dataset", str(dataset), "--scenes", str(scenes),
            "--quiet"]  # fmt: skip
    assert main([*base, "--out", str(tmp_path / "cli"), "--episode-ids", f"@{ids}"]) == 0
    assert "2 episodes" in capsys.readouterr().out
    got = [r["index"] for r in read_records(tmp_path / "cli" / "episodes.jsonl")]
    assert got == [1, 4]
    assert main([*base, "--out", str(tmp_path / "cli2"), "--episode-ids",
                 f"@{tmp_path / 'missing.txt'}"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "missing.txt" in err and "one episode id per line" in err and "Traceback" not in err
    assert main([*base, "--out", str(tmp_path / "cli3"), "--episode-ids", " , "]) == 2
    assert "names no episode id" in capsys.readouterr().err


def test_killed_evaluation_resumes_to_the_same_numbers(tiny, tmp_path):
    full = run(tiny, tmp_path / "full", config=NOISY)
    out = tmp_path / "killed"
    run(tiny, out, config=NOISY)
    path = out / "episodes.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    kept = len(lines) // 2
    # As a kill leaves it: half the records, then a line cut off mid-write.
    path.write_text("".join(lines[:kept]) + lines[kept][: len(lines[kept]) // 2])
    (out / "summary.json").unlink()
    resumed = run(tiny, out, config=NOISY, workers=2)  # the rest over two worker processes
    assert resumed["resumed"] == kept and resumed["ran"] == len(lines) - kept
    assert metric_means(resumed) == metric_means(full)
    records = read_records(path)
    assert len(records) == len(lines)  # the cut line was dropped, not kept as garbage
    assert sorted(r["episode_id"] for r in records) == sorted(
        r["episode_id"] for r in read_records(tmp_path / "full" / "episodes.jsonl")
    )
    # Noise is on, so other seeds walk other paths: the per-episode seeds made them equal.
    reseeded = run(tiny, tmp_path / "seed1", config=NOISY, seed=1, episodes=3)
    walked = [r["path_length"] for r in read_records(tmp_path / "seed1" / "episodes.jsonl")]
    assert walked != [r["path_length"] for r in records[:3]]
    assert reseeded["n"] == 3


def test_no_resume_starts_afresh_and_a_different_run_is_refused(tiny, tmp_path):
    out = tmp_path / "run"
    run(tiny, out, episodes=2)
    with pytest.raises(ValueError, match=r"another evaluation \(differences in env_config"):
        run(tiny, out, episodes=2, config=NOISY)
    with pytest.raises(ValueError, match="differences in seed"):
        run(tiny, out, episodes=2, seed=3)
    res = run(tiny, out, episodes=2, seed=3, resume=False)
    assert res["ran"] == 2 and res["resumed"] == 0
    # The same dataset file rewritten with other episodes: its old records must not count.
    dataset, scenes = tiny
    copy = tmp_path / "copy.json.gz"
    eps = read_dataset(dataset)
    write_dataset(eps, copy)
    evaluate(
        "oracle", dataset=copy, scenes=scenes, out_dir=tmp_path / "c", episodes=1, progress=False
    )
    write_dataset(eps[::-1], copy)
    with pytest.raises(ValueError, match="the dataset's episodes changed"):
        evaluate(
            "oracle",
            dataset=copy,
            scenes=scenes,
            out_dir=tmp_path / "c",
            episodes=1,
            progress=False,
        )
    # A damaged line in the middle (not a kill) is an error, not silently skipped.
    path = out / "episodes.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("{not json\n" + "".join(lines))
    with pytest.raises(ValueError, match="line 1 is not an episode record"):
        run(tiny, out, episodes=2, seed=3)


def test_records_of_other_code_are_not_resumed_onto(tiny, tmp_path):
    """A planner fixed since the records were made gives other numbers under the same
    agent name: resuming must refuse (or, for a cache like the demo's, start over)."""
    out = tmp_path / "run"
    first = run(tiny, out, episodes=2)
    cfg_path = out / "config.json"
    cfg = json.loads(cfg_path.read_text())
    assert cfg["code_digest"] == code_digest() and len(cfg["code_digest"]) == 16
    again = run(tiny, out, episodes=2)  # the same code: a plain resume
    assert again["resumed"] == 2 and again["ran"] == 0
    cfg["code_digest"] = "0" * 16  # as written by another version of hybridnav
    cfg_path.write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="code_digest \\(hybridnav's code changed"):
        run(tiny, out, episodes=2)
    res = run(tiny, out, episodes=2, restart_on_mismatch=True)
    assert res["resumed"] == 0 and res["ran"] == 2
    assert metric_means(res) == metric_means(first)
    assert json.loads(cfg_path.read_text())["code_digest"] == code_digest()


def test_records_without_the_failure_keys_resume_and_the_new_ones_carry_them(tiny, tmp_path):
    """The resume check compares the run's config, not the records' keys: records that lack
    the failure-mode keys (as an older version wrote them) are resumed onto as they are,
    keep lacking them, and change no number; the episodes run now carry them, consistent
    with the scene's recorded sites."""
    from hybridnav.eval.runner import FAILURE_KEYS
    from hybridnav.scenes.failure_modes import MODES, sites_of
    from hybridnav.scenes.loaders import load_scene

    out = tmp_path / "run"
    run(tiny, out, episodes=3, config=NOISY)
    path = out / "episodes.jsonl"
    old = [json.loads(line) for line in path.read_text().splitlines()]
    for r in old:
        assert set(FAILURE_KEYS) <= set(r)
        for k in FAILURE_KEYS:
            del r[k]
    path.write_text("".join(json.dumps(r) + "\n" for r in old))
    res = run(tiny, out, episodes=5, config=NOISY)
    assert res["resumed"] == 3 and res["ran"] == 2
    records = read_records(path)
    assert [set(FAILURE_KEYS) <= set(r) for r in records] == [False] * 3 + [True] * 2
    assert metric_means(res) == metric_means(run(tiny, tmp_path / "fresh", episodes=5,
                                                 config=NOISY))  # fmt: skip
    scenes = {}
    for r in records[3:]:
        if r["scene_id"] not in scenes:
            scenes[r["scene_id"]] = sites_of(load_scene(tiny[1] / r["scene_id"]))
        assert r["failure_sites"] == len(scenes[r["scene_id"]])
        assert len(r["collision_modes"]) == r["collisions"]
        assert set(r["failure_modes_near_path"]) <= set(MODES)
        assert set(r["collision_modes"]) <= {*r["failure_modes_near_path"], None}


def test_bad_input_is_a_clear_error(tiny, tmp_path):
    dataset, scenes = tiny
    with pytest.raises(ValueError, match=r"unknown agent 'nosuch'; known agents: .*\boracle\b"):
        evaluate("nosuch", dataset=dataset, scenes=scenes, out_dir=tmp_path)
    with pytest.raises(FileNotFoundError, match="nope.json.gz"):
        evaluate("oracle", dataset=tmp_path / "nope.json.gz", scenes=scenes, out_dir=tmp_path)
    with pytest.raises(ValueError, match="--scenes DIR"):
        evaluate("oracle", dataset=dataset, out_dir=tmp_path)
    with pytest.raises(FileNotFoundError, match="scenes folder"):
        evaluate("oracle", dataset=dataset, scenes=tmp_path / "none", out_dir=tmp_path)
    with pytest.raises(ValueError, match="episodes must be a positive integer"):
        evaluate("oracle", dataset=dataset, scenes=scenes, out_dir=tmp_path, episodes=0)
    with pytest.raises(ValueError, match="workers must be"):
        evaluate("oracle", dataset=dataset, scenes=scenes, out_dir=tmp_path, workers=0)
    with pytest.raises(ValueError, match="sampled on the fly"):
        evaluate("oracle", split="train", out_dir=tmp_path, data_dir=tmp_path / "data")
    # an agent that cannot be built in the worker processes: their own error, not a
    # "process pool broken" from deep inside concurrent.futures
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(Exception, match=r"junk\.pt could not be read") as err:
        evaluate("neural", dataset=dataset, scenes=scenes, out_dir=tmp_path / "w", workers=2,
                 progress=False, agent_options={"weights": str(junk)})  # fmt: skip
    assert type(err.value).__name__ == "WeightsError"


def test_cli_evaluate_end_to_end(tiny, tmp_path, capsys):
    dataset, scenes = tiny
    out = tmp_path / "cli"
    argv = ["evaluate", "--agent", "oracle", "--dataset", str(dataset), "--scenes", str(scenes),
            "--out", str(out), "--episodes", "4", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    rows = {ln.split()[0]: ln.split() for ln in text.splitlines() if ln.strip()}
    summary = json.loads((out / "summary.json").read_text())
    for label, key in (("Success", "success"), ("SPL", "spl"), ("SPL^succ", "spl_succ")):
        assert rows[label][1] == f"{summary['metrics'][key]['mean']:.3f}"
        assert rows[label][2].startswith("[")  # the 95 % interval
    assert "n = 4" in text and str(out / "summary.json") in text
    assert len(read_records(out / "episodes.jsonl")) == 4

    assert main(["evaluate", "--agent", "nosuch", "--dataset", str(dataset), "--scenes",
                 str(scenes), "--out", str(out)]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "unknown agent 'nosuch'" in err and "oracle" in err and "Traceback" not in err
    assert main(["evaluate", "--agent", "oracle", "--dataset", str(tmp_path / "x.json.gz"),
                 "--scenes", str(scenes), "--out", str(out)]) == 2  # fmt: skip
    assert "x.json.gz" in capsys.readouterr().err
    assert main(["evaluate", "--agent", "oracle", "--split", "val", "--dataset", str(dataset),
                 "--out", str(out)]) == 2  # fmt: skip
    assert "not both" in capsys.readouterr().err


def test_the_fingerprint_covers_what_an_evaluation_imports():
    """The code fingerprint is the evaluation's import closure: the agents, planners and
    simulator, lazy imports inside functions and packages' __init__ files included; not the
    CLI, reports, pictures or trainers, whose fixes must not strand a half-finished run."""
    import hybridnav
    from hybridnav.eval.runner import evaluation_modules

    mods = set(evaluation_modules(Path(hybridnav.__file__).resolve().parent))
    # planners/__init__.py: only ever run as a parent package; sim/kernels.py: imported lazily
    # inside functions of sim/noise.py and sim/render.py
    assert {"eval/agents.py", "planners/__init__.py", "planners/hybrid.py", "sim/env.py",
            "sim/kernels.py", "sim/noise.py", "__init__.py"} <= mods  # fmt: skip
    assert not mods & {"cli.py", "__main__.py", "eval/report.py", "eval/view.py",
                       "demo.py", "rl/trainer.py", "rl/ppo.py"}  # fmt: skip


def test_the_fingerprint_changes_with_the_evaluation_path_only(tmp_path):
    import shutil

    import hybridnav
    from hybridnav.eval.runner import source_digest

    pkg = tmp_path / "hybridnav"
    shutil.copytree(Path(hybridnav.__file__).resolve().parent, pkg,
                    ignore=shutil.ignore_patterns("__pycache__"))
    base = source_digest(pkg)
    assert base == code_digest()
    for rel in ("cli.py", "eval/report.py", "rl/trainer.py"):
        with (pkg / rel).open("a") as f:
            f.write("\n# a help text fixed\n")
    assert source_digest(pkg) == base
    with (pkg / "sim" / "agent.py").open("a") as f:
        f.write("\nFORWARD_FIX = 1\n")
    moved = source_digest(pkg)
    assert moved != base
    # a module joins the fingerprint as soon as the evaluation path imports it, even lazily
    with (pkg / "planners" / "oracle.py").open("a") as f:
        f.write("\n\ndef _later():\n    from hybridnav.rl import trainer  # noqa: F401\n")
    joined = source_digest(pkg)
    with (pkg / "rl" / "trainer.py").open("a") as f:
        f.write("\n# now on the path\n")
    assert source_digest(pkg) != joined
