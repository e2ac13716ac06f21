"""``UsdDocument.open(allow_outside=)`` / ``open_document(allow_outside=)`` (issue 19.8): the API's way to let a
USD input use layers outside its folder tree, besides ``KFUSD_ALLOW_OUTSIDE=1``. Refused by default, with the
variable set to 0 too; an explicit ``allow_outside=False`` wins over the variable."""

from __future__ import annotations

from pathlib import Path

import pytest
from robustness_helpers import _usd_character

from kfusd.errors import InputError
from kfusd.io import open_document
from kfusd.io.usd import UsdDocument


@pytest.fixture(scope="module")
def shot_with_outside_reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from pxr import Sdf

    root = tmp_path_factory.mktemp("outside")
    (root / "shot").mkdir()
    (root / "elsewhere").mkdir()
    anim = _usd_character(root / "elsewhere" / "anim.usda", n_frames=4, joints=2)
    layer = Sdf.Layer.CreateNew(str(root / "shot" / "shot.usda"))
    layer.subLayerPaths.append(str(anim))
    layer.Save()
    return root / "shot" / "shot.usda"


def test_the_api_refuses_an_outside_layer_unless_allowed(
    shot_with_outside_reference: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("KFUSD_ALLOW_OUTSIDE", raising=False)
    with pytest.raises(InputError, match="outside the input's folder"):
        open_document(shot_with_outside_reference)
    with pytest.raises(InputError, match="outside the input's folder"):
        UsdDocument.open(shot_with_outside_reference, allow_outside=False)
    doc = open_document(shot_with_outside_reference, allow_outside=True)
    assert [len(c.skeleton) for c in doc.animations.clips] == [2]
    assert len(UsdDocument.open(shot_with_outside_reference, allow_outside=True).animations.clips) == 1
    monkeypatch.setenv("KFUSD_ALLOW_OUTSIDE", "1")
    with pytest.raises(InputError, match="outside the input's folder"):
        open_document(shot_with_outside_reference, allow_outside=False)


def test_the_cli_flag_allows_an_outside_layer_and_a_config_file_cannot(
    shot_with_outside_reference: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--allow-outside`` on the command line reads the outside layer; without it the run is refused (exit 2, one
    line naming the flag); ``allow_outside = true`` in a pyproject.toml beside the input is refused, since a
    crafted folder could carry its own config."""
    from builders.cli import kfusd_in_process
    from robustness_helpers import assert_one_line_error

    monkeypatch.delenv("KFUSD_ALLOW_OUTSIDE", raising=False)
    shot = shot_with_outside_reference
    folder = shot.parent
    out = folder / "out.usda"
    refused = kfusd_in_process("compress", shot, "-o", out, "--bound", "joints", cwd=folder)
    assert_one_line_error(refused, 2, "outside the input's folder", "--allow-outside")
    assert not out.exists()
    done = kfusd_in_process("compress", shot, "-o", out, "--bound", "joints", "--allow-outside", "-q", cwd=folder)
    assert done.returncode == 0, done.stderr
    assert out.exists()
    out.unlink()
    (folder / "pyproject.toml").write_text("[tool.kfusd]\nallow_outside = true\n", encoding="utf-8")
    try:
        by_config = kfusd_in_process("compress", shot, "-o", out, "--bound", "joints", cwd=folder)
    finally:
        (folder / "pyproject.toml").unlink()
    assert_one_line_error(by_config, 2, "allow_outside", "only the --allow-outside flag")
    assert not out.exists()
