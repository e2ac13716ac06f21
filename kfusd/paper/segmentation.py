"""Step 1 (paper section 2.2): split a motion graph into straight-line and curved sections.

Paper: "A straight line section is recognized when the amplitude width of a certain section is under 1/100
of the maximum amplitude width"; the section "is replaced by a horizontal straight line", and since the graph
is rebuilt with a natural spline, "two points at each endpoint" are kept so the spline stays straight there
(Fig. 4).

Precise reading (all in the graph's units, degrees for rotations, frames = key indices):

- ``W`` (amplitude width of the graph) = max - min over the whole graph.
- A stretch of consecutive frames ``[a, b]`` is *flat* when its own max - min is under ``fraction * W``
  (``fraction`` default 1/100, strict "under"), or is exactly 0 (so a constant graph is one flat stretch).
- A *straight section* is a flat stretch at least ``min_length`` frames long (default 5: the shortest stretch
  in which keeping its 2 + 2 end points drops a frame). Sections are found greedily from the left: the first
  frame from which a flat stretch of ``min_length`` starts opens a section, which extends as far right as it
  stays flat; the search resumes on the frame after it. Sections therefore never overlap and each is maximal
  to the right.
- The section is replaced by the horizontal line at its mid-range level ``(max + min) / 2`` (so no frame of it
  moves by more than ``fraction * W / 2``). Its kept *end points* are ``a, a+1, b-1, b``.
- The *curved sections* are what lies between: ``[0, a1]``, ``[b1, a2]``, ..., ``[bS, N-1]`` (inclusive; they
  share their boundary frame with the neighbouring straight section), those of one frame dropped.

Pure numpy, O(N log N): a sparse table of range minima/maxima and binary lifting find, for every start frame,
how far a flat stretch reaches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STRAIGHT_FRACTION = 0.01
"""A stretch is flat when its amplitude width is under this share of the graph's (paper: 1/100)."""

MIN_STRAIGHT_FRAMES = 5
"""Shortest straight section, in frames (keeping 2 + 2 end points of a shorter one would drop nothing)."""


@dataclass(frozen=True)
class Segmentation:
    """Straight and curved sections of one graph of ``frames`` frames (indices inclusive)."""

    frames: int
    amplitude_width: float
    """W: max - min of the whole graph, graph units (degrees)."""
    tolerance: float
    """``fraction * W``: a flat stretch's amplitude width is under this."""
    straight: np.ndarray
    """(S, 2) int64: ``[start, end]`` of each straight section, in frame order."""
    flattened: np.ndarray
    """(N,) the graph with each straight section replaced by its horizontal line."""

    @property
    def curved(self) -> np.ndarray:
        """(K, 2) int64: ``[start, end]`` of each curved section, sharing boundary frames with straight ones."""
        bounds = [0]
        for a, b in self.straight:
            bounds += [int(a), int(b)]
        bounds.append(self.frames - 1)
        pairs = np.array(bounds, dtype=np.int64).reshape(-1, 2)
        return pairs[pairs[:, 1] > pairs[:, 0]].reshape(-1, 2)

    @property
    def end_points(self) -> np.ndarray:
        """Sorted frames kept for the straight sections: two at each end (``a, a+1, b-1, b``)."""
        if len(self.straight) == 0:
            return np.zeros(0, dtype=np.int64)
        a, b = self.straight[:, 0], self.straight[:, 1]
        return np.unique(np.concatenate([a, a + 1, b - 1, b]))

    @property
    def straight_mask(self) -> np.ndarray:
        """(N,) bool: frames inside a straight section (its end points included)."""
        mask = np.zeros(self.frames, dtype=bool)
        for a, b in self.straight:
            mask[a : b + 1] = True
        return mask

    @property
    def interior_mask(self) -> np.ndarray:
        """(N,) bool: frames strictly between the kept end points of a straight section (the ones it drops)."""
        mask = np.zeros(self.frames, dtype=bool)
        for a, b in self.straight:
            mask[a + 2 : b - 1] = True
        return mask


def flat_reach(y: np.ndarray, tolerance: float) -> np.ndarray:
    """For every frame i, the last frame e[i] >= i such that ``y[i..e[i]]`` is flat (max - min under
    ``tolerance``, or exactly 0). Vectorized binary lifting over a sparse table; (N,) int64."""
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    n = len(y)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    mins, maxs = [y], [y]
    width = 1
    while 2 * width <= n:  # level k holds min/max of y[i : i + 2**k]
        lo, hi = mins[-1], maxs[-1]
        mins.append(np.minimum(lo[:-width], lo[width:]))
        maxs.append(np.maximum(hi[:-width], hi[width:]))
        width *= 2
    end = np.arange(n, dtype=np.int64)
    cur_min = y.copy()
    cur_max = y.copy()
    for k in range(len(mins) - 1, -1, -1):
        step = 1 << k
        start = end + 1  # candidate block y[end+1 : end+1+step]
        can = start + step <= n
        idx = np.where(can, start, 0)
        new_min = np.minimum(cur_min, mins[k][np.minimum(idx, len(mins[k]) - 1)])
        new_max = np.maximum(cur_max, maxs[k][np.minimum(idx, len(maxs[k]) - 1)])
        spread = new_max - new_min
        ok = can & ((spread < tolerance) | (spread == 0.0))
        end = np.where(ok, end + step, end)
        cur_min = np.where(ok, new_min, cur_min)
        cur_max = np.where(ok, new_max, cur_max)
    return end


def segment(
    y: np.ndarray, *, fraction: float = STRAIGHT_FRACTION, min_length: int = MIN_STRAIGHT_FRAMES
) -> Segmentation:
    """Straight and curved sections of a graph ``y`` (N,) (see the module docstring for the exact rule)."""
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    n = len(y)
    if min_length < 4:
        raise ValueError("a straight section keeps 2 + 2 end points, so min_length must be at least 4")
    width = float(np.ptp(y)) if n else 0.0
    tol = fraction * width
    reach = flat_reach(y, tol)
    qualifies = (reach - np.arange(n) + 1) >= min_length
    # next_start[j]: first qualifying start frame >= j (n if none)
    cand = np.where(qualifies, np.arange(n), n)
    next_start = np.minimum.accumulate(cand[::-1])[::-1] if n else cand
    sections: list[tuple[int, int]] = []
    j = 0
    while j < n:
        i = int(next_start[j])
        if i >= n:
            break
        e = int(reach[i])
        sections.append((i, e))
        j = e + 1
    straight = np.array(sections, dtype=np.int64).reshape(-1, 2)
    flat = y.copy()
    for a, b in straight:
        part = y[a : b + 1]
        flat[a : b + 1] = 0.5 * (part.max() + part.min())
    return Segmentation(n, width, tol, straight, flat)
