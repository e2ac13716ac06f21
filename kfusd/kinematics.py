"""Forward kinematics over a whole clip at once (numpy, vectorized over time): the single definition.

Joint-local transforms compose as ``T * R * S``; a joint's world transform is its parent's world transform
times its local one. Positions are in the skeleton's scene units (multiply by ``meters_per_unit`` for metres).

Two layouts of one computation: :func:`world_transforms` takes and returns time-first arrays (M, J, ...) for
callers that hold poses (convert, bench); :func:`world_frames` is the error metric's joint-first, time-last
layout (J, 3, M), whose rigid case (:func:`rigid_world_frames`) composes quaternions instead of matrices
(exact to rounding, fewer operations). Both compose T * R * S in the same order.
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


def depth_levels(parents: np.ndarray) -> list[np.ndarray]:
    """Joint indices by depth (roots first); parents come before children in the joint order."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j, p in enumerate(parents):
        depth[j] = depth[p] + 1 if p >= 0 else 0
    return [np.flatnonzero(depth == k) for k in range(int(depth.max(initial=-1)) + 1)]


def rigid_world_frames(parents: np.ndarray, T: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions X (J,3,m) and world axes A (3,J,3,m) (A[k] = image of local axis k) of a rig without
    scale, from local T (J,3,m) and unit R (J,4,m): quaternion composition, exact to rounding. All joints of
    one depth are composed in one step."""
    Q = np.empty_like(R)
    X = np.empty_like(T)
    levels = depth_levels(parents)
    roots = levels[0]
    Q[roots] = R[roots]
    X[roots] = T[roots]
    for js in levels[1:]:
        ps = parents[js]
        a = Q[ps]
        ax, ay, az, aw = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
        b = R[js]
        bx, by, bz, bw = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
        q = np.empty_like(b)
        q[:, 0] = aw * bx + ax * bw + ay * bz - az * by
        q[:, 1] = aw * by - ax * bz + ay * bw + az * bx
        q[:, 2] = aw * bz + ax * by - ay * bx + az * bw
        q[:, 3] = aw * bw - ax * bx - ay * by - az * bz
        Q[js] = q
        v = T[js]
        vx, vy, vz = v[:, 0], v[:, 1], v[:, 2]
        tx = 2.0 * (ay * vz - az * vy)
        ty = 2.0 * (az * vx - ax * vz)
        tz = 2.0 * (ax * vy - ay * vx)
        xp = X[ps]
        x = np.empty_like(v)
        x[:, 0] = xp[:, 0] + vx + aw * tx + (ay * tz - az * ty)
        x[:, 1] = xp[:, 1] + vy + aw * ty + (az * tx - ax * tz)
        x[:, 2] = xp[:, 2] + vz + aw * tz + (ax * ty - ay * tx)
        X[js] = x
    x, y, z, w = Q[:, 0], Q[:, 1], Q[:, 2], Q[:, 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    A = np.empty((3,) + T.shape)
    A[0, :, 0], A[0, :, 1], A[0, :, 2] = 1 - 2 * (yy + zz), 2 * (xy + wz), 2 * (xz - wy)
    A[1, :, 0], A[1, :, 1], A[1, :, 2] = 2 * (xy - wz), 1 - 2 * (xx + zz), 2 * (yz + wx)
    A[2, :, 0], A[2, :, 1], A[2, :, 2] = 2 * (xz + wy), 2 * (yz - wx), 1 - 2 * (xx + yy)
    return X, A


def world_frames(
    parents: np.ndarray, T: np.ndarray, R: np.ndarray, S: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """World positions X (J,3,m) and world axes A (3,J,3,m) (``A[k]`` = image of the local unit axis k, scaled
    by the world scale) from local T (J,3,m), unit R (J,4,m) xyzw and S (J,3,m), or S None for a rig without
    scale (:func:`rigid_world_frames`, quaternion composition); else :func:`world_transforms`. The layout of
    the error metric: joints first, time last."""
    if S is None:
        return rigid_world_frames(parents, T, R)
    WL, WT = world_transforms(parents, T.transpose(2, 0, 1), R.transpose(2, 0, 1), S.transpose(2, 0, 1))
    return WT.transpose(1, 2, 0), np.ascontiguousarray(WL.transpose(3, 1, 2, 0))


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
