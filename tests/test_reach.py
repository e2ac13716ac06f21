"""The reach scan seam (kfusd/reduce/reach.py): the fast scan equals the exact reference wherever it tests every
span densely (groups of at most DENSE_SPAN + 1 keys), on random clips of every interpolation and kind."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from kfusd import quat
from kfusd.model import Clip, Interpolation, Joint, Kind, Skeleton, Track
from kfusd.reduce import reach
from kfusd.reduce.edges import Tolerance
from kfusd.reduce.groups import prepare_groups
from kfusd.reduce.planner import multiplier_grid


def _clip(seed: int, n: int, interpolation: Interpolation) -> Clip:
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.02, 0.06, n))
    walk = np.cumsum(rng.normal(scale=0.08, size=(n, 3)), axis=0)
    rot = quat.make_continuous(quat.normalize(np.concatenate([0.3 * walk, np.ones((n, 1))], axis=1)))
    weights = np.abs(np.sin(walk[:, :2]))
    cubic = interpolation == Interpolation.CUBICSPLINE

    def track(tid: str, joint: int, kind: Kind, values: np.ndarray, group: str) -> Track:
        slope = np.gradient(values, times, axis=0) if cubic else None
        return Track(tid, joint, kind, times, values, interpolation, group, slope, slope)

    tracks = [track("r", 0, Kind.ROTATION, rot, "g"), track("t", 0, Kind.TRANSLATION, walk, "h")]
    tracks.append(track("w", -1, Kind.WEIGHTS, weights, "w"))
    return Clip("c", Skeleton([Joint("a", -1)]), tracks)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(3, reach.DENSE_SPAN + 1),
    interpolation=st.sampled_from(list(Interpolation)),
    max_span=st.sampled_from([4, 9, reach.DEFAULT_MAX_SPAN]),
)
def test_fast_reach_equals_the_exact_reference(seed: int, n: int, interpolation: Interpolation, max_span: int) -> None:
    clip = _clip(seed, n, interpolation)
    tolerances = {"r": Tolerance(0.01), "t": Tolerance(0.02), "w": Tolerance(0.01)}
    levels = multiplier_grid(-16, 24)
    for group in prepare_groups(clip, tolerances, clip.sample_times()):
        fast = reach.compute_reach([group], levels, max_span)[0]
        exact = reach.exact_reach(group, levels, max_span)
        assert fast.dtype == exact.dtype
        np.testing.assert_array_equal(fast, exact)


def test_resumed_reach_equals_one_scan() -> None:
    """The planner extends levels with ``start`` (the reach at the highest level computed so far): the resumed
    scan gives the one-call scan's answer, here on a group longer than DENSE_SPAN (probed spans included)."""
    clip = _clip(3, 400, Interpolation.LINEAR)
    tolerances = {"r": Tolerance(0.2), "t": Tolerance(0.5), "w": Tolerance(0.3)}
    levels = multiplier_grid(-8, 16)
    groups = prepare_groups(clip, tolerances, clip.sample_times())  # the rotation group: spans up to ~60 keys
    whole = reach.compute_reach(groups[:1], levels)
    low = reach.compute_reach(groups[:1], levels[:10])
    high = reach.compute_reach(groups[:1], levels[10:], start=low[:, 9])
    np.testing.assert_array_equal(np.concatenate([low, high], axis=1), whole)
    assert whole[whole < np.iinfo(whole.dtype).max].max() > reach.DENSE_SPAN  # long spans were probed
