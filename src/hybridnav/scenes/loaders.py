"""Scene files: our own labelled ``.glb`` + sidecar, and scan meshes a user owns.

Our format is a plain glTF 2.0 binary that any viewer opens, next to a JSON sidecar
(``NAME.scene.json``) that carries what glTF has no place for: semantic classes, sensor
materials, the scene's metadata and the exact face order. In the ``.glb`` there is one
node/mesh per (class, material, texture) group, named e.g. ``wall__matte`` or
``floor__textured_floor__t0`` so a viewer lists the parts by name. All meshes share one
vertex buffer (POSITION float32, COLOR_0 as normalised uint8 RGBA, TEXCOORD_0 float32),
each group has its own index buffer, and textures are PNG images with REPEAT wrapping.
The round trip ``load_scene(save_scene(s))`` restores every array exactly: vertex order
and values, face order, colours, uvs and texture pixels.

Scans (``.glb``/``.gltf``/``.obj``/``.ply``) are read through trimesh: every triangle
geometry of the file with its node transform applied, concatenated into one Scene whose
faces are class UNKNOWN and material MATTE. Coordinates are assumed to be metres. glTF is
y-up by its specification; ``.obj``/``.ply`` scans are often z-up: pass ``up="z"`` to
rotate (x, y, z) -> (x, z, -y). If a loaded floor stands vertical, the up axis is wrong.

UV convention of `Scene` (glTF's): u to the right, v downwards, (0, 0) is the top-left
corner of ``textures[i]``, i.e. of row 0; textures repeat outside [0, 1]. A renderer
that uploads ``textures[i]`` row 0 first (OpenGL's t = 0) samples it at (u, v) directly.
trimesh's own convention (v up) is converted on loading.
"""

from __future__ import annotations

import io
import json
import os
import struct
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hybridnav.scenes.scene import Material, Scene, SceneMeta, SemanticClass

SCENE_EXTENSIONS = (".glb", ".gltf", ".obj", ".ply")
SIDECAR_SUFFIX = ".scene.json"
FORMAT_NAME = "hybridnav-scene"
FORMAT_VERSION = 1
# Vertex colour given to scan faces that carry no colour or texture.
NEUTRAL_GREY = (160, 160, 160)

_UP_ROTATIONS = {
    "y": np.eye(3),
    # z-up to y-up: x stays x, z becomes y, y becomes -z (a proper rotation, det +1).
    "z": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
}

# glTF constants
_GLB_MAGIC = 0x46546C67  # b"glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_COMPONENT_DTYPES = {
    5120: np.int8,
    5121: np.uint8,
    5122: np.int16,
    5123: np.uint16,
    5125: np.uint32,
    5126: np.float32,
}
_TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_REPEAT, _LINEAR, _LINEAR_MIPMAP_LINEAR = 10497, 9729, 9987
_GLASS_ALPHA = 0.35


class SceneFileError(ValueError):
    """A scene file could not be read or written; the message names it and says what to do."""


class SceneFileWarning(UserWarning):
    """A scene file loaded, but not all of it as the file meant (textures left out)."""


# Image formats a glTF may hold that PIL (and so trimesh) cannot decode: HM3D's textures
# are KTX2 with Basis Universal compression (the KHR_texture_basisu extension).
_UNDECODABLE_MIME = ("image/ktx2", "image/ktx", "image/basis")
_UNDECODABLE_SUFFIX = (".ktx2", ".ktx", ".basis")


def _undecodable_images(p: Path, ext: str) -> int:
    """How many of a glTF's images are in a format this loader cannot decode (0 for other
    formats, and for files too broken to tell: the loader reports those itself)."""
    try:
        if ext == ".glb":
            gltf, _ = _read_glb(p)
        elif ext == ".gltf":
            gltf = json.loads(p.read_text(encoding="utf-8"))
        else:
            return 0
    except (SceneFileError, OSError, UnicodeDecodeError, json.JSONDecodeError):
        return 0
    images = gltf.get("images") if isinstance(gltf, dict) else None
    if not isinstance(images, list):
        return 0
    bad = 0
    for im in images:
        if not isinstance(im, dict):
            continue
        mime = str(im.get("mimeType", "")).lower()
        uri = str(im.get("uri", "")).lower()
        if mime in _UNDECODABLE_MIME or uri.endswith(_UNDECODABLE_SUFFIX):
            bad += 1
    return bad


def sidecar_path(glb_path: str | Path) -> Path:
    """The sidecar that labels ``glb_path``: ``foo.glb`` -> ``foo.scene.json``."""
    p = Path(glb_path)
    return p.with_name(p.stem + SIDECAR_SUFFIX)


# ------------------------------------------------------------------------------------
# saving
# ------------------------------------------------------------------------------------
def save_scene(scene: Scene, path: str | Path) -> Path:
    """Write ``scene`` as ``NAME.glb`` plus its sidecar; returns the ``.glb`` path.

    A path without suffix gets ``.glb``. Both files are written to temporary files in
    the same folder first and moved into place with `os.replace`, so a crash never
    leaves a half-written scene behind.
    """
    p = Path(path)
    if p.suffix == "":
        p = p.with_suffix(".glb")
    if p.suffix.lower() != ".glb":
        raise SceneFileError(
            f"{p}: save_scene writes a .glb file (plus a {SIDECAR_SUFFIX} sidecar); "
            "give a path ending in .glb"
        )
    if not p.parent.is_dir():
        raise SceneFileError(f"{p}: folder {p.parent} does not exist; create it first")
    try:
        scene.validate()
    except ValueError as e:
        raise SceneFileError(f"{p}: refusing to save an invalid scene: {e}") from None

    groups, group_of_face = _face_groups(scene)
    glb = _encode_glb(scene, groups, group_of_face, sidecar_path(p).name)
    sidecar = _sidecar_dict(scene, p, groups, group_of_face)
    try:
        text = _format_sidecar(sidecar)
    except TypeError as e:
        raise SceneFileError(
            f"{p}: scene.meta.extra must hold JSON values (numbers, strings, lists, dicts): {e}"
        ) from None
    atomic_write(p, glb)
    atomic_write(sidecar_path(p), text.encode("utf-8"))
    return p


def _face_groups(scene: Scene) -> tuple[list[tuple[int, int, int]], np.ndarray]:
    """Distinct (class, material, texture) triples in order of first appearance, and
    the group index of every face."""
    keys = np.stack(
        [
            scene.face_class.astype(np.int64),
            scene.face_material.astype(np.int64),
            scene.face_texture.astype(np.int64),
        ],
        axis=1,
    )
    uniq, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # groups numbered by first appearance: deterministic, readable
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    groups = [tuple(int(x) for x in uniq[i]) for i in order]
    return groups, rank[inverse.reshape(-1)]


def _group_name(cls: int, mat: int, tex: int) -> str:
    name = f"{SemanticClass(cls).name.lower()}__{Material(mat).name.lower()}"
    return name if tex < 0 else f"{name}__t{tex}"


def _runs(values: np.ndarray) -> list[list[int]]:
    """Run-length encoding [[value, count], ...] of a 1-D integer array."""
    starts = np.flatnonzero(np.r_[True, values[1:] != values[:-1]])
    counts = np.diff(np.r_[starts, len(values)])
    return [[int(values[s]), int(c)] for s, c in zip(starts, counts, strict=True)]


def _sidecar_dict(
    scene: Scene, glb: Path, groups: list[tuple[int, int, int]], group_of_face: np.ndarray
) -> dict[str, Any]:
    m = scene.meta
    counts = np.bincount(group_of_face, minlength=len(groups))
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "glb": glb.name,
        "meta": {
            "name": m.name,
            "seed": m.seed,
            "split": m.split,
            "source": m.source,
            "extra": m.extra,
        },
        "units": "metres, y up",
        "bounds": scene.bounds.astype(float).tolist(),
        "n_vertices": len(scene.vertices),
        "n_faces": scene.n_faces,
        "has_uv": scene.uv is not None,
        "textures": [list(t.shape[:2]) for t in scene.textures],
        # id -> name tables, so a file stays readable if the enums grow
        "classes": [c.name.lower() for c in SemanticClass],
        "materials": [mt.name.lower() for mt in Material],
        "groups": [
            {
                "name": _group_name(c, mt, t),
                "class": c,
                "material": mt,
                "texture": t,
                "faces": int(n),
            }
            for (c, mt, t), n in zip(groups, counts, strict=True)
        ],
        # face i of the scene is the next unused face of group runs[k][0]
        "face_order": _runs(group_of_face),
        "class_area_m2": scene.class_histogram(),
    }


def _format_sidecar(d: dict[str, Any]) -> str:
    """One top-level key per line (groups one per line): diffable and readable, yet
    compact for long run lists."""

    def dump(v: Any) -> str:
        return json.dumps(v, default=_json_default)

    lines = []
    for k, v in d.items():
        if k == "groups":
            body = ",\n".join(f"  {dump(g)}" for g in v)
            lines.append(f" {dump(k)}: [\n{body}\n ]")
        else:
            lines.append(f" {dump(k)}: {dump(v)}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# Read once at import: mkstemp creates 0600 files, saved scenes should get the usual mode.
_FILE_MODE = 0o666 & ~_current_umask()


def atomic_write(path: Path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file beside it: a kill never leaves half a
    file, and a failure leaves no temporary behind."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class _BinWriter:
    """Accumulates the glTF BIN chunk, its bufferViews and accessors."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.size = 0
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def view(self, data: bytes, target: int | None = None) -> int:
        pad = (-self.size) % 4
        if pad:
            self.chunks.append(b"\0" * pad)
            self.size += pad
        v: dict[str, Any] = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            v["target"] = target
        self.chunks.append(data)
        self.size += len(data)
        self.views.append(v)
        return len(self.views) - 1

    def accessor(
        self, arr: np.ndarray, ctype: int, gtype: str, target: int, normalized: bool = False
    ) -> int:
        arr = np.ascontiguousarray(arr, dtype=_COMPONENT_DTYPES[ctype])
        acc: dict[str, Any] = {
            "bufferView": self.view(arr.tobytes(), target),
            "componentType": ctype,
            "count": len(arr),
            "type": gtype,
        }
        if normalized:
            acc["normalized"] = True
        if gtype == "VEC3" and ctype == _FLOAT:  # required for POSITION
            acc["min"] = arr.min(axis=0).astype(float).tolist()
            acc["max"] = arr.max(axis=0).astype(float).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _encode_glb(
    scene: Scene, groups: list[tuple[int, int, int]], group_of_face: np.ndarray, sidecar: str
) -> bytes:
    w = _BinWriter()
    attributes = {
        "POSITION": w.accessor(scene.vertices, _FLOAT, "VEC3", _ARRAY_BUFFER),
        "COLOR_0": w.accessor(
            np.column_stack([scene.vertex_colors, np.full(len(scene.vertices), 255, np.uint8)]),
            _UBYTE,
            "VEC4",
            _ARRAY_BUFFER,
            normalized=True,
        ),
    }
    if scene.uv is not None:
        attributes["TEXCOORD_0"] = w.accessor(scene.uv, _FLOAT, "VEC2", _ARRAY_BUFFER)

    images = []
    for tex in scene.textures:
        buf = io.BytesIO()
        _pil_image(tex).save(buf, format="PNG")
        images.append({"bufferView": w.view(buf.getvalue()), "mimeType": "image/png"})

    materials: list[dict[str, Any]] = []
    material_index: dict[tuple[int, int], int] = {}
    meshes, nodes = [], []
    for gi, (cls, mat, tex) in enumerate(groups):
        if (mat, tex) not in material_index:
            material_index[(mat, tex)] = len(materials)
            materials.append(_gltf_material(mat, tex))
        faces = scene.faces[group_of_face == gi]
        name = _group_name(cls, mat, tex)
        prim = {
            "attributes": attributes,
            "indices": w.accessor(faces.reshape(-1), _UINT, "SCALAR", _ELEMENT_ARRAY_BUFFER),
            "material": material_index[(mat, tex)],
            "mode": 4,
        }
        meshes.append({"name": name, "primitives": [prim]})
        nodes.append({"name": name, "mesh": gi})

    gltf: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": "hybridnav"},
        "extras": {"hybridnav_sidecar": sidecar},
        "scene": 0,
        "scenes": [{"name": scene.meta.name, "nodes": list(range(len(nodes)))}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": materials,
        "accessors": w.accessors,
        "bufferViews": w.views,
        "buffers": [{"byteLength": 0}],
    }
    if images:
        gltf["images"] = images
        gltf["samplers"] = [
            {
                "magFilter": _LINEAR,
                "minFilter": _LINEAR_MIPMAP_LINEAR,
                "wrapS": _REPEAT,
                "wrapT": _REPEAT,
            }
        ]
        gltf["textures"] = [{"sampler": 0, "source": i} for i in range(len(images))]
    binary = b"".join(w.chunks)
    binary += b"\0" * ((-len(binary)) % 4)
    gltf["buffers"][0]["byteLength"] = len(binary)
    js = json.dumps(gltf, separators=(",", ":")).encode("utf-8")
    js += b" " * ((-len(js)) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return b"".join(
        [
            struct.pack("<III", _GLB_MAGIC, 2, total),
            struct.pack("<II", len(js), _CHUNK_JSON),
            js,
            struct.pack("<II", len(binary), _CHUNK_BIN),
            binary,
        ]
    )


def _gltf_material(mat: int, tex: int) -> dict[str, Any]:
    """A viewer-friendly glTF material: vertex colours times the texture; glass blended."""
    glass = mat == Material.GLASS
    pbr: dict[str, Any] = {
        "baseColorFactor": [1.0, 1.0, 1.0, _GLASS_ALPHA if glass else 1.0],
        "metallicFactor": 0.0,
        "roughnessFactor": 0.1 if glass else 1.0,
    }
    if tex >= 0:
        pbr["baseColorTexture"] = {"index": tex}
    out: dict[str, Any] = {
        "name": _group_name(0, mat, tex).split("__", 1)[1],
        "pbrMetallicRoughness": pbr,
        "doubleSided": True,
    }
    if glass:
        out["alphaMode"] = "BLEND"
    return out


def _pil_image(arr: np.ndarray):  # noqa: ANN202 - PIL is imported lazily
    from PIL import Image

    return Image.fromarray(np.ascontiguousarray(arr[..., :3], dtype=np.uint8), mode="RGB")


# ------------------------------------------------------------------------------------
# loading
# ------------------------------------------------------------------------------------
def load_scene(path: str | Path, up: str = "y", name: str | None = None) -> Scene:
    """Read a scene file or a scan mesh into a `Scene` (metres, y up).

    A ``.glb`` with a sidecar next to it (see `sidecar_path`) is one of ours and comes
    back exactly as saved. Any other supported file is read as an unlabelled scan
    (class UNKNOWN, material MATTE; colours and textures kept). ``up`` names the file's
    up axis ("y" or "z"; applied to our own files too, which are saved y-up); ``name``
    overrides the scene name (default: the sidecar's or the file's stem). Every failure
    raises `SceneFileError` naming the file and what to do.
    """
    p = Path(path)
    if up not in _UP_ROTATIONS:
        raise SceneFileError(f"{p}: up={up!r} is not an axis; use up='y' or up='z'")
    if not p.exists():
        raise SceneFileError(
            f"{p}: no such file; expected a scene or scan mesh ({', '.join(SCENE_EXTENSIONS)})"
        )
    if not p.is_file():
        raise SceneFileError(f"{p}: is not a file; give the path of a mesh file")
    ext = p.suffix.lower()
    if ext not in SCENE_EXTENSIONS:
        raise SceneFileError(
            f"{p}: unsupported extension {p.suffix!r}; supported: {', '.join(SCENE_EXTENSIONS)}"
        )
    side = sidecar_path(p)
    if ext == ".glb" and side.is_file():
        scene = _load_own(p, side)
    else:
        scene = _load_scan(p, ext, up)
    if up != "y":
        scene.vertices = (scene.vertices.astype(np.float64) @ _UP_ROTATIONS[up].T).astype(
            np.float32
        )
    if name is not None:
        scene.meta.name = name
    return scene


# -- our own format --------------------------------------------------------------------
def _load_own(p: Path, side: Path) -> Scene:
    redo = f"re-save the scene, or delete {side.name} to load {p.name} as an unlabelled scan"
    try:
        info = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SceneFileError(
            f"{side}: sidecar of {p.name} is not valid JSON ({e}); {redo}"
        ) from None
    if not isinstance(info, dict) or info.get("format") != FORMAT_NAME:
        raise SceneFileError(f"{side}: not a {FORMAT_NAME} sidecar of {p.name}; {redo}")
    version = info.get("version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise SceneFileError(
            f"{side}: the sidecar of {p.name} has format version {version!r}, this "
            f"hybridnav reads up to {FORMAT_VERSION}; upgrade hybridnav"
        )
    try:
        return _decode_own(p, info)
    except SceneFileError:
        raise
    except (KeyError, TypeError, IndexError, ValueError) as e:
        raise SceneFileError(
            f"{p}: the glb or its sidecar {side.name} lacks or garbles an entry ({e!r}); {redo}"
        ) from None


def _decode_own(p: Path, info: dict[str, Any]) -> Scene:
    side = sidecar_path(p)
    mismatch = f"{side.name} does not match {p.name} (was one of them replaced?): "
    gltf, binary = _read_glb(p)
    class_names = info["classes"]
    material_names = info["materials"]
    node_mesh = {n.get("name"): n.get("mesh") for n in gltf.get("nodes", []) if "mesh" in n}
    if any(k in n for n in gltf.get("nodes", []) for k in ("matrix", "translation", "rotation")):
        # we write none; a tool that re-saved the file may have moved parts around
        raise SceneFileError(
            f"{p}: has node transforms, so it was re-saved by another tool; re-save it "
            f"with save_scene, or delete {side.name} to load it as an unlabelled scan"
        )

    # Vertex attribute sets, keyed by their POSITION accessor; ours share one set.
    attr_sets: dict[int, tuple[int, dict[str, Any]]] = {}
    verts, cols, uvs = [], [], []
    n_vert = 0
    group_faces, group_labels = [], []
    for g in info["groups"]:
        gname = g["name"]
        if gname not in node_mesh:
            raise SceneFileError(f"{p}: {mismatch}no node named {gname!r} in the glb")
        prims = gltf["meshes"][node_mesh[gname]]["primitives"]
        faces_g = []
        for prim in prims:
            if prim.get("mode", 4) != 4 or "indices" not in prim:
                raise SceneFileError(f"{p}: mesh {gname!r} is not an indexed triangle list")
            attrs = prim["attributes"]
            key = attrs["POSITION"]
            if key not in attr_sets:
                pos = _accessor(gltf, binary, key, p)
                attr_sets[key] = (n_vert, attrs)
                verts.append(pos.astype(np.float32).reshape(-1, 3))
                cols.append(_colors(gltf, binary, attrs, len(pos), p))
                uvs.append(
                    _accessor(gltf, binary, attrs["TEXCOORD_0"], p).astype(np.float32)
                    if "TEXCOORD_0" in attrs
                    else None
                )
                n_vert += len(pos)
            offset = attr_sets[key][0]
            idx = _accessor(gltf, binary, prim["indices"], p).astype(np.int64).reshape(-1)
            if len(idx) % 3:
                raise SceneFileError(f"{p}: mesh {gname!r} has an index count not divisible by 3")
            faces_g.append(idx.reshape(-1, 3) + offset)
        faces_g = np.concatenate(faces_g) if faces_g else np.zeros((0, 3), np.int64)
        if len(faces_g) != g["faces"]:
            raise SceneFileError(
                f"{p}: {mismatch}group {gname!r} has {len(faces_g)} faces in the glb, "
                f"{g['faces']} in the sidecar"
            )
        group_faces.append(faces_g)
        group_labels.append(
            (
                _enum_by_name(SemanticClass, class_names, g["class"], side),
                _enum_by_name(Material, material_names, g["material"], side),
                int(g["texture"]),
            )
        )

    n_faces = sum(len(f) for f in group_faces)
    if n_faces != info["n_faces"] or n_vert != info["n_vertices"]:
        raise SceneFileError(
            f"{p}: {mismatch}glb has {n_vert} vertices / {n_faces} faces, sidecar says "
            f"{info['n_vertices']} / {info['n_faces']}"
        )

    # Put faces back in the saved order.
    runs = info["face_order"]
    seq = np.repeat(
        np.array([r[0] for r in runs], np.int64), np.array([r[1] for r in runs], np.int64)
    )
    if len(seq) != n_faces or (len(seq) and (seq.min() < 0 or seq.max() >= len(group_faces))):
        raise SceneFileError(f"{p}: {mismatch}face_order does not cover the groups' faces")
    counts = np.bincount(seq, minlength=len(group_faces))
    if not np.array_equal(counts, [len(f) for f in group_faces]):
        raise SceneFileError(f"{p}: {mismatch}face_order disagrees with the group face counts")
    order = np.argsort(seq, kind="stable")  # order[k]: scene position of k-th grouped face
    faces = np.empty((n_faces, 3), np.int64)
    labels = np.empty((n_faces, 3), np.int64)
    faces[order] = np.concatenate(group_faces)
    labels[order] = np.repeat(np.array(group_labels, np.int64), counts, axis=0)

    has_uv = bool(info["has_uv"])
    uv = None
    if has_uv:
        uv = np.concatenate(
            [
                u if u is not None else np.zeros((len(v), 2), np.float32)
                for u, v in zip(uvs, verts, strict=True)
            ]
        )
    textures = _images(gltf, binary, p)
    if len(textures) != len(info["textures"]):
        raise SceneFileError(
            f"{p}: {mismatch}glb has {len(textures)} images, sidecar lists {len(info['textures'])}"
        )
    m = info["meta"]
    meta = SceneMeta(
        name=m["name"],
        seed=m.get("seed"),
        split=m.get("split"),
        source=m.get("source", "procedural"),
        extra=dict(m.get("extra") or {}),
    )
    try:
        return Scene(
            vertices=np.concatenate(verts),
            faces=faces,
            face_class=labels[:, 0],
            face_material=labels[:, 1],
            vertex_colors=np.concatenate(cols),
            meta=meta,
            uv=uv,
            textures=textures,
            face_texture=labels[:, 2],
        )
    except ValueError as e:
        raise SceneFileError(f"{p}: the file holds an invalid scene: {e}") from None


def _enum_by_name(enum: type, names: list[str], idx: int, side: Path) -> int:
    """Map a file id to the current enum id through the file's id -> name table."""
    name = str(names[int(idx)]).upper()
    if name not in enum.__members__:
        raise SceneFileError(
            f"{side}: the sidecar of {side.name.removesuffix(SIDECAR_SUFFIX)}.glb uses "
            f"{enum.__name__} {name.lower()!r}, unknown to this hybridnav; upgrade hybridnav"
        )
    return int(enum[name])


def _read_glb(p: Path) -> tuple[dict[str, Any], bytes]:
    data = p.read_bytes()
    bad = f"{p}: not a valid glTF binary (.glb)"
    if len(data) < 20:
        raise SceneFileError(f"{bad}: only {len(data)} bytes; the file is truncated")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != _GLB_MAGIC or version != 2:
        raise SceneFileError(f"{bad}: wrong header; re-export it as glTF 2.0 binary")
    if length > len(data):
        raise SceneFileError(f"{bad}: header says {length} bytes, file has {len(data)}; truncated")
    gltf, binary, pos = None, b"", 12
    while pos + 8 <= length:
        clen, ctype = struct.unpack_from("<II", data, pos)
        chunk = data[pos + 8 : pos + 8 + clen]
        if len(chunk) != clen:
            raise SceneFileError(f"{bad}: a chunk runs past the end; the file is truncated")
        if ctype == _CHUNK_JSON and gltf is None:
            try:
                gltf = json.loads(chunk.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as e:
                raise SceneFileError(f"{bad}: its JSON chunk is corrupt ({e})") from None
        elif ctype == _CHUNK_BIN and not binary:
            binary = chunk
        pos += 8 + clen
    if not isinstance(gltf, dict):
        raise SceneFileError(f"{bad}: no JSON chunk")
    return gltf, binary


def _accessor(gltf: dict[str, Any], binary: bytes, index: int, p: Path) -> np.ndarray:
    """An accessor's data as an (count, n) or (count,) array of its component type."""
    acc = gltf["accessors"][index]
    if "sparse" in acc or "bufferView" not in acc:
        raise SceneFileError(f"{p}: sparse or empty accessors are not supported; re-export it")
    view = gltf["bufferViews"][acc["bufferView"]]
    if view.get("buffer", 0) != 0:
        raise SceneFileError(f"{p}: refers to an external buffer; export a self-contained .glb")
    dtype = np.dtype(_COMPONENT_DTYPES[acc["componentType"]]).newbyteorder("<")
    n = _TYPE_SIZES[acc["type"]]
    count = int(acc["count"])
    item = dtype.itemsize * n
    stride = int(view.get("byteStride", item)) or item
    start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
    end = start + stride * (count - 1) + item if count else start
    if end > int(view.get("byteOffset", 0)) + int(view["byteLength"]) or end > len(binary):
        raise SceneFileError(f"{p}: accessor {index} runs past its buffer; the file is truncated")
    raw = np.frombuffer(binary, np.uint8, count=end - start, offset=start) if count else None
    if raw is None:
        return np.zeros((0, n) if n > 1 else (0,), dtype)
    if stride == item:
        arr = raw.view(dtype)
    else:
        rows = np.lib.stride_tricks.as_strided(raw, shape=(count, item), strides=(stride, 1))
        arr = np.ascontiguousarray(rows).view(dtype)
    arr = arr.reshape(count, n) if n > 1 else arr.reshape(count)
    return arr.copy()


def _colors(
    gltf: dict[str, Any], binary: bytes, attrs: dict[str, Any], nv: int, p: Path
) -> np.ndarray:
    if "COLOR_0" not in attrs:
        return np.full((nv, 3), 255, np.uint8)
    c = _accessor(gltf, binary, attrs["COLOR_0"], p)[:, :3]
    if c.dtype == np.uint8:
        return c
    if c.dtype == np.uint16:
        return np.round(c / 257.0).astype(np.uint8)
    return np.round(np.clip(c, 0.0, 1.0) * 255.0).astype(np.uint8)


def _images(gltf: dict[str, Any], binary: bytes, p: Path) -> list[np.ndarray]:
    from PIL import Image, UnidentifiedImageError

    out = []
    for i, img in enumerate(gltf.get("images", [])):
        if "bufferView" not in img:
            raise SceneFileError(
                f"{p}: image {i} is an external file; export a self-contained .glb"
            )
        view = gltf["bufferViews"][img["bufferView"]]
        start = int(view.get("byteOffset", 0))
        data = binary[start : start + int(view["byteLength"])]
        try:
            with Image.open(io.BytesIO(data)) as im:
                out.append(np.asarray(im.convert("RGB"), dtype=np.uint8).copy())
        except (UnidentifiedImageError, OSError) as e:
            raise SceneFileError(f"{p}: image {i} is corrupt ({e}); the file is damaged") from None
    return out


# -- scans through trimesh ---------------------------------------------------------------
def _load_scan(p: Path, ext: str, up: str) -> Scene:
    import trimesh

    try:
        loaded = trimesh.load(str(p), force="scene", process=False)
    except FileNotFoundError as e:  # a .gltf's or .obj's companion file
        raise SceneFileError(
            f"{p}: a file it refers to is missing ({e}); keep its buffers, images and "
            "materials next to it, or export a self-contained .glb"
        ) from None
    except Exception as e:  # trimesh raises many kinds (ValueError, KeyError, JSON, zip...)
        raise SceneFileError(
            f"{p}: could not read it as {ext} ({type(e).__name__}: {e}); the file is corrupt "
            f"or truncated: re-export it from the source tool"
        ) from None

    undecodable = _undecodable_images(p, ext)
    if undecodable:
        import warnings

        warnings.warn(SceneFileWarning(
            f"{p}: {undecodable} of its textures are KTX2/Basis (KHR_texture_basisu, as in "
            "HM3D), which cannot be decoded here; those surfaces render in their vertex or "
            "material colours (grey where they have none). Re-export with PNG/JPEG "
            "textures (e.g. gltf-transform ktxdecompress) for RGB that looks like the scan"
        ), stacklevel=3)  # fmt: skip
    verts, faces, cols, uvs, ftex = [], [], [], [], []
    textures: list[np.ndarray] = []
    tex_ids: dict[int, int] = {}
    skipped = 0
    n = 0
    for node in loaded.graph.nodes_geometry:
        transform, geom_name = loaded.graph[node]
        geom = loaded.geometry[geom_name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            skipped += 1
            continue
        v, f, c, uv, image = _geometry_arrays(geom)
        t = np.asarray(transform, np.float64)
        v = v @ t[:3, :3].T + t[:3, 3]
        if np.linalg.det(t[:3, :3]) < 0:  # a mirroring node flips the winding
            f = f[:, ::-1]
        tex = -1
        if image is not None:
            key = id(image)
            if key not in tex_ids:
                tex_ids[key] = len(textures)
                textures.append(np.asarray(image.convert("RGB"), dtype=np.uint8).copy())
            tex = tex_ids[key]
        verts.append(v)
        faces.append(f + n)
        cols.append(c)
        uvs.append(uv)
        ftex.append(np.full(len(f), tex, np.int16))
        n += len(v)

    if not faces:
        raise SceneFileError(
            f"{p}: contains no triangles (empty, not a mesh, or points and lines only); "
            "give a triangle mesh of the scene"
        )
    vertices32 = np.concatenate(verts).astype(np.float32)
    if not np.all(np.isfinite(vertices32)):  # NaN, or too large for float32
        bad = int((~np.isfinite(vertices32)).any(axis=1).sum())
        raise SceneFileError(
            f"{p}: {bad} vertices are NaN or infinite; repair or re-export the mesh"
        )
    face_arr = np.concatenate(faces)
    face_tex = np.concatenate(ftex)
    tri = vertices32[face_arr].astype(np.float64)
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = area2 > 0.0
    if not keep.any():
        raise SceneFileError(
            f"{p}: all {len(face_arr)} faces have zero area (degenerate mesh); "
            "check the export settings (units, scale)"
        )
    face_arr, face_tex = face_arr[keep], face_tex[keep]
    used, inverse = np.unique(face_arr, return_inverse=True)
    has_tex = bool((face_tex >= 0).any())
    meta = SceneMeta(
        name=p.stem,
        source=str(p),
        extra={
            "format": ext.lstrip("."),
            "up": up,
            "units": "metres (assumed)",
            "dropped_degenerate_faces": int((~keep).sum()),
            "dropped_unreferenced_vertices": int(len(vertices32) - len(used)),
            "skipped_geometries": skipped,
        },
    )
    try:
        return Scene(
            vertices=vertices32[used],
            faces=inverse.reshape(-1, 3),
            face_class=np.full(len(face_arr), int(SemanticClass.UNKNOWN), np.uint8),
            face_material=np.full(len(face_arr), int(Material.MATTE), np.uint8),
            vertex_colors=np.concatenate(cols)[used],
            meta=meta,
            uv=np.concatenate(uvs)[used] if has_tex else None,
            textures=textures,
            face_texture=face_tex,
        )
    except ValueError as e:
        raise SceneFileError(f"{p}: the mesh is not a valid scene: {e}") from None


def _geometry_arrays(geom: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, Any]:
    """Vertices (float64), faces, uint8 RGB vertex colours, uv in our convention (zeros
    where there is none) and the base colour image (PIL) or None of one trimesh mesh."""
    v = np.asarray(geom.vertices, np.float64)
    f = np.asarray(geom.faces, np.int64)
    nv = len(v)
    uv = np.zeros((nv, 2), np.float32)
    vis = geom.visual
    kind = getattr(vis, "kind", None)
    if kind == "texture":
        mat = vis.material
        image = getattr(mat, "baseColorTexture", None)
        if image is None:
            image = getattr(mat, "image", None)
        base = _material_color(mat)
        col = np.tile(base, (nv, 1))
        extra = getattr(vis, "vertex_attributes", {}) or {}
        vc = extra.get("color") if hasattr(extra, "get") else None
        if vc is not None and len(vc) == nv:
            col = (col.astype(np.uint16) * np.asarray(vc)[:, :3].astype(np.uint16) // 255).astype(
                np.uint8
            )
        if image is not None and vis.uv is not None and len(vis.uv) == nv:
            tuv = np.asarray(vis.uv, np.float64)
            # trimesh: v up from the image's bottom row; ours (glTF): v down from row 0
            uv = np.column_stack([tuv[:, 0], 1.0 - tuv[:, 1]]).astype(np.float32)
            return v, f, col, uv, image
        return v, f, col, uv, None
    if kind == "vertex":
        return v, f, np.asarray(vis.vertex_colors)[:, :3].astype(np.uint8), uv, None
    if kind == "face":
        # unshare vertices so every face keeps its exact colour
        fc = np.asarray(vis.face_colors)[:, :3].astype(np.uint8)
        return (
            v[f].reshape(-1, 3),
            np.arange(3 * len(f)).reshape(-1, 3),
            np.repeat(fc, 3, axis=0),
            np.zeros((3 * len(f), 2), np.float32),
            None,
        )
    return v, f, np.tile(np.array(NEUTRAL_GREY, np.uint8), (nv, 1)), uv, None


def _material_color(mat: Any) -> np.ndarray:
    """RGB uint8 base colour of a trimesh material (glTF baseColorFactor / MTL Kd)."""
    for attr in ("baseColorFactor", "diffuse", "main_color"):
        c = getattr(mat, attr, None)
        if c is not None:
            c = np.asarray(c)
            if c.dtype.kind == "f":
                c = np.round(np.clip(c, 0, 1) * 255)
            return c[:3].astype(np.uint8)
    return np.array([255, 255, 255], np.uint8)
