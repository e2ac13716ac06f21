"""Quaternion/Euler helpers and playback interpolation, checked against scipy and usd-core's own evaluation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kfusd import quat
from kfusd.interpolate import evaluate, evaluate_keys
from kfusd.model import Interpolation, Kind, Track

RNG = np.random.default_rng(7)


@pytest.mark.parametrize("order", ["ZYX", "ZXY", "YXZ", "XYZ", "YZX", "XZY"])
def test_from_euler_is_intrinsic_left_to_right(order: str) -> None:
    angles = RNG.uniform(-np.pi, np.pi, (50, 3))
    ours = quat.from_euler(angles, order)
    ref = Rotation.from_euler(order, angles).as_quat()  # uppercase = intrinsic in scipy
    np.testing.assert_allclose(np.abs(np.sum(ours * ref, axis=-1)), 1.0, atol=1e-12)
    # and the matrix is literally Ra(a0) @ Rb(a1) @ Rc(a2)
    m = quat.to_matrix(ours[0])
    parts = [Rotation.from_euler(ax, a).as_matrix() for ax, a in zip(order, angles[0], strict=True)]
    np.testing.assert_allclose(m, parts[0] @ parts[1] @ parts[2], atol=1e-12)


def test_to_euler_is_continuous_through_gimbal_lock_and_wrap() -> None:
    t = np.linspace(0, 1, 241)
    truth = np.stack([np.radians(170 + 40 * t), np.radians(60 + 60 * t), np.radians(20 * np.sin(6 * t))], -1)
    q = quat.from_euler(truth, "YXZ")
    e = quat.to_euler(q, "YXZ")
    np.testing.assert_allclose(np.abs(np.sum(quat.from_euler(e, "YXZ") * q, -1)), 1.0, atol=1e-9)
    jumps = np.degrees(np.abs(np.diff(e, axis=0))).max()
    assert jumps < 10.0, jumps  # scipy alone jumps ~171 degrees per frame here
    raw = Rotation.from_quat(q).as_euler("YXZ", suppress_warnings=True)
    assert np.degrees(np.abs(np.diff(raw, axis=0))).max() > 90.0  # the case is a real one


def test_angle_is_accurate_for_tiny_rotations() -> None:
    a = quat.axis_angle("Z", np.array([0.0]))
    b = quat.axis_angle("Z", np.array([1e-7]))
    assert quat.angle(a, b)[0] == pytest.approx(1e-7, rel=1e-6)
    assert quat.angle(a, -b)[0] == pytest.approx(1e-7, rel=1e-6)


def test_make_continuous_removes_sign_flips() -> None:
    q = quat.from_euler(np.stack([np.linspace(0, 3, 40), np.zeros(40), np.zeros(40)], -1), "ZYX")
    flipped = q * np.where(RNG.random(40) < 0.5, -1.0, 1.0)[:, None]
    fixed = quat.make_continuous(flipped)
    assert np.all(np.sum(fixed[1:] * fixed[:-1], -1) > 0)
    np.testing.assert_allclose(np.abs(np.sum(fixed * q, -1)), 1.0)


def _usd_rotations(times: np.ndarray, values: np.ndarray, query: np.ndarray) -> np.ndarray:
    from pxr import Usd, UsdSkel, Vt

    stage = Usd.Stage.CreateInMemory()
    attr = UsdSkel.Animation.Define(stage, "/Anim").CreateRotationsAttr()
    for t, v in zip(times, values, strict=True):
        attr.Set(Vt.QuatfArray.FromNumpy(np.ascontiguousarray(v, dtype=np.float32)), float(t))
    return np.stack([np.asarray(attr.Get(float(t)), dtype=np.float64) for t in query])


def test_rotation_linear_matches_usd_slerp() -> None:
    times = np.array([0.0, 10.0, 13.0, 30.0])
    angles = np.radians([[0, 0, 0], [170, 10, -20], [-60, 80, 30], [300, -40, 5]])
    per_joint = np.stack([quat.from_euler(angles, "ZYX"), quat.from_euler(angles[::-1], "XYZ")], axis=1)
    per_joint[2] *= -1  # a sign flip between keys must not change playback (shortest path)
    query = np.linspace(-2, 32, 69)
    ours = evaluate_keys(Kind.ROTATION, Interpolation.LINEAR, times, per_joint, query)
    usd = _usd_rotations(times, per_joint, query)
    np.testing.assert_allclose(np.abs(np.sum(ours * usd, -1)), 1.0, atol=2e-6)


def test_vector_linear_matches_usd_lerp() -> None:
    from pxr import Usd, UsdSkel, Vt

    stage = Usd.Stage.CreateInMemory()
    attr = UsdSkel.Animation.Define(stage, "/Anim").CreateTranslationsAttr()
    times = np.array([1.0, 4.0, 9.0])
    vals = RNG.normal(size=(3, 2, 3)).astype(np.float32)
    for t, v in zip(times, vals, strict=True):
        attr.Set(Vt.Vec3fArray.FromNumpy(v), float(t))
    query = np.linspace(0, 10, 41)
    usd = np.stack([np.asarray(attr.Get(float(t))) for t in query])
    ours = evaluate_keys(Kind.TRANSLATION, Interpolation.LINEAR, times, vals.astype(np.float64), query)
    np.testing.assert_allclose(ours, usd, atol=1e-6)


def test_step_holds_until_the_next_key() -> None:
    tr = Track("s", 0, Kind.TRANSLATION, [0, 1, 2], [[0, 0, 0], [1, 1, 1], [5, 5, 5]], Interpolation.STEP)
    got = evaluate(tr, np.array([0.0, 0.999, 1.0, 1.5, 2.0, 3.0]))[:, 0]
    np.testing.assert_array_equal(got, [0, 0, 1, 1, 5, 5])


def test_cubicspline_follows_gltf_hermite_with_duration_scaled_tangents() -> None:
    times = np.array([0.0, 2.0])
    v = np.array([[0.0], [1.0]])
    a = np.array([[0.0], [3.0]])  # in-tangents (per second)
    b = np.array([[0.5], [0.0]])  # out-tangents (per second)
    tr = Track("w", 0, Kind.WEIGHTS, times, v, Interpolation.CUBICSPLINE, in_tangents=a, out_tangents=b)
    s = 0.25
    td = 2.0
    want = (2 * s**3 - 3 * s**2 + 1) * 0 + td * (s**3 - 2 * s**2 + s) * 0.5 + (-2 * s**3 + 3 * s**2) * 1
    want += td * (s**3 - s**2) * 3.0
    assert evaluate(tr, np.array([0.5]))[0, 0] == pytest.approx(want)
    assert evaluate(tr, np.array([0.0, 2.0]))[:, 0].tolist() == [0.0, 1.0]


def test_single_key_holds_everywhere() -> None:
    tr = Track("r", 0, Kind.ROTATION, [0.5], [quat.IDENTITY])
    np.testing.assert_array_equal(evaluate(tr, np.array([0.0, 9.0])), [quat.IDENTITY, quat.IDENTITY])
