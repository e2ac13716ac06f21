"""Format-true edge costs: what dropping every key between two kept keys of a group costs.

An *edge* (i, j), i < j, of a group means "keep keys i and j and drop everything between". Its *cost* is the
largest, over members and over the check times strictly between ``times[i]`` and ``times[j]``, of the member's
error divided by its base tolerance (see :class:`Tolerance`): a normalized error, not the objective
(:mod:`kfusd.reduce.objective`). Errors are format-true: the members' stored keys are played with
:func:`kfusd.interpolate.play_segments` (LINEAR rotations by their slerp plane, :func:`_slerp_chord_errors`). A
LINEAR rotation edge over which the original turns ``MAX_SEGMENT_DEG`` or more (summed along its samples) is
never used, whatever the tolerance: slerp takes the short way, so such a segment cannot play the motion, and
near 180 degrees which way is short is decided by float rounding.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from kfusd import quat
from kfusd.interpolate import play_segments, slerp_frame, slerp_terms
from kfusd.model import Interpolation, Kind

if TYPE_CHECKING:
    from kfusd.reduce.groups import Group, Member

MAX_SEGMENT_DEG = 170.0
"""Most the original may turn (summed over its samples) within one kept LINEAR rotation segment; the two keys
are then at most this far apart too (|dot| >= cos(85 deg) = 0.087)."""

MIN_SEGMENT_DOT = float(np.cos(np.radians(MAX_SEGMENT_DEG / 2.0)))

_MAX_TRAVEL = float(np.radians(MAX_SEGMENT_DEG))

_CHUNK_ELEMENTS = 1 << 21
"""Work arrays hold at most this many float64 (16 MiB) at once."""


@dataclass(frozen=True)
class Tolerance:
    """How much error a track may take, in its own units (radians, scene units, scale, weight units).

    At multiplier m the allowed error is ``m * base`` if ``scaled`` else ``base``, and never above ``cap``.
    """

    base: float
    scaled: bool = True
    cap: float = float("inf")


def _chord_to_angle(chord: np.ndarray) -> np.ndarray:
    """Rotation angle (radians) between unit quaternions whose (sign-aligned) 4-vector distance is ``chord``."""
    return 4.0 * np.arcsin(np.minimum(chord * 0.5, 1.0))


def _predict(
    kind: Kind,
    interp: Interpolation,
    vi: np.ndarray,
    vj: np.ndarray,
    u: np.ndarray,
    td: np.ndarray,
    bi: np.ndarray | None,
    aj: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Playback (n, L, C) between keys vi, vj (n, C) at segment parameters u (n, L) (interior: u < 1), by
    :func:`kfusd.interpolate.play_segments`, and a per-item flag (n,) that is True where the edge may not be
    used at all (LINEAR rotation keys too far apart, a CUBICSPLINE rotation passing through zero)."""
    bad = np.zeros(len(vi), dtype=bool)
    if interp == Interpolation.STEP:
        return np.broadcast_to(vi[:, None, :], (*u.shape, vi.shape[1])), bad
    cubic = interp == Interpolation.CUBICSPLINE
    out = play_segments(
        Kind.WEIGHTS if cubic else kind,  # a cubic rotation is normalized below, where its norm is checked
        interp,
        vi[:, None],
        vj[:, None],
        u[..., None],
        td[:, None, None] if cubic else None,
        bi[:, None] if cubic else None,
        aj[:, None] if cubic else None,
    )
    if cubic and kind == Kind.ROTATION:
        norm = np.linalg.norm(out, axis=-1, keepdims=True)
        bad = np.any(norm[..., 0] < 1e-6, axis=1)
        out = out / np.maximum(norm, 1e-12)
    elif kind == Kind.ROTATION:
        bad = slerp_terms(vi, vj)[1][:, 0] < MIN_SEGMENT_DOT
    return out, bad


def _error(kind: Kind, target: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Per-sample error (…) in the kind's unit: rotation angle (radians), translation distance (scene units),
    scale/weights largest absolute component difference."""
    if kind == Kind.ROTATION:
        dm = target - pred
        dp = target + pred
        a = quat.dot(dm, dm)
        b = quat.dot(dp, dp)
        return _chord_to_angle(np.sqrt(np.minimum(a, b)))
    if kind == Kind.TRANSLATION:
        return quat.norm(target - pred)
    return np.max(np.abs(target - pred), axis=-1)


def _to_cost(err: np.ndarray, tol: Tolerance | tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """Error in track units to normalized cost (see module docstring); NaN counts as infinitely bad."""
    if isinstance(tol, Tolerance):
        base, scaled, cap = tol.base, tol.scaled, tol.cap
    else:
        base, scaled, cap = tol
    with np.errstate(divide="ignore", invalid="ignore"):
        cost = np.where(scaled, err / base, np.where(err <= base, 0.0, np.inf))
    cost = np.where(err > cap, np.inf, cost)
    return np.where(np.isnan(cost), np.inf, cost)


@dataclass
class _Stack:
    """Members of one (kind, interpolation, components) class across the groups of a batch, stacked."""

    kind: Kind
    interp: Interpolation
    target: np.ndarray  # (K, Mc, C)
    stored: np.ndarray  # (K, N, C) key values as stored
    tin: np.ndarray | None
    tout: np.ndarray | None
    base: np.ndarray  # (K,)
    scaled: np.ndarray
    cap: np.ndarray
    offset: np.ndarray  # (G,) first member of each group in this stack
    count: np.ndarray  # (G,) members of each group in this stack
    travel: np.ndarray | None = None  # (K, Mc) LINEAR rotations: cumulative original turn


def _stacks(groups: list[Group]) -> list[_Stack]:
    classes: dict[tuple, list[tuple[int, Member]]] = {}
    for gi, g in enumerate(groups):
        for m in g.members:
            classes.setdefault((m.kind, m.interpolation, m.stored.shape[1]), []).append((gi, m))
    out = []
    for (kind, interp, _), items in classes.items():
        items.sort(key=lambda x: x[0])
        gidx = np.array([gi for gi, _ in items])
        ms = [m for _, m in items]
        count = np.bincount(gidx, minlength=len(groups))
        offset = np.concatenate([[0], np.cumsum(count)[:-1]])
        cubic = interp == Interpolation.CUBICSPLINE
        out.append(
            _Stack(
                kind,
                interp,
                np.stack([m.target for m in ms]),
                np.stack([m.stored for m in ms]),
                np.stack([m.in_tangents for m in ms]) if cubic else None,
                np.stack([m.out_tangents for m in ms]) if cubic else None,
                np.array([m.tolerance.base for m in ms], dtype=np.float64),
                np.array([m.tolerance.scaled for m in ms], dtype=bool),
                np.array([m.tolerance.cap for m in ms], dtype=np.float64),
                offset.astype(np.int64),
                count.astype(np.int64),
                np.stack([m.travel for m in ms]) if ms[0].travel is not None else None,
            )
        )
    return out


def _stack_item_costs(
    st: _Stack,
    k: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    times: np.ndarray,
    check_times: np.ndarray,
    cok: np.ndarray,
) -> np.ndarray:
    """Normalized cost (n,) of edges (i, j) for stack members k: worst over the interior check times.

    Interiors may differ in length (ragged): they are flattened, evaluated, and reduced per item."""
    n = len(k)
    c0 = cok[i]
    width = cok[j] - c0 - 1
    has = width > 0
    out = np.zeros(n)
    if not has.any():
        return out
    items = np.nonzero(has)[0]
    w = width[items]
    first = np.concatenate([[0], np.cumsum(w)[:-1]])
    owner = np.repeat(np.arange(len(items)), w)
    q = np.arange(int(w.sum())) - first[owner]  # 0..w-1 within each item
    s = c0[items][owner] + q + 1
    ki, ii, jj = k[items], i[items], j[items]
    ti = times[ii]
    tj = times[jj]
    vi = st.stored[ki, ii]
    vj = st.stored[ki, jj]
    bi = st.tout[ki, ii] if st.tout is not None else None
    aj = st.tin[ki, jj] if st.tin is not None else None
    u = (check_times[s] - ti[owner]) / (tj - ti)[owner]
    travel = None
    if st.travel is not None:
        travel = st.travel[ki, cok[jj]] - st.travel[ki, cok[ii]]
    err_items = _segment_errors(
        st.kind, st.interp, vi, vj, u, st.target[ki[owner], s], owner, first, tj - ti, bi, aj, travel
    )
    out[items] = _to_cost(err_items, (st.base[ki], st.scaled[ki], st.cap[ki]))
    return out


def _segment_errors(
    kind: Kind,
    interp: Interpolation,
    vi: np.ndarray,
    vj: np.ndarray,
    u: np.ndarray,
    target: np.ndarray,
    owner: np.ndarray,
    first: np.ndarray,
    td: np.ndarray,
    bi: np.ndarray | None,
    aj: np.ndarray | None,
    travel: np.ndarray | None,
) -> np.ndarray:
    """Worst format-true error (n,) of n edges, in the kind's unit (inf where the edge may not be used), from
    their end keys vi, vj (n, C), durations td (n,) and tangents, over interior samples flattened as
    (u, target) with ``owner`` (the edge of each sample) and ``first`` (each edge's first sample).
    ``travel`` (n,): LINEAR rotations' original turn over each edge (too much forbids the edge)."""
    if kind == Kind.ROTATION and interp == Interpolation.LINEAR:
        err, bad = _slerp_chord_errors(vi, vj, u, target, owner, first)
        if travel is not None:
            bad |= travel >= _MAX_TRAVEL
        return np.where(bad, np.inf, err)
    pred, bad = _predict(
        kind,
        interp,
        vi[owner],
        vj[owner],
        u[:, None],
        td[owner],
        None if bi is None else bi[owner],
        None if aj is None else aj[owner],
    )
    err = np.maximum.reduceat(_error(kind, target[:, None, :], pred)[:, 0], first)
    return np.where(np.maximum.reduceat(bad.astype(np.int8), first) > 0, np.inf, err)


def _slerp_chord_errors(
    vi: np.ndarray, vj: np.ndarray, u: np.ndarray, target: np.ndarray, owner: np.ndarray, first: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Worst slerp error (radians) per item for ragged interiors, in the plane of the two keys: with
    e1 = q_i and e2 the unit part of q_j orthogonal to it, slerp(u) = cos(u theta) e1 + sin(u theta) e2, so the
    chord to a unit target q is sqrt(2 - 2 |q.slerp(u)|). Also flags items whose keys are too far apart."""
    e1, e2, theta, c = slerp_frame(vi, vj)
    bad = c < MIN_SEGMENT_DOT
    phi = u * theta[owner]
    a = quat.dot(target, e1[owner])
    b = quat.dot(target, e2[owner])
    dot = np.abs(a * np.cos(phi) + b * np.sin(phi))
    chord = np.sqrt(np.maximum(2.0 - 2.0 * dot, 0.0))
    return _chord_to_angle(np.maximum.reduceat(chord, first)), bad


def _pair_costs(
    stacks: list[_Stack],
    g: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    times: np.ndarray,
    check_times: np.ndarray,
    cok: np.ndarray,
) -> np.ndarray:
    """Cost (A,) of edges (i, j) of groups g: the worst member of each group. (The reach scan's probed costs
    are the compiled kernel's, :mod:`kfusd.reduce.kernels`.)"""
    cost = np.zeros(len(g))
    width = np.maximum(cok[j] - cok[i] - 1, 1)
    for st in stacks:
        cnt = st.count[g]
        pairs = np.nonzero(cnt)[0]
        if len(pairs) == 0:
            continue
        work = width[pairs] * cnt[pairs] * st.stored.shape[2]
        chunk = (np.cumsum(work) - work) // _CHUNK_ELEMENTS
        cuts = np.concatenate([[0], np.flatnonzero(np.diff(chunk)) + 1, [len(pairs)]])
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            pp = pairs[a:b]
            c = cnt[pp]
            rep = np.repeat(np.arange(len(pp)), c)
            first = np.concatenate([[0], np.cumsum(c)[:-1]])
            k = st.offset[g[pp]][rep] + (np.arange(len(rep)) - first[rep])
            item = _stack_item_costs(st, k, i[pp][rep], j[pp][rep], times, check_times, cok)
            cost[pp] = np.maximum(cost[pp], np.maximum.reduceat(item, first))
    return cost


def edge_costs(group: Group, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Cost (n,) of the edges (i[n], j[n]) of one group (any spans)."""
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    if len(i) == 0:
        return np.zeros(0)
    g = np.zeros(len(i), dtype=np.int64)
    return _pair_costs(_stacks([group]), g, i, j, group.times, group.check_times, group.check_of_key)


def edge_worst(group: Group, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For edges (i[n], j[n]) of one group: the cost (worst member and interior check time) and the check index
    where it occurs (-1 for an edge without interior checks). Vectorized over edges and samples."""
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    n = len(i)
    cost = np.zeros(n)
    where = np.full(n, -1, dtype=np.int64)
    cok = group.check_of_key
    width = np.maximum(cok[j] - cok[i] - 1, 0)
    items = np.flatnonzero(width > 0)
    if len(items) == 0:
        return cost, where
    w = width[items]
    first = np.cumsum(w) - w
    owner = np.repeat(np.arange(len(items)), w)
    s = cok[i[items]][owner] + (np.arange(int(w.sum())) - first[owner]) + 1
    ii, jj = i[items][owner], j[items][owner]
    ti, tj = group.times[ii], group.times[jj]
    u = (group.check_times[s] - ti) / (tj - ti)
    per = np.zeros(len(s))
    for st in _stacks([group]):
        for k in range(st.stored.shape[0]):
            pred, bad = _predict(
                st.kind,
                st.interp,
                st.stored[k, ii],
                st.stored[k, jj],
                u[:, None],
                tj - ti,
                None if st.tout is None else st.tout[k, ii],
                None if st.tin is None else st.tin[k, jj],
            )
            err = _error(st.kind, st.target[k, s][:, None, :], pred)[:, 0]
            if st.travel is not None:
                bad = bad | (st.travel[k, cok[jj]] - st.travel[k, cok[ii]] >= _MAX_TRAVEL)
            err = np.where(bad, np.inf, err)
            per = np.maximum(per, _to_cost(err, (st.base[k], st.scaled[k], st.cap[k])))
    worst = np.maximum.reduceat(per, first)
    pos = np.where(per == worst[owner], np.arange(len(per)), len(per))
    at = np.minimum.reduceat(pos, first)
    cost[items] = worst
    where[items] = s[np.minimum(at, len(s) - 1)]
    return cost, where
