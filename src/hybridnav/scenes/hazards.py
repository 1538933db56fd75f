"""The failure modes real robots meet, placed into a furnished procedural flat.

Each object here is in the world because it fools a depth map or a learned policy for a
physical reason that also holds on a real robot or in a real scan (docs/failure_modes.md
gives the sources):

* mirrors: a depth camera measures the optical path, so a mirror reads as a doorway into
  a reflected room; polished floors beside them return no IR at grazing incidence;
* glass doors, partitions and table tops: the IR pattern passes through;
* black leather and TV screens: they absorb the projector's near-infrared;
* low obstacles (shoes, pet bowls, cables, thresholds): higher than the robot's base can
  climb, lower than the 10 cm at which a depth map's height band starts (below it, floor
  returns under depth noise would fill the map with false obstacles);
* overhangs (floating shelves, wall desks): above free floor, below the camera's view
  once the robot is close;
* thin structures (railings, lamp poles, coat racks, stool poles): thinner than a depth
  pixel at a few metres, and halved again by the sensor's half-resolution disparity;
* scan artifacts: holes and lost legs (solid, never drawn: `Material.HIDDEN`), floating
  fragments and noisy surfaces (drawn, not solid: `Material.PHANTOM`) — where what the
  agent is held to and what its camera sees disagree, as in Gibson and MP3D meshes;
* tight passages: doorways within a few centimetres of the robot's width.

Everything draws from the generator's own stream for hazards (`place_hazards`' rng), so
the furniture and layout draws are those of the flat without them, and every object is
recorded as a `FailureSite` with its footprint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from hybridnav.scenes import furniture as F
from hybridnav.scenes.failure_modes import FailureSite
from hybridnav.scenes.furnish import overlaps
from hybridnav.scenes.furniture import BoxOp, CylOp, Piece, Rect, Style
from hybridnav.scenes.layout import JAMB, Layout, Opening, reserved_zones
from hybridnav.scenes.scene import Material, SemanticClass

if TYPE_CHECKING:
    from hybridnav.scenes.procedural import GeneratorConfig

C = SemanticClass
M = Material
Color = tuple[int, int, int]

# Low obstacles stand this high: above the robot's climbable step, below the Egomap's
# lower cut (hybridnav.planners.classical.egomap.EgomapConfig.obstacle_min, 0.1 m).
LOW_MIN, LOW_MAX = 0.035, 0.095
TIGHT_DOOR = 0.8  # m: a clear opening narrower than this is a tight passage
TIGHT_CORRIDOR = 1.05  # m: a corridor narrower than this is one too

# Per room type, how likely a mirror is relative to `mirrors_per_room`.
_MIRROR_WEIGHT = {"bathroom": 2.5, "corridor": 2.0, "bedroom": 1.5, "living": 0.8,
                  "office": 0.4, "dining": 0.8, "kitchen": 0.3}  # fmt: skip
_LEGGED = {"chair", "table", "desk", "high_stool"}
_DARKENED = {"sofa", "armchair", "table"}


@dataclass
class Hazards:
    """What `place_hazards` adds: removable pieces (the navigability check may drop them),
    per-room floor changes and wall holes (already added to the layout's openings), and
    the sites of what is not a piece."""

    pieces: list[Piece] = field(default_factory=list)
    glossy_rooms: set[int] = field(default_factory=set)
    floor_holes: dict[int, list[Rect]] = field(default_factory=dict)
    sites: list[FailureSite] = field(default_factory=list)
    threshold_doors: set[int] = field(default_factory=set)  # indices into layout.doors


def _count(rng: np.random.Generator, mean: float) -> int:
    return int(rng.poisson(mean)) if mean > 0 else 0


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


# -- objects ---------------------------------------------------------------------------------


def _piece(kind: str, ops: list) -> Piece:
    return Piece(kind, ops)


def shoes_flat(rng: np.random.Generator, style: Style) -> Piece:
    h = _u(rng, 0.06, 0.09)
    col = F.jitter(rng, style.fabrics[int(rng.integers(4))], 50)
    ops = [BoxOp((x - 0.045, 0.0, -0.13), (x + 0.045, h, 0.13), C.LOW_OBSTACLE, M.MATTE, col,
                 skip=("-y",)) for x in (-0.06, 0.06)]  # fmt: skip
    return F.turn_piece(_piece("shoes", ops), _u(rng, 0, math.pi))


def pet_bowl(rng: np.random.Generator, style: Style) -> Piece:
    r, h = _u(rng, 0.08, 0.12), _u(rng, 0.04, 0.07)
    col = F.jitter(rng, (180, 60, 60), 60)
    ops: list = [CylOp(0.0, 0.0, 0.0, h, r, C.LOW_OBSTACLE, M.MATTE, col, 12)]
    if rng.random() < 0.5:
        ops.append(CylOp(2.3 * r, 0.0, 0.0, h, r, C.LOW_OBSTACLE, M.MATTE, col, 12))
    return _piece("pet_bowl", ops)


def floor_bag(rng: np.random.Generator, style: Style) -> Piece:
    w, d, h = _u(rng, 0.3, 0.42), _u(rng, 0.2, 0.3), _u(rng, 0.06, 0.09)
    col = F.jitter(rng, style.fabrics[int(rng.integers(4))], 40)
    op = BoxOp((-w / 2, 0.0, -d / 2), (w / 2, h, d / 2), C.LOW_OBSTACLE, M.MATTE, col,
               yaw=_u(rng, 0, 1.5), skip=("-y",))  # fmt: skip
    return _piece("floor_bag", [op])


def cable_bundle(rng: np.random.Generator, style: Style) -> Piece:
    """Bundled cables or an extension lead: 3-5 cm, which a small base cannot climb."""
    ln, w, h = _u(rng, 0.6, 1.4), _u(rng, 0.03, 0.05), _u(rng, 0.035, 0.05)
    col = F.jitter(rng, (35, 35, 38), 10)
    op = BoxOp((-w / 2, 0.0, -ln / 2), (w / 2, h, ln / 2), C.LOW_OBSTACLE, M.MATTE, col,
               skip=("-y",))  # fmt: skip
    return _piece("cable_bundle", [op])


def floor_cushion(rng: np.random.Generator, style: Style) -> Piece:
    w, d, h = _u(rng, 0.45, 0.7), _u(rng, 0.4, 0.6), _u(rng, 0.07, 0.09)
    col = F.jitter(rng, style.fabrics[int(rng.integers(4))], 30)
    op = BoxOp((-w / 2, 0.0, -d / 2), (w / 2, h, d / 2), C.LOW_OBSTACLE, M.MATTE, col,
               skip=("-y",))  # fmt: skip
    return _piece("floor_cushion", [op])


LOW_OBSTACLES = (shoes_flat, pet_bowl, floor_bag, cable_bundle, floor_cushion)


def floating_shelf(rng: np.random.Generator, style: Style) -> Piece:
    """A wall-mounted board low enough to meet the robot's body, nothing below it."""
    w, d, y = _u(rng, 0.8, 1.6), _u(rng, 0.3, 0.45), _u(rng, 0.25, 0.6)
    col, mat = F._surface(rng, style, style.wood2)
    op = BoxOp((-w / 2, y, 0.0), (w / 2, y + 0.03, d), C.SHELF, mat, col)
    return _piece("floating_shelf", [op])


def wall_desk(rng: np.random.Generator, style: Style) -> Piece:
    w, d, y = _u(rng, 0.9, 1.4), _u(rng, 0.45, 0.6), _u(rng, 0.68, 0.8)
    col = F.jitter(rng, style.wood)
    op = BoxOp((-w / 2, y - 0.03, 0.0), (w / 2, y, d), C.TABLE, M.MATTE, col)
    return _piece("wall_desk", [op])


OVERHANGS = (floating_shelf, wall_desk)


def railing(rng: np.random.Generator, style: Style) -> Piece:
    """A balustrade room divider: 1-2 cm balusters every 10-14 cm under a handrail."""
    ln, h = _u(rng, 1.0, 2.2), _u(rng, 0.9, 1.05)
    r, gap = _u(rng, 0.006, 0.011), _u(rng, 0.1, 0.14)
    col = F.jitter(rng, style.metal, 30)
    ops: list = [CylOp(0.0, float(z), 0.0, h - 0.04, r, C.RAILING, M.MATTE, col, 6)
                 for z in np.arange(-ln / 2, ln / 2 + 1e-9, gap)]  # fmt: skip
    ops.append(BoxOp((-0.025, h - 0.04, -ln / 2), (0.025, h, ln / 2), C.RAILING, M.MATTE, col,
                     skip=()))  # fmt: skip
    return _piece("railing", ops)


def coat_rack(rng: np.random.Generator, style: Style) -> Piece:
    h, r = _u(rng, 1.6, 1.8), _u(rng, 0.012, 0.018)
    col = F.jitter(rng, style.wood2 if rng.random() < 0.5 else style.metal)
    ops: list = [CylOp(0.0, 0.0, 0.0, h, r, C.POLE, M.MATTE, col, 6)]
    for k in range(3):
        a = k * 2 * math.pi / 3
        cx, cz = 0.12 * math.cos(a), 0.12 * math.sin(a)
        ops.append(CylOp(cx, cz, 0.0, 0.04, 0.015, C.POLE, M.MATTE, col, 6))
    ops.append(CylOp(0.0, 0.0, h - 0.3, h - 0.05, 0.12, C.POLE, M.MATTE,
                     F.jitter(rng, style.fabrics[1], 40), 8))  # fmt: skip
    return _piece("coat_rack", ops)


def floor_lamp(rng: np.random.Generator, style: Style) -> Piece:
    h = _u(rng, 1.4, 1.7)
    metal = F.jitter(rng, style.metal, 30)
    ops: list = [
        CylOp(0.0, 0.0, 0.0, 0.015, _u(rng, 0.1, 0.14), C.POLE, M.MATTE, metal, 10),
        CylOp(0.0, 0.0, 0.015, h - 0.25, _u(rng, 0.008, 0.013), C.POLE, M.MATTE, metal, 6),
        CylOp(0.0, 0.0, h - 0.25, h, _u(rng, 0.16, 0.22), C.POLE, M.MATTE,
              F.jitter(rng, (235, 225, 200), 15), 10),
    ]  # fmt: skip
    return _piece("floor_lamp", ops)


THIN = (railing, coat_rack, floor_lamp)


def fragment(rng: np.random.Generator, style: Style) -> Piece:
    """A scan's floating fragment: a few small blocks in mid-air, drawn but not solid."""
    y = _u(rng, 0.15, 1.2)
    col = F.jitter(rng, (150, 145, 140), 40)
    ops = []
    for _ in range(int(rng.integers(1, 5))):
        s = rng.uniform(0.05, 0.22, size=3)
        dx, dy, dz = rng.uniform(-0.12, 0.12, size=3)
        ops.append(BoxOp((dx - s[0] / 2, y + dy, dz - s[2] / 2),
                         (dx + s[0] / 2, y + dy + s[1], dz + s[2] / 2),
                         C.ARTIFACT, M.PHANTOM, col, yaw=_u(rng, 0, 1.5), skip=()))  # fmt: skip
    return _piece("fragment", ops)


# -- placement helpers -------------------------------------------------------------------------


def _room_rects(pieces: list[Piece], room: Rect) -> list[Rect]:
    return [p.rect for p in pieces if overlaps(p.rect, room)]


def _free_spot(
    rng: np.random.Generator,
    piece: Piece,
    inner: Rect,
    taken: list[Rect],
    avoid: list[Rect],
    margin: float = 0.05,
    tries: int = 16,
) -> Piece | None:
    """`piece` (centred on the origin) moved to a random spot of `inner` clear of `taken`
    (with `margin`) and of `avoid`; None if no try fits."""
    x0, z0, x1, z1 = inner
    for _ in range(tries):
        k = int(rng.integers(4))
        r = F.move_piece(piece, k, 0.0, 0.0).rect
        lo_x, hi_x = x0 + margin - r[0], x1 - margin - r[2]
        lo_z, hi_z = z0 + margin - r[1], z1 - margin - r[3]
        if lo_x > hi_x or lo_z > hi_z:
            return None
        moved = F.move_piece(piece, k, _u(rng, lo_x, hi_x), _u(rng, lo_z, hi_z))
        moved.kind = piece.kind
        if any(overlaps(moved.rect, t, margin) for t in taken):
            continue
        if any(overlaps(moved.rect, a) for a in avoid):
            continue
        return moved
    return None


def _openings_on_side(lay: Layout, inner: Rect, side: int) -> list[tuple[float, float]]:
    """(s0, s1) spans of the doors, windows and holes in the wall on `side` of a room."""
    x0, z0, x1, z1 = inner
    axis = "z" if side in (0, 2) else "x"
    coord = {0: z0, 1: x0, 2: z1, 3: x1}[side]
    spans = []
    for o in lay.openings:
        ln = lay.lines[o.line]
        if ln.axis == axis and abs(ln.coord - coord) < 0.2:
            spans.append((o.s0, o.s1))
    return spans


def _wall_spot(
    rng: np.random.Generator,
    lay: Layout,
    inner: Rect,
    width: float,
    depth: float,
    taken: list[Rect],
    tries: int = 16,
    sides: tuple[int, ...] = (0, 1, 2, 3),
) -> tuple[int, float, Rect] | None:
    """(side, centre along the wall, footprint) of a free stretch `width` long against a
    wall of the room (sides 0: z = z0 facing +z, 1: x = x0, 2: z = z1, 3: x = x1), clear of
    openings (0.3 m) and of `taken`."""
    x0, z0, x1, z1 = inner
    for _ in range(tries):
        side = int(sides[int(rng.integers(len(sides)))])
        a0, a1 = (x0, x1) if side in (0, 2) else (z0, z1)
        if a1 - a0 < width + 0.2:
            continue
        u = _u(rng, a0 + width / 2 + 0.05, a1 - width / 2 - 0.05)
        if any(u + width / 2 > s0 - 0.3 and u - width / 2 < s1 + 0.3
               for s0, s1 in _openings_on_side(lay, inner, side)):  # fmt: skip
            continue
        rect = {
            0: (u - width / 2, z0, u + width / 2, z0 + depth),
            1: (x0, u - width / 2, x0 + depth, u + width / 2),
            2: (u - width / 2, z1 - depth, u + width / 2, z1),
            3: (x1 - depth, u - width / 2, x1, u + width / 2),
        }[side]
        if any(overlaps(rect, t, 0.02) for t in taken):
            continue
        return side, u, rect
    return None


def _at_wall(piece: Piece, inner: Rect, side: int, u: float) -> Piece:
    x0, z0, x1, z1 = inner
    dx, dz = {0: (u, z0), 1: (x0, u), 2: (u, z1), 3: (x1, u)}[side]
    moved = F.move_piece(piece, side, dx, dz)
    moved.kind = piece.kind
    return moved


_FACE_OF_SIDE = {0: "+z", 1: "+x", 2: "-z", 3: "-x"}  # the face looking into the room


def mirror_piece(
    rng: np.random.Generator, inner: Rect, side: int, u: float, width: float, y0: float,
    y1: float,
) -> Piece:  # fmt: skip
    """A mirror on the wall at `side`: a 2 cm frame box and, 1 mm in front of it, one
    MIRROR face looking into the room (only that face reflects; the renderer groups
    mirror faces by plane)."""
    x0, z0, x1, z1 = inner
    t, e = 0.02, 0.001
    frame = F.jitter(rng, (60, 55, 50), 30)
    a, b = u - width / 2, u + width / 2
    if side == 0:
        box, glass = (
            ((a, y0, z0), (b, y1, z0 + t)),
            ((a + e, y0 + e, z0 + t), (b - e, y1 - e, z0 + t + e)),
        )
    elif side == 2:
        box, glass = (
            ((a, y0, z1 - t), (b, y1, z1)),
            ((a + e, y0 + e, z1 - t - e), (b - e, y1 - e, z1 - t)),
        )
    elif side == 1:
        box, glass = (
            ((x0, y0, a), (x0 + t, y1, b)),
            ((x0 + t, y0 + e, a + e), (x0 + t + e, y1 - e, b - e)),
        )
    else:
        box, glass = (
            ((x1 - t, y0, a), (x1, y1, b)),
            ((x1 - t - e, y0 + e, a + e), (x1 - t, y1 - e, b - e)),
        )  # noqa: E501
    face = _FACE_OF_SIDE[side]
    others = tuple(f for f in ("-x", "+x", "-y", "+y", "-z", "+z") if f != face)
    return Piece("mirror", [
        BoxOp(box[0], box[1], C.MIRROR, M.MATTE, frame),
        BoxOp(glass[0], glass[1], C.MIRROR, M.MIRROR, (235, 240, 245), skip=others),
    ])  # fmt: skip


def glass_door_leaf(door: dict, inward: float, at_s0: bool, height: float) -> Piece:
    """A glass door standing open at 90 degrees into a room, hinged at one jamb."""
    a, b = door["span"]
    s = a if at_s0 else b
    ln = b - a
    t = 0.012
    if door["axis"] == "x":  # wall along z at x = coord; the leaf runs along x
        x = door["center"][0]
        lo, hi = (
            (min(x, x + inward * ln), 0.01, s - t / 2),
            (max(x, x + inward * ln), height, s + t / 2),
        )
    else:
        z = door["center"][1]
        lo, hi = (
            (s - t / 2, 0.01, min(z, z + inward * ln)),
            (s + t / 2, height, max(z, z + inward * ln)),
        )
    return Piece("glass_door", [BoxOp(lo, hi, C.GLASS_PARTITION, M.GLASS, (190, 225, 235))])


# -- transforms of existing furniture --------------------------------------------------------


def _is_leg(op: BoxOp | CylOp) -> bool:
    if isinstance(op, CylOp):
        return op.y0 <= 0.03 and op.radius < 0.03 and op.y1 - op.y0 > 0.2
    (x0, y0, z0), (x1, y1, z1) = op.lo, op.hi
    return y0 <= 1e-6 and max(x1 - x0, z1 - z0) < 0.06 and y1 - y0 > 0.2


def _with_material(p: Piece, pick, material: Material, color: Color | None = None) -> Piece:  # noqa: ANN001
    ops = [replace(op, material=material, **({"color": color} if color else {}))
           if pick(op) else op for op in p.ops]  # fmt: skip
    return Piece(p.kind, ops)


def _top_op(op: BoxOp | CylOp, piece: Piece) -> bool:
    return isinstance(op, BoxOp) and abs(op.hi[1] - piece.height) < 1e-6 and op.lo[1] > 0.2


def transform_furniture(rng: np.random.Generator, cfg: GeneratorConfig, pieces: list[Piece]
                        ) -> list[Piece]:  # fmt: skip
    """Glass table tops, black sofas, lost legs: the same furniture, other materials."""
    out = []
    for p in pieces:
        if p.kind in ("table", "desk") and rng.random() < cfg.glass_table_prob:
            p = _with_material(p, lambda op, p=p: _top_op(op, p), M.GLASS, (185, 220, 230))
        elif p.kind in _DARKENED and rng.random() < cfg.dark_furniture_prob:
            col = F.jitter(rng, (28, 26, 30), 8)
            p = _with_material(p, lambda op: not _is_leg(op), M.DARK, col)
        if p.kind in _LEGGED and rng.random() < cfg.lost_legs_prob:
            p = _with_material(p, _is_leg, M.HIDDEN)
        out.append(p)
    return out


# -- the stage -------------------------------------------------------------------------------


@dataclass
class _Room:
    """One room while its hazards are placed: what is taken in it (and in the flat)."""

    index: int
    type: str
    inner: Rect
    zones: list[Rect]  # door zones and lanes (where people walk)
    taken: list[Rect]
    flat_taken: list[Rect]
    hz: Hazards

    def add(self, p: Piece | None) -> None:
        if p is not None:
            self.hz.pieces.append(p)
            self.taken.append(p.rect)
            self.flat_taken.append(p.rect)


def place_hazards(
    rng: np.random.Generator,
    lay: Layout,
    pieces: list[Piece],
    cfg: GeneratorConfig,
    style: Style,
) -> tuple[list[Piece], Hazards]:
    """The flat's furniture with failure modes mixed in: returns (pieces, hazards), where
    pieces are the transformed furniture followed by the new removable objects, and wall
    holes are added to `lay.openings`."""
    hz = Hazards()
    furniture = transform_furniture(rng, cfg, pieces)
    taken_all = [p.rect for p in furniture]
    _door_hazards(rng, lay, cfg, hz, taken_all)
    for ri, room in enumerate(lay.rooms):
        zones, _ = reserved_zones(lay, ri, 0, cfg.lane_width, cfg.door_zone_depth)
        taken = [r for r in taken_all if overlaps(r, room.inner)]
        r = _Room(ri, room.type, room.inner, zones, taken, taken_all, hz)
        w, d = room.inner[2] - room.inner[0], room.inner[3] - room.inner[1]
        if room.type == "corridor" and min(w, d) < TIGHT_CORRIDOR:
            hz.sites.append(FailureSite("tight_passage", "narrow_corridor", r.inner, (0.0, 2.0)))
        _reflective(rng, lay, cfg, r)
        _obstacles(rng, lay, cfg, style, r)
        _scan_artifacts(rng, lay, cfg, style, r)
    return furniture + hz.pieces, hz


def _door_hazards(rng: np.random.Generator, lay: Layout, cfg: GeneratorConfig, hz: Hazards,
                  taken_all: list[Rect]) -> None:  # fmt: skip
    """Tight doors (sites), thresholds across doors that close a loop, glass door leaves."""
    loops = _loop_doors(lay)
    for di, door in enumerate(lay.doors):
        if door["width"] < TIGHT_DOOR:
            hz.sites.append(FailureSite("tight_passage", "narrow_door", _door_rect(door, 0.4),
                                        (0.0, door["height"])))  # fmt: skip
        if di in loops and rng.random() < cfg.threshold_prob:
            hz.threshold_doors.add(di)
            hz.pieces.append(_threshold(rng, door, cfg.wall_thickness))
        elif rng.random() < cfg.glass_door_prob:
            ri = door["rooms"][int(rng.integers(2))]
            inner = lay.rooms[ri].inner
            c = door["center"][0 if door["axis"] == "x" else 1]
            lo, hi = (inner[0], inner[2]) if door["axis"] == "x" else (inner[1], inner[3])
            inward = 1.0 if abs(c - lo) < abs(c - hi) else -1.0
            leaf = glass_door_leaf(door, inward, bool(rng.random() < 0.5), door["height"])
            if not any(overlaps(leaf.rect, t, 0.02) for t in taken_all):
                hz.pieces.append(leaf)
                taken_all.append(leaf.rect)


def _reflective(rng: np.random.Generator, lay: Layout, cfg: GeneratorConfig, r: _Room) -> None:
    """Mirrors on the walls (full-length ones reach into the map's height band) and a
    polished floor, likelier where a mirror hangs."""
    n_mirrors = _count(rng, cfg.mirrors_per_room * _MIRROR_WEIGHT.get(r.type, 1.0))
    has_mirror = False
    for _ in range(min(n_mirrors, 2)):
        full = rng.random() < 0.6
        width = _u(rng, 0.4, 0.8) if full else _u(rng, 0.5, 1.2)
        y0 = _u(rng, 0.03, 0.2) if full else _u(rng, 0.5, 0.9)
        y1 = min(_u(rng, 1.6, 2.0), lay.height - 0.1) if full else y0 + _u(rng, 0.6, 1.0)
        spot = _wall_spot(rng, lay, r.inner, width, 0.03, r.taken)
        if spot is None:
            continue
        side, u, _ = spot
        r.add(mirror_piece(rng, r.inner, side, u, width, y0, y1))
        has_mirror = True
    wet = r.type in ("kitchen", "bathroom", "corridor")
    glossy_p = cfg.glossy_floor_prob * (1.0 if has_mirror else 0.5 if wet else 0.0)
    if glossy_p > 0 and rng.random() < glossy_p:
        r.hz.glossy_rooms.add(r.index)
        r.hz.sites.append(FailureSite("glossy_floor", "polished_floor", r.inner, (0.0, 0.0)))


def _obstacles(rng: np.random.Generator, lay: Layout, cfg: GeneratorConfig, style: Style,
               r: _Room) -> None:  # fmt: skip
    """Glass partitions, low obstacles (half of them where people walk), overhangs on the
    walls and thin structures standing free."""
    for _ in range(_count(rng, cfg.glass_partitions_per_room)):
        g = F.glass_divider(rng, style)
        spot = _wall_spot(rng, lay, r.inner, 0.1, g[0].rect[3] + 0.05, r.taken + r.zones)
        if spot is not None:
            r.add(_at_wall(g[0], r.inner, spot[0], spot[1]))
    for k in range(_count(rng, cfg.low_obstacles_per_room)):
        fn = LOW_OBSTACLES[int(rng.integers(len(LOW_OBSTACLES)))]
        r.add(_free_spot(rng, fn(rng, style), r.inner, r.taken, [] if k % 2 else r.zones))
    for _ in range(_count(rng, cfg.overhangs_per_room)):
        fn = OVERHANGS[int(rng.integers(len(OVERHANGS)))]
        p = fn(rng, style)
        spot = _wall_spot(rng, lay, r.inner, p.rect[2] - p.rect[0], p.rect[3], r.taken + r.zones)
        if spot is not None:
            r.add(_at_wall(p, r.inner, spot[0], spot[1]))
    for _ in range(_count(rng, cfg.thin_per_room)):
        fn = THIN[int(rng.integers(len(THIN)))]
        r.add(_free_spot(rng, fn(rng, style), r.inner, r.taken, r.zones, margin=0.3))


def _scan_artifacts(rng: np.random.Generator, lay: Layout, cfg: GeneratorConfig, style: Style,
                    r: _Room) -> None:  # fmt: skip
    """Floating fragments (anywhere, doorways included), noisy wall patches, floor and wall
    holes."""
    for _ in range(_count(rng, cfg.fragments_per_room)):
        r.add(_free_spot(rng, fragment(rng, style), r.inner, [], []))
    for _ in range(_count(rng, cfg.wall_bumps_per_room)):
        wd, dp = _u(rng, 0.2, 0.6), _u(rng, 0.03, 0.12)
        spot = _wall_spot(rng, lay, r.inner, wd, dp, r.taken)
        if spot is not None:
            y = _u(rng, 0.1, 0.9)
            b = spot[2]
            op = BoxOp((b[0], y, b[1]), (b[2], y + _u(rng, 0.1, 0.4), b[3]), C.ARTIFACT,
                       M.PHANTOM, F.jitter(rng, (200, 200, 200), 30), skip=())  # fmt: skip
            r.hz.pieces.append(Piece("wall_bump", [op]))
    x0, z0, x1, z1 = r.inner
    for _ in range(_count(rng, cfg.floor_holes_per_room)):
        hw, hd = _u(rng, 0.3, 0.8), _u(rng, 0.3, 0.8)
        if x1 - x0 < hw + 0.4 or z1 - z0 < hd + 0.4:
            continue
        cx = _u(rng, x0 + 0.2 + hw / 2, x1 - 0.2 - hw / 2)
        cz = _u(rng, z0 + 0.2 + hd / 2, z1 - 0.2 - hd / 2)
        hole = (cx - hw / 2, cz - hd / 2, cx + hw / 2, cz + hd / 2)
        r.hz.floor_holes.setdefault(r.index, []).append(hole)
        r.hz.sites.append(FailureSite("scan_artifact", "floor_hole", hole, (-0.05, 0.0)))
    for _ in range(_count(rng, cfg.wall_holes_per_room)):
        _wall_hole(rng, lay, r.inner, r.hz)


def _door_rect(door: dict, pad: float) -> Rect:
    a, b = door["span"]
    x, z = door["center"]
    if door["axis"] == "x":
        return (x - pad, a, x + pad, b)
    return (a, z - pad, b, z + pad)


def _threshold(rng: np.random.Generator, door: dict, t: float) -> Piece:
    """A raised sill across a doorway: a wooden strip the robot's base cannot climb."""
    h = _u(rng, 0.03, 0.05)
    a, b = door["span"]
    a, b = a - JAMB, b + JAMB
    x, z = door["center"]
    half = t / 2 + _u(rng, 0.02, 0.05)
    col = F.jitter(rng, (150, 110, 70), 25)
    if door["axis"] == "x":
        lo, hi = (x - half, 0.0, a), (x + half, h, b)
    else:
        lo, hi = (a, 0.0, z - half), (b, h, z + half)
    return Piece("threshold", [BoxOp(lo, hi, C.LOW_OBSTACLE, M.MATTE, col, skip=("-y",))])


def _loop_doors(lay: Layout) -> set[int]:
    """Doors whose removal keeps every room reachable (they close a loop)."""
    n = len(lay.rooms)
    out = set()
    for skip in range(len(lay.doors)):
        adj: dict[int, list[int]] = {i: [] for i in range(n)}
        for k, dr in enumerate(lay.doors):
            if k != skip:
                i, j = dr["rooms"]
                adj[i].append(j)
                adj[j].append(i)
        seen, stack = {0}, [0]
        while stack:
            for j in adj[stack.pop()]:
                if j not in seen:
                    seen.add(j)
                    stack.append(j)
        if len(seen) == n:
            out.add(skip)
    return out


def _wall_hole(rng: np.random.Generator, lay: Layout, inner: Rect, hz: Hazards) -> None:
    """A hole in one of the room's walls: the wall is cut (`Opening` of kind "hole") and
    the gap filled with a HIDDEN block, so the camera sees through what the body meets."""
    side = int(rng.integers(4))
    x0, z0, x1, z1 = inner
    axis = "z" if side in (0, 2) else "x"
    coord = {0: z0, 1: x0, 2: z1, 3: x1}[side]
    a0, a1 = (x0, x1) if axis == "z" else (z0, z1)
    width = _u(rng, 0.25, 0.7)
    if a1 - a0 < width + 0.6:
        return
    s = _u(rng, a0 + 0.3, a1 - 0.3 - width)
    y0 = _u(rng, 0.15, 1.2)
    y1 = y0 + _u(rng, 0.2, 0.6)
    best = None
    for li, ln in enumerate(lay.lines):
        if ln.axis == axis and abs(ln.coord - coord) < 0.2 and ln.s0 <= s and s + width <= ln.s1:
            best = li
            break
    if best is None:
        return
    if any(o.line == best and o.s0 < s + width + 0.2 and s - 0.2 < o.s1 for o in lay.openings):
        return
    lay.openings.append(Opening(best, s, s + width, y0, y1, "hole"))
    ln = lay.lines[best]
    c = ln.coord
    rect = (c - 0.1, s, c + 0.1, s + width) if axis == "x" else (s, c - 0.1, s + width, c + 0.1)
    hz.sites.append(FailureSite("scan_artifact", "wall_hole", rect, (y0, y1)))


# -- sites of pieces -------------------------------------------------------------------------

_KIND_MODES: dict[str, tuple[str, ...]] = {
    "mirror": ("mirror",),
    "glass_door": ("glass",),
    "glass_partition": ("glass",),
    "tv": ("ir_absorbing",),
    "shoes": ("low_obstacle",),
    "pet_bowl": ("low_obstacle",),
    "floor_bag": ("low_obstacle",),
    "cable_bundle": ("low_obstacle",),
    "floor_cushion": ("low_obstacle",),
    "threshold": ("low_obstacle",),
    "floating_shelf": ("overhang",),
    "wall_desk": ("overhang",),
    "wall_shelf": ("overhang",),
    "bar": ("overhang",),
    "island": ("overhang",),
    "table": ("overhang",),
    "desk": ("overhang",),
    "railing": ("thin_structure",),
    "coat_rack": ("thin_structure",),
    "floor_lamp": ("thin_structure",),
    "high_stool": ("thin_structure",),
    "chair": ("thin_structure",),
    "plant": ("thin_structure",),
    "fragment": ("scan_artifact",),
    "wall_bump": ("scan_artifact",),
}
_MATERIAL_MODES = {M.GLASS: "glass", M.DARK: "ir_absorbing", M.MIRROR: "mirror",
                   M.HIDDEN: "scan_artifact", M.PHANTOM: "scan_artifact"}  # fmt: skip


def piece_sites(p: Piece) -> list[FailureSite]:
    """The failure-mode sites a piece stands for: by its kind and by its materials."""
    modes = list(_KIND_MODES.get(p.kind, ()))
    for op in p.ops:
        m = _MATERIAL_MODES.get(Material(op.material))
        if m is not None and m not in modes:
            modes.append(m)
    lows = [op.lo[1] if isinstance(op, BoxOp) else op.y0 for op in p.ops]
    y = (float(min(lows)) if lows else 0.0, float(p.height))
    kind = p.kind + ("_lost_legs" if any(op.material == M.HIDDEN for op in p.ops) else "")
    return [FailureSite(m, kind, tuple(float(v) for v in p.rect), y) for m in modes]


__all__ = ["Hazards", "piece_sites", "place_hazards", "transform_furniture"]
