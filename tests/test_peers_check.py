"""``kfusd check FINAL --against SOURCE`` on glTF files that gltfpack or gltf-transform rewrote (issue 18.6).

Real tool outputs (tools/node_modules): gltfpack renumbers nodes, moves each mesh into a new child node, drops
constant channels and stores keys quantized and meshopt-compressed (-c); gltf-transform meshopt/draco compress
meshes and animation. The check must match nodes by name, measure every animation, and say what it could not
decode.
"""

from __future__ import annotations

import json
import struct
import subprocess
from pathlib import Path

import pytest

from kfusd.check import check_file
from kfusd.options import CompressOptions

pytest.importorskip("meshopt")


def _tool(node_modules: Path, name: str, *args: object) -> None:
    subprocess.run([str(node_modules / ".bin" / name), *map(str, args)], check=True, capture_output=True)


@pytest.fixture(scope="module")
def outputs(corpus: Path, node_modules: Path, tmp_path_factory) -> dict[str, Path]:
    work = tmp_path_factory.mktemp("processed")
    fox, man = corpus / "gltf" / "Fox.glb", corpus / "gltf" / "CesiumMan.glb"
    out = {"fox": fox, "man": man}
    out["fox_gpc"] = work / "fox.gpc.glb"
    _tool(node_modules, "gltfpack", "-i", fox, "-o", out["fox_gpc"], "-af", "0", "-c")
    out["man_draco"] = work / "man.draco.glb"
    _tool(node_modules, "gltf-transform", "draco", man, out["man_draco"])
    out["man_meshopt"] = work / "man.meshopt.glb"
    _tool(node_modules, "gltf-transform", "meshopt", man, out["man_meshopt"])
    return out


def _glb_parts(path: Path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    (n,) = struct.unpack_from("<I", data, 12)
    return json.loads(data[20 : 20 + n]), data[20 + n :]


def _glb(doc: dict, rest: bytes) -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + rest
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body


def test_gltfpack_c_output_is_measured_on_every_animation(outputs):
    # gltfpack adds a mesh node (27 nodes for the source's 26): the same-format check refused it as "27 joints,
    # the original has 26"; matched by node name it is measured, animation by animation
    out = check_file(outputs["fox_gpc"], CompressOptions(max_error_m=0.1), against=outputs["fox"])
    assert out.passed, out.reason
    assert 1e-4 < out.figures["max_error_m"] < 0.1  # int16 rotations on a 162 m fox: millimetres, not zero
    assert out.figures["measured"] == "mesh vertices and joints"  # the source's mesh, moved by the file's joints
    joints = check_file(outputs["fox_gpc"], CompressOptions(max_error_m=0.1, bound="joints"), against=outputs["fox"])
    assert joints.figures["measured"] == "joints and their virtual points"
    assert joints.figures["max_error_m"] < out.figures["max_error_m"]  # the fox's vertices lie farther out
    strict = check_file(outputs["fox_gpc"], CompressOptions(max_error_m=1e-4), against=outputs["fox"])
    assert not strict.passed and "over the 0.1 mm budget" in strict.reason


def test_reordered_channels_are_matched_by_node_and_path(outputs, tmp_path):
    # the same track ids (anim0/ch0...) over other channels: matched by node and path, the copy measures ~0
    doc, rest = _glb_parts(outputs["man"])
    anim = doc["animations"][0]
    anim["channels"].reverse()
    dest = tmp_path / "reordered.glb"
    dest.write_bytes(_glb(doc, rest))
    out = check_file(dest, CompressOptions(max_error_m=1e-6), against=outputs["man"])
    assert out.passed, out.reason
    assert out.figures["max_error_m"] < 1e-6  # float noise of the playback order


def test_a_node_inserted_above_a_joint_is_not_a_version(outputs, tmp_path):
    doc, rest = _glb_parts(outputs["man"])
    nodes = doc["nodes"]
    parent = next(i for i, n in enumerate(nodes) if n.get("name") == "Skeleton_torso_joint_1")
    holder = next(i for i, n in enumerate(nodes) if parent in (n.get("children") or []))
    nodes.append({"name": "inserted", "translation": [0, 1, 0], "children": [parent]})
    nodes[holder]["children"] = [len(nodes) - 1 if c == parent else c for c in nodes[holder]["children"]]
    dest = tmp_path / "inserted.glb"
    dest.write_bytes(_glb(doc, rest))
    out = check_file(dest, CompressOptions(), against=outputs["man"])
    assert not out.passed
    assert "Skeleton_torso_joint_1" in out.reason and "another parent" in out.reason


def test_draco_meshes_are_named_as_not_decoded(outputs):
    out = check_file(outputs["man_draco"], CompressOptions(), against=outputs["man"])
    assert out.passed, out.reason
    assert (
        "the source's mesh vertices moved by its joints; its meshes use KHR_draco_mesh_compression, which kfusd "
        "does not decode" in out.reason
    )
    assert out.figures["meshes"] == "KHR_draco_mesh_compression (not decoded)"


def test_gltf_transform_meshopt_output_is_measured(outputs):
    # gltf-transform meshopt quantizes and compresses the animation: measured as played, not refused
    out = check_file(outputs["man_meshopt"], CompressOptions(), against=outputs["man"])
    assert out.passed, out.reason
    assert 0 < out.figures["max_error_m"] < 1e-3
