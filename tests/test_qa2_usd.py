"""QA (session 7): USD pipeline cases (FINDINGS.md, Q-numbers; docs/qa.md, "Session 7").

Stages from bench/qa2_usd.py (a 6-joint chain skinning a ribbon mesh, built with usd-core). Each defect's test is
marked ``xfail(strict=True)``: it passes CI while the defect stands and fails once it is fixed.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import pytest

import kfusd
from kfusd.errors import KfusdError

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "bench"))

import qa2_usd  # noqa: E402


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.xfail(
    strict=True,
    reason="Q6: compressing a shot that sublayers base.usda writes the thinned copy base.kf.usda beside it, "
    "silently replacing the output of an earlier `kfusd compress base.usda` (its report still describes the old "
    "file: 420 keys at 0.695 mm; the file now holds the shot's 30 keys, 478 mm from base.usda), and the summary "
    "says 'wrote', not 'replaced'",
)
def test_a_shot_does_not_silently_replace_an_earlier_output_of_its_sublayer(tmp_path: Path) -> None:
    base = qa2_usd.build(tmp_path / "base.usda", "plain", frames=21)
    (tmp_path / "shot.usda").write_text("#usda 1.0\n(\n    subLayers = [@./base.usda@]\n)\n")
    kfusd.compress_asset(base, report=False)
    earlier = tmp_path / "base.kf.usda"
    before = digest(earlier)
    try:
        kfusd.compress_asset(tmp_path / "shot.usda", tmp_path / "shot5.usda", report=False, max_error="5mm")
    except KfusdError:
        return  # refusing is a fix too
    assert digest(earlier) == before, "base.kf.usda (an earlier run's output) was replaced by the shot's copy"
