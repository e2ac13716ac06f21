"""QA: defects found in the glTF web storage (quantization, channels at rest, meshopt) on hostile inputs.

Each test is marked ``xfail(strict=True)`` with the defect: it passes CI while the defect stands and fails (so the
mark must go) once it is fixed. docs/qa.md gives the reproduction of each. The rigs are tiny synthetic glbs built
here; three.js r187 (tests/node/three_vertices.mjs, bench/qa_three_blend.mjs) is the judge.

D1, D2 and D5 are fixed (branch fixer) and their marks are gone: D1's test now asserts the warning kfusd gives
(it keeps storing unit keys) and D5's that an edited output is measured as a new source.
D9 is fixed (branch honest) and its mark is gone.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from builders.gltf import FLOAT, Builder

import kfusd

HERE = Path(__file__).resolve().parent
VERTICES = HERE / "node" / "three_vertices.mjs"
BLEND = HERE.parent / "bench" / "qa_three_blend.mjs"


def quat_z(angles: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) xyzw about +z."""
    half = np.asarray(angles, dtype=np.float64) / 2
    zero = np.zeros_like(half)
    return np.stack([zero, zero, np.sin(half), np.cos(half)], axis=1)


def triangle(b: Builder, size: float = 1.0) -> int:
    """A mesh of one triangle with legs ``size`` metres; its index."""
    pos = np.array([[0, 0, 0], [size, 0, 0], [0, size, 0]], np.float32)
    acc = b.accessor(pos.reshape(-1), FLOAT, "VEC3", bounds=True)
    b.doc.setdefault("meshes", []).append({"primitives": [{"attributes": {"POSITION": acc}}]})
    return len(b.doc["meshes"]) - 1


def three_compare(node_modules: Path, original: Path, other: Path, times: dict[int, list[float]]) -> dict:
    """three.js r187's playback of both files (keys as stored, as a web page plays them): worst distances, m."""
    request = other.with_suffix(".times.json")
    request.write_text(json.dumps({str(k): v for k, v in times.items()}))
    proc = subprocess.run(
        ["node", str(VERTICES), str(node_modules), "compare", str(original), str(other), str(request)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(proc.stdout)


def every_key_and_midpoint(t: np.ndarray) -> list[float]:
    t = np.asarray(t, dtype=np.float64)
    return np.unique(np.concatenate([t, (t[1:] + t[:-1]) / 2])).tolist()


# ------------------------------------------------------------------------ D1: non-unit input rotation keys


def non_unit_spin(path: Path, length: float = 1.001, n: int = 20) -> tuple[Path, np.ndarray]:
    """One node with a 1 m triangle, a LINEAR rotation channel of ``n`` float keys of length ``length`` (the
    Khronos validator accepts 1.001). three.js plays them as stored: the triangle scaled by length**2."""
    b = Builder()
    mesh = triangle(b)
    b.doc.update(nodes=[{"mesh": mesh, "name": "tri"}], scenes=[{"nodes": [0]}], scene=0)
    t = np.linspace(0, 1, n).astype(np.float32)
    q = quat_z(np.linspace(0, 1.0, n)) * length
    i = b.accessor(t, FLOAT, bounds=True)
    o = b.accessor(q.reshape(-1), FLOAT, "VEC4")
    b.doc["animations"] = [
        {
            "name": "spin",
            "samplers": [{"input": i, "output": o}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "rotation"}}],
        }
    ]
    return b.write(path), t


@pytest.mark.node
def test_non_unit_input_rotations_play_as_three_js_played_them(tmp_path: Path, node_modules: Path) -> None:
    """D1, fixed by saying so (fixer): kfusd stores unit keys, as the glTF spec defines rotations, and measures
    against them; three.js plays the input's non-unit keys as stored (subtree scaled by |q|^2). The report warns
    with what three.js shows: how far the input's keys lie from their unit versions, and up to how much three.js
    shows between input and output -- and three.js shows no more than that."""
    import re

    src, t = non_unit_spin(tmp_path / "spin.glb")
    out = tmp_path / "spin.kf.glb"
    report = kfusd.compress_asset(src, out, report=False, max_error="1mm")
    messages = [w["message"] for w in report.data["warnings"]]
    (warning,) = [m for m in messages if "three.js scales their subtrees" in m]
    found = re.search(r"max \|len-1\| ([0-9.e-]+)\): .* up to ([0-9.]+) mm at the mesh.* up to ([0-9.]+) mm", warning)
    assert found, warning
    off, scaled_mm, change_mm = (float(x) for x in found.groups())
    assert off == pytest.approx(0.001, rel=0.01)
    assert 1.5 < scaled_mm < 2.5  # |q|^2 - 1 = 0.002 at 1 m
    played = three_compare(node_modules, src, out, {0: every_key_and_midpoint(t)})
    shown = max(played["vertex_max_m"], played["node_max_m"])
    assert shown <= change_mm * 1e-3 * 1.05, f"three.js {shown * 1e3:.3f} mm, the warning says up to {change_mm} mm"


# --------------------------------------------------- D2: channels at rest dropped change layered playback


def layered_pair(path: Path, n: int = 30) -> tuple[Path, np.ndarray]:
    """Two animations as Blender-style exporters write them (every clip keys every bone): "A" rotates node 1,
    "B" keys node 1 at its rest rotation (constant) and moves node 3. Both play at weight 1 at once in a
    page that layers clips."""
    b = Builder()
    mesh = triangle(b)
    rest = quat_z(np.array([0.3]))[0]
    b.doc.update(
        nodes=[
            {"name": "root", "children": [1, 3]},
            {"name": "arm", "rotation": rest.tolist(), "translation": [0, 1, 0], "children": [2]},
            {"name": "hand", "translation": [1, 0, 0], "mesh": mesh},
            {"name": "other", "translation": [2, 0, 0], "mesh": mesh},
        ],
        scenes=[{"nodes": [0]}],
        scene=0,
    )
    t = np.linspace(0, 1, n).astype(np.float32)
    ti = b.accessor(t, FLOAT, bounds=True)
    swing = b.accessor(quat_z(0.3 + np.sin(np.linspace(0, 3, n))).reshape(-1), FLOAT, "VEC4")
    at_rest = b.accessor(np.tile(rest, (n, 1)).reshape(-1), FLOAT, "VEC4")
    slide = b.accessor(np.stack([2 + np.linspace(0, 1, n), np.zeros(n), np.zeros(n)], 1).reshape(-1), FLOAT, "VEC3")
    b.doc["animations"] = [
        {
            "name": "A",
            "samplers": [{"input": ti, "output": swing}],
            "channels": [{"sampler": 0, "target": {"node": 1, "path": "rotation"}}],
        },
        {
            "name": "B",
            "samplers": [{"input": ti, "output": at_rest}, {"input": ti, "output": slide}],
            "channels": [
                {"sampler": 0, "target": {"node": 1, "path": "rotation"}},
                {"sampler": 1, "target": {"node": 3, "path": "translation"}},
            ],
        },
    ]
    return b.write(path), t


def blended(node_modules: Path, path: Path, weights: tuple[float, float], times: list[float]) -> dict:
    request = path.with_suffix(".blend.json")
    request.write_text(json.dumps(times))
    args = ["node", str(BLEND), str(node_modules), str(path), "0", "1", *map(str, weights), str(request)]
    return json.loads(subprocess.run(args, capture_output=True, text=True, check=True).stdout)


@pytest.fixture(scope="module")
def layered(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, np.ndarray]:
    work = tmp_path_factory.mktemp("qa_layered")
    src, t = layered_pair(work / "layered.glb")
    out = work / "layered.kf.glb"
    kfusd.compress_asset(src, out, report=False, max_error="1mm")
    return src, out, t


@pytest.mark.node
def test_cross_fade_of_two_clips_is_unchanged_by_the_at_rest_drop(layered, node_modules: Path) -> None:
    """Weights that sum to 1 (a cross-fade): three.js mixes the node's saved state in for the missing channel,
    which is its rest, so dropping the channel changes nothing beyond the bound."""
    src, out, t = layered
    times = every_key_and_midpoint(t)
    a, b = blended(node_modules, src, (0.3, 0.7), times), blended(node_modules, out, (0.3, 0.7), times)
    worst = max(float(np.linalg.norm(np.subtract(a[k], b[k]), axis=1).max()) for k in a)
    assert worst <= 1e-3


@pytest.mark.node
def test_layered_clips_play_as_before_when_one_keys_a_node_at_rest(layered, node_modules: Path) -> None:
    src, out, t = layered
    times = every_key_and_midpoint(t)
    a, b = blended(node_modules, src, (1.0, 1.0), times), blended(node_modules, out, (1.0, 1.0), times)
    worst = max(float(np.linalg.norm(np.subtract(a[k], b[k]), axis=1).max()) for k in a)
    assert worst <= 1e-3, f"three.js layering A and B at weight 1: {worst * 1e3:.1f} mm from the input"


# ------------------------------------- D5: provenance kept by another tool after it changed the animation


def _glb_parts(path: Path) -> tuple[dict, bytearray]:
    import struct

    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    blob_len = struct.unpack_from("<I", data, 20 + n)[0]
    return json.loads(data[20 : 20 + n]), bytearray(data[28 + n : 28 + n + blob_len])


def _write_glb(path: Path, doc: dict, blob: bytes) -> None:
    import struct

    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob = bytes(blob) + b"\0" * (-len(blob) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + blob
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)


def test_recompressing_an_edited_output_does_not_claim_the_original_bound(tmp_path: Path) -> None:
    src, _ = non_unit_spin(tmp_path / "spin.glb", length=1.0)
    first = tmp_path / "spin.kf.glb"
    kfusd.compress_asset(src, first, report=False, no_quantize=True)
    doc, blob = _glb_parts(first)
    assert doc["animations"][0]["extras"]["kfusd"]["error_m"] > 0
    # another tool turns the node 10 degrees further at every key and keeps the animation's extras
    out = doc["accessors"][doc["animations"][0]["samplers"][0]["output"]]
    view = doc["bufferViews"][out["bufferView"]]
    start = view.get("byteOffset", 0) + out.get("byteOffset", 0)
    keys = np.frombuffer(bytes(blob[start : start + out["count"] * 16]), dtype="<f4").reshape(-1, 4).astype(float)
    angle = 2 * np.arctan2(keys[:, 2], keys[:, 3]) + np.radians(10)
    blob[start : start + out["count"] * 16] = quat_z(angle).astype("<f4").tobytes()
    edited = tmp_path / "spin.edited.glb"
    _write_glb(edited, doc, blob)
    second = tmp_path / "spin.edited.kf.glb"
    report = kfusd.compress_asset(edited, second, report=False)
    # fixed (D5): the provenance no longer matches the keys, so it is dropped with a warning and the edited file is
    # measured as a new source: what the output records is its error against the edited file, not the original
    messages = [w["message"] for w in report.data["warnings"]]
    assert any("extras.kfusd does not match the keys" in m and "spin.edited.glb" in m for m in messages), messages
    assert not any("already thinned" in m for m in messages), messages
    claimed = _glb_parts(second)[0]["animations"][0]["extras"]["kfusd"]["error_m"]
    actual = kfusd.check_asset(second, against=edited).figures["max_error_m"]
    assert actual <= claimed * 1.05 + 1e-9, f"provenance claims {claimed * 1e3:.3f} mm, the file is {actual:.3f} m off"
    assert kfusd.check_asset(second, against=src).figures["max_error_m"] > 0.1  # the edit, which nobody claims


# ------------------------------------------------ D7: a self-contained .gltf comes out with an external .bin


def test_embedded_gltf_stays_self_contained(tmp_path: Path) -> None:
    b = Builder()
    mesh = triangle(b)
    b.doc.update(nodes=[{"mesh": mesh}], scenes=[{"nodes": [0]}], scene=0)
    t = np.linspace(0, 1, 12).astype(np.float32)
    i = b.accessor(t, FLOAT, bounds=True)
    o = b.accessor(quat_z(np.sin(3 * t)).reshape(-1), FLOAT, "VEC4")
    b.doc["animations"] = [
        {
            "samplers": [{"input": i, "output": o}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "rotation"}}],
        }
    ]
    (tmp_path / "in").mkdir()
    src = b.write(tmp_path / "in" / "embedded.gltf", "data-octet")
    out = tmp_path / "out" / "embedded.kf.gltf"
    out.parent.mkdir()
    report = kfusd.compress_asset(src, out, report=False)
    uris = [buf.get("uri", "") for buf in json.loads(out.read_text()).get("buffers", [])]
    told = any("embedded" in w["message"] or "data: URI" in w["message"] for w in report.data["warnings"])
    # right either way: still one file, or the user is told the form changed
    assert told or all(u.startswith("data:") for u in uris), f"buffers {uris}: {sorted(os.listdir(out.parent))}"


# ------------------------------- D9: SHORT-normalized input keys under a long lever: an error nobody sees


def test_short_normalized_keys_under_a_long_lever_are_within_the_bound(tmp_path: Path) -> None:
    from builders.gltf import SHORT

    b = Builder()
    mesh = triangle(b)
    b.doc.update(
        nodes=[
            {"name": "root", "children": [1]},
            {"name": "arm", "children": [2]},
            {"name": "far", "translation": [2647.0, 0, 0], "mesh": mesh},
        ],
        scenes=[{"nodes": [0]}],
        scene=0,
    )
    t = np.linspace(0, 2, 60).astype(np.float32)
    keys = np.round(quat_z(0.2 * np.sin(2 * t)) * 32767).astype(np.int16)
    i = b.accessor(t, FLOAT, bounds=True)
    o = b.accessor(keys.reshape(-1), SHORT, "VEC4", normalized=True)
    b.doc["animations"] = [
        {
            "samplers": [{"input": i, "output": o}],
            "channels": [{"sampler": 0, "target": {"node": 1, "path": "rotation"}}],
        }
    ]
    src = b.write(tmp_path / "lever.glb")
    report = kfusd.compress_asset(src, tmp_path / "lever.kf.glb", report=False)
    summary = report.data["summary"]
    assert summary["within_tolerance"], [w["message"] for w in report.data["warnings"]]
