"""Which way is up: a check that a mesh is read with the axis its floors face.

A z-up scan read as y-up still gives a navigable grid (the walls that face up become
"floor"), so the mistake is silent: half the area, episodes on the face of a wall. What
tells the axes apart is the floor: under the right axis most upward-facing area lies at
one height (a level), while under a wrong one the faces that point "up" are walls, each
at its own coordinate. Ceilings and walls do not enter, so closed scans and open floor
plans are judged alike.
"""

from __future__ import annotations

import numpy as np

from hybridnav.scenes.scene import Scene

THINNER = 1.5  # the mesh must span this many times less along the other axis
_BIN = 0.1  # metres: height bins of the level histogram (two adjacent bins form a level)
_UP = 0.85  # normal . up above this: a face looks up (about 32 degrees of slope)


def level_area(scene: Scene, up: np.ndarray) -> float:
    """m² of upward-facing faces (along `up`) within 0.2 m of one height: the largest
    floor the mesh would have if `up` were up."""
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    normals, areas = scene.face_normals(), scene.face_areas()
    facing = (normals @ up > _UP) & np.isfinite(areas)
    if not facing.any():
        return 0.0
    height = scene.vertices[scene.faces[facing]].mean(axis=1) @ up
    bins = np.floor((height - height.min()) / _BIN).astype(np.int64)
    hist = np.bincount(bins, weights=areas[facing])
    return float((hist + np.r_[hist[1:], 0.0]).max())


def span(scene: Scene, axis: np.ndarray) -> float:
    """Metres between the 2nd and 98th area-weighted percentiles of the face centres along
    `axis`: the mesh's extent, unmoved by a few floating fragments."""
    areas = scene.face_areas()
    ok = np.isfinite(areas) & (areas > 0)
    if not ok.any():
        return 0.0
    x = scene.vertices[scene.faces[ok]].mean(axis=1) @ np.asarray(axis, np.float64)
    order = np.argsort(x)
    cum = np.cumsum(areas[ok][order]) / areas[ok].sum()
    lo, hi = np.searchsorted(cum, [0.02, 0.98])
    return float(x[order][min(hi, len(x) - 1)] - x[order][lo])


def other_axis_fits(scene: Scene, up: str) -> str | None:
    """A sentence when the axis `up` did not pick fits the mesh far better, else None."""
    other = "z" if up == "y" else "y"
    # Loaded with up=z, the file's y axis lies along -z of the scene (loaders' rotation).
    alt = np.array([0.0, 0.0, 1.0]) if up == "y" else np.array([0.0, 0.0, -1.0])
    y = np.array([0.0, 1.0, 0.0])
    here, there = level_area(scene, y), level_area(scene, alt)
    tall, thin = span(scene, y), span(scene, alt)
    if there > here and tall > THINNER * thin:
        return (
            f"read with up={up} it is {tall:.1f} m tall and its largest floor is {here:.1f} m²; "
            f"with up={other} it would be {thin:.1f} m tall with {there:.1f} m² of floor: it "
            f"is probably {other}-up. Pass --up {other} (or --up {up} to keep this reading)"
        )
    return None
