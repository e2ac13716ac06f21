"""Numba kernels of :mod:`kfusd.io.gltf_quantize` (compiled once per machine, cached)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def best_lattice_points(
    unit: np.ndarray, unit_matrix: np.ndarray, top: float, bottom: float, scale: float, step: float = 1.0
) -> np.ndarray:
    """For unit quaternions (N, 4) xyzw and their rotation matrices (N, 3, 3): of 17 candidate lattice points (the
    rounded point of ``unit * top`` on the lattice of multiples of ``step``, then the 16 corners of its lattice
    cell, each clipped to ``bottom..top``; ``step`` 1: every integer, 2**z: the stored integers' z low bits zero
    but at the clip, so that ``top`` itself, a length-1 component, stays exact),
    the one (N, 4) whose three.js ``Matrix4.compose`` 3x3 of the dequantized point (float32 of ``point * scale``,
    not normalized) lies nearest ``unit_matrix`` (Frobenius norm; the first of equals, so the rounded point wins
    ties). The matrix is built with the same operations in the same order as
    :func:`kfusd.io.three_playback.three_rotation_matrix`, and the squared norm summed in numpy's pairwise order
    for 9 values, so the choice is bit for bit that of measuring the candidates with numpy."""
    n = unit.shape[0]
    best = np.empty((n, 4))
    cand = np.empty((17, 4))
    q = np.empty(4)
    sq = np.empty(9)
    for i in range(n):
        for c in range(4):
            s = unit[i, c] * top / step
            r = np.sign(s) * np.floor(np.abs(s) + 0.5)
            cand[0, c] = min(max(r * step, bottom), top)
            lo = np.floor(s)
            for k in range(16):
                cand[1 + k, c] = min(max((lo + ((k >> c) & 1)) * step, bottom), top)
        um = unit_matrix[i]
        chosen, least = 0, np.inf
        for k in range(17):
            for c in range(4):
                q[c] = np.float64(np.float32(cand[k, c] * scale))
            x, y, z, w = q[0], q[1], q[2], q[3]
            x2, y2, z2 = x + x, y + y, z + z
            xx, xy, xz = x * x2, x * y2, x * z2
            yy, yz, zz = y * y2, y * z2, z * z2
            wx, wy, wz = w * x2, w * y2, w * z2
            sq[0] = (1 - (yy + zz)) - um[0, 0]
            sq[1] = (xy - wz) - um[0, 1]
            sq[2] = (xz + wy) - um[0, 2]
            sq[3] = (xy + wz) - um[1, 0]
            sq[4] = (1 - (xx + zz)) - um[1, 1]
            sq[5] = (yz - wx) - um[1, 2]
            sq[6] = (xz - wy) - um[2, 0]
            sq[7] = (yz + wx) - um[2, 1]
            sq[8] = (1 - (xx + yy)) - um[2, 2]
            for e in range(9):
                sq[e] = sq[e] * sq[e]
            total = ((sq[0] + sq[1]) + (sq[2] + sq[3])) + ((sq[4] + sq[5]) + (sq[6] + sq[7]))
            total += sq[8]
            dev = np.sqrt(total)
            if dev < least:
                chosen, least = k, dev
        for c in range(4):
            best[i, c] = cand[chosen, c]
    return best
