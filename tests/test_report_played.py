"""Per-track local errors (deg, mm, scale, weight) are as the client plays the output: for a quantized glTF
output, the stored keys as three.js plays them (``track_errors: "as played"``), not the reduced float keys the
reduction measured. Checked independently: the written file is read back (kfusd's glTF reader dequantizes the
stored integers) and each track measured against the input at every original sample time."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from builders.report import write_bvh, write_glb

from kfusd.api import make_options
from kfusd.compress import CompressOptions, compress_file
from kfusd.convert import convert
from kfusd.interpolate import evaluate
from kfusd.io import open_document
from kfusd.io.three_playback import three_play
from kfusd.metric import track_error
from kfusd.model import Kind
from kfusd.report import build_report, played_keys

ROOT = Path(__file__).resolve().parents[1]
FACTOR = {Kind.ROTATION: 1.0, Kind.TRANSLATION: 1e3, Kind.SCALE: 1.0, Kind.WEIGHTS: 1.0}


@pytest.fixture(scope="module", params=["wave", "../shared/corpus/gltf/AnimatedMorphCube.glb"])
def run(request, tmp_path_factory):
    """A quantized compress of a rotation + translation glb (builders.report.write_glb) and of a morph cube."""
    folder = tmp_path_factory.mktemp("played")
    src = write_glb(folder / "wave.glb", keys=120)[0] if request.param == "wave" else ROOT / request.param
    if not src.is_file():
        pytest.skip(f"{src} not present")
    out = folder / src.name.replace(".glb", ".kf.glb")
    result = compress_file(src, out, CompressOptions())
    return src, out, result, build_report(result)


def _rows(report: dict) -> dict[str, dict]:
    return {t["id"]: t for a in report["animations"] for g in a["groups"] for t in g["tracks"]}


def test_per_track_errors_are_those_of_the_written_file(run) -> None:
    src, out, result, report = run
    anim = report["animations"][0]
    assert anim["track_errors"] == "as played" and anim["storage"] is not None
    original = open_document(src).animations.clips[0]
    written = {t.id: t for t in open_document(out).animations.clips[0].tracks}
    times = original.sample_times()
    meters = original.skeleton.error_meters_per_unit
    rows = _rows(report)
    differs = 0
    reduction = {te.track_id: te for te in result.clips[0].error.tracks}
    for t in original.tracks:
        e = track_error(t.kind, evaluate(t, times), evaluate(written[t.id], times), meters) * FACTOR[t.kind]
        row = rows[t.id]["error"]
        # kfusd's reader plays the stored keys as the spec says; three.js's slerp/lerp differ by float rounding
        assert row["max"] == pytest.approx(float(e.max()), rel=2e-3, abs=2e-6), t.id
        assert row["mean"] == pytest.approx(float(e.mean()), rel=2e-3, abs=2e-6), t.id
        differs += abs(row["max"] - reduction[t.id].max * FACTOR[t.kind]) > 1e-3 * row["max"] + 1e-9
    assert differs, "the quantization changes no track's error: the check is vacuous"
    for q in ("rotation_deg", "translation_mm", "weights"):
        if q in anim["error"]:
            kind = Kind(q.split("_")[0])
            assert anim["error"][q]["max"] == max(r["error"]["max"] for r in rows.values() if r["kind"] == kind.value)


def test_the_reports_player_is_three_play_track_by_track(run) -> None:
    """``played_keys`` plays tracks that share key times with one segment lookup (and lerps and steps as one block
    of columns): each track's values equal ``three_play`` of that track alone, bit for bit. Every quantized track
    gets a twin with the same key times and its keys reversed, so that every kind is played in a batch."""
    _, _, result, _ = run
    plan = result.clips[0].storage
    tracks = [t for t in result.clips[0].reduced.tracks if t.id in plan.tracks]
    twins = [dataclasses.replace(t, id=f"{t.id}#twin") for t in tracks]
    stored = dict(plan.tracks)
    for t, twin in zip(tracks, twins, strict=True):
        stored[twin.id] = dataclasses.replace(stored[t.id], played=stored[t.id].played[::-1])
    times = result.clips[0].original.sample_times()
    times = np.concatenate([[times[0] - 0.1], times, (times[1:] + times[:-1]) / 2, [times[-1] + 0.1]])
    played = played_keys(tracks + twins, stored, times)
    assert tracks and len(played) == 2 * len(tracks)
    for t in tracks + twins:
        q = stored[t.id]
        key_times = t.times if q.times is None else q.times
        np.testing.assert_array_equal(
            played[t.id], three_play(t.kind, t.interpolation, key_times, q.played[:, 0], times)
        )


def test_unquantized_outputs_report_the_reductions_figures_as_stored(tmp_path) -> None:
    src, _ = write_glb(tmp_path / "wave.glb", keys=120)
    result = compress_file(src, tmp_path / "float.glb", CompressOptions(quantize=False))
    report = build_report(result)
    assert report["animations"][0]["track_errors"] == "as stored"
    rows = _rows(report)
    for te in result.clips[0].error.tracks:
        assert rows[te.track_id]["error"]["max"] == pytest.approx(te.max * FACTOR[te.kind], rel=1e-5, abs=1e-9)


def test_a_conversion_to_gltf_reports_its_tracks_as_played(tmp_path) -> None:
    """BVH -> quantized glb: the plan holds the converted clip's tracks; they are matched back to the input's
    (joint name and kind) and measured as played. Checked against the written file and a plain (unthinned,
    float) ``kfusd convert`` of the input, both read back, track by track in glTF terms. A USD output: as stored."""
    src = write_bvh(tmp_path / "walk.bvh", frames=30)
    out, plain = tmp_path / "walk.glb", tmp_path / "plain.glb"
    result = compress_file(src, out, CompressOptions())
    anim = build_report(result)["animations"][0]
    assert anim["storage"] is not None and anim["track_errors"] == "as played"
    convert(src, plain)
    before, after = open_document(plain).animations.clips[0], open_document(out).animations.clips[0]
    written = {t.id: t for t in after.tracks}
    times = before.sample_times()
    names = dict(zip(before.skeleton.names, result.clips[0].original.skeleton.names, strict=False))
    rows = {(r["joint"], r["kind"]): r for r in _rows({"animations": [anim]}).values()}
    for t in before.tracks:
        e = track_error(t.kind, evaluate(t, times), evaluate(written[t.id], times)) * FACTOR[t.kind]
        row = rows[(names[before.skeleton.names[t.joint]], t.kind.value)]["error"]
        assert row["max"] == pytest.approx(float(e.max()), rel=2e-3, abs=2e-6), t.id
    usd = build_report(compress_file(src, tmp_path / "walk.usda", CompressOptions()))["animations"][0]
    assert usd["storage"] is None and usd["track_errors"] == "as stored"


def test_the_tolerance_is_judged_as_played(tmp_path) -> None:
    """--max-rotation bounds the reduction's rotation error, but the int16n rotation keys three.js plays add
    ~0.002 deg: within_tolerance and its warning judge the played figure (the report said within, 4e-5 deg)."""
    src, _ = write_glb(tmp_path / "wave.glb", keys=120)
    result = compress_file(src, tmp_path / "wave.kf.glb", make_options(max_rotation=0.002))
    report = build_report(result)
    anim = report["animations"][0]
    assert result.clips[0].error.rotation_max_deg <= 0.002 < anim["error"]["rotation_deg"]["max"]
    assert anim["within_tolerance"] is False and report["summary"]["within_tolerance"] is False
    (warning,) = [w for w in report["warnings"] if w["code"] == "over_tolerance"]
    assert "rotation" in warning["message"]
