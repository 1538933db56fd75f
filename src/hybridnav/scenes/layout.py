"""The floor plan of a procedural apartment: footprint, rooms, walls, doors, windows.

Binary space partitioning of a rectangular footprint (optionally around a corridor strip)
gives rooms that tile the footprint exactly, so every interior wall is a BSP cut line and
every pair of rooms that share a wall is easy to find. Doors follow a spanning tree of that
adjacency graph (so every room is reachable) plus a few extra doors for loops. All lengths
are metres on the x-z floor plane; walls sit on a 5 cm grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hybridnav.scenes.furnish import (
    CORRIDOR_LANE,
    DOOR_ZONE_DEPTH,
    DOOR_ZONE_SIDE,
    LANE_WIDTH,
    lane,
)
from hybridnav.scenes.furniture import Rect

if TYPE_CHECKING:
    from hybridnav.scenes.procedural import GeneratorConfig

JAMB = 0.05  # m, door-frame jamb width along the wall
LINTEL = 0.07  # m, door-frame lintel height
_GRID = 0.05  # m, walls sit on this grid (the navigation grid's default cell)
_EPS = 1e-6


@dataclass
class Room:
    name: str
    type: str
    rect: Rect
    inner: Rect = (0.0, 0.0, 0.0, 0.0)


@dataclass
class WallLine:
    """A wall's centre line: constant x (axis "x", running along z) or constant z."""

    axis: str
    coord: float
    s0: float
    s1: float
    exterior: int = 0  # 0 interior; -1 / +1: the wall's slab lies on that side of coord


@dataclass
class Opening:
    line: int
    s0: float
    s1: float
    y0: float
    y1: float
    kind: str  # "door" or "window"


def _snap(v: float) -> float:
    return round(v / _GRID) * _GRID


def _bsp(
    rng: np.random.Generator, rect: Rect, k: int, lines: list[WallLine], min_side: float
) -> list[Rect]:
    """Cut `rect` into k rooms, cutting across the longer side in proportion to the room
    counts (with jitter), so that rooms come out of similar area."""
    if k <= 1:
        return [rect]
    x0, z0, x1, z1 = rect
    w, d = x1 - x0, z1 - z0
    k1 = k // 2 if rng.random() < 0.5 else k - k // 2
    axes = ["x", "z"] if w >= d else ["z", "x"]
    for ax in axes:
        lo, ln = (x0, w) if ax == "x" else (z0, d)
        if ln < 2 * min_side:
            continue
        f = k1 / k + float(rng.uniform(-0.12, 0.12))
        cut = _snap(lo + float(np.clip(f * ln, min_side, ln - min_side)))
        if ax == "x":
            lines.append(WallLine("x", cut, z0, z1))
            a, b = (x0, z0, cut, z1), (cut, z0, x1, z1)
        else:
            lines.append(WallLine("z", cut, x0, x1))
            a, b = (x0, z0, x1, cut), (x0, cut, x1, z1)
        return _bsp(rng, a, k1, lines, min_side) + _bsp(rng, b, k - k1, lines, min_side)
    return [rect]


_TYPE_ORDER = [
    "living",
    "kitchen",
    "bathroom",
    "bedroom",
    "office",
    "dining",
    "bedroom",
    "office",
    "bedroom",
    "dining",
    "office",
    "bedroom",
]


def _room_types(rng: np.random.Generator, rects: list[Rect], archetype: str = "apartment"
                ) -> list[str]:  # fmt: skip
    """Largest room is the living room, smallest the bathroom (from 3 rooms), the rest
    get the other types of the list in a random order. An open-plan office is offices
    (its largest the open floor) around a bathroom."""
    n = len(rects)
    types = [_TYPE_ORDER[i % len(_TYPE_ORDER)] for i in range(n)]
    area = [(r[2] - r[0]) * (r[3] - r[1]) for r in rects]
    order = sorted(range(n), key=lambda i: (-area[i], i))
    out = [""] * n
    if archetype == "office":
        for i in order:
            out[i] = "office"
        if n >= 3:
            out[order[-1]] = "bathroom"
        return out
    out[order[0]] = "living"
    rest = types[1:]
    if n >= 3:
        out[order[-1]] = "bathroom"
        rest.remove("bathroom")
        middle = order[1:-1]
    else:
        middle = order[1:]
    perm = rng.permutation(len(rest))
    for i, j in zip(middle, perm, strict=True):
        out[i] = rest[int(j)]
    return out


def _shared_edge(a: Rect, b: Rect) -> tuple[str, float, float, float] | None:
    """(axis, coord, s0, s1) of the wall a and b share, or None."""
    for ax, (ai, bi, lo, hi) in (
        ("x", (2, 0, 1, 3)),
        ("x", (0, 2, 1, 3)),
        ("z", (3, 1, 0, 2)),
        ("z", (1, 3, 0, 2)),
    ):
        if abs(a[ai] - b[bi]) < _EPS:
            s0, s1 = max(a[lo], b[lo]), min(a[hi], b[hi])
            if s1 - s0 > _EPS:
                return ax, a[ai], s0, s1
    return None


@dataclass
class Layout:
    width: float
    depth: float
    height: float
    rooms: list[Room]
    lines: list[WallLine]
    openings: list[Opening]
    doors: list[dict]
    windows: list[dict]


def _find_line(lines: list[WallLine], ax: str, coord: float, s0: float, s1: float) -> int:
    for i, ln in enumerate(lines):
        if (
            ln.axis == ax
            and abs(ln.coord - coord) < _EPS
            and ln.s0 - _EPS <= s0
            and s1 <= ln.s1 + _EPS
        ):
            return i
    raise RuntimeError(f"no wall line for {ax}={coord} [{s0}, {s1}]")  # a generator bug


def make_layout(rng: np.random.Generator, cfg: GeneratorConfig, n_rooms: int) -> Layout | None:
    """Footprint, rooms, walls, doors and windows; None if this draw does not work out."""
    t = cfg.wall_thickness
    # Log-uniform mean room area: most flats are ordinary, a few are large open-plan
    # homes or offices (Gibson's val scenes span both), reaching 25 m footprints.
    lo, hi = math.log(cfg.min_room_area), math.log(cfg.max_room_area)
    area = n_rooms * math.exp(float(rng.uniform(lo, hi)))
    aspect = float(rng.uniform(1.0, 1.6))
    corridor = n_rooms >= 4 and rng.random() < cfg.corridor_prob
    cw = (
        _snap(float(rng.uniform(cfg.min_corridor_width, cfg.max_corridor_width)))
        if corridor
        else 0.0
    )
    w, d = math.sqrt(area * aspect), math.sqrt(area / aspect)
    if rng.random() < 0.5:
        w, d = d, w
    if corridor:  # the strip runs along the longer side
        if w >= d:
            d += cw
        else:
            w += cw
    w = float(np.clip(_snap(w), cfg.min_footprint, cfg.max_footprint))
    d = float(np.clip(_snap(d), cfg.min_footprint, cfg.max_footprint))
    height = float(np.round(rng.uniform(cfg.min_wall_height, cfg.max_wall_height), 2))

    lines: list[WallLine] = []
    min_side = 2.2
    rects: list[Rect]
    corridor_rect: Rect | None = None
    if corridor and min(w, d) - cw >= 2 * 2.5:
        along_x = w >= d
        span = d if along_x else w
        c0 = _snap(float(rng.uniform(0.35, 0.65)) * (span - cw))
        c0 = float(np.clip(c0, 2.5, span - cw - 2.5))
        c1 = c0 + cw
        k1 = n_rooms // 2
        if along_x:
            corridor_rect = (0.0, c0, w, c1)
            lines += [WallLine("z", c0, 0.0, w), WallLine("z", c1, 0.0, w)]
            halves = [(0.0, 0.0, w, c0), (0.0, c1, w, d)]
        else:
            corridor_rect = (c0, 0.0, c1, d)
            lines += [WallLine("x", c0, 0.0, d), WallLine("x", c1, 0.0, d)]
            halves = [(0.0, 0.0, c0, d), (c1, 0.0, w, d)]
        rects = _bsp(rng, halves[0], k1, lines, min_side) + _bsp(
            rng, halves[1], n_rooms - k1, lines, min_side
        )
    else:
        rects = _bsp(rng, (0.0, 0.0, w, d), n_rooms, lines, min_side)
    if len(rects) < min(n_rooms, cfg.min_rooms):
        return None
    types = _room_types(rng, rects, cfg.archetype)
    rooms = []
    count: dict[str, int] = {}
    for r, ty in zip(rects, types, strict=True):
        count[ty] = count.get(ty, 0) + 1
        rooms.append(Room(f"{ty}_{count[ty]}", ty, r))
    if corridor_rect is not None:
        rooms.append(Room("corridor_1", "corridor", corridor_rect))
    for r in rooms:
        x0, z0, x1, z1 = r.rect
        r.inner = (
            x0 + (t / 2 if x0 > _EPS else 0.0),
            z0 + (t / 2 if z0 > _EPS else 0.0),
            x1 - (t / 2 if x1 < w - _EPS else 0.0),
            z1 - (t / 2 if z1 < d - _EPS else 0.0),
        )
    lines += [
        WallLine("x", 0.0, 0.0, d, -1),
        WallLine("x", w, 0.0, d, 1),
        WallLine("z", 0.0, 0.0, w, -1),
        WallLine("z", d, 0.0, w, 1),
    ]

    # Doors: a spanning tree of the adjacency graph (corridor links first, bathrooms last,
    # so a bathroom is a leaf), then a few extra doors that make loops.
    margin = 0.3 + JAMB
    edges = []
    for i in range(len(rooms)):
        for j in range(i + 1, len(rooms)):
            e = _shared_edge(rooms[i].rect, rooms[j].rect)
            if e is not None and e[3] - e[2] >= cfg.min_door_width + 2 * margin:
                pri = 0 if "corridor" in (rooms[i].type, rooms[j].type) else 1
                pri = 2 if "bathroom" in (rooms[i].type, rooms[j].type) else pri
                edges.append((pri, float(rng.random()), i, j, e))
    edges.sort(key=lambda e: (e[0], e[1]))
    parent = list(range(len(rooms)))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    chosen = []
    for pri, _, i, j, e in edges:
        if root(i) != root(j):
            parent[root(i)] = root(j)
            chosen.append((i, j, e))
        elif pri < 2 and rng.random() < cfg.extra_door_prob:
            chosen.append((i, j, e))
    if len({root(i) for i in range(len(rooms))}) != 1:
        return None

    openings: list[Opening] = []
    doors: list[dict] = []
    for i, j, (ax, coord, s0, s1) in chosen:
        dw = float(rng.uniform(cfg.min_door_width, min(cfg.max_door_width, s1 - s0 - 2 * margin)))
        c = float(rng.uniform(s0 + margin + dw / 2, s1 - margin - dw / 2))
        dh = float(rng.uniform(1.95, 2.03))  # clear height; lintel top at dh + LINTEL
        li = _find_line(lines, ax, coord, s0, s1)
        openings.append(Opening(li, c - dw / 2 - JAMB, c + dw / 2 + JAMB, 0.0, dh + LINTEL, "door"))
        center = [coord, c] if ax == "x" else [c, coord]
        doors.append(
            {
                "rooms": [i, j],
                "axis": ax,
                "center": center,
                "width": dw,
                "span": [c - dw / 2, c + dw / 2],
                "height": dh,
                "top": dh + LINTEL,
            }
        )

    # Windows in outer walls.
    windows: list[dict] = []
    for ri, r in enumerate(rooms):
        x0, z0, x1, z1 = r.rect
        for ax, coord, s0, s1, li in (
            ("z", 0.0, x0, x1, -2),
            ("z", d, x0, x1, -1),
            ("x", 0.0, z0, z1, -4),
            ("x", w, z0, z1, -3),
        ):
            on = (
                abs((z0 if coord == 0.0 else z1) - coord) < _EPS
                if ax == "z"
                else (abs((x0 if coord == 0.0 else x1) - coord) < _EPS)
            )
            if not on or s1 - s0 < 1.8 or rng.random() >= cfg.window_prob:
                continue
            ww = float(rng.uniform(0.8, min(2.0, s1 - s0 - 1.0)))
            c = float(rng.uniform(s0 + 0.5 + ww / 2, s1 - 0.5 - ww / 2))
            sill = float(rng.uniform(0.8, 1.0))
            top = min(height - 0.25, float(rng.uniform(1.9, 2.2)))
            openings.append(Opening(len(lines) + li, c - ww / 2, c + ww / 2, sill, top, "window"))
            center = [coord, c] if ax == "x" else [c, coord]
            windows.append(
                {"room": ri, "axis": ax, "center": center, "width": ww, "sill": sill, "top": top}
            )
    return Layout(w, d, height, rooms, lines, openings, doors, windows)


def reserved_zones(
    layout: Layout,
    ri: int,
    variant: int = 0,
    lane_width: float = LANE_WIDTH,
    door_depth: float = DOOR_ZONE_DEPTH,
) -> tuple[list[Rect], list[Rect]]:
    """Door clearance zones + lanes joining them (nothing may stand there), and the strips
    in front of windows (no tall furniture) of room ri. Lived-in homes keep narrower lanes
    than show flats: `lane_width` and `door_depth` say how much."""
    room = layout.rooms[ri]
    x0, z0, x1, z1 = room.inner
    zones: list[Rect] = []
    ends: list[tuple[float, float]] = []
    dd, side = door_depth, DOOR_ZONE_SIDE
    for door in layout.doors:
        if ri not in door["rooms"]:
            continue
        a, b = door["span"]
        if door["axis"] == "x":
            x = door["center"][0]
            inward = 1.0 if abs(x - x0) < abs(x - x1) else -1.0
            wall = x0 if inward > 0 else x1
            zones.append(
                (min(wall, wall + inward * dd), a - side, max(wall, wall + inward * dd), b + side)
            )
            ends.append((wall + inward * (dd - lane_width / 2), 0.5 * (a + b)))
        else:
            z = door["center"][1]
            inward = 1.0 if abs(z - z0) < abs(z - z1) else -1.0
            wall = z0 if inward > 0 else z1
            zones.append(
                (a - side, min(wall, wall + inward * dd), b + side, max(wall, wall + inward * dd))
            )
            ends.append((0.5 * (a + b), wall + inward * (dd - lane_width / 2)))
    if room.type == "corridor":
        h = CORRIDOR_LANE / 2
        cx, cz = 0.5 * (x0 + x1), 0.5 * (z0 + z1)
        zones.append((x0, cz - h, x1, cz + h) if x1 - x0 >= z1 - z0 else (cx - h, z0, cx + h, z1))
    elif len(ends) > 1:
        m = lane_width / 2 + 0.05
        hub = (
            float(np.clip(np.mean([e[0] for e in ends]), x0 + m, x1 - m)),
            float(np.clip(np.mean([e[1] for e in ends]), z0 + m, z1 - m)),
        )
        for k, e in enumerate(ends):  # variants route the lanes' L-bends differently
            zones += lane(e, hub, lane_width, z_first=variant == 1 or (variant == 2 and k % 2))
    wins: list[Rect] = []
    for win in layout.windows:
        if win["room"] != ri:
            continue
        c, hw = win["center"], win["width"] / 2 + 0.1
        if win["axis"] == "x":
            wins.append((c[0] - 0.6, c[1] - hw, c[0] + 0.6, c[1] + hw))
        else:
            wins.append((c[0] - hw, c[1] - 0.6, c[0] + hw, c[1] + 0.6))
    return zones, wins
