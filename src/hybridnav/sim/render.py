"""Headless RGB-D + semantic renderer: moderngl on an EGL context.

The same code runs on a laptop CPU (Mesa llvmpipe) and on a GPU server (the NVIDIA
driver), with no X server. A frame is two passes into one offscreen framebuffer with
three render targets:

* ``color`` RGBA8: flat-shaded albedo (vertex colour x texture), glass blended over it;
* ``depth`` RG32F: R = ``-z_view`` of the first surface, glass included; G = the same,
  written by the opaque pass only (the glass pass masks G off), i.e. what an IR depth
  sensor sees through a pane. Exact linear depth, not a linearised depth buffer;
* ``ids`` RG8: semantic class and material id of the first surface's *face*.

Per-face ids are a flat attribute of each face's provoking vertex (faces are rotated so
that vertex carries their id; vertices are copied only where no vertex can). That keeps
vertices shared; ``gl_PrimitiveID`` indexing a per-face buffer was measured ~1.5x slower
on llvmpipe, whose draw module leaves its fast path when the fragment shader reads it.
Normals come from the screen-space derivatives of the world position (no normals
buffer; two-sided, since scans have mixed winding; no backface culling).

Faces are bucketed per (opaque/glass, texture) group and per spatial chunk; each frame
draws only the chunks whose boxes meet the view frustum, nearest first, one multi-draw
(glMultiDrawElementsIndirect) per group. Readback reads only the attachments asked for,
straight into numpy arrays (or the caller's, with ``out=``), with no vertical flip: the
projection renders upside down so GL's bottom-up rows come out top-down.

Threads and processes: the GL context is made lazily, on the first `render`, in the
process and thread that renders, and made current again whenever another renderer's
context was used in between. Using a renderer from another thread raises; so does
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
import threading
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from hybridnav.geometry import look_at_view
from hybridnav.scenes.scene import Material, Scene

__all__ = [
    "OUTPUTS",
    "CameraSpec",
    "Frame",
    "Renderer",
    "RendererUnavailable",
    "projection_matrix",
]

OUTPUTS = ("rgb", "depth", "depth_opaque", "semantic", "material")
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

    @property
    def hfov(self) -> float:
        """Horizontal field of view, radians."""
        return math.radians(self.hfov_deg)

    @property
    def vfov(self) -> float:
        """Vertical field of view, radians (square pixels)."""
        return 2.0 * math.atan(math.tan(self.hfov / 2.0) * self.height / self.width)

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
    (`SemanticClass` / `Material`); 0 where nothing was hit. semantic and material may
    be strided views of one (H, W, 2) buffer.
    """

    rgb: np.ndarray | None
    depth: np.ndarray | None
    depth_opaque: np.ndarray | None
    semantic: np.ndarray | None
    material: np.ndarray | None


# -- shaders --------------------------------------------------------------------------------
# Per-face ids are a flat attribute of each face's provoking (last) vertex; see
# `_provoking_layout`. gl_PrimitiveID would do the same without touching the vertices, but
# on llvmpipe it takes the draw module off its fast path (~1.5x the whole frame, measured).
_VERTEX_SHADER = """
#version 330 core
layout(std140) uniform Pose {   // one buffer write per frame, shared by both programs
    mat4 u_view_proj;
    vec4 u_view_z;              // third row of the view matrix: z_view = dot(row, p)
    vec4 u_eye;
};
in vec3 in_pos;
in vec4 in_color;
in vec4 in_ids;                 // (class, material, 0, 0) / 255
#ifdef TEXTURED
in vec2 in_uv;
out vec2 v_uv;
#endif
out vec3 v_world;
out vec3 v_color;
flat out vec2 v_ids;
void main() {
    gl_Position = u_view_proj * vec4(in_pos, 1.0);
    v_world = in_pos;
    v_color = in_color.rgb;
    v_ids = in_ids.xy;
#ifdef TEXTURED
    v_uv = in_uv;
#endif
}
"""

_FRAGMENT_SHADER = """
#version 330 core
layout(std140) uniform Pose {
    mat4 u_view_proj;
    vec4 u_view_z;
    vec4 u_eye;
};
uniform vec3 u_light;           // unit vector towards the light
uniform float u_alpha;          // 1 for opaque faces, the pane's opacity for glass
#ifdef TEXTURED
uniform sampler2D u_tex;
in vec2 v_uv;
#endif
in vec3 v_world;
in vec3 v_color;
flat in vec2 v_ids;
layout(location = 0) out vec4 f_color;
layout(location = 1) out vec4 f_depth;   // RG32F: (depth, depth_opaque); G masked for glass
layout(location = 2) out vec4 f_ids;     // RG8: (class, material) / 255
void main() {
    vec3 to_eye = u_eye.xyz - v_world;
    float dist = length(to_eye);
    // Flat shading from the screen-space derivatives of the position: no normals buffer,
    // and two-sided (scans have mixed winding), so turn the normal towards the eye.
    vec3 n = normalize(cross(dFdx(v_world), dFdy(v_world)));
    float facing = dot(n, to_eye);
    if (facing < 0.0) { n = -n; facing = -facing; }
    float shade = (0.25 + 0.45 * max(dot(n, u_light), 0.0) + 0.30 * facing / dist)
                  / (1.0 + 0.04 * dist);
    vec3 albedo = v_color;
#ifdef TEXTURED
    albedo *= texture(u_tex, v_uv).rgb;
#endif
    float d = -dot(u_view_z, vec4(v_world, 1.0));
    f_color = vec4(albedo * shade, u_alpha);
    f_depth = vec4(d, d, 0.0, 1.0);
    f_ids = vec4(v_ids, 0.0, 1.0);
}
"""

GLASS_OPACITY = 0.35
# Processes that have made a GL context. A forked child inherits this set without being in
# it, which is how it knows it must not touch GL.
_context_pids: set[int] = set()
# The context current in each thread (set when one is made current by a renderer).
_current = threading.local()
_LIGHT = np.array([0.45, 0.8, 0.3]) / np.linalg.norm([0.45, 0.8, 0.3])
_CMD = 5  # uint32 per DrawElementsIndirectCommand
# Frustum planes are these combinations of the clip matrix's rows (Gribb & Hartmann):
# w + x, w - x, w + y, w - y, w + z, w - z.
_PLANE_ROWS = np.array(
    [[1, 0, 0, 1], [-1, 0, 0, 1], [0, 1, 0, 1], [0, -1, 0, 1], [0, 0, 1, 1], [0, 0, -1, 1]],
    dtype=np.float64,
)


def _provoking_layout(
    faces: np.ndarray, face_ids: np.ndarray, n_vertices: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Make every face's last vertex carry that face's id, for flat (per-face) attributes.

    Faces are rotated (winding kept) so that their last vertex is one whose incident faces
    all share the face's id; faces with no such vertex get a copy of one, one copy per
    distinct (vertex, id). Returns (faces, source vertex of each output vertex, id of each
    output vertex). Builder meshes need no copies; scans need a few at class boundaries.
    """
    f = faces.astype(np.int64)
    flat = f.ravel()
    rep = np.repeat(face_ids.astype(np.int64), 3)
    lo = np.full(n_vertices, np.iinfo(np.int64).max)
    hi = np.full(n_vertices, -1)
    np.minimum.at(lo, flat, rep)
    np.maximum.at(hi, flat, rep)
    consistent = (lo == hi)[f]
    k = np.where(consistent[:, 2], 2, np.where(consistent[:, 1], 1, 0))
    rows = np.arange(len(f))
    out = np.stack([f[rows, (k + 1) % 3], f[rows, (k + 2) % 3], f[rows, k]], axis=1)
    vert_ids = np.where(hi >= 0, hi, 0)
    src = np.arange(n_vertices)
    bad = ~consistent.any(axis=1)
    if bad.any():
        pairs = np.stack([out[bad, 2], face_ids[bad].astype(np.int64)], axis=1)
        uniq, inv = np.unique(pairs, axis=0, return_inverse=True)
        out[bad, 2] = n_vertices + inv.ravel()
        src = np.concatenate([src, uniq[:, 0]])
        vert_ids = np.concatenate([vert_ids, uniq[:, 1]])
    return out, src, vert_ids


@dataclass
class _Group:
    """Faces drawn with one program/texture state: a run of chunks in the index buffer."""

    glass: bool
    texture: int  # index into the scene's textures, -1 for none
    chunks: np.ndarray  # indices into the chunk arrays


class Renderer:
    """Renders a `Scene` from a camera pose into a `Frame`.

    Construction is cheap and does not touch OpenGL; the context is made on the first
    `render` in the process (and thread) that renders, so a renderer can be built in a
    parent and shipped to a worker.

    Speed: faces are bucketed into spatial chunks; each frame draws only the chunks whose
    bounding boxes meet the view frustum, nearest first (so the depth test rejects hidden
    fragments before shading), with one multi-draw per (opaque/glass, texture) group.
    """

    def __init__(self, camera: CameraSpec, threads: int | None = None) -> None:
        """`threads`: llvmpipe rasteriser threads (sets LP_NUM_THREADS before this process's
        first GL context; 0 rasterises in the calling thread, the fastest with one renderer
        per core); None keeps the environment's setting (Mesa's default: one per core)."""
        if not isinstance(camera, CameraSpec):
            raise ValueError(f"Renderer needs a CameraSpec, got {type(camera).__name__}")
        if threads is not None and (
            isinstance(threads, bool) or not isinstance(threads, int) or threads < 0
        ):
            raise ValueError(f"threads must be a non-negative integer or None, got {threads!r}")
        self.camera = camera
        self.threads = threads
        self._scene: Scene | None = None
        self._scene_dirty = False
        self._ctx = None
        self._pid: int | None = None
        self._thread: int | None = None
        self._last_pose: tuple | None = None
        self._proj = projection_matrix(camera, flip_y=True)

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
        wanted = self._check_outputs(outputs)
        eye = np.asarray(eye, dtype=np.float64)
        if eye.shape != (3,) or not np.all(np.isfinite(eye)):
            raise ValueError(f"eye must be a finite (x, y, z) position, got {eye!r}")
        yaw, pitch = float(yaw), float(pitch)
        if not (math.isfinite(yaw) and math.isfinite(pitch)):
            raise ValueError(f"yaw and pitch must be finite, got yaw={yaw!r}, pitch={pitch!r}")
        self._ensure_context()
        if self._scene is None:
            raise RuntimeError("Renderer.render called before set_scene(scene)")
        if self._scene_dirty:
            self._upload_scene(self._scene)
        self._draw(eye, yaw, pitch)
        return self._read(wanted, out)

    def close(self) -> None:
        """Release the GL context (only in the process that made it)."""
        if self._ctx is not None and self._pid == os.getpid():
            if getattr(_current, "ctx", None) is self._ctx:
                _current.ctx = None
            try:
                self._ctx.release()
            except Exception:  # best effort at shutdown
                pass
        self._ctx = None
        self._pid = None
        self._scene_dirty = self._scene is not None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getstate__(self) -> dict:
        # GL objects never cross a process boundary: a pickled renderer (e.g. sent to a
        # spawned worker) arrives without a context and makes its own.
        state = {k: v for k, v in self.__dict__.items() if not k.startswith("_gl_")}
        state.update(_ctx=None, _pid=None, _thread=None, _last_pose=None)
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
        try:
            ctx = moderngl.create_context(standalone=True, backend="egl", require=430)
        except Exception as e:  # glcontext raises plain Exceptions
            raise RendererUnavailable(
                f"could not create an EGL OpenGL 4.3 context ({e}); {_INSTALL_HINT}"
            ) from e
        self._ctx = ctx
        _current.ctx = ctx  # a new context is made current
        self._pid = os.getpid()
        _context_pids.add(self._pid)
        self._thread = threading.get_ident()
        self._last_pose = None
        self._scene_dirty = self._scene is not None
        cam = self.camera
        size = (cam.width, cam.height)
        color = ctx.renderbuffer(size, components=4, dtype="f1")
        depth = ctx.renderbuffer(size, components=2, dtype="f4")
        ids = ctx.renderbuffer(size, components=2, dtype="f1")
        zbuf = ctx.depth_renderbuffer(size)
        self._gl_fbo = ctx.framebuffer([color, depth, ids], zbuf)
        # The glass pass writes the same targets except depth_opaque (the G channel).
        self._gl_fbo_glass = ctx.framebuffer([color, depth, ids], zbuf)
        self._gl_fbo_glass.color_mask = (
            (True, True, True, True),
            (True, False, False, False),
            (True, True, True, True),
        )
        self._gl_attachments = [color, depth, ids, zbuf]
        self._gl_progs = {}
        for textured in (False, True):
            defs = "#define TEXTURED\n" if textured else ""
            vs = _VERTEX_SHADER.replace("core\n", "core\n" + defs, 1)
            fs = _FRAGMENT_SHADER.replace("core\n", "core\n" + defs, 1)
            prog = ctx.program(vertex_shader=vs, fragment_shader=fs)
            if "u_light" in prog:
                prog["u_light"].value = tuple(float(x) for x in _LIGHT)
            if "u_tex" in prog:
                prog["u_tex"].value = 0
            if "Pose" in prog:
                prog["Pose"].binding = 0
            self._gl_progs[textured] = prog
        self._gl_pose = ctx.buffer(reserve=96, dynamic=True)
        self._gl_pose.bind_to_uniform_block(0)
        self._pose_data = np.zeros(24, np.float32)
        self._gl_u_alpha = {t: p["u_alpha"] for t, p in self._gl_progs.items()}
        self._alpha = {t: -1.0 for t in self._gl_progs}
        self._gl_vaos: dict = {}
        self._gl_buffers: list = []
        self._gl_textures: list = []
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)  # scans have mixed winding
        ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        ctx.provoking_vertex = moderngl.LAST_VERTEX_CONVENTION
        self._blend_flag = moderngl.BLEND
        self._gl_nearest_mip = moderngl.NEAREST_MIPMAP_NEAREST
        self._gl_nearest = moderngl.NEAREST
        self._gl_fbo.use()

    def _upload_scene(self, scene: Scene) -> None:
        """Chunk and group the faces, lay out per-face ids, upload everything once."""
        ctx = self._ctx
        for obj in [*self._gl_buffers, *self._gl_textures, *self._gl_vaos.values()]:
            obj.release()
        ids = scene.face_class.astype(np.int64) | (scene.face_material.astype(np.int64) << 8)
        faces, src, vert_ids = _provoking_layout(scene.faces, ids, len(scene.vertices))

        # Spatial chunks: a grid over x-z (y is up), sized for a few hundred cells; faces
        # much larger than a cell (floors, long walls) get a chunk of their own per group.
        tri = scene.vertices[scene.faces].astype(np.float64)
        tlo, thi = tri.min(axis=1), tri.max(axis=1)
        lo, hi = scene.bounds.astype(np.float64)
        extent = max(float(hi[0] - lo[0]), float(hi[2] - lo[2]), 1e-6)
        cell = min(max(extent / 8.0, 1.5), 4.0)
        cx = np.floor(((tlo[:, 0] + thi[:, 0]) / 2 - lo[0]) / cell).astype(np.int64)
        cz = np.floor(((tlo[:, 2] + thi[:, 2]) / 2 - lo[2]) / cell).astype(np.int64)
        ncz = int(cz.max()) + 2
        cell_id = cx * ncz + cz + 1
        big = np.max((thi - tlo)[:, [0, 2]], axis=1) > 2.0 * cell
        cell_id[big] = 0
        glass = (scene.face_material == int(Material.GLASS)).astype(np.int64)
        tex = scene.face_texture.astype(np.int64)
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
        self._chunk_center_h = np.column_stack([self._chunk_center, np.ones(len(starts))])
        # groups stay in order, chunks sort by distance within them (distances << 1e6 m)
        # Draw order of the groups: opaque ones with the largest faces first (walls and
        # floors, the big occluders, so the depth test rejects what they hide before it is
        # shaded), glass last.
        area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        area_sorted = area[order]
        mean_area = np.array(
            [area_sorted[starts[g.chunks[0]] : ends[g.chunks[-1]]].mean() for g in self._groups]
        )
        glass_group = np.array([g.glass for g in self._groups], bool)
        self._group_by_rank = np.lexsort((-mean_area, glass_group))
        rank = np.empty(len(self._groups), np.int64)
        rank[self._group_by_rank] = np.arange(len(self._groups))
        self._chunk_rank = rank[self._chunk_group]
        self._chunk_sort_base = self._chunk_rank * 1e6

        nv = len(src)
        vdata = np.zeros(
            nv, dtype=[("pos", "f4", 3), ("col", "u1", 4), ("ids", "u1", 4), ("uv", "f4", 2)]
        )
        vdata["pos"] = scene.vertices[src]
        vdata["col"][:, :3] = scene.vertex_colors[src]
        vdata["col"][:, 3] = 255
        vdata["ids"][:, 0] = vert_ids & 255
        vdata["ids"][:, 1] = vert_ids >> 8
        if scene.uv is not None:
            vdata["uv"] = scene.uv[src]
        vbo = ctx.buffer(vdata.tobytes())
        ibo = ctx.buffer(np.ascontiguousarray(faces[order], dtype=np.uint32).tobytes())
        self._gl_indirect = ctx.buffer(reserve=max(cmds.nbytes, 4), dynamic=True)
        self._gl_buffers = [vbo, ibo, self._gl_indirect]
        layouts = {
            False: (vbo, "3f 4f1 4f1 8x", "in_pos", "in_color", "in_ids"),
            True: (vbo, "3f 4f1 4f1 2f", "in_pos", "in_color", "in_ids", "in_uv"),
        }
        self._gl_vaos = {
            t: ctx.vertex_array(
                self._gl_progs[t], [layouts[t]], ibo, index_element_size=4, skip_errors=True
            )
            for t in (False, True)
        }
        self._gl_textures = []
        for img in scene.textures:
            img = np.ascontiguousarray(img, dtype=np.uint8)
            t = ctx.texture((img.shape[1], img.shape[0]), 3, data=img.tobytes(), alignment=1)
            t.build_mipmaps()
            t.repeat_x = t.repeat_y = True
            # Mipmapped (no shimmer at a distance) but one texel per lookup: trilinear
            # filtering costs ~20 % of an llvmpipe frame for little at these image sizes.
            t.filter = (self._gl_nearest_mip, self._gl_nearest)
            self._gl_textures.append(t)
        self._scene_dirty = False
        self._last_pose = None

    # -- per frame -----------------------------------------------------------------------
    def _draw(self, eye: np.ndarray, yaw: float, pitch: float) -> None:
        pose = (float(eye[0]), float(eye[1]), float(eye[2]), yaw, pitch)
        if pose != self._last_pose:
            view = look_at_view(eye, yaw, pitch)
            vp = self._proj @ view
            data = self._pose_data
            data[:16] = vp.T.ravel()  # column-major for GLSL
            data[16:20] = view[2]
            data[20:23] = eye
            self._gl_pose.write(data)
            self._cull(vp, eye)
            self._last_pose = pose
        ctx = self._ctx
        self._gl_fbo.use()
        self._gl_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        glass_started = False
        for g, first, count in self._draw_list:
            if g.glass and not glass_started:
                glass_started = True
                self._gl_fbo_glass.use()
                ctx.enable(self._blend_flag)
            textured = g.texture >= 0
            alpha = GLASS_OPACITY if g.glass else 1.0
            if self._alpha[textured] != alpha:  # uniforms are only sent when they change
                self._gl_u_alpha[textured].value = alpha
                self._alpha[textured] = alpha
            if textured:
                self._gl_textures[g.texture].use(0)
            self._gl_vaos[textured].render_indirect(self._gl_indirect, count=count, first=first)
        if glass_started:
            ctx.disable(self._blend_flag)

    def _cull(self, vp: np.ndarray, eye: np.ndarray) -> None:
        """Chunks whose boxes meet the frustum, per group nearest first (glass: farthest
        first, for blending), written as the frame's indirect draw commands."""
        planes = _PLANE_ROWS @ vp  # (a, b, c, d) per frustum plane, inside >= 0
        dist = self._chunk_center_h @ planes.T + self._chunk_half @ np.abs(planes[:, :3]).T
        visible = np.flatnonzero((dist >= 0.0).all(axis=1))
        gap = np.maximum(
            np.maximum(self._chunk_lo[visible] - eye, eye - self._chunk_hi[visible]), 0
        )
        near = np.sqrt((gap * gap).sum(axis=1))
        key = self._chunk_sort_base[visible] + np.where(self._chunk_glass[visible], -near, near)
        visible = visible[np.argsort(key, kind="stable")]
        self._gl_indirect.write(self._chunk_cmds[visible].tobytes())
        ranks, first, count = np.unique(
            self._chunk_rank[visible], return_index=True, return_counts=True
        )
        groups = self._group_by_rank[ranks]
        self._draw_list = [
            (self._groups[g], f, c)
            for g, f, c in zip(groups.tolist(), first.tolist(), count.tolist(), strict=True)
        ]

    def _read(self, wanted: frozenset[str], out: Frame | None) -> Frame:
        h, w = self.camera.height, self.camera.width
        fbo = self._gl_fbo
        if out is None:
            out = Frame(None, None, None, None, None)
        if "rgb" in wanted:
            if out.rgb is None or out.rgb.shape != (h, w, 3):
                out.rgb = np.empty((h, w, 3), np.uint8)
            fbo.read_into(out.rgb, components=3, attachment=0, dtype="f1")
        else:
            out.rgb = None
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

    @staticmethod
    def _check_outputs(outputs: Iterable[str]) -> frozenset[str]:
        if isinstance(outputs, str):
            outputs = (outputs,)
        wanted = frozenset(outputs)
        bad = sorted(wanted - set(OUTPUTS))
        if bad:
            raise ValueError(f"unknown render outputs {bad}; choose from {list(OUTPUTS)}")
        return wanted


def _base(view: np.ndarray | None, shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """The (H, W, 2) buffer behind a channel view from an earlier frame, or a new one."""
    base = None if view is None else view.base
    if isinstance(base, np.ndarray) and base.shape == shape and base.dtype == dtype:
        return base
    return np.empty(shape, dtype)
