"""Beyond subsets: refit key values (and Hermite tangents) to the original samples, for measurement.

Measured by ``bench/core_refit.py`` against the subset method at the same verified world-space error; see
that script's output for whether it pays. Nothing here is used by :func:`kfusd.reduce.reduce_bounded`
unless a measurement shows it wins.

- :func:`refit_linear`: for fixed key times, the key values whose lerp best fits every original sample
  (least squares, then Lawson's reweighting towards the minimax fit). Rotations are fit on sign-continuous
  quaternion components and renormalized (slerp between close keys is normalized lerp to second order;
  the verification that follows is exact).
- :func:`to_cubic`: a LINEAR track as CUBICSPLINE with finite-difference tangents (per second), so the subset
  selection can run with Hermite playback.
- :func:`refit_cubic`: for fixed key times, values and in/out tangents of the glTF Hermite that best fit the
  samples (same weighting).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from kfusd import quat
from kfusd.interpolate import evaluate, hermite_basis, segment_index
from kfusd.model import Interpolation, Kind, Track

if TYPE_CHECKING:  # scipy is imported where it is used: refit is opt-in, and scipy costs ~0.3 s to import
    from scipy.sparse import csr_matrix

REFIT_ITERATIONS = 2
"""Least squares, then 1 Lawson reweighting towards the minimax fit (more measured no better)."""


def _samples(original: Track, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Original sample times and values, rotations sign-continuous and aligned with the reduced keys."""
    v = original.values.copy()
    if original.kind == Kind.ROTATION:
        v = quat.make_continuous(quat.normalize(v))
    return original.times, v


def _lawson(A: csr_matrix, y: np.ndarray, iterations: int) -> np.ndarray:
    """Weighted least squares solutions of A x = y (all columns of y share the weights), reweighted by Lawson's
    rule w <- w * |residual| (towards the minimax solution). Weights are floored at 1e-3 of their mean and a
    tiny ridge keeps the normal equations regular."""
    from scipy.sparse import csr_matrix, identity
    from scipy.sparse.linalg import spsolve

    w = np.ones(A.shape[0])
    ridge = 1e-9 * identity(A.shape[1], format="csc")
    x = np.zeros((A.shape[1], y.shape[1]))
    for _ in range(max(iterations, 1)):
        Aw = csr_matrix(A.multiply(w[:, None]))
        normal = (A.T @ Aw).tocsc() + ridge
        x = np.asarray(spsolve(normal, Aw.T @ y)).reshape(A.shape[1], y.shape[1])
        r = np.linalg.norm(A @ x - y, axis=1)
        if not np.any(r > 0):
            break
        w = w * r
        w = np.maximum(w / w.mean(), 1e-3)
    return x


def _tridiagonal_fit(
    k: np.ndarray, s: np.ndarray, y: np.ndarray, n: int, iterations: int, ends: np.ndarray | None = None
) -> np.ndarray:
    """Key values x (n, C) minimizing sum_i w_i |(1-s_i) x[k_i] + s_i x[k_i+1] - y_i|^2 with Lawson weights:
    the normal equations are tridiagonal (assembled with bincount, solved banded). ``ends`` (2, C): pin the
    first and last key to these values exactly."""
    from scipy.linalg import solve_banded

    a = 1.0 - s
    w = np.ones(len(s))
    x = np.zeros((n, y.shape[1]))
    for _ in range(max(iterations, 1)):
        diag = np.bincount(k, w * a * a, n) + np.bincount(k + 1, w * s * s, n) + 1e-12
        off = np.bincount(k, w * a * s, n)[: n - 1]
        rhs = np.stack(
            [np.bincount(k, w * a * y[:, c], n) + np.bincount(k + 1, w * s * y[:, c], n) for c in range(y.shape[1])],
            axis=1,
        )
        if ends is not None:  # Dirichlet rows: x[0] = ends[0], x[-1] = ends[1]
            rhs[1] -= off[0] * ends[0]
            rhs[n - 2] -= off[n - 2] * ends[1]
            rhs[0], rhs[n - 1] = ends[0], ends[1]
            diag[0] = diag[n - 1] = 1.0
            off[0] = off[n - 2] = 0.0
        ab = np.zeros((3, n))
        ab[0, 1:] = off
        ab[1] = diag
        ab[2, :-1] = off
        x = solve_banded((1, 1), ab, rhs)
        r = np.linalg.norm(a[:, None] * x[k] + s[:, None] * x[k + 1] - y, axis=1)
        if not np.any(r > 0):
            break
        w = w * r
        w = np.maximum(w / w.mean(), 1e-3)
    return x


def refit_linear(original: Track, reduced: Track, iterations: int = REFIT_ITERATIONS, pin_ends: bool = True) -> Track:
    """``reduced`` (LINEAR, key times a subset of ``original``'s) with refit values; same times. With
    ``pin_ends`` the first and last keys keep the original values exactly (loops and cuts stay seamless)."""
    t, y = _samples(original, reduced.times)
    keys = reduced.times
    if len(keys) < 2:
        return reduced
    k, s = segment_index(keys, t)
    ends = None
    if pin_ends:
        ends = y[np.searchsorted(t, keys[[0, -1]])]
        if len(keys) == 2:
            return reduced.with_keys(keys.copy(), quat.normalize(ends) if original.kind == Kind.ROTATION else ends)
    x = _tridiagonal_fit(k, s, y, len(keys), iterations, ends)
    if original.kind == Kind.ROTATION:
        x = quat.normalize(x)
        if not _same_arcs(x, y[np.searchsorted(t, keys)]):
            return reduced
    return reduced.with_keys(keys.copy(), x)


def _same_arcs(fitted: np.ndarray, at_keys: np.ndarray) -> bool:
    """Whether every segment between consecutive fitted rotation keys turns the same way round as between the
    original's samples at those times: the quaternion dot of each pair of keys has the sign of the samples' dot
    (a player slerps the shorter way, flipping the second key when the dot is negative). Near a half turn between
    two samples a refit key can tip the dot's sign, and the segment then plays the other way round, far off the
    original between its keys (cmu_131_03: 79 mm at the midpoint of two adjacent samples, its keys within 1 mm)."""
    if len(fitted) < 2:
        return True
    fitted_dot = np.sum(fitted[1:] * fitted[:-1], axis=-1)
    sample_dot = np.sum(at_keys[1:] * at_keys[:-1], axis=-1)
    return bool(np.all((fitted_dot < 0) == (sample_dot < 0)))


def to_cubic(track: Track) -> Track:
    """A LINEAR track as CUBICSPLINE through the same keys, tangents (per second) by finite differences of the
    (sign-continuous) values; rotations keep unit keys."""
    v = track.values
    if track.kind == Kind.ROTATION:
        v = quat.make_continuous(quat.normalize(v))
    d = np.gradient(v, track.times, axis=0) if track.keys > 1 else np.zeros_like(v)
    return Track(
        track.id,
        track.joint,
        track.kind,
        track.times.copy(),
        v,
        Interpolation.CUBICSPLINE,
        track.group,
        d,
        d.copy(),
        track.storage,
        track.euler_order,
    )


def refit_cubic(original: Track, reduced: Track, iterations: int = REFIT_ITERATIONS) -> Track:
    """``reduced`` (CUBICSPLINE, key times a subset of ``original``'s) with values and in/out tangents
    fit to the original's samples and their midpoints (its Hermite there: what it plays between them, see
    :mod:`kfusd.reduce.between`); same times; the first and last values stay the original's."""
    from scipy.sparse import csr_matrix

    t, y = _samples(original, reduced.times)
    t = np.union1d(t, 0.5 * (t[:-1] + t[1:]))
    y = evaluate(original, t)
    if original.kind == Kind.ROTATION:
        y = quat.make_continuous(quat.normalize(y))
    keys = reduced.times
    n = len(keys)
    if n < 2:
        return reduced
    k, s = segment_index(keys, t)
    td = keys[k + 1] - keys[k]
    # unknowns: values 0..n-1, out tangents n..2n-1, in tangents 2n..3n-1
    cols = np.stack([k, n + k, k + 1, 2 * n + k + 1], 1).ravel()
    vals = np.stack(hermite_basis(s, td), 1).ravel()
    rows = np.repeat(np.arange(len(t)), 4)
    # tiny ridge rows keep unused tangents (first in, last out) and flat stretches determined
    ridge = 1e-6
    extra = np.arange(n, 3 * n)
    A = csr_matrix(
        (
            np.concatenate([vals, np.full(len(extra), ridge)]),
            (np.concatenate([rows, len(t) + np.arange(len(extra))]), np.concatenate([cols, extra])),
        ),
        shape=(len(t) + len(extra), 3 * n),
    )
    target = np.concatenate([y, np.zeros((len(extra), y.shape[1]))])
    # the first and last values are pinned to the original: eliminate their columns
    ends = y[np.searchsorted(t, keys[[0, -1]])]
    fixed = np.array([0, n - 1])
    free = np.setdiff1d(np.arange(3 * n), fixed)
    A = A.tocsc()
    target = target - A[:, fixed] @ ends
    x = np.zeros((3 * n, y.shape[1]))
    x[fixed] = ends
    x[free] = _lawson(csr_matrix(A[:, free]), target, iterations)
    values, out_t, in_t = x[:n], x[n : 2 * n], x[2 * n :]
    if original.kind == Kind.ROTATION:
        norm = np.linalg.norm(values, axis=-1, keepdims=True)
        values, out_t, in_t = values / norm, out_t / norm, in_t / norm
    return reduced.with_keys(keys.copy(), values, in_t, out_t)


def played(track: Track, times: np.ndarray) -> np.ndarray:
    """Playback of a track at times (convenience for the benchmark)."""
    return evaluate(track, times)
