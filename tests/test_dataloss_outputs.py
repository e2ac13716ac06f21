"""Outputs never replace a file that belongs to something else (QA session 7, Q6 and Q9).

- A ``.gltf`` output writes ``<stem>.bin`` beside itself: an existing file of that name that is not a buffer of
  the output as it is now (another asset's buffer) is refused in one line, exit 2, nothing written.
- A USD output's thinned copy of a referenced or sublayered layer is named after the output
  (``shot5.base.kf.usda``), so an earlier ``kfusd compress base.usda`` output (``base.kf.usda``) is never replaced,
  and a rerun of one output replaces its own copy and says so.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
from builders.cli import kfusd_in_process
from builders.pipeline import dense_gltf, dense_usd


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_gltf_output_refuses_an_existing_bin_of_another_asset(tmp_path: Path) -> None:
    dense_gltf(tmp_path / "rig.gltf")
    other = dense_gltf(tmp_path / "other.gltf")
    (tmp_path / "other.bin").rename(tmp_path / "out.bin")  # another asset whose buffer is named out.bin
    doc = json.loads(other.read_text())
    doc["buffers"][0]["uri"] = "out.bin"
    other.write_text(json.dumps(doc))
    before = _sha(tmp_path / "out.bin")
    proc = kfusd_in_process("compress", "rig.gltf", "-o", "out.gltf", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(errors) == 1 and errors[0].startswith("kfusd: error: out.bin:") and "out.gltf" in errors[0], errors
    assert _sha(tmp_path / "out.bin") == before
    assert not (tmp_path / "out.gltf").exists()
    # a rerun of kfusd's own output replaces its own buffer
    assert kfusd_in_process("compress", "rig.gltf", "-o", "fresh.gltf", "-q", cwd=tmp_path).returncode == 0
    first = _sha(tmp_path / "fresh.bin")
    assert kfusd_in_process("compress", "rig.gltf", "-o", "fresh.gltf", "-q", cwd=tmp_path).returncode == 0
    assert _sha(tmp_path / "fresh.bin") == first


def test_a_shots_layer_copy_is_named_after_its_output(tmp_path: Path) -> None:
    pytest.importorskip("pxr")
    dense_usd(tmp_path / "base.usda")
    (tmp_path / "shot.usda").write_text("#usda 1.0\n(\n    subLayers = [@./base.usda@]\n)\n")
    assert kfusd_in_process("compress", "base.usda", "-q", cwd=tmp_path).returncode == 0
    earlier = _sha(tmp_path / "base.kf.usda")
    proc = kfusd_in_process("compress", "shot.usda", "--max-error", "5mm", "-o", "shot5.usda", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert _sha(tmp_path / "base.kf.usda") == earlier, "the earlier output of base.usda was replaced"
    copy = tmp_path / "shot5.base.kf.usda"
    assert copy.is_file() and "@./shot5.base.kf.usda@" in (tmp_path / "shot5.usda").read_text()
    assert "replaced" not in proc.stderr
    first = (tmp_path / "shot5.usda").read_bytes(), copy.read_bytes()
    again = kfusd_in_process("compress", "shot.usda", "--max-error", "5mm", "-o", "shot5.usda", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert ((tmp_path / "shot5.usda").read_bytes(), copy.read_bytes()) == first  # same names, same bytes
    assert "replaced shot5.base.kf.usda" in again.stderr
    assert sorted(p.name for p in tmp_path.glob("*.usda")) == [
        "base.kf.usda",
        "base.usda",
        "shot.usda",
        "shot5.base.kf.usda",
        "shot5.usda",
    ]


def test_backup_never_replaces_an_existing_bak(tmp_path: Path) -> None:
    """A second ``--in-place --backup`` run would have replaced the first run's backup (the original) with the
    first run's output: an existing ``.bak`` is refused in one line, exit 2, and nothing is touched."""
    src = dense_gltf(tmp_path / "walk.gltf")
    assert kfusd_in_process("compress", "walk.gltf", "--in-place", "--backup", "-q", cwd=tmp_path).returncode == 0
    files = {p.name: _sha(p) for p in tmp_path.iterdir() if p.is_file()}
    assert {"walk.gltf.bak", "walk.bin.bak"} <= set(files)
    proc = kfusd_in_process("compress", "walk.gltf", "--in-place", "--backup", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(errors) == 1 and ".bak" in errors[0] and "never replaces" in errors[0], errors
    assert {p.name: _sha(p) for p in tmp_path.iterdir() if p.is_file()} == files
    assert src.exists()
