"""The multiplier search of the bounded method: the level with the lowest objective whose selection verifies,
refinement of per-group levels into the verified headroom, and repair when even m = 1 fails."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from kfusd.kinematics import subtrees
from kfusd.model import Clip, Kind
from kfusd.reduce.build import Builder
from kfusd.reduce.groups import Group
from kfusd.reduce.objective import Objective
from kfusd.reduce.planner import LEVEL_STEP, Planner
from kfusd.reduce.verify import Check, Verifier

REFINE_DAMPING = 0.7
"""Share of a group's verified headroom (in log2 of the multiplier) taken per refinement round."""


@dataclass
class Attempt:
    """One verified try of the multiplier search."""

    multiplier: float
    keys: int
    position_max_m: float
    """Worst position error found, metres: exact when it breaks the bound; for rigs without scale otherwise the
    worst at the sample times the screen measured (:meth:`kfusd.metric.ErrorMeter.screen`), a lower estimate."""
    passed: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            "multiplier": self.multiplier,
            "keys": self.keys,
            "position_max_m": self.position_max_m,
            "passed": self.passed,
        }


def _verified(
    build: Builder,
    verify: Verifier,
    attempts: list[Attempt],
    selection: list[np.ndarray | None],
    multiplier: float = float("nan"),
) -> tuple[Clip, Check]:
    """Build a selection, verify it, and record the attempt (``multiplier`` NaN: per-group levels)."""
    reduced = build(selection)
    check = verify(reduced)
    attempts.append(Attempt(multiplier, reduced.keys, check.position_max_m, check.passed))
    return reduced, check


def _search(
    clip: Clip,
    groups: list[Group],
    planner: Planner,
    verify: Verifier,
    build: Builder,
    objective: Objective,
) -> tuple[Clip, float | None, list[Attempt], int]:
    """The level of lowest ``objective`` whose selection verifies: from m = 1, predict the bound's level from the
    errors seen so far (a secant on log error against log multiplier), then bisect the last bracket."""
    multipliers = planner.multipliers
    top = len(multipliers) - 1
    one = 2 * LEVEL_STEP  # index of m = 1
    target = 0.97 * verify.max_error_m
    attempts: list[Attempt] = []
    results: dict[int, tuple[bool, float]] = {}  # level -> (passed, worst position error)
    best: tuple[float, int, Clip] | None = None  # (price, level, clip): only the best passing clip is held

    def attempt(level: int) -> bool:
        nonlocal best
        if level not in results:
            sel = [planner.keys(gi, level) for gi in range(len(groups))]
            reduced, check = _verified(build, verify, attempts, sel, float(multipliers[level]))
            results[level] = (check.passed, check.position_max_m)
            price = objective.of_clip(reduced)
            if check.passed and (best is None or (price, level) < best[:2]):
                best = (price, level, reduced)
        return results[level][0]

    def predict(level: int) -> int:
        """Level whose error the secant through the tried levels puts at ``target``."""
        err = results[level][1]
        if err <= 0:
            return top
        others = [(lv, e) for lv, (_, e) in results.items() if lv != level and e > 0]
        slope = 1.1
        if others:
            lv, e = min(others, key=lambda x: abs(x[0] - level))
            if abs(np.log(e / err)) > 1e-9:
                slope = float(np.clip(np.log(e / err) / np.log(multipliers[lv] / multipliers[level]), 0.5, 2.0))
        m = multipliers[level] * (target / err) ** (1.0 / slope)
        return int(np.clip(np.floor(LEVEL_STEP * np.log2(m) + 1e-9) + 2 * LEVEL_STEP, 0, top))

    good: int | None = None
    bad: int | None = None
    if attempt(one):
        good = one
        while bad is None and good < top:
            nxt = max(predict(good), good + 1)
            if attempt(nxt):
                good = nxt
            else:
                bad = nxt
    else:
        bad = one
        while good is None and bad > 0:
            nxt = min(predict(bad), bad - 1)
            if attempt(nxt):
                good = nxt
            else:
                bad = nxt
    if good is not None:
        while bad is not None and bad - good > 1:
            mid = (good + bad) // 2
            if attempt(mid):
                good = mid
            else:
                bad = mid
        assert best is not None  # `good` passed
        _, level, reduced = best
        return reduced, float(multipliers[level]), attempts, level
    reduced, rounds = _repair(clip, groups, planner, verify, build, attempts)
    return reduced, None, attempts, -rounds


def _refine(
    clip: Clip,
    groups: list[Group],
    planner: Planner,
    verify: Verifier,
    build: Builder,
    attempts: list[Attempt],
    level: int,
    reduced: Clip,
    objective: Objective,
    max_rounds: int = 4,
) -> tuple[Clip, list[int]]:
    """Exploit the slack left by one global multiplier: raise each group's level by a damped share of the
    verified headroom of the joints it moves (max_error / worst error in their subtrees), verify, and put back
    the raised groups on chains that then fail; a group put back is never raised that far again. Every
    accepted state verifies; stops when a round saves less than 0.5% of the ``objective``."""
    parents = clip.skeleton.parents
    sub = subtrees(parents)
    moved = []
    for g in groups:
        joints = {m.track.joint for m in g.members if m.kind != Kind.WEIGHTS and m.track.joint >= 0}
        moved.append(np.unique(np.concatenate([sub[j] for j in joints])) if joints else np.zeros(0, dtype=np.int64))
    lv = [level] * len(groups)
    top = len(planner.multipliers) - 1
    ceiling = [top] * len(groups)  # below the lowest level a group was put back from
    per_joint = verify.joint_max(reduced)
    best = reduced
    for _ in range(max_rounds):
        if per_joint is None or not len(per_joint):
            break
        new = list(lv)
        for gi in range(len(groups)):
            if not len(moved[gi]):
                continue
            worst = float(per_joint[moved[gi]].max())
            head = verify.max_error_m / worst if worst > 0 else 4.0
            new[gi] = min(lv[gi] + max(int(np.floor(LEVEL_STEP * np.log2(head) * REFINE_DAMPING)), 0), ceiling[gi])
            new[gi] = max(new[gi], lv[gi])
        if new == lv:
            break
        trial, check = _verified(build, verify, attempts, [planner.keys(gi, new[gi]) for gi in range(len(groups))])
        if not check.passed:
            chain = _with_ancestors(check.failing_joints, parents)
            raised = [gi for gi in range(len(groups)) if new[gi] != lv[gi]]
            for gi in raised:
                if set(moved[gi].tolist()) & chain or {m.track.id for m in groups[gi].members} & check.failing_tracks:
                    ceiling[gi] = min(ceiling[gi], new[gi] - 1)
                    new[gi] = lv[gi]
            if new == lv:
                break
            trial, check = _verified(build, verify, attempts, [planner.keys(gi, new[gi]) for gi in range(len(groups))])
            if not check.passed:
                break
        gain = objective.of_clip(best) - objective.of_clip(trial)
        lv = new
        per_joint = verify.joint_max(trial)
        if objective.of_clip(trial) < objective.of_clip(best):
            best = trial
        if gain < 0.005 * objective.of_clip(best):
            break
    return best, lv


def _with_ancestors(joints: np.ndarray, parents: np.ndarray) -> set[int]:
    chain: set[int] = set()
    for j in joints:
        j = int(j)
        while j >= 0 and j not in chain:
            chain.add(j)
            j = int(parents[j])
    return chain


def _repair(
    clip: Clip, groups: list[Group], planner: Planner, verify: Verifier, build: Builder, attempts: list[Attempt]
) -> tuple[Clip, int]:
    """Per-group levels: lower the groups that animate failing joints (or their ancestors) or failing tracks,
    down to keeping every key, until the selection verifies or nothing is left to lower."""
    parents = clip.skeleton.parents
    level = [0] * len(groups)
    joints_of = [{m.track.joint for m in g.members if m.kind != Kind.WEIGHTS and m.track.joint >= 0} for g in groups]
    ids_of = [{m.track.id for m in g.members} for g in groups]
    rounds = 0
    while True:
        rounds += 1
        sel = [planner.keys(gi, level[gi]) for gi in range(len(groups))]
        reduced, check = _verified(build, verify, attempts, sel)
        if check.passed:
            return reduced, rounds
        chain = _with_ancestors(check.failing_joints, parents)
        lowered = False
        for gi in range(len(groups)):
            if level[gi] < 0:
                continue
            if joints_of[gi] & chain or ids_of[gi] & check.failing_tracks:
                level[gi] = level[gi] - LEVEL_STEP if level[gi] >= LEVEL_STEP else -1
                lowered = True
        if not lowered:
            return reduced, rounds
