"""Converter on the real corpus: every BVH clip to USD and glTF, the skinned glTF samples to USD, the UsdSkel samples
to glTF. Joint world positions are checked at every frame against an independent computation, glTF output with
the Khronos validator, USD output with UsdValidation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from builders.convert import GltfFile, describe, usd_joint_positions, usd_validation_errors, validate_gltf
from pxr import Tf, Usd, UsdGeom

from kfusd import quat
from kfusd.convert import convert
from kfusd.errors import InputError
from kfusd.io.bvh import read_bvh
from kfusd.kinematics import clip_world_positions

pytestmark = pytest.mark.corpus

TOL = 1e-5
"""Allowed joint position error, as a fraction of the skeleton's size."""

BVH = ["cmu_01_01", "cmu_01_03", "cmu_131_01", "cmu_131_03", "cmu_60_12_scaled"]
SKINNED_GLTF = [
    "CesiumMan.glb",
    "RiggedSimple.glb",
    "RiggedFigure.glb",
    "SimpleSkin.gltf",
    "Fox.glb",
    "RecursiveSkeletons.glb",
    "derived/CesiumMan_int16_rotations.glb",
]
USD = [
    "CesiumMan.usdz",
    "RiggedSimple.usdz",
    "RiggedFigure.usdz",
    "SoC-ElephantWithMonochord.usdc",
    "openusd_skinnedArm.usda",
    "openusd_bakeSkinning_lbs.usda",
    "openusd_imagingGL_test_dqs.usda",
    "openusd_imagingGL_skeleton.usda",
    "openusd_bakeSkinning_blendshapesWithNormals.usda",
]


@pytest.fixture(scope="module")
def converted(corpus, tmp_path_factory) -> dict[str, Path]:
    """Every conversion, written once: key "<source>-><ext>"."""
    out = tmp_path_factory.mktemp("convert_corpus")
    files: dict[str, Path] = {}
    for name in BVH:
        for ext in (".usdc", ".glb"):
            files[f"{name}.bvh->{ext}"] = out / f"{name}{ext}"
            convert(corpus / "bvh" / f"{name}.bvh", files[f"{name}.bvh->{ext}"])
    for name in SKINNED_GLTF:
        dest = out / (Path(name).stem + "_from_gltf.usda")
        convert(corpus / "gltf" / name, dest)
        files[f"{name}->.usda"] = dest
    for name in USD:
        dest = out / (Path(name).stem + "_from_usd.glb")
        convert(corpus / "usd" / name, dest)
        files[f"{name}->.glb"] = dest
    return files


def _size(positions: np.ndarray) -> float:
    return float(np.linalg.norm(np.ptp(positions[0], axis=0))) or 1.0


@pytest.mark.parametrize("name", BVH)
def test_corpus_bvh_joint_positions_survive_conversion(corpus, converted, name):
    clip = read_bvh(corpus / "bvh" / f"{name}.bvh").clips[0]
    ref = clip_world_positions(clip, clip.sample_times()) * clip.skeleton.meters_per_unit
    size = _size(ref)
    codes, tcps, _, usd = usd_joint_positions(converted[f"{name}.bvh->.usdc"])
    assert tcps == 120.0
    np.testing.assert_array_equal(codes, np.arange(len(ref)))
    assert np.abs(usd - ref).max() / size <= TOL
    g = GltfFile(converted[f"{name}.bvh->.glb"])
    times = g.accessor(g.gltf.animations[0].samplers[0].input)[:, 0]
    gltf = g.world_positions(times)[:, g.gltf.skins[0].joints]
    assert np.abs(gltf - ref).max() / size <= TOL


def test_corpus_outputs_pass_the_khronos_validator(converted, node_modules, tmp_path):
    files = [p for k, p in converted.items() if k.endswith("->.glb")]
    reports = validate_gltf(node_modules, files, tmp_path)
    for f in files:
        assert reports[f.name]["numErrors"] == 0, f"{f.name}: {describe(reports[f.name])}"


def test_corpus_usd_outputs_have_no_validation_errors(converted):
    for key, path in converted.items():
        if path.suffix.startswith(".usd"):
            errors, _ = usd_validation_errors(path)
            assert errors == [], f"{key}: {errors}"


def _gltf_paths(g: GltfFile) -> dict[str, int]:
    """Node index by joint path as the USD writer spells it ("a/b_c"), for paths unique in the file."""
    parents = g.parents()
    names = [Tf.MakeValidIdentifier((n.name or f"node{i}").rsplit("/", 1)[-1]) for i, n in enumerate(g.gltf.nodes)]

    def path(i: int) -> str:
        return names[i] if parents[i] < 0 else f"{path(int(parents[i]))}/{names[i]}"

    seen: dict[str, list[int]] = {}
    for i in range(len(names)):
        seen.setdefault(path(i), []).append(i)
    return {p: ids[0] for p, ids in seen.items() if len(ids) == 1}


@pytest.mark.parametrize("name", SKINNED_GLTF)
def test_corpus_gltf_to_usd_keeps_joint_world_positions(corpus, converted, name):
    src = GltfFile(corpus / "gltf" / name)
    codes, tcps, tokens, usd = usd_joint_positions(converted[f"{name}->.usda"])
    times = codes / tcps
    expected = src.world_positions(times)
    by_path = _gltf_paths(src)
    matched = [(j, by_path[t]) for j, t in enumerate(tokens) if t in by_path]
    assert len(matched) == len(tokens)  # every USD joint is a node of the source (same path of names)
    assert set(src.gltf.skins[0].joints) <= {n for _, n in matched}  # the skin's joints, plus their ancestors
    joints, nodes = zip(*matched, strict=True)
    actual, wanted = usd[:, list(joints)], expected[:, list(nodes)]
    assert np.abs(actual - wanted).max() / _size(wanted) <= TOL


@pytest.mark.parametrize("name", USD)
def test_corpus_usd_to_gltf_keeps_joint_world_positions(corpus, converted, name):
    src = corpus / "usd" / name
    g = GltfFile(converted[f"{name}->.glb"])
    if name.startswith("openusd_bakeSkinning_blendshapes"):  # weights only: one morph node, driven by "weights"
        assert [c[1] for c in g.channels()] == ["weights"]
        return
    codes, tcps, _, world = usd_joint_positions(src, world=True)
    if str(UsdGeom.GetStageUpAxis(Usd.Stage.Open(str(src)))) == "Z":
        world = quat.rotate(quat.axis_angle("X", -np.pi / 2), world)
    joints = g.gltf.skins[0].joints[-world.shape[1] :]
    actual = g.world_positions(codes / tcps)[:, joints]
    assert np.abs(actual - world).max() / _size(world) <= TOL


def test_corpus_round_trip_usd_gltf_usd(corpus, tmp_path):
    src = corpus / "bvh" / "cmu_131_01.bvh"
    clip = read_bvh(src).clips[0]
    ref = clip_world_positions(clip, clip.sample_times()) * clip.skeleton.meters_per_unit
    a, b, c = tmp_path / "a.usdc", tmp_path / "b.gltf", tmp_path / "c.usda"
    convert(src, a)
    convert(a, b)
    convert(b, c)
    codes, tcps, tokens, pos = usd_joint_positions(c)
    assert tcps == 120.0 and len(codes) == len(ref)
    assert tokens == usd_joint_positions(a)[2]
    assert np.abs(pos - ref).max() / _size(ref) <= TOL


@pytest.mark.parametrize("name", ["BoxAnimated.glb", "InterpolationTest.glb", "AnimatedMorphCube.glb"])
def test_corpus_gltf_without_skin_is_refused(corpus, tmp_path, name):
    with pytest.raises(InputError, match="skin"):
        convert(corpus / "gltf" / name, tmp_path / "x.usda")
    assert not (tmp_path / "x.usda").exists()
