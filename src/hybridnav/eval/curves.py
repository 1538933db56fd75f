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
from PIL import Image, ImageDraw, ImageFont

from hybridnav.eval.viz import save_png

METRICS_FILE = "metrics.jsonl"

# (key, title, smoothed): what a PPO / DAgger run logs every update, in reading order
PANELS: tuple[tuple[str, str, bool], ...] = (
    ("success", "Success (episodes of the last updates)", True),
    ("spl", "SPL", True),
    ("episode_return", "episode return", True),
    ("episode_length", "episode length (steps)", True),
    ("neural_share", "share of steps given to pi^n", False),
    ("entropy", "policy entropy", False),
    ("policy_loss", "PPO policy loss", False),
    ("value_loss", "value loss", False),
    ("bc_loss", "imitation loss", False),
    ("approx_kl", "approx. KL", False),
    ("steps_per_s", "env steps / s", False),
    ("lr", "learning rate", False),
)
COLOURS = ((31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14),
           (23, 190, 207), (140, 86, 75), (227, 119, 194))  # fmt: skip
PANEL_W, PANEL_H, MARGIN = 300, 170, 34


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


def _fmt(v: float) -> str:
    if v == 0 or not math.isfinite(v):
        return "0" if v == 0 else "-"
    a = abs(v)
    if a >= 1000:
        return f"{v / 1000:.0f}k" if a >= 10000 else f"{v / 1000:.1f}k"
    if a >= 10:
        return f"{v:.0f}"
    if a >= 0.01:
        return f"{v:.2f}"
    return f"{v:.1e}"


def _panel(
    title: str,
    runs: list[tuple[list[dict[str, Any]], tuple[int, int, int]]],
    key: str,
    smooth: int,
    smoothed: bool,
    x_max: float,
) -> Image.Image | None:
    data = [(_series(rows, key), rows, c) for rows, c in runs]
    ys = np.concatenate([y for (_, y), _, _ in data])
    if not np.isfinite(ys).any():
        return None  # nobody logged it (e.g. bc_loss of a run without imitation)
    lo, hi = float(np.nanmin(ys)), float(np.nanmax(ys))
    if key in ("success", "spl", "neural_share"):
        lo, hi = min(lo, 0.0), max(hi, 1.0)
    if hi - lo < 1e-12:
        lo, hi = lo - 1.0, hi + 1.0
    img = Image.new("RGB", (PANEL_W, PANEL_H), "white")
    d = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    x0, x1, y0, y1 = MARGIN, PANEL_W - 8, 16, PANEL_H - 18

    def px(x: float) -> float:
        return x0 + (x1 - x0) * x / max(x_max, 1.0)

    def py(y: float) -> float:
        return y1 - (y1 - y0) * (y - lo) / (hi - lo)

    for (x, _), rows, _ in data:  # the imitation phase, shaded
        imi = [float(r["env_steps"]) for r in rows if r.get("phase") == "imitation"]
        if imi:
            start = min(imi) - (x[1] - x[0] if x.size > 1 else 0)
            d.rectangle([px(max(start, 0)), y0, px(max(imi)), y1], fill=(236, 236, 236))
    d.rectangle([x0, y0, x1, y1], outline=(150, 150, 150))
    for (x, y), _, colour in data:
        keep = np.isfinite(y)
        pts = [(px(a), py(b)) for a, b in zip(x[keep], y[keep], strict=True)]
        faint = tuple(int(c + (255 - c) * 0.55) for c in colour) if smoothed else colour
        if len(pts) > 1:
            d.line(pts, fill=faint, width=1)
        elif pts:
            d.ellipse([pts[0][0] - 2, pts[0][1] - 2, pts[0][0] + 2, pts[0][1] + 2], fill=faint)
        if smoothed and keep.sum() > 1:
            m = running_mean(y, smooth)
            ok = np.isfinite(m)
            d.line([(px(a), py(b)) for a, b in zip(x[ok], m[ok], strict=True)], fill=colour,
                   width=2)  # fmt: skip
    d.text((x0, 2), title, fill="black", font=font)
    d.text((2, y0), _fmt(hi), fill=(90, 90, 90), font=font)
    d.text((2, y1 - 10), _fmt(lo), fill=(90, 90, 90), font=font)
    d.text((x0, y1 + 3), "0", fill=(90, 90, 90), font=font)
    label = f"{_fmt(x_max)} env steps"
    d.text((x1 - 6 * len(label), y1 + 3), label, fill=(90, 90, 90), font=font)
    return img


def curves_picture(
    runs: Sequence[tuple[str, list[dict[str, Any]]]], smooth: int = 5, columns: int = 3
) -> Image.Image:
    """The panels of every figure some run logged, `columns` to a row, a legend on top."""
    if not runs:
        raise ValueError("no runs to draw")
    coloured = [(rows, COLOURS[i % len(COLOURS)]) for i, (_, rows) in enumerate(runs)]
    x_max = max(float(r["env_steps"]) for _, rows in runs for r in rows)
    panels = [p for key, title, sm in PANELS
              if (p := _panel(title, coloured, key, smooth, sm, x_max)) is not None]  # fmt: skip
    legend_h = 14 * len(runs) + 8
    n_rows = math.ceil(len(panels) / columns)
    out = Image.new("RGB", (PANEL_W * columns, legend_h + PANEL_H * n_rows), "white")
    d = ImageDraw.Draw(out)
    font = ImageFont.load_default()
    for i, (name, rows) in enumerate(runs):
        colour = COLOURS[i % len(COLOURS)]
        d.rectangle([8, 6 + 14 * i, 22, 14 + 14 * i], fill=colour)
        imitating = sum(r.get("phase") == "imitation" for r in rows)
        d.text((28, 4 + 14 * i), f"{name}: {len(rows)} updates, {rows[-1]['env_steps']} steps "
               f"({imitating} imitating; shaded)", fill="black", font=font)  # fmt: skip
    for i, p in enumerate(panels):
        out.paste(p, ((i % columns) * PANEL_W, legend_h + (i // columns) * PANEL_H))
    return out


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
    w_img, h_plot, top = 560, 240, 14 * len(profiles) + 10
    img = Image.new("RGB", (w_img, top + h_plot + 40), "white")
    d = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    x0, x1, y0, y1 = 40, w_img - 12, top + 8, top + h_plot
    x_max = max(w["to"] + 1 for _, ws in profiles for w in ws)
    most = max(w["steps"] for _, ws in profiles for w in ws)

    def px(x: float) -> float:
        return x0 + (x1 - x0) * x / x_max

    def py(y: float) -> float:
        return y1 - (y1 - y0) * y

    for w in profiles[0][1]:  # the first switch's step counts, as a backdrop
        bar = 0.25 * w["steps"] / most
        d.rectangle([px(w["from"]) + 1, py(bar), px(w["to"] + 1) - 1, y1], fill=(232, 232, 232))
    d.rectangle([x0, y0, x1, y1], outline=(150, 150, 150))
    for frac in (0.25, 0.5, 0.75):
        d.line([(x0, py(frac)), (x1, py(frac))], fill=(215, 215, 215))
    for i, (name, ws) in enumerate(profiles):
        colour = COLOURS[i % len(COLOURS)]
        pts = [(px((w["from"] + w["to"] + 1) / 2), py(w["neural_share"])) for w in ws]
        if len(pts) > 1:
            d.line(pts, fill=colour, width=2)
        for x, y in pts:
            d.ellipse([x - 2, y - 2, x + 2, y + 2], fill=colour)
        d.rectangle([8, 6 + 14 * i, 22, 14 + 14 * i], fill=colour)
        d.text((28, 4 + 14 * i), name, fill="black", font=font)
    d.text((4, y0 - 4), "100%", fill=(90, 90, 90), font=font)
    d.text((16, y1 - 10), "0%", fill=(90, 90, 90), font=font)
    d.text((x0, y1 + 4), "0", fill=(90, 90, 90), font=font)
    label = f"{x_max} steps into the episode"
    d.text((x1 - 6 * len(label), y1 + 4), label, fill=(90, 90, 90), font=font)
    d.text((x0, y1 + 20), "pi^n's share of each switch's decisions; grey: steps taken "
           "(first switch)", fill=(90, 90, 90), font=font)  # fmt: skip
    return img
