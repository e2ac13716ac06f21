"""Where a reduction is measured: the original's sample times, and for clips with CUBICSPLINE tracks also the
midpoints between them.

A LINEAR (or STEP) input plays straight (or held) between its samples, so an output within the bound at every
original sample is within it between them too, up to the curvature of the world path (the midpoints of glTF
outputs are measured as three.js plays them by the storage plan). A CUBICSPLINE input's shape between samples is
its own: with flat (zero) tangents it eases in and out at every key, and a kept key's tangents, scaled by the
longer segment's duration, ease over the whole segment (qa2 Q1: 13.9 mm in three.js between the samples of an
output 0.74 mm from the input at them). The reduction of such a clip is therefore checked at the midpoints too:
the input's exact Hermite there is the reference, so keys are kept until the output is within the bound at the
samples and between them.
"""

from __future__ import annotations

import numpy as np

from kfusd.model import Clip, Interpolation


def measured_times(clip: Clip) -> np.ndarray | None:
    """The times (seconds, increasing) a reduction of ``clip`` is verified at: None (the clip's sample times, the
    default of :class:`kfusd.metric.ErrorMeter`) unless a track is CUBICSPLINE; then the sample times and every
    midpoint between two neighbouring ones."""
    if not any(t.interpolation == Interpolation.CUBICSPLINE for t in clip.tracks):
        return None
    times = clip.sample_times()
    if len(times) < 2:
        return None
    return np.union1d(times, 0.5 * (times[:-1] + times[1:]))
