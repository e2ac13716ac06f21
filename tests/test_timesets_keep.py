"""``--keep F`` is a whole-file budget (issue 17.5): round(F x all keys) keys in the output, spread over the groups
to minimize the largest error, never worse than issue 5's per-group rule (``round(F * N)`` in every moving group,
while still channels keep one key and their share is lost)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from builders.rigs import random_chain

from kfusd.io import open_document
from kfusd.metric import ErrorMeter
from kfusd.model import Clip, Kind, Track
from kfusd.options import DEFAULT_MAX_ERROR_M, DEFAULT_MAX_WEIGHT_ERROR
from kfusd.reduce import reduce_bounded
from kfusd.reduce.budget import hierarchy_budget, track_tolerances
from kfusd.reduce.build import Builder
from kfusd.reduce.groups import prepare_groups
from kfusd.reduce.keep import budget_planner, per_group_selection
from kfusd.reduce.planner import Planner

SAMPLES = Path(__file__).resolve().parents[1] / "samples"


def per_group_error(clip: Clip, keep: float) -> tuple[int, float]:
    """Keys and world error (m) of issue 5's rule, the reference (the same pipeline as budget mode)."""
    meter = ErrorMeter(clip)
    tolerances = track_tolerances(
        clip,
        hierarchy_budget(meter, clip),
        max_error_m=DEFAULT_MAX_ERROR_M,
        max_rotation_deg=None,
        max_weight_error=DEFAULT_MAX_WEIGHT_ERROR,
        scale_weights=True,
    )
    groups = prepare_groups(clip, tolerances, meter.times)
    reduced = Builder(clip, groups, False)(per_group_selection(budget_planner(Planner, groups, keep, 1024), keep))
    return reduced.keys, meter.measure(reduced).position_max_m


@pytest.fixture(scope="module")
def rig() -> Clip:
    """A 6-joint chain at 30 fps (150 frames) with a quiet joint and a constant unit scale track on every joint
    (as most exporters write them)."""
    clip = random_chain(seed=4, joints=6, frames=150)
    tracks = list(clip.tracks)
    quiet = tracks[3]
    angle = 0.01 * np.sin(quiet.times * 2.0)
    tracks[3] = quiet.with_keys(quiet.times, np.stack([0 * angle, np.sin(angle / 2), 0 * angle, np.cos(angle / 2)], 1))
    n = len(quiet.times)
    tracks += [Track(f"s{j}", j, Kind.SCALE, quiet.times, np.ones((n, 3))) for j in range(6)]
    return clip.with_tracks(tracks)


@pytest.mark.parametrize("keep", [0.1, 0.25])
def test_keep_holds_the_asked_share_of_all_keys_with_no_larger_error(rig: Clip, keep: float) -> None:
    result = reduce_bounded(rig, keep=keep)
    assert result.clip.keys == round(keep * rig.keys)  # one key time of a glTF sampler is one key: exact
    assert all(result.clip.track(f"s{j}").keys == 1 for j in range(6))  # still channels keep the minimum
    # the quiet joint gives its share to the busy ones
    assert result.clip.track("r3").keys < result.clip.track("r1").keys
    keys, error = per_group_error(rig, keep)
    assert keys < result.clip.keys
    assert result.error.position_max_m <= error
    assert ErrorMeter(rig).measure(result.clip).position_max_m == pytest.approx(result.error.position_max_m)


def test_keep_on_a_cmu_walk_is_a_whole_file_budget() -> None:
    """The first 240 frames of CMU 131_01 (start of a walk; 31 joints, samples/README.md): issue 5's per-group
    rule kept 1736 of 7680 keys at --keep 0.3."""
    clip = open_document(SAMPLES / "cmu_131_01_short.bvh").animations.clips[0]
    result = reduce_bounded(clip, keep=0.25)
    assert result.clip.keys == round(0.25 * clip.keys)
    assert result.error.position_max_m <= per_group_error(clip, 0.25)[1]
