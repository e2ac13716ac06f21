"""The error-bounded reducer: the verified bound, key-sharing groups, budget mode, format rules, optimality."""

from __future__ import annotations

import numpy as np
import pytest
from builders.clips import make_clip
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kfusd import quat
from kfusd.interpolate import evaluate
from kfusd.metric import measure
from kfusd.model import Clip, Interpolation, Joint, Kind, Skeleton, Track
from kfusd.reduce import reduce_bounded
from kfusd.reduce.edges import MAX_SEGMENT_DEG, Tolerance
from kfusd.reduce.groups import prepare_groups
from kfusd.reduce.optimal import optimal_keys, reduce_optimal
from kfusd.reduce.planner import Planner, multiplier_grid

# ---- random clips ------------------------------------------------------------------------------------------


def check_structure(original: Clip, reduced: Clip) -> None:
    """Same tracks, groups share key times, keys are original times, the clip's time range is kept."""
    assert [t.id for t in reduced.tracks] == [t.id for t in original.tracks]
    for a, b in zip(original.tracks, reduced.tracks, strict=True):
        assert (a.joint, a.kind, a.interpolation, a.group, a.storage) == (
            b.joint,
            b.kind,
            b.interpolation,
            b.group,
            b.storage,
        )
        assert 1 <= b.keys <= a.keys
        assert np.all(np.isin(b.times, a.times))
        if b.interpolation == Interpolation.CUBICSPLINE and a.keys >= 2:
            assert b.keys >= 2
    for tracks in reduced.groups().values():
        for t in tracks[1:]:
            assert np.array_equal(t.times, tracks[0].times)
    assert min(t.times[0] for t in reduced.tracks) == min(t.times[0] for t in original.tracks)
    assert max(t.times[-1] for t in reduced.tracks) == max(t.times[-1] for t in original.tracks)


# ---- the bound -----------------------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10**6),
    max_error_m=st.sampled_from([1e-4, 1e-3, 5e-3, 2e-2]),
    virtual_distance_m=st.sampled_from([0.0, 0.05, 0.1]),
    max_rotation_deg=st.sampled_from([None, None, 0.5, 5.0]),
    refit=st.booleans(),
)
def test_verified_bound_holds_at_every_sample_time(
    seed: int, max_error_m: float, virtual_distance_m: float, max_rotation_deg: float | None, refit: bool
) -> None:
    clip = make_clip(seed)
    result = reduce_bounded(
        clip,
        max_error_m=max_error_m,
        virtual_distance_m=virtual_distance_m,
        max_rotation_deg=max_rotation_deg,
        refit=refit,
    )
    check_structure(clip, result.clip)
    again = measure(clip, result.clip, virtual_distance_m=virtual_distance_m)  # independent re-measurement
    assert result.bound_met
    assert again.position_max_m <= max_error_m
    assert again.weights_max <= 0.001
    if max_rotation_deg is not None:
        assert again.rotation_max_deg <= max_rotation_deg
    assert again.position_max_m == pytest.approx(result.error.position_max_m, abs=1e-12)
    assert result.iterations >= 1 and result.clip.keys <= clip.keys


def test_bound_holds_between_keys_on_a_long_chain() -> None:
    """A 6-joint chain with 1 m bones: errors compound down the chain and the tip is 6 m out."""
    rng = np.random.default_rng(7)
    n = 200
    times = np.arange(n) / 60.0
    joints = [Joint("root", -1)] + [Joint(f"b{j}", j - 1, translation=np.array([1.0, 0, 0])) for j in range(1, 7)]
    tracks = [
        Track(
            f"b{j}/rotation",
            j,
            Kind.ROTATION,
            times,
            quat.from_euler(np.cumsum(rng.normal(scale=0.01, size=(n, 3)), axis=0) + np.sin(times)[:, None], "XYZ"),
        )
        for j in range(7)
    ]
    clip = Clip("chain", Skeleton(joints), tracks)
    result = reduce_bounded(clip, max_error_m=0.002)
    err = measure(clip, result.clip)
    assert err.position_max_m <= 0.002
    assert result.clip.keys < clip.keys
    # the default (1 mm) is stricter and keeps more
    assert reduce_bounded(clip).clip.keys > result.clip.keys


def test_storage_floor_below_the_bound_keeps_every_key_and_says_so() -> None:
    """float32 cannot hold these translations to 1 nm: nothing can meet the bound, so the repair ends with
    every key kept and the result reports the bound as not met."""
    times = np.arange(20) / 30.0
    values = (
        1000.0 + np.linspace(0, 1, 20)[:, None] * np.array([[1.0, 2.0, 3.0]]) + 1e-5 * np.sin(np.arange(20))[:, None]
    )
    clip = Clip("far", Skeleton([Joint("a", -1)]), [Track("t", 0, Kind.TRANSLATION, times, values)])
    result = reduce_bounded(clip, max_error_m=1e-9)
    assert not result.bound_met
    assert result.clip.keys == clip.keys
    assert result.error.position_max_m > 1e-9
    assert result.multiplier is None


# ---- groups, budget mode, format rules -------------------------------------------------------------------


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6), keep=st.sampled_from([0.05, 0.2, 0.37, 0.5, 0.9, 1.0]))
def test_budget_mode_keeps_the_asked_share_of_the_whole_file(seed: int, keep: float) -> None:
    """round(keep * all keys) in all, to within one key time of a group (issue 17.5); a group that does not move
    keeps the format minimum and its share goes to the others."""
    clip = make_clip(seed)
    if seed % 3 == 0:  # and a track that does not move
        n = clip.tracks[0].keys
        still = Track("still", 0, Kind.SCALE, clip.tracks[0].times, np.ones((n, 3)))
        clip = clip.with_tracks([*clip.tracks, still]) if all(t.kind != Kind.SCALE for t in clip.tracks) else clip
    result = reduce_bounded(clip, keep=keep)
    check_structure(clip, result.clip)
    floor = ceiling = widest = 0
    for tracks in clip.groups().values():
        n, width = tracks[0].keys, len(tracks)
        minimum = 2 if any(t.interpolation == Interpolation.CUBICSPLINE for t in tracks) and n >= 2 else 1
        moves = not all(np.all(t.values == t.values[0]) for t in tracks)
        floor += minimum * width
        ceiling += (n if moves else minimum) * width
        if moves and n > minimum:
            widest = max(widest, width)
        got = {result.clip.track(t.id).keys for t in tracks}
        assert len(got) == 1
        if not moves:
            assert got.pop() <= 2  # the format minimum (or the 2nd key that keeps the clip's range)
    want = min(max(int(np.floor(keep * clip.keys + 0.5)), floor), ceiling)
    # below by less than one key time of a group; above only by the key that keeps a collapsed clip's range
    assert want - max(widest, 1) < result.clip.keys <= want + max(len(t) for t in clip.groups().values())
    if result.clip.keys > want:
        assert all(t.keys <= 2 for t in result.clip.tracks)
    assert measure(clip, result.clip).position_max_m == pytest.approx(result.error.position_max_m, abs=1e-12)


def test_budget_mode_error_falls_as_the_budget_grows() -> None:
    clip = make_clip(11, frames=120, usd_groups=False)
    errors = [reduce_bounded(clip, keep=k).error.position_max_m for k in (0.1, 0.3, 0.6)]
    assert errors[0] > errors[1] > errors[2]
    assert reduce_bounded(clip, keep=1.0).error.position_max_m < 1e-6


def test_groups_share_key_times_chosen_for_every_member() -> None:
    """Two joints in one group: one moves early, the other late; the shared times serve both."""
    n = 60
    times = np.arange(n) / 30.0
    ramp = np.clip(np.arange(n) - 10, 0, 10) / 10.0  # moves in frames 10-20
    late = np.clip(np.arange(n) - 40, 0, 10) / 10.0  # moves in frames 40-50
    joints = [Joint("a", -1), Joint("b", -1)]
    tracks = [
        Track("a/r", 0, Kind.ROTATION, times, quat.axis_angle("Y", np.sin(np.pi * ramp) ** 2), group="rot"),
        Track("b/r", 1, Kind.ROTATION, times, quat.axis_angle("X", np.sin(np.pi * late) ** 2), group="rot"),
    ]
    clip = Clip("g", Skeleton(joints), tracks)
    together = reduce_bounded(clip)
    alone = reduce_bounded(clip.with_tracks([t.with_keys(t.times, t.values) for t in tracks]))
    a, b = together.clip.tracks
    assert np.array_equal(a.times, b.times)
    assert measure(clip, together.clip).position_max_m <= 0.001
    # the shared set holds both curves' keys: early times for a, late times for b
    assert np.any(a.times < 20 / 30.0) and np.any(a.times > 40 / 30.0)
    assert together.clip.keys >= alone.clip.keys


def test_constant_tracks_collapse_to_the_format_minimum() -> None:
    n = 30
    times = np.arange(n) / 30.0
    q = np.tile(quat.axis_angle("Z", 0.3), (n, 1))
    t = np.tile([0.0, 1.0, 0.0], (n, 1))
    tracks = [
        Track("r", 0, Kind.ROTATION, times, q),
        Track("t", 0, Kind.TRANSLATION, times, t, Interpolation.STEP),
        Track(
            "c",
            0,
            Kind.SCALE,
            times,
            np.ones((n, 3)),
            Interpolation.CUBICSPLINE,
            in_tangents=np.zeros((n, 3)),
            out_tangents=np.zeros((n, 3)),
        ),
        Track("w", -1, Kind.WEIGHTS, times, np.full((n, 2), 0.25)),
    ]
    clip = Clip("still", Skeleton([Joint("a", -1)]), tracks)
    out = reduce_bounded(clip).clip
    assert {t.id: t.keys for t in out.tracks} == {"r": 1, "t": 1, "c": 2, "w": 1}
    assert out.track("c").times.tolist() == [0.0, times[-1]]  # the cubic minimum keeps the clip's range
    assert measure(clip, out).position_max_m < 1e-6


def test_when_everything_collapses_the_clip_keeps_its_time_range() -> None:
    times = np.arange(10) / 24.0 + 0.5
    clip = Clip(
        "still",
        Skeleton([Joint("a", -1)]),
        [
            Track("r", 0, Kind.ROTATION, times, np.tile(quat.IDENTITY, (10, 1))),
            Track("w", -1, Kind.WEIGHTS, times, np.zeros((10, 1))),
        ],
    )
    out = reduce_bounded(clip).clip
    assert min(t.times[0] for t in out.tracks) == 0.5
    assert max(t.times[-1] for t in out.tracks) == times[-1]
    assert out.keys == 3  # one track holds both ends, the other one key


def test_moving_tracks_keep_first_and_last_keys() -> None:
    clip = make_clip(3, frames=50, usd_groups=False)
    out = reduce_bounded(clip, max_error_m=0.05).clip
    for a, b in zip(clip.tracks, out.tracks, strict=True):
        if b.keys > 1 and b.interpolation != Interpolation.CUBICSPLINE:
            assert b.times[0] == a.times[0] and b.times[-1] == a.times[-1]


def test_a_full_spin_never_keeps_a_segment_of_180_degrees_or_more() -> None:
    """360 degrees about Y in 30 frames: shortest-path slerp cannot play a segment over which the original
    turns 180 degrees or more, so no kept segment spans MAX_SEGMENT_DEG of the original's turn -- even at a
    tolerance so large that one constant key would do."""
    n = 30
    times = np.arange(n) / 30.0
    angles = np.linspace(0, 2 * np.pi, n)
    q = quat.make_continuous(quat.axis_angle("Y", angles))
    clip = Clip("spin", Skeleton([Joint("a", -1)]), [Track("r", 0, Kind.ROTATION, times, q)])

    def spans_ok(track: Track) -> bool:
        idx = np.searchsorted(times, track.times)
        return bool(np.all(np.degrees(np.diff(angles[idx])) < MAX_SEGMENT_DEG))

    for tol in (0.001, 0.05, 0.19):  # 0.19 m: nearly the whole 0.2 m chord of the 0.1 m virtual points
        result = reduce_bounded(clip, max_error_m=tol, virtual_distance_m=0.1)
        out = result.clip.track("r")
        assert out.keys >= 3 and spans_ok(out)
        assert result.error.position_max_m <= tol
    big = reduce_bounded(clip, max_error_m=10.0).clip.track("r")
    constant = bool(np.all(big.values == big.values[0]))  # collapsed (the 2nd key only keeps the clip's range)
    assert constant or spans_ok(big)
    assert spans_ok(reduce_bounded(clip, keep=0.2).clip.track("r"))  # 6 keys: 72 degrees a segment


def test_step_tracks_keep_every_change() -> None:
    rng = np.random.default_rng(2)
    n = 80
    times = np.arange(n) / 30.0
    levels = np.cumsum(rng.random(n) < 0.1)[:, None] * np.array([[0.5, 0.0, 0.0]])
    levels = levels + 1e-6 * rng.normal(size=(n, 3))  # jitter far below the bound
    clip = Clip(
        "step", Skeleton([Joint("a", -1)]), [Track("t", 0, Kind.TRANSLATION, times, levels, Interpolation.STEP)]
    )
    out = reduce_bounded(clip).clip.track("t")
    changes = int(np.sum(np.abs(np.diff(levels[:, 0])) > 0.1))
    assert out.keys <= changes + 2  # one key per hold (plus the ends)
    assert np.abs(evaluate(out, times) - levels).max() <= 0.001


def test_cubic_tracks_play_with_their_stored_tangents() -> None:
    n = 40
    times = np.arange(n) / 20.0
    v = np.stack([np.sin(times), np.cos(times), times], -1)
    d = np.stack([np.cos(times), -np.sin(times), np.ones(n)], -1)
    clip = Clip(
        "cubic",
        Skeleton([Joint("a", -1)]),
        [Track("t", 0, Kind.TRANSLATION, times, v, Interpolation.CUBICSPLINE, in_tangents=d, out_tangents=d)],
    )
    result = reduce_bounded(clip, max_error_m=0.0005)
    out = result.clip.track("t")
    assert out.keys < 12  # exact tangents: Hermite reproduces sin/cos from a few keys
    assert measure(clip, result.clip).position_max_m <= 0.0005


# ---- near-optimal --------------------------------------------------------------------------------------------


def test_fast_selection_is_within_5_percent_of_the_exact_minimum() -> None:
    """Same groups, same per-track tolerances, same levels: the fast per-group selection against the exact
    shortest path over every edge (kfusd.reduce.optimal)."""
    fast_total = exact_total = 0
    for seed in range(40):
        clip = make_clip(1000 + seed, frames=int(np.random.default_rng(seed).integers(8, 36)))
        times = clip.sample_times()
        rng = np.random.default_rng(seed)
        tol = {t.id: Tolerance(float(rng.uniform(0.003, 0.05))) for t in clip.tracks}
        groups = prepare_groups(clip, tol, times)
        levels = multiplier_grid(-16, 24)
        planner = Planner(groups, levels, 1024)
        for gi, g in enumerate(groups):
            for li in (0, 8, 16, 24):
                f = planner.keys(gi, li)
                o = optimal_keys(g, float(levels[li]))
                nf = g.min_keys if f is None else len(f)
                no = g.min_keys if o is None else len(o)
                assert nf >= no
                fast_total += nf
                exact_total += no
    assert fast_total <= 1.05 * exact_total


def test_fast_reducer_is_within_5_percent_of_the_exact_reference_end_to_end() -> None:
    fast = exact = 0
    for seed in range(8):
        clip = make_clip(2000 + seed, frames=30)
        a = reduce_bounded(clip)
        b = reduce_optimal(clip)
        assert b.error.position_max_m <= 0.001 and a.error.position_max_m <= 0.001
        fast += a.clip.keys
        exact += b.clip.keys
    assert fast <= 1.05 * exact


def test_arguments_are_checked() -> None:
    clip = make_clip(1)
    with pytest.raises(ValueError):
        reduce_bounded(clip, max_error_m=0)
    with pytest.raises(ValueError):
        reduce_bounded(clip, keep=1.5)
    with pytest.raises(ValueError):
        reduce_bounded(clip, max_rotation_deg=-1)


def test_refit_keeps_key_times_pins_the_ends_and_subset_mode_keeps_original_values() -> None:
    clip = make_clip(21, frames=90, usd_groups=False)
    fitted = reduce_bounded(clip, max_error_m=0.005, refit=True)
    subset = reduce_bounded(clip, max_error_m=0.005)
    assert measure(clip, fitted.clip).position_max_m <= 0.005
    moved = 0
    for a, b, c in zip(clip.tracks, fitted.clip.tracks, subset.clip.tracks, strict=True):
        idx = np.searchsorted(a.times, c.times)
        assert np.array_equal(a.times[idx], c.times)
        if c.kind == Kind.ROTATION and c.interpolation != Interpolation.CUBICSPLINE:
            orig = a.values[idx]  # sign-continuous copy of the original keys
            assert np.all(np.all(c.values == orig, axis=1) | np.all(c.values == -orig, axis=1))
        elif c.keys > 1:
            assert np.array_equal(a.values[idx], c.values)
        if b.keys > 1 and b.interpolation != Interpolation.STEP and not np.all(b.values == b.values[0]):
            jdx = np.searchsorted(a.times, b.times)
            ends = a.values[jdx[[0, -1]]]
            if b.kind == Kind.ROTATION:
                ends = quat.normalize(ends)
            assert np.allclose(
                np.abs(np.sum(b.values[[0, -1]] * ends, axis=1)) if b.kind == Kind.ROTATION else b.values[[0, -1]],
                1.0 if b.kind == Kind.ROTATION else ends,
                atol=1e-9,
            )
            moved += int(not np.allclose(b.values, a.values[jdx]))
    assert moved > 0  # refit moved some interior keys


def test_long_spans_are_probed_and_every_kept_edge_checks_out_exactly() -> None:
    """A slow drift over 600 frames reaches far beyond DENSE_SPAN: spans there are only probed, so each kept
    long edge must be re-verified (and replaced if it fails)."""
    from kfusd.reduce.edges import edge_costs
    from kfusd.reduce.reach import DENSE_SPAN

    n = 600
    times = np.arange(n) / 60.0
    rng = np.random.default_rng(4)
    drift = np.stack([np.sin(times * 0.3), 0.2 * np.cos(times * 0.7), times * 0.01], -1)
    drift += 0.0002 * np.cumsum(rng.normal(size=(n, 3)), axis=0) / np.sqrt(n)
    clip = Clip("slow", Skeleton([Joint("a", -1)]), [Track("t", 0, Kind.TRANSLATION, times, drift)])
    groups = prepare_groups(clip, {"t": Tolerance(0.001)}, clip.sample_times())
    levels = multiplier_grid(-16, 40)
    planner = Planner(groups, levels, 1024)
    long_seen = False
    for li in (8, 16, 24, 32, 40):
        keys = planner.keys(0, li)
        if keys is None:
            continue
        long_seen |= bool(np.any(np.diff(keys) > DENSE_SPAN))
        costs = edge_costs(groups[0], keys[:-1], keys[1:])
        assert np.all(costs <= levels[li])
    assert long_seen
    result = reduce_bounded(clip)
    assert measure(clip, result.clip).position_max_m <= 0.001


def test_degenerate_clips() -> None:
    skel = Skeleton([Joint("a", -1)])
    empty = Clip("empty", skel, [])
    assert reduce_bounded(empty).clip.tracks == []
    one = Clip("one", skel, [Track("t", 0, Kind.TRANSLATION, [0.5], [[1.0, 2.0, 3.0]])])
    assert reduce_bounded(one).clip.track("t").keys == 1
    two = Clip("two", skel, [Track("r", 0, Kind.ROTATION, [0.0, 1.0], quat.axis_angle("Y", np.array([0.0, 1.0])))])
    assert reduce_bounded(two).clip.track("r").keys == 2
    cubic1 = Clip(
        "c1",
        skel,
        [
            Track(
                "c",
                0,
                Kind.TRANSLATION,
                [0.0],
                [[1.0, 0, 0]],
                Interpolation.CUBICSPLINE,
                in_tangents=[[0, 0, 0]],
                out_tangents=[[0, 0, 0]],
            )
        ],
    )
    assert reduce_bounded(cubic1).clip.track("c").keys == 1
    weights_only = Clip(
        "w", Skeleton([]), [Track("w", -1, Kind.WEIGHTS, np.arange(5.0), np.linspace(0, 1, 5)[:, None])]
    )
    out = reduce_bounded(weights_only)
    assert out.clip.track("w").keys == 2 and out.error.weights_max < 1e-6
    for c in (empty, one, two, cubic1, weights_only):
        assert reduce_bounded(c, keep=0.3).clip.keys <= max(c.keys, 1)


def test_a_probed_long_edge_that_fails_is_replaced_by_tested_spans() -> None:
    from kfusd.reduce.edges import edge_costs
    from kfusd.reduce.path import select_keys
    from kfusd.reduce.reach import DENSE_SPAN

    n = 100
    times = np.arange(n) / 30.0
    values = np.zeros((n, 3))
    values[50, 1] = 1.0  # a spike the claimed long edge would cut off
    clip = Clip("spike", Skeleton([Joint("a", -1)]), [Track("t", 0, Kind.TRANSLATION, times, values)])
    group = prepare_groups(clip, {"t": Tolerance(0.01)}, clip.sample_times())[0]
    span = np.ones(n, dtype=np.int64)
    span[0] = n - 1  # claims: key 0 reaches the last key (as a probe might), which is false
    span[-1] = 0
    keys = select_keys(group, span, 1.0)
    assert keys is not None and 50 in keys
    assert np.all(np.diff(keys) <= DENSE_SPAN)
    assert np.all(edge_costs(group, keys[:-1], keys[1:]) <= 1.0)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6), split=st.integers(1, 40))
def test_reach_extended_to_higher_levels_equals_reach_computed_at_once(seed: int, split: int) -> None:
    """The planner computes reaches level range by level range (the search climbs); resuming from the reach
    at the last level computed must give exactly what one call over every level gives."""
    from kfusd.metric import ErrorMeter
    from kfusd.reduce.budget import hierarchy_budget, track_tolerances
    from kfusd.reduce.candidates import free_runs, restrict
    from kfusd.reduce.reach import compute_reach

    clip = make_clip(seed, frames=int(np.random.default_rng(seed).integers(3, 120)))
    meter = ErrorMeter(clip)
    tol = track_tolerances(
        clip, hierarchy_budget(meter, clip), max_error_m=1e-3, max_rotation_deg=None, max_weight_error=1e-3
    )
    levels = multiplier_grid(-16, 32)
    split = min(split, len(levels) - 1)
    for g in prepare_groups(clip, tol, meter.times):
        view = restrict(g, free_runs(g))
        whole = compute_reach([view], levels, 64)
        first = compute_reach([view], levels[:split], 64)
        rest = compute_reach([view], levels[split:], 64, start=first[:, split - 1])
        assert np.array_equal(whole, np.concatenate([first, rest], axis=1))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6))
def test_dense_skip_costs_equal_the_general_edge_costs(seed: int) -> None:
    """free_runs measures the edges (i-1, i+1) of groups whose check times are their key times on slices; the
    values must be exactly those of edge_costs (every kind, interpolation and storage make_clip draws)."""
    from kfusd.metric import ErrorMeter
    from kfusd.reduce.budget import hierarchy_budget, track_tolerances
    from kfusd.reduce.candidates import _dense_skip_costs
    from kfusd.reduce.edges import edge_costs

    clip = make_clip(seed)
    meter = ErrorMeter(clip)
    tol = track_tolerances(
        clip, hierarchy_budget(meter, clip), max_error_m=1e-3, max_rotation_deg=None, max_weight_error=1e-3
    )
    for g in prepare_groups(clip, tol, meter.times):
        if g.n > 2 and len(g.check_times) == g.n:
            inner = np.arange(1, g.n - 1)
            np.testing.assert_array_equal(_dense_skip_costs(g), edge_costs(g, inner - 1, inner + 1))
