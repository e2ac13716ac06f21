"""Compiled kernels of the reduction core (numba, ``cache=True``): the reach scan's inner loops.

:func:`reach_scan` is the scan behind :func:`kfusd.reduce.reach.compute_reach`, one loop per (group, start key)
over the spans to test; :func:`edge_cost` is one edge's format-true cost, the arithmetic of
:mod:`kfusd.reduce.edges` (``_segment_errors`` and ``_to_cost``) for one member and one edge, sample by sample.

Why it is fast where the vectorized scan was not: no work arrays (a vectorized span costs a gather of every
interior sample of every live (group, start) pair), and early exits: an edge stops at the first sample whose
error puts the pair above its highest live level (the pair dies there whatever the rest of the edge costs),
and a pair stops at its first such edge. Per start key the work is at most DENSE_SPAN^2 / 2 samples plus
PROBE_SAMPLES per probed span (~30 spans up to 1,024 keys): bounded, whatever the span length.

Members are passed flattened (see :func:`kfusd.reduce.reach.pack_members`): per member its kind and
interpolation codes, component count, and offsets into flat arrays of stored keys (N x C), tangents (N x C),
original values at the check times (Mc x C) and cumulative turn (Mc).

Compiled code is cached next to this file (``__pycache__``), or, where that is read-only (a system
site-packages), in numba's user cache directory (``NUMBA_CACHE_DIR`` overrides): the first run on a machine
compiles (a few seconds), later runs load.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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
        # slerp plane of the two keys (kfusd.interpolate.slerp_frame)
        n0 = 0.0
        n1 = 0.0
        for c in range(4):
            n0 += stored[vi + c] * stored[vi + c]
            n1 += stored[vj + c] * stored[vj + c]
        n0 = math.sqrt(n0)
        n1 = math.sqrt(n1)
        e1 = np.empty(4)
        qj = np.empty(4)
        cth = 0.0
        for c in range(4):
            e1[c] = stored[vi + c] / n0
            qj[c] = stored[vj + c] / n1
        for c in range(4):
            cth += e1[c] * qj[c]
        if cth < 0.0:
            for c in range(4):
                qj[c] = -qj[c]
            cth = -cth
        if cth < min_dot:
            return math.inf
        e2 = np.empty(4)
        on = 0.0
        for c in range(4):
            e2[c] = qj[c] - cth * e1[c]
            on += e2[c] * e2[c]
        on = math.sqrt(on)
        for c in range(4):
            e2[c] = e2[c] / max(on, 1e-300) if on > 1e-12 else 0.0
        theta = math.acos(min(cth, 1.0))
        # the chord at which the angle passes `limit`: angle = 4 asin(chord / 2)
        chord_limit = 2.0 * math.sin(limit / 4.0) if limit < 2.0 * math.pi else math.inf
        worst_chord = 0.0
        for q in range(w):
            qq = q if w == full else (q * (full - 1)) // max(w - 1, 1)
            s = c0 + qq + 1
            u = (check_times[s] - ti) / td
            phi = u * theta
            o = t_off + s * 4
            a = target[o] * e1[0] + target[o + 1] * e1[1] + target[o + 2] * e1[2] + target[o + 3] * e1[3]
            b = target[o] * e2[0] + target[o + 1] * e2[1] + target[o + 2] * e2[2] + target[o + 3] * e2[3]
            dt = abs(a * math.cos(phi) + b * math.sin(phi))
            chord = math.sqrt(max(2.0 - 2.0 * dt, 0.0))
            if chord != chord:
                nan = True
            elif chord > worst_chord:
                worst_chord = chord
                if chord > chord_limit:
                    if _over(4.0 * math.asin(min(chord * 0.5, 1.0)), base, scaled, cap, stop):
                        return math.inf
                    chord_limit = chord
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
) -> None:
    """Fill ``reach`` (G, L, N; rows N-1 and N-2 set, the rest at the dtype's maximum) with each (group,
    start) pair's prefix reach at every live level: spans ``spans`` tested in order (above ``dense_span``
    probed on ``probe`` samples), the running cost over them, each level's reach the last span tested before
    the running cost passed it (:func:`kfusd.reduce.reach.compute_reach`). ``known`` (G, N): spans up to which
    every edge is known to pass every level (resume); ``skip`` (G, N-2): known costs of edges (i, i+2), NaN
    where not known."""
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
