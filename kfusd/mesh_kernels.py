"""numba kernel of :mod:`kfusd.mesh`: linear blend skinning of many vertices at many times.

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
