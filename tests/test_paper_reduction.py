"""Paper method, section 2.3: overlap ("Lap"), fixed frames (Fig. 6) and reduction frames (Fig. 7) ("Del")."""

from __future__ import annotations

import numpy as np

from kfusd.paper.isd import characteristic_frames
from kfusd.paper.overlap import overlap
from kfusd.paper.pipeline import extract
from kfusd.paper.reduction import (
    fixed_frames,
    large_difference_frames,
    local_extrema,
    merge_adjacent,
    reduce_keyframes,
    thin_triples,
)
from kfusd.paper.segmentation import segment


def test_overlap_is_the_union():
    assert overlap([np.array([0, 3, 7]), np.array([3, 5]), np.array([9])]).tolist() == [0, 3, 5, 7, 9]
    assert overlap([]).tolist() == []


def test_full_keyframes_of_a_joint_are_the_union_of_its_graphs():
    t = np.arange(80) / 30.0
    graphs = np.stack([50 * np.sin(3 * t), 20 * np.cos(7 * t + 0.3), 35 * np.sin(1.3 * t) * t], axis=1)
    e = extract(graphs, t)
    union = set().union(*(set(c.tolist()) for c in e.characteristic))
    assert e.full.tolist() == sorted(union)
    assert len(e.full) > max(len(c) for c in e.characteristic)  # the graphs differ, so the union is larger
    assert set(e.reduced.tolist()) >= set(e.fixed.tolist())
    assert len(e.reduced) < len(e.full)


def test_local_extrema_including_plateaus():
    y = np.array([0, 1, 3, 2, 2, 2, 5, 4, 4, 6], dtype=float)
    assert local_extrema(y).tolist() == [2, 3, 6, 7]


def test_local_extrema_are_fixed_and_survive_reduction():
    t = np.arange(60)
    y = 30 * np.sin(2 * np.pi * t / 30 + 0.4)  # two periods: maxima and minima inside
    extrema = local_extrema(y)
    assert len(extrema) == 4
    every = np.arange(60)
    fixed = fixed_frames(y, every)
    assert set(extrema.tolist()) <= set(fixed.tolist())
    kept = reduce_keyframes(every, fixed)
    assert set(extrema.tolist()) <= set(kept.tolist())
    assert len(kept) < 30


def test_spike_fixes_itself_and_both_neighbours():
    y = 0.85 * np.arange(60)
    y[30] += 100.0  # differs from both neighbours by more than 50% of W (~150)
    keys = characteristic_frames(y)
    assert {29, 30, 31} <= set(keys.tolist())
    assert large_difference_frames(y, keys).tolist() == [29, 30, 31]
    assert 29 not in local_extrema(y)  # fixed only by the large-difference rule
    assert 29 in fixed_frames(y, keys)
    assert {29, 30, 31} <= set(extract(y[:, None]).reduced.tolist())


def test_a_step_is_not_a_large_difference_on_both_sides():
    y = np.r_[np.zeros(20), np.full(20, 100.0)]
    assert large_difference_frames(y, np.arange(40)).tolist() == []


def test_large_difference_uses_the_neighbouring_keys():
    y = np.zeros(40)
    y[[0, 39]] = 10.0
    y[20] = 100.0
    assert large_difference_frames(y, np.array([0, 10, 20, 30, 39])).tolist() == [10, 20, 30]


def test_straight_section_ends_are_fixed():
    y = np.r_[np.arange(20) * 5.0, np.full(15, 100.0), 95.0 - np.arange(20) * 5.0]
    seg = segment(y)
    assert {20, 21, 33, 34} <= set(fixed_frames(y, characteristic_frames(y), seg).tolist())


def test_adjacent_characteristic_frames_merge_at_their_centre():
    assert merge_adjacent([0, 5, 6, 10], [0, 10]).tolist() == [0, 5, 10]  # a pair: the lower middle
    assert merge_adjacent([0, 5, 6, 7, 10], [0, 10]).tolist() == [0, 6, 10]
    assert merge_adjacent([0, 5, 6, 7, 8, 10], [0, 10]).tolist() == [0, 6, 10]
    # fixed frames stay and split the runs
    assert merge_adjacent([0, 5, 6, 7, 8, 10], [0, 6, 10]).tolist() == [0, 5, 6, 7, 10]
    assert merge_adjacent([0, 4, 8], [0, 8]).tolist() == [0, 4, 8]  # nothing adjacent


def test_middle_of_three_consecutive_keys_is_removed_unless_fixed():
    assert thin_triples([0, 1, 2], [0, 2]).tolist() == [0, 2]
    assert thin_triples([0, 1, 2], [0, 1, 2]).tolist() == [0, 1, 2]
    assert thin_triples([0, 3, 6, 9, 12], [0, 12]).tolist() == [0, 6, 12]
    assert thin_triples([0, 3, 6, 9, 12], [0, 3, 12]).tolist() == [0, 3, 9, 12]


def test_reduction_adds_no_fixed_frame_that_is_not_a_keyframe():
    assert reduce_keyframes([0, 10, 20], [0, 5, 20]).tolist() == [0, 20]
    assert reduce_keyframes([0, 1, 2, 3, 4, 10], [0, 10]).tolist() == [0, 10]
