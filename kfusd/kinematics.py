"""Forward kinematics over a whole clip at once: the single definition.

One pass over the joints in their order (parents first; numba kernels in :mod:`kfusd.kinematics_kernels`),
vectorized over time inside: linear in joints x times whatever the depth.

Joint-local transforms compose as ``T * R * S``; a joint's world transform is its parent's world transform
times its local one. Positions are in the skeleton's scene units (multiply by ``meters_per_unit`` for metres).

Two layouts of one computation: :func:`world_transforms` takes and returns time-first arrays (M, J, ...) for
callers that hold poses (convert, bench); :func:`world_frames` is the error metric's joint-first, time-last
layout (J, 3, M), whose rigid case (:func:`rigid_world_frames`) composes quaternions instead of matrices
(exact to rounding, fewer operations). Both compose T * R * S in the same order.
"""

from __future__ import annotations

import numpy as np

from kfusd.interpolate import evaluate, evaluate_keys, plays_half
from kfusd.model import Clip, Interpolation, Kind, Track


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
        target[track.kind][:, track.joint] = evaluate_window(track, t)
    return T, R, S


def evaluate_window(track: Track, t: np.ndarray) -> np.ndarray:
    """:func:`kfusd.interpolate.evaluate` of ``track`` at times ``t`` (seconds), played from the keys that ``t``
    falls between only: from the key at or before ``min(t)`` to the one after ``max(t)`` (at least two keys).
    Every time of ``t`` falls in the same key pair at the same segment parameter as in the whole track, so a
    chunk of a long clip costs its own length, not the clip's."""
    n = len(track.times)
    if n <= 2 or len(t) == 0:
        return evaluate(track, t)
    run = _key_run(track, t)
    if run is not None:
        return run
    lo = int(np.searchsorted(track.times, t.min(), side="right")) - 1
    hi = int(np.searchsorted(track.times, t.max(), side="right")) + 1
    lo = min(max(lo, 0), n - 2)
    hi = min(max(hi, lo + 2), n)
    cut = slice(lo, hi)
    tangents = (None, None) if track.in_tangents is None else (track.in_tangents[cut], track.out_tangents[cut])
    return evaluate_keys(
        track.kind, track.interpolation, track.times[cut], track.values[cut], t, *tangents, track.storage
    )


def _key_run(track: Track, t: np.ndarray) -> np.ndarray | None:
    """The track's key values where ``t`` is exactly a run of its key times that ends before its last key, else
    None: what :func:`evaluate_window` plays there, bit for bit, without playing it. Each such time is a key's
    own time, so its segment parameter is exactly 0: slerp takes the key itself, lerp ``v0 + (v1 - v0) * 0`` is
    ``v0`` for finite keys, STEP holds ``v0``. (CUBICSPLINE rotations are normalized, half-precision keys are
    rounded, and the last key is played at parameter 1 of the last segment: those are played.)"""
    if track.interpolation not in (Interpolation.LINEAR, Interpolation.STEP):
        return None
    if plays_half(track.kind, track.interpolation, track.storage):
        return None
    times = track.times
    lo = int(np.searchsorted(times, t[0], side="left"))
    hi = lo + len(t)
    if hi >= len(times) or not np.array_equal(times[lo:hi], t):
        return None
    values = np.array(track.values[lo:hi], dtype=np.float64)
    if track.kind != Kind.ROTATION and not np.isfinite(values).all():
        return None
    return values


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
    from kfusd.kinematics_kernels import compose_affine

    L = np.ascontiguousarray(_rotation_scale(R, S))  # (3,3,J,M)
    Tj = np.ascontiguousarray(np.moveaxis(T, (0, 1, 2), (2, 0, 1)), dtype=np.float64)  # (J,3,M)
    WL = np.empty((len(parents), 3, 3) + L.shape[3:])
    WT = np.empty_like(Tj)
    compose_affine(np.ascontiguousarray(parents, dtype=np.int64), L, Tj, WL, WT)
    return np.moveaxis(WL, 3, 0), np.moveaxis(WT, 2, 0)


def rigid_world_frames(parents: np.ndarray, T: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions X (J,3,m) and world axes A (3,J,3,m) (A[k] = image of local axis k) of a rig without
    scale, from local T (J,3,m) and unit R (J,4,m): quaternion composition, exact to rounding, one pass over
    the joints in their order (:func:`kfusd.kinematics_kernels.compose_rigid`)."""
    from kfusd.kinematics_kernels import compose_rigid

    T = np.ascontiguousarray(T, dtype=np.float64)
    R = np.ascontiguousarray(R, dtype=np.float64)
    Q = np.empty_like(R)
    X = np.empty_like(T)
    compose_rigid(np.ascontiguousarray(parents, dtype=np.int64), T, R, Q, X)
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


def subtree_runs(parents: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every joint's subtree (itself and every descendant, sorted) as a run of one array: subtree k is
    ``members[start[k] : start[k] + size[k]]`` (int64 arrays, read only).

    Linear in joints for a depth-first joint order (glTF readers, BVH, USD's path order: the usual case): each
    subtree is then a contiguous run of ``members = arange(J)`` (a 5,000-deep chain's subtrees hold 12.5 million
    indices; as runs of one array they cost nothing). Other orders get their sorted subtrees concatenated."""
    from kfusd.kinematics_kernels import subtree_sizes

    parents = np.ascontiguousarray(parents, dtype=np.int64)
    nj = len(parents)
    size = subtree_sizes(parents)
    children: list[list[int]] = [[] for _ in range(nj)]
    roots: list[int] = []
    for j, p in enumerate(parents.tolist()):
        (children[p] if p >= 0 else roots).append(j)
    pre: list[int] = []
    stack = roots[::-1]
    while stack:
        j = stack.pop()
        pre.append(j)
        stack.extend(children[j][::-1])
    order = np.array(pre, dtype=np.int64)
    if np.array_equal(order, np.arange(nj)):
        members, start = order, order.copy()
    else:
        pos = np.empty(nj, dtype=np.int64)
        pos[order] = np.arange(nj)
        runs = [np.sort(order[pos[j] : pos[j] + size[j]]) for j in range(nj)]
        members = np.concatenate(runs) if runs else np.zeros(0, dtype=np.int64)
        start = np.concatenate([[0], np.cumsum(size)[:-1]]).astype(np.int64) if nj else np.zeros(0, np.int64)
    for a in (members, start, size):
        a.setflags(write=False)
    return members, start, size


def subtrees(parents: np.ndarray) -> list[np.ndarray]:
    """Each joint's subtree (itself and every descendant), sorted joint indices (int64), read only: views of
    :func:`subtree_runs`' one array (a deep chain's subtrees cost nothing)."""
    members, start, size = subtree_runs(parents)
    return [members[int(a) : int(a) + int(n)] for a, n in zip(start.tolist(), size.tolist(), strict=True)]
