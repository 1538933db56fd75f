"""Scene files and scan loaders: real files written to tmp_path, read back through trimesh
or our own reader, compared array by array."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import trimesh
from PIL import Image

from hybridnav.scenes.loaders import (
    SCENE_EXTENSIONS,
    SceneFileError,
    load_scene,
    save_scene,
    sidecar_path,
)
from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import Material, Scene, SceneMeta, SemanticClass


def _labelled_scene() -> Scene:
    rng = np.random.default_rng(7)
    b = box_room(size=(4.0, 3.0), name="rt")
    planks = b.add_texture(rng.integers(0, 256, (8, 16, 3), dtype=np.uint8))
    tiles = b.add_texture(rng.integers(0, 256, (5, 3, 3), dtype=np.uint8))
    b.add_box(
        (0.5, 0.0, 0.5),
        (3.5, 0.01, 2.5),
        SemanticClass.CARPET,
        Material.TEXTURED_FLOOR,
        texture=planks,
        uv_scale=0.5,
    )
    b.add_box((1, 0, 1), (2, 0.7, 2), SemanticClass.TABLE, Material.DARK, color=(10, 20, 30))
    b.add_box(
        (3.0, 0, 1),
        (3.05, 2, 2),
        SemanticClass.GLASS_PARTITION,
        Material.GLASS,
        color=(100, 200, 250),
    )
    b.add_cylinder((0.5, 2.5), 0.0, 0.45, 0.2, SemanticClass.CHAIR, color=(230, 170, 30))
    # same class as the room's walls again, interleaved: groups are not contiguous
    b.add_box((0.2, 0, 0.2), (0.4, 1.0, 0.4), SemanticClass.WALL, color=(1, 2, 3))
    b.add_box(
        (2.5, 0, 0.2),
        (3.0, 0.5, 0.6),
        SemanticClass.CLUTTER,
        texture=tiles,
        yaw=0.3,
        color=(250, 240, 230),
    )
    return b.build(SceneMeta("rt", seed=42, split="val", extra={"rooms": 1, "tag": ["a", "b"]}))


def _point_set(points: np.ndarray, decimals: int = 5) -> set[tuple[float, ...]]:
    """Order-free set of points, rounded so float32 and float64 copies compare equal."""
    return {tuple(p) for p in np.round(np.asarray(points, np.float64), decimals).tolist()}


def _triangle_set(scene: Scene, decimals: int = 5) -> set[tuple]:
    """Order-free description of a mesh: each face's rounded corner positions."""
    tri = np.round(scene.vertices[scene.faces].astype(np.float64), decimals).tolist()
    return {tuple(map(tuple, t)) for t in tri}


# -- our own format ------------------------------------------------------------------------
def test_round_trip_restores_every_array_exactly(tmp_path):
    scene = _labelled_scene()
    path = save_scene(scene, tmp_path / "rt.glb")
    assert path == tmp_path / "rt.glb"
    assert sidecar_path(path).is_file()
    assert sorted(os.listdir(tmp_path)) == ["rt.glb", "rt.scene.json"]  # no temp files left
    back = load_scene(path)
    for key in ("vertices", "faces", "face_class", "face_material", "vertex_colors", "uv"):
        got, want = getattr(back, key), getattr(scene, key)
        assert got.dtype == want.dtype, key
        np.testing.assert_array_equal(got, want, err_msg=key)
    np.testing.assert_array_equal(back.face_texture, scene.face_texture)
    assert len(back.textures) == 2
    for got, want in zip(back.textures, scene.textures, strict=True):
        np.testing.assert_array_equal(got, want)
    assert back.meta == scene.meta
    np.testing.assert_array_equal(back.bounds, scene.bounds)

    # saving again replaces both files in place, byte for byte the same (deterministic)
    first = path.read_bytes(), sidecar_path(path).read_bytes()
    save_scene(back, path)
    assert (path.read_bytes(), sidecar_path(path).read_bytes()) == first
    assert sorted(os.listdir(tmp_path)) == ["rt.glb", "rt.scene.json"]


def test_round_trip_of_untextured_scene_and_path_without_suffix(tmp_path):
    scene = box_room().build(SceneMeta("plain", seed=1, extra={"n": np.int64(3)}))
    path = save_scene(scene, tmp_path / "plain")
    assert path.name == "plain.glb"
    back = load_scene(path, name="renamed")
    assert back.uv is None and back.textures == []
    np.testing.assert_array_equal(back.vertices, scene.vertices)
    np.testing.assert_array_equal(back.faces, scene.faces)
    assert back.meta.name == "renamed" and back.meta.extra == {"n": 3}


def test_sidecar_is_readable_and_names_groups(tmp_path):
    scene = _labelled_scene()
    info = json.loads(sidecar_path(save_scene(scene, tmp_path / "rt.glb")).read_text())
    assert info["classes"][int(SemanticClass.CARPET)] == "carpet"
    assert info["materials"][int(Material.GLASS)] == "glass"
    names = [g["name"] for g in info["groups"]]
    assert "carpet__textured_floor__t0" in names and "glass_partition__glass" in names
    assert sum(g["faces"] for g in info["groups"]) == scene.n_faces
    np.testing.assert_allclose(info["bounds"], scene.bounds)


def test_our_glb_opens_in_trimesh_as_named_parts(tmp_path):
    """What a glTF viewer sees: one part per group, the right faces, colours and texture."""
    scene = _labelled_scene()
    path = save_scene(scene, tmp_path / "rt.glb")
    viewed = trimesh.load(path, force="scene", process=False)
    info = json.loads(sidecar_path(path).read_text())
    assert sorted(viewed.geometry) == sorted(g["name"] for g in info["groups"])
    table = viewed.geometry["table__dark"]
    assert len(table.faces) == int((scene.face_class == SemanticClass.TABLE).sum())
    used = np.unique(table.faces)
    colours = np.asarray(table.visual.vertex_attributes["color"])[used, :3]
    assert (colours == (10, 20, 30)).all()
    carpet = viewed.geometry["carpet__textured_floor__t0"]
    np.testing.assert_array_equal(
        np.asarray(carpet.visual.material.baseColorTexture.convert("RGB")), scene.textures[0]
    )


def test_our_glb_without_sidecar_loads_as_unlabelled_scan(tmp_path):
    scene = _labelled_scene()
    path = save_scene(scene, tmp_path / "rt.glb")
    sidecar_path(path).unlink()
    scan = load_scene(path)
    assert scan.n_faces == scene.n_faces
    assert _triangle_set(scan) == _triangle_set(scene)
    assert (scan.face_class == SemanticClass.UNKNOWN).all()
    assert (scan.face_material == Material.MATTE).all()
    assert len(scan.textures) == 2
    for tex in scene.textures:
        assert any(t.shape == tex.shape and np.array_equal(t, tex) for t in scan.textures)


# -- files written by other tools ------------------------------------------------------------
def _foreign_glb(path):
    """A box with vertex colours under a translating node and a textured quad, by trimesh."""
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    box.visual.vertex_colors = np.tile([10, 20, 30, 255], (len(box.vertices), 1))
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (4, 6, 3), dtype=np.uint8)
    quad = trimesh.Trimesh(
        vertices=[[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]],
        faces=[[0, 2, 1], [0, 3, 2]],
        process=False,
    )
    quad.visual = trimesh.visual.TextureVisuals(
        uv=[[0, 0], [1, 0], [1, 1], [0, 1]],
        material=trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(image)),
    )
    sc = trimesh.Scene()
    sc.add_geometry(
        box, node_name="box", transform=trimesh.transformations.translation_matrix([5, 0, 0])
    )  # noqa: E501
    sc.add_geometry(quad, node_name="quad")
    sc.export(path)
    return box, quad, image


def test_glb_written_by_another_tool_loads(tmp_path):
    path = tmp_path / "other.glb"
    box, quad, image = _foreign_glb(path)
    scene = load_scene(path)
    assert scene.n_faces == len(box.faces) + len(quad.faces)
    want = np.vstack([box.vertices + [5, 0, 0], quad.vertices])
    assert _point_set(scene.vertices) == _point_set(want)
    assert (scene.face_class == SemanticClass.UNKNOWN).all()
    assert (scene.face_material == Material.MATTE).all()
    assert len(scene.textures) == 1
    np.testing.assert_array_equal(scene.textures[0], image)
    textured = scene.face_texture == 0
    assert textured.sum() == 2
    # box faces keep their colour, quad faces keep uv (trimesh's v up -> glTF's v down)
    box_faces = scene.faces[~textured]
    assert (scene.vertex_colors[box_faces] == (10, 20, 30)).all()
    origin = np.flatnonzero(np.all(scene.vertices == 0, axis=1))
    assert len(origin) == 1
    np.testing.assert_allclose(scene.uv[origin[0]], [0.0, 1.0], atol=1e-6)
    assert scene.meta.name == "other" and scene.meta.extra["dropped_degenerate_faces"] == 0


def test_gltf_with_external_buffer_and_image_loads(tmp_path):
    box, quad, image = _foreign_glb(tmp_path / "ref.glb")
    files = trimesh.load(tmp_path / "ref.glb", force="scene").export(file_type="gltf")
    for fname, data in files.items():
        (tmp_path / fname).write_bytes(data)
    gltf = tmp_path / "model.gltf"
    assert gltf.is_file() and len(files) > 1  # JSON plus separate buffer/image files
    scene = load_scene(gltf)
    assert scene.n_faces == len(box.faces) + len(quad.faces)
    np.testing.assert_array_equal(scene.textures[0], image)
    # without its buffer file the .gltf cannot be read: a clear error, not a stack trace
    for fname in files:
        if fname != "model.gltf":
            (tmp_path / fname).unlink()
    _expect_error(gltf, "missing")


def test_ply_with_vertex_colours_and_z_up_rotation(tmp_path):
    # z-up scan: a floor slab at z in [0, 0.1] and a tall box standing on it
    floor = trimesh.creation.box(bounds=[[0, 0, -0.1], [4, 3, 0]])
    pillar = trimesh.creation.box(bounds=[[1, 1, 0], [1.5, 1.5, 2.0]])
    mesh = trimesh.util.concatenate([floor, pillar])
    mesh.visual.vertex_colors = np.tile([200, 100, 50, 255], (len(mesh.vertices), 1))
    path = tmp_path / "scan.ply"
    mesh.export(path)

    as_is = load_scene(path)
    np.testing.assert_allclose(as_is.bounds, mesh.bounds, atol=1e-6)
    assert (as_is.vertex_colors == (200, 100, 50)).all()

    rotated = load_scene(path, up="z")
    x, y, z = mesh.vertices.T
    want = np.column_stack([x, z, -y])
    assert _point_set(rotated.vertices) == _point_set(want)
    # the floor's top is now at y = 0, the pillar rises along +y
    top = rotated.face_normals()[:, 1] > 0.99
    heights = np.unique(np.round(rotated.vertices[rotated.faces[top]][..., 1], 5))
    np.testing.assert_allclose(heights, [0.0, 2.0], atol=1e-6)
    assert rotated.bounds[1, 1] == pytest.approx(2.0)
    # a proper rotation keeps the outward normals outward
    centre = rotated.vertices[rotated.faces].mean(axis=1) - rotated.vertices.mean(axis=0)
    assert (np.einsum("ij,ij->i", rotated.face_normals(), centre) > -1e-9).mean() > 0.5


def test_obj_with_texture_loads(tmp_path):
    rng = np.random.default_rng(5)
    image = rng.integers(0, 256, (6, 4, 3), dtype=np.uint8)
    quad = trimesh.Trimesh(
        vertices=[[0, 0, 0], [2, 0, 0], [2, 0, 2], [0, 0, 2]], faces=[[0, 2, 1], [0, 3, 2]]
    )
    quad.visual = trimesh.visual.TextureVisuals(
        uv=[[0, 0], [1, 0], [1, 1], [0, 1]], image=Image.fromarray(image)
    )
    path = tmp_path / "room.obj"
    quad.export(path)
    scene = load_scene(path)
    assert scene.n_faces == 2
    np.testing.assert_array_equal(scene.textures[0], image)
    assert (scene.face_texture == 0).all()
    assert _point_set(scene.vertices) == _point_set(quad.vertices)


def test_untextured_obj_gets_neutral_colour_and_mirror_node_keeps_winding(tmp_path):
    box = trimesh.creation.box(extents=(1, 1, 1))
    path = tmp_path / "plain.obj"
    box.export(path, include_color=False, include_texture=False)
    scene = load_scene(path)
    assert scene.n_faces == 12 and scene.uv is None
    assert len(np.unique(scene.vertex_colors, axis=0)) == 1

    red = box.copy()
    red.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(baseColorFactor=[255, 0, 0, 255])
    )
    red.export(tmp_path / "red.glb")
    assert (load_scene(tmp_path / "red.glb").vertex_colors == (255, 0, 0)).all()

    mirrored = trimesh.Scene()
    mirrored.add_geometry(box, node_name="m", transform=np.diag([-1.0, 1.0, 1.0, 1.0]))
    mpath = tmp_path / "mirror.glb"
    mirrored.export(mpath)
    m = load_scene(mpath)
    centre = m.vertices[m.faces].mean(axis=1) - m.vertices.mean(axis=0)
    assert (np.einsum("ij,ij->i", m.face_normals(), centre) > 0).all()


def test_face_colours_and_degenerate_faces(tmp_path):
    verts = np.array(
        [[0, 0, 0], [1, 0, 0], [0, 0, 1], [1, 0, 1], [2, 0, 0], [3, 0, 0]], dtype=float
    )
    # the last face is collinear: zero area, dropped and counted
    faces = np.array([[0, 2, 1], [1, 2, 3], [1, 4, 5]])
    mesh = trimesh.Trimesh(verts, faces, process=False)
    mesh.visual.face_colors = [[255, 0, 0, 255], [0, 255, 0, 255], [0, 0, 255, 255]]
    path = tmp_path / "fc.ply"
    mesh.export(path)
    scene = load_scene(path)
    assert scene.n_faces == 2
    assert scene.meta.extra["dropped_degenerate_faces"] == 1
    assert (scene.face_areas() > 0).all()
    colours = {tuple(c) for c in scene.vertex_colors[scene.faces].reshape(-1, 3)}
    assert colours == {(255, 0, 0), (0, 255, 0)}


# -- bad input -------------------------------------------------------------------------------
def _expect_error(path, *fragments, **kwargs):
    with pytest.raises(SceneFileError) as info:
        load_scene(path, **kwargs)
    msg = str(info.value)
    assert os.path.basename(str(path)) in msg, msg
    for f in fragments:
        assert f in msg, msg
    return msg


def test_missing_file_and_unknown_extension(tmp_path):
    _expect_error(tmp_path / "nope.glb", "no such file", ".ply")
    bad = tmp_path / "scene.fbx"
    bad.write_bytes(b"x")
    _expect_error(bad, "unsupported", *SCENE_EXTENSIONS)
    _expect_error(tmp_path, "not a file")


def test_invalid_up(tmp_path):
    path = save_scene(box_room().build(SceneMeta("u")), tmp_path / "u.glb")
    _expect_error(path, "up='y'", up="x")


@pytest.mark.parametrize("ext", [".glb", ".ply", ".obj"])
def test_random_bytes_are_rejected(tmp_path, ext):
    path = tmp_path / f"junk{ext}"
    path.write_bytes(np.random.default_rng(0).bytes(600))
    _expect_error(path)


def test_truncated_files_are_rejected(tmp_path):
    box = trimesh.creation.box()
    for name, kw in (("bin.ply", {}), ("ascii.ply", {"encoding": "ascii"}), ("t.glb", {})):
        full = tmp_path / f"full_{name}"
        box.export(full, **kw)
        data = full.read_bytes()
        cut = tmp_path / name
        cut.write_bytes(data[: len(data) // 2])
        _expect_error(cut)
    ours = save_scene(_labelled_scene(), tmp_path / "ours.glb")
    data = ours.read_bytes()
    ours.write_bytes(data[: len(data) - 100])
    _expect_error(ours, "truncated")


def test_empty_degenerate_and_nan_meshes_are_rejected(tmp_path):
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    _expect_error(empty, "no triangles")
    points = tmp_path / "points.ply"
    points.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
    )
    _expect_error(points, "no triangles")
    flat = tmp_path / "flat.obj"
    flat.write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 3 2 1\n")
    _expect_error(flat, "zero area")
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")
    _expect_error(nan, "NaN")


def test_sidecar_problems_are_reported(tmp_path):
    scene = _labelled_scene()
    path = save_scene(scene, tmp_path / "rt.glb")
    side = sidecar_path(path)
    good = side.read_text()

    side.write_text(good[: len(good) // 2])
    _expect_error(path, "not valid JSON", side.name)

    info = json.loads(good)
    info["groups"][0]["faces"] += 2
    side.write_text(json.dumps(info))
    _expect_error(path, "does not match")

    info = json.loads(good)
    info["groups"][1]["name"] = "sofa__matte"
    side.write_text(json.dumps(info))
    _expect_error(path, "sofa__matte")

    info = json.loads(good)
    info["classes"][int(SemanticClass.TABLE)] = "hovercraft"
    side.write_text(json.dumps(info))
    _expect_error(path, "'hovercraft'", "upgrade")

    side.write_text(json.dumps({"episodes": []}))
    _expect_error(path, "not a hybridnav-scene sidecar")

    info = json.loads(good)
    del info["face_order"]
    side.write_text(json.dumps(info))
    _expect_error(path, "face_order")

    info = json.loads(good)
    info["version"] = 99
    side.write_text(json.dumps(info))
    _expect_error(path, "upgrade")

    # the glb replaced by another scene: counts disagree
    side.write_text(good)
    save_scene(box_room().build(SceneMeta("other")), tmp_path / "other.glb")
    os.replace(tmp_path / "other.glb", path)
    _expect_error(path, "does not match")


def test_save_rejects_bad_targets(tmp_path):
    scene = box_room().build(SceneMeta("s", extra={"obj": object()}))
    with pytest.raises(SceneFileError, match="s.obj"):
        save_scene(scene, tmp_path / "s.obj")
    with pytest.raises(SceneFileError, match="missing_dir"):
        save_scene(scene, tmp_path / "missing_dir" / "s.glb")
    with pytest.raises(SceneFileError, match="JSON"):
        save_scene(scene, tmp_path / "s.glb")
    assert os.listdir(tmp_path) == []


def _basisu_glb(path):
    """A textured quad as HM3D ships it: its image KTX2 (KHR_texture_basisu), which no
    decoder here reads. Built by exporting a PNG-textured quad and swapping the image."""
    import json
    import struct

    img = (np.random.default_rng(0).random((8, 8, 3)) * 255).astype(np.uint8)
    quad = trimesh.Trimesh(vertices=[[0, 0, 0], [2, 0, 0], [2, 0, 2], [0, 0, 2]],
                           faces=[[0, 2, 1], [0, 3, 2]])  # fmt: skip
    quad.visual = trimesh.visual.TextureVisuals(
        uv=[[0, 0], [1, 0], [1, 1], [0, 1]], image=Image.fromarray(img)
    )
    data = quad.export(file_type="glb")
    jlen = struct.unpack_from("<I", data, 12)[0]
    gltf = json.loads(data[20 : 20 + jlen])
    blen = struct.unpack_from("<I", data, 20 + jlen)[0]
    binary = bytearray(data[28 + jlen : 28 + jlen + blen])
    view = gltf["bufferViews"][gltf["images"][0]["bufferView"]]
    o, n = view.get("byteOffset", 0), view["byteLength"]
    binary[o : o + n] = (b"\xabKTX 20\xbb\r\n\x1a\n" + bytes(n))[:n]
    gltf["images"][0]["mimeType"] = "image/ktx2"
    for t in gltf["textures"]:
        t["extensions"] = {"KHR_texture_basisu": {"source": t.pop("source")}}
    gltf["extensionsUsed"] = [*gltf.get("extensionsUsed", []), "KHR_texture_basisu"]
    js = json.dumps(gltf).encode()
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    head = struct.pack("<III", 0x46546C67, 2, total) + struct.pack("<II", len(js), 0x4E4F534A)
    path.write_bytes(head + js + struct.pack("<II", len(binary), 0x004E4942) + binary)
    return path


def test_ktx2_textures_fall_back_to_colours_with_one_warning(tmp_path, capsys):
    from hybridnav.cli import main
    from hybridnav.scenes.loaders import SceneFileWarning

    path = _basisu_glb(tmp_path / "hm3d_like.glb")
    with pytest.warns(SceneFileWarning, match=r"hm3d_like\.glb: 1 of its textures are KTX2"):
        scene = load_scene(path)
    assert scene.n_faces == 2 and scene.textures == [] and scene.uv is None
    assert len(np.unique(scene.vertex_colors, axis=0)) == 1  # one flat colour, no texture
    assert main(["scenes", "show", str(path), "--out", str(tmp_path / "t.png")]) == 0
    err = capsys.readouterr().err.splitlines()
    warn = [e for e in err if e.startswith("hybridnav: warning:")]
    assert len(warn) == 1 and "hm3d_like.glb" in warn[0] and "Traceback" not in "".join(err)
