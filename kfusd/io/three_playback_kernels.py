"""numba kernels of :class:`kfusd.io.three_playback.ThreeMeter`: three.js's world transforms of the joints a call
re-measures, and their deviation from the float clip, in one pass over time with running maxima.

Per time, the joints are composed in their order (parents first) into a scratch pose of J matrices, each with
exactly the floating-point operations of the numpy code this replaced, so the figures are bit-identical to it
(numba compiles without fast-math; :func:`fma` is a fused multiply-add where numpy's ``@`` used one):

- local linear part: ``Matrix4.compose``'s rotation of the quaternion as it is (not normalized), column c scaled
  by the scale's component c (:func:`kfusd.io.three_playback.three_rotation_matrix`);
- world linear part ``WL_p @ L``: numpy's matmul of (M, 3, 3) stacks goes through OpenBLAS's dgemm, whose
  kernels accumulate ``a0 b0``, then ``+ a1 b1`` and ``+ a2 b2`` as fused multiply-adds;
- world origin ``einsum("mab,mb->ma", WL_p, T) + WT_p``: numpy's einsum sums a length-3 product as
  ``(p0 + p2) + p1`` (two SIMD lanes, then the tail), then the parent's origin is added;
- a mesh point's displacement ``einsum("mab,pb->mpa", dL, pts) + dp``: the same ``(p0 + p2) + p1``;
- norms ``sqrt((x0 x0 + x1 x1) + x2 x2)`` (numpy's reduce over a length-3 axis), maxima NaN-sticky as
  ``np.maximum`` and ``ndarray.max`` are.

Memory: nothing of size times x joints is written but the caller's outputs (per joint, or per joint and time
where the caller needs per-time figures); the world transforms live one time at a time.

Imported lazily by :mod:`kfusd.io.three_playback` (importing numba takes about a second), compiled once per
machine (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.extending import intrinsic


@intrinsic
def fma(typingctx, a, b, c):  # type: ignore[no-untyped-def]
    """``a * b + c`` rounded once (LLVM's ``llvm.fma.f64``: the hardware instruction where there is one, a
    correctly rounded software fallback elsewhere, so the result is the same on every machine)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.fma(*args)

    return sig, codegen


@njit(cache=True)
def meter_pass(
    parents: np.ndarray,
    compose: np.ndarray,
    measure: np.ndarray,
    T: np.ndarray,
    R: np.ndarray,
    S: np.ndarray,
    WL0: np.ndarray,
    WT0: np.ndarray,
    vd: float,
    pts: np.ndarray,
    wts: np.ndarray,
    start: np.ndarray,
    padded: np.ndarray,
    use_points: bool,
    origin: np.ndarray,
    worst: np.ndarray,
    per_time: bool,
    WL: np.ndarray,
    WT: np.ndarray,
    write: bool,
) -> None:
    """One pass over the times: per time, the joints with ``compose[j]`` are composed as three.js composes them
    from local translations ``T`` (M, J, 3), quaternions ``R`` (M, J, 4) xyzw as played (not normalized) and
    scales ``S`` (M, J, 3) (``parents`` (J,) int64 lists parents first, -1 for roots; the parent of a composed
    joint must be composed too), and the joints with ``measure[j]`` are measured against the float clip's world
    linear parts ``WL0`` (M, J, 3, 3) and origins ``WT0`` (M, J, 3), scene units:

    - ``origin[j]``: the largest origin distance over the times (running maximum from the value given);
    - the worst distance of what the bound covers at one time, ``v``: without points (``use_points`` False) of the
      origin and the three virtual points ``vd`` along the local axes; with points, of the joint's points
      ``pts[:, start[j]:start[j+1]]`` (3, P: stored by axis) each times its weight ``wts``, from 0, and of one
      padding point (the origin, weight 0) where ``padded[j]`` (:meth:`kfusd.points.PointSet.padded`'s zero rows);
    - ``per_time``: ``worst[j, t] = v`` (``worst`` (J, M)), else ``worst[j, 0]`` is the running maximum of v from
      the value given.

    With ``write``, ``WL`` (M, J, 3, 3) and ``WT`` (M, J, 3) receive every composed joint's world transform."""
    m, nj = T.shape[0], T.shape[1]
    if R.shape[0] != m or S.shape[0] != m or R.shape[1] != nj or S.shape[1] != nj or parents.shape[0] != nj:
        raise ValueError("meter_pass: arrays of different joint or time counts")
    if (per_time and worst.shape[1] != m) or worst.shape[0] != nj or origin.shape[0] != nj:
        raise ValueError("meter_pass: outputs of the wrong shape")
    if write and (WL.shape[0] != m or WT.shape[0] != m or WL.shape[1] != nj or WT.shape[1] != nj):
        raise ValueError("meter_pass: world outputs of the wrong shape")
    for j in range(nj):
        p = parents[j]
        if p >= j:
            raise ValueError("meter_pass: a parent does not precede its child")
        if compose[j] and p >= 0 and not compose[p]:
            raise ValueError("meter_pass: a composed joint's parent is not composed")
        if measure[j] and not compose[j]:
            raise ValueError("meter_pass: a measured joint is not composed")
    most = 0
    for j in range(nj):
        most = max(most, start[j + 1] - start[j]) if use_points else 0
    scratch = np.empty(most)
    wl = np.empty((nj, 3, 3))
    wt = np.empty((nj, 3))
    loc = np.empty((3, 3))
    dl = np.empty((3, 3))
    dp = np.empty(3)
    for t in range(m):
        for j in range(nj):
            if not compose[j]:
                continue
            x, y, z, w = R[t, j, 0], R[t, j, 1], R[t, j, 2], R[t, j, 3]
            x2, y2, z2 = x + x, y + y, z + z
            xx, xy, xz = x * x2, x * y2, x * z2
            yy, yz, zz = y * y2, y * z2, z * z2
            wx, wy, wz = w * x2, w * y2, w * z2
            s0, s1, s2 = S[t, j, 0], S[t, j, 1], S[t, j, 2]
            loc[0, 0], loc[0, 1], loc[0, 2] = (1 - (yy + zz)) * s0, (xy - wz) * s1, (xz + wy) * s2
            loc[1, 0], loc[1, 1], loc[1, 2] = (xy + wz) * s0, (1 - (xx + zz)) * s1, (yz - wx) * s2
            loc[2, 0], loc[2, 1], loc[2, 2] = (xz - wy) * s0, (yz + wx) * s1, (1 - (xx + yy)) * s2
            p = parents[j]
            if p < 0:
                for a in range(3):
                    for c in range(3):
                        wl[j, a, c] = loc[a, c]
                    wt[j, a] = T[t, j, a]
            else:
                t0, t1, t2 = T[t, j, 0], T[t, j, 1], T[t, j, 2]
                for a in range(3):
                    p0, p1, p2 = wl[p, a, 0], wl[p, a, 1], wl[p, a, 2]
                    for c in range(3):
                        wl[j, a, c] = fma(p2, loc[2, c], fma(p1, loc[1, c], p0 * loc[0, c]))
                    wt[j, a] = ((p0 * t0 + p2 * t2) + p1 * t1) + wt[p, a]
            if write:
                for a in range(3):
                    for c in range(3):
                        WL[t, j, a, c] = wl[j, a, c]
                    WT[t, j, a] = wt[j, a]
            if not measure[j]:
                continue
            for a in range(3):
                dp[a] = wt[j, a] - WT0[t, j, a]
                for c in range(3):
                    dl[a, c] = wl[j, a, c] - WL0[t, j, a, c]
            here = np.sqrt((dp[0] * dp[0] + dp[1] * dp[1]) + dp[2] * dp[2])
            if here > origin[j] or here != here:
                origin[j] = here
            if not use_points:
                v = here
                nan = here != here
                for c in range(3):
                    e0, e1, e2 = dp[0] + vd * dl[0, c], dp[1] + vd * dl[1, c], dp[2] + vd * dl[2, c]
                    n = np.sqrt((e0 * e0 + e1 * e1) + e2 * e2)
                    nan |= n != n
                    v = n if n > v else v
            else:
                lo, hi = start[j], start[j + 1]
                a00, a01, a02, d0 = dl[0, 0], dl[0, 1], dl[0, 2], dp[0]
                a10, a11, a12, d1 = dl[1, 0], dl[1, 1], dl[1, 2], dp[1]
                a20, a21, a22, d2 = dl[2, 0], dl[2, 1], dl[2, 2], dp[2]
                for k in range(lo, hi):  # no reduction in this loop: it vectorizes (points stored by axis)
                    q0, q1, q2 = pts[0, k], pts[1, k], pts[2, k]
                    e0 = ((a00 * q0 + a02 * q2) + a01 * q1) + d0
                    e1 = ((a10 * q0 + a12 * q2) + a11 * q1) + d1
                    e2 = ((a20 * q0 + a22 * q2) + a21 * q1) + d2
                    scratch[k - lo] = np.sqrt((e0 * e0 + e1 * e1) + e2 * e2) * wts[k]
                v = 0.0
                nan = False
                for k in range(hi - lo):
                    n = scratch[k]
                    nan |= n != n
                    v = n if n > v else v
                if padded[j]:  # a padding row: the point (0, 0, 0), weight 0
                    e0 = ((dl[0, 0] * 0.0 + dl[0, 2] * 0.0) + dl[0, 1] * 0.0) + dp[0]
                    e1 = ((dl[1, 0] * 0.0 + dl[1, 2] * 0.0) + dl[1, 1] * 0.0) + dp[1]
                    e2 = ((dl[2, 0] * 0.0 + dl[2, 2] * 0.0) + dl[2, 1] * 0.0) + dp[2]
                    n = np.sqrt((e0 * e0 + e1 * e1) + e2 * e2) * 0.0
                    nan |= n != n
                    v = n if n > v else v
            if nan:
                v = np.nan
            if per_time:
                worst[j, t] = v
            elif v > worst[j, 0] or v != v:
                worst[j, 0] = v


SLERP_DOT = 0.9995
"""three.js slerpFlat: at or above this dot it lerps and normalizes (:data:`kfusd.io.three_playback.SLERP_DOT`)."""


@njit(cache=True)
def slerp_near(
    A: np.ndarray,
    ia: np.ndarray,
    B: np.ndarray,
    ib: np.ndarray,
    alpha: np.ndarray,
    out: np.ndarray,
    dot: np.ndarray,
    far: np.ndarray,
) -> None:
    """three.js ``Quaternion.slerpFlat`` from ``q0 = A[ia[m]]`` to ``q1 = B[ib[m]]`` (xyzw) at ``alpha[m]``, the
    rows it plays without trigonometry: ``out[m]`` (M, 4) is ``q0`` where the keys are equal and the lerp then
    normalize at a dot of :data:`SLERP_DOT` or more; elsewhere ``far[m]`` is set and ``dot[m]`` (the absolute dot)
    is left for :func:`slerp_far`. The numpy expressions it replaced, in their order: ``sum(q0 * q1)`` from the
    first component, ``q0 * s + q1 * t`` with ``s = 1 - t``, divided by ``sqrt`` of the sum of its squares."""
    for m in range(alpha.shape[0]):
        a, b = ia[m], ib[m]
        x0, x1, x2, x3 = A[a, 0], A[a, 1], A[a, 2], A[a, 3]
        y0, y1, y2, y3 = B[b, 0], B[b, 1], B[b, 2], B[b, 3]
        d = ((x0 * y0 + x1 * y1) + x2 * y2) + x3 * y3
        if x0 == y0 and x1 == y1 and x2 == y2 and x3 == y3:
            out[m, 0], out[m, 1], out[m, 2], out[m, 3] = x0, x1, x2, x3
            far[m] = False
            dot[m] = abs(d)
            continue
        if d < 0:
            y0, y1, y2, y3 = -y0, -y1, -y2, -y3
        d = abs(d)
        dot[m] = d
        far[m] = d < SLERP_DOT
        if far[m]:
            continue
        t = alpha[m]
        s = 1.0 - t
        l0, l1, l2, l3 = x0 * s + y0 * t, x1 * s + y1 * t, x2 * s + y2 * t, x3 * s + y3 * t
        n = np.sqrt(((l0 * l0 + l1 * l1) + l2 * l2) + l3 * l3)
        out[m, 0], out[m, 1], out[m, 2], out[m, 3] = l0 / n, l1 / n, l2 / n, l3 / n


@njit(cache=True)
def slerp_far(
    A: np.ndarray,
    ia: np.ndarray,
    B: np.ndarray,
    ib: np.ndarray,
    rows: np.ndarray,
    w0: np.ndarray,
    w1: np.ndarray,
    out: np.ndarray,
) -> None:
    """The true slerp rows of :func:`slerp_near`: ``out[rows[k]] = q0 * w0[k] + q1 * w1[k]`` with ``q1`` flipped
    where the dot is negative, the weights ``sin(s theta) / sin(theta)`` and ``sin(t theta) / sin(theta)`` as numpy
    computes them (:func:`kfusd.io.three_playback.three_slerp`: its trigonometry stays numpy's)."""
    for k in range(rows.shape[0]):
        m = rows[k]
        a, b = ia[m], ib[m]
        x0, x1, x2, x3 = A[a, 0], A[a, 1], A[a, 2], A[a, 3]
        y0, y1, y2, y3 = B[b, 0], B[b, 1], B[b, 2], B[b, 3]
        d = ((x0 * y0 + x1 * y1) + x2 * y2) + x3 * y3
        if d < 0:
            y0, y1, y2, y3 = -y0, -y1, -y2, -y3
        u, v = w0[k], w1[k]
        out[m, 0], out[m, 1], out[m, 2], out[m, 3] = x0 * u + y0 * v, x1 * u + y1 * v, x2 * u + y2 * v, x3 * u + y3 * v


@njit(cache=True)
def lerp_keys(keys: np.ndarray, i: np.ndarray, alpha: np.ndarray, out: np.ndarray) -> None:
    """``out[m] = keys[i[m]] + (keys[i[m] + 1] - keys[i[m]]) * alpha[m]`` (M, C): three.js's linear interpolant
    between the keys a time falls between."""
    for m in range(alpha.shape[0]):
        k = i[m]
        for c in range(keys.shape[1]):
            out[m, c] = keys[k, c] + (keys[k + 1, c] - keys[k, c]) * alpha[m]
