"""Datasets of the episodes an agent found hard, for training on them more often.

A switch can only learn when to leave the classical planner from episodes where leaving it
pays, and those are rare (the classical planner fails few val episodes under Redwood+:
docs/results.md, Table I). `hard_dataset` reads evaluation runs on a dataset or split,
picks the episodes that failed (or scored an SPL below a threshold) in any of them, and
writes a Habitat PointNav dataset with the split's episodes plus extra copies of the hard
ones (or the hard ones alone). The trainer shuffles a dataset's episodes, so `repeat`
copies make a hard episode `repeat` times as likely; each copy has its own id, hence its
own noise seed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hybridnav.eval.view import load_run
from hybridnav.sim.episodes import Episode, write_dataset

COPY_SEPARATOR = "~"  # copy k of episode "12" is "12~k"


def is_hard(record: dict[str, Any], max_spl: float | None) -> bool:
    """A failure, or (with `max_spl`) a success whose SPL is below it."""
    if not record.get("success"):
        return True
    return max_spl is not None and float(record.get("spl", 0.0)) < max_spl


def hard_dataset(
    runs: Sequence[str | Path],
    out: str | Path,
    repeat: int = 4,
    max_spl: float | None = None,
    only_hard: bool = False,
    data_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Write the dataset (see the module docstring) and return what went into it: the
    source, the scenes root to train with, counts, and the hard episodes' ids."""
    if not runs:
        raise ValueError("give at least one evaluation run folder")
    if int(repeat) != repeat or repeat < 1:
        raise ValueError(f"repeat must be a whole number >= 1, got {repeat}")
    if max_spl is not None and not (math.isfinite(max_spl) and 0.0 < max_spl <= 1.0):
        raise ValueError(f"max_spl must be in (0, 1], got {max_spl}")
    loaded = [load_run(r, data_dir) for r in runs]
    first = loaded[0]
    for run in loaded[1:]:
        if run.config.get("episodes_digest") != first.config.get("episodes_digest"):
            raise ValueError(
                f"{run.path} and {first.path} were evaluated on different episodes "
                f"({run.config['source']} / {first.config['source']}); give runs of one "
                "dataset or split"
            )
    hard: set[int] = set()
    evaluated: set[int] = set()
    for run in loaded:
        evaluated |= set(run.records)
        hard |= {i for i, rec in run.records.items() if is_hard(rec, max_spl)}
    if not evaluated:
        raise ValueError(f"{first.path}: no evaluated episodes yet")
    if first.config["source"].get("split") == "val":
        raise ValueError(
            f"{first.path} ran on the val split, which is for reporting only: training on its "
            "episodes would leak them into the numbers; find hard episodes on the custom split"
        )
    episodes: list[Episode] = first.episodes
    taken = [ep for i, ep in enumerate(episodes) if not only_hard or i in hard]
    # the hard ones `repeat` times in all: once among `taken`, then `repeat - 1` copies
    taken += [
        dataclasses.replace(episodes[i], episode_id=f"{episodes[i].episode_id}{COPY_SEPARATOR}{k}")
        for k in range(1, int(repeat))
        for i in sorted(hard)
    ]
    if not taken:
        raise ValueError(
            f"no hard episodes among the {len(evaluated)} evaluated in {', '.join(map(str, runs))}"
            " and --only-hard leaves nothing to write; count low-SPL successes too with --max-spl"
        )
    path = write_dataset(taken, out)
    return {
        "dataset": str(path),
        "source": first.config["source"],
        "scenes": str(first.scenes_root),
        "episodes": len(taken),
        "evaluated": len(evaluated),
        "source_episodes": len(episodes),
        "hard": [episodes[i].episode_id for i in sorted(hard)],
    }
