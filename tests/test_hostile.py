"""Hostile input, second round (issue 19): crafted files a pipeline might be handed. Each test runs the real
command line in a subprocess (``robustness_helpers.kfusd``) on files built in ``tmp_path``.

Classes: units and rates (19.1), hangs on FIFOs and devices, quadratic time (19.3), memory out of proportion
(19.4), reader-side internal errors (19.5), USD outside the input's folder (19.8)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from robustness_helpers import assert_one_line_error, kfusd, tree
from test_bad_input import _usd_character, refused

# --------------------------------------------------------------------------------------------- 19.1 units


def _with_metadata(path: Path, key: str, value: str) -> Path:
    text, n = re.subn(rf"\b{key} = \S+", f"{key} = {value}", path.read_text(), count=1)
    assert n == 1
    path.write_text(text)
    return path


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "-0.01", "1e-320"])
def test_meters_per_unit_not_positive_and_finite_is_refused_by_compress_and_convert(tmp_path: Path, value: str) -> None:
    """metersPerUnit -1 used to exit 0 with a 22 degree rotation thinned away ("max -0 mm, within tolerance"),
    and ``convert`` to glb mirrored the skeleton; 0, NaN and inf were internal errors (exit 3)."""
    _with_metadata(_usd_character(tmp_path / "char.usda", n_frames=24), "metersPerUnit", value)
    refused(tmp_path, "char.usda", "metersPerUnit")
    refused(tmp_path, "char.usda", "metersPerUnit", args=("--max-error", "50mm"))
    before = tree(tmp_path)
    proc = kfusd("convert", "char.usda", "char.glb", cwd=tmp_path)
    assert_one_line_error(proc, 2, "char.usda", "metersPerUnit")
    assert tree(tmp_path) == before


def test_a_sublayer_with_a_zero_time_rate_is_refused_naming_the_layer(tmp_path: Path) -> None:
    """A layer's own timeCodesPerSecond scales the time of what it brings in: it must be positive too."""
    _with_metadata(_usd_character(tmp_path / "anim.usda"), "timeCodesPerSecond", "0")
    shot = "#usda 1.0\n(\n    subLayers = [@./anim.usda@]\n    timeCodesPerSecond = 60\n)\n"
    (tmp_path / "shot.usda").write_text(shot)
    refused(tmp_path, "shot.usda", "timeCodesPerSecond 0.0", "anim.usda")


def test_ordinary_units_still_pass(tmp_path: Path) -> None:
    for value in ("1", "0.01", "1e-9", "1e9"):
        _with_metadata(_usd_character(tmp_path / "char.usda"), "metersPerUnit", value)
        proc = kfusd("compress", "char.usda", "--dry-run", cwd=tmp_path)
        assert proc.returncode == 0, (value, proc.stderr)
        assert "RuntimeWarning" not in proc.stderr, proc.stderr
