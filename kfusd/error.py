"""The error metric: how far a reduced clip plays back from the original, in units users think in.

Both clips are evaluated with the format's own interpolation (:mod:`kfusd.interpolate`) at every original
sample time, the reduced one after storage rounding (:func:`kfusd.storage.stored`, exactly what a player
decodes). Forward kinematics runs through the whole hierarchy (:mod:`kfusd.kinematics`).

**Position error (metres).** For every joint, the world-space distance between original and reduced of
4 points: the joint itself and 3 *virtual points* at ``virtual_distance_m`` along the joint's local +X, +Y
and +Z axes (ACL-style; the offsets are in metres in the joint's frame, so they scale with the joint's world
scale). The virtual points make a leaf joint's rotation count (a hand or head rotates skin ~10 cm away even
when no child joint moves) and make the metric see the joint's whole orientation, not just where its origin
goes. A joint's error at a time is the largest of its 4 point distances; scene units are converted with
``Skeleton.meters_per_unit``.

**Track errors** (local, per track, at the same times): rotation = angle between the two local rotations in
degrees (:func:`kfusd.quat.angle`); translation = Euclidean distance in metres; scale = largest absolute
component difference; weights = largest absolute component difference, in weight units. A track missing
from the reduced clip is compared with the skeleton's rest value (weights: 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kfusd import quat
from kfusd.interpolate import evaluate
from kfusd.kinematics import local_pose, world_transforms
from kfusd.model import Clip, Kind
from kfusd.storage import stored_track

DEFAULT_VIRTUAL_DISTANCE_M = 0.1
"""Virtual points sit 10 cm from each joint along its local axes: the size of a hand or a head."""

UNITS = {Kind.ROTATION: "deg", Kind.TRANSLATION: "m", Kind.SCALE: "scale", Kind.WEIGHTS: "weight"}
"""The unit of each kind's track error."""

_CHUNK_SAMPLES = 4096


def _num(x: float | None) -> float | None:
    """JSON-safe float (None for missing; NaN/inf would break strict JSON)."""
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


@dataclass
class JointError:
    """Position error of one joint (the worst of the joint and its virtual points) over time."""

    joint: str
    max_m: float
    """Largest distance, metres."""
    mean_m: float
    """Mean over sample times of the per-time worst distance, metres."""
    time_of_max: float
    """Time of ``max_m``, seconds."""

    def to_dict(self) -> dict[str, Any]:
        return {"joint": self.joint, "max_m": _num(self.max_m), "mean_m": _num(self.mean_m), "time": self.time_of_max}


@dataclass
class TrackError:
    """Local error of one track over time, in ``unit`` (deg, m, scale or weight)."""

    track_id: str
    kind: Kind
    joint: str | None
    unit: str
    max: float
    mean: float
    time_of_max: float
    """Seconds."""
    keys_original: int
    keys_reduced: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "track": self.track_id,
            "kind": self.kind.value,
            "joint": self.joint,
            "unit": self.unit,
            "max": _num(self.max),
            "mean": _num(self.mean),
            "time": self.time_of_max,
            "keys_original": self.keys_original,
            "keys_reduced": self.keys_reduced,
        }


@dataclass
class ClipError:
    """Error of a reduced clip against its original, measured at ``samples`` times."""

    clip: str
    samples: int
    virtual_distance_m: float
    position_max_m: float
    """Largest world-space distance of any joint or virtual point at any sample time, metres (0 if no joints)."""
    position_max_joint: str | None
    """The joint where ``position_max_m`` occurs (None if the clip has no joints)."""
    position_max_time: float | None
    """Seconds."""
    position_mean_m: float
    """Mean over (time, joint) of the joint's worst point distance, metres."""
    joint_position_max_m: float
    """Largest distance of the joint origins alone (no virtual points), metres."""
    joints: list[JointError] = field(default_factory=list)
    tracks: list[TrackError] = field(default_factory=list)

    def track(self, track_id: str) -> TrackError:
        for t in self.tracks:
            if t.track_id == track_id:
                return t
        raise KeyError(track_id)

    def max_of(self, kind: Kind) -> float:
        """Largest track error of one kind (in that kind's unit); 0 when the clip has no such track."""
        return max((t.max for t in self.tracks if t.kind == kind), default=0.0)

    @property
    def rotation_max_deg(self) -> float:
        return self.max_of(Kind.ROTATION)

    @property
    def weights_max(self) -> float:
        return self.max_of(Kind.WEIGHTS)

    def to_dict(self) -> dict[str, Any]:
        return {
            "clip": self.clip,
            "samples": self.samples,
            "virtual_distance_m": self.virtual_distance_m,
            "position_max_m": _num(self.position_max_m),
            "position_max_joint": self.position_max_joint,
            "position_max_time": self.position_max_time,
            "position_mean_m": _num(self.position_mean_m),
            "joint_position_max_m": _num(self.joint_position_max_m),
            "rotation_max_deg": _num(self.rotation_max_deg),
            "translation_max_m": _num(self.max_of(Kind.TRANSLATION)),
            "scale_max": _num(self.max_of(Kind.SCALE)),
            "weights_max": _num(self.weights_max),
            "joints": [j.to_dict() for j in self.joints],
            "tracks": [t.to_dict() for t in self.tracks],
        }


def stored_clip(clip: Clip) -> Clip:
    """``clip`` with every track's values as a player decodes them after storage."""
    return clip.with_tracks([stored_track(t) for t in clip.tracks])


def track_error(kind: Kind, a: np.ndarray, b: np.ndarray, meters_per_unit: float = 1.0) -> np.ndarray:
    """Per-sample error (M,) between value arrays a and b (M, C) of one kind, in that kind's unit."""
    if kind == Kind.ROTATION:
        return np.degrees(quat.angle(quat.normalize(a), quat.normalize(b)))
    if kind == Kind.TRANSLATION:
        return np.linalg.norm(a - b, axis=-1) * meters_per_unit
    return np.max(np.abs(a - b), axis=-1) if a.shape[-1] else np.zeros(a.shape[0])


class ErrorMeter:
    """Measures reduced versions of one original clip, caching the original's evaluation.

    ``times`` default to ``original.sample_times()``. Used by :func:`measure` and, repeatedly, by reducers.
    """

    def __init__(self, original: Clip, times: np.ndarray | None = None, virtual_distance_m: float = 0.1) -> None:
        self.original = original
        self.times = original.sample_times() if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
        self.virtual_distance_m = float(virtual_distance_m)
        skel = original.skeleton
        self.parents = skel.parents
        self.meters_per_unit = float(skel.meters_per_unit)
        self._virtual_units = self.virtual_distance_m / self.meters_per_unit
        self._world = [self._world_chunk(original, sl) for sl in self._chunks()] if len(skel) else []
        self._values = {t.id: evaluate(t, self.times) for t in original.tracks}

    def _chunks(self) -> list[slice]:
        m = len(self.times)
        return [slice(a, min(a + _CHUNK_SAMPLES, m)) for a in range(0, m, _CHUNK_SAMPLES)]

    def _world_chunk(self, clip: Clip, sl: slice) -> tuple[np.ndarray, np.ndarray]:
        WL, WT = world_transforms(self.parents, *local_pose(clip, self.times[sl]))
        return WL, WT

    def point_errors(self, reduced: Clip, *, already_stored: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """World-space errors in metres, shapes (M, J): the worst of each joint's 4 points, and the joint
        origin alone. ``already_stored``: the reduced values were passed through storage already."""
        m, nj = len(self.times), len(self.original.skeleton)
        if len(reduced.skeleton) != nj:
            raise ValueError(f"clip {reduced.name}: {len(reduced.skeleton)} joints, the original has {nj}")
        worst = np.zeros((m, nj))
        origin = np.zeros((m, nj))
        if nj == 0 or m == 0:
            return worst, origin
        red = reduced if already_stored else stored_clip(reduced)
        d = self._virtual_units
        for sl, (WL0, WT0) in zip(self._chunks(), self._world, strict=True):
            WL1, WT1 = self._world_chunk(red, sl)
            dp = WT1 - WT0  # (m, J, 3)
            o = np.sqrt(np.sum(dp * dp, axis=-1))
            w = o
            if d > 0:
                dL = WL1 - WL0  # (m, J, 3, 3); column k = image of local axis k
                for k in range(3):
                    v = dp + d * dL[..., :, k]
                    w = np.maximum(w, np.sqrt(np.sum(v * v, axis=-1)))
            worst[sl] = w * self.meters_per_unit
            origin[sl] = o * self.meters_per_unit
        return worst, origin

    def track_errors(self, reduced: Clip, *, already_stored: bool = False) -> dict[str, np.ndarray]:
        """Per-sample local error (M,) of every original track, by track id, in the kind's unit."""
        by_id = {t.id: t for t in reduced.tracks}
        extra = set(by_id) - set(self._values)
        if extra:
            raise ValueError(f"clip {reduced.name}: tracks {sorted(extra)} are not in the original")
        rest_t, rest_r, rest_s = self.original.skeleton.rest_pose()
        out = {}
        for t in self.original.tracks:
            r = by_id.get(t.id)
            if r is not None:
                vals = evaluate(r if already_stored else stored_track(r), self.times)
            elif t.kind == Kind.WEIGHTS or t.joint < 0:
                vals = np.zeros_like(self._values[t.id])
            else:
                rest = {Kind.TRANSLATION: rest_t, Kind.ROTATION: rest_r, Kind.SCALE: rest_s}[t.kind][t.joint]
                vals = np.broadcast_to(rest, self._values[t.id].shape)
            out[t.id] = track_error(t.kind, self._values[t.id], vals, self.meters_per_unit)
        return out

    def measure(self, reduced: Clip) -> ClipError:
        """The full :class:`ClipError` of ``reduced``."""
        red = stored_clip(reduced)
        worst, origin = self.point_errors(red, already_stored=True)
        per_track = self.track_errors(red, already_stored=True)
        return self.summarize(reduced, worst, origin, per_track)

    def summarize(
        self, reduced: Clip, worst: np.ndarray, origin: np.ndarray, per_track: dict[str, np.ndarray]
    ) -> ClipError:
        """Build the :class:`ClipError` from per-sample arrays (see :meth:`point_errors`, :meth:`track_errors`)."""
        names = self.original.skeleton.names
        times = self.times
        m = len(times)
        joints = []
        pos_max, pos_joint, pos_time, pos_mean = 0.0, None, None, 0.0
        if worst.size:
            flat = int(np.argmax(worst))
            ti, ji = divmod(flat, worst.shape[1])
            pos_max, pos_joint, pos_time = float(worst[ti, ji]), names[ji], float(times[ti])
            pos_mean = float(np.mean(worst))
            am = np.argmax(worst, axis=0)
            means = np.mean(worst, axis=0)
            for j, name in enumerate(names):
                joints.append(JointError(name, float(worst[am[j], j]), float(means[j]), float(times[am[j]])))
        by_id = {t.id: t for t in reduced.tracks}
        tracks = []
        for t in self.original.tracks:
            e = per_track[t.id]
            k = int(np.argmax(e)) if m else 0
            r = by_id.get(t.id)
            tracks.append(
                TrackError(
                    track_id=t.id,
                    kind=t.kind,
                    joint=names[t.joint] if t.joint >= 0 else None,
                    unit=UNITS[t.kind],
                    max=float(e[k]) if m else 0.0,
                    mean=float(np.mean(e)) if m else 0.0,
                    time_of_max=float(times[k]) if m else 0.0,
                    keys_original=t.keys,
                    keys_reduced=r.keys if r is not None else 0,
                )
            )
        return ClipError(
            clip=self.original.name,
            samples=m,
            virtual_distance_m=self.virtual_distance_m,
            position_max_m=pos_max,
            position_max_joint=pos_joint,
            position_max_time=pos_time,
            position_mean_m=pos_mean,
            joint_position_max_m=float(origin.max()) if origin.size else 0.0,
            joints=joints,
            tracks=tracks,
        )


def measure(
    original: Clip,
    reduced: Clip,
    *,
    times: np.ndarray | None = None,
    virtual_distance_m: float = DEFAULT_VIRTUAL_DISTANCE_M,
) -> ClipError:
    """Error of ``reduced`` against ``original`` at ``times`` (default: every original sample time).

    See the module docstring for what is measured. ``reduced`` must have the same skeleton (joint count) and
    only track ids the original has.
    """
    return ErrorMeter(original, times, virtual_distance_m).measure(reduced)
