"""The report's size: a key-sharing group lists at most :data:`kfusd.report.TRACKS_LISTED` tracks (its worst),
counts the others in ``tracks_omitted``, and every total and maximum still covers all tracks (a glb with 20,000
channels on one sampler wrote a 14 MB report; ``bench/report_size.py`` measures it). The cap is lowered here so
that a 13-joint USD shot (each channel one group of 13 tracks) shows it; the default is checked against the
schema."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from builders.gltf import rotation_rig
from builders.usd import author_animation, author_skeleton, new_stage
from pxr import UsdSkel

from kfusd import report as kreport
from kfusd.compress import CompressOptions, compress_file
from kfusd.report import TRACKS_LISTED, build_report, dumps, format_report

SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "report.schema.json"
JOINTS = ["root"] + [f"root/j{i}" for i in range(12)]
LISTED = 5


@pytest.fixture(scope="module")
def schema() -> dict:
    return json.loads(SCHEMA_PATH.read_text())


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    """A dry run on a 13-joint shot (distinct curves per joint: distinct track errors)."""
    path = tmp_path_factory.mktemp("size") / "wide.usda"
    stage = new_stage(path)
    UsdSkel.Root.Define(stage, "/Char")
    author_skeleton(stage, "/Char/Skel", JOINTS, "/Char/Skel/Anim")
    author_animation(stage, "/Char/Skel/Anim", JOINTS, range(40))
    stage.GetRootLayer().Save()
    return compress_file(path, path.with_name("wide.kf.usda"), CompressOptions(), dry_run=True)


@pytest.fixture(scope="module")
def reports(result) -> tuple[dict, dict]:
    """(the report listing every track, the report listing LISTED per group), after a JSON round trip."""
    full = json.loads(dumps(build_report(result)))
    saved = kreport.TRACKS_LISTED
    kreport.TRACKS_LISTED = LISTED
    try:
        capped = json.loads(dumps(build_report(result)))
    finally:
        kreport.TRACKS_LISTED = saved
    return full, capped


def test_the_default_cap_is_the_schemas(schema) -> None:
    group = schema["$defs"]["group"]
    assert TRACKS_LISTED == 1000 == group["properties"]["tracks"]["maxItems"]
    assert "tracks_omitted" in group["required"]


def test_a_group_lists_its_worst_tracks_and_counts_the_others(reports, schema) -> None:
    full, capped = reports
    validator = jsonschema.Draft202012Validator(schema)
    assert not list(validator.iter_errors(full)) and not list(validator.iter_errors(capped))
    groups = capped["animations"][0]["groups"]
    assert len(groups) == 3
    for whole, group in zip(full["animations"][0]["groups"], groups, strict=True):
        assert whole["tracks_count"] == group["tracks_count"] == len(JOINTS)
        assert whole["tracks_omitted"] == 0 and len(whole["tracks"]) == len(JOINTS)
        assert len(group["tracks"]) == LISTED and group["tracks_omitted"] == len(JOINTS) - LISTED
        by_error = sorted(whole["tracks"], key=lambda t: -t["error"]["max"])
        assert {t["id"] for t in group["tracks"]} == {t["id"] for t in by_error[:LISTED]}
        assert min(t["error"]["max"] for t in group["tracks"]) >= by_error[LISTED]["error"]["max"]
        order = [t["id"] for t in whole["tracks"]]
        assert [t["id"] for t in group["tracks"]] == [i for i in order if i in {t["id"] for t in group["tracks"]}]
        assert group["tracks"] == [t for t in whole["tracks"] if t["id"] in {u["id"] for u in group["tracks"]}]


def test_totals_and_maxima_cover_every_track(reports) -> None:
    """Everything but the listing is the same whether 5 or all tracks are listed: keys, errors, channels,
    joints, summary; and the printed tables (the channels table counts every track)."""
    full, capped = reports

    def without_listing(report: dict) -> dict:
        out = copy.deepcopy(report)
        for a in out["animations"]:
            for g in a["groups"]:
                del g["tracks"], g["tracks_omitted"]
        return out

    assert without_listing(full) == without_listing(capped)
    anim = capped["animations"][0]
    assert sum(c["tracks"] for c in anim["channels"]) == anim["tracks"] == 3 * len(JOINTS)
    assert sum(c["keys_before"] for c in anim["channels"]) == anim["keys_before"]
    assert sum(c["keys_after"] for c in anim["channels"]) == anim["keys_after"]
    assert format_report(full) == format_report(capped)
    assert re.search(rf"rotation LINEAR +{len(JOINTS)} ", format_report(capped)), format_report(capped)


def test_joints_and_storage_channels_are_capped_too(result, tmp_path) -> None:
    """``joints_error`` lists the JOINTS_LISTED worst joints (``joints_omitted``); a glTF ``storage`` block beyond
    TRACKS_LISTED channels lists those of the listed tracks, ``by_storage`` counting every one."""
    full = build_report(result)
    saved = kreport.JOINTS_LISTED
    kreport.JOINTS_LISTED = LISTED
    try:
        capped = build_report(result)
    finally:
        kreport.JOINTS_LISTED = saved
    whole, anim = full["animations"][0], capped["animations"][0]
    assert len(anim["joints_error"]) == LISTED and anim["joints_omitted"] == len(JOINTS) - LISTED
    worst = sorted(whole["joints_error"], key=lambda j: -j["max_mm"])[:LISTED]
    assert sorted(j["joint"] for j in anim["joints_error"]) == sorted(j["joint"] for j in worst)
    assert anim["error"] == whole["error"]
    assert f"{LISTED} of {len(JOINTS)}" in format_report(json.loads(dumps(capped)))

    glb = _shared_sampler_glb(tmp_path / "shared.glb", channels=6)
    web = compress_file(glb, tmp_path / "shared.kf.glb", CompressOptions())
    saved = kreport.TRACKS_LISTED
    kreport.TRACKS_LISTED = 2
    try:
        anim = build_report(web)["animations"][0]
    finally:
        kreport.TRACKS_LISTED = saved
    storage, (group,) = anim["storage"], anim["groups"]
    assert group["tracks_count"] == 6 and group["tracks_omitted"] == 4
    assert sum(storage["by_storage"].values()) == 6 and storage["channels_omitted"] == 4
    assert [c["track"] for c in storage["channels"]] == [t["id"] for t in group["tracks"]]


def _shared_sampler_glb(path: Path, channels: int, frames: int = 30) -> Path:
    """``channels`` sibling nodes rotated by one sampler (one key-sharing group of ``channels`` tracks)."""
    names = ["root"] + [f"j{i}" for i in range(channels)]
    angles = 0.3 * np.sin(np.arange(frames) * 0.7)
    rig = rotation_rig(
        names,
        [-1] + [0] * channels,
        [(angles, list(range(1, channels + 1)))],
        offsets=[0.0] + [0.1] * channels,
        animation="shared",
    )
    return rig.write(path)
