"""Exact reference for the fast selection, for small inputs (tests and benchmarks; O(N^3) per group).

Definition. For one group at multiplier ``m``, with the same per-track tolerances, the same format-true
errors and the same constraints as :mod:`kfusd.reduce.edges` (every check time between two kept keys
within each member's tolerance; no LINEAR rotation segment wider than ``MAX_SEGMENT_DEG``; first and last
keys kept unless the group collapses to its constant), :func:`optimal_keys` returns a selection with the
fewest keys over *all* subsets of the group's keys: a shortest path over every edge (i, j), i < j, with cost
<= m -- no span limit, no candidate pre-pass and no prefix restriction, which is what the fast method adds.

:func:`reduce_optimal` runs the same verified multiplier search as
:func:`kfusd.reduce.bounded.reduce_bounded` with this selection in place of the fast one, so both results
meet the same verified world-space criterion and their key counts compare like for like.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from kfusd.model import Clip
from kfusd.reduce.bounded import BoundedResult, reduce_bounded
from kfusd.reduce.edges import edge_costs
from kfusd.reduce.groups import Group
from kfusd.reduce.planner import Planner

MAX_KEYS = 400
"""Refuse groups with more keys than this (the edge table has N^2/2 entries of O(N) work each)."""


def edge_table(group: Group) -> np.ndarray:
    """Cost (N, N) of every edge (i, j), i < j (inf elsewhere)."""
    n = group.n
    if n > MAX_KEYS:
        raise ValueError(f"group {group.name!r} has {n} keys; the exact reference is for <= {MAX_KEYS}")
    ii, jj = np.triu_indices(n, 1)
    table = np.full((n, n), np.inf)
    table[ii, jj] = edge_costs(group, ii, jj)
    table[np.arange(n - 1), np.arange(1, n)] = 0.0  # adjacent original keys: nothing dropped
    return table


def shortest_path(feasible: np.ndarray) -> np.ndarray:
    """Fewest-keys path 0 -> N-1 over a boolean edge table (N, N) (edges i < j only)."""
    n = len(feasible)
    dist = np.full(n, np.iinfo(np.int64).max // 2)
    pred = np.zeros(n, dtype=np.int64)
    dist[0] = 1
    for j in range(1, n):
        cand = np.where(feasible[:j, j], dist[:j] + 1, np.iinfo(np.int64).max // 2)
        i = int(np.argmin(cand))
        dist[j] = cand[i]
        pred[j] = i
    path = [n - 1]
    while path[-1] != 0:
        path.append(int(pred[path[-1]]))
    return np.array(path[::-1], dtype=np.int64)


def optimal_keys(group: Group, multiplier: float, table: np.ndarray | None = None) -> np.ndarray | None:
    """Exact fewest-keys selection of ``group`` at ``multiplier`` (see the module docstring); None
    means the group collapses to its constant."""
    if group.const_cost <= multiplier:
        return None
    if group.n <= 2:
        return np.arange(group.n, dtype=np.int64)
    if table is None:
        table = edge_table(group)
    return shortest_path(table <= multiplier)


class OptimalPlanner(Planner):
    """Drop-in for the fast planner: exact selections from each group's full edge table."""

    def __init__(self, groups: list[Group], multipliers: np.ndarray, max_span: int, batched: bool = True) -> None:
        self.groups = groups
        self.multipliers = multipliers
        self.max_span = max_span
        self.cands = [np.arange(g.n) for g in groups]
        self.tables = [edge_table(g) if g.n > 2 else None for g in groups]
        self.cache: list[dict[int, np.ndarray | None]] = [{} for _ in groups]
        self.reach_seconds = 0.0

    def select(self, gi: int, level: int) -> np.ndarray | None:
        return optimal_keys(self.groups[gi], float(self.multipliers[level]), self.tables[gi])


def reduce_optimal(clip: Clip, **options: Any) -> BoundedResult:
    """:func:`~kfusd.reduce.bounded.reduce_bounded` with exact per-group selections (small clips only)."""
    return reduce_bounded(clip, planner=OptimalPlanner, **options)
