"""D5 (docs/qa.md): kfusd's provenance carries a digest of the keys it describes (kfusd.provenance), and a reader
drops a provenance whose digest does not match the keys, so an edit by another tool that keeps extras/customData
is measured as a new source instead of being claimed "within the bound of the original".

The qa test (tests/test_qa_web.py::test_recompressing_an_edited_output_does_not_claim_the_original_bound) covers
a glTF edit; here: USD, an unchanged kfusd output (still trusted, also re-packed as meshopt), and an older output
without a digest (trusted, with a note saying it is unverified).
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
from builders.clips import PRIOR, every_other, with_prior
from builders.usd import character
from pxr import Sdf, Usd

import kfusd
from kfusd.io.gltf import GltfDocument
from kfusd.io.usd import UsdDocument


def _glb_json(path: Path) -> tuple[dict, bytes, bytes]:
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20 : 20 + n]), data[:12], data[20 + n :]


def _rewrite_json(src: Path, dest: Path, doc: dict) -> None:
    _, _, rest = _glb_json(src)
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + rest
    dest.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)


@pytest.fixture(scope="module")
def usd_output(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("fixer_usd_prov")
    src = character(work / "char.usda")
    out = work / "char.kf.usda"
    UsdDocument.open(src).save(with_prior(every_other(UsdDocument.open(src).animations.clips), PRIOR), out)
    return out


def test_usd_provenance_of_unchanged_samples_is_trusted(usd_output: Path) -> None:
    doc = UsdDocument.open(usd_output)
    prior = doc.animations.clips[0].prior
    assert prior is not None and len(prior["keys_sha256"]) == 64
    assert {k: v for k, v in prior.items() if k != "keys_sha256"} == PRIOR
    assert not any("customData kfusd" in n for n in doc.animations.notes), doc.animations.notes


def test_usd_provenance_of_edited_samples_is_dropped_with_a_warning(usd_output: Path, tmp_path: Path) -> None:
    """Another tool scales the translations by 1.1 and keeps the customData: the provenance goes, with a warning
    naming the file and the SkelAnimation."""
    stage = Usd.Stage.Open(str(usd_output))
    attr = stage.GetPrimAtPath("/Char/Skel/Anim").GetAttribute("translations")
    for code in attr.GetTimeSamples():
        attr.Set([v * 1.1 for v in attr.Get(code)], code)
    edited = tmp_path / "edited.usda"
    stage.GetRootLayer().Export(str(edited))
    layer = Sdf.Layer.FindOrOpen(str(edited))  # specs hold the layer weakly: keep it alive
    assert layer.GetPrimAtPath("/Char/Skel/Anim").customData["kfusd"]["error_m"] == 0.0015
    doc = UsdDocument.open(edited)
    assert doc.animations.clips[0].prior is None
    (note,) = [n for n in doc.animations.notes if "customData kfusd" in n]
    assert str(edited) in note and "/Char/Skel/Anim" in note and "does not match the keys" in note, note


@pytest.fixture(scope="module")
def gltf_outputs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A rig compressed by kfusd (default storage), and that output compressed again as meshopt."""
    from test_qa_web import non_unit_spin

    work = tmp_path_factory.mktemp("fixer_gltf_prov")
    src, _ = non_unit_spin(work / "spin.glb", length=1.0, n=40)
    first = work / "spin.kf.glb"
    kfusd.compress_asset(src, first, report=False, max_error="1mm")
    return src, first


def test_gltf_provenance_of_a_kfusd_output_is_trusted_and_repeats_byte_identical(gltf_outputs, tmp_path) -> None:
    src, first = gltf_outputs
    doc = GltfDocument.open(first)
    assert (
        doc.animations.clips[0].prior["keys_sha256"]
        == _glb_json(first)[0]["animations"][0]["extras"]["kfusd"]["keys_sha256"]
    )
    assert not any("extras.kfusd" in n for n in doc.animations.notes), doc.animations.notes
    a, b = tmp_path / "a.glb", tmp_path / "b.glb"
    report = kfusd.compress_asset(first, a, report=False, meshopt=True)
    kfusd.compress_asset(first, b, report=False, meshopt=True)
    assert a.read_bytes() == b.read_bytes()
    messages = [w["message"] for w in report.data["warnings"]]
    assert any("already thinned by kfusd" in m for m in messages), messages
    # kfusd's meshopt output (filtered, compressed streams) decodes to the keys its digest was computed on
    again = GltfDocument.open(a)
    assert again.animations.clips[0].prior is not None, again.animations.notes
    assert not any("does not match" in n for n in again.animations.notes), again.animations.notes


def test_gltf_provenance_without_a_digest_is_trusted_with_a_note(gltf_outputs, tmp_path: Path) -> None:
    """An output of an older kfusd (no ``keys_sha256``) keeps today's behaviour, and the note says it is
    unverified."""
    _, first = gltf_outputs
    doc = _glb_json(first)[0]
    del doc["animations"][0]["extras"]["kfusd"]["keys_sha256"]
    older = tmp_path / "older.glb"
    _rewrite_json(first, older, doc)
    read = GltfDocument.open(older)
    assert read.animations.clips[0].prior is not None
    (note,) = [n for n in read.animations.notes if "extras.kfusd" in n]
    assert "no digest of the keys" in note and "unverified" in note, note


def test_unit_rotation_keys_give_no_three_js_scaling_warning(gltf_outputs, tmp_path: Path) -> None:
    """The D1 warning (kfusd.io.gltf_unit_keys) is for keys three.js would scale: unit keys give none."""
    src, _ = gltf_outputs
    report = kfusd.compress_asset(src, tmp_path / "unit.glb", report=False, no_quantize=True)
    assert not any("not unit length" in w["message"] for w in report.data["warnings"])
