"""QA (session 7): defects found on glTF rigs that pipelines meet (FINDINGS.md, Q-numbers; docs/qa.md).

Each open defect's test is marked ``xfail(strict=True)``: it passes CI while the defect stands and fails (so the mark
must go) once it is fixed. The rigs are small skinned ribbons from bench/qa2_rigs.py (4 joints, 31 frames);
three.js r187 (tests/node/three_vertices.mjs: GLTFLoader + MeshoptDecoder + AnimationMixer, keys as stored) is the
judge, at every original key time and every midpoint.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from builders.gltf import BYTE
from builders.three import three_worst_m

import kfusd
from kfusd.errors import KfusdError

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "bench"))

import qa2_rigs  # noqa: E402

SMALL = {"joints": 4, "frames": 31}


def thinned(tmp: Path, name: str, **variant: object) -> tuple[Path, Path, dict]:
    src = qa2_rigs.skinned_rig(**SMALL, **variant).write(tmp / f"{name}.glb")
    out = tmp / f"{name}.kf.glb"
    report = kfusd.compress_asset(src, out, report=False)
    return src, out, report.data


@pytest.mark.node
def test_flat_tangent_cubic_spline_within_the_bound_between_samples(tmp_path: Path, node_modules: Path) -> None:
    src, out, report = thinned(tmp_path, "cubic", interpolation="CUBICSPLINE")
    bound = report["options"]["bounds"][0]["max_error_m"]
    three = three_worst_m(node_modules, src, out)
    assert three <= bound * 1.05, f"three.js {three * 1e3:.3f} mm at a {bound * 1e3:.3f} mm bound"


@pytest.mark.node
def test_cubic_spline_with_derivative_tangents_within_the_bound(tmp_path: Path, node_modules: Path) -> None:
    """What holds (Blender's export: tangents are the curve's derivative per second)."""
    src, out, report = thinned(tmp_path, "cubic_smooth", interpolation="CUBICSPLINE", smooth_tangents=True)
    bound = report["options"]["bounds"][0]["max_error_m"]
    assert three_worst_m(node_modules, src, out) <= bound * 1.05


def test_byte_normalized_rotations_are_not_reported_over_the_bound(tmp_path: Path) -> None:
    _, _, report = thinned(tmp_path, "byte_rotations", quantized=True, rotation_type=BYTE)
    assert report["summary"]["within_tolerance"], report["warnings"]


@pytest.mark.node
def test_refit_cubic_spline_within_the_bound_between_samples(tmp_path: Path, node_modules: Path) -> None:
    src = qa2_rigs.skinned_rig(**SMALL, interpolation="CUBICSPLINE", smooth_tangents=True).write(tmp_path / "c.glb")
    out = tmp_path / "c.kf.glb"
    report = kfusd.compress_asset(src, out, report=False, refit=True).data
    bound = report["options"]["bounds"][0]["max_error_m"]
    three = three_worst_m(node_modules, src, out)
    assert three <= bound * 1.05, f"three.js {three * 1e3:.3f} mm at a {bound * 1e3:.3f} mm bound"


def glb_json(path: Path) -> dict:
    data = path.read_bytes()
    n = int.from_bytes(data[12:16], "little")
    return json.loads(data[20 : 20 + n])


def test_repacking_an_output_with_meshopt_keeps_the_provenance_within_the_bound(tmp_path: Path) -> None:
    src = qa2_rigs.skinned_rig().write(tmp_path / "r.glb")  # 6 joints, 61 frames: its repack decodes the same
    first, second = tmp_path / "r1.glb", tmp_path / "r2.glb"
    kfusd.compress_asset(src, first, report=False)
    kfusd.compress_asset(first, second, report=False, meshopt=True)
    a = glb_json(first)["animations"][0]["extras"]["kfusd"]
    b = glb_json(second)["animations"][0]["extras"]["kfusd"]
    assert b["keys_sha256"] == a["keys_sha256"], "the repacked keys decode differently (not this defect)"
    assert b["error_m"] <= b["max_error_m"], (
        f"recorded {b['error_m'] * 1e3:.4f} mm of a {b['max_error_m'] * 1e3} mm bound"
    )


def test_in_place_gltf_does_not_replace_a_file_it_did_not_read(tmp_path: Path) -> None:
    """Q9 (fixed on main, 36c18ee): --in-place on a .gltf whose buffers are mesh.bin + anim.bin wrote its new
    buffer as <stem>.bin over another asset's buffer of that name; it is refused now."""
    rig = qa2_rigs.write_two_buffers(qa2_rigs.skinned_rig(**SMALL), tmp_path / "rig.gltf")
    other = qa2_rigs.skinned_rig(joints=3, frames=11, seed=5).write(tmp_path / "other.gltf", "gltf")
    other.with_suffix(".bin").rename(tmp_path / "rig.bin")  # another asset whose buffer file is named rig.bin
    doc = json.loads(other.read_text())
    doc["buffers"][0]["uri"] = "rig.bin"
    other.write_text(json.dumps(doc))
    before = (tmp_path / "rig.bin").read_bytes()
    try:
        kfusd.compress_asset(rig, in_place=True, report=False)
    except KfusdError:
        return  # refusing is a fix too
    assert (tmp_path / "rig.bin").read_bytes() == before, "rig.bin (other.gltf's buffer) was replaced"


@pytest.mark.xfail(
    strict=True,
    reason="Q11: kfusd check FINAL --against SOURCE after gltf-transform quantize (KHR_mesh_quantization, the "
    "dequantization folded into a rigid mesh node's translation and scale): FAIL 135 mm on a file whose vertices "
    "three.js places within 3e-9 m of the source's (RobotExpressive after gltf-transform quantize or meshopt: "
    "FAIL 1.54 m; three.js 1.8 mm)",
)
def test_check_against_source_after_mesh_quantization(tmp_path: Path) -> None:
    source = qa2_rigs.rigid_head(quantized=False).write(tmp_path / "source.glb")
    final = qa2_rigs.rigid_head(quantized=True).write(tmp_path / "final.glb")
    outcome = kfusd.check_asset(final, against=source)
    assert outcome.passed, outcome.reason
