"""The renderer against geometry we can work out by hand and against an independent ray
caster (Embree via trimesh), on small real scenes rendered with real OpenGL (EGL)."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import pickle
import threading

import numpy as np
import pytest

from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import Material, Scene, SceneMeta, SemanticClass
from hybridnav.sim.render import CameraSpec, Frame, Renderer, RendererUnavailable

ALL = ("rgb", "depth", "depth_opaque", "semantic", "material")


def _make(camera: CameraSpec, scene: Scene) -> Renderer:
    r = Renderer(camera)
    r.set_scene(scene)
    try:
        r.gl_renderer  # noqa: B018 - creates the context
    except RendererUnavailable as e:  # pragma: no cover - depends on the machine
        pytest.skip(f"no EGL context here: {e}")
    return r


@pytest.fixture(scope="module")
def room() -> Scene:
    return box_room(size=(4.0, 3.0), height=2.5).build(SceneMeta("room"))


def _furnished() -> Scene:
    """box_room plus a table with thin legs, chairs, a shelf, a plant and a glass pane."""
    b = box_room(size=(5.0, 4.0), height=2.5)
    tex = b.add_texture(
        (np.indices((16, 16)).sum(axis=0) % 2 * 120 + 100).astype(np.uint8)[..., None].repeat(3, 2)
    )
    b.add_quad(  # a textured rug just above the floor
        np.array([[1.0, 0.005, 3.0], [3.0, 0.005, 3.0], [3.0, 0.005, 1.5], [1.0, 0.005, 1.5]]),
        SemanticClass.CARPET,
        texture=tex,
        uv=np.array([[0, 0], [4, 0], [4, 3], [0, 3]], float),
        color=(200, 80, 80),
    )
    b.add_box((2.0, 0.72, 1.6), (3.2, 0.76, 2.4), SemanticClass.TABLE, color=(170, 110, 60))
    for x in (2.05, 3.15):
        for z in (1.65, 2.35):
            b.add_cylinder((x, z), 0.0, 0.72, 0.02, SemanticClass.TABLE, color=(90, 60, 30))
    for k, (x, z) in enumerate([(1.5, 2.0), (3.7, 2.0), (2.6, 1.0)]):
        b.add_box(
            (x - 0.2, 0.42, z - 0.2),
            (x + 0.2, 0.46, z + 0.2),
            SemanticClass.CHAIR,
            color=(220, 170, 40),
            yaw=0.4 * k,
        )
        for dx in (-0.15, 0.15):
            for dz in (-0.15, 0.15):
                b.add_cylinder((x + dx, z + dz), 0.0, 0.42, 0.015, SemanticClass.CHAIR)
    b.add_box((4.5, 0.0, 0.5), (4.9, 1.8, 1.8), SemanticClass.SHELF, color=(120, 70, 30))
    b.add_cylinder(
        (0.5, 3.5), 0.0, 0.4, 0.15, SemanticClass.PLANT, color=(40, 160, 60), segments=16
    )
    b.add_box(
        (0.5, 0.0, 1.2),
        (1.6, 2.2, 1.22),
        SemanticClass.GLASS_PARTITION,
        Material.GLASS,
        color=(150, 210, 230),
    )
    return b.build(SceneMeta("furnished"))


# -- camera ---------------------------------------------------------------------------------
def test_presets_have_the_papers_sizes_and_fields_of_view() -> None:
    loco = CameraSpec.preset("locobot")
    assert (loco.width, loco.height, loco.hfov_deg) == (160, 120, 56.0)
    ev = CameraSpec.preset("sim-eval")
    assert (ev.width, ev.height, ev.hfov_deg) == (256, 256, 79.0)
    assert CameraSpec.preset("locobot", far=10.0).far == 10.0
    # square pixels: the vertical FOV follows from the aspect ratio
    assert math.tan(loco.vfov / 2) == pytest.approx(math.tan(loco.hfov / 2) * 120 / 160)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"hfov_deg": 0.0}, "hfov_deg"),
        ({"hfov_deg": -10.0}, "hfov_deg"),
        ({"hfov_deg": 180.0}, "hfov_deg"),
        ({"width": 0}, "width"),
        ({"height": 0}, "height"),
        ({"near": 1.0, "far": 1.0}, "near"),
        ({"near": 2.0, "far": 1.0}, "near"),
        ({"near": 0.0}, "near"),
    ],
)
def test_bad_camera_is_a_value_error_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        CameraSpec(**kwargs)


def test_unknown_preset_lists_the_presets() -> None:
    with pytest.raises(ValueError, match="locobot.*sim-eval"):
        CameraSpec.preset("kinect")


# -- depth against hand-worked geometry -----------------------------------------------------
def test_depth_of_a_fronto_parallel_wall_is_exact_everywhere(room: Scene) -> None:
    # 2.0 m in front of the z = 0 wall; locobot's 56 deg x 43 deg view sees only that wall.
    with _make(CameraSpec.preset("locobot"), room) as r:
        f = r.render(np.array([2.0, 1.2, 2.0]), 0.0, outputs=ALL)
    assert f.depth.shape == (120, 160) and f.depth.dtype == np.float32
    assert np.all(f.semantic == SemanticClass.WALL)
    assert abs(f.depth[60, 80] - 2.0) < 0.01
    # along the optical axis, not along the ray: constant on the wall, corners included
    assert np.abs(f.depth - 2.0).max() < 0.01
    np.testing.assert_array_equal(f.depth, f.depth_opaque)


def test_floor_and_wall_depths_follow_the_pinhole_model(room: Scene) -> None:
    cam = CameraSpec.preset("sim-eval")
    eye = np.array([2.0, 1.2, 2.0])
    with _make(cam, room) as r:
        f = r.render(eye, 0.0)
    rays = cam.pixel_rays()  # camera frame, z = -1; with yaw 0 camera frame == world frame
    wall = f.semantic == SemanticClass.WALL
    floor = f.semantic == SemanticClass.FLOOR
    assert wall.mean() > 0.3 and floor.mean() > 0.05
    assert np.abs(f.depth[wall] - 2.0).max() < 0.01
    # a floor pixel's ray reaches y = 0 at optical depth eye_y / -ray_y
    expected = eye[1] / -rays[..., 1]
    assert np.abs(f.depth[floor] - expected[floor]).max() < 0.01
    # top rows see the ceiling, bottom rows the floor (image rows go downwards)
    assert f.semantic[0, 128] == SemanticClass.CEILING
    assert f.semantic[-1, 128] == SemanticClass.FLOOR


def test_positive_yaw_turns_left(room: Scene) -> None:
    # From x = 1.5, turning +90 deg faces -x: the wall at x = 0 is 1.5 m away.
    with _make(CameraSpec.preset("locobot"), room) as r:
        f = r.render(np.array([1.5, 1.2, 1.5]), math.pi / 2)
        g = r.render(np.array([1.5, 1.2, 1.5]), -math.pi / 2)
    assert abs(f.depth[60, 80] - 1.5) < 0.01
    assert abs(g.depth[60, 80] - 2.5) < 0.01


# -- an independent ray caster ---------------------------------------------------------------
def _camera_to_world(yaw: float, pitch: float) -> np.ndarray:
    """Columns: right, up, back (camera +x, +y, +z) in the world, worked out directly."""
    fwd = np.array(
        [-math.sin(yaw) * math.cos(pitch), math.sin(pitch), -math.cos(yaw) * math.cos(pitch)]
    )
    right = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
    up = np.cross(right, fwd)
    return np.stack([right, up, -fwd], axis=1)


def _embree_depth(scene: Scene, mask: np.ndarray, cam: CameraSpec, eye, yaw, pitch):
    """Optical-axis depth and hit-face index per pixel centre, over faces in `mask`."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    keep = np.flatnonzero(mask)
    mesh = trimesh.Trimesh(scene.vertices, scene.faces[keep], process=False)
    rays_cam = cam.pixel_rays().reshape(-1, 3)
    dirs = rays_cam @ _camera_to_world(yaw, pitch).T
    unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.tile(np.asarray(eye, float), (len(dirs), 1))
    tri = RayMeshIntersector(mesh).intersects_first(origins, unit)
    depth = np.zeros(len(dirs))
    hit = tri >= 0
    # exact distance along the ray to the hit face's plane, then onto the optical axis
    v = scene.vertices[scene.faces[keep[tri[hit]]]].astype(np.float64)
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    t = np.einsum("ij,ij->i", n, v[:, 0] - origins[hit]) / np.einsum("ij,ij->i", n, unit[hit])
    depth[hit] = t / np.linalg.norm(dirs[hit], axis=1)  # dirs have unit optical component
    face = np.full(len(dirs), -1)
    face[hit] = keep[tri[hit]]
    shape = (cam.height, cam.width)
    return depth.reshape(shape), face.reshape(shape)


def _views(n: int, seed: int, lo, hi, targets=()) -> list[tuple[np.ndarray, float, float]]:
    """Seeded eye positions in the box lo..hi (x, z); every other view aims at one of
    `targets` (x, z) with some jitter, the rest look anywhere."""
    rng = np.random.default_rng(seed)
    views = []
    for i in range(n):
        eye = np.array(
            [rng.uniform(lo[0], hi[0]), rng.uniform(0.4, 1.6), rng.uniform(lo[1], hi[1])]
        )
        yaw = float(rng.uniform(-math.pi, math.pi))
        if targets and i % 2 == 0:
            tx, tz = targets[(i // 2) % len(targets)]
            yaw = math.atan2(-(tx - eye[0]), -(tz - eye[2])) + float(rng.uniform(-0.3, 0.3))
        views.append((eye, yaw, float(rng.uniform(-0.4, 0.2))))
    return views


FURNISHED_TARGETS = ((2.6, 2.0), (1.05, 1.2), (1.5, 2.0), (4.7, 1.2))


def _procedural_scene() -> Scene | None:
    try:
        from hybridnav.scenes.procedural import generate_scene

        return generate_scene("val", 0, seed=0, n_rooms=3)
    except Exception:  # the generator is optional for this test
        return None


def _scenes() -> list[tuple[str, Scene, tuple, tuple]]:
    out = [("furnished", _furnished(), (0.4, 0.4), (4.6, 3.6), FURNISHED_TARGETS)]
    proc = _procedural_scene()
    if proc is not None:
        lo, hi = proc.bounds
        out.append(("procedural", proc, (lo[0] + 0.5, lo[2] + 0.5), (hi[0] - 0.5, hi[2] - 0.5), ()))
    return out


@pytest.mark.parametrize("name, scene, lo, hi, targets", _scenes(), ids=[s[0] for s in _scenes()])
def test_agrees_with_embree_on_random_views(name: str, scene: Scene, lo, hi, targets) -> None:
    """Hidden faces are not drawn; in a mirror's pixels depth is the reflection's (tested in
    test_mirrors.py), so there only the ids are compared."""
    cam = CameraSpec.preset("locobot")
    drawn = scene.face_material != Material.HIDDEN
    glass = scene.face_material == Material.GLASS
    with _make(cam, scene) as r:
        for eye, yaw, pitch in _views(6, seed=7, lo=lo, hi=hi, targets=targets):
            f = r.render(eye, yaw, pitch, outputs=ALL)
            d_all, face = _embree_depth(scene, drawn, cam, eye, yaw, pitch)
            d_opaque, face_opaque = _embree_depth(scene, drawn & ~glass, cam, eye, yaw, pitch)
            cls = np.where(face >= 0, scene.face_class[np.maximum(face, 0)], 0)
            mat = np.where(face >= 0, scene.face_material[np.maximum(face, 0)], 0)
            mirror = mat == Material.MIRROR
            mirror_opaque = (face_opaque >= 0) & (
                scene.face_material[np.maximum(face_opaque, 0)] == Material.MIRROR
            )
            ok_depth = (np.abs(f.depth - d_all) < 0.01) | mirror | mirror_opaque
            ok_opaque = (np.abs(f.depth_opaque - d_opaque) < 0.01) | mirror_opaque
            assert ok_depth.mean() >= 0.99, (name, eye, yaw, pitch, ok_depth.mean())
            assert ok_opaque.mean() >= 0.99, (name, eye, yaw, pitch, ok_opaque.mean())
            assert (f.semantic == cls).mean() >= 0.99, (name, eye, yaw, pitch)
            assert (f.material == mat).mean() >= 0.99, (name, eye, yaw, pitch)


def test_the_furnished_views_actually_contain_thin_legs_and_glass() -> None:
    # guards the comparison above against views that only see walls
    scene = _furnished()
    cam = CameraSpec.preset("locobot")
    seen: set[int] = set()
    with _make(cam, scene) as r:
        for eye, yaw, pitch in _views(6, 7, (0.4, 0.4), (4.6, 3.6), FURNISHED_TARGETS):
            f = r.render(eye, yaw, pitch)
            seen |= set(np.unique(f.semantic).tolist())
    assert {SemanticClass.TABLE, SemanticClass.CHAIR, SemanticClass.GLASS_PARTITION} <= seen


# -- glass ----------------------------------------------------------------------------------
def _pane_room(with_pane: bool, material: Material = Material.GLASS) -> Scene:
    b = box_room(size=(4.0, 4.0), height=2.5)
    if with_pane:  # a pane at z = 2, filling the view from z = 3; the wall is at z = 0
        b.add_quad(
            np.array([[0.5, 0.1, 2.0], [3.5, 0.1, 2.0], [3.5, 2.4, 2.0], [0.5, 2.4, 2.0]]),
            SemanticClass.WINDOW,
            material,
            color=(60, 200, 240),
        )
    return b.build(SceneMeta("pane"))


def test_glass_pane_in_front_of_a_wall() -> None:
    cam = CameraSpec.preset("locobot")
    eye = np.array([2.0, 1.2, 3.0])
    frames = {}
    for key, scene in {
        "glass": _pane_room(True),
        "none": _pane_room(False),
        "opaque_pane": _pane_room(True, Material.MATTE),
    }.items():
        with _make(cam, scene) as r:
            frames[key] = r.render(eye, 0.0, outputs=ALL)
    f = frames["glass"]
    c = (slice(40, 80), slice(50, 110))  # well inside the pane
    assert np.abs(f.depth[c] - 1.0).max() < 0.01  # the pane
    assert np.abs(f.depth_opaque[c] - 3.0).max() < 0.01  # the wall behind it
    assert np.all(f.material[c] == Material.GLASS)
    assert np.all(f.semantic[c] == SemanticClass.WINDOW)
    rgb = f.rgb[c].astype(float).mean(axis=(0, 1))
    behind = frames["none"].rgb[c].astype(float).mean(axis=(0, 1))
    pane = frames["opaque_pane"].rgb[c].astype(float).mean(axis=(0, 1))
    assert np.abs(rgb - behind).max() > 10 and np.abs(rgb - pane).max() > 10
    # a mix: every channel between the wall seen without the pane and the pane itself
    assert np.all(rgb >= np.minimum(behind, pane) - 2) and np.all(
        rgb <= np.maximum(behind, pane) + 2
    )
    # without glass in view both depths agree
    np.testing.assert_array_equal(frames["none"].depth, frames["none"].depth_opaque)


# -- RGB ------------------------------------------------------------------------------------
def test_walls_facing_different_ways_are_shaded_differently(room: Scene) -> None:
    # From the room's middle, look 45 deg left into the corner of the x = 0 and z = 0 walls
    # (same albedo): the left half sees one wall, the right half the other, at equal range.
    cam = CameraSpec.preset("locobot")
    with _make(cam, room) as r:
        f = r.render(np.array([1.5, 1.2, 1.5]), math.pi / 4)
    left, right = (slice(50, 70), slice(10, 40)), (slice(50, 70), slice(120, 150))
    assert np.all(f.semantic[left] == SemanticClass.WALL)
    assert np.all(f.semantic[right] == SemanticClass.WALL)
    a, b = f.rgb[left].astype(float).mean((0, 1)), f.rgb[right].astype(float).mean((0, 1))
    assert np.abs(a - b).max() > 10
    assert f.rgb.std() > 5  # not a flat image


def test_textures_show_on_the_image() -> None:
    b = box_room(size=(4.0, 4.0))
    checker = (np.indices((8, 8)).sum(axis=0) % 2 * 200 + 30).astype(np.uint8)
    tex = b.add_texture(checker[..., None].repeat(3, axis=2))
    b.add_box((0.0, 0.0, 0.0), (4.0, 0.01, 4.0), SemanticClass.CARPET, texture=tex, uv_scale=1.0)
    plain = box_room(size=(4.0, 4.0)).build(SceneMeta("plain"))
    textured = b.build(SceneMeta("textured"))
    cam = CameraSpec.preset("locobot")
    eye, pitch = np.array([2.0, 1.2, 3.5]), -0.6
    detail = []  # mean step between neighbouring floor pixels
    for scene in (plain, textured):
        with _make(cam, scene) as r:
            f = r.render(eye, 0.0, pitch)
            detail.append(np.abs(np.diff(f.rgb[90:].astype(float), axis=1)).mean())
    assert detail[1] > 5 * detail[0] + 1.0


# -- API behaviour --------------------------------------------------------------------------
def test_skipped_outputs_are_none_and_out_reuses_buffers(room: Scene) -> None:
    with _make(CameraSpec.preset("locobot"), room) as r:
        eye = np.array([2.0, 1.2, 2.0])
        f = r.render(eye, 0.3, outputs=("depth",))
        assert f.rgb is None and f.semantic is None and f.material is None
        assert f.depth_opaque is None and f.depth.shape == (120, 160)
        full = r.render(eye, 0.3, outputs=ALL)
        rgb = full.rgb
        # rgb is its own C-contiguous array (not a view of the RGBA readback), so that a
        # consumer's copy of it is one memcpy
        assert rgb.flags.c_contiguous and rgb.base is None and rgb.shape == (120, 160, 3)
        again = r.render(eye, -0.4, outputs=ALL, out=full)
        assert again is full and again.rgb is rgb
        fresh = r.render(eye, -0.4, outputs=ALL)
        for k in ALL:
            np.testing.assert_array_equal(getattr(again, k), getattr(fresh, k))
        with pytest.raises(ValueError, match="normals"):
            r.render(eye, 0.0, outputs=("normals",))
        with pytest.raises(ValueError, match="eye"):
            r.render(np.array([1.0, 2.0]), 0.0)


def test_two_live_renderers_each_draw_their_own_scene(room: Scene) -> None:
    # moderngl draws into whichever context is current: interleaved renderers must switch.
    small = box_room(size=(2.0, 2.0)).build(SceneMeta("small"))
    eye = np.array([1.0, 1.2, 0.5])
    with _make(CameraSpec.preset("locobot"), room) as a:
        with _make(CameraSpec.preset("sim-eval"), small) as b:
            for _ in range(2):  # looking +z: room's wall at z = 3, small room's at z = 2
                fa = a.render(eye, math.pi, outputs=("depth",))
                fb = b.render(eye, math.pi, outputs=("depth",))
                assert fa.depth.shape == (120, 160) and fb.depth.shape == (256, 256)
                assert abs(fa.depth[60, 80] - 2.5) < 0.01
                assert abs(fb.depth[128, 128] - 1.5) < 0.01


def test_missing_egl_says_which_packages_to_install(room: Scene, monkeypatch) -> None:
    import moderngl

    def no_egl(*args, **kwargs):
        raise Exception("libEGL.so.1: cannot open shared object file")  # as glcontext does

    monkeypatch.setattr(moderngl, "create_context", no_egl)
    r = Renderer(CameraSpec.preset("locobot"))
    r.set_scene(room)
    # in a thread of its own: this thread may hold a context that other renderers share
    with pytest.raises(RendererUnavailable, match="libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1"):
        _in_thread(lambda: r.render(np.array([2.0, 1.2, 2.0]), 0.0))


def _in_thread(fn):
    """fn() in a fresh thread (no GL context yet), its result or its exception here."""
    out: dict = {}

    def run() -> None:
        try:
            out["value"] = fn()
        except BaseException as e:  # noqa: BLE001 - handed back to the caller
            out["error"] = e

    t = threading.Thread(target=run)
    t.start()
    t.join()
    if "error" in out:
        raise out["error"]
    return out["value"]


def test_the_renderers_of_a_thread_share_one_context_and_draw_as_if_alone(room: Scene) -> None:
    """Envs of one worker: one GL context per thread for all its renderers (no context
    switch per frame); interleaved frames are bit for bit those of renderers alone, closing
    one leaves the others drawing, the last one releases the context."""
    import hybridnav.sim.render as render_module

    pane = _pane_room(True)
    eye = np.array([1.0, 1.2, 0.5])
    poses = [(eye, math.pi), (eye + [0.3, 0.0, 0.4], math.pi - 0.3), (eye, math.pi + 0.2)]
    specs = [(CameraSpec.preset("locobot"), room), (CameraSpec.preset("sim-eval"), pane),
             (CameraSpec.preset("locobot"), pane)]  # fmt: skip
    outputs = ("rgb", "depth", "semantic", "material")

    def alone() -> list:
        frames = []
        for cam, scene in specs:  # each in a thread of its own, so in a context of its own
            def one(cam=cam, scene=scene):
                with _make(cam, scene) as r:
                    return [r.render(p, y, outputs=outputs) for p, y in poses]
            frames.append(_in_thread(one))
        return frames

    def together() -> tuple:
        rs = [_make(cam, scene) for cam, scene in specs]
        ctxs = {id(r._ctx) for r in rs}
        frames = [[None] * len(poses) for _ in rs]
        for k, (p, y) in enumerate(poses):  # in turns, as a worker steps its envs
            for j, r in enumerate(rs):
                frames[j][k] = r.render(p, y, outputs=outputs)
        rs[0].close()
        after = [rs[1].render(p, y, outputs=outputs) for p, y in poses]
        shared = render_module._shared.context
        users = shared.users
        for r in rs[1:]:
            r.close()
        return ctxs, frames, after, users, render_module._shared.context

    ctxs, frames, after, users, left = _in_thread(together)
    assert len(ctxs) == 1 and users == 2 and left is None
    assert abs(frames[0][0].depth[60, 80] - 2.5) < 0.01  # room's wall at z = 3, from z = 0.5
    assert abs(frames[2][0].depth[60, 80] - 1.5) < 0.01  # the pane at z = 2
    assert not np.array_equal(frames[0][0].rgb, frames[0][1].rgb)  # each its own pose
    for j, want in enumerate(alone()):
        for k, (got, ref) in enumerate(zip(frames[j], want, strict=True)):
            for key in outputs:
                a, b = getattr(got, key), getattr(ref, key)
                assert np.array_equal(a, b), (j, k, key)
    for got, ref in zip(after, alone()[1], strict=True):
        assert np.array_equal(got.rgb, ref.rgb) and np.array_equal(got.depth, ref.depth)


def test_render_before_set_scene_is_an_error() -> None:
    r = Renderer(CameraSpec.preset("locobot"))
    with pytest.raises(RuntimeError, match="set_scene"):
        r.render(np.zeros(3), 0.0)
    r.close()


def test_construction_makes_no_context_and_other_threads_are_refused(room: Scene) -> None:
    r = Renderer(CameraSpec.preset("locobot"))
    r.set_scene(room)
    assert r._ctx is None  # lazily created on first use
    errors: list[BaseException] = []
    r.render(np.array([2.0, 1.2, 2.0]), 0.0)

    def other() -> None:
        try:
            r.render(np.array([2.0, 1.2, 2.0]), 0.0)
        except RuntimeError as e:
            errors.append(e)

    t = threading.Thread(target=other)
    t.start()
    t.join()
    assert errors and "thread" in str(errors[0])
    r.close()


def _forked_child(r: Renderer, conn) -> None:
    try:
        r.render(np.array([2.0, 1.2, 2.0]), 0.5, outputs=("depth",))
        conn.send("rendered")
    except RuntimeError as e:
        conn.send(str(e))
    finally:
        conn.close()
        os._exit(0)  # skip interpreter teardown: the inherited GL state must not be touched


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_is_refused_instead_of_hanging(room: Scene) -> None:
    with _make(CameraSpec.preset("locobot"), room) as r:
        parent = r.render(np.array([2.0, 1.2, 2.0]), 0.5, outputs=("depth",)).depth
        ctx = mp.get_context("fork")
        recv, send = ctx.Pipe(duplex=False)
        p = ctx.Process(target=_forked_child, args=(r, send))
        p.start()
        assert recv.poll(30), "forked child did not answer"
        msg = recv.recv()
        p.join(timeout=10)
        assert "fork" in msg and "spawn" in msg, msg
        # the parent's context still works after the fork
        again = r.render(np.array([2.0, 1.2, 2.0]), 0.5, outputs=("depth",)).depth
        np.testing.assert_array_equal(again, parent)


def _spawned_child(r: Renderer) -> np.ndarray:
    return r.render(np.array([2.0, 1.2, 2.0]), 0.5, outputs=("depth",)).depth


def test_a_renderer_used_here_renders_in_a_spawned_worker(room: Scene) -> None:
    with _make(CameraSpec.preset("locobot"), room) as r:
        parent = r.render(np.array([2.0, 1.2, 2.0]), 0.5, outputs=("depth",)).depth
        with mp.get_context("spawn").Pool(1) as pool:
            child = pool.apply(_spawned_child, (r,))
    np.testing.assert_array_equal(child, parent)


def test_a_pickled_renderer_rebuilds_its_context(room: Scene) -> None:
    with _make(CameraSpec.preset("locobot"), room) as r:
        a = r.render(np.array([2.0, 1.2, 2.0]), 1.0).rgb
        r2 = pickle.loads(pickle.dumps(r))
        with r2:
            np.testing.assert_array_equal(r2.render(np.array([2.0, 1.2, 2.0]), 1.0).rgb, a)


def test_frame_is_a_plain_dataclass() -> None:
    f = Frame(None, None, None, None, None)
    assert f.rgb is None


def test_faces_sharing_every_vertex_still_get_their_own_ids() -> None:
    # A square fan whose four triangles alternate classes, so no vertex belongs to one class
    # only: the provoking-vertex layout has to copy vertices to keep ids per face.
    v = np.array([[0, 0, -3], [-2, -2, -3], [2, -2, -3], [2, 2, -3], [-2, 2, -3]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    a, b = SemanticClass.WALL, SemanticClass.DOOR_FRAME
    scene = Scene(
        v,
        faces,
        np.array([a, b, a, b], np.uint8),
        np.array([Material.MATTE, Material.DARK] * 2, np.uint8),
        np.full((5, 3), 200, np.uint8),
        SceneMeta("fan"),
    )
    with _make(CameraSpec(width=64, height=64, hfov_deg=60.0), scene) as r:
        f = r.render(np.zeros(3), 0.0, outputs=ALL)
    # bottom and top triangles are class a, right and left ones class b
    for (row, col), cls in {(60, 32): a, (3, 32): a, (32, 60): b, (32, 3): b}.items():
        assert f.semantic[row, col] == cls
        assert f.material[row, col] == (Material.MATTE if cls == a else Material.DARK)
    assert np.abs(f.depth - 3.0).max() < 0.01


# -- the speed-ups must not change what is drawn ---------------------------------------------
def test_provoking_layout_gives_every_face_its_own_key_and_keeps_winding() -> None:
    # A smooth-ish random mesh where neighbouring faces often differ in key, as a scan's
    # faces do once light is baked per face: every face must still read its own key.
    from hybridnav.sim.render import _provoking_layout

    rng = np.random.default_rng(3)
    n = 12
    grid = np.arange(n * n).reshape(n, n)
    a, b, c, d = grid[:-1, :-1], grid[:-1, 1:], grid[1:, :-1], grid[1:, 1:]
    faces = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    keys = rng.integers(0, 4, len(faces))
    out, src, vkeys = _provoking_layout(faces, keys, n * n)
    assert out.shape == faces.shape
    np.testing.assert_array_equal(vkeys[out[:, 2]], keys)  # the provoking vertex's key
    # each output face is the input face rotated (same vertices, same winding)
    orig = src[out]
    ok = [
        any(np.array_equal(np.roll(faces[i], k), orig[i]) for k in range(3))
        for i in range(len(faces))
    ]
    assert all(ok)
    assert len(src) < 2 * n * n  # copies only where needed, not a triangle soup


def test_the_fast_view_projection_is_projection_times_look_at_view() -> None:
    from hybridnav.geometry import look_at_view
    from hybridnav.sim.render import _view_proj, projection_matrix

    cam = CameraSpec.preset("sim-eval")
    p = projection_matrix(cam, flip_y=True)
    rng = np.random.default_rng(0)
    for _ in range(20):
        eye = rng.uniform(-10, 10, 3)
        yaw, pitch = rng.uniform(-4, 4), rng.uniform(-1.5, 1.5)
        fast = np.array(_view_proj((p[0, 0], p[1, 1], p[2, 2], p[2, 3]), *eye, yaw, pitch))
        np.testing.assert_allclose(fast.reshape(4, 4), p @ look_at_view(eye, yaw, pitch), atol=1e-9)


def _checker(n: int, lo: int, hi: int) -> np.ndarray:
    return (
        (np.indices((n, n)).sum(axis=0) % 2 * (hi - lo) + lo)
        .astype(np.uint8)[..., None]
        .repeat(3, axis=2)
    )


def test_textures_of_different_sizes_look_as_they_would_alone() -> None:
    # Textures share one array, smaller ones scaled up by repeating texels: a floor's 8x8
    # checker must look the same whether or not a 32x32 texture is in the scene too.
    def scene(with_big: bool) -> Scene:
        b = box_room(size=(4.0, 4.0))
        small = b.add_texture(_checker(8, 40, 220))
        b.add_box((0.0, 0.0, 0.0), (4.0, 0.01, 4.0), SemanticClass.CARPET, texture=small)
        if with_big:
            big = b.add_texture(_checker(32, 90, 160))
            b.add_quad(  # on the wall behind the camera: not in view
                np.array([[0.5, 0.5, 3.95], [3.5, 0.5, 3.95], [3.5, 2.0, 3.95], [0.5, 2.0, 3.95]]),
                SemanticClass.WALL,
                texture=big,
                uv=np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float),
            )
        return b.build(SceneMeta("tex"))

    cam = CameraSpec.preset("locobot")
    eye, pitch = np.array([2.0, 1.2, 3.5]), -0.7
    frames = []
    for with_big in (False, True):
        with _make(cam, scene(with_big)) as r:
            frames.append(r.render(eye, 0.0, pitch, outputs=("rgb", "semantic")))
    floor = frames[0].semantic == SemanticClass.CARPET
    assert floor.mean() > 0.3
    np.testing.assert_array_equal(frames[0].rgb[floor], frames[1].rgb[floor])
    assert frames[0].rgb[floor].std() > 20  # the checker is really there


def test_per_vertex_colours_are_interpolated() -> None:
    # Scans colour vertices, not faces: a quad red on the left, blue on the right must
    # shade from one to the other, not take one corner's colour per triangle.
    v = np.array([[-2, -2, -3], [2, -2, -3], [2, 2, -3], [-2, 2, -3]], float)
    colors = np.array([[250, 0, 0], [0, 0, 250], [0, 0, 250], [250, 0, 0]], np.uint8)
    scene = Scene(
        v,
        np.array([[0, 1, 2], [0, 2, 3]]),
        np.full(2, SemanticClass.WALL, np.uint8),
        np.full(2, Material.MATTE, np.uint8),
        colors,
        SceneMeta("gradient"),
    )
    with _make(CameraSpec(width=64, height=64, hfov_deg=60.0), scene) as r:
        rgb = r.render(np.zeros(3), 0.0, outputs=("rgb",)).rgb.astype(float)
    red = rgb[32, 4:60, 0]
    assert np.all(np.diff(red) <= 0) and red[0] - red[-1] > 100  # a ramp, left to right
    assert np.abs(rgb[5, :, 0] - rgb[58, :, 0]).max() <= 2  # same across both triangles


# -- the "sensor" output ----------------------------------------------------------------------
def _glass_and_dark_room() -> Scene:
    """A glass pane (x 0.2..2) in front of a dark board (x 1.5..3.8), both in front of the
    far wall: glass over dark, glass over matte, dark alone and matte alone in one view."""
    b = box_room(size=(4.0, 4.0), height=2.5)
    b.add_quad(
        np.array([[0.2, 0.1, 2.0], [2.0, 0.1, 2.0], [2.0, 2.4, 2.0], [0.2, 2.4, 2.0]]),
        SemanticClass.WINDOW,
        Material.GLASS,
    )
    b.add_box((1.5, 0.1, 1.5), (3.8, 2.4, 1.52), SemanticClass.WALL, Material.DARK)
    return b.build(SceneMeta("glass_and_dark"))


def test_sensor_output_is_the_opaque_depth_signed_by_dark_and_glass_in_the_alpha() -> None:
    """sensor = depth_opaque, negative exactly where the opaque surface is dark (so, without
    glass in front, on the dark pixels of the material image); the colour's alpha is
    neither 0 nor 255 exactly on glass pixels; and the colour is the plain render's."""
    cam = CameraSpec.preset("locobot")
    scene = _glass_and_dark_room()
    views = [(np.array([2.0, 1.2, 3.5]), 0.0, 0.0)] + _views(12, 3, (0.4, 2.2), (3.6, 3.8))
    seen = {"glass": 0, "dark": 0, "dark behind glass": 0}
    with _make(cam, scene) as r:
        for eye, yaw, pitch in views:
            f = r.render(eye, yaw, pitch, outputs=("rgb", "depth_opaque", "material"))
            s = r.render(eye, yaw, pitch, outputs=("rgb", "sensor"))
            assert s.depth is None and s.depth_opaque is None and s.material is None
            assert s.sensor.shape == (cam.height, cam.width) and s.sensor.dtype == np.float32
            assert s.sensor_alpha.shape == s.sensor.shape and s.sensor_alpha.dtype == np.uint8
            np.testing.assert_array_equal(np.abs(s.sensor), f.depth_opaque)
            np.testing.assert_array_equal(s.rgb, f.rgb)
            glass, dark = f.material == Material.GLASS, f.material == Material.DARK
            np.testing.assert_array_equal((s.sensor_alpha != 0) & (s.sensor_alpha != 255), glass)
            np.testing.assert_array_equal((s.sensor < 0) & ~glass, dark)
            seen["glass"] += int(glass.sum())
            seen["dark"] += int(dark.sum())
            seen["dark behind glass"] += int((glass & (s.sensor < 0)).sum())
        # the plain outputs are unsigned again after a sensor render
        again = r.render(views[0][0], 0.0, outputs=("depth", "depth_opaque"))
        assert again.depth.min() >= 0 and again.depth_opaque.min() >= 0
        with pytest.raises(ValueError, match="sensor"):
            r.render(views[0][0], 0.0, outputs=("sensor", "depth"))
    assert min(seen.values()) > 500, seen


def test_the_same_pose_again_gives_the_same_fresh_arrays() -> None:
    """A repeated pose is read back without drawing again (an agent that bumped into a wall
    and did not move): the same images, in new arrays, whatever was rendered between."""
    cam = CameraSpec.preset("locobot")
    eye, other = np.array([2.0, 1.2, 3.5]), np.array([1.0, 1.0, 3.0])
    with _make(cam, _glass_and_dark_room()) as r:
        first = r.render(eye, 0.1, outputs=("rgb", "sensor"))
        first.rgb[:] = 0  # the caller's own arrays: scribbling on them changes nothing
        again = r.render(eye, 0.1, outputs=("rgb", "sensor"))
        assert again.rgb is not first.rgb and again.rgb.any()
        plain = r.render(eye, 0.1, outputs=("rgb", "depth", "depth_opaque"))  # same targets
        assert plain.depth.min() >= 0 and plain.depth_opaque.min() >= 0  # drawn unsigned
        np.testing.assert_array_equal(plain.rgb, again.rgb)
        r.render(other, 0.5, outputs=("rgb", "sensor"))
        third = r.render(eye, 0.1, outputs=("rgb", "sensor"))
        np.testing.assert_array_equal(third.sensor, again.sensor)
        np.testing.assert_array_equal(third.rgb, again.rgb)
        r.set_scene(_pane_room(False))  # a new scene is drawn, not read back
        assert not np.array_equal(r.render(eye, 0.1, outputs=("rgb", "sensor")).rgb, again.rgb)


def test_compiled_culling_draws_what_the_numpy_culling_draws(monkeypatch) -> None:
    import hybridnav.sim.render as render_module

    if render_module._kernels() is None:
        pytest.skip("numba is not installed: only the NumPy path exists")
    scene = _furnished()
    cam = CameraSpec.preset("locobot")
    views = _views(40, 11, (0.4, 0.4), (4.6, 3.6), FURNISHED_TARGETS)
    outputs = ("rgb", "depth", "semantic")
    frames = {}
    for compiled in (True, False):
        if not compiled:
            monkeypatch.setattr(render_module, "_KERNELS", False)
        with _make(cam, scene) as r:
            got = []
            for eye, yaw, pitch in views:
                r.render(eye, yaw, pitch, outputs=outputs)
                got.append((r._gl_indirect.read(), [(g.glass, a, n) for g, a, n in r._draw_list]))
                got.append(r.render(eye, yaw, pitch, outputs=outputs).rgb.tobytes())
            frames[compiled] = got
    assert frames[True] == frames[False]


# -- back-face culling ------------------------------------------------------------------------
def _facing_away_quad(generated: bool) -> Scene:
    """box_room (walls facing in) and an opaque quad at z = 2 wound to face -z, i.e. away
    from an eye at z = 3 looking along -z; `generated`: marked as our generator's scene."""
    b = box_room(size=(4.0, 4.0), height=2.5)
    q = np.array([[0.5, 0.1, 2.0], [3.5, 0.1, 2.0], [3.5, 2.4, 2.0], [0.5, 2.4, 2.0]])
    b.add_quad(q[::-1], SemanticClass.WINDOW, Material.MATTE, color=(60, 200, 240))
    extra = {"generator": "hybridnav.procedural/1"} if generated else {}
    return b.build(SceneMeta("away", extra=extra))


@pytest.mark.parametrize("cull", [False, True])
@pytest.mark.parametrize("generated", [False, True])
def test_back_faces_are_culled_only_when_asked_and_only_in_generated_scenes(
    cull: bool, generated: bool
) -> None:
    cam = CameraSpec.preset("locobot")
    r = Renderer(cam, cull_back_faces=cull)
    r.set_scene(_facing_away_quad(generated))
    try:
        f = r.render(np.array([2.0, 1.2, 3.0]), 0.0, outputs=("depth",))
    except RendererUnavailable as e:  # pragma: no cover - depends on the machine
        pytest.skip(f"no EGL context here: {e}")
    culled = cull and generated  # a hand-made mesh's winding is not known: drawn both sides
    assert r.culls_back_faces is culled
    # culled: the wall 3 m away shows where the quad 1 m away would be
    np.testing.assert_allclose(f.depth, 3.0 if culled else 1.0, atol=0.01)
    r.close()


def test_culling_a_generated_scene_changes_almost_no_pixel_and_no_glass(tmp_path) -> None:
    from hybridnav.scenes.loaders import load_scene, save_scene
    from hybridnav.scenes.navmesh import build_navgrid
    from hybridnav.scenes.procedural import generate_scene

    scene = generate_scene("val", 1)  # has glass: windows and a partition
    save_scene(scene, tmp_path / "s.glb")
    loaded = load_scene(tmp_path / "s.glb")  # as the splits' cached scenes are read
    grid = build_navgrid(scene)
    rng = np.random.default_rng(0)
    cells = np.argwhere(grid.navigable)[rng.integers(0, int(grid.navigable.sum()), 60)]
    eyes = grid.cell_to_world(cells[:, 0], cells[:, 1]) + np.array([0.0, 0.88, 0.0])
    yaws = rng.uniform(0.0, 2.0 * math.pi, len(eyes))
    cam = CameraSpec.preset("locobot")
    outputs = ("rgb", "sensor")
    frames = {}
    for cull in (False, True):
        with _make(cam, loaded) as r:
            r.cull_back_faces = cull
            r.set_scene(loaded)
            got = [r.render(e, y, outputs=outputs) for e, y in zip(eyes, yaws, strict=True)]
            assert r.culls_back_faces is cull
            frames[cull] = got
    n = 0
    rgb_diff = depth_diff = 0
    for a, b in zip(frames[False], frames[True], strict=True):
        n += a.sensor.size
        rgb_diff += int((a.rgb != b.rgb).any(axis=-1).sum())
        depth_diff += int((a.sensor != b.sensor).sum())
        # glass is drawn from both sides either way: its blend (the alpha) is the same
        np.testing.assert_array_equal(a.sensor_alpha, b.sensor_alpha)
    assert any(((0 < f.sensor_alpha) & (f.sensor_alpha < 255)).any() for f in frames[True])
    # measured ~1 in 40,000 on 1,800 views of 12 scenes; a wrong winding differs everywhere
    assert rgb_diff <= 2e-4 * n and depth_diff <= 2e-4 * n
