"""Budget mode (``--keep F``): a whole-file key budget.

The output holds ``round(F * all keys)`` keys (all keys: :attr:`kfusd.model.Clip.keys` of the input), spread over
the key-sharing groups so that the largest normalized error is smallest (:func:`whole_file_selection`): one
common level for every group (the base tolerances share the world-space bound out over the hierarchy, so a
common multiplier is a common share of the world error), the smallest whose selections fit the budget, then the
keys left over split the worst segments of the whole file, one at a time. A group that does not move keeps the
format's minimum, so its share goes to the groups that move. A group's key time costs one key per member (a USD
array of 27 joints pays 27), so the total is exact to within one key time of a group.

:func:`per_group_selection` is issue 5's rule (``round(F * N)`` keys in every group that moves, whatever it
needs), kept as the reference the whole-file budget is measured against (``tests/test_timesets_keep.py``).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable

import numpy as np

from kfusd.reduce.edges import edge_costs, edge_worst
from kfusd.reduce.groups import Group
from kfusd.reduce.planner import LEVEL_STEP, Planner, multiplier_grid

BUDGET_SPAN_FACTOR = 4
"""Budget mode considers edges up to this many times the average span the budget leaves (N / target). The scan's
cost grows with the square of the span: on CMU 01_01 at ``--keep 0.25``, 8 took 11.3 s for 8.45 mm, 4 took
5.4 s for 8.76 mm (a loaded machine)."""

BUDGET_LEVELS = (-10 * LEVEL_STEP, 10 * LEVEL_STEP)
"""The level range budget mode searches (multipliers 2^-10 .. 2^10 on the base tolerances)."""


def budget_planner(
    planner: type[Planner], groups: list[Group], keep: float, max_span: int, batched: bool = True
) -> Planner:
    """The planner budget mode selects with: the budget's level range, and edges up to
    :data:`BUDGET_SPAN_FACTOR` times the average span the budget leaves (spans far longer are never worth their
    scan), at most ``max_span``. ``batched``: groups on one grid scanned together (the whole-file budget asks
    every group for the same levels; the per-group rule climbs each group alone)."""
    budget_span = max((int(np.ceil(BUDGET_SPAN_FACTOR * g.n / _target(keep, g))) for g in groups), default=2)
    return planner(groups, multiplier_grid(*BUDGET_LEVELS), min(max_span, max(budget_span, 2)), batched=batched)


def _target(keep: float, group: Group) -> int:
    want = int(np.floor(keep * group.n + 0.5))
    return int(min(max(want, group.min_keys), group.n))


def per_group_selection(planner: Planner, keep: float) -> list[np.ndarray | None]:
    """Issue 5's rule, the reference: per group that moves, the smallest level with at most ``round(keep * N)``
    keys, then exact adjustment (:func:`add_keys`, :func:`remove_keys`)."""
    out: list[np.ndarray | None] = []
    for gi, g in enumerate(planner.groups):
        target = _target(keep, g)
        if g.still:  # does not move at all: the format minimum, whatever the budget
            out.append(None)
            continue
        if target >= g.n:
            out.append(np.arange(g.n, dtype=np.int64))
            continue
        if target <= g.min_keys and (target == 1 or g.min_keys == 2):
            # the fewest keys the format allows: the constant, or first and last if that is better
            if target == 2 and g.n >= 2:
                out.append(_best_two(g))
            else:
                out.append(None)
            continue
        lo = _smallest_level_within(planner, gi, target, start=10 * LEVEL_STEP)
        sel = planner.keys(gi, lo)
        if sel is None:
            sel = np.array([0, g.n - 1], dtype=np.int64)
        if len(sel) < target:
            sel = add_keys(g, sel, target)
        elif len(sel) > target:
            sel = remove_keys(g, sel, target)
        out.append(sel)
    return out


def _smallest_level_within(planner: Planner, gi: int, target: int, start: int) -> int:
    """Smallest level index whose selection of group gi has at most ``target`` keys (see :func:`_smallest_level`)."""
    return _smallest_level(lambda level: planner.count(gi, level), len(planner.multipliers) - 1, target, start)


def _smallest_level(
    count: Callable[[int], int], top: int, target: int, start: int, max_step: int = 2 * LEVEL_STEP
) -> int:
    """Smallest level in 0..top whose ``count`` is at most ``target`` (counts fall as the level rises), or
    ``top`` if none is. Steps up from ``start`` one doubling at a time, so the reach is only computed as high as
    needed (its scan cost grows fast with the level; at most ``max_step`` levels a step), or gallops down; then
    bisects."""
    if count(start) <= target:
        hi, step, lo = start, LEVEL_STEP, None
        while lo is None and hi > 0:
            nxt = max(hi - step, 0)
            if count(nxt) <= target:
                hi, step = nxt, step * 2
            else:
                lo = nxt
        if lo is None:
            return 0
    else:
        lo, hi = start, None
        seen = [(start, count(start))]
        while hi is None and lo < top:
            step = LEVEL_STEP
            if len(seen) >= 2:  # secant on log(count) against the level, aimed a little short of the target
                (l1, c1), (l2, c2) = seen[-2], seen[-1]
                slope = (np.log(c2) - np.log(c1)) / (l2 - l1)
                if slope < 0:
                    step = int(np.clip(np.floor(0.9 * np.log(max(target, 1) / c2) / slope), 1, max_step))
            nxt = min(lo + step, top)
            got = count(nxt)
            seen.append((nxt, got))
            if got <= target:
                hi = nxt
            else:
                lo = nxt
        if hi is None:
            return top
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if count(mid) <= target:
            hi = mid
        else:
            lo = mid
    return hi


def whole_file_selection(planner: Planner, keep: float, total_keys: int) -> tuple[list[np.ndarray | None], dict]:
    """The whole-file budget (see the module docstring): selections of ``planner.groups`` holding
    ``round(keep * total_keys)`` keys in all (a key time of a group counts once per member; exact to within one
    key time of a group), and what was done (``target_keys``, ``keys``, the common ``multiplier``, the keys
    ``added`` or ``removed`` after it)."""
    groups = planner.groups
    width = [len(g.members) for g in groups]
    target = int(np.floor(keep * total_keys + 0.5))
    still = [g.still for g in groups]

    def total(level: int) -> int:
        return sum((g.min_keys if still[gi] else planner.count(gi, level)) * width[gi] for gi, g in enumerate(groups))

    top = len(planner.multipliers) - 1
    # from m = 1, a doubling at most per step: the whole clip's reach is scanned as high as a step overshoots
    level = _smallest_level(total, top, target, start=-BUDGET_LEVELS[0], max_step=LEVEL_STEP)
    selection = [None if still[gi] else planner.keys(gi, level) for gi in range(len(groups))]
    have = total(level)
    info = {"target_keys": target, "multiplier": float(planner.multipliers[level]), "added": 0, "removed": 0}
    if have < target:
        selection, info["added"] = _fill(groups, selection, width, target - have, still)
    elif have > target:
        selection, info["removed"] = _trim(groups, selection, width, have - target)
    for gi, g in enumerate(groups):  # at the format's 2-key minimum: the constant, or first and last if better
        if not still[gi] and g.min_keys == 2 and g.n >= 2 and (selection[gi] is None or len(selection[gi]) == 2):
            selection[gi] = _best_two(g)
    info["keys"] = have + info["added"] - info["removed"]
    return selection, info


def _fill(
    groups: list[Group], selection: list[np.ndarray | None], width: list[int], budget: int, still: list[bool]
) -> tuple[list[np.ndarray | None], int]:
    """Spend ``budget`` keys splitting the worst segments of the whole file at the key nearest their worst check
    time, worst first, in rounds of up to half of what is left (a group whose key time costs more than what is
    left is passed over). Returns the selections and the keys added."""
    heap: list[tuple[float, int, int, int, int]] = []  # (-cost, group, a, b, worst check index)
    kept: list[np.ndarray | None] = list(selection)

    def push(gi: int, a: np.ndarray, b: np.ndarray) -> None:
        ok = b - a >= 2
        a, b = a[ok], b[ok]
        if len(a):
            cost, worst = edge_worst(groups[gi], a, b)
            for q in range(len(a)):
                heapq.heappush(heap, (-float(cost[q]), gi, int(a[q]), int(b[q]), int(worst[q])))

    for gi, g in enumerate(groups):
        if still[gi] or g.n < 2:
            continue
        sel = kept[gi]
        if sel is None:  # collapsed: its first step is the constant -> first and last keys
            heapq.heappush(heap, (-float(g.const_cost), gi, -1, -1, -1))
        else:
            push(gi, sel[:-1], sel[1:])
    left = budget
    added: dict[int, list[int]] = {}
    while heap and left > 0:
        # a round splits up to half of what is left, worst first; the new segments are priced per group at once
        room = max(1, left // 2)
        new: dict[int, list[tuple[int, int]]] = {}
        while heap and left > 0 and room > 0:
            _, gi, a, b, worst = heapq.heappop(heap)
            g = groups[gi]
            if a < 0:  # a collapsed group: keep its first and last keys
                step = (2 - g.min_keys) * width[gi]
                if step > left:
                    continue
                kept[gi] = np.array([0, g.n - 1], dtype=np.int64)
                new.setdefault(gi, []).append((0, g.n - 1))
            else:
                step = width[gi]
                if step > left:
                    continue
                c = _split_key(g, a, b, worst)
                added.setdefault(gi, []).append(c)
                new.setdefault(gi, []).extend([(a, c), (c, b)])
            left -= step
            room -= step
        for gi, pairs in new.items():
            ab = np.array(pairs, dtype=np.int64)
            push(gi, ab[:, 0], ab[:, 1])
    for gi, keys in added.items():
        kept[gi] = np.union1d(kept[gi], keys)
    return kept, budget - left


def _trim(
    groups: list[Group], selection: list[np.ndarray | None], width: list[int], excess: int
) -> tuple[list[np.ndarray | None], int]:
    """Remove ``excess`` keys (or up to one key time of a group less) where merging costs least in the whole
    file, in rounds (never two neighbours of one group in a round); a group down to its first and last keys
    may collapse to its constant. Returns the selections and the keys removed."""
    kept: list[np.ndarray | None] = list(selection)
    removed = 0
    while removed < excess:
        options: list[tuple[float, int, int]] = []  # (cost, group, key position; -1: collapse)
        for gi, (g, sel) in enumerate(zip(groups, kept, strict=True)):
            if sel is None:
                continue
            if len(sel) > 2:
                cost = edge_costs(g, sel[:-2], sel[2:])
                options += [(float(c), gi, q + 1) for q, c in enumerate(cost)]
            elif g.min_keys == 1:
                options.append((float(g.const_cost), gi, -1))
        if not options:
            break
        options.sort()
        taken: dict[int, set[int]] = {}
        for _, gi, k in options:
            if removed >= excess:
                break
            near = taken.setdefault(gi, set())
            if k in near or k - 1 in near or k + 1 in near or (k < 0 and near) or -1 in near:
                continue
            near.add(k)
            removed += width[gi] * (len(kept[gi]) - groups[gi].min_keys if k < 0 else 1)  # type: ignore[arg-type]
        for gi, near in taken.items():
            kept[gi] = None if -1 in near else np.delete(kept[gi], sorted(near))  # type: ignore[arg-type]
    return kept, removed


def _best_two(g: Group) -> np.ndarray | None:
    ends = float(edge_costs(g, np.array([0]), np.array([g.n - 1]))[0])
    return None if g.const_cost <= ends else np.array([0, g.n - 1], dtype=np.int64)


def _split_key(group: Group, a: int, b: int, sample: int) -> int:
    """The key strictly between a and b whose check time is nearest ``sample`` (the middle if unusable)."""
    cok = group.check_of_key
    if sample < 0:
        sample = (int(cok[a]) + int(cok[b])) // 2
    inner = np.arange(a + 1, b)
    pos = int(np.searchsorted(cok[inner], sample))
    cand = [int(inner[p]) for p in (pos - 1, pos) if 0 <= p < len(inner)]
    return min(cand, key=lambda k: abs(int(cok[k]) - sample))


def add_keys(group: Group, kept: np.ndarray, target: int) -> np.ndarray:
    """Add keys to the selection ``kept`` (sorted, first and last included) until it has ``target``: split the
    segments holding the worst check times, at the key nearest each (in rounds of up to half of what is
    still missing, worst segments first; a segment that cannot be used at all is split in the middle)."""
    kept = np.asarray(kept, dtype=np.int64)
    known: dict[tuple[int, int], tuple[float, int]] = {}
    while len(kept) < target:
        a, b = kept[:-1], kept[1:]
        split_ok = np.flatnonzero(b - a >= 2)
        if len(split_ok) == 0:
            break
        todo = [q for q in split_ok if (int(a[q]), int(b[q])) not in known]
        if todo:
            cost, worst = edge_worst(group, a[todo], b[todo])
            for q, c, w in zip(todo, cost, worst, strict=True):
                known[(int(a[q]), int(b[q]))] = (float(c), int(w))
        costs = np.array([known[(int(a[q]), int(b[q]))][0] for q in split_ok])
        take = split_ok[np.argsort(-costs, kind="stable")[: max(1, (target - len(kept) + 1) // 2)]]
        new = [_split_key(group, int(a[q]), int(b[q]), known[(int(a[q]), int(b[q]))][1]) for q in take]
        kept = np.union1d(kept, new)
    return kept


def remove_keys(group: Group, kept: np.ndarray, target: int) -> np.ndarray:
    """Remove keys from ``kept`` (sorted, first and last kept) until ``target`` remain: the keys whose removal
    gives the cheapest merged segments, in rounds of up to half of the excess (never two neighbours in one
    round)."""
    kept = np.asarray(kept, dtype=np.int64)
    target = max(target, min(2, len(kept)))
    known: dict[tuple[int, int], float] = {}
    while len(kept) > target:
        prev, nxt = kept[:-2], kept[2:]
        todo = [q for q in range(len(prev)) if (int(prev[q]), int(nxt[q])) not in known]
        if todo:
            cost = edge_costs(group, prev[todo], nxt[todo])
            for q, c in zip(todo, cost, strict=True):
                known[(int(prev[q]), int(nxt[q]))] = float(c)
        costs = np.array([known[(int(p), int(q))] for p, q in zip(prev, nxt, strict=True)])
        limit = max(1, (len(kept) - target + 1) // 2)
        drop: list[int] = []
        taken = np.zeros(len(kept), dtype=bool)
        for q in np.argsort(costs, kind="stable"):
            k = q + 1  # the interior key between prev[q] and nxt[q]
            if taken[k - 1] or taken[k + 1]:
                continue
            taken[k] = True
            drop.append(k)
            if len(drop) >= limit:
                break
        kept = np.delete(kept, drop)
    return kept
