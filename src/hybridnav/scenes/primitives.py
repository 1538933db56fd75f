"""A small mesh builder: boxes, cylinders and quads with a class, material and colour.

The procedural generator and the tests build every scene from these few shapes, so
the winding, normals and labelling rules live in one place.
"""

from __future__ import annotations

import math

import numpy as np

from hybridnav.scenes.scene import Material, Scene, SceneMeta, SemanticClass

# Unit-cube corners and the 12 triangles of its 6 faces, wound counter-clockwise
# seen from outside.
_CUBE_CORNERS = np.array(
    [[x, y, z] for x in (0.0, 1.0) for y in (0.0, 1.0) for z in (0.0, 1.0)], dtype=np.float64
)
# face quads as corner indices (counter-clockwise from outside)
_CUBE_QUADS = {
    "-x": (0, 1, 3, 2),
    "+x": (4, 6, 7, 5),
    "-y": (0, 4, 5, 1),
    "+y": (2, 3, 7, 6),
    "-z": (0, 2, 6, 4),
    "+z": (1, 5, 7, 3),
}


class MeshBuilder:
    """Accumulates labelled triangles; `build()` turns them into a `Scene`."""

    def __init__(self) -> None:
        self._verts: list[np.ndarray] = []
        self._faces: list[np.ndarray] = []
        self._cls: list[np.ndarray] = []
        self._mat: list[np.ndarray] = []
        self._col: list[np.ndarray] = []
        self._uv: list[np.ndarray] = []
        self._tex: list[np.ndarray] = []
        self._n = 0
        self.textures: list[np.ndarray] = []

    def add_texture(self, image: np.ndarray) -> int:
        """Register an (H, W, 3) uint8 texture; returns its index for `texture=`."""
        self.textures.append(np.ascontiguousarray(image, dtype=np.uint8))
        return len(self.textures) - 1

    def add_triangles(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        cls: SemanticClass,
        material: Material = Material.MATTE,
        color: tuple[int, int, int] = (200, 200, 200),
        uv: np.ndarray | None = None,
        texture: int = -1,
    ) -> None:
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        nv, nf = len(vertices), len(faces)
        self._verts.append(vertices)
        self._faces.append(faces + self._n)
        self._cls.append(np.full(nf, int(cls), np.uint8))
        self._mat.append(np.full(nf, int(material), np.uint8))
        self._col.append(np.tile(np.asarray(color, np.uint8), (nv, 1)))
        self._uv.append(np.zeros((nv, 2)) if uv is None else np.asarray(uv, float).reshape(nv, 2))
        self._tex.append(np.full(nf, texture, np.int16))
        self._n += nv

    def add_box(
        self,
        lo: tuple[float, float, float] | np.ndarray,
        hi: tuple[float, float, float] | np.ndarray,
        cls: SemanticClass,
        material: Material = Material.MATTE,
        color: tuple[int, int, int] = (200, 200, 200),
        texture: int = -1,
        uv_scale: float = 1.0,
        yaw: float = 0.0,
        skip: tuple[str, ...] = (),
    ) -> None:
        """Axis-aligned box from corner `lo` to `hi`, optionally rotated by `yaw` about
        its vertical centre axis. `skip` omits faces ("-y" for things standing on the
        floor, say). UVs are world-metric / `uv_scale` so textures tile at a fixed size.
        """
        lo = np.asarray(lo, float)
        hi = np.asarray(hi, float)
        if np.any(hi - lo <= 0):
            raise ValueError(f"box with non-positive size {hi - lo}")
        corners = lo + _CUBE_CORNERS * (hi - lo)
        if yaw:
            c = 0.5 * (lo + hi)
            cs, sn = math.cos(yaw), math.sin(yaw)
            rot = np.array([[cs, 0, sn], [0, 1, 0], [-sn, 0, cs]])
            corners = (corners - c) @ rot.T + c
        for name, quad in _CUBE_QUADS.items():
            if name in skip:
                continue
            v = corners[list(quad)]
            axis = {"x": 0, "y": 1, "z": 2}[name[1]]
            plane = [a for a in range(3) if a != axis]
            uv = v[:, plane] / uv_scale
            self.add_triangles(v, [[0, 1, 2], [0, 2, 3]], cls, material, color, uv, texture)

    def add_cylinder(
        self,
        center_xz: tuple[float, float],
        y0: float,
        y1: float,
        radius: float,
        cls: SemanticClass,
        material: Material = Material.MATTE,
        color: tuple[int, int, int] = (200, 200, 200),
        segments: int = 8,
    ) -> None:
        """Closed vertical cylinder (a prism of `segments` sides): legs, poles, pots."""
        cx, cz = center_xz
        ang = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
        ring = np.stack([cx + radius * np.cos(ang), cz - radius * np.sin(ang)], axis=1)
        bottom = np.column_stack([ring[:, 0], np.full(segments, y0), ring[:, 1]])
        top = np.column_stack([ring[:, 0], np.full(segments, y1), ring[:, 1]])
        verts = np.vstack([bottom, top, [[cx, y0, cz], [cx, y1, cz]]])
        faces = []
        cb, ct = 2 * segments, 2 * segments + 1
        for i in range(segments):
            j = (i + 1) % segments
            faces += [[i, j, segments + j], [i, segments + j, segments + i]]
            faces += [[cb, j, i], [ct, segments + i, segments + j]]
        self.add_triangles(verts, faces, cls, material, color)

    def add_quad(
        self,
        corners: np.ndarray,
        cls: SemanticClass,
        material: Material = Material.MATTE,
        color: tuple[int, int, int] = (200, 200, 200),
        texture: int = -1,
        uv: np.ndarray | None = None,
    ) -> None:
        """One planar quad (4 corners counter-clockwise from the side it faces)."""
        self.add_triangles(corners, [[0, 1, 2], [0, 2, 3]], cls, material, color, uv, texture)

    def build(self, meta: SceneMeta) -> Scene:
        if not self._faces:
            raise ValueError(f"scene {meta.name!r}: nothing was added to the builder")
        has_tex = any((t >= 0).any() for t in self._tex)
        return Scene(
            vertices=np.vstack(self._verts),
            faces=np.vstack(self._faces),
            face_class=np.concatenate(self._cls),
            face_material=np.concatenate(self._mat),
            vertex_colors=np.vstack(self._col),
            meta=meta,
            uv=np.vstack(self._uv) if has_tex else None,
            textures=list(self.textures),
            face_texture=np.concatenate(self._tex),
        )


def box_room(
    size: tuple[float, float] = (4.0, 3.0),
    height: float = 2.5,
    wall: float = 0.1,
    name: str = "box_room",
) -> MeshBuilder:
    """A closed rectangular room with its floor's corner at the origin: x in [0, size[0]],
    z in [0, size[1]], floor at y = 0. The inner faces of the walls are at the bounds.
    Tests and examples add furniture to the returned builder.
    """
    sx, sz = size
    b = MeshBuilder()
    b.add_box((0, -0.05, 0), (sx, 0.0, sz), SemanticClass.FLOOR, color=(200, 190, 170))
    b.add_box((0, height, 0), (sx, height + 0.05, sz), SemanticClass.CEILING, color=(240, 240, 240))
    wc = (180, 180, 190)
    b.add_box((-wall, 0, -wall), (0, height, sz + wall), SemanticClass.WALL, color=wc)
    b.add_box((sx, 0, -wall), (sx + wall, height, sz + wall), SemanticClass.WALL, color=wc)
    b.add_box((0, 0, -wall), (sx, height, 0), SemanticClass.WALL, color=wc)
    b.add_box((0, 0, sz), (sx, height, sz + wall), SemanticClass.WALL, color=wc)
    return b
