"""Robot maps and floor plans in and out: ROS map_server / Nav2 maps, PNG and NPY grids.

A robot that has mapped a building with SLAM holds an occupancy grid; a floor plan is one
too. `map_to_scene` extrudes such a grid into a scene one can evaluate and train on, and
`scene_to_map` writes a scene's free space as a map, so the two round-trip.

Frames. A map lives in ROS's map frame (REP 103): x forward, y left, z up; its `origin` is
the map frame pose (x, y, yaw) of the lower-left corner of the image's lower-left pixel,
and image row 0 is the top edge (largest y). Scenes use Habitat's frame: x right, y up,
-z forward. The scene is placed so that the map frame *is* the scene's frame rotated:
    scene (x, y, z) = (-y_map, z_map, -x_map),    map (x, y, z) = (-z, -x, y)_scene,
so a robot's pose in the map frame is the same physical pose in the scene: a yaw of 0 in
the map (facing +x_map) is facing the scene's -z, Habitat's forward, and a map yaw of θ
(counter-clockwise seen from above) is a scene heading of θ about +y. The map's floor is
the scene's y = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hybridnav.scenes.loaders import atomic_write
from hybridnav.scenes.primitives import MeshBuilder
from hybridnav.scenes.scene import Material, Scene, SceneMeta, SemanticClass
from hybridnav.scenes.textures import plaster, wood_planks

PIECE = 1.0  # metres: quads are cut to at most this a side, so no triangle is a long sliver
FREE, UNKNOWN, OCCUPIED = 254, 205, 0  # map_server's trinary pixel values
_DEFAULTS = {"negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary"}


class MapFileError(ValueError):
    """A map that cannot be read as given; the message names the file and the fix."""


@dataclass(frozen=True)
class OccupancyMap:
    """An occupancy grid in the map frame. Row 0 is the top edge (largest map y), as in a
    map_server image. `free` and `unknown` are (H, W) bool; the rest is occupied."""

    free: np.ndarray
    unknown: np.ndarray
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.free.shape != self.unknown.shape or self.free.ndim != 2:
            raise ValueError(f"free {self.free.shape} and unknown {self.unknown.shape} differ")
        if not (self.resolution > 0 and math.isfinite(self.resolution)):
            raise ValueError(f"resolution must be a positive number of metres, got "
                             f"{self.resolution}")  # fmt: skip
        if (self.free & self.unknown).any():
            raise ValueError("a cell cannot be both free and unknown")

    @property
    def occupied(self) -> np.ndarray:
        return ~self.free & ~self.unknown

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    def corners(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Scene (x, z) of grid-line intersections: `rows` counted down from the top edge
        (0..H), `cols` from the left (0..W)."""
        h = self.shape[0]
        ox, oy, yaw = self.origin
        u = np.asarray(cols, np.float64) * self.resolution
        v = (h - np.asarray(rows, np.float64)) * self.resolution
        c, s = math.cos(yaw), math.sin(yaw)
        mx, my = ox + c * u - s * v, oy + s * u + c * v
        return np.stack(np.broadcast_arrays(-my, -mx), axis=-1)


def to_scene(xy: np.ndarray) -> np.ndarray:
    """Map-frame (x, y) -> scene (x, z)."""
    xy = np.asarray(xy, np.float64)
    return np.stack([-xy[..., 1], -xy[..., 0]], axis=-1)


def to_map(xz: np.ndarray) -> np.ndarray:
    """Scene (x, z) -> map-frame (x, y). The same map: it is its own inverse."""
    return to_scene(xz)


# -- reading -------------------------------------------------------------------------------


def read_map(
    path: str | Path,
    cell: float | None = None,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> OccupancyMap:
    """Read a map_server / Nav2 YAML (its image beside it), or a PNG/PGM/NPY grid with
    `cell` metres per pixel.

    Images follow map_server: occupancy = (255 - grey) / 255 (or grey / 255 with
    `negate: 1`), above `occupied_thresh` occupied, below `free_thresh` free, else unknown.
    NPY: a bool array is navigability (True free); integers in {-1, 0, 100} are an
    OccupancyGrid's values (0 free, 100 occupied, -1 unknown); floats in [0, 1] are
    occupancy. Either way row 0 is the top edge: flip an OccupancyGrid's data (which starts
    at the origin row) with np.flipud first.
    """
    p = Path(path)
    if not p.is_file():
        raise MapFileError(f"{p}: no such map file")
    ext = p.suffix.lower()
    if ext in (".yaml", ".yml"):
        if cell is not None:
            raise MapFileError(f"{p}: a map YAML gives its own resolution; drop --cell")
        return _read_yaml(p)
    if cell is None:
        raise MapFileError(f"{p}: a {ext} grid has no scale; pass --cell (metres per pixel)")
    if ext == ".npy":
        return _from_npy(p, cell, origin)
    if ext in (".png", ".pgm", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"):
        return _from_image(p, _load_grey(p), cell, origin, dict(_DEFAULTS))
    raise MapFileError(f"{p}: unknown map format {ext!r}; give a .yaml, .png, .pgm or .npy")


def _read_yaml(p: Path) -> OccupancyMap:
    import yaml

    try:
        info = yaml.safe_load(p.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise MapFileError(f"{p}: not a readable YAML map ({e})") from None
    if not isinstance(info, dict):
        raise MapFileError(f"{p}: a map YAML is a mapping with image, resolution and origin")
    missing = [k for k in ("image", "resolution", "origin") if k not in info]
    if missing:
        raise MapFileError(f"{p}: missing {', '.join(missing)} (map_server's map YAML keys)")
    opts = {**_DEFAULTS, **{k: info[k] for k in _DEFAULTS if k in info}}
    try:
        res = float(info["resolution"])
        org = [float(v) for v in info["origin"]]
        occ, free = float(opts["occupied_thresh"]), float(opts["free_thresh"])
    except (TypeError, ValueError):
        raise MapFileError(f"{p}: resolution, origin and the thresholds must be numbers") from None
    if not (res > 0 and math.isfinite(res)):
        raise MapFileError(f"{p}: resolution must be a positive number of metres, got {res}")
    if len(org) != 3 or not all(map(math.isfinite, org)):
        raise MapFileError(f"{p}: origin must be [x, y, yaw], got {info['origin']}")
    if not 0 <= free < occ <= 1:
        raise MapFileError(f"{p}: need 0 <= free_thresh < occupied_thresh <= 1, got "
                           f"{free} and {occ}")  # fmt: skip
    if opts["mode"] not in ("trinary", "scale", "raw"):
        raise MapFileError(f"{p}: mode {opts['mode']!r}; map_server knows trinary, scale, raw")
    image = Path(str(info["image"]))
    image = image if image.is_absolute() else p.parent / image
    if not image.is_file():
        raise MapFileError(f"{p}: its image {image} does not exist")
    opts.update(occupied_thresh=occ, free_thresh=free)
    return _from_image(image, _load_grey(image), res, (org[0], org[1], org[2]), opts)


def _load_grey(p: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(p) as img:
            img.load()
            if img.mode in ("I;16", "I;16B", "I"):
                raise MapFileError(f"{p}: a 16-bit image; save the map as 8-bit grey")
            arr = np.asarray(img.convert("RGBA" if "A" in img.getbands() else "RGB"))
    except (UnidentifiedImageError, OSError) as e:
        raise MapFileError(f"{p}: not a readable image ({e})") from None
    return arr[..., :3].astype(np.float64).mean(axis=2)  # map_server averages the channels


def _from_image(p: Path, grey: np.ndarray, res: float, origin: tuple, opts: dict) -> OccupancyMap:
    if grey.size == 0:
        raise MapFileError(f"{p}: the image is empty")
    if opts["mode"] == "raw":
        known = grey <= 100
        occ = np.where(known, grey / 100.0, 0.0)
    else:
        known = np.ones(grey.shape, bool)
        occ = grey / 255.0 if int(opts["negate"]) else (255.0 - grey) / 255.0
    free = known & (occ < opts["free_thresh"])
    unknown = ~known | (~free & (occ <= opts["occupied_thresh"]))
    return _checked(p, OccupancyMap(free, unknown, float(res), tuple(map(float, origin))))


def _from_npy(p: Path, cell: float, origin: tuple) -> OccupancyMap:
    try:
        a = np.load(p, allow_pickle=False)
    except (ValueError, OSError) as e:
        raise MapFileError(f"{p}: not a readable .npy array ({e})") from None
    if a.ndim != 2 or a.size == 0:
        raise MapFileError(f"{p}: a map grid is a non-empty 2-D array, got shape {a.shape}")
    if a.dtype == bool:
        free, unknown = a.copy(), np.zeros(a.shape, bool)
    elif np.issubdtype(a.dtype, np.integer):
        bad = ~np.isin(a, (-1, 0, 100))
        if bad.any():
            raise MapFileError(f"{p}: integer grids hold OccupancyGrid values -1, 0, 100; "
                               f"found {np.unique(a[bad])[:5].tolist()}")  # fmt: skip
        free, unknown = a == 0, a == -1
    elif np.issubdtype(a.dtype, np.floating):
        if not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
            raise MapFileError(f"{p}: float grids are occupancy in [0, 1] (no NaN)")
        free = a < _DEFAULTS["free_thresh"]
        unknown = ~free & (a <= _DEFAULTS["occupied_thresh"])
    else:
        raise MapFileError(f"{p}: dtype {a.dtype} is not bool, integer or float")
    return _checked(p, OccupancyMap(free, unknown, float(cell), tuple(map(float, origin))))


def _checked(p: Path, m: OccupancyMap) -> OccupancyMap:
    if not m.free.any():
        raise MapFileError(f"{p}: no free cell (check negate and the thresholds)")
    return m


# -- writing -------------------------------------------------------------------------------


def write_map(m: OccupancyMap, path: str | Path) -> Path:
    """Write `m` as map_server's YAML plus a PGM beside it (same stem); returns the YAML."""
    p = Path(path)
    if p.suffix.lower() not in (".yaml", ".yml"):
        raise MapFileError(f"{p}: a map is written as NAME.yaml (its NAME.pgm beside it)")
    if not p.parent.is_dir():
        raise MapFileError(f"{p}: folder {p.parent} does not exist; create it first")
    img = np.full(m.shape, OCCUPIED, np.uint8)
    img[m.free] = FREE
    img[m.unknown] = UNKNOWN
    pgm = p.with_suffix(".pgm")
    h, w = m.shape
    atomic_write(pgm, b"P5\n%d %d\n255\n" % (w, h) + img.tobytes())
    ox, oy, yaw = m.origin
    text = (
        f"image: {pgm.name}\nmode: trinary\nresolution: {m.resolution:.6g}\n"
        f"origin: [{ox:.6f}, {oy:.6f}, {yaw:.6f}]\nnegate: 0\n"
        f"occupied_thresh: {_DEFAULTS['occupied_thresh']}\n"
        f"free_thresh: {_DEFAULTS['free_thresh']}\n"
    )
    atomic_write(p, text.encode())
    return p


def scene_to_map(scene: Scene, cell: float = 0.05) -> OccupancyMap:
    """The scene's free space as a map: a cell is free where there is floor and no solid
    geometry of the agent's height band; occupied where something stands; unknown where
    there is neither (outside the building).

    Standing things come in two kinds. What has area seen from above (a table top)
    occupies the cells whose centre it covers. A wall-like face (steeper than 60 degrees)
    has next to none: it occupies each cell it passes through whose centre lies behind
    it, on its solid side. Either way a boundary moves by at most half a cell, and as
    often out as in, so the free area is unbiased; and a slab thinner than a cell still
    occupies a cell, because every centre lies behind one of its two faces.
    """
    from hybridnav.scenes import navmesh as nm
    from hybridnav.scenes.footprints import covered_cells, slab_footprints

    grid = nm.build_navgrid(scene, cell=cell)
    agent = grid.agent
    solid = nm._solid_faces(scene)
    faces = scene.faces if solid is None else scene.faces[solid]
    normals = scene.face_normals() if solid is None else scene.face_normals()[solid]
    tri = scene.vertices[faces].astype(np.float64)
    y0 = grid.floor_y + agent.max_step + nm._BAND_EPS
    y1 = grid.floor_y + agent.height - nm._BAND_EPS
    steep = np.abs(normals[:, 1]) < 0.5
    flat_polys, _, _ = slab_footprints(tri[~steep], y0, y1)
    (occupied,) = nm._mark_near(flat_polys, grid.origin, cell, grid.shape, (0.0,))
    wall_tri, wall_n = tri[steep], normals[steep].astype(np.float64)
    wall_polys, _, src = slab_footprints(wall_tri, y0, y1)
    ox, oz = grid.origin
    for pid, r, c in covered_cells(wall_polys, grid.origin, cell, grid.shape):
        f = src[pid]
        dx = ox + (c + 0.5) * cell - wall_tri[f, 0, 0]
        dz = oz + (r + 0.5) * cell - wall_tri[f, 0, 2]
        behind = dx * wall_n[f, 0] + dz * wall_n[f, 2] <= 1e-9
        occupied[r[behind], c[behind]] = True
    free = grid.floor & ~occupied
    unknown = ~grid.floor & ~occupied
    # Scene grid (row: z, col: x) -> map image (row from the top: map y = -scene x, so
    # scene x from the left; col: map x = -scene z, so scene z from the far end).
    nz, nx = grid.shape
    ox, oz = grid.origin
    origin = (-(oz + nz * cell), -(ox + nx * cell), 0.0)
    return OccupancyMap(_to_image(free), _to_image(unknown), cell, origin)


def _to_image(a: np.ndarray) -> np.ndarray:
    """A scene-grid (row z, col x) array as map image rows and columns."""
    return np.ascontiguousarray(np.fliplr(a.T))


# -- extruding -----------------------------------------------------------------------------


def rectangles(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover the True cells of `mask` by disjoint rectangles (r0, r1, c0, c1), half-open:
    runs of each row, merged down while the run below is the same."""
    h, w = mask.shape
    padded = np.zeros((h, w + 2), np.int8)
    padded[:, 1:-1] = mask
    edges = np.diff(padded, axis=1)
    out: list[tuple[int, int, int, int]] = []
    open_: dict[tuple[int, int], int] = {}
    for r in range(h + 1):
        if r < h:
            starts = np.flatnonzero(edges[r] == 1)
            ends = np.flatnonzero(edges[r] == -1)
            runs = set(zip(starts.tolist(), ends.tolist(), strict=True))
        else:
            runs = set()
        for key in [k for k in open_ if k not in runs]:
            out.append((open_.pop(key), r, *key))
        for key in runs:
            open_.setdefault(key, r)
    return out


def _cuts(a: int, b: int, res: float) -> np.ndarray:
    """Grid lines a..b cut into pieces of at most PIECE metres."""
    n = max(1, math.ceil((b - a) * res / PIECE - 1e-9))
    return np.unique(np.round(np.linspace(a, b, n + 1)).astype(np.int64))


def map_to_scene(
    m: OccupancyMap,
    wall_height: float = 2.5,
    unknown_is_wall: bool = True,
    name: str = "map",
    seed: int = 0,
    source: str = "map",
) -> Scene:
    """Extrude a map: floor over the free cells, walls `wall_height` tall along every edge
    between free and blocked cells (the map's border counts as blocked), a ceiling over
    the floor. Unknown cells are walls unless `unknown_is_wall` is False. Quads are cut
    to at most PIECE metres a side, and shared faces inside a wall are never made."""
    if not (wall_height > 0 and math.isfinite(wall_height)):
        raise ValueError(f"wall height must be a positive number of metres, got {wall_height}")
    walkable = m.free | (m.unknown & (not unknown_is_wall))
    rng = np.random.default_rng(seed)
    b = MeshBuilder()
    floor_tex = b.add_texture(wood_planks(rng, (170, 130, 90)))
    wall_tex = b.add_texture(plaster(rng))
    res = m.resolution

    def quad(c: np.ndarray, y: tuple, cls, colour, tex: int, up: int) -> None:
        """Corners c (4, 2) scene xz with heights y (4,), oriented to face `up` (+1/-1 in
        y for floors/ceilings) or, for walls (up 0), the side given by the corner order."""
        v = np.column_stack([c[:, 0], y, c[:, 1]])
        n = np.cross(v[1] - v[0], v[2] - v[0])
        if up and np.sign(n[1]) != up:
            v = v[::-1]
        plane = (0, 2) if up else ((0, 1) if abs(n[2]) > abs(n[0]) else (2, 1))
        b.add_quad(v, cls, Material.TEXTURED_FLOOR if up > 0 else Material.MATTE, colour, tex,
                   uv=v[:, plane])  # fmt: skip

    for r0, r1, c0, c1 in rectangles(walkable):
        rs, cs = _cuts(r0, r1, res), _cuts(c0, c1, res)
        for ra, rb in zip(rs[:-1], rs[1:], strict=True):
            for ca, cb in zip(cs[:-1], cs[1:], strict=True):
                c = m.corners(np.array([ra, ra, rb, rb]), np.array([ca, cb, cb, ca]))
                quad(c, (0.0,) * 4, SemanticClass.FLOOR, (205, 190, 170), floor_tex, 1)
                quad(c, (wall_height,) * 4, SemanticClass.CEILING, (245, 245, 245), -1, -1)
    h, w = m.shape
    pad = np.zeros((h + 2, w + 2), bool)
    pad[1:-1, 1:-1] = walkable
    n_up = max(1, math.ceil(wall_height / PIECE - 1e-9))
    levels = np.linspace(0.0, wall_height, n_up + 1)

    def wall_runs(edge: np.ndarray, along_rows: bool) -> None:
        # edge[k, i] > 0: walkable on the far side of grid line k at cell i; < 0: near side.
        for k, line in enumerate(edge):
            for sign in (1, -1):
                on = np.r_[0, (line == sign).astype(np.int8), 0]
                d = np.diff(on)
                for a0, a1 in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
                    cuts = _cuts(int(a0), int(a1), res)
                    for a, z in zip(cuts[:-1], cuts[1:], strict=True):
                        if along_rows:  # a horizontal grid line k between rows k-1 and k
                            c = m.corners(np.array([k, k, k, k]), np.array([a, z, z, a]))
                        else:  # a vertical grid line k between cols k-1 and k
                            c = m.corners(np.array([a, z, z, a]), np.array([k, k, k, k]))
                        for lo, hi in zip(levels[:-1], levels[1:], strict=True):
                            y = (hi, hi, lo, lo)
                            _wall_quad(b, c, y, sign, m, k, a, along_rows, wall_tex)

    wall_runs(pad[1:, 1:-1].astype(np.int8) - pad[:-1, 1:-1], True)
    wall_runs((pad[1:-1, 1:].astype(np.int8) - pad[1:-1, :-1]).T, False)
    meta = SceneMeta(name, seed=seed, source=source, extra={
        "map": {"resolution": res, "origin": list(m.origin), "shape": list(m.shape),
                "wall_height": wall_height, "unknown_is_wall": unknown_is_wall},
    })  # fmt: skip
    return b.build(meta)


def _wall_quad(
    b: MeshBuilder, c: np.ndarray, y: tuple, sign: int, m: OccupancyMap, k: int, a: int,
    along_rows: bool, tex: int,
) -> None:  # fmt: skip
    """A wall piece on a grid line, facing the walkable cell beside it."""
    v = np.column_stack([c[:, 0], y, c[:, 1]])
    # The walkable side: the cell after line k (sign > 0) or before it.
    cell = k if sign > 0 else k - 1
    if along_rows:
        centre = m.corners(np.array([cell + 0.5]), np.array([a + 0.5]))[0]
    else:
        centre = m.corners(np.array([a + 0.5]), np.array([cell + 0.5]))[0]
    n = np.cross(v[1] - v[0], v[2] - v[0])
    towards = np.array([centre[0] - v[0, 0], 0.0, centre[1] - v[0, 2]])
    if n @ towards < 0:
        v = v[::-1]
    horiz = np.linalg.norm(v[:, [0, 2]] - v[0, [0, 2]], axis=1)
    uv = np.column_stack([horiz, v[:, 1]])
    b.add_quad(v, SemanticClass.WALL, Material.MATTE, (225, 222, 215), tex, uv=uv)
