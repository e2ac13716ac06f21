"""Playback: evaluate keys exactly as the formats play them back. The single definition of each formula.

- LINEAR rotation: shortest-path slerp per key pair (USD ``quatf[]``, glTF LINEAR): :func:`slerp`,
  :func:`slerp_segments` (many samples of one key sequence), :func:`slerp_frame` (the plane of two keys).
- LINEAR other: component-wise lerp (USD ``float3[]``/``half3[]``/``float[]``, glTF LINEAR).
- Half-precision LINEAR tracks (``Storage.FLOAT16``: USD ``half3[]``, ``half[]``) play as usd-core computes them,
  rounding to half on the way (:func:`half_lerp`; checked against ``Usd.Attribute.Get`` at times between samples):
  ``half3`` is ``GfLerp`` in ``GfVec3h`` arithmetic, ``half((1-s) v0) + half(s v1)`` rounded to half again, each
  product in float32 (a lerp between 1.0 and 1.00098 reads back as exactly 1.0 at s = 0.5); ``half[]`` is the
  double lerp rounded to float32, then to half. (``quath[]`` rotations, outside the UsdSkel schema, are played as
  the float slerp of their stored keys: usd-core's half slerp differs from it by up to one half step.)
- STEP: the key's value holds until the next key (glTF STEP).
- CUBICSPLINE: glTF Hermite, ``v(s) = (2s^3-3s^2+1) v_k + td (s^3-2s^2+s) b_k + (-2s^3+3s^2) v_k+1
  + td (s^3-s^2) a_k+1`` with ``td`` the segment duration in seconds (:func:`hermite_basis`); rotations are
  normalized afterwards.
- Before the first key and after the last, the end values hold (both formats).

:func:`play_segments` is the per-segment kernel (one key pair per item, any segment parameters) that the key
selection, the refit, the error metric and :func:`evaluate_keys` share; values are those decoded after storage
(:func:`kfusd.storage.stored`), which callers apply first.
"""

from __future__ import annotations

import numpy as np

from kfusd.model import Interpolation, Kind, Storage, Track
from kfusd.quat import dot, norm

SLERP_LERP_BELOW = 1e-9
"""Where the sine of the angle between two keys is below this, slerp falls back to lerp (near-parallel keys)."""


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


# ---- slerp ------------------------------------------------------------------------------------------------


def slerp_terms(q0: np.ndarray, q1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per key pair (…, 4): (q1 sign-aligned to q0, cosine of their angle (…, 1) clipped to [-1, 1], angle
    theta (…, 1), the sine used as divisor (…, 1), lerp fallback flag (…, 1)). Shared by every slerp."""
    d = dot(q0, q1)[..., None]
    q1 = np.where(d < 0, -q1, q1)
    d = np.abs(d)
    n0 = norm(q0)[..., None]
    n1 = norm(q1)[..., None]
    cos = np.clip(d / (n0 * n1), -1.0, 1.0)
    theta = np.arccos(cos)
    sin = np.sin(theta)
    small = sin < SLERP_LERP_BELOW
    safe = np.where(small, 1.0, sin)
    return q1, cos, theta, safe, small


def _slerp_weights(
    u: np.ndarray, theta: np.ndarray, safe: np.ndarray, small: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(small, u, np.sin(u * theta) / safe)
    return w0, w1


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Shortest-path spherical interpolation, as USD and glTF play LINEAR rotations.

    q0, q1 (…,4) and u (…) broadcast. The key lengths are kept (USD does not renormalize), so unit keys give
    unit results. Near-parallel keys fall back to lerp.
    """
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)[..., None]
    q1, _, theta, safe, small = slerp_terms(q0, q1)
    w0, w1 = _slerp_weights(u, theta, safe, small)
    return w0 * q0 + w1 * q1


def slerp_segments(keys: np.ndarray, k: np.ndarray, u: np.ndarray) -> np.ndarray:
    """:func:`slerp` between keys[k] and keys[k+1] at u, for many samples of one key sequence.

    keys (N, ..., 4), k (M,) segment indices in [0, N-2], u (M,): (M, ..., 4). The per-segment terms (angle,
    sine, shortest-path sign) are computed once per segment instead of once per sample; the arithmetic per
    element is the same as :func:`slerp`, so the results are identical."""
    q0 = keys[:-1]
    q1, _, theta, safe, small = slerp_terms(q0, keys[1:])
    u = np.asarray(u, dtype=np.float64)
    out = q0[k]  # exact where u == 0 (a sample on a key): w0 = 1, w1 = 0
    inner = np.flatnonzero(u > 0)
    if len(inner) == 0:
        return out
    ki = k[inner]
    uu = u[inner].reshape((-1,) + (1,) * (keys.ndim - 1))
    w0, w1 = _slerp_weights(uu, theta[ki], safe[ki], small[ki])
    out[inner] = w0 * q0[ki] + w1 * q1[ki]
    return out


def slerp_frame(q0: np.ndarray, q1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The plane slerp moves in, for key pairs q0, q1 (n, 4): (e1, e2, theta, cos) with e1 = q0 / |q0|, e2 the
    unit part of the sign-aligned q1 orthogonal to e1 (0 for parallel keys), theta (n,) their angle and cos (n,)
    its cosine; slerp of the unit keys at u is ``cos(u theta) e1 + sin(u theta) e2``."""
    e1 = q0 / norm(q0)[:, None]
    qj = q1 / norm(q1)[:, None]
    c = dot(e1, qj)
    qj = np.where(c[:, None] < 0, -qj, qj)
    c = np.abs(c)
    ortho = qj - c[:, None] * e1
    on = norm(ortho)[:, None]
    e2 = np.where(on > 1e-12, ortho / np.maximum(on, 1e-300), 0.0)
    return e1, e2, np.arccos(np.minimum(c, 1.0)), c


# ---- half precision (USD) ----------------------------------------------------------------------------


def half_lerp(kind: Kind, v0: np.ndarray, v1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """usd-core's linear interpolation of half-precision keys v0, v1 (…, C) at s (…, 1), broadcast, float64.

    Vectors (``half3[]``: translations, scales; ``GfLerp`` on ``GfVec3h``): ``half(half(float32(1 - s) v0) +
    half(float32(s) v1))``, every operation in float32 rounded to half. Scalars (``half[]``: weights):
    ``half(float32((1 - s) v0 + s v1))``, the lerp in double."""
    s = np.asarray(s, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        if kind == Kind.WEIGHTS:
            out = ((1.0 - s) * v0 + s * v1).astype(np.float32).astype(np.float16)
        else:
            p0 = (np.asarray(v0, dtype=np.float32) * (1.0 - s).astype(np.float32)).astype(np.float16)
            p1 = (np.asarray(v1, dtype=np.float32) * s.astype(np.float32)).astype(np.float16)
            out = (p0.astype(np.float32) + p1.astype(np.float32)).astype(np.float16)
    return out.astype(np.float64)


def plays_half(kind: Kind, interpolation: Interpolation, storage: Storage | None) -> bool:
    """Whether a track plays through :func:`half_lerp` (half-precision LINEAR translations, scales, weights)."""
    return storage == Storage.FLOAT16 and interpolation == Interpolation.LINEAR and kind != Kind.ROTATION


# ---- Hermite and the per-segment kernel -----------------------------------------------------------------


def hermite_basis(s: np.ndarray, td: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """glTF's cubic Hermite weights of (v_k, b_k, v_k+1, a_k+1) at segment parameter s and segment duration
    td (seconds; broadcast with s): ``2s^3-3s^2+1``, ``td (s^3-2s^2+s)``, ``-2s^3+3s^2``, ``td (s^3-s^2)``."""
    s2 = s * s
    s3 = s2 * s
    return 2 * s3 - 3 * s2 + 1, td * (s3 - 2 * s2 + s), -2 * s3 + 3 * s2, td * (s3 - s2)


def play_segments(
    kind: Kind,
    interpolation: Interpolation,
    v0: np.ndarray,
    v1: np.ndarray,
    s: np.ndarray,
    td: np.ndarray | None = None,
    b0: np.ndarray | None = None,
    a1: np.ndarray | None = None,
    *,
    min_norm: float = 0.0,
    storage: Storage | None = None,
) -> np.ndarray:
    """Playback between keys v0 and v1 (…, C) at segment parameters s (…, 1), broadcast: lerp, STEP (v0 below
    s = 1, v1 at it), slerp for LINEAR rotations, Hermite with out-tangent b0, in-tangent a1 and duration td
    (…, 1) for CUBICSPLINE (rotations normalized, by at least ``min_norm``). ``storage``: the keys' storage;
    half-precision LINEAR keys then play as USD rounds them (:func:`half_lerp`; None: as floats)."""
    if interpolation == Interpolation.STEP:
        return np.where(s >= 1.0, v1, v0)
    if interpolation == Interpolation.CUBICSPLINE:
        if b0 is None or a1 is None or td is None:
            raise ValueError("CUBICSPLINE evaluation needs tangents")
        h0, h1, h2, h3 = hermite_basis(s, td)
        out = h0 * v0 + h1 * b0 + h2 * v1 + h3 * a1
        if kind == Kind.ROTATION:
            n = np.linalg.norm(out, axis=-1, keepdims=True)
            out = out / (np.maximum(n, min_norm) if min_norm > 0 else n)
        return out
    if kind == Kind.ROTATION:
        q1, _, theta, safe, small = slerp_terms(v0, v1)
        w0, w1 = _slerp_weights(s, theta, safe, small)
        return w0 * v0 + w1 * q1
    if plays_half(kind, interpolation, storage):
        return half_lerp(kind, v0, v1, s)
    return v0 + (v1 - v0) * s


# ---- whole tracks ---------------------------------------------------------------------------------------


def evaluate_keys(
    kind: Kind,
    interpolation: Interpolation,
    times: np.ndarray,
    values: np.ndarray,
    t: np.ndarray,
    in_tangents: np.ndarray | None = None,
    out_tangents: np.ndarray | None = None,
    storage: Storage | None = None,
) -> np.ndarray:
    """Values (M, C) at query times t (M,) of keys (times (N,), values (N, C)) played as the format plays them.

    ``values`` may carry extra leading key-parallel axes after the first, e.g. (N, J, C) for a whole USD
    array; the result is then (M, J, C). ``storage``: see :func:`play_segments` (half-precision keys).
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
    extra = (1,) * (values.ndim - 1)
    cubic = interpolation == Interpolation.CUBICSPLINE
    if cubic and (in_tangents is None or out_tangents is None):
        raise ValueError("CUBICSPLINE evaluation needs tangents")
    return play_segments(
        kind,
        interpolation,
        values[k],
        values[k + 1],
        s.reshape(-1, *extra),
        (times[k + 1] - times[k]).reshape(-1, *extra) if cubic else None,
        np.asarray(out_tangents, dtype=np.float64)[k] if cubic else None,
        np.asarray(in_tangents, dtype=np.float64)[k + 1] if cubic else None,
        storage=storage,
    )


def evaluate(track: Track, t: np.ndarray) -> np.ndarray:
    """Values (M, C) of ``track`` at times t (seconds), as its format plays it back (half-precision keys as
    USD rounds them, :func:`half_lerp`)."""
    return evaluate_keys(
        track.kind,
        track.interpolation,
        track.times,
        track.values,
        t,
        track.in_tangents,
        track.out_tangents,
        track.storage,
    )
