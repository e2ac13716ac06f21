"""The report lists at most :data:`kfusd.report.GROUPS_LISTED` key-sharing groups (qa D6): glTF exporters give each
channel its own sampler, so each channel is a group. The listed groups are the worst, in their order;
``groups_omitted`` counts the others; the animation's totals and maxima still cover every group; ``storage.channels``
then lists only the listed groups' tracks. One 12-channel rig, reported once uncapped and once with a cap of 4.
"""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from builders.gltf import one_sampler_per_channel

import kfusd.report
from kfusd.compress import CompressOptions, compress_file
from kfusd.report import build_report, dumps, refresh_files

CHANNELS = 12
CAP = 4
SCHEMA = Path(__file__).resolve().parents[1] / "schemas" / "report.schema.json"


def _rig(path: Path) -> Path:
    """12 translation channels, each with its own sampler; the amplitude (and so the error) differs per channel."""
    return one_sampler_per_channel(path, [0.02 * (1 + (7 * i) % CHANNELS) for i in range(CHANNELS)], 40, 9.0)


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict]:
    """(uncapped, capped) report of one compress run of the rig."""
    tmp = tmp_path_factory.mktemp("caps")
    result = compress_file(_rig(tmp / "many.glb"), tmp / "many.kf.glb", CompressOptions(max_error_m=0.002))
    full = json.loads(dumps(refresh_files(build_report(result), result)))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(kfusd.report, "GROUPS_LISTED", CAP)
        mp.setattr(kfusd.report, "TRACKS_LISTED", CAP)
        capped = json.loads(dumps(refresh_files(build_report(result), result)))
    return full, capped


def test_groups_listed_are_the_worst_in_their_order(reports: tuple[dict, dict]) -> None:
    full, capped = (r["animations"][0] for r in reports)
    assert len(full["groups"]) == CHANNELS and full["groups_omitted"] == 0

    def worst(g: dict) -> float:
        return g["error"]["translation_mm"]["max"]

    order = [g["group"] for g in full["groups"]]
    worst_first = sorted(full["groups"], key=lambda g: (-worst(g), order.index(g["group"])))
    expected = {g["group"] for g in worst_first[:CAP]}
    assert len({worst(g) for g in full["groups"]}) > CAP  # the cap has a choice to make
    assert capped["groups"] == [g for g in full["groups"] if g["group"] in expected]
    assert capped["groups_omitted"] == CHANNELS - CAP
    for key in ("groups_count", "tracks", "keys_before", "keys_after", "error", "channels"):
        assert capped[key] == full[key], key


def test_storage_lists_the_listed_groups_tracks(reports: tuple[dict, dict]) -> None:
    full, capped = (r["animations"][0] for r in reports)
    listed = {t["id"] for g in capped["groups"] for t in g["tracks"]}
    assert {c["track"] for c in capped["storage"]["channels"]} == listed
    assert capped["storage"]["channels_omitted"] == CHANNELS - CAP
    assert capped["storage"]["by_storage"] == full["storage"]["by_storage"]


def test_capped_and_uncapped_reports_match_the_schema(reports: tuple[dict, dict]) -> None:
    schema = json.loads(SCHEMA.read_text())
    validator = jsonschema.Draft202012Validator(schema, format_checker=jsonschema.FormatChecker())
    for report in reports:
        errors = [f"{list(e.path)}: {e.message[:200]}" for e in validator.iter_errors(report)]
        assert not errors, errors[:3]
