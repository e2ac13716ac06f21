"""kfusd's default reduction: the fewest keys whose playback stays within a world-space error bound.

The algorithm (see also :mod:`kfusd.reduce.budget` and :mod:`kfusd.reduce.selection`):

1. Measure the original once (:class:`kfusd.error.ErrorMeter`: world transforms of every joint at every
   sample time) and share the bound out over the tracks (:func:`~kfusd.reduce.budget.track_tolerances`):
   a base tolerance per track, in its own units, from each joint's reach and chain length.
2. For every key-sharing group, compute once the prefix reach of every key at every multiplier level
   ``m = 2^(k/8)`` (:func:`~kfusd.reduce.selection.compute_reach`); the selection at a level is then the
   fewest-keys path over the group's keys (:func:`~kfusd.reduce.selection.select_keys`), one key set for all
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
   says the tolerance could break (:meth:`kfusd.error.ErrorMeter.screen`; same verdict, a fraction of the cost).
   Starting at m = 1 (where the first-order budget holds), gallop upward while selections verify, then bisect
   between the last passing and the first failing level. The accepted selection with the fewest keys wins.
5. If even m = 1 fails (second-order effects, storage rounding), repair: lower the level of the groups that
   animate the failing joints and their ancestors, down to keeping every key, until it verifies.
6. Exploit the slack one global multiplier leaves (errors differ between chains): raise each group's level by
   a damped share of the verified headroom of the joints it moves, verify, put back the raised groups on
   chains that fail, repeat while a round saves >= 0.5% of the keys. Only verified states are kept.

Budget mode (``keep``): per group, the smallest level whose selection has at most ``round(keep * N)`` keys,
then keys are added where the normalized error is worst (or removed where merging costs least) until the
count is exact. The error is reported, not bounded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kfusd import quat
from kfusd.error import DEFAULT_VIRTUAL_DISTANCE_M, ClipError, ErrorMeter, track_error
from kfusd.interpolate import evaluate
from kfusd.kinematics import subtrees
from kfusd.model import Clip, Interpolation, Kind, Track
from kfusd.reduce.budget import HierarchyBudget, hierarchy_budget, track_tolerances
from kfusd.reduce.refit import refit_cubic, refit_linear
from kfusd.reduce.selection import (
    DEFAULT_MAX_SPAN,
    FREE_COST,
    Group,
    add_keys,
    batches,
    compute_reach,
    free_runs,
    prepare_groups,
    remove_keys,
    restrict,
    select_keys,
)
from kfusd.storage import stored_track

DEFAULT_MAX_ERROR_M = 0.001
"""1 mm: about half a pixel on a 1.8 m character filling a 1080p frame -- visually lossless."""
DEFAULT_MAX_WEIGHT_ERROR = 0.001
"""0.1% of a full blend shape."""

LEVEL_STEP = 8
"""Levels per doubling of the multiplier (m = 2^(k/8): 9% steps)."""
BUDGET_SPAN_FACTOR = 8
"""Budget mode considers edges up to this many times the average span the budget leaves (N / target)."""
REFINE_DAMPING = 0.7
"""Share of a group's verified headroom (in log2 of the multiplier) taken per refinement round."""


@dataclass
class Attempt:
    """One verified try of the multiplier search."""

    multiplier: float
    keys: int
    position_max_m: float
    """Worst position error found, metres: exact when it breaks the bound; for rigs without scale otherwise the
    worst at the sample times the screen measured (:meth:`kfusd.error.ErrorMeter.screen`), a lower estimate."""
    passed: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            "multiplier": self.multiplier,
            "keys": self.keys,
            "position_max_m": self.position_max_m,
            "passed": self.passed,
        }


@dataclass
class BoundedResult:
    """A reduced clip and its verified error against the original."""

    clip: Clip
    """Same track ids, groups, interpolation and storage as the input; fewer keys."""
    error: ClipError
    """:func:`kfusd.error.measure` of ``clip`` against the input."""
    iterations: int
    """Verifications run (each is a full error measurement)."""
    multiplier: float | None
    """The accepted multiplier on the base tolerances (None after per-group repair or in budget mode)."""
    bound_met: bool
    """Whether the error is within every requested bound (in budget mode: informational)."""
    attempts: list[Attempt] = field(default_factory=list)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    """Timings (s), keys per group, the hierarchy budget, and what the search did."""


# ---- planner: selections per group and level --------------------------------------------------------------


class _Planner:
    """Selections of every group at every level, computing prefix reaches lazily up to the levels asked."""

    def __init__(self, groups: list[Group], levels: np.ndarray, max_span: int, batched: bool = True) -> None:
        self.groups = groups
        self.levels = levels
        self.max_span = max_span
        free = min(FREE_COST, float(levels[0]))
        self.cands = [free_runs(g, free) for g in groups]
        self.views = [restrict(g, c) for g, c in zip(groups, self.cands, strict=True)]
        # batched: groups on one grid are scanned together (they are asked for the same levels in bounded mode;
        # in budget mode each group climbs to its own level, so each is scanned alone)
        self.batches = batches(self.views) if batched else [[gi] for gi in range(len(groups))]
        self.batch_of = {gi: b for b in self.batches for gi in b}
        self.top = [-1] * len(groups)
        self.spans: list[np.ndarray | None] = [None] * len(groups)
        self.cache: dict[tuple[int, int], np.ndarray | None] = {}
        self.reach_seconds = 0.0

    def ensure(self, gi: int, level: int) -> None:
        if self.top[gi] >= level:
            return
        t0 = time.perf_counter()
        batch = self.batch_of[gi]
        top = min(len(self.levels) - 1, max(level + LEVEL_STEP // 2, max(self.top[g] for g in batch)))
        views = [self.views[g] for g in batch]
        done = {self.top[g] for g in batch}
        old = done.pop() if len(done) == 1 else -1
        if old >= 0 and all(self.spans[g] is not None for g in batch):
            # extend: test only the spans beyond each key's reach at the highest level computed so far
            start = np.stack([self.spans[g][old] for g in batch])
            more = compute_reach(views, self.levels[old + 1 : top + 1], self.max_span, start=start)
            reach = np.concatenate([np.stack([self.spans[g] for g in batch]), more], axis=1)
        else:
            reach = compute_reach(views, self.levels[: top + 1], self.max_span)
        for q, g in enumerate(batch):
            self.spans[g] = reach[q]
            self.top[g] = top
            for key in [k for k in self.cache if k[0] == g]:
                del self.cache[key]
        self.reach_seconds += time.perf_counter() - t0

    def keys(self, gi: int, level: int) -> np.ndarray | None:
        """Kept key indices of group gi at level index ``level`` (-1: every key); None: collapse."""
        g = self.groups[gi]
        if level < 0:
            return np.arange(g.n, dtype=np.int64)
        key = (gi, level)
        if key not in self.cache:
            self.cache[key] = self._select(gi, level)
        return self.cache[key]

    def _select(self, gi: int, level: int) -> np.ndarray | None:
        """:meth:`keys` uncached (level >= 0); subclasses swap the selection here."""
        m = float(self.levels[level])
        if self.groups[gi].const_cost <= m:
            return None
        self.ensure(gi, level)
        sel = select_keys(self.views[gi], self.spans[gi][level], m)
        return None if sel is None else self.cands[gi][sel]

    def count(self, gi: int, level: int) -> int:
        k = self.keys(gi, level)
        return self.groups[gi].min_keys if k is None else len(k)


# ---- building the reduced clip ----------------------------------------------------------------------------


def _subset(track: Track, idx: np.ndarray) -> Track:
    out = track.subset(idx)
    if track.kind == Kind.ROTATION and track.interpolation != Interpolation.CUBICSPLINE:
        out.values = quat.make_continuous(out.values)  # same playback (shortest path); kinder to nlerp engines
    return out


def _constant(track: Track, group: Group, value: np.ndarray, two_keys: bool) -> Track:
    value = np.asarray(value, dtype=np.float64)
    if two_keys or track.interpolation == Interpolation.CUBICSPLINE:
        times = group.times[[0, -1]] if group.n >= 2 else group.times[:1]
        vals = np.repeat(value[None], len(times), axis=0)
        zeros = np.zeros_like(vals) if track.interpolation == Interpolation.CUBICSPLINE else None
        return track.with_keys(times.copy(), vals, zeros, None if zeros is None else zeros.copy())
    return track.with_keys(group.times[:1].copy(), value[None].copy())


def assemble(
    clip: Clip,
    groups: list[Group],
    selection: list[np.ndarray | None],
    cache: dict[str, tuple[bytes, Track]] | None = None,
) -> Clip:
    """The reduced clip: each group keeps the key indices chosen for it (None: every member collapses to its
    constant value: 1 key, or 2 for CUBICSPLINE). If collapsing would shorten the clip, one collapsed group
    keeps its first and last times (same constant) so the clip's time range does not change. ``cache``: the
    last subset built of each track id (with its kept indices), reused when the indices are the same again
    (searches and refinement change some groups at a time)."""
    new: dict[str, Track] = {}
    for g, sel in zip(groups, selection, strict=True):
        for m in g.members:
            if sel is None:
                new[m.track.id] = _constant(m.track, g, m.const_value, False)
            elif cache is None:
                new[m.track.id] = _subset(m.track, sel)
            else:
                key = sel.tobytes()
                hit = cache.get(m.track.id)
                if hit is None or hit[0] != key:
                    hit = cache[m.track.id] = (key, _subset(m.track, sel))
                new[m.track.id] = hit[1]
    if clip.tracks:
        t_first = min(float(t.times[0]) for t in clip.tracks)
        t_last = max(float(t.times[-1]) for t in clip.tracks)
        got_first = min(float(t.times[0]) for t in new.values())
        got_last = max(float(t.times[-1]) for t in new.values())
        if got_first > t_first or got_last < t_last:
            collapsed = [(g, s) for g, s in zip(groups, selection, strict=True) if s is None and g.n >= 2]
            best = [g for g, _ in collapsed if g.times[0] == t_first and g.times[-1] == t_last]
            pick = best[:1] or [g for g, _ in collapsed if g.times[-1] == t_last][:1]
            pick += [g for g, _ in collapsed if g.times[0] == t_first and got_first > t_first][:1]
            for g in pick:
                for m in g.members:
                    new[m.track.id] = _constant(m.track, g, m.const_value, True)
    return clip.with_tracks([new[t.id] for t in clip.tracks])


class _Builder:
    """Selection -> reduced clip, optionally with refit key values (see kfusd.reduce.refit)."""

    def __init__(self, clip: Clip, groups: list[Group], refit: bool) -> None:
        self.clip = clip
        self.groups = groups
        self.refit = refit
        self.seconds = 0.0
        self.cache: dict[tuple[str, bytes], Track] = {}
        """Refit tracks by (track id, kept times): searches and refinement rebuild the same selections."""
        self.subsets: dict[str, tuple[bytes, Track]] = {}
        """The last subset track of each track id, with its kept indices (see :func:`assemble`)."""

    def __call__(self, selection: list[np.ndarray | None]) -> Clip:
        reduced = assemble(self.clip, self.groups, selection, self.subsets)
        if not self.refit:
            return reduced
        t0 = time.perf_counter()
        out = []
        for original, track in zip(self.clip.tracks, reduced.tracks, strict=True):
            key = (track.id, track.times.tobytes())
            if key not in self.cache:
                fitted = None
                if track.keys < 2 or track.keys == original.keys or np.all(track.values == track.values[0]):
                    pass
                elif track.interpolation == Interpolation.LINEAR:
                    fitted = refit_linear(original, track)
                elif track.interpolation == Interpolation.CUBICSPLINE:
                    fitted = refit_cubic(original, track)
                self.cache[key] = track if fitted is None else self._better(original, track, fitted)
            out.append(self.cache[key])
        self.seconds += time.perf_counter() - t0
        return reduced.with_tracks(out)

    @staticmethod
    def _better(original: Track, subset: Track, fitted: Track) -> Track:
        """The refit track if its largest local error (format-true, after storage) is smaller: the fit models
        slerp as normalized lerp, which is poor on wide rotation segments."""
        t = original.times
        ref = original.values
        a = track_error(original.kind, ref, evaluate(stored_track(subset), t)).max()
        b = track_error(original.kind, ref, evaluate(stored_track(fitted), t)).max()
        return fitted if b < a else subset


# ---- verification ----------------------------------------------------------------------------------------


@dataclass
class _Check:
    passed: bool
    position_max_m: float
    failing_joints: np.ndarray
    failing_tracks: set[str]


class _Verifier:
    def __init__(
        self,
        meter: ErrorMeter,
        clip: Clip,
        max_error_m: float,
        max_rotation_deg: float | None,
        max_weight_error: float,
    ) -> None:
        self.meter = meter
        self.max_error_m = max_error_m
        self.max_rotation_deg = max_rotation_deg
        self.max_weight_error = max_weight_error
        self.weight_ids = {t.id for t in clip.tracks if t.kind == Kind.WEIGHTS}
        self.rotation_ids = {t.id for t in clip.tracks if t.kind == Kind.ROTATION} if max_rotation_deg else set()
        self.kinds = {t.id: t.kind for t in clip.tracks}
        self.count = 0
        self.seconds = 0.0
        self.passed: dict[int, tuple[Clip, dict[str, np.ndarray], np.ndarray, np.ndarray]] = {}
        """Evaluations of passing clips by id, so the final report does not evaluate them again."""
        self.per_joint: dict[int, np.ndarray] = {}
        self.evaluated: dict[str, tuple[tuple[bytes, bytes, bytes], np.ndarray, np.ndarray | None]] = {}
        """Last evaluation of each track id: (key times, key values, tangents), values at the sample times, and
        their :meth:`ErrorMeter.deviation` (rotations and translations)."""
        self.screened_samples = 0

    def joint_max(self, reduced: Clip) -> np.ndarray | None:
        """Per-joint worst position error (metres) of a clip checked before, else None."""
        return self.per_joint.get(id(reduced))

    def _values(self, reduced: Clip) -> dict[str, np.ndarray]:
        """The reduced tracks evaluated at the sample times, reusing tracks unchanged since an earlier check
        (searches and refinement change only some groups at a time)."""
        out = {}
        for t in reduced.tracks:
            tangents = b"" if t.in_tangents is None else t.in_tangents.tobytes() + t.out_tangents.tobytes()
            key = (t.times.tobytes(), t.values.tobytes(), tangents)
            hit = self.evaluated.get(t.id)
            if hit is None or hit[0] != key:
                values = self.meter.track_values(t)
                moves = t.kind in (Kind.ROTATION, Kind.TRANSLATION) and t.joint >= 0
                hit = (key, values, self.meter.deviation(t.id, values) if moves else None)
                self.evaluated[t.id] = hit
            out[t.id] = hit[1]
        return out

    def __call__(self, reduced: Clip) -> _Check:
        t0 = time.perf_counter()
        self.count += 1
        values = self._values(reduced)
        deviations = {tid: hit[2] for tid, hit in self.evaluated.items() if hit[2] is not None}
        screened = self.meter.screen(reduced, values, self.max_error_m, deviations=deviations)
        if screened is None:
            worst, origin = self.meter.point_errors(reduced, values=values)
            per_joint = worst.max(axis=0) if worst.size else np.zeros(0)
        else:
            per_joint = screened.per_joint_m
            self.screened_samples += screened.measured
        failing_joints = np.flatnonzero(per_joint > self.max_error_m)
        failing_tracks: set[str] = set()
        ids = self.weight_ids | self.rotation_ids
        if ids:
            for tid, e in self.meter.track_errors(reduced, track_ids=ids, values=values).items():
                limit = self.max_weight_error if self.kinds[tid] == Kind.WEIGHTS else self.max_rotation_deg
                if len(e) and float(e.max()) > limit:
                    failing_tracks.add(tid)
        self.seconds += time.perf_counter() - t0
        pos = float(per_joint.max(initial=0.0))
        self.per_joint[id(reduced)] = per_joint
        passed = not len(failing_joints) and not failing_tracks
        if passed and screened is None:
            self.passed[id(reduced)] = (reduced, values, worst, origin)
        return _Check(passed, pos, failing_joints, failing_tracks)

    def report(self, reduced: Clip) -> ClipError:
        """The full error of ``reduced`` (reusing its evaluation if it passed a check)."""
        hit = self.passed.get(id(reduced))
        self.passed.clear()
        if hit is None or hit[0] is not reduced:
            values = self._values(reduced)
            worst, origin = self.meter.point_errors(reduced, values=values)
            return self.meter.summarize(reduced, worst, origin, self.meter.track_errors(reduced, values=values))
        _, values, worst, origin = hit
        return self.meter.summarize(reduced, worst, origin, self.meter.track_errors(reduced, values=values))


# ---- the reducer -----------------------------------------------------------------------------------------


def _levels(lo_k: int, hi_k: int) -> np.ndarray:
    return 2.0 ** (np.arange(lo_k, hi_k + 1) / LEVEL_STEP)


def _target(keep: float, group: Group) -> int:
    want = int(np.floor(keep * group.n + 0.5))
    return int(min(max(want, group.min_keys), group.n))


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
    _planner: type[_Planner] | None = None,
) -> BoundedResult:
    """Fewest keys such that, at every original sample time, every joint and every virtual point (at
    ``virtual_distance_m`` along each joint's axes) plays back within ``max_error_m`` metres of the original
    in world space; each rotation track within ``max_rotation_deg`` of its original (if given); each weights
    track within ``max_weight_error``. Verified with :func:`kfusd.error.measure`'s metric; see the module
    docstring for the method.

    ``keep`` (0 < keep <= 1) switches to budget mode: exactly ``round(keep * N)`` keys per group that moves
    (at least the format's minimum, at most N), chosen to minimize the error; the bound is then not
    enforced. A group that does not move at all keeps the format's minimum. (And if that leaves a single key
    in every group, one group keeps a second key at the clip's end so the clip's time range does not change.)
    ``max_span``: longest edge considered, in keys. ``refine``: after the global multiplier, raise groups
    that have verified headroom (step 6 of the module docstring). ``refit``: after selecting key times, refit
    the values of LINEAR and CUBICSPLINE tracks to the original samples (kfusd.reduce.refit) before each
    verification. ``_planner`` swaps the selection (see
    kfusd.reduce.optimal).
    """
    if not max_error_m > 0 or not max_weight_error > 0 or not virtual_distance_m >= 0:
        raise ValueError("max_error_m and max_weight_error must be positive, virtual_distance_m >= 0")
    if max_rotation_deg is not None and not max_rotation_deg > 0:
        raise ValueError("max_rotation_deg must be positive")
    if keep is not None and not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must be in (0, 1], got {keep}")
    t_start = time.perf_counter()
    meter = ErrorMeter(clip, None, virtual_distance_m)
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
    verify = _Verifier(meter, clip, max_error_m, max_rotation_deg, max_weight_error)
    build = _Builder(clip, groups, refit)
    diag: dict[str, Any] = {"budget": _budget_dict(clip, budget)}
    if keep is not None:
        # spans far longer than the average a budget allows are never worth their (quadratic) scan
        budget_span = max((int(np.ceil(BUDGET_SPAN_FACTOR * g.n / _target(keep, g))) for g in groups), default=2)
        span = min(max_span, max(budget_span, 2))
        levels = _levels(-10 * LEVEL_STEP, 10 * LEVEL_STEP)
        planner = _planner(groups, levels, span) if _planner else _Planner(groups, levels, span, batched=False)
        selection = _budget_selection(planner, keep)
        reduced = build(selection)
        multiplier = None
        attempts: list[Attempt] = []
        diag["targets"] = [_target(keep, g) for g in groups]
    else:
        # levels from m = 1/4 up to twice the longest chain (each channel then alone may take the whole bound)
        top = int(np.ceil(LEVEL_STEP * np.log2(max(2.0 * budget.max_chain, 2.0))))
        planner = (_planner or _Planner)(groups, _levels(-2 * LEVEL_STEP, top), max_span)
        reduced, multiplier, attempts, level = _search(clip, groups, planner, verify, build)
        diag["repair_rounds"] = max(-level, 0)
        if multiplier is not None and refine:
            before = reduced.keys
            reduced, group_levels = _refine(clip, groups, planner, verify, build, attempts, level, reduced)
            diag["refine"] = {
                "keys_before": before,
                "keys_after": reduced.keys,
                "group_multipliers": {
                    g.name: float(planner.levels[lv]) for g, lv in zip(groups, group_levels, strict=True)
                },
            }
    error = verify.report(reduced)
    bound_met = (
        error.position_max_m <= max_error_m
        and error.weights_max <= max_weight_error
        and (max_rotation_deg is None or error.rotation_max_deg <= max_rotation_deg)
    )
    diag.update(
        {
            "seconds_total": time.perf_counter() - t_start,
            "seconds_reach": planner.reach_seconds,
            "seconds_verify": verify.seconds,
            "screened_samples": verify.screened_samples,
            "seconds_refit": build.seconds,
            "candidate_keys": int(sum(len(c) for c in planner.cands)),
            "keys_per_group": {g.name: _group_keys(reduced, g) for g in groups},
        }
    )
    return BoundedResult(reduced, error, verify.count, multiplier, bound_met, attempts, diag)


def _group_keys(clip: Clip, group: Group) -> int:
    return clip.track(group.members[0].track.id).keys


def _budget_dict(clip: Clip, budget: HierarchyBudget) -> dict[str, Any]:
    names = clip.skeleton.names
    return {
        "joints": [
            {"joint": n, "reach_m": float(r), "chain_channels": int(c)}
            for n, r, c in zip(names, budget.reach_m, budget.chain_channels, strict=True)
        ]
    }


def _verified(
    build: _Builder,
    verify: _Verifier,
    attempts: list[Attempt],
    selection: list[np.ndarray | None],
    multiplier: float = float("nan"),
) -> tuple[Clip, _Check]:
    """Build a selection, verify it, and record the attempt (``multiplier`` NaN: per-group levels)."""
    reduced = build(selection)
    check = verify(reduced)
    attempts.append(Attempt(multiplier, reduced.keys, check.position_max_m, check.passed))
    return reduced, check


def _search(
    clip: Clip, groups: list[Group], planner: _Planner, verify: _Verifier, build: _Builder
) -> tuple[Clip, float | None, list[Attempt], int]:
    """The level with the fewest keys whose selection verifies: from m = 1, predict the bound's level from the
    errors seen so far (a secant on log error against log multiplier), then bisect the last bracket."""
    levels = planner.levels
    top = len(levels) - 1
    one = 2 * LEVEL_STEP  # index of m = 1
    target = 0.97 * verify.max_error_m
    attempts: list[Attempt] = []
    results: dict[int, tuple[bool, float]] = {}  # level -> (passed, worst position error)
    best: tuple[int, int, Clip] | None = None  # (keys, level, clip): only the best passing clip is held

    def attempt(level: int) -> bool:
        nonlocal best
        if level not in results:
            sel = [planner.keys(gi, level) for gi in range(len(groups))]
            reduced, check = _verified(build, verify, attempts, sel, float(levels[level]))
            results[level] = (check.passed, check.position_max_m)
            if check.passed and (best is None or (reduced.keys, level) < best[:2]):
                best = (reduced.keys, level, reduced)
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
                slope = float(np.clip(np.log(e / err) / np.log(levels[lv] / levels[level]), 0.5, 2.0))
        m = levels[level] * (target / err) ** (1.0 / slope)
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
        return reduced, float(levels[level]), attempts, level
    reduced, rounds = _repair(clip, groups, planner, verify, build, attempts)
    return reduced, None, attempts, -rounds


def _refine(
    clip: Clip,
    groups: list[Group],
    planner: _Planner,
    verify: _Verifier,
    build: _Builder,
    attempts: list[Attempt],
    level: int,
    reduced: Clip,
    max_rounds: int = 4,
) -> tuple[Clip, list[int]]:
    """Exploit the slack left by one global multiplier: raise each group's level by a damped share of the
    verified headroom of the joints it moves (max_error / worst error in their subtrees), verify, and put back
    the raised groups on chains that then fail; a group put back is never raised that far again. Every
    accepted state verifies; stops when a round saves less than 0.5% of the keys."""
    parents = clip.skeleton.parents
    sub = subtrees(parents)
    moved = []
    for g in groups:
        joints = {m.track.joint for m in g.members if m.kind != Kind.WEIGHTS and m.track.joint >= 0}
        moved.append(np.unique(np.concatenate([sub[j] for j in joints])) if joints else np.zeros(0, dtype=np.int64))
    lv = [level] * len(groups)
    top = len(planner.levels) - 1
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
        gain = best.keys - trial.keys
        lv = new
        per_joint = verify.joint_max(trial)
        if trial.keys < best.keys:
            best = trial
        if gain < 0.005 * best.keys:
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
    clip: Clip, groups: list[Group], planner: _Planner, verify: _Verifier, build: _Builder, attempts: list[Attempt]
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


def _budget_selection(planner: _Planner, keep: float) -> list[np.ndarray | None]:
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


def _smallest_level_within(planner: _Planner, gi: int, target: int, start: int) -> int:
    """Smallest level index whose selection of group gi has at most ``target`` keys (counts fall as the level
    rises), or the top level if none has. Steps up from ``start`` one doubling at a time, so the reach is only
    computed as high as needed (its scan cost grows fast with the level), or gallops down; then bisects."""
    top = len(planner.levels) - 1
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
    from kfusd.reduce.selection import edge_costs

    ends = float(edge_costs(g, np.array([0]), np.array([g.n - 1]))[0])
    return None if g.const_cost <= ends else np.array([0, g.n - 1], dtype=np.int64)
