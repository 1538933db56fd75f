"""Why the switch decides as it does: its log-odds for π^n, split among its inputs.

π^h samples d_t from p(d_t), i.e. from the log-odds ℓ_t = logit(π^n) − logit(classical) of
its network, a function of the frame (RGB, depth), the goal vector, the planners'
proposals, the clock (where the switch reads one), its previous decision and its
recurrent memory r_{t−1}. Integrated gradients (Sundararajan et al., 2017) split
ℓ_t − ℓ_baseline into one share per input, exactly up to the discretisation of the path
(the residual is reported), by integrating the gradient along the straight line from a
baseline to the step's inputs.

The baseline is the episode's own first step: its first frame, goal vector and proposals,
the clock at 0, no previous decision (the start token) and an empty memory. ℓ_0 is what
the switch thought at the start, and the shares answer the question that the hand-over
raises: *what has changed since the start that makes the switch trust π^n now?* — the
time spent, the memory of the episode so far, what is in view, the goal, or the
proposals. (Shares of inputs that did not change are 0 by construction; memory that
merely echoes the clock shows as memory, since the network reads both.)

`switch_attribution` replays a hybrid evaluation's episodes (the same seeds: the same
trajectories, checked against the records) with the switch instrumented, and averages the
shares by window of steps and at the steps where the switch hands over to π^n, and, per
input group (`SHARE_GROUPS`: image, goal, ...), the mean |share| at every step where the
decision changes, either way (``shares_at_handovers``);
`write_attribution` writes them as JSON, a Markdown table and two pictures (the shares by
window, and the longest episode step by step).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hybridnav.planners.neural.policy import CLOCK_KEY, ActorCritic

__all__ = [
    "SHARE_GROUPS",
    "SwitchInputs",
    "attribution_picture",
    "episode_attribution_picture",
    "input_groups",
    "integrated_gradients",
    "shares_at_changes",
    "switch_attribution",
    "write_attribution",
]

MEMORY = "memory"  # the recurrent state r_{t-1}
PREVIOUS = "previous decision"
WINDOW = 50  # steps per window of the summary (the report's hand-over windows)
# The input group of each share, for `shares_at_handovers`: what a reader asks about (is
# it what the camera sees, the goal, the time, ...), not how the network lays its inputs
# out. Odometry is no goal and stays a group of its own; the memory ring is memory.
SHARE_GROUPS = {
    "rgb": "image", "depth": "image", "Egomap*": "image",
    "goal distance": "goal", "goal direction": "goal",
    PREVIOUS: "previous_decision", "clock": "clock", "proposals": "proposals",
    MEMORY: "memory", "memory ring": "memory", "odometry": "odometry",
}  # fmt: skip


@dataclass
class SwitchInputs:
    """What π^h's network reads at one step: the prepared image (C, h, w), the goal vector
    with its extras (G,), the previous-decision token, the mask (0 at an episode's first
    step) and the recurrent state (layers, hidden)."""

    image: torch.Tensor
    goal: torch.Tensor
    token: int
    mask: float
    hidden: torch.Tensor


def input_groups(model: ActorCritic) -> list[tuple[str, str, slice]]:
    """(name, "image" | "goal", slice) of each input the shares are reported for, in the
    order `prepare_observations` lays the channels and the goal vector's columns out."""
    cfg = model.config
    groups: list[tuple[str, str, slice]] = []
    c = 0
    for name, on, n in (("rgb", cfg.rgb, 3), ("depth", cfg.depth, 1)):
        if on:
            groups.append((name, "image", slice(c, c + n)))
            c += n
    if cfg.egomap:
        groups.append(("Egomap*", "image", slice(c, None)))
    g = 3
    groups += [("goal distance", "goal", slice(0, 1)), ("goal direction", "goal", slice(1, 3))]
    for name, n in (("proposals", 8 if cfg.proposals else 0), ("odometry", 2 * cfg.odometry),
                    ("clock", int(cfg.clock)), ("memory ring", cfg.memory_ring)):  # fmt: skip
        if n:
            groups.append((name, "goal", slice(g, g + n)))
            g += n
    return groups


def _log_odds(logits: torch.Tensor) -> torch.Tensor:
    return logits[..., 1] - logits[..., 0]


def integrated_gradients(
    model: ActorCritic, x: SwitchInputs, base: SwitchInputs, steps: int = 32
) -> dict[str, Any]:
    """{"log_odds": ℓ(x), "baseline": ℓ(base), "shares": {input: share}, "residual"}: the
    shares of ℓ(x) − ℓ(base) along the straight path (midpoint rule, `steps` points, all in
    one batch). The memory's baseline is `base.hidden` and the previous decision's the
    embedding of `base.token`; the mask is `x`'s (a zero mask makes the memory irrelevant)."""
    if model.num_actions != 2:
        raise ValueError("integrated_gradients explains a switch (2 actions)")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    alpha = (torch.arange(steps, dtype=torch.float32) + 0.5) / steps
    a4 = alpha.view(-1, 1, 1, 1)
    with torch.no_grad():
        e = model.action_embedding(torch.tensor([x.token, base.token]))
    d_img, d_goal = x.image - base.image, x.goal - base.goal
    d_hid, d_emb = x.hidden - base.hidden, e[0] - e[1]
    img = (base.image[None] + a4 * d_img[None]).requires_grad_()
    goal = (base.goal[None] + alpha[:, None] * d_goal[None]).requires_grad_()
    hid = (base.hidden[:, None] + alpha.view(1, -1, 1) * d_hid[:, None]).requires_grad_()
    emb = (e[1][None] + alpha[:, None] * d_emb[None]).requires_grad_()

    def path_embedding(_module: Any, _inputs: Any, out: torch.Tensor) -> torch.Tensor:
        return emb.view_as(out)  # the previous decision's embedding along the path

    tokens = torch.full((1, steps), int(x.token), dtype=torch.long)
    masks = torch.full((1, steps), float(x.mask))
    handle = model.action_embedding.register_forward_hook(path_embedding)
    try:
        with torch.enable_grad():
            logits, _, _ = model(img, goal, tokens, masks, hid)
            g_img, g_goal, g_hid, g_emb = torch.autograd.grad(
                _log_odds(logits[0]).sum(), [img, goal, hid, emb], allow_unused=True
            )
    finally:
        handle.remove()
    with torch.no_grad():
        ends = [(x.image, x.goal, x.token, x.hidden), (base.image, base.goal, base.token,
                                                       base.hidden)]  # fmt: skip
        lo = []
        for image, gvec, tok, hidden in ends:
            out, _, _ = model(image[None], gvec[None], torch.tensor([[tok]]),
                              torch.tensor([[float(x.mask)]]), hidden[:, None])  # fmt: skip
            lo.append(float(_log_odds(out[0, 0])))

    def total(grad: torch.Tensor | None, delta: torch.Tensor, axis: int) -> torch.Tensor:
        if grad is None:  # an input the network does not read
            return torch.zeros_like(delta)
        return grad.mean(dim=axis) * delta

    a_img, a_goal = total(g_img, d_img, 0), total(g_goal, d_goal, 0)
    shares: dict[str, float] = {}
    for name, kind, sl in input_groups(model):
        part = a_img[sl] if kind == "image" else a_goal[sl]
        shares[name] = float(part.sum())
    shares[PREVIOUS] = float(total(g_emb, d_emb, 0).sum())
    shares[MEMORY] = float(total(g_hid, d_hid, 1).sum())
    residual = (lo[0] - lo[1]) - sum(shares.values())
    return {"log_odds": lo[0], "baseline": lo[1], "shares": shares, "residual": residual}


class _Recorder:
    """Wraps a learned switch's NeuralPlanner.act: keeps what its network read at each step
    (the inputs, rebuilt as `act` builds them, and its state before the step), checks that
    the rebuilt inputs give the log-odds the switch acted on, and explains the chosen steps."""

    def __init__(self, agent: Any, every: int, steps: int) -> None:
        switch = getattr(agent, "switch", None)
        planner = getattr(switch, "planner", None)
        if planner is None or getattr(planner.model, "num_actions", None) != 2:
            raise ValueError("attribution explains a learned switch: evaluate --agent hybrid")
        if planner.model.config.memory_ring:
            raise ValueError("attribution does not support a switch that reads a memory ring")
        self.planner, self.model = planner, planner.model
        self.every, self.steps = int(every), int(steps)
        self.rows: list[dict[str, Any]] = []
        # steps explained only because the decision went back to classical: kept apart, so
        # that `rows` (and the windows) sample the steps they always did
        self.back_rows: list[dict[str, Any]] = []
        self.worst_check = 0.0
        self._first: SwitchInputs | None = None
        self._last_decision: int | None = None
        self._act = planner.act
        planner.act = self.act

    def _inputs(self, obs: Any) -> SwitchInputs:
        p, cfg = self.planner, self.model.config
        batch = {k: np.asarray(v)[None] for k, v in obs.items()}
        if cfg.clock and CLOCK_KEY not in obs:
            batch[CLOCK_KEY] = np.array([[p._steps / p.max_steps]], np.float32)
        image, goal = self.model.prepare(batch)
        return SwitchInputs(image[0], goal[0], int(p._prev_token), float(p._mask),
                            p.hidden[:, 0].clone())  # fmt: skip

    def act(self, obs: Any) -> int:
        step = int(self.planner._steps)
        x = self._inputs(obs)
        if step == 0:
            self._first, self._last_decision = x, None
        d = int(self._act(obs))
        # the rebuilt inputs must be those the switch decided on
        probs = np.clip(self.planner.last_probs, 1e-12, 1.0)
        acted = math.log(probs[1] / probs[0]) * self.planner.temperature
        handover = self._last_decision == 0 and d == 1
        change = self._last_decision is not None and d != self._last_decision
        sampled = step % self.every == 0 or handover or step == 0
        if sampled or change:
            res = integrated_gradients(self.model, x, self._first, self.steps)
            if abs(probs[1] - probs[0]) < 1 - 1e-6:  # log-odds readable from the probs
                self.worst_check = max(self.worst_check, abs(res["log_odds"] - acted))
            row = {"step": step, "decision": d, "handover": handover, "change": change,
                   "p_neural": float(probs[1]), **res}  # fmt: skip
            (self.rows if sampled else self.back_rows).append(row)
        self._last_decision = d
        return d


def _mean_shares(rows: Sequence[dict[str, Any]], names: Sequence[str]) -> dict[str, Any]:
    if not rows:
        return {"n": 0}
    return {
        "n": len(rows),
        "log_odds": float(np.mean([r["log_odds"] for r in rows])),
        "change": float(np.mean([r["log_odds"] - r["baseline"] for r in rows])),
        "p_neural": float(np.mean([r["p_neural"] for r in rows])),
        "shares": {k: float(np.mean([r["shares"][k] for r in rows])) for k in names},
    }


def shares_at_changes(rows: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Per input group (`SHARE_GROUPS`), the mean over `rows` of |the group's share| (the
    sum of its inputs' shares: integrated gradients add up), normalised to sum to 1 over
    the groups the switch has. The absolute value because a share that pushes towards π^n
    at one change and away at the next still mattered at both; the normalisation because
    the changes' sizes differ from switch to switch and the question is which inputs
    carry them. Empty without rows; all 0 where no input moved the log-odds."""
    if not rows:
        return {}
    groups = list(dict.fromkeys(SHARE_GROUPS.get(k, k) for k in rows[0]["shares"]))
    mean = dict.fromkeys(groups, 0.0)
    for r in rows:
        per: dict[str, float] = dict.fromkeys(groups, 0.0)
        for k, v in r["shares"].items():
            per[SHARE_GROUPS.get(k, k)] += float(v)
        for g in groups:
            mean[g] += abs(per[g]) / len(rows)
    total = sum(mean.values())
    return {g: (v / total if total > 0 else 0.0) for g, v in mean.items()}


def switch_attribution(
    run_dir: str | Path,
    data_dir: str | Path | None = None,
    max_episodes: int | None = None,
    every: int = 10,
    steps: int = 32,
    min_steps: int = 0,
    progress: bool = True,
    spread: bool = False,
) -> dict[str, Any]:
    """Replay a learned hybrid's evaluation (its first `max_episodes` episodes of at least
    `min_steps` steps: the hand-overs happen in long ones; with `spread`, that many spread
    evenly over the run instead, since a split's episodes come scene by scene and the
    first ones are one scene's) and explain its switch every
    `every` steps and at every hand-over to π^n (integrated gradients with `steps` points
    from the episode's first step). Returns the rows per episode and their means by window
    of `WINDOW` steps and at hand-overs, and ``shares_at_handovers`` (`shares_at_changes`
    over every step where the decision changed, to π^n or back; the steps explained only
    for a change back lie in each episode's ``back_rows``, not in its ``rows``) with
    ``decision_changes``, the number of those steps."""
    from tqdm import tqdm

    from hybridnav.eval.view import load_replayable, replay

    if every < 1:
        raise ValueError(f"every must be >= 1 step, got {every}")
    run, recs = load_replayable(run_dir, data_dir)
    if run.config.get("agent") != "hybrid":
        raise ValueError(f"{run_dir} is an evaluation of {run.config.get('agent')!r}; "
                         "attribution explains a learned switch: give a `--agent hybrid` run")
    recs = [r for r in recs if int(r["steps"]) >= min_steps]
    if spread and max_episodes is not None and 0 < max_episodes < len(recs):
        pick = np.unique(np.linspace(0, len(recs) - 1, max_episodes).round().astype(int))
        recs = [recs[i] for i in pick]
    else:
        recs = recs[:max_episodes]
    if not recs:
        raise ValueError(f"{run_dir} has no episode of {min_steps} steps or more")
    episodes: list[dict[str, Any]] = []
    worst, names = 0.0, []
    for rec in tqdm(recs, desc="attribution", unit="ep", disable=not progress):
        box: dict[str, _Recorder] = {}

        def instrument(agent: Any, box: dict[str, _Recorder] = box) -> None:
            box["r"] = _Recorder(agent, every, steps)

        replay(run, int(rec["index"]), instrument=instrument)
        r = box["r"]
        worst = max(worst, r.worst_check)
        names = [g for g, _, _ in input_groups(r.model)] + [PREVIOUS, MEMORY]
        episodes.append({"index": int(rec["index"]), "episode_id": rec["episode_id"],
                         "success": bool(rec["success"]), "steps": int(rec["steps"]),
                         "decisions": str(rec.get("decisions", "")), "rows": r.rows,
                         "back_rows": r.back_rows})  # fmt: skip
    rows = [row for ep in episodes for row in ep["rows"]]
    changes = [row for ep in episodes for row in (*ep["rows"], *ep["back_rows"])
               if row["change"]]  # fmt: skip
    top = max(row["step"] for row in rows)
    windows = {}
    for lo in range(0, top + 1, WINDOW):
        inside = [r for r in rows if lo <= r["step"] < lo + WINDOW]
        if inside:
            windows[f"{lo}-{lo + WINDOW - 1}"] = _mean_shares(inside, names)
    return {
        "run": str(run_dir),
        "episodes": len(episodes),
        "every": every,
        "path_steps": steps,
        "baseline": "the episode's first step",
        "min_steps": min_steps,
        "inputs": names,
        "max_abs_residual": float(max(abs(r["residual"]) for r in rows)),
        "max_abs_check": worst,  # rebuilt inputs against the switch's own log-odds
        "windows": windows,
        "handovers": _mean_shares([r for r in rows if r["handover"]], names),
        "shares_at_handovers": shares_at_changes(changes),
        "decision_changes": len(changes),
        "per_episode": episodes,
    }


def _table(result: dict[str, Any]) -> list[str]:
    names = result["inputs"]
    head = "| steps | n | p(π^n) | ℓ − ℓ₀ | " + " | ".join(names) + " |"
    md = [head, "|" + "---|" * (4 + len(names))]
    blocks = [*result["windows"].items()]
    if result["handovers"]["n"]:
        blocks.append(("**hand-overs**", result["handovers"]))
    for label, w in blocks:
        cells = " | ".join(f"{w['shares'][k]:+.2f}" for k in names)
        md.append(f"| {label} | {w['n']} | {w['p_neural']:.2f} | {w['change']:+.2f} | {cells} |")
    return md


_COLOURS = [(70, 130, 200), (40, 40, 40), (220, 120, 30), (150, 90, 200), (60, 170, 90),
            (200, 60, 60), (120, 120, 120), (30, 180, 190), (190, 170, 40), (230, 110, 170),
            (110, 80, 40)]  # fmt: skip


def _line_chart(
    title: str,
    xs: Sequence[float],
    series: Sequence[tuple[str, Sequence[float]]],
    ticks: Sequence[tuple[float, str]],
    strip: Sequence[tuple[float, float, tuple[int, int, int]]] = (),
    ref: tuple[float, str] | None = None,
    xlabel: str = "steps into the episode",
) -> Any:
    """Lines of `series` over `xs` (the last series thick black: the change itself), a
    legend, x `ticks` (position, label), an optional strip of coloured spans under the
    axis (x0, x1, colour: the planner in charge) and a dotted reference level (value,
    label)."""
    from hybridnav.eval.charts import figure, rgb, to_image

    fig, axes = figure(800, 400, nrows=2 if strip else 1, squeeze=False, sharex=True,
                       gridspec_kw={"height_ratios": [14, 1] if strip else [1]})  # fmt: skip
    ax = axes[0, 0]
    ax.axhline(0.0, color="0.65", lw=0.8)
    if ref is not None:
        ax.axhline(ref[0], color="0.35", lw=1.0, ls=":", label=ref[1])
    for j, (label, s) in enumerate(series):
        total = j == len(series) - 1
        colour = "black" if total else rgb(_COLOURS[j % len(_COLOURS)])
        ax.plot(xs, s, color=colour, lw=3.0 if total else 1.6, label=label,
                marker="o" if len(xs) == 1 else None)  # fmt: skip
    ax.set_title(title, fontsize=9)
    ax.set_ylabel(r"share of $\ell_t - \ell_0$ (log-odds for $\pi^n$)", fontsize=8)
    ax.set_xticks([x for x, _ in ticks], [label for _, label in ticks])
    ax.tick_params(labelsize=7)
    ax.grid(True, color="0.92", lw=0.6)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
    if strip:
        band = axes[1, 0]
        for a, b, colour in strip:
            band.axvspan(a, max(b, a + 1), color=rgb(colour), lw=0)
        band.set_yticks([])
        band.set_ylabel("planner", fontsize=7, rotation=0, ha="right", va="center")
        band.tick_params(labelsize=7)
        band.set_xlabel(xlabel, fontsize=8)
    else:
        ax.set_xlabel(xlabel, fontsize=8)
    return to_image(fig)


def attribution_picture(result: dict[str, Any]) -> Any:
    """One line per input: its mean share of ℓ_t − ℓ_0 by window of steps (thick black:
    the change itself, the sum of the shares)."""
    names, wins = result["inputs"], list(result["windows"].values())
    xs = list(range(len(wins)))
    series = [(k, [x["shares"][k] for x in wins]) for k in names]
    series.append(("change (sum)", [x["change"] for x in wins]))
    every = max(1, len(wins) // 6)
    ticks = [(i, label) for i, label in enumerate(result["windows"]) if i % every == 0]
    return _line_chart("what moves the switch's log-odds for the neural planner since the "
                       "episode's first step\n(mean by window of steps)", xs, series,
                       ticks, xlabel="window of steps into the episode")  # fmt: skip


def episode_attribution_picture(episode: dict[str, Any], names: Sequence[str]) -> Any:
    """One episode: each input's share of ℓ_t − ℓ_0 at the explained steps, and under the
    axis the planner chosen at every step (orange classical, blue π^n, as in Fig. 4)."""
    from hybridnav.eval.viz import DECISION_COLOURS

    rows = episode["rows"]
    xs = [r["step"] for r in rows]
    series = [(k, [r["shares"][k] for r in rows]) for k in names]
    series.append(("change (sum)", [r["log_odds"] - r["baseline"] for r in rows]))
    dec = episode.get("decisions", "")
    strip, a = [], 0
    for t in range(1, len(dec) + 1):  # runs of one decision
        if t == len(dec) or dec[t] != dec[a]:
            strip.append((a, t, DECISION_COLOURS[int(dec[a])]))
            a = t
    top = max(xs[-1], len(dec))
    ticks = [(x, str(x)) for x in range(0, top + 1, max(50, 50 * (top // 300)))]
    outcome = "success" if episode["success"] else "failure"
    base = rows[0]["baseline"]  # where the change reaches -l_0, p(π^n) is 0.5
    return _line_chart(f"episode {episode['episode_id']} ({episode['steps']} steps, {outcome}): "
                       "shares of the switch's log-odds change since step 0\n"
                       f"($\\ell_0$ = {base:+.1f}; under the axis: orange classical, "
                       "blue $\\pi^n$)",
                       xs, series, ticks, strip,
                       ref=(-base, r"p($\pi^n$) = 0.5 above"))  # fmt: skip


def write_attribution(result: dict[str, Any], out: str | Path) -> dict[str, Path]:
    """attribution.json (every explained step), attribution.md (the table),
    attribution.png (the picture) and attribution_episode.png (the longest episode's
    shares step by step) in `out`."""
    from hybridnav.eval.viz import save_png

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "attribution.json", "md": out / "attribution.md",
             "png": out / "attribution.png"}  # fmt: skip
    paths["json"].write_text(json.dumps(result, indent=1) + "\n")
    md = [
        f"Integrated gradients of the switch's log-odds for π^n (ℓ, {result['path_steps']} "
        f"path points) from {result['baseline']}, every {result['every']} steps and at every "
        f"hand-over, {result['episodes']} episodes of {result['run']}: the mean share of "
        "ℓ_t − ℓ_0 each input takes (the shares sum to the change; largest residual "
        f"{result['max_abs_residual']:.3f}).",
        "",
        *_table(result),
    ]
    groups = result.get("shares_at_handovers") or {}
    if groups:
        md += ["", f"At the {result['decision_changes']} steps where the decision changed "
               "(either way), each input group's mean |share|, normalised to sum to 1:", "",
               "| " + " | ".join(groups) + " |", "|" + "---|" * len(groups),
               "| " + " | ".join(f"{v:.2f}" for v in groups.values()) + " |"]  # fmt: skip
    paths["md"].write_text("\n".join(md) + "\n")
    save_png(attribution_picture(result), paths["png"])
    longest = max(result["per_episode"], key=lambda ep: ep["steps"])
    paths["episode_png"] = save_png(episode_attribution_picture(longest, result["inputs"]),
                                    out / "attribution_episode.png")  # fmt: skip
    return paths
