"""Tables from evaluation runs, laid out as the paper's: `hybridnav report RUN_DIR...`.

Each run folder (from `hybridnav evaluate`) holds ``summary.json``: the agent, the env
config (depth noise, actuation noise, camera), the seed and the metrics with 95 % bootstrap
intervals. The report groups the runs:

* Table I — low-level planners across noise settings: one row per low-level agent
  (oracle, classical, neural), one column group per noise setting;
* Table II — the hybrid against its baselines, per noise setting: classical, neural,
  random switch (mean ± std over its seeds, as the paper reports it), hybrid, oracle
  switch; Success, SPL, SPL^succ and the share of steps given to the neural planner;
* Table III — the switch's input ablation: one row per hybrid run, labelled by the input its
  switch reads (rgb-d, rgb-d+egomap*, egomap*; recorded from the weights at evaluation).

Written as Markdown (``report.md``), CSV (one file per table) and JSON (``report.json``).
Runs that do not fit a table are listed, never silently dropped.
"""

from __future__ import annotations

import csv
import json
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Run", "build_report", "load_runs", "write_report"]

LOW_LEVEL = ("oracle", "classical", "neural")
TABLE2_ORDER = ("classical", "neural", "random-switch", "hybrid", "oracle-switch")
HYBRIDS = ("hybrid",)  # its variants differ in the switch's input (agent_options)
COLUMNS = ("success", "spl", "spl_succ")
LABELS = {"success": "Success", "spl": "SPL", "spl_succ": "SPL^succ",
          "neural_share": "π^n share"}  # fmt: skip


class ReportError(ValueError):
    """A run folder that is not a finished evaluation."""


@dataclass
class Run:
    path: Path
    agent: str
    noise: str
    camera: str
    seed: int
    n: int
    metrics: dict[str, dict[str, Any]] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)

    def value(self, name: str) -> float | None:
        m = self.metrics.get(name)
        return None if m is None else m.get("mean")


def _setting(env: dict[str, Any]) -> str:
    noise = str(env.get("depth_noise", "none"))
    act = str(env.get("actuation_noise", "none"))
    return noise if act == "none" else f"{noise} + {act} actuation"


def load_runs(paths: Sequence[str | Path]) -> list[Run]:
    """The finished evaluations in `paths` (run folders, or folders of run folders)."""
    runs = []
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise ReportError(f"{p} does not exist; pass run folders of `hybridnav evaluate`")
        found = [p] if (p / "summary.json").exists() else sorted(
            q.parent for q in p.glob("*/summary.json"))  # fmt: skip
        if not found:
            raise ReportError(f"{p} holds no summary.json (is the evaluation finished? "
                              "`hybridnav evaluate` writes it at the end)")  # fmt: skip
        for run in found:
            try:
                s = json.loads((run / "summary.json").read_text())
                env = s.get("env_config", {})
                runs.append(Run(run, str(s["agent"]), _setting(env), str(env.get("camera", "?")),
                                int(s.get("seed", 0)), int(s.get("n", 0)), dict(s["metrics"]),
                                dict(s.get("agent_options", {}))))  # fmt: skip
            except (KeyError, ValueError, TypeError) as exc:
                raise ReportError(f"{run / 'summary.json'} is not an evaluation summary "
                                  f"({exc})") from None  # fmt: skip
    return runs


def _cell(run: Run, name: str) -> str:
    m = run.metrics.get(name)
    if not m or m.get("mean") is None:
        return "—"
    if m.get("lo") is None:
        return f"{100 * m['mean']:.1f}"
    return f"{100 * m['mean']:.1f} [{100 * m['lo']:.1f}, {100 * m['hi']:.1f}]"


def _mean_std(runs: list[Run], name: str) -> str:
    vals = [r.value(name) for r in runs if r.value(name) is not None]
    if not vals:
        return "—"
    if len(vals) == 1:
        return _cell(runs[0], name)
    return f"{100 * statistics.mean(vals):.1f} ± {100 * statistics.stdev(vals):.1f}"


def build_report(runs: list[Run]) -> dict[str, Any]:
    """The three tables as lists of rows (dicts of strings), plus what fitted none."""
    if len({r.camera for r in runs}) > 1:  # never pool two cameras into one cell
        for r in runs:
            if not r.noise.endswith(f"@{r.camera}"):
                r.noise = f"{r.noise} @{r.camera}"
    settings = sorted({r.noise for r in runs}, key=lambda s: (s != "none", s))
    used: set[Path] = set()

    def latest(agent: str, setting: str) -> list[Run]:
        """The runs of `agent` in `setting` (for the hybrid: a switch on first-person input;
        the Egomap* inputs are the ablation's)."""
        return [r for r in runs if r.agent == agent and r.noise == setting
                and "egomap" not in str(r.options.get("switch_input", ""))]  # fmt: skip

    t1 = []
    for agent in LOW_LEVEL:
        row: dict[str, str] = {"agent": agent}
        have = False
        for s in settings:
            rs = latest(agent, s)
            if rs:
                have = True
                used.update(r.path for r in rs)
                for m in ("success", "spl"):
                    row[f"{s}: {LABELS[m]}"] = _mean_std(rs, m)
        if have:
            t1.append(row)
    t2 = []
    for s in settings:
        for agent in TABLE2_ORDER:
            rs = latest(agent, s)
            if not rs:
                continue
            used.update(r.path for r in rs)
            row = {"noise": s, "agent": agent + (f" ({len(rs)} seeds)" if len(rs) > 1 else "")}
            for m in (*COLUMNS, "neural_share"):
                row[LABELS[m]] = _mean_std(rs, m)
            row["n"] = str(rs[0].n)
            t2.append(row)
    t3 = []
    order = {"rgb-d": 0, "rgb-d+egomap*": 1, "egomap*": 2}
    for s in settings:
        hybrids = [r for r in runs if r.noise == s and r.agent in HYBRIDS]
        for r in sorted(hybrids, key=lambda r: order.get(r.options.get("switch_input", ""), 9)):
            used.add(r.path)
            row = {"noise": s, "switch input": str(r.options.get("switch_input", "rgb-d"))}
            for m in COLUMNS:
                row[LABELS[m]] = _cell(r, m)
            t3.append(row)
    if len({row["switch input"] for row in t3}) < 2:
        t3 = []  # one variant is no ablation
    return {
        "table1": t1,
        "table2": t2,
        "table3": t3,
        "runs": [{"path": str(r.path), "agent": r.agent, "noise": r.noise, "camera": r.camera,
                  "seed": r.seed, "n": r.n} for r in runs],  # fmt: skip
        "unused": sorted(str(r.path) for r in runs if r.path not in used),
    }


def _markdown(rows: list[dict[str, str]]) -> str:
    if not rows:
        return "_no runs for this table_\n"
    cols = list(dict.fromkeys(k for r in rows for k in r))
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(r.get(c, "") for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_report(runs: list[Run], out: str | Path) -> dict[str, Path]:
    """report.md, report.json and table{1,2,3}.csv in `out`; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rep = build_report(runs)
    titles = {
        "table1": "Table I — low-level planners across noise settings (%, 95 % CI)",
        "table2": "Table II — hybrid against its baselines (%, 95 % CI; random switch: "
                  "mean ± std over seeds)",
        "table3": "Table III — the switch's input (%, 95 % CI)",
    }  # fmt: skip
    md = ["# hybridnav report", ""]
    for key, title in titles.items():
        md += [f"## {title}", "", _markdown(rep[key])]
    md += ["## Runs", ""]
    md += [f"- `{r['path']}`: {r['agent']}, {r['noise']}, camera {r['camera']}, seed "
           f"{r['seed']}, {r['n']} episodes" for r in rep["runs"]]  # fmt: skip
    if rep["unused"]:
        md += ["", "Runs in no table: " + ", ".join(f"`{u}`" for u in rep["unused"])]
    paths = {"md": out / "report.md", "json": out / "report.json"}
    paths["md"].write_text("\n".join(md) + "\n")
    paths["json"].write_text(json.dumps(rep, indent=1, ensure_ascii=False) + "\n")
    for key in ("table1", "table2", "table3"):
        p = out / f"{key}.csv"
        rows = rep[key]
        cols = list(dict.fromkeys(k for r in rows for k in r))
        with p.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            w.writeheader()
            w.writerows(rows)
        paths[key] = p
    return paths
