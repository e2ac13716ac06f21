"""Hostile input, second round (issue 19): crafted files a pipeline might be handed. Each test runs the real
command line in a subprocess (``robustness_helpers.kfusd``) on files built in ``tmp_path``.

Classes: units and rates (19.1), hangs on FIFOs and devices, quadratic time (19.3), memory out of proportion
(19.4), reader-side internal errors (19.5), USD outside the input's folder (19.8)."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from robustness_helpers import MEMORY_LIMIT_BYTES, assert_one_line_error, kfusd, small_gltf_doc, tree, write_gltf
from test_bad_input import _usd_character, refused

ALLOW = "KFUSD_ALLOW_OUTSIDE"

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


# --------------------------------------------------------------------------------------------- 19.3 hangs

HANG_TIMEOUT = 60
"""Seconds a run may take before the test calls it a hang (a FIFO with no writer blocks forever)."""


def _no_hang(*args: str, cwd: Path, code: int = 2, **needles_env: object) -> str:
    proc = kfusd(*args, cwd=cwd, timeout=HANG_TIMEOUT, **needles_env)  # TimeoutExpired: the regression hangs
    return assert_one_line_error(proc, code)


def _usd_with_arc(folder: Path, arc: str, target: str, name: str = "shot.usda") -> str:
    """A root layer bringing in ``target`` by a sublayer, a reference, a payload or a reference in an unselected
    variant. Built with Sdf only: composing it here would open ``target`` in the test process."""
    from pxr import Sdf

    layer = Sdf.Layer.CreateNew(str(folder / name))
    if arc == "sublayer":
        layer.subLayerPaths.append(target)
    else:
        prim = Sdf.CreatePrimInLayer(layer, "/Prop")
        prim.specifier = Sdf.SpecifierDef
        if arc == "reference":
            prim.referenceList.Prepend(Sdf.Reference(target))
        elif arc == "payload":
            prim.payloadList.Prepend(Sdf.Payload(target))
        else:  # in a variant that is not selected: USD would open it once someone selects it
            vset = Sdf.VariantSetSpec(prim, "look")
            Sdf.VariantSpec(vset, "plain")
            fancy = Sdf.VariantSpec(vset, "fancy")
            fancy.primSpec.referenceList.Prepend(Sdf.Reference(target))
            prim.variantSetNameList.Prepend("look")
            prim.variantSelections["look"] = "plain"
    layer.Save()
    return name


@pytest.mark.parametrize("suffix", [".glb", ".gltf", ".bvh", ".usda", ".usdc", ".usdz"])
def test_a_fifo_as_the_input_is_refused_without_blocking(tmp_path: Path, suffix: str) -> None:
    os.mkfifo(tmp_path / f"in{suffix}")
    for command in (("compress", f"in{suffix}"), ("inspect", f"in{suffix}")):
        line = _no_hang(*command, cwd=tmp_path)
        assert f"in{suffix}" in line and "FIFO" in line, line


@pytest.mark.parametrize("suffix", [".glb", ".bvh", ".usdc"])
def test_a_symlink_to_dev_zero_as_the_input_is_refused(tmp_path: Path, suffix: str) -> None:
    """/dev/zero passes a size check at 0 bytes and never ends: it used to be read to 3.7 GB."""
    os.symlink("/dev/zero", tmp_path / f"zero{suffix}")
    line = _no_hang("compress", f"zero{suffix}", cwd=tmp_path, memory_limit=MEMORY_LIMIT_BYTES)
    assert "character device" in line, line


def test_a_fifo_as_a_gltf_buffer_is_refused_without_blocking(tmp_path: Path) -> None:
    doc, blob = small_gltf_doc()
    write_gltf(tmp_path / "scene.gltf", doc, blob, uri="pipe.bin")
    os.mkfifo(tmp_path / "pipe.bin")
    for command in ("compress", "inspect"):
        line = _no_hang(command, "scene.gltf", cwd=tmp_path)
        assert "buffer 0" in line and "FIFO" in line, line


@pytest.mark.parametrize("arc", ["sublayer", "reference", "payload", "variant"])
def test_a_fifo_as_a_usd_layer_is_refused_before_usd_opens_it(tmp_path: Path, arc: str) -> None:
    os.mkfifo(tmp_path / "pipe.usda")
    name = _usd_with_arc(tmp_path, arc, "./pipe.usda")
    for command in ("compress", "inspect"):
        line = _no_hang(command, name, cwd=tmp_path)
        assert "@./pipe.usda@" in line and "FIFO" in line, line


def test_a_device_inside_the_folder_as_a_usd_layer_is_refused(tmp_path: Path) -> None:
    os.symlink("/dev/zero", tmp_path / "zero.usda")
    line = _no_hang("compress", _usd_with_arc(tmp_path, "reference", "./zero.usda"), cwd=tmp_path)
    assert "@./zero.usda@" in line, line
    line = _no_hang("compress", _usd_with_arc(tmp_path, "reference", "./zero.usda"), cwd=tmp_path, env={ALLOW: "1"})
    assert "character device" in line, line


# --------------------------------------------------------------------------------------------- 19.8 outside


@pytest.fixture
def outside_layer(tmp_path: Path) -> tuple[Path, Path]:
    """(the input's folder, a real animation layer outside it)."""
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "shot").mkdir()
    return tmp_path / "shot", _usd_character(tmp_path / "elsewhere" / "anim.usda")


@pytest.mark.parametrize("arc", ["sublayer", "reference", "payload", "variant"])
@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink"])
def test_a_usd_layer_outside_the_input_folder_is_refused_by_default(
    outside_layer: tuple[Path, Path], arc: str, how: str
) -> None:
    """It used to be read, and its thinned copy written into the output folder."""
    folder, anim = outside_layer
    if how == "absolute":
        target = str(anim)
    elif how == "dotdot":
        target = "../elsewhere/anim.usda"
    else:
        os.symlink(anim, folder / "link.usda")
        target = "./link.usda"
    name = _usd_with_arc(folder, arc, target)
    before, outside_before = tree(folder), tree(anim.parent)
    line = refused(folder, name, "outside the input's folder", f"@{target}@", ALLOW)
    assert tree(folder) == before and tree(anim.parent) == outside_before, line


def test_kfusd_allow_outside_lets_a_usd_input_use_outside_layers(outside_layer: tuple[Path, Path]) -> None:
    folder, anim = outside_layer
    name = _usd_with_arc(folder, "sublayer", str(anim))
    proc = kfusd("compress", name, cwd=folder, env={ALLOW: "1"})
    assert proc.returncode == 0, proc.stderr
    assert (folder / "shot.kf.usda").is_file() and (folder / "anim.kf.usda").is_file()
    assert not (anim.parent / "anim.kf.usda").exists()


def test_layers_in_subfolders_of_the_input_folder_are_fine(tmp_path: Path) -> None:
    (tmp_path / "anim").mkdir()
    _usd_character(tmp_path / "anim" / "walk.usda")
    name = _usd_with_arc(tmp_path, "sublayer", "./anim/walk.usda")
    proc = kfusd("compress", name, "--dry-run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr


def test_api_keyword_overrides_the_environment(outside_layer: tuple[Path, Path], monkeypatch) -> None:
    from kfusd.errors import InputError
    from kfusd.io.usd_read import open_stage

    folder, anim = outside_layer
    name = _usd_with_arc(folder, "reference", str(anim))
    monkeypatch.delenv(ALLOW, raising=False)
    with pytest.raises(InputError, match="outside the input's folder"):
        open_stage(folder / name)
    stage, _ = open_stage(folder / name, allow_outside=True)
    assert stage.GetPrimAtPath("/Prop")
