"""Evaluate tracks exactly as the formats play them back.

- LINEAR rotation: shortest-path slerp per key pair (USD ``quatf[]``, glTF LINEAR).
- LINEAR other: component-wise lerp (USD ``float3[]``/``half3[]``/``float[]``, glTF LINEAR).
- STEP: the key's value holds until the next key (glTF STEP).
- CUBICSPLINE: glTF Hermite, ``v(s) = (2s^3-3s^2+1) v_k + td (s^3-2s^2+s) b_k + (-2s^3+3s^2) v_k+1
  + td (s^3-s^2) a_k+1`` with ``td`` the segment duration in seconds; rotations are normalized afterwards.
- Before the first key and after the last, the end values hold (both formats).
"""

from __future__ import annotations

import numpy as np

from kfusd.model import Interpolation, Kind, Track
from kfusd.quat import slerp_segments


def segment_index(times: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For query times t, the key index k with times[k] <= t < times[k+1] (clamped) and the local parameter
    s in [0, 1] within that segment (0 before the first key, 1 after the last)."""
    times = np.asarray(times, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    n = len(times)
    if n == 1:
        return np.zeros(t.shape, dtype=np.int64), np.zeros(t.shape)
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, n - 2)
    t0 = times[k]
    t1 = times[k + 1]
    s = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return k, s


def evaluate_keys(
    kind: Kind,
    interpolation: Interpolation,
    times: np.ndarray,
    values: np.ndarray,
    t: np.ndarray,
    in_tangents: np.ndarray | None = None,
    out_tangents: np.ndarray | None = None,
) -> np.ndarray:
    """Values (M, C) at query times t (M,) of keys (times (N,), values (N, C)) played as the format plays them.

    ``values`` may carry extra leading key-parallel axes after the first, e.g. (N, J, C) for a whole USD
    array; the result is then (M, J, C).
    """
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if len(times) == 1:
        return np.broadcast_to(values[0], (len(t),) + values.shape[1:]).copy()
    if t.shape == times.shape and np.array_equal(t, times):
        # queried at exactly the key times: every format plays the key values there (a CUBICSPLINE
        # rotation is normalized, as below)
        if interpolation == Interpolation.CUBICSPLINE and kind == Kind.ROTATION:
            return values / np.linalg.norm(values, axis=-1, keepdims=True)
        return values.copy()
    k, s = segment_index(times, t)
    if kind == Kind.ROTATION and interpolation == Interpolation.LINEAR:
        return slerp_segments(values, k, s)
    v0 = values[k]
    v1 = values[k + 1]
    extra = (1,) * (values.ndim - 1)
    if interpolation == Interpolation.STEP:
        # at s == 1 (only possible at or after the last key) the next key's value is used
        return np.where(s.reshape(-1, *extra) >= 1.0, v1, v0)
    if interpolation == Interpolation.CUBICSPLINE:
        if in_tangents is None or out_tangents is None:
            raise ValueError("CUBICSPLINE evaluation needs tangents")
        td = (times[k + 1] - times[k]).reshape(-1, *extra)
        ss = s.reshape(-1, *extra)
        s2 = ss * ss
        s3 = s2 * ss
        b = np.asarray(out_tangents, dtype=np.float64)[k]
        a = np.asarray(in_tangents, dtype=np.float64)[k + 1]
        out = (2 * s3 - 3 * s2 + 1) * v0 + td * (s3 - 2 * s2 + ss) * b + (-2 * s3 + 3 * s2) * v1 + td * (s3 - s2) * a
        if kind == Kind.ROTATION:
            out = out / np.linalg.norm(out, axis=-1, keepdims=True)
        return out
    ss = s.reshape(-1, *extra)
    return v0 + (v1 - v0) * ss


def evaluate(track: Track, t: np.ndarray) -> np.ndarray:
    """Values (M, C) of ``track`` at times t (seconds), as its format plays it back."""
    return evaluate_keys(
        track.kind, track.interpolation, track.times, track.values, t, track.in_tangents, track.out_tangents
    )
