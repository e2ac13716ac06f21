"""Small CLI defects found while timing the suite: ``kfusd convert`` says what it wrote and prints the
converter's notes (as ``compress`` does); run in-process (``kfusd.cli.main``), the stderr text is the point."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from builders.convert import make_bvh

from kfusd.cli import main


@pytest.fixture
def run_cli(capsys):
    """``kfusd ARGS`` in this process: (exit code, stdout, stderr); the SIGTERM handler main installs is put back."""

    def run(*args: str | Path) -> tuple[int, str, str]:
        handler = signal.getsignal(signal.SIGTERM)
        try:
            code = main([str(a) for a in args])
        finally:
            signal.signal(signal.SIGTERM, handler)
        out, err = capsys.readouterr()
        return code, out, err

    return run


@pytest.fixture(scope="module")
def bvh(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("convert_notes") / "walk.bvh"
    path.write_text(make_bvh(frames=24), encoding="utf-8")
    return path


def test_convert_prints_what_it_wrote_and_the_notes(run_cli, bvh, tmp_path):
    dest = tmp_path / "walk.glb"
    code, out, err = run_cli("convert", bvh, dest, "--no-config")
    assert code == 0 and dest.is_file() and out == ""
    first, *notes = err.splitlines()
    assert first.startswith(f"{bvh} -> {dest}: converted bvh to gltf: 7 joints, ")
    assert "keys at 24 sample times" in first
    assert any(n.startswith("  note: BVH units guessed") for n in notes), err  # the reader's note, printed


def test_convert_compress_prints_keys_and_error(run_cli, bvh, tmp_path):
    dest = tmp_path / "walk.usda"
    code, _, err = run_cli("convert", bvh, dest, "--compress", "--max-error", "5cm", "--no-config")
    assert code == 0 and dest.is_file()
    thinned = [n for n in err.splitlines() if n.startswith("  note: keys thinned from ")]
    assert len(thinned) == 1 and "max position error" in thinned[0] and "(bound 50 mm)" in thinned[0], err


def test_convert_quiet_prints_nothing(run_cli, bvh, tmp_path):
    code, out, err = run_cli("convert", bvh, tmp_path / "walk.glb", "--quiet", "--no-config")
    assert (code, out, err) == (0, "", "")
