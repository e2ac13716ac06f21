"""Few shared time sets where that is smaller: the key times of several glTF samplers chosen as one set.

A glTF writer stores one time accessor per distinct set of key times (samplers whose float32 times are
byte-identical share it, :mod:`kfusd.io.gltf_write`), so under a bytes objective that shares times
(:class:`kfusd.reduce.objective.StoredBytes`, ``share_times``) a channel's own irregular time set costs a time
per key on top of its values. This pass, run by the bounded method after its search (:func:`share_time_sets`):

1. Clusters the key-sharing groups of the reduced clip (:func:`cluster_groups`): greedily merges the two
   clusters whose merge saves the most priced bytes, estimating a merged cluster's keys by the union of its
   members' kept key times (an upper bound of what one selection for all of them needs), while a merge saves
   bytes. Only groups with identical original key times and the same interpolation merge (one selection must
   be able to serve them).
2. Reduces the clip again with each cluster as one key-sharing group, exactly as the bounded method does (the
   same base tolerances, multiplier search, refinement and verifier: every original sample time, format-true
   playback after storage rounding, :class:`kfusd.reduce.verify.Verifier`), so each cluster keeps one set of
   key times good for every member (often fewer than the union: a key serves the channels whose keys were a
   frame apart).
3. Keeps the verified result the objective prices lowest, with the original groups restored; up to
   :data:`MAX_ROUNDS` rounds, each clustering the clusters of the last kept result again.

USD arrays already share every key time over the attribute (``share_times`` False: the pass does nothing), and
the key-count objective never runs it. Under :class:`kfusd.reduce.objective.KeysThenSharedTimes` (the quantized
default glTF output) the search before the pass is the key count's, and a round is kept only where the data as
the writer stores it is smaller in bytes and deflated: measured on the real storage plan and written animation
bufferView where the objective carries a :class:`kfusd.reduce.objective.StoredJudge` (``stored``, supplied by
:mod:`kfusd.compress`), else estimated (:meth:`kfusd.reduce.objective.StoredBytes.deflated`, two estimates). The
first refusal does not end the pass: the clustering starts again from the best result so far with key times priced
at their deflated weight against values (:meth:`kfusd.reduce.objective.Stored.time_weight`: times on a uniform grid
deflate to 14-34% of their bytes, quantized rotations to 85-96%), so that it merges only where the times saved
outweigh the values added after deflate too; a second refusal ends it (at most :data:`MAX_ROUNDS` rounds in all).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from kfusd.model import Clip
from kfusd.reduce.build import Builder
from kfusd.reduce.edges import Tolerance
from kfusd.reduce.groups import prepare_groups
from kfusd.reduce.objective import Candidate, KeysThenSharedTimes, Objective, Stored, StoredBytes
from kfusd.reduce.planner import Planner
from kfusd.reduce.search import _refine, _search
from kfusd.reduce.verify import Verifier

MAX_MASK_CELLS = 1 << 24
"""Most (group, original key) cells :func:`cluster_groups` holds (16 MB of masks); beyond, the pass is skipped
(the diagnostics say so)."""

MAX_ROUNDS = 3
"""Clustering rounds: each starts from the last verified clustered reduction (whose shared selections are often
smaller than the unions the estimate assumed, so more merges may pay)."""

MAX_GROUPS = 2048
"""Most groups :func:`cluster_groups` pairs up (a 32 MB matrix of pair savings); beyond, the pass is skipped."""


def cluster_groups(original: Clip, reduced: Clip, objective: StoredBytes) -> tuple[dict[str, str], int]:
    """Group name -> cluster name (the name of its first group) for ``original``'s groups, from the key times
    ``reduced`` keeps (see the module docstring, step 1), and the number of merges that are expected to save
    bytes. Groups that keep identical times already share them (one cluster each set, no merge counted)."""
    groups = original.groups()
    kept_of = {t.id: t.times for t in reduced.tracks}
    n = max((len(tracks[0].times) for tracks in groups.values()), default=0)
    first: dict[tuple[bytes, str, bytes], int] = {}  # (original times, interpolation, kept times) -> cluster
    members: list[list[str]] = []
    rows: list[np.ndarray] = []
    buckets: list[tuple[bytes, str]] = []
    values: list[float] = []
    for name, tracks in groups.items():
        times, interpolation = tracks[0].times, str(tracks[0].interpolation)
        kept = kept_of[tracks[0].id]
        key = (times.tobytes(), interpolation, kept.tobytes())
        value = float(sum(objective.value_bytes(t) for t in tracks))
        if key in first:
            members[first[key]].append(name)
            values[first[key]] += value
            continue
        first[key] = len(members)
        members.append([name])
        row = np.zeros(n, dtype=bool)
        row[np.searchsorted(times, kept)] = True
        rows.append(row)
        buckets.append(key[:2])
        values.append(value)
    size = len(members)
    masks = np.array(rows, dtype=bool).reshape(size, n)
    kinds: dict[tuple[bytes, str], int] = {}
    bucket = np.array([kinds.setdefault(k, len(kinds)) for k in buckets], dtype=np.int64)
    value = np.array(values, dtype=np.float64)
    tb = float(objective.time_bytes)
    count = masks.sum(axis=1).astype(np.float64)
    alive = np.ones(size, dtype=bool)

    def savings(a: int) -> np.ndarray:
        """Bytes saved by merging cluster a with each cluster (-inf where they cannot merge)."""
        union = np.count_nonzero(masks | masks[a], axis=1).astype(np.float64)
        out = (tb + value[a]) * count[a] + (tb + value) * count - (tb + value[a] + value) * union
        out[~alive | (bucket != bucket[a])] = -np.inf
        out[a] = -np.inf
        return out

    gain = np.full((size, size), -np.inf)
    for a in range(size):
        gain[a] = savings(a)
    merges = 0
    while size > 1:
        a, b = np.unravel_index(int(np.argmax(gain)), gain.shape)
        if not gain[a, b] > 0:
            break
        a, b = int(min(a, b)), int(max(a, b))
        masks[a] |= masks[b]
        count[a] = float(np.count_nonzero(masks[a]))
        value[a] += value[b]
        members[a] += members[b]
        alive[b] = False
        gain[b, :] = gain[:, b] = -np.inf
        gain[a] = savings(a)
        gain[:, a] = gain[a]
        merges += 1
    return {name: members[root][0] for root in np.flatnonzero(alive) for name in members[root]}, merges


def _deflates_no_larger(objective: StoredBytes, trial: Clip, best: Clip) -> bool:
    """Whether ``trial``'s data deflates no larger than ``best``'s, estimated both with the objective's component
    sizes (normalized SHORT rotations) and with every track at its own storage (the writer keeps float where
    integers break the bound, e.g. on very large models)."""
    own = dataclasses.replace(objective, component_bytes={})
    return all(o.deflated(trial) <= o.deflated(best) for o in (objective, own))


def share_time_sets(
    clip: Clip,
    reduced: Clip,
    objective: Objective,
    tolerances: dict[str, Tolerance],
    verify: Verifier,
    planner: type[Planner],
    multipliers: np.ndarray,
    max_span: int,
    refine: bool,
    refit: bool,
) -> tuple[Clip, dict[str, Any] | None]:
    """The reduced clip of ``clip`` whose groups keep key times from few shared time sets where the objective
    prices that lower (the module docstring), else ``reduced``; and what was done under a bytes objective (its
    priced bytes, time sets and keys ``before`` and ``after`` the pass, equal where it did nothing, e.g. for
    USD; the number of ``clusters`` kept; with stored sizes, ``stored_before``, each round's ``stored_trials`` and
    ``stored_after`` as :class:`kfusd.reduce.objective.Stored` dicts), None under the key count.

    ``tolerances``, ``verify``, ``planner``, ``multipliers``, ``max_span``, ``refine``, ``refit``: the bounded
    method's own (:func:`kfusd.reduce.bounded.reduce_bounded`), so a clustered reduction is searched and
    verified exactly as the first one."""
    guard = isinstance(objective, KeysThenSharedTimes)
    stored = objective.stored if guard else None  # type: ignore[union-attr]
    if guard:
        objective = objective.bytes  # type: ignore[union-attr]
    if not isinstance(objective, StoredBytes):
        return reduced, None
    before = {
        "bytes": objective.of_clip(reduced),
        "time_sets": objective.time_sets(reduced),
        "keys": reduced.keys,
    }
    info: dict[str, Any] = {"objective": objective.name, "before": before, "after": before, "clusters": None}
    if not objective.share_times or len(clip.groups()) < 2:
        return reduced, info  # a USD array shares every time anyway: priced, nothing to share
    width = max(len(tracks[0].times) for tracks in clip.groups().values())
    if len(clip.groups()) * width > MAX_MASK_CELLS or len(clip.groups()) > MAX_GROUPS:
        info["skipped"] = "too many groups times keys to cluster"
        return reduced, info
    own = {t.id: t.group for t in clip.tracks}

    def ungrouped(c: Clip) -> Clip:
        return c.with_tracks([dataclasses.replace(t, group=own[t.id]) for t in c.tracks])

    def sized(c: Clip, error_m: float) -> Stored:
        assert stored is not None
        limits = (verify.max_error_m, verify.max_weight_error, verify.meter.virtual_distance_m)
        return stored(Candidate(ungrouped(c), error_m, *limits))

    best, base, kept = reduced, clip, reduced  # best result; its grouping; the kept times clustering starts from
    best_base = clip
    best_stored: Stored | None = None  # sized when a first trial is (no merge, no sizing)
    info["verifications"] = 0
    pricing = objective
    weighed = stored is None  # with stored sizes, a refusal prices key times at their deflated weight once
    rounds = 0
    while rounds < MAX_ROUNDS:
        cluster, merges = cluster_groups(base, kept, pricing)
        if not merges:
            break
        rounds += 1
        merged = base.with_tracks([dataclasses.replace(t, group=cluster[t.group]) for t in base.tracks])
        groups = prepare_groups(merged, tolerances, verify.meter.times)
        build = Builder(merged, groups, refit)
        plan = planner(groups, multipliers, max_span)
        trial, multiplier, attempts, level = _search(merged, groups, plan, verify, build, pricing)
        if multiplier is not None and refine:
            trial, _ = _refine(merged, groups, plan, verify, build, attempts, level, trial, pricing)
        info["verifications"] += len(attempts) + 1
        check = verify(trial)
        if not check.passed or not objective.of_clip(trial) < objective.of_clip(best):
            break
        if stored is not None:
            if best_stored is None:
                best_stored = sized(reduced, verify(reduced).position_max_m)
                info["stored_before"] = dataclasses.asdict(best_stored)
            trial_stored = sized(trial, check.position_max_m)
            info.setdefault("stored_trials", []).append(dataclasses.asdict(trial_stored))
            if not (trial_stored.bytes < best_stored.bytes and trial_stored.deflated < best_stored.deflated):
                info["stored_guard"] = "refused a clustering not smaller in stored bytes and deflated"
                if weighed:
                    break
                # merge only where the times saved outweigh the values added after deflate, from the best so far
                weighed, base, kept = True, best_base, best
                pricing = dataclasses.replace(objective, time_bytes=objective.time_bytes * best_stored.time_weight())
                info["time_weight"] = pricing.time_bytes / objective.time_bytes
                continue
            best_stored = trial_stored
        elif guard and not _deflates_no_larger(objective, trial, best):
            info["deflate_guard"] = "refused a clustering whose data deflates larger"
            break
        best, base, kept = trial, merged, trial
        best_base = merged
        info["clusters"] = len(merged.groups())
    if best is reduced:
        return reduced, info
    best = ungrouped(best)
    if best_stored is not None:
        info["stored_after"] = dataclasses.asdict(best_stored)
    info["after"] = {"bytes": objective.of_clip(best), "time_sets": objective.time_sets(best), "keys": best.keys}
    return best, info
