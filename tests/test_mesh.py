"""The mesh side of the error bound (issue 13): kfusd's skinning of real files equals the real clients' (three.js
r187 for glTF, UsdSkel for USD), and the point sets and morph scales bound what the vertices do."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from kfusd.io.gltf import GltfDocument
from kfusd.io.gltf_mesh import client_weights, read_gltf_meshes
from kfusd.mesh import (
    Mesh,
    MeshSet,
    _polar,
    joint_point_sets,
    joint_world_matrices,
    mesh_world_positions,
    morph_scales,
    morph_weights,
    rest_world_matrices,
    skinned_world_positions,
)
from kfusd.model import Clip, Kind

HERE = Path(__file__).resolve().parent
VERTICES = HERE / "node" / "three_vertices.mjs"

SKINNED_OR_MORPHED_GLTF = [
    "CesiumMan.glb",
    "Fox.glb",
    "RiggedFigure.glb",
    "RiggedSimple.glb",
    "SimpleSkin.gltf",
    "AnimatedMorphCube.glb",
    "AnimatedMorphCube_Quantized/AnimatedMorphCube.gltf",
    "MorphStressTest.glb",
    "derived/MorphStressTest_sparse.glb",
    "derived/CesiumMan_int16_rotations.glb",
    "RecursiveSkeletons.glb",
    "BoxAnimated.glb",
    "InterpolationTest.glb",
]


def sample_times(clip: Clip, limit: int = 40) -> np.ndarray:
    """Key times and midpoints (at most ``limit``, evenly thinned)."""
    keys = clip.sample_times()
    t = np.unique(np.concatenate([keys, (keys[1:] + keys[:-1]) / 2]))
    if len(t) > limit:
        t = t[np.linspace(0, len(t) - 1, limit).round().astype(int)]
    return t


def three_vertices(node_modules: Path, path: Path, times: dict[int, np.ndarray], tmp: Path) -> dict[int, dict]:
    """three.js's world positions of every vertex (by mesh key) and node, per animation index."""
    request = tmp / f"{path.stem}.vertex-times.json"
    request.write_text(json.dumps({str(a): t.tolist() for a, t in times.items()}))
    cmd = ["node", str(VERTICES), str(node_modules), "dump", str(path), str(request), "--normalize-keys"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {a["index"]: a for a in json.loads(proc.stdout)["animations"]}


# --------------------------------------------------------------------------------------------- glTF vs three.js


@pytest.mark.corpus
@pytest.mark.node
@pytest.mark.parametrize("rel", SKINNED_OR_MORPHED_GLTF)
def test_numpy_skinning_equals_three_js(corpus: Path, node_modules: Path, tmp_path: Path, rel: str) -> None:
    path = corpus / "gltf" / rel
    doc = GltfDocument.open(path)
    meshes = read_gltf_meshes(path)
    assert meshes.complete, meshes.notes
    by_key = {m.key: m for m in meshes.meshes}
    times = {a: sample_times(c) for a, c in enumerate(doc.animations.clips)}
    played = three_vertices(node_modules, path, times, tmp_path)
    compared = moved = 0
    for a, clip in enumerate(doc.animations.clips):
        ours = mesh_world_positions(meshes, clip, times[a])
        assert {m["key"] for m in played[a]["meshes"]} == set(by_key)
        for pm in played[a]["meshes"]:
            theirs = np.asarray(pm["positions"]).reshape(len(times[a]), -1, 3)
            mine = ours[by_key[pm["key"]].name]
            size = float(np.ptp(theirs.reshape(-1, 3), axis=0).max())
            np.testing.assert_allclose(mine, theirs, rtol=0, atol=2e-6 * max(size, 1e-3), err_msg=f"{rel} {pm['key']}")
            compared += theirs.size
            moved += int(np.ptp(theirs, axis=0).max() > 1e-4 * size)
    assert compared > 0 and moved > 0  # something was skinned, morphed or moved


def test_client_weights_normalize_as_three_js() -> None:
    w = np.array([[0.5, 0.5, 0.5, 0.5], [0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(client_weights(w), [[0.25] * 4, [1, 0, 0, 0], [1, 0, 0, 0]])
    q = client_weights(np.array([[100, 100, 55, 0]]) / 255.0, np.dtype(np.uint8))
    assert np.all(np.round(q * 255) == q * 255)  # rounded back into the stored bytes, as setXYZW does


# --------------------------------------------------------------------------------------------- the bound's inputs


def _perturbed(clip: Clip, degrees: float, seed: int) -> Clip:
    """``clip`` with every rotation key turned by up to ``degrees`` about a random axis, weights shifted."""
    from kfusd import quat

    rng = np.random.default_rng(seed)
    tracks = []
    for t in clip.tracks:
        if t.kind == Kind.ROTATION:
            axis = rng.normal(size=(t.keys, 3))
            axis /= np.linalg.norm(axis, axis=1, keepdims=True)
            half = np.radians(rng.uniform(0, degrees, size=t.keys)) / 2
            dq = np.concatenate([axis * np.sin(half)[:, None], np.cos(half)[:, None]], axis=1)
            tracks.append(t.with_keys(t.times, quat.normalize(quat.multiply(t.values, dq))))
        elif t.kind == Kind.WEIGHTS:
            tracks.append(t.with_keys(t.times, t.values + rng.uniform(-0.01, 0.01, size=t.values.shape)))
        else:
            tracks.append(t)
    return clip.with_tracks(tracks)


def _point_errors(meshes: MeshSet, original: Clip, other: Clip, times: np.ndarray) -> tuple[float, float]:
    """(largest point-set error in metres, largest radius allowance) over joints and times: the bound the metric
    would compute from :func:`joint_point_sets`."""
    sets = joint_point_sets(meshes, original.skeleton)
    a = joint_world_matrices(original, times)
    b = joint_world_matrices(other, times)
    rest = rest_world_matrices(original.skeleton)
    mpu = meshes.meters_per_unit
    worst = allowance = 0.0
    for j, ps in sets.items():
        if j < 0:
            continue
        # a point q (local frame, world metres) sits at L(t) P^-1 q: P is the rest world matrix's stretch
        stretch = _polar(meshes.to_world[:3, :3] @ rest[j, :3, :3])[1] * mpu
        unstretch = np.linalg.inv(stretch)
        l0 = meshes.to_world[:3, :3] @ a[:, j, :3, :3] @ unstretch * mpu
        l1 = meshes.to_world[:3, :3] @ b[:, j, :3, :3] @ unstretch * mpu
        x0 = np.einsum("ij,tj->ti", meshes.to_world[:3, :3], a[:, j, :3, 3]) * mpu
        x1 = np.einsum("ij,tj->ti", meshes.to_world[:3, :3], b[:, j, :3, 3]) * mpu
        d = (x1 - x0)[:, None] + np.einsum("tij,nj->tni", l1 - l0, ps.points)
        worst = max(worst, float(np.linalg.norm(d, axis=2).max()))
        allowance = max(allowance, ps.radius_m * float(np.linalg.norm(l1 - l0, ord=2, axis=(1, 2)).max()))
    return worst, allowance


@pytest.mark.corpus
@pytest.mark.parametrize("rel", ["CesiumMan.glb", "Fox.glb", "RiggedFigure.glb", "SimpleSkin.gltf"])
def test_point_sets_bound_every_vertex(corpus: Path, rel: str) -> None:
    """For a perturbed clip, no vertex moves farther than the worst point of the point sets (plus the stated
    allowance for thinned hull vertices): the point sets are a bound on the mesh. Virtual points 10 cm from the
    joints are not (that is issue 13's cause 2), and on Fox they miss by far."""
    path = corpus / "gltf" / rel
    doc = GltfDocument.open(path)
    meshes = read_gltf_meshes(path)
    clip = doc.animations.clips[0]
    other = _perturbed(clip, 2.0, seed=13)
    times = sample_times(clip, 200)
    vertex = max(
        float(np.linalg.norm(a - b, axis=2).max())
        for a, b in zip(
            mesh_world_positions(meshes, clip, times).values(),
            mesh_world_positions(meshes, other, times).values(),
            strict=True,
        )
    )
    bound, allowance = _point_errors(meshes, clip, other, times)
    assert vertex > 0
    assert vertex <= bound + allowance + 1e-9
    assert bound < 3 * vertex + allowance  # and it is not wildly loose


def test_morph_scales_bound_weight_errors() -> None:
    """A weight error dw moves a vertex by at most sum |dw_c| scale_c, through a node scale of 0.0254."""
    from kfusd.mesh import Morph
    from kfusd.model import Joint, Skeleton, Track

    rng = np.random.default_rng(3)
    skel = Skeleton([Joint("root", -1, scale=np.full(3, 0.0254)), Joint("m", 0, translation=np.array([1.0, 2, 3]))])
    deltas = rng.normal(size=(3, 50, 3))
    mesh = Mesh("m", rng.normal(size=(50, 3)), node=1, morph=Morph(deltas, 1, np.arange(3), np.zeros(3)))
    ms = MeshSet([mesh])
    scales = morph_scales(ms, skel)[1]
    np.testing.assert_allclose(scales, 0.0254 * np.linalg.norm(deltas, axis=2).max(axis=1))
    times = np.linspace(0, 1, 11)
    w0 = rng.uniform(0, 1, size=(11, 3))
    dw = rng.uniform(-1e-3, 1e-3, size=(11, 3))
    clips = [Clip("c", skel, [Track("w", 1, Kind.WEIGHTS, times, w)]) for w in (w0, w0 + dw)]
    pos = [skinned_world_positions(mesh, joint_world_matrices(c, times), morph_weights(mesh, c, times)) for c in clips]
    moved = np.linalg.norm(pos[1] - pos[0], axis=2).max(axis=1)  # per time
    assert np.all(moved <= np.abs(dw) @ scales + 1e-12)
    assert np.any(moved > 0.5 * np.abs(dw) @ scales)


# --------------------------------------------------------------------------------------------- USD vs UsdSkel

SKINNED_USD = [
    "CesiumMan.usdz",
    "RiggedSimple.usdz",
    "RiggedFigure.usdz",
    "openusd_skinnedArm.usda",
    "openusd_bakeSkinning_lbs.usda",
    "openusd_bakeSkinning_blendshapesWithNormals.usda",
    "SoC-ElephantWithMonochord.usdc",
]
QUERIED_USD = [f for f in SKINNED_USD if "blendshapes" not in f]  # that one has no joints: baked only
BAKED_USD = SKINNED_USD[:-1]
LOOSE_USD = {"openusd_skinnedArm.usda": 5e-5}
"""Relative tolerances where a file's rotation keys are not unit length (skinnedArm authors (0.7071, 0.7071, 0, 0):
UsdSkel plays it as it is, kfusd's reader normalizes it), else 1e-5 (UsdSkel skins in float32)."""
"""Files where ``UsdSkel.BakeSkinning`` is checked too (on the Elephant its baked samples disagree with UsdSkel's
own skinning query by up to 13 % of the model's size; see test_usd_skinning_equals_usdskel_query)."""


def _usd_clip_meshes(path: Path):
    from kfusd.io.usd import UsdDocument
    from kfusd.io.usd_mesh import read_stage_meshes

    doc = UsdDocument.open(path)
    sets, _ = read_stage_meshes(doc.stage)
    return doc, sets


@pytest.mark.corpus
@pytest.mark.parametrize("rel", QUERIED_USD)
def test_usd_skinning_equals_usdskel_query(corpus: Path, rel: str) -> None:
    """kfusd's skinning of every skinned mesh at the original times equals UsdSkel's own (SkinningQuery.
    ComputeSkinnedPoints with the SkeletonQuery's skinning transforms, blend shapes through BlendShapeQuery),
    in skeleton space."""
    from pxr import Usd, UsdGeom, UsdSkel, Vt

    doc, sets = _usd_clip_meshes(corpus / "usd" / rel)
    tol = LOOSE_USD.get(rel, 1e-5)
    stage = doc.stage
    tcps = stage.GetTimeCodesPerSecond()
    cache = UsdSkel.Cache()
    compared = 0
    for prim in stage.Traverse():
        if not prim.IsA(UsdSkel.Root):
            continue
        cache.Populate(UsdSkel.Root(prim), Usd.PrimDefaultPredicate)
        for binding in cache.ComputeSkelBindings(UsdSkel.Root(prim), Usd.PrimDefaultPredicate):
            sq = cache.GetSkelQuery(binding.GetSkeleton())
            clip_name = str(sq.GetAnimQuery().GetPrim().GetPath())
            clip = next(c for c in doc.animations.clips if c.name == clip_name)
            ms = sets[clip_name]
            by_key = {m.key: m for m in ms.meshes}
            times = sample_times(clip, 30)
            mats = joint_world_matrices(clip, times)
            for query in binding.GetSkinningTargets():
                mesh = by_key.get(str(query.GetPrim().GetPath()))
                if mesh is None or not query.GetPrim().IsA(UsdGeom.PointBased) or mesh.skin is None:
                    continue
                weights = morph_weights(mesh, clip, times)
                ours = skinned_world_positions(mesh, mats, weights)
                for i, t in enumerate(times):
                    code = float(t * tcps)
                    pts = mesh.positions.copy()
                    if weights is not None:
                        pts = pts + np.einsum("k,kvc->vc", weights[i], mesh.morph.deltas)
                    vt = Vt.Vec3fArray.FromNumpy(pts.astype(np.float32))
                    assert query.ComputeSkinnedPoints(sq.ComputeSkinningTransforms(code), vt, code)
                    theirs = np.asarray(vt, dtype=np.float64)
                    size = float(np.ptp(theirs, axis=0).max())
                    np.testing.assert_allclose(ours[i], theirs, rtol=0, atol=tol * size, err_msg=f"{rel} {t}")
                    compared += theirs.size
    assert compared > 0


@pytest.mark.corpus
@pytest.mark.parametrize("rel", BAKED_USD)
def test_usd_world_vertices_equal_usdskel_bake(corpus: Path, rel: str) -> None:
    """World positions (metres) of every deformed prim equal ``UsdSkel.BakeSkinning`` on a copy of the stage
    (baked into its session layer) at the original sample times: joints, geomBindTransform, blend shapes,
    rigid (constant) influences, implicit prims by their extent, metersPerUnit and xforms above."""
    from pxr import Gf, Usd, UsdGeom, UsdSkel

    path = corpus / "usd" / rel
    doc, sets = _usd_clip_meshes(path)
    tol = LOOSE_USD.get(rel, 2e-6)
    stage = Usd.Stage.Open(str(path))
    stage.SetEditTarget(stage.GetSessionLayer())
    tcps = stage.GetTimeCodesPerSecond()
    compared = 0
    for clip in doc.animations.clips:
        ms = sets[clip.name]
        codes = clip.sample_times() * tcps
        assert UsdSkel.BakeSkinning(stage.Traverse(), Gf.Interval(float(codes.min()), float(codes.max())))
        ours = mesh_world_positions(ms, clip, codes / tcps)
        for mesh in ms.meshes:
            prim = stage.GetPrimAtPath(mesh.key)
            if not prim.IsA(UsdGeom.PointBased):
                continue
            pb = UsdGeom.PointBased(prim)
            for i, code in enumerate(codes):
                pts = np.asarray(pb.GetPointsAttr().Get(float(code)), dtype=np.float64)
                m = np.array(pb.ComputeLocalToWorldTransform(float(code))).reshape(4, 4)
                world = (np.c_[pts, np.ones(len(pts))] @ m)[:, :3] * ms.meters_per_unit
                size = float(np.ptp(world, axis=0).max())
                np.testing.assert_allclose(ours[mesh.name][i], world, rtol=0, atol=tol * size, err_msg=mesh.key)
                compared += world.size
    assert compared > 0


# --------------------------------------------------------------------------------------------- scaled rigs


@pytest.mark.corpus
@pytest.mark.node
def test_mixamo_scaled_cesium_man_plays_identically(corpus: Path, node_modules: Path, tmp_path: Path) -> None:
    """The 0.01-armature copy (translations x100, inverse binds scaled) looks the same in three.js and in kfusd."""
    from builders.scaled_rigs import scaled_cesium_man

    src = corpus / "gltf" / "CesiumMan.glb"
    scaled = scaled_cesium_man(src, tmp_path / "CesiumMan_Armature.glb")
    proc = subprocess.run(
        ["node", str(VERTICES), str(node_modules), "compare", str(src), str(scaled)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout)["vertex_max_m"] < 1e-6
    a, b = GltfDocument.open(src).animations.clips[0], GltfDocument.open(scaled).animations.clips[0]
    times = sample_times(a, 60)
    pa = mesh_world_positions(read_gltf_meshes(src), a, times)
    pb = mesh_world_positions(read_gltf_meshes(scaled), b, times)
    for name in pa:
        np.testing.assert_allclose(pb[name], pa[name], rtol=0, atol=1e-6)
    # the point sets are in world metres: the same in both files
    sa = joint_point_sets(read_gltf_meshes(src), a.skeleton)
    sb = joint_point_sets(read_gltf_meshes(scaled), b.skeleton)
    ja = {a.skeleton.names[j]: s for j, s in sa.items()}
    jb = {b.skeleton.names[j]: s for j, s in sb.items()}
    assert ja.keys() == jb.keys()
    for name in ja:
        np.testing.assert_allclose(np.sort(jb[name].points, axis=0), np.sort(ja[name].points, axis=0), atol=1e-6)


@pytest.mark.node
def test_rigid_scene_in_inches_plays_as_three_js(node_modules: Path, tmp_path: Path) -> None:
    from builders.scaled_rigs import rigid_scaled_scene

    path = rigid_scaled_scene(tmp_path / "inches.glb")
    doc = GltfDocument.open(path)
    meshes = read_gltf_meshes(path)
    clip = doc.animations.clips[0]
    times = sample_times(clip, 60)
    played = three_vertices(node_modules, path, {0: times}, tmp_path)[0]
    ours = mesh_world_positions(meshes, clip, times)
    by_key = {m.key: m.name for m in meshes.meshes}
    for pm in played["meshes"]:
        theirs = np.asarray(pm["positions"]).reshape(len(times), -1, 3)
        np.testing.assert_allclose(ours[by_key[pm["key"]]], theirs, rtol=0, atol=1e-7)
    sets = joint_point_sets(meshes, clip.skeleton)
    hand = clip.skeleton.names.index("Hand")
    # the hand box is 10 inches wide: its points lie 5 in = 0.127 m from the joint along x, in metres
    assert np.isclose(np.abs(sets[hand].points[:, 0]).max(), 5 * 0.0254)


# --------------------------------------------------------------------------------------------- quantized, compressed


def _gltfpack(node_modules: Path, src: Path, out: Path, *flags: str) -> Path:
    cmd = ["node", str(node_modules / "gltfpack" / "cli.js"), "-i", str(src), "-o", str(out), *flags]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


@pytest.mark.corpus
@pytest.mark.node
@pytest.mark.parametrize("rel", ["CesiumMan.glb", "Fox.glb", "MorphStressTest.glb"])
def test_quantized_meshes_equal_three_js(corpus: Path, node_modules: Path, tmp_path: Path, rel: str) -> None:
    """gltfpack's default output (KHR_mesh_quantization: normalized integer positions, weights and morph deltas,
    dequantizing node transforms) skins in kfusd as in three.js."""
    path = _gltfpack(node_modules, corpus / "gltf" / rel, tmp_path / f"q_{Path(rel).stem}.glb")
    from kfusd.io.gltf_read import load_container

    assert "KHR_mesh_quantization" in load_container(path).doc.get("extensionsUsed", [])
    meshes = read_gltf_meshes(path)
    assert meshes.complete, meshes.notes
    doc = GltfDocument.open(path)
    times = {a: sample_times(c, 20) for a, c in enumerate(doc.animations.clips)}
    played = three_vertices(node_modules, path, times, tmp_path)
    by_key = {m.key: m for m in meshes.meshes}
    for a, clip in enumerate(doc.animations.clips):
        ours = mesh_world_positions(meshes, clip, times[a])
        for pm in played[a]["meshes"]:
            theirs = np.asarray(pm["positions"]).reshape(len(times[a]), -1, 3)
            size = float(np.ptp(theirs.reshape(-1, 3), axis=0).max())
            np.testing.assert_allclose(ours[by_key[pm["key"]].name], theirs, rtol=0, atol=2e-6 * size)


@pytest.mark.corpus
@pytest.mark.node
def test_meshopt_meshes_equal_three_js(corpus: Path, node_modules: Path, tmp_path: Path) -> None:
    """A meshopt-compressed file with fallback buffers (gltfpack -c -cf): kfusd decodes its meshes with
    meshoptimizer's codec (kfusd[web]) and skins them as three.js (with MeshoptDecoder) draws them. Before,
    they were noted as unread and the bound fell back to joints: three.js then showed 4.1 mm at a 1 mm bound
    on a gltfpack'd RiggedSimple (docs/qa.md, D8)."""
    pytest.importorskip("meshopt")
    path = _gltfpack(node_modules, corpus / "gltf" / "CesiumMan.glb", tmp_path / "mo.glb", "-c", "-cf")
    meshes = read_gltf_meshes(path)
    assert meshes.complete, meshes.notes
    doc = GltfDocument.open(path)
    times = {0: np.array([0.0, 0.5, 1.25])}
    played = three_vertices(node_modules, path, times, tmp_path)
    assert sum(m["count"] for m in played[0]["meshes"]) > 1000
    by_key = {m.key: m for m in meshes.meshes}
    ours = mesh_world_positions(meshes, doc.animations.clips[0], times[0])
    for pm in played[0]["meshes"]:
        theirs = np.asarray(pm["positions"]).reshape(len(times[0]), -1, 3)
        size = float(np.ptp(theirs.reshape(-1, 3), axis=0).max())
        np.testing.assert_allclose(ours[by_key[pm["key"]].name], theirs, rtol=0, atol=2e-6 * size)


# --------------------------------------------------------------------------------------------- the metric's seam


def _seam_bound(clip: Clip, other: Clip, local: list[np.ndarray], morph: dict[str, np.ndarray], times) -> float:
    """What a metric built on the point-set seam computes: per time the largest world distance (metres, scene
    units times ``error_meters_per_unit``) of any joint's points ``L_j @ p + t_j``, plus the morph term
    ``sum_c |dw_c| * scale_c`` of each weights track; the largest over times."""
    from kfusd.interpolate import evaluate

    a, b = joint_world_matrices(clip, times), joint_world_matrices(other, times)
    per_time = np.zeros(len(times))
    for j, pts in enumerate(local):
        d = np.einsum("tij,nj->tni", b[:, j, :3, :3] - a[:, j, :3, :3], pts) + (
            b[:, j, None, :3, 3] - a[:, j, None, :3, 3]
        )
        per_time = np.maximum(per_time, np.linalg.norm(d, axis=2).max(axis=1) * clip.skeleton.error_meters_per_unit)
    by_id = {t.id: t for t in other.tracks}
    for track in clip.tracks:
        if track.id in morph:
            dw = np.abs(evaluate(track, times) - evaluate(by_id[track.id], times))
            per_time = per_time + dw @ morph[track.id]
    return float(per_time.max())


def _seam_case(corpus: Path, tmp_path: Path, case: str):
    from builders.scaled_rigs import rigid_scaled_scene, scaled_cesium_man

    if case == "CesiumMan_Armature.glb":
        path = scaled_cesium_man(corpus / "gltf" / "CesiumMan.glb", tmp_path / case)
    elif case == "RigidInches.glb":
        path = rigid_scaled_scene(tmp_path / case)
    elif case.endswith((".usdz", ".usda")):
        doc, sets = _usd_clip_meshes(corpus / "usd" / case)
        return [(c, sets[c.name]) for c in doc.animations.clips]
    else:
        path = corpus / "gltf" / case
    meshes = read_gltf_meshes(path)
    return [(c, meshes) for c in GltfDocument.open(path).animations.clips]


@pytest.mark.corpus
@pytest.mark.parametrize(
    "case",
    [
        "CesiumMan.glb",
        "Fox.glb",
        "CesiumMan_Armature.glb",
        "RigidInches.glb",
        "AnimatedMorphCube.glb",
        "MorphStressTest.glb",
        "RiggedSimple.usdz",
        "openusd_bakeSkinning_lbs.usda",
    ],
)
def test_point_arrays_bound_every_vertex_as_the_metric_measures_them(corpus: Path, tmp_path: Path, case: str) -> None:
    """``point_arrays`` in the seam's shape (joint-local units, weights 1, morph metres per weight) bounds the
    worst vertex of a perturbed clip, measured the way the metric measures points, under node scales, a 0.01
    armature, a 0.0254 root, metersPerUnit 0.01 and morphs; and, with at most 2 morph targets, it is not loose by
    more than 3x."""
    from kfusd.mesh import point_arrays, vertex_error

    checked = 0
    for clip, meshes in _seam_case(corpus, tmp_path, case)[:1]:
        other = _perturbed(clip, 1.0, seed=5)
        times = sample_times(clip, 120)
        local, weight, morph = point_arrays(meshes, clip)
        assert all(np.all(w == 1.0) for w in weight)
        assert len(local) == len(clip.skeleton)
        actual = vertex_error(meshes, clip, other, times)
        bound = _seam_bound(clip, other, local, morph, times)
        allowance = _point_errors(meshes, clip, other, times)[1]  # hull vertices thinned beyond 64 per joint
        assert actual.max_m > 0
        assert actual.max_m <= bound * (1 + 1e-9) + allowance, (actual, bound)
        if all(len(m) <= 2 for m in morph.values()):
            # per-target scales add up over targets (MorphStressTest: 8 targets all off by 0.01 give a 6x bound)
            assert bound < 3 * actual.max_m + 1e-9, (actual, bound)
        checked += 1
    assert checked


@pytest.mark.corpus
@pytest.mark.parametrize("case", ["Fox.glb", "RigidInches.glb"])
def test_virtual_points_in_local_units_do_not_bound_the_mesh(corpus: Path, tmp_path: Path, case: str) -> None:
    """Issue 13's causes 2 (Fox: fur metres from its joints) and 1 (inches: 10 cm in local units is 2.54 mm) in
    numbers: today's points (the joint and 10 cm along its local axes, in local
    units) underestimate the worst vertex of the same perturbed clip, while the mesh point arrays bound it."""
    from kfusd.mesh import point_arrays, vertex_error

    clip, meshes = _seam_case(corpus, tmp_path, case)[0]
    other = _perturbed(clip, 1.0, seed=7)
    times = sample_times(clip, 120)
    virtual = [np.vstack([np.zeros(3), 0.1 * np.eye(3)]) / clip.skeleton.error_meters_per_unit] * len(clip.skeleton)
    actual = vertex_error(meshes, clip, other, times).max_m
    assert _seam_bound(clip, other, virtual, {}, times) < actual
    local, _, morph = point_arrays(meshes, clip)
    assert _seam_bound(clip, other, local, morph, times) >= actual * (1 - 1e-9)


@pytest.mark.corpus
@pytest.mark.parametrize("rel", ["AnimatedMorphCube.glb", "MorphStressTest.glb"])
def test_morph_uniform_scale_bounds_a_uniform_weight_error(corpus: Path, rel: str) -> None:
    """Every weight off by up to eps moves no vertex farther than eps times the uniform scale, which is never
    above the sum of the per-target scales."""
    from kfusd.mesh import morph_uniform_scales, vertex_error

    path = corpus / "gltf" / rel
    meshes = read_gltf_meshes(path)
    clip = GltfDocument.open(path).animations.clips[0]
    eps = 1e-3
    rng = np.random.default_rng(11)
    tracks = [
        t.with_keys(t.times, t.values + rng.choice([-eps, eps], size=t.values.shape)) if t.kind == Kind.WEIGHTS else t
        for t in clip.tracks
    ]
    other = clip.with_tracks(tracks)
    uniform = morph_uniform_scales(meshes, clip.skeleton)
    per_target = morph_scales(meshes, clip.skeleton)
    for channel, scale in uniform.items():
        assert scale <= per_target[channel].sum() * (1 + 1e-12)
    moved = vertex_error(meshes, clip, other, clip.sample_times()).max_m
    assert 0 < moved <= eps * max(uniform.values()) * (1 + 1e-9)


@pytest.mark.corpus
@pytest.mark.node
def test_draco_meshes_are_noted_as_unread(corpus: Path, node_modules: Path, tmp_path: Path) -> None:
    """A Draco-compressed primitive (gltf-transform draco) cannot be decoded: the set says so and is incomplete."""
    out = tmp_path / "draco.glb"
    cli = node_modules / "@gltf-transform" / "cli" / "bin" / "cli.js"
    proc = subprocess.run(
        ["node", str(cli), "draco", str(corpus / "gltf" / "CesiumMan.glb"), str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    meshes = read_gltf_meshes(out)
    assert not meshes.complete and not meshes.meshes
    assert any("KHR_draco_mesh_compression" in n and "not bounded" in n for n in meshes.notes), meshes.notes
