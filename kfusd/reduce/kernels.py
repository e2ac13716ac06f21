"""Compiled kernels of the reduction core (numba, ``cache=True``): the reach scan's inner loops.

:func:`reach_scan` is the scan behind :func:`kfusd.reduce.reach.compute_reach`, one loop per (group, start key)
over the spans to test; :func:`edge_cost` is one edge's format-true cost, the arithmetic of
:mod:`kfusd.reduce.edges` (``_segment_errors`` and ``_to_cost``) for one member and one edge, sample by sample.

Why it is fast where the vectorized scan was not: no work arrays (a vectorized span costs a gather of every
interior sample of every live (group, start) pair), and early exits: an edge stops at the first sample whose
error puts the pair above its highest live level (the pair dies there whatever the rest of the edge costs),
and a pair stops at its first such edge. Per start key the work is at most DENSE_SPAN^2 / 2 samples plus
PROBE_SAMPLES per probed span (~30 spans up to 1,024 keys): bounded, whatever the span length.

Members are passed flattened (:func:`pack_members`): per member its kind and
interpolation codes, component count, and offsets into flat arrays of stored keys (N x C), tangents (N x C),
original values at the check times (Mc x C) and cumulative turn (Mc).

Compiled code is cached next to this file (``__pycache__``), or, where that is read-only (a system
site-packages), in numba's user cache directory (``NUMBA_CACHE_DIR`` overrides): the first run on a machine
compiles (a few seconds), later runs load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from kfusd.model import Interpolation, Kind

if TYPE_CHECKING:
    from kfusd.reduce.groups import Group

ROTATION, TRANSLATION, SCALE, WEIGHTS = 0, 1, 2, 3
"""Kind codes (:class:`kfusd.model.Kind`)."""

LINEAR, STEP, CUBICSPLINE = 0, 1, 2
"""Interpolation codes (:class:`kfusd.model.Interpolation`)."""


@njit(cache=True, nogil=True)
def _over(err: float, base: float, scaled: bool, cap: float, stop: float) -> bool:
    """True when an edge whose worst error is at least ``err`` costs more than ``stop`` (cost grows with err)."""
    if err > cap:
        return True
    if scaled:
        return err / base > stop
    return err > base


@njit(cache=True, nogil=True)
def edge_cost(
    kind: int,
    interp: int,
    ncomp: int,
    stored: np.ndarray,
    s_off: int,
    tin: np.ndarray,
    tout: np.ndarray,
    target: np.ndarray,
    t_off: int,
    travel: np.ndarray,
    tv_off: int,
    base: float,
    scaled: bool,
    cap: float,
    times: np.ndarray,
    check_times: np.ndarray,
    cok: np.ndarray,
    i: int,
    j: int,
    probe: int,
    stop: float,
    min_dot: float,
    max_travel: float,
) -> float:
    """Normalized cost of edge (i, j) of one member (see :mod:`kfusd.reduce.edges`): worst error over the
    interior check times (``probe`` > 0: at most that many, evenly spread, first and last included) divided by
    ``base`` (``scaled``; else 0 within ``base``, inf above), inf above ``cap``, NaN or a forbidden edge.

    ``stop``: once the cost is known to exceed it, the scan returns at once (a value > ``stop``, not the edge's
    exact cost: inf). ``inf`` gives the exact cost."""
    c0 = cok[i]
    full = cok[j] - c0 - 1
    if full <= 0:
        return 0.0
    w = full if probe <= 0 or full < probe else probe
    ti = times[i]
    td = times[j] - ti
    vi = s_off + i * ncomp
    vj = s_off + j * ncomp
    # about the error at which the cost passes `stop` (a pre-check only: _over decides)
    limit = min(stop * base if scaled else base, cap)
    nan = False
    worst = 0.0
    if kind == ROTATION and interp == LINEAR:
        if tv_off >= 0 and travel[tv_off + cok[j]] - travel[tv_off + c0] >= max_travel:
            return math.inf
        # slerp plane of the two keys (kfusd.interpolate.slerp_frame), in scalars (no allocation per edge)
        ax, ay, az, aw = stored[vi], stored[vi + 1], stored[vi + 2], stored[vi + 3]
        bx, by, bz, bw = stored[vj], stored[vj + 1], stored[vj + 2], stored[vj + 3]
        n0 = math.sqrt(ax * ax + ay * ay + az * az + aw * aw)
        n1 = math.sqrt(bx * bx + by * by + bz * bz + bw * bw)
        ax, ay, az, aw = ax / n0, ay / n0, az / n0, aw / n0
        bx, by, bz, bw = bx / n1, by / n1, bz / n1, bw / n1
        cth = ax * bx + ay * by + az * bz + aw * bw
        if cth < 0.0:
            bx, by, bz, bw = -bx, -by, -bz, -bw
            cth = -cth
        if cth < min_dot:
            return math.inf
        ox, oy, oz, ow = bx - cth * ax, by - cth * ay, bz - cth * az, bw - cth * aw
        on = math.sqrt(ox * ox + oy * oy + oz * oz + ow * ow)
        if on > 1e-12:
            d = max(on, 1e-300)
            ox, oy, oz, ow = ox / d, oy / d, oz / d, ow / d
        else:
            ox, oy, oz, ow = 0.0, 0.0, 0.0, 0.0
        theta = math.acos(min(cth, 1.0))
        # the chord is sqrt(max(2 - 2 |dot|, 0)), decreasing in |dot|: track the smallest |dot|; the angle
        # 4 asin(chord / 2) passes `limit` about where |dot| falls below dot_limit (pre-check; _over decides)
        chord_limit = 2.0 * math.sin(limit / 4.0) if limit < 2.0 * math.pi else 2.0
        dot_limit = 1.0 - 0.5 * chord_limit * chord_limit
        least = math.inf
        for q in range(w):
            qq = q if w == full else (q * (full - 1)) // max(w - 1, 1)
            s = c0 + qq + 1
            phi = ((check_times[s] - ti) / td) * theta
            o = t_off + s * 4
            tx, ty, tz, tw = target[o], target[o + 1], target[o + 2], target[o + 3]
            a = tx * ax + ty * ay + tz * az + tw * aw
            b = tx * ox + ty * oy + tz * oz + tw * ow
            dt = abs(a * math.cos(phi) + b * math.sin(phi))
            if dt != dt:
                nan = True
            elif dt < least:
                least = dt
                if dt < dot_limit:
                    if _over(
                        4.0 * math.asin(min(math.sqrt(max(2.0 - 2.0 * dt, 0.0)) * 0.5, 1.0)), base, scaled, cap, stop
                    ):
                        return math.inf
                    dot_limit = dt
        worst_chord = math.sqrt(max(2.0 - 2.0 * least, 0.0)) if least < math.inf else 0.0
        worst = 4.0 * math.asin(min(worst_chord * 0.5, 1.0))
    else:
        pred = np.empty(ncomp)
        for q in range(w):
            qq = q if w == full else (q * (full - 1)) // max(w - 1, 1)
            s = c0 + qq + 1
            u = (check_times[s] - ti) / td
            if interp == STEP:
                for c in range(ncomp):
                    pred[c] = stored[vi + c]
            elif interp == CUBICSPLINE:  # glTF Hermite (kfusd.interpolate.hermite_basis)
                s2 = u * u
                s3 = s2 * u
                h0 = 2 * s3 - 3 * s2 + 1
                h1 = td * (s3 - 2 * s2 + u)
                h2 = -2 * s3 + 3 * s2
                h3 = td * (s3 - s2)
                for c in range(ncomp):
                    pred[c] = h0 * stored[vi + c] + h1 * tout[vi + c] + h2 * stored[vj + c] + h3 * tin[vj + c]
                if kind == ROTATION:
                    nn = 0.0
                    for c in range(ncomp):
                        nn += pred[c] * pred[c]
                    nn = math.sqrt(nn)
                    if nn < 1e-6:  # passes through zero: no rotation there
                        return math.inf
                    for c in range(ncomp):
                        pred[c] = pred[c] / max(nn, 1e-12)
            else:
                for c in range(ncomp):
                    pred[c] = stored[vi + c] + (stored[vj + c] - stored[vi + c]) * u
            o = t_off + s * ncomp
            if kind == ROTATION:
                am = 0.0
                ap = 0.0
                for c in range(ncomp):
                    dm = target[o + c] - pred[c]
                    dp = target[o + c] + pred[c]
                    am += dm * dm
                    ap += dp * dp
                e = 4.0 * math.asin(min(math.sqrt(min(am, ap)) * 0.5, 1.0))
            elif kind == TRANSLATION:
                e = 0.0
                for c in range(ncomp):
                    d = target[o + c] - pred[c]
                    e += d * d
                e = math.sqrt(e)
            else:
                e = 0.0
                for c in range(ncomp):
                    d = abs(target[o + c] - pred[c])
                    if d != d:
                        e = d
                        break
                    if d > e:
                        e = d
            if e != e:
                nan = True
            elif e > worst:
                worst = e
                if e > limit:
                    if _over(e, base, scaled, cap, stop):
                        return math.inf
                    limit = e
    if nan:
        return math.inf
    if worst > cap:
        return math.inf
    if scaled:
        cost = worst / base
        return math.inf if cost != cost else cost
    return 0.0 if worst <= base else math.inf


@njit(cache=True, nogil=True)
def _fill(reach: np.ndarray, g: int, i: int, lo: int, hi: int, span: int) -> None:
    for lv in range(lo, hi):
        reach[g, lv, i] = span


@njit(cache=True, nogil=True)
def reach_scan(
    reach: np.ndarray,
    levels: np.ndarray,
    live_levels: np.ndarray,
    spans: np.ndarray,
    dense_span: int,
    probe: int,
    known: np.ndarray,
    skip: np.ndarray,
    has_skip: bool,
    member_start: np.ndarray,
    kinds: np.ndarray,
    interps: np.ndarray,
    ncomps: np.ndarray,
    s_offs: np.ndarray,
    t_offs: np.ndarray,
    tv_offs: np.ndarray,
    bases: np.ndarray,
    scaleds: np.ndarray,
    caps: np.ndarray,
    stored: np.ndarray,
    tin: np.ndarray,
    tout: np.ndarray,
    target: np.ndarray,
    travel: np.ndarray,
    times: np.ndarray,
    check_times: np.ndarray,
    cok: np.ndarray,
    min_dot: float,
    max_travel: float,
    block: int = 1 << 30,
    part: int = 0,
    parts: int = 1,
) -> None:
    """Fill ``reach`` (G, L, N; rows N-1 and N-2 set, the rest at the dtype's maximum) with each (group,
    start) pair's prefix reach at every live level: spans ``spans`` tested in order (above ``dense_span``
    probed on ``probe`` samples), the running cost over them, each level's reach the last span tested before
    the running cost passed it (:func:`kfusd.reduce.reach.compute_reach`). ``known`` (G, N): spans up to which
    every edge is known to pass every level (resume); ``skip`` (G, N-2): known costs of edges (i, i+2), NaN
    where not known. Start keys are dealt in blocks of ``block``: this call fills the start keys i with
    ``(i // block) % parts == part`` (each pair is independent: threads filling the parts give the serial
    result)."""
    G = reach.shape[0]
    n = reach.shape[2]
    for g in range(G):
        live = live_levels[g]
        if live == 0:
            continue
        top = levels[live - 1]
        m0 = member_start[g]
        m1 = member_start[g + 1]
        for i in range(n - 2):
            if (i // block) % parts != part:
                continue
            lo = 0
            run = 0.0
            prev = 1
            kn = known[g, i]
            done = False
            for d in spans:
                if i + d > n - 1:  # the last key was reached with an earlier span
                    _fill(reach, g, i, lo, live, n - 1 - i)
                    done = True
                    break
                if kn < d:
                    if d == 2 and has_skip and skip[g, i] == skip[g, i]:
                        if skip[g, i] > run:
                            run = skip[g, i]
                    else:
                        p = probe if d > dense_span else 0
                        for k in range(m0, m1):
                            c = edge_cost(
                                kinds[k],
                                interps[k],
                                ncomps[k],
                                stored,
                                s_offs[k],
                                tin,
                                tout,
                                target,
                                t_offs[k],
                                travel,
                                tv_offs[k],
                                bases[k],
                                scaleds[k],
                                caps[k],
                                times,
                                check_times,
                                cok,
                                i,
                                i + d,
                                p,
                                top,
                                min_dot,
                                max_travel,
                            )
                            if c > run:
                                run = c
                                if run > top:
                                    break
                new_lo = np.searchsorted(levels, run)
                if new_lo > live:
                    new_lo = live
                if new_lo > lo:  # levels [lo, new_lo) stop at the previous span tested
                    _fill(reach, g, i, lo, new_lo, prev)
                lo = new_lo
                if lo >= live:
                    done = True
                    break
                prev = d
            if not done:  # alive at the longest span tested
                _fill(reach, g, i, lo, live, min(prev, n - 1 - i))


_KIND_CODE = {Kind.ROTATION: ROTATION, Kind.TRANSLATION: TRANSLATION, Kind.SCALE: SCALE}
_INTERP_CODE = {
    Interpolation.LINEAR: LINEAR,
    Interpolation.STEP: STEP,
    Interpolation.CUBICSPLINE: CUBICSPLINE,
}


@dataclass
class PackedMembers:
    """The members of groups sharing one grid, flattened for :func:`kfusd.reduce.reach_scan`: group g's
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
        np.array([_KIND_CODE.get(m.kind, WEIGHTS) for m in members], dtype=np.int64),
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
