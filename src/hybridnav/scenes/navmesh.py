"""Where an agent can stand, and how far it is to walk: a top-down grid built from the mesh.

The grid is what episodes are sampled on, what the oracle follows and what rewards and SPL
are measured with, so it is computed from the geometry alone (no renderer) and exactly
where that is cheap:

* floor: a cell has a walkable surface if its centre lies under an upward-facing triangle
  (normal y > 0.85) within `max_step` of the level's floor height;
* obstacles: every triangle (any orientation) is clipped to the agent's height band
  (floor + max_step, floor + height) and projected top-down. Clipping first means a
  vertical face becomes a segment, not nothing, so table legs and the thin pole of a high
  stool count as much as walls. A cell is blocked when the exact distance from its centre
  to any projected piece is below the agent radius (a disc dilation without raster error);
* support: the agent's whole footprint must be over floor (no standing over a hole).

Islands are 4-connected components, the same connectivity the Fast Marching Method
propagates through, so "same island" and "finite geodesic" always agree. Geodesic fields
come from scikit-fmm with the zero level set placed on a small circle around the exact goal
position, marching over the goal's island grown by one cell (so paths may use the whole of
the boundary cells' squares, as is_navigable does), which makes them sub-cell accurate;
queries interpolate bilinearly.
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import skfmm
from scipy import ndimage

from hybridnav.scenes.footprints import box_cells, slab_footprints
from hybridnav.scenes.scene import Material, Scene, SemanticClass

UP_NORMAL_Y = 0.85  # faces with normal y above this are floor-like (about 32 deg of slope)
FIELD_CACHE_SIZE = 64  # geodesic fields kept per grid (one per goal; float32, read-only)
MAX_CELLS = 25_000_000  # a grid larger than this almost always means wrong units
_BAND_EPS = 1e-4  # metres: geometry exactly at floor+max_step / floor+height does not block
_GOAL_CIRCLE = 2.0  # cells: radius of the zero level set around the goal in FMM
# metres: closer than this, a goal in plain sight is at its straight-line distance. Why:
# FMM's start-up error near the goal (it overestimates short distances) put agents that
# STOP in straight sight just inside the 0.2 m success radius, successes in Habitat (whose
# navmesh path is the straight line there), just outside it.
# Below the 1 m minimum of sampled episodes, so no episode's start distance changes.
_SIGHT_RADIUS = 0.5
_SIGHT_STEP = 0.125  # cells between the points of a sight line that are checked


@dataclass(frozen=True)
class AgentSpec:
    """A vertical cylinder standing on the floor."""

    radius: float = 0.18
    height: float = 0.88
    max_step: float = 0.10  # geometry lower than floor+max_step is walkable (carpets, thresholds)

    def __post_init__(self) -> None:
        if not (self.radius > 0 and math.isfinite(self.radius)):
            raise ValueError(
                f"AgentSpec.radius must be a positive number of metres, got {self.radius}"
            )
        if not (0 <= self.max_step < self.height and math.isfinite(self.height)):
            raise ValueError(
                f"AgentSpec needs 0 <= max_step < height, got max_step={self.max_step}, "
                f"height={self.height}"
            )


def agent_for(scene: Scene) -> AgentSpec:
    """The agent a scene was built for: ``scene.meta.extra["agent"]`` where the generator
    recorded one (its world fixes how high a step the robot's base climbs), else the
    default `AgentSpec`. Why per scene: the climbable step is what separates a threshold
    the robot drives over from one it is stopped by, and a world is made for one robot."""
    spec = scene.meta.extra.get("agent") if isinstance(scene.meta.extra, dict) else None
    if not isinstance(spec, dict):
        return AgentSpec()
    try:
        return AgentSpec(**{k: float(spec[k]) for k in ("radius", "height", "max_step")
                            if k in spec})  # fmt: skip
    except (TypeError, ValueError) as e:
        raise ValueError(
            f"scene {scene.meta.name!r}: meta.extra['agent'] = {spec!r} is not an agent spec "
            f"({e}); it needs numbers radius, height, max_step"
        ) from None


def _solid_faces(scene: Scene) -> np.ndarray | None:
    """Mask of the faces the agent's body meets, or None when all are (the common case):
    PHANTOM faces (a scan's floating fragments) are seen by the camera, not met by the body."""
    phantom = scene.face_material == int(Material.PHANTOM)
    return ~phantom if phantom.any() else None


# -- geometry helpers -----------------------------------------------------------------------


def _mark_near(
    polys: np.ndarray,
    origin: tuple[float, float],
    cell: float,
    shape: tuple[int, int],
    thresholds: tuple[float, ...],
) -> list[np.ndarray]:
    """For each threshold t, a (nz, nx) bool grid: cell centre within distance t of some
    polygon (inside counts as 0; `d < t`, or `d <= 1e-9` for t == 0). Exact point-to-polygon
    distances over each polygon's bounding box grown by max(thresholds)."""
    nz, nx = shape
    outs = [np.zeros(nz * nx, bool) for _ in thresholds]
    if len(polys) == 0:
        return [o.reshape(shape) for o in outs]
    reach = max(thresholds)
    lo = polys.min(axis=1)
    hi = polys.max(axis=1)
    ox, oz = origin
    c0 = np.clip(np.ceil((lo[:, 0] - reach - ox) / cell - 0.5), 0, nx).astype(np.int64)
    c1 = np.clip(np.floor((hi[:, 0] + reach - ox) / cell - 0.5), -1, nx - 1).astype(np.int64)
    r0 = np.clip(np.ceil((lo[:, 1] - reach - oz) / cell - 0.5), 0, nz).astype(np.int64)
    r1 = np.clip(np.floor((hi[:, 1] + reach - oz) / cell - 0.5), -1, nz - 1).astype(np.int64)
    w = np.maximum(c1 - c0 + 1, 0)
    h = np.maximum(r1 - r0 + 1, 0)
    for pid, row, col in box_cells(r0, c0, h, w):
        px = ox + (col + 0.5) * cell
        pz = oz + (row + 0.5) * cell
        d = _point_polygon_distance(px, pz, polys[pid])
        flat = row * nx + col
        for out, t in zip(outs, thresholds, strict=True):
            out[flat[d < t] if t > 0 else flat[d <= 1e-9]] = True
    return [o.reshape(shape) for o in outs]


def _point_polygon_distance(px: np.ndarray, pz: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance from points (P,) to their convex polygons (P, K, 2); 0 inside."""
    k = poly.shape[1]
    best = np.full(px.shape, np.inf)
    pos = np.ones(px.shape, bool)
    neg = np.ones(px.shape, bool)
    for j in range(k):
        ax, az = poly[:, j, 0], poly[:, j, 1]
        bx, bz = poly[:, (j + 1) % k, 0], poly[:, (j + 1) % k, 1]
        ex, ez = bx - ax, bz - az
        qx, qz = px - ax, pz - az
        ee = ex * ex + ez * ez
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.clip(np.where(ee > 0, (qx * ex + qz * ez) / ee, 0.0), 0.0, 1.0)
        dx, dz = qx - t * ex, qz - t * ez
        np.minimum(best, dx * dx + dz * dz, out=best)
        cr = ex * qz - ez * qx
        pos &= cr >= 0
        neg &= cr <= 0
    best = np.sqrt(best)
    best[pos | neg] = 0.0
    return best


def _disc(radius_cells: float) -> np.ndarray:
    n = int(math.floor(radius_cells))
    yy, xx = np.mgrid[-n : n + 1, -n : n + 1]
    return (xx * xx + yy * yy) <= radius_cells * radius_cells + 1e-9


def _no_floor_error(name: str, detail: str) -> ValueError:
    return ValueError(
        f"scene {name!r} has no floor: {detail}. A floor is an upward-facing surface "
        f"(normal y > {UP_NORMAL_Y}) large enough for the agent to stand on. Check the up axis "
        "(a z-up scan must be loaded with --up z / up='z'), that the mesh is in metres, or "
        "pass floor_y explicitly."
    )


def detect_floor_y(scene: Scene, max_step: float = 0.10, min_area: float = 0.1) -> float:
    """The height of the level: the height band (+-max_step) holding the most upward-facing
    area, using only FLOOR/CARPET faces when the scene labels some, all up-facing faces
    otherwise (unlabelled scans). Any level with at least half the largest one's area counts
    as a tie and the lowest wins, because a closed mesh's ceiling slab has an upward-facing
    top as large as the floor (plus the walls' tops next to it). Returns the area-weighted
    median height of the faces in the winning band (robust to carpets and scan noise)."""
    name = scene.meta.name
    areas = scene.face_areas()
    if not np.any(areas > 1e-12):
        raise ValueError(
            f"scene {name!r} is degenerate: all {scene.n_faces} faces have zero area "
            "(check the vertex array and face indices)"
        )
    normals = scene.face_normals()
    up = (normals[:, 1] > UP_NORMAL_Y) & (areas > 1e-12)
    solid = _solid_faces(scene)
    if solid is not None:
        up &= solid
    labelled = up & np.isin(scene.face_class, [SemanticClass.FLOOR, SemanticClass.CARPET])
    use = labelled if areas[labelled].sum() >= min_area else up
    if areas[use].sum() < min_area:
        raise _no_floor_error(
            name, f"only {areas[up].sum():.3f} m² of upward-facing surface in the whole mesh"
        )
    heights = scene.vertices[scene.faces[use]][:, :, 1].astype(np.float64).mean(axis=1)
    w = areas[use]
    order = np.argsort(heights, kind="stable")
    heights, w = heights[order], w[order]
    cw = np.concatenate([[0.0], np.cumsum(w)])
    lo = np.searchsorted(heights, heights - max_step, side="left")
    hi = np.searchsorted(heights, heights + max_step, side="right")
    band = cw[hi] - cw[lo]
    best = int(np.flatnonzero(band >= 0.5 * band.max())[0])
    if band[best] < min_area:
        raise _no_floor_error(name, f"the largest level has only {band[best]:.3f} m²")
    sel = slice(lo[best], hi[best])
    hs, ws = heights[sel], w[sel]
    cum = np.cumsum(ws)
    return float(hs[np.searchsorted(cum, 0.5 * cum[-1])])


def detect_levels(
    scene: Scene,
    max_step: float = 0.10,
    min_area: float = 0.1,
    min_separation: float = 1.8,
    min_share: float = 0.25,
) -> list[float]:
    """Floor heights of every storey, lowest first: `detect_floor_y`'s level plus each other
    upward-facing level at least `min_separation` from the rest, with at least `min_share`
    of the main level's area, a ceiling over it (downward-facing area 1-4 m above, as much
    as a quarter of its own) and headroom (less than half as much facing down within 1 m).
    The ceiling test tells an upper floor from the top of a closed mesh's roof slab, which
    faces up with nothing over it; the headroom test, from the top of the slab between two
    storeys, which has the next floor's underside just above it."""
    main = detect_floor_y(scene, max_step, min_area)
    areas, normals = scene.face_areas(), scene.face_normals()
    solid = _solid_faces(scene)
    ok = areas > 1e-12 if solid is None else (areas > 1e-12) & solid
    up = ok & (normals[:, 1] > UP_NORMAL_Y)
    labelled = up & np.isin(scene.face_class, [SemanticClass.FLOOR, SemanticClass.CARPET])
    if areas[labelled].sum() >= min_area:
        up = labelled
    down = ok & (normals[:, 1] < -UP_NORMAL_Y)
    centre_y = scene.vertices[scene.faces][:, :, 1].astype(np.float64).mean(axis=1)
    order = np.argsort(centre_y[up], kind="stable")
    hu, wu = centre_y[up][order], areas[up][order]
    hd, wd = centre_y[down], areas[down]
    cw = np.concatenate([[0.0], np.cumsum(wu)])
    band = cw[np.searchsorted(hu, hu + max_step, "right")] - cw[np.searchsorted(hu, hu - max_step)]
    main_area = float(band[np.argmin(np.abs(hu - main))]) if len(hu) else 0.0
    levels = [main]
    live = (band >= max(min_share * main_area, min_area)) & (np.abs(hu - main) >= min_separation)
    for _ in range(64):  # each turn accepts a level or rules out one height band
        if not live.any():
            break
        i = int(np.argmax(np.where(live, band, -1.0)))
        h = float(hu[i])
        near = np.abs(hu - h) <= max_step
        roof = float(wd[(hd > h + 1.0) & (hd < h + 4.0)].sum())
        low = float(wd[(hd > h + max_step) & (hd <= h + 1.0)].sum())  # a slab under a floor
        if roof >= 0.25 * band[i] and low < 0.5 * band[i]:
            cum = np.cumsum(wu[near])
            levels.append(float(hu[near][np.searchsorted(cum, 0.5 * cum[-1])]))
            live &= np.abs(hu - levels[-1]) >= min_separation
        else:
            live &= ~near
    return sorted(levels)


class NavLevels:
    """A scene's storeys, each with its navigable grid built when first asked for: the
    default level (`detect_floor_y`'s) is the one a single-level scene has."""

    def __init__(self, scene: Scene, agent: AgentSpec | None = None, cell: float = 0.05,
                 default: NavGrid | None = None) -> None:  # fmt: skip
        self.scene, self.agent, self.cell = scene, agent, cell
        self._grids: dict[int, NavGrid] = {}
        self._default = default  # reused for its level, found lazily: most scenes have one

    @functools.cached_property
    def heights(self) -> list[float]:
        spec = self.agent if self.agent is not None else agent_for(self.scene)
        return detect_levels(self.scene, spec.max_step, min_area=math.pi * spec.radius**2)

    @property
    def main(self) -> float:
        """The default level's floor height (`detect_floor_y`'s)."""
        if self._default is not None:
            return self._default.floor_y
        spec = self.agent if self.agent is not None else agent_for(self.scene)
        return detect_floor_y(self.scene, spec.max_step, min_area=math.pi * spec.radius**2)

    def __len__(self) -> int:
        return len(self.heights)

    def grid(self, level: int) -> NavGrid:
        """Level `level`'s grid, 0 the lowest."""
        if not 0 <= level < len(self.heights):
            raise ValueError(
                f"scene {self.scene.meta.name!r} has {len(self.heights)} level(s) (floors at "
                f"y = {', '.join(f'{h:.2f}' for h in self.heights)}); level {level} is not one"
            )
        if level not in self._grids:
            h = self.heights[level]
            d = self._default
            self._grids[level] = d if d is not None and d.floor_y == h else build_navgrid(
                self.scene, self.agent, self.cell, floor_y=h
            )
        return self._grids[level]

    def nearest(self, y: float) -> NavGrid:
        """The grid of the level whose floor is nearest to height `y` (a start position)."""
        return self.grid(int(np.argmin([abs(y - h) for h in self.heights])))


# -- the grid ---------------------------------------------------------------------------------


class NavGrid:
    """Navigable cells of one level of a scene for one agent, with islands and geodesics.

    Rows index z, columns index x; cell [r, c] covers x in origin[0] + [c, c+1) * cell and
    z in origin[1] + [r, r+1) * cell. Query points are (x, y, z) or (x, z); y is ignored
    (the grid is one level at `floor_y`).
    """

    def __init__(
        self,
        cell: float,
        origin: tuple[float, float],
        floor_y: float,
        navigable: np.ndarray,
        obstacle: np.ndarray,
        floor: np.ndarray,
        agent: AgentSpec = AgentSpec(),
        scene_name: str = "scene",
    ) -> None:
        shapes = {np.shape(a) for a in (navigable, obstacle, floor)}
        if len(shapes) != 1 or len(next(iter(shapes))) != 2:
            raise ValueError(
                f"navigable, obstacle and floor must share one 2-D shape, got {shapes}"
            )
        if not (cell > 0 and math.isfinite(cell)):
            raise ValueError(f"cell must be a positive number of metres, got {cell}")
        self.cell = float(cell)
        self.origin = (float(origin[0]), float(origin[1]))
        self.floor_y = float(floor_y)
        self.navigable = np.ascontiguousarray(navigable, dtype=bool)
        self.obstacle = np.ascontiguousarray(obstacle, dtype=bool)
        self.floor = np.ascontiguousarray(floor, dtype=bool)
        self.agent = agent
        self.scene_name = scene_name
        # 4-connectivity: FMM's stencil only propagates along rows and columns.
        labels, self.n_islands = ndimage.label(
            self.navigable, structure=ndimage.generate_binary_structure(2, 1)
        )
        self.islands = labels.astype(np.int32)
        self._island_cells = np.bincount(self.islands.ravel(), minlength=self.n_islands + 1)
        self._flat_by_island: dict[int | None, np.ndarray] = {}
        self._fields: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._domains: dict[int, tuple] = {}  # island -> its FMM domain (`_island_domain`)
        self._radii: dict[int, float] = {}  # island -> `island_radius`
        self._last_goal: tuple | None = None  # see _geodesic_scalar
        # A query point may be this far from the nearest navigable cell centre (about one
        # cell off the navigable area) and is then snapped onto it.
        self.snap_tolerance = 1.5 * self.cell

    def __getstate__(self) -> dict:
        # Sent to worker processes: leave the caches (up to 64 fields) behind.
        state = self.__dict__.copy()
        state["_fields"] = OrderedDict()
        state["_flat_by_island"] = {}
        state["_domains"] = {}
        state["_last_goal"] = None
        return state

    # -- coordinates --------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.navigable.shape

    def _xz(self, points: np.ndarray | list | tuple) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        if p.ndim == 0 or p.shape[-1] not in (2, 3):
            raise ValueError(
                f"points must be (..., 3) as x,y,z or (..., 2) as x,z; got shape {p.shape}"
            )
        return p[..., [0, 2]] if p.shape[-1] == 3 else p

    def world_to_cell(self, points: np.ndarray | list | tuple) -> np.ndarray:
        """(..., 3) or (..., 2 as x,z) world points -> (..., 2) int (row, col); not clipped."""
        xz = self._xz(points)
        col = np.floor((xz[..., 0] - self.origin[0]) / self.cell)
        row = np.floor((xz[..., 1] - self.origin[1]) / self.cell)
        return np.stack([row, col], axis=-1).astype(np.int64)

    def cell_to_world(self, rows: np.ndarray | int, cols: np.ndarray | int) -> np.ndarray:
        """Cell centres (..., 3) at floor_y."""
        rows, cols = np.broadcast_arrays(np.asarray(rows, np.float64), np.asarray(cols, np.float64))
        x = self.origin[0] + (cols + 0.5) * self.cell
        z = self.origin[1] + (rows + 0.5) * self.cell
        return np.stack([x, np.full_like(x, self.floor_y), z], axis=-1)

    def _cell(self, point: np.ndarray | list | tuple) -> tuple[int, int] | None:
        p = self._xz(point)
        if p.shape != (2,):
            raise ValueError(f"expected one point, got shape {np.shape(point)}")
        if not np.all(np.isfinite(p)):
            return None
        r, c = self.world_to_cell(p)
        nz, nx = self.shape
        return (int(r), int(c)) if 0 <= r < nz and 0 <= c < nx else None

    # -- navigability and islands -------------------------------------------------------------
    def is_navigable(self, point: np.ndarray | list | tuple) -> bool:
        """True if the point's cell is navigable; False outside the grid."""
        rc = self._cell(point)
        return rc is not None and bool(self.navigable[rc])

    def island_of(self, point: np.ndarray | list | tuple) -> int:
        """Island label of the point's cell; 0 if not navigable or outside the grid."""
        rc = self._cell(point)
        return 0 if rc is None else int(self.islands[rc])

    def largest_island(self) -> int:
        """Label of the island with the most cells (lowest label on ties); 0 if none."""
        if self.n_islands == 0:
            return 0
        return int(np.argmax(self._island_cells[1:]) + 1)

    def island_area(self, label: int) -> float:
        """Area of island `label` in m²."""
        if not 1 <= label <= self.n_islands:
            raise ValueError(f"island {label} does not exist (labels are 1..{self.n_islands})")
        return float(self._island_cells[label]) * self.cell * self.cell

    def island_radius(self, label: int) -> float:
        """Radius of island `label` around its centroid (Habitat's ``island_radius``: the
        largest distance from the island's centroid to its points), in metres; 0 if it has
        no cells. Cached: episode sampling asks at every reset, and it is not cheap."""
        radii = self.__dict__.setdefault("_radii", {})  # absent on grids pickled before it
        got = radii.get(label)
        if got is None:
            rows, cols = np.nonzero(self.islands == label)
            if len(rows) == 0:
                got = 0.0
            else:
                pts = self.cell_to_world(rows, cols)[:, [0, 2]]
                got = float(np.max(np.hypot(*(pts - pts.mean(axis=0)).T)) + 0.5 * self.cell)
            radii[label] = got
        return got

    def _nearest_navigable(
        self, point: np.ndarray, max_dist: float
    ) -> tuple[int, int, float] | None:
        """Nearest navigable cell centre within max_dist of the (x, z) point: (row, col, dist)."""
        r, c = self.world_to_cell(point)
        k = int(math.ceil(max_dist / self.cell)) + 1
        nz, nx = self.shape
        r0, r1 = max(int(r) - k, 0), min(int(r) + k + 1, nz)
        c0, c1 = max(int(c) - k, 0), min(int(c) + k + 1, nx)
        if r0 >= r1 or c0 >= c1:
            return None
        win = self.navigable[r0:r1, c0:c1]
        rr, cc = np.nonzero(win)
        if len(rr) == 0:
            return None
        centres = self.cell_to_world(rr + r0, cc + c0)[:, [0, 2]]
        d = np.hypot(centres[:, 0] - point[0], centres[:, 1] - point[1])
        i = int(np.argmin(d))
        if d[i] > max_dist:
            return None
        return int(rr[i] + r0), int(cc[i] + c0), float(d[i])

    def snap(self, point: np.ndarray | list | tuple, max_dist: float = 0.5) -> np.ndarray:
        """The point itself (at floor_y) if navigable, else the nearest navigable cell centre;
        ValueError if none lies within max_dist metres."""
        xz = self._xz(point)
        if self.is_navigable(xz):
            return np.array([xz[0], self.floor_y, xz[1]])
        hit = self._nearest_navigable(xz, max_dist) if np.all(np.isfinite(xz)) else None
        if hit is None:
            raise ValueError(
                f"point {_fmt(point)} has no navigable cell within {max_dist} m in scene "
                f"{self.scene_name!r}; pass a larger max_dist or pick a point on the floor"
            )
        return self.cell_to_world(hit[0], hit[1])

    def _resolve(
        self, point: np.ndarray | list | tuple, what: str
    ) -> tuple[np.ndarray, tuple[int, int]]:
        """(x, z) used for `point` and its navigable cell; snapped if about a cell off."""
        xz = self._xz(point)
        rc = self._cell(xz)
        if rc is not None and self.navigable[rc]:
            return xz, rc
        hit = self._nearest_navigable(xz, self.snap_tolerance) if np.all(np.isfinite(xz)) else None
        if hit is None:
            raise ValueError(
                f"{what} {_fmt(point)} is not on the navigable area of scene {self.scene_name!r} "
                f"(no navigable cell within {self.snap_tolerance:.3f} m); move it onto the floor, "
                "use NavGrid.snap(point), or draw points with NavGrid.sample_navigable()"
            )
        return self.cell_to_world(hit[0], hit[1])[[0, 2]], (hit[0], hit[1])

    def sample_navigable(self, rng: np.random.Generator, island: int | None = None) -> np.ndarray:
        """Uniform random navigable point (x, floor_y, z), on `island` if given."""
        if island is not None and not 1 <= island <= self.n_islands:
            raise ValueError(f"island {island} does not exist (labels are 1..{self.n_islands})")
        flat = self._flat_by_island.get(island)
        if flat is None:
            mask = self.navigable if island is None else self.islands == island
            flat = np.flatnonzero(mask)
            self._flat_by_island[island] = flat
        if len(flat) == 0:
            raise ValueError(f"scene {self.scene_name!r} has no navigable cell to sample")
        i = flat[rng.integers(len(flat))]
        r, c = divmod(int(i), self.shape[1])
        u = rng.uniform(0.001, 0.999, size=2)
        x = self.origin[0] + (c + u[0]) * self.cell
        z = self.origin[1] + (r + u[1]) * self.cell
        return np.array([x, self.floor_y, z])

    # -- geodesics ----------------------------------------------------------------------------
    def distance_field(self, goal: np.ndarray | list | tuple) -> np.ndarray:
        """(nz, nx) float32 geodesic metres from every cell centre to `goal`, inf on cells that
        are not navigable or on another island. Read-only and cached (LRU of 64), keyed by the
        goal's cell and its position to the millimetre: a field is only reused for the same
        goal, because reusing another point's field in the same cell would cost the sub-cell
        accuracy (up to 3.5 cm)."""
        gxz, (gr, gc) = self._resolve(goal, "goal")
        key = (gr, gc, round(gxz[0] * 1000.0), round(gxz[1] * 1000.0))
        field = self._fields.get(key)
        if field is not None:
            self._fields.move_to_end(key)
            return field
        field = self._compute_field(gxz, self.islands[gr, gc])
        field.setflags(write=False)
        self._fields[key] = field
        if len(self._fields) > FIELD_CACHE_SIZE:
            self._fields.popitem(last=False)
        return field

    def _island_domain(self, label: int) -> tuple:
        """What a field's march on island `label` needs whatever the goal, made once per
        island (a good share of a field's cost): the island's bounding box (plus a
        margin), its cells there, the cell centres' x and z, and the march's domain."""
        got = self._domains.get(label)
        if got is not None:
            return got
        rows, cols = np.nonzero(self.islands == label)
        # FMM only over the goal island's bounding box (plus a margin): far cheaper on
        # multi-room scenes and identical, since nothing else is reachable.
        r0, r1 = max(rows.min() - 1, 0), min(rows.max() + 2, self.shape[0])
        c0, c1 = max(cols.min() - 1, 0), min(cols.max() + 2, self.shape[1])
        sub = self.islands[r0:r1, c0:c1] == label
        centres = self.cell_to_world(*np.mgrid[r0:r1, c0:c1])
        # The navigable area is the union of navigable cells' squares, whose edge lies half
        # a cell beyond the outermost navigable centres. FMM only sees centres, so on the
        # island alone it would run half a cell inside that edge and pay extra at every
        # corner it passes (most through a door). Marching over the island grown by one
        # cell puts its boundary half a cell outside instead, which leaves only small errors
        # around corners. Blocked bands are mostly 2 * agent radius wide, but the
        # floor's edge and the removal of slits leave gaps of a cell or two, which the
        # ring would bridge: ring cells that join island cells not connected within their
        # neighbourhood are left out (`_ring_bridges`). Only the island's cells are returned.
        ring = ndimage.binary_dilation(sub, structure=np.ones((3, 3), bool)) & ~sub
        domain = sub | (ring & ~_ring_bridges(sub, ring))
        got = ((r0, r1, c0, c1), sub, centres[..., 0].copy(), centres[..., 2].copy(), ~domain)
        for a in got[1:]:
            a.setflags(write=False)
        self._domains[label] = got
        return got

    def _compute_field(self, gxz: np.ndarray, label: int) -> np.ndarray:
        out = np.full(self.shape, np.inf, dtype=np.float32)
        (r0, r1, c0, c1), sub, cx, cz, outside = self._island_domain(label)
        euclid = np.hypot(cx - gxz[0], cz - gxz[1])
        # Zero level set: a circle of two cells around the exact goal (smaller circles give
        # FMM a larger start-up error; any obstacle is > 2 * agent radius thick after
        # dilation, so nothing on the far side of one falls inside the circle).
        radius = _GOAL_CIRCLE * self.cell
        phi = np.ma.MaskedArray(euclid - radius, mask=outside)
        try:
            d = skfmm.distance(phi, dx=self.cell, order=2)
            dist = np.ma.filled(d, np.inf) + radius
        except ValueError:
            # Domain too small to hold the zero contour (a cell or two): all of it lies
            # within a cell or two of the goal, where the straight line is the geodesic.
            dist = np.where(sub, euclid, np.inf)
        dist = np.where(sub, np.maximum(dist, euclid), np.inf)  # never shorter than straight
        out[r0:r1, c0:c1] = dist
        return out

    def geodesic_distance(
        self, a: np.ndarray | list | tuple, b: np.ndarray | list | tuple
    ) -> float:
        """Walking distance from a to b in metres (field from b, bilinear at a; the straight
        line where b is within 0.5 m and in plain sight); inf when they are on different
        islands. ValueError naming the point if a or b is off the navigable area by more
        than about a cell."""
        axz, bxz = _scalar_xz(a), _scalar_xz(b)
        if axz is not None and bxz is not None:
            return self._geodesic_scalar(axz, bxz, a, b)
        return self._geodesic_arrays(a, b)

    def _geodesic_arrays(self, a: np.ndarray | list | tuple, b: np.ndarray | list | tuple) -> float:
        """The general path (any input, checked through `_resolve`); the reference that
        `_geodesic_scalar` equals."""
        axz, arc = self._resolve(a, "start point a")
        bxz, brc = self._resolve(b, "goal point b")
        if self.islands[arc] != self.islands[brc]:
            return math.inf
        straight = math.hypot(axz[0] - bxz[0], axz[1] - bxz[1])
        if straight <= _GOAL_CIRCLE * self.cell:
            return straight  # inside the field's start circle, where it is the straight line
        ax, az, bx, bz = float(axz[0]), float(axz[1]), float(bxz[0]), float(bxz[1])
        if straight < _SIGHT_RADIUS and self._in_sight(ax, az, bx, bz):
            return straight
        value = self._interpolate(self.distance_field(bxz), axz)
        return float(max(value, straight))

    def _in_sight(self, ax: float, az: float, bx: float, bz: float) -> bool:
        """Whether the segment a-b lies on navigable cells (checked every eighth of a cell,
        ends included): then the walk from a to b is the straight line."""
        length = math.hypot(bx - ax, bz - az)
        n = max(math.ceil(length / (_SIGHT_STEP * self.cell)), 1)
        t = np.arange(n + 1) / n
        cols = np.floor((ax + (bx - ax) * t - self.origin[0]) / self.cell).astype(np.intp)
        rows = np.floor((az + (bz - az) * t - self.origin[1]) / self.cell).astype(np.intp)
        nz, nx = self.shape
        if cols.min() < 0 or rows.min() < 0 or cols.max() >= nx or rows.max() >= nz:
            return False
        return bool(self.navigable[rows, cols].all())

    def _geodesic_scalar(
        self, axz: tuple[float, float], bxz: tuple[float, float], a: object, b: object
    ) -> float:
        """`geodesic_distance` for one pair of points in plain floats, the same numbers: what
        a step of the env asks, without the array path's overhead. The goal's resolution (snapped
        position, island, field) is remembered for the next call with the same goal."""
        goal = getattr(self, "_last_goal", None)  # absent on grids pickled before it existed
        if goal is None or goal[0] != bxz:
            gxz, grc = self._resolve(b, "goal point b")
            goal = (bxz, (float(gxz[0]), float(gxz[1])), int(self.islands[grc]), [None])
            self._last_goal = goal
        _, (gx, gz), label, field_box = goal
        ax, az = axz
        nz, nx = self.shape
        rc = _floor_cell(ax, az, self.origin, self.cell, nz, nx)
        if rc is None or not self.navigable[rc]:  # off the area or outside: snap, or fail
            resolved, rc = self._resolve(a, "start point a")
            ax, az = float(resolved[0]), float(resolved[1])
        if self.islands[rc] != label:
            return math.inf
        straight = math.hypot(ax - gx, az - gz)
        if straight <= _GOAL_CIRCLE * self.cell:
            return straight
        if straight < _SIGHT_RADIUS and self._in_sight(ax, az, gx, gz):
            return straight
        field = field_box[0]
        if field is None:
            field = field_box[0] = self.distance_field(np.array([gx, gz]))
        value = self._interpolate_scalar(field, ax, az)
        return float(max(value, straight))

    def _interpolate_scalar(self, field: np.ndarray, x: float, z: float) -> float:
        """`_interpolate` on plain floats: one 2x2 read of the field, the same arithmetic."""
        u = (x - self.origin[0]) / self.cell - 0.5
        v = (z - self.origin[1]) / self.cell - 0.5
        c0, r0 = math.floor(u), math.floor(v)
        fu, fv = u - c0, v - r0
        nz, nx = self.shape
        if not (0 <= r0 < nz - 1 and 0 <= c0 < nx - 1):  # at the grid's edge
            return self._interpolate(field, np.array([x, z]))
        (f00, f01), (f10, f11) = field[r0 : r0 + 2, c0 : c0 + 2].tolist()
        num = den = 0.0
        for f, wgt in ((f00, (1 - fu) * (1 - fv)), (f01, fu * (1 - fv)),
                       (f10, (1 - fu) * fv), (f11, fu * fv)):  # fmt: skip
            if wgt > 0 and math.isfinite(f):
                num += wgt * f
                den += wgt
        if den == 0.0:  # exactly on a finite cell centre whose neighbours carry all weight
            return self._interpolate(field, np.array([x, z]))
        return num / den

    def _interpolate(self, field: np.ndarray, xz: np.ndarray) -> float:
        """Bilinear interpolation between cell centres, over the finite neighbours only."""
        u = (xz[0] - self.origin[0]) / self.cell - 0.5
        v = (xz[1] - self.origin[1]) / self.cell - 0.5
        c0, r0 = int(math.floor(u)), int(math.floor(v))
        fu, fv = u - c0, v - r0
        num = den = 0.0
        nz, nx = self.shape
        for dr, dc, wgt in ((0, 0, (1 - fu) * (1 - fv)), (0, 1, fu * (1 - fv)),
                            (1, 0, (1 - fu) * fv), (1, 1, fu * fv)):  # fmt: skip
            r, c = r0 + dr, c0 + dc
            if 0 <= r < nz and 0 <= c < nx and np.isfinite(field[r, c]) and wgt > 0:
                num += wgt * float(field[r, c])
                den += wgt
        if den == 0.0:  # exactly on a finite cell centre whose neighbours carry all weight
            r, c = self.world_to_cell(xz)
            return float(field[r, c])
        return num / den


def _scalar_xz(p: object) -> tuple[float, float] | None:
    """(x, z) of one finite point as plain floats, or None for anything else (arrays of
    points, bad input, non-finite values): those take the general, checking path."""
    if isinstance(p, np.ndarray):
        if p.shape not in ((3,), (2,)) or p.dtype.kind not in "fiu":
            return None
        vals = p.tolist()
    elif isinstance(p, tuple | list) and len(p) in (2, 3):
        try:
            vals = [float(v) for v in p]
        except (TypeError, ValueError):
            return None
    else:
        return None
    x, z = vals[0], vals[-1]
    if not (math.isfinite(x) and math.isfinite(z)):
        return None
    return x, z


def _floor_cell(
    x: float, z: float, origin: tuple[float, float], cell: float, nz: int, nx: int
) -> tuple[int, int] | None:
    """`NavGrid.world_to_cell` of one point in plain floats (same arithmetic); None outside."""
    c = math.floor((x - origin[0]) / cell)
    r = math.floor((z - origin[1]) / cell)
    return (r, c) if 0 <= r < nz and 0 <= c < nx else None


def _fmt(point: np.ndarray | list | tuple) -> str:
    try:
        return "(" + ", ".join(f"{float(v):.3f}" for v in np.ravel(point)) + ")"
    except (TypeError, ValueError):
        return repr(point)


# -- building -------------------------------------------------------------------------------


@functools.cache
def _split_patterns(h: int, w: int) -> np.ndarray:
    """LUT over the 2**(h*w) occupancy patterns of an h x w window: True where the
    occupied cells form more than one 4-connected piece."""
    n = h * w
    codes = np.arange(2**n)
    bits = ((codes[:, None] >> np.arange(n)) & 1).astype(bool).reshape(-1, h, w)
    four = ndimage.generate_binary_structure(2, 1)
    return np.array([ndimage.label(b, structure=four)[1] > 1 for b in bits])


def _window_codes(mask: np.ndarray, h: int, w: int) -> np.ndarray:
    """Pattern code of the h x w window whose top-left corner sits one cell above and to
    the left of each cell (so the window covers the cell's 3 x 3 neighbourhood and,
    for wider windows, its right or lower neighbour's too)."""
    nz, nx = mask.shape
    p = np.pad(mask, ((1, h), (1, w))).astype(np.int64)
    code = np.zeros((nz, nx), np.int64)
    for k in range(h * w):
        dr, dc = divmod(k, w)
        code |= p[dr : dr + nz, dc : dc + nx] << k
    return code


def _ring_bridges(sub: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Ring cells that, alone or with a 4-adjacent ring cell, touch island cells which are
    not connected within their joint neighbourhood: marching through them would let the
    field cross a gap the agent cannot."""
    bad = ring & _split_patterns(3, 3)[_window_codes(sub, 3, 3)]
    pair_h = ring[:, :-1] & ring[:, 1:] & _split_patterns(3, 4)[_window_codes(sub, 3, 4)][:, :-1]
    bad[:, :-1] |= pair_h
    bad[:, 1:] |= pair_h
    pair_v = ring[:-1] & ring[1:] & _split_patterns(4, 3)[_window_codes(sub, 4, 3)][:-1]
    bad[:-1] |= pair_v
    bad[1:] |= pair_v
    return bad


def build_navgrid(
    scene: Scene, agent: AgentSpec | None = None, cell: float = 0.05, floor_y: float | None = None
) -> NavGrid:
    """Navigable grid of the level at `floor_y` (auto-detected when None) for `agent`
    (None: the scene's own, `agent_for`). PHANTOM faces are not solid and are left out."""
    name = scene.meta.name
    if agent is None:
        agent = agent_for(scene)
    if not (cell > 0 and math.isfinite(cell)):
        raise ValueError(f"cell must be a positive number of metres, got {cell}")
    if floor_y is None:
        floor_y = detect_floor_y(scene, agent.max_step, min_area=math.pi * agent.radius**2)
    elif not np.any(scene.face_areas() > 1e-12):
        raise ValueError(f"scene {name!r} is degenerate: all {scene.n_faces} faces have zero area")
    floor_y = float(floor_y)

    lo, hi = scene.bounds.astype(np.float64)
    ox = (math.floor(lo[0] / cell) - 2) * cell
    oz = (math.floor(lo[2] / cell) - 2) * cell
    nx = int(math.ceil((hi[0] - ox) / cell)) + 2
    nz = int(math.ceil((hi[2] - oz) / cell)) + 2
    if nx * nz > MAX_CELLS:
        raise ValueError(
            f"scene {name!r} spans {hi[0] - lo[0]:.1f} x {hi[2] - lo[2]:.1f} m, which at {cell} m "
            f"cells is {nx * nz:,} cells (limit {MAX_CELLS:,}); is the mesh in metres? "
            "Otherwise pass a coarser cell (`hybridnav scenes show --cell`, "
            "`build_navgrid(cell=...)`)"
        )
    origin, shape = (ox, oz), (nz, nx)
    solid = _solid_faces(scene)
    faces = scene.faces if solid is None else scene.faces[solid]
    tri = scene.vertices[faces].astype(np.float64)
    normals = scene.face_normals() if solid is None else scene.face_normals()[solid]

    # Floor: up-facing surface within max_step of the level under each cell centre.
    up = normals[:, 1] > UP_NORMAL_Y
    fpoly, _, _ = slab_footprints(tri[up], floor_y - agent.max_step, floor_y + agent.max_step)
    (floor,) = _mark_near(fpoly, origin, cell, shape, (0.0,))
    floor = ndimage.binary_closing(floor, structure=np.ones((3, 3), bool))  # seams, scan pinholes
    disc = _disc(agent.radius / cell)
    support = ndimage.binary_erosion(floor, structure=disc, border_value=0)
    if not support.any():
        raise _no_floor_error(
            name,
            f"no upward-facing surface near y = {floor_y:.3f} is wide enough for an agent of "
            f"radius {agent.radius} m",
        )

    # Obstacles: everything in the height band (floor + max_step, floor + height).
    y0 = floor_y + agent.max_step + _BAND_EPS
    y1 = floor_y + agent.height - _BAND_EPS
    opoly, _, _ = slab_footprints(tri, y0, y1)
    half_diag = cell * math.sqrt(0.5) + 1e-9
    blocked, obstacle = _mark_near(opoly, origin, cell, shape, (agent.radius, half_diag))

    navigable = floor & support & ~blocked
    # Drop passages narrower than three cells: a 10-degree, no-sliding agent cannot
    # follow a one-cell slit that FMM happily routes through, so episodes whose shortest
    # path needs one could never be solved (the oracle pushed at such slits to the end).
    navigable = ndimage.binary_opening(navigable, structure=np.ones((3, 3), bool))
    return NavGrid(cell, origin, floor_y, navigable, obstacle, floor, agent, name)
