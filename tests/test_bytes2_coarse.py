"""Issue 18, the default glTF output's gzip size: once its bytes are set, the error budget left is spent on
coarser SHORT rotation lattices (low bits of the stored integers zeroed: the same bytes, which deflate smaller),
judged as three.js plays the keys (not renormalized) and as a spec reader does; on a written file, by the Khronos
validator and three.js itself."""

from __future__ import annotations

import json
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest
from builders.rigs import random_chain

from kfusd.io import gltf_quantize as gq
from kfusd.io import three_playback as tp
from kfusd.io.web_plan import WebStorage, plan_web
from kfusd.model import Clip, Kind, Storage

HERE = Path(__file__).resolve().parent
BUDGET_M = 4e-4


@pytest.fixture(scope="module")
def chain() -> Clip:
    return random_chain(seed=11, joints=5, frames=60, bone_m=0.05)


def _matrix_deviation(raw: np.ndarray, unit: np.ndarray) -> np.ndarray:
    played = tp.three_dequantize(raw, Storage.INT16_NORM)
    d = tp.three_rotation_matrix(played) - tp.three_rotation_matrix(unit)
    return np.sqrt(np.sum(d * d, axis=(-2, -1)))


@pytest.mark.parametrize("zeroed", [1, 4, 8])
def test_coarse_lattice_keeps_low_bits_zero_and_beats_rounding(zeroed: int) -> None:
    """Stored integers on the 2**zeroed lattice (but +-32767, a component of length 1), each key the best of its
    cell's corners as three.js plays it: never farther from the rotation than plain rounding onto that lattice."""
    rng = np.random.default_rng(zeroed)
    q = rng.normal(size=(500, 4))
    q[:50] = [0.0, 0.0, 0.0, 1.0]  # identity keys: w must stay exactly 1
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    raw = gq.best_rotation_lattice(q, Storage.INT16_NORM, zeroed).astype(np.int64)
    step = 1 << zeroed
    assert np.all((raw % step == 0) | (np.abs(raw) == 32767))
    assert np.all(raw[:50] == [0, 0, 0, 32767])
    rounded = np.clip(np.round(q * 32767 / step) * step, -32767, 32767)
    assert np.all(_matrix_deviation(raw, q) <= _matrix_deviation(rounded, q) + 1e-12)


def _plans(chain: Clip, monkeypatch: pytest.MonkeyPatch):
    times = chain.sample_times()
    web = WebStorage(quantize=True, budget_m=BUDGET_M)
    coarse = plan_web(chain, web, times)
    with monkeypatch.context() as m:
        m.setattr(gq, "COARSE_BITS", 0)  # the byte steps alone (what the plan was before)
        plain = plan_web(chain, web, times)
    return coarse, plain


def test_left_budget_goes_to_coarser_short_rotations(chain: Clip, monkeypatch: pytest.MonkeyPatch) -> None:
    """The default plan stores some SHORT rotations with low bits zeroed: the same storage types (bytes) as the
    byte steps alone chose, their data deflating smaller, and the clip within the budget as three.js and a spec
    reader play it (the deviation the plan reports is that measurement)."""
    coarse, plain = _plans(chain, monkeypatch)
    assert {i: q.storage for i, q in coarse.tracks.items()} == {i: q.storage for i, q in plain.tracks.items()}
    lattices = [i for i, name in coarse.storage().items() if "+lattice" in name]
    assert lattices, coarse.storage()
    for i in lattices:
        q = coarse.tracks[i]
        raw = q.raw[:, 0].astype(np.int64)
        assert q.storage == Storage.INT16_NORM and 1 <= q.bits <= gq.COARSE_BITS
        assert np.all((raw % (1 << q.bits) == 0) | (np.abs(raw) == 32767))
    shorts = [i for i, q in plain.tracks.items() if q.storage == Storage.INT16_NORM]

    def deflated(plan) -> int:
        return len(zlib.compress(b"".join(plan.tracks[i].raw.tobytes() for i in shorts), 9))

    assert deflated(coarse) < deflated(plain)
    probe = np.sort(np.r_[chain.sample_times(), (chain.sample_times()[1:] + chain.sample_times()[:-1]) / 2])
    meter = tp.ThreeMeter(chain, probe, 0.1)
    played = {i: q.played[:, 0] for i, q in coarse.tracks.items()}
    dev = tp.played_and_read(meter, played)
    assert max(dev.position_m, dev.joint_m) <= BUDGET_M
    assert dev.position_m == pytest.approx(coarse.deviation_m, rel=1e-9)


def test_meshopt_plans_keep_their_filters(chain: Clip) -> None:
    """With --meshopt the QUATERNION filter's bits already coarsen rotations: no zeroed SHORT lattices."""
    plan = plan_web(chain, WebStorage(meshopt=True, quantize=True, budget_m=BUDGET_M), chain.sample_times())
    assert not any("+lattice" in name for name in plan.storage().values())
    assert any(q.filter == "QUATERNION" for q in plan.tracks.values() if q.storage == Storage.INT16_NORM)


@pytest.mark.node
def test_written_coarse_output_validates_and_three_js_plays_it_within_the_bound(
    chain: Clip, node_modules: Path, tmp_path: Path
) -> None:
    """The chain (with a skinned mesh) compressed at 1 mm, default output: coarse SHORT rotations written, 0
    validator errors, three.js plays every node within the bound at the key times and midpoints (+5%), never
    farther than the joint error kfusd reports."""
    from kfusd.compress import CompressOptions, compress_file
    from kfusd.convert.to_gltf import build_document
    from kfusd.io.gltf import GltfDocument
    from kfusd.io.gltf_write import to_glb
    from kfusd.kinematics import clip_world_positions
    from kfusd.report import build_report

    doc, blob = build_document(chain)
    src = tmp_path / "chain.glb"
    src.write_bytes(to_glb(doc, blob))
    original = GltfDocument.open(src)
    clip = original.animations.clips[0]
    dest = tmp_path / "out.glb"
    result = compress_file(src, dest, CompressOptions(max_error_m=1e-3, max_error_share=None))
    report = build_report(result)
    channels = report["animations"][0]["storage"]["channels"]
    assert any("+lattice" in c["storage"] for c in channels if c["kind"] == Kind.ROTATION.value), channels
    proc = subprocess.run(
        ["node", str(HERE / "node" / "validate.mjs"), str(node_modules), str(dest)], capture_output=True, text=True
    )
    assert json.loads(proc.stdout.splitlines()[0])["numErrors"] == 0, proc.stdout[:2000]
    keys = clip.sample_times()
    times = np.unique(np.r_[keys, (keys[1:] + keys[:-1]) / 2])
    is_key = np.isin(times, keys)
    request = tmp_path / "times.json"
    request.write_text(json.dumps({"0": times.tolist()}))
    proc = subprocess.run(
        ["node", str(HERE / "node" / "three_playback.mjs"), str(node_modules), str(dest), str(request)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    ours = clip_world_positions(clip, times)
    worst = np.zeros(len(times))
    for node, pos in json.loads(proc.stdout)["animations"][0]["positions"].items():
        j = original.joint_nodes.index(int(node))
        worst = np.maximum(worst, np.linalg.norm(np.asarray(pos) - ours[:, j], axis=-1))
    worst *= clip.skeleton.meters_per_unit
    reported = report["animations"][0]["error"]["joint_origin_max_mm"] / 1e3
    assert worst[is_key].max() <= 1e-3 + 1e-6 and worst[~is_key].max() <= 1.05e-3
    assert worst[is_key].max() <= reported + 1e-6, (worst[is_key].max(), reported)
