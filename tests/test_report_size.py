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
import pytest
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
