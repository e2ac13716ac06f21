"""Issue 13's acceptance, measured as a user sees it: ``kfusd compress IN -o OUT --max-error 1mm``, then every
mesh vertex of the output played against the input at every original key time (within 1 mm) and midpoint
(within 1.05 mm), in world metres.

The playback is :mod:`kfusd.mesh` on the files as written (decoded as a player decodes them); tests/test_mesh.py
shows it equals three.js r187 (glTF) and UsdSkel (USD). The files in ``JOINTS_BOUND_MISSES`` exceed the bound
with ``--bound joints`` (issue 13's causes: vertices far from joints, node scales above the skeleton, weight errors
times large morph displacements); the mesh-aware default keeps them within it.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from builders.cli import kfusd_in_process

from kfusd.io.gltf import GltfDocument
from kfusd.io.gltf_mesh import read_gltf_meshes
from kfusd.mesh import vertex_error
from kfusd.model import Clip

BOUND_M = 1e-3
MIDPOINT_SLACK = 1.05

JOINTS_BOUND_MISSES = {
    "CesiumMan.glb": "2.27 mm: skin vertices lie farther from their joints than the 10 cm virtual points",
    "Fox.glb": "262 mm: a 60 m fox, fur metres away from its joints",
    "RiggedSimple.glb": "3.99 mm: a 9 m cylinder on two joints",
    "AnimatedMorphCube.glb": "1.89 mm: weight error 0.001 times a 1.9 m morph displacement",
    "CesiumMan_Armature.glb": "2.95 mm (60.9 mm before world-metre virtual points): skin far from joints",
    "RigidInches.glb": "2.37 mm (44 mm before world-metre virtual points): boxes beyond 10 cm",
    "RiggedSimple.usdz": "3.99 mm: the same cylinder through UsdSkel",
}


def _times(clip: Clip) -> tuple[np.ndarray, np.ndarray]:
    keys = clip.sample_times()
    return keys, (keys[1:] + keys[:-1]) / 2


def _compress(src: Path, dest: Path, *extra: str) -> None:
    """``kfusd compress SRC -o DEST --max-error 1mm -q EXTRA``, the user's command, run by the command line's
    ``main`` in this process (:func:`builders.cli.kfusd_in_process`: the same code from argument parsing to
    exit code, without a new interpreter's and kfusd's import time per file)."""
    proc = kfusd_in_process("compress", src, "-o", dest, "--max-error", "1mm", "-q", *extra, cwd=dest.parent)
    assert proc.returncode == 0, proc.stderr[-2000:]


def _assert_within(meshes, original: list[Clip], reduced: list[Clip]) -> None:
    by_name = {c.name: c for c in reduced}
    for clip in original:
        keys, mids = _times(clip)
        mesh_set = meshes[clip.name] if isinstance(meshes, dict) else meshes
        at_keys = vertex_error(mesh_set, clip, by_name[clip.name], keys)
        between = vertex_error(mesh_set, clip, by_name[clip.name], mids)
        assert at_keys.max_m <= BOUND_M * (1 + 1e-6), (clip.name, at_keys)
        assert between.max_m <= BOUND_M * MIDPOINT_SLACK, (clip.name, between)


GLTF_FILES = [
    "CesiumMan.glb",
    "Fox.glb",
    "RiggedFigure.glb",
    "RiggedSimple.glb",
    "SimpleSkin.gltf",
    "AnimatedMorphCube.glb",
    "MorphStressTest.glb",
]


@pytest.mark.corpus
@pytest.mark.parametrize("rel", GLTF_FILES)
def test_gltf_vertices_within_the_bound(corpus: Path, tmp_path: Path, rel: str) -> None:
    src = corpus / "gltf" / rel
    out = tmp_path / f"out{src.suffix}"
    _compress(src, out)
    _assert_within(
        read_gltf_meshes(src), GltfDocument.open(src).animations.clips, GltfDocument.open(out).animations.clips
    )


@pytest.mark.corpus
@pytest.mark.parametrize("name", ["CesiumMan_Armature.glb"])
def test_mixamo_scaled_vertices_within_the_bound(corpus: Path, tmp_path: Path, name: str) -> None:
    from builders.scaled_rigs import scaled_cesium_man

    src = scaled_cesium_man(corpus / "gltf" / "CesiumMan.glb", tmp_path / name)
    out = tmp_path / "out.glb"
    _compress(src, out)
    _assert_within(
        read_gltf_meshes(src), GltfDocument.open(src).animations.clips, GltfDocument.open(out).animations.clips
    )


@pytest.mark.parametrize("name", ["RigidInches.glb"])
def test_rigid_scaled_scene_within_the_bound(tmp_path: Path, name: str) -> None:
    from builders.scaled_rigs import rigid_scaled_scene

    src = rigid_scaled_scene(tmp_path / name)
    out = tmp_path / "out.glb"
    _compress(src, out)
    _assert_within(
        read_gltf_meshes(src), GltfDocument.open(src).animations.clips, GltfDocument.open(out).animations.clips
    )


def test_bound_joints_keeps_the_old_metric_and_the_report_says_which_bound(tmp_path: Path) -> None:
    """``--bound joints`` bounds the joints and virtual points only: on the rigid inch scene its boxes go past
    1 mm (issue 13's cause 2), and the report says so (bound "joints", no vertex figure); the default bounds the
    vertices and names the worst one, whose distance kfusd.mesh measures again from the files."""
    import json

    from builders.scaled_rigs import rigid_scaled_scene

    src = rigid_scaled_scene(tmp_path / "RigidInches.glb")
    meshes = read_gltf_meshes(src)
    original = GltfDocument.open(src).animations.clips
    reports = {}
    for bound in ("joints", "mesh"):
        out, report = tmp_path / f"{bound}.glb", tmp_path / f"{bound}.json"
        _compress(src, out, "--bound", bound, "--report", str(report))
        reports[bound] = json.loads(report.read_text())
        reduced = {c.name: c for c in GltfDocument.open(out).animations.clips}
        worst = max(vertex_error(meshes, c, reduced[c.name], c.sample_times()).max_m for c in original)
        if bound == "joints":
            assert worst > BOUND_M * 1.5, worst
        else:
            assert worst <= BOUND_M * (1 + 1e-6), worst
            at = reports[bound]["summary"]["max_vertex_error_at"]
            assert at["mesh"] in {m.name for m in meshes.meshes} and at["vertex"] >= 0
            # the reported figure is the reduction's worst vertex plus the quantization's measured deviation
            # (glTF outputs are quantized by default): an upper bound of the file's, within twice that deviation
            reported = reports[bound]["summary"]["max_vertex_error_mm"]
            quantization = max(a["storage"]["deviation_mm"] for a in reports[bound]["animations"])
            assert worst * 1e3 * (1 - 1e-6) <= reported <= worst * 1e3 + 2 * quantization + 1e-6
    assert reports["joints"]["summary"]["bound"] == "joints"
    assert reports["joints"]["summary"]["max_vertex_error_mm"] is None
    assert reports["joints"]["options"]["bound"] == "joints"
    assert reports["mesh"]["summary"]["bound"] == "mesh"
    assert all(a["bound"] == "mesh" for a in reports["mesh"]["animations"])
    assert reports["mesh"]["keys_after"] > reports["joints"]["keys_after"]  # the honest bound keeps more keys


USD_FILES = [
    "CesiumMan.usdz",
    "RiggedSimple.usdz",
    "RiggedFigure.usdz",
    "openusd_skinnedArm.usda",
    "openusd_bakeSkinning_lbs.usda",
    "openusd_bakeSkinning_blendshapesWithNormals.usda",
]


@pytest.mark.corpus
@pytest.mark.parametrize("rel", USD_FILES)
def test_usd_vertices_within_the_bound(corpus: Path, tmp_path: Path, rel: str) -> None:
    from kfusd.io.usd import UsdDocument
    from kfusd.io.usd_mesh import read_stage_meshes

    src = corpus / "usd" / rel
    out = tmp_path / f"out{src.suffix}"
    _compress(src, out)
    original = UsdDocument.open(src)
    meshes, _ = read_stage_meshes(original.stage)
    _assert_within(meshes, original.animations.clips, UsdDocument.open(out).animations.clips)


# --------------------------------------------------------------------------------------------- through the seam


def _three_compare(node_modules: Path, a: Path, b: Path) -> dict:
    script = Path(__file__).resolve().parent / "node" / "three_vertices.mjs"
    cmd = ["node", str(script), str(node_modules), "compare", str(a), str(b), "--normalize-keys"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    import json

    return json.loads(proc.stdout)


SEAM_CASES = ["CesiumMan.glb", "Fox.glb", "RiggedSimple.glb", "AnimatedMorphCube.glb", "Armature", "Inches"]


@pytest.mark.corpus
@pytest.mark.node
@pytest.mark.parametrize("case", SEAM_CASES)
def test_reducing_with_the_mesh_point_set_keeps_three_js_vertices_within_1mm(
    corpus: Path, node_modules: Path, tmp_path: Path, case: str
) -> None:
    """The wiring the metric needs, done here through core's seam: ``reduce_bounded(points=mesh_point_set(...),
    max_weight_error=min(0.001, mesh_weight_bound(...)))``. The output, written as the CLI writes it and played
    by three.js r187 at every key time and midpoint, keeps every vertex within 1 mm (+5 % between keys): the
    files the strict xfails above catch pass once the metric is given the mesh."""
    from builders.scaled_rigs import rigid_scaled_scene, scaled_cesium_man

    from kfusd.mesh import mesh_point_set, mesh_weight_bound
    from kfusd.reduce.bounded import reduce_bounded

    if case == "Armature":
        src = scaled_cesium_man(corpus / "gltf" / "CesiumMan.glb", tmp_path / "armature.glb")
    elif case == "Inches":
        src = rigid_scaled_scene(tmp_path / "inches.glb")
    else:
        src = corpus / "gltf" / case
    doc = GltfDocument.open(src)
    meshes = read_gltf_meshes(src)
    assert meshes.complete and meshes.meshes
    reduced = []
    for clip in doc.animations.clips:
        weight_bound = mesh_weight_bound(meshes, clip, BOUND_M)
        result = reduce_bounded(
            clip,
            max_error_m=BOUND_M,
            max_weight_error=min(1e-3, weight_bound or 1e-3),
            points=mesh_point_set(meshes, clip),
        )
        assert result.clip.keys < clip.keys  # it still thins
        reduced.append(result.clip)
    out = tmp_path / f"out{src.suffix}"
    doc.save(reduced, out)
    played = _three_compare(node_modules, src, out)
    assert played["vertex_max_m"] <= BOUND_M * MIDPOINT_SLACK, played
    _assert_within(meshes, doc.animations.clips, GltfDocument.open(out).animations.clips)
