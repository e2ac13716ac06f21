"""Scaled rigs for the mesh-aware bound (issue 13): the same picture as a known file under node scales.

- :func:`scaled_cesium_man`: CesiumMan in Mixamo's layout: the whole node forest under a new "Armature" root
  scaled 0.01, every node translation and translation key x100, inverse bind matrices scaled to match. World
  joint matrices become ``W_j @ diag(0.01)`` and ``W_j @ IBM_j`` is unchanged, so every vertex is where it was:
  a viewer plays it identically (checked with three.js in tests/test_mesh.py).
- :func:`rigid_scaled_scene`: a node tree in inches under a 0.0254 root ("CAD" layout, like Khronos' VC): boxes
  on a base, an arm and a hand, the arm and hand rotating (rigid node animation, no skin).

Both write a GLB and return its path. The CesiumMan copy is a changed copy of a CC-BY-4.0 asset (Cesium): keep it
out of the repository (build it in a test's tmp folder).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np

from builders.gltf import FLOAT, Builder
from kfusd.io.gltf_accessors import accessor_format, dequantize, read_accessor_raw
from kfusd.io.gltf_read import load_container
from kfusd.io.gltf_write import to_glb


def scaled_cesium_man(src: Path, dest: Path, scale: float = 0.01) -> Path:
    """Write ``src`` (a GLB whose meshes are all skinned, one buffer) with its nodes under a root scaled by
    ``scale``, translations (nodes and keys) divided by it and inverse bind matrices scaled to match."""
    container = load_container(src)
    doc = copy.deepcopy(container.doc)
    blob = bytearray(container.buffers[0] or b"")
    grow = 1.0 / scale

    def append(values: np.ndarray, acc_type: str) -> int:
        blob.extend(b"\0" * (-len(blob) % 4))
        data = np.ascontiguousarray(values, dtype="<f4").tobytes()
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        blob.extend(data)
        comps = {"VEC3": 3, "MAT4": 16}[acc_type]
        doc["accessors"].append(
            {
                "bufferView": len(doc["bufferViews"]) - 1,
                "componentType": FLOAT,
                "count": values.size // comps,
                "type": acc_type,
            }  # fmt: skip
        )
        return len(doc["accessors"]) - 1

    def decoded(index: int) -> np.ndarray:
        fmt = accessor_format(container.doc, index)
        return dequantize(read_accessor_raw(container.doc, container.buffers, index), fmt.normalized)

    for node in doc["nodes"]:
        if "translation" in node:
            node["translation"] = [float(x) * grow for x in node["translation"]]
        if "matrix" in node:
            m = list(node["matrix"])
            m[12:15] = [float(x) * grow for x in m[12:15]]
            node["matrix"] = m
    for skin in doc.get("skins") or []:
        if skin.get("inverseBindMatrices") is None:
            ibm = np.tile(np.eye(4), (len(skin["joints"]), 1, 1))
        else:
            ibm = decoded(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
        ibm = np.diag([grow, grow, grow, 1.0]) @ ibm
        skin["inverseBindMatrices"] = append(ibm.transpose(0, 2, 1).reshape(-1, 16), "MAT4")
    for anim in doc.get("animations") or []:
        scaled: dict[int, int] = {}
        for channel in anim["channels"]:
            if channel["target"].get("path") != "translation":
                continue
            s = channel["sampler"]
            if s not in scaled:
                sampler = anim["samplers"][s]
                scaled[s] = append(decoded(sampler["output"]) * grow, "VEC3")
                sampler["output"] = scaled[s]
    roots = sorted({n for scene in doc.get("scenes") or [] for n in scene.get("nodes", [])})
    doc["nodes"].append({"name": "Armature", "scale": [scale] * 3, "children": roots})
    for scene in doc.get("scenes") or []:
        scene["nodes"] = [len(doc["nodes"]) - 1]
    doc["buffers"] = [{"byteLength": len(blob)}]
    dest = Path(dest)
    dest.write_bytes(to_glb(json.loads(json.dumps(doc)), bytes(blob)))
    return dest


def _box(b: Builder, lo: list[float], hi: list[float]) -> dict:
    """A box primitive (8 corners, 12 triangles) from corner ``lo`` to ``hi``."""
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    faces = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1]]
    faces += [[2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    position = b.accessor(corners, FLOAT, "VEC3", bounds=True)
    indices = b.accessor(np.array(faces).ravel(), 5123, "SCALAR")
    return {"attributes": {"POSITION": position}, "indices": indices}


def rigid_scaled_scene(dest: Path, root_scale: float = 0.0254, keys: int = 61, seconds: float = 2.0) -> Path:
    """A scene in inches under a ``root_scale`` root: a 20 in base box, a 30 in arm and a 10 in hand box (rigid
    meshes under their nodes), the arm and hand rotating up to about 40 degrees, LINEAR keys."""
    b = Builder()
    meshes = [
        {"primitives": [_box(b, [-10, 0, -10], [10, 10, 10])]},
        {"primitives": [_box(b, [-2, 0, -2], [2, 30, 2])]},
        {"primitives": [_box(b, [-5, 0, -1], [5, 10, 1])]},
    ]
    b.doc["meshes"] = meshes
    b.doc["nodes"] = [
        {"name": "Root", "scale": [root_scale] * 3, "children": [1]},
        {"name": "Base", "translation": [0.0, 0.0, 0.0], "mesh": 0, "children": [2]},
        {"name": "Arm", "translation": [0.0, 10.0, 0.0], "mesh": 1, "children": [3]},
        {"name": "Hand", "translation": [0.0, 30.0, 0.0], "mesh": 2},
    ]
    b.doc["scenes"] = [{"nodes": [0]}]
    b.doc["scene"] = 0
    t = np.linspace(0.0, seconds, keys)
    times = b.accessor(t, FLOAT, "SCALAR", bounds=True)

    def about(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
        axis = axis / np.linalg.norm(axis)
        return np.concatenate([np.sin(angle / 2)[:, None] * axis, np.cos(angle / 2)[:, None]], axis=1)

    arm = about(np.array([0.0, 0.3, 1.0]), np.radians(40) * np.sin(2 * np.pi * t / seconds))
    hand = about(np.array([1.0, 0.0, 0.2]), np.radians(35) * np.sin(4 * np.pi * t / seconds + 0.5))
    samplers, channels = [], []
    for node, q in ((2, arm), (3, hand)):
        samplers.append({"input": times, "output": b.accessor(q, FLOAT, "VEC4"), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": "rotation"}})
    b.doc["animations"] = [{"name": "Swing", "samplers": samplers, "channels": channels}]
    return b.write(Path(dest))
