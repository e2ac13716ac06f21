"""Template value clips (issue 19): checked before usd-core opens them, like every other layer.

usd-core opens a template clip set's layers itself (``clip.###.usda`` for each time of the template, all of
them at the first value query when there is no manifest), with blocking reads: a FIFO there blocked kfusd, and
the folder check came only after reading. ``preflight_layers`` now checks every file of the template's folder
whose name the template matches before usd-core opens any of them."""

from __future__ import annotations

import os
from pathlib import Path

from robustness_helpers import _usd_character, assert_one_line_error, kfusd, tree

HANG_TIMEOUT = 60  # the regression blocks forever


def _clip_layer(path: Path, angle: float) -> None:
    from pxr import Sdf

    layer = Sdf.Layer.CreateNew(str(path))
    prim = Sdf.CreatePrimInLayer(layer, "/Char/Skel/Anim")
    prim.specifier = Sdf.SpecifierOver
    attr = Sdf.AttributeSpec(prim, "rotations", Sdf.ValueTypeNames.QuatfArray)
    from pxr import Gf, Vt

    for t in range(4):
        q = Gf.Quatf(1.0, 0.0, 0.0, angle * t)
        layer.SetTimeSample(attr.path, float(t), Vt.QuatfArray([q.GetNormalized(), q.GetNormalized()]))
    layer.Save()


def _shot_with_template(folder: Path, template: str, start: int = 0, end: int = 2) -> str:
    """shot.usda: a real character whose SkelAnimation takes its rotations from a template clip set."""
    from pxr import Sdf, Vt

    _usd_character(folder / "shot.usda", n_frames=4, joints=2)
    layer = Sdf.Layer.FindOrOpen(str(folder / "shot.usda"))
    prim = layer.GetPrimAtPath("/Char/Skel/Anim")
    prim.SetInfo(
        "clips",
        {
            "default": {
                "templateAssetPath": template,
                "templateStartTime": float(start),
                "templateEndTime": float(end),
                "templateStride": 1.0,
                "primPath": "/Char/Skel/Anim",
                "times": Vt.Vec2dArray([(0, 0), (3, 3)]),
            }
        },
    )
    layer.Save()
    return "shot.usda"


def test_a_fifo_among_template_clips_is_refused_before_usd_opens_it(tmp_path: Path) -> None:
    clip_name, template = "sub/clip.001.usda", "./sub/clip.###.usda"
    (tmp_path / "sub").mkdir()
    for i in (0, 2):
        _clip_layer(tmp_path / clip_name.replace("1", str(i)), 0.05)
    os.mkfifo(tmp_path / clip_name)
    name = _shot_with_template(tmp_path, template)
    before = tree(tmp_path)
    proc = kfusd("compress", name, cwd=tmp_path, timeout=HANG_TIMEOUT)  # TimeoutExpired: it blocked on the FIFO
    line = assert_one_line_error(proc, 2, name, "template value clip", "FIFO")
    assert Path(clip_name).name in line, line
    assert tree(tmp_path) == before


def test_a_template_clip_outside_the_folder_is_refused_before_usd_opens_it(tmp_path: Path) -> None:
    (tmp_path / "shot").mkdir()
    (tmp_path / "clips").mkdir()
    for i in range(3):
        _clip_layer(tmp_path / "clips" / f"c.{i}.usda", 0.05)
    name = _shot_with_template(tmp_path / "shot", "../clips/c.#.usda")
    proc = kfusd("compress", name, "--dry-run", cwd=tmp_path / "shot", timeout=HANG_TIMEOUT)
    assert_one_line_error(proc, 2, "template value clip", "outside the input's folder")
    proc = kfusd(
        "compress", name, "--dry-run", cwd=tmp_path / "shot", timeout=HANG_TIMEOUT, env={"KFUSD_ALLOW_OUTSIDE": "1"}
    )
    assert proc.returncode == 0, proc.stderr


def test_ordinary_template_clips_still_compress(tmp_path: Path) -> None:
    for i in range(3):
        _clip_layer(tmp_path / f"clip.{i}.usda", 0.05)
    name = _shot_with_template(tmp_path, "./clip.#.usda")
    proc = kfusd("compress", name, "-o", "out.usda", cwd=tmp_path, timeout=HANG_TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out.usda").is_file()


def test_a_template_claiming_millions_of_clips_is_refused(tmp_path: Path) -> None:
    _clip_layer(tmp_path / "clip.0.usda", 0.05)
    name = _shot_with_template(tmp_path, "./clip.#.usda", end=50_000_000)
    proc = kfusd("compress", name, "--dry-run", cwd=tmp_path, timeout=HANG_TIMEOUT)
    assert_one_line_error(proc, 2, "template value clip", "50000001 clips")
