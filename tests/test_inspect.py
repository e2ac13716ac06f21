"""``kfusd inspect``: every corpus file, read only; the facts it states checked on files built here."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from builders.report import write_bvh, write_glb
from builders.usd import JOINTS, character

from kfusd.errors import InputError
from kfusd.inspect import describe, inspect_file
from kfusd.io import SUPPORTED_SUFFIXES, open_document


def corpus_files(corpus: Path) -> list[Path]:
    return sorted(p for p in corpus.rglob("*") if p.is_file() and p.suffix.lower() in SUPPORTED_SUFFIXES)


def digest(folder: Path) -> dict[str, tuple[str, int]]:
    """Content hash and mtime of every file below ``folder``."""
    return {
        str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.mark.corpus
def test_inspect_works_on_every_corpus_file_and_changes_nothing(corpus: Path) -> None:
    files = corpus_files(corpus)
    assert {p.parent.name for p in files} >= {"usd", "gltf", "derived", "AnimatedMorphCube_Quantized", "bvh"}
    before = digest(corpus)
    for path in files:
        text = inspect_file(path)
        anims = open_document(path).animations
        info = describe(path)
        assert text.startswith(f"{path}: {anims.format}, {info['bytes']} bytes"), path
        assert len(info["animations"]) == len(anims.clips)
        for clip, a in zip(anims.clips, info["animations"], strict=True):
            assert f"animation {clip.name!r}" in text
            assert a["keys"] == clip.keys == sum(c["keys"] for c in a["channels"])
            assert a["tracks"] == len(clip.tracks) == sum(c["tracks"] for c in a["channels"])
            for c in a["channels"]:
                assert any(
                    line.split()[:3] == [c["kind"], c["interpolation"], c["storage"]] for line in text.splitlines()
                )
        assert info["animation_bytes"] is not None and info["animation_bytes"]["bytes"] > 0
        if anims.format != "usd":  # exact counts; USD's is an estimate of the raw sample payload
            assert info["animation_bytes"]["bytes"] <= info["bytes"]
        assert info["bytes"] == sum(f["bytes"] for f in info["files"])
    assert digest(corpus) == before


@pytest.mark.corpus
def test_inspect_lists_a_gltf_bin_buffer(corpus: Path) -> None:
    path = corpus / "gltf" / "AnimatedMorphCube_Quantized" / "AnimatedMorphCube.gltf"
    info = describe(path)
    assert [Path(f["path"]).name for f in info["files"]] == ["AnimatedMorphCube.gltf", "AnimatedMorphCube.bin"]
    assert "AnimatedMorphCube.bin" in inspect_file(path)
    assert info["animations"][0]["channels"][0]["storage"] == "uint8n"


def test_inspect_glb_counts_animation_accessors_once(tmp_path: Path) -> None:
    path, anim_bytes = write_glb(tmp_path / "wave.glb", keys=40)
    info = describe(path)
    by_kind = info["animation_bytes"].pop("by_kind")  # times and outputs by channel path, adding up to the total
    assert info["animation_bytes"] == {
        "bytes": anim_bytes,
        "method": "glTF accessors of animation samplers, packed, each counted once",
        "estimate": False,
    }
    assert sum(by_kind.values()) == anim_bytes and by_kind["times"] > 0
    (a,) = info["animations"]
    assert (a["name"], a["tracks"], a["keys"], a["groups"], a["animated_joints"]) == ("wave", 2, 80, 2, 2)
    assert a["frame_rate"] is None and a["key_rate"] == pytest.approx(24.0, rel=1e-4)
    assert a["duration_s"] == pytest.approx(39 / 24, rel=1e-6)
    assert info["skeletons"][0]["roots"] == ["root"] and info["skeletons"][0]["joints"] == 2
    text = inspect_file(path, tracks=True)
    assert "~24 keys/s (no frame rate stated)" in text
    assert "anim0/ch0: root rotation LINEAR float32 x4, 40 keys, 0.000..1.625 s, group anim0/s0" in text


def test_inspect_bvh_and_usd_facts(tmp_path: Path) -> None:
    bvh = write_bvh(tmp_path / "walk.bvh", frames=60)
    info = describe(bvh)
    (a,) = info["animations"]
    assert a["frame_rate"] == pytest.approx(30.0, rel=1e-5) and a["keys"] == 4 * 60 and a["samples"] == 60
    assert info["animation_bytes"]["bytes"] == len(bvh.read_bytes().split(b"MOTION", 1)[1]) + len(b"MOTION")
    assert info["skeletons"][0]["names"][:3] == ["Hips", "Spine", "Head"]
    usd = character(tmp_path / "char.usda", n_times=21)
    info = describe(usd)
    (a,) = info["animations"]
    assert a["name"] == "/Char/Skel/Anim" and a["frame_rate"] == 24.0 and a["groups"] == 3
    assert [(c["kind"], c["tracks"], c["keys"]) for c in a["channels"]] == [
        ("rotation", 4, 84),
        ("scale", 4, 84),
        ("translation", 4, 84),
    ]
    assert info["animation_bytes"]["estimate"] is True
    assert info["animation_bytes"]["bytes"] == 3 * 8 * 21 + 21 * len(JOINTS) * (16 + 12 + 6)
    text = inspect_file(usd)
    assert "joints: hip, spine, head, leg" in text  # USD joint paths shortened to their last element


def test_inspect_bad_input_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        inspect_file(tmp_path / "missing.glb")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match="unsupported file type"):
        inspect_file(tmp_path / "notes.txt")
    (tmp_path / "broken.glb").write_bytes(b"glTF\x02\x00\x00\x00")
    with pytest.raises(InputError):
        inspect_file(tmp_path / "broken.glb")
