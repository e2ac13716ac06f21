"""Constant unit scale tracks keep a rig rigid (issue 17.2): a scale that is 1 at every key is not a scaled rig,
so the metric keeps its quaternion kinematics and its screen, and measures the same errors as without them."""

from __future__ import annotations

import numpy as np
import pytest

from kfusd.metric import ErrorMeter
from kfusd.model import Clip, Joint, Kind, Skeleton, Track


def _clip(scale_values: float | None) -> Clip:
    n = 60
    t = np.arange(n) / 30.0
    joints = [Joint("root", -1), Joint("arm", 0, translation=np.array([0.0, 0.3, 0.0]))]
    tracks = []
    for j in range(2):
        ang = 0.5 * np.sin(2.0 * t + j)
        q = np.stack([np.sin(ang / 2), 0 * t, 0 * t, np.cos(ang / 2)], axis=1)
        tracks.append(Track(f"{j}.r", j, Kind.ROTATION, t, q))
        if scale_values is not None:
            tracks.append(Track(f"{j}.s", j, Kind.SCALE, t, np.full((n, 3), scale_values)))
    return Clip("c", Skeleton(joints), tracks, frame_rate=30.0)


def _reduced(clip: Clip) -> Clip:
    """Every other key of the rotations (a real error), scale tracks as they are."""
    return clip.with_tracks(
        [tr.subset(np.arange(0, tr.keys, 2)) if tr.kind == Kind.ROTATION else tr for tr in clip.tracks]
    )


def test_unit_scale_tracks_keep_the_rigid_screen() -> None:
    meter = ErrorMeter(_clip(1.0))
    assert meter.rigid
    reduced = _reduced(_clip(1.0))
    screened = meter.screen(reduced, meter.values(reduced), 1e-3)
    assert screened is not None


def test_unit_scale_tracks_measure_what_the_rig_without_them_measures() -> None:
    with_scale, without = _clip(1.0), _clip(None)
    got = ErrorMeter(with_scale).point_errors(_reduced(with_scale))[0]
    ref = ErrorMeter(without).point_errors(_reduced(without))[0]
    assert got.max() > 1e-4  # the reduction is measurably off
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15)


def test_a_scale_other_than_one_is_a_scaled_rig() -> None:
    assert not ErrorMeter(_clip(1.5)).rigid


def test_a_reduced_clip_with_real_scales_is_measured_with_them() -> None:
    """The original is rigid; a version of it that scales a joint is measured with that scale (no screen)."""
    original = _clip(1.0)
    meter = ErrorMeter(original)
    scaled = original.with_tracks(
        [tr.with_keys(tr.times, np.full_like(tr.values, 1.1)) if tr.id == "0.s" else tr for tr in original.tracks]
    )
    assert meter.screen(scaled, meter.values(scaled), 1e-3) is None
    origin = meter.point_errors(scaled)[1]
    # the arm's origin sits 0.3 m from the root: a 10% scale moves it 3 cm
    assert origin[:, 1].max() == pytest.approx(0.03, rel=1e-6)
