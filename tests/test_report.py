"""`hybridnav report` on real (tiny) evaluation runs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from hybridnav.cli import main
from hybridnav.eval.report import ReportError, build_report, load_runs, write_report
from hybridnav.eval.runner import evaluate
from hybridnav.sim.env import EnvConfig

sys.path.insert(0, str(Path(__file__).parent))
from rl_scenes import write_trivial_task  # noqa: E402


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


def test_report_cli_and_bad_input(runs, tmp_path, capsys):
    root, dirs = runs
    assert main(["report", str(dirs[("oracle", "none")]), str(dirs[("classical", "none")]),
                 "--out", str(tmp_path / "r")]) == 0  # fmt: skip
    assert "2 runs" in capsys.readouterr().out
    assert (tmp_path / "r" / "report.md").exists()
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReportError, match="no summary.json"):
        load_runs([tmp_path / "empty"])
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
