"""The committed evaluation records (results/) and the Tables I–III that quote them
(README.md's headline tables, docs/results.md's others).

A table in the docs is a claim; the records are the evidence. These tests fail if a
summary was edited or is stale against its records, if a run was cut short, or if a README
table says something its runs do not."""

from __future__ import annotations

import json
import re
import statistics
from pathlib import Path

import pytest

from hybridnav.eval.runner import read_records, summarise_records

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
RUNS = sorted(p.parent for p in RESULTS.glob("*/*/summary.json"))
# each folder of results/ with a Table II: the README table that quotes it and the noise its
# runs ran under
TABLES = {
    "val_redwood+": ("### World 1, Table II: the switch and its baselines, Redwood+ depth noise",
                     "redwood+", "none"),
    "val_redwood+_locobot": ("### Table II under LoCoBot actuation noise (and Redwood+)",
                             "redwood+", "locobot"),
    "world2_val_redwood+": ("### World 2, Table II: the switches and their baselines, Redwood+",
                            "redwood+", "none"),
}  # fmt: skip
ROW_AGENTS = {"classical planner": "classical", "neural planner": "neural",
              "random switch": "random-switch", "hybrid": "hybrid",
              "oracle switch": "oracle-switch"}  # fmt: skip
FOLDERS = sorted({p.parent.name for p in RUNS})
TABLE2_FOLDERS = [f for f in FOLDERS if f in TABLES]
TABLE1 = "### Table I: the low-level planners across noise settings"
# Table I's columns with committed runs: the folder and the depth noise its runs ran under
TABLE1_COLUMNS = {"Redwood": ("val_redwood", "redwood"), "Redwood+": ("val_redwood+", "redwood+")}


def test_results_hold_runs():
    assert RUNS, "results/ holds no finished run"
    folders = set(TABLES) | {folder for folder, _ in TABLE1_COLUMNS.values()}
    assert set(FOLDERS) <= folders, "a folder that no README table check reads"
    readme = (RESULTS / "README.md").read_text()
    for folder in FOLDERS:
        assert f"`{folder}/`" in readme, f"results/README.md does not describe {folder}/"


@pytest.mark.parametrize("run", RUNS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_summary_is_what_its_records_give(run: Path):
    config = json.loads((run / "config.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    # in dataset order, as the summary bootstrapped them (workers append in finishing order)
    records = sorted(read_records(run / "episodes.jsonl"), key=lambda r: int(r["index"]))
    # a finished run on the whole dataset: every episode once, and the run's identity agrees
    assert summary["n"] == len(records) == len({r["episode_id"] for r in records})
    assert summary["episodes_requested"] is None
    for key in ("agent", "episodes_digest", "seed"):
        assert summary[key] == config[key], key
    # the config keeps what can change an episode; the summary adds settings that cannot
    assert {k: summary["env_config"][k] for k in config["env_config"]} == config["env_config"]
    metrics = summarise_records(records, n_boot=summary["n_boot"], seed=summary["seed"])
    assert set(metrics) == set(summary["metrics"])
    for name, m in metrics.items():
        assert m.to_dict() == pytest.approx(summary["metrics"][name], rel=1e-9), name


# where the tables live: README.md the headline ones, docs/results.md the rest
TABLE_DOCS = (ROOT / "README.md", ROOT / "docs" / "results.md")


def _readme_table(heading: str, first_column: str) -> list[list[str]]:
    """The rows (label, cells…; bold marks dropped) of the first table under `heading`
    (in README.md or docs/results.md, exactly one of them) whose header starts with
    `first_column`."""
    (text,) = [t for t in (p.read_text() for p in TABLE_DOCS) if heading in t]
    lines = text.split(heading, 1)[1].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first_column} |"))
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([c.strip().replace("**", "") for c in line.strip("|").split("|")])
    return rows


def _table2_rows(heading: str) -> dict[str, list[str]]:
    """A Table II of the README: {agent: its cells (Success, SPL, SPL^succ, π^n's share)};
    where a table has several switches, each hybrid row names its input in backticks
    (e.g. `rgb-d`) and is keyed "hybrid:<input>"."""
    rows = {}
    for label, *cells in _readme_table(heading, "agent"):
        agent = next(a for k, a in ROW_AGENTS.items() if label.startswith(k))
        named = re.search(r"`((?:rgb|depth|egomap)[^`]*)`", label)
        if agent == "hybrid" and named:
            agent = f"hybrid:{named.group(1)}"
        rows[agent] = [label, *cells]
    return rows


def _interval(m: dict, percent: bool) -> str:
    f = (lambda v: f"{100 * v:.1f}") if percent else (lambda v: f"{v:.3f}")
    return f"{f(m['mean'])}{' %' if percent else ''} [{f(m['lo'])}, {f(m['hi'])}]"


def _switch_input(summary: dict) -> str:
    return str(summary.get("agent_options", {}).get("switch_input", ""))


def quotes_single_run(cells: list[str], m: dict, share_too: bool, what: str) -> None:
    """A table row's cells (Success, SPL, SPL^succ, π^n's share) quote one run's metrics."""
    succ, spl, spl_succ, share = cells
    assert succ == _interval(m["success"], True), what
    assert spl == _interval(m["spl"], False), what
    assert spl_succ == f"{m['spl_succ']['mean']:.3f}", what
    if share_too:
        assert share == _interval(m["neural_share"], True), what


def _summaries(folder: str) -> list[dict]:
    return [json.loads((r / "summary.json").read_text()) for r in RUNS if r.parent.name == folder]


def _runs_of(folder: str, agent: str) -> list[dict]:
    """The folder's runs of `agent`; for the hybrid, Table II's (a switch reading RGB-D,
    not one of Table III's Egomap* variants)."""
    return [s for s in _summaries(folder) if s["agent"] == agent
            and not (agent == "hybrid" and "egomap" in _switch_input(s))]  # fmt: skip


@pytest.mark.parametrize("folder", TABLE2_FOLDERS)
def test_readme_table2_is_what_the_committed_runs_say(folder: str):
    """Every row of the folder's Table II in the README whose runs are committed quotes
    their summaries: the single runs by value and interval, the random switch as mean ± std
    over the seeds it names (all of them committed)."""
    heading, depth_noise, actuation = TABLES[folder]
    rows = _table2_rows(heading)
    checked = 0

    for agent in ("classical", "neural", "hybrid", "oracle-switch", "random-switch"):
        for s in _runs_of(folder, agent):
            assert s["n"] == 994
            assert s["env_config"]["depth_noise"] == depth_noise
            assert s["env_config"]["actuation_noise"] == actuation
    for agent in ("classical", "neural", "hybrid", "oracle-switch"):
        runs = _runs_of(folder, agent)
        if agent == "hybrid" and (len(runs) > 1 or any(k.startswith("hybrid:") for k in rows)):
            # several switches: a row per input
            for s in runs:
                key = f"hybrid:{_switch_input(s)}"
                assert key in rows, f"{folder}: no README row names the switch {key}"
                quotes_single_run(rows[key][1:], s["metrics"], True, key)
                checked += 1
            continue
        if not runs:
            continue
        (s,) = runs
        assert agent in rows, f"{folder}/{agent} is committed but its README row is missing"
        quotes_single_run(rows[agent][1:], s["metrics"], agent in ("hybrid", "oracle-switch"),
                          agent)  # fmt: skip
        checked += 1
    seeds = _runs_of(folder, "random-switch")
    if len(seeds) == 1:  # one seed so far: quoted as a single run, value and interval
        label = rows["random-switch"][0]
        assert re.search(r"\(1 seed\b", label), f"{label!r}: 1 seed committed"
        quotes_single_run(rows["random-switch"][1:], seeds[0]["metrics"], True, "random-switch")
        checked += 1
    elif seeds:
        label, succ, spl, spl_succ, share = rows["random-switch"]
        n = re.search(r"\((\d) seeds\b", label)
        assert n and int(n.group(1)) == len(seeds), f"{label!r}: {len(seeds)} seeds committed"
        assert len({s["seed"] for s in seeds}) == len(seeds)

        def mean_std(name: str, scale: float, fmt: str) -> str:
            vals = [scale * s["metrics"][name]["mean"] for s in seeds]
            return f"{statistics.mean(vals):{fmt}} ± {statistics.stdev(vals):{fmt}}"

        assert succ == mean_std("success", 100, ".1f") + " %"
        assert spl == mean_std("spl", 1, ".3f")
        assert spl_succ == mean_std("spl_succ", 1, ".3f")
        assert share == mean_std("neural_share", 100, ".1f") + " %"
        checked += 1
    assert checked, "no row of Table II has its runs in results/"


def _world(run: Path) -> int:
    """The world a run's split came from (runs made before world 2 record none: world 1)."""
    source = json.loads((run / "config.json").read_text())["source"]
    assert source.get("split") == "val", f"{run}: results/ holds val runs only"
    return int(source.get("world", 1))


@pytest.mark.parametrize("world", sorted({_world(r) for r in RUNS}))
def test_the_val_split_is_still_the_one_the_results_ran_on(world: int, tmp_path):
    """The committed runs pair with a new run only on the same episodes: each world's val
    split, built afresh by today's code, must be the dataset its runs ran on (a changed scene
    generator or episode sampler makes every result of that world stale: re-run them)."""
    from hybridnav.eval.runner import _episodes_digest
    from hybridnav.sim.episodes import load_split_episodes

    digests = {json.loads((r / "config.json").read_text())["episodes_digest"]
               for r in RUNS if _world(r) == world}  # fmt: skip
    assert len(digests) == 1, f"world {world}'s runs ran on {len(digests)} datasets"
    episodes = load_split_episodes("val", data_dir=tmp_path, world=world)
    assert len(episodes) == 994
    assert _episodes_digest(episodes) == digests.pop()


# each folder's Table III (in docs/results.md)
TABLE3 = {"val_redwood+": "### Table III: what the switch reads",
          "world2_val_redwood+": "### World 2, Table III: what the switch reads"}  # fmt: skip
# Table III's row labels (up to " (" or the end) and the switch input their runs record
TABLE3_INPUTS = {"RGB-D + proposals": "rgb-d+proposals",
                 "RGB-D + Egomap* + proposals": "rgb-d+egomap*+proposals",
                 "Egomap* + proposals": "egomap*+proposals",
                 "RGB-D": "rgb-d", "RGB-D + Egomap*": "rgb-d+egomap*", "Egomap*": "egomap*",
                 "RGB-D + proposals + clock": "rgb-d+proposals+clock"}  # fmt: skip


@pytest.mark.parametrize("folder", TABLE2_FOLDERS)
def test_readme_table3_is_what_the_committed_runs_say(folder: str):
    """Where a folder holds the Egomap* variants of the switch, README's Table III has a
    row per committed variant (and the RGB-D switch's) quoting its summary, and no row
    quotes numbers for a variant whose run is not committed."""
    hybrids = [s for s in _summaries(folder) if s["agent"] == "hybrid"]
    if not any("egomap" in _switch_input(s) for s in hybrids):
        pytest.skip(f"{folder}/ holds no Egomap* variant of the switch")
    rows = {TABLE3_INPUTS[label.split(" (")[0]]: cells
            for label, *cells in _readme_table(TABLE3[folder], "the switch reads")
            if cells[0] != "being measured"}  # being measured: its run is not committed yet
    by_input = {}
    for s in hybrids:
        assert _switch_input(s) not in by_input, f"two hybrid runs read {_switch_input(s)}"
        by_input[_switch_input(s)] = s
    assert set(rows) == set(by_input), "Table III's rows are not the committed variants"
    for switch_input, s in by_input.items():
        assert s["n"] == 994 and s["env_config"]["depth_noise"] == TABLES[folder][1]
        quotes_single_run(rows[switch_input], s["metrics"], True, switch_input)


def test_readme_table1_is_what_the_committed_runs_say():
    """Table I's cells whose runs are committed (the low-level planners with Redwood and
    Redwood+ depth noise, no actuation noise) quote their summaries: "Success [CI] / SPL"."""
    rows = {}
    for label, *cells in _readme_table(TABLE1, "agent"):
        agent = next((a for k, a in ROW_AGENTS.items() if label.startswith(k)), label)
        rows[agent] = dict(zip(["no noise", "Redwood", "Redwood+"], cells, strict=True))
    checked = 0
    for column, (folder, depth_noise) in TABLE1_COLUMNS.items():
        for agent in ("classical", "neural"):
            runs = [s for s in _summaries(folder) if s["agent"] == agent]
            if not runs:
                continue
            (s,) = runs
            assert s["n"] == 994, f"{folder}/{agent}"
            assert s["env_config"]["depth_noise"] == depth_noise, f"{folder}/{agent}"
            assert s["env_config"]["actuation_noise"] == "none", f"{folder}/{agent}"
            m = s["metrics"]
            want = f"{_interval(m['success'], True)} / {m['spl']['mean']:.3f}"
            assert rows[agent][column] == want, f"Table I, {agent}, {column}"
            checked += 1
    assert checked >= 3, "Table I's committed cells: π^n's Redwood and both Redwood+ cells"
