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


@njit(cache=True)
def compose_affine(parents: np.ndarray, L: np.ndarray, Tj: np.ndarray, WL: np.ndarray, WT: np.ndarray) -> None:
    """World linear parts WL (J,3,3,M) and translations WT (J,3,M) from local linear parts L (3,3,J,M) and local
    translations Tj (J,3,M); ``parents`` (J,) int64 lists parents before children, -1 for roots. Column-vector
    convention: world = parent_world @ local."""
    nj = parents.shape[0]
    m = Tj.shape[2]
    for j in range(nj):
        p = parents[j]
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


@njit(cache=True)
def compose_rigid(parents: np.ndarray, T: np.ndarray, R: np.ndarray, Q: np.ndarray, X: np.ndarray) -> None:
    """World rotations Q (J,4,m) xyzw and world positions X (J,3,m) of a rig without scale from local T (J,3,m)
    and unit R (J,4,m): quaternion composition ``Q_j = Q_p R_j``, ``X_j = X_p + Q_p T_j``."""
    nj = parents.shape[0]
    m = T.shape[2]
    for j in range(nj):
        p = parents[j]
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


@njit(cache=True)
def subtree_sizes(parents: np.ndarray) -> np.ndarray:
    """(J,) int64: each joint's subtree size (itself and every descendant); parents before children."""
    nj = parents.shape[0]
    size = np.ones(nj, dtype=np.int64)
    for j in range(nj - 1, -1, -1):
        p = parents[j]
        if p >= 0:
            size[p] += size[j]
    return size
