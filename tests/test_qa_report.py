"""QA: the report's listing caps on a glTF whose channels each have their own sampler (docs/qa.md, D6).

kfusd caps ``groups[].tracks`` (:data:`kfusd.report.TRACKS_LISTED`) and ``joints_error``
(:data:`kfusd.report.JOINTS_LISTED`), because a glb with 20,000 channels on one sampler wrote a 14 MB report. But
glTF exporters give each channel its own sampler, so each channel is its own key-sharing group, and neither
``groups`` nor ``storage.channels`` is capped: 1,100 two-key translation channels wrote a 1.36 MB report (1,100
groups, 1,100 storage rows), 20,000 would write about 25 MB. Here every ``*_LISTED`` cap of kfusd.report is set to
5 on a 12-channel rig, so the test runs in a second.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from builders.gltf import one_sampler_per_channel

import kfusd
import kfusd.report

CHANNELS = 12
CAP = 5


def test_every_listing_of_the_report_is_capped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for name in dir(kfusd.report):
        if name.endswith("_LISTED") and isinstance(getattr(kfusd.report, name), int):
            monkeypatch.setattr(kfusd.report, name, CAP)
    src = one_sampler_per_channel(tmp_path / "many.glb", [0.2] * CHANNELS, 8, 3.0)
    report = kfusd.compress_asset(src, tmp_path / "many.kf.glb", report=False)
    anim = report.data["animations"][0]
    listings = {
        "groups": anim["groups"],
        "joints_error": anim["joints_error"],
        "storage.channels": anim["storage"]["channels"],
    }
    too_long = {k: len(v) for k, v in listings.items() if len(v) > CAP}
    assert not too_long, f"listings longer than the cap {CAP}: {too_long} (of {CHANNELS} channels)"
