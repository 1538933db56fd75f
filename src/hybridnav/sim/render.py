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
R32F target in one framebuffer: the RG32F target and the framebuffer switch before the
glass pass that depth_opaque needs made rgb + sensor noticeably slower on llvmpipe.

Lighting is fixed in the world (ambient + two-sided Lambert from one directional light),
so each face's shade is computed once per scene on the CPU. Per-face values (class,
material, shade, texture layer, and the colour where every face has one) are flat
attributes of each face's provoking vertex: faces are rotated so that it carries their
values, vertices copied only where no vertex can (see `_provoking_layout`). The fragment
shader is then a multiply, a texture lookup on textured faces, and three writes; it
never writes gl_FragDepth, so hidden fragments are rejected before shading.
``gl_PrimitiveID`` indexing a per-face buffer is much slower on llvmpipe, whose draw
module leaves its fast path when the fragment shader reads it.

Faces are bucketed per (opaque/glass, texture array) group and per spatial chunk; each
frame draws only the chunks whose boxes meet the view frustum, nearest first, one
multi-draw (glMultiDrawElementsIndirect) per group (culling in one compiled call,
`hybridnav.sim.kernels`). A render from the pose and into the targets of the last one (an
agent that bumped into a wall and did not move) reads the image again without drawing it.
All textures share as few texture arrays as possible (usually one), so all textured faces
are one draw. Readback reads only the attachments asked for, straight into numpy arrays
(or the caller's, with ``out=``), with no vertical flip: the projection renders upside
down so GL's bottom-up rows come out top-down.

Materials beyond matte, glass and dark cost nothing in scenes without them: HIDDEN faces
(solid for the navigability grid, never seen) are dropped at upload; PHANTOM faces are drawn
as matte ones (the material image reports their own id, 7); GLOSSY faces are drawn as the
floor they are (the material image reports 5) by a program variant, compiled only for scenes
that have them, that marks them in the "sensor" output with colour alpha 254
(`GLOSSY_ALPHA`). Blending never gives 254 (a pane over an opaque surface leaves 197, and
more panes less), so glass stays "neither 0 nor 254 nor 255" and the IR stage
(`hybridnav.sim.noise.SensorMaterials`) reads glass, dark and glossy from the one image.

Mirrors (MIRROR faces) show the reflected room, as a depth camera sees it: the optical path.
A mirror reflects on the side its faces' winding faces (counter-clockwise seen from the
room); faces of one plane (normal and offset within tolerance) reflect together. After the
opaque pass, for each plane in view (`Renderer._cull_mirrors`: the eye on its mirror side,
its faces' box in the frustum and their projection on the image; a frame without one costs
this test alone, a scene without mirrors not even that), a mask pass draws the plane's faces
again with the opaque pass's depth buffer (test <=: exactly where the mirror is the visible
surface), writing the plane's code into an R8 mask and zeroing colour and depths there;
then the reflected pass draws the scene through view-projection x reflection, clipped to
the mirror's side of its plane (gl_ClipDistance: the wall behind the mirror and the room
beyond it never show), the winding of front faces turned over (a reflection is improper),
with a depth buffer of its own, into the mask's pixels only (scissored to the mirror's pixel
rectangle; other fragments discarded), its chunks culled by that rectangle's frustum
through the reflection. Glass is drawn after the mirrors, so that a pane in front of one
blends over the reflection. In a mirror's pixels: rgb is the reflection x
`MIRROR_REFLECTANCE`; depth, depth_opaque and the sensor depth are the optical path's
optical-axis depth (the reflected point's -z_view, the reflected pass's own 1 / w), 0 where
the reflection shows nothing; semantic and material stay the mirror's own (material
MIRROR), so that analyses can find mirrors in view while depth, like a real depth
camera's, shows free space behind them. One bounce: a mirror seen in a mirror shows its own
colour. Glass seen in a mirror tints it but leaves its depths the reflected opaque
surface's, and the sensor output marks no dark, glass or glossy surface along a reflected
path: `apply_materials` applies no effect to MIRROR pixels, and the two must agree.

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
    where it is neither 0 (nothing hit) nor 255 (opaque surfaces only) nor 254 (a glossy
    surface, no glass in front). The same information as depth_opaque + material for
    those effects, without the ids target and its readback. Not combinable with depth or
    depth_opaque in one render (they share its target).

    Mirrors: in a mirror's pixels every depth output is the depth along the optical path
    (the reflection), rgb the reflection, semantic and material the mirror's own (see the
    module's docstring). Hidden faces are in no output; phantom ones are, as matte.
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
# (a much slower frame). The light is fixed, so it is computed once per face on
# the CPU: the fragment shader only multiplies (and samples the texture where there is one),
# and writes no gl_FragDepth, so the depth test can reject hidden fragments before shading.
_VERTEX_SHADER = """
#version 330 core
#ifdef MIRRORED
layout(std140) uniform Mirror { // the reflected pass: view-projection x reflection, the
    mat4 u_mirror_vp;           // mirror's plane (> 0 on the room's side) and its code in the
    vec4 u_mirror_plane;        // mask (x)
    vec4 u_mirror_code;
};
#else
layout(std140) uniform Pose {   // one buffer write per frame, shared by both programs
    mat4 u_view_proj;
};
#endif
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
#ifdef INVARIANT
invariant gl_Position;          // the mirrors' mask pass must find the opaque pass's depths
#endif
void main() {
#ifdef MIRRORED
    gl_Position = u_mirror_vp * vec4(in_pos, 1.0);
    gl_ClipDistance[0] = dot(u_mirror_plane, vec4(in_pos, 1.0));
#else
    gl_Position = u_view_proj * vec4(in_pos, 1.0);
#endif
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
#ifndef MIRRORED
uniform bool u_sensor;          // the "sensor" output: depth_opaque, negated on dark faces
#endif
#ifdef TEXTURED
uniform sampler2DArray u_tex;
in vec2 v_uv;
#endif
#ifdef MIRRORED
uniform sampler2D u_mask;       // the code of the mirror that is the visible surface, / 255
layout(std140) uniform Mirror {
    mat4 u_mirror_vp;
    vec4 u_mirror_plane;
    vec4 u_mirror_code;
};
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
#ifdef MIRRORED
    if (abs(texelFetch(u_mask, ivec2(gl_FragCoord.xy), 0).r * 255.0 - u_mirror_code.x) > 0.5)
        discard;
#endif
    vec3 albedo = v_color * v_flat.z;
#ifdef TEXTURED
    albedo *= texture(u_tex, vec3(v_uv, v_flat.w * 255.0)).rgb;
#endif
#ifdef MIRRORED
    albedo *= MIRROR_REFLECTANCE;
#endif
    // 1 / w_clip is -z_view, interpolated exactly by the rasteriser: linear depth for free.
    float d = 1.0 / gl_FragCoord.w;
    f_color = vec4(albedo, u_alpha);
#ifdef MIRRORED
    // Glass seen in a mirror tints it but leaves its depths alone (alpha 0: the blend keeps
    // the reflected opaque surface), and the sensor's is unsigned: the sensor stage finds no
    // material effect along a reflected path, as apply_materials finds none on MIRROR.
    f_depth = vec4(d, d, 0.0, u_alpha < 1.0 ? 0.0 : 1.0);
#else
    f_depth = vec4(d, d, 0.0, 1.0);
#endif
#ifndef MIRRORED
    if (u_sensor) {  // glass: alpha 0, so the blend keeps what the opaque pass wrote
        bool dark = abs(v_flat.y * 255.0 - MATERIAL_DARK) < 0.5;
        f_depth = vec4(dark ? -d : d, 0.0, 0.0, u_alpha < 1.0 ? 0.0 : 1.0);
#ifdef GLOSSY
        if (u_alpha == 1.0 && abs(v_flat.y * 255.0 - MATERIAL_GLOSSY) < 0.5)
            f_color.a = GLOSSY_ALPHA / 255.0;
#endif
    }
#endif
    f_ids = vec4(v_flat.xy, 0.0, 1.0);
}
"""

# The mirror's mask pass: the mirror's faces drawn again with the opaque pass's depth buffer
# (depth test <=, so exactly where the mirror is the visible surface), writing the plane's
# code (1, 2, ... in this frame) into the mask and zeroing colour and depth there (what a
# reflection of nothing leaves). The vertex stage is `_VERTEX_SHADER`'s, so that the depths
# are the opaque pass's to the bit.
_MASK_FRAGMENT_SHADER = """
#version 330 core
layout(std140) uniform Mirror {
    mat4 u_mirror_vp;
    vec4 u_mirror_plane;
    vec4 u_mirror_code;
};
layout(location = 0) out vec4 f_color;
layout(location = 1) out vec4 f_depth;
layout(location = 2) out vec4 f_mask;
void main() {
    f_color = vec4(0.0);
    f_depth = vec4(0.0);
    f_mask = vec4(u_mirror_code.x / 255.0);
}
"""

GLASS_OPACITY = 0.35
MIRROR_REFLECTANCE = 0.9  # share of the light a mirror reflects: its pixels' rgb, x the reflection
GLOSSY_ALPHA = 254  # the "sensor" colour alpha of a glossy surface (no glass in front)
# Geometry closer than this to a mirror's plane, or behind it (the mirror itself, its frame,
# the wall and the room behind it), is clipped from its reflection, metres.
_MIRROR_CLIP = 1e-3
_GL_CLIP_DISTANCE0 = 0x3000
_MIRROR_BLOCK = 256  # bytes per mirror's uniform block (a multiple of any UBO offset alignment)
# Processes that have made a GL context. A forked child inherits this set without being in
# it, which is how it knows it must not touch GL.
_context_pids: set[int] = set()
# The context current in each thread (set when one is made current by a renderer).
_current = threading.local()
# The renderers of one thread share one GL context (`_SharedContext`): several envs in one
# worker then cost no context switch per frame (Mesa flushes on every eglMakeCurrent), and
# frames stepped in turns over several renderers cost little more than one by one (far
# less extra than with a context each).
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
_PACK_BLOCK = struct.Struct("24f").pack  # a mirror's uniform block: mat4, plane, code
_KERNELS: object = None  # hybridnav.sim.kernels once imported; False where numba is missing


def _kernels():
    """The compiled loops (`hybridnav.sim.kernels`), imported on the first frame (numba
    is slow to import), or None without numba (the NumPy path is kept)."""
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
    The same matrix as the numpy product (a test checks), without its per-call overhead
    on every frame.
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


def _drawn_faces(scene: Scene) -> Scene:
    """`scene` without its HIDDEN faces (solid, never drawn), or `scene` itself when it has
    none. A scene of hidden faces only keeps one degenerate face, which draws nothing."""
    keep = scene.face_material != int(Material.HIDDEN)
    if keep.all():
        return scene
    faces = scene.faces[keep]
    mats, cls, tex = scene.face_material[keep], scene.face_class[keep], scene.face_texture[keep]
    if not len(faces):
        faces = np.zeros((1, 3), np.int32)
        mats, cls, tex = np.zeros(1, np.uint8), np.zeros(1, np.uint8), np.full(1, -1, np.int16)
    return Scene(scene.vertices, faces, cls, mats, scene.vertex_colors, scene.meta, scene.uv,
                 scene.textures, tex)  # fmt: skip


def _mirror_planes(
    vertices: np.ndarray, faces: np.ndarray, idx: np.ndarray
) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """The mirror faces `idx` grouped by plane (normals within ~1 degree, offsets within
    5 mm): one reflected pass draws a plane's mirrors together. Returns (unit normal, offset
    d of the plane n . x = d, face indices) per plane, largest first. The normal is the
    faces' winding's (counter-clockwise seen from the room): a mirror reflects on that side
    only, so the back and the edges of a mirror box cost no pass where they are seen from
    behind. Degenerate faces are left out (drawn, never reflecting)."""
    tri = vertices[faces[idx]].astype(np.float64)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    ok = area > 1e-12
    idx, tri, cross, area = idx[ok], tri[ok], cross[ok], area[ok]
    unit = cross / area[:, None] if len(area) else cross
    offset = np.einsum("ij,ij->i", unit, tri.mean(axis=1))
    planes = []
    left = np.arange(len(idx))
    while left.size:
        i = left[0]
        same = (unit[left] @ unit[i] > math.cos(math.radians(1.0))) & (
            np.abs(offset[left] - offset[i]) < 5e-3
        )
        members = left[same]
        left = left[~same]
        n = cross[members].sum(axis=0)
        n /= np.linalg.norm(n)
        d = float(np.average(tri[members].mean(axis=1) @ n, weights=area[members]))
        planes.append((float(area[members].sum()), n, d, idx[members]))
    planes.sort(key=lambda p: -p[0])
    return [(n, d, members) for _, n, d, members in planes]


def _reflection(n: np.ndarray, d: float) -> np.ndarray:
    """4x4 reflection about the plane n . x = d (n a unit vector)."""
    m = np.eye(4)
    m[:3, :3] -= 2.0 * np.outer(n, n)
    m[:3, 3] = 2.0 * d * n
    return m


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

    `mirror_passes` counts the reflected passes drawn (one per mirror plane in view per
    frame drawn), for tests and benchmarks: frames without a mirror in view add none.
    """

    def __init__(
        self, camera: CameraSpec, threads: int | None = None, cull_back_faces: bool = False
    ) -> None:
        """`threads`: llvmpipe rasteriser threads (sets LP_NUM_THREADS before this process's
        first GL context; 0 rasterises in the calling thread, the fastest with one renderer
        per core); None keeps the environment's setting (Mesa's default: one per core).

        `cull_back_faces`: skip the opaque faces that face away from the camera in scenes
        of our generator, whose faces all face outwards (`culls_back_faces`); a cheaper
        llvmpipe frame. Off by default because the images are not bit for bit the same:
        a rare pixel differs, at edges where a back face filled a crack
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
        self._mirror_n: np.ndarray | None = None  # the scene's mirror planes (None: none)
        self._mirror_list: list = []  # this pose's mirror passes (`_cull_mirrors`)
        self.mirror_passes = 0  # reflected passes drawn so far (one per mirror plane in view)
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
        # Plain Python on the hot path: at the renderer's frame rates each numpy call's
        # overhead shows.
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
        for fbos in self._gl_mirror_fbos.values():
            objs.extend(fbos)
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
        self._blend_alpha = (moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA)
        self._blend_keep_alpha = (*self._blend_alpha, moderngl.ZERO, moderngl.ONE)
        self._gl_mirror_fbos: dict = {}
        self._gl_nearest_mip = moderngl.NEAREST_MIPMAP_NEAREST
        self._gl_nearest = moderngl.NEAREST

    def _programs(self, flat_color: bool, variant: str = "") -> dict:
        """{textured: program} for the scene's kind of colour (made once per context).

        Untextured faces get a program without a sampler. `flat_color`: every face has one
        colour (builder meshes), so colour is a flat attribute like the ids and nothing but
        the texture coordinates is interpolated per pixel; scans with per-vertex colours
        interpolate it. `variant`, words joined by "+": "glossy" for scenes with glossy
        faces (the "sensor" output marks them in the alpha), "invariant" for scenes with
        mirrors (gl_Position invariant, as in the mask pass's program, so that the mask
        pass's depth test finds the opaque pass's depths on any driver), "mirrored" for the
        reflected pass; the other scenes' programs are compiled from exactly the text they
        always were."""
        progs = {}
        for textured in (False, True):
            key = (textured, flat_color, variant) if variant else (textured, flat_color)
            prog = self._gl_all_progs.get(key)
            if prog is None:
                defs = ("#define TEXTURED\n" if textured else "") + (
                    "#define FLAT_COLOR\n" if flat_color else ""
                )
                defs += f"#define MATERIAL_DARK {int(Material.DARK)}.0\n"
                words = variant.split("+")
                if "glossy" in words:
                    defs += (
                        f"#define GLOSSY\n#define MATERIAL_GLOSSY {int(Material.GLOSSY)}.0\n"
                        f"#define GLOSSY_ALPHA {GLOSSY_ALPHA}.0\n"
                    )
                if "invariant" in words:
                    defs += "#define INVARIANT\n"
                if "mirrored" in words:
                    defs += f"#define MIRRORED\n#define MIRROR_REFLECTANCE {MIRROR_REFLECTANCE!r}\n"
                vs = _VERTEX_SHADER.replace("core\n", "core\n" + defs, 1)
                fs = _FRAGMENT_SHADER.replace("core\n", "core\n" + defs, 1)
                prog = self._ctx.program(vertex_shader=vs, fragment_shader=fs)
                if "u_tex" in prog:
                    prog["u_tex"].value = 0
                if variant == "mirrored":
                    prog["Mirror"].binding = 1
                    prog["u_mask"].value = 1
                else:
                    prog["Pose"].binding = 0
                self._gl_all_progs[key] = prog
            progs[textured] = prog
        return progs

    def _mask_program(self, flat_color: bool):
        """The mirrors' mask pass (`_MASK_FRAGMENT_SHADER`), with the vertex stage of the
        untextured program of the same kind of colour (invariant gl_Position, as the
        opaque pass's programs have it in scenes with mirrors)."""
        key = ("mask", flat_color)
        prog = self._gl_all_progs.get(key)
        if prog is None:
            defs = ("#define FLAT_COLOR\n" if flat_color else "") + (
                f"#define MATERIAL_DARK {int(Material.DARK)}.0\n#define INVARIANT\n"
            )
            vs = _VERTEX_SHADER.replace("core\n", "core\n" + defs, 1)
            prog = self._ctx.program(vertex_shader=vs, fragment_shader=_MASK_FRAGMENT_SHADER)
            prog["Pose"].binding = 0
            prog["Mirror"].binding = 1
            self._gl_all_progs[key] = prog
        return prog

    def _target(self, name: str):
        """One render target, made on first use (the ones never asked for cost nothing)."""
        t = self._gl_targets.get(name)
        if t is None:
            ctx, size = self._ctx, (self.camera.width, self.camera.height)
            if name in ("zbuf", "zbuf_mirror"):  # the mirrors' reflected pass has its own
                t = ctx.depth_renderbuffer(size)
            elif name == "mirror_mask":  # sampled by the reflected pass: a texture
                t = ctx.texture(size, 1, dtype="f1")
                t.filter = (self._gl_nearest, self._gl_nearest)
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
        scene = _drawn_faces(scene)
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
        mirror = np.flatnonzero(scene.face_material == int(Material.MIRROR))
        variant = "+".join(
            word
            for word, present in (
                ("glossy", np.any(scene.face_material == int(Material.GLOSSY))),
                ("invariant", len(mirror) > 0),
            )
            if present
        )
        progs = self._programs(flat_color, variant)
        self._gl_u_alpha = {t: p["u_alpha"] for t, p in progs.items()}
        self._alpha = {t: -1.0 for t in progs}
        self._gl_u_sensor = {t: p["u_sensor"] for t, p in progs.items()}
        self._sensor = {t: None for t in progs}

        # Spatial chunks: a grid over x-z (y is up), sized for a few hundred cells, each face
        # in the cell of its box's centre. Large faces (floors, long walls) too: a chunk of
        # all large faces costs more shaded fragments (it is always near, so drawn first,
        # its far walls unoccluded).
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
        # first (the big occluders), glass last: a little cheaper than the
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
        index = faces[order]
        planes = _mirror_planes(scene.vertices, scene.faces, mirror) if len(mirror) else []
        if planes:  # each plane's faces again after the chunks, for its mask pass
            index = np.concatenate([index, *(faces[members] for _, _, members in planes)])
        ibo = ctx.buffer(np.ascontiguousarray(index, dtype=np.uint32).tobytes())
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
        self._mirror_n = None  # no mirror: `_draw` is what it always was
        self._mirror_list = []
        if planes:
            self._upload_mirrors(planes, scene, flat_color, len(order), vbo, ibo, layouts)
        self._gl_textures = []
        for stack in arrays:
            n, h, w = stack.shape[:3]
            t = ctx.texture_array((w, h, n), 3, data=stack.tobytes(), alignment=1)
            t.build_mipmaps()
            t.repeat_x = t.repeat_y = True
            # Mipmapped (no shimmer at a distance) but one texel per lookup: trilinear
            # filtering costs a good share of an llvmpipe frame for little at these image
            # sizes.
            t.filter = (self._gl_nearest_mip, self._gl_nearest)
            self._gl_textures.append(t)
        self._scene_dirty = False
        self._cull_back = self.culls_back_faces
        self._last_pose = self._drawn = None

    def _upload_mirrors(self, planes: list, scene: Scene, flat_color: bool, n_faces: int,
                        vbo, ibo, layouts: dict) -> None:  # fmt: skip
        """The mirror planes' per-frame test data, programs, vertex arrays and buffers."""
        ctx = self._ctx
        self._mirror_n = np.array([n for n, _, _ in planes])
        self._mirror_d = np.array([d for _, d, _ in planes])
        counts = np.array([3 * len(members) for _, _, members in planes])
        self._mirror_first = (3 * n_faces + np.concatenate([[0], np.cumsum(counts)[:-1]])).tolist()
        self._mirror_count = counts.tolist()
        corners, boxes = [], []
        for _, _, members in planes:
            v = scene.vertices[np.unique(scene.faces[members])].astype(np.float64)
            corners.append(np.column_stack([v, np.ones(len(v))]))
            lo, hi = v.min(axis=0), v.max(axis=0)
            boxes.append([*(lo + hi) / 2, 1.0, *(hi - lo) / 2])
        self._mirror_corners = np.concatenate(corners)
        self._mirror_corner_starts = np.cumsum([0] + [len(c) for c in corners[:-1]])
        self._mirror_box = np.array(boxes)
        self._mirror_center = np.ascontiguousarray(self._mirror_box[:, :3])
        self._mirror_half = np.ascontiguousarray(self._mirror_box[:, 4:])
        self._mirror_one, self._mirror_zero = np.ones(len(planes)), np.zeros(len(planes))
        self._mirror_nd = [(*n.tolist(), float(d)) for n, d, _ in planes]
        self._mirror_refl = np.array([_reflection(n, d) for n, d, _ in planes])
        self._mirror_plane = np.array([[*n, -d - _MIRROR_CLIP] for n, d, _ in planes])
        self._mirror_cull_planes = np.zeros((7, 6))
        # columns: rows (0, 1, 2, 3) of the clip matrix combined into the planes x - x0 w,
        # x1 w - x, y - y0 w, y1 w - y, w - z (row 3 is set per rectangle)
        self._mirror_select = np.array([[1.0, -1, 0, 0, 0], [0, 0, 1, -1, 0], [0, 0, 0, 0, -1],
                                        [0, 0, 0, 0, 1]])  # fmt: skip
        progs = self._programs(flat_color, "mirrored")
        self._gl_mu_alpha = {t: p["u_alpha"] for t, p in progs.items()}
        self._malpha = {t: -1.0 for t in progs}
        self._gl_mirror_vaos = {
            t: ctx.vertex_array(progs[t], [layouts[t]], ibo, index_element_size=4, skip_errors=True)
            for t in (False, True)
        }
        self._gl_vaos.update({("mirrored", t): v for t, v in self._gl_mirror_vaos.items()})
        self._gl_vaos["mask"] = ctx.vertex_array(
            self._mask_program(flat_color), [(vbo, "3f 16x", "in_pos")], ibo,
            index_element_size=4, skip_errors=True,
        )  # fmt: skip
        n = len(planes)
        self._gl_mirror_indirect = ctx.buffer(
            reserve=max(n * self._chunk_cmds.nbytes, 4), dynamic=True
        )
        self._gl_mirror_block = ctx.buffer(reserve=n * _MIRROR_BLOCK, dynamic=True)
        self._gl_buffers += [self._gl_mirror_indirect, self._gl_mirror_block]

    # -- per frame -----------------------------------------------------------------------
    def _draw(self, pose: tuple[float, float, float, float, float], fbos: tuple) -> None:
        if self._mirror_n is not None:
            self._draw_mirrored(pose, fbos)
            return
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

    def _draw_mirrored(self, pose: tuple[float, float, float, float, float], fbos: tuple) -> None:
        """`_draw` for a scene with mirrors: the opaque pass, then each mirror in view
        (`_draw_mirrors`), then the glass pass, so that glass in front of a mirror blends
        over its reflection."""
        if pose != self._last_pose:
            vp = _view_proj(self._proj_coeffs, *pose)
            self._gl_pose.write(_PACK_MAT4(*vp[0::4], *vp[1::4], *vp[2::4], *vp[3::4]))
            self._cull(vp, pose[:3])
            self._cull_mirrors(vp, pose[:3])
            self._last_pose = pose
        ctx = self._ctx
        shared = self._gl_shared
        if shared.pose_owner is not self:
            self._gl_pose.bind_to_uniform_block(0)
            shared.pose_owner = self
        fbo, fbo_glass, sensor = fbos
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        if self._cull_back:
            ctx.enable(self._cull_flag)
        items = self._draw_list
        n_opaque = sum(1 for g, _, _ in items if not g.glass)
        main = (self._gl_vaos, self._gl_u_alpha, self._alpha, self._gl_u_sensor, self._sensor)
        self._run_groups(items[:n_opaque], self._gl_indirect, main, sensor)
        if self._mirror_list:
            self._draw_mirrors(fbo, sensor)
            fbo_glass.use()
        if n_opaque < len(items):
            if fbo_glass is not fbo:
                fbo_glass.use()
            ctx.enable(self._blend_flag)
            if self._cull_back:
                ctx.disable(self._cull_flag)
            self._run_groups(items[n_opaque:], self._gl_indirect, main, sensor)
            ctx.disable(self._blend_flag)
        elif self._cull_back:
            ctx.disable(self._cull_flag)

    def _run_groups(self, items: list, indirect, state: tuple, sensor: bool) -> None:
        """Draw `items` ((group, first command, count), as `_cull` lists them) with the
        programs of `state` (vertex arrays by texturedness, and their uniform caches; the
        reflected pass's programs have no u_sensor: None)."""
        vaos, u_alpha, alphas, u_sensor, sensors = state
        for g, first, count in items:
            textured = g.texture >= 0
            alpha = GLASS_OPACITY if g.glass else 1.0
            if alphas[textured] != alpha:
                u_alpha[textured].value = alpha
                alphas[textured] = alpha
            if u_sensor is not None and sensors[textured] is not sensor:
                u_sensor[textured].value = sensor
                sensors[textured] = sensor
            if textured:
                self._gl_textures[g.texture].use(0)
            vaos[textured].render_indirect(indirect, count=count, first=first)

    def _cull_mirrors(self, vp: list[float], eye: tuple[float, float, float]) -> None:
        """The mirror planes to reflect in this frame, with what their passes draw.

        A plane is drawn when the camera is on its mirror side, the box of its mirror faces
        meets the view frustum (`_cull`'s planes) and the faces' projection meets the
        image: a frame without a mirror in view costs this test and nothing else. For each
        such plane: the pixel rectangle of the faces' projection (the passes' scissor; the
        whole image where a corner lies behind the camera), and the chunks that can be seen
        in the mirror: those meeting the frustum of that rectangle seen through the
        reflection (view-projection x reflection) on the mirror's side of the plane, nearest
        the reflected eye first, written as indirect commands after each other. At most
        255 planes a frame (the mask's codes); more would show their frames' colour."""
        self._mirror_list = []
        kernels = _kernels()
        if kernels is not None:  # the boxes in the frustum, by the chunks' compiled test
            near = kernels.cull_chunks(
                self._cull_planes, self._mirror_box, self._mirror_center, self._mirror_half,
                self._mirror_one, self._mirror_zero, *eye,
            ).tolist()  # fmt: skip
        else:
            near = np.flatnonzero((self._mirror_box @ self._cull_planes).min(axis=1) >= 0.0)
            near = near.tolist()
        ex, ey, ez = eye
        nd = self._mirror_nd
        # the eye on the mirror's side
        todo = [
            k
            for k in near
            if nd[k][0] * ex + nd[k][1] * ey + nd[k][2] * ez > nd[k][3] + _MIRROR_CLIP
        ]
        if not todo:
            return
        w, h = self.camera.width, self.camera.height
        clip = np.array(vp).reshape(4, 4)
        corners = self._mirror_corners @ clip.T
        starts = self._mirror_corner_starts
        front = (np.minimum.reduceat(corners[:, 3], starts) > 1e-6).tolist()
        with np.errstate(divide="ignore", invalid="ignore"):
            ndc = corners[:, :2] / corners[:, 3:]
        lo = np.minimum.reduceat(ndc, starts).tolist()
        hi = np.maximum.reduceat(ndc, starts).tolist()
        cmds, blocks = [], []
        base = 0
        m = self._mirror_cull_planes
        sel = self._mirror_select
        for k in sorted(todo)[:255]:
            rect = (0, 0, w, h)
            if front[k]:  # pixels, one more each way
                x0 = max(math.floor((lo[k][0] + 1) / 2 * w) - 1, 0)
                x1 = min(math.ceil((hi[k][0] + 1) / 2 * w) + 1, w)
                y0 = max(math.floor((lo[k][1] + 1) / 2 * h) - 1, 0)
                y1 = min(math.ceil((hi[k][1] + 1) / 2 * h) + 1, h)
                if x0 >= x1 or y0 >= y1:
                    continue
                rect = (x0, y0, x1 - x0, y1 - y0)
            c = clip @ self._mirror_refl[k]
            # the rectangle's frustum through the reflection: x >= x0 w, x <= x1 w, y likewise,
            # z <= w (far), and the mirror's side of its plane in place of the near plane
            sel[3, :4] = (1 - 2 * rect[0] / w, 2 * (rect[0] + rect[2]) / w - 1,
                          1 - 2 * rect[1] / h, 2 * (rect[1] + rect[3]) / h - 1)  # fmt: skip
            m[:4, :5] = c.T @ sel
            m[:4, 5] = self._mirror_plane[k]
            np.abs(m[:3], out=m[4:])
            ex, ey, ez = (self._mirror_refl[k] @ (*eye, 1.0))[:3].tolist()  # the reflected eye
            if kernels is not None:
                visible = kernels.cull_chunks(
                    m, self._chunk_box, self._chunk_center, self._chunk_half,
                    self._chunk_sign, self._chunk_sort_base, ex, ey, ez,
                )  # fmt: skip
            else:
                visible = np.flatnonzero((self._chunk_box @ m).min(axis=1) >= 0.0)
                gap = np.abs(self._chunk_center[visible] - (ex, ey, ez))
                gap -= self._chunk_half[visible]
                np.maximum(gap, 0.0, out=gap)
                key = np.einsum("ij,ij->i", gap, gap)
                key *= self._chunk_sign[visible]
                key += self._chunk_sort_base[visible]
                visible = visible[np.argsort(key, kind="stable")]
            cmds.append(self._chunk_cmds[visible])
            ends = np.searchsorted(self._chunk_rank[visible], self._ranks, side="right").tolist()
            items = [
                (self._group_in_rank[g], base + a, b - a)
                for g, (a, b) in enumerate(zip([0, *ends[:-1]], ends, strict=True))
                if b > a
            ]
            base += len(visible)
            n_opaque = sum(1 for g, _, _ in items if not g.glass)
            code = len(blocks) + 1  # the plane's value in the mask
            blocks.append(_PACK_BLOCK(*c.T.ravel().tolist(), *self._mirror_plane[k].tolist(),
                                      code, 0.0, 0.0, 0.0))  # fmt: skip
            self._mirror_list.append((len(self._mirror_list) * _MIRROR_BLOCK, rect,
                                      items[:n_opaque], items[n_opaque:],
                                      self._mirror_first[k], self._mirror_count[k]))  # fmt: skip
        if self._mirror_list:
            self._gl_mirror_indirect.write(np.concatenate(cmds).tobytes())
            self._gl_mirror_block.write(b"".join(b.ljust(_MIRROR_BLOCK, b"\0") for b in blocks))

    def _draw_mirrors(self, fbo, sensor: bool) -> None:
        """Each mirror of `_cull_mirrors`' list, after the opaque pass into `fbo`: its mask
        pass, then the reflected scene (opaque, then glass) into the pixels of the mask,
        with a depth buffer of its own. The ids target is not written: the mirror's pixels
        keep its own class and material. Counts the reflected passes in
        `mirror_passes`."""
        ctx = self._ctx
        mask_fbo, refl, clear = self._gl_mirror_fbos.get(fbo) or self._mirror_framebuffers(fbo)
        state = (self._gl_mirror_vaos, self._gl_mu_alpha, self._malpha, None, None)
        self._target("mirror_mask").use(1)
        ctx.enable_direct(_GL_CLIP_DISTANCE0)
        mask_vao = self._gl_vaos["mask"]
        # one clear for all planes: each plane's reflection writes only its own pixels
        clear.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        for offset, rect, opaque, glass, first, count in self._mirror_list:
            self._gl_mirror_block.bind_to_uniform_block(1, offset=offset, size=_MIRROR_BLOCK)
            ctx.depth_func = "<="
            mask_fbo.scissor = rect
            mask_fbo.use()
            mask_vao.render(vertices=count, first=first)
            ctx.depth_func = "<"
            refl.scissor = rect
            refl.use()
            if self._cull_back:  # a reflection turns the winding over
                ctx.front_face = "ccw"
            self._run_groups(opaque, self._gl_mirror_indirect, state, sensor)
            if self._cull_back:
                ctx.front_face = "cw"
            if glass:
                ctx.enable(self._blend_flag)
                # the colour blends; its alpha (what "sensor" reads) stays the opaque one
                ctx.blend_func = self._blend_keep_alpha
                if self._cull_back:
                    ctx.disable(self._cull_flag)
                self._run_groups(glass, self._gl_mirror_indirect, state, sensor)
                ctx.blend_func = self._blend_alpha
                ctx.disable(self._blend_flag)
                if self._cull_back:
                    ctx.enable(self._cull_flag)
            self.mirror_passes += 1
        ctx.disable_direct(_GL_CLIP_DISTANCE0)

    def _mirror_framebuffers(self, fbo) -> tuple:
        """The mirror passes' framebuffers for the opaque pass's `fbo`: the mask pass
        (colour, depth target, mask; the opaque pass's depth buffer), the reflected pass
        (colour and depth target; a depth buffer of its own) and the clear of the mask and
        that depth buffer. Where the outputs need no depth target, the reflected pass writes
        one that is never read."""
        ctx = self._ctx
        color = self._target("color")
        depth = fbo.color_attachments[1] if len(fbo.color_attachments) > 1 else None
        depth = depth if depth is not None else self._target("depth")
        mask, zbuf = self._target("mirror_mask"), self._target("zbuf_mirror")
        mask_fbo = ctx.framebuffer([color, depth, mask], self._target("zbuf"))
        refl = ctx.framebuffer([color, depth], zbuf)
        clear = ctx.framebuffer([mask], zbuf)
        fbos = self._gl_mirror_fbos[fbo] = (mask_fbo, refl, clear)
        return fbos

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
            # conversion, much slower on llvmpipe. So read RGBA and drop the alpha in one
            # compiled pass: a (H, W, 3) view of the RGBA would make every consumer's copy
            # of it far dearer (a worker's shared-memory row, a visible share of an env
            # step: benchmarks/env.py). The sensor's alpha is a view of the frame's own
            # RGBA buffer.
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
            else:  # one strided pass per channel: faster than copying the 3-channel view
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
