"""Steps 1-4 composed for one joint: its graphs (N, C) -> characteristic frames per graph, Lap, fixed, Del.

For a rotation the C = 3 graphs are H/P/B in degrees (:mod:`kfusd.paper.motion_graph`); the documented
extension applies the same steps to the x, y, z curves of a translation or scale and to each weight of a
weights track (graph units are then the track's own).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kfusd.paper.isd import ISD_THRESHOLD, characteristic_frames
from kfusd.paper.overlap import overlap
from kfusd.paper.reduction import fixed_frames, reduce_keyframes
from kfusd.paper.segmentation import Segmentation, segment


@dataclass(frozen=True)
class Extraction:
    """The paper method's frame sets for one joint (all sorted int64 frame indices)."""

    segmentations: tuple[Segmentation, ...]
    """Per graph."""
    characteristic: tuple[np.ndarray, ...]
    """Per graph: its characteristic frames (Tables 1-2 "H/P/B" count them)."""
    full: np.ndarray
    """Full keyframes, the union over graphs ("Lap")."""
    fixed: np.ndarray
    """Fixed frames among the full keyframes (union over graphs)."""
    reduced: np.ndarray
    """Keyframes after reduction ("Del")."""


def segment_graphs(graphs: np.ndarray) -> tuple[Segmentation, ...]:
    """The segmentation of every column of ``graphs`` (N, C)."""
    g = np.asarray(graphs, dtype=np.float64)
    return tuple(segment(g[:, c]) for c in range(g.shape[1]))


def extract(
    graphs: np.ndarray,
    x: np.ndarray | None = None,
    *,
    threshold: float = ISD_THRESHOLD,
    segmentations: tuple[Segmentation, ...] | None = None,
) -> Extraction:
    """Run segmentation, ISD refinement, overlap and reduction on one joint's graphs (N, C).

    ``x``: frame times in seconds (default 0, 1, 2, ...). ``segmentations`` may be passed to reuse them across
    thresholds (they do not depend on it).
    """
    g = np.asarray(graphs, dtype=np.float64)
    if g.ndim == 1:
        g = g[:, None]
    n = g.shape[0]
    segs = segment_graphs(g) if segmentations is None else segmentations
    if n <= 2:
        every = np.arange(n, dtype=np.int64)
        return Extraction(segs, tuple(every for _ in segs), every, every, every)
    chars = tuple(characteristic_frames(g[:, c], x, threshold=threshold, segmentation=s) for c, s in enumerate(segs))
    full = overlap(chars)
    fixed = overlap(fixed_frames(g[:, c], chars[c], s) for c, s in enumerate(segs))
    fixed = np.intersect1d(fixed, full)
    return Extraction(segs, chars, full, fixed, reduce_keyframes(full, fixed))
