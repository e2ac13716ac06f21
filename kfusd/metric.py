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
from kfusd.kinematics import subtree_runs, subtrees, world_frames
from kfusd.model import Clip, Kind, Track
from kfusd.options import DEFAULT_VIRTUAL_DISTANCE_M  # declared once, with the other defaults
from kfusd.points import PointSet, virtual_offsets, virtual_points
from kfusd.storage import stored_track
from kfusd.threads import map_parts

UNITS = {Kind.ROTATION: "deg", Kind.TRANSLATION: "m", Kind.SCALE: "scale", Kind.WEIGHTS: "weight"}
"""The unit of each kind's track error."""

_CHUNK_SAMPLES = 2048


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
        return quat.norm(a - b) * meters_per_unit
    return np.max(np.abs(a - b), axis=-1) if a.shape[-1] else np.zeros(a.shape[0])


def _scales(track: Track) -> bool:
    """True when ``track`` is a scale track with a key other than exactly (1, 1, 1)."""
    return track.kind == Kind.SCALE and not bool(np.all(track.values == 1.0))


def _local_arrays(
    clip: Clip, values: dict[str, np.ndarray], m: int, rigid: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Joint-local T (J,3,M), unit R (J,4,M) and S (J,3,M) (None when ``rigid``) from per-track values
    (M, C) at the sample times; rest values where no track animates a channel."""
    rt, rr, rs = clip.skeleton.rest_pose()
    T = np.repeat(rt[:, :, None], m, axis=2)
    R = np.repeat(rr[:, :, None], m, axis=2)
    S = None if rigid else np.repeat(rs[:, :, None], m, axis=2)
    for t in clip.tracks:
        if t.kind == Kind.WEIGHTS or t.joint < 0:
            continue
        if t.kind == Kind.ROTATION:
            R[t.joint] = values[t.id].T
        elif t.kind == Kind.TRANSLATION:
            T[t.joint] = values[t.id].T
        elif S is not None:
            S[t.joint] = values[t.id].T
    R /= np.sqrt(np.einsum("jcm,jcm->jm", R, R))[:, None]
    return T, R, S


def _point_distances(
    parents: np.ndarray,
    T: np.ndarray,
    R: np.ndarray,
    X0: np.ndarray,
    A0: np.ndarray,
    points: tuple[np.ndarray, np.ndarray],
    meters_per_unit: float,
    S: np.ndarray | None = None,
    chunk: int = _CHUNK_SAMPLES,
) -> tuple[np.ndarray, np.ndarray]:
    """Metres (J, m): the worst weighted point distance of each joint, and the joint origin alone, between the
    pose of local T, R (, S) and the original world positions X0 (J,3,m) and axes A0 (3,J,3,m). ``points``: the
    padded point set (J, P, 3) in each joint's local frame and weights (J, P) (:meth:`PointSet.padded`)."""
    from kfusd.kinematics_kernels import worst_point_sq  # numba: imported when used, not at start-up

    nj, m = T.shape[0], T.shape[2]
    pts, wts = points
    axes = (pts != 0.0).any(axis=0) & (wts > 0).any(axis=0)[:, None]  # (P, 3): the axes each point column uses
    unit = bool(np.all(wts[wts > 0] == 1.0))
    pts_c = np.ascontiguousarray(pts, dtype=np.float64)
    wts_c = np.ascontiguousarray(wts, dtype=np.float64)
    worst = np.empty((nj, m))
    origin = np.empty((nj, m))

    def one(sl: slice) -> None:  # one chunk of times, written to its own columns (chunks run on every core)
        X1, A1 = world_frames(parents, T[:, :, sl], R[:, :, sl], None if S is None else S[:, :, sl])
        x0, a0 = X0[:, :, sl], A0[..., sl]
        dx, dy, dz = X1[:, 0] - x0[:, 0], X1[:, 1] - x0[:, 1], X1[:, 2] - x0[:, 2]  # (J, m)
        o2 = dx * dx + dy * dy + dz * dz
        w2 = o2.copy() if unit else o2 * (wts.max(axis=1, initial=0.0) ** 2)[:, None]
        worst_point_sq(dx, dy, dz, A1, a0, pts_c, wts_c, axes, unit, w2)  # every point's distance, in place
        worst[:, sl] = np.sqrt(w2) * meters_per_unit
        origin[:, sl] = np.sqrt(o2) * meters_per_unit

    map_parts(one, [slice(a, min(a + chunk, m)) for a in range(0, m, chunk)])
    return worst, origin


@dataclass
class ScreenedErrors:
    """What :meth:`ErrorMeter.screen` found: whether every point is within the bound, and per-joint worst
    errors measured exactly at the sample times that could matter."""

    within: bool
    """True iff every joint and virtual point is within the bound at every sample time (exact where the
    bound below could be exceeded, guaranteed by it elsewhere)."""
    per_joint_m: np.ndarray
    """(J,) the largest exact error, metres, over the sample times measured (every time the bound flags,
    and each joint's ``probe`` times of largest bound): a lower estimate of each joint's true worst, exact
    wherever that exceeds the bound."""
    measured: int
    """Sample times measured exactly."""


class ErrorMeter:
    """Measures reduced versions of one original clip, caching the original's evaluation.

    ``times`` default to ``original.sample_times()``. Used by :func:`measure` and, repeatedly, by reducers.
    """

    def __init__(
        self,
        original: Clip,
        times: np.ndarray | None = None,
        virtual_distance_m: float = DEFAULT_VIRTUAL_DISTANCE_M,
        points: PointSet | None = None,
    ) -> None:
        self.original = original
        self.times = original.sample_times() if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
        self.virtual_distance_m = float(virtual_distance_m)
        skel = original.skeleton
        self.parents = skel.parents
        self.meters_per_unit = float(skel.error_meters_per_unit)
        self._virtual_units = self.virtual_distance_m / self.meters_per_unit
        _, _, rest_s = skel.rest_pose()
        self.rigid = bool(np.all(rest_s == 1.0)) and not any(_scales(t) for t in original.tracks)
        """No joint is ever scaled: unit rest scales and every scale track 1 at every key (a constant unit
        scale track, as most exporters write one, is not a scaled rig). Quaternion kinematics and the
        chain bound of :meth:`screen` then apply."""
        self._values = {t.id: evaluate(t, self.times) for t in original.tracks}
        self._world: list[tuple[np.ndarray, np.ndarray]] = []
        self._pair_reach: list[np.ndarray] | None = None
        self._subtrees = subtrees(self.parents)
        self._subtree_index: list[slice | np.ndarray] = [
            slice(int(sub[0]), int(sub[-1]) + 1) if int(sub[-1]) - int(sub[0]) + 1 == len(sub) else sub
            for sub in self._subtrees
        ]
        """Each subtree as a slice where its joints are contiguous (depth-first joint orders: always), else its
        index array: slices index without gathering (deep chains)."""
        self._kinds = {t.id: t.kind for t in original.tracks}
        if len(skel) and len(self.times):
            T, R, S = _local_arrays(original, self._values, len(self.times), self.rigid)
            self._world = map_parts(
                lambda sl: world_frames(self.parents, T[:, :, sl], R[:, :, sl], None if S is None else S[:, :, sl]),
                self._chunks(),
            )
        if points is None:
            offsets = np.full((len(skel), 3), self._virtual_units)
            if self._world and not self.rigid:  # world metres whatever scales lie above (issue 13 cause 1)
                offsets = virtual_offsets(self._world[0][1][..., 0], self._virtual_units)
            points = virtual_points(offsets)
        elif len(points) != len(skel):
            raise ValueError(f"clip {original.name}: a point set of {len(points)} joints for {len(skel)} joints")
        self.points = points
        """What the position bound covers (:class:`kfusd.points.PointSet`); default the joints and their virtual
        points, ``virtual_distance_m`` away in world metres."""
        self._padded = points.padded()

    @property
    def original_world(self) -> list[tuple[slice, np.ndarray, np.ndarray]]:
        """The original's world transforms by chunk of sample times: (slice of ``times``, joint positions
        (J,3,m) in scene units, joint axes (3,J,3,m): ``axes[k]`` is the image of the local unit axis k,
        scaled by the world scale). Read only."""
        if not self._world:
            return []
        return [(sl, X, A) for sl, (X, A) in zip(self._chunks(), self._world, strict=True)]

    @property
    def pair_reach_m(self) -> list[np.ndarray]:
        """Per joint k, aligned with its subtree (``kfusd.kinematics.subtrees(parents)[k]``, itself included):
        the farthest any point of each subtree joint j gets from joint k over the clip, in metres times the
        point's weight. Stored per subtree, not as a (J, J) matrix: sum of subtree sizes = sum of joint depths
        entries (a 12,000-sibling rig needs 24,000, not 144 million). Computed once."""
        from kfusd import kinematics_kernels as kernels  # numba: imported when used, not at start-up

        if self._pair_reach is None:
            members, start, size = subtree_runs(self.parents)
            offset = np.zeros(len(size), dtype=np.int64)  # where each subtree's run starts in flat
            offset[1:] = np.cumsum(size)[:-1]
            flat = np.zeros(int(size.sum()))
            pts_local, wts = self._padded
            for X, A in self._world if pts_local.shape[1] else []:
                pts = np.repeat(X[:, None], pts_local.shape[1], axis=1)  # (J, P, 3, m): X + sum_k p_k A_k
                for k in range(3):
                    if np.any(pts_local[:, :, k] != 0.0):
                        pts = pts + pts_local[:, :, k, None, None] * A[k][:, None]
                kernels.subtree_pair_reach(
                    members,
                    start,
                    size,
                    offset,
                    np.ascontiguousarray(pts),
                    np.ascontiguousarray(X),
                    np.ascontiguousarray(wts, dtype=np.float64),
                    self.meters_per_unit,
                    flat,
                )
            self._pair_runs = (members, start, size, offset, flat)
            self._pair_reach = [flat[o : o + n] for o, n in zip(offset.tolist(), size.tolist(), strict=True)]
        return self._pair_reach

    def reach_m(self) -> np.ndarray:
        """(J,) the farthest any point of each joint's subtree gets from the joint over the clip, metres."""
        return np.array([p.max(initial=0.0) for p in self.pair_reach_m])

    def deviation(self, track_id: str, values: np.ndarray) -> np.ndarray:
        """(M,) how far a reduced track's ``values`` (at the sample times) move its joint's frame, for
        :meth:`screen`: rotations ``2 sin(theta/2)`` of the rotation between original and reduced (per metre
        of reach), translations the distance in metres."""
        a = self._values[track_id]
        if self._kinds[track_id] == Kind.ROTATION:
            # 2 sin(theta/2) = 2 sqrt(1 - c^2) with c the cosine of the 4-vectors' angle; 4e-15 under the root
            # covers its rounding (the bound must stay a bound)
            c = quat.dot(a, values) / np.sqrt(quat.dot(a, a) * quat.dot(values, values))
            return 2.0 * np.sqrt(np.maximum(1.0 - c * c, 0.0) + 4e-15)
        return quat.norm(a - values) * self.meters_per_unit

    def screen(
        self,
        reduced: Clip,
        values: dict[str, np.ndarray],
        max_error_m: float,
        probe: int = 128,
        deviations: dict[str, np.ndarray] | None = None,
    ) -> ScreenedErrors | None:
        """Check the position bound exactly while running forward kinematics only at the sample times where
        it could fail; None for rigs with scale (use :meth:`point_errors`).

        For a rig without scale, a point P of joint j moves by at most
        ``B_j(t) = sum over k on the path root..j of |dT_k(t)| + 2 sin(theta_k(t)/2) pair_reach(k, j)``
        (telescoping the chain one joint at a time; rigid parents preserve distances; dT, theta are the
        local translation and rotation errors). Times where every ``B_j`` is below the bound (with a 1e-6
        relative margin for rounding) need no kinematics; the others, and each joint's ``probe`` times of
        largest ``B_j``, are measured exactly. ``values``: the reduced tracks evaluated (:meth:`values`);
        ``deviations``: their :meth:`deviation` where known already."""
        if not self.rigid or not len(self.times) or not len(self.parents):
            return None
        if any(_scales(t) for t in reduced.tracks):  # the original is rigid, this version is not
            return None
        if np.any(self._padded[1] > 1.0):  # the chain bound's shift term assumes point weights <= 1
            return None
        nj, m = len(self.parents), len(self.times)
        chord = np.zeros((nj, m))
        shift = np.zeros((nj, m))
        for t in self.original.tracks:
            if t.joint < 0 or t.kind == Kind.WEIGHTS:
                continue
            dev = deviations.get(t.id) if deviations is not None else None
            if dev is None:
                dev = self.deviation(t.id, values[t.id])
            (chord if t.kind == Kind.ROTATION else shift)[t.joint] = dev
        from kfusd import kinematics_kernels as kernels

        _ = self.pair_reach_m  # computes self._pair_runs once
        bound = np.zeros((nj, m))  # (J, M); summed per ancestor, one kernel pass
        kernels.ancestor_bound(*self._pair_runs, chord, shift, bound)
        flagged = np.any(bound * (1.0 + 1e-6) + 1e-12 > max_error_m, axis=0)
        if probe >= m:
            flagged[:] = True
        elif probe > 0:
            top = np.argpartition(bound, m - probe, axis=1)[:, m - probe :]
            flagged[top.ravel()] = True
        cols = np.flatnonzero(flagged)
        per_joint = np.zeros(nj)
        if len(cols):
            T, R, _ = _local_arrays(reduced, {k: v[cols] for k, v in values.items()}, len(cols), True)
            X0 = np.concatenate(
                [X[:, :, self._in_chunk(sl, cols)] for sl, (X, _) in zip(self._chunks(), self._world, strict=True)],
                axis=2,
            )
            A0 = np.concatenate(
                [A[..., self._in_chunk(sl, cols)] for sl, (_, A) in zip(self._chunks(), self._world, strict=True)],
                axis=3,
            )
            worst, _ = _point_distances(self.parents, T, R, X0, A0, self._padded, self.meters_per_unit)
            per_joint = worst.max(axis=1)
        return ScreenedErrors(bool(np.all(per_joint <= max_error_m)), per_joint, len(cols))

    @staticmethod
    def _in_chunk(sl: slice, cols: np.ndarray) -> np.ndarray:
        a, b = np.searchsorted(cols, [sl.start, sl.stop])
        return cols[a:b] - sl.start

    def _chunks(self) -> list[slice]:
        m = len(self.times)
        return [slice(a, min(a + _CHUNK_SAMPLES, m)) for a in range(0, m, _CHUNK_SAMPLES)]

    def values(self, clip: Clip, *, already_stored: bool = False) -> dict[str, np.ndarray]:
        """Every track of ``clip`` evaluated at the sample times (after storage unless ``already_stored``)."""
        return {t.id: self.track_values(t, already_stored=already_stored) for t in clip.tracks}

    def track_values(self, track: Track, *, already_stored: bool = False) -> np.ndarray:
        """One track evaluated at the sample times (M, C), after storage unless ``already_stored``."""
        return evaluate(track if already_stored else stored_track(track), self.times)

    def point_errors(
        self, reduced: Clip, *, already_stored: bool = False, values: dict[str, np.ndarray] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """World-space errors in metres, shapes (M, J): the worst of each joint's 4 points, and the joint
        origin alone. ``already_stored``: the reduced values were passed through storage already; ``values``:
        the reduced tracks already evaluated (see :meth:`values`)."""
        m, nj = len(self.times), len(self.original.skeleton)
        if len(reduced.skeleton) != nj:
            raise ValueError(f"clip {reduced.name}: {len(reduced.skeleton)} joints, the original has {nj}")
        worst = np.zeros((m, nj))
        origin = np.zeros((m, nj))
        if nj == 0 or m == 0:
            return worst, origin
        if values is None:
            values = self.values(reduced, already_stored=already_stored)
        rigid = self.rigid and not any(_scales(t) for t in reduced.tracks)
        T, R, S = _local_arrays(reduced, values, m, rigid)
        for sl, (X0, A0) in zip(self._chunks(), self._world, strict=True):
            w, o = _point_distances(
                self.parents,
                T[:, :, sl],
                R[:, :, sl],
                X0,
                A0,
                self._padded,
                self.meters_per_unit,
                None if S is None else S[:, :, sl],
            )
            worst[sl] = w.T
            origin[sl] = o.T
        return worst, origin

    def track_errors(
        self,
        reduced: Clip,
        *,
        already_stored: bool = False,
        track_ids: set[str] | None = None,
        values: dict[str, np.ndarray] | None = None,
    ) -> dict[str, np.ndarray]:
        """Per-sample local error (M,) of every original track (or only ``track_ids``), by track id, in the
        kind's unit. ``values``: the reduced tracks already evaluated (see :meth:`values`)."""
        by_id = {t.id: t for t in reduced.tracks}
        extra = set(by_id) - set(self._values)
        if extra:
            raise ValueError(f"clip {reduced.name}: tracks {sorted(extra)} are not in the original")
        rest_t, rest_r, rest_s = self.original.skeleton.rest_pose()
        out = {}
        for t in self.original.tracks:
            if track_ids is not None and t.id not in track_ids:
                continue
            r = by_id.get(t.id)
            if r is not None and values is not None:
                vals = values[t.id]
            elif r is not None:
                vals = evaluate(r if already_stored else stored_track(r), self.times)
            elif t.kind == Kind.WEIGHTS or t.joint < 0:
                vals = np.zeros_like(self._values[t.id])
            else:
                rest = {Kind.TRANSLATION: rest_t, Kind.ROTATION: rest_r, Kind.SCALE: rest_s}[t.kind][t.joint]
                vals = np.broadcast_to(rest, self._values[t.id].shape)
            out[t.id] = track_error(t.kind, self._values[t.id], vals, self.meters_per_unit)
        return out

    def morph_errors_m(
        self, reduced: Clip, *, already_stored: bool = False, values: dict[str, np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """Per-sample error (M,) in world metres of every weights track the point set gives a scale
        (:attr:`PointSet.morph_scale_m`): the largest over targets of |weight error| x the target's metres per
        unit weight. A track missing from ``reduced`` plays weight 0."""
        by_id = {t.id: t for t in reduced.tracks}
        out = {}
        for t in self.original.tracks:
            scale = self.points.morph_scale_m.get(t.id)
            if t.kind != Kind.WEIGHTS or scale is None:
                continue
            r = by_id.get(t.id)
            if r is None:
                vals = np.zeros_like(self._values[t.id])
            elif values is not None:
                vals = values[t.id]
            else:
                vals = self.track_values(r, already_stored=already_stored)
            diff = np.abs(self._values[t.id] - vals) * np.asarray(scale, dtype=np.float64)[None, :]
            out[t.id] = diff.max(axis=1, initial=0.0)
        return out

    def measure(self, reduced: Clip) -> ClipError:
        """The full :class:`ClipError` of ``reduced``."""
        values = self.values(reduced)
        worst, origin = self.point_errors(reduced, values=values)
        per_track = self.track_errors(reduced, values=values)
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
