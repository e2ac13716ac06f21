"""Issue 18, per-channel storage at the bound: tolerances that see the mesh the bound covers, the EXPONENTIAL
filter's exponent mode chosen per channel, and the plan spending what the equal shares leave (no single track can
be stored one step cheaper within the budget), judged in process by the three.js model and, on a small written
glb, by the Khronos validator and three.js itself."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from builders.pipeline import glb_json

pytest.importorskip("meshopt", reason="the web extra (pip install 'kfusd[web]') is not installed")

from builders.rigs import random_chain  # noqa: E402

from kfusd.io import gltf_quantize as gq  # noqa: E402
from kfusd.io import meshopt  # noqa: E402
from kfusd.io import three_playback as tp  # noqa: E402
from kfusd.io.web_plan import WebStorage, plan_web  # noqa: E402
from kfusd.model import Clip, Kind, Track  # noqa: E402
from kfusd.points import PointSet  # noqa: E402

HERE = Path(__file__).resolve().parent
BUDGET_M = 2e-4


def far_points(clip: Clip, distance_m: float) -> PointSet:
    """One point ``distance_m`` from the root along its local x (a vertex far from its joint), weight 1."""
    J = len(clip.skeleton.joints)
    local = [np.array([[distance_m, 0.0, 0.0]])] + [np.zeros((0, 3))] * (J - 1)
    weight = [np.ones(1)] + [np.zeros(0)] * (J - 1)
    return PointSet(local, weight, label="mesh")


@pytest.fixture(scope="module")
def chain() -> Clip:
    return random_chain(seed=3, joints=5, frames=40)


def test_tolerances_see_points_far_from_their_joint(chain: Clip) -> None:
    """A vertex 100 m from the root moves 100 m x the root's rotation error: with the point set the bound covers,
    the plan quantizes within the budget measured on that vertex and on the joints (before, the tolerances came
    from the joints' reach alone, every factor down to a quarter broke the bound and nothing was quantized)."""
    points = far_points(chain, 100.0)
    times = chain.sample_times()
    budget = 5e-3
    plan = plan_web(chain, WebStorage(meshopt=True, budget_m=budget), times, points)
    assert plan.tracks, plan.notes
    assert 0 < plan.deviation_m <= budget and plan.joint_deviation_m <= budget
    assert sum(q.filter == "QUATERNION" for q in plan.tracks.values()) >= 3
    meter = tp.ThreeMeter(chain, np.sort(np.r_[times, (times[1:] + times[:-1]) / 2]), 0.1, points=points)
    played = {i: q.played[:, 0] for i, q in plan.tracks.items()}
    key_times = {i: q.times for i, q in plan.tracks.items() if q.times is not None}
    assert tp.played_and_read(meter, played, key_times).position_m == pytest.approx(plan.deviation_m, rel=1e-12)


@pytest.mark.parametrize("web", [{"quantize": True}, {"meshopt": True}], ids=["quantized", "meshopt"])
def test_no_track_can_be_stored_one_step_cheaper(chain: Clip, web: dict) -> None:
    """After planning, every rotation stored through the QUATERNION filter at b bits breaks the budget at b - 1
    (and a SHORT rotation without meshopt breaks it as BYTE), as three.js or a spec reader (keys normalized) plays
    the whole clip: the budget the
    equal per-channel shares leave unused is spent."""
    times = chain.sample_times()
    plan = plan_web(chain, WebStorage(budget_m=BUDGET_M, **web), times)
    assert plan.tracks and plan.deviation_m <= BUDGET_M
    probe = np.sort(np.r_[times, (times[1:] + times[:-1]) / 2])
    meter = tp.ThreeMeter(chain, probe, 0.1)
    played = {i: q.played[:, 0] for i, q in plan.tracks.items()}
    key_times = {i: q.times for i, q in plan.tracks.items() if q.times is not None}
    stepped = 0
    for t in chain.tracks:
        q = plan.tracks[t.id]
        quantizer = gq.TrackQuantizer(t, meshopt=bool(web.get("meshopt")), integers=bool(web.get("quantize")))
        if q.filter == "QUATERNION" and q.bits > 4:
            cheaper = quantizer._option(("quaternion", q.bits - 1))
        elif t.kind == Kind.ROTATION and q.storage == gq.Storage.INT16_NORM and not web.get("meshopt"):
            cheaper = quantizer._option(("lattice", gq.Storage.INT8_NORM))
        else:
            continue
        trial = dict(played, **{t.id: cheaper.played[:, 0]})
        dev = tp.played_and_read(meter, trial, key_times)
        assert max(dev.position_m, dev.joint_m) > BUDGET_M, (t.id, q.storage, q.bits)
        stepped += 1
    assert stepped >= 3


def test_exponential_mode_is_the_smallest_within_the_tolerance() -> None:
    """A translation moving along x with a near-zero, noisy y and a constant z: of the EXPONENTIAL filter's
    exponent modes, each at its fewest bits within the tolerance, the one chosen compresses smallest (an exponent
    per component spends bits on y's 1e-9 noise that one exponent per key rounds to zero)."""
    rng = np.random.default_rng(5)
    times = np.arange(60) / 30.0
    values = np.stack([np.sin(times) * 3.0, rng.normal(size=60) * 1e-9, np.full(60, 0.75)], axis=1)
    track = Track("t", 0, Kind.TRANSLATION, times, values)
    tolerance = 1e-5
    quantizer = gq.TrackQuantizer(track, meshopt=True, integers=False)
    chosen = quantizer.choose(tolerance)
    assert chosen.filter == "EXPONENTIAL" and chosen.deviation <= tolerance
    sizes = {}
    for mode in ("Separate", "SharedVector", "SharedComponent"):
        for bits in range(1, 25):
            rows = meshopt.exponential_rows(values, bits, mode)
            decoded = meshopt.decode_rows(rows, "EXPONENTIAL").view(np.float32).reshape(values.shape)
            if quantizer.deviation(decoded.astype(np.float64)) <= tolerance:
                sizes[mode] = len(meshopt.encode_rows(rows))
                break
    assert len(meshopt.encode_rows(chosen.rows)) <= min(sizes.values()) < sizes["Separate"], sizes


@pytest.mark.node
def test_written_outputs_validate_and_three_js_plays_them_within_the_bound(
    chain: Clip, node_modules: Path, tmp_path: Path
) -> None:
    """The chain with a skinned mesh, compressed at 1 mm (default and --meshopt): 0 validator errors, three.js
    plays every node within the bound at the original key times and midpoints (+5%), never farther than the
    joint error kfusd reports."""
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
    keys = clip.sample_times()
    times = np.unique(np.r_[keys, (keys[1:] + keys[:-1]) / 2])
    is_key = np.isin(times, keys)
    request = tmp_path / "times.json"
    request.write_text(json.dumps({"0": times.tolist()}))
    ours = clip_world_positions(clip, times)
    for name, web in (("quantized", {}), ("meshopt", {"meshopt": True})):
        dest = tmp_path / f"{name}.glb"
        result = compress_file(src, dest, CompressOptions(max_error_m=1e-3, max_error_share=None, **web))
        report = build_report(result)
        proc = subprocess.run(
            ["node", str(HERE / "node" / "validate.mjs"), str(node_modules), str(dest)], capture_output=True, text=True
        )
        assert json.loads(proc.stdout.splitlines()[0])["numErrors"] == 0, proc.stdout[:2000]
        proc = subprocess.run(
            ["node", str(HERE / "node" / "three_playback.mjs"), str(node_modules), str(dest), str(request)],
            capture_output=True,
            text=True,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        positions = json.loads(proc.stdout)["animations"][0]["positions"]
        worst = np.zeros(len(times))
        for node, pos in positions.items():
            j = original.joint_nodes.index(int(node))
            worst = np.maximum(worst, np.linalg.norm(np.asarray(pos) - ours[:, j], axis=-1))
        worst *= clip.skeleton.meters_per_unit
        reported = report["animations"][0]["error"]["joint_origin_max_mm"] / 1e3
        assert worst[is_key].max() <= 1e-3 + 1e-6 and worst[~is_key].max() <= 1.05e-3, name
        assert worst[is_key].max() <= reported + 1e-6, (name, worst[is_key].max(), reported)
        assert report["animations"][0]["storage"]["deviation_mm"] > 0


def test_rotations_finer_than_16_bits_stay_float_through_the_exponential_filter(chain: Clip) -> None:
    """A rotation whose tolerance is finer than SHORT and the QUATERNION filter at 16 bits allow is stored FLOAT
    through the EXPONENTIAL filter (one exponent per key, 17..23 mantissa bits) within it, not as plain FLOAT."""
    track = next(t for t in chain.tracks if t.kind == Kind.ROTATION)
    quantizer = gq.TrackQuantizer(track, meshopt=True, integers=True)
    coarse = min(
        quantizer._option(("lattice", gq.Storage.INT16_NORM)).deviation,
        quantizer._option(("quaternion", 16)).deviation,
    )
    q = quantizer.choose(coarse / 4)
    assert q.filter == "EXPONENTIAL" and q.storage == gq.Storage.FLOAT32 and 17 <= q.bits <= 23
    assert q.deviation <= coarse / 4
    decoded = meshopt.decode_rows(q.rows, "EXPONENTIAL").view(np.float32).reshape(-1, 4)
    assert np.array_equal(decoded, q.raw[:, 0].astype(np.float32))


@pytest.mark.node
def test_exponential_rotations_validate_and_three_js_decodes_them(
    chain: Clip, node_modules: Path, tmp_path: Path
) -> None:
    """A written --meshopt file with a budget too small for 16-bit rotations: its rotations are FLOAT
    EXPONENTIAL-filtered, the validator reports 0 errors and three.js (MeshoptDecoder) plays the nodes where
    kfusd's model of it says, within float32 noise."""
    from kfusd.convert.to_gltf import build_document
    from kfusd.io.gltf import GltfDocument
    from kfusd.io.gltf_write import to_glb
    from kfusd.kinematics import clip_world_positions

    doc, blob = build_document(chain, with_mesh=False)
    src = tmp_path / "chain.glb"
    src.write_bytes(to_glb(doc, blob))
    original = GltfDocument.open(src)
    clip = original.animations.clips[0]
    dest = tmp_path / "exp.glb"
    original.save([clip], dest, web=WebStorage(meshopt=True, budget_m=2e-7))
    written = glb_json(dest)
    filters = {
        (
            v["extensions"]["EXT_meshopt_compression"].get("filter"),
            v["extensions"]["EXT_meshopt_compression"]["byteStride"],
        )
        for v in written["bufferViews"]
        if "extensions" in v
    }
    assert ("EXPONENTIAL", 16) in filters, filters
    proc = subprocess.run(
        ["node", str(HERE / "node" / "validate.mjs"), str(node_modules), str(dest)], capture_output=True, text=True
    )
    assert json.loads(proc.stdout.splitlines()[0])["numErrors"] == 0, proc.stdout[:2000]
    keys = clip.sample_times()
    times = np.unique(np.r_[keys, (keys[1:] + keys[:-1]) / 2])
    request = tmp_path / "times.json"
    request.write_text(json.dumps({"0": times.tolist()}))
    proc = subprocess.run(
        ["node", str(HERE / "node" / "three_playback.mjs"), str(node_modules), str(dest), str(request)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    stored = GltfDocument.open(dest).animations.clips[0]
    want = clip_world_positions(stored, times)
    ours = clip_world_positions(clip, times)
    for node, pos in json.loads(proc.stdout)["animations"][0]["positions"].items():
        j = original.joint_nodes.index(int(node))
        assert np.abs(np.asarray(pos) - want[:, j]).max() < 1e-5
        assert np.linalg.norm(np.asarray(pos) - ours[:, j], axis=-1).max() < 1e-5


def test_refinement_at_a_subsample_of_times_is_within_the_budget_at_all(
    chain: Clip, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With more probe times than REFINE_TIMES the steps are tried at every k-th time; the plan returned is within
    the budget at every original key time and midpoint (steps taken back where the subsample missed a peak), and
    its reported deviation is the one measured there."""
    monkeypatch.setattr(gq, "REFINE_TIMES", 9)
    monkeypatch.setattr(gq, "FULL_REFINE_WORK", 0)  # screened as a clip bounded on a point set is
    times = chain.sample_times()
    plan = plan_web(chain, WebStorage(meshopt=True, budget_m=BUDGET_M), times)
    assert plan.tracks and any(q.filter == "QUATERNION" and q.bits < 16 for q in plan.tracks.values())
    meter = tp.ThreeMeter(chain, np.sort(np.r_[times, (times[1:] + times[:-1]) / 2]), 0.1)
    played = {i: q.played[:, 0] for i, q in plan.tracks.items()}
    key_times = {i: q.times for i, q in plan.tracks.items() if q.times is not None}
    dev = tp.played_and_read(meter, played, key_times)
    assert dev.position_m <= BUDGET_M and dev.joint_m <= BUDGET_M
    assert dev.position_m == pytest.approx(plan.deviation_m, rel=1e-12)
