"""The CLI never replaces a file it reads, never writes two things to one path, and never leaves a partial
output: every case runs the real ``kfusd`` command line (``kfusd.cli.main``, in this process with stdout and stderr
captured at the file-descriptor level; in a subprocess where a process limit is the point) (issue 19, classes 1
and 2)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from builders.cli import kfusd_in_process
from robustness_helpers import ROOT, assert_one_line_error, glb_bytes, small_gltf_doc, tree, write_gltf
from robustness_helpers import kfusd as kfusd_process


def kfusd(*args: str | os.PathLike[str], cwd: Path, **process: object) -> subprocess.CompletedProcess[str]:
    """``kfusd ARGS`` in ``cwd``: in this process (:func:`builders.cli.kfusd_in_process`, stdout and stderr captured
    at the file-descriptor level as a subprocess's would be), or, when a process setting is asked for (a memory
    limit, an audit log, an environment), a fresh audited Python (:func:`robustness_helpers.kfusd`)."""
    if process:
        return kfusd_process(*args, cwd=cwd, **process)  # type: ignore[arg-type]
    return kfusd_in_process(*args, cwd=cwd)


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
    """shot.usda references anim.usda, whose thinned copy the writer names shot.kf.anim.usda: on a rerun (the
    output shot.kf.usda exists) that name is this output's own earlier copy and is replaced; with shot.kf.anim.usda
    itself an input of the same run, that copy would replace a file the run reads; the writer refuses it."""
    pxr = pytest.importorskip("pxr")
    from builders.pipeline import dense_usd

    dense_usd(tmp_path / "anim.usda")
    shot = pxr.Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    prim = shot.DefinePrim("/Char")
    prim.GetReferences().AddReference("./anim.usda")
    shot.SetDefaultPrim(prim)
    shot.GetRootLayer().Save()
    src = pxr.Usd.Stage.Open(str(tmp_path / "anim.usda"))
    src.SetDefaultPrim(src.GetPseudoRoot().GetChildren()[0])
    src.GetRootLayer().Save()
    shutil.copy(tmp_path / "anim.usda", tmp_path / "shot.kf.anim.usda")
    guarded = tmp_path / "shot.kf.anim.usda"
    before = guarded.read_bytes()
    shutil.copy(tmp_path / "shot.usda", tmp_path / "shot.kf.usda")  # an earlier output: this is a rerun
    earlier = (tmp_path / "shot.kf.usda").read_bytes()
    proc = kfusd("compress", "shot.usda", "shot.kf.anim.usda", "-q", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("kfusd: error:")]
    assert len(errors) == 1 and "shot.kf.anim.usda" in errors[0], proc.stderr
    assert guarded.read_bytes() == before
    assert (tmp_path / "shot.kf.usda").read_bytes() == earlier


def _shot(folder: Path, name: str, anim: str = "anim.usda") -> None:
    from pxr import Usd

    stage = Usd.Stage.CreateNew(str(folder / name))
    prim = stage.DefinePrim("/Char")
    prim.GetReferences().AddReference(f"./{anim}")
    stage.SetDefaultPrim(prim)
    stage.GetRootLayer().Save()


def _anim(folder: Path) -> None:
    from builders.pipeline import dense_usd
    from pxr import Usd

    dense_usd(folder / "anim.usda")
    src = Usd.Stage.Open(str(folder / "anim.usda"))
    src.SetDefaultPrim(src.GetPseudoRoot().GetChildren()[0])
    src.GetRootLayer().Save()


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_two_shots_of_one_batch_never_replace_each_others_layer_copy(tmp_path: Path, jobs: str) -> None:
    """shotA.usda and shotB.usda reference one anim.usda: each output gets its own thinned copy, named after it
    (shotA.kf.anim.usda, shotB.kf.anim.usda), so neither replaces the other's whatever the order the jobs run in,
    each shot composes the copy made for it, and no claim marker is left."""
    pytest.importorskip("pxr")
    from pxr import Sdf

    _anim(tmp_path)
    _shot(tmp_path, "shotA.usda")
    _shot(tmp_path, "shotB.usda")
    proc = kfusd("compress", "shotA.usda", "shotB.usda", "--jobs", jobs, "-q", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    for shot in ("shotA", "shotB"):
        root = Sdf.Layer.OpenAsAnonymous(str(tmp_path / f"{shot}.kf.usda"))
        refs = root.GetPrimAtPath("/Char").referenceList.prependedItems
        assert [r.assetPath for r in refs] == [f"./{shot}.kf.anim.usda"]
        assert (tmp_path / f"{shot}.kf.anim.usda").is_file()
    assert (tmp_path / "shotA.kf.anim.usda").read_bytes() == (tmp_path / "shotB.kf.anim.usda").read_bytes()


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
    from builders.pipeline import dense_usd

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


# ------------------------------------------------------------------------------ issue 14.7: in-place sizes


@pytest.mark.parametrize("name", ["clip.glb", "scene.gltf"])
def test_in_place_reports_the_inputs_bytes_before_it_was_replaced(tmp_path: Path, name: str) -> None:
    doc, blob = small_gltf_doc(48)
    if name.endswith(".glb"):
        (tmp_path / name).write_bytes(glb_bytes(doc, bytes(blob)))
        files = [tmp_path / name]
    else:
        write_gltf(tmp_path / name, doc, bytes(blob))
        files = [tmp_path / name, tmp_path / "scene.bin"]
    before = sum(f.stat().st_size for f in files)
    proc = kfusd("compress", name, "--in-place", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    row = json.loads(proc.stdout)["results"][0]
    after = sum(f.stat().st_size for f in files)
    assert after != before  # the input was rewritten
    assert row["bytes_before"] == before
    assert row["bytes_after"] == after
    report = json.loads((tmp_path / f"{Path(name).stem}.report.json").read_text())
    assert report["input"]["bytes"] == before and report["output"]["bytes"] == after
    assert sum(f["bytes"] for f in report["input"]["files"]) == before


# ------------------------------------------------------------------------------ class 6: log injection

FORGED = "\nkfusd: error: forged"


def _assert_no_forged_line(text: str) -> None:
    assert "\x1b" not in text and "\r" not in text
    for line in text.splitlines():
        assert not line.startswith("kfusd: error: forged"), text
        assert not line.startswith("forged"), text


def _crafted_glb(path: Path) -> Path:
    doc, blob = small_gltf_doc(24)
    doc["animations"][0]["name"] = "wave" + FORGED + "\x1b[2J\r\u202e"
    doc["nodes"][1]["name"] = "arm" + FORGED + "\x1b]0;title\x07"
    path.write_bytes(glb_bytes(doc, bytes(blob)))
    return path


def test_crafted_animation_and_joint_names_print_on_one_line(tmp_path: Path) -> None:
    _crafted_glb(tmp_path / "in.glb")
    proc = kfusd("compress", "in.glb", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    _assert_no_forged_line(proc.stderr)
    assert "wave\\nkfusd: error: forged\\x1b[2J" in proc.stderr
    proc = kfusd("inspect", "in.glb", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    _assert_no_forged_line(proc.stdout + proc.stderr)
    proc = kfusd("report", "in.kf.report.json", cwd=tmp_path)
    _assert_no_forged_line(proc.stdout + proc.stderr)


def test_crafted_file_name_in_an_error_is_one_line(tmp_path: Path) -> None:
    name = "x" + FORGED + "\x1b[31m.glb"
    (tmp_path / name).write_bytes(b"not a glb")
    proc = kfusd("compress", name, cwd=tmp_path)
    line = assert_one_line_error(proc, 2)
    assert "\\nkfusd: error: forged" in line
    _assert_no_forged_line(proc.stderr)
    proc = kfusd("inspect", name, cwd=tmp_path)
    assert_one_line_error(proc, 2)


def test_crafted_name_in_a_batch_of_two_and_in_json(tmp_path: Path) -> None:
    _crafted_glb(tmp_path / "a.glb")
    (tmp_path / ("b" + FORGED + ".glb")).write_bytes(b"junk")
    proc = kfusd("compress", str(tmp_path), "--jobs", "2", cwd=tmp_path)
    assert proc.returncode == 2
    _assert_no_forged_line(proc.stderr)
    assert sum(ln.startswith("kfusd: error:") for ln in proc.stderr.splitlines()) == 1
    proc = kfusd("compress", str(tmp_path), "--json", "--dry-run", cwd=tmp_path)
    rows = json.loads(proc.stdout)["results"]
    assert any("forged" in r.get("message", "") for r in rows)


def test_lone_surrogate_in_a_name_never_crashes_the_output(tmp_path: Path) -> None:
    doc, blob = small_gltf_doc(24)
    text = json.dumps(doc).replace('"wave"', '"wave\\ud800"')
    doc2 = json.loads(text)
    (tmp_path / "in.glb").write_bytes(glb_bytes(doc2, bytes(blob)))
    for args in (("inspect", "in.glb"), ("compress", "in.glb")):
        proc = kfusd(*args, cwd=tmp_path)
        assert "Traceback" not in proc.stderr, proc.stderr
        assert proc.returncode in (0, 2), proc.stderr
        _assert_no_forged_line(proc.stdout + proc.stderr)


# ------------------------------------------------------------------------------ classes 5, 9, 19.4: the machine


def _peak_rss_mib(folder: Path, *args: str) -> tuple[subprocess.CompletedProcess[str], float]:
    """Run the CLI from a fresh Python whose only child is that kfusd process, so that its
    ``getrusage(RUSAGE_CHILDREN).ru_maxrss`` is kfusd's own peak RSS (KiB on Linux); RLIMIT_AS 2 GiB."""
    code = (
        "import resource, subprocess, sys\n"
        "lim = lambda: resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))\n"
        "p = subprocess.run([sys.executable, '-m', 'kfusd', *sys.argv[1:]], capture_output=True, text=True,"
        " preexec_fn=lim)\n"
        "sys.stderr.write(p.stderr)\n"
        "print(p.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run(
        [sys.executable, "-c", code, *args], cwd=folder, env=env, capture_output=True, text=True, timeout=300
    )
    rc, rss = proc.stdout.split()
    return subprocess.CompletedProcess(proc.args, int(rc), "", proc.stderr), int(rss) / 1024


def test_forged_provenance_grid_is_capped_and_memory_stays_small(tmp_path: Path) -> None:
    """extras.kfusd claiming a 1 Hz grid over 10^6 s on a 24-key, 1.8 kB glb: the grid is not used (a note says so)
    and kfusd's peak RSS stays that of a small file: 124 MiB measured, against 544 MiB and 8 s at abb0e7d for
    this two-joint file (3.8 GB for the issue's larger one, issue 19.4)."""
    import numpy as np

    doc, blob = small_gltf_doc(24)
    times = np.linspace(0.0, 1e6, 24).astype("<f4")
    blob[0 : times.nbytes] = times.tobytes()
    doc["accessors"][0]["min"], doc["accessors"][0]["max"] = [0.0], [1e6]
    doc["animations"][0]["extras"] = {
        "kfusd": {"version": 1, "max_error_m": 0.01, "error_m": 0.0001, "weights_error": 0.0, "sample_rate_hz": 1.0}
    }
    (tmp_path / "forged.glb").write_bytes(glb_bytes(doc, bytes(blob)))
    assert (tmp_path / "forged.glb").stat().st_size < 10_000
    proc, peak = _peak_rss_mib(tmp_path, "compress", "forged.glb", "--max-error", "1cm")
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 0, proc.stderr
    assert "recorded sample rate" in proc.stderr and "not used" in proc.stderr, proc.stderr
    assert peak < 300, f"peak RSS {peak:.0f} MiB for a {(tmp_path / 'forged.glb').stat().st_size} B file"


def test_numpy_warnings_on_odd_but_valid_input_become_one_clean_note(tmp_path: Path) -> None:
    text = (ROOT / "samples" / "cmu_131_01_short.usda").read_text()
    text, n = re.subn(r"metersPerUnit = [0-9.e-]+", "metersPerUnit = 1e-300", text)
    assert n == 1
    (tmp_path / "tiny_units.usda").write_text(text)
    proc = kfusd("compress", "tiny_units.usda", cwd=tmp_path)
    assert "RuntimeWarning" not in proc.stderr and ".py:" not in proc.stderr, proc.stderr
    if proc.returncode == 2:  # the reader may refuse such units: then in one line
        assert_one_line_error(proc, 2, "metersPerUnit")
    else:
        assert proc.returncode == 0, proc.stderr
        assert sum("floating point" in ln for ln in proc.stderr.splitlines()) <= 1


def test_symlink_loops_in_a_folder_are_skipped_with_a_note_and_given_alone_are_one_line(tmp_path: Path) -> None:
    _glb(tmp_path / "real.glb")
    (tmp_path / "a.glb").symlink_to("b.glb")
    (tmp_path / "b.glb").symlink_to("a.glb")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "up").symlink_to("..")
    proc = kfusd("compress", ".", "--dry-run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "skipped a.glb: a symlink loop" in proc.stderr.replace("./", "")
    proc = kfusd("compress", "a.glb", cwd=tmp_path)
    assert_one_line_error(proc, 2, "a.glb", "symlink loop")


def _mount_tmpfs(where: Path, options: str) -> bool:
    where.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True)
    return proc.returncode == 0


@pytest.mark.parametrize("fmt", ["glb", "usda"])
def test_disk_full_and_read_only_folder_are_one_short_line(tmp_path: Path, fmt: str) -> None:
    """A tmpfs with room for the input and 24 kB more (disk full) and a read-only remount of it: one line, exit 2,
    no pxr error dump, nothing left. Needs permission to mount (root in a container); otherwise a chmod 555
    folder stands in for read-only."""
    from builders.pipeline import dense_usd

    src = tmp_path / f"src.{fmt}"
    if fmt == "glb":
        shutil.copy(ROOT / "samples" / "cmu_131_01_short.glb", src)
    else:
        dense_usd(src, n_frames=400)
    disk = tmp_path / "disk"
    mounted = os.geteuid() == 0 and _mount_tmpfs(disk, f"size={src.stat().st_size // 1024 + 28}k")
    if not mounted:
        if os.geteuid() == 0:
            pytest.skip("cannot mount a tmpfs here, and root ignores folder permissions")
        disk.mkdir(exist_ok=True)
    try:
        shutil.copy(src, disk / src.name)
        if mounted:
            proc = kfusd("compress", src.name, cwd=disk)
            line = assert_one_line_error(proc, 2, "No space left")
            assert len(line) < 400 and "pxrInternal" not in line, line
            assert sorted(p.name for p in disk.iterdir()) == [src.name]
            subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True)
        else:
            disk.chmod(0o555)
        proc = kfusd("compress", src.name, cwd=disk)
        line = assert_one_line_error(proc, 2)
        assert "Read-only" in line or "Permission denied" in line, line
        assert len(line) < 400 and "pxrInternal" not in line, line
        assert sorted(p.name for p in disk.iterdir()) == [src.name]
    finally:
        if mounted:
            subprocess.run(["umount", str(disk)], check=False)
        else:
            disk.chmod(0o755)
