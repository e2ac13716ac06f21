"""Candidate keys: a lossless pre-pass that drops runs of keys whose joint removal costs (almost) nothing."""

from __future__ import annotations

import numpy as np

from kfusd.reduce.edges import _segment_errors, _to_cost, edge_costs
from kfusd.reduce.groups import Group, Member

FREE_COST = 0.01
"""Runs of keys whose joint removal costs at most this (1% of the base tolerance) are dropped before the
search: holds and exactly linear stretches (baked data, constant channels after a T-pose frame)."""


def _dense_skip_costs(group: Group) -> np.ndarray:
    """:func:`edge_costs` of every edge (i-1, i+1) of a group whose check times are its key times, from slices
    of the keys instead of the stacked per-edge gathers: the same arithmetic (:func:`_segment_errors`), the same
    values."""
    n = group.n
    ti, tj = group.times[:-2], group.times[2:]
    u = (group.check_times[1:-1] - ti) / (tj - ti)
    one = np.arange(n - 2)  # each edge has one interior sample
    cost = np.zeros(n - 2)
    for m in group.members:
        err = _segment_errors(
            m.kind,
            m.interpolation,
            m.stored[:-2],
            m.stored[2:],
            u,
            m.target[1:-1],
            one,
            one,
            tj - ti,
            None if m.out_tangents is None else m.out_tangents[:-2],
            None if m.in_tangents is None else m.in_tangents[2:],
            None if m.travel is None else m.travel[2:] - m.travel[:-2],
        )
        cost = np.maximum(cost, _to_cost(err, m.tolerance))
    return cost


def free_runs(group: Group, threshold: float = FREE_COST) -> np.ndarray:
    """Candidate key indices (sorted; first and last included): every key except the inside of runs that can
    be dropped together at cost <= ``threshold``. Vectorized; about log2(longest run) passes."""
    n = group.n
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    if group.still:  # no member moves (a unit scale track, a held offset): every edge costs 0, keep the ends
        group.skip_cost = np.zeros(n - 2)
        return np.array([0, n - 1], dtype=np.int64)
    inner = np.arange(1, n - 1)
    removable = np.zeros(n, dtype=bool)
    dense = len(group.check_times) == n  # every check time is a key time: edge (i-1, i+1) checks sample i
    group.skip_cost = _dense_skip_costs(group) if dense else edge_costs(group, inner - 1, inner + 1)
    removable[1:-1] = group.skip_cost <= threshold
    pinned = ~removable
    while True:
        # maximal runs [a, b] of removable keys
        edges = np.diff(np.concatenate([[0], removable.astype(np.int8), [0]]))
        a = np.flatnonzero(edges == 1)
        b = np.flatnonzero(edges == -1) - 1
        long_runs = b > a
        if not long_runs.any():
            break
        a, b = a[long_runs], b[long_runs]
        ok = edge_costs(group, a - 1, b + 1) <= threshold
        bad = ~ok
        if not bad.any():
            break
        mid = (a[bad] + b[bad]) // 2
        removable[mid] = False
        pinned[mid] = True
    return np.flatnonzero(pinned | ~removable | (np.arange(n) == 0) | (np.arange(n) == n - 1))


def restrict(group: Group, kept: np.ndarray) -> Group:
    """The same group with only the key indices ``kept`` available (check times unchanged)."""
    members = [
        Member(
            m.track,
            m.target,
            m.stored[kept],
            None if m.in_tangents is None else m.in_tangents[kept],
            None if m.out_tangents is None else m.out_tangents[kept],
            m.tolerance,
            m.const_value,
            m.travel,
        )
        for m in group.members
    ]
    skip = None
    if group.skip_cost is not None and len(kept) > 2:  # an edge (i, i+2) of the view that is one of the group's
        skip = np.full(len(kept) - 2, np.nan)
        same = kept[2:] - kept[:-2] == 2
        skip[same] = group.skip_cost[kept[:-2][same]]
    return Group(
        group.name,
        members,
        group.times[kept],
        group.check_times,
        group.check_of_key[kept],
        group.min_keys,
        group.const_cost,
        skip,
    )
