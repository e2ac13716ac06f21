"""Paper method, section 2.2: straight-line sections (amplitude width under 1/100 of the graph's), 2 + 2 end points."""

from __future__ import annotations

import numpy as np
import pytest

from kfusd.paper.isd import characteristic_frames
from kfusd.paper.reconstruct import reconstruct
from kfusd.paper.segmentation import flat_reach, segment


def ramp_flat_ramp() -> np.ndarray:
    """0..95 in steps of 5 (frames 0-19), 15 frames at 100 +- 0.3 (20-34), 95..0 (35-54). W = 100.3."""
    up = np.arange(20) * 5.0
    flat = 100.0 + 0.3 * np.sin(np.arange(15) * 1.7)
    return np.concatenate([up, flat, up[::-1]])


def test_flat_stretch_is_one_straight_section_with_two_end_points_each_side():
    y = ramp_flat_ramp()
    seg = segment(y)
    assert seg.amplitude_width == pytest.approx(np.ptp(y))
    assert seg.tolerance == pytest.approx(np.ptp(y) / 100)
    assert seg.straight.tolist() == [[20, 34]]
    assert seg.end_points.tolist() == [20, 21, 33, 34]
    assert seg.curved.tolist() == [[0, 20], [34, 54]]
    # replaced by a horizontal line at the mid-range level; the curved parts are untouched
    level = 0.5 * (y[20:35].max() + y[20:35].min())
    assert np.all(seg.flattened[20:35] == level)
    assert np.array_equal(seg.flattened[:20], y[:20]) and np.array_equal(seg.flattened[35:], y[35:])


def test_isd_keeps_the_end_pairs_and_drops_the_inside_and_the_spline_stays_straight():
    y = ramp_flat_ramp()
    seg = segment(y)
    keys = characteristic_frames(y, segmentation=seg)
    assert {20, 21, 33, 34} <= set(keys.tolist())
    assert not set(range(22, 33)) & set(keys.tolist())
    inside = slice(21, 34)
    pairs = reconstruct(seg.flattened, keys)
    assert np.abs(pairs[inside] - seg.flattened[inside]).max() < seg.tolerance
    # Fig. 4: with a single point at each end the natural spline bends inside the section
    single = np.setdiff1d(keys, [21, 33])
    bent = reconstruct(seg.flattened, single)
    assert np.abs(bent[inside] - seg.flattened[inside]).max() > 10 * seg.tolerance


def test_minimum_length_five_frames():
    def graph(flat_frames: int) -> np.ndarray:
        return np.concatenate([[0.0, 100.0, 0.0, 100.0], np.full(flat_frames, 50.0), [0.0, 100.0, 0.0, 100.0]])

    assert len(segment(graph(4)).straight) == 0
    assert segment(graph(5)).straight.tolist() == [[4, 8]]


def test_under_one_hundredth_is_strict():
    def graph(wiggle: float) -> np.ndarray:
        return np.concatenate([[0.0, 100.0, 0.0], np.tile([50.0, 50.0 + wiggle], 5), [100.0, 0.0, 100.0]])

    assert len(segment(graph(1.0)).straight) == 0  # width exactly W/100 = 1.0: not under it
    assert segment(graph(0.99)).straight.tolist() == [[3, 12]]


def test_constant_graph_is_one_straight_section():
    seg = segment(np.full(30, 12.5))
    assert seg.amplitude_width == 0.0
    assert seg.straight.tolist() == [[0, 29]]
    assert seg.end_points.tolist() == [0, 1, 28, 29]
    assert characteristic_frames(np.full(30, 12.5)).tolist() == [0, 1, 28, 29]


def test_sections_never_overlap_and_each_is_flat_and_right_maximal():
    rng = np.random.default_rng(7)
    y = np.round(np.cumsum(rng.normal(size=400)), 0)  # a walk with plateaus
    seg = segment(y)
    assert len(seg.straight) > 5
    assert np.all(seg.straight[1:, 0] > seg.straight[:-1, 1])
    for a, b in seg.straight:
        assert b - a + 1 >= 5
        assert np.ptp(y[a : b + 1]) < seg.tolerance or np.ptp(y[a : b + 1]) == 0
        if b + 1 < len(y):
            wider = np.ptp(y[a : b + 2])
            assert not (wider < seg.tolerance or wider == 0)


def test_flat_reach_matches_brute_force():
    rng = np.random.default_rng(3)
    for trial in range(5):
        y = np.round(np.cumsum(rng.normal(size=90)) * 2, 0) / 2
        tol = [0.6, 1.0, 2.5, 4.0, 0.0][trial]
        reach = flat_reach(y, tol)
        for i in range(len(y)):
            e = i
            while e + 1 < len(y) and (np.ptp(y[i : e + 2]) < tol or np.ptp(y[i : e + 2]) == 0):
                e += 1
            assert reach[i] == e, (trial, i)
