"""Step 5: ratio control, "the user can control the ratio of reduction".

``keep`` is the share of a joint's frames to keep: the joint ends with exactly
``target_count(F, keep) = min(F, max(2, floor(keep * F + 0.5)))`` keyframes (F = its frame count; at least 2 so
the first and last frame stay; all frames when F <= 2). It is met in two stages:

1. **Threshold search.** The whole method (segmentation, ISD, overlap, reduction) is rerun with ISD thresholds
   found by bisection on log(threshold) in [1e-4, 10] (16 steps at most); the run whose Del count is nearest
   the target is kept (ties: the larger threshold). The result is then a genuine output of the method.
2. **Priority adjustment** of the remaining difference, which the threshold cannot always close (Del is a step
   function of the threshold, and the reduction caps it: even threshold 0 keeps only about half the frames):

   - too many keys: remove, one at a time, the key whose removal costs least. A key's cost is its largest
     normalized deviation from the straight line between its two neighbouring keys, over the joint's graphs
     (each graph divided by its amplitude W / 2, like the ISD tolerance). Non-fixed keys go before fixed ones;
     the first and last frame never go.
   - too few: add the frames where the natural-spline reconstruction through the current keys errs most
     (normalized the same way), at most one per span between keys per round, largest first.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from kfusd.paper.isd import ISD_THRESHOLD, natural_spline
from kfusd.paper.pipeline import Extraction, extract, segment_graphs

THRESHOLD_RANGE = (1e-4, 10.0)
"""Bisection bounds for the ISD threshold under ratio control."""

SEARCH_STEPS = 16


def target_count(frames: int, keep: float) -> int:
    """Keys a joint of ``frames`` frames keeps under ``keep`` (share in (0, 1]): round half up, at least 2."""
    if not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must be a share in (0, 1], got {keep!r}")
    if frames <= 2:
        return frames
    return int(min(frames, max(2, np.floor(keep * frames + 0.5))))


@dataclass(frozen=True)
class RatioResult:
    """The method's run closest to the target, and the exact key set after adjustment."""

    extraction: Extraction
    threshold: float
    """The ISD threshold of that run."""
    keys: np.ndarray
    """Exactly ``target`` sorted frame indices."""
    target: int


def _scales(graphs: np.ndarray) -> np.ndarray:
    half = 0.5 * np.ptp(graphs, axis=0)
    return np.where(half > 0, half, 1.0)


def _remove_cheapest(graphs: np.ndarray, x: np.ndarray, keys: np.ndarray, fixed: np.ndarray, count: int) -> np.ndarray:
    """Remove ``count`` keys by ascending removal cost (non-fixed first; never the first or last key)."""
    g = graphs / _scales(graphs)
    k = list(map(int, keys))
    fixed_set = set(map(int, fixed))
    prev = {k[i]: k[i - 1] for i in range(1, len(k))}
    nxt = {k[i]: k[i + 1] for i in range(len(k) - 1)}
    alive = set(k)

    def cost(f: int) -> tuple[int, float]:
        a, b = prev[f], nxt[f]
        u = (x[f] - x[a]) / (x[b] - x[a])
        dev = float(np.max(np.abs(g[f] - (g[a] + u * (g[b] - g[a])))))
        return (1 if f in fixed_set else 0, dev)

    heap = [(*cost(f), f) for f in k[1:-1]]
    heapq.heapify(heap)
    removed = 0
    while removed < count and heap:
        tier, dev, f = heapq.heappop(heap)
        if f not in alive or (tier, dev) != cost(f):
            continue  # stale entry
        alive.discard(f)
        a, b = prev.pop(f), nxt.pop(f)
        nxt[a], prev[b] = b, a
        removed += 1
        for nb in (a, b):
            if nb in prev and nb in nxt:
                heapq.heappush(heap, (*cost(nb), nb))
    return np.array(sorted(alive), dtype=np.int64)


def _add_worst(graphs: np.ndarray, x: np.ndarray, keys: np.ndarray, count: int) -> np.ndarray:
    """Add ``count`` frames where the normalized natural-spline reconstruction errs most."""
    g = graphs / _scales(graphs)
    n = len(g)
    chosen = np.zeros(n, dtype=bool)
    chosen[keys] = True
    frame = np.arange(n)
    need = count
    while need > 0:
        k = np.flatnonzero(chosen)
        err = np.max(np.abs(natural_spline(x[k], g[k], x) - g), axis=1)
        # break ties (e.g. straight graphs) towards frames far from any key
        after = np.searchsorted(k, frame)
        left = k[np.maximum(after - 1, 0)]
        right = k[np.minimum(after, len(k) - 1)]
        gap = np.minimum(np.abs(frame - left), np.abs(right - frame))
        score = err + 1e-12 * gap
        score[chosen] = -1.0
        span = np.minimum(np.searchsorted(k, frame, side="right") - 1, len(k) - 2)
        order = np.lexsort((-score, span))  # by span, best first
        first = order[np.r_[True, span[order][1:] != span[order][:-1]]]
        first = first[score[first] >= 0]
        first = first[np.argsort(-score[first], kind="stable")][:need]
        chosen[first] = True
        need -= len(first)
    return np.flatnonzero(chosen).astype(np.int64)


def meet_keep(graphs: np.ndarray, x: np.ndarray | None, keep: float) -> RatioResult:
    """The paper method on one joint's graphs (N, C) with exactly ``target_count(N, keep)`` keys."""
    g = np.asarray(graphs, dtype=np.float64)
    if g.ndim == 1:
        g = g[:, None]
    n = g.shape[0]
    x = np.arange(n, dtype=np.float64) if x is None else np.asarray(x, dtype=np.float64).reshape(-1)
    target = target_count(n, keep)
    segs = segment_graphs(g)

    def run(threshold: float) -> Extraction:
        return extract(g, x, threshold=threshold, segmentations=segs)

    best_t = ISD_THRESHOLD
    best = run(best_t)
    if len(best.reduced) != target and n > 2:
        lo, hi = np.log(THRESHOLD_RANGE[0]), np.log(THRESHOLD_RANGE[1])
        for _ in range(SEARCH_STEPS):
            mid = 0.5 * (lo + hi)
            e = run(float(np.exp(mid)))
            got = len(e.reduced)
            score, best_score = abs(got - target), abs(len(best.reduced) - target)
            if score < best_score or (score == best_score and np.exp(mid) > best_t):
                best, best_t = e, float(np.exp(mid))
            if got == target:
                break
            if got > target:  # too many keys: a larger tolerance
                lo = mid
            else:
                hi = mid
    keys = best.reduced
    if len(keys) > target:
        keys = _remove_cheapest(g, x, keys, best.fixed, len(keys) - target)
    elif len(keys) < target:
        keys = _add_worst(g, x, keys, target - len(keys))
    return RatioResult(best, best_t, keys, target)
