"""Small CLI defects found while timing the suite: ``kfusd convert`` says what it wrote and prints the
converter's notes (as ``compress`` does); two outputs differing only in extension keep one report each. Run
in-process (``kfusd.cli.main``): the stderr text and the files are the point, not the process."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest
from builders.convert import make_bvh
from builders.pipeline import dense_gltf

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


# ------------------------------------------------- two outputs differing only in extension: one report each


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> Path:
    return dense_gltf(tmp_path_factory.mktemp("report_apart") / "chain.glb", n_frames=30, n_joints=3)


def _output_of(report: Path) -> str:
    return Path(json.loads(report.read_text(encoding="utf-8"))["output"]["path"]).name


def test_outputs_differing_in_extension_keep_their_own_reports(run_cli, chain, tmp_path):
    """``-o a.glb`` then ``-o a.gltf``: both default to ``a.report.json``; the second run used to replace the
    first's report. Now the second gets ``a.gltf.report.json``, and a --resume of the first still finds its own."""
    first, second = tmp_path / "a.glb", tmp_path / "a.gltf"
    assert run_cli("compress", chain, "-o", first, "-q", "--no-config")[0] == 0
    assert _output_of(tmp_path / "a.report.json") == "a.glb"
    code, out, _ = run_cli("compress", chain, "-o", second, "--json", "--no-config")
    assert code == 0 and second.is_file()
    assert json.loads(out)["results"][0]["report"] == str(tmp_path / "a.gltf.report.json")
    assert _output_of(tmp_path / "a.report.json") == "a.glb"  # untouched
    assert _output_of(tmp_path / "a.gltf.report.json") == "a.gltf"
    code, out, _ = run_cli("compress", chain, "-o", first, "--resume", "--json", "--no-config")
    assert code == 0 and json.loads(out)["results"][0]["status"] == "skipped"
    code, out, _ = run_cli("compress", chain, "-o", second, "--resume", "--json", "--no-config")
    assert code == 0 and json.loads(out)["results"][0]["status"] == "skipped"  # found where it was kept apart
    # a report whose output is gone is stale: a new output of that name replaces it, as before
    (tmp_path / "a.gltf.report.json").unlink()
    first.unlink()
    assert run_cli("compress", chain, "-o", second, "-q", "--no-config")[0] == 0
    assert _output_of(tmp_path / "a.report.json") == "a.gltf"


def test_a_claim_read_before_its_creator_wrote_the_owner_still_names_that_owner(tmp_path):
    """Two ``--jobs`` workers claiming one layer copy: the marker is created, then its owner written, so the
    second worker can read it empty in between (seen as 'is written for  in this run' under pytest-xdist). The
    claim waits for the owner and names it; an owner's own marker is no conflict."""
    import threading

    from kfusd.errors import UsageError
    from kfusd.paths import CLAIM_SUFFIX, claim

    layer = tmp_path / "anim.kf.usda"
    marker = tmp_path / f".anim.kf.usda.run1{CLAIM_SUFFIX}"
    marker.touch()  # created by the first worker, owner not yet written
    writer = threading.Timer(0.2, marker.write_text, args=(str(tmp_path / "shotB.usda"),))
    writer.start()
    try:
        with pytest.raises(UsageError) as refusal:
            claim(layer, "run1", tmp_path / "shotA.usda")
    finally:
        writer.join()
    assert "is written for " + str(tmp_path / "shotB.usda") in str(refusal.value), refusal.value
    assert "for " + str(tmp_path / "shotA.usda") in str(refusal.value)
    claim(layer, "run1", tmp_path / "shotB.usda")  # the owner itself: no conflict
