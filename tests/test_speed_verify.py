"""Verification reuses what did not change (issue 17): a :class:`kfusd.reduce.verify.Verifier` kept across
attempts re-evaluates only the tracks whose keys changed since it last saw them, and gives exactly the outcome
of a fresh verifier that evaluates everything, on a rig without scale (the chain-bound screen) and one with
scale (every point measured)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kfusd.io import open_document
from kfusd.metric import ErrorMeter
from kfusd.model import Clip, Kind
from kfusd.reduce.verify import Verifier

ROOT = Path(__file__).resolve().parents[1]
FILES = [ROOT / "samples" / "cmu_131_01_short.bvh", ROOT / ".." / "shared" / "corpus" / "gltf" / "CesiumMan.glb"]


def _thinned(clip: Clip, step: int, joints: set[int] | None = None) -> Clip:
    """Every ``step``-th key of the rotation tracks of ``joints`` (all: None), every other key elsewhere."""
    out = []
    for t in clip.tracks:
        s = step if t.kind == Kind.ROTATION and (joints is None or t.joint in joints) else 2
        keep = np.unique(np.append(np.arange(0, len(t.times), s), len(t.times) - 1))
        out.append(t.subset(keep))
    return clip.with_tracks(out)


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_incremental_verification_equals_a_fresh_one(path: Path) -> None:
    clip = open_document(path).animations.clips[0]
    some = {t.joint for t in clip.tracks if t.kind == Kind.ROTATION}
    some = set(sorted(some)[::3])
    attempts = [
        _thinned(clip, 2),
        _thinned(clip, 6, some),
        _thinned(clip, 3),
        _thinned(clip, 6, some),
        _thinned(clip, 2),
    ]
    # a bound the first attempt meets and the coarser ones do not: both outcomes are compared
    meter = ErrorMeter(clip)
    bound = 1.5 * Verifier(meter, clip, 1.0, None, 1.0)(attempts[0]).position_max_m
    rotation = 1.5 * max(e.max for e in meter.measure(attempts[0]).tracks if e.kind == Kind.ROTATION)
    warm = Verifier(ErrorMeter(clip), clip, bound, rotation, 0.001)
    outcomes = set()
    for reduced in attempts:
        got = warm(reduced)
        fresh = Verifier(ErrorMeter(clip), clip, bound, rotation, 0.001)(reduced)
        assert got.passed == fresh.passed
        assert got.position_max_m == fresh.position_max_m
        assert np.array_equal(got.failing_joints, fresh.failing_joints)
        assert got.failing_tracks == fresh.failing_tracks
        outcomes.add(got.passed)
    assert outcomes == {True, False}
    assert warm.count == len(attempts)
    last = warm.report(attempts[-1])
    again = Verifier(ErrorMeter(clip), clip, bound, rotation, 0.001).report(attempts[-1])
    assert last.position_max_m == again.position_max_m
    assert [(t.track_id, t.max, t.mean) for t in last.tracks] == [(t.track_id, t.max, t.mean) for t in again.tracks]
