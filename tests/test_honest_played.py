"""Every figure kfusd reports for a glTF is what three.js r187 shows, each file played as three.js plays it
(keys as stored, not renormalized), and never below what a spec reader shows (rotation keys normalized): qa's D9
and D1 (docs/qa.md), and ``kfusd check FINAL --against SOURCE`` after gltf-transform or gltfpack (issue 18.6).

The judge is three.js itself (tests/node/three_vertices.mjs, three_playback.mjs; one node process per test).
Rigs are tiny synthetic glbs; the pipeline cases use the corpus's RiggedSimple (15 kB).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from builders.gltf import FLOAT, SHORT, Builder

import kfusd
from kfusd.check import check_file
from kfusd.io.gltf import GltfDocument
from kfusd.options import CompressOptions

HERE = Path(__file__).resolve().parent
VERTICES = HERE / "node" / "three_vertices.mjs"
PLAYBACK = HERE / "node" / "three_playback.mjs"


def quat_z(angles: np.ndarray) -> np.ndarray:
    half = np.asarray(angles, dtype=np.float64) / 2
    zero = np.zeros_like(half)
    return np.stack([zero, zero, np.sin(half), np.cos(half)], axis=1)


def triangle(b: Builder) -> int:
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    acc = b.accessor(pos.reshape(-1), FLOAT, "VEC3", bounds=True)
    b.doc.setdefault("meshes", []).append({"primitives": [{"attributes": {"POSITION": acc}}]})
    return len(b.doc["meshes"]) - 1


def spin_glb(folder: Path) -> tuple[Path, np.ndarray]:
    """spin.glb: a 1 m triangle turned by 20 float rotation keys of length 1.001 (qa D1; the validator accepts
    them), and its key times (float32)."""
    b = Builder()
    mesh = triangle(b)
    b.doc.update(nodes=[{"mesh": mesh, "name": "tri"}], scenes=[{"nodes": [0]}], scene=0)
    t = np.linspace(0, 1, 20).astype(np.float32)
    i = b.accessor(t, FLOAT, bounds=True)
    o = b.accessor((quat_z(np.linspace(0, 1.0, 20)) * 1.001).reshape(-1), FLOAT, "VEC4")
    b.doc["animations"] = [
        {
            "samplers": [{"input": i, "output": o}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "rotation"}}],
        }
    ]
    return b.write(folder / "spin.glb"), t


def rig(path: Path, keys: np.ndarray, t: np.ndarray, lever: float, ctype: int = FLOAT) -> Path:
    """root > arm (rotated by ``keys``) > a triangle ``lever`` metres away."""
    b = Builder()
    mesh = triangle(b)
    b.doc.update(
        nodes=[
            {"name": "root", "children": [1]},
            {"name": "arm", "children": [2]},
            {"name": "far", "translation": [lever, 0, 0], "mesh": mesh},
        ],
        scenes=[{"nodes": [0]}],
        scene=0,
    )
    i = b.accessor(t, FLOAT, bounds=True)
    o = b.accessor(keys.reshape(-1), ctype, "VEC4", normalized=ctype != FLOAT)
    b.doc["animations"] = [
        {
            "samplers": [{"input": i, "output": o}],
            "channels": [{"sampler": 0, "target": {"node": 1, "path": "rotation"}}],
        }
    ]
    return b.write(path)


def three_compare(node_modules: Path, a: Path, b: Path, times: np.ndarray) -> dict:
    """three.js r187 playing both files (keys as stored): worst vertex and node distances, metres."""
    request = b.with_suffix(".times.json")
    request.write_text(json.dumps({"0": np.asarray(times, dtype=np.float64).tolist()}))
    cmd = ["node", str(VERTICES), str(node_modules), "compare", str(a), str(b), str(request)]
    return json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)


@pytest.fixture(scope="module")
def lever(tmp_path_factory) -> tuple[Path, np.ndarray]:
    """D9's rig: gltfpack-style SHORT-normalized keys (lengths 1 +- 2e-5) on a node whose child hangs 2,647 m
    away (VC.glb after gltfpack -c)."""
    t = np.linspace(0, 2, 60).astype(np.float32)
    keys = np.round(quat_z(0.2 * np.sin(2 * t)) * 32767).astype(np.int16)
    return rig(tmp_path_factory.mktemp("lever") / "lever.glb", keys, t, 2647.0, SHORT), t


def test_short_keys_kept_as_stored_measure_zero(lever) -> None:
    """The reader keeps keys within its tolerance as stored, so storing them again gives the same integers: the
    keys the writer keeps unchanged measure 0 (the base normalized them, re-encoded w one step off at key 13 and
    reported 12.5 mm over the 1 mm bound on a file three.js plays identically)."""
    from kfusd.metric import measure
    from kfusd.storage import encode

    src, _ = lever
    doc = GltfDocument.open(src)
    clip = doc.animations.clips[0]
    (source,) = doc._sources.values()
    assert np.array_equal(encode(clip.tracks[0].values, clip.tracks[0].storage), source.raw[:, 0])
    assert measure(clip, clip).position_max_m == 0.0


@pytest.mark.node
def test_short_keys_under_a_long_lever_report_what_three_js_shows(lever, tmp_path: Path, node_modules: Path) -> None:
    """D9: the default (quantized) output's reported error is what three.js shows between input and output at
    the key times (the input's own SHORT storage is kept where the plan's unit keys play 5.9 mm off in three.js),
    within the bound, and ``kfusd check`` of it agrees."""
    src, t = lever
    out = tmp_path / "lever.kf.glb"
    report = kfusd.compress_asset(src, out, report=False)
    summary = report.data["summary"]
    assert summary["within_tolerance"], [w["message"] for w in report.data["warnings"]]
    reported_m = max(summary["max_position_error_mm"], summary["max_vertex_error_mm"]) / 1e3
    shown = three_compare(node_modules, src, out, t.astype(np.float64))
    shown_m = max(shown["vertex_max_m"], shown["node_max_m"])
    assert 1e-5 < shown_m <= reported_m * (1 + 1e-6), (shown_m, reported_m)
    assert reported_m <= shown_m * 1.01 + 1e-9, f"reported {reported_m * 1e3:.4f} mm, three.js {shown_m * 1e3:.4f}"
    checked = kfusd.check_asset(out, against=src)
    assert checked.passed, checked.reason
    assert checked.figures["three_js_m"] == pytest.approx(shown_m, rel=1e-4)


@pytest.mark.node
def test_check_plays_non_unit_keys_as_three_js_does(tmp_path: Path, node_modules: Path) -> None:
    """D1: float keys of length 1.001 (the validator accepts them); the output stores unit keys, which three.js
    plays 1.8 mm off (|q|^2 scales the 1 m triangle). ``kfusd check`` judges both files as three.js plays each
    and as a spec reader does, reports the worse and fails it over the 1 mm bound (the base normalized both and
    said ok, 0 mm)."""
    src, t = spin_glb(tmp_path)
    out = tmp_path / "spin.kf.glb"
    kfusd.compress_asset(src, out, report=False, no_quantize=True)
    checked = check_file(out, CompressOptions(), against=src)
    shown = three_compare(node_modules, src, out, t.astype(np.float64))
    assert checked.figures["three_js_m"] == pytest.approx(shown["vertex_max_m"], rel=1e-4)
    assert checked.figures["spec_reader_m"] < 1e-6 < 1e-3 < checked.figures["three_js_m"]
    assert checked.figures["max_error_m"] == checked.figures["three_js_m"]
    assert not checked.passed and "as three.js r187 plays both files" in checked.reason, checked.reason


# ------------------------------------------------------------------ 18.6: kfusd, then gltf-transform / gltfpack


def _tool(node_modules: Path, name: str, *args: object) -> None:
    subprocess.run([str(node_modules / ".bin" / name), *map(str, args)], check=True, capture_output=True)


@pytest.fixture(scope="module")
def pipeline(corpus: Path, node_modules: Path, tmp_path_factory) -> dict[str, Path]:
    """RiggedSimple thinned by kfusd (default), then quantized by gltf-transform and packed by gltfpack -cc."""
    pytest.importorskip("meshopt")
    work = tmp_path_factory.mktemp("pipeline")
    out = {"src": corpus / "gltf" / "RiggedSimple.glb", "kf": work / "rs.kf.glb"}
    kfusd.compress_asset(out["src"], out["kf"], report=False)
    out["quant"] = work / "rs.quant.glb"
    _tool(node_modules, "gltf-transform", "quantize", out["kf"], out["quant"])
    out["pack"] = work / "rs.pack.glb"
    _tool(node_modules, "gltfpack", "-i", out["kf"], "-o", out["pack"], "-cc")
    return out


@pytest.mark.node
def test_check_after_gltf_transform_quantize_is_what_three_js_shows(pipeline, node_modules: Path) -> None:
    """gltf-transform quantize leaves the keys as kfusd wrote them and quantizes the meshes: ``kfusd check``
    gives the animation's error (the source's vertices moved by the file's joints, the same as for kfusd's own
    output), never below the joints three.js shows, and names the mesh quantization, which three.js's vertices
    show on top."""
    src = pipeline["src"]
    final = check_file(pipeline["quant"], CompressOptions(), against=src)
    own = check_file(pipeline["kf"], CompressOptions(), against=src)
    assert final.passed, final.reason
    assert final.figures["max_error_m"] == pytest.approx(own.figures["max_error_m"], rel=1e-9, abs=1e-12)
    assert "KHR_mesh_quantization" in final.reason and final.figures["meshes"] == "KHR_mesh_quantization"
    times = GltfDocument.open(src).animations.clips[0].sample_times()
    shown = three_compare(node_modules, src, pipeline["quant"], times)
    assert shown["node_max_m"] <= final.figures["three_js_m"] * (1 + 1e-6)
    assert shown["vertex_max_m"] >= final.figures["three_js_m"] * 0.5  # the animation's part, and the meshes'


@pytest.mark.node
def test_check_after_gltfpack_cc_is_never_below_three_js(pipeline, node_modules: Path, tmp_path: Path) -> None:
    """gltfpack -cc renumbers nodes, resamples and quantizes the keys and meshopt-compresses everything: the
    check matches nodes by name and is never below the node distances three.js shows (three.js plays the packed
    file here; the source's float keys play in three.js as kfusd plays them, tests/test_gltf_io.py)."""
    from kfusd.kinematics import clip_world_positions

    src = pipeline["src"]
    checked = check_file(pipeline["pack"], CompressOptions(max_error_m=1.0), against=src)
    assert checked.passed, checked.reason
    assert "EXT_meshopt_compression on mesh data" in checked.reason
    doc = GltfDocument.open(src)
    clip = doc.animations.clips[0]
    times = clip.sample_times()
    request = tmp_path / "times.json"
    request.write_text(json.dumps({"0": times.tolist()}))
    cmd = ["node", str(PLAYBACK), str(node_modules), str(pipeline["pack"]), str(request)]
    played = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)["animations"][0]
    packed = json.loads(_json_chunk(pipeline["pack"]))["nodes"]
    ours = clip_world_positions(clip, times)
    names = clip.skeleton.names
    worst, matched = 0.0, 0
    for node, positions in played["positions"].items():
        name = packed[int(node)].get("name")
        if name in names and names.count(name) == 1:
            worst = max(worst, float(np.linalg.norm(np.asarray(positions) - ours[:, names.index(name)], axis=1).max()))
            matched += 1
    assert matched >= len(names) - 1
    assert 0 < worst <= checked.figures["max_error_m"] * (1 + 1e-6), (worst, checked.figures)


def _json_chunk(path: Path) -> bytes:
    import struct

    data = path.read_bytes()
    (n,) = struct.unpack_from("<I", data, 12)
    return data[20 : 20 + n]


def test_no_quantize_result_is_raised_to_what_three_js_shows(tmp_path: Path) -> None:
    """``--no-quantize`` makes no web plan, so compress reported the float figure (6e-5 mm) of an output three.js
    plays 1.68 mm off the input (D1's keys of length 1.001, stored unit): :func:`three_js_result` raises it to
    what ``kfusd check`` (judged by three.js in the test above) measures. compress.py calls it once the lead wires
    it in (docs/qa.md D1)."""
    from kfusd.compress import document_meshes, mesh_bound
    from kfusd.io.gltf_unit_keys import three_js_result
    from kfusd.reduce.clip import reduce_clip

    src, t = spin_glb(tmp_path)
    out = tmp_path / "spin.kf.glb"
    kfusd.compress_asset(src, out, report=False, no_quantize=True)
    doc = GltfDocument.open(src)
    options = CompressOptions()
    clip = doc.animations.clips[0]
    points, mesh_set, _ = mesh_bound(document_meshes(doc, options), clip)
    result = reduce_clip(clip, options, points, mesh_set)
    assert result.error.position_max_m < 1e-6
    raised = three_js_result(doc, result, points)
    shown = check_file(out, options, against=src).figures["three_js_m"]
    assert raised.error.position_max_m == pytest.approx(shown, rel=1e-6)
    assert raised.vertex.max_m >= shown * (1 - 1e-6)
    assert "three.js plays the keys as stored" in raised.notes[-1]
