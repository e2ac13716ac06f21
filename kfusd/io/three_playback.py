"""What three.js r187 (GLTFLoader + AnimationMixer) shows of glTF animation data, modelled exactly, and how far
that lies from the float clip (the judge of :mod:`kfusd.io.gltf_quantize`'s storage choices).

- Normalized integer outputs become float32 ``c * (1 / 127)`` (``1/255``, ``1/32767``, ``1/65535``): no clamp at
  -1, no renormalization (:func:`three_dequantize`).
- LINEAR rotations play ``Quaternion.slerpFlat`` between the two keys as stored: a dot < 0 flips the second key;
  below a dot of 0.9995 it is a true slerp (keeps the keys' lengths), above it a lerp *then normalized*
  (:func:`three_slerp`). At or past the last key, and before the first, the key itself is played.
- ``Matrix4.compose`` builds a node's matrix from that quaternion without normalizing it: a key of length
  ``1 + e`` gives ``R + e (R - I)`` to first order (:func:`three_rotation_matrix`), so it scales and shears the
  subtree slightly. The deviation of the played matrix from the intended rotation (Frobenius norm, which bounds
  the displacement of a point at distance d by ``deviation * d``) is what the quantizer bounds.

:class:`ThreeMeter` measures a whole clip with candidate keys as three.js plays it (forward kinematics with the
unnormalized compose) against the float clip at given times, incrementally, in one compiled pass over time
(:mod:`kfusd.io.three_playback_kernels`, which also plays lerp and slerpFlat; bit-identical to the numpy code it
replaced, tests/test_webspeed_meter.py); :func:`played_and_read` holds a plan to
the budget both as three.js plays it and as a spec reader does (rotation keys normalized).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kfusd.interpolate import evaluate
from kfusd.kinematics import evaluate_window, local_pose, world_transforms
from kfusd.model import Clip, Interpolation, Kind, Storage
from kfusd.points import PointSet

NORM_MAX = {Storage.INT8_NORM: 127, Storage.UINT8_NORM: 255, Storage.INT16_NORM: 32767, Storage.UINT16_NORM: 65535}
"""The largest stored integer of each normalized storage (its float is 1)."""
SLERP_DOT = 0.9995
"""three.js slerpFlat: at or above this dot it lerps and normalizes."""


# --------------------------------------------------------------------------------------------- three.js model


def three_dequantize(raw: np.ndarray, storage: Storage) -> np.ndarray:
    """The float32 values GLTFLoader hands the animation system for stored components ``raw`` (float64 copy)."""
    if storage == Storage.FLOAT32:
        return np.asarray(raw, dtype=np.float32).astype(np.float64)
    scale = 1.0 / NORM_MAX[storage]
    return (np.asarray(raw).astype(np.float64) * scale).astype(np.float32).astype(np.float64)


def three_slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``Quaternion.slerpFlat(q0, q1, t)`` of three.js r187, vectorized: (M, 4) each, t (M,)."""
    q0 = np.ascontiguousarray(q0, dtype=np.float64)
    q1 = np.ascontiguousarray(q1, dtype=np.float64)
    rows = np.arange(len(q0))
    return slerp_rows(q0, rows, q1, rows, np.ascontiguousarray(t, dtype=np.float64))


def slerp_rows(A: np.ndarray, ia: np.ndarray, B: np.ndarray, ib: np.ndarray, t: np.ndarray) -> np.ndarray:
    """:func:`three_slerp` from ``A[ia]`` to ``B[ib]`` (rows xyzw, indices (M,) int64) at ``t`` (M,): identical
    keys play the first as it is; a dot < 0 flips the second; at a dot of :data:`SLERP_DOT` or more the lerp then
    normalize (compiled), below it the true slerp, its sines computed by numpy on those rows only."""
    from kfusd.io.three_playback_kernels import slerp_far, slerp_near  # numba: imported when first played

    M = len(t)
    out = np.empty((M, 4))
    dot = np.empty(M)
    far = np.empty(M, dtype=bool)
    slerp_near(A, ia, B, ib, t, out, dot, far)
    rows = np.flatnonzero(far)
    if len(rows):
        tr = t[rows]
        theta = np.arccos(np.clip(dot[rows], -1.0, 1.0))
        sin = np.sin(theta)
        with np.errstate(divide="ignore", invalid="ignore"):
            w0 = np.sin((1.0 - tr) * theta) / sin
            w1 = np.sin(tr * theta) / sin
        slerp_far(A, ia, B, ib, rows, w0, w1, out)
    return out


def three_play(
    kind: Kind, interpolation: Interpolation, times: np.ndarray, keys: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Values (M, C) three.js plays at times t for float32 key times and key values (N, C) as it holds them
    (LINEAR or STEP; CUBICSPLINE is not quantized by kfusd)."""
    return play_segments(kind, interpolation, keys, segments(times, t))


Segments = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]
"""Where times fall between keys (:func:`segments`): per time the key before it (clipped to the last segment), the
parameter in that segment, whether it lies before the first key, at or past the last; the key count."""


def segments(times: np.ndarray, t: np.ndarray) -> Segments:
    """The :data:`Segments` of probe times ``t`` (seconds) between key times as three.js holds them (float32)."""
    times = np.asarray(times, dtype=np.float32).astype(np.float64)
    t = np.asarray(t, dtype=np.float64)
    n = len(times)
    if n == 1:
        return np.zeros(len(t), dtype=np.int64), np.zeros(len(t)), np.zeros(len(t), bool), np.zeros(len(t), bool), 1
    i = np.searchsorted(times, t, side="right") - 1  # segment [times[i], times[i+1]) holds t
    before, after = i < 0, i >= n - 1
    i = np.clip(i, 0, n - 2)
    alpha = (t - times[i]) / (times[i + 1] - times[i])
    return i.astype(np.int64), alpha, before, after, n


def play_segments(kind: Kind, interpolation: Interpolation, keys: np.ndarray, seg: Segments) -> np.ndarray:
    """:func:`three_play` of key values (N, C) at the times of ``seg`` (:func:`segments` of the key times):
    one lookup serves every track with those key times."""
    from kfusd.io.three_playback_kernels import lerp_keys

    i, alpha, before, after, n = seg
    keys = np.ascontiguousarray(keys, dtype=np.float64)
    if n == 1:
        return np.broadcast_to(keys[0], (len(alpha), keys.shape[1])).copy()
    if interpolation == Interpolation.STEP:
        out = keys[i]
    elif kind == Kind.ROTATION:
        out = slerp_rows(keys, i, keys, i + 1, alpha)
    else:
        out = np.empty((len(alpha), keys.shape[1]))
        lerp_keys(keys, i, alpha, out)
    out[before] = keys[0]
    out[after] = keys[-1]
    return out


def three_rotation_matrix(q: np.ndarray) -> np.ndarray:
    """The 3x3 part ``Matrix4.compose`` makes from quaternions (..., 4) xyzw as given (not normalized)."""
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    x2, y2, z2 = x + x, y + y, z + z
    xx, xy, xz = x * x2, x * y2, x * z2
    yy, yz, zz = y * y2, y * z2, z * z2
    wx, wy, wz = w * x2, w * y2, w * z2
    return np.stack(
        [
            np.stack([1 - (yy + zz), xy - wz, xz + wy], -1),
            np.stack([xy + wz, 1 - (xx + zz), yz - wx], -1),
            np.stack([xz - wy, yz + wx, 1 - (xx + yy)], -1),
        ],
        -2,
    )


def rotation_deviation(played: np.ndarray, unit: np.ndarray) -> np.ndarray:
    """Frobenius norm of (three.js's matrix of ``played`` - the rotation of ``unit``), per row (..., 4)."""
    d = three_rotation_matrix(played) - three_rotation_matrix(unit / np.linalg.norm(unit, axis=-1, keepdims=True))
    return np.sqrt(np.sum(d * d, axis=(-2, -1)))


def three_world(
    clip: Clip, played: dict[str, np.ndarray], times: np.ndarray, key_times: dict[str, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """World linear parts (M, J, 3, 3) and origins (M, J, 3) three.js shows at ``times``: tracks in ``played``
    (id -> (N, C) key values as three.js holds them; key times from ``key_times`` where given, else the
    track's) are played with :func:`three_play`, the others as kfusd plays them; matrices composed from the
    quaternions as they are (not normalized)."""
    meter = ThreeMeter(clip, times, 0.0, reference=(np.empty(0), np.empty(0)))
    return meter.world(played, key_times)


REFERENCE_CHUNK = 4096
"""Times of the float clip's world transforms computed at once when a :class:`ThreeMeter` starts (all at once, a
40,000-time clip held its local pose and two layouts of its world transforms besides the result)."""


def reference_world(clip: Clip, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World linear parts (M, J, 3, 3) and origins (M, J, 3) of ``clip`` as kfusd plays it (float keys,
    normalized rotations), C-contiguous; computed :data:`REFERENCE_CHUNK` times at a time (every time is played
    and composed on its own, so the figures are those of one whole pass)."""
    times = np.asarray(times, dtype=np.float64)
    J = len(clip.skeleton.parents)
    WL = np.empty((len(times), J, 3, 3))
    WT = np.empty((len(times), J, 3))
    for i in range(0, len(times), REFERENCE_CHUNK):
        cut = slice(i, i + REFERENCE_CHUNK)
        WL[cut], WT[cut] = world_transforms(clip.skeleton.parents, *local_pose(clip, times[cut]))
    return WL, WT


@dataclass(frozen=True)
class Deviation:
    """How far three.js's playback of quantized keys lies from the float clip (see :func:`three_deviation`)."""

    position_m: float
    """Worst world distance of what the bound covers (joints and virtual points, or a point set), metres; with a
    point set's morph scales, plus the worst sum of weight deviation times metres per weight."""
    joint_m: float
    """Worst world distance of the joint origins alone, metres."""
    weights: float
    """Worst weight difference, weight units."""


_CHANNELS = {Kind.TRANSLATION: 0, Kind.ROTATION: 1, Kind.SCALE: 2}
"""A joint's local channels: which of (T, R, S) a track kind plays into."""


class ThreeMeter:
    """:func:`three_deviation` of one clip at fixed ``times`` for many candidate key sets, incrementally: the
    float clip's world transforms (``reference``, else computed) are taken once, and a call re-plays only the
    tracks whose keys or key times changed since the previous call and re-measures only the joints at or below a
    changed one (the others' worst deviations are kept); the world transforms three.js shows are composed one time
    at a time in a compiled pass (:func:`kfusd.io.three_playback_kernels.meter_pass`), the changed joints' parents
    included, and only their maxima are kept. Each joint is composed and measured with exactly the operations of a
    whole-clip numpy pass, so the figures are those of measuring every joint every time.

    Held: the float clip's world transforms (M x J x 12 floats), the local channels as three.js plays them (M x J x
    10), a copy of the keys last played, per joint its worst distances (per joint and time only where a point
    set's morph scales add a per-time term)."""

    def __init__(
        self,
        clip: Clip,
        times: np.ndarray,
        virtual_distance_m: float,
        reference: tuple[np.ndarray, np.ndarray] | None = None,
        points: PointSet | None = None,
    ):
        self.clip, self.points = clip, points
        self.times = np.asarray(times, dtype=np.float64)
        self.mpu = clip.skeleton.error_meters_per_unit
        self.vd = virtual_distance_m / self.mpu
        self.parents = np.ascontiguousarray(clip.skeleton.parents, dtype=np.int64)
        M, J = len(self.times), len(self.parents)
        if reference is None:
            self.reference = reference_world(clip, self.times)
        else:
            WL0, WT0 = (np.ascontiguousarray(a, dtype=np.float64) for a in reference)
            self.reference = WL0.reshape(-1, J, 3, 3), WT0.reshape(-1, J, 3)
        # the local channels as three.js plays them, time first (the pass reads one time of every joint at once)
        self._local = (np.empty((M, J, 3)), np.empty((M, J, 4)), np.empty((M, J, 3)))
        self._rest = clip.skeleton.rest_pose()
        self._tracks = [t for t in clip.tracks if t.kind != Kind.WEIGHTS and t.joint >= 0]
        self._channel: dict[tuple[int, int], list] = {}  # (joint, channel) -> its tracks in the clip's order
        for t in self._tracks:
            self._channel.setdefault((t.joint, _CHANNELS[t.kind]), []).append(t)
        self._keys: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}  # track id -> keys, key times played
        self._version: dict[str, int] = {}  # track id -> how often its played keys changed
        self._source: dict[tuple[int, int], tuple[str, int] | None] = {}  # (joint, channel) -> what it holds
        self._origin = np.zeros(J)  # per joint: worst origin distance (scene units)
        scaled = points is not None and any(
            t.kind == Kind.WEIGHTS and t.id in points.morph_scale_m for t in clip.tracks
        )
        self._worst = np.zeros((J, M if scaled else 1))  # per joint (and time): worst distance (scene units)
        self._per_time = scaled
        self._want = {t.id: evaluate(t, self.times) for t in clip.tracks if t.kind == Kind.WEIGHTS}
        if points is not None:
            local = [np.asarray(x, dtype=np.float64).reshape(-1, 3) for x in points.local]
            self._pts = np.ascontiguousarray((np.concatenate(local) if local else np.zeros((0, 3))).T)  # by axis
            self._wts = np.ascontiguousarray(
                np.concatenate([np.asarray(w, dtype=np.float64).reshape(-1) for w in points.weight])
                if local
                else np.zeros(0)
            )
            sizes = np.array([len(x) for x in local], dtype=np.int64)
            self._start = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
            self._padded = sizes < sizes.max(initial=0)  # PointSet.padded's zero rows: the origin at weight 0
        else:
            self._pts, self._wts = np.zeros((3, 0)), np.zeros(0)
            self._start, self._padded = np.zeros(J + 1, dtype=np.int64), np.zeros(J, dtype=bool)

    def _base(self, joint: int, channel: int) -> np.ndarray:
        """The float clip's local channel (M, C) as :func:`kfusd.kinematics.local_pose` plays it: its last track,
        else the rest value."""
        tracks = self._channel.get((joint, channel))
        if tracks:
            return evaluate_window(tracks[-1], self.times)
        return self._rest[channel][joint]

    def _update(self, played: dict[str, np.ndarray], key_times: dict[str, np.ndarray]) -> np.ndarray:
        """Take ``played`` keys (at ``key_times`` where given) into the local channels; returns the joints whose
        channels changed (bool (J,))."""
        for t in self._tracks:
            now = None
            if t.id in played:
                now = (np.asarray(played[t.id]), np.asarray(key_times.get(t.id, t.times)))
            was = self._keys.get(t.id)
            same = (now is None and was is None) or (
                now is not None
                and was is not None
                and now[0].shape == was[0].shape
                and now[1].shape == was[1].shape
                and np.array_equal(now[0], was[0])
                and np.array_equal(now[1], was[1])
            )
            if not same or t.id not in self._version:  # a copy: the caller's arrays may change after the call
                self._keys[t.id] = None if now is None else (now[0].copy(), now[1].copy())
                self._version[t.id] = self._version.get(t.id, -1) + 1
        # a channel holds the last played track's playback (a whole pass plays them in the clip's order over
        # kfusd's pose), else kfusd's own
        J = len(self.parents)
        changed = np.zeros(J, dtype=bool)
        found: dict[bytes, Segments] = {}  # key times (as three.js holds them) -> where the probe times fall
        for joint in range(J):
            for channel in range(3):
                src = None
                for t in reversed(self._channel.get((joint, channel), [])):
                    if self._keys.get(t.id) is not None:
                        src = t
                        break
                key = None if src is None else (src.id, self._version[src.id])
                if (joint, channel) in self._source and self._source[(joint, channel)] == key:
                    continue
                self._source[(joint, channel)] = key
                target = self._local[channel]
                if src is None:
                    target[:, joint] = self._base(joint, channel)
                else:
                    values, at = self._keys[src.id]  # type: ignore[misc]
                    held = np.asarray(at, dtype=np.float32)
                    seg = found.get(held.tobytes())
                    if seg is None:
                        seg = found[held.tobytes()] = segments(held, self.times)
                    target[:, joint] = play_segments(src.kind, src.interpolation, values, seg)
                changed[joint] = True
        return changed

    def _pass(self, changed: np.ndarray, measure: bool, write: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Compose the joints at or below a ``changed`` one (and their parents) and, with ``measure``, take their
        worst deviations; ``write``: (WL, WT) arrays that receive the composed world transforms."""
        from kfusd.io.three_playback_kernels import meter_pass  # numba: imported when first measured

        parents = self.parents
        dirty = changed.copy()
        for j, p in enumerate(parents):
            if p >= 0 and dirty[p]:
                dirty[j] = True
        compose = dirty.copy()
        for j in range(len(parents) - 1, -1, -1):
            if compose[j] and parents[j] >= 0:
                compose[parents[j]] = True
        WL0, WT0 = self.reference
        if measure:
            if len(WL0) != len(self.times) or len(WT0) != len(self.times):
                raise ValueError("ThreeMeter: the reference world transforms are not at the meter's times")
            self._origin[dirty] = 0.0
            if not self._per_time:
                self._worst[dirty] = 0.0
        J = len(parents)
        WL, WT = write if write is not None else (np.empty((0, J, 3, 3)), np.empty((0, J, 3)))
        T, R, S = self._local
        meter_pass(parents, compose, dirty if measure else np.zeros(J, dtype=bool), T, R, S, WL0, WT0, float(self.vd),
                   self._pts, self._wts, self._start, self._padded, self.points is not None, self._origin,
                   self._worst, self._per_time, WL, WT, write is not None)  # fmt: skip

    def world(
        self, played: dict[str, np.ndarray], key_times: dict[str, np.ndarray] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The world linear parts (M, J, 3, 3) and origins (M, J, 3) three.js shows for ``played`` keys (see
        :func:`three_world`): new arrays, every joint composed (the meter itself keeps none)."""
        self._update(played, key_times or {})
        M, J = len(self.times), len(self.parents)
        WL, WT = np.empty((M, J, 3, 3)), np.empty((M, J, 3))
        self._pass(np.ones(J, dtype=bool), measure=False, write=(WL, WT))
        return WL, WT

    def deviation(self, played: dict[str, np.ndarray], key_times: dict[str, np.ndarray] | None = None) -> Deviation:
        """:func:`three_deviation` of ``played`` keys (at ``key_times`` where given)."""
        key_times = key_times or {}
        mpu, times = self.mpu, self.times
        changed = self._update(played, key_times)
        self._pass(changed, measure=True)
        joint = float(self._origin.max(initial=0.0)) * mpu
        morph = np.zeros(len(times))
        weights = 0.0
        points = self.points
        for t in self.clip.tracks:
            if t.kind == Kind.WEIGHTS and t.id in played:
                got = three_play(t.kind, t.interpolation, key_times.get(t.id, t.times), played[t.id], times)
                dw = np.abs(got - self._want[t.id])
                weights = max(weights, float(dw.max(initial=0.0)))
                if points is not None and t.id in points.morph_scale_m:
                    morph += dw @ np.asarray(points.morph_scale_m[t.id], dtype=np.float64)
        if not self._per_time:  # no per-time term: the worst of the per-joint maxima (scaling keeps the order)
            position = float(self._worst.max(initial=0.0)) * mpu
        else:
            per_time = self._worst.max(axis=0, initial=0.0)
            position = float((per_time * mpu + morph).max(initial=0.0))
        return Deviation(position, joint, weights)


def three_deviation(
    clip: Clip,
    played: dict[str, np.ndarray],
    times: np.ndarray,
    virtual_distance_m: float,
    key_times: dict[str, np.ndarray] | None = None,
    reference: tuple[np.ndarray, np.ndarray] | None = None,
    points: PointSet | None = None,
) -> Deviation:
    """The deviation between ``clip`` as kfusd plays it in float and as three.js plays it with ``played`` keys
    (at ``key_times`` where given), at ``times`` (seconds): of the joints and their virtual points, or of
    ``points`` (:class:`kfusd.points.PointSet`, e.g. the mesh bound's vertices, weighted as the metric weighs
    them). ``reference``: the float clip's world transforms at ``times`` (:func:`reference_world`). To measure
    several candidates, keep one :class:`ThreeMeter` (it re-measures only what changed)."""
    return ThreeMeter(clip, times, virtual_distance_m, reference, points).deviation(played, key_times)


def read_keys(clip: Clip, played: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``played`` (track id -> key values as three.js holds them) as a spec reader plays them: rotation keys
    normalized to unit length (kfusd's own reader, and so ``kfusd check``, does this; three.js does not)."""
    rotations = {t.id for t in clip.tracks if t.kind == Kind.ROTATION}
    out = dict(played)
    for i in rotations & played.keys():
        v = np.asarray(played[i], dtype=np.float64)
        n = np.linalg.norm(v, axis=-1, keepdims=True)
        out[i] = np.divide(v, n, out=v.copy(), where=n > 0)
    return out


def played_and_read(
    meter: ThreeMeter,
    played: dict[str, np.ndarray],
    key_times: dict[str, np.ndarray] | None = None,
    read_meter: ThreeMeter | None = None,
) -> Deviation:
    """The worse of :meth:`ThreeMeter.deviation` of ``played`` as three.js plays it (rotation keys not
    renormalized) and as a spec reader plays it (:func:`read_keys`), per field: a bound that holds for both
    (``kfusd check`` reads the output normalized; three.js does not). ``read_meter``: a meter of the same clip and
    times kept for the read keys (the meters are incremental: one meter fed both recomposes every rotated joint
    each call); default ``meter``."""
    a = meter.deviation(played, key_times)
    b = (read_meter or meter).deviation(read_keys(meter.clip, played), key_times)
    return Deviation(max(a.position_m, b.position_m), max(a.joint_m, b.joint_m), max(a.weights, b.weights))


# ----------------------------------------------------------------- like with like: two files, each as three.js plays it


def three_clip(clip: Clip, sources: dict) -> Clip:
    """``clip`` (read from a glTF whose reader's :class:`kfusd.io.gltf_read.ChannelSource` are ``sources``, by
    (clip name, track id)) with each LINEAR/STEP track's values as three.js r187 holds them: the stored components
    dequantized as GLTFLoader does (:func:`three_dequantize`), rotations not normalized, storage FLOAT32 (so that
    :func:`kfusd.metric.stored_clip` keeps them). CUBICSPLINE tracks (three.js's cubic interpolant is not modelled)
    and tracks without a source stay as read."""
    import dataclasses

    tracks = []
    for t in clip.tracks:
        s = sources.get((clip.name, t.id))
        if s is None or t.interpolation == Interpolation.CUBICSPLINE:
            tracks.append(t)
            continue
        values = three_dequantize(s.raw[:, 0], s.storage)
        tracks.append(dataclasses.replace(t.with_keys(t.times, values), storage=Storage.FLOAT32))
    return clip.with_tracks(tracks)


def three_played(clip: Clip) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(values, key times) by track id of ``clip``'s LINEAR/STEP joint tracks, for :class:`ThreeMeter` (the
    values as the clip holds them: a :func:`three_clip` holds three.js's)."""
    tracks = [t for t in clip.tracks if t.interpolation != Interpolation.CUBICSPLINE and t.kind != Kind.WEIGHTS]
    return {t.id: t.values for t in tracks}, {t.id: t.times for t in tracks}


@dataclass(frozen=True)
class PlayedError:
    """The distance between two glTF files that should play alike, each played by three.js r187
    (:func:`three_clip` views of both, matched on the first's joints and track ids)."""

    position_m: float
    """Worst distance of what is measured (mesh vertices and joint origins, or joints and virtual points), m."""
    joint_m: float
    """Worst joint origin distance, metres."""
    where: str
    """What and when: ``vertex V of MESH at t=...s`` or ``JOINT at t=...s``."""


def three_played_error(
    original: Clip, other: Clip, times: np.ndarray, virtual_distance_m: float, meshes=None
) -> PlayedError:
    """How far ``other`` lies from ``original`` when three.js plays both (both :func:`three_clip` views on one
    skeleton and track ids, e.g. after :func:`kfusd.convert.match.processed_terms`), at ``times`` (seconds): the
    joint origins and, with ``meshes`` (a :class:`kfusd.mesh.MeshSet` on ``original``'s skeleton), every mesh
    vertex skinned by three.js's world matrices (unnormalized quaternions scale and shear); without them the
    joints and their virtual points ``virtual_distance_m`` away."""
    from kfusd.mesh import _matrices, _skin_inputs, morph_weights, skinned_world_positions

    times = np.asarray(times, dtype=np.float64)
    played, key_times = three_played(original)
    base = ThreeMeter(original, times, 0.0, reference=(np.empty(0), np.empty(0)))
    WL0, WT0 = base.world(played, key_times)
    mpu = original.skeleton.error_meters_per_unit
    names = original.skeleton.names
    other_played, other_times = three_played(other)
    meter = ThreeMeter(original, times, virtual_distance_m, reference=(WL0, WT0))
    WL1, WT1 = meter.world(other_played, other_times)
    origin = np.linalg.norm(WT1 - WT0, axis=-1) * mpu  # (M, J)
    m, j = np.unravel_index(int(np.argmax(origin)), origin.shape) if origin.size else (0, 0)
    joint_m = float(origin.max(initial=0.0))
    joint_where = f"{names[j]} at t={times[m]:.3f}s" if origin.size else ""
    if meshes is None:
        dev = meter.deviation(other_played, other_times)
        return PlayedError(max(dev.position_m, joint_m), joint_m, joint_where)
    ma, mb = _matrices(WL0, WT0), _matrices(WL1, WT1)
    best, where = joint_m, joint_where
    for mesh in meshes.meshes:
        wa, wb = morph_weights(mesh, original, times), morph_weights(mesh, other, times)
        if mesh.skin is not None:
            from kfusd.mesh_kernels import skin_distance_max

            pa, sa, indices, weights = _skin_inputs(mesh, ma, wa)
            pb, sb, _, _ = _skin_inputs(mesh, mb, wb)
            world = np.ascontiguousarray(np.eye(4) if meshes.to_world is None else meshes.to_world, dtype=np.float64)
            mpu_mesh = float(meshes.meters_per_unit)
            found, t, v = skin_distance_max(pa, sa, pb, sb, indices, weights, world, True, mpu_mesh)
        else:
            d = (
                np.linalg.norm(
                    skinned_world_positions(mesh, ma, wa, meshes.to_world)
                    - skinned_world_positions(mesh, mb, wb, meshes.to_world),
                    axis=2,
                )
                * meshes.meters_per_unit
            )
            found, (t, v) = (float(d.max()), np.unravel_index(int(np.argmax(d)), d.shape)) if d.size else (-1.0, (0, 0))
        if found > best:
            best, where = float(found), f"vertex {int(v)} of {mesh.name} at t={times[int(t)]:.3f}s"
    return PlayedError(best, joint_m, where)


def written_three_error(
    original: Clip, plan, sources: dict, times: np.ndarray, virtual_distance_m: float, points: PointSet | None = None
) -> Deviation:
    """What three.js r187 shows between a glTF input's clip ``original`` (read with ``sources``, the reader's
    ChannelSource by (clip name, track id)) and its output stored as ``plan`` says (a
    :class:`kfusd.io.web_plan.WebPlan` of the reduced clip: its quantized keys as three.js holds them, channels at
    rest as the node's value, the other tracks as :func:`kfusd.io.gltf_write.encode_track` writes them, the
    input's stored components kept where unchanged), both played as three.js plays them, at ``times`` (seconds):
    the joints and their virtual points, or ``points``."""
    from kfusd.io.gltf_write import encode_track

    view = three_clip(original, sources)
    played_in, times_in = three_played(view)
    reference = ThreeMeter(view, times, 0.0, reference=(np.empty(0), np.empty(0))).world(played_in, times_in)
    played: dict[str, np.ndarray] = {}
    key_times: dict[str, np.ndarray] = {}
    for t in plan.clip.tracks:
        if t.kind == Kind.WEIGHTS or t.joint < 0 or t.interpolation == Interpolation.CUBICSPLINE:
            continue
        if t.id in plan.at_rest:
            played[t.id], key_times[t.id] = np.asarray(plan.at_rest[t.id], dtype=np.float64)[None], t.times[:1]
        elif t.id in plan.tracks:
            q = plan.tracks[t.id]
            played[t.id] = q.played[:, 0]
            key_times[t.id] = t.times if q.times is None else q.times
        elif (original.name, t.id) in sources:
            enc = encode_track(t, sources[(original.name, t.id)], f"{original.name} track {t.id}")
            played[t.id], key_times[t.id] = three_dequantize(enc.raw[:, 0], t.storage), enc.times
    return ThreeMeter(view, times, virtual_distance_m, reference=reference, points=points).deviation(played, key_times)
