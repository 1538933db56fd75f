"""Furniture for an imported map: the procedural generator's rooms, fitted to its free space.

A robot's map or a floor plan has walls but no furniture, so an agent trained on furnished
homes would see an emptier world than it learned. `furnish_map` finds room-sized
rectangles in the free space (largest first), gives each a room type by its size, keeps
every opening onto the rest of the free space clear (a door zone in front of it and a lane
from it to the room's middle, as the generator does for doors), and lets the generator's
`furnish` fill the rest. A room whose furniture would cut the walkable space apart is left
empty, so the map's connectivity is what the robot mapped.
"""

from __future__ import annotations

import numpy as np

from hybridnav.scenes import furnish as FU
from hybridnav.scenes import furniture as F
from hybridnav.scenes.furniture import Piece, Rect
from hybridnav.scenes.navmesh import build_navgrid
from hybridnav.scenes.occupancy_map import OccupancyMap, map_to_scene
from hybridnav.scenes.primitives import MeshBuilder
from hybridnav.scenes.scene import Scene

MIN_SIDE = 1.6  # metres: a narrower rectangle is a passage, not a room
MIN_AREA = 3.0  # m²
MAX_ROOMS = 12
BLOCK = 0.2  # metres: the room search's resolution
REACH = 0.5  # metres of open floor straight out of a room's side that make an opening
_SMALL_TYPES = ("bathroom", "office")
_TYPES = ("bedroom", "kitchen", "dining", "office")


def largest_rectangle(mask: np.ndarray) -> tuple[int, int, int, int]:
    """The largest all-True axis-aligned rectangle (r0, r1, c0, c1), half-open; all zeros
    when there is none. Row by row, the largest rectangle under a histogram of heights."""
    h, w = mask.shape
    heights = np.zeros(w + 1, np.int64)  # a zero sentinel closes every bar at the end
    best, best_rect = 0, (0, 0, 0, 0)
    for r in range(h):
        heights[:w] = np.where(mask[r], heights[:w] + 1, 0)
        stack: list[int] = []
        for c in range(w + 1):
            while stack and heights[stack[-1]] >= heights[c]:
                top = stack.pop()
                left = stack[-1] + 1 if stack else 0
                area = int(heights[top]) * (c - left)
                if area > best:
                    best, best_rect = area, (r + 1 - int(heights[top]), r + 1, left, c)
            stack.append(c)
    return best_rect


def rooms_of(m: OccupancyMap, walkable: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Disjoint room-sized rectangles of `walkable` (map image rows / cols), largest first.
    Searched on blocks of about 20 cm (a block counts when all its cells are walkable), so
    the search stays quick on large maps; rooms are whole blocks."""
    k = max(1, round(BLOCK / m.resolution))
    h, w = (walkable.shape[0] // k) * k, (walkable.shape[1] // k) * k
    left = walkable[:h, :w].reshape(h // k, k, w // k, k).all(axis=(1, 3))
    out: list[tuple[int, int, int, int]] = []
    free = walkable.copy()
    for _ in range(4 * MAX_ROOMS):  # a corridor-shaped rectangle is set aside, not a room
        r0, r1, c0, c1 = largest_rectangle(left)
        a, b = (r1 - r0) * k * m.resolution, (c1 - c0) * k * m.resolution
        if a * b < MIN_AREA or len(out) == MAX_ROOMS:
            break
        left[r0:r1, c0:c1] = False
        if min(a, b) < MIN_SIDE:
            continue
        rect = _grow(free, (r0 * k, r1 * k, c0 * k, c1 * k))
        free[rect[0] : rect[1], rect[2] : rect[3]] = False
        out.append(rect)
    return out


def _grow(free: np.ndarray, rect: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """Push each side of a block-aligned rectangle out, a cell at a time, while the cells
    beyond are all free: up to the wall, so that no sliver of floor is left between."""
    r0, r1, c0, c1 = rect
    h, w = free.shape
    moved = True
    while moved:
        moved = False
        if r0 > 0 and free[r0 - 1, c0:c1].all():
            r0, moved = r0 - 1, True
        if r1 < h and free[r1, c0:c1].all():
            r1, moved = r1 + 1, True
        if c0 > 0 and free[r0:r1, c0 - 1].all():
            c0, moved = c0 - 1, True
        if c1 < w and free[r0:r1, c1].all():
            c1, moved = c1 + 1, True
    return r0, r1, c0, c1


def _scene_rect(m: OccupancyMap, r0: int, r1: int, c0: int, c1: int) -> Rect:
    """Scene (x0, z0, x1, z1) of map cells rows r0..r1, cols c0..c1 (a yaw-0 map)."""
    xz = m.corners(np.array([r0, r1]), np.array([c0, c1]))
    return (float(xz[:, 0].min()), float(xz[:, 1].min()), float(xz[:, 0].max()),
            float(xz[:, 1].max()))  # fmt: skip


def _openings(
    m: OccupancyMap, walkable: np.ndarray, rect: tuple[int, int, int, int]
) -> list[tuple[Rect, tuple[float, float]]]:
    """Door zones (scene rects inside the room) in front of each stretch of the room's
    sides with open floor beyond (at least REACH metres of walkable cells straight out:
    a door, or more of the room), with the point where each one's lane starts. A wall a
    few cells past a side, or a jamb sticking out, is not an opening."""
    r0, r1, c0, c1 = rect
    h, w = walkable.shape
    res = m.resolution
    reach = max(1, round(REACH / res))
    depth = max(1, round(FU.DOOR_ZONE_DEPTH / res))
    side = max(0, round(FU.DOOR_ZONE_SIDE / res))
    out = []
    # (cells beyond the side, outward first: (reach, length); band of the zone inside)
    strips = [
        (walkable[max(r0 - reach, 0) : r0, c0:c1][::-1], False,
         lambda a, b: (r0, r0 + depth, a, b)),
        (walkable[r1 : r1 + reach, c0:c1], False, lambda a, b: (r1 - depth, r1, a, b)),
        (walkable[r0:r1, max(c0 - reach, 0) : c0][:, ::-1].T, True,
         lambda a, b: (a, b, c0, c0 + depth)),
        (walkable[r0:r1, c1 : c1 + reach].T, True, lambda a, b: (a, b, c1 - depth, c1)),
    ]  # fmt: skip
    for cells, along_rows, band in strips:
        if len(cells) < reach:
            continue  # the map's edge
        open_ = cells.all(axis=0)
        if not open_.any():
            continue
        d = np.diff(np.r_[0, open_.astype(np.int8), 0])
        base, top = (r0, r1) if along_rows else (c0, c1)
        for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
            lo, hi = max(base, base + a - side), min(top, base + b + side)
            zr0, zr1, zc0, zc1 = band(lo, hi)
            zone = _scene_rect(m, max(zr0, r0), min(zr1, r1), max(zc0, c0), min(zc1, c1))
            out.append((zone, ((zone[0] + zone[2]) / 2, (zone[1] + zone[3]) / 2)))
    return out


def furnish_map(
    m: OccupancyMap, walkable: np.ndarray, rng: np.random.Generator,
    keeps_connected=None,  # noqa: ANN001 - (pieces) -> bool, given by the caller
    density: float = 0.8, max_clutter: int = 2,
) -> tuple[list[Piece], list[dict]]:  # fmt: skip
    """Pieces for the rooms found in `walkable` (map image cells) and a record per room
    (type, scene rect, pieces, kept). `keeps_connected(pieces)` says whether adding a
    room's pieces to those kept so far leaves the walkable space in one piece."""
    if m.origin[2] != 0.0:
        raise ValueError("--furnish needs a map whose origin yaw is 0 (rooms are axis-aligned)")
    style = F.make_style(rng)
    pieces: list[Piece] = []
    rooms = []
    for k, rect in enumerate(rooms_of(m, walkable)):
        inner = _scene_rect(m, *rect)
        area = (inner[2] - inner[0]) * (inner[3] - inner[1])
        if k == 0:
            kind = "living"
        elif area < 8.0:
            kind = _SMALL_TYPES[int(rng.integers(len(_SMALL_TYPES)))]
        else:
            kind = _TYPES[int(rng.integers(len(_TYPES)))]
        opens = _openings(m, walkable, rect)
        zones = [z for z, _ in opens]
        hub = ((inner[0] + inner[2]) / 2, (inner[1] + inner[3]) / 2)
        for _, start in opens:
            zones += FU.lane(start, hub, FU.LANE_WIDTH)
        planner = FU.RoomPlanner(rng, inner, zones, [])
        FU.furnish(kind, planner, style, density, max_clutter)
        group = planner.carpets + planner.pieces
        ok = keeps_connected is None or keeps_connected(pieces + group)
        if ok:
            pieces += group
        rooms.append({"type": kind, "rect": [round(v, 3) for v in inner],
                      "pieces": len(group), "kept": bool(ok)})  # fmt: skip
    return pieces, rooms


def _with_pieces(base: Scene, pieces: list[Piece]) -> Scene:
    """`base` plus the furniture `pieces`, as one scene (the pieces' textures appended)."""
    if not pieces:
        return base
    b = MeshBuilder()
    for p in pieces:
        F.emit(b, p)
    add = b.build(base.meta)

    def uv(s: Scene) -> np.ndarray:
        return s.uv if s.uv is not None else np.zeros((len(s.vertices), 2), np.float32)

    def tex(s: Scene) -> np.ndarray:
        return s.face_texture if s.face_texture is not None else np.full(s.n_faces, -1, np.int16)

    shifted = np.where(tex(add) >= 0, tex(add) + len(base.textures), -1).astype(np.int16)
    return Scene(
        vertices=np.vstack([base.vertices, add.vertices]).astype(np.float32),
        faces=np.vstack([base.faces, add.faces + len(base.vertices)]),
        face_class=np.concatenate([base.face_class, add.face_class]),
        face_material=np.concatenate([base.face_material, add.face_material]),
        vertex_colors=np.vstack([base.vertex_colors, add.vertex_colors]),
        meta=base.meta,
        uv=np.vstack([uv(base), uv(add)]).astype(np.float32),
        textures=[*base.textures, *add.textures],
        face_texture=np.concatenate([tex(base), shifted]),
    )


def furnished_map_scene(
    m: OccupancyMap, wall_height: float = 2.5, unknown_is_wall: bool = True,
    name: str = "map", seed: int = 0, source: str = "map",
) -> Scene:  # fmt: skip
    """`map_to_scene` with the generator's furniture in the rooms `rooms_of` finds; a room
    is furnished only if the walkable space stays in one piece (95 % of what was reachable
    on the largest island before still is). The rooms are in meta.extra["rooms"]."""
    base = map_to_scene(m, wall_height, unknown_is_wall, name, seed, source)
    walkable = m.free | (m.unknown & (not unknown_is_wall))
    grid0 = build_navgrid(base)
    island0 = grid0.islands == grid0.largest_island()

    def keeps_connected(pieces: list[Piece]) -> bool:
        g = build_navgrid(_with_pieces(base, pieces))
        still = island0 & g.navigable
        if not still.any():
            return False
        top = g.islands == g.largest_island()
        return bool((still & top).sum() >= 0.95 * still.sum())

    rng = np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(0x6D6170,)))
    pieces, rooms = furnish_map(m, walkable, rng, keeps_connected)
    scene = _with_pieces(base, pieces)
    scene.meta.extra["rooms"] = rooms
    return scene
