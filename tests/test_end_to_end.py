"""End to end on the corpus: kfusd compress (default method, default 1 mm) and the players' own judgement.

- USD: the output opens, UsdSkel.SkeletonQuery computes joint transforms at every original time code, and the
  joint positions USD itself computes (its own interpolation) stay within the tolerance of the input's.
- glTF: the Khronos validator reports 0 errors on every output, and three.js (GLTFLoader + AnimationMixer)
  plays input and output with node positions that differ by no more than kfusd's own reported error.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from builders.gltf import CORPUS_FILES as GLTF_FILES
from builders.gltf import validate  # one list of the corpus glTF files

from kfusd.compress import CompressOptions, compress_file
from kfusd.io.gltf import GltfDocument

TOLERANCE_M = 0.001
HERE = Path(__file__).resolve().parent
PLAYBACK = HERE / "node" / "three_playback.mjs"

USD_FILES = [
    "CesiumMan.usdz",
    "RiggedFigure.usdz",
    "RiggedSimple.usdz",
    "SoC-ElephantWithMonochord.usdc",
    "openusd_bakeSkinning_blendshapesWithNormals.usda",
    "openusd_bakeSkinning_lbs.usda",
    "openusd_imagingGL_skeleton.usda",
    "openusd_imagingGL_test_dqs.usda",
    "openusd_skinnedArm.usda",
]


def _usd_joint_positions(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per Skeleton with an animation: (time codes, skel-space joint positions in metres (T, J, 3)), computed by
    UsdSkel at every time code of the bound animation's attributes in this file."""
    from pxr import Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.Open(str(path))
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    cache = UsdSkel.Cache()
    out = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdSkel.Root):
            continue
        cache.Populate(UsdSkel.Root(prim), Usd.TraverseInstanceProxies())
    for prim in stage.Traverse():
        if not prim.IsA(UsdSkel.Skeleton):
            continue
        query = cache.GetSkelQuery(UsdSkel.Skeleton(prim))
        anim = query.GetAnimQuery()
        if not query or not anim:
            continue
        codes = np.array(anim.GetJointTransformTimeSamples())
        if len(codes) == 0:
            continue
        pos = np.stack([np.array(query.ComputeJointSkelTransforms(float(c)))[:, 3, :3] for c in codes]) * mpu
        out[str(prim.GetPath())] = (codes, pos)
    return out


def _usd_positions_at(path: Path, skel: str, codes: np.ndarray) -> np.ndarray:
    from pxr import Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Root):
            cache.Populate(UsdSkel.Root(prim), Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(skel)))
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    return np.stack([np.array(query.ComputeJointSkelTransforms(float(c)))[:, 3, :3] for c in codes]) * mpu


@pytest.mark.corpus
@pytest.mark.parametrize("name", USD_FILES)
def test_usd_corpus_compresses_within_the_bound_as_usd_itself_plays_it(corpus: Path, tmp_path: Path, name: str):
    src = corpus / "usd" / name
    dest = tmp_path / f"out{src.suffix}"
    result = compress_file(src, dest, CompressOptions(max_error_m=TOLERANCE_M))
    assert dest.exists()
    before = _usd_joint_positions(src)
    only_weights = all(t.kind.value == "weights" for c in result.clips for t in c.original.tracks)
    assert before or only_weights, f"{name}: no joint animation found by UsdSkel"
    for skel, (codes, pos) in before.items():
        after = _usd_positions_at(dest, skel, codes)  # the output at every ORIGINAL time code
        assert after.shape == pos.shape
        err = float(np.linalg.norm(after - pos, axis=-1).max())
        assert err <= TOLERANCE_M * (1 + 1e-3) + 1e-7, f"{name} {skel}: {err * 1e3:.4f} mm"
    reported = max((c.error.position_max_m for c in result.clips), default=0.0)
    assert reported <= TOLERANCE_M * (1 + 1e-9)


def _three_positions(node_modules: Path, requests: list[tuple[Path, dict[int, list[float]]]], tmp: Path) -> list[dict]:
    """Per (file, {animation: times}) of ``requests``: {animation index: what three.js played}. One node process
    for every file (tests/node/three_playback.mjs takes several; each is loaded and played on its own)."""
    args = []
    for k, (path, times) in enumerate(requests):
        request = tmp / f"{k}.{path.stem}.{path.suffix[1:]}.times.json"
        request.write_text(json.dumps({str(a): t for a, t in times.items()}))
        args += [str(path), str(request)]
    proc = subprocess.run(
        ["node", str(PLAYBACK), str(node_modules), *args, "--normalize-keys"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    played = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(played) == len(requests), proc.stderr[-3000:]
    return [{a["index"]: a for a in p["animations"]} for p in played]


@pytest.fixture(scope="module")
def gltf_outputs(corpus: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path, object]]:
    folder = tmp_path_factory.mktemp("e2e_gltf")
    out = {}
    for rel in GLTF_FILES:
        src = corpus / "gltf" / rel
        dest = folder / (rel.replace("/", "__"))
        out[rel] = (src, dest, compress_file(src, dest, CompressOptions(max_error_m=TOLERANCE_M)))
    return out


@pytest.mark.corpus
@pytest.mark.node
def test_gltf_corpus_outputs_pass_the_khronos_validator(gltf_outputs, node_modules: Path) -> None:
    files = [dest for _, dest, _ in gltf_outputs.values()]
    reports = validate(node_modules, files)
    for path in files:
        errors = [m for m in reports[str(path)]["messages"] if m["severity"] == 0]
        assert not errors, f"{path.name}: {errors[:3]}"


@pytest.fixture(scope="module")
def three_played(gltf_outputs, node_modules: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple]:
    """Per corpus file: (animation count, three.js's playback of the input, of the output), at every original key
    time of each animation."""
    requests, counts = [], {}
    for rel, (src, dest, _) in gltf_outputs.items():
        clips = GltfDocument.open(src).animations.clips
        times = {a: clip.sample_times().tolist() for a, clip in enumerate(clips)}
        requests += [(src, times), (dest, times)]
        counts[rel] = len(clips)
    played = _three_positions(node_modules, requests, tmp_path_factory.mktemp("e2e_three"))
    return {rel: (counts[rel], played[2 * k], played[2 * k + 1]) for k, rel in enumerate(gltf_outputs)}


@pytest.mark.corpus
@pytest.mark.node
@pytest.mark.parametrize("rel", GLTF_FILES)
def test_three_js_plays_the_output_within_kfusds_reported_error(gltf_outputs, three_played, rel: str) -> None:
    _, _, result = gltf_outputs[rel]
    count, before, after = three_played[rel]
    assert count == len(result.clips)
    for a in range(count):
        reported = result.clips[a].error
        assert reported.position_max_m <= TOLERANCE_M * (1 + 1e-9)
        worst = 0.0
        for node, pos in before[a]["positions"].items():
            if node not in after[a]["positions"]:
                continue
            d = np.linalg.norm(np.asarray(after[a]["positions"][node]) - np.asarray(pos), axis=-1).max()
            worst = max(worst, float(d))
        # three.js computes in float32: allow 1e-6 of the scene's extent on top of kfusd's figure
        extent = max(1.0, max(float(np.abs(np.asarray(p)).max()) for p in before[a]["positions"].values()))
        assert worst <= reported.joint_position_max_m * (1 + 1e-6) + 1e-6 * extent, (
            f"{rel} animation {a}: three.js sees {worst * 1e3:.4f} mm, kfusd reported "
            f"{reported.joint_position_max_m * 1e3:.4f} mm (joints) / {reported.position_max_m * 1e3:.4f} mm"
        )
        for node, w in before[a]["weights"].items():
            if node in after[a]["weights"]:
                dw = float(np.abs(np.asarray(after[a]["weights"][node]) - np.asarray(w)).max())
                assert dw <= max(reported.weights_max, 0.0) + 1e-6


@pytest.mark.parametrize(("scale", "omega"), [(100.0, 0.02), (0.01, 2.0)])
def test_usd_error_is_bounded_in_world_metres_under_a_scaling_parent(
    tmp_path: Path, scale: float, omega: float
) -> None:
    """A Skeleton under a scaled Xform: the bound holds for the joints' WORLD positions as USD computes them."""
    from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

    from kfusd import quat

    path = tmp_path / "scaled.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetTimeCodesPerSecond(30)
    UsdGeom.Xform.Define(stage, "/World").AddScaleOp().Set(Gf.Vec3f(scale, scale, scale))
    root = UsdSkel.Root.Define(stage, "/World/Char")
    skel = UsdSkel.Skeleton.Define(stage, "/World/Char/Skel")
    joints = ["a", "a/b", "a/b/c"]
    skel.CreateJointsAttr(joints)
    rest = [Gf.Matrix4d().SetTranslate(Gf.Vec3d(0, 30, 0)) for _ in joints]
    skel.CreateRestTransformsAttr(rest)
    skel.CreateBindTransformsAttr(rest)
    anim = UsdSkel.Animation.Define(stage, "/World/Char/Anim")
    anim.CreateJointsAttr(joints)
    n = 90
    t = np.arange(n) / 30.0
    angles = np.stack([np.sin(omega * t + k) * 0.6 for k in range(3)], -1)  # slow for 30 m bones at scale 100
    for i in range(n):
        q = quat.from_euler(np.tile(angles[i], (3, 1)) * [[1.0], [0.7], [0.4]], "ZYX").astype(np.float32)
        anim.GetRotationsAttr().Set(Vt.QuatfArray.FromNumpy(q), float(i))
        anim.GetTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(np.tile([0, 30, 0], (3, 1)).astype(np.float32)), i)
    anim.GetScalesAttr().Set(Vt.Vec3hArray.FromNumpy(np.ones((3, 3), np.float16)))
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
    UsdSkel.BindingAPI.Apply(root.GetPrim())
    stage.GetRootLayer().Save()

    dest = tmp_path / "scaled.kf.usda"
    compress_file(path, dest, CompressOptions(max_error_m=TOLERANCE_M))

    def world(p: Path) -> np.ndarray:
        st = Usd.Stage.Open(str(p))
        cache = UsdSkel.Cache()
        cache.Populate(UsdSkel.Root(st.GetPrimAtPath("/World/Char")), Usd.TraverseInstanceProxies())
        query = cache.GetSkelQuery(UsdSkel.Skeleton(st.GetPrimAtPath("/World/Char/Skel")))
        xf = UsdGeom.XformCache()
        out = []
        for i in range(n):
            xf.SetTime(float(i))
            out.append(np.array(query.ComputeJointWorldTransforms(xf))[:, 3, :3])
        return np.stack(out) * 0.01

    err = float(np.linalg.norm(world(dest) - world(path), axis=-1).max())
    assert err <= TOLERANCE_M * (1 + 1e-3) + 1e-7, f"scale {scale}: {err * 1e3:.4f} mm in the world"
    out_stage = Usd.Stage.Open(str(dest))
    kept = len(UsdSkel.Animation(out_stage.GetPrimAtPath("/World/Char/Anim")).GetRotationsAttr().GetTimeSamples())
    assert kept < n  # something was thinned, so the bound was really exercised


def test_refit_keeps_fewer_keys_within_the_bound_and_survives_recompression(tmp_path: Path) -> None:
    """--refit moves key values (least squares); the output, read back, is still within the bound of the
    original, and compressing it again (provenance: only the budget left) does not drift past it. The file has
    a bone mesh, so the default bound covers its vertices (issue 13): measured with the mesh point set."""
    from kfusd.mesh import mesh_point_set, vertex_error
    from kfusd.metric import ErrorMeter

    src = Path(__file__).resolve().parents[1] / "samples" / "cmu_131_01_short.glb"
    original = GltfDocument.open(src).animations.clips[0]
    meshes = GltfDocument.open(src).mesh_set()
    assert meshes.complete and meshes.meshes
    meter = ErrorMeter(original, points=mesh_point_set(meshes, original))
    plain = compress_file(src, tmp_path / "plain.glb", CompressOptions(max_error_m=TOLERANCE_M, refit=False))
    once = compress_file(src, tmp_path / "once.glb", CompressOptions(max_error_m=TOLERANCE_M, refit=True))
    assert once.clips[0].reduced.keys < plain.clips[0].reduced.keys
    twice = tmp_path / "twice.glb"
    compress_file(tmp_path / "once.glb", twice, CompressOptions(max_error_m=TOLERANCE_M, refit=True))
    for path in (tmp_path / "once.glb", twice):
        reduced = GltfDocument.open(path).animations.clips[0]
        err = meter.measure(reduced).position_max_m
        assert err <= TOLERANCE_M * (1 + 1e-6), f"{path.name}: {err * 1e3:.4f} mm"
        vertex = vertex_error(meshes, original, reduced, original.sample_times()).max_m
        assert vertex <= TOLERANCE_M * (1 + 1e-6), f"{path.name}: vertex {vertex * 1e3:.4f} mm"
