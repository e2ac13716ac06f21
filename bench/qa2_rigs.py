"""QA (session 7): build the synthetic skinned rigs the qa2 findings were found on, one .glb per variant.

    python bench/qa2_rigs.py OUT_DIR [VARIANT ...]      # all variants when none is named

Every rig is a chain of joints skinning a ribbon mesh (4 vertices per joint, each weighted to its joint and its
parent), one LINEAR animation (smooth rotations with a little noise on every joint, the root translating), built
in numpy with tests/builders/gltf.Builder. The variants put one thing a real pipeline meets on top of it: a
non-uniform or mirrored scale above the skeleton, kilometre or micrometre units, a 120-deep chain, 48 morph
targets (dense or sparse), KHR_mesh_quantization positions with BYTE-normalized rotation keys, CUBICSPLINE or
STEP keys, two animations sharing nodes and accessors, extras and unknown extensions on animation objects, an
EXT_mesh_gpu_instancing accessor, skin weights that do not sum to 1, eight influences per vertex, an animated
skinned-mesh node. Every file is CC0 (made here).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from builders.gltf import BYTE, FLOAT, SHORT, UNSIGNED_BYTE, UNSIGNED_SHORT, Builder  # noqa: E402


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        -1,
    )


def _matrix(t: np.ndarray, q: np.ndarray, s: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = r * np.asarray(s)[None, :]
    m[:3, 3] = t
    return m


def _rotations(rng: np.random.Generator, frames: int, times: np.ndarray, amplitude: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = amplitude * np.sin(times * rng.uniform(2, 5) + rng.uniform(0, 6)) + 0.004 * rng.normal(size=frames)
    q = np.concatenate([axis[None, :] * np.sin(angle / 2)[:, None], np.cos(angle / 2)[:, None]], 1)
    return q.astype("<f4")


def skinned_rig(
    *,
    joints: int = 6,
    frames: int = 61,
    fps: float = 30.0,
    unit: float = 1.0,
    root_scale: tuple[float, float, float] = (1.0, 1.0, 1.0),
    root_rotation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
    morph_targets: int = 0,
    sparse_targets: bool = False,
    quantized: bool = False,
    rotation_type: int = FLOAT,
    interpolation: str = "LINEAR",
    second_animation: bool = False,
    extras_everywhere: bool = False,
    instancing: bool = False,
    weight_sum: float = 1.0,
    eight_influences: bool = False,
    animate_mesh_node: bool = False,
    amplitude: float = 0.5,
    smooth_tangents: bool = False,
    mesh_node_trs: dict | None = None,
    ribbon_m: float = 0.05,
    scale_joint: int | None = None,
    seed: int = 0,
) -> Builder:
    """The rig described in the module docstring, as a Builder (write it with ``.write(path)``). Lengths in metres
    times ``unit`` (bones 0.3 m, ribbon 0.1 m wide)."""
    rng = np.random.default_rng(seed)
    b = Builder()
    d = b.doc
    bone = 0.3 * unit
    # node 0: Root (scene root, carries root_scale/rotation); 1..joints: the chain; joints+1: the skinned mesh node.
    chain = list(range(1, joints + 1))
    mesh_node = joints + 1
    nodes: list[dict] = [{"name": "Root", "children": [1, mesh_node]}]
    if root_scale != (1.0, 1.0, 1.0):
        nodes[0]["scale"] = list(root_scale)
    if root_rotation != (0.0, 0.0, 0.0, 1.0):
        nodes[0]["rotation"] = list(root_rotation)
    for k, n in enumerate(chain):
        node = {"name": f"J{k}", "translation": [0.0, bone if k else 1.0 * unit, 0.0]}
        if n < joints:
            node["children"] = [n + 1]
        nodes.append(node)
    nodes.append({"name": "Body", "mesh": 0, "skin": 0, **(mesh_node_trs or {})})
    d["nodes"] = nodes
    d["scene"] = 0
    d["scenes"] = [{"nodes": [0]}]

    # Rest world matrices of the joints relative to Root (Root's own transform cancels in IBM = inv(J) @ Root).
    rest = []
    m = np.eye(4)
    for k in range(joints):
        m = m @ _matrix(np.array(nodes[k + 1]["translation"]), np.array([0, 0, 0, 1.0]), np.ones(3))
        rest.append(m.copy())
    ibm = np.stack([np.linalg.inv(r) for r in rest]).astype("<f4")
    # glTF stores matrices column-major.
    ibm_acc = b.accessor(np.transpose(ibm, (0, 2, 1)).reshape(-1), type="MAT4")

    # Ribbon mesh: 4 vertices around each joint's origin.
    pos, jnt, wgt, idx = [], [], [], []
    w_half = ribbon_m * unit
    for k in range(joints):
        o = rest[k][:3, 3]
        for dx, dz in ((-w_half, -w_half), (w_half, -w_half), (w_half, w_half), (-w_half, w_half)):
            pos.append(o + [dx, 0.0, dz])
            parent = max(k - 1, 0)
            jnt.append([k, parent, 0, 0])
            wgt.append([0.7 * weight_sum, 0.3 * weight_sum, 0.0, 0.0] if k else [weight_sum, 0.0, 0.0, 0.0])
    for k in range(joints - 1):
        for a in range(4):
            p0, p1 = 4 * k + a, 4 * k + (a + 1) % 4
            idx += [p0, p1, p1 + 4, p0, p1 + 4, p0 + 4]
    pos_a = np.array(pos, "<f4")
    attributes: dict = {}
    if quantized:
        scale_q = np.abs(pos_a).max() / 32767.0
        q = np.round(pos_a / scale_q).astype("<i2")
        q4 = np.concatenate([q, np.zeros((len(q), 1), "<i2")], 1)  # 8-byte aligned VEC3 SHORT: stride 8
        view = b.view(q4.tobytes(), byteStride=8, target=34962)
        attributes["POSITION"] = b.accessor(
            q4[:, :3], SHORT, "VEC3", view=view, min=q.min(0).tolist(), max=q.max(0).tolist()
        )
        # the dequantization scale goes into the inverse bind matrices (a skinned mesh node's own scale is ignored)
        comp = np.diag([scale_q, scale_q, scale_q, 1.0])
        ibm = np.stack([np.linalg.inv(r) @ comp for r in rest]).astype("<f4")
        b.doc["skins_ibm"] = b.accessor(np.transpose(ibm, (0, 2, 1)).reshape(-1), type="MAT4")
        d.setdefault("extensionsUsed", []).append("KHR_mesh_quantization")
        d.setdefault("extensionsRequired", []).append("KHR_mesh_quantization")
    else:
        attributes["POSITION"] = b.accessor(pos_a, FLOAT, "VEC3", bounds=True)
    attributes["JOINTS_0"] = b.accessor(np.array(jnt, "<u1"), UNSIGNED_BYTE, "VEC4")
    attributes["WEIGHTS_0"] = b.accessor(np.array(wgt, "<f4"), FLOAT, "VEC4")
    if eight_influences:
        # the second set moves weight to the grandparent: the first set then sums to 0.6 (three.js reads 4 only)
        w0 = np.array(wgt, "<f4") * 0.6
        w1 = np.zeros_like(w0)
        w1[:, 0] = 0.4
        attributes["WEIGHTS_0"] = b.accessor(w0, FLOAT, "VEC4")
        j1 = np.zeros((len(jnt), 4), "<u1")
        j1[:, 0] = [max(k // 4 - 2, 0) for k in range(len(jnt))]
        attributes["JOINTS_1"] = b.accessor(j1, UNSIGNED_BYTE, "VEC4")
        attributes["WEIGHTS_1"] = b.accessor(w1, FLOAT, "VEC4")
    prim: dict = {"attributes": attributes, "indices": b.accessor(np.array(idx, "<u2"), UNSIGNED_SHORT)}
    mesh: dict = {"name": "Ribbon", "primitives": [prim]}
    if morph_targets:
        targets = []
        for _t in range(morph_targets):
            delta = np.zeros_like(pos_a)
            v = np.sort(rng.choice(len(pos_a), size=3, replace=False))
            delta[v] = rng.normal(size=(3, 3)) * 0.02 * unit
            if quantized:
                delta = np.round(delta / (np.abs(pos_a).max() / 32767.0)).astype("<f4")
            if sparse_targets:
                base = b.accessor(np.zeros_like(delta), FLOAT, "VEC3", bounds=True)
                sparse_idx = b.view(v.astype("<u2").tobytes())
                sparse_val = b.view(delta[v].astype("<f4").tobytes())
                acc = b.doc["accessors"][base]
                acc["sparse"] = {
                    "count": 3,
                    "indices": {"bufferView": sparse_idx, "componentType": UNSIGNED_SHORT},
                    "values": {"bufferView": sparse_val},
                }
                acc["min"] = delta.astype("<f4").min(0).astype(float).tolist()
                acc["max"] = delta.astype("<f4").max(0).astype(float).tolist()
                targets.append({"POSITION": base})
            else:
                targets.append({"POSITION": b.accessor(delta.astype("<f4"), FLOAT, "VEC3", bounds=True)})
        prim["targets"] = targets
        mesh["weights"] = [0.0] * morph_targets
    d["meshes"] = [mesh]
    d["skins"] = [{"joints": chain, "inverseBindMatrices": d.pop("skins_ibm", ibm_acc), "skeleton": 1}]

    times_f = np.arange(frames) / fps
    cubic = interpolation == "CUBICSPLINE"
    times = b.accessor(times_f.astype("<f4"), bounds=True)

    def with_tangents(v: np.ndarray) -> np.ndarray:
        """CUBICSPLINE output (in-tangent, value, out-tangent per key): zero tangents, or the curve's derivative
        per second (as Blender exports)."""
        tangents = np.gradient(v, times_f, axis=0) if smooth_tangents else np.zeros_like(v)
        return np.stack([tangents, v, tangents], 1).reshape(-1, v.shape[1])

    def rot_output(q: np.ndarray) -> int:
        if cubic:
            q = with_tangents(q)
        if rotation_type == FLOAT:
            return b.accessor(q.astype("<f4"), FLOAT, "VEC4")
        top = {BYTE: 127, SHORT: 32767}[rotation_type]
        return b.accessor(np.round(q * top), rotation_type, "VEC4", normalized=True)

    samplers, channels = [], []
    for n in chain:
        q = _rotations(rng, frames, times_f, amplitude)
        samplers.append({"input": times, "output": rot_output(q), "interpolation": interpolation})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": n, "path": "rotation"}})
    tr = np.stack([0.2 * np.sin(times_f), 1.0 + 0.05 * np.cos(3 * times_f), 0.1 * times_f], 1) * unit
    if cubic:
        tr = with_tangents(tr)
    samplers.append(
        {"input": times, "output": b.accessor(tr.astype("<f4"), FLOAT, "VEC3"), "interpolation": interpolation}
    )
    channels.append({"sampler": len(samplers) - 1, "target": {"node": 1, "path": "translation"}})
    if morph_targets:
        w = np.clip(0.5 + 0.5 * np.sin(times_f[:, None] * (1 + np.arange(morph_targets))[None, :] * 0.7), 0, 1)
        if cubic:
            w = with_tangents(w)
        samplers.append(
            {"input": times, "output": b.accessor(w.reshape(-1).astype("<f4")), "interpolation": interpolation}
        )
        channels.append({"sampler": len(samplers) - 1, "target": {"node": mesh_node, "path": "weights"}})
    if scale_joint is not None:
        # squash and stretch: an animated non-uniform scale on one joint, so that its rotated children shear
        sc = np.stack([1 + 0.3 * np.sin(2 * times_f), 1 - 0.2 * np.cos(3 * times_f), 1 + 0.1 * np.sin(times_f)], 1)
        if cubic:
            sc = with_tangents(sc)
        samplers.append(
            {"input": times, "output": b.accessor(sc.astype("<f4"), FLOAT, "VEC3"), "interpolation": interpolation}
        )
        channels.append({"sampler": len(samplers) - 1, "target": {"node": chain[scale_joint], "path": "scale"}})
    if animate_mesh_node:
        samplers.append(
            {"input": times, "output": b.accessor(tr.astype("<f4") * 3, FLOAT, "VEC3"), "interpolation": interpolation}
        )
        channels.append({"sampler": len(samplers) - 1, "target": {"node": mesh_node, "path": "translation"}})
    anim: dict = {"name": "Move", "samplers": samplers, "channels": channels}
    if extras_everywhere:
        anim["extras"] = {"take": 3, "tags": ["hero"]}
        anim["extensions"] = {"EXT_qa_unknown": {"layer": "upper"}}
        samplers[0]["extras"] = {"sampler_note": "keep me"}
        channels[0]["extras"] = {"channel_note": "keep me too"}
        channels[1]["target"]["extras"] = {"target_note": 1}
        d.setdefault("extensionsUsed", []).append("EXT_qa_unknown")
    d["animations"] = [anim]
    if second_animation:
        # A second clip on the same nodes: shares the time accessor and the first rotation output accessor.
        q2 = [_rotations(rng, frames, times_f, amplitude * 0.5) for _ in chain[1:]]
        s2 = [{"input": times, "output": samplers[0]["output"], "interpolation": interpolation}]
        c2 = [{"sampler": 0, "target": {"node": chain[0], "path": "rotation"}}]
        for k, q in enumerate(q2):
            s2.append({"input": times, "output": rot_output(q), "interpolation": interpolation})
            c2.append({"sampler": len(s2) - 1, "target": {"node": chain[k + 1], "path": "rotation"}})
        d["animations"].append({"name": "Idle", "samplers": s2, "channels": c2})
    if instancing:
        # An extra node with EXT_mesh_gpu_instancing: its TRANSLATION accessor is referenced only by the extension.
        offsets = np.array([[0, 0, 0], [2 * unit, 0, 0], [0, 0, 2 * unit]], "<f4")
        inst = b.accessor(offsets, FLOAT, "VEC3", bounds=True)
        box = {"POSITION": b.accessor(pos_a[:4], FLOAT, "VEC3", bounds=True)}
        d["meshes"].append({"name": "Marker", "primitives": [{"attributes": box, "mode": 0}]})
        d["nodes"].append(
            {
                "name": "Markers",
                "mesh": 1,
                "extensions": {"EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": inst}}},
            }
        )
        d["scenes"][0]["nodes"].append(len(d["nodes"]) - 1)
        d.setdefault("extensionsUsed", []).append("EXT_mesh_gpu_instancing")
    return b


def write_two_buffers(b: Builder, path: Path) -> Path:
    """Write ``b`` as ``path`` (.gltf) with two external buffers, as some exporters do: mesh.bin (everything but
    the animation) and anim.bin (the animation samplers' views), beside it."""
    d = json.loads(json.dumps(b.doc))
    blob = bytes(b.bin)
    anim_views = {
        d["accessors"][s[k]]["bufferView"]
        for a in d.get("animations", [])
        for s in a["samplers"]
        for k in ("input", "output")
    }
    bufs = [bytearray(), bytearray()]
    for i, v in enumerate(d["bufferViews"]):
        which = 1 if i in anim_views else 0
        data = blob[v["byteOffset"] : v["byteOffset"] + v["byteLength"]]
        bufs[which].extend(b"\0" * (-len(bufs[which]) % 4))
        v["buffer"], v["byteOffset"] = which, len(bufs[which])
        bufs[which].extend(data)
    names = ["mesh.bin", "anim.bin"]
    for name, data in zip(names, bufs, strict=True):
        (path.parent / name).write_bytes(bytes(data))
    d["buffers"] = [{"uri": n, "byteLength": len(x)} for n, x in zip(names, bufs, strict=True)]
    path.write_text(json.dumps(d, indent=1))
    return path


def reorder_vertices(b: Builder, seed: int = 1) -> Builder:
    """``b`` with the vertices of its first mesh primitive in another order (POSITION, JOINTS_0, WEIGHTS_0 and
    morph targets permuted, the indices remapped), as gltf-transform's meshopt (reorder) and gltfpack write them:
    the same mesh, each vertex under another index. Tightly packed float/ubyte/ushort accessors only (this
    module's rigs)."""
    d = b.doc
    prim = d["meshes"][0]["primitives"][0]
    count = d["accessors"][prim["attributes"]["POSITION"]]["count"]
    perm = np.random.default_rng(seed).permutation(count)  # new vertex k is old vertex perm[k]
    sizes = {5126: 4, 5121: 1, 5123: 2, 5122: 2}
    comps = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}

    def permute(index: int) -> None:
        acc = d["accessors"][index]
        view = d["bufferViews"][acc["bufferView"]]
        width = sizes[acc["componentType"]] * comps[acc["type"]]
        stride = view.get("byteStride", width)
        start = view["byteOffset"] + acc.get("byteOffset", 0)
        rows = [bytes(b.bin[start + k * stride : start + k * stride + stride]) for k in range(count)]
        b.bin[start : start + stride * count] = b"".join(rows[i] for i in perm)

    for name in prim["attributes"].values():
        permute(name)
    for target in prim.get("targets", []):
        for index in target.values():
            if "sparse" not in d["accessors"][index]:
                permute(index)
    inverse = np.argsort(perm)
    acc = d["accessors"][prim["indices"]]
    view = d["bufferViews"][acc["bufferView"]]
    start = view["byteOffset"] + acc.get("byteOffset", 0)
    idx = np.frombuffer(bytes(b.bin[start : start + 2 * acc["count"]]), "<u2")
    b.bin[start : start + 2 * acc["count"]] = inverse[idx].astype("<u2").tobytes()
    return b


def rigid_head(quantized: bool) -> Builder:
    """A rigid 0.2 m quad on a mesh node under an animated "Head" joint (a nod, 31 frames). ``quantized``: the
    positions as normalized SHORT (KHR_mesh_quantization) with the dequantization folded into the mesh node's
    translation and scale, as gltf-transform's quantize writes it: the same mesh in the world."""
    b = Builder()
    d = b.doc
    pos = np.array([[-0.1, 0, 0], [0.1, 0, 0], [0.1, 0.2, 0], [-0.1, 0.2, 0]], float)
    mesh_node: dict = {"name": "HeadMesh", "translation": [0.0, 0.05, 0.0], "mesh": 0}
    if quantized:
        lo, hi = pos.min(0), pos.max(0)
        scale = float((hi - lo).max() / 2)
        offset = (hi + lo) / 2
        q = np.round((pos - offset) / scale * 32767).astype("<i2")
        q4 = np.concatenate([q, np.zeros((4, 1), "<i2")], 1)
        view = b.view(q4.tobytes(), byteStride=8, target=34962)
        positions = b.accessor(
            q4[:, :3], SHORT, "VEC3", view=view, normalized=True, min=q.min(0).tolist(), max=q.max(0).tolist()
        )
        mesh_node["translation"] = [float(offset[0]), 0.05 + float(offset[1]), float(offset[2])]
        mesh_node["scale"] = [scale] * 3
        d["extensionsUsed"] = ["KHR_mesh_quantization"]
        d["extensionsRequired"] = ["KHR_mesh_quantization"]
    else:
        positions = b.accessor(pos.astype("<f4"), FLOAT, "VEC3", bounds=True)
    indices = b.accessor(np.array([0, 1, 2, 0, 2, 3], "<u2"), UNSIGNED_SHORT)
    d["meshes"] = [{"primitives": [{"attributes": {"POSITION": positions}, "indices": indices}]}]
    d["nodes"] = [
        {"name": "Neck", "translation": [0.0, 1.5, 0.0], "children": [1]},
        {"name": "Head", "translation": [0.0, 0.1, 0.0], "children": [2]},
        mesh_node,
    ]
    d["scenes"] = [{"nodes": [0]}]
    d["scene"] = 0
    t = np.arange(31) / 30
    q = np.zeros((31, 4), "<f4")
    q[:, 0], q[:, 3] = np.sin(0.2 * np.sin(3 * t)), np.cos(0.2 * np.sin(3 * t))
    sampler = {"input": b.accessor(t.astype("<f4"), bounds=True), "output": b.accessor(q, FLOAT, "VEC4")}
    d["animations"] = [
        {"name": "nod", "samplers": [sampler], "channels": [{"sampler": 0, "target": {"node": 1, "path": "rotation"}}]}
    ]
    return b


VARIANTS: dict[str, dict] = {
    "plain": {},
    "nonuniform": {"root_scale": (1.0, 0.02, 3.0)},
    "nonuniform_rot": {"root_scale": (0.5, 4.0, 1.0), "root_rotation": (0.3826834, 0.0, 0.0, 0.9238795)},
    "mirrored": {"root_scale": (-1.0, 1.0, 1.0)},
    "negative_all": {"root_scale": (-2.0, -2.0, -2.0)},
    "km": {"unit": 1000.0},
    "micro": {"unit": 1e-5},
    "deep120": {"joints": 120, "amplitude": 0.05},
    "morph48": {"morph_targets": 48},
    "morph48_sparse": {"morph_targets": 48, "sparse_targets": True},
    "quantized_byte": {"quantized": True, "rotation_type": BYTE, "morph_targets": 4},
    "quantized_short": {"quantized": True, "rotation_type": SHORT},
    "cubic": {"interpolation": "CUBICSPLINE"},
    "cubic_smooth": {"interpolation": "CUBICSPLINE", "smooth_tangents": True},
    "cubic_smooth_morph": {"interpolation": "CUBICSPLINE", "smooth_tangents": True, "morph_targets": 3},
    "step": {"interpolation": "STEP"},
    "two_clips_shared": {"second_animation": True},
    "extras": {"extras_everywhere": True, "second_animation": True},
    "instancing": {"instancing": True},
    "animated_mesh_node": {"animate_mesh_node": True},
    "wide_ribbon": {"ribbon_m": 1.5},
    "squash_shear": {"scale_joint": 1},
    "squash_shear_wide": {"scale_joint": 1, "ribbon_m": 0.5},
    "mesh_node_moved": {"mesh_node_trs": {"translation": [0.0, 0.0, 2.0], "scale": [2.0, 2.0, 2.0]}},
}


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    out = Path(argv[0])
    out.mkdir(parents=True, exist_ok=True)
    for name in argv[1:] or list(VARIANTS):
        path = skinned_rig(**VARIANTS[name]).write(out / f"{name}.glb")
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
