"""What the position bound covers: per joint, the points whose world positions must stay within the bound.

A :class:`PointSet` is the seam between what a file shows and the error metric (:mod:`kfusd.metric`):

- ``local[j]`` (N_j, 3): points rigidly attached to joint j, in j's local frame (the coordinates that j's world
  transform maps to scene units: ``world = L_j @ p + t_j``). The metric measures each point's world distance
  between original and reduced, in metres (scene units times ``Skeleton.error_meters_per_unit``), so whatever
  node scales lie above j, a point's error is a world error.
- ``weight[j]`` (N_j,): each point's distance is multiplied by its weight (a skinned vertex moves by its skin
  weight times its joint's motion; 1 for the joint and its virtual points).
- ``morph_scale_m`` by weights-track id (C,): metres a vertex moves per unit of each morph-target weight (the
  target's largest displacement in world metres), so a weight error has a length (weight error x scale).

:func:`virtual_points` builds today's set: the joint origin and 3 points ``virtual_distance_m`` away along its
local +X, +Y, +Z axes, placed in the joint's frame so that they are that far *in world metres* in the original's
first pose (a skeleton under a 0.01 armature gets offsets 100 times longer in local units, issue 13 cause 1).
The mesh bound (``kfusd/mesh.py``) builds sets from skinned vertices and morph targets with the same class.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

UNIT_SCALE_TOLERANCE = 1e-5
"""A world axis whose length is within this of 1 is a unit axis (float32 rounding of unit scales), offsets are
then exactly the virtual distance."""


@dataclass(frozen=True)
class PointSet:
    """Per joint, the points the position bound covers (see the module docstring for units)."""

    local: list[np.ndarray]
    """Per joint (N_j, 3) float64: points in the joint's local frame."""
    weight: list[np.ndarray]
    """Per joint (N_j,) float64 >= 0: the factor on each point's distance."""
    morph_scale_m: dict[str, np.ndarray] = field(default_factory=dict)
    """Per weights-track id (C,): world metres per unit weight of each morph target (empty: weights are
    measured in weight units only)."""
    label: str = "custom"
    """What the set is, for reports: "joints" (joints and virtual points), "mesh", ..."""

    def __post_init__(self) -> None:
        if len(self.local) != len(self.weight):
            raise ValueError("PointSet: one weight array per joint")
        for j, (p, w) in enumerate(zip(self.local, self.weight, strict=True)):
            if p.ndim != 2 or p.shape[1] != 3 or w.shape != (len(p),):
                raise ValueError(f"PointSet: joint {j} needs (N, 3) points and (N,) weights")

    def __len__(self) -> int:
        return len(self.local)

    def padded(self) -> tuple[np.ndarray, np.ndarray]:
        """(J, P, 3) points and (J, P) weights, P the largest N_j; padding points are the origin, weight 0."""
        nj = len(self.local)
        p = max((len(x) for x in self.local), default=0)
        pts = np.zeros((nj, p, 3))
        wts = np.zeros((nj, p))
        for j, (x, w) in enumerate(zip(self.local, self.weight, strict=True)):
            pts[j, : len(x)] = x
            wts[j, : len(w)] = w
        return pts, wts


def virtual_offsets(axes_first_pose: np.ndarray, distance_units: float) -> np.ndarray:
    """(J, 3) local offsets along each joint's local axes that lie ``distance_units`` (scene units) away in the
    world, from the world axes (3, J, 3) of the original's first pose (``axes[k, j]`` = image of local axis k).
    Unit axes (within :data:`UNIT_SCALE_TOLERANCE`) give exactly ``distance_units``."""
    length = np.sqrt(np.sum(axes_first_pose * axes_first_pose, axis=2)).T  # (J, 3)
    unit = np.abs(length - 1.0) <= UNIT_SCALE_TOLERANCE
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(unit, distance_units, distance_units / length)
    return np.where(np.isfinite(out), out, distance_units)


def virtual_points(offsets: np.ndarray) -> PointSet:
    """Each joint's origin and one point along each local axis at ``offsets`` (J, 3) (see :func:`virtual_offsets`),
    weight 1: the metric of issue 5 (joints and virtual points), in world metres."""
    local = []
    for o in np.asarray(offsets, dtype=np.float64).reshape(-1, 3):
        p = np.zeros((4, 3))
        p[1, 0], p[2, 1], p[3, 2] = o
        local.append(p)
    return PointSet(local, [np.ones(4) for _ in local], label="joints")
