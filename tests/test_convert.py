"""Converter: BVH to USD and glTF, USD to glTF to USD, on generated data (no corpus needed).

Joint world positions of every written file are computed independently of kfusd's writers -- by UsdSkel for USD,
by pygltflib + numpy 4x4 forward kinematics for glTF -- and compared with the BVH clip's own FK at every frame.
"""

from __future__ import annotations

import json
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from builders.convert import (
    GltfFile,
    describe,
    make_bvh,
    usd_joint_positions,
    usd_validation_errors,
    validate_gltf,
)
from pxr import Usd, UsdGeom, UsdSkel

from kfusd import __version__, quat
from kfusd.convert import convert, regroup, write_gltf, write_usd
from kfusd.convert.regroup import STEP_EPSILON
from kfusd.convert.to_usd import time_codes
from kfusd.errors import InputError, UsageError
from kfusd.interpolate import evaluate, slerp
from kfusd.io.bvh import CMU_METERS_PER_UNIT, read_bvh
from kfusd.kinematics import clip_world_positions, local_pose, world_positions
from kfusd.model import Clip, Interpolation, Joint, Kind, Skeleton, Storage, Track

TOL = 1e-5
"""Allowed joint position error, as a fraction of the skeleton's size (rest bounding-box diagonal)."""
FRAMES = 48


@pytest.fixture()
def bvh(tmp_path):
    path = tmp_path / "gen.bvh"
    path.write_text(make_bvh(FRAMES))
    return path


def reference(path):
    """The BVH clip, its FK joint positions (F,J,3) in metres at every frame, and its size in metres."""
    clip = read_bvh(path).clips[0]
    pos = clip_world_positions(clip, clip.sample_times()) * clip.skeleton.meters_per_unit
    size = float(np.linalg.norm(np.ptp(pos[0], axis=0)))
    return clip, pos, size


def assert_close(actual, expected, size, what):
    err = np.abs(actual - expected).max() / size
    assert err <= TOL, f"{what}: joint position error {err:.3g} of the skeleton size"


def gltf_joint_positions(path, times=None):
    """(key times, joint positions (T,J,3) in metres) of a written glTF: the skin's joints at the animation's keys."""
    g = GltfFile(path)
    if times is None:
        times = np.unique(np.concatenate([c[3] for c in g.channels()]))
    joints = g.gltf.skins[0].joints
    return times, g.world_positions(times)[:, joints]


# ------------------------------------------------------------------------------------------------ BVH -> USD


@pytest.mark.parametrize("ext", [".usda", ".usdc", ".usdz"])
def test_bvh_to_usd_joint_positions_match_bvh_fk_at_every_frame(bvh, tmp_path, ext):
    clip, ref, size = reference(bvh)
    dest = tmp_path / f"out{ext}"
    convert(bvh, dest)
    codes, tcps, tokens, pos = usd_joint_positions(dest)
    assert tcps == 120.0
    np.testing.assert_array_equal(codes, np.arange(FRAMES))  # time codes are frame indices
    assert tokens[:3] == ["Hips", "Hips/Spine", "Hips/Spine/Neck"]
    assert "Hips/Left_Leg/Knee/Knee_End" in tokens  # "Left Leg" made a valid identifier
    assert len(tokens) == len(clip.skeleton)
    assert_close(pos, ref, size, f"{ext} vs BVH FK")

    stage = Usd.Stage.Open(str(dest))
    assert stage.GetDefaultPrim().IsA(UsdSkel.Root)
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(CMU_METERS_PER_UNIT)
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
    assert stage.GetFramesPerSecond() == 120.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, FRAMES - 1.0)
    skel = UsdSkel.Skeleton(next(p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton)))
    ok, why = UsdSkel.Topology(skel.GetJointsAttr().Get()).Validate()
    assert ok, why
    (anim_path,) = UsdSkel.BindingAPI(skel).GetAnimationSourceRel().GetTargets()
    anim = UsdSkel.Animation(stage.GetPrimAtPath(anim_path))
    n_anim = len(anim.GetJointsAttr().Get())
    assert n_anim == 5  # the five joints with channels; End Sites come from restTransforms
    rotations = anim.GetRotationsAttr()
    assert len(rotations.GetTimeSamples()) == FRAMES  # every sample of every track
    for code in (0.0, 17.0, FRAMES - 1.0):
        q = np.asarray(rotations.Get(code))
        assert q.shape == (n_anim, 4)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
        assert len(anim.GetTranslationsAttr().Get(code)) == n_anim
        assert len(anim.GetScalesAttr().Get(code)) == n_anim
    # bindTransforms are the skeleton-space rest matrices
    rest_world = np.asarray(skel.GetBindTransformsAttr().Get())[:, 3, :3]
    rest_clip = Clip("rest", clip.skeleton, [])
    np.testing.assert_allclose(rest_world, clip_world_positions(rest_clip, np.zeros(1))[0], atol=1e-9)


def test_usd_bone_mesh_follows_the_skeleton(bvh, tmp_path):
    """Each bone's head vertex, skinned by UsdSkel, stays on its joint at every frame."""
    dest = tmp_path / "out.usdc"
    write_usd(read_bvh(bvh).clips[0], dest)
    stage = Usd.Stage.Open(str(dest))
    root = UsdSkel.Root(stage.GetDefaultPrim())
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.TraverseInstanceProxies())
    mesh = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    skinning = cache.GetSkinningQuery(mesh)
    assert skinning and skinning.HasJointInfluences()
    query = cache.GetSkelQuery(UsdSkel.Skeleton(next(p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))))
    indices = np.asarray(skinning.GetJointIndicesPrimvar().Get())
    n_points = len(UsdGeom.Mesh(mesh).GetPointsAttr().Get())
    heads = np.arange(0, n_points, 6)  # the first vertex of each octahedron sits on its parent joint
    assert n_points == 6 * 6  # six bones of non-zero length
    for code in (0.0, 11.0, 30.0):
        xforms = query.ComputeSkinningTransforms(code)
        points = UsdGeom.Mesh(mesh).GetPointsAttr().Get()
        assert skinning.ComputeSkinnedPoints(xforms, points, code)
        joints = np.asarray(query.ComputeJointSkelTransforms(code))[:, 3, :3]
        np.testing.assert_allclose(np.asarray(points)[heads], joints[indices[heads]], atol=1e-4)


def test_usd_outputs_have_no_validation_errors(bvh, tmp_path):
    for ext in (".usda", ".usdz"):
        dest = tmp_path / f"v{ext}"
        convert(bvh, dest)
        errors, _others = usd_validation_errors(dest)
        assert errors == [], errors


def test_usd_without_rig_geometry_has_no_mesh(bvh, tmp_path):
    dest = tmp_path / "bare.usda"
    write_usd(read_bvh(bvh).clips[0], dest, with_rig_geometry=False)
    stage = Usd.Stage.Open(str(dest))
    assert not any(p.IsA(UsdGeom.Mesh) for p in stage.Traverse())
    assert usd_joint_positions(dest)[3].shape == (FRAMES, 7, 3)


def test_usd_units_and_up_axis_options_keep_metres(bvh, tmp_path):
    clip, ref, size = reference(bvh)
    dest = tmp_path / "cm_z.usda"
    write_usd(clip, dest, meters_per_unit=0.01, up_axis="Z")
    stage = Usd.Stage.Open(str(dest))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert UsdGeom.GetStageUpAxis(stage) == "Z"
    _, _, _, pos = usd_joint_positions(dest)
    y_to_z = quat.axis_angle("X", np.pi / 2)  # +Y becomes +Z
    assert_close(pos, quat.rotate(y_to_z, ref), size, "centimetre Z-up USD")


# ------------------------------------------------------------------------------------------------ BVH -> glTF


@pytest.mark.parametrize("ext", [".glb", ".gltf"])
@pytest.mark.parametrize("with_mesh", [True, False])
def test_bvh_to_gltf_joint_positions_match_bvh_fk_in_metres(bvh, tmp_path, ext, with_mesh):
    clip, ref, size = reference(bvh)
    dest = tmp_path / f"out{ext}"
    write_gltf(clip, dest, with_mesh=with_mesh)
    if ext == ".gltf":
        assert (tmp_path / "out.bin").is_file()
    times, pos = gltf_joint_positions(dest)
    np.testing.assert_allclose(times, clip.sample_times(), rtol=1e-6)
    assert_close(pos, ref, size, f"{ext} vs BVH FK")

    g = GltfFile(dest)
    assert g.gltf.asset.generator == f"kfusd {__version__}"
    assert len(g.gltf.animations) == 1
    assert (len(g.gltf.meshes or []) == 1) == with_mesh
    anim = g.gltf.animations[0]
    assert {s.interpolation for s in anim.samplers} == {"LINEAR"}
    assert len({s.input for s in anim.samplers}) == 1  # one shared input accessor
    acc = g.gltf.accessors[anim.samplers[0].input]
    t = g.accessor(anim.samplers[0].input)[:, 0]
    assert np.all(np.diff(t) > 0)
    assert (acc.min, acc.max) == ([float(t[0])], [float(t[-1])])
    for view in g.gltf.bufferViews:
        assert view.byteOffset % 4 == 0
    # inverse bind matrices invert the rest world matrices
    ibm = g.accessor(g.gltf.skins[0].inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    locals_ = g.rest_locals()
    parents = g.parents()
    world = np.zeros_like(locals_)
    for i in range(len(clip.skeleton)):
        world[i] = locals_[i] if parents[i] < 0 else world[parents[i]] @ locals_[i]
    np.testing.assert_allclose(ibm @ world[: len(ibm)], np.broadcast_to(np.eye(4), ibm.shape), atol=1e-6)
    if with_mesh:
        prim = g.gltf.meshes[0].primitives[0]
        joints0 = g.accessor(prim.attributes.JOINTS_0)
        weights0 = g.accessor(prim.attributes.WEIGHTS_0)
        assert g.gltf.accessors[prim.attributes.JOINTS_0].componentType == 5121
        assert joints0.max() < len(clip.skeleton)
        np.testing.assert_allclose(weights0.sum(axis=1), 1.0)


def test_gltf_outputs_pass_the_khronos_validator(bvh, tmp_path, node_modules):
    clip = read_bvh(bvh).clips[0]
    files = []
    for name, kwargs in (("a.glb", {}), ("b.gltf", {}), ("c.glb", {"with_mesh": False})):
        write_gltf(clip, tmp_path / name, **kwargs)
        files.append(tmp_path / name)
    files.append(tmp_path / "w.glb")
    write_gltf(_irregular_clip(), files[-1])
    reports = validate_gltf(node_modules, files, tmp_path)
    for f in files:
        issues = reports[f.name]
        assert issues["numErrors"] == 0, f"{f.name}: {describe(issues)}"
        assert issues["numWarnings"] == 0, f"{f.name}: {describe(issues)}"
    assert [m["code"] for m in reports["c.glb"]["messages"]] == ["UNUSED_OBJECT"]  # the skin of a bones-only file


# ------------------------------------------------------------------------------------------------ round trips


def test_usd_to_gltf_to_usd_keeps_joint_positions(bvh, tmp_path):
    clip, ref, size = reference(bvh)
    first, middle, last = tmp_path / "a.usda", tmp_path / "b.glb", tmp_path / "c.usdc"
    convert(bvh, first)
    convert(first, middle)
    convert(middle, last)
    for path in (first, last):
        codes, tcps, tokens, pos = usd_joint_positions(path)
        assert tcps == 120.0
        np.testing.assert_array_equal(codes, np.arange(FRAMES))
        assert_close(pos, ref, size, path.name)
    assert usd_joint_positions(first)[2] == usd_joint_positions(last)[2]  # same joint paths
    _, pos = gltf_joint_positions(middle)
    assert_close(pos, ref, size, middle.name)


def test_gltf_to_usd_to_gltf_keeps_joint_positions(bvh, tmp_path):
    clip, ref, size = reference(bvh)
    a, b, c = tmp_path / "a.gltf", tmp_path / "b.usdz", tmp_path / "c.glb"
    write_gltf(clip, a)
    convert(a, b)
    convert(b, c)
    for path in (a, c):
        _, pos = gltf_joint_positions(path)
        assert_close(pos, ref, size, path.name)


def test_outputs_are_byte_identical_when_written_twice(bvh, tmp_path):
    clip = read_bvh(bvh).clips[0]
    for ext in (".usda", ".usdc", ".usdz", ".glb", ".gltf"):
        one, two = tmp_path / "one", tmp_path / "two"
        one.mkdir(exist_ok=True)
        two.mkdir(exist_ok=True)
        (write_usd if ext.startswith(".usd") else write_gltf)(clip, one / f"x{ext}")
        (write_usd if ext.startswith(".usd") else write_gltf)(clip, two / f"x{ext}")
        assert (one / f"x{ext}").read_bytes() == (two / f"x{ext}").read_bytes(), ext
    assert (one / "x.bin").read_bytes() == (two / "x.bin").read_bytes()
    # a zip entry carries a date: the .usdz pins it, so packages written at other times (or zones) match too
    (entry,) = zipfile.ZipFile(one / "x.usdz").infolist()
    assert entry.date_time == (2000, 1, 1, 0, 0, 0) and entry.filename == "x.usdc"


# ------------------------------------------------------------------------------------------------ other clips


def _irregular_clip() -> Clip:
    """A 3-joint clip (metres) with uneven key times, unequal times per track, scale keys and morph weights."""
    joints = [
        Joint("root", -1, np.array([0.0, 1.0, 0.0])),
        Joint("mid", 0, np.array([0.0, 0.5, 0.0]), quat.axis_angle("Z", 0.3)),
        Joint("tip", 1, np.array([0.2, 0.4, 0.0]), scale=np.array([1.0, 2.0, 1.0])),
    ]
    rng = np.random.default_rng(3)
    t_rot = np.cumsum(rng.uniform(0.01, 0.2, 12))
    t_tr = np.cumsum(rng.uniform(0.02, 0.3, 7))
    t_sc = np.cumsum(rng.uniform(0.05, 0.3, 5))
    rot = quat.make_continuous(quat.normalize(rng.normal(size=(12, 4))))
    rot = slerp(np.tile(quat.IDENTITY, (12, 1)), rot, 0.5)  # under 180 degrees between keys
    tracks = [
        Track("root/translation", 0, Kind.TRANSLATION, t_tr, rng.normal(size=(7, 3))),
        Track("mid/rotation", 1, Kind.ROTATION, t_rot, rot),
        Track("tip/rotation", 2, Kind.ROTATION, t_rot[::2], rot[::2][::-1].copy()),
        Track("mid/scale", 1, Kind.SCALE, t_sc, rng.uniform(0.5, 1.5, (5, 3))),
        Track("face", -1, Kind.WEIGHTS, t_sc, rng.uniform(0.0, 1.0, (5, 2))),
    ]
    return Clip("irregular", Skeleton(joints, meters_per_unit=1.0), tracks, frame_rate=None)


def test_regroup_usd_shares_key_times_per_attribute_and_plays_the_same():
    clip = _irregular_clip()
    usd = regroup(clip, "usd")
    assert [t.id for t in usd.tracks] == [t.id for t in clip.tracks]
    groups = usd.groups()
    assert set(groups) == {"irregular.translations", "irregular.rotations", "irregular.scales", "irregular.weights"}
    rot = groups["irregular.rotations"]
    np.testing.assert_array_equal(rot[0].times, rot[1].times)
    assert {t.storage for t in usd.tracks if t.kind == Kind.SCALE} == {Storage.FLOAT16}
    assert {t.storage for t in usd.tracks if t.kind != Kind.SCALE} == {Storage.FLOAT32}
    fine = np.linspace(0.0, 3.0, 301)
    for before, after in zip(clip.tracks, usd.tracks, strict=True):
        # half3 scales play as usd-core rounds them (to half on the way): within two half steps of the float lerp
        rtol = 2.0**-9 if after.storage == Storage.FLOAT16 else 0.0
        np.testing.assert_allclose(evaluate(after, fine), evaluate(before, fine), rtol=rtol, atol=1e-12)
    gltf = regroup(usd, "gltf")
    assert [t.group for t in gltf.tracks] == [t.id for t in gltf.tracks]
    with pytest.raises(ValueError):
        regroup(clip, "fbx")


def test_regroup_usd_bakes_step_and_cubicspline_tracks():
    times = np.array([0.0, 0.5, 1.0])
    values = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [-1.0, 0.0, 1.0]])
    tangents = np.array([[0.0, 0.0, 0.0], [4.0, -4.0, 2.0], [0.0, 0.0, 0.0]])
    step = Track("a/translation", 0, Kind.TRANSLATION, times, values, Interpolation.STEP)
    cubic = Track("b/scale", 1, Kind.SCALE, times, values + 1, Interpolation.CUBICSPLINE, "", tangents, tangents)
    skeleton = Skeleton([Joint("a", -1), Joint("b", 0)])
    baked = regroup(Clip("c", skeleton, [step, cubic], frame_rate=30.0), "usd")
    b_step, b_cubic = baked.tracks
    assert {b_step.interpolation, b_cubic.interpolation} == {Interpolation.LINEAR}
    np.testing.assert_allclose(evaluate(b_step, [0.25, 0.5 - STEP_EPSILON, 0.75]), values[[0, 0, 1]], atol=1e-12)
    assert len(b_cubic.times) == 31  # 30 Hz over 1 s
    fine = np.linspace(0, 1, 201)
    err = np.abs(evaluate(b_cubic, fine) - evaluate(cubic, fine)).max()
    assert err < 0.02  # chord error of 30 Hz samples on a curve bending up to ~100 units/s^2: h^2/8 * 100 = 0.014
    np.testing.assert_allclose(evaluate(b_cubic, b_cubic.times), evaluate(cubic, b_cubic.times), atol=1e-12)


def test_irregular_clip_to_usd_uses_seconds_times_tcps_and_plays_as_the_clip(tmp_path):
    clip = _irregular_clip()
    dest = tmp_path / "irregular.usda"
    write_usd(clip, dest)
    codes, tcps, _, pos = usd_joint_positions(dest)
    assert tcps == 24.0  # no frame rate and no frame grid: USD's default
    np.testing.assert_allclose(codes, clip.sample_times() * 24.0)
    stage = Usd.Stage.Open(str(dest))
    anim = UsdSkel.Animation(next(p for p in stage.Traverse() if p.IsA(UsdSkel.Animation)))
    # USD stores scales as half3 and interpolates them in half arithmetic: take its scales (checked against the
    # clip to half precision) and compare everything else to 1e-5 of the size
    T, R, S = local_pose(clip, codes / tcps)
    usd_scales = np.array([np.asarray(anim.GetScalesAttr().Get(c), dtype=np.float64)[1] for c in codes])
    np.testing.assert_allclose(usd_scales, S[:, 1], rtol=2.0**-9)
    S[:, 1] = usd_scales
    ref = world_positions(clip.skeleton.parents, T, R, S)
    np.testing.assert_allclose(pos, ref, atol=1e-5 * 2.0)
    assert anim.GetScalesAttr().GetTypeName() == "half3[]"
    assert len(anim.GetScalesAttr().GetTimeSamples()) == 5
    assert list(anim.GetBlendShapesAttr().Get()) == ["shape0", "shape1"]
    w = clip.track("face")
    np.testing.assert_allclose(anim.GetBlendShapeWeightsAttr().Get(w.times[2] * 24.0), w.values[2], rtol=1e-6)


def test_irregular_clip_to_gltf_keeps_every_channel(tmp_path):
    clip = _irregular_clip()
    dest = tmp_path / "irregular.glb"
    write_gltf(clip, dest)
    g = GltfFile(dest)
    channels = g.channels()
    targets = sorted((c[0], c[1]) for c in channels)
    assert targets == [(0, "translation"), (1, "rotation"), (1, "scale"), (2, "rotation"), (4, "weights")]
    assert len({s.input for s in g.gltf.animations[0].samplers}) == 4  # rotations of "tip" have other times
    morph = g.gltf.nodes[4]
    assert len(g.gltf.meshes[morph.mesh].primitives[0].targets) == 2
    weights = next(c for c in channels if c[1] == "weights")
    np.testing.assert_allclose(weights[4].reshape(5, 2), clip.track("face").values, rtol=1e-6)
    times = np.linspace(0.0, 3.0, 97)
    np.testing.assert_allclose(g.world_positions(times)[:, :3], clip_world_positions(clip, times), atol=2e-5)


def test_z_up_clip_is_stood_up_in_gltf(tmp_path):
    clip = _irregular_clip()
    clip.skeleton.up_axis = "Z"
    dest = tmp_path / "zup.glb"
    write_gltf(clip, dest)
    times = np.linspace(0.0, 3.0, 31)
    z_to_y = quat.axis_angle("X", -np.pi / 2)
    np.testing.assert_allclose(
        GltfFile(dest).world_positions(times)[:, :3], quat.rotate(z_to_y, clip_world_positions(clip, times)), atol=2e-5
    )


def test_gltf_keys_closer_than_float32_keep_the_later_one(tmp_path, node_modules):
    times = np.array([0.0, 1.0, 1.0 + 1e-9, 2.0])
    values = np.array([[0.0, 0, 0], [1.0, 0, 0], [5.0, 0, 0], [6.0, 0, 0]])
    clip = Clip("jump", Skeleton([Joint("j", -1)]), [Track("j/t", 0, Kind.TRANSLATION, times, values)])
    dest = tmp_path / "jump.glb"
    write_gltf(clip, dest)
    (channel,) = GltfFile(dest).channels()
    np.testing.assert_array_equal(channel[3], [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(channel[4][:, 0], [0.0, 5.0, 6.0])
    assert validate_gltf(node_modules, [dest], tmp_path)["jump.glb"]["numErrors"] == 0


def test_time_codes_are_frame_indices_on_a_frame_grid_only():
    rate, codes = time_codes(np.arange(0, 100, 3) * 0.0083333, 120.0)  # a thinned BVH at 120 fps
    assert rate == 120.0
    np.testing.assert_array_equal(codes, np.arange(0, 100, 3))
    rate, codes = time_codes(np.array([1, 2, 5]) / 24.0, None)  # glTF: rate from the key spacing
    assert rate == 24.0
    np.testing.assert_array_equal(codes, [1, 2, 5])
    rate, codes = time_codes(np.array([0.0, 0.013, 0.05]), 30.0)  # off the grid: seconds * tcps
    np.testing.assert_allclose(codes, [0.0, 0.39, 1.5])


# ------------------------------------------------------------------------------------------------ errors


def test_convert_refuses_unsupported_pairs_and_options(bvh, tmp_path):
    convert(bvh, tmp_path / "a.usda")
    with pytest.raises(UsageError, match="cannot convert usd to usd"):
        convert(tmp_path / "a.usda", tmp_path / "b.usdc")
    with pytest.raises(UsageError, match="unknown output format"):
        convert(bvh, tmp_path / "b.fbx")
    with pytest.raises(UsageError, match="unknown input format"):
        convert(tmp_path / "x.obj", tmp_path / "b.usda")
    with pytest.raises(UsageError):
        write_usd(read_bvh(bvh).clips[0], tmp_path / "x.glb")
    with pytest.raises(UsageError):
        write_gltf(read_bvh(bvh).clips[0], tmp_path / "x.usda")
    assert not (tmp_path / "x.glb").exists() and not (tmp_path / "x.usda").exists()


def test_convert_reports_bad_input_as_one_line(tmp_path):
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT a\n{\n")
    with pytest.raises(InputError):
        convert(bad, tmp_path / "out.glb")
    assert not (tmp_path / "out.glb").exists()


def test_units_option_sets_bvh_scale(bvh, tmp_path):
    dest = tmp_path / "m.usda"
    convert(bvh, dest, units=0.01)
    assert UsdGeom.GetStageMetersPerUnit(Usd.Stage.Open(str(dest))) == 0.01


# ------------------------------------------------------------------------------------------------ samples


def test_samples_are_the_converted_short_clip(tmp_path):
    """samples/cmu_131_01_short.{usda,glb} hold the joint motion of samples/cmu_131_01_short.bvh (Quick start)."""
    samples = Path(__file__).resolve().parents[1] / "samples"
    clip, ref, size = reference(samples / "cmu_131_01_short.bvh")
    assert len(ref) == 240 and len(clip.skeleton) == 38
    codes, tcps, _, pos = usd_joint_positions(samples / "cmu_131_01_short.usda")
    assert tcps == 120.0
    np.testing.assert_array_equal(codes, np.arange(240))
    assert_close(pos, ref, size, "samples/cmu_131_01_short.usda")
    _, pos = gltf_joint_positions(samples / "cmu_131_01_short.glb")
    assert_close(pos, ref, size, "samples/cmu_131_01_short.glb")
    for name in ("cmu_131_01_short.usda", "cmu_131_01_short.glb"):
        assert (samples / name).stat().st_size < 1_000_000


def test_sample_glb_passes_the_khronos_validator(node_modules, tmp_path):
    sample = Path(__file__).resolve().parents[1] / "samples" / "cmu_131_01_short.glb"
    issues = validate_gltf(node_modules, [sample], tmp_path)[sample.name]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, describe(issues)


# ------------------------------------------------------------------------------------------------ with thinning


@pytest.mark.parametrize("ext", [".usda", ".glb"])
def test_convert_with_compress_thins_keys_within_the_bound(bvh, tmp_path, ext):
    reduce = pytest.importorskip("kfusd.reduce")
    if not hasattr(reduce, "reduce_bounded"):
        pytest.skip("kfusd.reduce.reduce_bounded not available yet")
    from kfusd.compress import CompressOptions

    clip, ref, size = reference(bvh)
    # the synthetic motion is large and fast: 2 mm keeps every key; 5 cm alone (no share of the skeleton size)
    options = CompressOptions(max_error_m=0.05, max_error_share=None)
    dest = tmp_path / f"thin{ext}"
    notes = convert(bvh, dest, compress=options)
    assert any("keys thinned" in n for n in notes)
    if ext == ".usda":
        stage = Usd.Stage.Open(str(dest))
        anim = UsdSkel.Animation(next(p for p in stage.Traverse() if p.IsA(UsdSkel.Animation)))
        assert len(anim.GetRotationsAttr().GetTimeSamples()) < FRAMES
        pos = _usd_positions_at(dest, np.arange(FRAMES, dtype=float))  # every frame, kept or not
    else:
        g = GltfFile(dest)
        assert sum(len(c[3]) for c in g.channels()) < sum(t.keys for t in clip.tracks)
        pos = g.world_positions(clip.sample_times())[:, g.gltf.skins[0].joints]
    err = np.linalg.norm(pos - ref, axis=2).max()
    assert err <= options.max_error_m * 1.01 + 1e-5 * size


def _usd_positions_at(path, codes):
    stage = Usd.Stage.Open(str(path))
    root = UsdSkel.Root(stage.GetDefaultPrim())
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(UsdSkel.Skeleton(next(p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))))
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    return np.array([np.asarray(query.ComputeJointSkelTransforms(c))[:, 3, :3] for c in codes]) * mpu


def test_three_js_plays_the_converted_glb_like_the_bvh(bvh, tmp_path, node_modules):
    """A real player: three.js GLTFLoader + AnimationMixer (tests/node/three_playback.mjs) between and at keys."""
    clip, _, size = reference(bvh)
    dest = tmp_path / "play.glb"
    write_gltf(clip, dest)
    times = [0.0, 0.0123, 0.1, 0.2345, float(clip.sample_times()[-1])]
    (tmp_path / "times.json").write_text(json.dumps({"0": times}))
    script = Path(__file__).resolve().parent / "node" / "three_playback.mjs"
    proc = subprocess.run(
        ["node", str(script), str(node_modules), str(dest), str(tmp_path / "times.json")],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )
    (played,) = json.loads(proc.stdout)["animations"]
    positions = np.array([played["positions"][str(j)] for j in range(len(clip.skeleton))]).transpose(1, 0, 2)
    expected = clip_world_positions(clip, np.array(times)) * clip.skeleton.meters_per_unit
    assert_close(positions, expected, size, "three.js playback")


@pytest.mark.parametrize("placement", ["rotated uniform scale", "non-uniform scale", "animated"])
def test_usd_skeleton_transform_is_kept_in_gltf_world_positions(bvh, tmp_path, placement):
    """An xform on the SkelRoot moves the joints in world space; the glTF joints must land where UsdSkel puts them."""
    src = tmp_path / "placed.usda"
    write_usd(read_bvh(bvh).clips[0], src)
    stage = Usd.Stage.Open(str(src))
    xf = UsdGeom.Xformable(stage.GetDefaultPrim())
    if placement == "animated":
        op = xf.AddTranslateOp()
        op.Set((0.0, 0.0, 0.0), 0.0)
        op.Set((30.0, -5.0, 12.0), FRAMES - 1.0)
        xf.AddRotateYOp().Set(35.0)
    else:
        xf.AddTranslateOp().Set((3.0, -1.0, 2.0))
        xf.AddRotateXYZOp().Set((20.0, -40.0, 75.0))
        xf.AddScaleOp().Set((1.5, 1.5, 1.5) if placement.startswith("rotated") else (1.0, 2.0, 0.5))
    stage.Save()
    dest = tmp_path / "placed.glb"
    notes = convert(src, dest)
    assert any("Skeleton" in n for n in notes)
    codes, tcps, _, world = usd_joint_positions(src, world=True)
    g = GltfFile(dest)
    joints = g.gltf.skins[0].joints[-world.shape[1] :]
    positions = g.world_positions(codes / tcps)[:, joints]
    assert_close(positions, world, float(np.linalg.norm(np.ptp(world[0], axis=0))), placement)
    if placement == "non-uniform scale":  # cannot fold into the roots: a new root joint holds it
        assert g.gltf.nodes[g.gltf.skins[0].joints[0]].name == "Skeleton_xform"
