"""kfusd's default reduction: the fewest keys whose playback stays within a world-space error bound.

The algorithm (the flow and its files: docs/architecture.md, "The reduction core"):

1. Measure the original once (:class:`kfusd.metric.ErrorMeter`: world transforms of every joint at every
   sample time) and share the bound out over the tracks (:func:`~kfusd.reduce.budget.track_tolerances`):
   a base tolerance per track, in its own units, from each joint's reach and chain length.
2. For every key-sharing group, compute once the prefix reach of every key at every multiplier level
   ``m = 2^(k/8)`` (:func:`~kfusd.reduce.reach.compute_reach`); the selection at a level is then the
   fewest-keys path over the group's keys (:func:`~kfusd.reduce.path.select_keys`), one key set for all
   members of the group.
3. Optional refit (``refit=True``; off by default): with the key times fixed, each LINEAR (CUBICSPLINE)
   track's key values (and tangents) are refit to every original sample -- least squares, one Lawson step
   towards minimax, first and last keys pinned to the original -- and kept only where that lowers the
   track's largest local error. Measured (``bench/core_refit.py``): 7-14% fewer keys on CMU and 23% on the
   glTF/USD corpus at the same verified bound, but a refit output is no longer a subset of its input's
   samples, and compressing it again drifts further from the original (BVH->USD at 5 mm: 4.6 then 8.8 mm)
   where subset outputs stay put; hence opt-in.
4. Search the multiplier: the selection at a level is *accepted only if it verifies* with the exact metric
   (world-space error of joints and virtual points through the whole hierarchy, format-true playback after
   storage rounding, at every original sample time; plus the optional rotation cap and the weights bound).
   For rigs without scale the check runs forward kinematics only at the sample times where a chain bound
   says the tolerance could break (:meth:`kfusd.metric.ErrorMeter.screen`; same verdict, a fraction of the cost).
   Starting at m = 1 (where the first-order budget holds), gallop upward while selections verify, then bisect
   between the last passing and the first failing level. The accepted selection with the fewest keys wins.
5. If even m = 1 fails (second-order effects, storage rounding), repair: lower the level of the groups that
   animate the failing joints and their ancestors, down to keeping every key, until it verifies.
6. Exploit the slack one global multiplier leaves (errors differ between chains): raise each group's level by
   a damped share of the verified headroom of the joints it moves, verify, put back the raised groups on
   chains that fail, repeat while a round saves >= 0.5% of the keys. Only verified states are kept.

Budget mode (``keep``): a whole-file budget of ``round(keep * all keys)`` keys, spread over the groups to
minimize the largest normalized error (:mod:`kfusd.reduce.keep`). The error is reported, not bounded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kfusd.metric import ClipError, ErrorMeter
from kfusd.model import Clip
from kfusd.options import DEFAULT_MAX_ERROR_M, DEFAULT_MAX_WEIGHT_ERROR, DEFAULT_VIRTUAL_DISTANCE_M
from kfusd.points import PointSet
from kfusd.reduce.between import measured_times
from kfusd.reduce.budget import HierarchyBudget, hierarchy_budget, track_tolerances
from kfusd.reduce.build import Builder
from kfusd.reduce.groups import Group, prepare_groups
from kfusd.reduce.keep import budget_planner, whole_file_selection
from kfusd.reduce.objective import KEY_COUNT, Objective
from kfusd.reduce.planner import LEVEL_STEP, Planner, multiplier_grid
from kfusd.reduce.reach import DEFAULT_MAX_SPAN
from kfusd.reduce.search import Attempt, _refine, _search
from kfusd.reduce.timesets import share_time_sets
from kfusd.reduce.verify import Verifier


@dataclass
class BoundedResult:
    """A reduced clip and its verified error against the original."""

    clip: Clip
    """Same track ids, groups, interpolation and storage as the input; fewer keys."""
    error: ClipError
    """:func:`kfusd.metric.measure` of ``clip`` against the input."""
    iterations: int
    """Verifications run (each is a full error measurement)."""
    multiplier: float | None
    """The accepted multiplier on the base tolerances (None after per-group repair or in budget mode)."""
    bound_met: bool
    """Whether the error is within every requested bound (in budget mode: informational)."""
    attempts: list[Attempt] = field(default_factory=list)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    """Timings (s), keys per group, the hierarchy budget, and what the search did."""


def reduce_bounded(
    clip: Clip,
    *,
    max_error_m: float = DEFAULT_MAX_ERROR_M,
    max_rotation_deg: float | None = None,
    max_weight_error: float = DEFAULT_MAX_WEIGHT_ERROR,
    virtual_distance_m: float = DEFAULT_VIRTUAL_DISTANCE_M,
    keep: float | None = None,
    max_span: int = DEFAULT_MAX_SPAN,
    refine: bool = True,
    refit: bool = False,
    objective: Objective = KEY_COUNT,
    planner: type[Planner] = Planner,
    points: PointSet | None = None,
) -> BoundedResult:
    """Fewest keys such that, at every original sample time, every joint and every virtual point (at
    ``virtual_distance_m`` along each joint's axes) plays back within ``max_error_m`` metres of the original
    in world space; each rotation track within ``max_rotation_deg`` of its original (if given); each weights
    track within ``max_weight_error``. Verified with :func:`kfusd.metric.measure`'s metric; see the module
    docstring for the method.

    ``keep`` (0 < keep <= 1) switches to budget mode: ``round(keep * clip.keys)`` keys in all (to within one
    key time of a group), spread over the groups to minimize the largest normalized error
    (:func:`kfusd.reduce.keep.whole_file_selection`); the bound is then not enforced. A group that does not
    move at all keeps the format's minimum. (And if that leaves a single key in every group, one group keeps a
    second key at the clip's end so the clip's time range does not change.)
    ``max_span``: longest edge considered, in keys. ``refine``: after the global multiplier, raise groups
    that have verified headroom (step 6 of the module docstring). ``refit``: after selecting key times, refit
    the values of LINEAR and CUBICSPLINE tracks to the original samples (kfusd.reduce.refit) before each
    verification. ``objective``: what the search minimizes (:mod:`kfusd.reduce.objective`; default key
    count). ``planner``: the :class:`~kfusd.reduce.planner.Planner` class (the exact reference:
    :class:`kfusd.reduce.optimal.OptimalPlanner`). ``points``: what the position bound covers
    (:class:`kfusd.points.PointSet`; default the joints and their virtual points).
    """
    if not max_error_m > 0 or not max_weight_error > 0 or not virtual_distance_m >= 0:
        raise ValueError("max_error_m and max_weight_error must be positive, virtual_distance_m >= 0")
    if max_rotation_deg is not None and not max_rotation_deg > 0:
        raise ValueError("max_rotation_deg must be positive")
    if keep is not None and not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must be in (0, 1], got {keep}")
    t_start = time.perf_counter()
    meter = ErrorMeter(clip, measured_times(clip), virtual_distance_m, points)  # CUBICSPLINE: midpoints too
    budget = hierarchy_budget(meter, clip)
    tolerances = track_tolerances(
        clip,
        budget,
        max_error_m=max_error_m,
        max_rotation_deg=max_rotation_deg if keep is None else None,
        max_weight_error=max_weight_error,
        scale_weights=keep is not None,
    )
    groups = prepare_groups(clip, tolerances, meter.times)
    verify = Verifier(meter, clip, max_error_m, max_rotation_deg, max_weight_error)
    build = Builder(clip, groups, refit)
    diag: dict[str, Any] = {"budget": _budget_dict(clip, budget)}
    if keep is not None:
        plan = budget_planner(planner, groups, keep, max_span)
        selection, diag["keep"] = whole_file_selection(plan, keep, clip.keys)
        reduced = build(selection)
        multiplier = None
        attempts: list[Attempt] = []
        stats = _PlanStats.of(plan, groups, build)
    else:
        # levels from m = 1/4 up to twice the longest chain (each channel then alone may take the whole bound)
        top = int(np.ceil(LEVEL_STEP * np.log2(max(2.0 * budget.max_chain, 2.0))))
        plan = planner(groups, multiplier_grid(-2 * LEVEL_STEP, top), max_span)
        reduced, multiplier, attempts, level = _search(clip, groups, plan, verify, build, objective)
        diag["repair_rounds"] = max(-level, 0)
        if multiplier is not None and refine:
            before = reduced.keys
            reduced, group_levels = _refine(clip, groups, plan, verify, build, attempts, level, reduced, objective)
            diag["refine"] = {
                "keys_before": before,
                "keys_after": reduced.keys,
                "group_multipliers": {
                    g.name: float(plan.multipliers[lv]) for g, lv in zip(groups, group_levels, strict=True)
                },
            }
        stats = _PlanStats.of(plan, groups, build)
        multipliers = plan.multipliers
        # the shared-time-set pass prepares groups and plans of its own: this pass's groups, reach and candidates
        # (about 130 MB on a 20,000-frame x 27-joint clip) are let go first, not held through it
        del plan, groups, build
        reduced, diag["time_sets"] = share_time_sets(
            clip, reduced, objective, tolerances, verify, planner, multipliers, max_span, refine, refit
        )
    error = verify.report(reduced)
    bound_met = (
        error.position_max_m <= max_error_m
        and error.weights_max <= max_weight_error
        and (max_rotation_deg is None or error.rotation_max_deg <= max_rotation_deg)
    )
    diag.update(
        {
            "seconds_total": time.perf_counter() - t_start,
            "seconds_reach": stats.reach_seconds,
            "seconds_verify": verify.seconds,
            "screened_samples": verify.screened_samples,
            "seconds_refit": stats.refit_seconds,
            "candidate_keys": stats.candidate_keys,
            "keys_per_group": _group_keys(reduced, stats.first_tracks),
        }
    )
    return BoundedResult(reduced, error, verify.count, multiplier, bound_met, attempts, diag)


@dataclass
class _PlanStats:
    """What the diagnostics keep of the first pass's plan, groups and builder once they are let go."""

    reach_seconds: float
    candidate_keys: int
    refit_seconds: float
    first_tracks: list[tuple[str, str]]
    """(group name, id of its first member's track) per group."""

    @staticmethod
    def of(plan: Planner, groups: list[Group], build: Builder) -> _PlanStats:
        return _PlanStats(
            plan.reach_seconds,
            int(sum(len(c) for c in plan.cands)),
            build.seconds,
            [(g.name, g.members[0].track.id) for g in groups],
        )


def _group_keys(clip: Clip, first_tracks: list[tuple[str, str]]) -> dict[str, int]:
    """Keys kept per group name (one lookup table, not a scan of the tracks per group)."""
    keys = {t.id: t.keys for t in clip.tracks}
    return {name: keys[tid] for name, tid in first_tracks}


def _budget_dict(clip: Clip, budget: HierarchyBudget) -> dict[str, Any]:
    names = clip.skeleton.names
    return {
        "joints": [
            {"joint": n, "reach_m": float(r), "chain_channels": int(c)}
            for n, r, c in zip(names, budget.reach_m, budget.chain_channels, strict=True)
        ]
    }
