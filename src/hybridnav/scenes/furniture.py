"""Seeded furniture models for the procedural apartments, built from boxes and cylinders.

Each factory returns a *group*: a list of `Piece`s in a local frame. Wall-standing groups
have the wall at z = 0 and extend into the room along +z, centred on x = 0; free-standing
groups are centred on the origin. The generator rotates groups by multiples of 90 degrees
and moves them into a room. Pieces stay separate (a table and each of its chairs) so that
the generator can drop exactly the one that blocks a passage.

The shapes are chosen for the cases that break depth-only mapping in the paper: thin
table/chair/stool legs, seats and boards that overhang free floor, glass, dark
(infrared-absorbing) surfaces and small clutter below the camera's view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from hybridnav.scenes.primitives import MeshBuilder
from hybridnav.scenes.scene import Material, SemanticClass

C = SemanticClass
Color = tuple[int, int, int]
Rect = tuple[float, float, float, float]  # x0, z0, x1, z1 on the floor

# (cos, sin) of the four proper rotations about +y, matching MeshBuilder.add_box's yaw:
# x' = c x + s z, z' = -s x + c z. k = 1 sends local +z (into the room) to world +x.
_ROT = ((1, 0), (0, 1), (-1, 0), (0, -1))


@dataclass(frozen=True)
class BoxOp:
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    cls: SemanticClass
    material: Material
    color: Color
    texture: int = -1
    uv_scale: float = 1.0
    yaw: float = 0.0
    skip: tuple[str, ...] = ()


@dataclass(frozen=True)
class CylOp:
    cx: float
    cz: float
    y0: float
    y1: float
    radius: float
    cls: SemanticClass
    material: Material
    color: Color
    segments: int = 8


Op = BoxOp | CylOp


@dataclass
class Piece:
    """One removable object: its triangles-to-be (`ops`), floor footprint and top height."""

    kind: str
    ops: list[Op]
    rect: Rect = (0.0, 0.0, 0.0, 0.0)
    height: float = 0.0

    def __post_init__(self) -> None:
        if self.ops and self.rect == (0.0, 0.0, 0.0, 0.0):
            self.rect, self.height = _bounds(self.ops)


def _bounds(ops: list[Op]) -> tuple[Rect, float]:
    xs: list[float] = []
    zs: list[float] = []
    top = 0.0
    for op in ops:
        if isinstance(op, BoxOp):
            (x0, _, z0), (x1, y1, z1) = op.lo, op.hi
            if op.yaw:
                cx, cz = 0.5 * (x0 + x1), 0.5 * (z0 + z1)
                hx, hz = 0.5 * (x1 - x0), 0.5 * (z1 - z0)
                c, s = abs(math.cos(op.yaw)), abs(math.sin(op.yaw))
                ex, ez = c * hx + s * hz, s * hx + c * hz
                x0, x1, z0, z1 = cx - ex, cx + ex, cz - ez, cz + ez
            xs += [x0, x1]
            zs += [z0, z1]
            top = max(top, y1)
        else:
            xs += [op.cx - op.radius, op.cx + op.radius]
            zs += [op.cz - op.radius, op.cz + op.radius]
            top = max(top, op.y1)
    return (min(xs), min(zs), max(xs), max(zs)), top


def _rot(k: int, x: float, z: float) -> tuple[float, float]:
    c, s = _ROT[k % 4]
    return c * x + s * z, -s * x + c * z


def move_op(op: Op, k: int, dx: float, dz: float) -> Op:
    """Rotate an op by k * 90 degrees about the origin, then translate it by (dx, dz)."""
    if isinstance(op, CylOp):
        x, z = _rot(k, op.cx, op.cz)
        return replace(op, cx=x + dx, cz=z + dz)
    ax, az = _rot(k, op.lo[0], op.lo[2])
    bx, bz = _rot(k, op.hi[0], op.hi[2])
    lo = (min(ax, bx) + dx, op.lo[1], min(az, bz) + dz)
    hi = (max(ax, bx) + dx, op.hi[1], max(az, bz) + dz)
    return replace(op, lo=lo, hi=hi)


def move_piece(p: Piece, k: int, dx: float, dz: float) -> Piece:
    ops = [move_op(o, k, dx, dz) for o in p.ops]
    return Piece(p.kind, ops)


def turn_piece(p: Piece, theta: float) -> Piece:
    """Rotate a piece by an arbitrary yaw `theta` about the centre of its footprint (a
    chair left askew); each box keeps its shape and gains the yaw."""
    cx, cz = 0.5 * (p.rect[0] + p.rect[2]), 0.5 * (p.rect[1] + p.rect[3])
    c, s = math.cos(theta), math.sin(theta)

    def turn(x: float, z: float) -> tuple[float, float]:
        dx, dz = x - cx, z - cz
        return cx + c * dx + s * dz, cz - s * dx + c * dz

    ops: list[Op] = []
    for op in p.ops:
        if isinstance(op, CylOp):
            x, z = turn(op.cx, op.cz)
            ops.append(replace(op, cx=x, cz=z))
        else:
            hx, hz = 0.5 * (op.hi[0] - op.lo[0]), 0.5 * (op.hi[2] - op.lo[2])
            x, z = turn(0.5 * (op.lo[0] + op.hi[0]), 0.5 * (op.lo[2] + op.hi[2]))
            lo, hi = (x - hx, op.lo[1], z - hz), (x + hx, op.hi[1], z + hz)
            ops.append(replace(op, lo=lo, hi=hi, yaw=op.yaw + theta))
    return Piece(p.kind, ops)


def move_group(group: list[Piece], k: int, dx: float, dz: float) -> list[Piece]:
    return [move_piece(p, k, dx, dz) for p in group]


def group_rect(group: list[Piece]) -> Rect:
    r = np.array([p.rect for p in group])
    return (float(r[:, 0].min()), float(r[:, 1].min()), float(r[:, 2].max()), float(r[:, 3].max()))


# A closed box taller than the agent and wider than its diameter shows a top-down slicer
# only its outline in the agent's height band, so its inside would look like free floor.
# Such boxes get a hidden horizontal core face at this height (inside the box, never seen).
_CORE_Y = 0.45
_CORE_MIN_SIDE = 0.3


def emit(builder: MeshBuilder, piece: Piece) -> None:
    """Add a piece's triangles to a builder."""
    for op in piece.ops:
        if isinstance(op, BoxOp):
            builder.add_box(
                op.lo,
                op.hi,
                op.cls,
                op.material,
                op.color,
                op.texture,
                op.uv_scale,
                op.yaw,
                op.skip,
            )
            (x0, y0, z0), (x1, y1, z1) = op.lo, op.hi
            if (
                y0 < _CORE_Y < y1
                and y1 > 0.9
                and not op.yaw
                and min(x1 - x0, z1 - z0) > _CORE_MIN_SIDE
            ):
                e = 1e-3
                quad = np.array(
                    [
                        [x0 + e, _CORE_Y, z0 + e],
                        [x0 + e, _CORE_Y, z1 - e],
                        [x1 - e, _CORE_Y, z1 - e],
                        [x1 - e, _CORE_Y, z0 + e],
                    ]
                )
                builder.add_quad(quad, op.cls, op.material, op.color)
        else:
            builder.add_cylinder(
                (op.cx, op.cz),
                op.y0,
                op.y1,
                op.radius,
                op.cls,
                op.material,
                op.color,
                op.segments,
            )


# -- style ------------------------------------------------------------------------------


@dataclass
class Style:
    """One apartment's taste: wood, fabric and accent colours, how often things are dark.

    Drawn once per scene so that rooms of one flat look like they belong together."""

    wood: Color
    wood2: Color
    fabrics: list[Color]
    metal: Color
    dark_prob: float
    carpet_tex: list[int] = field(default_factory=list)


_WOODS = [(150, 100, 60), (190, 150, 100), (120, 75, 45), (215, 185, 140), (90, 60, 40)]
_FABRICS = [
    (70, 90, 130),
    (150, 60, 60),
    (90, 120, 80),
    (180, 170, 150),
    (110, 110, 120),
    (200, 140, 60),
    (60, 120, 130),
    (140, 100, 150),
    (230, 225, 215),
]


def jitter(rng: np.random.Generator, color: Color, amount: int = 18) -> Color:
    c = np.asarray(color) + rng.integers(-amount, amount + 1, size=3)
    return tuple(int(v) for v in np.clip(c, 0, 255))  # type: ignore[return-value]


def make_style(rng: np.random.Generator) -> Style:
    i, j = rng.choice(len(_WOODS), size=2, replace=False)
    fab = [_FABRICS[int(t)] for t in rng.choice(len(_FABRICS), size=4, replace=False)]
    metal = jitter(rng, (170, 170, 175), 20)
    return Style(_WOODS[int(i)], _WOODS[int(j)], fab, metal, float(rng.uniform(0.25, 0.5)))


def _surface(rng: np.random.Generator, style: Style, color: Color) -> tuple[Color, Material]:
    """Most surfaces matte; some dark (black leather, anthracite lacquer), which the
    depth sensor's infrared light does not come back from."""
    if rng.random() < style.dark_prob:
        return jitter(rng, (32, 30, 34), 10), Material.DARK
    return jitter(rng, color), Material.MATTE


class _Parts:
    """Collects ops for one piece, so factories read like a list of parts."""

    def __init__(self, cls: SemanticClass, color: Color, material: Material = Material.MATTE):
        self.ops: list[Op] = []
        self.cls, self.color, self.material = cls, color, material

    def box(self, lo, hi, color=None, cls=None, material=None, yaw=0.0, skip=("-y",)) -> None:  # noqa: ANN001
        self.ops.append(
            BoxOp(
                tuple(float(v) for v in lo),
                tuple(float(v) for v in hi),  # type: ignore[arg-type]
                cls or self.cls,
                self.material if material is None else material,
                color or self.color,
                yaw=yaw,
                skip=skip,
            )
        )

    def cyl(self, cx, cz, y0, y1, r, color=None, cls=None, material=None, seg=8) -> None:  # noqa: ANN001
        self.ops.append(
            CylOp(
                float(cx),
                float(cz),
                float(y0),
                float(y1),
                float(r),
                cls or self.cls,
                self.material if material is None else material,
                color or self.color,
                seg,
            )
        )

    def piece(self, kind: str) -> Piece:
        return Piece(kind, self.ops)


def _legs(p: _Parts, x0: float, z0: float, x1: float, z1: float, h: float, t: float) -> None:
    """Four square legs of side t at the corners of [x0, x1] x [z0, z1], floor to h."""
    for x in (x0, x1 - t):
        for z in (z0, z1 - t):
            p.box((x, 0, z), (x + t, h, z + t))


# -- seating and tables -----------------------------------------------------------------


def chair(rng: np.random.Generator, style: Style, color: Color | None = None) -> Piece:
    """Chair centred on the origin, backrest on the +z side: thin legs, seat ~0.45 m."""
    col = color or jitter(rng, style.wood2)
    p = _Parts(C.CHAIR, col)
    s = float(rng.uniform(0.40, 0.46))
    sh = float(rng.uniform(0.43, 0.47))
    lt = float(rng.uniform(0.025, 0.035))
    bh = float(rng.uniform(0.80, 0.95))
    h = s / 2
    for x in (-h, h - lt):
        p.box((x, 0, -h), (x + lt, sh - 0.03, -h + lt))  # front legs
        p.box((x, 0, h - lt), (x + lt, bh, h))  # rear legs, running up into the backrest
    seat_col = jitter(rng, style.fabrics[int(rng.integers(len(style.fabrics)))])
    p.box((-h, sh - 0.03, -h), (h, sh, h), color=seat_col, skip=())
    p.box((-h + lt, bh - 0.22, h - 0.02), (h - lt, bh - 0.02, h), skip=())
    return p.piece("chair")


def high_stool(rng: np.random.Generator, style: Style) -> Piece:
    """Bar stool centred on the origin: a seat at 0.65-0.8 m on one thin pole or on thin
    legs; the seat is the only thing above the legs (invisible to a low depth band)."""
    sh = float(rng.uniform(0.65, 0.80))
    metal = jitter(rng, style.metal)
    p = _Parts(C.HIGH_STOOL, metal)
    r = float(rng.uniform(0.16, 0.19))
    seat_col, seat_mat = _surface(rng, style, style.fabrics[int(rng.integers(4))])
    if rng.random() < 0.5:
        p.cyl(0, 0, 0, 0.02, r + 0.02, seg=8)  # flat base plate
        p.cyl(0, 0, 0.02, sh - 0.05, float(rng.uniform(0.015, 0.022)), seg=6)
    else:
        lt = float(rng.uniform(0.02, 0.03))
        a = r * 0.75
        _legs(p, -a, -a, a, a, sh - 0.05, lt)
    p.cyl(0, 0, sh - 0.05, sh, r, color=seat_col, material=seat_mat, seg=8)
    return p.piece("high_stool")


def table(
    rng: np.random.Generator, style: Style, w: float, d: float, h: float | None = None
) -> Piece:
    """Table centred on the origin, top at 0.72-0.78 m, legs 2.5-4 cm thick."""
    h = float(rng.uniform(0.72, 0.78)) if h is None else h
    lt = float(rng.uniform(0.025, 0.04))
    p = _Parts(C.TABLE, jitter(rng, style.wood))
    p.box((-w / 2, h - 0.035, -d / 2), (w / 2, h, d / 2), skip=())
    _legs(p, -w / 2 + 0.04, -d / 2 + 0.04, w / 2 - 0.04, d / 2 - 0.04, h - 0.035, lt)
    return p.piece("table")


def dining_set(rng: np.random.Generator, style: Style, max_chairs: int = 6) -> list[Piece]:
    """Table with chairs pulled up on its long sides (and its ends when it is long)."""
    w = float(rng.uniform(1.1, 1.8))
    d = float(rng.uniform(0.75, 0.95))
    group = [table(rng, style, w, d)]
    col = jitter(rng, style.wood2)
    per_side = max(1, min(3, int((w - 0.2) // 0.55)))
    xs = np.linspace(-w / 2, w / 2, per_side + 2)[1:-1]
    off = d / 2 + float(rng.uniform(0.05, 0.15))
    seats = [(x, off, 0) for x in xs] + [(x, -off, 2) for x in xs]
    if w > 1.4:
        seats += [(w / 2 + 0.15, 0.0, 1), (-w / 2 - 0.15, 0.0, 3)]
    order = rng.permutation(len(seats))
    n = int(min(len(seats), max_chairs, rng.integers(2, len(seats) + 1)))
    for i in sorted(order[:n].tolist()):
        x, z, k = seats[i]
        seat = move_piece(chair(rng, style, col), k, x, z)
        group.append(turn_piece(seat, float(rng.uniform(-0.15, 0.15))))
    return group


def coffee_table(rng: np.random.Generator, style: Style) -> list[Piece]:
    w, d = float(rng.uniform(0.8, 1.2)), float(rng.uniform(0.45, 0.65))
    return [table(rng, style, w, d, h=float(rng.uniform(0.38, 0.46)))]


def sofa(rng: np.random.Generator, style: Style, width: float | None = None) -> list[Piece]:
    """Sofa against a wall (back at z = 0); a third of them dark leather."""
    w = float(rng.uniform(1.5, 2.4)) if width is None else width
    d = float(rng.uniform(0.8, 0.95))
    col, mat = _surface(rng, style, style.fabrics[0])
    p = _Parts(C.SOFA, col, mat)
    arm = float(rng.uniform(0.12, 0.2))
    p.box((-w / 2, 0.0, 0.0), (w / 2, 0.42, d))
    p.box((-w / 2, 0.42, 0.0), (w / 2, float(rng.uniform(0.75, 0.9)), 0.2))
    for x in (-w / 2, w / 2 - arm):
        p.box((x, 0.42, 0.0), (x + arm, 0.62, d))
    return [p.piece("sofa")]


def armchair(rng: np.random.Generator, style: Style) -> list[Piece]:
    g = sofa(rng, style, width=float(rng.uniform(0.75, 0.95)))
    g[0].kind = "armchair"
    return g


def bed_set(
    rng: np.random.Generator, style: Style, width: float | None = None, nightstands: bool = True
) -> list[Piece]:
    """Bed with its headboard on the wall, nightstands beside it."""
    w = float(rng.choice([0.9, 1.4, 1.6, 1.8])) if width is None else width
    ln = float(rng.uniform(1.95, 2.1))
    frame = jitter(rng, style.wood)
    p = _Parts(C.BED, frame)
    p.box((-w / 2, 0.0, 0.0), (w / 2, 0.3, ln))
    p.box((-w / 2, 0.0, 0.0), (w / 2, float(rng.uniform(0.9, 1.1)), 0.06))
    linen = jitter(rng, style.fabrics[int(rng.integers(4))], 25)
    p.box((-w / 2 + 0.03, 0.3, 0.06), (w / 2 - 0.03, 0.52, ln - 0.03), color=linen)
    for x0 in np.linspace(-w / 2 + 0.08, w / 2 - 0.08, 3 if w > 1.2 else 2)[:-1]:
        p.box((x0, 0.52, 0.1), (x0 + (0.55 if w > 1.2 else 0.7), 0.62, 0.45), color=(235,) * 3)
    group = [p.piece("bed")]
    for side in (-1, 1):
        if nightstands and rng.random() < 0.75:
            ns = cabinet(rng, style, 0.45, 0.4, float(rng.uniform(0.45, 0.6)))
            dx = side * (w / 2 + 0.03 + 0.225)
            group.append(move_piece(ns[0], 0, dx, 0.0))
    return group


# -- storage ----------------------------------------------------------------------------


def cabinet(rng: np.random.Generator, style: Style, w: float, d: float, h: float) -> list[Piece]:
    """A closed box on the wall with door gaps and handles; often dark."""
    col, mat = _surface(rng, style, style.wood)
    p = _Parts(C.CABINET, col, mat)
    p.box((-w / 2, 0.0, 0.0), (w / 2, h, d))
    n_doors = max(1, int(round(w / 0.5)))
    for x in np.linspace(-w / 2, w / 2, n_doors + 1)[1:-1]:
        p.box((x - 0.004, 0.03, d), (x + 0.004, h - 0.03, d + 0.004), color=(20, 20, 20))
    for x in np.linspace(-w / 2, w / 2, n_doors + 1)[:-1] + w / n_doors / 2:
        p.box((x - 0.05, h * 0.55, d), (x + 0.05, h * 0.55 + 0.02, d + 0.02), color=style.metal)
    return [p.piece("cabinet")]


def wardrobe(rng: np.random.Generator, style: Style) -> list[Piece]:
    g = cabinet(rng, style, float(rng.uniform(0.8, 1.6)), 0.58, float(rng.uniform(1.9, 2.2)))
    g[0].kind = "wardrobe"
    return g


def sideboard(rng: np.random.Generator, style: Style, tv: bool = False) -> list[Piece]:
    """Low cabinet; with a TV (a black, infrared-absorbing panel) on it in living rooms."""
    w = float(rng.uniform(0.9, 1.8))
    h = float(rng.uniform(0.45, 0.85))
    g = cabinet(rng, style, w, float(rng.uniform(0.4, 0.5)), h)
    if tv:
        p = _Parts(C.CABINET, (15, 15, 18), Material.DARK)
        tw = min(w - 0.1, float(rng.uniform(0.9, 1.4)))
        p.box((-0.15, h, 0.12), (0.15, h + 0.05, 0.3))
        p.box((-tw / 2, h + 0.05, 0.18), (tw / 2, h + 0.05 + tw * 0.58, 0.23), skip=())
        g.append(p.piece("tv"))
    return g


def bookshelf(rng: np.random.Generator, style: Style) -> list[Piece]:
    """Tall open shelf on the wall with a few books on its boards."""
    w = float(rng.uniform(0.6, 1.2))
    d = float(rng.uniform(0.28, 0.38))
    h = float(rng.uniform(1.5, 2.2))
    col, mat = _surface(rng, style, style.wood2)
    p = _Parts(C.SHELF, col, mat)
    t = 0.02
    p.box((-w / 2, 0, 0), (w / 2, h, t))  # back
    for x in (-w / 2, w / 2 - t):
        p.box((x, 0, 0), (x + t, h, d))
    n = int(rng.integers(4, 7))
    for y in np.linspace(0.06, h - t, n):
        p.box((-w / 2 + t, y, 0), (w / 2 - t, y + t, d), skip=())
    for y in np.linspace(0.06, h - t, n)[:-1]:
        if rng.random() < 0.7:
            x = -w / 2 + t + float(rng.uniform(0, 0.3 * w))
            bw = float(rng.uniform(0.15, 0.45 * w))
            bh = float(rng.uniform(0.15, 0.26))
            book = jitter(rng, style.fabrics[int(rng.integers(4))], 40)
            p.box((x, y + t, 0.03), (x + bw, y + t + bh, d - 0.03), color=book)
    return [p.piece("bookshelf")]


def wall_shelf(rng: np.random.Generator, style: Style) -> list[Piece]:
    """Wall-mounted board(s) at 0.5-1.2 m with nothing below: the overhang case, which a
    depth map built from a low slice of the point cloud does not see."""
    w = float(rng.uniform(0.6, 1.4))
    d = float(rng.uniform(0.22, 0.35))
    y = float(rng.uniform(0.5, 1.2))
    col, mat = _surface(rng, style, style.wood2)
    p = _Parts(C.SHELF, col, mat)
    p.box((-w / 2, y, 0.0), (w / 2, y + 0.025, d), skip=())
    if rng.random() < 0.5:
        p.box((-w / 2, y + 0.35, 0.0), (w / 2, y + 0.375, d), skip=())
    if rng.random() < 0.7:
        x = float(rng.uniform(-w / 2, w / 2 - 0.2))
        item = jitter(rng, style.fabrics[int(rng.integers(4))], 40)
        p.box(
            (x, y + 0.025, 0.04),
            (x + 0.2, y + 0.025 + float(rng.uniform(0.08, 0.25)), d - 0.04),
            color=item,
        )
    return [p.piece("wall_shelf")]


def desk_set(rng: np.random.Generator, style: Style) -> list[Piece]:
    """Desk against the wall with a chair in front of it, facing the wall."""
    w = float(rng.uniform(1.0, 1.6))
    d = float(rng.uniform(0.6, 0.75))
    desk = move_piece(table(rng, style, w, d, h=float(rng.uniform(0.72, 0.76))), 0, 0.0, d / 2)
    desk.kind = "desk"
    ch = move_piece(chair(rng, style), 0, float(rng.uniform(-0.2, 0.2)), d + 0.08)
    ch = turn_piece(ch, float(rng.uniform(-0.3, 0.3)))
    return [desk, ch]


# -- kitchen ----------------------------------------------------------------------------


def kitchen_counter(rng: np.random.Generator, style: Style, w: float) -> list[Piece]:
    """Base cabinets with a worktop along the wall, wall cabinets above them."""
    col, mat = _surface(rng, style, style.wood)
    p = _Parts(C.CABINET, col, mat)
    p.box((-w / 2, 0.0, 0.0), (w / 2, 0.86, 0.58))
    top = jitter(rng, (200, 200, 195), 30)
    p.box((-w / 2, 0.86, 0.0), (w / 2, 0.9, 0.62), color=top, skip=())
    if rng.random() < 0.8:
        y0 = float(rng.uniform(1.4, 1.5))
        p.box((-w / 2, y0, 0.0), (w / 2, min(y0 + 0.7, 2.2), 0.35), skip=())
    return [p.piece("counter")]


def fridge(rng: np.random.Generator, style: Style) -> list[Piece]:
    col, mat = _surface(rng, style, (225, 225, 228))
    p = _Parts(C.CABINET, col, mat)
    p.box((-0.3, 0.0, 0.0), (0.3, float(rng.uniform(1.75, 2.0)), 0.65))
    return [p.piece("fridge")]


def island_set(rng: np.random.Generator, style: Style) -> list[Piece]:
    """Kitchen island: a base cabinet whose worktop overhangs one side by 0.3 m, with
    high stools tucked under the overhang."""
    w = float(rng.uniform(1.2, 2.0))
    bd = float(rng.uniform(0.5, 0.6))
    ty = float(rng.uniform(0.98, 1.05))
    col, mat = _surface(rng, style, style.wood)
    p = _Parts(C.CABINET, col, mat)
    p.box((-w / 2, 0.0, -bd / 2), (w / 2, ty - 0.04, bd / 2))
    p.box(
        (-w / 2 - 0.02, ty - 0.04, -bd / 2 - 0.02),
        (w / 2 + 0.02, ty, bd / 2 + 0.3),
        cls=C.TABLE,
        color=jitter(rng, (210, 205, 195), 30),
        skip=(),
    )
    group = [p.piece("island")]
    n = max(1, min(3, int(w // 0.55)))
    for x in np.linspace(-w / 2, w / 2, n + 2)[1:-1]:
        group.append(move_piece(high_stool(rng, style), 0, float(x), bd / 2 + 0.28))
    return group


def bar_set(rng: np.random.Generator, style: Style, width: float | None = None) -> list[Piece]:
    """Wall-mounted bar board (nothing below it) with high stools in front of it."""
    w = float(rng.uniform(1.0, 1.8)) if width is None else width
    d = float(rng.uniform(0.32, 0.42))
    ty = float(rng.uniform(0.98, 1.08))
    p = _Parts(C.TABLE, jitter(rng, style.wood))
    p.box((-w / 2, ty - 0.04, 0.0), (w / 2, ty, d), skip=())
    group = [p.piece("bar")]
    n = max(1, min(3, int(w // 0.55)))
    for x in np.linspace(-w / 2, w / 2, n + 2)[1:-1]:
        group.append(move_piece(high_stool(rng, style), 0, float(x), d + 0.12))
    return group


# -- bathroom ---------------------------------------------------------------------------


def glass_panel(rng: np.random.Generator, length: float, height: float, z0: float = 0.0) -> Piece:
    """A thin glass panel standing on the floor, running along +z from z0 at x = 0:
    the depth sensor sees through it, the agent does not pass it."""
    p = _Parts(C.GLASS_PARTITION, jitter(rng, (190, 225, 235), 10), Material.GLASS)
    p.box((-0.008, 0.0, z0), (0.008, height, z0 + length), skip=())
    frame = _Parts(C.GLASS_PARTITION, (160, 160, 165))
    frame.box((-0.015, 0.0, z0), (0.015, 0.04, z0 + length))
    return Piece("glass_partition", p.ops + frame.ops)


def shower(rng: np.random.Generator, style: Style) -> list[Piece]:
    """Walk-in shower in a corner: a low tray and one glass screen, open at the front."""
    s = float(rng.uniform(0.8, 1.0))
    p = _Parts(C.CABINET, (235, 235, 235))
    p.box((-s / 2, 0.0, 0.0), (s / 2, 0.03, s))
    screen = move_piece(glass_panel(rng, s, float(rng.uniform(1.9, 2.0))), 0, s / 2, 0.0)
    return [p.piece("shower_tray"), screen]


def bathtub(rng: np.random.Generator, style: Style) -> list[Piece]:
    """Tub along the wall with a short glass screen standing at its end."""
    ln, d = float(rng.uniform(1.5, 1.7)), float(rng.uniform(0.7, 0.8))
    p = _Parts(C.CABINET, (240, 240, 240))
    p.box((-ln / 2, 0.0, 0.0), (ln / 2, 0.55, d))
    screen = move_piece(glass_panel(rng, d - 0.05, 1.9), 0, ln / 2 + 0.02, 0.0)
    return [p.piece("bathtub"), screen]


def vanity(rng: np.random.Generator, style: Style) -> list[Piece]:
    g = cabinet(rng, style, float(rng.uniform(0.6, 1.0)), 0.45, 0.85)
    g[0].kind = "vanity"
    return g


def toilet(rng: np.random.Generator, style: Style) -> list[Piece]:
    p = _Parts(C.CABINET, (245, 245, 245))
    p.box((-0.2, 0.0, 0.0), (0.2, 0.8, 0.18))
    p.box((-0.18, 0.0, 0.18), (0.18, 0.42, 0.68))
    return [p.piece("toilet")]


def glass_divider(rng: np.random.Generator, style: Style) -> list[Piece]:
    """Office divider: a glass panel standing out from the wall, perpendicular to it."""
    ln = float(rng.uniform(1.0, 1.6))
    return [glass_panel(rng, ln, float(rng.uniform(1.5, 1.9)), z0=0.02)]


# -- small things -----------------------------------------------------------------------


def plant(rng: np.random.Generator, style: Style) -> list[Piece]:
    """Pot with a stem and a few blocks of foliage, 0.4-1.6 m tall; placed by a wall."""
    r = float(rng.uniform(0.12, 0.22))
    ph = float(rng.uniform(0.25, 0.45))
    p = _Parts(C.PLANT, jitter(rng, (170, 90, 60), 30))
    p.cyl(0, 0, 0, ph, r, seg=8)
    green = _Parts(C.PLANT, jitter(rng, (60, 130, 60), 30))
    top = ph + float(rng.uniform(0.15, 1.1))
    green.cyl(0, 0, ph, top, 0.015, seg=6)
    for _ in range(int(rng.integers(2, 5))):
        s = float(rng.uniform(0.12, r + 0.12))
        y = float(rng.uniform(ph + 0.05, top))
        dx, dz = rng.uniform(-0.08, 0.08, size=2)
        green.box(
            (dx - s, y, dz - s),
            (dx + s, y + s * 1.2, dz + s),
            yaw=float(rng.uniform(0, 1.5)),
            skip=(),
        )
    piece = Piece("plant", p.ops + green.ops)
    return [move_piece(piece, 0, 0.0, 0.03 - piece.rect[1])]  # stands 3 cm off the wall


def clutter_item(rng: np.random.Generator, style: Style) -> list[Piece]:
    """Something left on the floor, 5-30 cm: shoes, a bag, a toy, a ball, a box."""
    kind = int(rng.integers(5))
    col = jitter(rng, style.fabrics[int(rng.integers(4))], 60)
    p = _Parts(C.CLUTTER, col)
    if kind == 0:  # a pair of shoes (or boots)
        sh = float(rng.uniform(0.1, 0.16))
        for x in (-0.06, 0.06):
            p.box((x - 0.045, 0.0, -0.14), (x + 0.045, sh, 0.14))
    elif kind == 1:  # bag
        p.box((-0.17, 0.0, -0.08), (0.17, float(rng.uniform(0.2, 0.3)), 0.08))
    elif kind == 2:  # toy cube(s)
        for _ in range(int(rng.integers(1, 4))):
            s = float(rng.uniform(0.05, 0.12))
            dx, dz = rng.uniform(-0.1, 0.1, size=2)
            p.box(
                (dx - s / 2, 0, dz - s / 2), (dx + s / 2, s, dz + s / 2), color=jitter(rng, col, 60)
            )
    elif kind == 3:  # ball
        r = float(rng.uniform(0.06, 0.12))
        p.cyl(0, 0, 0, 2 * r, r, seg=8)
    else:  # cardboard box
        sx, sz = rng.uniform(0.15, 0.3, size=2)
        p.box(
            (-sx / 2, 0, -sz / 2),
            (sx / 2, float(rng.uniform(0.1, 0.3)), sz / 2),
            color=jitter(rng, (170, 130, 90), 20),
            yaw=float(rng.uniform(0, 1.5)),
        )
    return [p.piece("clutter")]


def carpet_piece(
    rng: np.random.Generator, style: Style, w: float, d: float, texture: int = -1
) -> Piece:
    """A 1 cm carpet centred on the origin: walkable, but a different floor to the eye."""
    col = (255, 255, 255) if texture >= 0 else jitter(rng, style.fabrics[1], 30)
    op = BoxOp(
        (-w / 2, 0.0, -d / 2),
        (w / 2, 0.01, d / 2),
        C.CARPET,
        Material.MATTE,
        col,
        texture,
        1.0,
        0.0,
        ("-y",),
    )
    return Piece("carpet", [op])
