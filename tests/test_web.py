"""Issue 18, codec side: quantized and EXT_meshopt_compression outputs, judged by the Khronos validator and by
three.js (GLTFLoader with MeshoptDecoder set, AnimationMixer) at every original key time and midpoint; thinning
real ``gltfpack -c`` outputs; re-compressing kfusd's own quantized output; bad compressed data."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("meshopt", reason="the web extra (pip install 'kfusd[web]') is not installed")

from builders.cli import kfusd_in_process  # noqa: E402
from builders.gltf import validate as validate_all  # noqa: E402

from kfusd.compress import CompressOptions, compress_document, compress_file  # noqa: E402
from kfusd.errors import InputError  # noqa: E402
from kfusd.io import gltf_quantize as gq  # noqa: E402
from kfusd.io import three_playback as tp  # noqa: E402
from kfusd.io.gltf import GltfDocument  # noqa: E402
from kfusd.io.gltf_accessors import MESHOPT  # noqa: E402
from kfusd.io.gltf_write import patch_document, to_glb  # noqa: E402
from kfusd.io.web_plan import WebStorage  # noqa: E402
from kfusd.kinematics import clip_world_positions  # noqa: E402
from kfusd.model import Kind, Storage  # noqa: E402

HERE = Path(__file__).resolve().parent
PLAYBACK = HERE / "node" / "three_playback.mjs"
VALIDATE = HERE / "node" / "validate.mjs"
BOUND_M = 1e-3
SLACK_M = 1e-6
"""three.js plays in float32: node positions a few 1e-7 m off a float64 evaluation of the same keys."""
WEB = {
    "plain": {"quantize": False},
    "quantized": {},
    "meshopt": {"quantize": False, "meshopt": True},
    "both": {"meshopt": True},
}
"""The outputs measured: --no-quantize, the default (quantized), --meshopt --no-quantize, --meshopt."""

pytestmark = pytest.mark.corpus


def options(**web: bool) -> CompressOptions:
    return CompressOptions(max_error_m=BOUND_M, max_error_share=None, **web)


def write_web(src: Path, dest: Path, **web: bool) -> dict:
    """``kfusd compress src -o dest --max-error 1mm`` with the web options, in process; the report as a dict."""
    from kfusd.report import build_report, refresh_files

    result = compress_file(src, dest, options(**web))
    return refresh_files(build_report(result), result)


def glb_json(path: Path) -> dict:
    data = path.read_bytes()
    return json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])


def validate(node_modules: Path, path: Path) -> dict:
    proc = subprocess.run(["node", str(VALIDATE), str(node_modules), str(path)], capture_output=True, text=True)
    return json.loads(proc.stdout.splitlines()[0])


def key_times_and_midpoints(clip) -> np.ndarray:
    keys = clip.sample_times()
    return np.unique(np.concatenate([keys, (keys[1:] + keys[:-1]) / 2]))


def three_positions(node_modules: Path, path: Path, times: np.ndarray, tmp: Path) -> dict[int, np.ndarray]:
    request = tmp / f"{path.stem}.times.json"
    request.write_text(json.dumps({"0": times.tolist()}))
    proc = subprocess.run(
        ["node", str(PLAYBACK), str(node_modules), str(path), str(request)], capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    anim = json.loads(proc.stdout)["animations"][0]
    return {int(n): np.asarray(p) for n, p in anim["positions"].items()}


def three_errors_m(
    node_modules: Path, original: GltfDocument, path: Path, tmp: Path, time_sets: list[np.ndarray]
) -> list[float]:
    """Per array of ``time_sets``: the worst distance (metres) between the nodes three.js shows for ``path`` and
    the original's (kfusd's float evaluation) at those times of the first animation. One three.js run for all
    (each time is played on its own: the mixer is reset per sample)."""
    clip = original.animations.clips[0]
    times = np.concatenate(time_sets)
    ours = clip_world_positions(clip, times)
    played = three_positions(node_modules, path, times, tmp)
    bounds = np.cumsum([0] + [len(t) for t in time_sets])
    worst = [0.0] * len(time_sets)
    for node, pos in played.items():
        j = original.joint_nodes.index(node)
        d = np.linalg.norm(pos - ours[:, j], axis=-1)
        for k in range(len(time_sets)):
            worst[k] = max(worst[k], float(d[bounds[k] : bounds[k + 1]].max()))
    return [w * clip.skeleton.meters_per_unit for w in worst]


def three_error_m(
    node_modules: Path, original: GltfDocument, path: Path, tmp: Path, times: np.ndarray | None = None
) -> float:
    """Worst distance (metres) between the nodes three.js shows for ``path`` and the original's (kfusd's float
    evaluation) at ``times`` (default: every original key time and midpoint) of the first animation."""
    times = key_times_and_midpoints(original.animations.clips[0]) if times is None else times
    return three_errors_m(node_modules, original, path, tmp, [times])[0]


@pytest.fixture(scope="module")
def cesium(corpus: Path) -> Path:
    return corpus / "gltf" / "CesiumMan.glb"


@pytest.fixture(scope="module")
def web_runs(cesium: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, dict]]:
    folder = tmp_path_factory.mktemp("web")
    return {
        name: (folder / f"{name}.glb", write_web(cesium, folder / f"{name}.glb", **web)) for name, web in WEB.items()
    }


@pytest.fixture(scope="module")
def outputs(web_runs: dict[str, tuple[Path, dict]]) -> dict[str, Path]:
    return {name: path for name, (path, _) in web_runs.items()}


def test_without_web_storage_the_output_is_byte_identical(cesium: Path, tmp_path: Path) -> None:
    doc = GltfDocument.open(cesium)
    res = compress_document(doc, None, CompressOptions(max_error_share=None), dry_run=True)
    clips = [r.reduced for r in res.clips]
    saved = tmp_path / "saved.glb"
    doc.save(clips, saved)
    c = doc._container
    for web in (None, WebStorage(), WebStorage(budget_m=1.0)):
        out, blob, _ = patch_document(c.doc, c.buffers, doc._sources, clips, web=web)
        assert to_glb(out, blob) == saved.read_bytes()


def test_no_quantize_keeps_the_input_component_types(web_runs: dict[str, tuple[Path, dict]], cesium: Path) -> None:
    """--no-quantize: every animation accessor keeps the input's componentType (CesiumMan: FLOAT) and no storage
    is planned; the default stores rotations as normalized integers and reports the storage per channel."""
    source = glb_json(cesium)
    types = lambda d: {  # noqa: E731
        (d["accessors"][s["output"]]["componentType"], bool(d["accessors"][s["output"]].get("normalized")))
        for a in d["animations"]
        for s in a["samplers"]
    }
    path, report = web_runs["plain"]
    assert types(glb_json(path)) == types(source) == {(5126, False)}
    assert report["animations"][0]["storage"] is None
    path, report = web_runs["quantized"]
    assert (5122, True) in types(glb_json(path)) or (5120, True) in types(glb_json(path))
    channels = report["animations"][0]["storage"]["channels"]
    assert {c["kind"] for c in channels} == {"rotation", "translation", "scale"}
    assert all(c["storage"].split("+lattice")[0] in ("int16n", "int8n") for c in channels if c["kind"] == "rotation")


@pytest.mark.node
def test_web_outputs_validate_and_are_smaller(outputs: dict[str, Path], node_modules: Path) -> None:
    sys.path.insert(0, str(HERE.parent / "bench"))
    from common import animation_bytes, read_container

    size = {k: animation_bytes(read_container(p)[0]) for k, p in outputs.items()}
    reports = validate_all(node_modules, list(outputs.values()))  # one validator run for the four outputs
    for name, path in outputs.items():
        report = reports[str(path)]
        assert report["numErrors"] == 0, (name, report["messages"][:5])
    doc = glb_json(outputs["meshopt"])
    assert MESHOPT in doc["extensionsRequired"] and MESHOPT in doc["extensionsUsed"]
    assert size["quantized"] < size["plain"] and size["meshopt"] < size["quantized"]
    assert size["both"] <= size["meshopt"] * 1.02
    rotations = [
        doc["accessors"][s["output"]]
        for a in doc["animations"]
        for ch, s in ((c, a["samplers"][c["sampler"]]) for c in a["channels"])
        if ch["target"]["path"] == "rotation"
    ]
    assert any(r["componentType"] == 5122 and r.get("normalized") for r in rotations)
    filters = {v["extensions"][MESHOPT].get("filter", "NONE") for v in doc["bufferViews"] if "extensions" in v}
    assert {"QUATERNION", "EXPONENTIAL"} <= filters


@pytest.mark.node
@pytest.mark.parametrize("name", ["plain", "quantized", "meshopt", "both"])
def test_three_js_plays_web_outputs_within_the_bound(
    web_runs: dict[str, tuple[Path, dict]], cesium: Path, node_modules: Path, tmp_path: Path, name: str
) -> None:
    """three.js (GLTFLoader with MeshoptDecoder set, AnimationMixer) plays each output within the bound at every
    original key time (+5% at the midpoints, where the reduction is not measured), and never further from the
    original on a joint than the joint error kfusd reports (reduction plus the quantization as three.js plays it)
    at the key times (+5% at midpoints); the recorded provenance (``extras.kfusd.error_m``) is never below it."""
    path, report = web_runs[name]
    original = GltfDocument.open(cesium)
    clip = original.animations.clips[0]
    keys = clip.sample_times()
    mids = (keys[1:] + keys[:-1]) / 2
    reported_m = report["animations"][0]["error"]["joint_origin_max_mm"] / 1e3
    at_keys, at_mids = three_errors_m(node_modules, original, path, tmp_path, [keys, mids])
    assert at_keys <= BOUND_M and at_mids <= 1.05 * BOUND_M, (at_keys, at_mids)
    assert at_keys <= reported_m + SLACK_M and at_mids <= 1.05 * reported_m + SLACK_M, (at_keys, at_mids, reported_m)
    assert GltfDocument.open(path).animations.clips[0].prior["error_m"] + SLACK_M >= max(at_keys, at_mids / 1.05)
    if name != "plain":  # the reported error includes the quantization's measured deviation
        storage = report["animations"][0]["storage"]
        assert 0 < storage["deviation_mm"] <= storage["budget_mm"] and storage["budget_mm"] >= 0.1 * BOUND_M * 1e3


@pytest.mark.node
@pytest.mark.parametrize("name", ["quantized", "both"])
def test_the_three_js_model_is_what_three_js_shows(
    outputs: dict[str, Path], node_modules: Path, tmp_path: Path, name: str
) -> None:
    """gltf_quantize.three_world (dequantized keys as GLTFLoader holds them, slerpFlat, compose without
    normalizing) gives the node positions three.js reports, to float32 precision; the normalizing model kfusd's
    metric uses does not, for keys quantized to BYTE (checked on a quantized copy forced to BYTE)."""
    doc = GltfDocument.open(outputs[name])
    clip = doc.animations.clips[0]
    played = {}
    for (_, tid), src in doc._sources.items():
        played[tid] = tp.three_dequantize(src.raw[:, 0], src.storage)
    times = key_times_and_midpoints(clip)
    _, model = tp.three_world(clip, played, times)
    three = three_positions(node_modules, outputs[name], times, tmp_path)
    for node, pos in three.items():
        j = doc.joint_nodes.index(node)
        np.testing.assert_allclose(pos, model[:, j], rtol=0, atol=2e-6)


@pytest.mark.node
def test_three_js_model_sees_unnormalized_byte_keys(cesium: Path, node_modules: Path, tmp_path: Path) -> None:
    """Rotations written as rounded BYTE keys (|q| off by up to ~5e-3): three.js shows the hierarchy scaled by
    the key lengths; the model reproduces what it shows, the normalizing evaluation kfusd's metric uses does not."""
    doc = GltfDocument.open(cesium)
    clip = doc.animations.clips[0]
    tracks = [t.with_keys(t.times.copy(), t.values.copy()) if t.kind == Kind.ROTATION else t for t in clip.tracks]
    for t in tracks:
        if t.kind == Kind.ROTATION:
            t.storage = Storage.INT8_NORM
    dest = tmp_path / "byte.glb"
    doc.save([clip.with_tracks(tracks)], dest)
    reread = GltfDocument.open(dest)
    times = key_times_and_midpoints(clip)
    played = {tid: tp.three_dequantize(s.raw[:, 0], s.storage) for (_, tid), s in reread._sources.items()}
    _, model = tp.three_world(reread.animations.clips[0], played, times)
    normalized = clip_world_positions(reread.animations.clips[0], times)
    got = three_positions(node_modules, dest, times, tmp_path)
    apart = 0.0
    for n, p in got.items():
        j = reread.joint_nodes.index(n)
        np.testing.assert_allclose(p, model[:, j], rtol=0, atol=2e-6)
        apart = max(apart, float(np.abs(p - normalized[:, j]).max()))
    assert apart > 1e-4  # what the normalizing metric misses on BYTE keys


def test_best_lattice_point_beats_rounding_as_three_js_plays_it() -> None:
    rng = np.random.default_rng(18)
    q = rng.normal(size=(2000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for storage in (Storage.INT8_NORM, Storage.INT16_NORM):
        m = tp.NORM_MAX[storage]
        rounded = np.sign(q * m) * np.floor(np.abs(q * m) + 0.5)
        best = gq.best_rotation_lattice(q, storage)
        d_round = tp.rotation_deviation(tp.three_dequantize(rounded, storage), q)
        d_best = tp.rotation_deviation(tp.three_dequantize(best, storage), q)
        assert np.all(d_best <= d_round + 1e-15)
        assert d_best.max() < 0.8 * d_round.max()


def test_mantissa_rounding_stays_within_half_a_step() -> None:
    v = np.random.default_rng(2).normal(size=1000).astype(np.float32) * 3
    for drop in (1, 8, 16):
        r = gq.round_mantissa(v, drop)
        assert np.all(r.view(np.uint32) % (1 << drop) == 0)
        step = np.abs(v).astype(np.float64) * 2.0 ** (drop - 23)
        assert np.all(np.abs(r.astype(np.float64) - v) <= step * 0.5 * 1.0000001 + 1e-45)


def gltfpack(node_modules: Path, src: Path, dest: Path, *flags: str) -> Path:
    subprocess.run(
        ["node", str(node_modules / "gltfpack" / "cli.js"), "-i", str(src), "-o", str(dest), *flags],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return dest


@pytest.mark.node
@pytest.mark.parametrize("flags", [("-af", "0", "-c"), ("-af", "0", "-cc")])
def test_thinning_a_gltfpack_compressed_output(
    cesium: Path, node_modules: Path, tmp_path: Path, flags: tuple[str, ...]
) -> None:
    """A real gltfpack -c / -cc file (meshopt-compressed meshes and animation, -cc with filters) is read, thinned
    within the bound against itself as three.js plays both, validates, and its compressed meshes pass through."""
    packed = gltfpack(node_modules, cesium, tmp_path / "packed.glb", *flags)
    before = packed.read_bytes()
    packed_doc = GltfDocument.open(packed)
    for name in ("quantized", "both"):
        dest = tmp_path / f"thin-{name}.glb"
        report = write_web(packed, dest, **WEB[name])
        assert report["keys_after"] < report["keys_before"]
        assert packed.read_bytes() == before
        assert validate(node_modules, dest)["numErrors"] == 0
        assert three_error_m(node_modules, packed_doc, dest, tmp_path) <= BOUND_M
        src_doc, out_doc = glb_json(packed), glb_json(dest)
        mesh_views = lambda d: sorted(  # noqa: E731
            json.dumps(v["extensions"][MESHOPT]["mode"]) + str(v["extensions"][MESHOPT]["byteLength"])
            for v in d["bufferViews"]
            if MESHOPT in (v.get("extensions") or {}) and v.get("target") is not None
        )
        assert mesh_views(out_doc) == mesh_views(src_doc)  # vertex and index streams copied as they were


@pytest.mark.node
def test_recompressing_a_quantized_output_keeps_the_budget(
    outputs: dict[str, Path], cesium: Path, node_modules: Path, tmp_path: Path
) -> None:
    """The quantized output records what reduction and quantization spent; compressing it again (default:
    quantized; and --meshopt) spends only what is left, so three.js still plays it within the bound of the
    original, and the provenance stays within the bound."""
    original = GltfDocument.open(cesium)
    for name in ("quantized", "both"):
        prior = GltfDocument.open(outputs[name]).animations.clips[0].prior
        assert prior is not None and prior["error_m"] <= BOUND_M
        again = tmp_path / f"again-{name}.glb"
        write_web(outputs[name], again, **WEB[name])
        assert three_error_m(node_modules, original, again, tmp_path) <= BOUND_M
        assert prior["error_m"] <= GltfDocument.open(again).animations.clips[0].prior["error_m"] <= BOUND_M


def _corrupt(src: Path, dest: Path, how: str) -> Path:
    data = src.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20 : 20 + n])
    blob = data[20 + n + 8 :]
    anim_views = {
        doc["accessors"][s[k]].get("bufferView")
        for a in doc["animations"]
        for s in a["samplers"]
        for k in ("input", "output")
    }
    v = next(i for i in sorted(anim_views) if MESHOPT in (doc["bufferViews"][i].get("extensions") or {}))
    ext = doc["bufferViews"][v]["extensions"][MESHOPT]
    if how == "truncated":
        ext["byteLength"] = max(1, ext["byteLength"] // 3)
    elif how == "wrong filter":
        ext["filter"] = "QUATERNION" if ext.get("filter") != "QUATERNION" else "EXPONENTIAL"
        if ext["byteStride"] == 8:
            ext["filter"] = "OCTAHEDRAL_X"
    elif how == "byteLength lies":
        doc["bufferViews"][v]["byteLength"] += 4
    elif how == "garbage":
        start = ext["byteOffset"]
        blob = (
            blob[:start]
            + bytes((b ^ 0x5A) for b in blob[start : start + ext["byteLength"]])
            + blob[start + ext["byteLength"] :]
        )
    return dest.with_suffix(".glb") if dest.write_bytes(to_glb(doc, blob)) else dest


@pytest.mark.parametrize("how", ["truncated", "wrong filter", "byteLength lies", "garbage"])
def test_bad_meshopt_data_is_a_one_line_error(outputs: dict[str, Path], tmp_path: Path, how: str) -> None:
    bad = _corrupt(outputs["meshopt"], tmp_path / "bad.glb", how)
    before = bad.read_bytes()
    proc = kfusd_in_process("compress", bad, "-o", tmp_path / "out.glb", "--no-config", cwd=tmp_path)
    assert proc.returncode == 2, (how, proc.stdout, proc.stderr)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and str(bad) in lines[0] and MESHOPT in lines[0], (how, proc.stderr)
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out.glb").exists() and bad.read_bytes() == before
    with pytest.raises(InputError):
        GltfDocument.open(bad)
