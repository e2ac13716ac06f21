"""The sidecar report: real compress runs of BVH, USD and glTF inputs with both methods, validated against
schemas/report.schema.json; units, sizes, warnings; the printed tables of ``kfusd report``."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from builders.report import referenced_shot, short_bvh, write_bvh, write_glb
from builders.usd import JOINTS, author_animation, author_skeleton, character, new_stage

from kfusd.compress import CompressOptions, compress_file
from kfusd.errors import InputError
from kfusd.model import Kind
from kfusd.report import (
    REPORT_VERSION,
    _track_errors,
    build_report,
    default_report_path,
    dumps,
    format_report,
    format_report_file,
    max_position_error_m,
    summary_lines,
    write_report,
)

SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "report.schema.json"
BOUNDED = CompressOptions()
PAPER = CompressOptions(method="paper")


@pytest.fixture(scope="module")
def validator() -> jsonschema.Draft202012Validator:
    schema = json.loads(SCHEMA_PATH.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema, format_checker=jsonschema.FormatChecker())


def valid(validator: jsonschema.Draft202012Validator, report: dict) -> dict:
    """The report after a JSON round trip (what a hook reads), asserted valid."""
    data = json.loads(dumps(report))
    errors = sorted(validator.iter_errors(data), key=lambda e: list(e.path))
    assert not errors, "\n".join(f"{list(e.path)}: {e.message[:300]}" for e in errors[:5])
    return data


def tracks_of(report: dict) -> list[dict]:
    return [t for a in report["animations"] for g in a["groups"] for t in g["tracks"]]


# --------------------------------------------------------------------------------------------- real runs


def test_bvh_bounded_to_usd_report_is_valid_and_within_the_bound(tmp_path: Path, validator) -> None:
    src = write_bvh(tmp_path / "walk.bvh", frames=90)
    result = compress_file(src, tmp_path / "walk.usda", BOUNDED)
    data = valid(validator, build_report(result))
    assert data["input"]["format"] == "bvh" and data["output"]["format"] == "usd"
    assert data["options"]["bvh_units"] == "auto"
    assert data["input"]["animation_bytes"] == {
        "bytes": len(src.read_text().split("MOTION", 1)[1]) + len("MOTION"),
        "method": "BVH MOTION section",
        "estimate": False,
    }
    assert data["output"]["animation_bytes"]["estimate"] is True
    anim = data["animations"][0]
    assert anim["within_tolerance"] is True and data["summary"]["within_tolerance"] is True
    assert anim["error"]["position_mm"]["max"] <= 1.0 + 1e-6
    assert anim["keys_after"] < anim["keys_before"] == sum(t.keys for t in result.clips[0].original.tracks)
    assert anim["paper"] is None


def test_bvh_paper_report_has_tables_1_2_with_the_average_row(tmp_path: Path, validator) -> None:
    src = write_bvh(tmp_path / "walk.bvh", frames=90)
    result = compress_file(src, tmp_path / "walk.glb", PAPER)
    data = valid(validator, build_report(result))
    paper = data["animations"][0]["paper"]
    rows = paper["rows"]
    rotations = [t for t in result.clips[0].original.tracks if t.kind == Kind.ROTATION]
    assert [r["name"] for r in rows] == ["Hips", "Spine", "Head"] and len(rows) == len(rotations)
    for r in rows:
        assert r["F"] == 90 and r["Del"] <= r["Lap"] <= r["F"]
        assert r["ratio"] == pytest.approx((r["F"] - r["Del"]) / r["F"], abs=1e-5)
        assert r["order"] == "ZYX"  # the BVH channel order
    avg = paper["average"]
    assert avg["name"] == "Average"
    assert avg["Lap"] == pytest.approx(np.mean([r["Lap"] for r in rows]), rel=1e-5)
    assert avg["ratio"] == pytest.approx((avg["F"] - avg["Del"]) / avg["F"], abs=1e-5)
    assert data["animations"][0]["within_tolerance"] is None  # the paper method promises no bound
    assert data["output"]["animation_bytes"]["estimate"] is False


@pytest.mark.corpus
@pytest.mark.parametrize("method", ["bounded", "paper"])
def test_cmu_clip_reports_are_valid(corpus: Path, tmp_path: Path, validator, method: str) -> None:
    src = short_bvh(corpus / "bvh" / "cmu_131_01.bvh", tmp_path / "cmu_short.bvh", frames=240)
    result = compress_file(src, tmp_path / "cmu.glb", CompressOptions(method=method))
    data = valid(validator, build_report(result))
    anim = data["animations"][0]
    assert anim["joints"] == 38 and anim["frame_rate"] == pytest.approx(120.0, rel=1e-4)
    assert (anim["paper"] is not None) == (method == "paper")
    if method == "paper":
        assert len(anim["paper"]["rows"]) == 31 and anim["paper"]["average"]["F"] == 240
    assert data["output"]["bytes"] == (tmp_path / "cmu.glb").stat().st_size
    assert [w["code"] for w in data["warnings"]][:1] == ["note"]  # the BVH units guess


@pytest.mark.parametrize("method", ["bounded", "paper"])
def test_usd_report_counts_referenced_layers_and_their_copies(tmp_path: Path, validator, method: str) -> None:
    shot = referenced_shot(tmp_path)
    result = compress_file(shot, None, CompressOptions(method=method))
    data = valid(validator, build_report(result))
    in_files = {Path(f["path"]).name: f["bytes"] for f in data["input"]["files"]}
    out_files = {Path(f["path"]).name: f["bytes"] for f in data["output"]["files"]}
    assert in_files == {n: (tmp_path / n).stat().st_size for n in ("shot.usda", "anim.usda")}
    assert out_files == {n: (tmp_path / n).stat().st_size for n in ("shot.kf.usda", "shot.kf.anim.usda")}
    assert data["input"]["bytes"] == sum(in_files.values()) and data["output"]["bytes"] == sum(out_files.values())
    ab_in, ab_out = data["input"]["animation_bytes"], data["output"]["animation_bytes"]
    assert ab_in["estimate"] and ab_out["estimate"] and ab_out["bytes"] < ab_in["bytes"]
    # the estimate: per attribute, 8-byte time codes + joints x components x component bytes per time
    n, j = 30, len(JOINTS)
    assert ab_in["bytes"] == 3 * 8 * n + n * j * (4 * 4 + 3 * 4 + 3 * 2)
    groups = data["animations"][0]["groups"]
    assert [g["kind"] for g in groups] == ["rotation", "translation", "scale"]
    assert all(g["tracks_count"] == j and g["key_times_before"] == n for g in groups)
    assert all(g["keys_before"] == n * j and g["keys_after"] == g["key_times_after"] * j for g in groups)


@pytest.mark.corpus
@pytest.mark.parametrize("method", ["bounded", "paper"])
def test_usdz_corpus_report_is_valid(corpus: Path, tmp_path: Path, validator, method: str) -> None:
    result = compress_file(corpus / "usd" / "RiggedSimple.usdz", tmp_path / "out.usdz", CompressOptions(method=method))
    data = valid(validator, build_report(result))
    assert data["input"]["format"] == "usd" and data["output"]["files"][0]["path"].endswith("out.usdz")
    storages = {t["kind"]: t["storage"] for t in tracks_of(data)}
    assert storages["scale"] == "float16"


@pytest.mark.parametrize("method", ["bounded", "paper"])
def test_glb_report_animation_bytes_and_units(tmp_path: Path, validator, method: str) -> None:
    src, anim_bytes = write_glb(tmp_path / "wave.glb", keys=40)
    result = compress_file(src, None, CompressOptions(method=method))
    data = valid(validator, build_report(result))
    by_kind = data["input"]["animation_bytes"].pop(
        "by_kind"
    )  # times and outputs by channel path, adding up to the total
    assert data["input"]["animation_bytes"] == {
        "bytes": anim_bytes,
        "method": "glTF accessors of animation samplers, packed, each counted once",
        "estimate": False,
    }
    assert sum(by_kind.values()) == anim_bytes and by_kind["times"] > 0
    out = data["output"]
    assert out["path"].endswith("wave.kf.glb") and out["bytes"] == (tmp_path / "wave.kf.glb").stat().st_size
    assert out["animation_bytes"]["bytes"] < anim_bytes
    # units: mm and degrees from kfusd.metric's metres and degrees
    err = result.clips[0].error
    anim = data["animations"][0]
    assert anim["error"]["position_mm"]["max"] == pytest.approx(err.position_max_m * 1e3, rel=1e-5, abs=1e-9)
    assert anim["error"]["position_mm"]["joint"] == err.position_max_joint
    assert max_position_error_m(data) == pytest.approx(err.position_max_m, rel=1e-5, abs=1e-12)
    by_id = {t["id"]: t for t in tracks_of(data)}
    played, measured = _track_errors(result.clips[0])  # quantized keys as three.js plays them (test_report_played)
    assert measured == anim["track_errors"] == ("as played" if method == "bounded" else "as stored")
    for te in played:
        row = by_id[te.track_id]["error"]
        factor = 1e3 if te.kind == Kind.TRANSLATION else 1.0
        assert row["unit"] == {"rotation": "deg", "translation": "mm"}[te.kind.value]
        assert row["max"] == pytest.approx(te.max * factor, rel=1e-5, abs=1e-9)
        assert row["time_s"] == pytest.approx(te.time_of_max, abs=1e-6)
    assert anim["error"]["translation_mm"]["track"] == "anim0/ch1"


@pytest.mark.corpus
@pytest.mark.parametrize("method", ["bounded", "paper"])
def test_quantized_gltf_with_bin_counts_both_files(corpus: Path, tmp_path: Path, validator, method: str) -> None:
    src = corpus / "gltf" / "AnimatedMorphCube_Quantized" / "AnimatedMorphCube.gltf"
    result = compress_file(src, tmp_path / "cube.gltf", CompressOptions(method=method))
    data = valid(validator, build_report(result))
    assert [Path(f["path"]).name for f in data["input"]["files"]] == ["AnimatedMorphCube.gltf", "AnimatedMorphCube.bin"]
    names = [Path(f["path"]).name for f in data["output"]["files"]]
    assert names == ["cube.gltf", "cube.bin"]
    assert data["output"]["bytes"] == sum((tmp_path / n).stat().st_size for n in names)
    anim = data["animations"][0]
    assert anim["error"]["position_mm"] is not None  # a node forest: the mesh node is a joint
    assert "weights" in anim["error"] and anim["groups"][0]["tracks"][0]["error"]["unit"] == "weight"
    assert anim["groups"][0]["tracks"][0]["storage"] == "uint8n"


def test_dry_run_report_has_no_output_bytes(tmp_path: Path, validator) -> None:
    src = character(tmp_path / "char.usda")
    result = compress_file(src, None, BOUNDED, dry_run=True)
    data = valid(validator, build_report(result, config=tmp_path / "kfusd.toml"))
    assert data["output"]["written"] is False and data["output"]["bytes"] is None
    assert data["output"]["files"] == [] and data["output"]["animation_bytes"] is None
    assert data["config"] == str(tmp_path / "kfusd.toml")
    assert not (tmp_path / "char.kf.usda").exists()
    assert default_report_path(result) == tmp_path / "char.kf.report.json"


# --------------------------------------------------------------------------------------------- structure


def test_each_track_error_appears_once_and_aggregates_are_the_worst_track(tmp_path: Path, validator) -> None:
    result = compress_file(character(tmp_path / "char.usda", n_times=40), None, BOUNDED)
    data = valid(validator, build_report(result))
    anim = data["animations"][0]
    text = json.dumps(anim)
    for t in tracks_of(data):
        assert text.count(json.dumps(t["id"])) == 1 + sum(
            1 for q in anim["error"].values() if isinstance(q, dict) and q.get("track") == t["id"]
        ) + sum(1 for g in anim["groups"] for q in g["error"].values() if q.get("track") == t["id"])
    for group in anim["groups"]:
        ((quantity, stat),) = group["error"].items()
        worst = max(group["tracks"], key=lambda t: t["error"]["max"])
        assert stat["max"] == worst["error"]["max"] and stat["track"] == worst["id"]
        assert anim["error"][quantity]["max"] >= stat["max"]
    assert len(anim["joints_error"]) == len(JOINTS)
    assert max(j["max_mm"] for j in anim["joints_error"]) == anim["error"]["position_mm"]["max"]


def test_single_key_track_is_warned_about(tmp_path: Path, validator) -> None:
    from pxr import Gf, UsdSkel, Vt

    stage = new_stage(tmp_path / "one.usda")
    UsdSkel.Root.Define(stage, "/Char")
    author_skeleton(stage, "/Char/Skel", JOINTS, "/Char/Skel/Anim")
    anim = author_animation(stage, "/Char/Skel/Anim", JOINTS, range(1, 25), channels=("rotations",))
    anim.GetTranslationsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0, 1, 0)] * len(JOINTS)), 1.0)
    stage.GetRootLayer().Save()
    result = compress_file(tmp_path / "one.usda", None, BOUNDED)
    data = valid(validator, build_report(result))
    single = [w for w in data["warnings"] if w["code"] == "single_key"]
    assert len(single) == 1 and single[0]["animation"] == "/Char/Skel/Anim"
    assert single[0]["tracks"] == [f"/Char/Skel/Anim.translations:{j}" for j in JOINTS]
    assert any("single key" in line for line in summary_lines(result, data))


def test_invalid_reports_fail_the_schema(tmp_path: Path, validator) -> None:
    src, _ = write_glb(tmp_path / "wave.glb")
    good = valid(validator, build_report(compress_file(src, None, PAPER)))

    def broken(change) -> dict:
        r = copy.deepcopy(good)
        change(r)
        return r

    cases = {
        "missing keys_after": broken(lambda r: r.pop("keys_after")),
        "mistyped max (string)": broken(lambda r: r["animations"][0]["error"]["position_mm"].update(max="0.1")),
        "negative keys": broken(lambda r: r["animations"][0]["groups"][0]["tracks"][0].update(keys_after=-1)),
        "unknown field": broken(lambda r: r["animations"][0].update(errors_m=1.0)),
        "wrong version": broken(lambda r: r.update(report_version=1)),
        "unknown kind": broken(lambda r: r["animations"][0]["groups"][0]["tracks"][0].update(kind="skew")),
        "unit missing": broken(lambda r: r["animations"][0]["groups"][0]["tracks"][0]["error"].pop("unit")),
        "warning without code": broken(lambda r: r["warnings"].append({"message": "x"})),
        "input bytes null": broken(lambda r: r["input"].update(bytes=None)),
    }
    for what, report in cases.items():
        assert not validator.is_valid(report), what


# --------------------------------------------------------------------------------------------- text


def test_summary_is_one_line_per_file_and_per_animation(tmp_path: Path) -> None:
    src, _ = write_glb(tmp_path / "wave.glb")
    result = compress_file(src, None, BOUNDED)
    report = build_report(result)
    lines = summary_lines(result, report)
    assert len(lines) == 4
    assert lines[0].startswith(f"{src} -> {tmp_path / 'wave.kf.glb'}: keys 80 -> ")
    # a glTF output: its animation bytes by kind, gzip -9 sizes and the storage chosen
    assert lines[1].startswith("  animation ") and "gzip -9" in lines[1] and "stored as" in lines[1]
    assert lines[2].startswith("  bound ")  # the bound in use and where it came from
    pos = report["animations"][0]["error"]["position_mm"]
    assert lines[3].startswith("  wave: 80 -> ") and f"at {pos['joint']} t={pos['time_s']:.3f}s" in lines[3]
    assert summary_lines(result) == lines  # builds the report itself when not given


def test_kfusd_report_prints_tables_and_the_paper_table(tmp_path: Path) -> None:
    from kfusd.paper import format_table

    src = write_bvh(tmp_path / "walk.bvh", frames=90)
    result = compress_file(src, None, PAPER, dry_run=True)
    path = tmp_path / "walk.report.json"
    write_report(build_report(result), path)
    text = format_report_file(path)
    assert text == format_report(json.loads(path.read_text()))
    # the paper's table, formatted exactly as kfusd.paper formats the run's own table
    for line in format_table(result.clips[0].paper.table).splitlines():
        assert "  " + line in text.splitlines()
    for needle in ("input    ", "options  method paper, threshold 0.13", "worst joints", "world position", "Average"):
        assert needle in text
    worst = max(result.clips[0].error.joints, key=lambda j: j.max_m)
    assert any(line.strip().startswith(worst.joint) for line in text.splitlines())


def test_kfusd_report_refuses_what_is_not_a_report(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    for content, problem in [
        ("{not json", "not a JSON file"),
        ('{"a": 1}', "not a kfusd report"),
        (json.dumps({"report_version": REPORT_VERSION + 1}), "report version"),
        (json.dumps({"report_version": REPORT_VERSION, "input": {}}), "malformed kfusd report"),
    ]:
        bad.write_text(content)
        with pytest.raises(InputError) as e:
            format_report_file(bad)
        assert problem in e.value.problem and "\n" not in e.value.one_line()
    with pytest.raises(InputError, match="no such file"):
        format_report_file(tmp_path / "missing.json")
