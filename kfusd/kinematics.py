"""Forward kinematics over a whole clip at once (numpy, vectorized over time).

Joint-local transforms compose as ``T * R * S``; a joint's world transform is its parent's world transform
times its local one. Positions are in the skeleton's scene units (multiply by ``meters_per_unit`` for metres).
"""

from __future__ import annotations

import numpy as np

from kfusd.interpolate import evaluate
from kfusd.model import Clip, Kind


def local_pose(clip: Clip, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint-local translations (M,J,3), rotations (M,J,4) xyzw and scales (M,J,3) at times t (seconds).

    Channels that no track animates keep the skeleton's rest values. Weights tracks are ignored.
    """
    t = np.asarray(t, dtype=np.float64)
    rt, rr, rs = clip.skeleton.rest_pose()
    m = len(t)
    T = np.broadcast_to(rt, (m,) + rt.shape).copy()
    R = np.broadcast_to(rr, (m,) + rr.shape).copy()
    S = np.broadcast_to(rs, (m,) + rs.shape).copy()
    target = {Kind.TRANSLATION: T, Kind.ROTATION: R, Kind.SCALE: S}
    for track in clip.tracks:
        if track.kind == Kind.WEIGHTS or track.joint < 0:
            continue
        target[track.kind][:, track.joint] = evaluate(track, t)
    return T, R, S


def _rotation_scale(R: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Local linear parts R*S as (3,3,J,M) arrays (row, column, joint, time), for the unrolled products."""
    q = np.moveaxis(R, (0, 1, 2), (2, 1, 0))  # (4,J,M)
    q = q / np.sqrt(np.sum(q * q, axis=0, keepdims=True))
    x, y, z, w = q
    m = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    s = np.moveaxis(S, (0, 1, 2), (2, 1, 0))  # (3,J,M): column c is scaled by S_c
    return m * s[None]


def world_transforms(parents: np.ndarray, T: np.ndarray, R: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World linear parts (M,J,3,3) and world translations (M,J,3) of local poses (see local_pose).

    ``parents`` (J,) must list parents before children (-1 for roots). Column-vector convention:
    a local point p maps to ``L @ p + t``.
    """
    L = _rotation_scale(R, S)  # (3,3,J,M)
    Tj = np.moveaxis(T, (0, 1, 2), (2, 0, 1))  # (J,3,M)
    J = len(parents)
    WL = np.empty((J, 3, 3) + L.shape[3:])
    WT = np.empty_like(Tj)
    for j, p in enumerate(parents):
        B = L[:, :, j]
        if p < 0:
            WL[j] = B
            WT[j] = Tj[j]
            continue
        A = WL[p]
        for a in range(3):
            for c in range(3):
                WL[j, a, c] = A[a, 0] * B[0, c] + A[a, 1] * B[1, c] + A[a, 2] * B[2, c]
            WT[j, a] = A[a, 0] * Tj[j, 0] + A[a, 1] * Tj[j, 1] + A[a, 2] * Tj[j, 2] + WT[p, a]
    return np.moveaxis(WL, 3, 0), np.moveaxis(WT, 2, 0)


def world_positions(parents: np.ndarray, T: np.ndarray, R: np.ndarray, S: np.ndarray) -> np.ndarray:
    """World positions (M,J,3) of every joint, in scene units."""
    return world_transforms(parents, T, R, S)[1]


def clip_world_positions(clip: Clip, t: np.ndarray) -> np.ndarray:
    """World positions (M,J,3) of every joint of ``clip`` at times t, in scene units."""
    return world_positions(clip.skeleton.parents, *local_pose(clip, t))


def subtrees(parents: np.ndarray) -> list[np.ndarray]:
    """Each joint's subtree (itself and every descendant), sorted joint indices."""
    children: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    sub: list[list[int]] = [[j] for j in range(len(parents))]
    for j in range(len(parents) - 1, -1, -1):
        for c in children[j]:
            sub[j].extend(sub[c])
    return [np.array(sorted(s), dtype=np.int64) for s in sub]
