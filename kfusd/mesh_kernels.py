"""numba kernels of :mod:`kfusd.mesh`: linear blend skinning of many vertices at many times, and the worst
skinned vertex between two playbacks as a running maximum (:func:`skin_distance_max`, for
:func:`kfusd.mesh.vertex_error`: no (T, V, 3) positions of either playback kept).

:func:`blend_skin` replaces a numpy loop over influences that gathered one 4x4 matrix per (time, vertex) pair
(a (T, V, 4, 4) array per influence: 268 MB for 640 times of CesiumMan's 3,273 vertices) and contracted it with
``einsum``. The kernel reads each matrix where it lies and accumulates in the same order (influences outer,
then ``(m[r,0] x + m[r,2] z) + m[r,1] y + m[r,3]``, weighted, added to the sum so far: the order in which numpy
2.4's einsum sums a 3-term contraction), without fast-math, so no fused multiply-add. ``tests/test_speed_kernels.py``
checks it against that einsum on real skinned rigs: within 1e-14 of the largest coordinate (bit-equal on numpy
2.4; another numpy may sum in another order).

Imported lazily by :func:`kfusd.mesh.skinned_world_positions` (importing numba takes about a second), compiled
once per machine (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def blend_skin(p: np.ndarray, mats: np.ndarray, indices: np.ndarray, weights: np.ndarray, out: np.ndarray) -> None:
    """Add to ``out`` (T, V, 3) the skinned positions of points ``p`` (P, V, 3), P = T or 1 (the same points at
    every time): ``sum_i w_vi (M[t, k_vi] @ (p, 1))[:3]`` with joint matrices ``mats`` (T, S, 4, 4), influence
    indices ``indices`` (V, I) into S and weights ``weights`` (V, I); zero weights are skipped."""
    nt, nv = out.shape[0], out.shape[1]
    ni = indices.shape[1]
    if p.shape[1] != nv or (p.shape[0] != 1 and p.shape[0] != nt) or mats.shape[0] != nt:
        raise ValueError("blend_skin: arrays of different time or vertex counts")
    if indices.shape[0] != nv or weights.shape[0] != nv or weights.shape[1] != ni:
        raise ValueError("blend_skin: indices and weights do not match the vertices")
    one = p.shape[0] == 1
    for i in range(ni):
        for t in range(nt):
            pt = 0 if one else t
            for v in range(nv):
                w = weights[v, i]
                if w == 0.0:
                    continue
                k = indices[v, i]
                x, y, z = p[pt, v, 0], p[pt, v, 1], p[pt, v, 2]
                for r in range(3):
                    moved = (mats[t, k, r, 0] * x + mats[t, k, r, 2] * z) + mats[t, k, r, 1] * y + mats[t, k, r, 3]
                    out[t, v, r] += w * moved


@njit(cache=True)
def skin_distance_max(
    p_a: np.ndarray,
    mats_a: np.ndarray,
    p_b: np.ndarray,
    mats_b: np.ndarray,
    indices: np.ndarray,
    weights: np.ndarray,
    to_world: np.ndarray,
    transform: bool,
    scale: float,
) -> tuple[float, int, int]:
    """The largest distance between two skinnings of one mesh, with its time and vertex index: over every time t
    and vertex v, ``scale * |W(a(t, v)) - W(b(t, v))|`` where ``a``, ``b`` are what :func:`blend_skin` gives for
    (``p_a``, ``mats_a``) and (``p_b``, ``mats_b``) (points (P, V, 3), P = T or 1; skinning matrices (T, S, 4, 4);
    the same ``indices``/``weights`` (V, I)) and ``W`` applies ``to_world`` (4, 4) when ``transform``.

    A running maximum: no (T, V, 3) positions are kept. Bit-equal to ``np.linalg.norm(pa - pb, axis=2) * scale``
    with ``max``/``argmax`` on the positions that :func:`blend_skin` and ``einsum`` (``to_world``) give: the same
    products summed in the same order (blend_skin's, which is also ``einsum``'s for ``to_world``), the squares
    summed x, y, z. Ties keep the first (t, v) in row-major order, as ``argmax`` does; a NaN distance is returned as
    the maximum at the first NaN, as ``max`` propagates it. Returns (-inf, -1, -1) without vertices."""
    nt, nv = mats_a.shape[0], p_a.shape[1]
    ni = indices.shape[1]
    if mats_b.shape[0] != nt or p_b.shape[1] != nv or mats_a.shape[1] != mats_b.shape[1]:
        raise ValueError("skin_distance_max: the two playbacks differ in times, vertices or joints")
    for p in (p_a, p_b):
        if p.shape[0] != 1 and p.shape[0] != nt:
            raise ValueError("skin_distance_max: points of another time count")
    if indices.shape[0] != nv or weights.shape[0] != nv or weights.shape[1] != ni:
        raise ValueError("skin_distance_max: indices and weights do not match the vertices")
    one_a, one_b = p_a.shape[0] == 1, p_b.shape[0] == 1
    best, best_t, best_v = -np.inf, -1, -1
    a = np.empty(3)
    b = np.empty(3)
    for t in range(nt):
        ta = 0 if one_a else t
        tb = 0 if one_b else t
        for v in range(nv):
            a[:] = 0.0
            b[:] = 0.0
            for i in range(ni):
                w = weights[v, i]
                if w == 0.0:
                    continue
                k = indices[v, i]
                xa, ya, za = p_a[ta, v, 0], p_a[ta, v, 1], p_a[ta, v, 2]
                xb, yb, zb = p_b[tb, v, 0], p_b[tb, v, 1], p_b[tb, v, 2]
                for r in range(3):
                    ma = (mats_a[t, k, r, 0] * xa + mats_a[t, k, r, 2] * za) + mats_a[t, k, r, 1] * ya
                    a[r] += w * (ma + mats_a[t, k, r, 3])
                    mb = (mats_b[t, k, r, 0] * xb + mats_b[t, k, r, 2] * zb) + mats_b[t, k, r, 1] * yb
                    b[r] += w * (mb + mats_b[t, k, r, 3])
            squares = 0.0
            for r in range(3):
                if transform:
                    wa = ((to_world[r, 0] * a[0] + to_world[r, 2] * a[2]) + to_world[r, 1] * a[1]) + to_world[r, 3]
                    wb = ((to_world[r, 0] * b[0] + to_world[r, 2] * b[2]) + to_world[r, 1] * b[1]) + to_world[r, 3]
                    d = wa - wb
                else:
                    d = a[r] - b[r]
                squares = d * d if r == 0 else squares + d * d
            dist = np.sqrt(squares) * scale
            if np.isnan(dist):
                return dist, t, v
            if dist > best:
                best, best_t, best_v = dist, t, v
    return best, best_t, best_v
