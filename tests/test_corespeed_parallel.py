"""Corespeed (issue 17): the shortcuts and the threads of the core give the serial answer bit for bit.

- :func:`kfusd.kinematics.evaluate_window` takes a track's keys where the times asked are a run of its own key
  times (:func:`kfusd.kinematics._key_run`) instead of playing them: every array of :func:`local_pose`, and the
  skeleton size, equal the played ones, for every interpolation, sparse tracks, half-precision keys, non-finite
  keys and the clip's last sample (played at parameter 1 of the last segment).
- :func:`kfusd.threads.map_parts` spreads the reach scan's start keys, the metric's chunks of times and the
  verifier's track evaluations over threads: keys, errors and the reach equal ``KFUSD_THREADS=1``'s.
"""

from __future__ import annotations

import numpy as np
import pytest

from kfusd import kinematics, quat
from kfusd.model import Clip, Interpolation, Joint, Kind, Skeleton, Storage, Track
from kfusd.reduce import reach
from kfusd.reduce.bounded import reduce_bounded
from kfusd.reduce.edges import Tolerance
from kfusd.reduce.groups import prepare_groups
from kfusd.reduce.planner import multiplier_grid
from kfusd.size import skeleton_size_m


def _rig_clip(frames: int, joints: int = 6, seed: int = 0, mixed: bool = False) -> Clip:
    """A chain-and-branch rig keyed at every frame (``mixed``: also STEP, CUBICSPLINE, a sparse track and
    half-precision scales)."""
    rng = np.random.default_rng(seed)
    parents = [-1] + [max(0, i - 2) for i in range(1, joints)]
    skel = Skeleton([Joint(f"j{i}", p, translation=np.array([0.0, 0.3, 0.1 * (i % 2)])) for i, p in enumerate(parents)])
    t = np.arange(frames) / 60.0
    tracks = []
    for j in range(joints):
        walk = np.cumsum(rng.normal(scale=0.02, size=(frames, 3)), axis=0)
        rot = quat.make_continuous(quat.normalize(np.concatenate([walk, np.ones((frames, 1))], axis=1)))
        interp = Interpolation.LINEAR
        tangents: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
        if mixed and j % 3 == 1:
            interp = Interpolation.STEP
        if mixed and j % 3 == 2:
            interp = Interpolation.CUBICSPLINE
            slope = np.gradient(rot, t, axis=0)
            tangents = (slope, slope)
        tracks.append(Track(f"j{j}.r", j, Kind.ROTATION, t, rot, interp, "", *tangents))
        tr = skel.joints[j].translation + 0.01 * walk
        if mixed and j == 1:  # sparse: every third frame
            tracks.append(Track(f"j{j}.t", j, Kind.TRANSLATION, t[::3].copy(), tr[::3].copy()))
        else:
            tracks.append(Track(f"j{j}.t", j, Kind.TRANSLATION, t, tr))
        scale = np.ones((frames, 3)) + (0.001 * walk if mixed else 0.0)
        storage = Storage.FLOAT16 if mixed and j == 0 else Storage.FLOAT32
        tracks.append(Track(f"j{j}.s", j, Kind.SCALE, t, scale, storage=storage))
    return Clip("rig", skel, tracks, frame_rate=60.0)


@pytest.fixture(scope="module")
def mixed() -> Clip:
    return _rig_clip(301, mixed=True)


def _poses(clip: Clip, chunk: int) -> list[np.ndarray]:
    times = clip.sample_times()
    return [a for s in range(0, len(times), chunk) for a in kinematics.local_pose(clip, times[s : s + chunk])]


@pytest.mark.parametrize("chunk", [3, 64, 1000])
def test_key_runs_equal_playing_the_keys(mixed: Clip, chunk: int, monkeypatch: pytest.MonkeyPatch) -> None:
    fast = _poses(mixed, chunk)
    monkeypatch.setattr(kinematics, "_key_run", lambda track, t: None)
    played = _poses(mixed, chunk)
    assert len(fast) == len(played)
    for a, b in zip(fast, played, strict=True):
        assert a.tobytes() == b.tobytes()


def test_key_runs_are_taken_only_where_they_play_as_keys(mixed: Clip) -> None:
    by_id = {t.id: t for t in mixed.tracks}
    t = mixed.sample_times()
    assert kinematics._key_run(by_id["j0.r"], t[10:20]) is not None  # LINEAR, keyed at every frame
    assert kinematics._key_run(by_id["j1.r"], t[10:20]) is not None  # STEP
    assert kinematics._key_run(by_id["j2.r"], t[10:20]) is None  # CUBICSPLINE rotations are normalized
    assert kinematics._key_run(by_id["j0.s"], t[10:20]) is None  # half-precision keys play rounded
    assert kinematics._key_run(by_id["j1.t"], t[10:20]) is None  # sparse: not its key times
    assert kinematics._key_run(by_id["j0.r"], t[-10:]) is None  # the last key plays at s = 1
    bad = by_id["j3.t"]
    values = bad.values.copy()
    values[15] = np.inf
    assert kinematics._key_run(bad.with_keys(bad.times, values), t[10:20]) is None


def test_skeleton_size_equals_the_played_size(mixed: Clip, monkeypatch: pytest.MonkeyPatch) -> None:
    clip = _rig_clip(2100, joints=4, seed=3)  # more than one chunk of CHUNK_SAMPLES
    fast = [skeleton_size_m(c) for c in (clip, mixed)]
    monkeypatch.setattr(kinematics, "_key_run", lambda track, t: None)
    assert fast == [skeleton_size_m(c) for c in (clip, mixed)]


def test_threaded_reach_equals_the_serial_scan(monkeypatch: pytest.MonkeyPatch) -> None:
    clip = _rig_clip(700, joints=2, seed=5)
    tolerances = {t.id: Tolerance(0.02 if t.kind == Kind.TRANSLATION else 0.01) for t in clip.tracks}
    groups = [g for g in prepare_groups(clip, tolerances, clip.sample_times()) if g.n > 2]
    levels = multiplier_grid(-8, 16)
    monkeypatch.setenv("KFUSD_THREADS", "1")
    serial = reach.compute_reach(groups, levels)
    monkeypatch.setenv("KFUSD_THREADS", "3")
    monkeypatch.setattr(reach, "PARALLEL_PAIRS", 0)
    monkeypatch.setattr(reach, "SCAN_BLOCK", 5)
    threaded = reach.compute_reach(groups, levels)
    np.testing.assert_array_equal(threaded, serial)


def test_threaded_reduction_equals_the_serial_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """Keys and every error figure, on a clip longer than two of the metric's chunks of times."""
    clip = _rig_clip(4200, joints=3, seed=7)
    runs = []
    for threads in ("1", "2"):
        monkeypatch.setenv("KFUSD_THREADS", threads)
        result = reduce_bounded(clip, max_error_m=0.002)
        runs.append(result)
    a, b = runs
    assert a.clip.keys < clip.keys
    for ta, tb in zip(a.clip.tracks, b.clip.tracks, strict=True):
        assert ta.times.tobytes() == tb.times.tobytes() and ta.values.tobytes() == tb.values.tobytes()
    assert a.error.position_max_m == b.error.position_max_m
    assert [t.max for t in a.error.tracks] == [t.max for t in b.error.tracks]


def test_map_parts_keeps_order_and_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    from kfusd.threads import map_parts, workers

    monkeypatch.setenv("KFUSD_THREADS", "3")
    assert workers() == 3
    assert map_parts(lambda x: x * x, list(range(20))) == [x * x for x in range(20)]
    with pytest.raises(ZeroDivisionError):
        map_parts(lambda x: 1 / (x - 7), list(range(20)))
    monkeypatch.setenv("KFUSD_THREADS", "1")
    assert workers() == 1
