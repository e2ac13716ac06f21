"""Build small glTF 2.0 test assets in numpy: a builder, the GLB container, rotation rigs, and one scene covering
every animation encoding.

The test modules build their glb files here (:class:`Builder`, :func:`glb_bytes`, :func:`rotation_rig`), not by
hand: chunk headers, padding and buffer views are written once.

The scene (:func:`build_scene`) has five nodes listed child-before-parent, a matrix node, a mesh with two morph
targets and a material, and two animations:

- "Main": float LINEAR rotation, STEP translation, CUBICSPLINE scale, SHORT-normalized rotation (these three
  share one input accessor), weights with a sparse output accessor, CUBICSPLINE rotation.
- "Second": BYTE-normalized rotation, UNSIGNED_BYTE-normalized weights, UNSIGNED_SHORT-normalized rotation and a
  KHR_animation_pointer channel on the material colour.

:class:`Expected` records what a correct decoder must return for each channel.
"""

from __future__ import annotations

import base64
import json
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BYTE, UNSIGNED_BYTE, SHORT, UNSIGNED_SHORT, UNSIGNED_INT, FLOAT = 5120, 5121, 5122, 5123, 5125, 5126
_DTYPE = {BYTE: "<i1", UNSIGNED_BYTE: "<u1", SHORT: "<i2", UNSIGNED_SHORT: "<u2", UNSIGNED_INT: "<u4", FLOAT: "<f4"}


KEPT_EXTRAS = {"kept": [1, "two", {"three": 3.5}]}
"""The document-level ``extras`` a :class:`Builder` writes by default (tests check that outputs keep them)."""


def glb_bytes(doc: dict, blob: bytes | None) -> bytes:
    """A GLB container (glTF 2.0 binary) of ``doc`` and ``blob``: ``buffers`` is set to one buffer of the blob's
    length unless ``doc`` has it; the JSON chunk is padded with spaces and the BIN chunk with zeros to 4 bytes.
    ``blob`` None: a JSON chunk alone (no BIN chunk, ``buffers`` as ``doc`` has it)."""
    doc = json.loads(json.dumps(doc))
    if blob is not None:
        doc.setdefault("buffers", [{"byteLength": len(blob)}])
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text
    if blob is not None:
        data = bytes(blob) + b"\0" * (-len(blob) % 4)
        body += struct.pack("<II", len(data), 0x004E4942) + data
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


class Builder:
    """A glTF document (dict) and one binary buffer, built up accessor by accessor.

    ``extras``: the document's ``extras`` (default :data:`KEPT_EXTRAS`; None writes none)."""

    def __init__(self, extras: dict | None = KEPT_EXTRAS) -> None:
        self.doc: dict = {
            "asset": {"version": "2.0", "generator": "kfusd test builder", "copyright": "CC0 kfusd tests"},
        }
        if extras is not None:
            self.doc["extras"] = json.loads(json.dumps(extras))
        self.bin = bytearray()

    def view(self, data: bytes, **fields: object) -> int:
        """Append ``data`` (4-byte aligned) as a new bufferView; returns its index."""
        self.bin.extend(b"\0" * (-len(self.bin) % 4))
        views = self.doc.setdefault("bufferViews", [])
        views.append({"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data), **fields})
        self.bin.extend(data)
        return len(views) - 1

    def accessor(
        self,
        values: np.ndarray,
        component_type: int = FLOAT,
        type: str = "SCALAR",
        *,
        normalized: bool = False,
        bounds: bool = False,
        view: int | None = None,
        byte_offset: int = 0,
        **fields: object,
    ) -> int:
        """Append an accessor holding ``values`` (already in the stored dtype's range); a new bufferView unless
        ``view`` is given (then the bytes must already be there at ``byte_offset``)."""
        arr = np.asarray(values).astype(_DTYPE[component_type])
        if view is None:
            view = self.view(arr.tobytes())
        acc: dict = {"bufferView": view, "componentType": component_type, "count": 0, "type": type}
        if byte_offset:
            acc["byteOffset"] = byte_offset
        if normalized:
            acc["normalized"] = True
        comps = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[type]
        acc["count"] = arr.size // comps
        if bounds:
            flat = arr.reshape(-1, comps)
            acc["min"] = [float(x) for x in flat.min(axis=0)]
            acc["max"] = [float(x) for x in flat.max(axis=0)]
        acc.update(fields)
        accessors = self.doc.setdefault("accessors", [])
        accessors.append(acc)
        return len(accessors) - 1

    def glb(self) -> bytes:
        """The document and its buffer as a GLB (:func:`glb_bytes`)."""
        return glb_bytes({**self.doc, "buffers": [{"byteLength": len(self.bin)}]}, self.bin)

    def write(self, path: Path, mode: str = "glb") -> Path:
        """Write as "glb", "gltf" (+ <stem>.bin), "data-octet" or "data-gltf-buffer" (.gltf with a data URI)."""
        path = Path(path)
        if mode == "glb":
            path.write_bytes(self.glb())
            return path
        doc = json.loads(json.dumps(self.doc))
        if mode == "gltf":
            path.with_suffix(".bin").write_bytes(bytes(self.bin))
            uri = path.with_suffix(".bin").name
        else:
            mime = {"data-octet": "application/octet-stream", "data-gltf-buffer": "application/gltf-buffer"}[mode]
            uri = f"data:{mime};base64," + base64.b64encode(bytes(self.bin)).decode()
        doc["buffers"] = [{"uri": uri, "byteLength": len(self.bin)}]
        path.write_text(json.dumps(doc, indent=1))
        return path


def x_rotations(angles: np.ndarray) -> np.ndarray:
    """Unit quaternions (n,4) float32, xyzw, turning ``angles`` (radians) about the x axis."""
    a = np.asarray(angles, dtype=np.float64)
    q = np.zeros((len(a), 4), "<f4")
    q[:, 0], q[:, 3] = np.sin(a / 2), np.cos(a / 2)
    return q


def chain_parents(depth: int) -> list[int]:
    """Parents of a ``depth``-deep chain: node i's parent is i - 1; node 0 is the scene root."""
    return list(range(-1, depth - 1))


def rotation_rig(
    names: list[str],
    parents: list[int],
    samplers: list[tuple[np.ndarray, list[int]]],
    *,
    offsets: float | list[float] = 0.02,
    skin: bool = False,
    animation: str = "anim",
    fps: float = 24.0,
) -> Builder:
    """A node hierarchy animated by rotations about x, as a :class:`Builder` (no document ``extras``).

    ``names``/``parents``: one node each (parent -1: a scene root; any order of the indices). ``offsets``: each
    node's translation along y in file units (one figure for all nodes; 0 writes no translation). ``samplers``:
    (angles in radians, one per frame, the nodes it rotates); every sampler shares one time accessor of
    ``len(angles)`` frames at ``fps``, and each has its own output. ``skin``: one skin of every node.
    """
    b = Builder(extras=None)
    d = b.doc
    heights = [offsets] * len(names) if isinstance(offsets, (int, float)) else list(offsets)
    nodes: list[dict] = [{"name": name} for name in names]
    for i, (node, height) in enumerate(zip(nodes, heights, strict=True)):
        if height:
            node["translation"] = [0.0, float(height), 0.0]
        children = [c for c, p in enumerate(parents) if p == i]
        if children:
            node["children"] = children
    d["scene"] = 0
    d["scenes"] = [{"nodes": [i for i, p in enumerate(parents) if p < 0]}]
    d["nodes"] = nodes
    if skin:
        d["skins"] = [{"joints": list(range(len(names)))}]
    frames = len(samplers[0][0])
    times = b.accessor((np.arange(frames) / fps).astype("<f4"), bounds=True)
    gltf_samplers, channels = [], []
    for angles, targets in samplers:
        assert len(angles) == frames, "every sampler shares one time accessor"
        gltf_samplers.append({"input": times, "output": b.accessor(x_rotations(angles), type="VEC4")})
        channels += [{"sampler": len(gltf_samplers) - 1, "target": {"node": n, "path": "rotation"}} for n in targets]
    d["animations"] = [{"name": animation, "samplers": gltf_samplers, "channels": channels}]
    return b


def one_sampler_per_channel(path: Path, amplitudes: list[float], keys: int, frequency: float) -> Path:
    """A root with one child node per entry of ``amplitudes``, each with its own translation channel and its own
    sampler (as glTF exporters write them; all samplers share one input accessor of ``keys`` times over 1 s):
    child ``i`` rests at x = 0.1 i m and moves in y by ``amplitudes[i] * sin(frequency * t + i)`` (m). So each
    channel is its own key-sharing group (the report's listing caps, qa D6)."""
    count = len(amplitudes)
    b = Builder()
    b.doc["nodes"] = [{"name": "root", "children": list(range(1, count + 1))}] + [
        {"name": f"n{i}", "translation": [i * 0.1, 0, 0]} for i in range(count)
    ]
    b.doc.update(scenes=[{"nodes": [0]}], scene=0)
    t = np.linspace(0, 1, keys).astype(np.float32)
    ti = b.accessor(t, FLOAT, bounds=True)
    samplers, channels = [], []
    for i, amp in enumerate(amplitudes):
        v = np.stack([i * 0.1 + 0 * t, amp * np.sin(frequency * t + i), 0 * t], 1).astype(np.float32)
        samplers.append({"input": ti, "output": b.accessor(v.reshape(-1), FLOAT, "VEC3")})
        channels.append({"sampler": i, "target": {"node": i + 1, "path": "translation"}})
    b.doc["animations"] = [{"name": "many", "samplers": samplers, "channels": channels}]
    return b.write(path)


def _rotations(n: int, seed: int, positive: bool = False) -> np.ndarray:
    """Smooth unit quaternions (n,4), xyzw, from a random axis sweep."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = 0.3 + 1.2 * t + 0.2 * np.sin(5 * t)
    q = np.concatenate([np.sin(angle / 2)[:, None] * axis, np.cos(angle / 2)[:, None]], axis=1)
    if positive:
        q = np.abs(q)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q


@dataclass
class Expected:
    """What the reader must return for one channel (values exactly as dequantized and normalized)."""

    clip: str
    channel: int
    node: int
    path: str
    interpolation: str
    times: np.ndarray
    values: np.ndarray
    in_tangents: np.ndarray | None = None
    out_tangents: np.ndarray | None = None
    storage: str = "float32"


def _dequant(raw: np.ndarray, ctype: int) -> np.ndarray:
    if ctype == FLOAT:
        return raw.astype(np.float32).astype(np.float64)
    info = np.iinfo(np.dtype(_DTYPE[ctype]))
    f = raw.astype(np.float64) / info.max
    return np.maximum(f, -1.0) if info.min < 0 else f


def _unit(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _quantize(values: np.ndarray, ctype: int) -> np.ndarray:
    if ctype == FLOAT:
        return values.astype(np.float32)
    info = np.iinfo(np.dtype(_DTYPE[ctype]))
    return np.round(values * info.max).astype(_DTYPE[ctype])


NODE_NAMES = ["hand", "root", "arm", "morph", "prop"]
"""Node order in the file; hand (0) is a child of arm (2), listed first to exercise the reordering."""


def build_scene() -> tuple[Builder, list[Expected]]:
    """The test scene described in the module docstring, and the decoded data each channel must give."""
    b = Builder()
    d = b.doc
    prop_matrix = np.eye(4)
    prop_matrix[:3, :3] = np.diag([2.0, 2.0, 2.0]) @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=float)
    prop_matrix[:3, 3] = [0.0, 0.25, 0.0]
    d["scene"] = 0
    d["scenes"] = [{"nodes": [1]}]
    d["nodes"] = [
        {"name": "hand", "translation": [0.5, 0.0, 0.0], "children": [4]},
        {"name": "root", "translation": [0.0, 1.0, 0.0], "children": [2, 3]},
        {"name": "arm", "translation": [0.0, 0.0, 1.0], "rotation": [0.0, 0.0, 0.0, 1.0], "children": [0]},
        {"name": "morph", "translation": [1.0, 0.0, 0.0], "mesh": 0},
        {"name": "prop", "matrix": [float(x) for x in prop_matrix.T.reshape(-1)], "extras": {"note": "matrix"}},
    ]
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32)
    target1 = np.array([[0, 0, 0.5], [0, 0, 0], [0, 0, 0]], dtype=np.float32)
    target2 = np.array([[0, 0, 0], [0, 0, 0.5], [0, 0, 0.25]], dtype=np.float32)
    pos = b.accessor(positions, FLOAT, "VEC3", bounds=True, name="positions")
    t1 = b.accessor(target1, FLOAT, "VEC3", bounds=True)
    t2 = b.accessor(target2, FLOAT, "VEC3", bounds=True)
    d["materials"] = [{"name": "paint", "pbrMetallicRoughness": {"baseColorFactor": [1.0, 0.5, 0.25, 1.0]}}]
    d["meshes"] = [
        {
            "name": "tri",
            "primitives": [
                {"attributes": {"POSITION": pos}, "targets": [{"POSITION": t1}, {"POSITION": t2}], "material": 0}
            ],
            "weights": [0.0, 0.0],
        }
    ]
    d["extensionsUsed"] = ["KHR_animation_pointer"]
    expected: list[Expected] = []

    # ---- animation "Main"
    ta = np.linspace(0.0, 1.0, 11).astype(np.float32)
    tb = np.array([0.0, 0.2, 0.45, 0.7, 1.0, 1.25], dtype=np.float32)
    tc = np.linspace(0.0, 0.7, 8).astype(np.float32)
    in_a = b.accessor(ta, bounds=True)
    in_b = b.accessor(tb, bounds=True)
    in_c = b.accessor(tc, bounds=True)
    samplers, channels = [], []

    def channel(node: int, path: str, sampler: dict) -> None:
        samplers.append(sampler)
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path}})

    # s0: float LINEAR rotation on arm
    rot = _rotations(11, 1).astype(np.float32)
    channel(2, "rotation", {"input": in_a, "output": b.accessor(rot, FLOAT, "VEC4")})
    expected.append(Expected("Main", 0, 2, "rotation", "LINEAR", ta, _unit(rot.astype(np.float64))))
    # s1: STEP translation on root
    tr = np.stack([np.sin(ta), np.cos(ta), ta * 0.5], axis=1).astype(np.float32)
    channel(1, "translation", {"input": in_a, "output": b.accessor(tr, FLOAT, "VEC3"), "interpolation": "STEP"})
    expected.append(Expected("Main", 1, 1, "translation", "STEP", ta, tr.astype(np.float64)))
    # s2: CUBICSPLINE scale on hand (in-tangent, value, out-tangent per key)
    sv = (1.0 + 0.5 * np.stack([np.sin(3 * tb), np.cos(2 * tb), tb], axis=1)).astype(np.float32)
    sa = (0.4 * np.stack([np.cos(tb), -np.sin(tb), np.ones_like(tb)], axis=1)).astype(np.float32)
    sb = (sa * 0.8).astype(np.float32)
    sa[0] = 0.0
    sb[-1] = 0.0
    cubic = np.stack([sa, sv, sb], axis=1)
    channel(0, "scale", {"input": in_b, "output": b.accessor(cubic, FLOAT, "VEC3"), "interpolation": "CUBICSPLINE"})
    expected.append(Expected("Main", 2, 0, "scale", "CUBICSPLINE", tb, *map(np.float64, (sv, sa, sb))))
    # s3: SHORT-normalized rotation on hand
    q16 = _quantize(_rotations(11, 2), SHORT)
    channel(0, "rotation", {"input": in_a, "output": b.accessor(q16, SHORT, "VEC4", normalized=True)})
    expected.append(Expected("Main", 3, 0, "rotation", "LINEAR", ta, _unit(_dequant(q16, SHORT)), storage="int16n"))
    # s4: weights with a sparse output accessor (2 targets x 8 keys, elements 3, 7 and 12 overridden)
    w = np.stack([tc / 0.7, 1.0 - tc / 0.7], axis=1).astype(np.float32)
    idx = np.array([3, 7, 12], dtype=np.uint16)
    over = np.array([0.9, 0.1, 0.33], dtype=np.float32)
    out_w = b.accessor(w.reshape(-1), FLOAT, "SCALAR")
    b.doc["accessors"][out_w]["sparse"] = {
        "count": 3,
        "indices": {"bufferView": b.view(idx.tobytes()), "componentType": UNSIGNED_SHORT},
        "values": {"bufferView": b.view(over.tobytes())},
    }
    w_expected = w.reshape(-1).copy()
    w_expected[idx] = over
    channel(3, "weights", {"input": in_c, "output": out_w})
    expected.append(Expected("Main", 4, 3, "weights", "LINEAR", tc, w_expected.reshape(8, 2).astype(np.float64)))
    # s5: CUBICSPLINE rotation on morph
    qv = _rotations(6, 3).astype(np.float32)
    qa = (0.1 * _rotations(6, 4)).astype(np.float32)
    qb = (0.1 * _rotations(6, 5)).astype(np.float32)
    qa[0] = 0.0
    qb[-1] = 0.0
    cubic_q = np.stack([qa, qv, qb], axis=1)
    channel(
        3, "rotation", {"input": in_b, "output": b.accessor(cubic_q, FLOAT, "VEC4"), "interpolation": "CUBICSPLINE"}
    )
    expected.append(
        Expected("Main", 5, 3, "rotation", "CUBICSPLINE", tb, _unit(np.float64(qv)), np.float64(qa), np.float64(qb))
    )
    d["animations"] = [{"name": "Main", "samplers": samplers, "channels": channels, "extras": {"take": 1}}]

    # ---- animation "Second"
    td = np.linspace(0.5, 2.0, 16).astype(np.float32)
    in_d = b.accessor(td, bounds=True)
    samplers, channels = [], []
    q8 = _quantize(_rotations(16, 6), BYTE)
    channel(2, "rotation", {"input": in_d, "output": b.accessor(q8, BYTE, "VEC4", normalized=True)})
    expected.append(Expected("Second", 0, 2, "rotation", "LINEAR", td, _unit(_dequant(q8, BYTE)), storage="int8n"))
    wu8 = _quantize(np.stack([np.linspace(0, 1, 16), np.linspace(1, 0, 16) ** 2], axis=1), UNSIGNED_BYTE)
    channel(3, "weights", {"input": in_d, "output": b.accessor(wu8.reshape(-1), UNSIGNED_BYTE, normalized=True)})
    expected.append(Expected("Second", 1, 3, "weights", "LINEAR", td, _dequant(wu8, UNSIGNED_BYTE), storage="uint8n"))
    qu16 = _quantize(_rotations(16, 7, positive=True), UNSIGNED_SHORT)
    channel(0, "rotation", {"input": in_d, "output": b.accessor(qu16, UNSIGNED_SHORT, "VEC4", normalized=True)})
    expected.append(
        Expected("Second", 2, 0, "rotation", "LINEAR", td, _unit(_dequant(qu16, UNSIGNED_SHORT)), storage="uint16n")
    )
    colour = np.stack([td / 2, 1 - td / 2, np.full_like(td, 0.5), np.ones_like(td)], axis=1).astype(np.float32)
    samplers.append({"input": in_d, "output": b.accessor(colour, FLOAT, "VEC4")})
    pointer = {"KHR_animation_pointer": {"pointer": "/materials/0/pbrMetallicRoughness/baseColorFactor"}}
    channels.append({"sampler": len(samplers) - 1, "target": {"path": "pointer", "extensions": pointer}})
    d["animations"].append({"name": "Second", "samplers": samplers, "channels": channels})
    return b, expected


VALIDATE = Path(__file__).resolve().parents[1] / "node" / "validate.mjs"
"""The Khronos validator's node driver."""

CORPUS_FILES = [
    "AnimatedMorphCube.glb",
    "AnimatedMorphCube_Quantized/AnimatedMorphCube.gltf",
    "BoxAnimated.glb",
    "CesiumMan.glb",
    "Fox.glb",
    "InterpolationTest.glb",
    "MorphStressTest.glb",
    "RecursiveSkeletons.glb",
    "RiggedFigure.glb",
    "RiggedSimple.glb",
    "SimpleSkin.gltf",
    "derived/CesiumMan_int16_rotations.glb",
    "derived/MorphStressTest_sparse.glb",
]


def validate(node_modules: Path, files: list[Path]) -> dict[str, dict]:
    """Khronos validator reports by file path (one node process for all files)."""
    proc = subprocess.run(
        ["node", str(VALIDATE), str(node_modules), *map(str, files)], capture_output=True, text=True, timeout=300
    )
    reports = {}
    for line in proc.stdout.splitlines():
        report = json.loads(line)
        reports[report["file"]] = report
    assert len(reports) == len(files), proc.stderr
    return reports
