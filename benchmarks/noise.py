"""Depth noise cost per frame on this machine: the material stage and the ``none``,
``redwood`` and ``redwood+`` models, at both camera presets' image sizes.

    python benchmarks/noise.py            # ~6 s on 2 cores
    python benchmarks/noise.py --quick    # ~2 s

Prints ONE JSON object: median milliseconds per frame (single thread, models reused across
frames as an env does). The noise models run their compiled (numba) loops; ``*_numpy`` keys
are the same models on their NumPy path (the same output bits), for comparison.
``sensor_materials`` is the material stage as the env runs it, from the renderer's
"sensor" images (`SensorMaterials`) instead of depth + depth_opaque + material.

The frame is a seeded synthetic view: a floor ramp and walls from
0.3 to 12 m (so some depth lies beyond T = 10 m), 2 % no-return pixels, and a material
image with a glass and a dark region (10 % of the pixels each).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

import hybridnav.sim.noise as noise_module
from hybridnav.scenes.scene import Material
from hybridnav.sim.noise import SensorMaterials, apply_materials, make_depth_noise

SIZES = {"locobot_160x120": (120, 160), "sim_eval_256x256": (256, 256)}


def synthetic_frame(h: int, w: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    rows = np.linspace(0.0, 1.0, h)[:, None]
    cols = np.linspace(0.0, 1.0, w)[None, :]
    walls = 0.3 + 11.7 * (0.5 + 0.5 * np.sin(3.0 * cols + 1.0)) * np.ones_like(rows)
    floor = 1.0 / np.maximum(rows - 0.5, 1e-3) * 0.4
    depth = np.where(rows > 0.6, np.minimum(floor, walls), walls).astype(np.float32)
    depth[rng.random((h, w)) < 0.02] = 0.0
    opaque = depth + np.float32(1.5)
    material = np.full((h, w), Material.MATTE, np.uint8)
    material[: h // 3, : int(0.3 * w)] = Material.GLASS
    material[h // 2 :, int(0.8 * w) :] = Material.DARK
    return depth, opaque, material


def median_ms(fn, frames: int) -> float:
    fn()  # warm-up: builds the per-size grids
    times = np.empty(frames)
    for i in range(frames):
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    return round(float(np.median(times)) * 1e3, 4)


def measure_size(h: int, w: int, frames: int) -> dict[str, float]:
    depth, opaque, material = synthetic_frame(h, w)
    rng = np.random.default_rng(0)
    r: dict[str, float] = {}
    r["materials"] = median_ms(
        lambda: apply_materials(depth, opaque, material, rng, dark_dropout=0.5), frames
    )
    for name in ("none", "redwood", "redwood+"):
        model = make_depth_noise(name)
        r[name] = median_ms(lambda model=model: model(depth, rng), frames)
    plus = make_depth_noise("redwood+")
    r["materials+redwood+"] = median_ms(
        lambda: plus(apply_materials(depth, opaque, material, rng), rng), frames
    )
    glass, dark = material == Material.GLASS, material == Material.DARK
    sensor = (np.where(dark, -1, 1) * np.where(glass, opaque, depth)).astype(np.float32)
    alpha = np.where(glass, 197, 255).astype(np.uint8)  # one pane over an opaque surface
    materials = SensorMaterials(dark_dropout=0.5)
    r["sensor_materials"] = median_ms(lambda: materials(sensor, alpha, rng), frames)
    r["sensor_materials+redwood+"] = median_ms(
        lambda: plus(materials(sensor, alpha, rng), rng), frames
    )
    saved = noise_module._KERNEL
    noise_module._KERNEL = False  # the NumPy path
    try:
        for name in ("redwood", "redwood+"):
            model = make_depth_noise(name)
            r[name + "_numpy"] = median_ms(lambda model=model: model(depth, rng), frames)
    finally:
        noise_module._KERNEL = saved
    return r


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames")
    parser.add_argument("--frames", type=int, default=None, help="frames per measurement")
    args = parser.parse_args()
    frames = args.frames or (200 if args.quick else 1000)
    result: dict = {
        "unit": "ms_per_frame_median",
        "frames_per_measurement": frames,
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "numpy": np.__version__,
        "compiled": noise_module._kernel() is not None,
        "target_ms_256x256": 2.0,
    }
    for label, (h, w) in SIZES.items():
        result[label] = measure_size(h, w, frames)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
