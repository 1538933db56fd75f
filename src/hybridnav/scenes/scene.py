"""The Scene: a triangle mesh in metres (y up) with a semantic class and a material per face.

Everything downstream (renderer, navigability, noise models, the switch's analysis)
reads the world through this one structure, so it stays plain arrays: no scene graph,
no lazy loading. Class and material ids are stable small integers, stored per face,
because the renderer writes them per pixel and reports count them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


class SemanticClass(IntEnum):
    """What a face belongs to. Ids are part of the file format: append only."""

    UNKNOWN = 0
    FLOOR = 1
    WALL = 2
    CEILING = 3
    DOOR_FRAME = 4
    TABLE = 5
    CHAIR = 6
    HIGH_STOOL = 7
    SOFA = 8
    BED = 9
    SHELF = 10
    CABINET = 11
    PLANT = 12
    CLUTTER = 13
    GLASS_PARTITION = 14
    WINDOW = 15
    CARPET = 16
    MIRROR = 17
    RAILING = 18
    ARTIFACT = 19  # a scan's floating fragment or surface noise
    LOW_OBSTACLE = 20  # shoes, bowls, cables, thresholds: below a depth map's height band
    POLE = 21  # floor lamps, coat racks: one thin pole to head height


class Material(IntEnum):
    """How a face looks to the sensors. Ids are part of the file format: append only.

    GLASS: the depth sensor sees through it, RGB shows a tinted pane.
    DARK: absorbs the depth sensor's infrared light (drops out to 0 under noise).
    TEXTURED_FLOOR: a floor with a visible pattern (planks, tiles).
    MIRROR: a planar mirror; camera and depth sensor both report the reflected room (the
        optical path), so a map built from depth sees free space behind it. It is solid.
    GLOSSY: a polished floor; specular, so the projector's light leaves at grazing
        incidence and the depth sensor gets no return from far floor pixels.
    HIDDEN: solid but never drawn: a hole in a scanned wall or floor, a thin part the
        reconstruction lost. The agent meets it; its camera does not see it.
    PHANTOM: drawn but not solid: a scan's floating fragment or a fused gap. The camera
        sees it; the agent walks through it.
    """

    MATTE = 0
    GLASS = 1
    DARK = 2
    TEXTURED_FLOOR = 3
    MIRROR = 4
    GLOSSY = 5
    HIDDEN = 6
    PHANTOM = 7


# Colours for pictures (top-down maps, semantic images), one per class id.
CLASS_COLORS: dict[SemanticClass, tuple[int, int, int]] = {
    SemanticClass.UNKNOWN: (128, 128, 128),
    SemanticClass.FLOOR: (235, 225, 205),
    SemanticClass.WALL: (70, 70, 80),
    SemanticClass.CEILING: (250, 250, 250),
    SemanticClass.DOOR_FRAME: (150, 90, 40),
    SemanticClass.TABLE: (200, 120, 50),
    SemanticClass.CHAIR: (230, 170, 30),
    SemanticClass.HIGH_STOOL: (255, 60, 60),
    SemanticClass.SOFA: (60, 140, 200),
    SemanticClass.BED: (140, 90, 200),
    SemanticClass.SHELF: (120, 70, 30),
    SemanticClass.CABINET: (40, 40, 40),
    SemanticClass.PLANT: (40, 160, 60),
    SemanticClass.CLUTTER: (220, 80, 160),
    SemanticClass.GLASS_PARTITION: (120, 220, 240),
    SemanticClass.WINDOW: (170, 240, 255),
    SemanticClass.CARPET: (180, 60, 60),
    SemanticClass.MIRROR: (200, 200, 255),
    SemanticClass.RAILING: (90, 90, 90),
    SemanticClass.ARTIFACT: (255, 0, 255),
    SemanticClass.LOW_OBSTACLE: (255, 150, 0),
    SemanticClass.POLE: (120, 120, 200),
}


@dataclass
class SceneMeta:
    """Where a scene came from: enough to regenerate it or to find its source file."""

    name: str
    seed: int | None = None
    split: str | None = None
    source: str = "procedural"
    extra: dict = field(default_factory=dict)


@dataclass
class Scene:
    """A labelled triangle mesh.

    vertices: (V, 3) float32, metres, y up.
    faces: (F, 3) int32 vertex indices, counter-clockwise seen from outside.
    face_class, face_material: (F,) uint8 ids of `SemanticClass` / `Material`.
    vertex_colors: (V, 3) uint8 albedo (multiplied with the texture where there is one).
    uv: (V, 2) float32 texture coordinates or None, glTF's convention: (0, 0) is the
        top-left of the image (row 0 of the texture), v runs down; textures wrap (repeat).
    textures: list of (H, W, 3) uint8 images; face_texture: (F,) int16 index or -1.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_class: np.ndarray
    face_material: np.ndarray
    vertex_colors: np.ndarray
    meta: SceneMeta
    uv: np.ndarray | None = None
    textures: list[np.ndarray] = field(default_factory=list)
    face_texture: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32)
        self.face_class = np.ascontiguousarray(self.face_class, dtype=np.uint8)
        self.face_material = np.ascontiguousarray(self.face_material, dtype=np.uint8)
        self.vertex_colors = np.ascontiguousarray(self.vertex_colors, dtype=np.uint8)
        if self.face_texture is None:
            self.face_texture = np.full(len(self.faces), -1, dtype=np.int16)
        self.face_texture = np.ascontiguousarray(self.face_texture, dtype=np.int16)
        if self.uv is not None:
            self.uv = np.ascontiguousarray(self.uv, dtype=np.float32)
        self.validate()

    # -- checks ---------------------------------------------------------------------
    def validate(self) -> None:
        """Raise ValueError naming the scene and the problem if the arrays disagree."""
        name = self.meta.name
        v, f = self.vertices, self.faces
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise ValueError(f"scene {name!r}: vertices must be a non-empty (V, 3) array")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"scene {name!r}: faces must be a non-empty (F, 3) array")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"scene {name!r}: vertices contain NaN or infinity")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"scene {name!r}: face indices outside 0..{len(v) - 1}")
        n = len(f)
        for label, arr in (
            ("face_class", self.face_class),
            ("face_material", self.face_material),
            ("face_texture", self.face_texture),
        ):
            if arr.shape != (n,):
                raise ValueError(f"scene {name!r}: {label} has shape {arr.shape}, expected ({n},)")
        if self.vertex_colors.shape != v.shape:
            raise ValueError(f"scene {name!r}: vertex_colors must be (V, 3) like vertices")
        if self.face_class.max() >= len(SemanticClass):
            raise ValueError(f"scene {name!r}: unknown semantic class id {self.face_class.max()}")
        if self.face_material.max() >= len(Material):
            raise ValueError(f"scene {name!r}: unknown material id {self.face_material.max()}")
        if self.face_texture.max() >= len(self.textures):
            raise ValueError(f"scene {name!r}: face_texture refers to a missing texture")
        if (self.face_texture >= 0).any() and self.uv is None:
            raise ValueError(f"scene {name!r}: textured faces need uv coordinates")
        if self.uv is not None and self.uv.shape != (len(v), 2):
            raise ValueError(f"scene {name!r}: uv must be (V, 2)")

    # -- derived quantities ---------------------------------------------------------
    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) array: min and max corner of the mesh, metres."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    def face_normals(self) -> np.ndarray:
        """(F, 3) unit normals (zero for degenerate faces)."""
        tri = self.vertices[self.faces].astype(np.float64)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 1e-12)

    def face_areas(self) -> np.ndarray:
        tri = self.vertices[self.faces].astype(np.float64)
        return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)

    def class_histogram(self) -> dict[str, float]:
        """Surface area per semantic class, m² (for sidecars and sanity checks)."""
        areas = self.face_areas()
        out: dict[str, float] = {}
        for c in SemanticClass:
            a = float(areas[self.face_class == c].sum())
            if a > 0:
                out[c.name.lower()] = round(a, 3)
        return out
