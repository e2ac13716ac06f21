"""Step 2 (paper section 2.1): characteristic frames of a motion graph by a curve refinement in the spirit of ISD.

The paper applies its handwritten-curve method ISD ("interactive sequential drawing", ref. [4], not available)
which "can retrieve control points of a natural spline curve from handwritten curves", with "threshold on ISD
0.13". The ISD paper being unavailable, this module implements that contract as a refinement of natural-spline
control points:

1. Control points start as the graph's first and last frame and the 2 + 2 end points of every straight section
   (:mod:`kfusd.paper.segmentation`).
2. A natural cubic spline (:func:`natural_spline`: the curve of scipy ``CubicSpline(bc_type="natural")``,
   over the key times ``x``) is drawn through the control points of the *segmented* graph (straight sections
   already horizontal).
3. Its deviation from the segmented graph is measured, vertically in graph units, at every frame of the curved
   sections (frames inside straight sections are represented by their end points and not measured).
4. In every span between consecutive control points whose largest deviation exceeds the tolerance, the frame
   of largest deviation becomes a control point (all offending spans in one round, like Douglas-Peucker, so a
   4,500-frame graph needs a few dozen spline fits, not thousands). Rounds repeat until no frame deviates by
   more than the tolerance. The control points are the graph's *characteristic frames*.

**The threshold reading.** The graph is normalized to unit *amplitude*: half its amplitude width W (max - min
over the whole graph), so the tolerance is ``threshold * W / 2`` in graph units (degrees). The paper's 0.13
thus lets the rebuilt curve stray by 13% of the graph's amplitude (6.5% of its amplitude width). The reading is
calibrated on the five CMU clips of the corpus, resampled to 30 fps and cut into windows of the lengths of the
paper's Figs. 8-9 (51 and 62 frames; ``bench/paper_experiment.py``). Averaged over all windows and animated
joints it gives per-axis counts of 45/43/43% of F (51 frames) and 44/41/41% (62), overlaps (Lap) of 71% and
70%, and after reduction Del/Lap 0.73-0.74 and Ratio 47.9% and 48.5%; the paper's Tables 1-2 average 44/40/37%
and 41/43/39% per axis, Lap 72% and 73%, Del/Lap 0.73 and 0.66, Ratio 47.6% and 50.9%. Per clip the per-axis
share ranges over 32-49%. Other readings of the same 0.13 miss the tables: as a share of the full width W,
31% of F per axis (median 27%); as degrees, 83% (median 89%), and not scale-free, whereas the tables show
similar counts for joints of very different motion ranges.

Because the tolerance is relative to the graph's own range, the count depends on the motion's shape, not its
size. On a long clip W spans every gesture of the clip, so the tolerance grows with the clip's range.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgtsv

from kfusd.paper.segmentation import Segmentation, segment

ISD_THRESHOLD = 0.13
"""The paper's ISD threshold: allowed deviation as a share of the graph's amplitude (W / 2)."""


def isd_tolerance(amplitude_width: float, threshold: float = ISD_THRESHOLD) -> float:
    """The allowed deviation in graph units (degrees) for a graph of amplitude width W: ``threshold * W / 2``."""
    return threshold * 0.5 * amplitude_width


def natural_spline(x_keys: np.ndarray, y_keys: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A natural cubic spline through (x_keys, y_keys), evaluated at x; a line for 2 keys, a constant for 1.

    The same curve as scipy ``CubicSpline(x_keys, y_keys, bc_type="natural")`` (second derivative 0 at both
    ends), solved here directly (one tridiagonal LAPACK solve) because the refinement fits thousands of them.
    ``y_keys`` may be (K,) or (K, C); ``x_keys`` strictly increasing. Outside the keys the end cubics extend.
    """
    xk = np.asarray(x_keys, dtype=np.float64)
    yk = np.asarray(y_keys, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    k = len(xk)
    if k == 1:
        return np.broadcast_to(yk[0], (len(x),) + yk.shape[1:]).copy()
    col = yk.reshape(k, -1)
    h = np.diff(xk)
    slope = np.diff(col, axis=0) / h[:, None]
    m = np.zeros_like(col)  # second derivatives at the keys; natural: 0 at both ends
    if k == 3:
        m[1] = 6.0 * (slope[1] - slope[0]) / (2.0 * (h[0] + h[1]))
    elif k > 3:
        off = h[1:-1]
        _, _, _, sol, info = dgtsv(off.copy(), 2.0 * (h[:-1] + h[1:]), off.copy(), 6.0 * np.diff(slope, axis=0))
        if info != 0:
            raise ValueError("natural spline: singular system (repeated key times?)")
        m[1:-1] = sol
    i = np.clip(np.searchsorted(xk, x, side="right") - 1, 0, k - 2)
    hi = h[i][:, None]
    a = (xk[i + 1][:, None] - x[:, None]) / hi  # weight of the left key, 1 -> 0 across the span
    b = 1.0 - a
    out = a * col[i] + b * col[i + 1] + ((a**3 - a) * m[i] + (b**3 - b) * m[i + 1]) * (hi * hi) / 6.0
    return out.reshape((len(x),) + yk.shape[1:])


def characteristic_frames(
    y: np.ndarray,
    x: np.ndarray | None = None,
    *,
    threshold: float = ISD_THRESHOLD,
    segmentation: Segmentation | None = None,
) -> np.ndarray:
    """The characteristic frames (sorted int64 indices) of one motion graph ``y`` (N,), graph units.

    ``x`` are the frame times (seconds; default 0, 1, 2, ...); ``segmentation`` defaults to ``segment(y)``.
    The result always holds the first and last frame and every straight section's 2 + 2 end points; with
    ``threshold`` 0 it holds every curved-section frame the spline does not already pass through exactly.
    """
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    n = len(y)
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    x = np.arange(n, dtype=np.float64) if x is None else np.asarray(x, dtype=np.float64).reshape(-1)
    if len(x) != n:
        raise ValueError(f"{len(x)} times for {n} frames")
    seg = segment(y) if segmentation is None else segmentation
    graph = seg.flattened
    control = np.zeros(n, dtype=bool)
    control[[0, n - 1]] = True
    control[seg.end_points] = True
    if seg.amplitude_width == 0.0:
        return np.flatnonzero(control)
    tol = isd_tolerance(seg.amplitude_width, threshold)
    measured = ~seg.interior_mask
    frame = np.arange(n)
    while True:
        keys = np.flatnonzero(control)
        dev = np.abs(natural_spline(x[keys], graph[keys], x) - graph)
        dev[~measured | control] = 0.0
        span = np.minimum(np.searchsorted(keys, frame, side="right") - 1, len(keys) - 2)
        span_max = np.maximum.reduceat(dev, keys[:-1])
        worst = np.flatnonzero((dev > tol) & (dev == span_max[span]))
        if len(worst) == 0:
            return keys
        _, first = np.unique(span[worst], return_index=True)  # one frame per offending span
        control[worst[first]] = True
