"""``kfusd convert SRC OUT.glb --compress`` stores the glTF as ``kfusd compress SRC -o OUT.glb`` does: quantized
by default within the bound, float with ``--no-quantize``, EXT_meshopt_compression with ``--meshopt`` (the same
planned storage, so the same bytes). It wrote float whatever the options."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
from builders.cli import kfusd_in_process
from builders.report import write_bvh

from kfusd.api import make_options
from kfusd.compress import compress_file
from kfusd.convert import convert

FLOAT, SHORT, BYTE = 5126, 5122, 5120


def glb_json(path: Path) -> dict:
    data = path.read_bytes()
    (length,) = struct.unpack_from("<I", data, 12)
    return json.loads(data[20 : 20 + length])


def rotation_component_types(doc: dict) -> set[tuple[int, bool]]:
    out = set()
    for a in doc["animations"]:
        for c in a["channels"]:
            if c["target"]["path"] == "rotation":
                acc = doc["accessors"][a["samplers"][c["sampler"]]["output"]]
                out.add((acc["componentType"], bool(acc.get("normalized"))))
    return out


@pytest.fixture(scope="module")
def bvh(tmp_path_factory) -> Path:
    return write_bvh(tmp_path_factory.mktemp("web") / "walk.bvh", frames=45)


@pytest.mark.parametrize(
    ("options", "stored"),
    [
        ({}, {(SHORT, True), (BYTE, True)}),
        ({"quantize": False}, {(FLOAT, False)}),
        ({"meshopt": True}, {(SHORT, True), (BYTE, True)}),
    ],
    ids=["default", "no-quantize", "meshopt"],
)
def test_convert_compress_writes_what_compress_writes(bvh, tmp_path, options, stored) -> None:
    if options.get("meshopt"):
        pytest.importorskip("meshopt")
    converted, compressed = tmp_path / "converted.glb", tmp_path / "compressed.glb"
    notes = convert(bvh, converted, compress=make_options(**options))
    compress_file(bvh, compressed, make_options(**options))
    assert converted.read_bytes() == compressed.read_bytes()
    doc = glb_json(converted)
    assert rotation_component_types(doc) <= stored and rotation_component_types(doc) & stored
    meshopt = "EXT_meshopt_compression" in (doc.get("extensionsRequired") or [])
    assert meshopt == bool(options.get("meshopt"))
    assert any("stored for the web" in n for n in notes) == (options.get("quantize", True) or meshopt)


def test_the_cli_quantizes_by_default(bvh, tmp_path) -> None:
    proc = kfusd_in_process("convert", bvh, "walk.glb", "--compress", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "stored for the web" in proc.stderr
    assert rotation_component_types(glb_json(tmp_path / "walk.glb")) & {(SHORT, True), (BYTE, True)}


def test_the_cli_takes_no_quantize_and_meshopt(bvh, tmp_path) -> None:
    """The storage flags are convert options too (the CLI refused them with convert before)."""
    proc = kfusd_in_process("convert", bvh, "float.glb", "--compress", "--no-quantize", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert rotation_component_types(glb_json(tmp_path / "float.glb")) == {(FLOAT, False)}
    proc = kfusd_in_process("convert", bvh, "packed.glb", "--compress", "--meshopt", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "EXT_meshopt_compression" in glb_json(tmp_path / "packed.glb").get("extensionsRequired", [])
