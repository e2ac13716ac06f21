"""Sharing a world-space error budget out over the tracks of a hierarchy.

Errors compound down a chain: a point's world error is at most the sum, over the animated channels on its
path from the root, of what each channel's error moves it by. With the bound ``E`` metres shared equally over
the channels of the longest animated chain through each joint, the first-order sum stays within ``E`` at
every point. Per track, in the track's own units (all figures are maxima over the clip):

- ``reach`` of joint a: the farthest point of its subtree (joints and their virtual points) from it, metres.
- ``n`` of joint a: the most animated channels (moving tracks) on the path root..d over the joints d of a's
  subtree. Its share is ``e = E / n``.
- rotation: a local rotation error theta moves the subtree by at most the chord ``2 sin(theta/2) reach``, so
  ``theta = 2 asin(e / (2 reach kappa))``; kappa is the parent's world condition number (1 without
  non-uniform scale).
- translation: ``delta = e / (meters_per_unit sigma)``, sigma the parent's largest world scale.
- scale: ``ds = e min|s| / (reach kappa)``.
- weights: ``max_weight_error`` (weights move no joint).

These are *base* tolerances; the reducer scales them by a multiplier it searches (the sum is a loose bound:
errors of different channels rarely peak at the same time and direction), accepting only multipliers whose
selection verifies with the exact metric.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kfusd.kinematics import subtrees
from kfusd.metric import ErrorMeter
from kfusd.model import Clip, Kind
from kfusd.reduce.edges import Tolerance


@dataclass
class HierarchyBudget:
    """What the tolerances were derived from, per joint (arrays of length J)."""

    reach_m: np.ndarray
    chain_channels: np.ndarray
    parent_scale: np.ndarray
    parent_condition: np.ndarray

    @property
    def max_chain(self) -> int:
        return int(self.chain_channels.max(initial=1))


def _moving(values: np.ndarray) -> bool:
    return bool(len(values) > 1 and np.any(np.ptp(values, axis=0) > 0))


def hierarchy_budget(meter: ErrorMeter, clip: Clip) -> HierarchyBudget:
    """Reach, chain channel counts and parent scales of ``clip``'s joints, from the meter's original world
    transforms (so from every sample time)."""
    skel = clip.skeleton
    nj = len(skel)
    parents = skel.parents
    subs = subtrees(parents)
    reach = meter.reach_m()
    sigma = np.ones(nj)
    kappa = np.ones(nj)
    if not meter.rigid:
        for _, _, A in meter.original_world:
            WL = np.moveaxis(A, (0, 1, 2, 3), (3, 1, 2, 0))  # (m, J, 3 rows, 3 columns)
            sv = np.linalg.svd(WL, compute_uv=False)  # (m, J, 3)
            sigma = np.maximum(sigma, sv[..., 0].max(axis=0))
            kappa = np.maximum(kappa, (sv[..., 0] / np.maximum(sv[..., 2], 1e-12)).max(axis=0))
    parent_scale = np.array([sigma[p] if p >= 0 else 1.0 for p in parents])
    parent_condition = np.array([kappa[p] if p >= 0 else 1.0 for p in parents])
    moving = np.zeros(nj, dtype=np.int64)
    for t in clip.tracks:
        if t.kind != Kind.WEIGHTS and t.joint >= 0 and _moving(t.values):
            moving[t.joint] += 1
    on_path = np.zeros(nj, dtype=np.int64)
    for j, p in enumerate(parents):
        on_path[j] = moving[j] + (on_path[p] if p >= 0 else 0)
    chain = np.array([max(int(on_path[s].max(initial=0)), 1) for s in subs], dtype=np.int64)
    return HierarchyBudget(reach, chain, parent_scale, parent_condition)


def track_tolerances(
    clip: Clip,
    budget: HierarchyBudget,
    *,
    max_error_m: float,
    max_rotation_deg: float | None,
    max_weight_error: float,
    scale_weights: bool = False,
) -> dict[str, Tolerance]:
    """Base tolerance of every track (see the module docstring). ``max_rotation_deg`` becomes a cap on
    rotation tracks. Weights keep ``max_weight_error`` at every multiplier unless ``scale_weights``."""
    mpu = float(clip.skeleton.error_meters_per_unit)
    cap = np.inf if max_rotation_deg is None else float(np.radians(max_rotation_deg))
    out: dict[str, Tolerance] = {}
    for t in clip.tracks:
        if t.kind == Kind.WEIGHTS:
            out[t.id] = Tolerance(float(max_weight_error), scaled=scale_weights)
            continue
        if t.joint < 0:
            out[t.id] = Tolerance(np.inf)
            continue
        j = t.joint
        share = max_error_m / budget.chain_channels[j]
        reach = budget.reach_m[j] * budget.parent_condition[j]
        if t.kind == Kind.ROTATION:
            base = 2.0 * np.arcsin(min(1.0, share / (2.0 * reach))) if reach > 0 else np.pi
            out[t.id] = Tolerance(float(base), cap=cap)
        elif t.kind == Kind.TRANSLATION:
            out[t.id] = Tolerance(float(share / (mpu * budget.parent_scale[j])))
        else:  # scale
            smin = float(np.min(np.abs(t.values), initial=np.inf)) if t.values.size else 1.0
            base = share * max(smin, 1e-6) / reach if reach > 0 else np.inf
            out[t.id] = Tolerance(float(base))
    return out
