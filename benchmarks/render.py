"""Renderer throughput on this machine: frames/s for both camera presets, in one process and
in two (spawned, each with its own renderer), next to a bare moderngl draw of the same
triangles in the same run (the rate no renderer on this context can beat).

    python benchmarks/render.py            # full run (~4 minutes on 2 cores)
    python benchmarks/render.py --quick    # ~1.5 minutes
    python benchmarks/render.py --baseline old_render.py --repeat 3   # A/B, medians

Prints ONE JSON object. The scene is an 8-room apartment from
`hybridnav.scenes.procedural.generate_scene` when that module exists, otherwise a
comparable one built here with MeshBuilder (rooms with door gaps, furniture with thin legs,
a glass partition). Poses are seeded random positions inside the rooms at the sensor
height, random yaws.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import time

import numpy as np

from hybridnav.scenes.primitives import MeshBuilder
from hybridnav.scenes.scene import Material, Scene, SceneMeta, SemanticClass

OUTPUTS = ("rgb", "depth", "semantic")


# -- scene ----------------------------------------------------------------------------------
def _furnish(b: MeshBuilder, x0: float, z0: float, sx: float, sz: float, rng) -> None:
    """A table with four chairs, a sofa, a shelf, a bed or cabinet, plants and clutter."""
    cx, cz = x0 + sx / 2 + rng.uniform(-0.3, 0.3), z0 + sz / 2 + rng.uniform(-0.3, 0.3)
    # table: top + 4 legs
    tw, td, th = 1.2, 0.8, 0.75
    b.add_box(
        (cx - tw / 2, th - 0.04, cz - td / 2),
        (cx + tw / 2, th, cz + td / 2),
        SemanticClass.TABLE,
        color=(170, 110, 60),
    )
    for dx in (-1, 1):
        for dz in (-1, 1):
            b.add_cylinder(
                (cx + dx * (tw / 2 - 0.06), cz + dz * (td / 2 - 0.06)),
                0.0,
                th - 0.04,
                0.025,
                SemanticClass.TABLE,
                color=(120, 80, 40),
                segments=12,
            )
    # chairs: seat, back, 4 legs
    for k in range(4):
        a = k * math.pi / 2
        px, pz = cx + 0.9 * math.cos(a), cz + 0.7 * math.sin(a)
        b.add_box(
            (px - 0.2, 0.42, pz - 0.2),
            (px + 0.2, 0.46, pz + 0.2),
            SemanticClass.CHAIR,
            color=(220, 170, 40),
            yaw=a,
        )
        bx, bz = px + 0.2 * math.cos(a), pz + 0.2 * math.sin(a)
        b.add_box(
            (bx - 0.03, 0.46, bz - 0.2),
            (bx + 0.03, 0.9, bz + 0.2),
            SemanticClass.CHAIR,
            color=(200, 150, 30),
            yaw=a,
        )
        for dx in (-0.17, 0.17):
            for dz in (-0.17, 0.17):
                b.add_cylinder(
                    (px + dx, pz + dz),
                    0.0,
                    0.42,
                    0.015,
                    SemanticClass.CHAIR,
                    color=(90, 90, 90),
                    segments=8,
                )
    # sofa along one wall
    b.add_box(
        (x0 + 0.1, 0.0, z0 + 0.3),
        (x0 + 0.9, 0.45, z0 + 2.1),
        SemanticClass.SOFA,
        color=(60, 120, 190),
        skip=("-y",),
    )
    b.add_box(
        (x0 + 0.1, 0.45, z0 + 0.3),
        (x0 + 0.3, 0.85, z0 + 2.1),
        SemanticClass.SOFA,
        color=(50, 100, 170),
    )
    # shelf with boards and clutter
    shx = x0 + sx - 0.45
    for y in np.arange(0.0, 1.9, 0.35):
        b.add_box(
            (shx, y, z0 + 1.0),
            (shx + 0.35, y + 0.03, z0 + 2.2),
            SemanticClass.SHELF,
            color=(130, 80, 40),
        )
        for _ in range(3):
            ox, oz = shx + rng.uniform(0.05, 0.25), z0 + rng.uniform(1.1, 2.0)
            b.add_cylinder(
                (ox, oz),
                y + 0.03,
                y + 0.03 + rng.uniform(0.1, 0.28),
                0.04,
                SemanticClass.CLUTTER,
                color=tuple(int(c) for c in rng.integers(40, 255, 3)),
                segments=10,
            )
    for side in (0.0, 1.2):
        b.add_box(
            (shx, 0.0, z0 + 1.0 + side * 0.0 + (1.17 if side else 0.0)),
            (shx + 0.35, 1.9, z0 + 1.03 + (1.17 if side else 0.0)),
            SemanticClass.SHELF,
            color=(120, 70, 30),
        )
    # bed or cabinet
    if rng.random() < 0.5:
        b.add_box(
            (x0 + sx - 2.1, 0.0, z0 + sz - 1.5),
            (x0 + sx - 0.1, 0.5, z0 + sz - 0.1),
            SemanticClass.BED,
            color=(150, 100, 200),
            skip=("-y",),
        )
    else:
        b.add_box(
            (x0 + sx - 1.3, 0.0, z0 + sz - 0.6),
            (x0 + sx - 0.1, 0.9, z0 + sz - 0.1),
            SemanticClass.CABINET,
            material=Material.DARK,
            color=(35, 35, 35),
            skip=("-y",),
        )
    # plants: pot + stem + leaves
    for _ in range(2):
        px, pz = x0 + rng.uniform(0.4, sx - 0.4), z0 + rng.uniform(0.4, sz - 0.4)
        b.add_cylinder(
            (px, pz), 0.0, 0.3, 0.15, SemanticClass.PLANT, color=(150, 80, 50), segments=16
        )
        b.add_cylinder((px, pz), 0.3, 1.0, 0.02, SemanticClass.PLANT, color=(60, 120, 40))
        for k in range(6):
            a = k * math.pi / 3
            lx, lz = px + 0.12 * math.cos(a), pz + 0.12 * math.sin(a)
            b.add_cylinder(
                (lx, lz),
                0.7 + 0.04 * k,
                0.78 + 0.04 * k,
                0.08,
                SemanticClass.PLANT,
                color=(40, 160, 60),
                segments=8,
            )
    # small clutter on the floor
    for _ in range(6):
        px, pz = x0 + rng.uniform(0.3, sx - 0.3), z0 + rng.uniform(0.3, sz - 0.3)
        s = rng.uniform(0.1, 0.3)
        b.add_box(
            (px, 0.0, pz),
            (px + s, s, pz + s),
            SemanticClass.CLUTTER,
            color=tuple(int(c) for c in rng.integers(40, 255, 3)),
            yaw=float(rng.uniform(0, 3)),
            skip=("-y",),
        )


def apartment_scene(rooms_x: int = 4, rooms_z: int = 2, seed: int = 0) -> tuple[Scene, list]:
    """Fallback 8-room apartment: a grid of rooms with door gaps in the shared walls.

    Returns the scene and the rooms' interior rectangles (x0, z0, x1, z1) for sampling poses.
    """
    rng = np.random.default_rng(seed)
    b = MeshBuilder()
    sx, sz, h, wall, door = 4.5, 4.0, 2.6, 0.1, 0.9
    floor_tex = b.add_texture(
        np.kron((np.indices((8, 8)).sum(0) % 2)[..., None] * 40 + 180, np.ones((8, 8, 1)))
        .astype(np.uint8)
        .repeat(3, axis=2)
    )
    wc = (190, 185, 175)
    W, Z = rooms_x * sx, rooms_z * sz
    b.add_box(
        (0, -0.05, 0),
        (W, 0.0, Z),
        SemanticClass.FLOOR,
        Material.TEXTURED_FLOOR,
        color=(220, 200, 170),
        texture=floor_tex,
        uv_scale=0.5,
    )
    b.add_box((0, h, 0), (W, h + 0.05, Z), SemanticClass.CEILING, color=(245, 245, 245))
    # outer walls
    b.add_box((-wall, 0, -wall), (0, h, Z + wall), SemanticClass.WALL, color=wc)
    b.add_box((W, 0, -wall), (W + wall, h, Z + wall), SemanticClass.WALL, color=wc)
    b.add_box((0, 0, -wall), (W, h, 0), SemanticClass.WALL, color=wc)
    b.add_box((0, 0, Z), (W, h, Z + wall), SemanticClass.WALL, color=wc)
    # inner walls along x (between room rows) with one door per room
    for j in range(1, rooms_z):
        z = j * sz
        for i in range(rooms_x):
            x0, x1 = i * sx, (i + 1) * sx
            d = x0 + rng.uniform(0.6, sx - 0.6 - door)
            b.add_box((x0, 0, z - wall / 2), (d, h, z + wall / 2), SemanticClass.WALL, color=wc)
            b.add_box(
                (d + door, 0, z - wall / 2), (x1, h, z + wall / 2), SemanticClass.WALL, color=wc
            )
            b.add_box(
                (d, 2.0, z - wall / 2),
                (d + door, h, z + wall / 2),
                SemanticClass.DOOR_FRAME,
                color=(150, 90, 40),
            )
    # inner walls along z (between columns); one glass partition
    for i in range(1, rooms_x):
        x = i * sx
        for j in range(rooms_z):
            z0, z1 = j * sz, (j + 1) * sz
            d = z0 + rng.uniform(0.6, sz - 0.6 - door)
            if i == 2 and j == 0:
                b.add_box(
                    (x - 0.01, 0, z0),
                    (x + 0.01, h, d),
                    SemanticClass.GLASS_PARTITION,
                    Material.GLASS,
                    color=(150, 210, 230),
                )
            else:
                b.add_box((x - wall / 2, 0, z0), (x + wall / 2, h, d), SemanticClass.WALL, color=wc)
            b.add_box(
                (x - wall / 2, 0, d + door), (x + wall / 2, h, z1), SemanticClass.WALL, color=wc
            )
    rooms = []
    for i in range(rooms_x):
        for j in range(rooms_z):
            _furnish(b, i * sx, j * sz, sx, sz, rng)
            rooms.append((i * sx + 0.3, j * sz + 0.3, (i + 1) * sx - 0.3, (j + 1) * sz - 0.3))
    return b.build(SceneMeta("bench_apartment", seed=seed, source="benchmarks/render.py")), rooms


def bench_scene(seed: int = 0) -> tuple[Scene, str]:
    """The procedural 8-room apartment if the generator works here, else the fallback."""
    try:
        from hybridnav.scenes.procedural import generate_scene

        return generate_scene("val", 0, seed=seed, n_rooms=8), "hybridnav.scenes.procedural"
    except Exception as e:  # any failure of the optional generator: use our own scene
        return apartment_scene(seed=seed)[0], f"benchmarks.apartment_scene ({type(e).__name__})"


def sample_poses(scene: Scene, n: int, seed: int, eye_height: float) -> np.ndarray:
    """(n, 4) seeded eye positions (x, y, z) and yaws: points over the floor at least 0.3 m
    from anything standing on it (walls, furniture), like an agent's camera."""
    rng = np.random.default_rng(seed)
    lo, hi = scene.bounds
    tri = scene.vertices[scene.faces]
    # footprints of anything tall enough to stand in: a coarse top-down occupancy grid
    cell = 0.1
    nx = int(math.ceil((hi[0] - lo[0]) / cell)) + 1
    nz = int(math.ceil((hi[2] - lo[2]) / cell)) + 1
    occ = np.zeros((nx, nz), bool)
    ymax, ymin = tri[:, :, 1].max(1), tri[:, :, 1].min(1)
    blocking = (ymax > 0.05) & (ymin < eye_height + 0.2) & (ymax - ymin > 0.02)
    # mark each blocking triangle's top-down bounding box (walls are thin, long boxes)
    b_lo = ((tri[blocking].min(1)[:, [0, 2]] - lo[[0, 2]]) / cell).astype(int)
    b_hi = ((tri[blocking].max(1)[:, [0, 2]] - lo[[0, 2]]) / cell).astype(int)
    for (i0, k0), (i1, k1) in zip(b_lo, b_hi, strict=True):
        occ[i0 : i1 + 1, k0 : k1 + 1] = True
    out = []
    for _ in range(1000 * n):
        if len(out) == n:
            break
        x, z = rng.uniform(lo[0] + 0.4, hi[0] - 0.4), rng.uniform(lo[2] + 0.4, hi[2] - 0.4)
        i, k = int((x - lo[0]) / cell), int((z - lo[2]) / cell)
        if occ[max(i - 3, 0) : i + 4, max(k - 3, 0) : k + 4].any():
            continue
        out.append((x, lo[1] + 0.05 + eye_height, z, rng.uniform(-math.pi, math.pi)))
    if len(out) < n:
        raise ValueError(f"scene {scene.meta.name!r}: found no free floor to put cameras on")
    return np.array(out)


# -- measurements ---------------------------------------------------------------------------
def _timed_loop(frame, poses: np.ndarray, seconds: float, barrier) -> float:
    """Frames/s of `frame(pose)` over `seconds`, after a warm-up; all workers start the
    timed part together (barrier) so that two processes really share the cores."""
    for p in poses[:20]:  # shader compile, first upload
        frame(p)
    if barrier is not None:
        barrier.wait()
    n, t0 = 0, time.perf_counter()
    while True:
        frame(poses[n % len(poses)])
        n += 1
        if n % 20 == 0 and time.perf_counter() - t0 > seconds:
            return n / (time.perf_counter() - t0)


def _load_renderer_module(path: str | None):
    """hybridnav.sim.render, or a renderer module loaded from a file (--baseline: e.g. an
    older render.py saved with `git show HEAD~1:src/hybridnav/sim/render.py > old.py`)."""
    if path is None:
        from hybridnav.sim import render

        return render
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("baseline_render", path)
    if spec is None or spec.loader is None:
        raise FileNotFoundError(f"--baseline {path!r}: not a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _renderer_rate(
    preset: str, seconds: float, threads: int | None, seed: int, barrier, path: str | None = None
) -> float:
    mod = _load_renderer_module(path)
    CameraSpec, Renderer = mod.CameraSpec, mod.Renderer  # noqa: N806 - classes

    scene, _ = bench_scene()
    cam = CameraSpec.preset(preset)
    poses = sample_poses(scene, 256, seed, cam.sensor_height)
    with Renderer(cam, threads=threads) as r:
        r.set_scene(scene)
        return _timed_loop(
            lambda p: r.render(p[:3], p[3], outputs=OUTPUTS), poses, seconds, barrier
        )


def _bare_rate(
    preset: str, seconds: float, threads: int | None, seed: int, barrier, path: str | None = None
) -> float:
    """One draw of all triangles with a position-only shader writing a constant colour
    into one RGBA8 target, then a read of the image (without a read llvmpipe need not even
    finish the frame). Read as RGBA, the driver's fast path, as the renderer reads its RGB
    (glReadPixels to RGB is ~6x slower on llvmpipe: reading RGB here would flatter the
    renderer)."""
    if threads is not None:
        os.environ["LP_NUM_THREADS"] = str(threads)
    import moderngl

    from hybridnav.geometry import look_at_view
    from hybridnav.sim.render import CameraSpec, projection_matrix

    scene, _ = bench_scene()
    cam = CameraSpec.preset(preset)
    poses = sample_poses(scene, 256, seed, cam.sensor_height)
    ctx = moderngl.create_context(standalone=True, backend="egl")
    prog = ctx.program(
        vertex_shader="#version 330\nuniform mat4 mvp; in vec3 p;"
        "void main(){ gl_Position = mvp * vec4(p, 1.0); }",
        fragment_shader="#version 330\nout vec4 c; void main(){ c = vec4(1.0, 0.5, 0.2, 1.0); }",
    )
    vbo = ctx.buffer(scene.vertices.astype("f4").tobytes())
    ibo = ctx.buffer(scene.faces.astype("u4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f", "p")], index_buffer=ibo, index_element_size=4)
    size = (cam.width, cam.height)
    fbo = ctx.framebuffer([ctx.renderbuffer(size, 4)], ctx.depth_renderbuffer(size))
    fbo.use()
    ctx.enable(moderngl.DEPTH_TEST)
    proj = projection_matrix(cam)
    rgba = np.empty((cam.height, cam.width, 4), np.uint8)
    u = prog["mvp"]

    def frame(p: np.ndarray) -> None:
        u.write((proj @ look_at_view(p[:3], p[3])).T.astype("f4").tobytes())
        fbo.clear(depth=1.0)
        vao.render()
        fbo.read_into(rgba, components=4)

    rate = _timed_loop(frame, poses, seconds, barrier)
    ctx.release()
    return rate


def _worker(
    kind: str, preset: str, seconds: float, threads, seed: int, barrier, results, path
) -> None:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # no BLAS threads spinning beside GL
    fn = _bare_rate if kind == "bare" else _renderer_rate
    results.put(fn(preset, seconds, threads, seed, barrier, path))


def _in_subprocesses(
    kind: str, preset: str, seconds: float, threads: int | None, n: int, path: str | None = None
) -> float:
    """Sum of the rates of `n` spawned processes rendering at the same time (fresh
    processes each time: LP_NUM_THREADS is read once per process)."""
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(n)
    results = ctx.Queue()
    procs = [
        ctx.Process(
            target=_worker,
            args=(kind, preset, seconds, threads, 100 + i, barrier, results, path),
        )
        for i in range(n)
    ]
    for p in procs:
        p.start()
    rates = [results.get(timeout=300) for _ in procs]
    for p in procs:
        p.join()
    return float(sum(rates))


def _threads_arg(text: str) -> list[int | None]:
    out: list[int | None] = []
    for tok in text.split(","):
        tok = tok.strip()
        if tok == "default":
            out.append(None)
        elif tok.isdigit():
            out.append(int(tok))
        else:
            raise argparse.ArgumentTypeError(
                f"--threads takes a comma list of 'default' and non-negative integers, got {text!r}"
            )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run (~1 s per measurement)")
    ap.add_argument("--seconds", type=float, default=None, help="seconds per measurement")
    ap.add_argument(
        "--repeat", type=int, default=1, help="median of N runs per measurement (busy machine)"
    )
    ap.add_argument(
        "--threads",
        type=_threads_arg,
        default=[None, 0, 1],
        help="LP_NUM_THREADS settings to try, e.g. 'default,0,1' (default: that); "
        "default = Mesa's (one rasteriser thread per core), 0 = rasterise in the calling thread",
    )
    ap.add_argument("--presets", default="locobot,sim-eval", help="camera presets to measure")
    ap.add_argument(
        "--baseline",
        default=None,
        help="also measure the renderer in this render.py file (e.g. an older version), "
        "interleaved with the current one, for an A/B in the same run",
    )
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {args.repeat}")
    if args.baseline is not None and not os.path.isfile(args.baseline):
        ap.error(f"--baseline {args.baseline!r}: no such file")
    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    secs = args.seconds if args.seconds is not None else (1.0 if args.quick else 4.0)
    scene, source = bench_scene()
    result: dict = {
        "scene": source,
        "triangles": int(scene.n_faces),
        "outputs": list(OUTPUTS),
        "cpu_count": os.cpu_count(),
        "seconds_per_measurement": secs,
        "median_of": args.repeat,
        "baseline": args.baseline,
        "load_average_at_start": round(os.getloadavg()[0], 2),
    }
    kinds = ["renderer", "bare"] + (["baseline"] if args.baseline else [])
    prefix = {"renderer": "fps", "bare": "bare_fps", "baseline": "baseline_fps"}

    # Each measurement runs in fresh spawned processes, so that LP_NUM_THREADS (read once per
    # process) can differ between them and no process inherits another's GL state. The kinds
    # are interleaved within each repeat, so a load change on a shared machine hits them alike.
    for preset in presets:
        r: dict = {}
        for t in args.threads:
            tag = "default" if t is None else str(t)
            for n in (1, 2):
                samples: dict[str, list[float]] = {k: [] for k in kinds}
                for _ in range(args.repeat):
                    for kind in kinds:
                        path = args.baseline if kind == "baseline" else None
                        samples[kind].append(_in_subprocesses(kind, preset, secs, t, n, path))
                for kind in kinds:
                    r[f"{prefix[kind]}_{n}proc_threads_{tag}"] = float(np.median(samples[kind]))
        tags = ["default" if t is None else str(t) for t in args.threads]
        for n in (1, 2):
            best = {
                kind: max(tags, key=lambda k, kind=kind: r[f"{prefix[kind]}_{n}proc_threads_{k}"])
                for kind in kinds
            }
            for kind in kinds:
                r[f"{prefix[kind]}_{n}proc"] = r[f"{prefix[kind]}_{n}proc_threads_{best[kind]}"]
            r[f"best_threads_{n}proc"] = best["renderer"]
            # each at its best thread setting: the bare draw is not handicapped by ours
            r[f"ratio_to_bare_{n}proc"] = r[f"fps_{n}proc"] / r[f"bare_fps_{n}proc"]
            if args.baseline:
                r[f"speedup_vs_baseline_{n}proc"] = r[f"fps_{n}proc"] / r[f"baseline_fps_{n}proc"]
        r["speedup_2proc"] = r["fps_2proc"] / r["fps_1proc"]
        result[preset] = {
            k: (round(v, 3 if "ratio" in k or "speedup" in k else 1) if isinstance(v, float) else v)
            for k, v in r.items()
        }
    result["load_average_at_end"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
