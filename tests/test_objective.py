"""The objective seam (kfusd/reduce/objective.py): key count by default, stored bytes with shared time sets."""

from __future__ import annotations

import numpy as np
from builders.rigs import random_chain

from kfusd.model import Clip, Interpolation, Joint, Kind, Skeleton, Storage, Track
from kfusd.reduce import reduce_bounded
from kfusd.reduce.objective import KEY_COUNT, StoredBytes, gltf_bytes, usd_bytes


def _two_samplers(same_times: bool) -> Clip:
    t = np.array([0.0, 0.5, 1.0])
    u = t if same_times else np.array([0.0, 0.4, 1.0])
    rot = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    return Clip(
        "c",
        Skeleton([Joint("a", -1)]),
        [
            Track("r", 0, Kind.ROTATION, t, rot, Interpolation.LINEAR, "r", storage=Storage.INT16_NORM),
            Track("t", 0, Kind.TRANSLATION, u, np.zeros((3, 3)), Interpolation.LINEAR, "t"),
        ],
    )


def test_key_count_is_the_clip_keys() -> None:
    clip = random_chain()
    assert KEY_COUNT.of_clip(clip) == clip.keys


def test_stored_bytes_pay_a_shared_time_set_once() -> None:
    values = 3 * (4 * 2) + 3 * (3 * 4)  # int16 quaternions, float32 translations
    assert gltf_bytes().of_clip(_two_samplers(same_times=True)) == values + 3 * 4
    assert gltf_bytes().of_clip(_two_samplers(same_times=False)) == values + 2 * 3 * 4
    assert usd_bytes().of_clip(_two_samplers(same_times=True)) == values + 2 * 3 * 8
    assert StoredBytes(share_times=False).of_clip(_two_samplers(same_times=True)) == values + 2 * 3 * 4


def test_search_under_the_bytes_objective_keeps_the_bound() -> None:
    clip = random_chain(seed=2, frames=120)
    by_keys = reduce_bounded(clip, max_error_m=0.002)
    by_bytes = reduce_bounded(clip, max_error_m=0.002, objective=gltf_bytes())
    assert by_bytes.error.position_max_m <= 0.002
    assert by_bytes.clip.keys < clip.keys
    # within one group every price falls with the level as the key count does; between groups the bytes
    # objective may share time sets (kfusd/reduce/timesets.py), so it never prices higher than the fewest keys
    assert gltf_bytes().of_clip(by_bytes.clip) <= gltf_bytes().of_clip(by_keys.clip)
