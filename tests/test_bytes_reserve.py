"""A storage-bound clip of the default (quantized) glTF output: where the share of the bound left to storage is too
small for normalized integer rotations (a rig reaching far, like Fox), larger shares are tried while the stored
animation bytes and their deflated size both fall (kfusd.compress.LARGER_RESERVES), the bound kept as three.js
plays the file (issue 18)."""

from __future__ import annotations

import zlib
from pathlib import Path

import pytest
from builders.rigs import random_chain
from test_bytes_sharing import glb_json, keys_and_midpoints, three_positions, validator_errors, worst_m

from kfusd import compress as compress_module
from kfusd.compress import ClipResult, compress_file
from kfusd.convert.to_gltf import build_document
from kfusd.io.gltf import GltfDocument
from kfusd.io.gltf_accessors import animation_bytes
from kfusd.io.gltf_write import animation_data, to_glb
from kfusd.model import Kind, Storage
from kfusd.options import CompressOptions

BOUND_M = 0.002


def _sizes(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    doc = glb_json(path)
    blob = data[28 + int.from_bytes(data[12:16], "little") :]
    return animation_bytes(doc), len(zlib.compress(animation_data(doc, blob), 9))


def _float_rotations(result: ClipResult) -> int:
    kinds = {t.id: t.kind for t in result.reduced.tracks}
    plan = result.storage
    assert plan is not None
    return sum(kinds[i] == Kind.ROTATION and q.storage == Storage.FLOAT32 for i, q in plan.tracks.items())


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A 5-joint chain of 5 m bones at 2 mm: the source, the default output and its result, and the output at the
    base share alone (no larger share tried) and its result."""
    folder = tmp_path_factory.mktemp("reserve")
    doc, blob = build_document(random_chain(seed=0, joints=5, frames=60, bone_m=5.0))
    src = folder / "far.glb"
    src.write_bytes(to_glb(doc, blob))
    options = CompressOptions(max_error_m=BOUND_M)
    default, base = folder / "default.glb", folder / "base.glb"
    result = compress_file(src, default, options)
    shares = compress_module.LARGER_RESERVES
    compress_module.LARGER_RESERVES = ()
    try:
        base_result = compress_file(src, base, options)
    finally:
        compress_module.LARGER_RESERVES = shares
    return {"src": src, "default": default, "result": result, "base": base, "base_result": base_result}


def test_a_larger_share_for_storage_is_taken_where_bytes_and_deflate_fall(outputs: dict) -> None:
    assert _float_rotations(outputs["base_result"].clips[0]) > 0  # storage-bound at the base share
    anim, deflated = _sizes(outputs["default"])
    anim0, deflated0 = _sizes(outputs["base"])
    assert anim < anim0 and deflated < deflated0, (anim, anim0, deflated, deflated0)
    assert _float_rotations(outputs["result"].clips[0]) < _float_rotations(outputs["base_result"].clips[0])
    assert outputs["result"].clips[0].error.position_max_m <= BOUND_M


def test_the_output_validates_and_three_js_plays_it_within_the_reported_error(
    outputs: dict, node_modules: Path, tmp_path: Path
) -> None:
    src, dest = outputs["src"], outputs["default"]
    assert validator_errors(node_modules, dest) == [0]
    times = keys_and_midpoints(GltfDocument.open(src))
    shown = worst_m(
        three_positions(node_modules, src, times, tmp_path), three_positions(node_modules, dest, times, tmp_path)
    )
    reported = outputs["result"].clips[0].error.position_max_m
    assert shown <= reported * (1 + 1e-6) + 1e-9 <= BOUND_M * (1 + 1e-6) + 1e-9, (shown, reported)
