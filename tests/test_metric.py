"""The error metric against hand-computed cases, and storage round trips."""

from __future__ import annotations

import json

import numpy as np
import pytest
from builders.clips import make_clip  # random hierarchies and curves
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kfusd import quat
from kfusd.metric import ErrorMeter, measure
from kfusd.model import Clip, Interpolation, Joint, Kind, Skeleton, Storage, Track
from kfusd.storage import component_dtype, decode, encode, stored, stored_track


def _z_rotations(deg: list[float]) -> np.ndarray:
    return quat.axis_angle("Z", np.radians(np.asarray(deg, dtype=np.float64)))


def _chain(mpu: float = 0.01) -> Skeleton:
    """Root at the origin; a child 1 m along the root's +X (100 scene units at 1 cm per unit)."""
    return Skeleton(
        [Joint("root", -1), Joint("tip", 0, translation=np.array([1.0 / mpu, 0.0, 0.0]))], meters_per_unit=mpu
    )


def test_two_joint_chain_rotation_error_is_the_chord_of_the_farthest_virtual_point() -> None:
    skel = _chain()
    times = np.arange(5, dtype=np.float64)
    original = Clip("a", skel, [Track("root/rotation", 0, Kind.ROTATION, times, _z_rotations([0, 10, 30, 30, 40]))])
    reduced = original.with_tracks([original.tracks[0].subset([0, 4])])  # plays 0, 10, 20, 30, 40 degrees
    d = 0.1
    err = measure(original, reduced, virtual_distance_m=d)
    delta = np.radians(10.0)  # only at t = 2
    # The tip's +X virtual point is 1 m + d from the rotation axis: it moves by the chord 2 r sin(delta/2).
    assert err.position_max_m == pytest.approx(2 * (1.0 + d) * np.sin(delta / 2), rel=1e-6)
    assert err.position_max_joint == "tip"
    assert err.position_max_time == 2.0
    assert err.joint_position_max_m == pytest.approx(2 * 1.0 * np.sin(delta / 2), rel=1e-6)
    by_joint = {j.joint: j for j in err.joints}
    assert by_joint["root"].max_m == pytest.approx(2 * d * np.sin(delta / 2), rel=1e-6)  # its X and Y points
    # mean over (time, joint): only t=2 is off, for both joints
    assert err.position_mean_m == pytest.approx((2 * (1 + d) + 2 * d) * np.sin(delta / 2) / 10, rel=1e-6)
    rot = err.track("root/rotation")
    assert rot.unit == "deg"
    assert rot.max == pytest.approx(10.0, abs=1e-4)
    assert rot.time_of_max == 2.0
    assert rot.mean == pytest.approx(2.0, abs=1e-4)
    assert (rot.keys_original, rot.keys_reduced) == (5, 2)


def test_virtual_distance_zero_sees_only_joint_origins() -> None:
    skel = _chain()
    times = np.arange(3, dtype=np.float64)
    original = Clip("a", skel, [Track("r", 1, Kind.ROTATION, times, _z_rotations([0, 50, 0]))])
    reduced = original.with_tracks([original.tracks[0].subset([0])])
    assert measure(original, reduced, virtual_distance_m=0.0).position_max_m == 0.0  # a leaf turning in place
    assert measure(original, reduced, virtual_distance_m=0.1).position_max_m == pytest.approx(
        2 * 0.1 * np.sin(np.radians(25)), rel=1e-6
    )


def test_translation_error_in_metres_and_propagated_to_children() -> None:
    skel = _chain(mpu=0.01)
    times = np.arange(3, dtype=np.float64)
    tr = np.zeros((3, 3))
    tr[1, 1] = 5.0  # 5 cm up at t=1
    original = Clip("a", skel, [Track("root/translation", 0, Kind.TRANSLATION, times, tr)])
    reduced = original.with_tracks([original.tracks[0].subset([0, 2])])
    err = measure(original, reduced)
    assert err.position_max_m == pytest.approx(0.05, rel=1e-6)
    assert {j.joint: j.max_m for j in err.joints} == pytest.approx({"root": 0.05, "tip": 0.05}, rel=1e-6)
    te = err.track("root/translation")
    assert te.unit == "m" and te.max == pytest.approx(0.05, rel=1e-6) and te.time_of_max == 1.0


def test_missing_track_compares_with_rest_and_weights_with_zero() -> None:
    skel = _chain()
    times = np.arange(2, dtype=np.float64)
    rot = Track("r", 0, Kind.ROTATION, times, _z_rotations([20, 20]))
    w = Track("w", -1, Kind.WEIGHTS, times, np.array([[0.25, 0.5], [0.25, 0.5]]))
    original = Clip("a", skel, [rot, w])
    err = measure(original, original.with_tracks([]))
    assert err.track("r").max == pytest.approx(20.0, abs=1e-6)
    assert err.track("w").max == pytest.approx(0.5)
    assert err.track("w").keys_reduced == 0
    with pytest.raises(ValueError, match="not in the original"):
        measure(original, original.with_tracks([Track("other", 0, Kind.SCALE, times, np.ones((2, 3)))]))


def test_reduced_values_pass_through_storage() -> None:
    skel = _chain(mpu=1.0)
    times = np.arange(3, dtype=np.float64)
    w = np.array([[0.0], [0.3], [1.0]])
    original = Clip("a", skel, [Track("w", -1, Kind.WEIGHTS, times, w, storage=Storage.UINT8_NORM)])
    err = measure(original, original)  # same keys: only the uint8 rounding of 0.3 remains
    assert err.track("w").max == pytest.approx(abs(0.3 - round(0.3 * 255) / 255), abs=1e-12)
    assert err.position_max_m == 0.0


def test_measure_times_and_to_dict_is_strict_json() -> None:
    skel = _chain()
    times = np.arange(5, dtype=np.float64)
    original = Clip("a", skel, [Track("r", 0, Kind.ROTATION, times, _z_rotations([0, 10, 30, 30, 40]))])
    reduced = original.with_tracks([original.tracks[0].subset([0, 4])])
    at3 = measure(original, reduced, times=np.array([1.0, 3.0]))
    assert at3.samples == 2 and at3.position_max_m < 1e-6
    d = measure(original, reduced).to_dict()
    text = json.dumps(d, allow_nan=False)
    assert json.loads(text)["position_max_joint"] == "tip"
    assert {"position_max_m", "position_max_time", "joints", "tracks", "rotation_max_deg"} <= set(d)


def test_error_meter_is_reusable_and_matches_measure() -> None:
    rng = np.random.default_rng(3)
    skel = Skeleton([Joint("a", -1), Joint("b", 0, translation=np.array([0, 0.5, 0])), Joint("c", 1)])
    times = np.linspace(0, 1, 30)
    tracks = [
        Track(f"j{j}", j, Kind.ROTATION, times, quat.normalize(rng.normal(size=(30, 4)) * 0.1 + [0, 0, 0, 1]))
        for j in range(3)
    ]
    original = Clip("x", skel, tracks)
    reduced = original.with_tracks([t.subset(np.arange(0, 30, 3)) for t in tracks])
    meter = ErrorMeter(original)
    a = meter.measure(reduced)
    b = measure(original, reduced)
    assert a.position_max_m == b.position_max_m and a.position_max_m > 0
    assert meter.measure(original).position_max_m < 1e-6  # float32 rounding only


# ---- storage ----------------------------------------------------------------------------------------------


def test_normalized_integers_follow_the_gltf_formulas() -> None:
    f = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    assert encode(f, Storage.INT8_NORM).tolist() == [-127, -64, 0, 64, 127]  # round half away from zero
    assert encode(f, Storage.INT16_NORM).tolist() == [-32767, -16384, 0, 16384, 32767]
    assert encode(np.array([0.0, 0.5, 1.0, 2.0, -1.0]), Storage.UINT8_NORM).tolist() == [0, 128, 255, 255, 0]
    assert encode(np.array([0.5]), Storage.UINT16_NORM).tolist() == [32768]
    assert decode(np.array([-128, -127, 127], dtype=np.int8), Storage.INT8_NORM).tolist() == [-1.0, -1.0, 1.0]
    assert decode(np.array([-32768], dtype=np.int16), Storage.INT16_NORM).tolist() == [-1.0]
    assert decode(np.array([255], dtype=np.uint8), Storage.UINT8_NORM).tolist() == [1.0]
    assert encode(f, Storage.INT8_NORM).dtype == component_dtype(Storage.INT8_NORM) == np.int8


def test_float_storages_round_like_the_file() -> None:
    x = np.array([0.1, 1.0001, 70000.0])
    assert stored(x, Storage.FLOAT32).tolist() == x.astype(np.float32).astype(np.float64).tolist()
    h = stored(x, Storage.FLOAT16)
    assert h[0] == float(np.float16(0.1)) and h[1] == 1.0 and np.isinf(h[2])  # half: 1.0001 -> 1, overflow -> inf


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(list(Storage)),
    arrays(np.float64, st.integers(1, 20), elements=st.floats(-1.0, 1.0, allow_nan=False)),
)
def test_stored_is_idempotent_and_within_resolution(storage: Storage, values: np.ndarray) -> None:
    once = stored(values, storage)
    assert np.array_equal(stored(once, storage), once)
    step = {Storage.INT8_NORM: 1 / 127, Storage.UINT8_NORM: 1 / 255, Storage.INT16_NORM: 1 / 32767}
    step |= {Storage.UINT16_NORM: 1 / 65535, Storage.FLOAT32: 1.2e-7, Storage.FLOAT16: 1e-3}
    expected = np.clip(values, 0.0, 1.0) if storage in (Storage.UINT8_NORM, Storage.UINT16_NORM) else values
    assert np.all(np.abs(once - expected) <= step[storage] / 2 + 1e-12)


def test_stored_track_rounds_tangents_too() -> None:
    t = Track(
        "c",
        0,
        Kind.TRANSLATION,
        [0.0, 1.0],
        np.full((2, 3), 0.1),
        Interpolation.CUBICSPLINE,
        in_tangents=np.full((2, 3), 0.3),
        out_tangents=np.full((2, 3), 0.7),
        storage=Storage.FLOAT16,
    )
    s = stored_track(t)
    assert s.out_tangents is not None and s.out_tangents[0, 0] == float(np.float16(0.7))
    assert s.values[0, 0] == float(np.float16(0.1)) and s.id == "c" and s.storage == Storage.FLOAT16


def test_rigid_fast_path_matches_the_general_matrix_path() -> None:
    """Unscaled rigs use quaternion FK; a scale track forces the matrix path (kinematics). One of 1 + 1e-12 at every
    key: a scale track of exact ones keeps the rig rigid (issue 17.2); this one moves points by ~1e-13 m."""
    rng = np.random.default_rng(9)
    n = 25
    times = np.arange(n) / 30.0
    skel = Skeleton(
        [
            Joint("a", -1),
            Joint("b", 0, translation=np.array([0.3, 0.1, 0])),
            Joint("c", 1, translation=np.array([0, 0.4, 0])),
        ]
    )
    rot = [
        Track(f"r{j}", j, Kind.ROTATION, times, quat.normalize(rng.normal(size=(n, 4)) + [0, 0, 0, 3]))
        for j in range(3)
    ]
    tr = Track("t", 0, Kind.TRANSLATION, times, rng.normal(size=(n, 3)))
    rigid = Clip("x", skel, rot + [tr])
    scaled = Clip("x", skel, rot + [tr, Track("s", 1, Kind.SCALE, times, np.full((n, 3), 1.0 + 1e-12))])
    keep = np.arange(0, n, 4)
    a = measure(rigid, rigid.with_tracks([t.subset(keep) for t in rigid.tracks]))
    b = measure(scaled, scaled.with_tracks([t.subset(keep) for t in scaled.tracks]))
    assert ErrorMeter(rigid).rigid and not ErrorMeter(scaled).rigid
    assert a.position_max_m == pytest.approx(b.position_max_m, rel=1e-9)
    assert [j.max_m for j in a.joints] == pytest.approx([j.max_m for j in b.joints], rel=1e-9)


def test_scaled_parent_keeps_the_virtual_points_in_world_metres() -> None:
    """A child under a parent scaled x2: its virtual points still sit d away in world space (issue 13 cause 1;
    at abb0e7d they sat 2 * d away, and under a 0.01 armature d / 100)."""
    skel = Skeleton([Joint("p", -1, scale=np.array([2.0, 2.0, 2.0])), Joint("c", 0)])
    times = np.arange(3, dtype=np.float64)
    original = Clip("s", skel, [Track("r", 1, Kind.ROTATION, times, _z_rotations([0, 30, 0]))])
    reduced = original.with_tracks([original.tracks[0].subset([0])])
    err = measure(original, reduced, virtual_distance_m=0.1)
    assert err.position_max_m == pytest.approx(2 * 0.1 * np.sin(np.radians(15)), rel=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10**6),
    bound_mm=st.sampled_from([0.05, 0.3, 1.0, 3.0, 10.0]),
    stride=st.integers(2, 9),
    virtual_m=st.sampled_from([0.0, 0.05, 0.1]),
)
def test_screen_decides_the_bound_exactly_as_the_full_measurement(
    seed: int, bound_mm: float, stride: int, virtual_m: float
) -> None:
    """The screen runs kinematics only where its chain bound could exceed the tolerance: its verdict must be
    the full measurement's, and the per-joint errors it reports must be exact measurements (never above the
    true worst, and equal to it wherever the true worst breaks the bound)."""
    clip = make_clip(seed, frames=int(np.random.default_rng(seed).integers(20, 300)))
    clip = clip.with_tracks([t for t in clip.tracks if t.kind != Kind.SCALE])
    meter = ErrorMeter(clip, virtual_distance_m=virtual_m)
    if not meter.rigid:
        return
    reduced = clip.with_tracks(
        [t.subset(np.unique(np.r_[np.arange(0, t.keys, stride), t.keys - 1])) for t in clip.tracks]
    )
    bound = bound_mm / 1000
    values = meter.values(reduced)
    worst, _ = meter.point_errors(reduced, values=values)
    true_per_joint = worst.max(axis=0)
    over = true_per_joint > bound
    for probe in (0, 4):
        screened = meter.screen(reduced, values, bound, probe=probe)
        assert screened is not None
        assert screened.within == (not over.any())
        assert np.all(screened.per_joint_m <= true_per_joint + 1e-15)
        np.testing.assert_allclose(screened.per_joint_m[over], true_per_joint[over], rtol=1e-12)
        assert screened.measured <= len(meter.times)
