"""Pictures people look at instead of reading numbers: top-down maps and sensor frames."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from hybridnav.scenes.failure_modes import MODES, FailureSite
from hybridnav.scenes.footprints import highest_surface
from hybridnav.scenes.navmesh import NavGrid
from hybridnav.scenes.scene import CLASS_COLORS, Scene, SemanticClass

_CLASS_LUT = np.zeros((256, 3), np.uint8)
for _c, _rgb in CLASS_COLORS.items():
    _CLASS_LUT[int(_c)] = _rgb

# A perceptually ordered ramp (dark blue -> teal -> yellow) for depth images.
_RAMP = np.array(
    [[13, 8, 135], [84, 2, 163], [139, 10, 165], [185, 50, 137], [219, 92, 104],
     [244, 136, 73], [254, 188, 43], [240, 249, 33]],
    dtype=np.float64,
)

# The planner chosen at a step, in every picture of a hybrid's episode: orange classical,
# blue neural (the paper's Fig. 4).
DECISION_COLOURS = {0: (230, 120, 0), 1: (30, 70, 230)}



def depth_to_rgb(depth: np.ndarray, max_depth: float = 10.0) -> np.ndarray:
    """Colour a depth image (metres); 0 (no return) is drawn black."""
    d = np.clip(np.nan_to_num(depth, nan=0.0) / max_depth, 0.0, 1.0)
    x = d * (len(_RAMP) - 1)
    lo = np.floor(x).astype(int).clip(0, len(_RAMP) - 2)
    t = (x - lo)[..., None]
    rgb = (1 - t) * _RAMP[lo] + t * _RAMP[lo + 1]
    rgb[depth <= 0] = 0
    return rgb.astype(np.uint8)


def semantic_to_rgb(semantic: np.ndarray) -> np.ndarray:
    """Colour a semantic-class image with the scene classes' palette."""
    return _CLASS_LUT[np.asarray(semantic, dtype=np.uint8)]


def topdown_classes(scene: Scene, grid: NavGrid, ceiling_clearance: float = 2.2) -> np.ndarray:
    """(nz, nx) class id of the highest surface in each grid cell, ceilings excluded.

    Heights above `ceiling_clearance` over the floor are ignored so that lintels and
    lamps do not hide what stands on the floor.
    """
    keep = np.flatnonzero(scene.face_class != SemanticClass.CEILING)
    tri = scene.vertices[scene.faces[keep]]
    y0, y1 = grid.floor_y - 0.2, grid.floor_y + ceiling_clearance
    _, owner = highest_surface(tri, grid.origin, grid.cell, grid.navigable.shape, y0, y1)
    out = np.zeros(owner.shape, np.uint8)
    hit = owner >= 0
    out[hit] = scene.face_class[keep[owner[hit]]]
    return out


MAX_PICTURE_SIDE = 8192  # pixels: `topdown_map` lowers its scale to stay under it

# One outline colour per failure mode (`topdown_map(sites=...)`), in MODES order.
MODE_COLORS: dict[str, tuple[int, int, int]] = dict(zip(MODES, (
    (0, 90, 255), (120, 200, 255), (0, 200, 200), (40, 40, 40), (255, 120, 0),
    (160, 60, 20), (200, 0, 200), (255, 0, 80), (230, 200, 0),
), strict=True))  # fmt: skip


def topdown_map(
    scene: Scene,
    grid: NavGrid,
    scale: int = 4,
    path: Sequence[np.ndarray] | None = None,
    legend: bool = True,
    classes: np.ndarray | None = None,
    sites: Sequence[FailureSite] | None = None,
) -> Image.Image:
    """Top-down picture: classes coloured, navigable area shaded green, north (-z) up.

    `path`: optional world points drawn as a line (an agent's trajectory). `classes`: the
    scene's `topdown_classes` if already computed (they take seconds on an apartment).
    `sites`: failure-mode sites (`sites_of(scene)`) outlined in their mode's colour, so
    that one sees where the world tries to fool a planner. `scale` (pixels per cell) is
    lowered where the picture would pass MAX_PICTURE_SIDE pixels a side (never below 1).
    """
    classes = topdown_classes(scene, grid) if classes is None else classes
    # A hall-sized mesh at 5 cm is thousands of cells a side: keep the picture viewable.
    scale = max(1, min(int(scale), MAX_PICTURE_SIDE // max(grid.navigable.shape)))
    rgb = semantic_to_rgb(classes).astype(np.float64)
    rgb[classes == SemanticClass.UNKNOWN] = 255
    nav = grid.navigable
    rgb[nav] = 0.55 * rgb[nav] + 0.45 * np.array([90, 200, 120])
    img = Image.fromarray(rgb.astype(np.uint8)).resize(
        (nav.shape[1] * scale, nav.shape[0] * scale), Image.NEAREST
    )
    draw = ImageDraw.Draw(img)
    if path is not None and len(path) > 1:
        rc = grid.world_to_cell(np.asarray(path, dtype=float))
        xy = [((c + 0.5) * scale, (r + 0.5) * scale) for r, c in rc]
        draw.line(xy, fill=(20, 20, 220), width=max(1, scale // 2))
    for site in sites or ():
        x0, z0, x1, z1 = site.rect
        (r0, c0), (r1, c1) = grid.world_to_cell(np.array([[x0, z0], [x1, z1]]))
        draw.rectangle([c0 * scale, r0 * scale, (c1 + 1) * scale - 1, (r1 + 1) * scale - 1],
                       outline=MODE_COLORS[site.mode], width=max(1, scale // 2))  # fmt: skip
    if legend:
        present = sorted(set(np.unique(classes).tolist()) - {0})
        modes = [m for m in MODES if any(s.mode == m for s in sites or ())]
        img = _add_legend(img, [SemanticClass(c) for c in present], modes)
    return img


def _add_legend(img: Image.Image, classes: list[SemanticClass], modes: Sequence[str] = ()
                ) -> Image.Image:  # fmt: skip
    font = ImageFont.load_default()
    row = 14
    width = 130
    rows = len(classes) + len(modes) + 2 + (1 if modes else 0)
    out = Image.new("RGB", (img.width + width, max(img.height, row * rows)), "white")
    out.paste(img, (0, 0))
    d = ImageDraw.Draw(out)
    x0 = img.width + 8
    d.rectangle([x0, 4, x0 + 10, 14], fill=(90, 200, 120))
    d.text((x0 + 14, 3), "navigable", fill="black", font=font)
    for k, c in enumerate(classes, start=1):
        y = 4 + k * row
        d.rectangle([x0, y, x0 + 10, y + 10], fill=CLASS_COLORS[c])
        d.text((x0 + 14, y - 1), c.name.lower().replace("_", " "), fill="black", font=font)
    for k, m in enumerate(modes, start=len(classes) + 2):
        y = 4 + k * row
        d.rectangle([x0, y, x0 + 10, y + 10], outline=MODE_COLORS[m], width=2)
        d.text((x0 + 14, y - 1), m.replace("_", " "), fill="black", font=font)
    return out


def frame_strip(frames: Sequence, max_depth: float = 10.0) -> Image.Image:
    """Rows of RGB | depth | semantic for a sequence of rendered frames."""
    rows = []
    for f in frames:
        rows.append(np.concatenate([f.rgb, depth_to_rgb(f.depth, max_depth),
                                    semantic_to_rgb(f.semantic)], axis=1))
    return Image.fromarray(np.concatenate(rows, axis=0))


def save_png(img: Image.Image, path: str | Path) -> Path:
    """Write a PNG atomically (a killed job never leaves half a picture)."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(21, "Is a directory", str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        img.save(tmp, format="PNG")
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
