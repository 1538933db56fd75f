"""Tables from evaluation runs, laid out as the paper's: `hybridnav report RUN_DIR...`.

Each run folder (from `hybridnav evaluate`) holds ``summary.json``: the agent, the env
config (depth noise, actuation noise, camera), the seed and the metrics with 95 % bootstrap
intervals. The report groups the runs:

* Table I — low-level planners across noise settings: one row per low-level agent
  (oracle, classical, neural) and variant (two weights files are two rows, never pooled as
  seeds), one column group per noise setting;
* Table II — the hybrid against its baselines, per noise setting: classical, neural,
  random switch (mean ± std over its seeds, as the paper reports it), hybrid, oracle
  switch; Success, SPL, SPL^succ and the share of steps given to the neural planner;
* Table III — the switch's input ablation: one row per hybrid variant, labelled by the input
  its switch reads (rgb-d, rgb-d+egomap*, egomap*, in that order; recorded from the weights
  at evaluation) and, where two switches read the same input, by their weights; Success,
  SPL, SPL^succ, π^n's share of the steps and n;
* Table II, paired — each switch (hybrid variants, random switch, oracle switch) minus each
  low-level planner on the same episodes, and each switch but the random one minus the
  random switch: the mean per-episode difference in Success and
  SPL with a paired 95 % bootstrap interval, and how many episodes it did better or worse.
  Table II's intervals overlap when two agents solve mostly the same episodes; the paired
  one says whether a switch is really above a planner. A random switch's seeds are averaged
  per episode first (its expected score there);
* verdict — the paired table in words, first in ``report.md``: per switch (but the random
  one) whether it is above, level with or below each baseline in Success and SPL (above /
  below where the paired interval excludes 0);
* variants, paired — where one agent ran as several variants (two π^n weights files, two
  temperatures, two switches) in a setting: each minus the first one given, per episode,
  with a paired 95 % bootstrap interval;
* success by scene type — where a hybrid, the classical and the neural planner ran on the
  same episodes in one setting: per scene type the Success of each and the hybrid's gain
  over the best single planner of that type, with a 95 % bootstrap interval paired over
  episodes. Procedural scenes have no type beyond their layout, so a type is the number of
  rooms (from the scene's sidecar metadata; "rooms: ?" for scans without it), and each
  scene is a row of its own too;
* who fails where — per setting, agent and failure mode (`failure_mode_table`): Success,
  SPL and collisions per episode over the episodes whose path passed a site of the mode
  and over the others, the collisions at the mode's sites, and each planner and switch
  against the planners on the episodes where the mode lay on the way.

Written as Markdown (``report.md``), CSV (one file per table) and JSON (``report.json``).
Runs that do not fit a table are listed, never silently dropped.
"""

from __future__ import annotations

import csv
import json
import statistics
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hybridnav.scenes.failure_modes import MODES
from hybridnav.sim.actuation import format_multiplier

__all__ = ["FAILURE_COLUMNS", "Run", "build_report", "failure_mode_table", "load_runs",
           "paired_differences", "scene_rooms", "scene_type_gains", "write_report"]  # fmt: skip

LOW_LEVEL = ("oracle", "classical", "neural")
TABLE2_ORDER = ("classical", "neural", "random-switch", "fallback-switch", "hybrid",
                "oracle-switch")  # fmt: skip
HYBRIDS = ("hybrid",)  # its variants differ in the switch's input (agent_options)
SWITCHES = ("hybrid", "random-switch", "fallback-switch", "oracle-switch")
SPL_TIE = 1e-6  # per-episode SPL differences below this count as neither better nor worse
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
    summary: dict[str, Any] = field(default_factory=dict, repr=False)

    def value(self, name: str) -> float | None:
        m = self.metrics.get(name)
        return None if m is None else m.get("mean")


def camera_label(camera: Any) -> str:
    """A run's camera for tables: a preset's name, or a robot's own as WxH@HFOV."""
    if isinstance(camera, dict):
        try:
            return f"{int(camera['width'])}x{int(camera['height'])}@{float(camera['hfov_deg']):g}°"
        except (KeyError, TypeError, ValueError):
            return "?"
    return str(camera)


def _setting(env: dict[str, Any]) -> str:
    """The noise setting, the key runs are grouped by: a scaled actuation noise (Habitat
    Challenge 2020's ×0.5) is another setting than PyRobot's full one."""
    noise = str(env.get("depth_noise", "none"))
    act = str(env.get("actuation_noise", "none"))
    if act == "none":
        return noise
    mult = float(env.get("actuation_noise_multiplier", 1.0))
    if mult != 1.0:
        act += "×" + format_multiplier(mult)
    return f"{noise} + {act} actuation"


def _unfinished(folder: Path) -> bool:
    """An evaluation that has started (config and records) but not written its summary."""
    return ((folder / "config.json").is_file() and (folder / "episodes.jsonl").is_file()
            and not (folder / "summary.json").exists())  # fmt: skip


def load_runs(paths: Sequence[str | Path], partial: bool = False) -> list[Run]:
    """The finished evaluations in `paths` (run folders, or folders of run folders); with
    `partial`, also the unfinished ones, summarised from the records they hold so far
    (`Run.summary["partial"]` is then True and `Run.n` counts those records)."""
    runs = []
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise ReportError(f"{p} does not exist; pass run folders of `hybridnav evaluate`")
        found = [p] if (p / "summary.json").exists() else sorted(
            q.parent for q in p.glob("*/summary.json"))  # fmt: skip
        if partial:
            started = [p] if _unfinished(p) else sorted(
                q.parent for q in p.glob("*/episodes.jsonl") if _unfinished(q.parent))  # fmt: skip
            found = sorted({*found, *started})
        if not found:
            raise ReportError(f"{p} holds no summary.json (is the evaluation finished? "
                              "`hybridnav evaluate` writes it at the end; --partial reports "
                              "on the episodes an unfinished one has recorded)")  # fmt: skip
        for run in found:
            if not (run / "summary.json").exists():
                runs.append(_partial_run(run))
                continue
            try:
                s = json.loads((run / "summary.json").read_text())
                env = s.get("env_config", {})
                cam = camera_label(env.get("camera", "?"))
                runs.append(Run(run, str(s["agent"]), _setting(env), cam, int(s.get("seed", 0)),
                                int(s.get("n", 0)), dict(s["metrics"]),
                                dict(s.get("agent_options", {})), s))  # fmt: skip
            except (KeyError, ValueError, TypeError) as exc:
                raise ReportError(f"{run / 'summary.json'} is not an evaluation summary "
                                  f"({exc})") from None  # fmt: skip
    return runs


def _partial_run(run: Path, n_boot: int = 1000) -> Run:
    """An unfinished evaluation as a Run: its config.json and the records so far (read
    only: the evaluation may still be appending), summarised as the runner would."""
    from hybridnav.eval.runner import RECORDS_FILE, read_records, summarise_records

    try:
        c = json.loads((run / "config.json").read_text())
        agent, env, seed = str(c["agent"]), dict(c["env_config"]), int(c.get("seed", 0))
        options, source = dict(c.get("agent_options", {})), dict(c.get("source", {}))
        digest = c.get("episodes_digest")
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise ReportError(f"{run / 'config.json'} is not an evaluation's config ({exc})") from None
    try:
        by_id: dict[str, dict[str, Any]] = {}
        for rec in read_records(run / RECORDS_FILE):
            by_id.setdefault(str(rec["episode_id"]), rec)
    except ValueError as exc:
        raise ReportError(str(exc)) from None
    records = sorted(by_id.values(), key=lambda r: int(r["index"]))
    if not records:
        raise ReportError(f"{run} has recorded no episode yet; nothing to report")
    metrics = {
        k: m.to_dict() for k, m in summarise_records(records, n_boot=n_boot, seed=seed).items()
    }
    summary = {"agent": agent, "agent_options": options, **source, "episodes_digest": digest,
               "env_config": env, "seed": seed, "n": len(records), "metrics": metrics,
               "partial": True}  # fmt: skip
    return Run(run, agent, _setting(env), camera_label(env.get("camera", "?")), seed, len(records),
               metrics, options, summary)  # fmt: skip


def _partial(runs: Sequence[Run]) -> bool:
    return any(r.summary.get("partial") for r in runs)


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
    for agent in LOW_LEVEL:  # a row per variant: two weights of π^n are two rows, not seeds
        for label, group in variants([r for r in runs if r.agent == agent]):
            row: dict[str, str] = {"agent": label}
            for s in settings:
                rs = [r for r in group if r.noise == s]
                if rs:
                    used.update(r.path for r in rs)
                    for m in ("success", "spl"):
                        row[f"{s}: {LABELS[m]}"] = _mean_std(rs, m)
            t1.append(row)
    t2 = []
    for s in settings:
        for agent in TABLE2_ORDER:
            for label, rs in variants(latest(agent, s)):
                used.update(r.path for r in rs)
                row = {"noise": s, "agent": label + (f" ({len(rs)} seeds)" if len(rs) > 1 else "")}
                for m in (*COLUMNS, "neural_share"):
                    row[LABELS[m]] = _mean_std(rs, m)
                row["n"] = str(rs[0].n) + (" (partial)" if _partial(rs) else "")
                t2.append(row)
    t3 = _table3(runs, settings)
    used.update(r.path for r in runs if r.agent in HYBRIDS and t3)
    scenes, scene_numbers, scene_used = _scene_table(runs, settings, latest)
    used |= scene_used
    paired, paired_numbers, paired_used = _paired_table(runs, settings)
    used |= paired_used
    handover, handover_numbers, handover_used = _handover_table(runs, settings)
    used |= handover_used
    by_variant, by_variant_numbers = _variants_paired(runs, settings)
    failures, failure_numbers = failure_mode_table(runs, settings)
    return {
        "table1": t1,
        "table2": t2,
        "verdicts": _verdicts(paired_numbers),
        "table2_paired": paired,
        "table2_paired_numbers": paired_numbers,
        "handover": handover,
        "handover_numbers": handover_numbers,
        "table3": t3,
        "variants_paired": by_variant,
        "variants_paired_numbers": by_variant_numbers,
        "scene_types": scenes,
        "scene_types_numbers": scene_numbers,
        "failure_modes": failures,
        "failure_modes_numbers": failure_numbers,
        "runs": [{"path": str(r.path), "agent": r.agent, "noise": r.noise, "camera": r.camera,
                  "seed": r.seed, "n": r.n, "partial": bool(r.summary.get("partial"))}
                 for r in runs],  # fmt: skip
        "unused": sorted(str(r.path) for r in runs if r.path not in used),
    }


# -- success by scene type ------------------------------------------------------------------


_INPUT_ORDER = {"rgb-d": 0, "rgb-d+egomap*": 1, "egomap*": 2}  # the paper's Table III rows


def _switch_input(run: Run) -> str:
    """The input a hybrid run's switch read (recorded at evaluation from its weights; a run
    of the default weights records none: the shipped switch, first-person RGB-D)."""
    return str(run.options.get("switch_input", "rgb-d"))


def _table3(runs: Sequence[Run], settings: Sequence[str]) -> list[dict[str, str]]:
    """Table III: a row per hybrid variant, the paper's three inputs first (the extras a
    switch also reads, such as "+proposals", do not change its place), seeds pooled; where
    two variants read the same input, the options that tell them apart join the label.
    Empty unless at least two inputs were evaluated: one input is no ablation."""
    rows = []
    for s in settings:
        by_input: dict[str, list[Run]] = {}
        for r in runs:
            if r.noise == s and r.agent in HYBRIDS:
                by_input.setdefault(_switch_input(r), []).append(r)

        def place(name: str) -> tuple[int, str]:
            # first-person alone, then beside Egomap*, then Egomap* alone (the paper's rows)
            base = name.replace("+proposals", "")
            return _INPUT_ORDER.get(base, ("egomap*" in base) + base.startswith("egomap*")), name

        first: list[Run] = []
        for switch_input in sorted(by_input, key=place):
            for label, rs in variants(by_input[switch_input]):
                row = {"noise": s, "switch input": switch_input}
                if label != rs[0].agent:  # which of the runs on this input
                    row["switch input"] += " · " + label.partition(" (")[2].rstrip(")")
                for m in (*COLUMNS, "neural_share"):
                    row[LABELS[m]] = _mean_std(rs, m)
                row["n"] = str(rs[0].n) + (" (partial)" if _partial(rs) else "")
                row.update(_against_first(rs, first))
                first = first or rs
                rows.append(row)
    if len({_switch_input(r) for r in runs if r.agent in HYBRIDS}) < 2:
        return []
    return rows


def _against_first(runs: list[Run], first: list[Run]) -> dict[str, str]:
    """Table III's paired columns: this switch minus the first row's (one run) on the same
    episodes, as Table II, paired; blank in the first row, "—" where they share none."""
    cols = {f"Δ{LABELS[m]} vs first": "" for m in ("success", "spl")}
    if not first:
        return cols
    same = {r.summary.get("episodes_digest") for r in (*runs, *first)}
    res = paired_differences(runs, first[0]) if len(first) == 1 and len(same) == 1 else None
    for m in ("success", "spl"):
        d = None if res is None else res[m]
        cols[f"Δ{LABELS[m]} vs first"] = "—" if d is None else (
            f"{100 * d['mean']:+.1f} [{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}]")
    return cols


# The options that tell two variants of an agent apart in a label, most telling first; the
# seed never does (runs that differ only in it are seeds of one variant).
_LABEL_KEYS = ("switch_input", "oracle_margin", "oracle_sticky", "fallback_after",
               "fallback_beyond", "deterministic", "temperature", "switch_weights",
               "weights")  # fmt: skip


def _variant_key(run: Run) -> str:
    """The options but the seed; a weights file by its digest where the run has one (the
    same weights under two paths are one variant)."""
    o = run.options
    keep = {k: v for k, v in o.items() if k != "seed" and f"{k}_sha256" not in o}
    return json.dumps(keep, sort_keys=True, default=str)


def _short(value: Any) -> str:
    if value is None:
        return "default"  # an option a variant was not given
    if isinstance(value, float):
        return f"{value:g}"
    text = str(value)
    if "/" in text or text.endswith(".pt"):
        path = Path(text)
        return f"{path.parent.name}/{path.name}" if path.name == "weights.pt" else path.name
    return text


def variants(runs: Sequence[Run]) -> list[tuple[str, list[Run]]]:
    """Runs of one agent grouped into variants (the same options but the seed), each with
    a label: the agent's name, plus as few of the options that differ between its variants
    as tell them apart (e.g. ``oracle-switch (margin=0.05, sticky=True)``)."""
    groups: dict[str, list[Run]] = {}
    for r in sorted(runs, key=lambda r: r.seed):
        groups.setdefault(_variant_key(r), []).append(r)
    members = list(groups.values())
    if not members:
        return []
    agent = members[0][0].agent
    if len(members) == 1:
        return [(agent, members[0])]
    keys = sorted({k for g in members for k in g[0].options if k != "seed"
                   and not k.endswith("_sha256")},
                  key=lambda k: (_LABEL_KEYS.index(k) if k in _LABEL_KEYS else 99, k))  # fmt: skip
    differing = [k for k in keys if len({_short(g[0].options.get(k)) for g in members}) > 1]
    chosen: list[str] = []
    for k in differing:
        chosen.append(k)
        labels = {tuple(_short(g[0].options.get(c)) for c in chosen) for g in members}
        if len(labels) == len(members):
            break
    out = []
    for g in members:
        bits = [f"{k}={_short(g[0].options.get(k))}" for k in chosen]
        out.append((f"{agent} ({', '.join(bits)})" if bits else agent, g))
    return out


def _scenes_root(summary: dict[str, Any]) -> Path | None:
    """Where a run's scene files lie: its --scenes, or the default split's cache."""
    if summary.get("scenes"):
        return Path(summary["scenes"])
    if summary.get("split"):
        from hybridnav.sim.episodes import default_data_dir

        return default_data_dir() / "splits" / f"{summary['split']}-seed0" / "scenes"
    return None


def scene_rooms(scene_id: str, scenes_root: Path | None) -> int | None:
    """The number of rooms of a scene, from its sidecar metadata (None: not known)."""
    if scenes_root is None or not scenes_root.is_dir():
        return None
    from hybridnav.scenes.loaders import sidecar_path
    from hybridnav.sim.episodes import resolve_scene_id

    try:
        side = sidecar_path(resolve_scene_id(scene_id, scenes_root))
        n = json.loads(side.read_text())["meta"]["extra"]["n_rooms"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return int(n)


def _records(run: Run) -> dict[str, dict[str, Any]]:
    from hybridnav.eval.runner import RECORDS_FILE, read_records

    return {str(r["episode_id"]): r for r in read_records(run.path / RECORDS_FILE)}


def scene_type_gains(
    classical: Run, neural: Run, hybrid: Run, n_boot: int = 1000, seed: int = 0
) -> list[dict[str, Any]]:
    """Per scene type ("all", "rooms: N", "scene: ID") over the episodes all three runs
    hold: n, the Success of each, the best single planner of that type (classical on a
    tie) and the hybrid's gain over it, the mean of the per-episode differences
    S_hybrid - S_best with a paired percentile-bootstrap interval [lo, hi] (fractions)."""
    from hybridnav.eval.metrics import bootstrap_ci

    recs = {"classical": _records(classical), "neural": _records(neural),
            "hybrid": _records(hybrid)}  # fmt: skip
    common = sorted(set(recs["classical"]) & set(recs["neural"]) & set(recs["hybrid"]),
                    key=lambda e: int(recs["hybrid"][e]["index"]))  # fmt: skip
    root = _scenes_root(hybrid.summary)
    rooms: dict[str, int | None] = {}
    groups: dict[str, list[str]] = {"all": list(common)}
    by_rooms: dict[int | None, list[str]] = {}
    for e in common:
        sid = str(recs["hybrid"][e]["scene_id"])
        if sid not in rooms:
            rooms[sid] = scene_rooms(sid, root)
        by_rooms.setdefault(rooms[sid], []).append(e)
    for n in sorted(by_rooms, key=lambda n: (n is None, n or 0)):
        groups[f"rooms: {'?' if n is None else n}"] = by_rooms[n]
    for e in common:
        groups.setdefault(f"scene: {Path(str(recs['hybrid'][e]['scene_id'])).stem}", []).append(e)
    out = []
    for name, eps in groups.items():
        if not eps:
            continue
        succ = {a: np.array([float(bool(recs[a][e]["success"])) for e in eps])
                for a in recs}  # fmt: skip
        best = "neural" if succ["neural"].mean() > succ["classical"].mean() else "classical"
        diff = succ["hybrid"] - succ[best]
        lo, hi = bootstrap_ci(diff, n_boot=n_boot, seed=seed)
        row: dict[str, Any] = {"scene type": name, "n": len(eps)}
        row.update({a: float(v.mean()) for a, v in succ.items()})
        row.update({"best single": best, "gain": float(diff.mean()), "lo": lo, "hi": hi})
        out.append(row)
    return out


def paired_differences(
    switch: Sequence[Run],
    planner: Run | Sequence[Run],
    n_boot: int = 1000,
    seed: int = 0,
    episodes: Collection[str] | None = None,
) -> dict[str, Any] | None:
    """`switch` (one run, or the seeds of one) minus `planner` (one run, or the seeds of
    one: the random switch) over the episodes all of them hold (and, given `episodes`,
    only those episode ids): per metric (success, spl) the mean per-episode difference,
    its paired percentile-bootstrap interval, and the episodes better / worse; None if
    none shared. Seeds are averaged per episode first, so an episode's value is the
    agent's expected score there."""
    refs = [_records(r) for r in ([planner] if isinstance(planner, Run) else planner)]
    return _paired([_records(r) for r in switch], refs, n_boot, seed, episodes)


def _paired(
    seeds: Sequence[Mapping[str, dict[str, Any]]],
    refs: Sequence[Mapping[str, dict[str, Any]]],
    n_boot: int,
    seed: int,
    episodes: Collection[str] | None = None,
) -> dict[str, Any] | None:
    """`paired_differences` on records already read (episode id -> record, per run)."""
    from hybridnav.eval.metrics import bootstrap_ci

    if not refs:
        return None
    common = sorted(set(refs[0]).intersection(*refs[1:], *seeds),
                    key=lambda e: int(refs[0][e]["index"]))  # fmt: skip
    if episodes is not None:
        common = [e for e in common if e in episodes]
    if not common:
        return None
    out: dict[str, Any] = {"n": len(common)}
    for m in ("success", "spl"):
        a = np.array([np.mean([float(s[e][m]) for s in seeds]) for e in common])
        b = np.array([np.mean([float(r[e][m]) for r in refs]) for e in common])
        d = a - b
        lo, hi = bootstrap_ci(d, n_boot=n_boot, seed=seed)
        better, worse = int((d > SPL_TIE).sum()), int((d < -SPL_TIE).sum())
        out[m] = {"mean": float(d.mean()), "lo": lo, "hi": hi, "better": better, "worse": worse}
    return out


HANDOVER_WINDOWS = 10  # the step limit cut into this many windows


def handover_profile(runs: Sequence[Run], width: int) -> list[dict[str, Any]]:
    """π^n's share of the decisions taken in each `width`-step window of an episode, over
    every episode of `runs` (seeds pooled). It shows *when* a switch trusts π^n: a watchdog
    hands over at one step (0 before it, 1 after), a switch that reads the scene wherever
    it meets one; the step counts show how many episodes were still running."""
    counts: dict[int, list[int]] = {}
    for r in runs:
        for rec in _records(r).values():
            dec = str(rec.get("decisions") or "")
            for k in range(0, len(dec), width):
                chunk = dec[k : k + width]
                c = counts.setdefault(k // width, [0, 0])
                c[0] += chunk.count("1")
                c[1] += len(chunk)
    return [{"from": k * width, "to": (k + 1) * width - 1, "steps": n, "neural_share": a / n}
            for k, (a, n) in sorted(counts.items())]  # fmt: skip


def _handover_table(runs: list[Run], settings: list[str]) -> tuple[list, list, set]:
    """(table rows of strings, the numbers, the runs used): each switch's hand-over profile."""
    rows, numbers, used = [], [], set()
    for s in settings:
        for name, rs in _switch_groups(runs, s):
            max_steps = int(rs[0].summary.get("env_config", {}).get("max_steps") or 500)
            prof = handover_profile(rs, max(1, max_steps // HANDOVER_WINDOWS))
            if not prof:
                continue  # records without decisions (a run of an older version)
            used.update(r.path for r in rs)
            numbers.append({"noise": s, "switch": name, "windows": prof})
            row = {"noise": s, "switch": name}
            for w in prof:
                row[f"steps {w['from']}–{w['to']}"] = (
                    f"{100 * w['neural_share']:.1f} ({w['steps']:,})")
            rows.append(row)
    return rows, numbers, used


def _switch_groups(runs: list[Run], setting: str) -> list[tuple[str, list[Run]]]:
    """Every switch variant of `setting` with its runs (seeds pooled), named for the tables."""
    groups = []
    for agent in SWITCHES:
        for label, rs in variants([r for r in runs if r.agent == agent and r.noise == setting]):
            groups.append((label + (f" ({len(rs)} seeds)" if len(rs) > 1 else ""), rs))
    return groups


def _paired_cells(res: dict[str, Any]) -> dict[str, str]:
    """The paired tables' cells of one `paired_differences` result: ΔSuccess and ΔSPL in
    points with their interval, and the episodes better / worse."""
    cells = {}
    for m in ("success", "spl"):
        d = res[m]
        cells[f"Δ{LABELS[m]}"] = (f"{100 * d['mean']:+.1f} [{100 * d['lo']:+.1f}, "
                                  f"{100 * d['hi']:+.1f}]")  # fmt: skip
        cells[f"{LABELS[m]} better / worse"] = f"{d['better']} / {d['worse']}"
    return cells


def _paired_table(runs: list[Run], settings: list[str]) -> tuple[list, list, set]:
    """(table rows of strings, the numbers, the runs used): every switch run against the
    classical and the neural run of its setting on the same episodes, and every switch but
    the random one against the random switch (its seeds averaged per episode): the target
    is a switch above both planners *and* above switching at random."""
    rows, numbers, used = [], [], set()
    for s in settings:
        planners = {a: sorted((r for r in runs if r.agent == a and r.noise == s),
                              key=lambda r: r.seed) for a in ("classical", "neural")}  # fmt: skip
        randoms = _switch_groups([r for r in runs if r.agent == "random-switch"], s)
        for name, sw in _switch_groups(runs, s):
            digests = {r.summary.get("episodes_digest") for r in sw}
            refs_of: dict[str, list[Run]] = {}
            for ref_agent, refs in planners.items():
                ref = next((r for r in refs if {r.summary.get("episodes_digest")} == digests),
                           None)  # fmt: skip
                if ref is not None:
                    refs_of[ref_agent] = [ref]
            if sw[0].agent != "random-switch":
                # the random switch of these episodes (one variant: two π^n weights' random
                # switches are two baselines, and the one to pair with is then ambiguous)
                same = [(label, rs) for label, rs in randoms
                        if {r.summary.get("episodes_digest") for r in rs} == digests]  # fmt: skip
                if len(same) == 1:
                    refs_of[same[0][0]] = same[0][1]
            for ref_agent, ref_runs in refs_of.items():
                res = paired_differences(sw, ref_runs)
                if res is None:
                    continue
                used.update(r.path for r in (*sw, *ref_runs))
                numbers.append({"noise": s, "switch": name, "minus": ref_agent, **res})
                row = {"noise": s, "switch": name, "minus": ref_agent, "n": str(res["n"])}
                rows.append({**row, **_paired_cells(res)})
    return rows, numbers, used


def _verdict(d: dict[str, Any]) -> str:
    """One paired difference in words: above / below where its interval excludes 0."""
    word = "above" if d["lo"] > 0 else "below" if d["hi"] < 0 else "level"
    return f"{word} ({100 * d['mean']:+.1f})"


def _verdicts(paired_numbers: Sequence[dict[str, Any]]) -> list[dict[str, str]]:
    """A row per switch (but the random one) and setting: is it above, level with or below
    each baseline in Success and SPL, by the paired interval. The issue's target reads off
    it: a learned switch above both planners and above switching at random, in both."""
    rows: dict[tuple[str, str], dict[str, str]] = {}
    for p in paired_numbers:
        if p["switch"].startswith("random-switch"):
            continue
        row = rows.setdefault((p["noise"], p["switch"]),
                              {"noise": p["noise"], "switch": p["switch"]})  # fmt: skip
        minus = p["minus"].split(" (")[0]
        for m in ("success", "spl"):
            row[f"{LABELS[m]} vs {minus}"] = _verdict(p[m])
    return list(rows.values())


def _variants_paired(runs: list[Run], settings: list[str]) -> tuple[list, list]:
    """(table rows of strings, the numbers): where one agent ran as several variants in a
    setting (two weights files of π^n, two temperatures, two switches), each variant minus
    the first one given, on the episodes both hold. Two checkpoints' intervals overlap when
    they solve mostly the same episodes; the paired difference says whether one is better."""
    rows, numbers = [], []
    for s in settings:
        for agent in dict.fromkeys((*LOW_LEVEL, *TABLE2_ORDER)):
            groups = variants([r for r in runs if r.agent == agent and r.noise == s])
            if len(groups) < 2 or len(groups[0][1]) != 1:
                continue  # one variant, or a first one of several seeds: nothing to pair
            first_label, (first,) = groups[0]
            digest = first.summary.get("episodes_digest")
            for label, rs in groups[1:]:
                if {r.summary.get("episodes_digest") for r in rs} != {digest}:
                    continue  # other episodes: no pairs
                res = paired_differences(rs, first)
                if res is None:
                    continue
                name = label + (f" ({len(rs)} seeds)" if len(rs) > 1 else "")
                numbers.append({"noise": s, "variant": name, "minus": first_label, **res})
                row = {"noise": s, "variant": name, "minus": first_label, "n": str(res["n"])}
                rows.append({**row, **_paired_cells(res)})
    return rows, numbers


def _scene_table(runs: list[Run], settings: list[str], pick: Any) -> tuple[list, list, set]:
    """(table rows of strings, the numbers, the runs used) for every setting that has a
    hybrid, a classical and a neural run on the same episodes."""
    rows, numbers, used = [], [], set()
    for s in settings:
        trio = [pick(a, s) for a in ("classical", "neural", "hybrid")]
        if not all(trio):
            continue
        c, n, h = (sorted(rs, key=lambda r: r.seed)[0] for rs in trio)
        if len({r.summary.get("episodes_digest") for r in (c, n, h)}) > 1:
            continue  # not the same episodes: nothing to pair
        used.update(r.path for r in (c, n, h))
        for g in scene_type_gains(c, n, h):
            numbers.append({"noise": s, **g})
            rows.append({
                "noise": s, "scene type": g["scene type"], "n": str(g["n"]),
                "classical": f"{100 * g['classical']:.1f}", "neural": f"{100 * g['neural']:.1f}",
                "hybrid": f"{100 * g['hybrid']:.1f}", "best single": g["best single"],
                "gain": f"{100 * g['gain']:+.1f} [{100 * g['lo']:+.1f}, {100 * g['hi']:+.1f}]",
            })  # fmt: skip
    return rows, numbers, used


# -- who fails where -------------------------------------------------------------------------

FAILURE_KEY = "failure_modes_near_path"  # a record key of evaluations that track the modes
# The planners each agent is paired against on the episodes where a mode lay on the way:
# π^n against the classical planner, every switch against both.
_FAILURE_REFS = ("classical", "neural")
FAILURE_COLUMNS = (
    "noise", "agent", "mode", "episodes near", "episodes not near", "Success near",
    "Success not near", "SPL near", "SPL not near", "collisions/ep near",
    "collisions/ep not near", "collisions at mode",
    *(f"{c} vs {ref}" for ref in _FAILURE_REFS
      for c in ("n paired", "ΔSuccess", "Success", "ΔSPL", "SPL")),
)  # fmt: skip


def _knows_modes(rec: Mapping[str, Any]) -> bool:
    """Whether a record says which failure modes lay near its path: one of a version that
    records them (older records lack the key), on a scene that records its sites (a scan
    has none, and its empty lists mean "not known", not "none on the way")."""
    return FAILURE_KEY in rec and int(rec.get("failure_sites", 1)) > 0


def _split_stats(recs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    if not recs:
        return {"n": 0, "success": None, "spl": None, "collisions": None}
    return {"n": len(recs),
            "success": float(np.mean([float(bool(r["success"])) for r in recs])),
            "spl": float(np.mean([float(r["spl"]) for r in recs])),
            "collisions": float(np.mean([float(r["collisions"]) for r in recs]))}  # fmt: skip


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.1f}"


def failure_mode_table(
    runs: Sequence[Run], settings: Sequence[str], n_boot: int = 1000, seed: int = 0
) -> tuple[list[dict[str, str]], list[dict[str, Any]]]:
    """(rows of strings with `FAILURE_COLUMNS`, the numbers): a row per setting, agent
    variant (seeds pooled: a record per seed and episode) and failure mode that lay near
    the path of at least one episode of the setting.

    Per agent, "near" is decided on the agent's own path (its record's
    ``failure_modes_near_path``): the episodes near and not near the mode, Success, SPL and
    collisions per episode on each side, and the collisions attributed to the mode (the
    nearest site within a metre of the collision is one of its). Paired cells — π^n minus
    the classical planner, every switch minus each planner — compare two agents on the
    same episodes, whose paths differ: there the mode counts as near an episode if it lay
    near the path of *either* agent (of any of the runs paired), so that both sides are
    judged on one set of episodes. They are `paired_differences` on those episodes (same
    bootstrap seed and size as Table II, paired), with its verdict (above / below where
    the interval excludes 0, else level).

    Records that do not know their modes (`_knows_modes`: older runs, scans) are left out
    of every cell, and a pair with such a record on either side is not counted; runs none
    of whose records know them give no rows, so the table is empty for old results."""
    rows: list[dict[str, str]] = []
    numbers: list[dict[str, Any]] = []
    for s in settings:
        groups = []
        for agent in dict.fromkeys((*LOW_LEVEL, *TABLE2_ORDER)):
            for label, rs in variants([r for r in runs if r.agent == agent and r.noise == s]):
                recs = [_records(r) for r in rs]
                if any(_knows_modes(x) for rec in recs for x in rec.values()):
                    name = label + (f" ({len(rs)} seeds)" if len(rs) > 1 else "")
                    groups.append((name, rs, recs))
        if not groups:
            continue
        seen = {m for _, _, recs in groups for rec in recs for x in rec.values()
                if _knows_modes(x) for m in x[FAILURE_KEY]}  # fmt: skip
        planners = {a: sorted((r for r in runs if r.agent == a and r.noise == s),
                              key=lambda r: r.seed) for a in _FAILURE_REFS}  # fmt: skip
        read: dict[Path, dict[str, dict[str, Any]]] = {}  # each planner's records, read once
        for mode in (m for m in MODES if m in seen):
            for name, rs, recs in groups:
                known = [x for rec in recs for x in rec.values() if _knows_modes(x)]
                near = [x for x in known if mode in x[FAILURE_KEY]]
                far = [x for x in known if mode not in x[FAILURE_KEY]]
                here = sum(list(x.get("collision_modes") or ()).count(mode) for x in known)
                num: dict[str, Any] = {"noise": s, "agent": name, "mode": mode,
                                       "near": _split_stats(near), "not_near": _split_stats(far),
                                       "collisions_at_mode": here, "paired": {}}  # fmt: skip
                row = {"noise": s, "agent": name, "mode": mode,
                       "episodes near": str(len(near)), "episodes not near": str(len(far))}
                for side, st in (("near", num["near"]), ("not near", num["not_near"])):
                    row[f"Success {side}"] = _pct(st["success"])
                    row[f"SPL {side}"] = _pct(st["spl"])
                    row[f"collisions/ep {side}"] = (
                        "—" if st["collisions"] is None else f"{st['collisions']:.2f}")
                row["collisions at mode"] = str(here)
                row.update({c: "" for c in FAILURE_COLUMNS if " vs " in c})
                refs = ("classical",) if rs[0].agent == "neural" else (
                    _FAILURE_REFS if rs[0].agent in SWITCHES else ())
                digests = {r.summary.get("episodes_digest") for r in rs}
                for ref_agent in refs:
                    ref = next((r for r in planners[ref_agent]
                                if {r.summary.get("episodes_digest")} == digests), None)
                    if ref is None:
                        continue
                    if ref.path not in read:
                        read[ref.path] = _records(ref)
                    ref_recs = read[ref.path]
                    both = [*recs, ref_recs]
                    common = set(ref_recs).intersection(*recs)
                    union = {e for e in common if all(_knows_modes(rec[e]) for rec in both)
                             and any(mode in rec[e][FAILURE_KEY] for rec in both)}
                    res = _paired(recs, [ref_recs], n_boot, seed, union) if union else None
                    num["paired"][ref_agent] = res
                    row[f"n paired vs {ref_agent}"] = str(0 if res is None else res["n"])
                    for m in ("success", "spl"):
                        if res is None:
                            row[f"Δ{LABELS[m]} vs {ref_agent}"] = "—"
                            row[f"{LABELS[m]} vs {ref_agent}"] = "—"
                            continue
                        d = res[m]
                        row[f"Δ{LABELS[m]} vs {ref_agent}"] = (
                            f"{100 * d['mean']:+.1f} [{100 * d['lo']:+.1f}, {100 * d['hi']:+.1f}]")
                        row[f"{LABELS[m]} vs {ref_agent}"] = _verdict(d)
                numbers.append(num)
                rows.append(row)
    return rows, numbers


def _failure_markdown(rows: list[dict[str, str]]) -> str:
    """The "who fails where" table, compact: near / not near side by side, the paired
    verdicts (the CSV keeps every column apart)."""
    if not rows:
        return ("_no run records which failure modes lay on its path (runs of an older "
                "version, or scenes without recorded sites such as scans)_\n")
    compact = []
    for r in rows:
        c = {"noise": r["noise"], "agent": r["agent"], "mode": r["mode"],
             "episodes near / not": f"{r['episodes near']} / {r['episodes not near']}"}
        for k in ("Success", "SPL", "collisions/ep"):
            c[f"{k} near / not"] = f"{r[f'{k} near']} / {r[f'{k} not near']}"
        c["collisions at mode"] = r["collisions at mode"]
        for ref in _FAILURE_REFS:
            for m in ("Success", "SPL"):
                c[f"{m} vs {ref} (near)"] = r[f"{m} vs {ref}"]
        compact.append(c)
    return _markdown(compact)


def _markdown(rows: list[dict[str, str]]) -> str:
    if not rows:
        return "_no runs for this table_\n"
    cols = list(dict.fromkeys(k for r in rows for k in r))
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(r.get(c, "") for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_report(runs: list[Run], out: str | Path) -> dict[str, Path]:
    """report.md, report.json, verdicts.csv, table{1,2,2_paired,3}.csv, handover.csv,
    variants_paired.csv, scene_types.csv and failure_modes.csv (its header alone where no
    run records its failure modes) in `out`; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rep = build_report(runs)
    titles = {
        "verdicts": "Verdict — each switch against its baselines, by the paired 95 % CI "
                    "(above / below: the interval excludes 0; level: it does not; in "
                    "brackets the mean difference in points)",
        "table1": "Table I — low-level planners across noise settings (%, 95 % CI)",
        "table2": "Table II — hybrid against its baselines (%, 95 % CI; random switch: "
                  "mean ± std over seeds)",
        "table2_paired": "Table II, paired — each switch minus each low-level planner (and "
                         "every other switch minus the random one) on the "
                         "same episodes (percentage points, 95 % CI paired over episodes)",
        "handover": "When each switch trusts π^n — its share of the decisions in each "
                    "window of episode steps (%; in brackets the steps taken there, all "
                    "episodes)",
        "table3": "Table III — the switch's input (%, 95 % CI)",
        "variants_paired": "Variants, paired — each variant of an agent (weights, options) "
                           "minus the first one given, on the same episodes (percentage "
                           "points, 95 % CI paired over episodes)",
        "scene_types": "Success by scene type — the hybrid's gain over the best single "
                       "planner of each type (%, 95 % CI paired over episodes)",
        "failure_modes": "Who fails where — per failure mode, the episodes whose path "
                         "passed within 1 m of one of its sites (near) and the others (%; "
                         "collisions per episode; collisions within 1 m of its sites); "
                         "paired verdicts on the episodes where it was near either agent's "
                         "path (95 % CI paired over episodes)",
    }  # fmt: skip
    md = ["# hybridnav report", ""]
    for key, title in titles.items():
        table = _failure_markdown(rep[key]) if key == "failure_modes" else _markdown(rep[key])
        md += [f"## {title}", "", table]
    md += ["## Runs", ""]
    md += [f"- `{r['path']}`: {r['agent']}, {r['noise']}, camera {r['camera']}, seed "
           f"{r['seed']}, {r['n']} episodes"
           + (" (**unfinished**: the episodes recorded so far)" if r["partial"] else "")
           for r in rep["runs"]]  # fmt: skip
    if any(r["partial"] for r in rep["runs"]):
        md += ["", "Unfinished runs are summarised over the episodes they have recorded; the "
               "paired table compares each pair on the episodes both hold."]  # fmt: skip
    if rep["unused"]:
        md += ["", "Runs in no table: " + ", ".join(f"`{u}`" for u in rep["unused"])]
    paths = {"md": out / "report.md", "json": out / "report.json"}
    if rep["handover_numbers"]:  # a picture of the hand-over table, linked under it
        from hybridnav.eval.curves import handover_picture
        from hybridnav.eval.viz import save_png

        profiles = [(f"{h['switch']} · {h['noise']}", h["windows"])
                    for h in rep["handover_numbers"]]  # fmt: skip
        paths["handover_png"] = save_png(handover_picture(profiles), out / "handover.png")
        at = md.index(f"## {titles['handover']}") + 3
        md.insert(at, "![when each switch trusts π^n](handover.png)\n")
    paths["md"].write_text("\n".join(md) + "\n")
    paths["json"].write_text(json.dumps(rep, indent=1, ensure_ascii=False) + "\n")
    for key in ("verdicts", "table1", "table2", "table2_paired", "handover", "table3",
                "variants_paired", "scene_types", "failure_modes"):
        p = out / f"{key}.csv"
        rows = rep[key]
        cols = list(dict.fromkeys(k for r in rows for k in r))
        if key == "failure_modes":  # its header even when empty: no run knows its modes
            cols = list(FAILURE_COLUMNS)
        with p.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            w.writeheader()
            w.writerows(rows)
        paths[key] = p
    return paths
