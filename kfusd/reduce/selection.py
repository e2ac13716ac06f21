"""Per-group key selection: which of a group's original keys to keep so that every member stays within its
tolerance at every check time, played back with the format's own interpolation.

Vocabulary:

- A *group* is a set of tracks that must keep identical key times (:attr:`kfusd.model.Track.group`). Its
  members share ``times`` (N keys); errors are checked at ``check_times`` (the clip's sample times, a superset).
- An *edge* (i, j), i < j, means "keep keys i and j and drop everything between". Its *cost* is the largest,
  over members and over the check times strictly between ``times[i]`` and ``times[j]``, of the member's error
  divided by its base tolerance (see :class:`Tolerance`). A selection at multiplier ``m`` may use an edge iff
  its cost is <= m.
- Errors are format-true: LINEAR rotations are shortest-path slerped between the stored key values, other
  LINEAR channels lerped, STEP holds key i, CUBICSPLINE is glTF's Hermite with the stored tangents (scaled
  by the new, longer segment duration). A LINEAR rotation edge over which the original turns
  ``MAX_SEGMENT_DEG`` or more (summed along its samples) is never used, whatever the tolerance: slerp takes
  the short way, so such a segment cannot play the motion, and near 180 degrees which way is short is decided
  by float rounding.

The fast selection (:func:`select_keys`) uses, for each start key i and each multiplier level, the *prefix
reach*: the largest j such that every edge (i, i+1..j) is usable. On that graph the fewest-keys path from the
first key to the last is found exactly by jumping, from each kept key, to the key in its reach that reaches
farthest. Reaches are computed once for all levels by scanning spans d = 2, 3, ... vectorized over every
(group, start) pair still alive; a pair dies when its running cost exceeds the top level, or at ``max_span``.
Cost is therefore about (keys x mean reach^2 x members), linear in frames for a given tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kfusd import quat
from kfusd.interpolate import evaluate, play_segments, slerp_frame, slerp_terms
from kfusd.model import Clip, Interpolation, Kind, Track
from kfusd.storage import stored

MAX_SEGMENT_DEG = 170.0
"""Most the original may turn (summed over its samples) within one kept LINEAR rotation segment; the two keys
are then at most this far apart too (|dot| >= cos(85 deg) = 0.087)."""
MIN_SEGMENT_DOT = float(np.cos(np.radians(MAX_SEGMENT_DEG / 2.0)))
_MAX_TRAVEL = float(np.radians(MAX_SEGMENT_DEG))

DEFAULT_MAX_SPAN = 1024
"""Longest edge the fast selection considers, in keys: a hold longer than this keeps a key every 1024."""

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


@dataclass
class Member:
    """One track of a group, prepared for selection."""

    track: Track
    target: np.ndarray
    """The original's values at the group's check times (Mc, C); rotations unit length."""
    keys: np.ndarray
    """Key values as stored (N, C); LINEAR rotations made sign-continuous (playback does not change)."""
    in_tangents: np.ndarray | None
    out_tangents: np.ndarray | None
    tolerance: Tolerance
    const_value: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """The value kept when the track collapses to a constant (one of its original key values)."""
    travel: np.ndarray | None = None
    """LINEAR rotations: the original's cumulative turn (radians) at each check time (Mc,)."""

    @property
    def kind(self) -> Kind:
        return self.track.kind

    @property
    def interpolation(self) -> Interpolation:
        return self.track.interpolation


@dataclass
class Group:
    """A key-sharing group prepared for selection."""

    name: str
    members: list[Member]
    times: np.ndarray
    """Key times (N,), seconds, shared by every member."""
    check_times: np.ndarray
    """Where errors are checked (Mc,): the clip's sample times."""
    check_of_key: np.ndarray
    """Index into ``check_times`` of each key time (N,)."""
    min_keys: int
    """Fewest keys the format allows: 1, or 2 when a member is CUBICSPLINE (glTF needs 2)."""
    const_cost: float = float("inf")
    """Cost of collapsing every member to its constant value (see Member.const_value)."""
    skip_cost: np.ndarray | None = None
    """(N - 2,) cost of edge (i, i + 2), if known (NaN where not): what :func:`free_runs` measured, which the
    reach scan's first span reuses."""

    @property
    def n(self) -> int:
        return len(self.times)

    @property
    def still(self) -> bool:
        """True when no member moves at all (every original value identical)."""
        return all(bool(np.all(m.track.values == m.track.values[0])) for m in self.members)


# ---- format-true errors ---------------------------------------------------------------------------------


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


# ---- preparing groups -----------------------------------------------------------------------------------


def _const_value(track: Track, keys: np.ndarray) -> np.ndarray:
    """An original key value that is close to all of a track's values: the one nearest the mid-range."""
    if track.kind == Kind.ROTATION:
        mean = quat.normalize(np.sum(keys, axis=0))
        if not np.all(np.isfinite(mean)):
            return keys[0].copy()
        return keys[int(np.argmax(np.abs(keys @ mean)))].copy()
    mid = 0.5 * (keys.min(axis=0) + keys.max(axis=0))
    return keys[int(np.argmin(np.max(np.abs(keys - mid), axis=-1)))].copy()


def prepare_groups(clip: Clip, tolerances: dict[str, Tolerance], check_times: np.ndarray) -> list[Group]:
    """Build one :class:`Group` per key-sharing group of ``clip``, in the clip's group order.

    Raises ValueError when members of one group do not share key times (the model's contract).
    """
    check_times = np.asarray(check_times, dtype=np.float64)
    groups = []
    for name, tracks in clip.groups().items():
        times = tracks[0].times
        for t in tracks[1:]:
            if t.keys != len(times) or not np.array_equal(t.times, times):
                raise ValueError(f"group {name!r}: tracks {tracks[0].id!r} and {t.id!r} have different key times")
        idx = np.searchsorted(check_times, times)
        if np.any(idx >= len(check_times)) or not np.allclose(
            check_times[np.minimum(idx, len(check_times) - 1)], times
        ):
            raise ValueError(f"group {name!r}: key times are not among the check times")
        members = []
        for t in tracks:
            keys = stored(t.values, t.storage)
            if t.kind == Kind.ROTATION and t.interpolation != Interpolation.CUBICSPLINE:
                keys = quat.make_continuous(keys)
            same = len(times) == len(check_times)  # key times are among the check times: same means equal
            target = t.values.copy() if same else evaluate(t, check_times)
            if t.kind == Kind.ROTATION:
                target = quat.normalize(target)
            tin = None if t.in_tangents is None else stored(t.in_tangents, t.storage)
            tout = None if t.out_tangents is None else stored(t.out_tangents, t.storage)
            travel = None
            if t.kind == Kind.ROTATION and t.interpolation == Interpolation.LINEAR:
                travel = np.concatenate([[0.0], np.cumsum(quat.angle(target[:-1], target[1:]))])
            m = Member(t, target, keys, tin, tout, tolerances[t.id], travel=travel)
            m.const_value = _const_value(t, keys)
            members.append(m)
        cubic = any(t.interpolation == Interpolation.CUBICSPLINE for t in tracks)
        g = Group(name, members, times, check_times, idx.astype(np.int64), 2 if cubic and len(times) >= 2 else 1)
        g.const_cost = constant_cost(g)
        groups.append(g)
    return groups


def constant_cost(group: Group) -> float:
    """Cost of playing every member as its constant value at every check time."""
    cost = 0.0
    for m in group.members:
        target = m.target
        pred = m.const_value[None, :]
        if m.kind == Kind.ROTATION:
            pred = quat.normalize(pred)
        err = _error(m.kind, target, np.broadcast_to(pred, target.shape))
        cost = max(cost, float(np.max(_to_cost(err, m.tolerance), initial=0.0)))
    return cost


# ---- edge costs ------------------------------------------------------------------------------------------


@dataclass
class _Stack:
    """Members of one (kind, interpolation, components) class across the groups of a batch, stacked."""

    kind: Kind
    interp: Interpolation
    target: np.ndarray  # (K, Mc, C)
    keys: np.ndarray  # (K, N, C)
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
            classes.setdefault((m.kind, m.interpolation, m.keys.shape[1]), []).append((gi, m))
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
                np.stack([m.keys for m in ms]),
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
    probe: int | None = None,
) -> np.ndarray:
    """Normalized cost (n,) of edges (i, j) for stack members k: worst over the interior check times (with
    ``probe``: over at most that many of them, evenly spread, first and last interior included).

    Interiors may differ in length (ragged): they are flattened, evaluated, and reduced per item."""
    n = len(k)
    c0 = cok[i]
    width = cok[j] - c0 - 1
    has = width > 0
    out = np.zeros(n)
    if not has.any():
        return out
    items = np.nonzero(has)[0]
    full = width[items]
    w = full if probe is None else np.minimum(full, probe)
    first = np.concatenate([[0], np.cumsum(w)[:-1]])
    owner = np.repeat(np.arange(len(items)), w)
    q = np.arange(int(w.sum())) - first[owner]  # 0..w-1 within each item
    if probe is not None:  # spread w of the full interior's positions 0..full-1
        q = (q * (full[owner] - 1)) // np.maximum(w[owner] - 1, 1)
    s = c0[items][owner] + q + 1
    ki, ii, jj = k[items], i[items], j[items]
    ti = times[ii]
    tj = times[jj]
    vi = st.keys[ki, ii]
    vj = st.keys[ki, jj]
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
    probe: int | None = None,
) -> np.ndarray:
    """Cost (A,) of edges (i, j) of groups g: the worst member of each group (``probe``: see
    :func:`_stack_item_costs`)."""
    cost = np.zeros(len(g))
    width = np.maximum(cok[j] - cok[i] - 1, 1)
    if probe is not None:
        width = np.minimum(width, probe)
    for st in stacks:
        cnt = st.count[g]
        pairs = np.nonzero(cnt)[0]
        if len(pairs) == 0:
            continue
        work = width[pairs] * cnt[pairs] * st.keys.shape[2]
        chunk = (np.cumsum(work) - work) // _CHUNK_ELEMENTS
        cuts = np.concatenate([[0], np.flatnonzero(np.diff(chunk)) + 1, [len(pairs)]])
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            pp = pairs[a:b]
            c = cnt[pp]
            rep = np.repeat(np.arange(len(pp)), c)
            first = np.concatenate([[0], np.cumsum(c)[:-1]])
            k = st.offset[g[pp]][rep] + (np.arange(len(rep)) - first[rep])
            item = _stack_item_costs(st, k, i[pp][rep], j[pp][rep], times, check_times, cok, probe)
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


def sample_costs(group: Group, keys: np.ndarray) -> np.ndarray:
    """Normalized cost at every check time (Mc,) of keeping only ``keys`` (sorted key indices, first and last
    included): the worst member, played between the kept keys."""
    keys = np.asarray(keys, dtype=np.int64)
    out = np.zeros(len(group.check_times))
    for m in group.members:
        t = m.track
        kept = t.with_keys(
            group.times[keys],
            m.keys[keys],
            None if m.in_tangents is None else m.in_tangents[keys],
            None if m.out_tangents is None else m.out_tangents[keys],
        )
        pred = evaluate(kept, group.check_times)
        if m.kind == Kind.ROTATION:
            pred = quat.normalize(pred)
        out = np.maximum(out, _to_cost(_error(m.kind, m.target, pred), m.tolerance))
    return out


# ---- candidate keys: a lossless pre-pass ----------------------------------------------------------------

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
            m.keys[:-2],
            m.keys[2:],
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


def restrict(group: Group, keys: np.ndarray) -> Group:
    """The same group with only the key indices ``keys`` available (check times unchanged)."""
    members = [
        Member(
            m.track,
            m.target,
            m.keys[keys],
            None if m.in_tangents is None else m.in_tangents[keys],
            None if m.out_tangents is None else m.out_tangents[keys],
            m.tolerance,
            m.const_value,
            m.travel,
        )
        for m in group.members
    ]
    skip = None
    if group.skip_cost is not None and len(keys) > 2:  # an edge (i, i+2) of the view that is one of the group's
        skip = np.full(len(keys) - 2, np.nan)
        same = keys[2:] - keys[:-2] == 2
        skip[same] = group.skip_cost[keys[:-2][same]]
    return Group(
        group.name,
        members,
        group.times[keys],
        group.check_times,
        group.check_of_key[keys],
        group.min_keys,
        group.const_cost,
        skip,
    )


# ---- prefix reach over multiplier levels ----------------------------------------------------------------

DENSE_SPAN = 32
"""Spans up to this many (candidate) keys are all tested; longer ones only at ~12% steps and on at most
PROBE_SAMPLES of their interior samples, and a kept long edge is re-verified exactly (and replaced by a dense
path if it fails)."""
PROBE_SAMPLES = 48
"""Interior samples a long span's probe looks at (evenly spread)."""


def _same_grid(a: Group, b: Group) -> bool:
    return (
        a.n == b.n
        and np.array_equal(a.times, b.times)
        and len(a.check_times) == len(b.check_times)
        and np.array_equal(a.check_times, b.check_times)
    )


def batches(groups: list[Group]) -> list[list[int]]:
    """Indices of groups that share key and check times (they are scanned together)."""
    out: list[list[int]] = []
    for gi, g in enumerate(groups):
        for b in out:
            if _same_grid(groups[b[0]], g):
                b.append(gi)
                break
        else:
            out.append([gi])
    return out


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


def select_keys(group: Group, span: np.ndarray | None, level: float) -> np.ndarray | None:
    """Kept key indices of ``group`` at multiplier ``level``, given its prefix reach spans at that level
    (:func:`compute_reach`); None means "collapse to the constant" (the fewest keys the format allows).

    Edges longer than DENSE_SPAN were only probed: each one used is re-verified exactly, and one that fails is
    replaced by the fewest-keys path through that stretch using only fully tested spans.
    """
    if group.const_cost <= level:
        return None
    if group.n <= 2 or span is None:
        return np.arange(group.n, dtype=np.int64)
    path = jump_path(span)
    gaps = np.diff(path)
    long_edges = np.flatnonzero(gaps > DENSE_SPAN)
    if len(long_edges) == 0:
        return path
    costs = edge_costs(group, path[long_edges], path[long_edges + 1])
    failed = long_edges[costs > level]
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


# ---- exact key counts (budget mode) ---------------------------------------------------------------------


def segment_sample_costs(group: Group, a: int, b: int, stacks: list[_Stack] | None = None) -> np.ndarray:
    """Cost at each check time strictly between keys a and b (worst member) when both are kept and nothing
    between: shape (check_of_key[b] - check_of_key[a] - 1,)."""
    cok = group.check_of_key
    s = np.arange(cok[a] + 1, cok[b])
    out = np.zeros(len(s))
    if len(s) == 0:
        return out
    ta, tb = group.times[a], group.times[b]
    for st in stacks if stacks is not None else _stacks([group]):
        k = st.keys.shape[0]
        u = np.broadcast_to((group.check_times[s] - ta) / (tb - ta), (k, len(s)))
        pred, bad = _predict(
            st.kind,
            st.interp,
            st.keys[:, a],
            st.keys[:, b],
            u,
            np.full(k, tb - ta),
            None if st.tout is None else st.tout[:, a],
            None if st.tin is None else st.tin[:, b],
        )
        err = _error(st.kind, st.target[:, s], pred)
        if st.travel is not None:
            bad |= st.travel[:, cok[b]] - st.travel[:, cok[a]] >= _MAX_TRAVEL
        err = np.where(bad[:, None], np.inf, err)
        cost = _to_cost(err, (st.base[:, None], st.scaled[:, None], st.cap[:, None]))
        out = np.maximum(out, cost.max(axis=0))
    return out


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
        for k in range(st.keys.shape[0]):
            pred, bad = _predict(
                st.kind,
                st.interp,
                st.keys[k, ii],
                st.keys[k, jj],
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


def _split_key(group: Group, a: int, b: int, sample: int) -> int:
    """The key strictly between a and b whose check time is nearest ``sample`` (the middle if unusable)."""
    cok = group.check_of_key
    if sample < 0:
        sample = (int(cok[a]) + int(cok[b])) // 2
    inner = np.arange(a + 1, b)
    pos = int(np.searchsorted(cok[inner], sample))
    cand = [int(inner[p]) for p in (pos - 1, pos) if 0 <= p < len(inner)]
    return min(cand, key=lambda k: abs(int(cok[k]) - sample))


def add_keys(group: Group, keys: np.ndarray, target: int) -> np.ndarray:
    """Add keys to the selection ``keys`` (sorted, first and last included) until it has ``target``: split the
    segments holding the worst check times, at the key nearest each (in rounds of up to half of what is
    still missing, worst segments first; a segment that cannot be used at all is split in the middle)."""
    keys = np.asarray(keys, dtype=np.int64)
    known: dict[tuple[int, int], tuple[float, int]] = {}
    while len(keys) < target:
        a, b = keys[:-1], keys[1:]
        split_ok = np.flatnonzero(b - a >= 2)
        if len(split_ok) == 0:
            break
        todo = [q for q in split_ok if (int(a[q]), int(b[q])) not in known]
        if todo:
            cost, worst = edge_worst(group, a[todo], b[todo])
            for q, c, w in zip(todo, cost, worst, strict=True):
                known[(int(a[q]), int(b[q]))] = (float(c), int(w))
        costs = np.array([known[(int(a[q]), int(b[q]))][0] for q in split_ok])
        take = split_ok[np.argsort(-costs, kind="stable")[: max(1, (target - len(keys) + 1) // 2)]]
        new = [_split_key(group, int(a[q]), int(b[q]), known[(int(a[q]), int(b[q]))][1]) for q in take]
        keys = np.union1d(keys, new)
    return keys


def remove_keys(group: Group, keys: np.ndarray, target: int) -> np.ndarray:
    """Remove keys from ``keys`` (sorted, first and last kept) until ``target`` remain: the keys whose removal
    gives the cheapest merged segments, in rounds of up to half of the excess (never two neighbours in one
    round)."""
    keys = np.asarray(keys, dtype=np.int64)
    target = max(target, min(2, len(keys)))
    known: dict[tuple[int, int], float] = {}
    while len(keys) > target:
        prev, nxt = keys[:-2], keys[2:]
        todo = [q for q in range(len(prev)) if (int(prev[q]), int(nxt[q])) not in known]
        if todo:
            cost = edge_costs(group, prev[todo], nxt[todo])
            for q, c in zip(todo, cost, strict=True):
                known[(int(prev[q]), int(nxt[q]))] = float(c)
        costs = np.array([known[(int(p), int(q))] for p, q in zip(prev, nxt, strict=True)])
        limit = max(1, (len(keys) - target + 1) // 2)
        drop: list[int] = []
        taken = np.zeros(len(keys), dtype=bool)
        for q in np.argsort(costs, kind="stable"):
            k = q + 1  # the interior key between prev[q] and nxt[q]
            if taken[k - 1] or taken[k + 1]:
                continue
            taken[k] = True
            drop.append(k)
            if len(drop) >= limit:
                break
        keys = np.delete(keys, drop)
    return keys
