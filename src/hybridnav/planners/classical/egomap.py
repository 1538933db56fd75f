"""The Egomap: a bird's-eye obstacle map built from depth images and odometry.

Each depth image is back-projected with the camera's intrinsics into agent-frame points
(x right, y up, -z forward; the camera sits `sensor_height` above the floor, unpitched).
Points whose height above the floor lies in the obstacle band are obstacles; every valid
point (floor hits too) marks its cell explored. Depth 0 (no return) and depth at or beyond
the sensor's maximum (nothing seen) carry nothing.

The map is kept allocentric, in the episode's start frame (the start pose is the origin,
heading 0), and integrated exactly: the pose is accumulated from each step's odometry and
new points are splatted with max pooling (a cell once seen as an obstacle stays one), which
is what aligning the previous egocentric map to the new pose and max-pooling both amounts
to, without resampling the whole map each step. The egocentric view M_t (agent at the
centre, facing up) is cut from it on demand by `egocentric`. The map grows in chunks when
points or the agent come near its edge, so it never loses what was seen.

A forward step that moved clearly less than commanded hit something the camera may not
show (a table edge below the band, glass): `mark_collision` blocks a short bar of cells
just in front of the agent.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from hybridnav.geometry import Pose2D, wrap_angle
from hybridnav.sim.render import CameraSpec

__all__ = ["Egomap", "EgomapConfig", "backproject_depth", "obstacle_band"]

_KERNEL: object = None  # the egomap_kernel module once imported; False without numba


def _kernel():
    """The compiled splat (`egomap_kernel`), imported on first use (numba is slow to import);
    None without numba or with ``HYBRIDNAV_NUMPY_EGOMAP=1`` (the NumPy reference)."""
    global _KERNEL
    if _KERNEL is None:
        _KERNEL = False
        if os.environ.get("HYBRIDNAV_NUMPY_EGOMAP", "") in ("", "0"):
            try:
                from hybridnav.planners.classical import egomap_kernel
            except Exception:  # pragma: no cover - numba is a dependency
                egomap_kernel = False
            _KERNEL = egomap_kernel
    return _KERNEL or None


@dataclass(frozen=True)
class EgomapConfig:
    """Map settings (metres).

    cell: map resolution. obstacle_min / obstacle_max: the obstacle band, heights above the
    floor (obstacle_max None: the camera's height + 0.1 m, so anything the agent's body
    would meet counts, and the ceiling does not). max_depth: the depth sensor's range; depth
    at or beyond it is "nothing seen". max_range: points farther than this along the optical
    axis are ignored (the far field is noisy and the planner treats unknown as free anyway).
    pixel_stride: use every n-th pixel in both directions (speed). grow_margin /
    grow_chunk: the map grows by `grow_chunk` on a side when something comes within
    `grow_margin` of it. collision_ahead / collision_width: the bar marked after a
    collision, its far edge's distance ahead of the agent's centre and its width.
    """

    cell: float = 0.05
    obstacle_min: float = 0.1
    obstacle_max: float | None = None
    max_depth: float = 10.0
    max_range: float = 6.0
    pixel_stride: int = 1
    initial_size: float = 8.0
    grow_margin: float = 1.0
    grow_chunk: float = 4.0
    collision_ahead: float = 0.28
    collision_width: float = 0.2

    def __post_init__(self) -> None:
        for name in ("cell", "max_depth", "max_range", "initial_size", "grow_chunk"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"EgomapConfig.{name} must be a positive number, got {v!r}")
        for name in ("grow_margin", "collision_ahead", "collision_width"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"EgomapConfig.{name} must be a number >= 0, got {v!r}")
        if self.obstacle_max is not None and not self.obstacle_max > self.obstacle_min:
            raise ValueError(
                f"EgomapConfig needs obstacle_min < obstacle_max, got {self.obstacle_min} and "
                f"{self.obstacle_max}"
            )
        s = self.pixel_stride
        if isinstance(s, bool) or not isinstance(s, int) or s < 1:
            raise ValueError(f"EgomapConfig.pixel_stride must be an integer >= 1, got {s!r}")


def obstacle_band(camera: CameraSpec, config: EgomapConfig) -> tuple[float, float]:
    """(low, high) heights above the floor that count as obstacles."""
    high = camera.sensor_height + 0.1 if config.obstacle_max is None else config.obstacle_max
    return float(config.obstacle_min), float(high)


def _rays(camera: CameraSpec, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel (x, y) slopes of the rays, for every `stride`-th pixel: (h, w) each."""
    rays = camera.pixel_rays()[::stride, ::stride]
    return rays[..., 0].astype(np.float32), rays[..., 1].astype(np.float32)


def backproject_depth(
    depth: np.ndarray, camera: CameraSpec, max_depth: float = 10.0, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Agent-frame points (n, 3) of the valid pixels of `depth` ((H, W) or (H, W, 1),
    metres along the optical axis), and the boolean (h, w) validity mask they come from.
    A pixel at depth d lies at d * ray (ray with z = -1), lifted by the camera height."""
    d = _depth2d(depth, camera)[::stride, ::stride]
    rx, ry = _rays(camera, stride)
    valid = (d > 0) & (d < max_depth)
    dv = d[valid]
    pts = np.empty((dv.size, 3), np.float32)
    pts[:, 0] = dv * rx[valid]
    pts[:, 1] = dv * ry[valid] + np.float32(camera.sensor_height)
    pts[:, 2] = -dv
    return pts, valid


def _depth2d(depth: np.ndarray, camera: CameraSpec) -> np.ndarray:
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[-1] == 1:
        d = d[..., 0]
    if d.shape != (camera.height, camera.width):
        raise ValueError(
            f"depth image has shape {np.asarray(depth).shape}, but the camera is "
            f"{camera.height}x{camera.width}; pass the 'depth_metres' observation of an env "
            "with the same camera"
        )
    return d


class Egomap:
    """The allocentric obstacle / explored map of one episode, in its start frame.

    `move(odometry)` advances the pose estimate, `integrate(depth)` splats a depth image
    at the current pose, `mark_collision()` blocks the cells ahead. `obstacles` and
    `explored` are (rows, cols) bool arrays: row = floor((z - origin_z) / cell), col =
    floor((x - origin_x) / cell) in the start frame. `version` counts regrowths (array
    shapes and origin change then).
    """

    def __init__(self, camera: CameraSpec, config: EgomapConfig = EgomapConfig()) -> None:
        if not isinstance(camera, CameraSpec):
            raise ValueError(f"camera must be a CameraSpec, got {type(camera).__name__}")
        if not isinstance(config, EgomapConfig):
            raise ValueError(f"config must be an EgomapConfig, got {type(config).__name__}")
        self.camera = camera
        self.config = config
        self.band = obstacle_band(camera, config)
        self._rx, self._ry = _rays(camera, config.pixel_stride)
        self.reset()

    def reset(self, pose: Pose2D | None = None) -> None:
        """An empty map around the start (the origin unless `pose` is given)."""
        cfg = self.config
        n = int(math.ceil(cfg.initial_size / cfg.cell))
        self.obstacles = np.zeros((n, n), bool)
        self.explored = np.zeros((n, n), bool)
        self.origin = np.array([-n * cfg.cell / 2.0, -n * cfg.cell / 2.0])
        self.pose = Pose2D((0.0, 0.0, 0.0), 0.0) if pose is None else pose
        self.version = 0
        self.ensure_contains(np.array([[self.pose.position[0], self.pose.position[2]]]))

    # -- frames -------------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        return self.obstacles.shape

    @property
    def cell(self) -> float:
        return self.config.cell

    def world_to_cell(self, xz: np.ndarray) -> np.ndarray:
        """(..., 2) start-frame (x, z) -> (..., 2) integer (row, col); may lie off the map."""
        xz = np.asarray(xz, dtype=float)
        col = np.floor((xz[..., 0] - self.origin[0]) / self.cell)
        row = np.floor((xz[..., 1] - self.origin[1]) / self.cell)
        return np.stack([row, col], axis=-1).astype(np.int64)

    def cell_to_world(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Cell centres (..., 2) as start-frame (x, z)."""
        x = self.origin[0] + (np.asarray(cols) + 0.5) * self.cell
        z = self.origin[1] + (np.asarray(rows) + 0.5) * self.cell
        return np.stack([x, z], axis=-1)

    def ensure_contains(self, xz: np.ndarray) -> bool:
        """Grow the map so that the points (n, 2) lie at least `grow_margin` inside it;
        True if it grew."""
        cfg = self.config
        lo = xz.min(axis=0) - cfg.grow_margin
        hi = xz.max(axis=0) + cfg.grow_margin
        nz, nx = self.shape
        x0, z0 = self.origin
        chunk = int(math.ceil(cfg.grow_chunk / cfg.cell))

        def pad(need: float) -> int:  # cells to add for a shortfall of `need` metres
            return 0 if need <= 0 else chunk * int(math.ceil(need / cfg.grow_chunk))

        left = pad(x0 - lo[0])
        right = pad(hi[0] - (x0 + nx * cfg.cell))
        top = pad(z0 - lo[1])
        bottom = pad(hi[1] - (z0 + nz * cfg.cell))
        if not (left or right or top or bottom):
            return False
        widths = ((top, bottom), (left, right))
        self.obstacles = np.pad(self.obstacles, widths)
        self.explored = np.pad(self.explored, widths)
        self.origin = self.origin - np.array([left, top]) * cfg.cell
        self.version += 1
        return True

    # -- updates ------------------------------------------------------------------------------
    def move(self, odometry: np.ndarray | tuple | list) -> Pose2D:
        """Advance the pose by one step's odometry (dx right, dz backwards, dyaw left, in
        the previous pose's frame: the env's ``odometry`` sensor)."""
        dx, dz, dyaw = (float(v) for v in np.asarray(odometry, dtype=float).reshape(3))
        if not all(math.isfinite(v) for v in (dx, dz, dyaw)):
            raise ValueError(f"odometry must be 3 finite numbers (dx, dz, dyaw), got {odometry}")
        p = self.pose.agent_to_world(np.array([dx, 0.0, dz]))
        self.pose = Pose2D((float(p[0]), 0.0, float(p[2])), wrap_angle(self.pose.yaw + dyaw))
        return self.pose

    def agent_to_map(
        self, local_x: np.ndarray, local_z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Agent-frame (x, z) -> start-frame (x, z) at the current pose."""
        c, s = math.cos(self.pose.yaw), math.sin(self.pose.yaw)
        px, pz = self.pose.position[0], self.pose.position[2]
        return px + c * local_x + s * local_z, pz - s * local_x + c * local_z

    def integrate(self, depth: np.ndarray) -> np.ndarray:
        """Splat one depth image at the current pose (max pooling). Returns the flat
        indices (into the map as it is now) of cells that became obstacles. Float32 depth
        goes through the compiled loops of `egomap_kernel` (the same maps and cells)."""
        cfg = self.config
        d = _depth2d(depth, self.camera)
        s = cfg.pixel_stride
        if s > 1:
            d = d[::s, ::s]
        px, pz = self.pose.position[0], self.pose.position[2]
        # NumPy rounds a Python float to float32 against a float32 array, but not a NumPy
        # float64 (which makes the sums float64): the loops do the former only
        weak = type(px) is float and type(pz) is float
        kernel = _kernel() if d.dtype == np.float32 and weak else None
        if kernel is None:
            return self._integrate_numpy(d)
        buf = self._buffers(d.size)
        wx, wz, hh = buf[0], buf[1], buf[2]
        c, sn = math.cos(self.pose.yaw), math.sin(self.pose.yaw)
        f32 = np.float32
        n = kernel.project_points(
            d, self._rx, self._ry, f32(min(cfg.max_depth, cfg.max_range)),
            f32(self.camera.sensor_height), f32(px), f32(pz), f32(c), f32(sn), wx, wz, hh,
        )  # fmt: skip
        if n == 0:
            return np.zeros(0, np.int64)
        wx, wz, hh = wx[:n], wz[:n], hh[:n]
        self.ensure_contains(
            np.array([[wx.min(), wz.min()], [wx.max(), wz.max()], self.pose.xyz[[0, 2]]])
        )
        new = self._new_cells(n)
        lo, hi = self.band
        m = kernel.splat_points(
            wx, wz, hh, n, float(self.origin[0]), float(self.origin[1]), 1.0 / cfg.cell,
            self.shape[1], f32(lo), f32(hi), self.explored.ravel(), self.obstacles.ravel(),
            new,
        )  # fmt: skip
        return np.unique(new[:m])

    def _buffers(self, n: int) -> np.ndarray:
        """(3, >= n) float32 scratch for the projected points (kept between frames)."""
        buf = getattr(self, "_points", None)
        if buf is None or buf.shape[1] < n:
            buf = self._points = np.empty((3, n), np.float32)
        return buf

    def _new_cells(self, n: int) -> np.ndarray:
        buf = getattr(self, "_cells", None)
        if buf is None or buf.size < n:
            buf = self._cells = np.empty(n, np.int64)
        return buf

    def _project_numpy(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The valid pixels of the strided depth `d` as map-frame (x, z) and heights."""
        cfg = self.config
        valid = (d > 0) & (d < min(cfg.max_depth, cfg.max_range))
        dv = d[valid]
        lx = dv * self._rx[valid]
        h = dv * self._ry[valid] + np.float32(self.camera.sensor_height)
        wx, wz = self.agent_to_map(lx, -dv)
        return wx, wz, h

    def _integrate_numpy(self, d: np.ndarray) -> np.ndarray:
        """`integrate` in NumPy, on the strided depth: the reference of the kernels."""
        cfg = self.config
        wx, wz, h = self._project_numpy(d)
        if wx.size == 0:
            return np.zeros(0, np.int64)
        # Grow first so that nothing seen falls off the map (bounded by max_range).
        self.ensure_contains(
            np.array([[wx.min(), wz.min()], [wx.max(), wz.max()], self.pose.xyz[[0, 2]]])
        )
        nz, nx = self.shape
        inv = 1.0 / cfg.cell
        col = ((wx - self.origin[0]) * inv).astype(np.int64)
        row = ((wz - self.origin[1]) * inv).astype(np.int64)
        flat = row * nx + col
        self.explored.ravel()[flat] = True
        lo, hi = self.band
        obst = flat[(h > lo) & (h < hi)]
        ob = self.obstacles.ravel()
        new = obst[~ob[obst]]
        ob[new] = True
        return np.unique(new)

    def mark_collision(self) -> np.ndarray:
        """Block a bar of cells just ahead of the agent (after a blocked forward step);
        returns the flat indices of cells that became obstacles."""
        cfg = self.config
        far = cfg.collision_ahead
        near = max(far - 2.0 * cfg.cell, 0.0)
        half = cfg.collision_width / 2.0
        step = cfg.cell / 2.0
        zs = -np.arange(near, far + 1e-9, step)
        xs = np.arange(-half, half + 1e-9, step)
        lx, lz = np.meshgrid(xs, zs)
        wx, wz = self.agent_to_map(lx.ravel(), lz.ravel())
        self.ensure_contains(np.stack([wx, wz], axis=-1))
        rc = self.world_to_cell(np.stack([wx, wz], axis=-1))
        flat = np.unique(rc[:, 0] * self.shape[1] + rc[:, 1])
        ob = self.obstacles.ravel()
        new = flat[~ob[flat]]
        ob[new] = True
        self.explored.ravel()[flat] = True
        return new

    # -- views --------------------------------------------------------------------------------
    def allocentric(self) -> np.ndarray:
        """(2, rows, cols) float32 in [0, 1]: obstacles, explored (for pictures)."""
        return np.stack([self.obstacles, self.explored]).astype(np.float32)

    def egocentric(self, shape: tuple[int, int] = (160, 160)) -> np.ndarray:
        """M_t: (2, N, M) float32 in [0, 1] (obstacles, explored) of a window around the
        agent, rotated so that the agent, at the window's centre, faces up (row 0 is ahead);
        nearest-cell sampling, unknown outside the map."""
        n, m = (int(v) for v in shape)
        if n < 1 or m < 1:
            raise ValueError(f"egocentric shape must be two positive sizes, got {shape}")
        cell = self.cell
        lz = (np.arange(n) - n / 2.0 + 0.5) * cell
        lx = (np.arange(m) - m / 2.0 + 0.5) * cell
        gx, gz = np.meshgrid(lx, lz)
        wx, wz = self.agent_to_map(gx, gz)
        rc = self.world_to_cell(np.stack([wx, wz], axis=-1))
        r, c = rc[..., 0], rc[..., 1]
        inside = (r >= 0) & (r < self.shape[0]) & (c >= 0) & (c < self.shape[1])
        out = np.zeros((2, n, m), np.float32)
        out[0][inside] = self.obstacles[r[inside], c[inside]]
        out[1][inside] = self.explored[r[inside], c[inside]]
        return out
