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
