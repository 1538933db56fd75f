"""`hybridnav report` on real (tiny) evaluation runs."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hybridnav.cli import main
from hybridnav.eval.metrics import bootstrap_ci
from hybridnav.eval.report import ReportError, build_report, load_runs, write_report
from hybridnav.eval.runner import evaluate, read_records
from hybridnav.geometry import yaw_to_quat
from hybridnav.scenes.loaders import save_scene
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import SceneMeta
from hybridnav.sim.env import EnvConfig
from hybridnav.sim.episodes import Episode, write_dataset
from rl_scenes import write_trivial_task
from test_view import write_tiny_weights  # noqa: E402


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    dataset, scenes = write_trivial_task(root / "task", n=4)
    out = {}
    for agent in ("oracle", "classical"):
        for noise in ("none", "redwood+"):
            d = root / "runs" / f"{agent}-{noise}"
            evaluate(agent, EnvConfig(depth_noise=noise), dataset=dataset, scenes=scenes,
                     out_dir=d, progress=False, n_boot=100)  # fmt: skip
            out[(agent, noise)] = d
    return root, out


def test_tables_hold_each_runs_summary(runs, tmp_path):
    root, dirs = runs
    loaded = load_runs([root / "runs"])
    assert len(loaded) == 4
    rep = build_report(loaded)
    t1 = {row["agent"]: row for row in rep["table1"]}
    assert set(t1) == {"oracle", "classical"}
    for (agent, noise), d in dirs.items():
        s = json.loads((d / "summary.json").read_text())["metrics"]["success"]
        cell = t1[agent][f"{noise}: Success"]
        assert cell.startswith(f"{100 * s['mean']:.1f} [{100 * s['lo']:.1f}")
    # Table II lists the classical baseline per noise setting; the oracle is no baseline
    assert [(r["noise"], r["agent"]) for r in rep["table2"]] == [("none", "classical"),
                                                               ("redwood+", "classical")]
    assert rep["table3"] == [] and rep["unused"] == []
    paths = write_report(loaded, tmp_path / "rep")
    md = paths["md"].read_text()
    assert "Table I" in md and "| classical |" in md
    assert paths["table1"].read_text().splitlines()[0].startswith("agent,")
    # the empty room records no failure sites: no mode is known near any path, so the
    # failure-mode table is its header alone (and a note), not rows of "not near"
    from hybridnav.eval.report import FAILURE_COLUMNS

    assert all(r["failure_sites"] == 0 for d in dirs.values()
               for r in read_records(d / "episodes.jsonl"))  # fmt: skip
    assert rep["failure_modes"] == []
    assert paths["failure_modes"].read_text().splitlines() == [",".join(FAILURE_COLUMNS)]
    assert "no run records which failure modes lay on its path" in md


def main_report_md(tmp_path, dirs) -> str:
    assert main(["report", str(dirs[("oracle", "none")]), "--out", str(tmp_path / "r0")]) == 0
    return (tmp_path / "r0" / "report.md").read_text()


def test_report_cli_and_bad_input(runs, tmp_path, capsys):
    root, dirs = runs
    assert main(["report", str(dirs[("oracle", "none")]), str(dirs[("classical", "none")]),
                 "--out", str(tmp_path / "r"), "--spl"]) == 0  # fmt: skip
    assert "2 runs" in capsys.readouterr().out
    md = (tmp_path / "r" / "report.md").read_text()
    budget = md.split("## Where the SPL goes")[1]  # --spl: a row per run, in the order given
    rows = [r.split("|")[1:-1] for r in budget.splitlines() if r.startswith("| ")][1:]
    assert [r[0].strip() for r in rows] == [str(dirs[("oracle", "none")]),
                                            str(dirs[("classical", "none")])]  # fmt: skip
    assert "Where the SPL goes" not in main_report_md(tmp_path, dirs)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReportError, match="no summary.json"):
        load_runs([tmp_path / "empty"])
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err


def _two_room_types(root: Path, per_scene: int = 4) -> tuple[Path, Path]:
    """Two empty rooms whose metadata give them 1 and 2 rooms (as a procedural
    apartment's sidecar does), each with episodes 1 m straight ahead."""
    episodes = []
    rng = np.random.default_rng(3)
    for name, size, rooms in (("small", (3.0, 3.0), 1), ("large", (4.0, 3.5), 2)):
        scene = box_room(size).build(SceneMeta(name, extra={"n_rooms": rooms}))
        save_scene(scene, root / f"{name}.glb")
        grid = build_navgrid(scene)
        k = 0
        while k < per_scene:
            start = np.array([rng.uniform(0.5, size[0] - 0.5), 0.0,
                              rng.uniform(0.5, size[1] - 0.5)])  # fmt: skip
            yaw = rng.uniform(-math.pi, math.pi)
            goal = start + np.array([-math.sin(yaw), 0.0, -math.cos(yaw)])
            if not (0.4 < goal[0] < size[0] - 0.4 and 0.4 < goal[2] < size[1] - 0.4):
                continue
            episodes.append(Episode(f"{name}{k}", f"{name}.glb", tuple(start),
                                    tuple(yaw_to_quat(yaw)), tuple(goal),
                                    grid.geodesic_distance(start, goal), 0.2))  # fmt: skip
            k += 1
    return write_dataset(episodes, root / "rooms.json.gz"), root


@pytest.fixture(scope="module")
def trio(tmp_path_factory):
    """Classical, neural and hybrid (untrained tiny networks) on the same 8 episodes."""
    root = tmp_path_factory.mktemp("scene_types")
    dataset, scenes = _two_room_types(root)
    weights, switch = write_tiny_weights(root)
    options = {"classical": None, "neural": {"weights": str(weights)},
               "hybrid": {"weights": str(weights), "switch_weights": str(switch)}}  # fmt: skip
    dirs = {}
    for agent, opts in options.items():
        dirs[agent] = root / "runs" / agent
        evaluate(agent, EnvConfig(max_steps=40), dataset=dataset, scenes=scenes,
                 out_dir=dirs[agent], progress=False, n_boot=50, agent_options=opts)  # fmt: skip
    return dirs


def test_success_by_scene_type_against_the_episodes(trio, tmp_path):
    recs = {a: {r["episode_id"]: r for r in read_records(d / "episodes.jsonl")}
            for a, d in trio.items()}  # fmt: skip
    rep = build_report(load_runs([trio["classical"].parent]))
    rows = {r["scene type"]: r for r in rep["scene_types_numbers"]}
    assert list(rows) == ["all", "rooms: 1", "rooms: 2", "scene: small", "scene: large"]
    groups = {"all": None, "rooms: 1": "small", "rooms: 2": "large",
              "scene: small": "small", "scene: large": "large"}  # fmt: skip
    for name, prefix in groups.items():
        eps = [e for e in recs["hybrid"] if prefix is None or e.startswith(prefix)]
        s = {a: np.array([float(recs[a][e]["success"]) for e in eps]) for a in recs}
        row = rows[name]
        assert row["n"] == len(eps) == (8 if prefix is None else 4)
        for a in recs:
            assert row[a] == pytest.approx(s[a].mean())
        best = "neural" if s["neural"].mean() > s["classical"].mean() else "classical"
        assert row["best single"] == best
        diff = s["hybrid"] - s[best]
        assert row["gain"] == pytest.approx(diff.mean())
        assert (row["lo"], row["hi"]) == pytest.approx(bootstrap_ci(diff, 1000, seed=0))
        assert row["lo"] <= row["gain"] <= row["hi"]
    # the tiny networks are untrained: the classical planner walks 1 m, they do not
    assert rows["all"]["classical"] > rows["all"]["neural"]
    paths = write_report(load_runs(list(trio.values())), tmp_path)
    assert "Success by scene type" in paths["md"].read_text()
    with paths["scene_types"].open() as f:
        table = list(csv.DictReader(f))
    assert [r["scene type"] for r in table] == list(rows)
    g = rows["rooms: 2"]
    assert table[2]["gain"] == (f"{100 * g['gain']:+.1f} [{100 * g['lo']:+.1f}, "
                                f"{100 * g['hi']:+.1f}]")  # fmt: skip


def test_no_scene_type_table_without_the_three_planners(runs):
    root, _ = runs
    assert build_report(load_runs([root / "runs"]))["scene_types"] == []


def test_report_command_draws_the_pictures_of_runs_on_the_same_episodes(trio, runs, tmp_path,
                                                                         capsys):  # fmt: skip
    """`hybridnav report` with classical, neural and hybrid runs on the same episodes draws
    their paths (Fig. 4), the hybrid's rollout (Fig. 6) and its failures, linked from
    report.md; runs whose setting has none of the three get no pictures."""
    from PIL import Image

    root, _ = runs
    out = tmp_path / "rep"
    assert main(["report", str(trio["classical"].parent), str(root / "runs" / "classical-none"),
                 "--out", str(out), "--pictures", "2"]) == 0  # fmt: skip
    md = (out / "report.md").read_text()
    links = [line.split("](")[1].rstrip(")") for line in md.splitlines() if line.startswith("![")]
    trajectories = [k for k in links if "/trajectories_" in k]
    assert len(trajectories) == 2 + 2  # two settings' groups: the trio's, the classical run's
    assert any(k.endswith("rollout.png") for k in links)  # only the trio has a hybrid
    assert sum(k.endswith("rollout.png") for k in links) == 1
    for k in links:
        with Image.open(out / k) as im:
            assert im.width > 100 and im.height > 100
    assert "pictures)" in capsys.readouterr().out
    assert main(["report", str(trio["classical"].parent), "--out", str(tmp_path / "t"),
                 "--pictures", "0"]) == 0  # fmt: skip
    assert not (tmp_path / "t" / "pictures").exists()


def test_actuation_multipliers_are_different_settings(tmp_path):
    """PyRobot's full LoCoBot noise and Habitat Challenge 2020's ×0.5 are never pooled: each
    multiplier is its own column of Table I and its own row group of Table II."""
    dataset, scenes = write_trivial_task(tmp_path / "task", n=2)
    dirs = {}
    for agent in ("oracle", "classical"):
        for mult in (0.5, 1.0):
            dirs[agent, mult] = tmp_path / "runs" / f"{agent}-{mult}"
            evaluate(agent, EnvConfig(actuation_noise="locobot", actuation_noise_multiplier=mult),
                     dataset=dataset, scenes=scenes, out_dir=dirs[agent, mult], progress=False,
                     n_boot=50)  # fmt: skip
    rep = build_report(load_runs([tmp_path / "runs"]))
    label = {0.5: "none + locobot×0.5 actuation", 1.0: "none + locobot actuation"}
    t1 = {row["agent"]: row for row in rep["table1"]}
    for (agent, mult), d in dirs.items():
        s = json.loads((d / "summary.json").read_text())["metrics"]["spl"]
        assert t1[agent][f"{label[mult]}: SPL"].startswith(f"{100 * s['mean']:.1f} [")
    assert sorted((r["noise"], r["agent"]) for r in rep["table2"]) == [
        (label[1.0], "classical"), (label[0.5], "classical")]
    assert rep["unused"] == []


def test_paired_table_and_variants_against_the_records(trio, tmp_path, capsys):
    """Table II, paired: each switch minus each planner, per episode, from the records;
    a random switch's seeds are one row (averaged per episode), two oracle switches with
    different margins are two rows labelled by the margin, never pooled as seeds."""
    root = trio["classical"].parent.parent
    weights = root / "neural.pt"
    extra = {}
    for name, agent, opts, seed in (("r0", "random-switch", {}, 0), ("r1", "random-switch", {}, 1),
                                    ("o", "oracle-switch", {}, 0),
                                    ("o1", "oracle-switch", {"oracle_margin": 0.1},
                                     0)):  # fmt: skip
        extra[name] = tmp_path / name
        evaluate(agent, EnvConfig(max_steps=40), dataset=root / "rooms.json.gz", scenes=root,
                 out_dir=extra[name], progress=False, n_boot=50, seed=seed,
                 agent_options={"weights": str(weights), "seed": seed, **opts})  # fmt: skip
    rep = build_report(load_runs([*trio.values(), *extra.values()]))
    t2 = [r["agent"] for r in rep["table2"]]
    assert "random-switch (2 seeds)" in t2
    o0, o1 = "oracle-switch (oracle_margin=default)", "oracle-switch (oracle_margin=0.1)"
    assert o0 in t2 and o1 in t2
    rows = {(r["switch"], r["minus"]): r for r in rep["table2_paired_numbers"]}
    rnd = "random-switch (2 seeds)"
    others = ("hybrid", o0, o1)
    assert set(rows) == ({(s, m) for s in (rnd, *others) for m in ("classical", "neural")}
                         | {(s, rnd) for s in others})  # the random switch is not its own baseline
    recs = {k: {r["episode_id"]: r for r in read_records(d / "episodes.jsonl")}
            for k, d in {**trio, **extra}.items()}  # fmt: skip
    eps = sorted(recs["classical"], key=lambda e: recs["classical"][e]["index"])
    minus_runs = {"classical": ["classical"], "neural": ["neural"], rnd: ["r0", "r1"]}
    verdicts = {v["switch"]: v for v in rep["verdicts"]}
    assert set(verdicts) == set(others)  # the random switch gets no verdict of its own
    words = {c.split(" (")[0] for v in verdicts.values() for k, c in v.items()
             if " vs " in k}  # fmt: skip
    assert words <= {"above", "level", "below"} and len(verdicts["hybrid"]) == 2 + 6
    for switch, runs_of in (("hybrid", ["hybrid"]), (rnd, ["r0", "r1"]),
                            ("oracle-switch (oracle_margin=0.1)", ["o1"])):  # fmt: skip
        for minus in ("classical", "neural", rnd):
            if switch == rnd and minus == rnd:
                continue
            row = rows[switch, minus]
            assert row["n"] == 8
            for m in ("success", "spl"):
                # seeds averaged per episode on both sides: each agent's expected score there
                d = np.array([np.mean([float(recs[k][e][m]) for k in runs_of])
                              - np.mean([float(recs[k][e][m]) for k in minus_runs[minus]])
                              for e in eps])  # fmt: skip
                assert row[m]["mean"] == pytest.approx(d.mean())
                lo, hi = bootstrap_ci(d, 1000, seed=0)
                assert (row[m]["lo"], row[m]["hi"]) == pytest.approx((lo, hi))
                if switch != rnd:  # the verdict: the interval's side of 0, in words
                    word = "above" if lo > 0 else "below" if hi < 0 else "level"
                    label = {"success": "Success", "spl": "SPL"}[m]
                    cell = verdicts[switch][f"{label} vs {minus.split(' (')[0]}"]
                    assert cell == f"{word} ({100 * d.mean():+.1f})"
                assert row[m]["better"] == int((d > 1e-6).sum())
                assert row[m]["worse"] == int((d < -1e-6).sum())
    # when each switch trusts π^n: its share of the decisions per window of steps (the
    # step limit 40 in 10 windows of 4), seeds pooled, from the records' decisions
    prof = {r["switch"]: r["windows"] for r in rep["handover_numbers"]}
    assert set(prof) == {s for s, _ in rows}
    for switch, runs_of in (("hybrid", ["hybrid"]), ("random-switch (2 seeds)", ["r0", "r1"])):
        decisions = [recs[k][e]["decisions"] for k in runs_of for e in eps]
        assert max(map(len, decisions)) > 4  # more than one window to compare
        for w in prof[switch]:
            window = "".join(d[w["from"] : w["to"] + 1] for d in decisions)
            assert w["to"] - w["from"] == 3 and w["steps"] == len(window) > 0
            assert w["neural_share"] == pytest.approx(window.count("1") / len(window))
        assert sum(w["steps"] for w in prof[switch]) == sum(map(len, decisions))
    paths = write_report(load_runs([*trio.values(), *extra.values()]), tmp_path / "rep")
    assert "Table II, paired" in paths["md"].read_text()
    assert "When each switch trusts" in paths["md"].read_text()
    with paths["handover"].open() as f:
        assert len(list(csv.DictReader(f))) == 4
    from PIL import Image

    from hybridnav.eval.curves import COLOURS

    assert "](handover.png)" in paths["md"].read_text()
    pic = np.asarray(Image.open(paths["handover_png"]).convert("RGB"))
    for colour in COLOURS[:4]:  # a line (and legend) per switch row
        assert (pic == colour).all(axis=-1).sum() > 50, colour
    with paths["table2_paired"].open() as f:
        assert len(list(csv.DictReader(f))) == 11
    assert paths["md"].read_text().index("## Verdict") < paths["md"].read_text().index("## Table I")
    # the command prints the verdicts: the paired table in words, a line per switch
    assert main(["report", *map(str, [*trio.values(), *extra.values()]),
                 "--out", str(tmp_path / "rep2")]) == 0  # fmt: skip
    out = capsys.readouterr().out
    v = verdicts["hybrid"]
    assert f"  hybrid ({v['noise']}): Success vs classical {v['Success vs classical']}" in out


def test_partial_reports_an_unfinished_run_over_the_episodes_it_holds(trio, tmp_path, capsys):
    """An evaluation still going (config and some records, no summary): refused by default,
    with --partial summarised from its records as the runner would, and paired with a
    finished planner on the episodes both hold; a half-written last line is ignored."""
    import shutil

    from hybridnav.eval.metrics import aggregate

    unfinished = tmp_path / "hybrid"
    shutil.copytree(trio["hybrid"], unfinished)
    (unfinished / "summary.json").unlink()
    lines = (unfinished / "episodes.jsonl").read_text().splitlines(keepends=True)
    (unfinished / "episodes.jsonl").write_text("".join(lines[:5]) + lines[5][:20])
    with pytest.raises(ReportError, match="--partial"):
        load_runs([unfinished])
    runs = load_runs([trio["classical"], unfinished], partial=True)
    part = next(r for r in runs if r.agent == "hybrid")
    kept = [json.loads(x) for x in lines[:5]]
    assert part.summary["partial"] and part.n == 5
    want = aggregate(kept, n_boot=1000, seed=0)["success"]
    assert part.metrics["success"]["mean"] == pytest.approx(want.mean)
    assert (part.metrics["success"]["lo"], part.metrics["success"]["hi"]) == pytest.approx(
        (want.lo, want.hi))
    rep = build_report(runs)
    assert {r["agent"]: r["n"] for r in rep["table2"]}["hybrid"] == "5 (partial)"
    paired = rep["table2_paired_numbers"]
    assert [(r["switch"], r["minus"], r["n"]) for r in paired] == [("hybrid", "classical", 5)]
    assert main(["report", str(trio["classical"]), str(unfinished), "--partial",
                 "--pictures", "0", "--out", str(tmp_path / "rep")]) == 0  # fmt: skip
    assert "unfinished" in (tmp_path / "rep" / "report.md").read_text()


def test_table3_rows_are_the_switch_inputs_from_their_records(trio, tmp_path):
    """Table III: one row per switch input, first-person alone, beside Egomap*, Egomap*
    alone; two switches on one input are two rows named by their weights; each row's
    numbers are its records' means, with n."""
    import dataclasses

    import torch

    from hybridnav.planners.hybrid import switch_model_from
    from hybridnav.planners.neural.weights import load_weights, save_weights

    root = trio["classical"].parent.parent
    neural, info = load_weights(root / "neural.pt")
    meta = {"camera": info["camera"], "env": {"max_depth": 10.0}}
    dirs = {"depth": trio["hybrid"]}
    torch.manual_seed(1)
    # (name, policy change, the decision its head is pinned to: 1 = π^n, 0 = π^c, None
    # untouched), so that the paired columns have differences to check
    for name, change, pin in (("depth-b", {}, 1), ("depth+egomap", {"egomap": True}, None),
                              ("egomap", {"egomap": True, "depth": False}, 0)):  # fmt: skip
        cfg = dataclasses.replace(neural.config, **change)
        model = switch_model_from(neural, cfg)
        if pin is not None:
            with torch.no_grad():
                model.actor[2].bias.copy_(torch.tensor([-20.0, 20.0][:: 1 if pin else -1]))
        switch = save_weights(model, tmp_path / f"{name}.pt", **meta)
        dirs[name] = tmp_path / name
        evaluate("hybrid", EnvConfig(max_steps=40), dataset=root / "rooms.json.gz", scenes=root,
                 out_dir=dirs[name], progress=False, n_boot=50,
                 agent_options={"weights": str(root / "neural.pt"),
                                "switch_weights": str(switch)})  # fmt: skip
    rep = build_report(load_runs([trio["classical"], *dirs.values()]))
    t3 = rep["table3"]
    assert [r["switch input"] for r in t3] == ["depth · switch_weights=switch.pt",
                                               "depth · switch_weights=depth-b.pt",
                                               "depth+egomap*", "egomap*"]  # fmt: skip
    for row, name in zip(t3, ("depth", "depth-b", "depth+egomap", "egomap"), strict=True):
        recs = read_records(dirs[name] / "episodes.jsonl")
        assert row["n"] == str(len(recs)) == "8"
        for m, col in (("success", "Success"), ("spl", "SPL"), ("neural_share", "π^n share")):
            mean = 100 * np.mean([float(r[m]) for r in recs])
            assert row[col].startswith(f"{mean:.1f} ["), (name, col)
    # each row minus the first, paired on the episodes, from the records
    first = {r["episode_id"]: r for r in read_records(dirs["depth"] / "episodes.jsonl")}
    assert t3[0]["ΔSPL vs first"] == ""
    for row, name in zip(t3[1:], ("depth-b", "depth+egomap", "egomap"), strict=True):
        recs = read_records(dirs[name] / "episodes.jsonl")
        for m, col in (("success", "ΔSuccess vs first"), ("spl", "ΔSPL vs first")):
            d = np.array([float(r[m]) - float(first[r["episode_id"]][m]) for r in recs])
            lo, hi = bootstrap_ci(d[np.argsort([r["index"] for r in recs])], 1000, seed=0)
            assert row[col] == f"{100 * d.mean():+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"
    assert {t3[1]["π^n share"], t3[3]["π^n share"]} == {"100.0 [100.0, 100.0]", "0.0 [0.0, 0.0]"}
    assert t3[1]["ΔSPL vs first"] != t3[3]["ΔSPL vs first"]
    # one input is no ablation
    assert build_report(load_runs([dirs["depth"], dirs["depth-b"]]))["table3"] == []


def test_two_variants_of_an_agent_are_two_rows_and_paired_against_the_first(trio, tmp_path):
    """Two π^n weights files are two rows of Table I, each with its own run's numbers,
    never one mean ± std as if they were seeds; "Variants, paired" gives a second switch
    (here one pinned to the classical planner) minus the first, per episode, from the
    records."""
    import torch

    from hybridnav.planners.hybrid import switch_model_from
    from hybridnav.planners.neural.weights import load_weights, save_weights

    root = trio["classical"].parent.parent
    neural, info = load_weights(root / "neural.pt")
    meta = {"camera": info["camera"], "env": {"max_depth": 10.0}}
    pinned = switch_model_from(neural)
    with torch.no_grad():  # always the classical planner
        pinned.actor[2].bias.copy_(torch.tensor([20.0, -20.0]))
    with torch.no_grad():  # a second π^n that never stops
        neural.actor[2].bias[0] = -20.0
    files = {"neural-b": save_weights(neural, tmp_path / "neural-b.pt", **meta),
             "pinned": save_weights(pinned, tmp_path / "pinned.pt", **meta)}  # fmt: skip
    dirs = {}
    for name, agent, opts in (("neural-b", "neural", {"weights": str(files["neural-b"])}),
                              ("pinned", "hybrid", {"weights": str(root / "neural.pt"),
                                                    "switch_weights": str(files["pinned"])})):
        dirs[name] = tmp_path / name
        evaluate(agent, EnvConfig(max_steps=40), dataset=root / "rooms.json.gz", scenes=root,
                 out_dir=dirs[name], progress=False, n_boot=50, agent_options=opts)  # fmt: skip
    runs = load_runs([trio["classical"], trio["neural"], dirs["neural-b"], trio["hybrid"],
                      dirs["pinned"]])  # fmt: skip
    rep = build_report(runs)
    t1 = {row["agent"]: row for row in rep["table1"]}
    assert set(t1) == {"classical", "neural (weights=neural.pt)", "neural (weights=neural-b.pt)"}
    for label, d in (("neural (weights=neural.pt)", trio["neural"]),
                     ("neural (weights=neural-b.pt)", dirs["neural-b"])):  # fmt: skip
        s = json.loads((d / "summary.json").read_text())["metrics"]["success"]
        assert t1[label]["none: Success"] == f"{100 * s['mean']:.1f} [{100 * s['lo']:.1f}, " \
                                             f"{100 * s['hi']:.1f}]"
    rows = {(r["variant"], r["minus"]): r for r in rep["variants_paired_numbers"]}
    hy = ("hybrid (switch_weights=pinned.pt)", "hybrid (switch_weights=switch.pt)")
    ne = ("neural (weights=neural-b.pt)", "neural (weights=neural.pt)")
    assert set(rows) == {hy, ne}  # the classical planner has one variant: no row
    recs = {k: {r["episode_id"]: r for r in read_records(d / "episodes.jsonl")}
            for k, d in (("first", trio["hybrid"]), ("pinned", dirs["pinned"]))}  # fmt: skip
    eps = sorted(recs["first"], key=lambda e: recs["first"][e]["index"])
    assert rows[hy]["n"] == len(eps) == 8
    for m in ("success", "spl"):
        d = np.array([float(recs["pinned"][e][m]) - float(recs["first"][e][m]) for e in eps])
        row = rows[hy][m]
        assert row["mean"] == pytest.approx(d.mean())
        assert (row["lo"], row["hi"]) == pytest.approx(bootstrap_ci(d, 1000, seed=0))
        assert (row["better"], row["worse"]) == (int((d > 1e-6).sum()), int((d < -1e-6).sum()))
    assert any(rows[hy][m]["better"] + rows[hy][m]["worse"] for m in ("success", "spl"))
    paths = write_report(runs, tmp_path / "rep")
    assert "Variants, paired" in paths["md"].read_text()
    with paths["variants_paired"].open() as f:
        assert sorted(r["variant"] for r in csv.DictReader(f)) == sorted([hy[0], ne[0]])
