"""Bytes are the objective (issue 18.1): under glTF's bytes objective the bounded method chooses key times from
few shared time sets where that is smaller (kfusd/reduce/timesets.py), verified as every reduction is, and the
glTF writer stores exactly the time accessors and bytes the objective priced."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from kfusd import quat
from kfusd.convert import write_gltf
from kfusd.io import open_document
from kfusd.io.gltf_accessors import animation_bytes
from kfusd.io.gltf_read import load_container
from kfusd.metric import measure
from kfusd.model import Clip, Interpolation, Joint, Kind, Skeleton, Track
from kfusd.reduce import reduce_bounded
from kfusd.reduce.bounded import BoundedResult
from kfusd.reduce.objective import KEY_COUNT, KeysThenSharedTimes, gltf_bytes, objective_for, usd_bytes
from kfusd.reduce.timesets import cluster_groups

MAX_ERROR_M = 0.002
SHORT_ROTATIONS = gltf_bytes({Kind.ROTATION: 2})  # rotations as normalized SHORT, as the writer will store them


def events_rig(seed: int = 1, joints: int = 6, frames: int = 121) -> Clip:
    """A 6-joint chain at 30 fps whose joints all change direction at the same 9 frames (as a limb does at a
    foot plant), with a little capture noise: each channel alone keeps a slightly different set of times."""
    rng = np.random.default_rng(seed)
    skel = Skeleton([Joint(f"j{i}", i - 1, np.array([0.0, 0.3 if i else 1.0, 0.0])) for i in range(joints)])
    times = np.arange(frames) / 30.0
    knots = np.concatenate([[0], np.sort(rng.choice(np.arange(5, frames - 5), 9, replace=False)), [frames - 1]])
    tracks = []
    for j in range(joints):
        axis = quat.normalize(rng.normal(size=3))
        angle = np.interp(np.arange(frames), knots, rng.uniform(-0.8, 0.8, len(knots)))
        angle = angle + 0.0003 * rng.normal(size=frames)
        q = np.concatenate([axis[None] * np.sin(angle / 2)[:, None], np.cos(angle / 2)[:, None]], axis=1)
        tracks.append(Track(f"r{j}", j, Kind.ROTATION, times, q))
    return Clip("events", skel, tracks)


@pytest.fixture(scope="module")
def rig() -> Clip:
    return events_rig()


@pytest.fixture(scope="module")
def by_keys(rig: Clip) -> BoundedResult:
    return reduce_bounded(rig, max_error_m=MAX_ERROR_M, objective=KEY_COUNT)


@pytest.fixture(scope="module")
def by_bytes(rig: Clip) -> BoundedResult:
    return reduce_bounded(rig, max_error_m=MAX_ERROR_M, objective=SHORT_ROTATIONS)


def test_the_objective_is_the_written_format_and_prices_the_value_size() -> None:
    assert objective_for("glb") == gltf_bytes() and objective_for("gltf").share_times
    assert objective_for("usd") == usd_bytes() and not objective_for("usdc").share_times
    assert objective_for("bvh") is KEY_COUNT
    track = Track("r", 0, Kind.ROTATION, np.arange(3.0), np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
    assert gltf_bytes().value_bytes(track) == 16 and SHORT_ROTATIONS.value_bytes(track) == 8
    assert objective_for("glb", {Kind.ROTATION: 1}).value_bytes(track) == 4


def test_shared_time_sets_cost_fewer_bytes_within_the_verified_bound(
    rig: Clip, by_keys: BoundedResult, by_bytes: BoundedResult
) -> None:
    keys_sets, bytes_sets = SHORT_ROTATIONS.time_sets(by_keys.clip), SHORT_ROTATIONS.time_sets(by_bytes.clip)
    assert bytes_sets < keys_sets
    assert SHORT_ROTATIONS.of_clip(by_bytes.clip) < SHORT_ROTATIONS.of_clip(by_keys.clip)
    info = by_bytes.diagnostics["time_sets"]
    assert info["before"]["bytes"] > info["after"]["bytes"] == SHORT_ROTATIONS.of_clip(by_bytes.clip)
    assert info["after"]["time_sets"] == bytes_sets and info["after"]["keys"] == by_bytes.clip.keys
    # the bound, measured anew at every sample time; the groups are the input's (each sampler its own)
    assert by_bytes.bound_met and measure(rig, by_bytes.clip).position_max_m <= MAX_ERROR_M
    assert [t.group for t in by_bytes.clip.tracks] == [t.group for t in rig.tracks]
    assert all(np.all(np.isin(t.times, rig.track(t.id).times)) for t in by_bytes.clip.tracks)


def test_usd_and_key_count_objectives_leave_time_sets_alone(rig: Clip, by_keys: BoundedResult) -> None:
    assert "time_sets" not in by_keys.diagnostics or by_keys.diagnostics["time_sets"] is None
    usd = reduce_bounded(rig, max_error_m=MAX_ERROR_M, objective=usd_bytes())
    info = usd.diagnostics["time_sets"]  # priced, but a USD array shares its times anyway: nothing to share
    assert (
        info["before"]
        == info["after"]
        == {
            "bytes": usd_bytes().of_clip(usd.clip),
            "time_sets": usd_bytes().time_sets(usd.clip),
            "keys": usd.clip.keys,
        }
    )


def test_the_writer_stores_the_time_accessors_and_bytes_the_objective_priced(
    tmp_path: Path, rig: Clip, by_keys: BoundedResult, by_bytes: BoundedResult
) -> None:
    source = tmp_path / "events.glb"
    write_gltf(rig, source, with_mesh=False)
    doc = open_document(source)
    clip = doc.animations.clips[0]
    assert [(t.joint, t.kind) for t in clip.tracks] == [(t.joint, t.kind) for t in rig.tracks]
    inputs = {}
    for label, result in (("keys", by_keys), ("bytes", by_bytes)):
        reduced = clip.with_tracks(
            [t.with_keys(r.times, r.values) for t, r in zip(clip.tracks, result.clip.tracks, strict=True)]
        )
        dest = tmp_path / f"{label}.glb"
        doc.save([reduced], dest)
        gltf = load_container(dest).doc
        samplers = gltf["animations"][0]["samplers"]
        inputs[label] = len({s["input"] for s in samplers})
        assert inputs[label] == gltf_bytes().time_sets(reduced)
        assert animation_bytes(gltf) == gltf_bytes().of_clip(reduced)  # float32 storage as the input's
    assert inputs["bytes"] < inputs["keys"]


def test_clusters_join_only_samplers_one_selection_can_serve() -> None:
    """Same original times and interpolation, overlapping kept times: one cluster; another grid or another
    interpolation: never (prepare_groups needs shared key times, playback one rule per group)."""
    t = np.arange(10) / 10.0
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (10, 1))
    step = Interpolation.STEP

    def track(name: str, times: np.ndarray, interpolation: Interpolation = Interpolation.LINEAR) -> Track:
        return Track(name, 0, Kind.ROTATION, times, rot[: len(times)], interpolation)

    original = Clip(
        "c", Skeleton([Joint("a", -1)]), [track("a", t), track("b", t), track("c", t[:8]), track("d", t, step)]
    )
    kept = {"a": [0, 3, 6, 9], "b": [0, 3, 6, 8, 9], "c": [0, 3, 7], "d": [0, 3, 7, 9]}
    reduced = original.with_tracks([tr.subset(np.array(kept[tr.id])) for tr in original.tracks])
    cluster, merges = cluster_groups(original, reduced, SHORT_ROTATIONS)
    assert merges == 1 and cluster == {"a": "a", "b": "a", "c": "c", "d": "d"}
    # identical kept times already share an accessor: one cluster, no merge to search for
    same = original.with_tracks([tr.subset(np.array([0, 3, 7])) for tr in original.tracks])
    assert cluster_groups(original, same, SHORT_ROTATIONS) == ({"a": "a", "b": "a", "c": "c", "d": "d"}, 0)


def test_the_cli_shares_time_sets_with_meshopt_and_keeps_the_key_count_without(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``kfusd compress --meshopt`` reduces under glTF's bytes objective (fewer distinct time accessors and fewer
    animation bytes than the same run under the key count), within the bound it reports; the default quantized
    output searches by the key count and shares time sets only behind the deflate guard (KeysThenSharedTimes,
    tests/test_bytes_timesets.py)."""
    pytest.importorskip("meshopt")
    from builders.cli import kfusd_in_process

    from kfusd.compress import _objective
    from kfusd.io.web_plan import WebStorage

    assert isinstance(_objective(WebStorage(quantize=True, meshopt=False)), KeysThenSharedTimes)
    assert _objective(None) is KEY_COUNT
    sample = Path(__file__).resolve().parents[1] / "samples" / "cmu_131_01_short.glb"
    out = tmp_path / "m.glb"
    done = kfusd_in_process("compress", sample, "-o", out, "--meshopt", "-q", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    shared = load_container(out)
    inputs = {s["input"] for a in shared.doc["animations"] for s in a["samplers"]}
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["animations"][0]["within_tolerance"] and report["animations"][0]["error"]["position_mm"]["max"] <= 1.0

    # the same run with the key count as the objective
    import kfusd.compress as compress_module

    keyed = tmp_path / "k.glb"
    monkeypatch.setattr(compress_module, "_objective", lambda web: KEY_COUNT)
    again = kfusd_in_process("compress", sample, "-o", keyed, "--meshopt", "-q", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    alone = load_container(keyed)
    alone_inputs = {s["input"] for a in alone.doc["animations"] for s in a["samplers"]}
    assert len(inputs) < len(alone_inputs)
    assert animation_bytes(shared.doc) < animation_bytes(alone.doc)
