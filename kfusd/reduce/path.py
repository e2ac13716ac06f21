"""The fewest-keys path of a group at one level, from its prefix reach (:mod:`kfusd.reduce.reach`).

Key count is the objective of the path: within one group every kept key costs the same (one time and one value
per member, whatever the objective, :mod:`kfusd.reduce.objective`), so the fewest keys are also the fewest bytes
of that group.
"""

from __future__ import annotations

import numpy as np

from kfusd.reduce.edges import edge_costs
from kfusd.reduce.groups import Group
from kfusd.reduce.reach import DENSE_SPAN


def jump_path(span: np.ndarray) -> np.ndarray:
    """Fewest-keys path from key 0 to key N-1 when key i reaches every key in (i, i + span[i]]: from each kept
    key, the next is the one in its reach that reaches farthest (leftmost on ties). Exact for such graphs.

    The path is the orbit of key 0 under ``next``; it is listed with pointer doubling (vectorized)."""
    n = len(span)
    if n == 1:
        return np.zeros(1, dtype=np.int64)
    idx = np.arange(n)
    r = np.minimum(idx + np.maximum(span.astype(np.int64), 1), n - 1)
    runmax = np.maximum.accumulate(r)
    inc = np.concatenate([[True], runmax[1:] > runmax[:-1]])
    argbest = np.maximum.accumulate(np.where(inc, idx, 0))
    nxt = np.where(r >= n - 1, n - 1, np.maximum(argbest[r], idx + 1))
    nxt[n - 1] = n - 1
    orbit = np.zeros(1, dtype=np.int64)
    power = nxt  # next applied 2^k times
    while orbit[-1] != n - 1:
        orbit = np.concatenate([orbit, power[orbit]])
        power = power[power]
    stop = int(np.argmax(orbit == n - 1))
    return orbit[: stop + 1]


def select_keys(group: Group, span: np.ndarray | None, multiplier: float) -> np.ndarray | None:
    """Kept key indices of ``group`` at ``multiplier``, given its prefix reach spans at that multiplier
    (:func:`compute_reach`); None means "collapse to the constant" (the fewest keys the format allows).

    Edges longer than DENSE_SPAN were only probed: each one used is re-verified exactly, and one that fails is
    replaced by the fewest-keys path through that stretch using only fully tested spans.
    """
    if group.const_cost <= multiplier:
        return None
    if group.n <= 2 or span is None:
        return np.arange(group.n, dtype=np.int64)
    path = jump_path(span)
    gaps = np.diff(path)
    long_edges = np.flatnonzero(gaps > DENSE_SPAN)
    if len(long_edges) == 0:
        return path
    costs = edge_costs(group, path[long_edges], path[long_edges + 1])
    failed = long_edges[costs > multiplier]
    if len(failed) == 0:
        return path
    dense = np.minimum(span.astype(np.int64), DENSE_SPAN)
    pieces = []
    last = 0
    for e in failed:
        a, b = int(path[e]), int(path[e + 1])
        pieces.append(path[last : e + 1])
        sub = np.minimum(dense[a : b + 1], np.arange(b - a, -1, -1))
        pieces.append(a + jump_path(sub)[1:-1])
        last = e + 1
    pieces.append(path[last:])
    return np.concatenate(pieces)
