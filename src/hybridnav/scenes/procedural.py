"""Seeded procedural apartments: the embedded stand-in for the paper's Gibson scenes.

A scene is a rectangular footprint (5-25 m a side) cut by binary space partitioning into
2-8 rooms, sometimes with a corridor strip, joined by doorways (a spanning tree of the
room adjacency graph plus a few extra doors), with windows in the outer walls, per-room
floor textures and wall paint, and furniture of the kinds that make classical depth
mapping fail: thin legs, overhangs, high stools, glass, dark surfaces, floor clutter.

Everything is drawn from one `numpy` generator seeded by `scene_seed(split, index, seed)`,
so a scene is a pure function of its (split, index, seed): bit-identical arrays on every
run, and disjoint seed streams for the train / custom / val splits. A final check on the
navigability grid (`hybridnav.scenes.navmesh`) guarantees one connected navigable region.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields, replace

import numpy as np

from hybridnav.scenes import furniture as F
from hybridnav.scenes import hazards as H
from hybridnav.scenes import textures as T
from hybridnav.scenes.furnish import MUST_HAVE, RoomPlanner, furnish
from hybridnav.scenes.furniture import Piece
from hybridnav.scenes.layout import JAMB, LINTEL, Layout, Room, make_layout, reserved_zones
from hybridnav.scenes.primitives import MeshBuilder
from hybridnav.scenes.scene import Material, Scene, SceneMeta, SemanticClass

C = SemanticClass
_EPS = 1e-6
_ESSENTIAL = {k for kinds in MUST_HAVE.values() for k in kinds}

SPLITS: dict[str, int] = {"train": 72, "custom": 14, "val": 14}
# Fixed per-split words in the seed sequence's spawn key: the three splits draw from
# disjoint streams whatever the indices, and adding a split never shifts the others.
_SPLIT_KEYS: dict[str, int] = {"train": 0x747261696E, "custom": 0x637573746F6D, "val": 0x76616C}


@dataclass(frozen=True)
class GeneratorConfig:
    """Knobs of the apartment generator (lengths in metres); `__post_init__` rejects values
    that cannot give a valid flat.

    The defaults are world 2, the world with the failure modes real robots meet (see
    `hybridnav.scenes.hazards`, whose knobs are the fields from `archetype` on): this
    class is the one place their default mix is set. `world_config(1)` is the first
    world, kept so that its scenes and committed results stay reproducible by name.
    """

    world: int = 2
    min_rooms: int = 2
    max_rooms: int = 8
    min_footprint: float = 5.0
    max_footprint: float = 25.0
    min_room_area: float = 12.0  # m², mean room area is drawn in [min, max]
    max_room_area: float = 80.0
    min_wall_height: float = 2.4
    max_wall_height: float = 3.0
    wall_thickness: float = 0.1
    # Clear opening between the jambs. Real interior doors: 0.70-0.90 m (a 0.36 m robot
    # has 17-27 cm to spare each side).
    min_door_width: float = 0.7
    max_door_width: float = 0.9
    corridor_prob: float = 0.5  # chance of a corridor strip when there are >= 4 rooms
    min_corridor_width: float = 0.9
    max_corridor_width: float = 1.3
    lane_width: float = 0.75  # walking lane kept free from each door to a room's hub
    door_zone_depth: float = 0.8  # free floor kept in front of each door
    free_margin: float = 0.35  # room kept round free-standing furniture
    extra_door_prob: float = 0.3  # chance of a door on an adjacency outside the spanning tree
    window_prob: float = 0.6  # chance of a window on each outer wall of a room
    textured_floor_prob: float = 0.85
    furniture_density: float = 1.4  # scales the chance of every optional piece
    max_clutter_per_room: int = 6
    nav_check: bool = True  # verify one connected navigable region (navmesh grid)
    nav_cell: float = 0.05
    min_nav_fraction: float = 0.9  # largest island / all navigable area
    max_stray_area: float = 1.0  # m² of navigable floor allowed off the largest island
    agent_radius: float = 0.18
    agent_height: float = 0.88
    # The highest step the robot's base drives over. A LoCoBot's Kobuki base climbs about
    # 12 mm, so a 3 cm door threshold or a cable bundle stops it, while a depth map's
    # height band starts at 10 cm to keep noisy floor returns out (see hazards.py).
    agent_max_step: float = 0.02
    max_attempts: int = 6  # layouts tried (deterministic sub-seeds) before giving up
    # -- failure modes (hybridnav.scenes.hazards); expected counts are per room --
    archetype: str = "mix"  # apartment | house | office | studio | mix (drawn per scene)
    mirrors_per_room: float = 0.35
    glossy_floor_prob: float = 0.6  # a room with a mirror (or a kitchen, at half) is polished
    glass_door_prob: float = 0.3  # per door: a glass leaf left open beside it
    glass_table_prob: float = 0.35  # per table or desk: its top is glass
    glass_partitions_per_room: float = 0.25
    dark_furniture_prob: float = 0.5  # per sofa, armchair or coffee table: black, IR-absorbing
    low_obstacles_per_room: float = 1.6
    threshold_prob: float = 0.6  # per door that closes a loop: a sill the robot cannot climb
    overhangs_per_room: float = 0.5
    thin_per_room: float = 0.5  # railings, coat racks, floor lamps, stools
    fragments_per_room: float = 0.5  # a scan's floating fragments (seen, not solid)
    wall_bumps_per_room: float = 0.4  # a scan's noisy wall surface (seen, not solid)
    wall_holes_per_room: float = 0.25  # holes in a scan's walls (solid, not seen)
    floor_holes_per_room: float = 0.15  # holes in a scan's floor (solid, not seen)
    lost_legs_prob: float = 0.2  # per legged piece: its legs missing from the scan

    @property
    def hazards(self) -> bool:
        """Whether this world places failure-mode objects at all (world 1 does not)."""
        return self.world >= 2

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"GeneratorConfig.{name}={getattr(self, name)!r}: {why}")

        if self.world not in WORLDS_KNOWN:
            raise bad("world", f"worlds are {', '.join(map(str, WORLDS_KNOWN))}")
        if self.archetype not in ARCHETYPES + ("mix",):
            raise bad("archetype", f"choose one of {', '.join(ARCHETYPES)} or mix")
        if not 0.0 <= self.agent_max_step < self.agent_height:
            raise bad("agent_max_step", "need 0 <= agent_max_step < agent_height")
        if not 0.6 <= self.min_corridor_width <= self.max_corridor_width <= 3.0:
            raise bad("min_corridor_width", "need 0.6 <= min <= max_corridor_width <= 3 m")
        for name in ("lane_width", "door_zone_depth", "free_margin"):
            if not 0.0 < getattr(self, name) <= 2.0:
                raise bad(name, "need a length in (0, 2] m")
        for name in ("glossy_floor_prob", "glass_door_prob", "glass_table_prob",
                     "dark_furniture_prob", "threshold_prob", "lost_legs_prob"):  # fmt: skip
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise bad(name, "must be a probability in [0, 1]")
        for name in _PER_ROOM:
            if not 0.0 <= getattr(self, name) <= 10.0:
                raise bad(name, "an expected count per room in [0, 10]")

        if not 1 <= self.min_rooms <= self.max_rooms:
            raise bad("min_rooms", f"need 1 <= min_rooms <= max_rooms (= {self.max_rooms})")
        if self.max_rooms > 16:
            raise bad("max_rooms", "at most 16 rooms")
        if not self.min_footprint >= 5.0:
            raise bad("min_footprint", "footprints start at 5 m a side")
        if not self.min_footprint <= self.max_footprint <= 50.0:
            raise bad("max_footprint", "need min_footprint <= max_footprint <= 50 m")
        if not 6.0 <= self.min_room_area <= self.max_room_area:
            raise bad("min_room_area", "need 6 m² <= min_room_area <= max_room_area")
        if not 2.2 <= self.min_wall_height <= self.max_wall_height <= 4.0:
            raise bad("min_wall_height", "need 2.2 <= min_wall_height <= max_wall_height <= 4")
        if not 0.05 <= self.wall_thickness <= 0.3:
            raise bad("wall_thickness", "need 0.05 <= wall_thickness <= 0.3")
        if not 0.6 <= self.min_door_width <= self.max_door_width <= 1.6:
            raise bad("min_door_width", "need 0.6 <= min_door_width <= max_door_width <= 1.6")
        for name in (
            "corridor_prob",
            "extra_door_prob",
            "window_prob",
            "textured_floor_prob",
            "min_nav_fraction",
        ):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise bad(name, "must be a probability in [0, 1]")
        if not 0.0 <= self.furniture_density <= 3.0:
            raise bad("furniture_density", "need 0 <= furniture_density <= 3")
        if not self.max_stray_area >= 0:
            raise bad("max_stray_area", "must be >= 0 m²")
        if self.max_clutter_per_room < 0:
            raise bad("max_clutter_per_room", "must be >= 0")
        if not 0.01 <= self.nav_cell <= 0.2:
            raise bad("nav_cell", "need 0.01 <= nav_cell <= 0.2 m")
        if not (0 < self.agent_radius < 0.4 and 0 < self.agent_height < self.min_wall_height):
            raise bad("agent_radius", "need 0 < radius < 0.4 m and 0 < height < wall height")
        if self.max_attempts < 1:
            raise bad("max_attempts", "must be >= 1")


_PER_ROOM = ("mirrors_per_room", "glass_partitions_per_room", "low_obstacles_per_room",
             "overhangs_per_room", "thin_per_room", "fragments_per_room", "wall_bumps_per_room",
             "wall_holes_per_room", "floor_holes_per_room")  # fmt: skip
# The knobs the first world had: its scenes' metadata lists these (and only these), so
# that a world-1 scene's sidecar is what it always was.
_WORLD1_FIELDS = frozenset((
    "min_rooms", "max_rooms", "min_footprint", "max_footprint", "min_room_area",
    "max_room_area", "min_wall_height", "max_wall_height", "wall_thickness", "min_door_width",
    "max_door_width", "corridor_prob", "extra_door_prob", "window_prob", "textured_floor_prob",
    "furniture_density", "max_clutter_per_room", "nav_check", "nav_cell", "min_nav_fraction",
    "max_stray_area", "agent_radius", "agent_height", "max_attempts",
))  # fmt: skip
WORLDS_KNOWN = (1, 2)
DEFAULT_WORLD = 2
ARCHETYPES = ("apartment", "house", "office", "studio")


def world_config(world: int = DEFAULT_WORLD) -> GeneratorConfig:
    """The generator settings of world `world`: 1, the furnished apartments of the first
    releases (no failure-mode objects, wide doors, a 10 cm step), or 2 (the defaults)."""
    if world == 1:
        return GeneratorConfig(
            world=1, min_door_width=0.8, max_door_width=1.2, min_corridor_width=1.3,
            max_corridor_width=1.7, lane_width=0.9, door_zone_depth=1.0, free_margin=0.45,
            agent_max_step=0.10, archetype="apartment", furniture_density=1.0,
            max_clutter_per_room=4,
        )  # fmt: skip
    if world not in WORLDS_KNOWN:
        raise ValueError(f"unknown world {world!r}; worlds are {', '.join(map(str, WORLDS_KNOWN))}")
    return GeneratorConfig(world=world)


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; splits are {', '.join(SPLITS)}")


def _check_index(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")


def scene_seed(split: str, index: int, seed: int = 0) -> int:
    """The 64-bit seed of scene `index` of `split` under the run seed `seed`.

    A `numpy.random.SeedSequence` with a split-specific spawn key: the streams of
    different splits (and indices) are independent, so no scene is shared by splits."""
    _check_split(split)
    _check_index("index", index)
    _check_index("seed", seed)
    ss = np.random.SeedSequence(entropy=int(seed), spawn_key=(_SPLIT_KEYS[split], int(index)))
    return int(ss.generate_state(1, dtype=np.uint64)[0])


# -- surfaces ------------------------------------------------------------------------------------


@dataclass
class _Surfaces:
    textures: list[np.ndarray]
    floor_tex: list[int]  # per room, -1 for a plain floor
    floor_scale: list[float]
    floor_color: list[tuple[int, int, int]]
    wall_color: list[tuple[int, int, int]]
    wall_tex: list[int]  # per room
    wall_scale: float


_FLOOR_WOOD = [(170, 120, 75), (200, 160, 110), (130, 85, 55), (220, 195, 150), (110, 80, 60)]
_FLOOR_TILE = [(225, 225, 220), (190, 195, 200), (150, 150, 145), (210, 190, 160), (90, 100, 110)]
_FLOOR_CARPET = [(150, 140, 125), (100, 110, 130), (160, 120, 110), (120, 130, 110)]
_PAINT = [
    (245, 242, 235),
    (230, 225, 210),
    (215, 225, 230),
    (235, 220, 215),
    (210, 220, 200),
    (250, 250, 250),
    (200, 200, 210),
    (240, 230, 200),
    (190, 210, 225),
    (225, 200, 170),
    (185, 205, 180),
    (240, 215, 150),
    (170, 170, 175),
]


def _surfaces(
    rng: np.random.Generator, cfg: GeneratorConfig, rooms: list[Room], style: F.Style
) -> _Surfaces:
    texs: list[np.ndarray] = []
    ftex, fscale, fcol = [], [], []
    for r in rooms:
        if rng.random() >= cfg.textured_floor_prob:
            ftex.append(-1)
            fscale.append(1.0)
            pal = _FLOOR_TILE if r.type in ("kitchen", "bathroom") else _FLOOR_WOOD
            fcol.append(F.jitter(rng, pal[int(rng.integers(len(pal)))], 15))
            continue
        if r.type in ("kitchen", "bathroom") or (r.type == "corridor" and rng.random() < 0.4):
            tile = float(rng.uniform(0.3, 0.6))
            texs.append(T.tiles(rng, _FLOOR_TILE[int(rng.integers(len(_FLOOR_TILE)))]))
            fscale.append(2 * tile)
        elif r.type in ("bedroom", "office") and rng.random() < 0.35:
            texs.append(T.carpet(rng, _FLOOR_CARPET[int(rng.integers(len(_FLOOR_CARPET)))]))
            fscale.append(float(rng.uniform(0.5, 1.0)))
        else:
            texs.append(T.wood_planks(rng, _FLOOR_WOOD[int(rng.integers(len(_FLOOR_WOOD)))]))
            fscale.append(6 * float(rng.uniform(0.12, 0.2)))
        ftex.append(len(texs) - 1)
        fcol.append((255, 255, 255))
    walls = [len(texs), len(texs) + 1]
    texs += [T.plaster(rng), T.dots(rng)]
    wall_tex = [walls[int(rng.random() < 0.25)] for _ in rooms]
    for _ in range(2):
        style.carpet_tex.append(len(texs))
        texs.append(T.carpet(rng, style.fabrics[int(rng.integers(4))]))
    wcol = [F.jitter(rng, _PAINT[int(rng.integers(len(_PAINT)))], 10) for _ in rooms]
    return _Surfaces(texs, ftex, fscale, fcol, wcol, wall_tex, float(rng.uniform(1.0, 1.6)))


def _room_at(rooms: list[Room], axis: str, coord: float, side: int, s: float) -> int:
    """Index of the room touching wall line (axis, coord) from `side` at position s."""
    for i, r in enumerate(rooms):
        x0, z0, x1, z1 = r.rect
        if axis == "x":
            edge = x1 if side < 0 else x0
            if abs(edge - coord) < _EPS and z0 - _EPS <= s <= z1 + _EPS:
                return i
        else:
            edge = z1 if side < 0 else z0
            if abs(edge - coord) < _EPS and x0 - _EPS <= s <= x1 + _EPS:
                return i
    return -1


def _add_walls(b: MeshBuilder, lay: Layout, surf: _Surfaces, t: float) -> None:
    """Walls as slabs split at room corners and openings; each side of an interior wall is
    painted in the colour of the room it faces. Doors get jambs and a lintel."""
    H = lay.height
    for li, ln in enumerate(lay.lines):
        ops = [o for o in lay.openings if o.line == li]
        if ln.exterior:
            ext = t
            slabs = [
                (ln.coord, ln.coord + t, -ln.exterior)
                if ln.exterior > 0
                else (ln.coord - t, ln.coord, -ln.exterior)
            ]
        else:
            ext = 0.0
            slabs = [(ln.coord - t / 2, ln.coord, -1), (ln.coord, ln.coord + t / 2, 1)]
        for c0, c1, side in slabs:
            cuts = {ln.s0 - ext, ln.s1 + ext}
            for r in lay.rooms:
                cuts.update(r.rect[1::2] if ln.axis == "x" else r.rect[0::2])
            for o in ops:
                cuts.update((o.s0, o.s1))
            cuts_s = sorted(c for c in cuts if ln.s0 - ext - _EPS <= c <= ln.s1 + ext + _EPS)
            for a, bb in zip(cuts_s[:-1], cuts_s[1:], strict=True):
                if bb - a < 1e-4:
                    continue
                m = 0.5 * (a + bb)
                ri = _room_at(lay.rooms, ln.axis, ln.coord, side, m)
                col = surf.wall_color[ri] if ri >= 0 else (200, 200, 200)
                tex = surf.wall_tex[ri] if ri >= 0 else surf.wall_tex[0]
                hole = next((o for o in ops if o.s0 - _EPS <= m <= o.s1 + _EPS), None)
                spans = [(0.0, H)] if hole is None else [(0.0, hole.y0), (hole.y1, H)]
                for y0, y1 in spans:
                    if y1 - y0 < 1e-4:
                        continue
                    lo, hi = (
                        ((c0, y0, a), (c1, y1, bb))
                        if ln.axis == "x"
                        else ((a, y0, c0), (bb, y1, c1))
                    )
                    b.add_box(lo, hi, C.WALL, Material.MATTE, col, tex, surf.wall_scale)
    frame = (235, 230, 220) if len(lay.doors) % 2 else (140, 95, 60)
    for o in lay.openings:
        ln = lay.lines[o.line]
        c0, c1 = ln.coord - t / 2 - 0.01, ln.coord + t / 2 + 0.01

        def box(
            s0: float,
            s1: float,
            y0: float,
            y1: float,
            cls: SemanticClass,
            mat: Material,
            col: tuple[int, int, int],
            _c0: float = c0,
            _c1: float = c1,
            _ax: str = ln.axis,
        ) -> None:
            if _ax == "x":
                b.add_box((_c0, y0, s0), (_c1, y1, s1), cls, mat, col)
            else:
                b.add_box((s0, y0, _c0), (s1, y1, _c1), cls, mat, col)

        if o.kind == "hole":  # a scan's hole: solid, never drawn
            w0, w1 = (
                (ln.coord - t / 2, ln.coord + t / 2)
                if not ln.exterior
                else sorted((ln.coord, ln.coord + ln.exterior * t))
            )
            if ln.axis == "x":
                b.add_box((w0, o.y0, o.s0), (w1, o.y1, o.s1), C.WALL, Material.HIDDEN, (0, 0, 0))
            else:
                b.add_box((o.s0, o.y0, w0), (o.s1, o.y1, w1), C.WALL, Material.HIDDEN, (0, 0, 0))
        elif o.kind == "door":
            box(o.s0, o.s0 + JAMB, 0.0, o.y1, C.DOOR_FRAME, Material.MATTE, frame)
            box(o.s1 - JAMB, o.s1, 0.0, o.y1, C.DOOR_FRAME, Material.MATTE, frame)
            box(o.s0 + JAMB, o.s1 - JAMB, o.y1 - LINTEL, o.y1, C.DOOR_FRAME, Material.MATTE, frame)
        else:
            mid = ln.coord + (ln.exterior * t / 2)
            glass = (175, 215, 235)
            if ln.axis == "x":
                b.add_box(
                    (mid - 0.006, o.y0, o.s0),
                    (mid + 0.006, o.y1, o.s1),
                    C.WINDOW,
                    Material.GLASS,
                    glass,
                )
            else:
                b.add_box(
                    (o.s0, o.y0, mid - 0.006),
                    (o.s1, o.y1, mid + 0.006),
                    C.WINDOW,
                    Material.GLASS,
                    glass,
                )


def _floor_cells(rect: tuple, holes: list) -> list[tuple[tuple, bool]]:
    """A room's floor cut into boxes around its holes: ((x0, z0, x1, z1), is_hole)."""
    x0, z0, x1, z1 = rect
    xs = sorted({x0, x1, *(min(max(h[k], x0), x1) for h in holes for k in (0, 2))})
    zs = sorted({z0, z1, *(min(max(h[k], z0), z1) for h in holes for k in (1, 3))})
    cells = []
    for a, b in zip(xs[:-1], xs[1:], strict=True):
        for c, d in zip(zs[:-1], zs[1:], strict=True):
            if b - a < 1e-6 or d - c < 1e-6:
                continue
            mx, mz = 0.5 * (a + b), 0.5 * (c + d)
            hole = any(h[0] <= mx <= h[2] and h[1] <= mz <= h[3] for h in holes)
            cells.append(((a, c, b, d), hole))
    return cells


def _build(
    lay: Layout,
    surf: _Surfaces,
    pieces: list[Piece],
    cfg: GeneratorConfig,
    meta: SceneMeta,
    hz: H.Hazards | None = None,
) -> Scene:
    b = MeshBuilder()
    for tex in surf.textures:
        b.add_texture(tex)
    for i, r in enumerate(lay.rooms):
        textured = surf.floor_tex[i] >= 0
        mat = Material.TEXTURED_FLOOR if textured else Material.MATTE
        if hz is not None and i in hz.glossy_rooms:
            mat = Material.GLOSSY
        holes = hz.floor_holes.get(i, []) if hz is not None else []
        for (x0, z0, x1, z1), hole in _floor_cells(r.rect, holes) if holes else [(r.rect, False)]:
            b.add_box(
                (x0, -0.05, z0),
                (x1, 0.0, z1),
                C.FLOOR,
                Material.HIDDEN if hole else mat,
                surf.floor_color[i],
                surf.floor_tex[i],
                surf.floor_scale[i],
                skip=("-y",),
            )
    H = lay.height
    b.add_box(
        (0.0, H, 0.0),
        (lay.width, H + 0.05, lay.depth),
        C.CEILING,
        Material.MATTE,
        (245, 245, 245),
        skip=("+y",),
    )
    _add_walls(b, lay, surf, cfg.wall_thickness)
    for p in pieces:
        F.emit(b, p)
    return b.build(meta)


# -- navigability check ----------------------------------------------------------------------


def _navmesh():
    """The navmesh module if it is importable (it is developed alongside), else None."""
    try:
        from hybridnav.scenes import navmesh
    except ImportError:  # pragma: no cover - only while navmesh.py does not exist
        return None
    return navmesh


def _nav_check(
    scene: Scene,
    lay: Layout,
    pieces: list[Piece],
    cfg: GeneratorConfig,
    closed_doors: frozenset[int] = frozenset(),
) -> tuple[bool, dict, set[int]]:
    """(ok, info, culprits): ok when one island holds >= min_nav_fraction of the navigable
    area, at most max_stray_area lies elsewhere, and every doorway lies on it; culprits are
    furniture pieces (indices into pieces) bordering the cut-off cells or a blocked door."""
    nm = _navmesh()
    if nm is None or not cfg.nav_check:
        return True, {"checked": False}, set()
    agent = nm.AgentSpec(
        radius=cfg.agent_radius, height=cfg.agent_height, max_step=cfg.agent_max_step
    )
    grid = nm.build_navgrid(scene, agent, cell=cfg.nav_cell, floor_y=0.0)
    n_total = int(grid.navigable.sum())
    total = n_total * grid.cell**2
    lab = grid.largest_island()
    n_big = int((grid.islands == lab).sum()) if lab else 0
    big = n_big * grid.cell**2
    floor_area = sum((r.inner[2] - r.inner[0]) * (r.inner[3] - r.inner[1]) for r in lay.rooms)
    info = {
        "checked": True,
        "navigable_area": round(total, 3),
        "largest_island_area": round(big, 3),
        "floor_area": round(floor_area, 3),
        "fraction": round(big / total, 4) if total else 0.0,
    }
    bad_doors = [
        d
        for k, d in enumerate(lay.doors)
        if k not in closed_doors and grid.island_of((d["center"][0], d["center"][1])) != lab
    ]
    ok = n_total > 0 and n_big >= cfg.min_nav_fraction * n_total and not bad_doors
    ok = ok and (n_total - n_big) * grid.cell**2 <= cfg.max_stray_area + 1e-9
    ok = ok and big >= 0.3 * floor_area
    if ok:
        if cfg.hazards:
            info["tight_fraction"] = round(_tight_fraction(grid), 4)
        return True, info, set()
    stray = grid.navigable & (grid.islands != lab)
    rows, cols = np.nonzero(stray)
    pts = grid.cell_to_world(rows, cols)[:, [0, 2]] if len(rows) else np.zeros((0, 2))
    pad = cfg.agent_radius + 2 * grid.cell
    culprits: set[int] = set()
    for k, p in enumerate(pieces):
        x0, z0, x1, z1 = p.rect
        near = (pts[:, 0] > x0 - pad) & (pts[:, 0] < x1 + pad)
        near &= (pts[:, 1] > z0 - pad) & (pts[:, 1] < z1 + pad)
        if near.any() or any(
            x0 - 1.0 < dd["center"][0] < x1 + 1.0 and z0 - 1.0 < dd["center"][1] < z1 + 1.0
            for dd in bad_doors
        ):
            culprits.add(k)
    return False, info, culprits


def _tight_fraction(grid, within: float = 0.3) -> float:  # noqa: ANN001
    """Share of the navigable area within `within` metres of its edge, where the robot
    stands close to something: more of it on a real MP3D floor than in world 1."""
    from scipy import ndimage

    nav = grid.navigable
    if not nav.any():
        return 0.0
    free = ndimage.distance_transform_edt(nav) * grid.cell  # to the nearest blocked cell
    return float((free <= within)[nav].mean())


# -- public API ------------------------------------------------------------------------------


def _furnish_all(
    rng: np.random.Generator, lay: Layout, cfg: GeneratorConfig, style: F.Style
) -> tuple[list[Piece], list[Piece]]:
    pieces: list[Piece] = []
    carpets: list[Piece] = []
    want_glass = not {"bathroom", "office"} & {r.type for r in lay.rooms}
    for ri, room in enumerate(lay.rooms):
        for variant in range(3):  # other lane routes if a must-have piece found no place
            zones, wins = reserved_zones(lay, ri, variant, cfg.lane_width, cfg.door_zone_depth)
            planner = RoomPlanner(rng, room.inner, zones, wins, cfg.free_margin)
            furnish(
                room.type, planner, style, cfg.furniture_density, cfg.max_clutter_per_room,
                want_glass,
            )  # fmt: skip
            kinds = {p.kind for p in planner.pieces}
            if all(k in kinds for k in MUST_HAVE[room.type]):
                break
        pieces += planner.pieces
        carpets += planner.carpets
    return pieces, carpets


def generate_scene(
    split: str,
    index: int,
    seed: int = 0,
    config: GeneratorConfig = GeneratorConfig(),
    n_rooms: int | None = None,
) -> Scene:
    """Scene `index` of `split` under run seed `seed`: a furnished apartment.

    `n_rooms` forces the room count (within config.min_rooms..max_rooms; a footprint capped
    by config.max_footprint may hold fewer rooms of >= 2.2 m a side); by default it is
    drawn. meta.extra records the footprint, wall height, rooms (name, type, rectangle),
    doors, windows, furniture counts and the navigability check's figures."""
    s = scene_seed(split, index, seed)
    if n_rooms is not None and not config.min_rooms <= n_rooms <= config.max_rooms:
        raise ValueError(
            f"n_rooms={n_rooms} is outside config.min_rooms..max_rooms "
            f"({config.min_rooms}..{config.max_rooms})"
        )
    name = (
        f"{split}_{seed}_{index:03d}"
        if config.world == 1
        else f"w{config.world}_{split}_{seed}_{index:03d}"
    )
    last_err = "no layout"
    base = config
    if config.hazards:  # the archetype is drawn once per scene, from its own stream
        config = _archetype_config(config, np.random.default_rng([s, _ARCHETYPE_KEY]), n_rooms)
    for attempt in range(config.max_attempts):
        rng = np.random.default_rng([s, attempt])
        k = (
            int(rng.integers(config.min_rooms, config.max_rooms + 1))
            if n_rooms is None
            else n_rooms
        )
        lay = None
        for _ in range(20):
            lay = make_layout(rng, config, k)
            if lay is not None:
                break
        if lay is None:
            last_err = f"no connected layout for {k} rooms"
            continue
        style = F.make_style(rng)
        surf = _surfaces(rng, config, lay.rooms, style)
        pieces, carpets = _furnish_all(rng, lay, config, style)
        hz = None
        if config.hazards:
            rng_h = np.random.default_rng([s, attempt, _HAZARD_KEY])
            pieces, hz = H.place_hazards(rng_h, lay, pieces, config, style)
        closed = frozenset(hz.threshold_doors) if hz is not None else frozenset()
        removed = 0
        for _ in range(6):
            meta = SceneMeta(name=name, seed=s, split=split, source="procedural")
            scene = _build(lay, surf, carpets + pieces, config, meta, hz)
            ok, nav, culprits = _nav_check(scene, lay, pieces, config, closed)
            if ok or not culprits:
                break
            # Drop optional pieces first; a bed or a sofa goes only if nothing else helps.
            optional = {i for i in culprits if pieces[i].kind not in _ESSENTIAL}
            culprits = optional or culprits
            pieces = [p for i, p in enumerate(pieces) if i not in culprits]
            removed += len(culprits)
        if not ok:
            last_err = f"navigable area not connected ({nav})"
            continue
        nav["removed_pieces"] = removed
        scene.meta.extra = _extra(lay, pieces + carpets, nav, attempt, config, scene)
        if hz is not None:
            scene.meta.extra.update(_world_extra(base, config, pieces, hz))
        return scene
    raise RuntimeError(  # pragma: no cover - a generator bug, not a user error
        f"scene {name!r}: no valid apartment in {config.max_attempts} attempts ({last_err})"
    )


_ARCHETYPE_KEY = 0x61726368  # sub-stream words: the archetype and hazard draws never
_HAZARD_KEY = 0x68617A  # shift the layout and furniture draws of the same scene
# Per archetype: the weight in the "mix" and the layout knobs it sets.
_ARCHETYPES: dict[str, tuple[float, dict]] = {
    "apartment": (0.4, {"min_rooms": 3, "max_rooms": 6, "min_room_area": 8.0,
                        "max_room_area": 20.0, "corridor_prob": 0.4}),
    "house": (0.25, {"min_rooms": 5, "max_rooms": 9, "min_room_area": 8.0,
                     "max_room_area": 18.0, "corridor_prob": 1.0}),
    "office": (0.15, {"min_rooms": 2, "max_rooms": 4, "min_room_area": 20.0,
                      "max_room_area": 40.0, "corridor_prob": 0.3}),
    "studio": (0.2, {"min_rooms": 2, "max_rooms": 2, "min_room_area": 12.0,
                     "max_room_area": 24.0, "corridor_prob": 0.0}),
}  # fmt: skip


def _archetype_config(
    cfg: GeneratorConfig, rng: np.random.Generator, n_rooms: int | None
) -> GeneratorConfig:
    """`cfg` with the layout knobs of its archetype (drawn from the mix when "mix"); a
    forced `n_rooms` keeps the caller's room range."""
    name = cfg.archetype
    if name == "mix":
        names = list(_ARCHETYPES)
        w = np.array([_ARCHETYPES[n][0] for n in names])
        name = names[int(rng.choice(len(names), p=w / w.sum()))]
    knobs = dict(_ARCHETYPES[name][1])
    if n_rooms is not None:
        knobs.pop("min_rooms")
        knobs.pop("max_rooms")
    return replace(cfg, archetype=name, **knobs)


def _world_extra(base: GeneratorConfig, cfg: GeneratorConfig, pieces: list[Piece],
                 hz: H.Hazards) -> dict:  # fmt: skip
    """What world 2 adds to a scene's metadata: the world, its archetype, the robot it
    was made for and every failure-mode site (`hybridnav.scenes.failure_modes`)."""
    sites = [site for p in pieces for site in H.piece_sites(p)] + hz.sites
    return {
        "generator": f"hybridnav.procedural/{cfg.world}",
        "world": cfg.world,
        "archetype": cfg.archetype,
        "agent": {
            "radius": cfg.agent_radius,
            "height": cfg.agent_height,
            "max_step": cfg.agent_max_step,
        },  # fmt: skip
        "failure_modes": [site.to_dict() for site in sites],
        "config": {f.name: getattr(base, f.name) for f in fields(base)},
    }


def _extra(
    lay: Layout, pieces: list[Piece], nav: dict, attempt: int, cfg: GeneratorConfig, scene: Scene
) -> dict:
    counts: dict[str, int] = {}
    for p in pieces:
        counts[p.kind] = counts.get(p.kind, 0) + 1

    def rnd(v: object) -> object:
        if isinstance(v, float):
            return round(v, 4)
        if isinstance(v, list | tuple):
            return [rnd(x) for x in v]
        if isinstance(v, dict):
            return {k: rnd(x) for k, x in v.items()}
        return v

    rooms = [{"name": r.name, "type": r.type, "rect": list(r.rect)} for r in lay.rooms]
    return rnd(
        {
            "generator": "hybridnav.procedural/1",
            "attempt": attempt,
            "footprint": [lay.width, lay.depth],
            "wall_height": lay.height,
            "wall_thickness": cfg.wall_thickness,
            "n_rooms": sum(r.type != "corridor" for r in lay.rooms),
            "rooms": rooms,
            "doors": lay.doors,
            "windows": lay.windows,
            "furniture": dict(sorted(counts.items())),
            "nav": nav,
            "n_triangles": scene.n_faces,
            "config": {
                f.name: getattr(cfg, f.name) for f in fields(cfg) if f.name in _WORLD1_FIELDS
            },  # fmt: skip
        }
    )  # type: ignore[return-value]


def generate_split(
    split: str, count: int | None = None, seed: int = 0, config: GeneratorConfig = GeneratorConfig()
) -> Iterator[Scene]:
    """Scenes 0..count-1 of `split` (count defaults to SPLITS[split]), generated lazily;
    the arguments are checked at once, not at the first scene."""
    _check_split(split)
    n = SPLITS[split] if count is None else count
    _check_index("count", n)
    _check_index("seed", seed)
    return (generate_scene(split, i, seed, config) for i in range(n))


__all__ = [
    "ARCHETYPES",
    "DEFAULT_WORLD",
    "SPLITS",
    "WORLDS_KNOWN",
    "GeneratorConfig",
    "generate_scene",
    "generate_split",
    "scene_seed",
    "world_config",
]
