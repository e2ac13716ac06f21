"""A self-contained .gltf (every buffer a data: URI, as Khronos' glTF-Embedded variants) stays one file (qa D7).

:meth:`kfusd.io.gltf.GltfDocument.save` writes the output's buffer as a base64 data: URI of the input's MIME type
instead of ``<stem>.bin``; the output is valid for the Khronos validator, byte-identical on a repeat run, and a
.gltf whose buffer is a file still gets its ``<stem>.bin``.
"""

from __future__ import annotations

import base64
import json
import os
from pathlib import Path

import numpy as np
import pytest
from builders.gltf import rotation_rig, validate

import kfusd
from kfusd.io.gltf import open_gltf


def _rig_file(folder: Path, mode: str) -> Path:
    t = np.arange(24) / 24.0
    b = rotation_rig(["root", "arm"], [-1, 0], [(0.6 * np.sin(2 * t), [0]), (0.4 * np.sin(3 * t), [1])])
    folder.mkdir()
    return b.write(folder / f"rig_{mode}.gltf", mode)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Each input form compressed once into its own folder (mode -> output .gltf)."""
    root = tmp_path_factory.mktemp("embedded")
    out = {}
    for mode in ("data-octet", "data-gltf-buffer", "gltf"):
        src = _rig_file(root / mode, mode)
        dest = root / mode / "out" / "rig.kf.gltf"
        dest.parent.mkdir()
        kfusd.compress_asset(src, dest, report=False)
        out[mode] = dest
    return out


@pytest.mark.parametrize(
    ("mode", "mime"), [("data-octet", "application/octet-stream"), ("data-gltf-buffer", "application/gltf-buffer")]
)
def test_embedded_input_gives_one_file_with_its_mime_type(outputs: dict[str, Path], mode: str, mime: str) -> None:
    dest = outputs[mode]
    assert sorted(os.listdir(dest.parent)) == ["rig.kf.gltf"]
    buffers = json.loads(dest.read_text())["buffers"]
    assert len(buffers) == 1
    header, _, payload = buffers[0]["uri"].partition(",")
    assert header == f"data:{mime};base64"
    assert len(base64.b64decode(payload, validate=True)) == buffers[0]["byteLength"]
    # the output reads back with its animation
    assert open_gltf(dest).animations.clips


def test_file_buffer_input_still_gets_its_bin(outputs: dict[str, Path]) -> None:
    dest = outputs["gltf"]
    assert sorted(os.listdir(dest.parent)) == ["rig.kf.bin", "rig.kf.gltf"]
    assert json.loads(dest.read_text())["buffers"][0]["uri"] == "rig.kf.bin"


def test_embedded_output_is_valid_and_repeatable(outputs: dict[str, Path], node_modules: Path, tmp_path: Path) -> None:
    dest = outputs["data-octet"]
    again = tmp_path / "again.kf.gltf"
    kfusd.compress_asset(dest.parent.parent / "rig_data-octet.gltf", again, report=False)
    assert again.read_bytes() == dest.read_bytes()
    assert sorted(os.listdir(tmp_path)) == ["again.kf.gltf"]
    reports = validate(node_modules, [dest])
    report = next(iter(reports.values()))
    assert report["numErrors"] == 0, report
