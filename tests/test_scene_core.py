"""The Scene's own checks and the shared building blocks (the mesh builder)."""

import numpy as np
import pytest

from hybridnav.scenes.primitives import MeshBuilder, box_room
from hybridnav.scenes.scene import Material, Scene, SceneMeta, SemanticClass


def test_box_faces_point_outwards():
    b = MeshBuilder()
    b.add_box((0, 0, 0), (1, 2, 3), SemanticClass.CABINET)
    s = b.build(SceneMeta("box"))
    centre = np.array([0.5, 1.0, 1.5])
    tri_centres = s.vertices[s.faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", s.face_normals(), tri_centres - centre) > 0)
    assert np.isclose(s.face_areas().sum(), 2 * (1 * 2 + 2 * 3 + 1 * 3))


def test_box_room_labels_and_bounds():
    s = box_room((4.0, 3.0), height=2.5).build(SceneMeta("room"))
    hist = s.class_histogram()
    assert set(hist) == {"floor", "wall", "ceiling"}
    assert np.allclose(s.bounds[0], [-0.1, -0.05, -0.1]) and np.allclose(s.bounds[1, 1], 2.55)


def test_scene_rejects_inconsistent_arrays():
    b = MeshBuilder()
    b.add_box((0, 0, 0), (1, 1, 1), SemanticClass.TABLE, Material.DARK)
    s = b.build(SceneMeta("ok"))
    with pytest.raises(ValueError, match="face indices"):
        Scene(s.vertices, s.faces + 100, s.face_class, s.face_material, s.vertex_colors,
              SceneMeta("bad"))
    with pytest.raises(ValueError, match="NaN"):
        v = s.vertices.copy()
        v[0, 0] = np.nan
        Scene(v, s.faces, s.face_class, s.face_material, s.vertex_colors, SceneMeta("nan"))
    with pytest.raises(ValueError, match="face_class"):
        Scene(s.vertices, s.faces, s.face_class[:-1], s.face_material, s.vertex_colors,
              SceneMeta("short"))
    with pytest.raises(ValueError, match="box with non-positive size"):
        b.add_box((0, 0, 0), (1, 0, 1), SemanticClass.TABLE)
