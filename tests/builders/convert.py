"""Helpers for the converter tests (no tests here): generated BVH text, and independent ways to get joint world
positions out of written files -- UsdSkel itself for USD, pygltflib plus numpy 4x4 forward kinematics for glTF --
and the Khronos validator and UsdValidation runners."""

from __future__ import annotations

import base64
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pygltflib
from pxr import Usd, UsdGeom, UsdSkel, UsdValidation
from scipy.spatial.transform import Rotation

from kfusd.interpolate import evaluate_keys
from kfusd.model import Interpolation, Kind

VALIDATE_JS = r"""
const fs = require('fs'), path = require('path');
const validator = require('gltf-validator');
(async () => {
  for (const file of process.argv.slice(2)) {
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
      uri: path.basename(file), maxIssues: 0, writeTimestamp: false,
      externalResourceFunction: (uri) => new Promise((res, rej) =>
        fs.readFile(path.resolve(path.dirname(file), decodeURIComponent(uri)),
                    (e, d) => e ? rej(e.toString()) : res(new Uint8Array(d)))),
    });
    console.log(JSON.stringify({file, issues: report.issues}));
  }
})();
"""


# ------------------------------------------------------------------------------------------------ generated BVH


def make_bvh(frames: int = 48, seed: int = 0, frame_time: str = "0.0083333") -> str:
    """A small BVH: root with 6 channels, two chains with End Sites, mixed rotation orders, smooth large motion.

    Rest height is about 25 units, so the reader guesses the CMU unit (0.05644 m)."""
    rng = np.random.default_rng(seed)
    joints = [
        # name, parent, offset, channels (None for an End Site)
        ("Hips", -1, (0.0, 10.0, 0.0), "Xposition Yposition Zposition Zrotation Xrotation Yrotation"),
        ("Spine", 0, (0.0, 3.0, 0.2), "Zrotation Yrotation Xrotation"),
        ("Neck", 1, (0.1, 5.0, -0.3), "Xrotation Yrotation Zrotation"),
        ("Neck_End", 2, (0.0, 4.0, 0.0), None),
        ("Left Leg", 0, (2.0, -1.0, 0.0), "Yrotation Zrotation Xrotation"),
        ("Knee", 4, (0.5, -6.0, 0.3), "Zrotation Xrotation Yrotation"),
        ("Knee_End", 5, (0.0, -4.0, 1.0), None),
    ]
    children: dict[int, list[int]] = {}
    for i, (_, parent, _, _) in enumerate(joints):
        children.setdefault(parent, []).append(i)
    lines = ["HIERARCHY"]

    def emit(i: int, depth: int) -> None:
        name, parent, offset, channels = joints[i]
        pad = "\t" * depth
        head = "ROOT" if parent < 0 else ("End Site" if channels is None else "JOINT")
        lines.append(f"{pad}{head} {name}" if channels is not None else f"{pad}End Site")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET {offset[0]:.5f} {offset[1]:.5f} {offset[2]:.5f}")
        if channels is not None:
            lines.append(f"{pad}\tCHANNELS {len(channels.split())} {channels}")
        for c in children.get(i, []):
            emit(c, depth + 1)
        lines.append(f"{pad}}}")

    emit(0, 0)
    t = np.arange(frames) / frames
    rows: list[list[float]] = [[] for _ in range(frames)]
    for _, _, _, channels in joints:
        if channels is None:
            continue
        for ch in channels.split():
            amp = rng.uniform(20.0, 170.0) if "rotation" in ch else rng.uniform(1.0, 40.0)
            phase = rng.uniform(0, 2 * np.pi)
            cycles = rng.integers(1, 3)
            vals = amp * np.sin(2 * np.pi * cycles * t + phase)
            for f in range(frames):
                rows[f].append(vals[f])
    lines += ["MOTION", f"Frames: {frames}", f"Frame Time: {frame_time}"]
    lines += [" ".join(f"{v:.5f}" for v in row) for row in rows]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------ USD side


def usd_joint_positions(path: Path, *, world: bool = False) -> tuple[np.ndarray, float, list[str], np.ndarray]:
    """(time codes, timeCodesPerSecond, joint tokens, positions (T,J,3) in metres) of the first Skeleton of a USD
    file, computed by UsdSkel at every time code of its animation: skeleton space, or world space."""
    stage = Usd.Stage.Open(str(path))
    skel_prim = next(p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    root = skel_prim
    while root and not root.IsA(UsdSkel.Root):
        root = root.GetParent()
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(root), Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(UsdSkel.Skeleton(skel_prim))
    assert query, f"{path}: no SkeletonQuery"
    codes = np.asarray(query.GetAnimQuery().GetJointTransformTimeSamples(), dtype=np.float64)
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    out = []
    for code in codes:
        if world:
            xf = UsdGeom.XformCache(Usd.TimeCode(code))
            m = np.asarray(query.ComputeJointWorldTransforms(xf))
        else:
            m = np.asarray(query.ComputeJointSkelTransforms(Usd.TimeCode(code)))
        out.append(m[:, 3, :3])
    tokens = [str(j) for j in query.GetJointOrder()]
    return codes, float(stage.GetTimeCodesPerSecond()), tokens, np.asarray(out) * mpu


def usd_validation_errors(path: Path) -> tuple[list[str], list[str]]:
    """(errors, other issues) from every registered UsdValidation validator, as "name: message" strings."""
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    errors, others = [], []
    for issue in context.Validate(Usd.Stage.Open(str(path))):
        text = f"{issue.GetName()}: {issue.GetMessage()}"
        (errors if issue.GetType() == UsdValidation.ValidationErrorType.Error else others).append(text)
    return errors, others


# ------------------------------------------------------------------------------------------------ glTF side

_DTYPE = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


class GltfFile:
    """A glTF file loaded with pygltflib, with numpy accessor decoding (strides, normalized ints; no sparse)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.gltf = pygltflib.GLTF2().load(str(path))
        self.buffers = [self._buffer(b.uri) for b in self.gltf.buffers]

    def _buffer(self, uri: str | None) -> bytes:
        if uri and uri.startswith("data:"):  # pygltflib only knows data:application/octet-stream
            return base64.b64decode(uri.split(";base64,", 1)[1])
        return self.gltf.get_data_from_buffer_uri(uri)

    def accessor(self, index: int) -> np.ndarray:
        acc = self.gltf.accessors[index]
        assert acc.sparse is None, "sparse accessors are not used by these tests"
        view = self.gltf.bufferViews[acc.bufferView]
        dtype = np.dtype(_DTYPE[acc.componentType]).newbyteorder("<")
        n = _COMPONENTS[acc.type]
        item = dtype.itemsize * n
        stride = view.byteStride or item
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        data = self.buffers[view.buffer]
        assert start + (acc.count - 1) * stride + item <= len(data)
        raw = np.lib.stride_tricks.as_strided(
            np.frombuffer(data, np.uint8, (acc.count - 1) * stride + item, start), (acc.count, item), (stride, 1)
        )
        values = raw.copy().view(dtype).reshape(acc.count, n).astype(np.float64)
        if acc.normalized:
            info = np.iinfo(dtype)
            values = np.maximum(values / info.max, -1.0) if info.min < 0 else values / info.max
        return values

    def rest_locals(self) -> np.ndarray:
        """Node-local rest matrices (N,4,4), column vectors."""
        out = []
        for node in self.gltf.nodes:
            if node.matrix is not None:
                out.append(np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T)
                continue
            out.append(_trs(node.translation or [0, 0, 0], node.rotation or [0, 0, 0, 1], node.scale or [1, 1, 1]))
        return np.asarray(out)

    def parents(self) -> np.ndarray:
        parents = np.full(len(self.gltf.nodes), -1)
        for i, node in enumerate(self.gltf.nodes):
            for c in node.children or []:
                parents[c] = i
        return parents

    def channels(self, animation: int = 0) -> list[tuple[int, str, str, np.ndarray, np.ndarray]]:
        """(node, path, interpolation, times, outputs (keys, ...)) per channel."""
        anim = self.gltf.animations[animation]
        out = []
        for ch in anim.channels:
            s = anim.samplers[ch.sampler]
            out.append(
                (
                    ch.target.node,
                    ch.target.path,
                    s.interpolation or "LINEAR",
                    self.accessor(s.input)[:, 0],
                    self.accessor(s.output),
                )
            )
        return out

    def world_positions(self, times: np.ndarray, animation: int = 0) -> np.ndarray:
        """World positions (T,N,3) of every node at ``times`` (seconds), with the animation played as glTF says."""
        nodes = self.gltf.nodes
        t = np.zeros((len(times), len(nodes), 3))
        r = np.zeros((len(times), len(nodes), 4))
        s = np.ones((len(times), len(nodes), 3))
        for i, node in enumerate(nodes):
            t[:, i] = node.translation or [0, 0, 0]
            r[:, i] = node.rotation or [0, 0, 0, 1]
            s[:, i] = node.scale or [1, 1, 1]
        target = {"translation": (t, Kind.TRANSLATION), "rotation": (r, Kind.ROTATION), "scale": (s, Kind.SCALE)}
        for node, path, interp, key_times, out in self.channels(animation) if self.gltf.animations else []:
            if path not in target:
                continue
            arr, kind = target[path]
            if interp == "CUBICSPLINE":
                k = out.reshape(len(key_times), 3, -1)
                v = evaluate_keys(kind, Interpolation.CUBICSPLINE, key_times, k[:, 1], times, k[:, 0], k[:, 2])
            else:
                v = evaluate_keys(kind, Interpolation(interp), key_times, out, times)
            arr[:, node] = v
        parents = self.parents()
        order = _topological(parents)
        world = np.zeros((len(times), len(nodes), 4, 4))
        local = np.zeros_like(world)
        rest = self.rest_locals()
        for i, node in enumerate(nodes):  # a node with a matrix is never animated (glTF spec)
            local[:, i] = _trs(t[:, i], r[:, i], s[:, i]) if node.matrix is None else rest[i]
        for i in order:
            world[:, i] = local[:, i] if parents[i] < 0 else world[:, parents[i]] @ local[:, i]
        return world[..., :3, 3]


def _trs(t, r, s) -> np.ndarray:
    t, r, s = np.asarray(t, float), np.asarray(r, float), np.asarray(s, float)
    m = np.zeros(t.shape[:-1] + (4, 4))
    m[..., :3, :3] = Rotation.from_quat(r.reshape(-1, 4)).as_matrix().reshape(t.shape[:-1] + (3, 3)) * s[..., None, :]
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


def _topological(parents: np.ndarray) -> list[int]:
    order, seen = [], set()

    def visit(i: int) -> None:
        if i in seen:
            return
        if parents[i] >= 0:
            visit(int(parents[i]))
        seen.add(i)
        order.append(i)

    for i in range(len(parents)):
        visit(i)
    return order


def validate_gltf(node_modules: Path, files: list[Path], tmp: Path) -> dict[str, dict]:
    """Khronos validator issues per file (keys: numErrors, numWarnings, numInfos, numHints, messages)."""
    script = tmp / "kfusd_validate.js"
    script.write_text(VALIDATE_JS)
    proc = subprocess.run(
        ["node", str(script), *map(str, files)],
        capture_output=True,
        text=True,
        env={**os.environ, "NODE_PATH": str(node_modules)},
        check=True,
        timeout=300,
    )
    reports = [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]
    return {Path(r["file"]).name: r["issues"] for r in reports}


def describe(issues: dict) -> str:
    return "; ".join(f"{m['code']} {m.get('pointer', '')}: {m['message']}" for m in issues["messages"][:8])
