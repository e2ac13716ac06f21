"""glTF adapter: decoding every encoding, writing thinned clips back, the Khronos validator, malformed input."""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from builders.gltf import CORPUS_FILES, FLOAT, NODE_NAMES, SHORT, Builder, build_scene, validate

from kfusd import quat
from kfusd.errors import InputError, UsageError
from kfusd.io.gltf import GltfDocument
from kfusd.io.gltf_accessors import accessor_refs, read_accessor_raw
from kfusd.io.gltf_read import load_container
from kfusd.model import Clip, Interpolation, Kind, Storage

ROOT = Path(__file__).resolve().parents[1]
VALIDATE = ROOT / "tests" / "node" / "validate.mjs"
MODES = {"glb": ".glb", "gltf": ".gltf", "data-octet": ".gltf", "data-gltf-buffer": ".gltf"}


# --------------------------------------------------------------------------------------------- helpers


def errors_of(report: dict) -> list[str]:
    return [f"{m['code']} {m['pointer']} {m['message']}" for m in report["messages"] if m["severity"] == 0]


def unused_objects(report: dict) -> list[str]:
    """UNUSED_OBJECT pointers; accessor and bufferView numbers (which compaction may shift) replaced by "#"."""
    pointers = [m["pointer"] for m in report["messages"] if m["code"] == "UNUSED_OBJECT"]
    return sorted(re.sub(r"^/(accessors|bufferViews)/\d+", r"/\1/#", p) for p in pointers)


def thin(clip: Clip) -> Clip:
    """Every other key plus the last of each track (tracks with 2 keys or fewer, and CUBICSPLINE with 3 or
    fewer, are kept whole)."""
    tracks = []
    for t in clip.tracks:
        if t.keys > 3:
            tracks.append(t.subset(sorted(set(range(0, t.keys, 2)) | {t.keys - 1})))
        else:
            tracks.append(t)
    return clip.with_tracks(tracks)


def masked_json(doc: dict) -> dict:
    """The document without what a writer may legitimately renumber or repack: accessors, bufferViews, buffers
    and the sampler input/output indices."""
    doc = copy.deepcopy(doc)
    for key in ("accessors", "bufferViews", "buffers"):
        doc.pop(key, None)
    for anim in doc.get("animations") or []:
        for sampler in anim.get("samplers") or []:
            sampler.pop("input", None)
            sampler.pop("output", None)
    for prim in (p for m in doc.get("meshes") or [] for p in m.get("primitives") or []):
        for part in [prim.get("attributes") or {}, *(prim.get("targets") or [])]:
            for name in part:
                part[name] = "accessor"
        if "indices" in prim:
            prim["indices"] = "accessor"
    for skin in doc.get("skins") or []:
        if "inverseBindMatrices" in skin:
            skin["inverseBindMatrices"] = "accessor"
    for image in doc.get("images") or []:
        if "bufferView" in image:
            image["bufferView"] = "view"
    return doc


def non_animation_data(path: Path) -> list[tuple[dict, bytes]]:
    """Every accessor used outside animations (in JSON order of use) as (its JSON without location, raw data),
    plus every image held in a bufferView."""
    c = load_container(path)
    out = []
    for obj, key in accessor_refs(c.doc, animations=False):
        acc = {k: v for k, v in c.doc["accessors"][obj[key]].items() if k not in ("bufferView", "byteOffset")}
        acc.pop("sparse", None)
        out.append((acc, read_accessor_raw(c.doc, c.buffers, obj[key]).tobytes()))
    for image in c.doc.get("images") or []:
        if "bufferView" in image:
            view = c.doc["bufferViews"][image["bufferView"]]
            start = view.get("byteOffset", 0)
            out.append(
                ({"image": image.get("mimeType")}, c.buffers[view["buffer"]][start : start + view["byteLength"]])
            )
    return out


def assert_tracks_equal(clip_a: Clip, clip_b: Clip) -> None:
    assert [t.id for t in clip_a.tracks] == [t.id for t in clip_b.tracks]
    for a, b in zip(clip_a.tracks, clip_b.tracks, strict=True):
        assert (a.kind, a.joint, a.interpolation, a.storage) == (b.kind, b.joint, b.interpolation, b.storage), a.id
        np.testing.assert_array_equal(a.times, b.times, err_msg=a.id)
        np.testing.assert_array_equal(a.values, b.values, err_msg=a.id)
        if a.interpolation == Interpolation.CUBICSPLINE:
            np.testing.assert_array_equal(a.in_tangents, b.in_tangents, err_msg=a.id)
            np.testing.assert_array_equal(a.out_tangents, b.out_tangents, err_msg=a.id)


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture()
def scene(tmp_path: Path):
    builder, expected = build_scene()
    return builder, expected, builder.write(tmp_path / "scene.glb")


# --------------------------------------------------------------------------------------------- reading


@pytest.mark.parametrize("mode", list(MODES))
def test_every_encoding_decodes_in_every_container(tmp_path: Path, mode: str) -> None:
    builder, expected = build_scene()
    doc = GltfDocument.open(builder.write(tmp_path / f"scene{MODES[mode]}", mode))
    clips = {c.name: c for c in doc.animations.clips}
    assert list(clips) == ["Main", "Second"]
    assert len(expected) == 9
    for e in expected:
        a = list(clips).index(e.clip)
        track = clips[e.clip].track(f"anim{a}/ch{e.channel}")
        assert track.kind == Kind(e.path)
        assert track.interpolation == Interpolation(e.interpolation)
        assert track.storage == Storage(e.storage)
        assert clips[e.clip].skeleton.joints[track.joint].name == ["hand", "root", "arm", "morph", "prop"][e.node]
        np.testing.assert_array_equal(track.times, e.times)
        values = track.values  # rotations within the reader's tolerance are kept as stored (D9): played normalized
        if track.kind == Kind.ROTATION:
            values = values / np.linalg.norm(values, axis=-1, keepdims=True)
        np.testing.assert_allclose(values, e.values, rtol=0, atol=1e-12)
        if e.in_tangents is not None:
            np.testing.assert_allclose(track.in_tangents, e.in_tangents, rtol=0, atol=1e-12)
            np.testing.assert_allclose(track.out_tangents, e.out_tangents, rtol=0, atol=1e-12)
    # shared input accessor: three samplers of "Main" use input 0..1 s at 11 keys; groups stay one per sampler
    main = clips["Main"]
    assert [t.group for t in main.tracks] == [f"anim0/s{s}" for s in range(6)]
    assert doc.animations.notes == [
        "animation 1 (Second) channel 3: KHR_animation_pointer is not reduced; left untouched"
    ]


def test_skeleton_is_the_node_forest_parents_first(scene) -> None:
    _, _, path = scene
    skel = GltfDocument.open(path).animations.clips[0].skeleton
    assert skel.names == ["root", "arm", "hand", "prop", "morph"]
    assert skel.parents.tolist() == [-1, 0, 1, 2, 0]
    assert (skel.meters_per_unit, skel.up_axis) == (1.0, "Y")
    prop = skel.joints[3]  # matrix: translation (0, .25, 0), 90 degrees about Z, uniform scale 2
    np.testing.assert_allclose(prop.translation, [0, 0.25, 0])
    np.testing.assert_allclose(prop.scale, [2, 2, 2])
    assert np.degrees(quat.angle(prop.rotation, quat.axis_angle("Z", np.radians(90.0)))) < 1e-9
    np.testing.assert_allclose(skel.joints[2].translation, [0.5, 0, 0])


def test_matrix_with_negative_determinant_and_shear(tmp_path: Path) -> None:
    b, _ = build_scene()
    m = np.eye(4)
    m[:3, :3] = [[-1.0, 0.3, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # mirror in X plus shear
    b.doc["nodes"][4]["matrix"] = [float(x) for x in m.T.reshape(-1)]
    doc = GltfDocument.open(b.write(tmp_path / "shear.glb"))
    prop = doc.animations.clips[0].skeleton.joints[3]
    assert np.linalg.det(quat.to_matrix(prop.rotation)) == pytest.approx(1.0)
    assert np.prod(prop.scale) < 0
    assert any("node 4 (prop): matrix has shear" in n for n in doc.animations.notes)


def test_non_unit_float_rotations_are_normalized_with_a_note(tmp_path: Path) -> None:
    b, _ = build_scene()
    acc = b.doc["accessors"][b.doc["animations"][0]["samplers"][0]["output"]]
    view = b.doc["bufferViews"][acc["bufferView"]]
    raw = np.frombuffer(b.bin, np.float32, acc["count"] * 4, view["byteOffset"]).copy() * 1.05
    b.bin[view["byteOffset"] : view["byteOffset"] + raw.nbytes] = raw.tobytes()
    doc = GltfDocument.open(b.write(tmp_path / "long.glb"))
    np.testing.assert_allclose(np.linalg.norm(doc.animations.clips[0].tracks[0].values, axis=1), 1.0, atol=1e-12)
    assert any("sampler 0: rotation keys not unit length" in n for n in doc.animations.notes)


# --------------------------------------------------------------------------------------------- writing


@pytest.mark.parametrize("mode", ["glb", "gltf", "data-gltf-buffer"])
def test_round_trip_and_thinning_of_the_scene(tmp_path: Path, node_modules: Path, mode: str) -> None:
    builder, _ = build_scene()
    src = builder.write(tmp_path / f"scene{MODES[mode]}", mode)
    before = sha(src)
    doc = GltfDocument.open(src)
    same, thinned = tmp_path / f"same{MODES[mode]}", tmp_path / f"thin{MODES[mode]}"
    doc.save(doc.animations.clips, same)
    clips = [thin(c) for c in doc.animations.clips]
    doc.save(clips, thinned)
    (tmp_path / "again").mkdir()
    again = tmp_path / "again" / thinned.name
    doc.save(clips, again)
    assert sha(src) == before
    if mode == "gltf":  # .gltf input -> .gltf + <stem>.bin
        assert json.loads(thinned.read_text())["buffers"][0]["uri"] == "thin.bin"
        assert (tmp_path / "thin.bin").read_bytes() == (tmp_path / "again" / "thin.bin").read_bytes()
    elif mode.startswith("data-"):  # self-contained .gltf input -> one self-contained .gltf (qa D7)
        assert json.loads(thinned.read_text())["buffers"][0]["uri"].startswith("data:application/gltf-buffer;")
        assert not (tmp_path / "thin.bin").exists()
    assert thinned.read_bytes() == again.read_bytes()

    reports = validate(node_modules, [src, same, thinned])
    for path in (src, same, thinned):
        assert errors_of(reports[str(path)]) == [], path
        assert unused_objects(reports[str(path)]) == []
    for out, want in ((same, doc.animations.clips), (thinned, clips)):
        back = GltfDocument.open(out)
        for a, b in zip(want, back.animations.clips, strict=True):
            assert_tracks_equal(a, b)
        assert masked_json(back._container.doc) == masked_json(doc._container.doc)
        assert non_animation_data(out) == non_animation_data(src)

        # the KHR_animation_pointer sampler kept its data
        def pointer_data(path: Path) -> bytes:
            c = load_container(path)
            sampler = c.doc["animations"][1]["samplers"][c.doc["animations"][1]["channels"][3]["sampler"]]
            return b"".join(read_accessor_raw(c.doc, c.buffers, sampler[k]).tobytes() for k in ("input", "output"))

        assert pointer_data(out) == pointer_data(src)


def test_no_change_keeps_samplers_and_thinning_shares_inputs(scene, tmp_path: Path) -> None:
    _, _, src = scene
    doc = GltfDocument.open(src)
    doc.save(doc.animations.clips, tmp_path / "same.glb")
    orig, same = load_container(src).doc, load_container(tmp_path / "same.glb").doc
    assert len(same["accessors"]) == len(orig["accessors"])
    assert same["accessors"][orig["animations"][0]["samplers"][4]["output"]].get("sparse")  # sparse kept as is
    doc.save([thin(c) for c in doc.animations.clips], tmp_path / "thin.glb")
    out = load_container(tmp_path / "thin.glb").doc
    inputs = [s["input"] for s in out["animations"][0]["samplers"]]
    assert inputs[0] == inputs[1] == inputs[3]  # byte-identical kept times share one accessor
    assert len(set(inputs)) == 3
    acc = out["accessors"][inputs[0]]
    assert (acc["count"], acc["min"], acc["max"]) == (6, [0.0], [1.0])
    assert out["asset"] == orig["asset"] and out["extras"] == orig["extras"]
    assert out["animations"][0]["extras"] == {"take": 1}
    assert out["animations"][0]["samplers"][2]["interpolation"] == "CUBICSPLINE"
    assert "interpolation" not in out["animations"][0]["samplers"][0]
    weights = out["accessors"][out["animations"][0]["samplers"][4]["output"]]
    assert weights["count"] == 5 * 2 and "sparse" not in weights
    # one buffer, 4-byte aligned views inside it, every view and accessor referenced
    (buffer,) = out["buffers"]
    assert all(
        v["byteOffset"] % 4 == 0 and v["byteOffset"] + v["byteLength"] <= buffer["byteLength"]
        for v in out["bufferViews"]
    )
    used_views = {a["bufferView"] for a in out["accessors"] if "bufferView" in a}
    used_views |= {
        a["sparse"][p]["bufferView"] for a in out["accessors"] if "sparse" in a for p in ("indices", "values")
    }
    assert used_views == set(range(len(out["bufferViews"])))
    assert {o[k] for o, k in accessor_refs(out)} == set(range(len(out["accessors"])))


PRIOR = {"version": 1, "max_error_m": 0.002, "error_m": 0.0015, "weights_error": 0.0004, "sample_rate_hz": 30.0}
"""A provenance dict as kfusd.compress records it (see kfusd.model.checked_prior)."""


def unsigned(prior: dict) -> dict:
    """``prior`` without the digest of the keys kfusd's writers add (kfusd.provenance), which must be there."""
    assert len(prior["keys_sha256"]) == 64, prior
    return {k: v for k, v in prior.items() if k != "keys_sha256"}


@pytest.mark.parametrize("mode", ["glb", "gltf"])
def test_provenance_is_recorded_in_extras_of_changed_animations_only(scene, tmp_path: Path, mode: str) -> None:
    """A clip whose keys changed writes its ``prior`` as ``animations[i].extras.kfusd``, after the animation's
    own extras (kept); a clip left as read writes nothing, whatever its prior. Same clips, same bytes; the reader
    puts it back on the clip."""
    _, _, src = scene
    doc = GltfDocument.open(src)
    main, second = doc.animations.clips
    assert main.prior is None and second.prior is None
    clips = [dataclasses.replace(thin(main), prior=PRIOR), dataclasses.replace(second, prior=PRIOR)]
    suffix = MODES[mode]
    first, again = tmp_path / f"a{suffix}", tmp_path / f"b{suffix}"
    doc.save(clips, first)
    doc.save(clips, again)
    assert first.read_bytes().replace(b'"a.bin"', b'"b.bin"') == again.read_bytes()
    if mode == "gltf":
        assert sha(tmp_path / "a.bin") == sha(tmp_path / "b.bin")
    out = load_container(first).doc
    assert unsigned(out["animations"][0]["extras"]["kfusd"]) == PRIOR and out["animations"][0]["extras"]["take"] == 1
    assert list(out["animations"][0]["extras"]) == ["take", "kfusd"]
    assert list(out["animations"][0]["extras"]["kfusd"]) == [*PRIOR, "keys_sha256"]
    assert "extras" not in out["animations"][1]
    back = GltfDocument.open(first).animations.clips
    assert unsigned(back[0].prior) == PRIOR and back[1].prior is None
    assert not any("kfusd" in n for n in GltfDocument.open(first).animations.notes)


def test_provenance_follows_the_clip_when_saved_again(scene, tmp_path: Path) -> None:
    """Re-thinned with another prior: replaced in place; with prior None: the stale entry goes (it described other
    keys) and the other extras stay; an animation whose only extra was kfusd's loses its extras."""
    _, _, src = scene
    doc = GltfDocument.open(src)
    main, second = doc.animations.clips
    doc.save(
        [dataclasses.replace(thin(main), prior=PRIOR), dataclasses.replace(thin(second), prior=PRIOR)],
        tmp_path / "a.glb",
    )
    doc = GltfDocument.open(tmp_path / "a.glb")
    main, second = doc.animations.clips
    newer = {**PRIOR, "error_m": 0.0019, "sample_rate_hz": None}
    doc.save([dataclasses.replace(thin(main), prior=newer)], tmp_path / "b.glb")
    out = load_container(tmp_path / "b.glb").doc
    assert out["animations"][0]["extras"]["take"] == 1 and unsigned(out["animations"][0]["extras"]["kfusd"]) == newer
    assert list(out["animations"][1]["extras"]) == ["kfusd"]  # not given: left as it was
    assert unsigned(out["animations"][1]["extras"]["kfusd"]) == PRIOR
    doc.save(
        [dataclasses.replace(thin(main), prior=None), dataclasses.replace(thin(second), prior=None)], tmp_path / "c.glb"
    )
    out = load_container(tmp_path / "c.glb").doc
    assert out["animations"][0]["extras"] == {"take": 1}
    assert "extras" not in out["animations"][1]


@pytest.mark.parametrize(
    ("kfusd", "why"),
    [
        ({"version": 2, "error_m": 0.001}, "version 2 is not 1"),
        ({"version": 1}, "error_m None is not a finite number"),
        ({"version": 1, "error_m": -0.001}, "error_m -0.001 is not a finite number >= 0"),
        ({"version": 1, "error_m": 0.001, "sample_rate_hz": 0}, "sample_rate_hz must be positive"),
        ("spent 1 mm", "not an object"),
    ],
)
def test_malformed_provenance_is_ignored_with_a_note(tmp_path: Path, kfusd: object, why: str) -> None:
    builder, _ = build_scene()
    builder.doc["animations"][0]["extras"]["kfusd"] = kfusd
    doc = GltfDocument.open(builder.write(tmp_path / "odd.glb"))
    assert doc.animations.clips[0].prior is None
    (note,) = [n for n in doc.animations.notes if "extras.kfusd" in n]
    assert note.startswith("animation 0 (Main): extras.kfusd ignored") and why in note, note


def test_provenance_with_extras_that_are_not_an_object_is_not_written_and_says_so(tmp_path: Path) -> None:
    builder, _ = build_scene()
    builder.doc["animations"][0]["extras"] = "made by hand"
    doc = GltfDocument.open(builder.write(tmp_path / "odd.glb"))
    doc.save([dataclasses.replace(thin(doc.animations.clips[0]), prior=PRIOR)], tmp_path / "out.glb")
    assert load_container(tmp_path / "out.glb").doc["animations"][0]["extras"] == "made by hand"
    assert any("could not record what it spent" in n for n in doc.save_notes), doc.save_notes


def test_an_output_whose_bin_would_replace_a_buffer_of_the_input_is_refused(tmp_path: Path) -> None:
    """``scene.gltf`` reads ``data.bin``; writing ``data.gltf`` (whose buffer is ``data.bin``) would modify the
    input, so it is refused before anything is written. In place, the input's own .bin is replaced as usual."""
    builder, _ = build_scene()
    builder.write(tmp_path / "data.gltf", mode="gltf")
    (tmp_path / "data.gltf").rename(tmp_path / "scene.gltf")
    before = {p.name: sha(p) for p in tmp_path.iterdir()}
    doc = GltfDocument.open(tmp_path / "scene.gltf")
    clips = [thin(c) for c in doc.animations.clips]
    with pytest.raises(UsageError, match=r"its buffer data.bin would replace buffer 0 of the input \('data.bin'\)"):
        doc.save(clips, tmp_path / "data.gltf")
    assert {p.name: sha(p) for p in tmp_path.iterdir()} == before
    doc.save(clips, tmp_path / "data.glb")  # a GLB has no .bin: fine
    assert doc.save(clips, tmp_path / "scene.gltf") == [tmp_path / "scene.gltf", tmp_path / "scene.bin"]
    assert sha(tmp_path / "data.bin") == before["data.bin"]


def test_partial_clip_keeps_other_tracks(scene, tmp_path: Path) -> None:
    _, _, src = scene
    doc = GltfDocument.open(src)
    main, second = doc.animations.clips
    only = main.with_tracks([main.tracks[0].subset([0, 5, 10])])
    doc.save([only], tmp_path / "partial.glb")
    back = GltfDocument.open(tmp_path / "partial.glb").animations.clips
    assert back[0].tracks[0].keys == 3
    assert_tracks_equal(main.with_tracks(main.tracks[1:]), back[0].with_tracks(back[0].tracks[1:]))
    assert_tracks_equal(second, back[1])


def test_storage_override_requantizes(scene, tmp_path: Path, node_modules: Path) -> None:
    _, _, src = scene
    doc = GltfDocument.open(src)
    main = doc.animations.clips[0]
    tracks = list(main.tracks)
    tracks[0] = tracks[0].with_keys(tracks[0].times, tracks[0].values)
    tracks[0].storage = Storage.INT16_NORM
    tracks[3].storage = Storage.FLOAT32
    doc.save([main.with_tracks(tracks)], tmp_path / "q.glb")
    out = load_container(tmp_path / "q.glb").doc
    acc0 = out["accessors"][out["animations"][0]["samplers"][0]["output"]]
    acc3 = out["accessors"][out["animations"][0]["samplers"][3]["output"]]
    assert (acc0["componentType"], acc0["normalized"]) == (SHORT, True)
    assert acc3["componentType"] == FLOAT and "normalized" not in acc3
    back = GltfDocument.open(tmp_path / "q.glb").animations.clips[0]
    assert back.tracks[0].storage == Storage.INT16_NORM
    assert np.abs(back.tracks[0].values - main.tracks[0].values).max() < 2.0 / 32767
    unit = main.tracks[3].values / np.linalg.norm(main.tracks[3].values, axis=-1, keepdims=True)  # stored unit
    np.testing.assert_allclose(back.tracks[3].values, unit, atol=1e-7)
    assert errors_of(validate(node_modules, [tmp_path / "q.glb"])[str(tmp_path / "q.glb")]) == []
    bad = list(main.tracks)
    bad[1] = bad[1].with_keys(bad[1].times, bad[1].values)
    bad[1].storage = Storage.INT16_NORM  # translation: glTF allows float only
    with pytest.raises(UsageError, match="translation as int16n"):
        doc.save([main.with_tracks(bad)], tmp_path / "bad.glb")
    assert not (tmp_path / "bad.glb").exists()


def test_container_conversion_and_default_output(scene, tmp_path: Path) -> None:
    _, _, src = scene
    doc = GltfDocument.open(src)
    assert doc.default_output() == src.with_name("scene.kf.glb")
    doc.save(doc.animations.clips, tmp_path / "as_text.gltf", binary=False)
    text = GltfDocument.open(tmp_path / "as_text.gltf")
    assert (tmp_path / "as_text.bin").is_file()
    text.save(text.animations.clips, tmp_path / "back.glb", binary=True)
    assert GltfDocument.open(tmp_path / "back.glb").default_output().name == "back.kf.glb"
    for a, b in zip(doc.animations.clips, GltfDocument.open(tmp_path / "back.glb").animations.clips, strict=True):
        assert_tracks_equal(a, b)
    assert text.default_output().name == "as_text.kf.gltf"
    text.save(text.animations.clips, tmp_path / "by_suffix.glb")  # binary=None: the suffix decides
    assert (tmp_path / "by_suffix.glb").read_bytes()[:4] == b"glTF"
    doc.save(doc.animations.clips, tmp_path / "by_suffix.gltf")
    assert json.loads((tmp_path / "by_suffix.gltf").read_text())["buffers"][0]["uri"] == "by_suffix.bin"
    doc.save(doc.animations.clips, tmp_path / "other_suffix.bin.tmp")  # unknown suffix: the input's container
    assert (tmp_path / "other_suffix.bin.tmp").read_bytes()[:4] == b"glTF"


def test_from_pygltflib_reads_the_in_memory_object(tmp_path: Path) -> None:
    pygltflib = pytest.importorskip("pygltflib")
    b, _ = build_scene()
    for name, mode in (("scene.glb", "glb"), ("scene.gltf", "gltf"), ("embedded.gltf", "data-gltf-buffer")):
        src = b.write(tmp_path / name, mode)
        g = pygltflib.GLTF2().load(str(src))
        g.animations[0].name = "Renamed in memory"
        doc = GltfDocument.from_pygltflib(g)
        assert [c.name for c in doc.animations.clips] == ["Renamed in memory", "Second"]
        reference = GltfDocument.open(src)
        for a, b_ in zip(reference.animations.clips, doc.animations.clips, strict=True):
            assert_tracks_equal(a, b_)
        written = doc.save([thin(c) for c in doc.animations.clips], tmp_path / f"out_{name}")
        assert written[0] == tmp_path / f"out_{name}" and all(p.is_file() for p in written)
        # a .glb, and a .gltf whose buffers were all data: URIs (written self-contained), are one file
        assert len(written) == (1 if mode in ("glb", "data-gltf-buffer") else 2)
        back = GltfDocument.open(written[0])
        assert back.animations.clips[0].name == "Renamed in memory"
        assert back.animations.clips[0].tracks[0].keys == 6
        assert g.animations[0].samplers[0].input == b.doc["animations"][0]["samplers"][0]["input"]  # unchanged


def test_outputs_load_in_pygltflib(scene, tmp_path: Path) -> None:
    """A second, independent reader accepts the output and sees the same asset block and animations."""
    pygltflib = pytest.importorskip("pygltflib")
    _, _, src = scene
    doc = GltfDocument.open(src)
    doc.save([thin(c) for c in doc.animations.clips], tmp_path / "thin.glb")
    g = pygltflib.GLTF2().load(str(tmp_path / "thin.glb"))
    assert g.asset.generator == "kfusd test builder" and g.asset.copyright == "CC0 kfusd tests"
    assert [a.name for a in g.animations] == ["Main", "Second"]
    assert len(g.binary_blob()) == g.buffers[0].byteLength
    assert g.accessors[g.animations[0].samplers[0].input].count == 6


def test_save_notes_name_relative_files_a_new_folder_breaks(tmp_path: Path) -> None:
    b, _ = build_scene()
    b.doc["images"] = [{"uri": "texture.png"}]
    src = b.write(tmp_path / "scene.gltf", "gltf")
    doc = GltfDocument.open(src)
    doc.save(doc.animations.clips, tmp_path / "beside.gltf")
    assert doc.save_notes == []
    (tmp_path / "elsewhere").mkdir()
    doc.save(doc.animations.clips, tmp_path / "elsewhere" / "moved.gltf")
    assert len(doc.save_notes) == 1 and "'texture.png'" in doc.save_notes[0]


def test_shared_sampler_is_split_when_channels_diverge(tmp_path: Path) -> None:
    b, _ = build_scene()
    anim = b.doc["animations"][0]
    anim["channels"].append({"sampler": 0, "target": {"node": 4, "path": "rotation"}})  # shares sampler 0
    del b.doc["nodes"][4]["matrix"]
    src = b.write(tmp_path / "shared.glb")
    doc = GltfDocument.open(src)
    main = doc.animations.clips[0]
    assert main.tracks[0].group == main.tracks[-1].group == "anim0/s0"
    tracks = list(main.tracks)
    tracks[-1] = tracks[-1].subset([0, 10])
    doc.save([main.with_tracks(tracks)], tmp_path / "split.glb")
    out = load_container(tmp_path / "split.glb").doc["animations"][0]
    assert out["channels"][-1]["sampler"] == len(out["samplers"]) - 1 == 6
    back = GltfDocument.open(tmp_path / "split.glb").animations.clips[0]
    assert back.tracks[-1].keys == 2 and back.tracks[0].keys == 11


# --------------------------------------------------------------------------------------------- bad input


def _break_doc(b: Builder, how: str) -> None:
    d = b.doc
    s0 = d["animations"][0]["samplers"][0]
    if how == "accessor index":
        s0["input"] = 999
    elif how == "bufferView index":
        d["accessors"][s0["output"]]["bufferView"] = 999
    elif how == "mesh accessor index":
        d["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = 77
    elif how == "count mismatch":
        d["accessors"][s0["output"]]["count"] -= 1
    elif how == "huge count":
        d["accessors"][s0["output"]]["count"] = 2**31
    elif how == "huge count without bufferView":
        d["accessors"][s0["input"]]["count"] = 2**31
        del d["accessors"][s0["input"]]["bufferView"]
    elif how == "view past buffer":
        d["bufferViews"][0]["byteLength"] = 10**9
    elif how == "bad sampler":
        d["animations"][0]["channels"][0]["sampler"] = 42
    elif how == "target node":
        d["animations"][0]["channels"][0]["target"]["node"] = 42
    elif how == "cycle":
        d["nodes"][4]["children"] = [1]
    elif how == "interpolation":
        s0["interpolation"] = "BEZIER"
    elif how == "translation as short":
        d["accessors"][d["animations"][0]["samplers"][1]["output"]].update(componentType=SHORT, normalized=True)
    elif how == "meshopt animation view":
        d["bufferViews"][d["accessors"][s0["output"]]["bufferView"]]["extensions"] = {
            "EXT_meshopt_compression": {
                "buffer": 0,
                "byteLength": 4,
                "byteStride": 16,
                "count": 1,
                "mode": "ATTRIBUTES",
            }
        }
    else:
        raise AssertionError(how)


def _poke(b: Builder, accessor: int, row: int, values: list[float]) -> None:
    acc = b.doc["accessors"][accessor]
    start = b.doc["bufferViews"][acc["bufferView"]]["byteOffset"] + row * 4 * len(values)
    b.bin[start : start + 4 * len(values)] = np.asarray(values, np.float32).tobytes()


BROKEN_DOCS = {
    "accessor index": "accessor index 999 out of range",
    "bufferView index": "bufferView index 999 out of range",
    "mesh accessor index": "accessor index 77 out of range",
    "count mismatch": "output has 10 elements, expected 11",
    "huge count": "accessor 6: data runs past the end of bufferView 6",
    "huge count without bufferView": "implausibly large",
    "view past buffer": "outside buffer 0",
    "bad sampler": "sampler 42 out of range",
    "target node": "target node 42 out of range",
    "cycle": "contains a cycle",
    "interpolation": "unknown interpolation 'BEZIER'",
    "translation as short": "not allowed for translation",
    "meshopt animation view": "EXT_meshopt_compression: count 1 x byteStride 16 = 16 bytes, but the bufferView",
}


def _expect_input_error(path: Path, match: str) -> None:
    before = sha(path)
    with pytest.raises(InputError) as info:
        GltfDocument.open(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path)), message
    assert match in message, message
    assert sha(path) == before


@pytest.mark.parametrize("how", list(BROKEN_DOCS))
def test_malformed_documents_are_refused(tmp_path: Path, how: str) -> None:
    b, _ = build_scene()
    _break_doc(b, how)
    _expect_input_error(b.write(tmp_path / "bad.glb"), BROKEN_DOCS[how])


@pytest.mark.parametrize(
    ("how", "match"),
    [
        ("times not increasing", "not strictly increasing (key 3"),
        ("time NaN", "key times are not finite"),
        ("value NaN", "output values are not finite"),
        ("zero quaternion", "rotation key 2 is a zero quaternion"),
    ],
)
def test_bad_sampler_data_is_refused(tmp_path: Path, how: str, match: str) -> None:
    b, _ = build_scene()
    s0 = b.doc["animations"][0]["samplers"][0]
    if how == "times not increasing":
        _poke(b, s0["input"], 3, [0.1])
    elif how == "time NaN":
        _poke(b, s0["input"], 5, [float("nan")])
    elif how == "value NaN":
        _poke(b, b.doc["animations"][0]["samplers"][1]["output"], 2, [0.0, float("nan"), 0.0])
    else:
        _poke(b, s0["output"], 2, [0.0, 0.0, 0.0, 0.0])
    _expect_input_error(b.write(tmp_path / "bad.glb"), match)


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"", "shorter than the 12-byte header"),
        (b"GLTF" + b"\0" * 40, "magic b'GLTF'"),
        ("truncate", "GLB is truncated"),
        ("json", "invalid glTF JSON"),
        ("nan json", "invalid glTF JSON"),
        ("version", "not a glTF 2.0 asset"),
        ("no bin", "no BIN chunk"),
    ],
)
def test_broken_containers_are_refused(tmp_path: Path, data: object, match: str) -> None:
    b, _ = build_scene()
    path = tmp_path / "bad.glb"
    glb = b.glb()
    if data == "truncate":
        path.write_bytes(glb[: len(glb) // 2])
    elif data in ("json", "nan json", "version", "no bin"):
        text = {"json": b'{"asset": {"version": "2.0"}, ', "nan json": b'{"asset": {"version": "2.0"}, "x": NaN}'}
        if data == "version":
            body = b'{"asset": {"version": "1.0"}}'
        elif data == "no bin":
            body = json.dumps({"asset": {"version": "2.0"}, "buffers": [{"byteLength": 4}]}).encode()
        else:
            body = text[data]
        body += b" " * (-len(body) % 4)
        chunk = len(body).to_bytes(4, "little") + (0x4E4F534A).to_bytes(4, "little") + body
        path.write_bytes(b"glTF" + (2).to_bytes(4, "little") + (12 + len(chunk)).to_bytes(4, "little") + chunk)
    else:
        path.write_bytes(data)  # type: ignore[arg-type]
    _expect_input_error(path, match)


@pytest.mark.parametrize(
    "uri",
    [
        "../outside.bin",
        "sub/../../outside.bin",
        "%2E%2E/outside.bin",
        "/etc/passwd",
        "file:///etc/passwd",
        "http://example.com/a.bin",
        "C:/a.bin",
        "data:text/plain;base64,AAAA",
        "data:application/octet-stream,AAAA",
    ],
)
def test_unsafe_or_unsupported_buffer_uris_are_refused(tmp_path: Path, uri: str) -> None:
    b, _ = build_scene()
    (tmp_path / "outside.bin").write_bytes(bytes(b.bin))
    folder = tmp_path / "asset"
    folder.mkdir()
    path = b.write(folder / "scene.gltf", "gltf")
    doc = json.loads(path.read_text())
    doc["buffers"][0]["uri"] = uri
    path.write_text(json.dumps(doc))
    _expect_input_error(path, "buffer 0")


def test_missing_bin_and_short_buffer_are_refused(tmp_path: Path) -> None:
    b, _ = build_scene()
    path = b.write(tmp_path / "scene.gltf", "gltf")
    (tmp_path / "scene.bin").write_bytes(bytes(b.bin[:100]))
    _expect_input_error(path, "byteLength is")
    (tmp_path / "scene.bin").unlink()
    _expect_input_error(path, "buffer 0: file 'scene.bin' not found")


def test_gltfpack_meshopt_output_is_read(tmp_path: Path, node_modules: Path) -> None:
    """EXT_meshopt_compression (required with -c, used with a fallback with -cf) is decoded, not refused (issue 18;
    the thinning and its bound are tested in tests/test_web.py)."""
    pytest.importorskip("meshopt", reason="the web extra is not installed")
    b, _ = build_scene()
    src = b.write(tmp_path / "scene.glb")
    for flag in ("-c", "-cf"):
        out = tmp_path / f"packed{flag}.glb"
        subprocess.run(
            ["node", str(node_modules / "gltfpack" / "cli.js"), "-i", str(src), "-o", str(out), flag],
            check=True,
            capture_output=True,
            timeout=120,
        )
        assert GltfDocument.open(out).animations.clips


# --------------------------------------------------------------------------------------------- corpus


@pytest.fixture(scope="module")
def corpus_outputs(corpus: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """For every corpus glTF: the source, a no-change copy, a thinned copy and the thinned copy written again
    into another folder (same file name), with input hashes before and after."""
    out_dir = tmp_path_factory.mktemp("gltf_corpus")
    runs: dict[str, dict] = {}
    for rel in CORPUS_FILES:
        src = corpus / "gltf" / rel
        if not src.is_file():
            continue
        before = sha(src)
        doc = GltfDocument.open(src)
        folder = out_dir / rel.replace("/", "_").rsplit(".", 1)[0]
        (folder / "again").mkdir(parents=True)
        same, thinned = folder / f"same{src.suffix}", folder / f"thin{src.suffix}"
        clips = [thin(c) for c in doc.animations.clips]
        doc.save(doc.animations.clips, same)
        doc.save(clips, thinned)
        doc.save(clips, folder / "again" / thinned.name)
        runs[rel] = {
            "src": src,
            "doc": doc,
            "clips": clips,
            "same": same,
            "thin": thinned,
            "again": folder / "again" / thinned.name,
            "hashes": (before, sha(src)),
        }
    if not runs:
        pytest.skip("no glTF files in the corpus")
    return runs


@pytest.fixture(scope="module")
def corpus_reports(corpus_outputs: dict[str, dict], node_modules: Path) -> dict[str, dict]:
    files = [run[k] for run in corpus_outputs.values() for k in ("src", "same", "thin")]
    return validate(node_modules, files)


def _run(corpus_outputs: dict[str, dict], rel: str) -> dict:
    if rel not in corpus_outputs:
        pytest.skip(f"{rel} not in the corpus")
    return corpus_outputs[rel]


@pytest.mark.corpus
@pytest.mark.parametrize("rel", CORPUS_FILES)
def test_corpus_round_trip_keeps_everything_else(corpus_outputs: dict[str, dict], rel: str) -> None:
    run = _run(corpus_outputs, rel)
    doc: GltfDocument = run["doc"]
    assert run["hashes"][0] == run["hashes"][1], "input modified"
    assert doc.animations.clips and all(c.tracks for c in doc.animations.clips)
    for key, want in (("same", doc.animations.clips), ("thin", run["clips"])):
        back = GltfDocument.open(run[key])
        assert [c.name for c in back.animations.clips] == [c.name for c in want]
        for a, b in zip(want, back.animations.clips, strict=True):
            assert_tracks_equal(a, b)
            assert back.animations.clips[0].skeleton.names == doc.animations.clips[0].skeleton.names
        assert masked_json(back._container.doc) == masked_json(doc._container.doc)
        assert non_animation_data(run[key]) == non_animation_data(run["src"])
    assert run["thin"].read_bytes() == run["again"].read_bytes()
    if run["src"].suffix == ".gltf" and all(
        b.get("uri", "").startswith("data:") for b in doc._container.doc["buffers"]
    ):
        assert not run["thin"].with_suffix(".bin").exists()  # a self-contained input stays one file (qa D7)
    elif run["src"].suffix == ".gltf":
        assert run["thin"].with_suffix(".bin").read_bytes() == run["again"].with_suffix(".bin").read_bytes()
    assert GltfDocument.open(run["thin"]).animations.clips[0].keys <= doc.animations.clips[0].keys


@pytest.mark.corpus
@pytest.mark.node
@pytest.mark.parametrize("rel", CORPUS_FILES)
def test_corpus_outputs_pass_the_khronos_validator(
    corpus_outputs: dict[str, dict], corpus_reports: dict[str, dict], rel: str
) -> None:
    run = _run(corpus_outputs, rel)
    source = corpus_reports[str(run["src"])]
    for key in ("same", "thin"):
        report = corpus_reports[str(run[key])]
        assert errors_of(report) == [], (key, errors_of(report))
        assert report["numWarnings"] <= source["numWarnings"], (key, report["messages"])
        assert unused_objects(report) == unused_objects(source), key


# --------------------------------------------------------------------------------------------- three.js


PLAYBACK = ROOT / "tests" / "node" / "three_playback.mjs"
PLAYBACK_CORPUS = [
    "InterpolationTest.glb",
    "BoxAnimated.glb",
    "CesiumMan.glb",
    "derived/CesiumMan_int16_rotations.glb",
    "Fox.glb",
    "SimpleSkin.gltf",
    "AnimatedMorphCube_Quantized/AnimatedMorphCube.gltf",
    "RecursiveSkeletons.glb",
]


def sample_times(clip: Clip, limit: int = 120) -> np.ndarray:
    """Every key time and the midpoints between them (at most ``limit``, evenly thinned), plus times just
    before the first key and after the last."""
    keys = clip.sample_times()
    mids = (keys[1:] + keys[:-1]) / 2
    t = np.unique(np.concatenate([keys, mids, [max(0.0, keys[0] - 0.1), keys[-1] + 0.1]]))
    if len(t) > limit:
        t = t[np.linspace(0, len(t) - 1, limit).round().astype(int)]
    return t


def three_playback(
    node_modules: Path, path: Path, times: dict[int, np.ndarray], tmp: Path, normalize_keys: bool = True
) -> dict[int, dict]:
    """three.js node world positions and morph weights per animation index at the given times."""
    request = tmp / f"{path.stem}.times.json"
    request.write_text(json.dumps({str(a): t.tolist() for a, t in times.items()}))
    cmd = ["node", str(PLAYBACK), str(node_modules), str(path), str(request)]
    proc = subprocess.run(cmd + ["--normalize-keys"] * normalize_keys, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {anim["index"]: anim for anim in json.loads(proc.stdout)["animations"]}


def assert_three_matches_kfusd(node_modules: Path, path: Path, tmp: Path) -> int:
    """three.js's node world positions (and morph weights) equal kfusd's evaluation of the file's clips.
    three.js does not renormalize dequantized rotation keys (kfusd and the spec do), so it plays them with
    normalized keys; see test_three_js_does_not_renormalize_quantized_rotations. Returns the number of values
    compared."""
    from kfusd.interpolate import evaluate
    from kfusd.kinematics import clip_world_positions

    doc = GltfDocument.open(path)
    times = {a: sample_times(c) for a, c in enumerate(doc.animations.clips)}
    played = three_playback(node_modules, path, times, tmp)
    compared = 0
    for a, clip in enumerate(doc.animations.clips):
        # the keys normalized as three.js's --normalize-keys does (the reader keeps keys within its tolerance as stored)
        unit = [
            t.with_keys(
                t.times, t.values / np.linalg.norm(t.values, axis=-1, keepdims=True), t.in_tangents, t.out_tangents
            )
            if t.kind == Kind.ROTATION and t.interpolation != Interpolation.CUBICSPLINE
            else t
            for t in clip.tracks
        ]
        ours = clip_world_positions(clip.with_tracks(unit), times[a])  # (M, J, 3)
        scale = max(1.0, float(np.abs(ours).max()))
        for node, positions in played[a]["positions"].items():
            joint = doc.joint_nodes.index(int(node))
            np.testing.assert_allclose(
                np.asarray(positions), ours[:, joint], rtol=0, atol=1e-5 * scale, err_msg=f"{path.name} {a} node {node}"
            )
            compared += ours[:, joint].size
        for track in clip.tracks:
            node = str(doc.joint_nodes[track.joint])
            if track.kind == Kind.WEIGHTS and node in played[a]["weights"]:
                np.testing.assert_allclose(
                    np.asarray(played[a]["weights"][node]), evaluate(track, times[a]), rtol=0, atol=1e-5
                )
                compared += track.components * len(times[a])
    return compared


@pytest.mark.node
def test_three_js_plays_the_scene_as_kfusd_evaluates_it(scene, tmp_path: Path, node_modules: Path) -> None:
    _, _, src = scene
    doc = GltfDocument.open(src)
    doc.save([thin(c) for c in doc.animations.clips], tmp_path / "thin.glb")
    for path in (src, tmp_path / "thin.glb"):
        assert assert_three_matches_kfusd(node_modules, path, tmp_path) > 500


@pytest.mark.corpus
@pytest.mark.node
@pytest.mark.parametrize("rel", PLAYBACK_CORPUS)
def test_three_js_plays_corpus_outputs_as_kfusd_evaluates_them(
    corpus_outputs: dict[str, dict], node_modules: Path, tmp_path: Path, rel: str
) -> None:
    run = _run(corpus_outputs, rel)
    for key in ("src", "thin"):
        assert assert_three_matches_kfusd(node_modules, run[key], tmp_path) > 0


@pytest.mark.node
def test_three_js_does_not_renormalize_quantized_rotations(scene, tmp_path: Path, node_modules: Path) -> None:
    """Documents a three.js trait the error report must not hide: BYTE-normalized rotation keys (|q| off by up
    to ~5e-3) play with a visibly scaled hierarchy unless the keys are renormalized."""
    _, _, src = scene
    doc = GltfDocument.open(src)
    second = doc.animations.clips[1]  # BYTE-normalized rotation on "arm", the parent of "hand"
    times = {1: sample_times(second)}
    raw = three_playback(node_modules, src, times, tmp_path, normalize_keys=False)[1]["positions"]
    unit = three_playback(node_modules, src, times, tmp_path, normalize_keys=True)[1]["positions"]
    hand = str(NODE_NAMES.index("hand"))
    deviation = np.abs(np.asarray(raw[hand]) - np.asarray(unit[hand])).max()
    assert 1e-4 < deviation < 5e-2


# ------------------------------------------------------------------------------ compressed meshes, extensions


def _add_translation_animation(path: Path, dest: Path, node: int) -> None:
    """Append a plain float LINEAR translation animation (in buffer 0) to a GLB written by another tool."""
    from kfusd.io.gltf_write import to_glb

    c = load_container(path)
    doc, blob = copy.deepcopy(c.doc), bytearray(c.buffers[0])
    times = np.linspace(0, 1, 9, dtype=np.float32)
    moves = np.stack([np.sin(3 * times), times, np.cos(times)], axis=1).astype(np.float32)
    for data in (times.tobytes(), moves.tobytes()):
        blob.extend(b"\0" * (-len(blob) % 4))
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        blob.extend(data)
    n = len(doc["bufferViews"])
    doc["accessors"] += [
        {"bufferView": n - 2, "componentType": FLOAT, "count": 9, "type": "SCALAR", "min": [0.0], "max": [1.0]},
        {"bufferView": n - 1, "componentType": FLOAT, "count": 9, "type": "VEC3"},
    ]
    a = len(doc["accessors"])
    doc["animations"] = [
        {
            "name": "added",
            "samplers": [{"input": a - 2, "output": a - 1}],
            "channels": [{"sampler": 0, "target": {"node": node, "path": "translation"}}],
        }
    ]
    doc["buffers"][0]["byteLength"] = len(blob)
    dest.write_bytes(to_glb(doc, bytes(blob)))


@pytest.mark.node
def test_meshopt_compressed_meshes_pass_through(tmp_path: Path, node_modules: Path) -> None:
    b, _ = build_scene()
    del b.doc["animations"]
    del b.doc["extensionsUsed"]
    static = b.write(tmp_path / "static.glb")
    packed = tmp_path / "packed.glb"
    gltfpack = [
        "node",
        str(node_modules / "gltfpack" / "cli.js"),
        "-i",
        str(static),
        "-o",
        str(packed),
        "-cf",  # meshopt with an uncompressed fallback buffer: extension used, not required
        "-kn",
    ]
    subprocess.run(gltfpack, check=True, capture_output=True, timeout=120)
    src = tmp_path / "animated.glb"
    _add_translation_animation(packed, src, node=NODE_NAMES.index("root") + 1)  # gltfpack put a node first
    doc = GltfDocument.open(src)
    doc.save([thin(c) for c in doc.animations.clips], tmp_path / "thin.glb")
    before, after = load_container(src), load_container(tmp_path / "thin.glb")
    assert after.doc["buffers"][1:] == before.doc["buffers"][1:]  # the fallback buffer, untouched
    assert after.doc["extensionsUsed"] == before.doc["extensionsUsed"]

    def compressed(c) -> list[bytes]:
        out = []
        for view in c.doc["bufferViews"]:
            ext = (view.get("extensions") or {}).get("EXT_meshopt_compression")
            if ext:
                start = ext.get("byteOffset", 0)
                out.append(c.buffers[ext["buffer"]][start : start + ext["byteLength"]])
        return out

    assert compressed(after) == compressed(before) and len(compressed(before)) >= 2
    assert GltfDocument.open(tmp_path / "thin.glb").animations.clips[0].tracks[0].keys == 5
    reports = validate(node_modules, [src, tmp_path / "thin.glb"])
    assert errors_of(reports[str(src)]) == []
    assert errors_of(reports[str(tmp_path / "thin.glb")]) == []


def test_unknown_extension_keeps_every_index(scene, tmp_path: Path) -> None:
    b, _ = build_scene()
    b.doc["extensionsUsed"].append("EXT_made_up")
    b.doc["nodes"][3]["extensions"] = {"EXT_made_up": {"bufferView": 2, "accessor": 1}}
    src = b.write(tmp_path / "unknown.glb")
    doc = GltfDocument.open(src)
    doc.save([thin(c) for c in doc.animations.clips], tmp_path / "thin.glb")
    before, after = load_container(src), load_container(tmp_path / "thin.glb")
    n = len(before.doc["accessors"])
    assert after.doc["accessors"][:n] == before.doc["accessors"]  # nothing dropped or renumbered
    assert after.doc["nodes"][3]["extensions"] == {"EXT_made_up": {"bufferView": 2, "accessor": 1}}
    assert len(after.doc["bufferViews"]) == len(before.doc["bufferViews"]) + 1
    for i in range(n):  # every original accessor still decodes to the same data at the same index
        assert (
            read_accessor_raw(after.doc, after.buffers, i).tobytes()
            == read_accessor_raw(before.doc, before.buffers, i).tobytes()
        )
    assert any("EXT_made_up" in note for note in doc.save_notes)
    back = GltfDocument.open(tmp_path / "thin.glb").animations.clips
    for a, b_ in zip([thin(c) for c in doc.animations.clips], back, strict=True):
        assert_tracks_equal(a, b_)


@pytest.mark.node
def test_gpu_instancing_indices_are_re_pointed(tmp_path: Path, node_modules: Path) -> None:
    b, _ = build_scene()
    offsets = np.array([[0, 0, 0], [2, 0, 0], [4, 0, 0]], dtype=np.float32)
    inst = b.accessor(offsets, FLOAT, "VEC3")  # after every animation accessor: its index must shift
    b.doc["nodes"][3]["extensions"] = {"EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": inst}}}
    b.doc["extensionsUsed"].append("EXT_mesh_gpu_instancing")
    src = b.write(tmp_path / "instanced.glb")
    doc = GltfDocument.open(src)
    doc.save([thin(c) for c in doc.animations.clips], tmp_path / "thin.glb")
    after = load_container(tmp_path / "thin.glb")
    index = after.doc["nodes"][3]["extensions"]["EXT_mesh_gpu_instancing"]["attributes"]["TRANSLATION"]
    assert index < inst
    assert read_accessor_raw(after.doc, after.buffers, index).tobytes() == offsets.tobytes()
    assert errors_of(validate(node_modules, [tmp_path / "thin.glb"])[str(tmp_path / "thin.glb")]) == []


@pytest.mark.node
def test_draco_compressed_meshes_pass_through(scene, tmp_path: Path, node_modules: Path) -> None:
    _, _, plain = scene
    src = tmp_path / "draco.glb"
    cli = node_modules / "@gltf-transform" / "cli" / "bin" / "cli.js"
    subprocess.run(["node", str(cli), "draco", str(plain), str(src)], check=True, capture_output=True, timeout=180)
    doc = GltfDocument.open(src)
    doc.save([thin(c) for c in doc.animations.clips], tmp_path / "thin.glb")

    def draco_bytes(path: Path) -> bytes:
        c = load_container(path)
        view = c.doc["bufferViews"][
            c.doc["meshes"][0]["primitives"][0]["extensions"]["KHR_draco_mesh_compression"]["bufferView"]
        ]
        return c.buffers[view["buffer"]][view.get("byteOffset", 0) : view.get("byteOffset", 0) + view["byteLength"]]

    assert len(draco_bytes(src)) > 0 and draco_bytes(tmp_path / "thin.glb") == draco_bytes(src)
    assert load_container(tmp_path / "thin.glb").doc["extensionsRequired"] == ["KHR_draco_mesh_compression"]
    reports = validate(node_modules, [src, tmp_path / "thin.glb"])
    assert errors_of(reports[str(tmp_path / "thin.glb")]) == errors_of(reports[str(src)]) == []
    assert unused_objects(reports[str(tmp_path / "thin.glb")]) == unused_objects(reports[str(src)])


# --------------------------------------------------------------------------------------------- robustness


def _json_paths(obj: object, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _json_paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _json_paths(v, prefix + (i,))
    return out


def _open_and_save(path: Path, out: Path) -> None:
    """Open, then (if it opened) save unchanged and with only the end keys; only InputError may escape."""
    try:
        doc = GltfDocument.open(path)
    except InputError as e:
        assert "\n" not in str(e)
        return
    doc.save(doc.animations.clips, out)
    ends = [
        c.with_tracks([t.subset([0, t.keys - 1]) if t.keys > 1 else t for t in c.tracks]) for c in doc.animations.clips
    ]
    doc.save(ends, out)
    GltfDocument.open(out)


def test_mutated_json_gives_input_errors_only(tmp_path: Path) -> None:
    """Random JSON mutations (wrong types, huge or negative indices, deleted keys): InputError or a good file."""
    b, _ = build_scene()
    base = copy.deepcopy(b.doc)
    paths = [p for p in _json_paths(base) if p]
    values = [None, -1, 0, 1, 3, 2**40, "x", [], {}, 1.5, True, [0, 1], {"a": 1}, float(2**31)]
    rng = np.random.default_rng(7)
    for _ in range(300):
        doc = copy.deepcopy(base)
        for _ in range(int(rng.integers(1, 4))):
            p = paths[int(rng.integers(len(paths)))]
            try:
                obj = doc
                for k in p[:-1]:
                    obj = obj[k]
                if rng.random() < 0.2 and isinstance(obj, dict):
                    del obj[p[-1]]
                else:
                    obj[p[-1]] = copy.deepcopy(values[int(rng.integers(len(values)))])
            except (KeyError, IndexError, TypeError):
                pass  # an earlier mutation removed the path
        b.doc = doc
        _open_and_save(b.write(tmp_path / "m.glb"), tmp_path / "out.glb")


def test_mutated_bytes_give_input_errors_only(tmp_path: Path) -> None:
    b, _ = build_scene()
    glb = b.glb()
    rng = np.random.default_rng(11)
    for _ in range(300):
        data = bytearray(glb)
        for i in rng.integers(0, len(data), size=int(rng.choice([1, 2, 8]))):
            data[i] = int(rng.integers(256))
        if rng.random() < 0.1:
            data = data[: int(rng.integers(len(data)))]
        (tmp_path / "m.glb").write_bytes(bytes(data))
        _open_and_save(tmp_path / "m.glb", tmp_path / "out.glb")


def test_new_samplers_reuse_an_original_input_with_the_same_times(scene, tmp_path: Path) -> None:
    _, _, src = scene
    doc = GltfDocument.open(src)
    main = doc.animations.clips[0]
    tracks = list(main.tracks)
    tracks[1] = tracks[1].with_keys(tracks[1].times, tracks[1].values + 0.5)  # new values, same 11 times
    doc.save([main.with_tracks(tracks)], tmp_path / "moved.glb")
    before, after = load_container(src).doc, load_container(tmp_path / "moved.glb").doc
    assert len(after["accessors"]) == len(before["accessors"])  # one new output replaced one old output
    inputs = [s["input"] for s in after["animations"][0]["samplers"]]
    assert inputs[0] == inputs[1] == inputs[3]
    back = GltfDocument.open(tmp_path / "moved.glb").animations.clips[0]
    np.testing.assert_allclose(back.tracks[1].values, main.tracks[1].values + 0.5, atol=1e-6)


@pytest.mark.parametrize("pattern", ["pulse", "zeros", "dense"])
def test_a_sparse_output_stays_sparse_where_that_is_smaller(
    scene, tmp_path: Path, node_modules: Path, pattern: str
) -> None:
    """Morph weights read from a sparse accessor are written sparse over zeros when that takes fewer bytes
    (a compressed file must not grow because its encoding was dropped), all-zero data as an accessor with no
    data at all, and densely otherwise; the file validates and reads back to the same values."""
    _, _, src = scene
    doc = GltfDocument.open(src)
    main = doc.animations.clips[0]
    weights = next(t for t in main.tracks if t.kind == Kind.WEIGHTS)
    n = weights.keys
    values = np.zeros((n, weights.components))
    if pattern == "pulse":
        values[n // 2, 0] = 0.75
    elif pattern == "dense":
        values = np.linspace(0.1, 0.9, n * weights.components).reshape(n, -1)
    changed = main.with_tracks([t.with_keys(t.times, values) if t is weights else t for t in main.tracks])
    out = tmp_path / f"{pattern}.glb"
    doc.save([changed, *doc.animations.clips[1:]], out)
    written = load_container(out).doc
    acc = written["accessors"][written["animations"][0]["samplers"][4]["output"]]
    assert acc["count"] == n * weights.components
    if pattern == "pulse":
        assert "bufferView" not in acc
        assert acc["sparse"]["count"] == 1 and acc["sparse"]["indices"]["componentType"] == 5121
    elif pattern == "zeros":
        assert "sparse" not in acc and "bufferView" not in acc
    else:
        assert "sparse" not in acc and "bufferView" in acc
    report = validate(node_modules, [out])[str(out)]
    assert errors_of(report) == []
    back = GltfDocument.open(out).animations.clips[0]
    np.testing.assert_array_equal(back.track(weights.id).values, values.astype(np.float32))
