"""The reach scan: for each start key and each multiplier level, how far a group can jump.

The *prefix reach* of key i at level m is the largest span d such that every edge (i, i+1..i+d) costs <= m
(:mod:`kfusd.reduce.edges`). :func:`compute_reach` is the scan the planner calls, compiled
(:func:`kfusd.reduce.kernels.reach_scan`): per (group, start key) spans d = 2, 3, ... DENSE_SPAN, then ~12%
steps up to ``max_span`` probed on :data:`PROBE_SAMPLES` interior samples (re-verified when used); a pair stops
at its first edge above its highest live level, an edge at its first sample that puts it there.
:func:`exact_reach` is the reference: the same definition from every edge's exact cost, for small groups
(tests); the scan gives its answer wherever every span is tested densely (``n - 1 <= DENSE_SPAN``).

Cost per start key is bounded (at most DENSE_SPAN^2 / 2 + PROBE_SAMPLES x ~30 samples per member), so linear in
frames whatever the span lengths.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from kfusd.reduce.edges import _MAX_TRAVEL, MIN_SEGMENT_DOT, edge_costs
from kfusd.reduce.groups import Group
from kfusd.threads import map_parts, workers

DEFAULT_MAX_SPAN = 1024
"""Longest edge the fast selection considers, in keys: a hold longer than this keeps a key every 1024."""

DENSE_SPAN = 32
"""Spans up to this many (candidate) keys are all tested; longer ones only at ~12% steps and on at most
PROBE_SAMPLES of their interior samples, and a kept long edge is re-verified exactly (and replaced by a dense
path if it fails)."""

PROBE_SAMPLES = 48
"""Interior samples a long span's probe looks at (evenly spread)."""

PARALLEL_PAIRS = 4096
"""(group, start key) pairs from which the scan runs on every core (:func:`kfusd.threads.map_parts`; each
thread fills its own blocks of start keys, so the reach is the serial one)."""

SCAN_BLOCK = 64
"""Start keys per block dealt to the threads (in turn, so that slow stretches of a clip are shared)."""


def _spans_to_test(n: int, max_span: int) -> list[int]:
    spans = list(range(2, min(DENSE_SPAN, max_span, n - 1) + 1))
    d = spans[-1] if spans else 1
    while d < min(max_span, n - 1):
        d = min(max(d + 1, int(d * 1.125)), max_span, n - 1)
        spans.append(d)
    return spans


def compute_reach(
    groups: list[Group], levels: np.ndarray, max_span: int = DEFAULT_MAX_SPAN, start: np.ndarray | None = None
) -> np.ndarray:
    """Prefix reach spans (G, L, N) for groups sharing one grid: ``reach[g, l, i]`` is the largest tested d
    such that every tested edge (i, i+1..i+d) of group g costs <= ``levels[l]`` (ascending; >= 1; 0 for the
    last key). Spans above DENSE_SPAN are tested at ~12% steps, each on PROBE_SAMPLES of its interior (see
    :func:`kfusd.reduce.path.select_keys`). Compiled: :func:`kfusd.reduce.kernels.reach_scan`.

    Levels at or above a group's constant cost are not computed (the group collapses there; left at the
    dtype's maximum).

    ``start`` (G, N): resume from an earlier call, whose reach at its highest level (below every level asked
    now) was ``start``. Every edge up to ``start[g, i]`` then costs less than any level asked, so only longer
    spans are tested: extending the levels costs only the new work.
    """
    levels = np.ascontiguousarray(levels, dtype=np.float64)
    G, L = len(groups), len(levels)
    n = groups[0].n
    dtype = np.int16 if max_span < 32767 else np.int32
    reach = np.full((G, L, n), np.iinfo(dtype).max, dtype=dtype)
    reach[:, :, n - 1] = 0
    if n >= 2:
        reach[:, :, n - 2] = 1
    if n <= 2:
        return reach
    live_levels = np.array([int(np.searchsorted(levels, g.const_cost, side="left")) for g in groups], dtype=np.int64)
    if not live_levels.any():
        return reach
    known = np.zeros((G, n), dtype=np.int64) if start is None else np.ascontiguousarray(start, dtype=np.int64)
    has_skip = all(g.skip_cost is not None for g in groups)
    skip = np.stack([g.skip_cost for g in groups]) if has_skip else np.zeros((G, 1))
    from kfusd.reduce import kernels  # numba: imported when a scan runs, not at every kfusd start-up

    packed = kernels.pack_members(groups)
    parts = workers() if G * n >= PARALLEL_PAIRS else 1
    scan = partial(
        kernels.reach_scan,
        reach,
        levels,
        live_levels,
        np.array(_spans_to_test(n, max_span), dtype=np.int64),
        DENSE_SPAN,
        PROBE_SAMPLES,
        known,
        np.ascontiguousarray(skip, dtype=np.float64),
        has_skip,
        packed.member_start,
        packed.kinds,
        packed.interps,
        packed.ncomps,
        packed.s_offs,
        packed.t_offs,
        packed.tv_offs,
        packed.bases,
        packed.scaleds,
        packed.caps,
        packed.stored,
        packed.tin,
        packed.tout,
        packed.target,
        packed.travel,
        np.ascontiguousarray(groups[0].times, dtype=np.float64),
        np.ascontiguousarray(groups[0].check_times, dtype=np.float64),
        np.ascontiguousarray(groups[0].check_of_key, dtype=np.int64),
        MIN_SEGMENT_DOT,
        _MAX_TRAVEL,
        SCAN_BLOCK,
    )
    map_parts(lambda part: scan(part, parts), range(parts))
    return reach


def exact_reach(group: Group, levels: np.ndarray, max_span: int = DEFAULT_MAX_SPAN) -> np.ndarray:
    """The reference reach (L, N) of one group from the exact cost of every edge (i, j) with j - i <= max_span:
    the largest d such that every edge (i, i+1..i+d) costs <= the level (1 for the second-to-last key, 0 for
    the last; levels at or above the group's constant cost are not defined and left at the dtype's maximum, as
    :func:`compute_reach` leaves them). O(N^2) edges: small groups only."""
    levels = np.asarray(levels, dtype=np.float64)
    n = group.n
    dtype = np.int16 if max_span < 32767 else np.int32
    out = np.full((len(levels), n), np.iinfo(dtype).max, dtype=dtype)
    out[:, n - 1] = 0
    if n >= 2:
        out[:, n - 2] = 1
    live = int(np.searchsorted(levels, group.const_cost, side="left"))
    for i in range(n - 2):
        far = min(n - 1 - i, max_span)
        j = np.arange(i + 2, i + far + 1)
        running = np.maximum.accumulate(edge_costs(group, np.full(len(j), i), j)) if len(j) else np.zeros(0)
        for lv in range(live):
            ok = running <= levels[lv]
            out[lv, i] = 1 + (int(np.argmin(ok)) if not ok.all() else len(ok))
    return out
