"""The renderer's mirrors, hidden and phantom faces, and glossy floors (with the IR sensor
stage's glossy dropout), on small real scenes rendered with real OpenGL (EGL), against
hand-worked optical paths and an independent one-bounce ray caster (Embree via trimesh)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import Material, Scene, SceneMeta, SemanticClass
from hybridnav.sim import render as render_module
from hybridnav.sim.noise import GLOSSY_ANGLES, SensorMaterials, apply_materials
from hybridnav.sim.render import MIRROR_REFLECTANCE, CameraSpec, Renderer, RendererUnavailable

ALL = ("rgb", "depth", "depth_opaque", "semantic", "material")
BOX_COLOR = (250, 30, 30)
HIDDEN_ROOM_COLOR = (30, 250, 30)
CAM = CameraSpec.preset("locobot")
EYE = np.array([2.0, 1.2, 2.02])  # 2 m in front of the mirror's face, looking at it (-z)


def _make(scene: Scene, camera: CameraSpec = CAM, **kwargs) -> Renderer:
    r = Renderer(camera, **kwargs)
    r.set_scene(scene)
    try:
        r.gl_renderer  # noqa: B018 - creates the context
    except RendererUnavailable as e:  # pragma: no cover - depends on the machine
        pytest.skip(f"no EGL context here: {e}")
    return r


def _mirror_room(mirror: Material = Material.MIRROR, back_mirror: bool = False,
                 glass: bool = False, generated: bool = False) -> Scene:  # fmt: skip
    """A 4 x 4 m room; a mirror 2 x 1.5 m on the z = 0 wall, as the generator builds one: a
    2 cm box whose front face (z = 0.02, facing the room) is the mirror, the rest a dark
    grey frame; a red box 1 m in front of the mirror, off to the side (out of the view from
    `EYE`); behind the wall, a green room the mirror must not show. `back_mirror`: a second
    mirror on the z = 4 wall, facing the first. `glass`: a pane between the eye and the
    mirror, over its left half."""
    b = box_room(size=(4.0, 4.0), height=2.5)
    b.add_box((1.0, 0.5, 0.0), (3.0, 2.0, 0.02), SemanticClass.WALL, color=(60, 60, 60),
              skip=("+z",))  # fmt: skip
    b.add_quad(
        np.array([[1.0, 0.5, 0.02], [3.0, 0.5, 0.02], [3.0, 2.0, 0.02], [1.0, 2.0, 0.02]]),
        SemanticClass.WALL,
        mirror,
        color=(90, 90, 90),
    )
    if back_mirror:
        b.add_quad(  # facing -z, into the room
            np.array([[3.0, 0.6, 3.98], [1.0, 0.6, 3.98], [1.0, 1.9, 3.98], [3.0, 1.9, 3.98]]),
            SemanticClass.WALL,
            Material.MIRROR,
            color=(120, 100, 80),
        )
    b.add_box((2.7, 1.0, 1.02), (2.9, 1.4, 1.22), SemanticClass.CHAIR, color=BOX_COLOR)
    b.add_box((0.0, 0.0, -1.5), (4.0, 2.5, -0.5), SemanticClass.CLUTTER, color=HIDDEN_ROOM_COLOR)
    if glass:
        b.add_quad(
            np.array([[0.5, 0.1, 1.5], [2.0, 0.1, 1.5], [2.0, 2.4, 1.5], [0.5, 2.4, 1.5]]),
            SemanticClass.WINDOW,
            Material.GLASS,
            color=(150, 210, 230),
        )
    extra = {"generator": "hybridnav.procedural/1"} if generated else {}
    return b.build(SceneMeta("mirror_room", extra=extra))


def _pixel(camera: CameraSpec, x: float, y: float, z: float) -> tuple[int, int]:
    """(row, column) of the camera-frame point (x right, y up, z < 0 ahead)."""
    fx, fy, cx, cy = camera.intrinsics()
    return int(cy - fy * y / -z), int(cx + fx * x / -z)


def _is_colour(rgb: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:
    """Pixels whose colour is `colour` times some shade (the dominant channel's pattern)."""
    c = np.asarray(colour, float)
    px = rgb.astype(float)
    scale = px.max(axis=-1, keepdims=True) / c.max()
    return (np.abs(px - scale * c).max(axis=-1) < 12) & (px.max(axis=-1) > 40)


# -- mirrors: hand-worked optical paths --------------------------------------------------------
def test_a_mirror_shows_the_reflected_box_at_the_optical_path_depth() -> None:
    """The box is 1 m in front of the mirror and the mirror 2 m from the eye: its reflection
    is 3 m away along the optical axis, 0.8 m to the right, in the box's colour."""
    scene = _mirror_room()
    with _make(_mirror_room(Material.MATTE)) as r:
        plain = r.render(EYE, 0.0, outputs=ALL)
    assert not _is_colour(plain.rgb, BOX_COLOR).any()  # not in view directly
    with _make(scene) as r:
        f = r.render(EYE, 0.0, outputs=ALL)
    row, col = _pixel(CAM, 0.8, 0.0, -3.0)  # the reflected face's centre
    patch = (slice(row - 3, row + 4), slice(col - 3, col + 4))
    np.testing.assert_allclose(f.depth[patch], 3.0, atol=1e-3)
    np.testing.assert_array_equal(f.depth_opaque, f.depth)  # no glass
    # the colour of the face that looks at the mirror (-z), as lit, times the reflectance
    face = next(
        i for i in np.flatnonzero(scene.face_class == SemanticClass.CHAIR)
        if scene.face_normals()[i] @ (0, 0, -1) > 0.99
    )  # fmt: skip
    shade = render_module._face_shade(scene.vertices, scene.faces[face : face + 1])[0]
    want = np.asarray(BOX_COLOR) / 255 * shade * MIRROR_REFLECTANCE * 255
    assert np.abs(f.rgb[patch].reshape(-1, 3) - want).max() <= 2
    # the pixels of the mirror keep the mirror's ids
    assert f.material[row, col] == Material.MIRROR and f.semantic[row, col] == SemanticClass.WALL
    # straight ahead: the mirror 2 m away, then the wall behind the eye, 3.98 m back
    np.testing.assert_allclose(f.depth[58:62, 78:82], 2.0 + 3.98, atol=1e-3)


def test_a_mirror_is_free_space_behind_it_and_shows_nothing_behind_its_wall() -> None:
    """Every mirror pixel's depth lies beyond the mirror's plane along its ray (a map built
    from depth sees free space there), and the room behind the wall never shows."""
    rng = np.random.default_rng(0)
    seen = 0
    with _make(_mirror_room()) as r:
        for _ in range(12):
            eye = np.array([rng.uniform(0.5, 3.5), rng.uniform(0.5, 1.8), rng.uniform(1.0, 3.8)])
            yaw = math.atan2(-(2.0 - eye[0]), -(0.0 - eye[2])) + rng.uniform(-0.3, 0.3)
            pitch = float(rng.uniform(-0.2, 0.2))
            f = r.render(eye, yaw, pitch, outputs=ALL)
            mirror = f.material == Material.MIRROR
            seen += int(mirror.sum())
            dirs = CAM.pixel_rays() @ _camera_to_world(yaw, pitch).T  # unit optical part
            with np.errstate(divide="ignore"):
                plane = (0.02 - eye[2]) / dirs[..., 2]  # optical depth of the mirror's plane
            assert np.all(f.depth[mirror] > plane[mirror] + 1e-3)
            assert (f.depth[mirror] > plane[mirror] + 0.05).mean() > 0.99
            assert not _is_colour(f.rgb, HIDDEN_ROOM_COLOR).any()
            assert np.all(f.semantic[mirror] == SemanticClass.WALL)
    assert seen > 20000


def _camera_to_world(yaw: float, pitch: float) -> np.ndarray:
    """Columns: right, up, back (camera +x, +y, +z) in the world, worked out directly."""
    fwd = np.array(
        [-math.sin(yaw) * math.cos(pitch), math.sin(pitch), -math.cos(yaw) * math.cos(pitch)]
    )
    right = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
    return np.stack([right, np.cross(right, fwd), -fwd], axis=1)


def _one_bounce(scene: Scene, camera: CameraSpec, eye, yaw: float, pitch: float) -> np.ndarray:
    """Optical-axis depth of the optical path, by ray casting: the first drawn (not hidden)
    face; on the front of a mirror face, plus the reflected ray's first face other than the
    mirror's plane's (one bounce: the reflected ray runs on the mirror's side of the plane).
    0 where a ray hits nothing."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    drawn = np.flatnonzero(scene.face_material != Material.HIDDEN)
    normals = scene.face_normals()
    dirs = camera.pixel_rays().reshape(-1, 3) @ _camera_to_world(yaw, pitch).T
    unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.tile(np.asarray(eye, float), (len(dirs), 1))

    def cast(faces: np.ndarray, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mesh = trimesh.Trimesh(scene.vertices, scene.faces[faces], process=False)
        tri = RayMeshIntersector(mesh).intersects_first(o, d)
        t = np.full(len(o), np.inf)
        hit = tri >= 0
        v = scene.vertices[scene.faces[faces[tri[hit]]]].astype(np.float64)
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        t[hit] = np.einsum("ij,ij->i", n, v[:, 0] - o[hit]) / np.einsum("ij,ij->i", n, d[hit])
        return t, np.where(hit, faces[np.maximum(tri, 0)], -1)

    t, face = cast(drawn, origins, unit)
    total = t.copy()
    mirror = (face >= 0) & (scene.face_material[np.maximum(face, 0)] == Material.MIRROR)
    mirror &= np.einsum("ij,ij->i", unit, normals[np.maximum(face, 0)]) < 0  # its front
    planes = {}
    for i in np.flatnonzero(mirror):
        n = normals[face[i]]
        d = float(n @ scene.vertices[scene.faces[face[i], 0]])
        planes.setdefault((tuple(np.round(n, 4)), round(d, 4)), []).append(i)
    for (n, d), pix in planes.items():
        n, pix = np.array(n), np.array(pix)
        v = scene.vertices[scene.faces[drawn]].astype(np.float64)
        others = drawn[~(np.abs(v @ n - d) < 1e-4).all(axis=1)]
        hit = origins[pix] + t[pix, None] * unit[pix]
        out = unit[pix] - 2 * (unit[pix] @ n)[:, None] * n
        s, _ = cast(others, hit, out)
        total[pix] = t[pix] + s
    depth = np.where(np.isfinite(total), total / np.linalg.norm(dirs, axis=1), 0.0)
    return depth.reshape(camera.height, camera.width)


@pytest.mark.parametrize("cull", [False, True])
def test_mirror_depth_agrees_with_a_one_bounce_ray_caster(cull: bool) -> None:
    """Random views at the mirrors of a room with two facing mirrors (a mirror seen in a
    mirror shows as a plain surface: one bounce), with and without back-face culling."""
    scene = _mirror_room(back_mirror=True, generated=True)
    rng = np.random.default_rng(3)
    mirror_px = 0
    with _make(scene, cull_back_faces=cull) as r:
        assert r.culls_back_faces is cull
        for k in range(8):
            eye = np.array([rng.uniform(0.5, 3.5), rng.uniform(0.6, 1.8), rng.uniform(0.8, 3.5)])
            tz = 0.0 if k % 2 == 0 else 4.0
            yaw = math.atan2(-(2.0 - eye[0]), -(tz - eye[2])) + rng.uniform(-0.3, 0.3)
            pitch = float(rng.uniform(-0.3, 0.2))
            f = r.render(eye, yaw, pitch, outputs=ALL)
            want = _one_bounce(scene, CAM, eye, yaw, pitch)
            ok = np.abs(f.depth - want) < 0.01
            assert ok.mean() >= 0.99, (k, ok.mean())
            mirror_px += int((f.material == Material.MIRROR).sum())
    assert mirror_px > 30000


def test_a_mirror_seen_in_a_mirror_shows_its_frame_colour() -> None:
    scene = _mirror_room(back_mirror=True)
    with _make(scene) as r:
        f = r.render(EYE, 0.0, outputs=ALL)
    # straight ahead: the back mirror (z = 3.98) seen in the front one, 2 + 3.96 m away
    c = (slice(56, 64), slice(76, 84))
    np.testing.assert_allclose(f.depth[c], 2.0 + 3.96, atol=1e-3)
    face = int(np.flatnonzero(scene.face_material == Material.MIRROR)[-1])
    shade = render_module._face_shade(scene.vertices, scene.faces[face : face + 1])[0]
    want = np.array([120, 100, 80]) / 255 * shade * MIRROR_REFLECTANCE * 255
    assert np.abs(f.rgb[c].reshape(-1, 3) - want).max() <= 2


def test_glass_in_front_of_a_mirror_blends_over_the_reflection() -> None:
    with _make(_mirror_room(glass=True)) as r:
        f = r.render(EYE, 0.0, outputs=ALL)
        s = r.render(EYE, 0.0, outputs=("rgb", "sensor"))
    with _make(_mirror_room()) as r:
        bare = r.render(EYE, 0.0, outputs=ALL)
    pane = f.material == Material.GLASS  # x 0.5..2 at z = 1.5: the left half of the view
    assert pane[:, :70].mean() > 0.9 and not pane[:, 90:].any()
    assert np.abs(f.depth[20:100, 10:60] - 0.52).max() < 0.01  # the pane, 0.52 m ahead
    # behind it, the reflection as without the pane
    np.testing.assert_array_equal(f.depth_opaque[pane], bare.depth[pane])
    np.testing.assert_array_equal(np.abs(s.sensor), f.depth_opaque)
    np.testing.assert_array_equal(s.rgb, f.rgb)
    assert np.all((s.sensor_alpha[pane] > 0) & (s.sensor_alpha[pane] < 254))
    model = SensorMaterials(dark_dropout=0.5, glass_dropout=0.3)
    want = apply_materials(f.depth, f.depth_opaque, f.material, np.random.default_rng(2), 0.5, 0.3)
    assert model(s.sensor, s.sensor_alpha, np.random.default_rng(2)).tobytes() == want.tobytes()
    # the right half is the reflection alone, unchanged by the pane's presence
    np.testing.assert_array_equal(f.rgb[:, 90:], bare.rgb[:, 90:])


def test_glass_seen_in_a_mirror_tints_it_and_the_sensor_stage_agrees() -> None:
    """A pane seen only in the mirror tints the reflection but leaves every depth output
    the reflected opaque surface's (so the sensor stage finds no material effect along a
    reflected path): SensorMaterials and apply_materials agree."""
    eye, yaw = np.array([1.5, 1.2, 1.2]), 0.1  # in front of the pane (z = 1.5, behind the eye)
    with _make(_mirror_room(glass=True)) as r:
        f = r.render(eye, yaw, outputs=ALL)
        s = r.render(eye, yaw, outputs=("rgb", "sensor"))
    with _make(_mirror_room()) as r:
        bare = r.render(eye, yaw, outputs=ALL)
    mirror = f.material == Material.MIRROR
    assert mirror.mean() > 0.5 and not (f.material == Material.GLASS).any()
    tinted = mirror & (np.abs(f.rgb.astype(int) - bare.rgb).max(axis=-1) > 5)
    assert tinted.sum() > 1000
    np.testing.assert_array_equal(f.depth, bare.depth)
    np.testing.assert_array_equal(f.depth_opaque, bare.depth)
    np.testing.assert_array_equal(s.sensor, bare.depth)
    np.testing.assert_array_equal(s.sensor_alpha[mirror], 255)
    model = SensorMaterials(dark_dropout=0.5, glass_dropout=0.3)
    want = apply_materials(f.depth, f.depth_opaque, f.material, np.random.default_rng(1), 0.5, 0.3)
    got = model(s.sensor, s.sensor_alpha, np.random.default_rng(1))
    assert got.tobytes() == want.tobytes()


def test_no_mirror_in_view_costs_no_reflected_pass() -> None:
    with _make(_mirror_room()) as r:
        assert r.mirror_passes == 0
        r.render(EYE, math.pi, outputs=ALL)  # facing away
        r.render(EYE, math.pi / 2, outputs=("rgb", "sensor"))  # the side wall
        assert r.mirror_passes == 0 and r._mirror_list == []
        r.render(EYE, 0.0, outputs=ALL)
        assert r.mirror_passes == 1
        r.render(EYE, 0.0, outputs=ALL)  # the same pose: read back, not drawn
        assert r.mirror_passes == 1
        # behind the mirror's plane (in the wall's thickness), looking at its back
        r.render(np.array([2.0, 1.2, 0.01]), math.pi, outputs=ALL)
        assert r.mirror_passes == 1
    with _make(_mirror_room(Material.MATTE)) as r:  # no mirror at all
        r.render(EYE, 0.0, outputs=ALL)
        assert r.mirror_passes == 0 and r._mirror_n is None


def test_a_mirror_out_of_view_changes_nothing() -> None:
    """With the mirror out of view the frame is the mirrorless scene's, bit for bit."""
    outputs_list = (ALL, ("rgb", "sensor"), ("depth",))
    frames = {}
    for key, mat in (("mirror", Material.MIRROR), ("matte", Material.MATTE)):
        with _make(_mirror_room(mat)) as r:
            frames[key] = [r.render(EYE, yaw, outputs=o) for yaw in (math.pi, 2.0)
                           for o in outputs_list]  # fmt: skip
            assert r.mirror_passes == 0
    for a, b in zip(frames["mirror"], frames["matte"], strict=True):
        for name in ("rgb", "depth", "depth_opaque", "semantic", "material", "sensor",
                     "sensor_alpha"):  # fmt: skip
            x, y = getattr(a, name), getattr(b, name)
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x, y)


def test_the_reflected_pass_draws_only_chunks_seen_in_the_mirror() -> None:
    b = box_room(size=(12.0, 12.0), height=2.5)
    for x in np.arange(0.5, 11.5, 1.0):
        for z in np.arange(0.5, 11.5, 1.0):
            b.add_box((x, 0.0, z), (x + 0.3, 0.5, z + 0.3), SemanticClass.CLUTTER)
    b.add_quad(
        np.array([[5.0, 0.5, 0.02], [7.0, 0.5, 0.02], [7.0, 2.0, 0.02], [5.0, 2.0, 0.02]]),
        SemanticClass.WALL,
        Material.MIRROR,
    )
    with _make(b.build(SceneMeta("big"))) as r:
        r.render(np.array([6.0, 1.2, 3.0]), 0.0, outputs=("rgb",))
        assert r.mirror_passes == 1
        ((_, rect, opaque, glass, _, _),) = r._mirror_list
        drawn = sum(n for _, _, n in opaque + glass)
        main = sum(n for _, _, n in r._draw_list)
        assert 0 < drawn < len(r._chunk_cmds) and main < len(r._chunk_cmds)
        assert rect[2] <= CAM.width and rect[3] <= CAM.height


# -- hidden and phantom faces ------------------------------------------------------------------
def _quad_room(material: Material | None) -> Scene:
    b = box_room(size=(4.0, 4.0), height=2.5)
    if material is not None:
        b.add_box((1.0, 0.0, 1.8), (3.0, 2.0, 2.0), SemanticClass.CLUTTER, material,
                  color=(40, 160, 220))  # fmt: skip
    return b.build(SceneMeta("quad"))


def test_hidden_faces_are_never_drawn_and_phantom_faces_are_drawn_as_matte() -> None:
    eye = np.array([2.0, 1.2, 3.5])
    frames = {}
    for key in ("none", "hidden", "phantom", "matte"):
        mat = {"none": None, "hidden": Material.HIDDEN, "phantom": Material.PHANTOM,
               "matte": Material.MATTE}[key]  # fmt: skip
        with _make(_quad_room(mat)) as r:
            frames[key] = (r.render(eye, 0.0, outputs=ALL), r.render(eye, 0.0, outputs=("sensor",)))
    for name in ("rgb", "depth", "depth_opaque", "semantic", "material"):
        np.testing.assert_array_equal(getattr(frames["hidden"][0], name),
                                      getattr(frames["none"][0], name))  # fmt: skip
    np.testing.assert_array_equal(frames["hidden"][1].sensor, frames["none"][1].sensor)
    phantom, matte = frames["phantom"][0], frames["matte"][0]
    for name in ("rgb", "depth", "depth_opaque", "semantic"):
        np.testing.assert_array_equal(getattr(phantom, name), getattr(matte, name))
    np.testing.assert_array_equal(frames["phantom"][1].sensor, frames["matte"][1].sensor)
    box = matte.semantic == SemanticClass.CLUTTER
    assert box.mean() > 0.3
    assert np.all(phantom.material[box] == Material.PHANTOM)  # reported as what it is
    assert np.all(matte.material[box] == Material.MATTE)


def test_a_scene_of_hidden_faces_only_draws_nothing() -> None:
    scene = _quad_room(None)
    scene.face_material[:] = Material.HIDDEN
    with _make(scene) as r:
        f = r.render(np.array([2.0, 1.2, 2.0]), 0.0, outputs=ALL)
    assert not f.rgb.any() and not f.depth.any() and not f.semantic.any()


# -- glossy floors -----------------------------------------------------------------------------
def _long_room(floor: Material, glass: bool = False) -> Scene:
    """A 4 x 20 m room whose floor is `floor`, seen from `LONG_EYE` along -z with
    `LONG_CAM`: the floor from 1.1 m (the bottom of the view, incidence 51 degrees) to
    19.5 m (87 degrees); `glass`: a pane over a part of it."""
    b = box_room(size=(4.0, 20.0), height=2.5)
    if glass:
        b.add_quad(
            np.array([[0.2, 0.0, 14.0], [1.5, 0.0, 14.0], [1.5, 2.4, 14.0], [0.2, 2.4, 14.0]]),
            SemanticClass.WINDOW,
            Material.GLASS,
        )
    scene = b.build(SceneMeta("long"))
    scene.face_material[scene.face_class == SemanticClass.FLOOR] = floor
    return scene


LONG_EYE = np.array([2.0, 0.88, 19.5])
LONG_CAM = CameraSpec.preset("sim-eval")


def test_a_glossy_floor_is_marked_in_the_sensor_alpha_and_drawn_as_a_floor() -> None:
    frames = {}
    for floor in (Material.GLOSSY, Material.MATTE):
        with _make(_long_room(floor, glass=True), LONG_CAM) as r:
            frames[floor] = (
                r.render(LONG_EYE, 0.0, outputs=("rgb", "depth_opaque", "material")),
                r.render(LONG_EYE, 0.0, outputs=("rgb", "sensor")),
            )
    (g, gs), (m, ms) = frames[Material.GLOSSY], frames[Material.MATTE]
    glossy = g.material == Material.GLOSSY
    assert glossy.mean() > 0.2
    np.testing.assert_array_equal(g.rgb, m.rgb)
    np.testing.assert_array_equal(gs.rgb, ms.rgb)
    np.testing.assert_array_equal(np.abs(gs.sensor), g.depth_opaque)
    np.testing.assert_array_equal(gs.sensor_alpha == 254, glossy)  # glass in front: glass
    glass = g.material == Material.GLASS
    assert glass.any()
    np.testing.assert_array_equal((gs.sensor_alpha != 0) & (gs.sensor_alpha < 254), glass)
    assert not (ms.sensor_alpha == 254).any()


def _incidence(camera: CameraSpec, depth: np.ndarray) -> np.ndarray:
    r = depth * np.linalg.norm(camera.pixel_rays(), axis=-1)
    return np.degrees(np.arccos(np.minimum(camera.sensor_height / np.maximum(r, 1e-9), 1.0)))


@pytest.mark.parametrize("compiled", [True, False])
def test_glossy_floor_drops_out_far_at_the_expected_rate_and_never_near(
    compiled: bool, monkeypatch
) -> None:
    import hybridnav.sim.noise as noise_module

    if compiled and noise_module._kernel() is None:
        pytest.skip("numba is not installed: only the NumPy path exists")
    if not compiled:
        monkeypatch.setattr(noise_module, "_KERNEL", False)
    cam = LONG_CAM
    with _make(_long_room(Material.GLOSSY, glass=True), cam) as r:
        f = r.render(LONG_EYE, 0.0, outputs=("depth", "depth_opaque", "material"))
        s = r.render(LONG_EYE, 0.0, outputs=("sensor",))
    floor = f.material == Material.GLOSSY
    angle = _incidence(cam, f.depth)
    near, far = floor & (angle < GLOSSY_ANGLES[0]), floor & (angle > GLOSSY_ANGLES[1] + 0.5)
    assert near.sum() > 2000 and far.sum() > 800
    p = 0.6
    model = SensorMaterials(dark_dropout=0.5, glass_dropout=0.2, glossy_dropout=p, camera=cam)
    dropped_far = []
    for seed in range(5):
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        want = apply_materials(f.depth, f.depth_opaque, f.material, a, 0.5, 0.2,
                               glossy_dropout=p, camera=cam)  # fmt: skip
        got = model(s.sensor, s.sensor_alpha, b)
        assert got.tobytes() == want.tobytes() and a.random() == b.random()
        lost = got == 0
        assert not lost[near].any()
        assert not lost[~floor & (f.material != Material.GLASS)].any()  # walls keep theirs
        dropped_far.append(lost[far].mean())
    rate = float(np.mean(dropped_far))
    n = 5 * far.sum()
    assert abs(rate - p) < 4 * math.sqrt(p * (1 - p) / n) + 0.005, rate
    # in between, the rate grows with the incidence
    mid = floor & (angle > 70) & (angle < 72)
    lost = np.mean([(model(s.sensor, s.sensor_alpha, np.random.default_rng(k)) == 0)[mid].mean()
                    for k in range(5)])  # fmt: skip
    t = (71 - 60) / 20
    assert abs(lost - p * t * t * (3 - 2 * t)) < 0.05


def test_glossy_dropout_draws_nothing_without_glossy_pixels_and_matte_floors_keep_theirs() -> None:
    cam = LONG_CAM
    with _make(_long_room(Material.MATTE), cam) as r:
        f = r.render(LONG_EYE, 0.0, outputs=("depth", "depth_opaque", "material"))
        s = r.render(LONG_EYE, 0.0, outputs=("sensor",))
    model = SensorMaterials(glossy_dropout=1.0, camera=cam)
    plain = SensorMaterials()
    a, b = np.random.default_rng(4), np.random.default_rng(4)
    got = model(s.sensor, s.sensor_alpha, a)
    np.testing.assert_array_equal(got, f.depth)
    np.testing.assert_array_equal(plain(s.sensor, s.sensor_alpha, b), f.depth)
    assert a.random() == b.random() == np.random.default_rng(4).random()  # no draw
    a = np.random.default_rng(4)
    out = apply_materials(f.depth, f.depth_opaque, f.material, a, glossy_dropout=1.0, camera=cam)
    np.testing.assert_array_equal(out, f.depth)
    assert a.random() == np.random.default_rng(4).random()


def test_glossy_dropout_needs_the_camera() -> None:
    with pytest.raises(ValueError, match="camera"):
        SensorMaterials(glossy_dropout=0.5)
    with pytest.raises(ValueError, match="glossy_dropout"):
        SensorMaterials(glossy_dropout=1.5, camera=CAM)
    depth = np.ones((CAM.height, CAM.width), np.float32)
    material = np.full(depth.shape, Material.GLOSSY, np.uint8)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="camera"):
        apply_materials(depth, None, material, rng, glossy_dropout=0.5)
    with pytest.raises(ValueError, match="160x120"):
        apply_materials(depth[:10], None, material[:10], rng, glossy_dropout=0.5, camera=CAM)
    # 0 (the default) needs nothing and changes nothing
    np.testing.assert_array_equal(apply_materials(depth, None, material, rng), depth)


def test_the_renderer_and_the_sensor_stage_agree_on_the_glossy_alpha() -> None:
    import hybridnav.sim.noise as noise_module

    assert render_module.GLOSSY_ALPHA == noise_module._GLOSSY_ALPHA
    # the most a blend of glass leaves: one pane over an opaque surface
    one_pane = round((render_module.GLASS_OPACITY**2 + 1 - render_module.GLASS_OPACITY) * 255)
    assert one_pane < render_module.GLOSSY_ALPHA


def test_a_mirror_renderer_and_another_sharing_its_context_draw_as_if_alone() -> None:
    """The mirror passes restore the state they change (depth test, blending, winding,
    clipping, scissor, bindings): renderers of one thread, drawn in turns, give the frames
    they give alone."""
    scenes = (_mirror_room(glass=True), _long_room(Material.GLOSSY, glass=True))
    poses = [(EYE, 0.0), (np.array([1.5, 1.2, 3.0]), 0.3), (EYE, math.pi)]

    def frames(r: Renderer, k: int) -> list:
        out = ("rgb", "depth", "depth_opaque", "material") if k % 2 else ("rgb", "sensor")
        f = r.render(*poses[k % len(poses)], outputs=out)
        return [None if getattr(f, n) is None else getattr(f, n).copy() for n in
                ("rgb", "depth", "depth_opaque", "material", "sensor", "sensor_alpha")]  # fmt: skip

    alone = []
    for scene in scenes:
        with _make(scene) as r:
            alone.append([frames(r, k) for k in range(6)])
    a, b = _make(scenes[0]), _make(scenes[1])
    try:
        turns = [[], []]
        for k in range(6):
            turns[0].append(frames(a, k))
            turns[1].append(frames(b, k))
    finally:
        a.close()
        b.close()
    for got, want in zip(turns, alone, strict=True):
        for g, w in zip(got, want, strict=True):
            for x, y in zip(g, w, strict=True):
                assert (x is None) == (y is None)
                if x is not None:
                    np.testing.assert_array_equal(x, y)
