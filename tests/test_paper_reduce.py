"""Paper method on whole clips: reduce_paper's reduced clip, key-sharing groups, table, errors; CMU calibration."""

from __future__ import annotations

import numpy as np
import pytest

from kfusd import quat
from kfusd.io.bvh import read_bvh
from kfusd.model import Clip, Joint, Kind, Skeleton, Track
from kfusd.paper import format_table, reduce_paper
from kfusd.paper.ratio import target_count
from kfusd.paper.statistics import average_row


def make_clip(n: int = 60) -> Clip:
    t = np.arange(n) / 30.0
    skel = Skeleton([Joint("root", -1), Joint("spine", 0), Joint("arm", 1), Joint("leg", 0)])

    def rot(a: float, b: float, c: float, order: str, f: float = 1.0) -> np.ndarray:
        ang = np.stack([a * np.sin(2.0 * f * t), b * np.sin(3.1 * f * t + 1), c * np.cos(1.3 * f * t)], axis=1)
        return quat.from_euler(np.radians(ang), order)

    return Clip(
        "made",
        skel,
        [
            Track("root/t", 0, Kind.TRANSLATION, t, np.stack([t * 2, np.sin(4 * t), 0 * t], axis=1)),
            Track("root/r", 0, Kind.ROTATION, t, rot(40, 10, 25, "ZYX"), euler_order="ZYX"),
            Track("spine/r", 1, Kind.ROTATION, t, rot(20, 30, 5, "YXZ"), group="skel"),
            Track("arm/r", 2, Kind.ROTATION, t, rot(70, 45, 60, "YXZ", 1.7), group="skel"),
            Track("leg/r", 3, Kind.ROTATION, t, rot(5, 50, 15, "YXZ")),
            Track("face/w", -1, Kind.WEIGHTS, t, np.stack([np.clip(np.sin(5 * t), 0, 1), t / t[-1]], axis=1)),
        ],
        frame_rate=30.0,
    )


def test_reduced_clip_is_a_subset_of_the_original_keys():
    clip = make_clip()
    res = reduce_paper(clip)
    assert [t.id for t in res.clip.tracks] == [t.id for t in clip.tracks]
    assert res.clip.keys < clip.keys
    for orig, red in zip(clip.tracks, res.clip.tracks, strict=True):
        idx = np.flatnonzero(np.isin(orig.times, red.times))
        assert len(idx) == red.keys < orig.keys
        assert np.array_equal(orig.values[idx], red.values)
        assert red.times[0] == orig.times[0] and red.times[-1] == orig.times[-1]
        assert red.group == orig.group and red.kind == orig.kind


def test_key_sharing_group_gets_the_union():
    res = reduce_paper(make_clip())
    by_id = {t.track_id: t for t in res.tracks}
    spine, arm = by_id["spine/r"], by_id["arm/r"]
    assert not np.array_equal(spine.kept, arm.kept)  # the members chose differently...
    assert np.array_equal(spine.clip_keys, arm.clip_keys)  # ...and share the union
    assert np.array_equal(spine.clip_keys, np.union1d(spine.kept, arm.kept))
    assert np.array_equal(res.clip.track("spine/r").times, res.clip.track("arm/r").times)
    leg = by_id["leg/r"]
    assert np.array_equal(leg.clip_keys, leg.kept)


def test_table_orders_and_errors():
    clip = make_clip()
    res = reduce_paper(clip)
    names = [r.name for r in res.table.rows]
    assert names == ["root", "spine", "arm", "leg"]  # rotation tracks only, clip order
    assert res.table.average == average_row(res.table.rows)
    by_id = {t.track_id: t for t in res.tracks}
    assert by_id["root/r"].order == "ZYX" and by_id["leg/r"].order == "YXZ"
    assert by_id["root/t"].labels == ("X", "Y", "Z") and by_id["face/w"].labels == ("w0", "w1")
    for row in res.table.rows:
        assert row.frames == 60 and row.kept <= row.lap <= 60 and max(row.axes) <= row.lap
    errs = res.reconstruction_error_deg
    assert set(errs) == set(names)
    for mx, mean in errs.values():
        assert 0.0 < mean < mx < 45.0
    text = format_table(res.table, title="made")
    assert text.splitlines()[0] == "made" and text.splitlines()[-1].startswith("Average")
    assert res.to_dict()["table"]["average"]["Del"] == pytest.approx(res.table.average.kept)


def test_keep_is_exact_per_track():
    res = reduce_paper(make_clip(), keep=0.4)
    for t in res.tracks:
        assert len(t.kept) == target_count(60, 0.4) == 24
    leg = res.clip.track("leg/r")
    assert leg.keys == 24


def test_translation_and_weights_are_reduced_on_their_component_curves():
    res = reduce_paper(make_clip())
    by_id = {t.track_id: t for t in res.tracks}
    for tid in ("root/t", "face/w"):
        t = by_id[tid]
        assert 2 < len(t.kept) < 60
        assert len(t.extraction.characteristic) == (3 if tid == "root/t" else 2)


@pytest.mark.corpus
def test_cmu_windows_land_in_the_papers_ranges(corpus):
    """30 fps windows of 51 frames from CMU 131_03 (the calibration of the threshold reading, in small)."""
    clip = read_bvh(corpus / "bvh" / "cmu_131_03.bvh").clips[0]
    n = clip.tracks[0].keys
    c30 = clip.with_tracks([t.subset(np.arange(1, n, 4)) for t in clip.tracks])
    rows = []
    for start in (0, 51, 102):
        window = c30.with_tracks([t.subset(np.arange(start, start + 51)) for t in c30.tracks])
        res = reduce_paper(window)
        for t in res.tracks:
            if t.kind == Kind.ROTATION and any(s.amplitude_width > 0 for s in t.extraction.segmentations):
                assert t.order == "ZYX" or t.order == "ZXY"
                rows.append(t.row)
    avg = average_row(rows)
    assert len(rows) >= 60
    assert all(0.25 <= a / avg.frames <= 0.5 for a in avg.axes)  # Tables 1-2: 37-44% per axis
    assert 0.5 <= avg.lap / avg.frames <= 0.8  # 71-73%
    assert 0.55 <= avg.kept / avg.lap <= 0.85  # 0.66-0.73
    assert 0.35 <= avg.ratio <= 0.65  # 47.6%, 50.9%
