"""numba kernels of :mod:`kfusd.kinematics`: the walk over joints in their order (parents first).

One pass over the joints, each composed with its (already composed) parent at every time: cost linear in
joints x times with a small constant, whatever the depth of the hierarchy (a 5,000-deep chain took one numpy
step per depth level before). The arithmetic is the same expressions in the same order as the numpy code they
replaced, so results are bit-identical (numba compiles without fast-math, so no fused multiply-add).

Imported lazily by :mod:`kfusd.kinematics` (importing numba takes about a second), compiled once per machine
(``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def compose_affine(parents: np.ndarray, L: np.ndarray, Tj: np.ndarray, WL: np.ndarray, WT: np.ndarray) -> None:
    """World linear parts WL (J,3,3,M) and translations WT (J,3,M) from local linear parts L (3,3,J,M) and local
    translations Tj (J,3,M); ``parents`` (J,) int64 lists parents before children, -1 for roots. Column-vector
    convention: world = parent_world @ local."""
    nj = parents.shape[0]
    m = Tj.shape[2]
    if L.shape[2] != nj or L.shape[3] != m or Tj.shape[0] != nj or WL.shape[0] != nj or WT.shape[0] != nj:
        raise ValueError("compose_affine: arrays of different joint or time counts")
    for j in range(nj):
        p = parents[j]
        if p >= j:
            raise ValueError("compose_affine: a parent does not precede its child")
        if p < 0:
            for a in range(3):
                for c in range(3):
                    for t in range(m):
                        WL[j, a, c, t] = L[a, c, j, t]
                for t in range(m):
                    WT[j, a, t] = Tj[j, a, t]
            continue
        for a in range(3):
            for c in range(3):
                for t in range(m):
                    WL[j, a, c, t] = (
                        WL[p, a, 0, t] * L[0, c, j, t] + WL[p, a, 1, t] * L[1, c, j, t] + WL[p, a, 2, t] * L[2, c, j, t]
                    )
            for t in range(m):
                WT[j, a, t] = (
                    WL[p, a, 0, t] * Tj[j, 0, t]
                    + WL[p, a, 1, t] * Tj[j, 1, t]
                    + WL[p, a, 2, t] * Tj[j, 2, t]
                    + WT[p, a, t]
                )


@njit(cache=True, nogil=True)
def compose_rigid(parents: np.ndarray, T: np.ndarray, R: np.ndarray, Q: np.ndarray, X: np.ndarray) -> None:
    """World rotations Q (J,4,m) xyzw and world positions X (J,3,m) of a rig without scale from local T (J,3,m)
    and unit R (J,4,m): quaternion composition ``Q_j = Q_p R_j``, ``X_j = X_p + Q_p T_j``."""
    nj = parents.shape[0]
    m = T.shape[2]
    if T.shape[0] != nj or R.shape[0] != nj or R.shape[2] != m or Q.shape[0] != nj or X.shape[0] != nj:
        raise ValueError("compose_rigid: arrays of different joint or time counts")
    for j in range(nj):
        p = parents[j]
        if p >= j:
            raise ValueError("compose_rigid: a parent does not precede its child")
        if p < 0:
            for t in range(m):
                for c in range(4):
                    Q[j, c, t] = R[j, c, t]
                for c in range(3):
                    X[j, c, t] = T[j, c, t]
            continue
        for t in range(m):
            ax, ay, az, aw = Q[p, 0, t], Q[p, 1, t], Q[p, 2, t], Q[p, 3, t]
            bx, by, bz, bw = R[j, 0, t], R[j, 1, t], R[j, 2, t], R[j, 3, t]
            Q[j, 0, t] = aw * bx + ax * bw + ay * bz - az * by
            Q[j, 1, t] = aw * by - ax * bz + ay * bw + az * bx
            Q[j, 2, t] = aw * bz + ax * by - ay * bx + az * bw
            Q[j, 3, t] = aw * bw - ax * bx - ay * by - az * bz
            vx, vy, vz = T[j, 0, t], T[j, 1, t], T[j, 2, t]
            tx = 2.0 * (ay * vz - az * vy)
            ty = 2.0 * (az * vx - ax * vz)
            tz = 2.0 * (ax * vy - ay * vx)
            X[j, 0, t] = X[p, 0, t] + vx + aw * tx + (ay * tz - az * ty)
            X[j, 1, t] = X[p, 1, t] + vy + aw * ty + (az * tx - ax * tz)
            X[j, 2, t] = X[p, 2, t] + vz + aw * tz + (ax * ty - ay * tx)


@njit(cache=True, nogil=True)
def subtree_sizes(parents: np.ndarray) -> np.ndarray:
    """(J,) int64: each joint's subtree size (itself and every descendant); parents before children."""
    nj = parents.shape[0]
    size = np.ones(nj, dtype=np.int64)
    for j in range(nj - 1, -1, -1):
        p = parents[j]
        if p >= 0:
            size[p] += size[j]
    return size


@njit(cache=True, nogil=True)
def subtree_pair_reach(
    members: np.ndarray,
    start: np.ndarray,
    size: np.ndarray,
    offset: np.ndarray,
    pts: np.ndarray,
    X: np.ndarray,
    wts: np.ndarray,
    meters_per_unit: float,
    out: np.ndarray,
) -> None:
    """For each joint k and each joint j of its subtree (``members[start[k] : start[k] + size[k]]``): the largest
    weighted distance of a point of j from joint k over the times, in metres, maxed into
    ``out[offset[k] + i]`` (i: j's place in the subtree). ``pts`` (J,P,3,m) the world points of each joint,
    ``X`` (J,3,m) the joint positions, ``wts`` (J,P) the point weights. The arithmetic of
    ``kfusd.metric.ErrorMeter.pair_reach_m`` (sum of the three squared differences in order, max over time,
    root, weight, max over points with 0 as the floor), in one pass: no (subtree, P, 3, m) temporaries."""
    nj = start.shape[0]
    npts = pts.shape[1]
    m = pts.shape[3]
    _check_runs(members, start, size, offset, out.shape[0], pts.shape[0])
    if X.shape[0] != nj or X.shape[2] != m or wts.shape[0] != nj or wts.shape[1] != npts or pts.shape[0] != nj:
        raise ValueError("subtree_pair_reach: arrays of different joint, point or time counts")
    for k in range(nj):
        for i in range(size[k]):
            j = members[start[k] + i]
            far = 0.0
            for p in range(npts):
                best = -np.inf
                for t in range(m):
                    dx = pts[j, p, 0, t] - X[k, 0, t]
                    dy = pts[j, p, 1, t] - X[k, 1, t]
                    dz = pts[j, p, 2, t] - X[k, 2, t]
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 > best:
                        best = d2
                d = np.sqrt(best) * wts[j, p]
                if d > far:
                    far = d
            far = far * meters_per_unit
            if far > out[offset[k] + i]:
                out[offset[k] + i] = far


@njit(cache=True, nogil=True)
def ancestor_bound(
    members: np.ndarray,
    start: np.ndarray,
    size: np.ndarray,
    offset: np.ndarray,
    pair: np.ndarray,
    chord: np.ndarray,
    shift: np.ndarray,
    bound: np.ndarray,
) -> None:
    """``bound[j, t] += pair[offset[k] + i] * chord[k, t] + shift[k, t]`` for every joint k (in index order) and
    the i-th joint j of its subtree: the chain bound of ``kfusd.metric.ErrorMeter.screen`` summed over each
    joint's ancestors, in the order and with the rounding of its numpy loop."""
    nj = start.shape[0]
    m = bound.shape[1]
    _check_runs(members, start, size, offset, pair.shape[0], bound.shape[0])
    if chord.shape[0] != nj or shift.shape[0] != nj or chord.shape[1] != m or shift.shape[1] != m:
        raise ValueError("ancestor_bound: arrays of different joint or time counts")
    for k in range(nj):
        for i in range(size[k]):
            j = members[start[k] + i]
            v = pair[offset[k] + i]
            for t in range(m):
                bound[j, t] += v * chord[k, t] + shift[k, t]


@njit(cache=True, nogil=True)
def _check_runs(
    members: np.ndarray, start: np.ndarray, size: np.ndarray, offset: np.ndarray, n_out: int, n_joints: int
) -> None:
    """ValueError unless every run and output slot lies inside its array (numba does not check indices)."""
    if size.shape[0] != start.shape[0] or offset.shape[0] != start.shape[0] or start.shape[0] != n_joints:
        raise ValueError("subtree runs: start, size and offset differ in length from the joints")
    for k in range(start.shape[0]):
        if start[k] < 0 or size[k] < 0 or start[k] + size[k] > members.shape[0]:
            raise ValueError("subtree runs: a run lies outside members")
        if offset[k] < 0 or offset[k] + size[k] > n_out:
            raise ValueError("subtree runs: an output slot lies outside the output")
    for i in range(members.shape[0]):
        if members[i] < 0 or members[i] >= n_joints:
            raise ValueError("subtree runs: a member is not a joint index")


@njit(cache=True, nogil=True)
def subtree_reach(
    members: np.ndarray,
    start: np.ndarray,
    size: np.ndarray,
    WT: np.ndarray,
    world_scale: np.ndarray,
    virtual: float,
    out: np.ndarray,
) -> None:
    """For each joint j: the largest, over the times and the joints k of its subtree
    (``members[start[j] : start[j] + size[j]]``), of ``|WT[t, k] - WT[t, j]| + virtual * world_scale[t, k]``
    (scene units), written to ``out[j]`` (0 as the floor). ``WT`` (M,J,3) world joint positions, ``world_scale``
    (M,J) the largest world scale of each joint. The arithmetic of ``kfusd.io.gltf_quantize._reach``'s per-joint
    loop (squares summed in order, root, plus the virtual term), linear in the subtree sizes with no temporaries."""
    nj = start.shape[0]
    m = WT.shape[0]
    if WT.shape[1] != nj or world_scale.shape[0] != m or world_scale.shape[1] != nj or out.shape[0] != nj:
        raise ValueError("subtree_reach: arrays of different joint or time counts")
    for j in range(nj):
        best = 0.0
        for i in range(size[j]):
            k = members[start[j] + i]
            for t in range(m):
                dx = WT[t, k, 0] - WT[t, j, 0]
                dy = WT[t, k, 1] - WT[t, j, 1]
                dz = WT[t, k, 2] - WT[t, j, 2]
                d = np.sqrt(dx * dx + dy * dy + dz * dz) + virtual * world_scale[t, k]
                if d > best:
                    best = d
        out[j] = best


@njit(cache=True, nogil=True)
def worst_point_sq(
    dx: np.ndarray,
    dy: np.ndarray,
    dz: np.ndarray,
    A1: np.ndarray,
    A0: np.ndarray,
    pts: np.ndarray,
    wts: np.ndarray,
    axes: np.ndarray,
    unit: bool,
    w2: np.ndarray,
) -> None:
    """The error metric's point loop (:func:`kfusd.metric._point_distances`): raise ``w2`` (J, m) to the squared
    (weighted) distance of every point where larger (NaN propagates, as ``np.maximum``). Joint origin moves dx, dy,
    dz (J, m); world axes of the pose A1 and of the original A0 (3, J, 3, m); padded points ``pts`` (J, P, 3) in
    joint-local units and weights ``wts`` (J, P); ``axes`` (P, 3) bool: the local axes each point column uses (the
    others are 0 for every joint and skipped); ``unit``: every used weight is 1 (no weighting). Per point, the same
    operations in the same order as the numpy loop it replaced:
    ``v = d + sum_k o_k (A1_k - A0_k)`` over the used axes in order, ``|v|^2 = (vx vx + vy vy) + vz vz``, times
    the squared weight unless ``unit``."""
    nj, m = dx.shape
    npts = pts.shape[1]
    for p in range(npts):
        if not (axes[p, 0] or axes[p, 1] or axes[p, 2]):
            continue
        for j in range(nj):
            ww = wts[j, p] * wts[j, p]
            for t in range(m):
                vx = dx[j, t]
                vy = dy[j, t]
                vz = dz[j, t]
                for k in range(3):
                    if axes[p, k]:
                        o = pts[j, p, k]
                        vx = vx + o * (A1[k, j, 0, t] - A0[k, j, 0, t])
                        vy = vy + o * (A1[k, j, 1, t] - A0[k, j, 1, t])
                        vz = vz + o * (A1[k, j, 2, t] - A0[k, j, 2, t])
                d2 = vx * vx + vy * vy + vz * vz
                if not unit:
                    d2 = d2 * ww
                w = w2[j, t]
                if d2 > w or (d2 != d2 and w == w):
                    w2[j, t] = d2
