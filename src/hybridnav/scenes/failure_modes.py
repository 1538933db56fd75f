"""Where a scene can fool a planner: the failure-mode sites recorded in its metadata.

The procedural generator places objects that break depth mapping or learned perception for
a physical reason (a mirror, a glass door, a shoe below the map's height band, a scan's
floating fragment, ...). Each one is recorded as a `FailureSite` in
``scene.meta.extra["failure_modes"]`` with its footprint, so that analyses can ask which
modes lay near an episode's path or its collisions without looking at the mesh again.
Scenes loaded from scans carry no sites: for them every query answers "none".
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# The modes, in the order reports list them. Each is a physical effect (see
# docs/failure_modes.md for the sources); "kind" in a site names the object.
MODES: tuple[str, ...] = (
    "mirror",  # reflective surfaces: depth is the optical path, RGB the reflected room
    "glossy_floor",  # polished floors: no IR return at grazing incidence
    "glass",  # transparent: depth sees through doors, partitions, table tops
    "ir_absorbing",  # black leather, TV screens: no IR return
    "low_obstacle",  # too high to drive over, below the map's lower height cut
    "overhang",  # shelves, counters, table tops above free floor, unseen when near
    "thin_structure",  # legs, railings, stems thinner than a depth pixel at range
    "scan_artifact",  # holes, lost parts, floating fragments: camera and body disagree
    "tight_passage",  # doorways and gaps within a few cm of the robot's width
)

NEAR_PATH = 1.0  # metres: a site this close to an episode's path was "on the way"


@dataclass(frozen=True)
class FailureSite:
    """One object or patch that exhibits a failure mode.

    rect: its top-down footprint (x0, z0, x1, z1), world metres; y: its height span.
    """

    mode: str
    kind: str
    rect: tuple[float, float, float, float]
    y: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown failure mode {self.mode!r}; modes are {', '.join(MODES)}")
        x0, z0, x1, z1 = self.rect
        if not (x0 <= x1 and z0 <= z1):
            raise ValueError(f"failure site {self.kind!r}: rect {self.rect} is not x0<=x1, z0<=z1")

    def to_dict(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "kind": self.kind,
            "rect": [round(float(v), 4) for v in self.rect],
            "y": [round(float(v), 4) for v in self.y],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FailureSite:
        return cls(str(d["mode"]), str(d["kind"]), tuple(d["rect"]), tuple(d.get("y", (0, 0))))

    def distance(self, x: float, z: float) -> float:
        """Top-down distance from (x, z) to the footprint (0 inside)."""
        x0, z0, x1, z1 = self.rect
        dx = max(x0 - x, 0.0, x - x1)
        dz = max(z0 - z, 0.0, z - z1)
        return math.hypot(dx, dz)


def sites_of(meta_or_extra: Any) -> list[FailureSite]:
    """The sites recorded for a scene: pass a `Scene`, its `SceneMeta` or its ``extra``."""
    extra = meta_or_extra
    if hasattr(extra, "meta"):
        extra = extra.meta
    if hasattr(extra, "extra"):
        extra = extra.extra
    if not isinstance(extra, dict):
        return []
    return [FailureSite.from_dict(d) for d in extra.get("failure_modes", ())]


def _rects(sites: Sequence[FailureSite]) -> np.ndarray:
    return np.array([s.rect for s in sites], np.float64).reshape(-1, 4)


def distances_to_points(sites: Sequence[FailureSite], xz: np.ndarray) -> np.ndarray:
    """(n_sites, n_points) top-down distances from each site's footprint to each point."""
    pts = np.asarray(xz, np.float64).reshape(-1, 2)
    r = _rects(sites)
    dx = np.maximum.reduce([r[:, :1] - pts[None, :, 0], np.zeros((len(r), len(pts))),
                            pts[None, :, 0] - r[:, 2:3]])  # fmt: skip
    dz = np.maximum.reduce([r[:, 1:2] - pts[None, :, 1], np.zeros((len(r), len(pts))),
                            pts[None, :, 1] - r[:, 3:4]])  # fmt: skip
    return np.hypot(dx, dz)


def modes_near_path(
    sites: Sequence[FailureSite], path_xz: np.ndarray, radius: float = NEAR_PATH
) -> list[str]:
    """The modes with a site within `radius` of any point of the path, in `MODES` order.

    The path is the agent's positions, one per step (0.25 m apart at most), so checking
    the points is within a few cm of checking the segments."""
    if not sites or len(path_xz) == 0:
        return []
    near = (distances_to_points(sites, path_xz) <= radius).any(axis=1)
    found = {s.mode for s, n in zip(sites, near, strict=True) if n}
    return [m for m in MODES if m in found]


def nearest_site(
    sites: Sequence[FailureSite], x: float, z: float, within: float = NEAR_PATH
) -> FailureSite | None:
    """The site nearest to (x, z) if it lies within `within` metres, else None."""
    if not sites:
        return None
    d = distances_to_points(sites, np.array([[x, z]]))[:, 0]
    i = int(np.argmin(d))
    return sites[i] if d[i] <= within else None


def count_by_mode(sites: Iterable[FailureSite]) -> dict[str, int]:
    """Number of sites per mode (every mode listed, zeros included)."""
    out = dict.fromkeys(MODES, 0)
    for s in sites:
        out[s.mode] += 1
    return out


__all__ = [
    "MODES",
    "NEAR_PATH",
    "FailureSite",
    "count_by_mode",
    "distances_to_points",
    "modes_near_path",
    "nearest_site",
    "sites_of",
]
