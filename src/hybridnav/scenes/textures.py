"""Small seeded procedural textures (numpy only) for floors, walls and carpets.

Texture variety matters for the paper's question: a learned planner must not key on
one floor pattern, and textured floors are what make RGB useful for odometry. Every
texture tiles seamlessly (all noise wraps around), so faces can repeat it with UVs in
metres. Images are tiny (64-128 px) to keep scenes light for CPU rendering.
"""

from __future__ import annotations

import numpy as np


def _wrap_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smooth periodic value noise in [0, 1]: a coarse random grid, bilinearly upsampled
    with wrap-around so that the texture tiles."""
    grid = rng.random((cells, cells))
    t = np.arange(size) * cells / size
    i0 = np.floor(t).astype(int)
    f = t - i0
    f = f * f * (3.0 - 2.0 * f)  # smoothstep, no visible grid lines
    i1 = (i0 + 1) % cells
    rows = grid[i0] * (1 - f)[:, None] + grid[i1] * f[:, None]
    return rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :]


def _to_image(rgb: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def wood_planks(
    rng: np.random.Generator, color: tuple[int, int, int], size: int = 128, planks: int = 6
) -> np.ndarray:
    """Planks running along u: one tint per plank, grain streaks, dark joints, staggered
    butt joints. One texture tile spans `planks` plank widths."""
    base = np.asarray(color, float)
    img = np.empty((size, size, 3))
    ph = size // planks
    v = np.arange(size)
    grain = _wrap_noise(rng, size, 32)[:, :1] * 0.6 + _wrap_noise(rng, size, 4) * 0.4
    for p in range(planks):
        rows = slice(p * ph, size if p == planks - 1 else (p + 1) * ph)
        tint = 0.82 + 0.3 * rng.random()
        img[rows] = base * tint
        joint = int(rng.integers(0, size))
        img[rows, joint : joint + 1] *= 0.55
    img *= (0.85 + 0.25 * grain)[..., None]
    img[(v % ph) == 0] *= 0.6  # joints between planks
    return _to_image(img)


def tiles(
    rng: np.random.Generator,
    color: tuple[int, int, int],
    size: int = 64,
    n: int = 2,
    grout: tuple[int, int, int] = (90, 90, 90),
) -> np.ndarray:
    """An n x n grid of square tiles with grout lines, a slight per-tile tint and a
    checker option (every other tile a second colour)."""
    base = np.asarray(color, float)
    second = base * (0.55 + 0.4 * rng.random()) if rng.random() < 0.4 else base
    ts = size // n
    yy, xx = np.mgrid[0:size, 0:size]
    ti, tj = yy // ts, xx // ts
    checker = ((ti + tj) % 2 == 1)[..., None]
    tint = (0.92 + 0.12 * rng.random((n, n)))[ti, tj][..., None]
    img = np.where(checker, second, base) * tint
    img *= (0.95 + 0.08 * _wrap_noise(rng, size, 16))[..., None]
    line = ((yy % ts) < 2) | ((xx % ts) < 2)
    img[line] = grout
    return _to_image(img)


def carpet(rng: np.random.Generator, color: tuple[int, int, int], size: int = 64) -> np.ndarray:
    """Fibre noise over a soft mottle, optionally with a woven border stripe pattern."""
    base = np.asarray(color, float)
    fine = rng.random((size, size))
    mottle = _wrap_noise(rng, size, 8)
    img = base * (0.75 + 0.2 * mottle + 0.15 * fine)[..., None]
    if rng.random() < 0.5:
        stripe = (np.arange(size) // (size // 8)) % 2 == 0
        img[:, stripe] *= 0.85
    return _to_image(img)


def plaster(rng: np.random.Generator, size: int = 64, level: float = 235.0) -> np.ndarray:
    """Near-white grey plaster with low-contrast blotches; walls multiply it with their
    vertex colour so one texture serves every room's paint."""
    n = 0.6 * _wrap_noise(rng, size, 8) + 0.4 * _wrap_noise(rng, size, 32)
    grain = rng.random((size, size)) * 0.04
    v = level * (0.9 + 0.12 * n + grain)
    return _to_image(np.repeat(v[..., None], 3, axis=2))


def dots(rng: np.random.Generator, size: int = 64, level: float = 235.0) -> np.ndarray:
    """Wallpaper: a square lattice of soft dots in grey, tinted by the vertex colour. It
    looks the same whichever way the wall's UV axes run (box faces differ in that)."""
    period = int(rng.choice([8, 16]))
    yy, xx = np.mgrid[0:size, 0:size]
    d2 = ((yy % period) - period / 2) ** 2 + ((xx % period) - period / 2) ** 2
    dot = d2 < (period * 0.22) ** 2
    v = level * np.where(dot, 0.84, 1.0) * (0.96 + 0.05 * _wrap_noise(rng, size, 16))
    return _to_image(np.repeat(v[..., None], 3, axis=2))
