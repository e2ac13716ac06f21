"""Verification of a reduced clip with the exact metric (:class:`kfusd.metric.ErrorMeter`), reusing evaluations of
tracks unchanged since an earlier check."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from kfusd.metric import ClipError, ErrorMeter
from kfusd.model import Clip, Kind, Track
from kfusd.threads import map_parts


@dataclass
class Check:
    passed: bool
    position_max_m: float
    failing_joints: np.ndarray
    failing_tracks: set[str]


class Verifier:
    def __init__(
        self,
        meter: ErrorMeter,
        clip: Clip,
        max_error_m: float,
        max_rotation_deg: float | None,
        max_weight_error: float,
    ) -> None:
        self.meter = meter
        self.max_error_m = max_error_m
        self.max_rotation_deg = max_rotation_deg
        self.max_weight_error = max_weight_error
        self.weight_ids = {t.id for t in clip.tracks if t.kind == Kind.WEIGHTS}
        self.rotation_ids = {t.id for t in clip.tracks if t.kind == Kind.ROTATION} if max_rotation_deg else set()
        self.kinds = {t.id: t.kind for t in clip.tracks}
        self.count = 0
        self.seconds = 0.0
        self.passed: dict[int, tuple[Clip, dict[str, np.ndarray], np.ndarray, np.ndarray]] = {}
        """Evaluations of passing clips by id, so the final report does not evaluate them again."""
        self.per_joint: dict[int, np.ndarray] = {}
        self.evaluated: dict[str, tuple[tuple[bytes, bytes, bytes], np.ndarray, np.ndarray | None]] = {}
        """Last evaluation of each track id: (key times, key values, tangents), values at the sample times, and
        their :meth:`ErrorMeter.deviation` (rotations and translations)."""
        self.screened_samples = 0

    def joint_max(self, reduced: Clip) -> np.ndarray | None:
        """Per-joint worst position error (metres) of a clip checked before, else None."""
        return self.per_joint.get(id(reduced))

    def _values(self, reduced: Clip) -> dict[str, np.ndarray]:
        """The reduced tracks evaluated at the sample times, reusing tracks unchanged since an earlier check
        (searches and refinement change only some groups at a time)."""
        changed = []
        for t in reduced.tracks:
            tangents = b"" if t.in_tangents is None else t.in_tangents.tobytes() + t.out_tangents.tobytes()
            key = (t.times.tobytes(), t.values.tobytes(), tangents)
            hit = self.evaluated.get(t.id)
            if hit is None or hit[0] != key:
                changed.append((t, key))

        def evaluate(item: tuple[Track, tuple[bytes, bytes, bytes]]) -> None:  # tracks are independent
            t, key = item
            values = self.meter.track_values(t)
            moves = t.kind in (Kind.ROTATION, Kind.TRANSLATION) and t.joint >= 0
            self.evaluated[t.id] = (key, values, self.meter.deviation(t.id, values) if moves else None)

        map_parts(evaluate, changed)
        return {t.id: self.evaluated[t.id][1] for t in reduced.tracks}

    def __call__(self, reduced: Clip) -> Check:
        t0 = time.perf_counter()
        self.count += 1
        values = self._values(reduced)
        deviations = {tid: hit[2] for tid, hit in self.evaluated.items() if hit[2] is not None}
        screened = self.meter.screen(reduced, values, self.max_error_m, deviations=deviations)
        if screened is None:
            worst, origin = self.meter.point_errors(reduced, values=values)
            per_joint = worst.max(axis=0) if worst.size else np.zeros(0)
        else:
            per_joint = screened.per_joint_m
            self.screened_samples += screened.measured
        failing_joints = np.flatnonzero(per_joint > self.max_error_m)
        failing_tracks: set[str] = set()
        ids = self.weight_ids | self.rotation_ids
        if ids:
            for tid, e in self.meter.track_errors(reduced, track_ids=ids, values=values).items():
                limit = self.max_weight_error if self.kinds[tid] == Kind.WEIGHTS else self.max_rotation_deg
                if len(e) and float(e.max()) > limit:
                    failing_tracks.add(tid)
        self.seconds += time.perf_counter() - t0
        pos = float(per_joint.max(initial=0.0))
        self.per_joint[id(reduced)] = per_joint
        passed = not len(failing_joints) and not failing_tracks
        if passed and screened is None:
            self.passed[id(reduced)] = (reduced, values, worst, origin)
        return Check(passed, pos, failing_joints, failing_tracks)

    def report(self, reduced: Clip) -> ClipError:
        """The full error of ``reduced`` (reusing its evaluation if it passed a check)."""
        hit = self.passed.get(id(reduced))
        self.passed.clear()
        if hit is None or hit[0] is not reduced:
            values = self._values(reduced)
            worst, origin = self.meter.point_errors(reduced, values=values)
            return self.meter.summarize(reduced, worst, origin, self.meter.track_errors(reduced, values=values))
        _, values, worst, origin = hit
        return self.meter.summarize(reduced, worst, origin, self.meter.track_errors(reduced, values=values))
