"""QA (session 7): USD pipeline cases (FINDINGS.md, Q-numbers; docs/qa.md, "Session 7").

Stages from bench/qa2_usd.py (a 6-joint chain skinning a ribbon mesh, built with usd-core). Each defect's test is
marked ``xfail(strict=True)``: it passes CI while the defect stands and fails once it is fixed.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import kfusd
from kfusd.errors import KfusdError

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "bench"))

import qa2_usd  # noqa: E402


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_shot_does_not_silently_replace_an_earlier_output_of_its_sublayer(tmp_path: Path) -> None:
    """Q6 (fixed on main, efd6e63): a shot's thinned copy of base.usda was written as base.kf.usda, silently
    replacing an earlier `kfusd compress base.usda` output; copies are named after their output now."""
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


def test_blend_shape_inbetweens_within_the_bound(tmp_path: Path) -> None:
    src = qa2_usd.build(tmp_path / "ib.usda", "inbetweens_big")
    out = tmp_path / "ib.kf.usda"
    report = kfusd.compress_asset(src, out, report=False).data
    bound = report["options"]["bounds"][0]["max_error_m"]
    shown = qa2_usd.compare(src, out)["samples"]["point_max_mm"] * 1e-3
    assert shown <= bound * (1 + 1e-6), f"UsdSkel {shown * 1e3:.3f} mm at a {bound * 1e3:.3f} mm bound"
