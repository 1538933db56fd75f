"""Furnishing one room: where each piece of furniture goes, the way people place it.

Big things stand with their back to a wall, tables stand free with room to walk around
them, plants go in corners, clutter lies about. Passability is kept by construction:
a clearance zone in front of every door and a walking lane joining the room's doors are
reserved before anything is placed, and nothing may stand in them (a carpet may lie
there: it is walkable). The generator's navigability check then catches the rare pocket
that furniture still closes off.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hybridnav.scenes import furniture as F
from hybridnav.scenes.furniture import Piece, Rect, Style

# Agent-sized clearances (the default agent is a 0.18 m radius cylinder).
DOOR_ZONE_DEPTH = 1.0  # m of free floor in front of each door, on both sides
DOOR_ZONE_SIDE = 0.15  # m of extra width either side of the door opening
LANE_WIDTH = 0.9  # m, walking lane from each door to the room's hub
CORRIDOR_LANE = 0.7  # m, the lane kept free along a corridor
FREE_MARGIN = 0.45  # m between a free-standing group and the walls: room to walk round
_EPS = 1e-6


def overlaps(a: Rect, b: Rect, margin: float = 0.0) -> bool:
    return (
        a[0] < b[2] + margin - _EPS
        and b[0] < a[2] + margin - _EPS
        and a[1] < b[3] + margin - _EPS
        and b[1] < a[3] + margin - _EPS
    )


def inside(a: Rect, box: Rect, margin: float = 0.0) -> bool:
    return (
        a[0] >= box[0] + margin - _EPS
        and a[1] >= box[1] + margin - _EPS
        and a[2] <= box[2] - margin + _EPS
        and a[3] <= box[3] - margin + _EPS
    )


def lane(
    p: tuple[float, float], q: tuple[float, float], width: float, z_first: bool = False
) -> list[Rect]:
    """An L-shaped lane of `width` from p to q: first along x, then along z (or the other
    way round with `z_first`)."""
    h = width / 2
    (px, pz), (qx, qz) = p, q
    if z_first:
        return [
            (px - h, min(pz, qz) - h, px + h, max(pz, qz) + h),
            (min(px, qx) - h, qz - h, max(px, qx) + h, qz + h),
        ]
    return [
        (min(px, qx) - h, pz - h, max(px, qx) + h, pz + h),
        (qx - h, min(pz, qz) - h, qx + h, max(pz, qz) + h),
    ]


# What a room of each type must hold; the generator re-plans a room that lacks one.
MUST_HAVE: dict[str, tuple[str, ...]] = {
    "living": ("sofa",),
    "kitchen": ("counter", "high_stool"),
    "bedroom": ("bed",),
    "bathroom": ("glass_partition",),
    "office": ("desk",),
    "dining": ("table",),
    "corridor": (),
}


@dataclass
class RoomPlanner:
    """Places groups in one room's inner rectangle, avoiding reserved zones and each other.

    `reserved`: door zones and lanes (nothing may stand there). `windows`: strips in front
    of windows that only low pieces may use."""

    rng: np.random.Generator
    inner: Rect
    reserved: list[Rect]
    windows: list[Rect]
    free_margin: float = FREE_MARGIN  # default room to walk round free-standing groups

    def __post_init__(self) -> None:
        self.taken: list[Rect] = []
        self.pieces: list[Piece] = []
        self.carpets: list[Piece] = []

    @property
    def size(self) -> tuple[float, float]:
        return self.inner[2] - self.inner[0], self.inner[3] - self.inner[1]

    def _ok(self, group: list[Piece], margin_walls: float) -> bool:
        r = F.group_rect(group)
        if not inside(r, self.inner, margin_walls):
            return False
        gap = max(0.02, margin_walls)  # free-standing groups keep a walkway to others too
        if any(overlaps(r, z) for z in self.reserved) or any(
            overlaps(r, t, gap) for t in self.taken
        ):
            return False
        tall = max(p.height for p in group) > 1.15  # beds and sofas may sit under windows
        return not (tall and any(overlaps(r, w) for w in self.windows))

    def _accept(self, group: list[Piece]) -> list[Piece]:
        self.taken.append(F.group_rect(group))
        self.pieces.extend(group)
        return group

    def wall(
        self, group: list[Piece], at_end: bool = False, tries: int = 24, sweep: bool = False
    ) -> list[Piece] | None:
        """Put a wall-standing group (wall at local z = 0) against one of the four walls;
        `sweep`: if random tries fail, scan all walls (for the pieces a room must have)."""
        gx0, _, gx1, _ = F.group_rect(group)
        half = max(-gx0, gx1)
        x0, z0, x1, z1 = self.inner
        for _ in range(tries):
            side = int(self.rng.integers(4))
            a0, a1 = (x0, x1) if side in (0, 2) else (z0, z1)
            if a1 - a0 < 2 * half:
                continue
            if at_end or self.rng.random() < 0.25:
                u = a0 + half if self.rng.random() < 0.5 else a1 - half
            else:
                u = float(self.rng.uniform(a0 + half, a1 - half))
            placed = self._at_wall(group, side, u)
            if self._ok(placed, 0.0):
                return self._accept(placed)
        if not sweep:
            return None
        # Required pieces: scan every wall at 10 cm steps before giving up.
        for side in self.rng.permutation(4).tolist():
            a0, a1 = (x0, x1) if side in (0, 2) else (z0, z1)
            for u in np.arange(a0 + half, a1 - half + 1e-9, 0.1):
                placed = self._at_wall(group, side, float(u))
                if self._ok(placed, 0.0):
                    return self._accept(placed)
        return None

    def _at_wall(self, group: list[Piece], side: int, u: float) -> list[Piece]:
        x0, z0, x1, z1 = self.inner
        dx, dz = {0: (u, z0), 1: (x0, u), 2: (u, z1), 3: (x1, u)}[side]
        return F.move_group(group, side, dx, dz)

    def free(
        self, group: list[Piece], margin: float | None = None, tries: int = 24
    ) -> list[Piece] | None:
        """Put a free-standing group (centred on the origin) somewhere in the room, `margin`
        (default `free_margin`) from the walls and other groups."""
        margin = self.free_margin if margin is None else margin
        x0, z0, x1, z1 = self.inner
        for _ in range(tries):
            k = int(self.rng.integers(4))
            r = F.group_rect(F.move_group(group, k, 0.0, 0.0))
            lo_x, hi_x = x0 + margin - r[0], x1 - margin - r[2]
            lo_z, hi_z = z0 + margin - r[1], z1 - margin - r[3]
            if lo_x > hi_x or lo_z > hi_z:
                return None
            placed = F.move_group(
                group, k, float(self.rng.uniform(lo_x, hi_x)), float(self.rng.uniform(lo_z, hi_z))
            )
            if self._ok(placed, margin):
                return self._accept(placed)
        return None

    def carpet(self, style: Style, under: list[Piece] | None = None) -> None:
        """A carpet under a placed group (a bit larger than it) or loose in the room."""
        rng = self.rng
        tex = int(rng.choice(style.carpet_tex)) if style.carpet_tex else -1
        if under:
            r = F.group_rect(under[:1])
            pad = float(rng.uniform(0.3, 0.6))
            cx, cz = 0.5 * (r[0] + r[2]), 0.5 * (r[1] + r[3])
            w, d = r[2] - r[0] + 2 * pad, r[3] - r[1] + 2 * pad
        else:
            cx = float(rng.uniform(self.inner[0], self.inner[2]))
            cz = float(rng.uniform(self.inner[1], self.inner[3]))
            w, d = rng.uniform(1.0, 2.2, size=2)
        x0 = max(cx - w / 2, self.inner[0] + 0.1)
        x1 = min(cx + w / 2, self.inner[2] - 0.1)
        z0 = max(cz - d / 2, self.inner[1] + 0.1)
        z1 = min(cz + d / 2, self.inner[3] - 0.1)
        if x1 - x0 < 0.6 or z1 - z0 < 0.6:
            return
        c = F.carpet_piece(rng, style, float(x1 - x0), float(z1 - z0), tex)
        self.carpets.append(F.move_piece(c, 0, 0.5 * float(x0 + x1), 0.5 * float(z0 + z1)))


Factory = Callable[[np.random.Generator, Style], list[Piece]]


def _some(
    planner: RoomPlanner, p: float, fn: Factory, style: Style, mode: str = "wall", n: int = 1
) -> int:
    """Place up to n groups from `fn`, each with probability p; returns how many fit."""
    placed = 0
    for _ in range(n):
        if planner.rng.random() >= p:
            continue
        g = fn(planner.rng, style)
        if mode == "free":
            ok = planner.free(g)
        else:
            ok = planner.wall(g, at_end=(mode == "corner"))
        placed += ok is not None
    return placed


def _clutter(planner: RoomPlanner, style: Style, n: int) -> None:
    for _ in range(n):
        planner.free(F.clutter_item(planner.rng, style), margin=0.05, tries=8)


def furnish(
    room_type: str,
    planner: RoomPlanner,
    style: Style,
    density: float,
    max_clutter: int,
    want_glass: bool = False,
) -> None:
    """Fill one room following its type's program; optional items scale with density.
    `want_glass`: the flat has no bathroom or office, so the living room likely gets a
    glass divider (every flat should show the depth sensor some glass)."""
    rng = planner.rng

    def p(x: float) -> float:
        return min(1.0, x * density)

    n_clutter = int(rng.integers(0, max_clutter + 1)) if max_clutter > 0 else 0
    w, d = planner.size
    area = w * d
    if room_type == "living":
        for sw in (None, 1.4):
            if planner.wall(F.sofa(rng, style, sw), sweep=True) is not None:
                break
        ct = planner.free(F.coffee_table(rng, style))
        if ct and rng.random() < p(0.7):
            planner.carpet(style, under=ct)
        _some(planner, p(0.6), F.armchair, style)
        _some(planner, p(0.8), lambda r, s: F.sideboard(r, s, tv=True), style)
        _some(planner, p(0.7), F.bookshelf, style)
        _some(planner, p(0.6), F.wall_shelf, style)
        _some(planner, p(0.7), F.plant, style, "corner", n=2)
        _some(planner, p(0.9 if want_glass else 0.25), F.glass_divider, style)
        if area > 20:
            _some(planner, p(0.4), F.dining_set, style, "free")
    elif room_type == "kitchen":
        for frac in (0.9, 0.7, 0.5, 0.35):
            cw = min(frac * max(w, d), 3.2)
            if cw >= 1.0 and planner.wall(
                F.kitchen_counter(rng, style, cw), at_end=True, sweep=True
            ):
                break
        if planner.free(F.island_set(rng, style)) is None:
            for bw in (None, None, 1.0, 0.6):
                if planner.wall(F.bar_set(rng, style, bw), sweep=bw is not None) is not None:
                    break
        _some(planner, p(0.8), F.fridge, style, "corner")
        if area > 12:
            _some(planner, p(0.4), lambda r, s: F.dining_set(r, s, max_chairs=4), style, "free")
        _some(planner, p(0.4), F.wall_shelf, style)
        _some(planner, p(0.4), F.plant, style, "corner")
    elif room_type == "bedroom":
        for width, stands in ((None, True), (None, False), (0.9, False)):
            if planner.wall(F.bed_set(rng, style, width, stands), sweep=True) is not None:
                break
        _some(planner, p(0.8), F.wardrobe, style)
        _some(planner, p(0.4), F.desk_set, style)
        if rng.random() < p(0.6):
            planner.carpet(style)
        _some(planner, p(0.5), F.wall_shelf, style)
        _some(planner, p(0.3), F.bookshelf, style)
        _some(planner, p(0.4), F.plant, style, "corner")
    elif room_type == "bathroom":
        wet = F.shower if rng.random() < 0.6 else F.bathtub
        if planner.wall(wet(rng, style), at_end=True) is None:
            planner.wall(F.shower(rng, style), sweep=True)
        _some(planner, 1.0, F.vanity, style)
        _some(planner, 1.0, F.toilet, style)
        _some(planner, p(0.4), F.wall_shelf, style)
        _some(planner, p(0.3), F.plant, style, "corner")
        n_clutter = min(n_clutter, 1)
    elif room_type == "office":
        _some(planner, 1.0, F.desk_set, style, n=1 + int(area > 14))
        _some(planner, p(0.8), F.bookshelf, style, n=2)
        _some(planner, p(0.7), F.glass_divider, style)
        _some(planner, p(0.5), lambda r, s: F.cabinet(r, s, 0.8, 0.45, 0.75), style)
        _some(planner, p(0.5), F.wall_shelf, style)
        _some(planner, p(0.6), F.plant, style, "corner")
    elif room_type == "dining":
        ds = planner.free(F.dining_set(rng, style))
        if ds and rng.random() < p(0.6):
            planner.carpet(style, under=ds)
        _some(planner, p(0.7), F.sideboard, style)
        _some(planner, p(0.3), F.bookshelf, style)
        _some(planner, p(0.6), F.plant, style, "corner", n=2)
    elif room_type == "corridor":
        if min(w, d) >= 1.3:
            _some(planner, p(0.6), F.wall_shelf, style)
            _some(planner, p(0.4), lambda r, s: F.cabinet(r, s, 0.8, 0.3, 0.9), style)
        _some(planner, p(0.4), F.plant, style, "corner")
        n_clutter = min(n_clutter, 2)
    else:
        raise ValueError(f"unknown room type {room_type!r}")
    # Big rooms get more of their room's usual pieces, as lived-in flats do.
    fillers = _FILLERS.get(room_type, ())
    for _ in range(int(max(0.0, area - 12.0) / 7.0 * density) if fillers else 0):
        fn = fillers[int(rng.integers(len(fillers)))]
        _some(planner, 1.0, fn, style, "corner" if fn is F.plant else "wall")
    _clutter(planner, style, n_clutter + int(area // 15))


def _dresser(rng: np.random.Generator, style: Style) -> list[Piece]:
    return F.cabinet(rng, style, float(rng.uniform(0.8, 1.4)), 0.5, float(rng.uniform(0.7, 1.0)))


def _base_unit(rng: np.random.Generator, style: Style) -> list[Piece]:
    return F.cabinet(rng, style, float(rng.uniform(0.4, 0.9)), 0.6, 0.9)


_FILLERS: dict[str, tuple[Factory, ...]] = {
    "living": (F.armchair, F.bookshelf, F.plant, F.sideboard, F.wall_shelf, _dresser),
    "kitchen": (_base_unit, F.wall_shelf, F.plant),
    "bedroom": (F.bookshelf, _dresser, F.plant, F.armchair, F.wall_shelf),
    "office": (F.bookshelf, _dresser, F.plant, F.desk_set, F.wall_shelf),
    "dining": (F.sideboard, F.plant, F.bookshelf, _dresser),
}
