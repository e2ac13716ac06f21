"""``--meshopt`` outputs are within the bound on every vertex as three.js plays them (QA Q7).

The storage plan is measured on the bound's point set (a joint's hull, thinned to 64 points), so the vertices
between those points, and three.js's composition of the stored (not renormalized) rotations, can lie past the
sum "reduction's worst vertex + the plan's deviation" that kfusd reported. A twin of three.js's Xbot
``sad_pose`` (a two-key pose, the storage spending most of the bound): a 1,500-vertex ball skinned to the last
joint of a 4-joint chain; at a 0.85 mm bound the old code reported 0.845 mm and three.js r187 showed 0.856 mm.
The rig is made here (CC0).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from builders.gltf import FLOAT, UNSIGNED_BYTE, UNSIGNED_SHORT, Builder

import kfusd

HERE = Path(__file__).resolve().parent
BOUND_M = 0.00085


def pose_ball(path: Path, *, points: int = 1500, radius: float = 0.4, joints: int = 4, seed: int = 2) -> Path:
    """A chain of ``joints`` 0.3 m bones (the first at 1 m), a ball of ``points`` vertices (Fibonacci sphere,
    ``radius`` m) skinned wholly to the last joint, and one animation "pose" of two keys (0 and 1/30 s) of
    random rotations (0.3-1.2 rad) on every joint."""
    rng = np.random.default_rng(seed)
    b = Builder()
    d = b.doc
    bone = 0.3
    nodes: list[dict] = [{"name": "Root", "children": [1, joints + 1]}]
    for k in range(joints):
        node: dict = {"name": f"J{k}", "translation": [0.0, bone if k else 1.0, 0.0]}
        if k + 1 < joints:
            node["children"] = [k + 2]
        nodes.append(node)
    nodes.append({"name": "Body", "mesh": 0, "skin": 0})
    d["nodes"], d["scene"], d["scenes"] = nodes, 0, [{"nodes": [0]}]
    ys = 1.0 + bone * np.arange(joints)
    ibm = np.stack([np.linalg.inv(np.array([[1, 0, 0, 0], [0, 1, 0, y], [0, 0, 1, 0], [0, 0, 0, 1.0]])) for y in ys])
    ibm_acc = b.accessor(np.transpose(ibm, (0, 2, 1)).reshape(-1).astype("<f4"), type="MAT4")
    i = np.arange(points) + 0.5
    phi, theta = np.arccos(1 - 2 * i / points), np.pi * (1 + 5**0.5) * i
    ball = np.c_[np.cos(theta) * np.sin(phi), np.cos(phi), np.sin(theta) * np.sin(phi)] * radius
    pos = (ball + [0.0, ys[-1] + radius, 0.0]).astype("<f4")
    jnt = np.zeros((points, 4), "<u1")
    jnt[:, 0] = joints - 1
    wgt = np.zeros((points, 4), "<f4")
    wgt[:, 0] = 1.0
    tri = np.arange(points // 3 * 3, dtype="<u2")
    prim = {
        "attributes": {
            "POSITION": b.accessor(pos, FLOAT, "VEC3", bounds=True),
            "JOINTS_0": b.accessor(jnt, UNSIGNED_BYTE, "VEC4"),
            "WEIGHTS_0": b.accessor(wgt, FLOAT, "VEC4"),
        },
        "indices": b.accessor(tri, UNSIGNED_SHORT),
    }
    d["meshes"] = [{"name": "Ball", "primitives": [prim]}]
    d["skins"] = [{"joints": list(range(1, joints + 1)), "inverseBindMatrices": ibm_acc, "skeleton": 1}]
    t_acc = b.accessor(np.array([0.0, 1 / 30], "<f4"), FLOAT, "SCALAR", bounds=True)
    samplers, channels = [], []
    for k in range(joints):
        axis = rng.normal(size=(2, 3))
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        angle = rng.uniform(0.3, 1.2, size=2)
        q = np.c_[axis * np.sin(angle / 2)[:, None], np.cos(angle / 2)].astype("<f4")
        samplers.append({"input": t_acc, "output": b.accessor(q, FLOAT, "VEC4"), "interpolation": "LINEAR"})
        channels.append({"sampler": k, "target": {"node": k + 1, "path": "rotation"}})
    d["animations"] = [{"name": "pose", "samplers": samplers, "channels": channels}]
    return b.write(path)


@pytest.mark.node
def test_meshopt_pose_is_within_the_bound_on_every_vertex_as_three_js_plays_it(
    tmp_path: Path, node_modules: Path
) -> None:
    src = pose_ball(tmp_path / "ball.glb")
    out = tmp_path / "ball.kf.glb"
    report = kfusd.compress_asset(src, out, report=False, meshopt=True, max_error=f"{BOUND_M}m").data
    reported = report["summary"]["max_vertex_error_mm"] * 1e-3
    proc = subprocess.run(
        ["node", str(HERE / "node" / "three_vertices.mjs"), str(node_modules), "compare", str(src), str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    shown = json.loads(proc.stdout)["vertex_max_m"]
    assert report["summary"]["within_tolerance"] is True, report["warnings"]
    # three.js composes in float32 (an ulp is 0.1-0.2 um at 1-2 m): 0.2 um allowed
    assert shown <= BOUND_M + 2e-7, f"three.js {shown * 1e3:.4f} mm at a {BOUND_M * 1e3} mm bound"
    assert shown <= reported + 2e-7, f"three.js {shown * 1e3:.4f} mm, reported {reported * 1e3:.4f} mm"
