"""The planner: selections of every group at every multiplier level, computing prefix reaches lazily.

``Planner(groups, multipliers, max_span, batched=True)``; :meth:`Planner.keys` gives a group's kept key indices at a
level index, :meth:`Planner.count` their number. Subclasses swap the selection by overriding
:meth:`Planner.select` (the exact reference, :class:`kfusd.reduce.optimal.OptimalPlanner`). Levels are
multipliers ``m = 2^(k / LEVEL_STEP)`` on the base tolerances (:func:`multiplier_grid`).
"""

from __future__ import annotations

import time

import numpy as np

from kfusd.reduce.candidates import FREE_COST, free_runs, restrict
from kfusd.reduce.groups import Group, batches
from kfusd.reduce.path import select_keys
from kfusd.reduce.reach import compute_reach

LEVEL_STEP = 8
"""Levels per doubling of the multiplier (m = 2^(k/8): 9% steps)."""


def multiplier_grid(lo_k: int, hi_k: int) -> np.ndarray:
    return 2.0 ** (np.arange(lo_k, hi_k + 1) / LEVEL_STEP)


class Planner:
    """Selections of every group at every level, computing prefix reaches lazily up to the levels asked.

    Vocabulary: a *level* is an int, an index into :attr:`multipliers`; a *multiplier* is the float at that
    index, by which the base tolerances are scaled."""

    def __init__(self, groups: list[Group], multipliers: np.ndarray, max_span: int, batched: bool = True) -> None:
        self.groups = groups
        self.multipliers = multipliers
        self.max_span = max_span
        free = min(FREE_COST, float(multipliers[0]))
        self.cands = [free_runs(g, free) for g in groups]
        self.views = [restrict(g, c) for g, c in zip(groups, self.cands, strict=True)]
        # batched: groups on one grid are scanned together (they are asked for the same levels in bounded mode;
        # in budget mode each group climbs to its own level, so each is scanned alone)
        self.batches = batches(self.views) if batched else [[gi] for gi in range(len(groups))]
        self.batch_of = {gi: b for b in self.batches for gi in b}
        self.top = [-1] * len(groups)
        self.spans: list[np.ndarray | None] = [None] * len(groups)
        self.cache: list[dict[int, np.ndarray | None]] = [{} for _ in groups]
        """Selections by group, then level (a group's entries are dropped when its reach is recomputed)."""
        self.reach_seconds = 0.0

    def ensure(self, gi: int, level: int) -> None:
        if self.top[gi] >= level:
            return
        t0 = time.perf_counter()
        batch = self.batch_of[gi]
        top = min(len(self.multipliers) - 1, max(level + LEVEL_STEP // 2, max(self.top[g] for g in batch)))
        views = [self.views[g] for g in batch]
        done = {self.top[g] for g in batch}
        old = done.pop() if len(done) == 1 else -1
        if old >= 0 and all(self.spans[g] is not None for g in batch):
            # extend: test only the spans beyond each key's reach at the highest level computed so far
            start = np.stack([self.spans[g][old] for g in batch])
            more = compute_reach(views, self.multipliers[old + 1 : top + 1], self.max_span, start=start)
            reach = np.concatenate([np.stack([self.spans[g] for g in batch]), more], axis=1)
        else:
            reach = compute_reach(views, self.multipliers[: top + 1], self.max_span)
        for q, g in enumerate(batch):
            self.spans[g] = reach[q]
            self.top[g] = top
            self.cache[g].clear()
        self.reach_seconds += time.perf_counter() - t0

    def keys(self, gi: int, level: int) -> np.ndarray | None:
        """Kept key indices of group gi at level index ``level`` (-1: every key); None: collapse."""
        g = self.groups[gi]
        if level < 0:
            return np.arange(g.n, dtype=np.int64)
        cache = self.cache[gi]
        if level not in cache:
            cache[level] = self.select(gi, level)
        return cache[level]

    def select(self, gi: int, level: int) -> np.ndarray | None:
        """:meth:`keys` uncached (level >= 0); subclasses swap the selection here."""
        m = float(self.multipliers[level])
        if self.groups[gi].const_cost <= m:
            return None
        self.ensure(gi, level)
        sel = select_keys(self.views[gi], self.spans[gi][level], m)
        return None if sel is None else self.cands[gi][sel]

    def count(self, gi: int, level: int) -> int:
        k = self.keys(gi, level)
        return self.groups[gi].min_keys if k is None else len(k)
