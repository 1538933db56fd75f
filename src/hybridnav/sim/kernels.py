"""Compiled loops (numba) of the simulator's per-frame work outside the GL draw.

* Redwood depth noise, for `hybridnav.sim.noise.RedwoodNoise`: the noise module draws the
  random numbers exactly as its NumPy path does and hands them here; these loops then do
  what the NumPy path does in ~40 array passes and calls: place the jittered pixels, snap,
  look up the distortion, add the disparity noise, quantise, zero or truncate, normalise.
  The float32 operations are the same and in the same order, so both paths give the same
  bits (tests/test_noise.py checks this on every model and size). A gather (``a[idx[i]]``)
  keeps a loop scalar, so the gathers get loops of their own and the arithmetic between
  them runs in loops LLVM vectorises: one fused loop over the pixels was slower than
  these, the NumPy path slower still (benchmarks/noise.py times both paths).
* The material effects from the renderer's "sensor" images (`noise.SensorMaterials`).
* The renderer's frustum culling and draw order (`render.Renderer._cull`), much faster
  than its ~15 small NumPy calls, with the same chunks in the same order.
* RGBA -> contiguous RGB for the renderer's colour readback: NumPy copies the strided
  ``rgba[..., :3]`` view far more slowly than this loop, and every consumer of an
  observation (a worker's shared-memory row, the policy's tensor) would pay that copy.
* The area average of an RGB or depth frame to a network's input size (`area_mean_rgb`,
  `area_mean_depth`, for `hybridnav.planners.neural.images.PolicyImages`): the bits of
  ``F.avg_pool2d`` on the frame as the policy prepares it (rgb / 255 in float32, each
  window summed row by row, then divided), without its layout copies and tensor wrapping.

Importing this module imports numba, which is slow to import, so its users import it lazily
and keep a NumPy path where numba is missing. Compiled code is cached on disk
(``cache=True``): a spawned worker loads it instead of compiling it again, which is what
makes a first run slow.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "RGB_SCALE",
    "area_mean_depth",
    "area_mean_rgb",
    "cull_chunks",
    "drop_out",
    "jitter_offsets",
    "jitter_positions",
    "redwood_pixels",
    "rgba_to_rgb",
    "sensor_split",
    "sensor_split_glossy",
]

_OPTS = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**_OPTS)
def jitter_positions(gaps: np.ndarray, n: int) -> np.ndarray:
    """``(cumsum(gaps) - 1)`` below `n`: the jittered slots from geometric gaps; None when
    the gaps do not reach past n (more must be drawn)."""
    m = 0
    s = -1
    for j in range(gaps.size):
        s += gaps[j]
        if s >= n:
            break
        m += 1
    if s < n:
        return None
    pos = np.empty(m, np.int64)
    s = -1
    for j in range(m):
        s += gaps[j]
        pos[j] = s
    return pos


@njit(**_OPTS)
def jitter_offsets(u: np.ndarray, cdf: np.ndarray) -> np.ndarray:
    """Offsets ``±(searchsorted(cdf, u[0]) + 1)`` (capped at cdf's size), negative where
    ``u[1] < 0.5``: the jitter's magnitude and sign from two uniforms per moved slot."""
    m = u.shape[1]
    top = cdf.size - 1
    off = np.empty(m, np.int64)
    for j in range(m):
        x = u[0, j]
        k = 0
        while k < cdf.size and cdf[k] < x:
            k += 1
        k = min(k, top) + 1
        off[j] = -k if u[1, j] < 0.5 else k
    return off


@njit(**_OPTS)
def redwood_pixels(
    flat: np.ndarray,  # (n,) float32 input depth, C order
    w: int,
    h: int,
    packed0: np.ndarray,  # (n,) int64: snapped source << 32 | table cell, unjittered
    row_packed: np.ndarray,  # (h,) int64 row parts of packed0
    col_packed: np.ndarray,  # (w,) int64 column parts of packed0
    pos: np.ndarray,  # increasing jittered slots: [0, n) rows, [n, 2n) columns
    off: np.ndarray,  # their integer offsets
    u16: np.ndarray,  # (n,) uint16 normal-quantile draws (unused when not noisy)
    noisy: bool,
    padded: np.ndarray,  # flat padded distortion table, float32
    delta: np.ndarray,  # next entry - entry of `padded`, float32
    scaled_normal: np.ndarray,  # (2**16,) float32 disparity noise quantiles
    consts: np.ndarray,  # float32: half, five, c8, fmin, qmin, t_max, lo, hi, scale, one
    truncate: bool,
    norm_mode: int,  # 0: metres; 1: lo = 0, clip at hi; 2: lo = 0, no clip; 3: clip, - lo
    packed: np.ndarray,  # (n,) int64 work buffers
    k: np.ndarray,
    d: np.ndarray,  # (n,) float32 work buffers
    frac: np.ndarray,
    lo_b: np.ndarray,
    dl_b: np.ndarray,
    nz: np.ndarray,
    res: np.ndarray,  # (n,) float32 output
) -> None:
    half, five, c8, fmin, qmin = consts[0], consts[1], consts[2], consts[3], consts[4]
    t_max, lo, hi, scale, one = consts[5], consts[6], consts[7], consts[8], consts[9]
    inf = np.float32(np.inf)
    n = res.size
    # 1-2. jitter: a moved pixel gets its row part or column part of `packed` replaced
    packed[:] = packed0
    for j in range(pos.size):
        p = pos[j]
        if p < n:
            y0 = p // w
            y1 = min(max(y0 + off[j], 0), h - 1)
            packed[p] += row_packed[y1] - row_packed[y0]
        else:
            p -= n
            x0 = p % w
            x1 = min(max(x0 + off[j], 0), w - 1)
            packed[p] += col_packed[x1] - col_packed[x0]
    for i in range(n):  # snapped, jittered source pixel
        d[i] = flat[packed[i] >> 32]
    # 4. the two depth bins around d in the pixel's table cell, and the weight between them
    for i in range(n):
        t = d[i] * half
        t = t + half
        t = min(t, five)
        a = np.floor(t)
        k[i] = np.int64(a) + (packed[i] & 0xFFFFFFFF)
        frac[i] = t - a
    for i in range(n):
        lo_b[i] = padded[k[i]]
        dl_b[i] = delta[k[i]]
    if noisy:
        for i in range(n):
            nz[i] = scaled_normal[u16[i]]
    else:
        nz[:] = 0.0
    # 5, 3. disparity, noise, quantisation; no return, zeroing or truncation
    for i in range(n):
        f = dl_b[i] * frac[i]
        f = f + lo_b[i]
        di = d[i]
        disp = f * c8
        disp = disp / di
        disp = disp + nz[i]
        q = np.rint(disp)
        far = di >= t_max
        bad = (f < fmin) | (q <= qmin) | (far & (not truncate))
        q = inf if bad else q
        r = c8 / q
        if truncate:
            r = t_max if r > t_max else r
            r = t_max if far else r
        res[i] = r
    # normalisation, as `noise._normalise` does it
    if norm_mode == 1:
        for i in range(n):
            r = res[i]
            r = hi if r > hi else r
            r = r * scale
            res[i] = one if r > one else r
    elif norm_mode == 2:
        for i in range(n):
            r = res[i] * scale
            res[i] = one if r > one else r
    elif norm_mode == 3:
        for i in range(n):
            r = res[i]
            r = lo if r < lo else (hi if r > hi else r)
            r = r - lo
            r = r * scale
            res[i] = one if r > one else r


@njit(**_OPTS)
def sensor_split(sensor: np.ndarray, alpha: np.ndarray, out: np.ndarray, glass: np.ndarray,
                 dark: np.ndarray):  # fmt: skip
    """From the renderer's "sensor" images, C-contiguous (H, W) float32 depth_opaque signed
    by dark and the (H, W) uint8 alpha (may be strided): the opaque depth into `out` (flat),
    the glass pixels (alpha neither 0 nor 254 nor 255) and the dark ones (negative, no glass
    in front) into `glass` and `dark`, increasing. Returns (n glass, n dark)."""
    flat = sensor.reshape(-1)
    n = out.size
    for i in range(n):  # vectorised
        out[i] = abs(flat[i])
    h, w = alpha.shape
    ng = 0
    nd = 0
    for r in range(h):
        for c in range(w):
            i = r * w + c
            a = alpha[r, c]
            if a != 0 and a < 254:
                glass[ng] = i
                ng += 1
            elif flat[i] < 0:
                dark[nd] = i
                nd += 1
    return ng, nd


@njit(**_OPTS)
def sensor_split_glossy(sensor: np.ndarray, alpha: np.ndarray, out: np.ndarray,
                        glass: np.ndarray, dark: np.ndarray, glossy: np.ndarray):  # fmt: skip
    """`sensor_split`, and the glossy pixels (alpha 254) into `glossy`. Returns (n glass,
    n dark, n glossy). Its own loop, so that the sensor stage without glossy dropout runs
    the other's two tests a pixel, not three."""
    flat = sensor.reshape(-1)
    n = out.size
    for i in range(n):  # vectorised
        out[i] = abs(flat[i])
    h, w = alpha.shape
    ng = 0
    nd = 0
    nl = 0
    for r in range(h):
        for c in range(w):
            i = r * w + c
            a = alpha[r, c]
            if a != 0 and a < 254:
                glass[ng] = i
                ng += 1
            elif flat[i] < 0:
                dark[nd] = i
                nd += 1
            elif a == 254:
                glossy[nl] = i
                nl += 1
    return ng, nd, nl


@njit(**_OPTS)
def drop_out(flat: np.ndarray, idx: np.ndarray, u: np.ndarray, p: float) -> None:
    """``flat[idx[u < p]] = 0``."""
    for j in range(idx.size):
        if u[j] < p:
            flat[idx[j]] = 0.0


@njit(**_OPTS)
def cull_chunks(
    planes: np.ndarray,  # (7, 6) frustum planes (rows 0-3) and |a|, |b|, |c| (rows 4-6)
    box: np.ndarray,  # (chunks, 7) centre, 1, half extent
    center: np.ndarray,  # (chunks, 3)
    half: np.ndarray,  # (chunks, 3)
    sign: np.ndarray,  # (chunks,) 1, or -1 for glass (farthest first)
    sort_base: np.ndarray,  # (chunks,) group rank * 1e6
    ex: float,
    ey: float,
    ez: float,
) -> np.ndarray:
    """`Renderer._cull`'s visible chunks in draw order (the same numbers as its NumPy)."""
    n = box.shape[0]
    visible = np.empty(n, np.int64)
    m = 0
    for c in range(n):
        inside = True
        for j in range(6):
            s = 0.0
            for i in range(7):
                s += box[c, i] * planes[i, j]
            if s < 0.0:
                inside = False
        if inside:
            visible[m] = c
            m += 1
    visible = visible[:m]
    key = np.empty(m, np.float64)
    for k in range(m):
        c = visible[k]
        g0 = max(abs(center[c, 0] - ex) - half[c, 0], 0.0)
        g1 = max(abs(center[c, 1] - ey) - half[c, 1], 0.0)
        g2 = max(abs(center[c, 2] - ez) - half[c, 2], 0.0)
        # summed as NumPy's einsum("ij,ij->i") sums three columns, so that near-ties
        # between chunks break the same way
        key[k] = (g0 * g0 + g2 * g2 + g1 * g1) * sign[c] + sort_base[c]
    return visible[np.argsort(key, kind="mergesort")]


@njit(**_OPTS)
def rgba_to_rgb(rgba: np.ndarray, rgb: np.ndarray) -> None:
    """The first three channels of C-contiguous (H, W, 4) uint8 `rgba` into C-contiguous
    (H, W, 3) `rgb`."""
    s = rgba.reshape(-1)
    d = rgb.reshape(-1)
    for i in range(d.size // 3):
        d[3 * i] = s[4 * i]
        d[3 * i + 1] = s[4 * i + 1]
        d[3 * i + 2] = s[4 * i + 2]


# uint8 -> float32 / 255, as the policy scales rgb (``.float().div_(255.0)``): a lookup of
# the 256 quotients gives the same bits as dividing every pixel
RGB_SCALE = (np.arange(256, dtype=np.float32) / np.float32(255.0)).astype(np.float32)


@njit(**_OPTS)
def area_mean_rgb(rgb: np.ndarray, kh: int, kw: int, scale: np.ndarray, out: np.ndarray) -> None:
    """(H, W, C) uint8 -> out (C, H // kh, W // kw) float32: the mean of each kh x kw window
    of ``scale[rgb]``. Each window's sum runs over its rows, then its columns, in order, as
    PyTorch's CPU average pool adds them (the tests compare the bits)."""
    h, w, c_n = out.shape[1], out.shape[2], rgb.shape[2]
    div = np.float32(kh * kw)
    acc = np.empty((w, c_n), np.float32)
    for i in range(h):
        acc[:] = 0
        for a in range(kh):
            r = i * kh + a
            for j in range(w):
                for b in range(kw):
                    x = j * kw + b
                    for c in range(c_n):
                        acc[j, c] += scale[rgb[r, x, c]]
        for c in range(c_n):
            for j in range(w):
                out[c, i, j] = acc[j, c] / div


@njit(**_OPTS)
def area_mean_depth(depth: np.ndarray, kh: int, kw: int, out: np.ndarray) -> None:
    """(H, W) float32 -> out (1, H // kh, W // kw): the mean of each kh x kw window, summed
    in `area_mean_rgb`'s order. Its own loop: one loop for both, with the channel axis and
    the lookup optional, was several times slower on depth."""
    h, w = out.shape[1], out.shape[2]
    div = np.float32(kh * kw)
    acc = np.empty(w, np.float32)
    for i in range(h):
        acc[:] = 0
        for a in range(kh):
            r = i * kh + a
            for j in range(w):
                for b in range(kw):
                    acc[j] += depth[r, j * kw + b]
        for j in range(w):
            out[0, i, j] = acc[j] / div
