"""PointNav metrics per episode and over an evaluation, with bootstrap confidence intervals.

Per episode (Habitat's definitions, l the geodesic start-goal distance, p the path length
walked, d_T the geodesic distance to the goal at the end):

* Success S: the agent called STOP within the success radius;
* SPL = S * l / max(p, l);
* soft SPL = max(0, 1 - d_T / l) * l / max(p, l) (Habitat's ``SoftSPL``: progress towards
  the goal instead of success, so a near miss still counts for something);
* distance to goal d_T, steps, collisions, path length.

Over an evaluation: the mean of each, and SPL^succ, the mean SPL over the successful
episodes only (how efficient the agent is when it gets there; undefined, None, when no
episode succeeds). Each comes with a 95 % percentile-bootstrap interval: the episodes are
resampled with replacement B times (the same resamples for every metric, so intervals of
related metrics are consistent), seeded, so a report is reproducible to the digit.

A path can never be shorter than the shortest path minus what is left of it
(p + d_T >= l, the triangle inequality of geodesic distance): an episode that breaks it
by more than `SPL_TOLERANCE` means a simulator or bookkeeping bug, and is an error here
rather than an SPL above what the task allows.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "METRICS",
    "SPL_TOLERANCE",
    "MetricSummary",
    "aggregate",
    "bootstrap_ci",
    "bootstrap_ratio_ci",
    "episode_metrics",
    "format_table",
    "soft_spl",
    "spl",
]

# Metres by which p + d_T may fall short of l before it is a bug: the geodesic field is
# computed on a 5 cm grid, and the start may be snapped by a few cm onto it. Within the
# tolerance the path counts as exactly the shortest (SPL's max(p, l) then gives l / l).
SPL_TOLERANCE = 0.05

# name -> (label in tables, decimals): the metrics `aggregate` returns, in table order.
METRICS: dict[str, tuple[str, int]] = {
    "success": ("Success", 3),
    "spl": ("SPL", 3),
    "spl_succ": ("SPL^succ", 3),
    "soft_spl": ("soft SPL", 3),
    "distance_to_goal": ("distance to goal (m)", 2),
    "steps": ("steps", 1),
    "collisions": ("collisions", 2),
    "path_length": ("path length (m)", 2),
}
_REQUIRED = ("success", "geodesic_distance", "path_length", "distance_to_goal")
_OPTIONAL = ("steps", "collisions")
_BOOT_CHUNK = 2_000_000  # resample indices drawn per chunk (bounds memory for big runs)


@dataclass(frozen=True)
class MetricSummary:
    """A metric over an evaluation: its mean, 95 % bootstrap interval [lo, hi], and n, the
    number of episodes it averages (successes only for SPL^succ). mean/lo/hi are None when
    the metric is undefined (SPL^succ with no success)."""

    mean: float | None
    lo: float | None
    hi: float | None
    n: int

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean, "lo": self.lo, "hi": self.hi, "n": self.n}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MetricSummary:
        return cls(d["mean"], d["lo"], d["hi"], int(d["n"]))


def _finite_nonneg(v: Any, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number of metres, got {v!r}")
    v = float(v)
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {v}")
    return v


def _check_path(shortest: float, path: float, left: float, tol: float, what: str) -> None:
    if path + left < shortest - tol:
        raise ValueError(
            f"{what}: path length {path:.3f} m plus distance left {left:.3f} m is shorter than "
            f"the geodesic start-goal distance {shortest:.3f} m (by more than {tol} m); no "
            "walk can beat the shortest path, so the simulator or the record is wrong"
        )


def spl(
    success: bool,
    shortest: float,
    path: float,
    distance_to_goal: float = 0.0,
    *,
    tol: float = SPL_TOLERANCE,
) -> float:
    """Success weighted by Path Length of one episode: S * l / max(p, l).

    `shortest` is l (geodesic start-goal metres), `path` is p (metres walked),
    `distance_to_goal` the geodesic metres left at the end (0: the walk ended at the goal).
    ValueError if ``path + distance_to_goal < shortest - tol``, which no real walk can do.
    l = 0 (start on the goal) gives S."""
    l_ = _finite_nonneg(shortest, "shortest")
    p = _finite_nonneg(path, "path")
    d = _finite_nonneg(distance_to_goal, "distance_to_goal")
    _check_path(l_, p, d, tol, "spl")
    if not success:
        return 0.0
    return 1.0 if l_ == 0 else l_ / max(p, l_)


def soft_spl(
    shortest: float, path: float, distance_to_goal: float, *, tol: float = SPL_TOLERANCE
) -> float:
    """Habitat's soft SPL of one episode: max(0, 1 - d_T / l) * l / max(p, l)."""
    l_ = _finite_nonneg(shortest, "shortest")
    p = _finite_nonneg(path, "path")
    d = _finite_nonneg(distance_to_goal, "distance_to_goal")
    _check_path(l_, p, d, tol, "soft_spl")
    if l_ == 0:
        return 1.0 if d == 0 else 0.0
    return max(0.0, 1.0 - d / l_) * l_ / max(p, l_)


def episode_metrics(
    records: Sequence[Mapping[str, Any]], tol: float = SPL_TOLERANCE
) -> dict[str, np.ndarray]:
    """Per-episode metric arrays from episode records (the `info` of an env's last step, or
    the runner's records): success, spl, soft_spl, distance_to_goal, steps, collisions,
    path_length. ValueError naming the record for missing fields, bad values or a path
    shorter than the task allows."""
    if isinstance(records, Mapping) or not isinstance(records, Sequence):
        raise ValueError("records must be a list of per-episode dicts")
    if len(records) == 0:
        raise ValueError("no episode records to aggregate; run at least one episode")
    cols: dict[str, list[float]] = {k: [] for k in _REQUIRED + _OPTIONAL}
    for i, r in enumerate(records):
        what = (
            f"episode record {i} (id {r.get('episode_id', '?')!r})"
            if isinstance(r, Mapping)
            else f"episode record {i}"
        )
        if not isinstance(r, Mapping):
            raise ValueError(f"{what} is a {type(r).__name__}, not a dict")
        missing = [k for k in _REQUIRED if k not in r]
        if missing:
            raise ValueError(f"{what}: missing fields {missing}")
        s = r["success"]
        if not isinstance(s, bool | np.bool_) and s not in (0, 1):
            raise ValueError(f"{what}: success must be true/false, got {s!r}")
        cols["success"].append(float(bool(s)))
        for k in ("geodesic_distance", "path_length", "distance_to_goal"):
            try:
                cols[k].append(_finite_nonneg(r[k], k))
            except ValueError as e:
                raise ValueError(f"{what}: {e}") from None
        _check_path(
            cols["geodesic_distance"][-1], cols["path_length"][-1],
            cols["distance_to_goal"][-1], tol, what,
        )  # fmt: skip
        for k in _OPTIONAL:
            v = r.get(k, math.nan)
            if (
                v is None
                or isinstance(v, bool)
                or not isinstance(v, int | float | np.integer | np.floating)
            ):
                raise ValueError(f"{what}: {k} must be a number, got {v!r}")
            cols[k].append(float(v))
    a = {k: np.asarray(v, dtype=float) for k, v in cols.items()}
    l_, p, d, s = a["geodesic_distance"], a["path_length"], a["distance_to_goal"], a["success"]
    safe_l = np.where(l_ > 0, l_, 1.0)
    eff = np.where(l_ > 0, l_ / np.maximum(np.maximum(p, l_), 1e-12), 1.0)
    soft = np.where(l_ > 0, np.clip(1.0 - d / safe_l, 0.0, None), (d == 0).astype(float))
    return {
        "success": s,
        "spl": s * eff,
        "soft_spl": soft * eff,
        "distance_to_goal": d,
        "steps": a["steps"],
        "collisions": a["collisions"],
        "path_length": p,
    }


def bootstrap_ci(
    values: np.ndarray | Sequence[float],
    n_boot: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean of `values` (seeded)."""
    x = np.asarray(values, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"values must be a non-empty 1-D array, got shape {x.shape}")
    means = _boot_means({"x": x}, None, n_boot, seed)["x"]
    return _percentiles(means, level)


def bootstrap_ratio_ci(
    num: np.ndarray | Sequence[float],
    den: np.ndarray | Sequence[float],
    n_boot: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the pooled rate sum(num) / sum(den), one (num, den)
    pair per episode (seeded). Why episodes and not steps: the steps of one episode are not
    independent, so whole episodes are resampled."""
    k, d = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    if k.ndim != 1 or k.shape != d.shape or k.size == 0:
        raise ValueError(f"num and den must be non-empty 1-D arrays of one shape, got "
                         f"{k.shape} and {d.shape}")  # fmt: skip
    if (d < 0).any() or d.sum() <= 0:
        raise ValueError("den must be non-negative with a positive sum")
    x = np.divide(k, d, out=np.zeros_like(k), where=d > 0)
    means = _boot_means({"x": x}, {"x": d}, n_boot, seed)["x"]  # weighted by den: pooled
    return _percentiles(means, level)


def _boot_means(
    cols: Mapping[str, np.ndarray], weights: Mapping[str, np.ndarray] | None, n_boot: int, seed: int
) -> dict[str, np.ndarray]:
    """Means of every column over the same `n_boot` resamples (vectorised, chunked).
    `weights[name]` (non-negative) makes that column a weighted mean, over the weighted
    episodes only (NaN where a resample holds none)."""
    if isinstance(n_boot, bool) or not isinstance(n_boot, int) or n_boot < 1:
        raise ValueError(f"n_boot must be a positive integer, got {n_boot!r}")
    n = len(next(iter(cols.values())))
    rng = np.random.default_rng(seed)
    out: dict[str, list[np.ndarray]] = {k: [] for k in cols}
    rows = max(1, _BOOT_CHUNK // n)
    done = 0
    while done < n_boot:
        b = min(rows, n_boot - done)
        idx = rng.integers(0, n, size=(b, n))
        for k, x in cols.items():
            if weights is not None and k in weights:
                w = weights[k][idx]
                tot = w.sum(axis=1)
                with np.errstate(invalid="ignore", divide="ignore"):
                    out[k].append(np.where(tot > 0, (x[idx] * w).sum(axis=1) / tot, np.nan))
            else:
                out[k].append(x[idx].mean(axis=1))
        done += b
    return {k: np.concatenate(v) for k, v in out.items()}


def _percentiles(means: np.ndarray, level: float) -> tuple[float, float]:
    if not 0 < level < 1:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    a = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.nanpercentile(means, [a, 100.0 - a])
    return float(lo), float(hi)


def aggregate(
    records: Sequence[Mapping[str, Any]],
    n_boot: int = 1000,
    seed: int = 0,
    level: float = 0.95,
    tol: float = SPL_TOLERANCE,
) -> dict[str, MetricSummary]:
    """The evaluation's metrics (`METRICS`' names) from its per-episode records, each with
    a `level` percentile-bootstrap interval over `n_boot` seeded resamples of the episodes."""
    per = episode_metrics(records, tol)
    n = len(per["success"])
    succ = per["success"] > 0
    cols = {k: v for k, v in per.items() if not np.isnan(v).any()}
    cols["spl_succ"] = per["spl"]
    boot = _boot_means(cols, {"spl_succ": per["success"]}, n_boot, seed)
    out: dict[str, MetricSummary] = {}
    for name in METRICS:
        if name == "spl_succ":
            k = int(succ.sum())
            if k == 0:
                out[name] = MetricSummary(None, None, None, 0)
                continue
            mean = float(per["spl"][succ].mean())
            lo, hi = _percentiles(boot[name], level)
            out[name] = MetricSummary(mean, lo, hi, k)
        elif name not in cols:  # a record without steps / collisions
            out[name] = MetricSummary(None, None, None, 0)
        else:
            lo, hi = _percentiles(boot[name], level)
            out[name] = MetricSummary(float(per[name].mean()), lo, hi, n)
    return out


def format_table(metrics: Mapping[str, MetricSummary], names: Iterable[str] | None = None) -> str:
    """A plain-text table: metric, mean, 95 % CI, n ("—" for an undefined metric)."""
    names = list(METRICS) if names is None else list(names)
    rows = []
    for name in names:
        m = metrics[name]
        label, dec = METRICS.get(name, (name, 3))
        if m.mean is None:
            rows.append((label, "—", "—", str(m.n)))
        else:
            rows.append((label, f"{m.mean:.{dec}f}", f"[{m.lo:.{dec}f}, {m.hi:.{dec}f}]", str(m.n)))
    header = ("metric", "mean", "95% CI", "n")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(4)]
    lines = [
        "  ".join(
            c.ljust(widths[i]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(row)
        ).rstrip()
        for row in [header, *rows]
    ]
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)
