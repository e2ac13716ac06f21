"""The report counts the keys the output writes: channels planned at rest (three.js plays the node's own value,
``WebPlan.at_rest``) are not written, so their keys after are 0; ``keys_kept`` is what the reduction kept before."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from kfusd.compress import compress_file
from kfusd.options import CompressOptions
from kfusd.report import build_report

CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus" / "gltf"
pytestmark = pytest.mark.corpus


def test_keys_after_count_what_the_output_writes(tmp_path: Path) -> None:
    src = CORPUS / "RiggedFigure.glb"
    if not src.exists():
        pytest.skip("corpus not present")
    dest = tmp_path / "out.glb"
    result = compress_file(src, dest, CompressOptions(max_error_m=0.001))
    report = build_report(result)
    data = dest.read_bytes()
    doc = json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])
    written = sum(
        doc["accessors"][a["samplers"][c["sampler"]]["input"]]["count"]
        for a in doc["animations"]
        for c in a["channels"]
    )
    entry = report["animations"][0]
    assert entry["storage"]["by_storage"].get("rest", 0) > 0  # some channels are planned at rest
    assert report["keys_after"] == entry["keys_after"] == written
    assert entry["keys_kept"] > written
    assert sum(c["keys_after"] for c in entry["channels"]) == written
    assert sum(g["keys_after"] for g in entry["groups"]) == written
