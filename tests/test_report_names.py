"""Long names on one line: a 100,000-character animation (or joint) name was printed whole on the summary line,
in ``kfusd report``'s text and in ``kfusd check``'s verdict. One-line messages and summaries print names of at
most :data:`kfusd.report.NAME_CHARS` characters (start and end around an ellipsis); the JSON report keeps them
whole."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from builders.gltf import rotation_rig

from kfusd.check import check_file
from kfusd.compress import CompressOptions, compress_file
from kfusd.report import NAME_CHARS, build_report, dumps, format_report, short_name, summary_lines

ANIMATION = "take_" + "A" * 100_000 + "_end"
JOINTS = ["bone_" + "J" * 50_000 + "_L", "bone_" + "J" * 50_000 + "_R", "root_" + "R" * 50_000]


def test_short_name_keeps_short_names_and_cuts_long_ones_to_the_stated_length() -> None:
    assert short_name("Armature|Walk") == "Armature|Walk"
    assert short_name("x" * NAME_CHARS) == "x" * NAME_CHARS
    cut = short_name(ANIMATION)
    assert len(cut) == NAME_CHARS and "…" in cut
    assert cut.startswith("take_AAA") and cut.endswith("AAA_end")
    assert short_name(JOINTS[0]) != short_name(JOINTS[1])  # names that differ only at the end stay apart


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, Path, object]:
    folder = tmp_path_factory.mktemp("names")
    f = np.arange(30)
    rig = rotation_rig(
        [JOINTS[2], *JOINTS[:2]],  # the worst error may fall on any node (the root's, after storage): all long
        [-1, 0, 1],
        [(0.3 * np.sin(f * 0.3), [1]), (0.2 * np.cos(f * 0.2), [2])],
        offsets=0.1,
        animation=ANIMATION,
    )
    src = rig.write(folder / "long.glb")
    dest = folder / "long.kf.glb"
    result = compress_file(src, dest, CompressOptions(max_error_m=1e-4))  # no mesh: a warning names the animation
    return src, dest, result


def test_the_summary_lines_print_long_names_shortened(run) -> None:
    _, _, result = run
    lines = summary_lines(result)
    assert all(len(line) < 400 for line in lines), [len(line) for line in lines]
    animation = next(line for line in lines if short_name(ANIMATION) in line)
    assert "keys" in animation and "max position error" in animation
    assert any(short_name(j) in animation for j in JOINTS)  # the joint of the worst error, shortened too
    warnings = [line for line in lines if line.startswith("  warning:")]
    assert warnings and all(short_name(ANIMATION) in w for w in warnings)


def test_the_report_keeps_names_whole_and_its_text_shortens_them(run) -> None:
    _, _, result = run
    report = json.loads(dumps(build_report(result)))
    assert report["animations"][0]["name"] == ANIMATION
    text = format_report(report)
    assert ANIMATION not in text and f"animation {short_name(ANIMATION)}: " in text
    assert all(len(line) < 400 for line in text.splitlines())


def test_check_names_the_animation_and_joint_shortened(run) -> None:
    src, dest, _ = run
    outcome = check_file(dest, CompressOptions(max_error_m=1e-9), against=src)
    assert not outcome.passed
    assert short_name(ANIMATION) in outcome.reason and len(outcome.reason) < 400, outcome.reason


def test_inspect_prints_long_names_shortened(run) -> None:
    from kfusd.inspect import describe, format_description

    src, _, _ = run
    text = format_description(describe(src), tracks=True)
    assert ANIMATION not in text and repr(short_name(ANIMATION)) in text
    assert all(short_name(j) in text for j in JOINTS)
    assert all(len(line) < 400 for line in text.splitlines()), [len(line) for line in text.splitlines()]
