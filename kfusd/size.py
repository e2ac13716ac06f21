"""The size of a skeleton in metres, which relative lengths (``--max-error 0.05%``) and the default bound (1 mm or
1/2000 of the size, whichever is smaller) are taken of.

The size of a clip's skeleton is the largest extent of one pose: the diagonal of the axis-aligned box around the
world positions of all joints, in the rest pose and at every sample time, taken per pose (so that a character
walking 10 m is not a 10 m skeleton) and converted to metres through ``metersPerUnit`` and the scales above and
within the hierarchy (:attr:`kfusd.model.Skeleton.error_meters_per_unit`, node scales through the forward
kinematics of :mod:`kfusd.kinematics`). A clip without joints (morph weights only) or whose joints all sit at one
point has no size (None): relative lengths then fall back to the absolute ones.
"""

from __future__ import annotations

import math

import numpy as np

from kfusd.kinematics import clip_world_positions, world_positions
from kfusd.model import Clip

CHUNK_SAMPLES = 2048
"""Sample times evaluated at once (bounds the memory of the forward kinematics to about 2048 x joints x 100 B)."""


def _pose_extent(positions: np.ndarray) -> np.ndarray:
    """Per pose (M,J,3 positions) the diagonal of the box around its joints, scene units (M,)."""
    span = positions.max(axis=1) - positions.min(axis=1)
    return np.sqrt(np.sum(span * span, axis=-1))


def skeleton_size_m(clip: Clip) -> float | None:
    """The largest single-pose extent of ``clip``'s joints in world metres (see the module doc); None when the
    clip has no joints or no extent."""
    skel = clip.skeleton
    if len(skel) == 0:
        return None
    rest_t, rest_r, rest_s = skel.rest_pose()
    rest = world_positions(skel.parents, rest_t[None], rest_r[None], rest_s[None])
    largest = float(_pose_extent(rest).max())
    times = clip.sample_times()
    for start in range(0, len(times), CHUNK_SAMPLES):
        positions = clip_world_positions(clip, times[start : start + CHUNK_SAMPLES])
        if len(positions):
            largest = max(largest, float(np.nanmax(_pose_extent(positions))))
    size = largest * float(skel.error_meters_per_unit)
    return size if math.isfinite(size) and size > 0 else None
