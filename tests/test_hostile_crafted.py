"""Crafted inputs of the third hostile round (issue 19): one real ``kfusd compress --dry-run`` batch over all of
them, each file's lines checked.

- A BVH whose 10,000-deep chain (1.6 MB) made a 587 MB usda and a 1.9 GB peak: UsdSkel names each joint by its
  full path, so the names grow with the square of the depth. Refused before the motion is parsed
  (:data:`kfusd.limits.JOINT_PATH_CHARS_PER_BYTE`).
- A glTF animation with 300 channels on one node and path (glTF forbids it) printed 300 warnings: one now.
- A BVH saved with a UTF-8 byte-order mark was "not a BVH file".
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from builders.gltf import glb_bytes
from robustness_helpers import assert_one_line_error, bvh_text, kfusd, small_gltf_doc, tree


def _deep_chain_bvh(path: Path, depth: int) -> None:
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 3 Zrotation Xrotation Yrotation"]
    for i in range(1, depth):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    lines += ["MOTION", "Frames: 1", "Frame Time: 0.0333333", " ".join(["0.5"] * (depth + 2))]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory) -> str:
    root = tmp_path_factory.mktemp("crafted")
    _deep_chain_bvh(root / "deep.bvh", 10_000)
    doc, blob = small_gltf_doc()
    doc = copy.deepcopy(doc)
    doc["animations"][0]["channels"] += [{"sampler": 0, "target": {"node": 1, "path": "rotation"}}] * 300
    (root / "twice.glb").write_bytes(glb_bytes(doc, blob))
    (root / "bom.bvh").write_bytes(b"\xef\xbb\xbf" + bvh_text(6).encode())
    before = tree(root)
    proc = kfusd("compress", "--dry-run", "deep.bvh", "twice.glb", "bom.bvh", cwd=root)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert tree(root) == before  # dry run, and the refusal writes nothing
    return proc.stdout + proc.stderr


def test_a_chain_whose_usd_joint_names_grow_past_the_input_is_refused(batch: str) -> None:
    lines = [ln for ln in batch.splitlines() if "deep.bvh" in ln]
    assert len(lines) == 1 and lines[0].startswith("kfusd: error: deep.bvh: the joints' full paths"), lines
    assert "10001 joints deep" in lines[0]


def test_channels_repeating_a_target_make_one_warning(batch: str) -> None:
    assert "twice.glb -> twice.kf.glb (dry run" in batch, batch
    twice = [ln for ln in batch.splitlines() if "animated twice" in ln]
    assert len(twice) == 1 and "299 more channel(s)" in twice[0], twice


def test_a_bvh_with_a_utf8_byte_order_mark_is_read(batch: str) -> None:
    assert "bom.bvh -> bom.kf.usda (dry run" in batch, batch


def test_a_file_whose_reduction_cannot_fit_is_refused_before_reducing(tmp_path: Path) -> None:
    """600 channels sharing one sampler in a 70 kB glb: each track costs the core tens of kB whatever its data
    (200,000 such channels in 25 MB went past 2.3 GB). Estimated (``limits.reduction_memory``) and checked
    against the budget before anything is reduced: here a 10 MB budget."""
    doc, blob = small_gltf_doc()
    doc = copy.deepcopy(doc)
    doc["nodes"][0]["children"] = list(range(1, 601))
    doc["nodes"][1:] = [{"name": f"n{i}", "translation": [0.0, 0.1, 0.0]} for i in range(600)]
    doc["animations"][0]["samplers"] = doc["animations"][0]["samplers"][:1]
    doc["animations"][0]["channels"] = [
        {"sampler": 0, "target": {"node": i, "path": "rotation"}} for i in range(1, 601)
    ]
    (tmp_path / "many.glb").write_bytes(glb_bytes(doc, blob))
    before = tree(tmp_path)
    proc = kfusd("compress", "many.glb", cwd=tmp_path, env={"KFUSD_MAX_MEMORY": "10MB"})
    line = assert_one_line_error(proc, 2, "many.glb", "reducing these 600 tracks needs about")
    assert "KFUSD_MAX_MEMORY" in line
    assert tree(tmp_path) == before
