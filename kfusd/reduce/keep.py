"""Budget mode (``--keep F``): per group, the smallest level whose selection fits the key budget, then keys
added where the normalized error is worst (or removed where merging costs least) until the count is exact."""

from __future__ import annotations

import numpy as np

from kfusd.reduce.edges import edge_costs, edge_worst
from kfusd.reduce.groups import Group
from kfusd.reduce.planner import LEVEL_STEP, Planner


def _target(keep: float, group: Group) -> int:
    want = int(np.floor(keep * group.n + 0.5))
    return int(min(max(want, group.min_keys), group.n))


def _budget_selection(planner: Planner, keep: float) -> list[np.ndarray | None]:
    """Per group: the smallest level with at most the target count, then exact adjustment."""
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
    """Smallest level index whose selection of group gi has at most ``target`` keys (counts fall as the level
    rises), or the top level if none has. Steps up from ``start`` one doubling at a time, so the reach is only
    computed as high as needed (its scan cost grows fast with the level), or gallops down; then bisects."""
    top = len(planner.multipliers) - 1
    if planner.count(gi, start) <= target:
        hi, step, lo = start, LEVEL_STEP, None
        while lo is None and hi > 0:
            nxt = max(hi - step, 0)
            if planner.count(gi, nxt) <= target:
                hi, step = nxt, step * 2
            else:
                lo = nxt
        if lo is None:
            return 0
    else:
        lo, hi = start, None
        seen = [(start, planner.count(gi, start))]
        while hi is None and lo < top:
            step = LEVEL_STEP
            if len(seen) >= 2:  # secant on log(count) against the level, aimed a little short of the target
                (l1, c1), (l2, c2) = seen[-2], seen[-1]
                slope = (np.log(c2) - np.log(c1)) / (l2 - l1)
                if slope < 0:
                    step = int(np.clip(np.floor(0.9 * np.log(target / c2) / slope), 1, 2 * LEVEL_STEP))
            nxt = min(lo + step, top)
            count = planner.count(gi, nxt)
            seen.append((nxt, count))
            if count <= target:
                hi = nxt
            else:
                lo = nxt
        if hi is None:
            return top
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if planner.count(gi, mid) <= target:
            hi = mid
        else:
            lo = mid
    return hi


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
