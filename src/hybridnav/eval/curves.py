"""Training curves of one or more runs as one picture, from their ``metrics.jsonl``.

TensorBoard holds the same scalars, but a PNG beside the run is what people paste into a
note or compare across runs at a glance. Each panel is one logged figure against env steps;
the imitation (DAgger) phase is shaded, since most figures change meaning where PPO takes
over. The logged success and SPL are means over the last few updates' episodes (often a
dozen), so a thicker line shows their running mean over `smooth` updates: single points of
such a window jump by tens of percent without anything having changed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.patches import Patch
from matplotlib.ticker import PercentFormatter
from PIL import Image

from hybridnav.eval.charts import COLOURS, figure, rgb, to_image
from hybridnav.eval.viz import save_png

METRICS_FILE = "metrics.jsonl"

# (key, title, smoothed): what a PPO / DAgger run logs every update, in reading order
PANELS: tuple[tuple[str, str, bool], ...] = (
    ("success", "Success (episodes of the last updates)", True),
    ("spl", "SPL", True),
    ("episode_return", "episode return", True),
    ("episode_length", "episode length (steps)", True),
    ("neural_share", r"share of steps given to $\pi^n$", False),
    ("entropy", "policy entropy", False),
    ("policy_loss", "PPO policy loss", False),
    ("value_loss", "value loss", False),
    ("bc_loss", "imitation loss", False),
    ("approx_kl", "approx. KL", False),
    ("steps_per_s", "env steps / s", False),
    ("lr", "learning rate", False),
)
PANEL_W, PANEL_H = 330, 210


def read_metrics(run: str | Path) -> list[dict[str, Any]]:
    """A run's logged updates. A torn last line (the run was killed while writing it) is
    dropped; any other unreadable line is an error naming the file and line."""
    path = Path(run).expanduser()
    if path.is_dir():
        path = path / METRICS_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} not found: give a training run folder (`hybridnav train ... --out DIR`) or "
            f"its {METRICS_FILE}"
        )
    lines = path.read_text().splitlines()
    rows = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                break  # torn by a kill: the resumed run rewrites that update
            raise ValueError(
                f"{path}:{i + 1} is not a JSON line; the metrics file is damaged"
            ) from None
        if not isinstance(row, dict) or "env_steps" not in row:
            raise ValueError(f"{path}:{i + 1} has no env_steps: not a hybridnav metrics line")
        rows.append(row)
    if not rows:
        raise ValueError(f"{path} has no updates logged yet")
    return rows


def running_mean(values: Sequence[float], k: int) -> np.ndarray:
    """Mean of each value and the k - 1 before it (fewer at the start); NaNs skipped."""
    v = np.asarray(values, dtype=float)
    out = np.full(v.shape, np.nan)
    for i in range(v.size):
        w = v[max(0, i - k + 1) : i + 1]
        w = w[np.isfinite(w)]
        if w.size:
            out[i] = w.mean()
    return out


def _series(rows: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    x = np.array([float(r["env_steps"]) for r in rows])
    y = np.array([float(r[key]) if isinstance(r.get(key), (int, float)) else np.nan for r in rows])
    return x, y


# units of the figures whose title does not carry them (the y-axis label)
_UNITS = {"success": "share of episodes", "spl": "SPL", "episode_return": "return",
          "episode_length": "steps", "neural_share": "share of steps",
          "steps_per_s": "env steps / s"}  # fmt: skip
IMITATION_SHADE = (236, 236, 236)


def _panel(
    ax: Any,
    title: str,
    runs: list[tuple[list[dict[str, Any]], tuple[int, int, int]]],
    key: str,
    smooth: int,
    smoothed: bool,
) -> bool:
    """Draw figure `key` of every run into `ax`; False (nothing drawn) where no run logged
    it (e.g. bc_loss of a run without imitation)."""
    data = [(_series(rows, key), rows, c) for rows, c in runs]
    if not any(np.isfinite(y).any() for (_, y), _, _ in data):
        return False
    for (x, _), rows, _ in data:  # the imitation phase, shaded
        imi = [float(r["env_steps"]) for r in rows if r.get("phase") == "imitation"]
        if imi:
            start = min(imi) - (x[1] - x[0] if x.size > 1 else 0)
            ax.axvspan(max(start, 0.0), max(imi), color=rgb(IMITATION_SHADE), lw=0, zorder=0)
    for (x, y), _, colour in data:
        keep = np.isfinite(y)
        ax.plot(x[keep], y[keep], color=rgb(colour), lw=1.0 if smoothed else 2.0,
                alpha=0.45 if smoothed else 1.0, marker="o" if keep.sum() == 1 else None,
                ms=3)  # fmt: skip
        if smoothed and keep.sum() > 1:
            m = running_mean(y, smooth)
            ok = np.isfinite(m)
            ax.plot(x[ok], m[ok], color=rgb(colour), lw=2.2)
    if key in ("success", "spl", "neural_share"):
        ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=9)
    ax.set_ylabel(_UNITS.get(key, ""), fontsize=8)
    ax.set_xlabel("env steps", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    ax.grid(True, color="0.9", lw=0.6)
    return True


def curves_picture(
    runs: Sequence[tuple[str, list[dict[str, Any]]]], smooth: int = 5, columns: int = 3
) -> Image.Image:
    """The panels of every figure some run logged, `columns` to a row, a legend on top
    (thin lines: the logged windows; thick: their running mean over `smooth` updates; grey
    span: the imitation phase)."""
    if not runs:
        raise ValueError("no runs to draw")
    coloured = [(rows, COLOURS[i % len(COLOURS)]) for i, (_, rows) in enumerate(runs)]
    logged = [(key, title, sm) for key, title, sm in PANELS
              if any(np.isfinite(_series(rows, key)[1]).any() for rows, _ in coloured)]
    n_rows = max(1, math.ceil(len(logged) / columns))
    fig, axes = figure(PANEL_W * columns, 40 + 16 * len(runs) + PANEL_H * n_rows,
                       nrows=n_rows, ncols=columns, squeeze=False)  # fmt: skip
    flat = list(axes.flat)
    x_max = max(float(r["env_steps"]) for _, rows in runs for r in rows)
    for ax, (key, title, sm) in zip(flat, logged, strict=False):
        _panel(ax, title, coloured, key, smooth, sm)
        ax.set_xlim(0, max(x_max, 1.0))
    for ax in flat[len(logged):]:
        ax.set_visible(False)
    handles = [Patch(color=rgb(c)) for _, c in coloured]
    labels = [f"{name}: {len(rows)} updates, {rows[-1]['env_steps']:,} env steps "
              f"({sum(r.get('phase') == 'imitation' for r in rows)} imitating, shaded)"
              for name, rows in runs]  # fmt: skip
    fig.legend(handles, labels, loc="outside upper left", fontsize=8, frameon=False)
    return to_image(fig)


def write_curves(
    run_dirs: Sequence[str | Path], out: str | Path, smooth: int = 5
) -> dict[str, Any]:
    """Draw the runs' curves into `out` (a .png); returns its path and, per run, the last
    update's figures with the running means of success and SPL."""
    if int(smooth) != smooth or smooth < 1:
        raise ValueError(f"smooth must be a whole number of updates >= 1, got {smooth}")
    out = Path(out).expanduser()
    if out.suffix.lower() != ".png":
        raise ValueError(f"--out {out}: the picture is a PNG, give a path ending in .png")
    runs = [(Path(r).expanduser().name or str(r), read_metrics(r)) for r in run_dirs]
    names = [n for n, _ in runs]
    runs = [(n if names.count(n) == 1 else str(p), rows)
            for (n, rows), p in zip(runs, run_dirs, strict=True)]  # fmt: skip
    img = curves_picture(runs, smooth=smooth)
    save_png(img, out)
    summary = {}
    for name, rows in runs:
        last = rows[-1]
        summary[name] = {
            "updates": len(rows),
            "env_steps": last["env_steps"],
            "phase": last.get("phase"),
            "success": last.get("success"),
            "spl": last.get("spl"),
            "success_mean": float(running_mean(_series(rows, "success")[1], smooth)[-1]),
            "spl_mean": float(running_mean(_series(rows, "spl")[1], smooth)[-1]),
        }
    return {"path": out, "size": img.size, "runs": summary}


def handover_picture(profiles: Sequence[tuple[str, list[dict[str, Any]]]]) -> Image.Image:
    """When each switch trusts π^n: its share of the decisions per window of episode steps
    (`hybridnav.eval.report.handover_profile`), one line per switch, the windows' step
    counts in grey bars behind them (how many episodes were still running there)."""
    if not profiles:
        raise ValueError("no switch runs to draw")
    fig, ax = figure(620, 300 + 16 * len(profiles))
    counts = ax.twinx()
    ws0 = profiles[0][1]
    counts.bar([w["from"] for w in ws0], [w["steps"] for w in ws0],
               width=[w["to"] + 1 - w["from"] for w in ws0], align="edge",
               color="0.9", lw=0)  # fmt: skip
    counts.set_ylabel(f"steps taken per window ({profiles[0][0]})", fontsize=8, color="0.45")
    counts.tick_params(labelsize=7, colors="0.45")
    ax.set_zorder(counts.get_zorder() + 1)
    ax.patch.set_visible(False)  # the bars show through behind the lines
    for i, (name, ws) in enumerate(profiles):
        mid = [(w["from"] + w["to"] + 1) / 2 for w in ws]
        ax.plot(mid, [100 * w["neural_share"] for w in ws], color=rgb(COLOURS[i % len(COLOURS)]),
                lw=2.2, marker="o", ms=3.5, label=name)  # fmt: skip
    ax.set_ylim(0, 100)
    ax.set_xlim(0, max(w["to"] + 1 for _, ws in profiles for w in ws))
    ax.yaxis.set_major_formatter(PercentFormatter())
    ax.set_ylabel(r"decisions given to $\pi^n$", fontsize=8)
    ax.set_xlabel("steps into the episode", fontsize=8)
    ax.set_title(r"when each switch trusts $\pi^n$", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.grid(True, axis="y", color="0.85", lw=0.6)
    fig.legend(loc="outside upper left", fontsize=8, frameon=False)
    return to_image(fig)
