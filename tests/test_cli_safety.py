"""The CLI never replaces a file it reads, never writes two things to one path, and never leaves a partial
output: every case runs the real ``kfusd`` command line in a subprocess (issue 19, classes 1 and 2)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from robustness_helpers import ROOT, assert_one_line_error, glb_bytes, kfusd, small_gltf_doc, tree, write_gltf


def _glb(path: Path, n_keys: int = 24) -> Path:
    doc, blob = small_gltf_doc(n_keys)
    path.write_bytes(glb_bytes(doc, bytes(blob)))
    return path


def _refused(folder: Path, *args: str, needles: tuple[str, ...] = ()) -> str:
    """Run ``kfusd compress ARGS`` in ``folder``; assert exit 2, one line, and no file created or changed."""
    before = tree(folder)
    proc = kfusd("compress", *args, cwd=folder)
    line = assert_one_line_error(proc, 2, *needles)
    assert tree(folder) == before, "a refused run wrote or changed files"
    return line


# ------------------------------------------------------------------------------ class 1: data loss


def test_report_equal_to_the_input_is_refused(tmp_path: Path) -> None:
    _glb(tmp_path / "in.glb")
    line = _refused(tmp_path, "in.glb", "--report", "in.glb", needles=("in.glb", "report", "input"))
    assert line.count("in.glb") >= 2  # names both paths


def test_report_equal_to_the_output_is_refused(tmp_path: Path) -> None:
    _glb(tmp_path / "in.glb")
    _refused(tmp_path, "in.glb", "-o", "out.glb", "--report", "out.glb", needles=("out.glb", "report", "output"))


def test_report_equal_to_the_default_output_is_refused(tmp_path: Path) -> None:
    _glb(tmp_path / "in.glb")
    _refused(tmp_path, "in.glb", "--report", "in.kf.glb", needles=("in.kf.glb", "report"))


def test_output_over_an_external_buffer_of_a_gltf_is_refused(tmp_path: Path) -> None:
    doc, blob = small_gltf_doc(24)
    (tmp_path / "data.glb").write_bytes(bytes(blob))
    write_gltf(tmp_path / "scene.gltf", doc, bytes(blob), uri="data.glb")
    _refused(tmp_path, "scene.gltf", "-o", "data.glb", needles=("data.glb", "buffer 0"))


def test_report_over_an_external_buffer_or_image_is_refused(tmp_path: Path) -> None:
    doc, blob = small_gltf_doc(24)
    doc["images"] = [{"uri": "skin.png"}]
    (tmp_path / "skin.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    write_gltf(tmp_path / "scene.gltf", doc, bytes(blob))
    _refused(tmp_path, "scene.gltf", "--report", "scene.bin", needles=("scene.bin", "buffer 0"))
    _refused(tmp_path, "scene.gltf", "--report", "skin.png", needles=("skin.png", "image 0"))


def test_gltf_output_whose_bin_is_an_input_buffer_is_refused(tmp_path: Path) -> None:
    """``-o b.gltf`` writes b.bin beside it: the input's buffer here."""
    doc, blob = small_gltf_doc(24)
    (tmp_path / "b.bin").write_bytes(bytes(blob))
    write_gltf(tmp_path / "a.gltf", doc, bytes(blob), uri="b.bin")
    _refused(tmp_path, "a.gltf", "-o", "b.gltf", needles=("b.bin", "buffer 0 of a.gltf"))


def test_two_inputs_with_one_output_differing_in_case_are_refused_before_writing(tmp_path: Path) -> None:
    _glb(tmp_path / "walk.glb")
    shutil.copy(tmp_path / "walk.glb", tmp_path / "walk.GLB")
    _refused(tmp_path, "walk.glb", "walk.GLB", needles=("walk.kf.glb", "walk.glb", "walk.GLB"))


def test_two_folders_differing_in_case_map_to_one_output_on_case_insensitive_systems(tmp_path: Path) -> None:
    for d in ("Shots", "shots"):
        (tmp_path / d).mkdir()
        _glb(tmp_path / d / "walk.glb")
    _refused(tmp_path, "Shots/walk.glb", "shots/walk.glb", needles=("walk.kf.glb",))


def test_an_input_that_is_another_inputs_output_is_refused(tmp_path: Path) -> None:
    _glb(tmp_path / "walk.glb")
    _glb(tmp_path / "walk.kf.glb", n_keys=30)
    _refused(tmp_path, "walk.glb", "walk.kf.glb", needles=("walk.kf.glb", "the input"))


def test_backup_over_a_buffer_and_folder_at_backup_path_are_refused(tmp_path: Path) -> None:
    doc, blob = small_gltf_doc(24)
    (tmp_path / "scene.gltf.bak").write_bytes(bytes(blob))
    write_gltf(tmp_path / "scene.gltf", doc, bytes(blob), uri="scene.gltf.bak")
    _refused(tmp_path, "scene.gltf", "--in-place", "--backup", needles=("scene.gltf.bak", "backup"))
    _glb(tmp_path / "clip.glb")
    (tmp_path / "clip.glb.bak").mkdir()
    _refused(tmp_path, "clip.glb", "--in-place", "--backup", needles=("clip.glb.bak", "folder"))


def test_in_place_with_backup_still_works(tmp_path: Path) -> None:
    doc, blob = small_gltf_doc(24)
    write_gltf(tmp_path / "scene.gltf", doc, bytes(blob))
    original = (tmp_path / "scene.bin").read_bytes()
    proc = kfusd("compress", "scene.gltf", "--in-place", "--backup", "-q", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "scene.bin.bak").read_bytes() == original
    assert (tmp_path / "scene.gltf.bak").is_file() and (tmp_path / "scene.report.json").is_file()


def test_usd_layer_copy_over_another_input_is_refused_at_the_last_moment(tmp_path: Path) -> None:
    """shot.usda references anim.usda, whose thinned copy the writer names anim.kf.usda: with anim.kf.usda
    itself an input of the same run, that copy would replace a file the run reads; the writer refuses it."""
    pxr = pytest.importorskip("pxr")
    from pipeline_fixtures import dense_usd

    dense_usd(tmp_path / "anim.usda")
    shot = pxr.Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    prim = shot.DefinePrim("/Char")
    prim.GetReferences().AddReference("./anim.usda")
    shot.SetDefaultPrim(prim)
    shot.GetRootLayer().Save()
    src = pxr.Usd.Stage.Open(str(tmp_path / "anim.usda"))
    src.SetDefaultPrim(src.GetPseudoRoot().GetChildren()[0])
    src.GetRootLayer().Save()
    shutil.copy(tmp_path / "anim.usda", tmp_path / "anim.kf.usda")
    guarded = tmp_path / "anim.kf.usda"
    before = guarded.read_bytes()
    proc = kfusd("compress", "shot.usda", "anim.kf.usda", "-q", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("kfusd: error:")]
    assert len(errors) == 1 and "anim.kf.usda" in errors[0], proc.stderr
    assert guarded.read_bytes() == before
    assert not (tmp_path / "shot.kf.usda").exists()


# ------------------------------------------------------------------------------ class 2: partial output


def _strict_json(path: Path) -> dict:
    def refuse(name: str) -> None:
        raise AssertionError(f"{path.name} holds {name}, which is not JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.mark.parametrize(
    ("args", "config"),
    [(("--max-rotation", "inf"), None), ((), "max_weight_error = inf\n"), (("--max-rotation", "nan"), None)],
)
def test_non_finite_options_are_refused_or_never_reach_json(
    tmp_path: Path, args: tuple[str, ...], config: str | None
) -> None:
    _glb(tmp_path / "in.glb")
    if config is not None:
        (tmp_path / "kfusd.toml").write_text(config)
    before = tree(tmp_path)
    proc = kfusd("compress", "in.glb", *args, cwd=tmp_path)
    assert "Traceback" not in proc.stderr
    if proc.returncode == 0:
        report = _strict_json(tmp_path / "in.kf.report.json")
        assert report["output"]["written"] is True and (tmp_path / "in.kf.glb").is_file()
    else:
        assert_one_line_error(proc, 2)
        assert tree(tmp_path) == before


def test_report_path_that_is_a_folder_is_refused_up_front(tmp_path: Path) -> None:
    _glb(tmp_path / "in.glb")
    (tmp_path / "rep").mkdir()
    _refused(tmp_path, "in.glb", "--report", "rep", needles=("rep", "file"))


def test_json_rows_are_strict_json(tmp_path: Path) -> None:
    _glb(tmp_path / "in.glb")
    proc = kfusd("compress", "in.glb", "--json", "--max-rotation", "inf", cwd=tmp_path)
    assert "Infinity" not in proc.stdout and "NaN" not in proc.stdout
    if proc.returncode == 0:
        json.loads(proc.stdout)


def _file_size_limit(limit: int):
    def apply() -> None:
        import resource
        import signal

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


def _run_limited(folder: Path, limit: int, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run(
        [sys.executable, "-m", "kfusd", "compress", *args],
        cwd=folder,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=_file_size_limit(limit),
    )


def test_report_that_cannot_be_written_takes_the_output_back(tmp_path: Path) -> None:
    """A file-size limit larger than the output (about 1 kB) and smaller than the report (about 4.6 kB): the
    output is written, the report fails, and the output is removed again: exit 2, one line, nothing left."""
    _glb(tmp_path / "in.glb")
    before = tree(tmp_path)
    proc = _run_limited(tmp_path, 3000, "in.glb")
    assert_one_line_error(proc, 2, "in.kf.report.json", "file-size limit")
    assert tree(tmp_path) == before, "an output without its report, or a temporary file, was left behind"


def test_failed_report_restores_the_previous_output_and_report(tmp_path: Path) -> None:
    _glb(tmp_path / "in.glb")
    (tmp_path / "in.kf.glb").write_bytes(b"previous output")
    (tmp_path / "in.kf.report.json").write_text("{}")
    before = tree(tmp_path)
    proc = _run_limited(tmp_path, 3000, "in.glb")
    assert_one_line_error(proc, 2, "in.kf.report.json")
    assert tree(tmp_path) == before


def test_output_that_cannot_be_written_leaves_nothing(tmp_path: Path) -> None:
    _glb(tmp_path / "in.glb")
    before = tree(tmp_path)
    proc = _run_limited(tmp_path, 500, "in.glb")
    assert_one_line_error(proc, 2, "in.kf.glb", "file-size limit")
    assert tree(tmp_path) == before


def test_tiny_time_codes_per_second_writes_nothing(tmp_path: Path) -> None:
    from pipeline_fixtures import dense_usd

    dense_usd(tmp_path / "walk.usda")
    text = (tmp_path / "walk.usda").read_text()
    text = re.sub(r"timeCodesPerSecond = [0-9.e+-]+", "timeCodesPerSecond = 1e-320", text)
    assert "1e-320" in text
    (tmp_path / "walk.usda").write_text(text)
    before = tree(tmp_path)
    proc = kfusd("compress", "walk.usda", cwd=tmp_path)
    assert "Traceback" not in proc.stderr
    assert proc.returncode == 2, proc.stderr
    assert tree(tmp_path) == before
