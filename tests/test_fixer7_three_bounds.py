"""Reported bounds that three.js r187 must not exceed (fixer, session 7: qa2 Q1 and Q3 in the qa branch's
FINDINGS.md).

- Q1: CUBICSPLINE keys with flat (zero) tangents. A kept key's tangents ease over the whole (longer) segment, so
  an output within the bound at the original samples was 10-14 mm off between them; the reduction is now checked
  at the midpoints too (kfusd.reduce.between).
- Q3: float rotation keys a few 1e-6 off unit length (within the reader's tolerance, as in three.js's
  SimpleSkinning.gltf), quantized: three.js scales the input's subtrees by the stored lengths, the output's unit
  keys do not, and kfusd reported less than three.js showed (kfusd.io.gltf_stored_lengths).

The rigs are bench/qa2_rigs.py's skinned ribbons (4 joints, 31 frames); three.js (tests/node/three_vertices.mjs:
GLTFLoader + AnimationMixer, keys as stored) compares input and output at every key time and midpoint.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from builders.gltf import Builder
from builders.three import three_worst_m

import kfusd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "bench"))

import qa2_rigs  # noqa: E402

SMALL = {"joints": 4, "frames": 31}
LENGTH_OFF = -8e-6
"""How far the Q3 twin's rotation keys are from unit length (the reader's tolerance is 1e-5; SimpleSkinning's
keys are up to 5.1e-6 off)."""


@pytest.mark.node
def test_flat_tangent_cubic_spline_within_the_bound_between_samples(tmp_path: Path, node_modules: Path) -> None:
    src = qa2_rigs.skinned_rig(**SMALL, interpolation="CUBICSPLINE").write(tmp_path / "cubic.glb")
    out = tmp_path / "cubic.kf.glb"
    report = kfusd.compress_asset(src, out, report=False).data
    bound = report["options"]["bounds"][0]["max_error_m"]
    assert report["keys_after"] < report["keys_before"]  # still thinned
    three = three_worst_m(node_modules, src, out)
    assert three <= bound, f"three.js {three * 1e3:.3f} mm at a {bound * 1e3:.3f} mm bound"
    reported = report["summary"]["max_position_error_mm"] * 1e-3
    assert three <= reported * 1.001, f"three.js {three * 1e3:.4f} mm, reported {reported * 1e3:.4f} mm"


def _turned_and_off_unit(builder: Builder, off: float) -> Builder:
    """``builder`` with every float rotation key turned half round about x (x, y, z, w -> w, -z, y, -x: the
    product (1, 0, 0, 0) q, so the joints sit far from their rest rotation, as SimpleSkinning's legs do: three.js's
    compose of a key of length s gives I + s^2 (R - I), which differs from R by (s^2 - 1)(R - I)) and scaled to
    length 1 + ``off``."""
    doc = builder.doc
    animation = doc["animations"][0]
    rotations = [c for c in animation["channels"] if c["target"]["path"] == "rotation"]
    for a in sorted({animation["samplers"][c["sampler"]]["output"] for c in rotations}):
        acc = doc["accessors"][a]
        start = doc["bufferViews"][acc["bufferView"]]["byteOffset"] + acc.get("byteOffset", 0)
        n = acc["count"]
        x, y, z, w = np.frombuffer(bytes(builder.bin[start : start + 16 * n]), "<f4").reshape(n, 4).astype(float).T
        q = np.stack([w, -z, y, -x], 1)
        q *= (1.0 + off) / np.linalg.norm(q, axis=1, keepdims=True)
        builder.bin[start : start + 16 * n] = q.astype("<f4").tobytes()
    return builder


@pytest.mark.node
def test_quantized_near_unit_rotation_keys_are_not_reported_below_three_js(tmp_path: Path, node_modules: Path) -> None:
    rig = qa2_rigs.skinned_rig(**SMALL, unit=10.0, amplitude=0.02)  # nothing to drop: quantization only
    src = _turned_and_off_unit(rig, LENGTH_OFF).write(tmp_path / "lengths.glb")
    out = tmp_path / "lengths.kf.glb"
    report = kfusd.compress_asset(src, out, report=False).data
    assert report["keys_after"] <= report["keys_before"]  # honest: kept as stored (D9), the reduction may drop a few
    three = three_worst_m(node_modules, src, out)
    reported = report["summary"]["max_vertex_error_mm"] * 1e-3
    assert three <= reported, f"three.js {three * 1e3:.4f} mm, reported {reported * 1e3:.4f} mm"
    assert report["summary"]["within_tolerance"], report["warnings"]  # the plan quantized within what D left
