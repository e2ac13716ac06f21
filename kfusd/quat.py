"""Quaternion and Euler-angle helpers, vectorized over leading axes. Quaternions are x, y, z, w (scalar last).

All functions take and return float64 arrays; angles are radians unless a name says otherwise.
"""

from __future__ import annotations

import numpy as np

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product over the last axis (…): einsum, several times faster than ``np.sum(a * b, -1)`` on the
    short last axes of quaternions and vectors."""
    return np.einsum("...i,...i->...", a, b)


def norm(a: np.ndarray) -> np.ndarray:
    """Euclidean length over the last axis (…)."""
    return np.sqrt(np.einsum("...i,...i->...", a, a))


def normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (…,4). Zero-length input gives NaN; readers refuse such data before it gets here."""
    q = np.asarray(q, dtype=np.float64)
    return q / norm(q)[..., None]


def make_continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs along axis 0 so each quaternion is in the hemisphere of the one before (q and -q are one
    rotation). Needed before any component-wise fitting, differencing or Euler work."""
    q = np.array(q, dtype=np.float64, copy=True)
    if len(q) < 2:
        return q
    d = dot(q[1:], q[:-1])
    flips = np.cumprod(np.where(d < 0, -1.0, 1.0), axis=0)
    q[1:] *= flips[..., None]
    return q


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a*b (apply b, then a)."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def conjugate(q: np.ndarray) -> np.ndarray:
    q = np.array(q, dtype=np.float64, copy=True)
    q[..., :3] *= -1.0
    return q


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (…,3) by unit quaternions q (…,4)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (radians, in [0, pi]) between unit quaternions a and b; sign-agnostic (q == -q)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    b = np.where(dot(a, b)[..., None] < 0, -b, b)
    # 4*atan2(|a-b|, |a+b|) is accurate for small angles, unlike 2*acos(|a.b|).
    return 4.0 * np.arctan2(norm(a - b), norm(a + b))


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (…,3,3) for column vectors (v' = M @ v) from unit quaternions (…,4)."""
    x, y, z, w = np.moveaxis(normalize(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def from_matrix(m: np.ndarray) -> np.ndarray:
    """Unit quaternions (…,4) from rotation matrices (…,3,3) (column-vector convention), w >= 0."""
    from scipy.spatial.transform import Rotation

    m = np.asarray(m, dtype=np.float64)
    shape = m.shape[:-2]
    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat(canonical=True)
    return q.reshape(*shape, 4)


_AXES = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0]), "Z": np.array([0.0, 0.0, 1.0])}


def _check_order(order: str) -> str:
    order = order.upper()
    if len(order) != 3 or any(c not in "XYZ" for c in order) or order[0] == order[1] or order[1] == order[2]:
        raise ValueError(f"Euler order must be three axes such as 'ZYX', got {order!r}")
    return order


def axis_angle(axis: str, angles: np.ndarray) -> np.ndarray:
    """Quaternions (…,4) for rotations by ``angles`` (radians) about a principal axis "X", "Y" or "Z"."""
    a = np.asarray(angles, dtype=np.float64)[..., None] * 0.5
    return np.concatenate([np.sin(a) * _AXES[axis], np.cos(a)], axis=-1)


def from_euler(angles: np.ndarray, order: str) -> np.ndarray:
    """Quaternions from intrinsic Euler angles (…,3), radians, in ``order``.

    ``order`` "ZYX" with angles (a, b, c) means R = Rz(a) @ Ry(b) @ Rx(c): the BVH convention, where a joint
    with channels ``Zrotation Yrotation Xrotation`` applies its values in that order, left to right.
    """
    order = _check_order(order)
    angles = np.asarray(angles, dtype=np.float64)
    q = axis_angle(order[0], angles[..., 0])
    q = multiply(q, axis_angle(order[1], angles[..., 1]))
    return multiply(q, axis_angle(order[2], angles[..., 2]))


def to_euler(q: np.ndarray, order: str) -> np.ndarray:
    """Continuous intrinsic Euler angles (T,3), radians, from a quaternion curve (T,4); inverse of from_euler.

    Along the curve each frame takes whichever of the two equivalent angle triples (each unwrapped by 2*pi
    toward the previous frame) is nearest the previous frame, so the curves neither jump at +-180 degrees nor
    switch branch near gimbal lock (see docs/architecture.md, "Euler angles").
    """
    from scipy.spatial.transform import Rotation

    order = _check_order(order)
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    e = Rotation.from_quat(q).as_euler(order, degrees=False, suppress_warnings=True)
    if len(e) == 0:
        return e
    # The other triple giving the same rotation (Tait-Bryan): (a+pi, pi-b, c+pi); for proper Euler (a+pi, -b, c+pi).
    mid = np.pi - e[:, 1] if order[0] != order[2] else -e[:, 1]
    alt = np.stack([e[:, 0] + np.pi, mid, e[:, 2] + np.pi], -1)
    out = np.empty_like(e)
    out[0] = e[0]
    two_pi = 2.0 * np.pi
    for i in range(1, len(e)):
        prev = out[i - 1]
        c0 = e[i] + two_pi * np.round((prev - e[i]) / two_pi)
        c1 = alt[i] + two_pi * np.round((prev - alt[i]) / two_pi)
        out[i] = c0 if np.abs(c0 - prev).sum() <= np.abs(c1 - prev).sum() else c1
    return out
