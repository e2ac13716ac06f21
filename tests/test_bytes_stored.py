"""Shared time sets in the default (quantized) glTF output judged on what the writer really stores: the storage
plan the output gets (BYTE/SHORT/float per channel, channels at rest left out) and the written animation
bufferView, its bytes and its deflated size; a clustering is kept only where both fall (issue 18.1)."""

from __future__ import annotations

import dataclasses
import json
import struct
import zlib
from pathlib import Path

import pytest
from builders.rigs import random_chain

from kfusd import compress as compress_module
from kfusd.compress import StoredSizes, compress_file
from kfusd.convert.to_gltf import build_document
from kfusd.io import open_document
from kfusd.io.gltf_accessors import animation_bytes
from kfusd.io.gltf_write import animation_data, to_glb
from kfusd.io.web_plan import WebStorage, node_rest
from kfusd.options import CompressOptions
from kfusd.reduce.objective import KEY_COUNT, Candidate, Stored

BOUND_M = 0.002
RIGS = ((3, 8, 60), (7, 8, 60), (1, 6, 90))
"""random_chain (seed, joints, frames): on the first two the stored sizes of shared times fall (the deflate estimates
refused both), on the third deflate rises."""


def _glb(path: Path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20 : 20 + n]), data[28 + n :]


def _sizes(path: Path) -> tuple[int, int, int]:
    """(animation bytes, deflated animation bufferView bytes, distinct time accessors) of a written glb."""
    doc, blob = _glb(path)
    inputs = {s["input"] for a in doc["animations"] for s in a["samplers"]}
    return animation_bytes(doc), len(zlib.compress(animation_data(doc, blob), 9)), len(inputs)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple, tuple[Path, Path]]:
    """Per rig: (the default output, the key count's reduction written with the same storage)."""
    folder = tmp_path_factory.mktemp("stored")
    options = CompressOptions(max_error_m=BOUND_M)
    out = {}
    for seed, joints, frames in RIGS:
        doc, blob = build_document(random_chain(seed=seed, joints=joints, frames=frames))
        src = folder / f"rig{seed}_{joints}.glb"
        src.write_bytes(to_glb(doc, blob))
        default, by_keys = src.with_suffix(".default.glb"), src.with_suffix(".keys.glb")
        compress_file(src, default, options)
        chosen = compress_module._objective
        compress_module._objective = lambda web: KEY_COUNT  # the reference: the key count, no shared time sets
        try:
            compress_file(src, by_keys, options)
        finally:
            compress_module._objective = chosen
        out[(seed, joints, frames)] = (default, by_keys)
    return out


def test_shared_times_are_kept_only_where_stored_bytes_and_deflate_both_fall(outputs: dict) -> None:
    kept = 0
    for default, by_keys in outputs.values():
        if default.read_bytes() == by_keys.read_bytes():
            continue  # refused: exactly what the key count writes
        (anim, deflated, sets), (anim0, deflated0, sets0) = _sizes(default), _sizes(by_keys)
        assert anim < anim0 and deflated < deflated0, (default.name, anim, anim0, deflated, deflated0)
        assert sets < sets0
        kept += 1
    assert kept >= 1, "no rig kept shared time sets (the estimates refused all of them)"


def test_the_judge_sizes_a_reduction_as_the_writer_writes_it(outputs: dict, tmp_path: Path) -> None:
    """StoredSizes of a clip equals the written file's animation bytes and deflated bufferView when it plans with
    the budget the output got (its plan is the writer's)."""
    src = outputs[RIGS[0]][0]
    doc = open_document(src)
    clip = doc.animations.clips[0]
    rest = node_rest(doc._container.doc, doc.joint_nodes)
    web = WebStorage(quantize=True, rest=rest)
    # verified at 3 mm against a 2 mm limit that was half the bound (keep 0.5): 1 mm left for storage
    sized = StoredSizes(doc, web, None, keep=0.5)(Candidate(clip, 0.003, 0.002, 1e-3, 0.1))
    assert isinstance(sized, Stored) and 0 < sized.time_bytes < sized.bytes
    storage = dataclasses.replace(web, budget_m=0.001, weight_budget=1e-3)
    plan = doc.plan_web(clip, storage)
    dest = tmp_path / "again.glb"
    doc.save([plan.clip], dest, web=storage, plans={clip.name: plan})
    anim, deflated, _ = _sizes(dest)
    assert (sized.bytes, sized.deflated) == (anim, deflated)
