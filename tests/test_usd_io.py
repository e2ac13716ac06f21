"""USD adapter: reading SkelAnimation into the model, writing thinned samples back (kfusd.io.usd)."""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from builders.clips import PRIOR, every_other, with_prior
from builders.usd import (
    JOINTS,
    animation_attr_paths,
    author_animation,
    author_skeleton,
    character,
    composed_snapshot,
    diff_snapshots,
    new_stage,
)
from pxr import Gf, Sdf, Usd, UsdSkel, UsdUtils, Vt

from kfusd.errors import InputError, UsageError
from kfusd.interpolate import evaluate
from kfusd.io.usd import UsdDocument
from kfusd.model import Clip, Kind, Storage

ATTR_KIND = {"rotations": Kind.ROTATION, "translations": Kind.TRANSLATION, "scales": Kind.SCALE}


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def open_stage(path: Path) -> Usd.Stage:
    stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    assert stage is not None
    return stage


def assert_thinned(original: UsdDocument, thinned_clips: list[Clip], out_path: Path) -> None:
    """The written stage: composed samples are exactly the thinned keys, equal to the original there, playing
    back (USD's own interpolation) as the kept keys interpolate; UsdSkel poses every original time."""
    out = UsdDocument.open(out_path)
    by_name = {c.name: c for c in out.animations.clips}
    for clip, orig in zip(thinned_clips, original.animations.clips, strict=True):
        got = by_name[clip.name]
        assert {t.id for t in got.tracks} == {t.id for t in orig.tracks}
        for t in clip.tracks:
            g = got.track(t.id)
            np.testing.assert_allclose(g.times, t.times, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(g.values, t.values)  # float32/half values survive exactly
            o = orig.track(t.id)
            np.testing.assert_allclose(evaluate(g, o.times), evaluate(t, o.times), atol=2e-6)
    stage = out.stage
    cache = UsdSkel.Cache()
    for root in stage.Traverse():
        if root.IsA(UsdSkel.Root):
            cache.Populate(UsdSkel.Root(root), Usd.PrimDefaultPredicate)
    for prim in stage.Traverse():
        if not prim.IsA(UsdSkel.Skeleton):
            continue
        sq = cache.GetSkelQuery(UsdSkel.Skeleton(prim))
        if not sq or not sq.GetAnimQuery():
            continue
        n = len(UsdSkel.Skeleton(prim).GetJointsAttr().Get() or [])
        for clip in original.animations.clips:
            for t in clip.sample_times():
                xf = sq.ComputeJointLocalTransforms(Usd.TimeCode(float(t) * stage.GetTimeCodesPerSecond()))
                assert len(xf) == n


# --------------------------------------------------------------------------------------------- corpus


def corpus_usd(corpus: Path) -> list[Path]:
    files = sorted((corpus / "usd").iterdir())
    assert files
    return files


@pytest.mark.corpus
def test_corpus_counts_match_inventory(corpus: Path) -> None:
    inventory = {f["file"]: f for f in json.loads((corpus / "inventory.json").read_text())["files"]}
    for path in corpus_usd(corpus):
        inv = inventory[f"usd/{path.name}"]
        doc = UsdDocument.open(path)
        assert [c.name for c in doc.animations.clips] == [a["path"] for a in inv["animations"]], path.name
        for clip, a in zip(doc.animations.clips, inv["animations"], strict=True):
            assert clip.frame_rate == inv["time_codes_per_second"]
            expected = 0
            for attr, kind in ATTR_KIND.items():
                n = a[attr]["time_samples"]
                tracks = [t for t in clip.tracks if t.kind is kind]
                if n:
                    expected += a["joints"]
                    assert len(tracks) == a["joints"], (path.name, attr)
                    assert all(t.keys == n for t in tracks)
                    assert {t.group for t in tracks} == {f"{clip.name}.{attr}"}
                    np.testing.assert_allclose(
                        tracks[0].times[[0, -1]] * clip.frame_rate, [a[attr]["t_start"], a[attr]["t_end"]], atol=1e-5
                    )
                else:
                    assert not tracks
            w = [t for t in clip.tracks if t.kind is Kind.WEIGHTS]
            if a["blendShapeWeights"]["time_samples"]:
                expected += 1
                assert len(w) == 1 and w[0].joint == -1 and w[0].components == a["blend_shapes"]
                assert w[0].keys == a["blendShapeWeights"]["time_samples"]
            assert len(clip.tracks) == expected
            skel = next((s for s in inv["skeletons"] if clip.name.startswith(s["path"].rsplit("/", 1)[0] + "/")), None)
            if skel is not None:
                assert len(clip.skeleton) == skel["joints"]


@pytest.mark.corpus
def test_corpus_round_trip_unchanged_is_equal_and_deterministic(corpus: Path, tmp_path: Path) -> None:
    for path in corpus_usd(corpus):
        before = sha(path)
        doc = UsdDocument.open(path)
        dest = tmp_path / f"{path.stem}.kf{path.suffix}"
        assert doc.save(doc.animations.clips, dest) == [dest]
        first = sha(dest)
        doc.save(doc.animations.clips, dest)
        assert sha(dest) == first, f"{path.name}: output bytes differ between two saves"
        snap_in, snap_out = composed_snapshot(doc.stage), composed_snapshot(open_stage(dest))
        assert snap_in == snap_out, diff_snapshots(snap_in, snap_out)
        assert sha(path) == before


@pytest.mark.corpus
def test_corpus_thinned_round_trip(corpus: Path, tmp_path: Path) -> None:
    for path in corpus_usd(corpus):
        doc = UsdDocument.open(path)
        clips = every_other(doc.animations.clips)
        dest = tmp_path / f"{path.stem}.thin{path.suffix}"
        doc.save(clips, dest)
        assert_thinned(doc, clips, dest)
        out = open_stage(dest)
        mask = animation_attr_paths(doc.stage)
        snap_in, snap_out = composed_snapshot(doc.stage, mask), composed_snapshot(out, mask)
        assert snap_in == snap_out, diff_snapshots(snap_in, snap_out)
        if path.suffix == ".usdz":
            with zipfile.ZipFile(path) as zin, zipfile.ZipFile(dest) as zout:
                assert zin.namelist() == zout.namelist()
                for name in zin.namelist()[1:]:
                    assert zin.read(name) == zout.read(name)
            zf = Sdf.ZipFile.Open(str(dest))
            assert all(zf.GetFileInfo(n).dataOffset % 64 == 0 for n in zf.GetFileNames())


# --------------------------------------------------------------------------------------------- built stages


def test_read_single_file_character(tmp_path: Path) -> None:
    path = character(tmp_path / "char.usda", n_times=21, tcps=30.0, start=5.0)
    doc = UsdDocument.open(path)
    assert doc.animations.format == "usd" and doc.animations.notes == []
    (clip,) = doc.animations.clips
    assert clip.name == "/Char/Skel/Anim" and clip.frame_rate == 30.0
    assert clip.skeleton.names == JOINTS
    assert list(clip.skeleton.parents) == [-1, 0, 1, 0]
    assert clip.skeleton.meters_per_unit == pytest.approx(0.01) and clip.skeleton.up_axis == "Y"
    assert len(clip.tracks) == 12
    rot = clip.track("/Char/Skel/Anim.rotations:hip/spine")
    assert rot.kind is Kind.ROTATION and rot.joint == 1 and rot.group == "/Char/Skel/Anim.rotations"
    assert rot.storage is Storage.FLOAT32
    np.testing.assert_allclose(rot.times, (5.0 + np.arange(21)) / 30.0)
    stage = doc.stage
    expected = np.asarray(stage.GetAttributeAtPath("/Char/Skel/Anim.rotations").Get(8.0))[1]
    np.testing.assert_array_equal(rot.values[3], expected)
    assert clip.track("/Char/Skel/Anim.scales:hip").storage is Storage.FLOAT16
    # rest pose decomposed from restTransforms (joint 2: 20 degrees about Z, 1 unit up)
    t, r, s = clip.skeleton.rest_pose()
    np.testing.assert_allclose(t[2], [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(r[2], [0, 0, np.sin(np.radians(10)), np.cos(np.radians(10))], atol=1e-6)
    np.testing.assert_allclose(s, 1.0, atol=1e-6)


def test_root_layer_write_keeps_everything_else(tmp_path: Path) -> None:
    path = character(tmp_path / "char.usda")
    before = sha(path)
    doc = UsdDocument.open(path)
    assert doc.default_output() == tmp_path / "char.kf.usda"
    clips = every_other(doc.animations.clips)
    written = doc.save(clips, doc.default_output())
    assert written == [tmp_path / "char.kf.usda"] and doc.write_notes == []
    assert sha(path) == before
    assert_thinned(doc, clips, written[0])
    out = Sdf.Layer.OpenAsAnonymous(str(written[0]))
    assert out.customLayerData == {"pipeline": "test", "version": 3}
    assert (out.timeCodesPerSecond, out.framesPerSecond, out.startTimeCode, out.endTimeCode) == (24, 24, 1, 21)
    assert out.defaultPrim == "Char"
    assert out.ListTimeSamplesForPath("/Char/Skel/Anim.rotations") == [1.0 + 2 * i for i in range(11)]
    mask = animation_attr_paths(doc.stage)
    assert composed_snapshot(doc.stage, mask) == composed_snapshot(open_stage(written[0]), mask)
    # deterministic, in usdc too
    again = tmp_path / "again.usda"
    doc.save(clips, again)
    assert again.read_bytes() == written[0].read_bytes()
    c1, c2 = tmp_path / "a.usdc", tmp_path / "b.usdc"
    doc.save(clips, c1)
    doc.save(clips, c2)
    assert c1.read_bytes()[:8] == b"PXR-USDC" and c1.read_bytes() == c2.read_bytes()


def test_partial_clip_keeps_absent_tracks_and_one_sample_minimum(tmp_path: Path) -> None:
    path = character(tmp_path / "char.usda")
    doc = UsdDocument.open(path)
    (clip,) = doc.animations.clips
    rot_hip = clip.track("/Char/Skel/Anim.rotations:hip")
    # only one joint's rotation track, thinned to its last key; translations reduced to a single key
    tracks = [rot_hip.subset([0, 10, 20])]
    tracks += [t.subset([0]) for t in clip.tracks if t.kind is Kind.TRANSLATION]
    written = doc.save([clip.with_tracks(tracks)], tmp_path / "out.usda")
    stage = open_stage(written[0])
    rot = stage.GetAttributeAtPath("/Char/Skel/Anim.rotations")
    assert rot.GetTimeSamples() == [1.0, 11.0, 21.0]
    original = doc.stage.GetAttributeAtPath("/Char/Skel/Anim.rotations")
    for code in (1.0, 11.0, 21.0):  # the other joints keep their original values at the kept times
        np.testing.assert_array_equal(np.asarray(rot.Get(code)), np.asarray(original.Get(code)))
    assert stage.GetAttributeAtPath("/Char/Skel/Anim.translations").GetTimeSamples() == [1.0]
    scales = stage.GetAttributeAtPath("/Char/Skel/Anim.scales")  # not in the clip: untouched
    assert scales.GetTimeSamples() == original.GetPrim().GetAttribute("scales").GetTimeSamples()


def test_reference_with_layer_offset_writes_thinned_copy(tmp_path: Path) -> None:
    anim_stage = new_stage(tmp_path / "anim.usda", tcps=48.0)
    author_animation(anim_stage, "/Anim", JOINTS, [float(i) for i in range(0, 40, 2)])
    anim_stage.SetDefaultPrim(anim_stage.GetPrimAtPath("/Anim"))
    anim_stage.GetRootLayer().Save()
    shot = new_stage(tmp_path / "shot.usda", tcps=24.0)
    root = UsdSkel.Root.Define(shot, "/Shot")
    author_skeleton(shot, "/Shot/Skel", JOINTS, "/Shot/Anim")
    shot.DefinePrim("/Shot/Anim").GetReferences().AddReference("./anim.usda", Sdf.LayerOffset(10.0, 3.0))
    shot.SetDefaultPrim(root.GetPrim())
    shot.GetRootLayer().Save()
    hashes = {p: sha(p) for p in (tmp_path / "anim.usda", tmp_path / "shot.usda")}

    doc = UsdDocument.open(tmp_path / "shot.usda")
    (clip,) = doc.animations.clips
    rot = clip.track("/Shot/Anim.rotations:hip")
    # layer code c -> stage code 10 + 3 * c * 24/48, seconds = that / 24
    np.testing.assert_allclose(rot.times, (10.0 + 1.5 * np.arange(0, 40, 2)) / 24.0)
    assert rot.joint == 0 and clip.skeleton.names == JOINTS

    clips = every_other(doc.animations.clips)
    written = doc.save(clips, tmp_path / "shot.kf.usda")
    assert written == [tmp_path / "shot.kf.usda", tmp_path / "shot.kf.anim.usda"]
    assert any("shot.kf.anim.usda" in n for n in doc.write_notes)
    assert {p: sha(p) for p in hashes} == hashes
    out_root = Sdf.Layer.OpenAsAnonymous(str(written[0]))
    ref = out_root.GetPrimAtPath("/Shot/Anim").referenceList.prependedItems[0]
    assert ref.assetPath == "./shot.kf.anim.usda" and ref.layerOffset == Sdf.LayerOffset(10.0, 3.0)
    copy = Sdf.Layer.OpenAsAnonymous(str(written[1]))
    assert copy.timeCodesPerSecond == 48 and copy.defaultPrim == "Anim"
    assert copy.ListTimeSamplesForPath("/Anim.rotations") == [float(c) for c in range(0, 40, 4)] + [38.0]
    assert_thinned(doc, clips, written[0])


def test_output_in_other_folder_reanchors_asset_paths(tmp_path: Path) -> None:
    (tmp_path / "tex").mkdir()
    (tmp_path / "tex" / "skin.png").write_bytes(b"\x89PNG fake")
    anim_stage = new_stage(tmp_path / "anim.usda")
    author_animation(anim_stage, "/Anim", JOINTS, range(1, 11))
    anim_stage.GetRootLayer().Save()
    shot = new_stage(tmp_path / "shot.usda")
    author_skeleton(shot, "/Skel", JOINTS, "/Anim")
    shot.DefinePrim("/Anim").GetReferences().AddReference("anim.usda", "/Anim")
    shader = shot.DefinePrim("/Tex", "Shader")
    shader.CreateAttribute("inputs:file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./tex/skin.png"))
    shot.GetRootLayer().Save()
    doc = UsdDocument.open(tmp_path / "shot.usda")
    (tmp_path / "out").mkdir()
    written = doc.save(every_other(doc.animations.clips), tmp_path / "out" / "shot.usda")
    assert written == [tmp_path / "out" / "shot.usda", tmp_path / "out" / "shot.anim.kf.usda"]
    stage = open_stage(written[0])
    asset = stage.GetAttributeAtPath("/Tex.inputs:file").Get()
    assert asset.path == "../tex/skin.png" and Path(asset.resolvedPath) == tmp_path / "tex" / "skin.png"
    assert len(UsdDocument.open(written[0]).animations.clips[0].tracks) == 12


def test_payload_in_variant_and_sublayer(tmp_path: Path) -> None:
    anim_stage = new_stage(tmp_path / "anim.usda", tcps=12.0)
    author_animation(anim_stage, "/Anim", JOINTS, range(0, 9))
    anim_stage.GetRootLayer().Save()
    sub = new_stage(tmp_path / "sub.usda", tcps=12.0)
    author_skeleton(sub, "/World/Skel2", ["a", "a/b"], "/World/Anim2")
    author_animation(sub, "/World/Anim2", ["a", "a/b"], range(0, 9), channels=["rotations"])
    sub.GetRootLayer().Save()
    shot = new_stage(tmp_path / "shot.usda", tcps=24.0)
    shot.GetRootLayer().subLayerPaths.append("./sub.usda")
    shot.GetRootLayer().subLayerOffsets[0] = Sdf.LayerOffset(5.0, 1.0)
    world = shot.DefinePrim("/World")
    author_skeleton(shot, "/World/Skel", JOINTS, "/World/Anim")
    vset = world.GetVariantSets().AddVariantSet("take")
    for name in ("a", "b"):
        vset.AddVariant(name)
    vset.SetVariantSelection("b")
    with vset.GetVariantEditContext():
        shot.DefinePrim("/World/Anim").GetPayloads().AddPayload("./anim.usda", "/Anim")
    shot.GetRootLayer().Save()
    hashes = {p: sha(p) for p in tmp_path.iterdir()}

    doc = UsdDocument.open(tmp_path / "shot.usda")
    names = [c.name for c in doc.animations.clips]
    assert sorted(names) == ["/World/Anim", "/World/Anim2"]
    anim2 = next(c for c in doc.animations.clips if c.name == "/World/Anim2")
    # sublayer at 12 tcps under a 24 tcps root, offset 5: stage codes 5 + 2 * c
    np.testing.assert_allclose(anim2.tracks[0].times, (5.0 + 2 * np.arange(9)) / 24.0)
    assert anim2.skeleton.names == ["a", "a/b"] and len(anim2.tracks) == 2

    clips = every_other(doc.animations.clips)
    written = doc.save(clips, tmp_path / "shot.kf.usda")
    assert sorted(p.name for p in written) == ["shot.kf.anim.usda", "shot.kf.sub.usda", "shot.kf.usda"]
    root = Sdf.Layer.OpenAsAnonymous(str(written[0]))
    assert list(root.subLayerPaths) == ["./shot.kf.sub.usda"] and root.subLayerOffsets == [Sdf.LayerOffset(5.0, 1.0)]
    sub_copy = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "shot.kf.sub.usda"))
    assert sub_copy.ListTimeSamplesForPath("/World/Anim2.rotations") == [0.0, 2.0, 4.0, 6.0, 8.0]
    assert {p: sha(p) for p in hashes} == hashes
    assert_thinned(doc, clips, written[0])
    out = open_stage(written[0])
    mask = animation_attr_paths(doc.stage)
    assert composed_snapshot(doc.stage, mask) == composed_snapshot(out, mask)


def test_value_clips_get_a_root_override(tmp_path: Path) -> None:
    for k in range(2):
        clip_stage = new_stage(tmp_path / f"clip{k}.usda")
        author_animation(clip_stage, "/Anim", JOINTS, range(0, 11), phase=k)
        clip_stage.GetRootLayer().Save()
    shot = new_stage(tmp_path / "shot.usda")
    author_skeleton(shot, "/Skel", JOINTS, "/Anim")
    anim = UsdSkel.Animation.Define(shot, "/Anim")
    anim.CreateJointsAttr(JOINTS)
    clips_api = Usd.ClipsAPI(anim.GetPrim())
    clips_api.SetClipAssetPaths([Sdf.AssetPath("./clip0.usda"), Sdf.AssetPath("./clip1.usda")])
    clips_api.SetClipPrimPath("/Anim")
    clips_api.SetClipActive([(0.0, 0), (10.0, 1)])
    clips_api.SetClipTimes([(0.0, 0.0), (10.0, 10.0), (10.0, 0.0), (20.0, 10.0)])
    clips_api.SetClipManifestAssetPath(Sdf.AssetPath("./manifest.usda"))
    manifest = clips_api.GenerateClipManifest()
    manifest.Export(str(tmp_path / "manifest.usda"))
    shot.GetRootLayer().Save()
    shot = Usd.Stage.Open(str(tmp_path / "shot.usda"))
    hashes = {p: sha(p) for p in tmp_path.iterdir()}

    doc = UsdDocument.open(tmp_path / "shot.usda")
    (clip,) = doc.animations.clips
    codes = clip.track("/Anim.rotations:hip").times * 24.0
    # 0..9 and the jump pair 10-eps, 10 from clip0/clip1, then 11..20
    assert codes[0] == 0.0 and codes[-1] == 20.0 and len(codes) == 22 and 9.999 < codes[10] < 10.0
    thinned = every_other(doc.animations.clips)
    written = doc.save(thinned, tmp_path / "shot.kf.usda")
    assert written == [tmp_path / "shot.kf.usda"]
    assert any("value clips" in n and "override" in n for n in doc.write_notes)
    assert {p: sha(p) for p in hashes} == hashes
    root = Sdf.Layer.OpenAsAnonymous(str(written[0]))
    assert root.GetPrimAtPath("/Anim").GetInfo("clips")  # the clip set stays
    assert len(root.ListTimeSamplesForPath("/Anim.rotations")) == thinned[0].tracks[0].keys
    assert_thinned(doc, thinned, written[0])


def test_usdz_round_trip(tmp_path: Path) -> None:
    (tmp_path / "pkg").mkdir()
    src = character(tmp_path / "pkg" / "char.usdc")
    (tmp_path / "pkg" / "tex.png").write_bytes(b"\x89PNG not really" * 7)
    stage = open_stage(src)
    stage.DefinePrim("/Char/Tex", "Shader").CreateAttribute("inputs:file", Sdf.ValueTypeNames.Asset).Set(
        Sdf.AssetPath("./tex.png")
    )
    stage.GetRootLayer().Save()
    package = tmp_path / "char.usdz"
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(src)), str(package))
    before = sha(package)
    doc = UsdDocument.open(package)
    assert doc.is_package and doc.default_output() == tmp_path / "char.kf.usdz"
    clips = every_other(doc.animations.clips)
    with pytest.raises(UsageError):
        doc.save(clips, tmp_path / "char.usda")
    written = doc.save(clips, doc.default_output())
    assert written == [tmp_path / "char.kf.usdz"] and sha(package) == before
    with zipfile.ZipFile(package) as a, zipfile.ZipFile(written[0]) as b:
        assert a.namelist() == b.namelist() and a.namelist()[0].endswith(".usdc")
        assert [i.date_time for i in a.infolist()] == [i.date_time for i in b.infolist()]
        assert b.read(b.namelist()[0])[:8] == b"PXR-USDC"
        for name in a.namelist()[1:]:
            assert a.read(name) == b.read(name)
        assert all(i.compress_type == zipfile.ZIP_STORED for i in b.infolist())
    zf = Sdf.ZipFile.Open(str(written[0]))
    assert all(zf.GetFileInfo(n).dataOffset % 64 == 0 for n in zf.GetFileNames())
    assert_thinned(doc, clips, written[0])
    out_stage = open_stage(written[0])
    tex = out_stage.GetAttributeAtPath("/Char/Tex.inputs:file").Get()
    assert tex.resolvedPath.endswith("char.kf.usdz[tex.png]")
    again = tmp_path / "again.usdz"
    doc.save(clips, again)
    assert again.read_bytes() == written[0].read_bytes()


def test_two_skeletons_and_partial_animation(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "two.usda", up="Z", meters=1.0)
    UsdSkel.Root.Define(stage, "/A")
    UsdSkel.Root.Define(stage, "/B")
    author_skeleton(stage, "/A/Skel", JOINTS, "/A/Skel/Anim")
    # the second animation drives only two joints, listed in another order than the skeleton's
    author_skeleton(stage, "/B/Skel", JOINTS, "/B/Skel/Anim")
    author_animation(stage, "/A/Skel/Anim", JOINTS, range(1, 6))
    author_animation(stage, "/B/Skel/Anim", ["hip/leg", "hip/spine"], range(1, 6), channels=["rotations"])
    stage.GetRootLayer().Save()
    doc = UsdDocument.open(tmp_path / "two.usda")
    a, b = doc.animations.clips
    assert (a.name, b.name) == ("/A/Skel/Anim", "/B/Skel/Anim")
    assert a.skeleton.up_axis == "Z" and b.skeleton.names == JOINTS
    assert [t.joint for t in b.tracks] == [3, 1]
    assert [t.id for t in b.tracks] == ["/B/Skel/Anim.rotations:hip/leg", "/B/Skel/Anim.rotations:hip/spine"]
    # joints the animation does not drive keep the rest pose from restTransforms (joint 2: 20 deg about Z)
    _, r, _ = b.skeleton.rest_pose()
    np.testing.assert_allclose(r[2], [0, 0, np.sin(np.radians(10)), np.cos(np.radians(10))], atol=1e-6)
    clips = every_other(doc.animations.clips)
    written = doc.save(clips, tmp_path / "two.kf.usda")
    assert_thinned(doc, clips, written[0])


def test_blend_shape_weights_only(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "bs.usda")
    UsdSkel.Root.Define(stage, "/R")
    author_skeleton(stage, "/R/Skel", [], "/R/Skel/Anim")
    anim = UsdSkel.Animation.Define(stage, "/R/Skel/Anim")
    anim.CreateBlendShapesAttr(["smile", "blink", "frown"])
    w = anim.CreateBlendShapeWeightsAttr()
    for i in range(7):
        w.Set(Vt.FloatArray([i / 6, 1 - i / 6, 0.5]), float(i))
    stage.GetRootLayer().Save()
    doc = UsdDocument.open(tmp_path / "bs.usda")
    (clip,) = doc.animations.clips
    (track,) = clip.tracks
    assert (track.id, track.joint, track.kind, track.components) == (
        "/R/Skel/Anim.blendShapeWeights",
        -1,
        Kind.WEIGHTS,
        3,
    )
    assert len(clip.skeleton) == 0
    np.testing.assert_allclose(track.values[:, 0], np.arange(7) / 6, atol=1e-7)
    clips = every_other(doc.animations.clips)
    written = doc.save(clips, tmp_path / "bs.kf.usda")
    assert_thinned(doc, clips, written[0])
    assert open_stage(written[0]).GetAttributeAtPath("/R/Skel/Anim.blendShapeWeights").GetTimeSamples() == [
        0.0,
        2.0,
        4.0,
        6.0,
    ]


def test_unbound_animation_and_empty_stage(tmp_path: Path) -> None:
    stage = new_stage(tmp_path / "loose.usda")
    author_animation(stage, "/Anim", ["root/a", "root", "root/a/b", "other"], range(3))
    stage.GetRootLayer().Save()
    doc = UsdDocument.open(tmp_path / "loose.usda")
    (clip,) = doc.animations.clips
    assert clip.skeleton.names == ["root", "other", "root/a", "root/a/b"]
    assert list(clip.skeleton.parents) == [-1, -1, 0, 2]
    assert clip.track("/Anim.rotations:root/a").joint == 2
    assert any("not bound" in n for n in doc.animations.notes)
    empty = new_stage(tmp_path / "empty.usda")
    empty.DefinePrim("/X", "Xform")
    empty.GetRootLayer().Save()
    doc = UsdDocument.open(tmp_path / "empty.usda")
    assert doc.animations.clips == [] and any("no SkelAnimation" in n for n in doc.animations.notes)


def test_from_stage_in_memory(tmp_path: Path) -> None:
    stage = Usd.Stage.CreateInMemory()
    stage.SetTimeCodesPerSecond(30)
    author_skeleton(stage, "/Skel", JOINTS, "/Anim")
    author_animation(stage, "/Anim", JOINTS, range(9))
    doc = UsdDocument.from_stage(stage)
    assert len(doc.animations.clips[0].tracks) == 12
    with pytest.raises(UsageError):
        doc.default_output()
    clips = every_other(doc.animations.clips)
    written = doc.save(clips, tmp_path / "mem.usda")
    assert_thinned(doc, clips, written[0])
    assert Sdf.Layer.OpenAsAnonymous(str(written[0])).timeCodesPerSecond == 30


def test_refuses_to_overwrite_used_layers_but_allows_in_place_root(tmp_path: Path) -> None:
    anim_stage = new_stage(tmp_path / "anim.usda")
    author_animation(anim_stage, "/Anim", JOINTS, range(1, 11))
    anim_stage.GetRootLayer().Save()
    path = tmp_path / "shot.usda"
    shot = new_stage(path)
    author_skeleton(shot, "/Skel", JOINTS, "/Anim")
    shot.DefinePrim("/Anim").GetReferences().AddReference("./anim.usda", "/Anim")
    shot.GetRootLayer().Save()
    anim_hash = sha(tmp_path / "anim.usda")
    doc = UsdDocument.open(path)
    clips = every_other(doc.animations.clips)
    with pytest.raises(UsageError, match="never overwrites"):
        doc.save(clips, tmp_path / "anim.usda")
    with pytest.raises(UsageError):
        doc.save(clips, tmp_path / "shot.usdz")
    with pytest.raises(ValueError, match="not an animation"):
        doc.save([Clip("/Nope", doc.animations.clips[0].skeleton, [])], tmp_path / "x.usda")
    assert not (tmp_path / "x.usda").exists() and sha(tmp_path / "anim.usda") == anim_hash
    # in place (the CLI's --in-place): the root is replaced atomically, the referenced layer gets a copy
    written = doc.save(clips, path)
    assert written == [path, tmp_path / "shot.anim.kf.usda"] and sha(tmp_path / "anim.usda") == anim_hash
    assert sorted(p.name for p in tmp_path.iterdir()) == ["anim.usda", "shot.anim.kf.usda", "shot.usda"]
    fresh = Sdf.Layer.OpenAsAnonymous(str(path))
    assert fresh.GetPrimAtPath("/Anim").referenceList.prependedItems[0].assetPath == "./shot.anim.kf.usda"
    assert UsdDocument.open(tmp_path / "shot.anim.kf.usda").animations.clips[0].tracks[0].keys == 6  # 0,2,4,6,8 + 9


# --------------------------------------------------------------------------------------------- bad input


def _bad_stage(
    tmp_path: Path,
    name: str,
    rotations: list[list[Gf.Quatf]] | None = None,
    translations: list[list[tuple[float, float, float]]] | None = None,
) -> Path:
    stage = new_stage(tmp_path / name)
    author_skeleton(stage, "/Skel", ["a", "a/b"], "/Anim")
    anim = UsdSkel.Animation.Define(stage, "/Anim")
    anim.CreateJointsAttr(["a", "a/b"])
    for i, v in enumerate(rotations or []):
        anim.CreateRotationsAttr().Set(Vt.QuatfArray(v), float(i))
    for i, v in enumerate(translations or []):
        anim.CreateTranslationsAttr().Set(Vt.Vec3fArray(v), float(i))
    stage.GetRootLayer().Save()
    return tmp_path / name


@pytest.mark.parametrize(
    "case, match",
    [
        ("short", r"/Anim\.rotations at time 1: 1 values for 2 joints"),
        ("zero", r"/Anim\.rotations at time 0: zero-length quaternion"),
        ("nan", r"/Anim\.translations at time 1: NaN"),
        ("corrupt", r"USD cannot open it: .*corrupt"),
        ("garbage", r"USD cannot open it"),
        ("missing", r"no such file"),
        ("usdz", r"not a valid usdz package"),
        ("empty", r"empty file"),
    ],
)
def test_bad_input_is_one_line_input_error(tmp_path: Path, case: str, match: str) -> None:
    q = Gf.Quatf(1)
    if case == "short":
        path = _bad_stage(tmp_path, "short.usda", rotations=[[q, q], [q]])
    elif case == "zero":
        path = _bad_stage(tmp_path, "zero.usda", rotations=[[q, Gf.Quatf(0, 0, 0, 0)]])
    elif case == "nan":
        path = _bad_stage(tmp_path, "nan.usda", translations=[[(0, 0, 0)] * 2, [(0, float("nan"), 0), (0, 0, 0)]])
    elif case == "corrupt":
        path = tmp_path / "corrupt.usdc"
        good = character(tmp_path / "good.usdc")
        path.write_bytes(good.read_bytes()[:600])
    elif case == "garbage":
        path = tmp_path / "garbage.usda"
        path.write_text('#usda 1.0\ndef Xform "a" {\n  float x = \n')
    elif case == "missing":
        path = tmp_path / "missing.usda"
    elif case == "usdz":
        path = tmp_path / "cut.usdz"
        src = character(tmp_path / "c.usdc")
        assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(src)), str(tmp_path / "whole.usdz"))
        path.write_bytes((tmp_path / "whole.usdz").read_bytes()[:900])
    else:
        path = tmp_path / "empty.usdc"
        path.write_bytes(b"")
    before = sha(path) if path.exists() else None
    with pytest.raises(InputError, match=match) as info:
        UsdDocument.open(path)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path))
    assert (sha(path) if path.exists() else None) == before


def test_garbage_usda_reports_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.usda"
    path.write_text('#usda 1.0\ndef Xform "a" {\n  float x = \n')
    with pytest.raises(InputError) as info:
        UsdDocument.open(path)
    assert info.value.line == 3


@pytest.mark.parametrize(
    ("text", "line", "expected"),
    [
        (
            '#usda 1.0\ndef SkelAnimation "Anim" {\n  quatf[] rotations.timeSamples = {\n',
            3,
            "parse error at '{' in </Anim.rotations>: expected assignment, time sample map",
        ),
        (
            '#usda 1.0\ndef Xform "A" {\n  float x = [1,2\n}\n',
            4,
            "parse error at '}' in </A.x>: expected list value close",
        ),
    ],
)
def test_usda_parse_error_is_short_and_keeps_the_line(tmp_path: Path, text: str, line: int, expected: str) -> None:
    """usd-core names the usda grammar rule that failed with its C++ template (``pxrInternal_v0_26_11__pxrReserved__
    ___pegtl::seq<...>``, 250 characters); the error keeps the line, the token and the prim path, and says what the
    grammar expected in words."""
    path = tmp_path / "bad.usda"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        UsdDocument.open(path)
    assert info.value.line == line
    assert info.value.problem == f"USD cannot open it: {expected}"
    assert "::" not in str(info.value) and "pxrInternal" not in str(info.value)


def test_readable_usd_message_drops_cxx_noise_and_caps_the_length() -> None:
    from kfusd.io.usd_read import MAX_USD_MESSAGE, readable_usd_message

    assert readable_usd_message("Failed to open layer @a.usda@") == "Failed to open layer @a.usda@"
    assert readable_usd_message("in pxrInternal_v0_26_11__pxrReserved__::UsdStage::Open: no") == "in Open: no"
    rule = "pxrInternal_v0_26_11__pxrReserved___pegtl::sor<" + ", ".join(f"ns::Rule{i}" for i in range(9)) + ">"
    assert readable_usd_message(f"parse error matching {rule} at 'x'") == (
        "parse error at 'x': expected rule0, rule1, rule2, rule3, ..."
    )
    assert (
        readable_usd_message("parse error matching pegtl::one<'{'> at ';'") == "parse error at ';': expected one<'{'>"
    )
    long = readable_usd_message("word " * 200)
    assert len(long) == MAX_USD_MESSAGE and long.endswith("...")


def unsigned(prior: dict) -> dict:
    """``prior`` without the digest of the keys kfusd's writers add (kfusd.provenance), which must be there."""
    assert len(prior["keys_sha256"]) == 64, prior
    return {k: v for k, v in prior.items() if k != "keys_sha256"}


@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
def test_provenance_is_recorded_as_custom_data_of_the_changed_animation(tmp_path: Path, suffix: str) -> None:
    """Thinned clips write their ``prior`` as ``customData["kfusd"]`` on the SkelAnimation spec that got the samples
    (other customData kept; same clips, same bytes); the reader puts it back on the clip. A clip left as read
    writes nothing, whatever its prior."""
    path = character(tmp_path / f"char{suffix}")
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Char/Skel/Anim").SetCustomDataByKey("owner", "anim team")
    stage.GetRootLayer().Save()
    doc = UsdDocument.open(path)
    assert doc.animations.clips[0].prior is None
    first, again = tmp_path / f"a{suffix}", tmp_path / f"b{suffix}"
    doc.save(with_prior(every_other(doc.animations.clips), PRIOR), first)
    doc.save(with_prior(every_other(doc.animations.clips), PRIOR), again)
    assert sha(first) == sha(again)
    layer = Sdf.Layer.OpenAsAnonymous(str(first))  # specs hold the layer weakly: keep it alive
    data = dict(layer.GetPrimAtPath("/Char/Skel/Anim").customData)
    assert data.keys() == {"owner", "kfusd"} and data["owner"] == "anim team" and unsigned(data["kfusd"]) == PRIOR
    assert UsdDocument.open(first).animations.clips[0].prior == data["kfusd"]
    assert not any("kfusd" in n for n in UsdDocument.open(first).animations.notes)
    doc.save(with_prior(doc.animations.clips, PRIOR), tmp_path / f"same{suffix}")
    same = Sdf.Layer.OpenAsAnonymous(str(tmp_path / f"same{suffix}"))
    assert dict(same.GetPrimAtPath("/Char/Skel/Anim").customData) == {"owner": "anim team"}


def test_provenance_goes_with_the_samples_into_the_thinned_copy_of_a_referenced_layer(tmp_path: Path) -> None:
    """Samples from a referenced file go into its ``.kf`` copy, and so does the provenance (None values left out:
    USD dictionaries cannot hold them); the output root gets none; the composed stage shows it."""
    anim_stage = new_stage(tmp_path / "anim.usda")
    author_animation(anim_stage, "/Anim", JOINTS, range(1, 13))
    anim_stage.GetRootLayer().Save()
    shot = new_stage(tmp_path / "shot.usda")
    author_skeleton(shot, "/Shot/Skel", JOINTS, "/Shot/Anim")
    shot.DefinePrim("/Shot/Anim").GetReferences().AddReference("./anim.usda", "/Anim")
    shot.GetRootLayer().Save()
    doc = UsdDocument.open(tmp_path / "shot.usda")
    prior = {**PRIOR, "sample_rate_hz": None}
    written = doc.save(with_prior(every_other(doc.animations.clips), prior), tmp_path / "shot.kf.usda")
    assert written == [tmp_path / "shot.kf.usda", tmp_path / "shot.kf.anim.usda"]
    copy, root = Sdf.Layer.OpenAsAnonymous(str(written[1])), Sdf.Layer.OpenAsAnonymous(str(written[0]))
    data = dict(copy.GetPrimAtPath("/Anim").customData)
    assert list(data) == ["kfusd"] and unsigned(data["kfusd"]) == {k: v for k, v in prior.items() if v is not None}
    assert dict(root.GetPrimAtPath("/Shot/Anim").customData) == {}
    assert unsigned(UsdDocument.open(written[0]).animations.clips[0].prior) == prior


def test_provenance_follows_the_clip_when_saved_again(tmp_path: Path) -> None:
    """Saved again with another prior it is replaced; with prior None the stale entry goes (it described other
    samples) and so does an emptied customData."""
    path = character(tmp_path / "char.usda")
    UsdDocument.open(path).save(
        with_prior(every_other(UsdDocument.open(path).animations.clips), PRIOR), tmp_path / "a.usda"
    )
    doc = UsdDocument.open(tmp_path / "a.usda")
    newer = {**PRIOR, "error_m": 0.0019}
    doc.save(with_prior(every_other(doc.animations.clips), newer), tmp_path / "b.usda")
    assert unsigned(UsdDocument.open(tmp_path / "b.usda").animations.clips[0].prior) == newer
    doc.save(with_prior(every_other(doc.animations.clips), None), tmp_path / "c.usda")
    layer = Sdf.Layer.OpenAsAnonymous(str(tmp_path / "c.usda"))
    assert not layer.GetPrimAtPath("/Char/Skel/Anim").HasInfo("customData")
    assert UsdDocument.open(tmp_path / "c.usda").animations.clips[0].prior is None


@pytest.mark.parametrize(
    ("value", "why"),
    [({"version": 3, "error_m": 0.001}, "version 3 is not 1"), ({"version": 1, "error_m": -1.0}, "error_m -1.0")],
)
def test_malformed_provenance_is_ignored_with_a_note(tmp_path: Path, value: dict, why: str) -> None:
    path = character(tmp_path / "char.usda")
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Char/Skel/Anim").SetCustomDataByKey("kfusd", value)
    stage.GetRootLayer().Save()
    doc = UsdDocument.open(path)
    assert doc.animations.clips[0].prior is None
    (note,) = [n for n in doc.animations.notes if "customData kfusd" in n]
    assert note.startswith("/Char/Skel/Anim: customData kfusd ignored") and why in note, note


def test_second_save_over_open_output_is_not_stale(tmp_path: Path) -> None:
    """A second save over an output already open in this process is seen by a fresh open (no stale layer)."""
    path = character(tmp_path / "char.usda")
    doc = UsdDocument.open(path)
    dest = tmp_path / "out.usda"
    doc.save(doc.animations.clips, dest)
    held = open_stage(dest)  # keeps the layer open in the registry
    doc.save(every_other(doc.animations.clips), dest)
    assert len(UsdDocument.open(dest).animations.clips[0].tracks[0].times) == 11
    assert held.GetRootLayer().identifier == str(dest)


def test_shared_source_is_overridden_not_edited(tmp_path: Path) -> None:
    anim_stage = new_stage(tmp_path / "anim.usda")
    author_animation(anim_stage, "/Anim", JOINTS, range(1, 13))
    anim_stage.GetRootLayer().Save()
    shot = new_stage(tmp_path / "shot.usda")
    for name, offset in (("A", 0.0), ("B", 100.0)):  # one animation file, referenced twice
        author_skeleton(shot, f"/{name}/Skel", JOINTS, f"/{name}/Anim")
        shot.DefinePrim(f"/{name}/Anim").GetReferences().AddReference("./anim.usda", "/Anim", Sdf.LayerOffset(offset))
    shot.GetRootLayer().Save()
    doc = UsdDocument.open(tmp_path / "shot.usda")
    assert [c.name for c in doc.animations.clips] == ["/A/Anim", "/B/Anim"]
    a, b = doc.animations.clips
    np.testing.assert_allclose(b.tracks[0].times - a.tracks[0].times, 100.0 / 24.0)
    thinned = [every_other([a])[0], b]  # thin only A (B unchanged: not written at all); B must stay dense
    written = doc.save(thinned, tmp_path / "shot.kf.usda")
    assert written == [tmp_path / "shot.kf.usda"]  # no copy of anim.usda: it is shared
    assert sum("shares its source samples" in n for n in doc.write_notes) == 3
    assert all(n.startswith("/A/Anim.") for n in doc.write_notes)
    out = open_stage(written[0])
    assert out.GetAttributeAtPath("/A/Anim.rotations").GetTimeSamples() == [1.0, 3, 5, 7, 9, 11, 12]
    assert len(out.GetAttributeAtPath("/B/Anim.rotations").GetTimeSamples()) == 12
    assert_thinned(doc, thinned, written[0])


def test_usd_suffix_keeps_text_encoding(tmp_path: Path) -> None:
    src = character(tmp_path / "c.usda")
    text = Sdf.Layer.CreateNew(str(tmp_path / "c.usd"), args={"format": "usda"})
    text.TransferContent(Sdf.Layer.FindOrOpen(str(src)))
    text.Save()
    assert (tmp_path / "c.usd").read_bytes().startswith(b"#usda")
    doc = UsdDocument.open(tmp_path / "c.usd")
    assert doc.default_output() == tmp_path / "c.kf.usd"
    written = doc.save(every_other(doc.animations.clips), doc.default_output())
    assert written[0].read_bytes().startswith(b"#usda")
    crate = tmp_path / "crate.usd"
    doc.save(doc.animations.clips, tmp_path / "crate.usdc")
    assert (tmp_path / "crate.usdc").read_bytes()[:8] == b"PXR-USDC"
    assert not crate.exists()


def test_usdz_with_animation_in_a_member_layer(tmp_path: Path) -> None:
    (tmp_path / "src").mkdir()
    anim_stage = new_stage(tmp_path / "src" / "anim.usda", tcps=24.0)
    author_animation(anim_stage, "/Anim", JOINTS, range(0, 12))
    anim_stage.GetRootLayer().Save()
    root = new_stage(tmp_path / "src" / "root.usdc")
    author_skeleton(root, "/Skel", JOINTS, "/Anim")
    root.DefinePrim("/Anim").GetReferences().AddReference("./anim.usda", "/Anim", Sdf.LayerOffset(5.0))
    root.GetRootLayer().Save()
    package = tmp_path / "pkg.usdz"
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(tmp_path / "src" / "root.usdc")), str(package))
    with zipfile.ZipFile(package) as z:
        names = z.namelist()
        assert names == ["root.usdc", "anim.usda"]
        original_root = z.read("root.usdc")
    doc = UsdDocument.open(package)
    clips = every_other(doc.animations.clips)
    written = doc.save(clips, tmp_path / "pkg.kf.usdz")
    assert written == [tmp_path / "pkg.kf.usdz"]
    assert any("package member anim.usda" in n for n in doc.write_notes)
    with zipfile.ZipFile(written[0]) as z:
        assert z.namelist() == names
        member = Sdf.Layer.CreateAnonymous(".usda")
        member.ImportFromString(z.read("anim.usda").decode())
        assert member.ListTimeSamplesForPath("/Anim.rotations") == [0.0, 2, 4, 6, 8, 10, 11]
        root_copy = z.read("root.usdc")
    assert_thinned(doc, clips, written[0])
    # the root was re-exported unchanged (same content, maybe not the same bytes as the packager's original)
    a, b = Sdf.Layer.CreateAnonymous(".usdc"), Sdf.Layer.CreateAnonymous(".usdc")
    (tmp_path / "a.usdc").write_bytes(original_root)
    (tmp_path / "b.usdc").write_bytes(root_copy)
    a.TransferContent(Sdf.Layer.OpenAsAnonymous(str(tmp_path / "a.usdc")))
    b.TransferContent(Sdf.Layer.OpenAsAnonymous(str(tmp_path / "b.usdc")))
    assert a.ExportToString() == b.ExportToString()


def test_value_clips_written_to_another_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("KFUSD_ALLOW_OUTSIDE", "1")  # out/shot.usda reads ../clips: outside its folder (19.8)
    (tmp_path / "clips").mkdir()
    clip_stage = new_stage(tmp_path / "clips" / "c0.usda")
    author_animation(clip_stage, "/Anim", JOINTS, range(0, 11))
    clip_stage.GetRootLayer().Save()
    shot = new_stage(tmp_path / "shot.usda")
    author_skeleton(shot, "/Skel", JOINTS, "/Anim")
    anim = UsdSkel.Animation.Define(shot, "/Anim")
    anim.CreateJointsAttr(JOINTS)
    api = Usd.ClipsAPI(anim.GetPrim())
    api.SetClipAssetPaths([Sdf.AssetPath("./clips/c0.usda")])
    api.SetClipPrimPath("/Anim")
    api.SetClipActive([(0.0, 0)])
    api.SetClipTimes([(0.0, 0.0), (10.0, 10.0)])
    api.SetClipManifestAssetPath(Sdf.AssetPath("./clips/manifest.usda"))
    api.GenerateClipManifest().Export(str(tmp_path / "clips" / "manifest.usda"))
    shot.GetRootLayer().Save()
    doc = UsdDocument.open(tmp_path / "shot.usda")
    (tmp_path / "out").mkdir()
    full = doc.save(doc.animations.clips, tmp_path / "out" / "same.usda")  # unchanged: no override written
    assert doc.write_notes == [] and composed_snapshot(doc.stage) == composed_snapshot(open_stage(full[0]))
    thinned = every_other(doc.animations.clips)
    written = doc.save(thinned, tmp_path / "out" / "shot.usda")
    out_root = Sdf.Layer.OpenAsAnonymous(str(written[0]))
    assert out_root.GetPrimAtPath("/Anim").GetInfo("clips")["default"]["assetPaths"][0].path == "../clips/c0.usda"
    assert_thinned(doc, thinned, written[0])


def test_missing_reference_is_a_note_and_usd_stays_quiet(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    path = character(tmp_path / "char.usda")
    stage = open_stage(path)
    stage.DefinePrim("/Char/Prop").GetReferences().AddReference("./missing_prop.usda")
    stage.GetRootLayer().Save()
    del stage
    capfd.readouterr()
    doc = UsdDocument.open(path)
    err = capfd.readouterr().err
    assert "missing_prop" not in err
    assert any("missing_prop.usda" in n for n in doc.animations.notes)
    assert len(doc.animations.clips) == 1
