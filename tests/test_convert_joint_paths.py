"""glTF -> USD refuses a node chain whose UsdSkel joint paths would outgrow the input (the BVH reader's limit,
:data:`kfusd.limits.JOINT_PATH_CHARS_PER_BYTE`): UsdSkel names every joint by its full path, so the paths grow
with the square of a chain's depth (a 10,000-deep glb chain made a 3.2 GB usda). One line, exit 2, nothing
written; a shallow rig with the same names still converts to USD."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from builders.cli import kfusd_in_process
from builders.gltf import chain_parents, rotation_rig

from kfusd import limits
from kfusd.convert import convert
from kfusd.errors import InputError

DEPTH = 1500
NAME = "bone_" + "x" * 95
"""Long names: a 1,500-deep chain's paths then add up to ~114 M characters, 0.25 MB of glb allowing ~50 M."""


def _chain_glb(path: Path, depth: int, name: str) -> Path:
    """A skinned chain of ``depth`` nodes named ``name``NNNN, 1 cm apart, its root rotating over 3 keys."""
    names = [f"{name}{i:04d}" for i in range(depth)]
    rig = rotation_rig(
        names, chain_parents(depth), [(np.array([0.0, 0.1, 0.2]), [0])], offsets=0.01, skin=True, animation="deep"
    )
    return rig.write(path)


@pytest.fixture(scope="module")
def deep(tmp_path_factory) -> Path:
    path = _chain_glb(tmp_path_factory.mktemp("paths") / "deep.glb", DEPTH, NAME)
    chars = sum((len(NAME) + 4 + 1) * (i + 1) for i in range(DEPTH))
    assert chars > limits.JOINT_PATH_CHARS_PER_BYTE * path.stat().st_size + limits.JOINT_PATH_CHARS_FREE
    return path


def test_convert_refuses_a_chain_whose_usd_joint_paths_outgrow_the_input(deep, tmp_path):
    dest = tmp_path / "deep.usda"
    with pytest.raises(InputError, match=r"joints' full paths .* the hierarchy is 1500 joints deep") as e:
        convert(deep, dest)
    assert e.value.path == str(deep)
    assert not dest.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["convert", "compress"])
def test_the_cli_gives_one_line_and_exit_2_and_writes_nothing(deep, tmp_path, command):
    """``kfusd convert deep.glb deep.usdc`` and ``kfusd compress deep.glb -o deep.usdc`` (the compress flow's
    cross-format save) stop before reducing or writing; the input is untouched."""
    before = deep.read_bytes()
    dest = tmp_path / "deep.usdc"
    args = [command, deep, dest] if command == "convert" else [command, deep, "-o", dest]
    proc = kfusd_in_process(*args, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "joints' full paths" in lines[0] and str(deep) in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert list(tmp_path.iterdir()) == [] and deep.read_bytes() == before


def test_a_chain_within_the_limit_converts_to_usd(tmp_path):
    shallow = _chain_glb(tmp_path / "shallow.glb", 40, NAME)
    convert(shallow, tmp_path / "shallow.usda")
    assert "bone_" in (tmp_path / "shallow.usda").read_text()
