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

from dataclasses import dataclass

import numpy as np

from kfusd.model import Interpolation, Kind
from kfusd.reduce import kernels
from kfusd.reduce.edges import _MAX_TRAVEL, MIN_SEGMENT_DOT, edge_costs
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


_KIND_CODE = {Kind.ROTATION: kernels.ROTATION, Kind.TRANSLATION: kernels.TRANSLATION, Kind.SCALE: kernels.SCALE}
_INTERP_CODE = {
    Interpolation.LINEAR: kernels.LINEAR,
    Interpolation.STEP: kernels.STEP,
    Interpolation.CUBICSPLINE: kernels.CUBICSPLINE,
}


@dataclass
class PackedMembers:
    """The members of groups sharing one grid, flattened for :func:`kfusd.reduce.kernels.reach_scan`: group g's
    members are ``member_start[g]:member_start[g + 1]``; per member its codes, component count, and offsets
    into the flat float64 arrays (stored keys and tangents N x C, original at the check times Mc x C,
    cumulative turn Mc; -1: none)."""

    member_start: np.ndarray
    kinds: np.ndarray
    interps: np.ndarray
    ncomps: np.ndarray
    s_offs: np.ndarray
    t_offs: np.ndarray
    tv_offs: np.ndarray
    bases: np.ndarray
    scaleds: np.ndarray
    caps: np.ndarray
    stored: np.ndarray
    tin: np.ndarray
    tout: np.ndarray
    target: np.ndarray
    travel: np.ndarray


def pack_members(groups: list[Group]) -> PackedMembers:
    """Flatten the members of ``groups`` (one grid) for the kernel (copies their key and target arrays once)."""
    members = [m for g in groups for m in g.members]
    count = np.array([len(g.members) for g in groups], dtype=np.int64)
    stored_parts, tin_parts, tout_parts, target_parts, travel_parts = [], [], [], [], []
    s_offs, t_offs, tv_offs = [], [], []
    s_at = t_at = tv_at = 0
    cubic = any(m.interpolation == Interpolation.CUBICSPLINE for m in members)
    for m in members:
        s_offs.append(s_at)
        stored_parts.append(m.stored.ravel())
        if cubic:
            zeros = np.zeros(m.stored.size)
            tin_parts.append(zeros if m.in_tangents is None else m.in_tangents.ravel())
            tout_parts.append(zeros if m.out_tangents is None else m.out_tangents.ravel())
        s_at += m.stored.size
        t_offs.append(t_at)
        target_parts.append(m.target.ravel())
        t_at += m.target.size
        if m.travel is None:
            tv_offs.append(-1)
        else:
            tv_offs.append(tv_at)
            travel_parts.append(m.travel)
            tv_at += len(m.travel)

    def flat(parts: list[np.ndarray]) -> np.ndarray:
        return np.ascontiguousarray(np.concatenate(parts), dtype=np.float64) if parts else np.zeros(1)

    return PackedMembers(
        np.concatenate([[0], np.cumsum(count)]).astype(np.int64),
        np.array([_KIND_CODE.get(m.kind, kernels.WEIGHTS) for m in members], dtype=np.int64),
        np.array([_INTERP_CODE[m.interpolation] for m in members], dtype=np.int64),
        np.array([m.stored.shape[1] for m in members], dtype=np.int64),
        np.array(s_offs, dtype=np.int64),
        np.array(t_offs, dtype=np.int64),
        np.array(tv_offs, dtype=np.int64),
        np.array([m.tolerance.base for m in members], dtype=np.float64),
        np.array([m.tolerance.scaled for m in members], dtype=np.bool_),
        np.array([m.tolerance.cap for m in members], dtype=np.float64),
        flat(stored_parts),
        flat(tin_parts),
        flat(tout_parts),
        flat(target_parts),
        flat(travel_parts),
    )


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
    packed = pack_members(groups)
    kernels.reach_scan(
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
    )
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
