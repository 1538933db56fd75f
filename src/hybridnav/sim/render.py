"""Headless RGB-D + semantic renderer: moderngl on an EGL context.

The same code runs on a laptop CPU (Mesa llvmpipe) and on a GPU server (the NVIDIA
driver), with no X server. A frame is two passes (opaque, then glass) into one offscreen
framebuffer with up to three render targets, only those the outputs asked for need:

* ``color`` RGBA8: albedo (vertex colour x texture) x the face's baked light, glass
  blended over it;
* ``depth`` R32F: ``-z_view`` of the first surface, glass included, from the rasteriser's
  own 1/w (exact linear depth, not a linearised depth buffer). RG32F when depth_opaque is
  asked for: G is the same written by the opaque pass only (the glass pass masks G off),
  i.e. what an IR depth sensor sees through a pane;
* ``ids`` RG8: semantic class and material id of the first surface's *face*.

The ``sensor`` output is what an IR sensor model needs (`hybridnav.sim.noise.SensorMaterials`)
without the ids target and its readback: the R32F depth target holds depth_opaque negated
on dark surfaces (glass fragments write alpha 0 there, so blending leaves it alone), and
the colour's alpha, read back with the colour anyway, is 255 where only opaque surfaces
were drawn, 0 where nothing was, and in between exactly where glass lies in front. One
R32F target in one framebuffer: with the RG32F target and the framebuffer switch before
the glass pass that depth_opaque needs, rgb + sensor ran at 0.87 / 0.91 of the speed it
runs at now (160x120 / 256x256, llvmpipe, interleaved on 300 poses of a val scene).

Lighting is fixed in the world (ambient + two-sided Lambert from one directional light),
so each face's shade is computed once per scene on the CPU. Per-face values (class,
material, shade, texture layer, and the colour where every face has one) are flat
attributes of each face's provoking vertex: faces are rotated so that it carries their
values, vertices copied only where no vertex can (see `_provoking_layout`). The fragment
shader is then a multiply, a texture lookup on textured faces, and three writes; it
never writes gl_FragDepth, so hidden fragments are rejected before shading.
``gl_PrimitiveID`` indexing a per-face buffer was measured ~1.5x slower on llvmpipe, whose
draw module leaves its fast path when the fragment shader reads it.

Faces are bucketed per (opaque/glass, texture array) group and per spatial chunk; each
frame draws only the chunks whose boxes meet the view frustum, nearest first, one
multi-draw (glMultiDrawElementsIndirect) per group (culling in one compiled call,
`hybridnav.sim.kernels`). A render from the pose and into the targets of the last one (an
agent that bumped into a wall and did not move) reads the image again without drawing it.
All textures share as few texture arrays as possible (usually one), so all textured faces
are one draw. Readback reads only the attachments asked for, straight into numpy arrays
(or the caller's, with ``out=``), with no vertical flip: the projection renders upside
down so GL's bottom-up rows come out top-down.

Threads and processes: the GL context is made lazily, on the first `render`, in the
process and thread that renders, and the renderers of one thread share it (each with its
own buffers, programs and framebuffers; the last one closed releases it), so a worker's
envs switch no context between frames. It is made current again whenever another
library's context was used in between. Using a renderer from another thread raises; so does
rendering in a *forked* child of a process that already had a GL context (OpenGL state
does not survive fork; a hang is the alternative). Build a renderer anywhere and pickle
it to a worker started with 'spawn': it makes its own context there. llvmpipe's
rasteriser threads are set by ``LP_NUM_THREADS`` (read once per process, before the
first context; the ``threads`` argument sets it): Mesa's default (one per core) suits one
renderer per machine, ``threads=0`` (rasterise in the calling thread) one renderer per
core; benchmarks/render.py measures both.
"""

from __future__ import annotations

import math
import os
import struct
import threading
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from hybridnav.scenes.scene import Material, Scene

__all__ = [
    "OUTPUTS",
    "CameraSpec",
    "Frame",
    "Renderer",
    "RendererUnavailable",
    "outward_wound",
    "projection_matrix",
]

OUTPUTS = ("rgb", "depth", "depth_opaque", "semantic", "material", "sensor")
DEFAULT_OUTPUTS = ("rgb", "depth", "semantic", "material")

_INSTALL_HINT = (
    "headless rendering needs EGL and Mesa's drivers; on Debian/Ubuntu install them with "
    "`apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1` (on a GPU server the "
    "NVIDIA driver's libEGL_nvidia is used instead)"
)


class RendererUnavailable(RuntimeError):
    """No usable EGL + OpenGL 4.3 context in this process (missing libraries or driver)."""


# -- camera ---------------------------------------------------------------------------------

_PRESETS: dict[str, dict[str, float | int]] = {
    "locobot": {"width": 160, "height": 120, "hfov_deg": 56.0},
    "sim-eval": {"width": 256, "height": 256, "hfov_deg": 79.0},
}


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera: image size, horizontal field of view, clip range, mount height.

    Pixels are square, so the vertical field of view follows from the aspect ratio
    (as in Habitat). `sensor_height` is the camera's height above the agent's floor
    position; the renderer itself takes the eye position, callers add it.
    """

    width: int = 256
    height: int = 256
    hfov_deg: float = 79.0
    near: float = 0.01
    far: float = 50.0
    sensor_height: float = 0.88

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ValueError(f"CameraSpec.{name} must be an integer >= 1, got {v!r}")
        if not (0.0 < float(self.hfov_deg) < 180.0):
            raise ValueError(
                f"CameraSpec.hfov_deg must be in (0, 180) degrees, got {self.hfov_deg!r}"
            )
        if not (0.0 < float(self.near) < float(self.far)) or not math.isfinite(self.far):
            raise ValueError(
                f"CameraSpec needs 0 < near < far (finite), got near={self.near!r}, "
                f"far={self.far!r}"
            )
        if not math.isfinite(float(self.sensor_height)):
            raise ValueError(f"CameraSpec.sensor_height must be finite, got {self.sensor_height!r}")

    @classmethod
    def preset(cls, name: str, **overrides: float | int) -> CameraSpec:
        """The named camera ("locobot": 160x120, HFOV 56°; "sim-eval": 256x256, HFOV 79°)."""
        if name not in _PRESETS:
            raise ValueError(
                f"unknown camera preset {name!r}; presets are: {', '.join(sorted(_PRESETS))}"
            )
        return cls(**{**_PRESETS[name], **overrides})

    @staticmethod
    def preset_names() -> tuple[str, ...]:
        """The preset cameras' names, for `preset`."""
        return tuple(_PRESETS)

    @property
    def hfov(self) -> float:
        """Horizontal field of view, radians."""
        return math.radians(self.hfov_deg)

    @property
    def vfov(self) -> float:
        """Vertical field of view, radians (square pixels)."""
        return 2.0 * math.atan(math.tan(self.hfov / 2.0) * self.height / self.width)

    @property
    def floor_visible_from(self) -> float:
        """The nearest floor distance in view, metres (a level camera): anything lower than
        the camera and closer than about this is out of the frame, whatever it is. Why it
        matters: at 0.88 m the LoCoBot preset (vertical FOV 43.6°) sees no floor nearer than
        2.2 m, so a planner without memory cannot see the low obstacle it is about to hit
        (`hybridnav analyze RUN --collisions` counts such collisions)."""
        return float(self.sensor_height) / math.tan(self.vfov / 2.0)

    def intrinsics(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels; pixel (u, v) has its centre at (u + 0.5, v + 0.5),
        v growing downwards. What depth back-projection (the egomap) needs."""
        fx = (self.width / 2.0) / math.tan(self.hfov / 2.0)
        return fx, fx, self.width / 2.0, self.height / 2.0

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) camera-frame directions through the pixel centres, with z = -1
        (so optical-axis depth d puts the hit at d * ray)."""
        fx, fy, cx, cy = self.intrinsics()
        u = (np.arange(self.width) + 0.5 - cx) / fx
        v = (np.arange(self.height) + 0.5 - cy) / fy
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu, -vv, -np.ones_like(uu)], axis=-1)


def projection_matrix(camera: CameraSpec, flip_y: bool = False) -> np.ndarray:
    """OpenGL perspective matrix for `camera` (4x4, row-major numpy)."""
    n, f = float(camera.near), float(camera.far)
    sx = 1.0 / math.tan(camera.hfov / 2.0)
    sy = sx * camera.width / camera.height
    p = np.zeros((4, 4))
    p[0, 0] = sx
    p[1, 1] = -sy if flip_y else sy
    p[2, 2] = -(f + n) / (f - n)
    p[2, 3] = -2.0 * f * n / (f - n)
    p[3, 2] = -1.0
    return p


@dataclass
class Frame:
    """One rendered view. Outputs that were not asked for are None.

    rgb: (H, W, 3) uint8. depth: (H, W) float32 metres along the optical axis to the
    first surface, glass included; 0 where nothing was hit. depth_opaque: the same with
    glass ignored. semantic / material: (H, W) uint8 ids of the first surface's face
    (`SemanticClass` / `Material`); 0 where nothing was hit. rgb is C-contiguous;
    semantic and material may be strided views of one (H, W, 2) buffer.

    sensor / sensor_alpha: what an IR depth sensor's material effects need
    (`hybridnav.sim.noise.SensorMaterials` reads them): sensor is (H, W) float32
    depth_opaque, negated where that surface is dark; sensor_alpha is the (H, W) uint8
    alpha of the colour (a view of the frame's RGBA buffer): glass lies in front exactly
    where it is neither 0 (nothing hit) nor 255 (opaque surfaces only). The same
    information as depth_opaque + material for those effects, without the ids target and
    its readback. Not combinable with depth or depth_opaque in one render (they share its
    target).
    """

    rgb: np.ndarray | None
    depth: np.ndarray | None
    depth_opaque: np.ndarray | None
    semantic: np.ndarray | None
    material: np.ndarray | None
    sensor: np.ndarray | None = None
    sensor_alpha: np.ndarray | None = None


# -- shaders ----------------------------------------------------------------------------------
# Everything per face (class, material id and the baked light) is a flat attribute of the
# face's provoking (last) vertex; see `_provoking_layout`. gl_PrimitiveID would do the same
# without touching the vertices, but on llvmpipe it takes the draw module off its fast path
# (~1.5x the whole frame, measured). The light is fixed, so it is computed once per face on
# the CPU: the fragment shader only multiplies (and samples the texture where there is one),
# and writes no gl_FragDepth, so the depth test can reject hidden fragments before shading.
_VERTEX_SHADER = """
#version 330 core
layout(std140) uniform Pose {   // one buffer write per frame, shared by both programs
    mat4 u_view_proj;
};
in vec3 in_pos;
in vec4 in_color;
in vec4 in_flat;                // (class, material, shade, layer) / 255 of the provoking face
#ifdef TEXTURED
in vec2 in_uv;
out vec2 v_uv;
#endif
#ifdef FLAT_COLOR
flat
#endif
out vec3 v_color;
flat out vec4 v_flat;
void main() {
    gl_Position = u_view_proj * vec4(in_pos, 1.0);
    v_color = in_color.rgb;
    v_flat = in_flat;
#ifdef TEXTURED
    v_uv = in_uv;
#endif
}
"""

_FRAGMENT_SHADER = """
#version 330 core
uniform float u_alpha;          // 1 for opaque faces, the pane's opacity for glass
uniform bool u_sensor;          // the "sensor" output: depth_opaque, negated on dark faces
#ifdef TEXTURED
uniform sampler2DArray u_tex;
in vec2 v_uv;
#endif
#ifdef FLAT_COLOR
flat
#endif
in vec3 v_color;
flat in vec4 v_flat;
layout(location = 0) out vec4 f_color;
layout(location = 1) out vec4 f_depth;   // R32F depth, or RG32F (depth, depth_opaque)
layout(location = 2) out vec4 f_ids;     // RG8: (class, material) / 255
void main() {
    vec3 albedo = v_color * v_flat.z;
#ifdef TEXTURED
    albedo *= texture(u_tex, vec3(v_uv, v_flat.w * 255.0)).rgb;
#endif
    // 1 / w_clip is -z_view, interpolated exactly by the rasteriser: linear depth for free.
    float d = 1.0 / gl_FragCoord.w;
    f_color = vec4(albedo, u_alpha);
    f_depth = vec4(d, d, 0.0, 1.0);
    if (u_sensor) {  // glass: alpha 0, so the blend keeps what the opaque pass wrote
        bool dark = abs(v_flat.y * 255.0 - MATERIAL_DARK) < 0.5;
        f_depth = vec4(dark ? -d : d, 0.0, 0.0, u_alpha < 1.0 ? 0.0 : 1.0);
    }
    f_ids = vec4(v_flat.xy, 0.0, 1.0);
}
"""

GLASS_OPACITY = 0.35
# Processes that have made a GL context. A forked child inherits this set without being in
# it, which is how it knows it must not touch GL.
_context_pids: set[int] = set()
# The context current in each thread (set when one is made current by a renderer).
_current = threading.local()
# The renderers of one thread share one GL context (`_SharedContext`): several envs in one
# worker then cost no context switch per frame (Mesa flushes on every eglMakeCurrent), and
# the same frames stepped in turns over 8 renderers cost 2.6 % more than one by one, not
# 6.5 % (4 renderers: 2.4 against 3.4 %).
_shared = threading.local()


class _SharedContext:
    """A thread's GL context and how many renderers use it (released with the last)."""

    __slots__ = ("ctx", "users", "pose_owner")

    def __init__(self, ctx) -> None:
        self.ctx, self.users, self.pose_owner = ctx, 0, None
_LIGHT = np.array([0.45, 0.8, 0.3]) / np.linalg.norm([0.45, 0.8, 0.3])
_AMBIENT = 0.35  # share of a face's albedo that it shows whatever way it faces
_CMD = 5  # uint32 per DrawElementsIndirectCommand


def _face_shade(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per-face brightness in (0, 1]: ambient plus two-sided Lambert from the fixed light.

    Two-sided (|n . L|) because scans have mixed winding; with the light fixed in the world
    this is all the lighting there is, so it is baked once per scene, not per pixel. Faces
    of one box facing different ways get different shades, so RGB shows the geometry.
    Degenerate faces (no normal) get the ambient term only.
    """
    tri = vertices[faces].astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1)
    cos = np.abs(n @ _LIGHT) / np.where(length > 0, length, 1.0)
    return _AMBIENT + (1.0 - _AMBIENT) * cos


def _provoking_layout(
    faces: np.ndarray, face_keys: np.ndarray, n_vertices: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give every face a last (provoking) vertex that carries that face's key, for flat
    (per-face) attributes.

    A vertex's flat attribute is read only by the faces it is the provoking vertex of, so
    a vertex can serve any number of faces with one key. Faces are rotated (winding kept)
    onto a vertex claimed for their key, in a few vectorised greedy rounds; faces left over
    get a copy of their vertex, one copy per distinct (vertex, key). Returns (faces, source
    vertex of each output vertex, key of each output vertex). Builder meshes need few or
    no copies; smooth scans need some where neighbouring faces differ in key.
    """
    f = faces.astype(np.int64)
    keys = face_keys.astype(np.int64)
    nf = len(f)
    vkey = np.full(n_vertices, -1, np.int64)  # the key a vertex carries, -1: not yet claimed
    corner = np.full(nf, -1, np.int64)  # which corner of each face is its provoking vertex
    for _ in range(2):
        for c in (2, 1, 0):
            todo = np.flatnonzero(corner < 0)
            if not len(todo):
                break
            v = f[todo, c]
            free = vkey[v] < 0
            if free.any():  # the first face asking for a free vertex claims it
                fv, first = np.unique(v[free], return_index=True)
                vkey[fv] = keys[todo[free][first]]
            for cc in (2, 1, 0):  # every face whose corner now carries its key takes it
                todo = np.flatnonzero(corner < 0)
                hit = vkey[f[todo, cc]] == keys[todo]
                corner[todo[hit]] = cc
    rows = np.arange(nf)
    k = np.maximum(corner, 0)
    out = np.stack([f[rows, (k + 1) % 3], f[rows, (k + 2) % 3], f[rows, k]], axis=1)
    src = np.arange(n_vertices)
    vert_keys = np.maximum(vkey, 0)
    bad = corner < 0
    if bad.any():
        pairs = np.stack([out[bad, 2], keys[bad]], axis=1)
        uniq, inv = np.unique(pairs, axis=0, return_inverse=True)
        out[bad, 2] = n_vertices + inv.ravel()
        src = np.concatenate([src, uniq[:, 0]])
        vert_keys = np.concatenate([vert_keys, uniq[:, 1]])
    return out, src, vert_keys


def _texture_arrays(textures: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Stack the scene's textures into as few (layers, H, W, 3) arrays as possible, so that
    all textured faces draw with one texture bound (one draw call instead of one per image).

    A texture whose size divides the largest one (by a factor of at most 8 each way) is
    scaled up to it by repeating texels, which with nearest-texel sampling and box-filtered
    mipmaps shows exactly the same colours; others go into an array of their own size. At
    most 255 layers per array (the layer is an 8-bit attribute). Returns (arrays, array of
    each texture, layer of each texture).
    """
    if not textures:  # index 0 is never used, it only keeps the lookups simple
        return [], np.zeros(1, np.int64), np.zeros(1, np.int64)
    th = max(t.shape[0] for t in textures)
    tw = max(t.shape[1] for t in textures)
    stacks: dict[tuple[int, int, int], list[np.ndarray]] = {}
    place = []
    for img in textures:
        h, w = img.shape[:2]
        fy, fx = th // h, tw // w
        if th % h == 0 and tw % w == 0 and fy <= 8 and fx <= 8:
            img, size = np.repeat(np.repeat(img, fy, axis=0), fx, axis=1), (th, tw)
        else:
            size = (h, w)
        batch = 0
        while len(stacks.get((*size, batch), ())) >= 255:
            batch += 1
        layers = stacks.setdefault((*size, batch), [])
        place.append(((*size, batch), len(layers)))
        layers.append(np.ascontiguousarray(img, dtype=np.uint8))
    keys = list(stacks)
    arrays = [np.stack(stacks[k]) for k in keys]
    which = np.array([keys.index(k) for k, _ in place], np.int64)
    layer = np.array([i for _, i in place], np.int64)
    return arrays, which, layer


_PACK_MAT4 = struct.Struct("16f").pack
_KERNELS: object = None  # hybridnav.sim.kernels once imported; False where numba is missing


def _kernels():
    """The compiled loops (`hybridnav.sim.kernels`), imported on the first frame (numba
    takes ~0.3 s to import), or None without numba (the NumPy path is kept)."""
    global _KERNELS
    if _KERNELS is None:
        from hybridnav.sim.noise import _import_kernels

        _KERNELS = _import_kernels() or False
    return _KERNELS or None


_WANTED: dict = {}


def _wanted(outputs: Iterable[str]) -> frozenset[str]:
    """The set of outputs asked for, checked (and remembered: callers ask the same each
    frame)."""
    try:
        return _WANTED[outputs]
    except (KeyError, TypeError):  # new, or unhashable (a list)
        pass
    wanted = frozenset((outputs,) if isinstance(outputs, str) else outputs)
    bad = sorted(wanted - set(OUTPUTS))
    if bad:
        raise ValueError(f"unknown render outputs {bad}; choose from {list(OUTPUTS)}")
    if isinstance(outputs, str | tuple | frozenset) and len(_WANTED) < 64:
        _WANTED[outputs] = wanted
    return wanted


def _pose(eye: np.ndarray, yaw: float, pitch: float) -> tuple[float, float, float, float, float]:
    """(x, y, z, yaw, pitch) as checked finite floats."""
    try:
        if isinstance(eye, np.ndarray) and eye.shape != (3,):
            raise ValueError
        x, y, z = eye
        pose = (float(x), float(y), float(z), float(yaw), float(pitch))
    except (TypeError, ValueError):
        raise ValueError(f"eye must be a finite (x, y, z) position, got {eye!r}") from None
    if not math.isfinite(sum(pose)):  # one test for the usual case; inf or nan make it fail
        if not all(math.isfinite(v) for v in pose[:3]):
            raise ValueError(f"eye must be a finite (x, y, z) position, got {eye!r}")
        if not (math.isfinite(pose[3]) and math.isfinite(pose[4])):
            raise ValueError(f"yaw and pitch must be finite, got yaw={yaw!r}, pitch={pitch!r}")
    return pose


def _view_proj(
    proj: tuple[float, float, float, float], x: float, y: float, z: float, yaw: float, pitch: float
) -> list[float]:
    """projection @ look_at_view(eye, yaw, pitch), row-major, in plain floats.

    `proj` holds the four non-trivial entries of `projection_matrix` (p00, p11, p22, p23).
    The same matrix as the numpy product (a test checks), without its ~30 us per frame.
    """
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    # rows of the view rotation (camera axes in the world), then the translation
    v0 = (cy, 0.0, -sy)
    v1 = (sy * sp, cp, cy * sp)
    v2 = (sy * cp, -sp, cy * cp)
    t0 = -(v0[0] * x + v0[2] * z)
    t1 = -(v1[0] * x + v1[1] * y + v1[2] * z)
    t2 = -(v2[0] * x + v2[1] * y + v2[2] * z)
    p00, p11, p22, p23 = proj
    return [
        p00 * v0[0], 0.0, p00 * v0[2], p00 * t0,
        p11 * v1[0], p11 * v1[1], p11 * v1[2], p11 * t1,
        p22 * v2[0], p22 * v2[1], p22 * v2[2], p22 * t2 + p23,
        -v2[0], -v2[1], -v2[2], -t2,
    ]  # fmt: skip


def outward_wound(scene: Scene) -> bool:
    """Whether every face of `scene` is wound counter-clockwise seen from outside, so that
    back faces can be culled: true of our generator's scenes (boxes and slabs built by
    `hybridnav.scenes.primitives`), not known of a scan or a hand-made mesh."""
    extra = scene.meta.extra if isinstance(scene.meta.extra, dict) else {}
    return scene.meta.source == "procedural" and str(extra.get("generator", "")).startswith(
        "hybridnav.procedural/"
    )


@dataclass
class _Group:
    """Faces drawn with one program/texture state: a run of chunks in the index buffer."""

    glass: bool
    texture: int  # index into the texture arrays, -1 for none
    chunks: np.ndarray  # indices into the chunk arrays


class Renderer:
    """Renders a `Scene` from a camera pose into a `Frame`.

    Construction is cheap and does not touch OpenGL; the context is made on the first
    `render` in the process (and thread) that renders, so a renderer can be built in a
    parent and shipped to a worker.

    Speed: faces are bucketed into spatial chunks; each frame draws only the chunks whose
    bounding boxes meet the view frustum, nearest first (so the depth test rejects hidden
    fragments before shading), with one multi-draw per (opaque/glass, texture array)
    group, usually three in all. Light is baked per face, so a fragment costs a multiply
    and, on textured faces, one texel lookup. With `cull_back_faces` (opt-in) the opaque
    faces turned away from the camera are dropped before they are binned: in our scenes
    about half of a frame's triangles, and transforming and binning them, not shading
    pixels, is most of a small frame's time (a 40x30 frame costs over half a 160x120 one).
    """

    def __init__(
        self, camera: CameraSpec, threads: int | None = None, cull_back_faces: bool = False
    ) -> None:
        """`threads`: llvmpipe rasteriser threads (sets LP_NUM_THREADS before this process's
        first GL context; 0 rasterises in the calling thread, the fastest with one renderer
        per core); None keeps the environment's setting (Mesa's default: one per core).

        `cull_back_faces`: skip the opaque faces that face away from the camera in scenes
        of our generator, whose faces all face outwards (`culls_back_faces`); ~1/3 off an
        llvmpipe frame. Off by default because the images are not bit for bit the same:
        ~1 pixel in 40,000 differs, at edges where a back face filled a crack
        (tests/test_render.py measures it), and committed results replay exactly only
        without it. Glass is always drawn from both sides: a pane is seen through both of
        its faces. Scans (mixed winding) are never culled."""
        if not isinstance(camera, CameraSpec):
            raise ValueError(f"Renderer needs a CameraSpec, got {type(camera).__name__}")
        if threads is not None and (
            isinstance(threads, bool) or not isinstance(threads, int) or threads < 0
        ):
            raise ValueError(f"threads must be a non-negative integer or None, got {threads!r}")
        if not isinstance(cull_back_faces, bool):
            raise ValueError(f"cull_back_faces must be True or False, got {cull_back_faces!r}")
        self.camera = camera
        self.threads = threads
        self.cull_back_faces = cull_back_faces
        self._cull_back = False  # whether the current scene's opaque pass culls back faces
        self._scene: Scene | None = None
        self._scene_dirty = False
        self._ctx = None
        self._pid: int | None = None
        self._thread: int | None = None
        self._last_pose: tuple | None = None
        self._drawn: tuple | None = None  # (pose, framebuffers) of what the targets now hold
        self._rgba: np.ndarray | None = None  # the colour readback, before alpha is dropped
        proj = projection_matrix(camera, flip_y=True)
        self._proj_coeffs = (proj[0, 0], proj[1, 1], proj[2, 2], proj[2, 3])

    # -- public --------------------------------------------------------------------------
    def set_scene(self, scene: Scene) -> None:
        """Use `scene` for the following renders (uploaded on the next render)."""
        if not isinstance(scene, Scene):
            raise ValueError(f"set_scene needs a Scene, got {type(scene).__name__}")
        self._scene = scene
        self._scene_dirty = True

    @property
    def scene(self) -> Scene | None:
        return self._scene

    @property
    def culls_back_faces(self) -> bool:
        """Whether the current scene's opaque faces are culled when they face away: with
        `cull_back_faces`, in scenes of our generator only (`outward_wound`)."""
        return self.cull_back_faces and self._scene is not None and outward_wound(self._scene)

    @property
    def gl_renderer(self) -> str:
        """The GL_RENDERER string ("llvmpipe ..." on CPU); creates the context."""
        self._ensure_context()
        return str(self._ctx.info["GL_RENDERER"])

    def render(
        self,
        eye: np.ndarray,
        yaw: float,
        pitch: float = 0.0,
        outputs: Iterable[str] = DEFAULT_OUTPUTS,
        out: Frame | None = None,
    ) -> Frame:
        """Render from camera position `eye` (world x, y, z) and heading `yaw`/`pitch`
        (radians, `hybridnav.geometry` conventions). Only `outputs` are read back.

        `out`: a Frame from an earlier call with the same outputs, whose arrays are
        overwritten instead of allocating new ones (the caller copies what it keeps).
        By default every call returns fresh arrays.
        """
        # Plain Python on the hot path: at 1,000+ frames/s each numpy call is a few percent.
        wanted = _wanted(outputs)
        pose = _pose(eye, yaw, pitch)
        self._ensure_context()
        if self._scene is None:
            raise RuntimeError("Renderer.render called before set_scene(scene)")
        if self._scene_dirty:
            self._upload_scene(self._scene)
        fbos = self._gl_fbos.get(wanted) or self._framebuffers(wanted)
        # The same pose into the same framebuffer as the last draw (an agent that bumped into
        # a wall and did not move): the targets still hold that image, so read it again.
        if self._drawn is None or self._drawn[1] is not fbos or self._drawn[0] != pose:
            self._draw(pose, fbos)
            self._drawn = (pose, fbos)
        return self._read(wanted, out, fbos[0])

    def close(self) -> None:
        """Release this renderer's GL objects, and the thread's GL context with its last
        renderer (only in the process that made them)."""
        shared = getattr(self, "_gl_shared", None)
        if self._ctx is not None and self._pid == os.getpid() and shared is not None:
            ctx = self._ctx
            mine = threading.get_ident() == self._thread
            try:
                if mine and shared.users > 1:  # the others go on: free only our objects
                    if getattr(_current, "ctx", None) is not ctx:
                        ctx.__enter__()
                        _current.ctx = ctx
                    for obj in self._gl_objects():
                        obj.release()
            except Exception:  # best effort at shutdown
                pass
            shared.users -= 1
            if shared.pose_owner is self:
                shared.pose_owner = None
            if shared.users <= 0:
                if getattr(_shared, "context", None) is shared:
                    _shared.context = None
                if getattr(_current, "ctx", None) is ctx:
                    _current.ctx = None
                try:
                    ctx.release()
                except Exception:  # best effort at shutdown
                    pass
        self._ctx = None
        self._pid = None
        self._gl_shared = None
        self._scene_dirty = self._scene is not None

    def _gl_objects(self) -> list:
        """Every GL object this renderer made in the shared context, once each."""
        objs = [self._gl_pose, *self._gl_buffers, *self._gl_textures, *self._gl_vaos.values(),
                *self._gl_all_progs.values(), *self._gl_targets.values()]  # fmt: skip
        for fbos in self._gl_fbos.values():
            objs.extend(fbos[:2])
        return list({id(o): o for o in objs}.values())

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getstate__(self) -> dict:
        # GL objects never cross a process boundary: a pickled renderer (e.g. sent to a
        # spawned worker) arrives without a context and makes its own.
        state = {k: v for k, v in self.__dict__.items() if not k.startswith("_gl_")}
        state.update(_ctx=None, _pid=None, _thread=None, _last_pose=None, _drawn=None,
                     _rgba=None)
        state["_scene_dirty"] = self._scene is not None
        return state

    # -- context and scene -----------------------------------------------------------------
    def _ensure_context(self) -> None:
        pid = os.getpid()
        if self._ctx is not None and self._pid == pid:
            if threading.get_ident() != self._thread:
                raise RuntimeError(
                    "this Renderer's GL context belongs to another thread; "
                    "make one Renderer per thread (or per worker process)"
                )
            if getattr(_current, "ctx", None) is not self._ctx:
                # moderngl calls go to whichever context is current in this thread, so with
                # several renderers alive, make ours current (only when it changes).
                self._ctx.__enter__()
                _current.ctx = self._ctx
            return
        if self._ctx is not None or _context_pids and pid not in _context_pids:
            # A forked child of a process that had a GL context: libEGL/Mesa state (and
            # llvmpipe's rasteriser threads, which do not survive fork) came along half
            # alive, and even a new context can deadlock. Refuse instead of hanging.
            self._ctx = None
            raise RuntimeError(
                f"process {pid} was forked from process {sorted(_context_pids)[0]}, which "
                "already had a GL context; OpenGL does not survive fork. Start render "
                "workers with multiprocessing's 'spawn' (or 'forkserver') method, or fork "
                "before the first render; a Renderer may be built, even used, in the parent "
                "and pickled to a spawned worker"
            )
        self._create_context()

    def _create_context(self) -> None:
        if self.threads is not None:
            os.environ["LP_NUM_THREADS"] = str(self.threads)
        try:
            import moderngl
        except ImportError as e:  # pragma: no cover - moderngl is a dependency
            raise RendererUnavailable(
                f"moderngl is not importable ({e}); pip install moderngl"
            ) from e
        shared = getattr(_shared, "context", None)
        if shared is None:
            try:
                ctx = moderngl.create_context(standalone=True, backend="egl", require=430)
            except Exception as e:  # glcontext raises plain Exceptions
                raise RendererUnavailable(
                    f"could not create an EGL OpenGL 4.3 context ({e}); {_INSTALL_HINT}"
                ) from e
            # The state every renderer draws with (a draw restores what it changes).
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.disable(moderngl.CULL_FACE)  # scans have mixed winding; see cull_back_faces
            # The projection flips y (rows come out top-down), which turns the outward
            # faces' counter-clockwise winding clockwise on screen.
            ctx.front_face = "cw"
            ctx.cull_face = "back"
            ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
            ctx.provoking_vertex = moderngl.LAST_VERTEX_CONVENTION
            shared = _shared.context = _SharedContext(ctx)
        ctx = shared.ctx
        if getattr(_current, "ctx", None) is not ctx:
            ctx.__enter__()
        _current.ctx = ctx
        shared.users += 1
        self._gl_shared = shared
        self._ctx = ctx
        self._pid = os.getpid()
        _context_pids.add(self._pid)
        self._thread = threading.get_ident()
        self._last_pose = self._drawn = None
        self._scene_dirty = self._scene is not None
        self._gl_fbos: dict = {}
        self._gl_targets: dict = {}
        self._gl_all_progs: dict = {}
        self._gl_pose = ctx.buffer(reserve=64, dynamic=True)  # bound to block 0 by `_draw`
        self._gl_vaos: dict = {}
        self._gl_buffers: list = []
        self._gl_textures: list = []
        self._cull_flag = moderngl.CULL_FACE
        self._blend_flag = moderngl.BLEND
        self._gl_nearest_mip = moderngl.NEAREST_MIPMAP_NEAREST
        self._gl_nearest = moderngl.NEAREST

    def _programs(self, flat_color: bool) -> dict:
        """{textured: program} for the scene's kind of colour (made once per context).

        Untextured faces get a program without a sampler. `flat_color`: every face has one
        colour (builder meshes), so colour is a flat attribute like the ids and nothing but
        the texture coordinates is interpolated per pixel; scans with per-vertex colours
        interpolate it."""
        progs = {}
        for textured in (False, True):
            prog = self._gl_all_progs.get((textured, flat_color))
            if prog is None:
                defs = ("#define TEXTURED\n" if textured else "") + (
                    "#define FLAT_COLOR\n" if flat_color else ""
                )
                defs += f"#define MATERIAL_DARK {int(Material.DARK)}.0\n"
                vs = _VERTEX_SHADER.replace("core\n", "core\n" + defs, 1)
                fs = _FRAGMENT_SHADER.replace("core\n", "core\n" + defs, 1)
                prog = self._ctx.program(vertex_shader=vs, fragment_shader=fs)
                if "u_tex" in prog:
                    prog["u_tex"].value = 0
                prog["Pose"].binding = 0
                self._gl_all_progs[(textured, flat_color)] = prog
            progs[textured] = prog
        return progs

    def _target(self, name: str):
        """One render target, made on first use (the ones never asked for cost nothing)."""
        t = self._gl_targets.get(name)
        if t is None:
            ctx, size = self._ctx, (self.camera.width, self.camera.height)
            if name == "zbuf":
                t = ctx.depth_renderbuffer(size)
            else:
                components, dtype = {
                    "color": (4, "f1"),
                    "depth": (1, "f4"),
                    "depth2": (2, "f4"),
                    "ids": (2, "f1"),
                }[name]
                t = ctx.renderbuffer(size, components=components, dtype=dtype)
            self._gl_targets[name] = t
        return t

    def _framebuffers(self, wanted: frozenset[str]) -> tuple:
        """(opaque pass, glass pass) framebuffers with only the targets `wanted` needs, and
        whether the depth target carries the "sensor" signs.

        Every target written costs per pixel on llvmpipe, so depth is one R32F channel
        unless depth_opaque is asked for (then RG32F, G masked off for the glass pass), and
        the ids target is only there when ids are asked for. Targets keep the shader's
        locations (0 colour, 1 depth, 2 ids), so ids need a depth target before them."""
        ids = "semantic" in wanted or "material" in wanted
        sensor = "sensor" in wanted
        if sensor and ("depth" in wanted or "depth_opaque" in wanted):
            raise ValueError(
                "render output 'sensor' carries depth_opaque (as absolute values) in the "
                "depth target and cannot be asked for with depth or depth_opaque; ask for one "
                "or the other"
            )
        depth = "depth2" if "depth_opaque" in wanted else "depth"
        if not ids and "depth" not in wanted and "depth_opaque" not in wanted and not sensor:
            depth = None
        key = (depth, ids)
        fbos = self._gl_fbos.get(key)
        if fbos is None:
            names = ["color"] + ([depth] if depth else []) + (["ids"] if ids else [])
            targets = [self._target(n) for n in names]
            fbo = self._ctx.framebuffer(targets, self._target("zbuf"))
            glass = fbo
            if depth == "depth2":  # the glass pass leaves depth_opaque (G) alone
                glass = self._ctx.framebuffer(targets, self._target("zbuf"))
                mask = [(True, True, True, True)] * len(targets)
                mask[1] = (True, False, False, False)
                glass.color_mask = tuple(mask)
            fbos = self._gl_fbos[key] = (fbo, glass)
        fbos = self._gl_fbos[wanted] = (*fbos, sensor)  # the render loop's lookup
        return fbos

    def _upload_scene(self, scene: Scene) -> None:
        """Chunk and group the faces, bake their light, lay out the per-face attributes
        (class, material, shade) on provoking vertices, upload everything once."""
        ctx = self._ctx
        for obj in [*self._gl_buffers, *self._gl_textures, *self._gl_vaos.values()]:
            obj.release()
        arrays, tex_array, tex_layer = _texture_arrays(scene.textures)
        textured = scene.face_texture >= 0
        tex = np.where(textured, tex_array[np.maximum(scene.face_texture, 0)], -1)
        layer = np.where(textured, tex_layer[np.maximum(scene.face_texture, 0)], 0)
        shade = np.rint(_face_shade(scene.vertices, scene.faces) * 255).astype(np.int64)
        keys = (
            scene.face_class.astype(np.int64)
            | (scene.face_material.astype(np.int64) << 8)
            | (shade << 16)
            | (layer << 24)
        )
        fc = scene.vertex_colors[scene.faces].astype(np.int64)  # (F, 3 corners, rgb)
        flat_color = bool(np.all(fc == fc[:, :1]))
        if flat_color:  # the colour is per face too: part of what the provoking vertex carries
            keys |= (fc[:, 0, 0] << 32) | (fc[:, 0, 1] << 40) | (fc[:, 0, 2] << 48)
        faces, src, vert_keys = _provoking_layout(scene.faces, keys, len(scene.vertices))
        progs = self._programs(flat_color)
        self._gl_u_alpha = {t: p["u_alpha"] for t, p in progs.items()}
        self._alpha = {t: -1.0 for t in progs}
        self._gl_u_sensor = {t: p["u_sensor"] for t, p in progs.items()}
        self._sensor = {t: None for t in progs}

        # Spatial chunks: a grid over x-z (y is up), sized for a few hundred cells, each face
        # in the cell of its box's centre. Large faces (floors, long walls) too: a chunk of
        # all large faces was measured to cost ~15 % more shaded fragments (it is always
        # near, so drawn first, its far walls unoccluded).
        tri = scene.vertices[scene.faces].astype(np.float64)
        tlo, thi = tri.min(axis=1), tri.max(axis=1)
        lo, hi = scene.bounds.astype(np.float64)
        extent = max(float(hi[0] - lo[0]), float(hi[2] - lo[2]), 1e-6)
        cell = min(max(extent / 8.0, 1.5), 4.0)
        cx = np.floor(((tlo[:, 0] + thi[:, 0]) / 2 - lo[0]) / cell).astype(np.int64)
        cz = np.floor(((tlo[:, 2] + thi[:, 2]) / 2 - lo[2]) / cell).astype(np.int64)
        ncz = int(cz.max()) + 2
        cell_id = cx * ncz + cz
        glass = (scene.face_material == int(Material.GLASS)).astype(np.int64)
        order = np.lexsort((cell_id, tex, glass))
        keys = np.stack([glass[order], tex[order], cell_id[order]], axis=1)
        change = np.flatnonzero(np.any(np.diff(keys, axis=0) != 0, axis=1)) + 1
        starts = np.concatenate([[0], change])
        ends = np.concatenate([change, [len(order)]])
        # chunk bounds, from the per-face boxes
        self._chunk_lo = np.minimum.reduceat(tlo[order], starts, axis=0)
        self._chunk_hi = np.maximum.reduceat(thi[order], starts, axis=0)
        self._chunk_center = (self._chunk_lo + self._chunk_hi) / 2
        self._chunk_half = (self._chunk_hi - self._chunk_lo) / 2
        cmds = np.zeros((len(starts), _CMD), np.uint32)
        cmds[:, 0] = 3 * (ends - starts)
        cmds[:, 1] = 1
        cmds[:, 2] = 3 * starts
        self._chunk_cmds = cmds
        gkey = keys[starts][:, :2]
        gchange = np.flatnonzero(np.any(np.diff(gkey, axis=0) != 0, axis=1)) + 1
        gb = np.concatenate([[0], gchange, [len(starts)]])
        self._groups = [
            _Group(bool(gkey[a, 0]), int(gkey[a, 1]), np.arange(a, b))
            for a, b in zip(gb[:-1], gb[1:], strict=True)
        ]
        self._chunk_group = np.repeat(np.arange(len(self._groups)), np.diff(gb))
        self._chunk_glass = np.array([g.glass for g in self._groups], bool)[self._chunk_group]
        # groups stay in order, chunks sort by distance within them (distances << 1e6 m)
        # Draw order of the groups: opaque untextured, then opaque textured (a texel
        # lookup is the dearest part of a fragment, so textured fragments are the ones best
        # left for the depth test to reject), each textured group with the largest faces
        # first (the big occluders), glass last. Measured: ~3 % of a frame over the
        # largest-faces-first order alone.
        area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        area_sorted = area[order]
        mean_area = np.array(
            [area_sorted[starts[g.chunks[0]] : ends[g.chunks[-1]]].mean() for g in self._groups]
        )
        glass_group = np.array([g.glass for g in self._groups], bool)
        textured_group = np.array([g.texture >= 0 for g in self._groups], bool)
        self._group_by_rank = np.lexsort((-mean_area, textured_group, glass_group))
        rank = np.empty(len(self._groups), np.int64)
        rank[self._group_by_rank] = np.arange(len(self._groups))
        self._chunk_rank = rank[self._chunk_group]
        self._chunk_sort_base = self._chunk_rank * 1e6
        self._chunk_sign = np.where(self._chunk_glass, -1.0, 1.0)
        self._chunk_box = np.column_stack(
            [self._chunk_center, np.ones(len(starts)), self._chunk_half]
        )
        self._cull_planes = np.zeros((7, 6))
        self._ranks = np.arange(len(self._groups))
        self._group_in_rank = [self._groups[g] for g in self._group_by_rank.tolist()]

        nv = len(src)
        vdata = np.zeros(
            nv, dtype=[("pos", "f4", 3), ("col", "u1", 4), ("flat", "u1", 4), ("uv", "f4", 2)]
        )
        vdata["pos"] = scene.vertices[src]
        if flat_color:
            for i in range(3):
                vdata["col"][:, i] = (vert_keys >> (32 + 8 * i)) & 255
        else:
            vdata["col"][:, :3] = scene.vertex_colors[src]
        vdata["col"][:, 3] = 255
        for i in range(4):  # class, material, shade, texture layer
            vdata["flat"][:, i] = (vert_keys >> (8 * i)) & 255
        if scene.uv is not None:
            vdata["uv"] = scene.uv[src]
        vbo = ctx.buffer(vdata.tobytes())
        ibo = ctx.buffer(np.ascontiguousarray(faces[order], dtype=np.uint32).tobytes())
        self._gl_indirect = ctx.buffer(reserve=max(cmds.nbytes, 4), dynamic=True)
        self._gl_buffers = [vbo, ibo, self._gl_indirect]
        layouts = {
            False: (vbo, "3f 4f1 4f1 8x", "in_pos", "in_color", "in_flat"),
            True: (vbo, "3f 4f1 4f1 2f", "in_pos", "in_color", "in_flat", "in_uv"),
        }
        self._gl_vaos = {
            t: ctx.vertex_array(progs[t], [layouts[t]], ibo, index_element_size=4, skip_errors=True)
            for t in (False, True)
        }
        self._gl_textures = []
        for stack in arrays:
            n, h, w = stack.shape[:3]
            t = ctx.texture_array((w, h, n), 3, data=stack.tobytes(), alignment=1)
            t.build_mipmaps()
            t.repeat_x = t.repeat_y = True
            # Mipmapped (no shimmer at a distance) but one texel per lookup: trilinear
            # filtering costs ~20 % of an llvmpipe frame for little at these image sizes.
            t.filter = (self._gl_nearest_mip, self._gl_nearest)
            self._gl_textures.append(t)
        self._scene_dirty = False
        self._cull_back = self.culls_back_faces
        self._last_pose = self._drawn = None

    # -- per frame -----------------------------------------------------------------------
    def _draw(self, pose: tuple[float, float, float, float, float], fbos: tuple) -> None:
        if pose != self._last_pose:
            vp = _view_proj(self._proj_coeffs, *pose)
            self._gl_pose.write(_PACK_MAT4(*vp[0::4], *vp[1::4], *vp[2::4], *vp[3::4]))
            self._cull(vp, pose[:3])
            self._last_pose = pose
        ctx = self._ctx
        shared = self._gl_shared
        if shared.pose_owner is not self:  # the programs read the pose from block 0
            self._gl_pose.bind_to_uniform_block(0)
            shared.pose_owner = self
        fbo, fbo_glass, sensor = fbos
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        if self._cull_back:
            ctx.enable(self._cull_flag)
        glass_started = False
        for g, first, count in self._draw_list:
            if g.glass and not glass_started:
                glass_started = True
                if fbo_glass is not fbo:
                    fbo_glass.use()
                ctx.enable(self._blend_flag)
                if self._cull_back:  # both faces of a pane blend, as without culling
                    ctx.disable(self._cull_flag)
            textured = g.texture >= 0
            alpha = GLASS_OPACITY if g.glass else 1.0
            if self._alpha[textured] != alpha:  # uniforms are only sent when they change
                self._gl_u_alpha[textured].value = alpha
                self._alpha[textured] = alpha
            if self._sensor[textured] is not sensor:
                self._gl_u_sensor[textured].value = sensor
                self._sensor[textured] = sensor
            if textured:
                self._gl_textures[g.texture].use(0)
            self._gl_vaos[textured].render_indirect(self._gl_indirect, count=count, first=first)
        if glass_started:
            ctx.disable(self._blend_flag)
        elif self._cull_back:
            ctx.disable(self._cull_flag)

    def _cull(self, vp: list[float], eye: tuple[float, float, float]) -> None:
        """Chunks whose boxes meet the frustum, per group nearest first (glass: farthest
        first, for blending), written as the frame's indirect draw commands."""
        r0, r1, r2, r3 = vp[0:4], vp[4:8], vp[8:12], vp[12:16]
        # Frustum planes (Gribb & Hartmann: w +- x, w +- y, w +- z of the clip matrix's
        # rows), then the same with |a|, |b|, |c|: a box is out when centre . plane +
        # half . |plane| < 0 for any plane. One (chunks x 7) @ (7 x 6) product for all.
        m = self._cull_planes
        for j, (a, sign) in enumerate(((r0, 1), (r0, -1), (r1, 1), (r1, -1), (r2, 1), (r2, -1))):
            for i in range(4):
                m[i, j] = r3[i] + sign * a[i]
        np.abs(m[:3], out=m[4:])
        kernels = _kernels()
        if kernels is not None:  # the same chunks in the same order, one compiled call
            visible = kernels.cull_chunks(
                m, self._chunk_box, self._chunk_center, self._chunk_half, self._chunk_sign,
                self._chunk_sort_base, *eye,
            )  # fmt: skip
        else:
            visible = np.flatnonzero((self._chunk_box @ m).min(axis=1) >= 0.0)
            # nearest first by squared distance from the eye to the box (glass: farthest
            # first)
            gap = np.abs(self._chunk_center[visible] - eye)
            gap -= self._chunk_half[visible]
            np.maximum(gap, 0.0, out=gap)
            key = np.einsum("ij,ij->i", gap, gap)
            key *= self._chunk_sign[visible]
            key += self._chunk_sort_base[visible]
            visible = visible[np.argsort(key, kind="stable")]
        self._gl_indirect.write(self._chunk_cmds[visible].tobytes())
        # the chunks of each group are now one run of the command buffer, in group order
        ends = np.searchsorted(self._chunk_rank[visible], self._ranks, side="right").tolist()
        self._draw_list = [
            (self._group_in_rank[k], a, b - a)
            for k, (a, b) in enumerate(zip([0, *ends[:-1]], ends, strict=True))
            if b > a
        ]

    def _read(self, wanted: frozenset[str], out: Frame | None, fbo) -> Frame:
        h, w = self.camera.height, self.camera.width
        if out is None:
            out = Frame(None, None, None, None, None)
        sensor = "sensor" in wanted
        if "rgb" in wanted or sensor:
            # RGBA comes out of the driver as a copy; RGB goes through a per-pixel
            # conversion, 6x slower on llvmpipe (31 vs 5 us at 160x120). So read RGBA and
            # drop the alpha in one compiled pass (9 us): a (H, W, 3) view of the RGBA
            # would cost every consumer's copy of it 40x that (a worker's shared-memory
            # row: 0.3 ms of a 5 ms env step, benchmarks/env.py). The sensor's alpha is a
            # view of the frame's own RGBA buffer.
            if sensor:
                rgba = _base(out.sensor_alpha, (h, w, 4), np.uint8)
            else:
                rgba = self._rgba
                if rgba is None or rgba.shape != (h, w, 4):
                    rgba = self._rgba = np.empty((h, w, 4), np.uint8)
            fbo.read_into(rgba, components=4, attachment=0, dtype="f1")
        if "rgb" in wanted:
            rgb = out.rgb
            if rgb is None or rgb.shape != (h, w, 3) or not rgb.flags.c_contiguous:
                rgb = out.rgb = np.empty((h, w, 3), np.uint8)
            kernels = _kernels()
            if kernels is not None:
                kernels.rgba_to_rgb(rgba, rgb)
            else:  # one strided pass per channel: 8x faster than copying the 3-channel view
                for c in range(3):
                    rgb[..., c] = rgba[..., c]
        else:
            out.rgb = None
        if sensor:
            depth = out.sensor
            if depth is None or depth.shape != (h, w) or depth.base is not None:
                depth = out.sensor = np.empty((h, w), np.float32)
            fbo.read_into(depth, components=1, attachment=1, dtype="f4")
            out.sensor_alpha = rgba[..., 3]
        else:
            out.sensor = out.sensor_alpha = None
        if "depth_opaque" in wanted:
            both = _base(out.depth_opaque, (h, w, 2), np.float32)
            fbo.read_into(both, components=2, attachment=1, dtype="f4")
            out.depth = both[..., 0] if "depth" in wanted else None
            out.depth_opaque = both[..., 1]
        elif "depth" in wanted:
            if out.depth is None or out.depth.shape != (h, w) or out.depth.base is not None:
                out.depth = np.empty((h, w), np.float32)
            fbo.read_into(out.depth, components=1, attachment=1, dtype="f4")
            out.depth_opaque = None
        else:
            out.depth = out.depth_opaque = None
        if "semantic" in wanted or "material" in wanted:
            prev = out.semantic if out.semantic is not None else out.material
            ids = _base(prev, (h, w, 2), np.uint8)
            fbo.read_into(ids, components=2, attachment=2, dtype="f1")
            out.semantic = ids[..., 0] if "semantic" in wanted else None
            out.material = ids[..., 1] if "material" in wanted else None
        else:
            out.semantic = out.material = None
        return out


def _base(view: np.ndarray | None, shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """The (H, W, C) buffer behind a channel view from an earlier frame, or a new one."""
    base = None if view is None else view.base
    if isinstance(base, np.ndarray) and base.shape == shape and base.dtype == dtype:
        return base
    return np.empty(shape, dtype)
