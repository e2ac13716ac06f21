"""Storage plans of one glTF document kept by what decides them, so that one plan is never measured twice.

A run of the quantized default glTF output plans storage (:meth:`kfusd.io.gltf.GltfDocument.plan_web`, the
costliest stage of a long clip: three.js's playback at every measured time) both to judge candidates
(:class:`kfusd.compress.StoredSizes`, at most :data:`kfusd.compress.JUDGE_TIMES` of the input's times plus every
key time the candidate keeps) and for the output (:func:`kfusd.compress._plan_storage`, at every input time).
Where the candidate a judgement accepted is the output, and its kept key times already cover every input time
(a noisy clip keeping every frame of some channel), both plans are measured on the same clip, at the same times,
within the same budget: :class:`PlanCache` returns the first one again instead of measuring it twice.

Exact by construction: an entry serves a call only when everything :func:`kfusd.io.web_plan.plan_web` reads is the
same: the clip's skeleton (the same object), name, frame rate and every track (id, kind, joint, group,
interpolation, storage, Euler order, times, values, tangents: a digest of their bytes), the measured times as
``plan_web`` unites them with the tracks' key times, the storage flags, the budget as ``plan_web`` resolves it
(given, else from the clip's provenance), the nodes' rest values, the virtual distance and the point set (the same
object); the weight budget too, unless the clip has no weights track (``plan_web`` reads it only for weights
tracks' tolerances and their measured deviation, 0 without them). The clip's provenance enters the plan only as its
budget and as the recorded error ``plan_web`` raises by the measured deviation: a served plan gets the calling clip
with that provenance, as :func:`kfusd.io.web_plan.plan_web` writes it.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from kfusd.io.web_plan import DEFAULT_WEIGHT_BOUND, WebPlan, WebStorage
from kfusd.model import Clip, Interpolation, Kind
from kfusd.points import PointSet

S = TypeVar("S")

CACHED_PLANS = 1
"""Plans a :class:`PlanCache` holds (the most recently used; the oldest is let go before a new one is measured):
a plan holds its quantized keys, and the plan served again is the last one judged (the accepted candidate's).
Holding 3 raised the noisy 20,000-frame x 27-joint glb's peak RSS from 1,100 to 1,165 MiB: the judged plans were
held while the next was measured."""


@dataclass
class _Entry:
    skeleton: Any
    points: PointSet | None
    plan: WebPlan
    served: list[WebPlan] = field(default_factory=list)
    """The copies of ``plan`` served (:func:`_for_clip`)."""
    sizes: dict[tuple[bool, bool], Any] = field(default_factory=dict)
    """The plan's stored sizes by the storage's (quantize, meshopt) flags (:meth:`PlanCache.sizes`)."""


class PlanCache:
    """:meth:`plan` is ``doc.plan_web`` (a glTF document's), each distinct call measured once (module docstring);
    :meth:`sizes` the stored sizes of a plan it returned, each measured once. ``size``: plans held
    (:data:`CACHED_PLANS`). ``hits`` and ``misses`` count the plans served and measured, ``size_hits`` the stored
    sizes served."""

    def __init__(self, doc: Any, size: int = CACHED_PLANS) -> None:
        self.doc = doc
        self.size = size
        self.hits = 0
        self.misses = 0
        self.size_hits = 0
        self._plans: OrderedDict[bytes, _Entry] = OrderedDict()

    def plan(
        self, clip: Clip, web: WebStorage, points: PointSet | None = None, *, times: np.ndarray | None = None
    ) -> WebPlan:
        """``doc.plan_web(clip, web, points, times=times)``, or the plan of an earlier call that read the same."""
        key = self._key(clip, web, times)
        found = self._plans.get(key)
        if found is not None and found.skeleton is clip.skeleton and found.points is points:
            self._plans.move_to_end(key)
            self.hits += 1
            served = _for_clip(found.plan, clip)
            found.served.append(served)
            return served
        self.misses += 1
        while self._plans and len(self._plans) >= self.size:  # let go first: not held while the next is measured
            self._plans.popitem(last=False)
        plan = self.doc.plan_web(clip, web, points, times=times)
        if self.size > 0:
            self._plans[key] = _Entry(clip.skeleton, points, plan)
        return plan

    def sizes(self, plan: WebPlan, web: WebStorage, measure: Callable[[WebPlan], S]) -> S:
        """``measure(plan)``: the stored sizes of ``plan`` written with ``web``
        (:func:`kfusd.compress.stored_sizes`), or what it gave for the same plan (this cache's, or a copy it
        served: the same tracks and storage) with the same storage flags. The writer reads nothing else of ``web``
        when given a plan, and the clip's provenance is not animation data."""
        flags = (web.quantize, web.meshopt)
        for entry in self._plans.values():
            if entry.plan is plan or any(p is plan for p in entry.served):
                if flags in entry.sizes:
                    self.size_hits += 1
                else:
                    entry.sizes[flags] = measure(plan)
                return entry.sizes[flags]
        return measure(plan)

    def clear(self) -> None:
        """Let every held plan go."""
        self._plans.clear()

    def _key(self, clip: Clip, web: WebStorage, times: np.ndarray | None) -> bytes:
        """A digest of what ``plan_web`` reads of the call (the module docstring), skeleton and points aside."""
        sources = self.doc._sources
        only = [t for t in clip.tracks if (clip.name, t.id) in sources]
        if times is None:  # GltfDocument.plan_web's default: the input's key times of the clip's channels
            found = [sources[(clip.name, t.id)].times for t in only]
            times = np.unique(np.concatenate(found)) if found else np.zeros(0)
        planned = [t for t in only if t.interpolation != Interpolation.CUBICSPLINE]
        at = np.unique(np.concatenate([np.asarray(times, dtype=np.float64)] + [t.times for t in planned]))
        prior = clip.prior or {}
        budget = web.budget_m
        if budget is None:
            bound, spent = prior.get("max_error_m"), prior.get("error_m")
            budget = bound - spent if bound is not None and spent is not None else 0.0
        weights: float | None = None
        if any(t.kind == Kind.WEIGHTS for t in clip.tracks):
            weights = web.weight_budget
            if weights is None:
                weights = DEFAULT_WEIGHT_BOUND - (prior.get("weights_error") or 0.0)
        h = hashlib.blake2b(digest_size=32)
        scalars = (clip.name, clip.frame_rate, web.quantize, web.meshopt, web.virtual_distance_m, budget, weights)
        h.update(repr(scalars).encode())
        h.update(repr([t.id for t in only]).encode())
        for t in clip.tracks:
            fields = (t.id, str(t.kind), t.joint, t.group, str(t.interpolation), str(t.storage), t.euler_order)
            h.update(repr(fields).encode())
            for a in (t.times, t.values, t.in_tangents, t.out_tangents):
                _update(h, a)
        _update(h, at)
        for joint, node in sorted((web.rest or {}).items()):
            h.update(repr(joint).encode())
            for a in node if node is not None else (None,):
                _update(h, a)
        return h.digest()


def _update(h: Any, a: np.ndarray | None) -> None:
    """Feed an array (its dtype, shape and bytes) or None to a digest."""
    if a is None:
        h.update(b"none")
        return
    a = np.ascontiguousarray(a)
    h.update(repr((a.dtype.str, a.shape)).encode())
    h.update(a.tobytes())


def _for_clip(plan: WebPlan, clip: Clip) -> WebPlan:
    """``plan`` as :func:`kfusd.io.web_plan.plan_web` returns it for ``clip`` (the same tracks): a quantized plan
    records its measured deviation in the clip's provenance (``error_m``, ``weights_error``), a clip stored as it
    is keeps its own."""
    out = clip
    if plan.tracks and clip.prior is not None:
        prior = dict(clip.prior)
        prior["error_m"] = float(prior["error_m"]) + plan.deviation_m
        if prior.get("weights_error") is not None:
            prior["weights_error"] = float(prior["weights_error"]) + plan.weights_deviation
        out = dataclasses.replace(clip, prior=prior)
    return dataclasses.replace(plan, clip=out, notes=list(plan.notes))
