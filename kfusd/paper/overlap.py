"""Step 3 (paper section 2.3): overlapping, the full keyframes of a joint.

Paper: "Keyframes of motion capture data are defined by all keyframes on each motion graph. If a frame is
required at some graphs, the frame is adopted as a keyframe" (Fig. 5). The full keyframes ("Lap" in Tables
1-2) are the union of the characteristic frames of the joint's H, P and B graphs (or, for the documented
extension to translations and weights, of all its component graphs).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def overlap(frame_sets: Iterable[np.ndarray]) -> np.ndarray:
    """The full keyframes: sorted union (int64) of the per-graph frame index sets."""
    sets = [np.asarray(f, dtype=np.int64).reshape(-1) for f in frame_sets]
    if not sets:
        return np.zeros(0, dtype=np.int64)
    return np.unique(np.concatenate(sets))
