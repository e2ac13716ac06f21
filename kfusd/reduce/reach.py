"""The reach scan, behind one seam: for each start key and each multiplier level, how far a group can jump.

The *prefix reach* of key i at level m is the largest span d such that every edge (i, i+1..i+d) costs <= m
(:mod:`kfusd.reduce.edges`). :func:`compute_reach` is the scan the planner calls; today's implementation is
:func:`numpy_reach` (spans d = 2, 3, ... vectorized over every (group, start) pair still alive; a pair dies
when its running cost exceeds the top level, or at ``max_span``; spans above :data:`DENSE_SPAN` are probed at
~12% steps on :data:`PROBE_SAMPLES` interior samples and re-verified when used). :func:`exact_reach` is the
reference: the same definition from every edge's exact cost, for small groups (tests). A compiled kernel (the
speed issue) replaces :data:`REACH_KERNEL` and must give :func:`exact_reach`'s answer wherever every span is
tested densely (``n - 1 <= DENSE_SPAN``).

Cost is about (keys x mean reach^2 x members), linear in frames for a given tolerance.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from kfusd.reduce.edges import _pair_costs, _stacks, edge_costs
from kfusd.reduce.groups import Group

DEFAULT_MAX_SPAN = 1024
"""Longest edge the fast selection considers, in keys: a hold longer than this keeps a key every 1024."""

DENSE_SPAN = 32
"""Spans up to this many (candidate) keys are all tested; longer ones only at ~12% steps and on at most
PROBE_SAMPLES of their interior samples, and a kept long edge is re-verified exactly (and replaced by a dense
path if it fails)."""

PROBE_SAMPLES = 48
"""Interior samples a long span's probe looks at (evenly spread)."""


def _spans_to_test(n: int, max_span: int) -> list[int]:
    spans = list(range(2, min(DENSE_SPAN, max_span, n - 1) + 1))
    d = spans[-1] if spans else 1
    while d < min(max_span, n - 1):
        d = min(max(d + 1, int(d * 1.125)), max_span, n - 1)
        spans.append(d)
    return spans


def numpy_reach(
    groups: list[Group], levels: np.ndarray, max_span: int = DEFAULT_MAX_SPAN, start: np.ndarray | None = None
) -> np.ndarray:
    """Prefix reach spans (G, L, N) for groups sharing one grid: ``reach[g, l, i]`` is the largest tested d
    such that every tested edge (i, i+1..i+d) of group g costs <= ``levels[l]`` (>= 1; 0 for the last key).
    Spans above DENSE_SPAN are tested at ~12% steps, each on PROBE_SAMPLES of its interior (see :func:`select_keys`).

    Levels at or above a group's constant cost are not computed (the group collapses there).

    ``start`` (G, N): resume from an earlier call, whose reach at its highest level (below every level asked
    now) was ``start``. Every edge up to ``start[g, i]`` then costs less than any level asked, so only longer
    spans are tested: extending the levels costs only the new work.
    """
    levels = np.asarray(levels, dtype=np.float64)
    G, L = len(groups), len(levels)
    n = groups[0].n
    times, check_times, cok = groups[0].times, groups[0].check_times, groups[0].check_of_key
    dtype = np.int16 if max_span < 32767 else np.int32
    # Each pair's span is a non-decreasing step function of the level. Only the last level of each step is
    # written; a reverse cumulative minimum over levels fills the rest at the end.
    unset = np.iinfo(dtype).max
    reach = np.full((G, L, n), unset, dtype=dtype)
    reach[:, :, n - 1] = 0
    reach[:, :, n - 2] = 1
    if n <= 2:
        return reach
    stacks = _stacks(groups)
    live_levels = np.array([int(np.searchsorted(levels, g.const_cost, side="left")) for g in groups])
    gg, ii = np.meshgrid(np.arange(G), np.arange(n - 2), indexing="ij")
    gg, ii = gg.ravel(), ii.ravel()
    keep = live_levels[gg] > 0
    gg, ii = gg[keep], ii[keep]
    lo = np.zeros(len(gg), dtype=np.int64)  # lowest level still alive
    run = np.zeros(len(gg))  # running max cost over the spans tested so far
    known = np.zeros(len(gg), dtype=np.int64) if start is None else np.asarray(start, dtype=np.int64)[gg, ii]
    skip = None
    if all(g.skip_cost is not None for g in groups):
        skip = np.stack([g.skip_cost for g in groups])

    def fill(g: np.ndarray, i: np.ndarray, lo_: np.ndarray, hi_: np.ndarray, span: np.ndarray | int) -> None:
        """reach[g, lo:hi, i] = span for each pair (written at hi - 1; see above)."""
        sel = hi_ > lo_
        span = np.broadcast_to(np.asarray(span), g.shape)
        reach[g[sel], hi_[sel] - 1, i[sel]] = span[sel]

    prev = 1
    for d in _spans_to_test(n, max_span):
        if not len(gg):
            break
        at_end = ii + d > n - 1
        if at_end.any():  # these reached the last key with an earlier span: alive levels keep it
            fill(gg[at_end], ii[at_end], lo[at_end], live_levels[gg[at_end]], n - 1 - ii[at_end])
            keep_ = ~at_end
            gg, ii, lo, run, known = gg[keep_], ii[keep_], lo[keep_], run[keep_], known[keep_]
            if not len(gg):
                break
        test = known < d  # edges up to `known` passed every level asked in an earlier call
        if d == 2 and skip is not None:  # measured already by free_runs where the view kept the group's keys
            measured = test & ~np.isnan(skip[gg, ii])
            run[measured] = np.maximum(run[measured], skip[gg[measured], ii[measured]])
            test &= ~measured
        probe = PROBE_SAMPLES if d > DENSE_SPAN else None  # long spans are probed, and re-verified when used
        if test.all():
            run = np.maximum(run, _pair_costs(stacks, gg, ii, ii + d, times, check_times, cok, probe))
        elif test.any():
            costs = _pair_costs(stacks, gg[test], ii[test], ii[test] + d, times, check_times, cok, probe)
            run[test] = np.maximum(run[test], costs)
        new_lo = np.minimum(np.searchsorted(levels, run, side="left"), live_levels[gg])
        died = new_lo > lo
        if died.any():  # levels [lo, new_lo) stop at the previous span tested
            fill(gg[died], ii[died], lo[died], new_lo[died], prev)
        lo = new_lo
        alive = lo < live_levels[gg]
        gg, ii, lo, run, known = gg[alive], ii[alive], lo[alive], run[alive], known[alive]
        prev = d
    if len(gg):  # still alive at the longest span tested
        fill(gg, ii, lo, live_levels[gg], np.minimum(prev, n - 1 - ii))
    reach = np.minimum.accumulate(reach[:, ::-1], axis=1)[:, ::-1]
    return np.ascontiguousarray(reach)


ReachKernel = Callable[..., np.ndarray]
"""``(groups, levels, max_span=..., start=None) -> reach (G, L, N)``: the signature of a reach scan."""

REACH_KERNEL: ReachKernel = numpy_reach
"""The reach scan :func:`compute_reach` runs (a compiled kernel may take its place; see the module docstring)."""


def compute_reach(
    groups: list[Group], levels: np.ndarray, max_span: int = DEFAULT_MAX_SPAN, start: np.ndarray | None = None
) -> np.ndarray:
    """Prefix reach spans (G, L, N) of groups sharing one grid at each of ``levels`` (ascending), by
    :data:`REACH_KERNEL`; see :func:`numpy_reach` for the exact contract (``start``: resume)."""
    return REACH_KERNEL(groups, levels, max_span, start=start)


def exact_reach(group: Group, levels: np.ndarray, max_span: int = DEFAULT_MAX_SPAN) -> np.ndarray:
    """The reference reach (L, N) of one group from the exact cost of every edge (i, j) with j - i <= max_span:
    the largest d such that every edge (i, i+1..i+d) costs <= the level (1 for the second-to-last key, 0 for
    the last; levels at or above the group's constant cost are not defined and left at the dtype's maximum, as
    :func:`numpy_reach` leaves them). O(N^2) edges: small groups only."""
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
