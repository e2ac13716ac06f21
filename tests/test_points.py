"""The error model's point sets (kfusd.points): world metres whatever node scales lie above (issue 13 cause 1),
custom per-joint points with weights, morph weights in metres."""

from __future__ import annotations

import numpy as np
import pytest
from builders.rigs import random_chain, under_armature

from kfusd.metric import ErrorMeter, measure
from kfusd.model import Clip, Joint, Kind, Skeleton, Track
from kfusd.points import PointSet, virtual_points
from kfusd.reduce import reduce_bounded


def _thinned(clip: Clip, step: int = 5) -> Clip:
    keep = np.unique(np.r_[np.arange(0, clip.tracks[0].keys, step), clip.tracks[0].keys - 1])
    return clip.with_tracks([t.subset(keep) for t in clip.tracks])


@pytest.mark.parametrize("distance_m", [0.0, 0.1])
def test_mixamo_scaled_rig_gives_the_unscaled_world_error(distance_m: float) -> None:
    """The skeleton under a 0.01 node with translations x100 plays identically; its measured error must be the
    same world error (at abb0e7d the virtual points shrank to 1 mm: 0.1 m / 100)."""
    plain = random_chain(seed=3)
    scaled = under_armature(plain)
    a = measure(plain, _thinned(plain), virtual_distance_m=distance_m)
    b = measure(scaled, _thinned(scaled), virtual_distance_m=distance_m)
    assert a.position_max_m > 1e-3
    # float32 storage of translations x100 rounds differently: 1e-7 m apart at most
    assert b.position_max_m == pytest.approx(a.position_max_m, abs=1e-7)
    assert [j.max_m for j in b.joints[1:]] == pytest.approx([j.max_m for j in a.joints], abs=1e-7)


def test_mixamo_scaled_rig_reduces_like_the_unscaled_one() -> None:
    """The bounded method sees the same world error on both layouts, so it keeps about the same keys, and the
    scaled rig's verified error holds as measured on the unscaled rig's world positions."""
    plain = random_chain(seed=5, frames=90)
    scaled = under_armature(plain)
    rp = reduce_bounded(plain, max_error_m=0.002)
    rs = reduce_bounded(scaled, max_error_m=0.002)
    assert rs.error.position_max_m <= 0.002 and rp.error.position_max_m <= 0.002
    # the scaled rig's result, carried back to the plain layout, is within the bound there too
    back = plain.with_tracks(
        [
            Track(t.id, t.joint - 1, t.kind, t.times, t.values * (0.01 if t.kind == Kind.TRANSLATION else 1.0))
            for t in rs.clip.tracks
        ]
    )
    assert measure(plain, back).position_max_m <= 0.002 * (1 + 1e-6)
    assert abs(rs.clip.keys - rp.clip.keys) <= 0.1 * rp.clip.keys


def test_default_point_set_is_joints_and_virtual_points() -> None:
    clip = random_chain(seed=1)
    meter = ErrorMeter(clip, virtual_distance_m=0.1)
    assert meter.points.label == "joints"
    assert [p.tolist() for p in meter.points.local[:1]] == [[[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]]]
    # an explicit equal point set measures the same
    explicit = ErrorMeter(clip, points=virtual_points(np.full((len(clip.skeleton), 3), 0.1)))
    reduced = _thinned(clip)
    assert explicit.measure(reduced).position_max_m == meter.measure(reduced).position_max_m


def test_custom_points_and_weights_are_measured_in_world_metres() -> None:
    """One joint rotating 90 degrees about Z under a 0.5-scaled parent: a point 1 unit along local X is 0.5 m
    out in the world, so holding the rotation moves it sqrt(2) * 0.5 m; weight 0.5 halves that."""
    skel = Skeleton([Joint("p", -1, scale=np.full(3, 0.5)), Joint("c", 0)])
    times = np.array([0.0, 1.0])
    q = np.array([[0, 0, 0, 1.0], [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]])
    original = Clip("c", skel, [Track("r", 1, Kind.ROTATION, times, q)])
    held = original.with_tracks([original.tracks[0].subset([0])])
    pts = PointSet([np.zeros((1, 3)), np.array([[1.0, 0, 0], [2.0, 0, 0]])], [np.ones(1), np.array([1.0, 0.25])])
    err = ErrorMeter(original, points=pts).measure(held)
    assert err.position_max_m == pytest.approx(0.5 * np.sqrt(2), rel=1e-9)
    pts = PointSet([np.zeros((1, 3)), np.array([[1.0, 0, 0]])], [np.ones(1), np.array([0.5])])
    assert ErrorMeter(original, points=pts).measure(held).position_max_m == pytest.approx(0.25 * np.sqrt(2))


def test_morph_weights_in_metres() -> None:
    skel = Skeleton([Joint("mesh", -1)])
    times = np.array([0.0, 0.5, 1.0])
    w = np.array([[0.0, 0.0], [0.4, 0.1], [0.0, 0.0]])
    original = Clip("m", skel, [Track("w", -1, Kind.WEIGHTS, times, w)])
    reduced = original.with_tracks([original.tracks[0].subset([0, 2])])
    pts = PointSet([np.zeros((1, 3))], [np.ones(1)], morph_scale_m={"w": np.array([0.01, 0.5])})
    metres = ErrorMeter(original, points=pts).morph_errors_m(reduced)
    assert metres["w"].max() == pytest.approx(max(0.4 * 0.01, 0.1 * 0.5))


def test_point_set_checks_shapes() -> None:
    with pytest.raises(ValueError, match="weights"):
        PointSet([np.zeros((2, 3))], [np.ones(3)])
    with pytest.raises(ValueError, match="point set of 1 joints"):
        ErrorMeter(random_chain(), points=PointSet([np.zeros((1, 3))], [np.ones(1)]))
