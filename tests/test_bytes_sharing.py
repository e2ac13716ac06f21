"""Issue 18, the bytes of the default glTF output: byte-identical animation data stored once (samplers left as read
included), and channels three.js plays at the node's own rest value not written, judged on real files by the
Khronos validator and by three.js (GLTFLoader + AnimationMixer) for every animation of the file."""

from __future__ import annotations

import copy
import json
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from kfusd.compress import CompressOptions, compress_file
from kfusd.io.gltf import GltfDocument
from kfusd.io.gltf_accessors import animation_bytes, read_accessor_raw
from kfusd.io.gltf_read import load_container
from kfusd.io.gltf_write import to_glb

HERE = Path(__file__).resolve().parent
PLAYBACK = HERE / "node" / "three_playback.mjs"
VALIDATE = HERE / "node" / "validate.mjs"
BOUND_M = 1e-3

pytestmark = pytest.mark.corpus


def glb_json(path: Path) -> dict:
    data = path.read_bytes()
    return json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])


def validator_errors(node_modules: Path, *paths: Path) -> list[int]:
    proc = subprocess.run(["node", str(VALIDATE), str(node_modules), *map(str, paths)], capture_output=True, text=True)
    return [json.loads(line)["numErrors"] for line in proc.stdout.splitlines() if line.startswith("{")]


def three_positions(node_modules: Path, path: Path, times: dict[int, np.ndarray], tmp: Path) -> dict:
    """Per animation index: node index -> (M, 3) world positions three.js r187 shows at ``times[animation]``."""
    request = tmp / f"{path.stem}.times.json"
    request.write_text(json.dumps({str(a): t.tolist() for a, t in times.items()}))
    proc = subprocess.run(
        ["node", str(PLAYBACK), str(node_modules), str(path), str(request)], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return {
        a["index"]: {int(n): np.asarray(p) for n, p in a["positions"].items()}
        for a in json.loads(proc.stdout)["animations"]
    }


def keys_and_midpoints(doc: GltfDocument) -> dict[int, np.ndarray]:
    out = {}
    for a, clip in enumerate(doc.animations.clips):
        keys = clip.sample_times()
        out[a] = np.unique(np.concatenate([keys, (keys[1:] + keys[:-1]) / 2]))
    return out


def worst_m(reference: dict, played: dict) -> float:
    """Worst distance between the same nodes in two three.js playbacks, over every animation (metres)."""
    assert set(played) == set(reference)
    worst = 0.0
    for a, nodes in reference.items():
        assert set(played[a]) == set(nodes)
        for n, pos in nodes.items():
            worst = max(worst, float(np.linalg.norm(played[a][n] - pos, axis=-1).max()))
    return worst


def animation_accessors(doc: dict) -> set[int]:
    return {s[k] for a in doc.get("animations") or [] for s in a["samplers"] for k in ("input", "output")}


# ------------------------------------------------------------------------------------------------ shared accessors


@pytest.fixture(scope="module")
def cesium_as_read(corpus: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """CesiumMan and a copy written with every track exactly as read (every sampler left as it was)."""
    src = corpus / "gltf" / "CesiumMan.glb"
    doc = GltfDocument.open(src)
    dest = tmp_path_factory.mktemp("bytes") / "as_read.glb"
    doc.save(list(doc.animations.clips), dest)
    return src, dest


def test_identical_time_accessors_are_written_once(cesium_as_read: tuple[Path, Path]) -> None:
    """CesiumMan's 57 samplers hold the same 48 key times in 19 accessors; written back unchanged, they share one
    (and nothing else of the animation is duplicated or lost)."""
    src, dest = cesium_as_read
    doc_in, out = glb_json(src), glb_json(dest)
    inputs_in = {s["input"] for a in doc_in["animations"] for s in a["samplers"]}
    assert len(inputs_in) == 19
    inputs_out = {s["input"] for a in out["animations"] for s in a["samplers"]}
    assert len(inputs_out) == 1
    assert animation_bytes(out) == animation_bytes(doc_in) - 18 * 48 * 4
    c_in, c_out = load_container(src), load_container(dest)
    for a_in, a_out in zip(doc_in["animations"], out["animations"], strict=True):
        assert a_in["channels"] == a_out["channels"]
        for s_in, s_out in zip(a_in["samplers"], a_out["samplers"], strict=True):
            for key in ("input", "output"):
                raw_in = read_accessor_raw(c_in.doc, c_in.buffers, s_in[key])
                raw_out = read_accessor_raw(c_out.doc, c_out.buffers, s_out[key])
                assert raw_in.dtype == raw_out.dtype and raw_in.tobytes() == raw_out.tobytes()


def test_non_animation_content_is_kept_exactly(cesium_as_read: tuple[Path, Path]) -> None:
    """Mesh, skin and image data: the same accessors in the same order (renumbered past dropped animation
    accessors only) with the same bytes; everything but the accessors, bufferViews, buffers and animations is
    the JSON as read."""
    src, dest = cesium_as_read
    doc_in, out = glb_json(src), glb_json(dest)
    c_in, c_out = load_container(src), load_container(dest)

    def others(c) -> tuple[list[int], list[tuple[dict, bytes]]]:
        anim = animation_accessors(c.doc)
        index, found = [], []
        for i, acc in enumerate(c.doc["accessors"]):
            if i not in anim:
                plain = {k: v for k, v in acc.items() if k not in ("bufferView", "byteOffset")}
                index.append(i)
                found.append((plain, read_accessor_raw(c.doc, c.buffers, i).tobytes()))
        return index, found

    (index_in, data_in), (index_out, data_out) = others(c_in), others(c_out)
    assert data_out == data_in
    renumbered = copy.deepcopy(doc_in)
    new = dict(zip(index_in, index_out, strict=True))
    for skin in renumbered["skins"]:
        skin["inverseBindMatrices"] = new[skin["inverseBindMatrices"]]
    for mesh in renumbered["meshes"]:
        for prim in mesh["primitives"]:
            prim["attributes"] = {k: new[v] for k, v in prim["attributes"].items()}
            prim["indices"] = new[prim["indices"]]
    for key in set(doc_in) - {"accessors", "bufferViews", "buffers", "animations", "images"}:
        assert out[key] == renumbered[key], key

    def image_bytes(c) -> list[tuple[dict, bytes]]:
        found = []
        for image in c.doc["images"]:
            view = c.doc["bufferViews"][image["bufferView"]]
            start = view.get("byteOffset", 0)
            data = c.buffers[view["buffer"]][start : start + view["byteLength"]]
            found.append(({k: v for k, v in image.items() if k != "bufferView"}, data))
        return found

    assert image_bytes(c_out) == image_bytes(c_in)


def test_same_input_same_bytes(cesium_as_read: tuple[Path, Path], tmp_path: Path) -> None:
    src, dest = cesium_as_read
    doc = GltfDocument.open(src)
    again = tmp_path / "again.glb"
    doc.save(list(doc.animations.clips), again)
    assert again.read_bytes() == dest.read_bytes()


def test_shared_output_validates_and_plays_as_the_original(
    cesium_as_read: tuple[Path, Path], node_modules: Path, tmp_path: Path
) -> None:
    src, dest = cesium_as_read
    assert validator_errors(node_modules, dest) == [0]
    times = keys_and_midpoints(GltfDocument.open(src))
    assert (
        worst_m(
            three_positions(node_modules, src, times, tmp_path), three_positions(node_modules, dest, times, tmp_path)
        )
        == 0.0
    )


# ------------------------------------------------------------------------------------------------ channels at rest


ROTATED_NODE = 2
"""RiggedFigure's torso joint: its rotation channel holds the node's rest value (within 3e-6) in the original
animation; the second animation built here rotates it (with the keys of node 19's rotation)."""
MOVING_NODE = 19


@pytest.fixture(scope="module")
def two_animations(corpus: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """RiggedFigure with a second animation (JSON only, the same accessors): the channels of nodes 2 and 19's
    rotations swap their samplers' outputs, so node 2 rotates there and node 19 holds node 2's rest."""
    c = load_container(corpus / "gltf" / "RiggedFigure.glb")
    doc = copy.deepcopy(c.doc)
    anim = copy.deepcopy(doc["animations"][0])
    rot = {ch["target"]["node"]: ch["sampler"] for ch in anim["channels"] if ch["target"]["path"] == "rotation"}
    a, b = anim["samplers"][rot[ROTATED_NODE]], anim["samplers"][rot[MOVING_NODE]]
    a["output"], b["output"] = b["output"], a["output"]
    anim["name"] = "swapped"
    doc["animations"].append(anim)
    src = tmp_path_factory.mktemp("rest") / "RiggedFigure_two.glb"
    src.write_bytes(to_glb(doc, c.buffers[0]))
    return src


@pytest.fixture(scope="module")
def rest_output(two_animations: Path) -> tuple[Path, dict]:
    from kfusd.report import build_report

    dest = two_animations.with_name("out.glb")
    result = compress_file(two_animations, dest, CompressOptions(max_error_m=BOUND_M, max_error_share=None))
    return dest, {"error_m": build_report(result)["summary"]["max_position_error_mm"] / 1e3}


def channels_of(doc: dict, a: int) -> set[tuple[int, str]]:
    return {(c["target"]["node"], c["target"]["path"]) for c in doc["animations"][a]["channels"]}


def test_channels_at_rest_are_not_written_per_animation(two_animations: Path, rest_output: tuple[Path, dict]) -> None:
    """A channel three.js plays at the node's rest value is left out, except where another animation of the file
    animates the same node and path (layered playback averages the two): node 2's rotation is kept in the first
    animation, at rest there, because the second rotates it."""
    dest, _ = rest_output
    doc_in, out = glb_json(two_animations), glb_json(dest)
    assert len(out["animations"]) == 2
    first, second = channels_of(out, 0), channels_of(out, 1)
    assert (ROTATED_NODE, "rotation") in first and (ROTATED_NODE, "rotation") in second
    assert (MOVING_NODE, "rotation") in first
    assert len(first) < len(doc_in["animations"][0]["channels"]) // 2
    assert out["nodes"] == doc_in["nodes"]  # the rest values three.js plays are the nodes' own, unchanged
    assert animation_bytes(out) < 200  # 652 B before (57 channels, 43 of them constant)


def test_rest_output_validates_and_plays_within_the_bound(
    two_animations: Path, rest_output: tuple[Path, dict], node_modules: Path, tmp_path: Path
) -> None:
    """Both animations, at every original key time and midpoint, as three.js plays them; kfusd's error covers
    what three.js shows."""
    dest, info = rest_output
    assert validator_errors(node_modules, dest) == [0]
    times = keys_and_midpoints(GltfDocument.open(two_animations))
    reference = three_positions(node_modules, two_animations, times, tmp_path)
    played = three_positions(node_modules, dest, times, tmp_path)
    error = worst_m(reference, played)
    assert error <= BOUND_M
    assert error <= info["error_m"] + 1e-6  # float32 playback noise
