"""How closely the built-in fits of the Redwood distortion table reproduce the published
table's depth error on a wall: error std, bias and dropouts per depth for the table,
``fit-v1`` and ``fit-v2``, and each fit's std over the table's.

    python benchmarks/redwood_fit.py                 # ~3 s; the table from ../shared/data
    python benchmarks/redwood_fit.py --table PATH    # habitat-sim's redwood-depth-dist-model.npy

Prints ONE JSON object. The scene is a fronto-parallel wall at each depth (constant depth
image), 256x256 (the sim-eval camera's size), Redwood noise at multiplier 1; the error is
over the returned pixels of `--frames` frames (seeds 0, 1, ...), the same draws for every
table. Without the table (no file at the default place, no ``--table``, no
``$HYBRIDNAV_REDWOOD_TABLE``) only the fits are measured and the ratios are null.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

from hybridnav.sim.noise import REDWOOD_FITS, TABLE_ENV_VAR, RedwoodNoise

DEPTHS = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0, 8.5, 9.0,
          9.5)  # fmt: skip
DEFAULT_TABLE = Path(__file__).resolve().parents[2] / "shared/data/redwood-depth-dist-model.npy"


def wall_statistics(
    model: RedwoodNoise, z: float, frames: int, size: int = 256
) -> dict[str, float]:
    """Bias and std (m) of the error over the returned pixels, and the dropout fraction."""
    depth = np.full((size, size), z, np.float32)
    errors, dropped = [], 0
    for seed in range(frames):
        out = model(depth, np.random.default_rng(seed))
        errors.append(out[out > 0] - np.float32(z))
        dropped += int((out == 0).sum())
    e = np.concatenate(errors).astype(np.float64)
    n = frames * size * size
    return {"bias": float(e.mean()), "std": float(e.std()), "dropout": dropped / n}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", default=None, help="the published table (.npy)")
    parser.add_argument("--frames", type=int, default=6, help="frames per depth")
    args = parser.parse_args()
    if args.table is not None and not Path(args.table).is_file():
        parser.error(f"--table {args.table}: no such file")
    path = args.table or os.environ.get(TABLE_ENV_VAR) or DEFAULT_TABLE
    path = Path(path) if Path(path).is_file() else None
    os.environ.pop(TABLE_ENV_VAR, None)  # the fits must be the fits
    models = {fit: RedwoodNoise(table=fit) for fit in REDWOOD_FITS}
    if path is not None:
        models = {"table": RedwoodNoise(table_path=path), **models}
    rows = []
    for z in DEPTHS:
        row: dict = {"depth": z}
        for name, model in models.items():
            row[name] = wall_statistics(model, z, args.frames)
        for fit in REDWOOD_FITS:
            ratio = row[fit]["std"] / row["table"]["std"] if path is not None else None
            row[f"{fit}/table_std"] = None if ratio is None else round(ratio, 4)
        for name in models:
            row[name] = {k: round(v, 6) for k, v in row[name].items()}
        rows.append(row)

    def worst(fit: str) -> float | None:
        if path is None:
            return None
        return round(max(abs(r[f"{fit}/table_std"] - 1.0) for r in rows), 4)

    result = {
        "unit": "metres; std ratio fit / table",
        "image": "256x256 wall, redwood, multiplier 1",
        "frames_per_depth": args.frames,
        "table": None if path is None else str(path),
        "worst_std_deviation": {fit: worst(fit) for fit in REDWOOD_FITS},
        "depths": rows,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
