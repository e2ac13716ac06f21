"""Step 4 (paper section 2.3): reduction of the full keyframes, "Lap" -> "Del".

**Fixed frames** (Fig. 6) can never be removed. Per graph, over the segmented graph (straight sections
horizontal):

1. local maxima and minima: frames where the graph turns (the sign of the frame-to-frame difference changes,
   zero differences skipped; of a plateau, its first frame). Frames strictly inside a straight section are
   flat and not extrema; its end points are fixed by rule 2.
2. the ends of every straight section: all four kept end points ``a, a+1, b-1, b``, because the paper keeps
   two points at each end so the natural spline stays straight there (Fig. 4); losing the inner one to the
   merge or thinning below would bend it.
3. a frame with a "large angle difference" on both sides, together with the frames on both sides. The sides
   are its neighbours among the graph's characteristic frames (the keyframe graph of Fig. 6) and "large"
   means more than ``large_difference`` (default 0.5, the paper's 50%) of the graph's amplitude width W.

plus the first and last frame of the clip. A joint's fixed frames are the union over its graphs, and only
frames that are keyframes matter (a fixed frame that no graph selected is not added).

**Reduction frames** (Fig. 7), applied in this order to the joint's full keyframes:

1. *merge* (Fig. 7(1)): "when there is no frame data between characteristic frames", i.e. a run of keyframes at
   adjacent frame indices, the run's non-fixed frames (each maximal run of them, two or more) are replaced by
   one keyframe at their centre (the lower middle frame for an even run, since keys stay on frames);
2. *thinning* (Fig. 7(2)): "if three frame data have continued and the central point is not a fixed frame, the
   central point is removed". Read as three consecutive **keyframes** (not necessarily adjacent frame
   indices), in one pass left to right: for the keys (k[j-1], k[j], k[j+1]), a non-fixed k[j] is removed and
   the next triple starts at k[j+1]; a fixed k[j] stays and the next triple starts at k[j]. So at most every
   other non-fixed key goes, and never two neighbours.

The keyframe reading of thinning is the one that reproduces the tables: on the CMU clips at 30 fps in windows
of 51 frames it gives Del/Lap 0.73 over all windows (0.63-0.78 per clip; Tables 1-2: 0.73 and 0.66). Reading
"three consecutive frames" as three adjacent frame indices gives 0.86 (0.81-0.87 per clip), because after the
merge few such triples remain.

On long 120 fps clips almost every full keyframe is fixed (94-95% on the CMU clips: many short straight
sections, each with four fixed end points, and jitter extrema), so the reduction barely acts there.
"""

from __future__ import annotations

import numpy as np

from kfusd.paper.segmentation import Segmentation, segment

LARGE_DIFFERENCE = 0.5
"""A "large angle difference" exceeds this share of the graph's amplitude width (paper: 50%)."""


def local_extrema(graph: np.ndarray, segmentation: Segmentation | None = None) -> np.ndarray:
    """Frames (sorted int64) where the graph has a local maximum or minimum, ends excluded (fixed rule 1).

    ``graph`` should be the segmented graph (``segmentation.flattened``); frames strictly inside a straight
    section are never returned.
    """
    g = np.asarray(graph, dtype=np.float64).reshape(-1)
    n = len(g)
    if n < 3:
        return np.zeros(0, dtype=np.int64)
    sign = np.sign(np.diff(g))
    nonzero = np.flatnonzero(sign)
    if len(nonzero) < 2:
        return np.zeros(0, dtype=np.int64)
    s = sign[nonzero]
    turns = np.flatnonzero(s[1:] != s[:-1])  # the difference nonzero[t] is followed by an opposite one
    extrema = nonzero[turns] + 1  # first frame after the last rising (falling) step: plateau start
    if segmentation is not None and len(extrema):
        extrema = extrema[~segmentation.interior_mask[extrema]]
    return extrema.astype(np.int64)


def large_difference_frames(
    graph: np.ndarray, keys: np.ndarray, *, large_difference: float = LARGE_DIFFERENCE
) -> np.ndarray:
    """Fixed rule 3: keys whose value differs from both neighbouring keys by more than ``large_difference * W``
    (W = the graph's amplitude width), with those two neighbours. Sorted int64 frame indices."""
    g = np.asarray(graph, dtype=np.float64).reshape(-1)
    k = np.asarray(keys, dtype=np.int64).reshape(-1)
    width = float(np.ptp(g)) if len(g) else 0.0
    if len(k) < 3 or width == 0.0:
        return np.zeros(0, dtype=np.int64)
    step = np.abs(np.diff(g[k]))
    limit = large_difference * width
    centre = np.flatnonzero((step[:-1] > limit) & (step[1:] > limit)) + 1
    return np.unique(np.concatenate([k[centre - 1], k[centre], k[centre + 1]]))


def fixed_frames(
    graph: np.ndarray,
    keys: np.ndarray,
    segmentation: Segmentation | None = None,
    *,
    large_difference: float = LARGE_DIFFERENCE,
) -> np.ndarray:
    """All fixed frames (sorted int64) of one graph whose characteristic frames are ``keys``: the first and last
    frame, local extrema, straight-section end points and large-difference frames with their neighbours.

    ``graph`` is the original graph; its segmentation (default ``segment(graph)``) gives the segmented one.
    """
    seg = segment(graph) if segmentation is None else segmentation
    n = seg.frames
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    flat = seg.flattened
    parts = [
        np.array([0, n - 1], dtype=np.int64),
        local_extrema(flat, seg),
        seg.end_points,
        large_difference_frames(flat, keys, large_difference=large_difference),
    ]
    return np.unique(np.concatenate(parts))


def merge_adjacent(keys: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """Reduction rule 1 (Fig. 7(1)): every maximal run (two or more) of non-fixed keys at adjacent frame indices
    becomes its centre frame (lower middle for an even run). Fixed keys stay. Sorted int64."""
    k = np.unique(np.asarray(keys, dtype=np.int64))
    if len(k) < 2:
        return k
    is_fixed = np.isin(k, fixed)
    # a new run of non-fixed keys starts where the previous key is not one frame before, or is fixed
    starts = np.ones(len(k), dtype=bool)
    starts[1:] = (np.diff(k) != 1) | is_fixed[:-1]
    run_id = np.cumsum(starts) - 1
    free = ~is_fixed
    ids = run_id[free]
    members = k[free]
    out = [k[is_fixed]]
    if len(members):
        first = np.r_[0, np.flatnonzero(np.diff(ids)) + 1]
        length = np.diff(np.r_[first, len(ids)])
        out.append(members[first + (length - 1) // 2])
    return np.unique(np.concatenate(out))


def thin_triples(keys: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """Reduction rule 2 (Fig. 7(2)): of three consecutive keys the non-fixed middle one is removed, in one
    left-to-right pass (the next triple starts at the key after a removed one). Sorted int64."""
    k = np.unique(np.asarray(keys, dtype=np.int64))
    is_fixed = np.isin(k, fixed)
    keep = np.ones(len(k), dtype=bool)
    j = 1
    while j < len(k) - 1:
        if is_fixed[j]:
            j += 1
        else:
            keep[j] = False
            j += 2
    return k[keep]


def reduce_keyframes(full_keyframes: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """The reduced keyframes ("Del"): merge (rule 1), then thinning (rule 2), of the full keyframes.

    ``fixed`` may hold frames that are not keyframes; they are ignored (nothing is added). Sorted int64.
    """
    lap = np.unique(np.asarray(full_keyframes, dtype=np.int64))
    fixed = np.intersect1d(np.asarray(fixed, dtype=np.int64), lap)
    return thin_triples(merge_adjacent(lap, fixed), fixed)
