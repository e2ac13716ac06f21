"""Numba kernels of :mod:`kfusd.io.gltf_quantize` (compiled once per machine, cached)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def lattice_residuals(
    unit: np.ndarray, unit_matrix: np.ndarray, top: float, bottom: float, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """For unit quaternions (N, 4) xyzw and their rotation matrices (N, 3, 3): the 17 candidate lattice points
    (N, 17, 4) (the rounded point of ``unit * top``, then the 16 corners of its lattice cell, each clipped to
    ``bottom..top``) and, per candidate, three.js's ``Matrix4.compose`` 3x3 of the dequantized point (float32 of
    ``point * scale``, not normalized) minus ``unit_matrix`` (N, 17, 3, 3). The same operations in the same
    order as :func:`kfusd.io.gltf_quantize.three_rotation_matrix`, so the residuals are bit for bit those."""
    n = unit.shape[0]
    cand = np.empty((n, 17, 4))
    resid = np.empty((n, 17, 3, 3))
    q = np.empty(4)
    for i in range(n):
        for c in range(4):
            s = unit[i, c] * top
            r = np.sign(s) * np.floor(np.abs(s) + 0.5)
            cand[i, 0, c] = min(max(r, bottom), top)
            lo = np.floor(s)
            for k in range(16):
                cand[i, 1 + k, c] = min(max(lo + ((k >> c) & 1), bottom), top)
        for k in range(17):
            for c in range(4):
                q[c] = np.float64(np.float32(cand[i, k, c] * scale))
            x, y, z, w = q[0], q[1], q[2], q[3]
            x2, y2, z2 = x + x, y + y, z + z
            xx, xy, xz = x * x2, x * y2, x * z2
            yy, yz, zz = y * y2, y * z2, z * z2
            wx, wy, wz = w * x2, w * y2, w * z2
            um = unit_matrix[i]
            resid[i, k, 0, 0] = (1 - (yy + zz)) - um[0, 0]
            resid[i, k, 0, 1] = (xy - wz) - um[0, 1]
            resid[i, k, 0, 2] = (xz + wy) - um[0, 2]
            resid[i, k, 1, 0] = (xy + wz) - um[1, 0]
            resid[i, k, 1, 1] = (1 - (xx + zz)) - um[1, 1]
            resid[i, k, 1, 2] = (yz - wx) - um[1, 2]
            resid[i, k, 2, 0] = (xz - wy) - um[2, 0]
            resid[i, k, 2, 1] = (yz + wx) - um[2, 1]
            resid[i, k, 2, 2] = (1 - (xx + yy)) - um[2, 2]
    return cand, resid
