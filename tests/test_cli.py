"""The ``kfusd`` command line on generated and sample files: outputs and reports, batches (files, folders, globs,
--jobs), --dry-run, --in-place --backup, --json, config files, exit codes and one-line errors, and ``kfusd check``.

Run through ``kfusd.cli.main`` in this process (:func:`builders.cli.kfusd_in_process`: argument parsing to exit
code, stdout and stderr apart, as ``python -m kfusd`` runs it), except the help and usage-error tests, which run
the real ``python -m kfusd`` process (:func:`builders.cli.kfusd_process`) so that the entry point itself and a
process's exit status stay checked here."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from builders.cli import kfusd_in_process, kfusd_process
from builders.pipeline import GLTF_KEYS, USD_KEYS, dense_gltf, dense_usd

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"

ROW_FIELDS = {
    "input",
    "status",
    "exit_code",
    "output",
    "would_write",
    "report",
    "keys_before",
    "keys_after",
    "bytes_before",
    "bytes_after",
    "max_error_m",
    "seconds",
    "config",
}
CHECK_FIELDS = {"input", "status", "exit_code", "passed", "reason", "message", "config"}


def kfusd(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``kfusd ARGS`` in ``cwd``, in this process (:func:`builders.cli.kfusd_in_process`: the same code from argument
    parsing to exit code as ``python -m kfusd``, without a new interpreter's import time)."""
    return kfusd_in_process(*args, cwd=cwd)


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def tree(folder: Path) -> dict[str, str]:
    """Every file below ``folder`` (relative path -> content hash)."""
    return {str(p.relative_to(folder)): digest(p) for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_one_line_error(proc: subprocess.CompletedProcess[str], code: int, *needles: str) -> None:
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("kfusd: error: "), lines[0]
    assert not lines[0].startswith("kfusd: error: kfusd:"), lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def assets(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Dense source files, made once: walk.usda, walk.usdc, wave.glb, wave.gltf (+ wave.bin)."""
    d = tmp_path_factory.mktemp("assets")
    dense_usd(d / "walk.usda")
    dense_usd(d / "walk.usdc")
    dense_gltf(d / "wave.glb")
    dense_gltf(d / "wave.gltf")
    return d


def copy(assets: Path, dest: Path, *names: str) -> list[Path]:
    dest.mkdir(parents=True, exist_ok=True)
    out = []
    for name in names:
        shutil.copy2(assets / name, dest / name)
        if name.endswith(".gltf"):
            shutil.copy2(assets / (name[: -len(".gltf")] + ".bin"), dest)
        out.append(dest / name)
    return out


def keys_of(path: Path, cwd: Path) -> int:
    """Total keys of a file, read back in this process (independent of the compress run's report)."""
    from kfusd.io import open_document

    return sum(c.keys for c in open_document(cwd / path).animations.clips)


# ------------------------------------------------------------------------------------------------ help


def test_help_documents_commands_options_and_exit_codes(tmp_path: Path) -> None:
    top = kfusd_process("--help", cwd=tmp_path)  # the real entry point, python -m kfusd
    assert top.returncode == 0
    for word in ("compress", "check", "convert", "inspect", "exit codes", "pyproject.toml", "kfusd.toml"):
        assert word in top.stdout
    comp = kfusd("compress", "--help", cwd=tmp_path)
    for option in ("--jobs", "--json", "--dry-run", "--in-place", "--backup", "--max-error", "--config", "--no-config"):
        assert option in comp.stdout
    chk = kfusd("check", "--help", cwd=tmp_path)
    for option in ("--max-savings", "--against", "--jobs", "--json"):
        assert option in chk.stdout
    bare = kfusd_process(cwd=tmp_path)
    assert bare.returncode == 2 and "usage" in bare.stderr


# ------------------------------------------------------------------------------------------------ compress


def test_compress_one_usd_default_output_report_and_untouched_input(assets: Path, tmp_path: Path) -> None:
    (src,) = copy(assets, tmp_path, "walk.usda")
    before = digest(src)
    proc = kfusd("compress", "walk.usda", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out, report_path = tmp_path / "walk.kf.usda", tmp_path / "walk.kf.report.json"
    assert out.is_file() and report_path.is_file()
    assert digest(src) == before
    report = json.loads(report_path.read_text())
    assert report["input"]["path"].endswith("walk.usda") and report["output"]["path"].endswith("walk.kf.usda")
    assert 0 < report["keys_after"] < report["keys_before"] == USD_KEYS
    assert keys_of(out, tmp_path) == report["keys_after"]
    assert "walk.usda -> " in proc.stderr and f"keys {USD_KEYS} -> " in proc.stderr
    assert proc.stdout == ""


def test_compress_glb_with_output_option(assets: Path, tmp_path: Path) -> None:
    copy(assets, tmp_path, "wave.glb")
    proc = kfusd("compress", "wave.glb", "-o", "web.glb", "--max-error", "0.5mm", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "web.report.json").read_text())
    assert report["options"]["max_error_m"] == pytest.approx(0.0005)
    assert report["output"]["bytes"] == (tmp_path / "web.glb").stat().st_size < (tmp_path / "wave.glb").stat().st_size
    assert not (tmp_path / "wave.kf.glb").exists()


def test_batch_of_files_folder_and_glob_with_two_jobs_and_json(assets: Path, tmp_path: Path) -> None:
    copy(assets, tmp_path, "walk.usda")
    copy(assets, tmp_path / "shots" / "a", "walk.usdc", "wave.gltf")
    copy(assets, tmp_path / "web", "wave.glb")
    shutil.copy2(assets / "walk.usda", tmp_path / "shots" / "old.kf.usda")  # an earlier output: skipped
    (tmp_path / "shots" / "notes.txt").write_text("not animation")  # not a supported file: skipped
    proc = kfusd("compress", "walk.usda", "shots", "web/*.glb", "--jobs", "2", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["command"] == "compress"
    inputs = [Path(r["input"]).as_posix() for r in data["results"]]
    assert inputs == ["walk.usda", "shots/a/walk.usdc", "shots/a/wave.gltf", "web/wave.glb"]
    for row in data["results"]:
        assert set(row) >= ROW_FIELDS, set(row) ^ ROW_FIELDS
        assert row["status"] == "ok" and row["exit_code"] == 0
        assert (tmp_path / row["output"]).is_file() and (tmp_path / row["report"]).is_file()
        assert 0 < row["keys_after"] < row["keys_before"]
        assert row["bytes_after"] > 0 and row["bytes_before"] > 0
        assert 0 <= row["max_error_m"] <= 0.001
        assert row["would_write"] is None
    assert (tmp_path / "shots" / "a" / "wave.kf.gltf").is_file() and (
        tmp_path / "shots" / "a" / "wave.kf.bin"
    ).is_file()
    # --json keeps stderr free of summaries: scripts read stdout, people read errors
    assert proc.stderr == ""


def test_dry_run_writes_nothing_and_says_what_it_would_write(assets: Path, tmp_path: Path) -> None:
    copy(assets, tmp_path, "walk.usda", "wave.glb", "wave.gltf")
    before = tree(tmp_path)
    proc = kfusd("compress", ".", "--dry-run", "--json", "--jobs", "2", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert tree(tmp_path) == before
    rows = json.loads(proc.stdout)["results"]
    assert sorted(Path(r["would_write"]).name for r in rows) == ["walk.kf.usda", "wave.kf.glb", "wave.kf.gltf"]
    assert all(r["output"] is None and r["report"] is None and r["keys_after"] < r["keys_before"] for r in rows)
    in_place = kfusd("compress", "walk.usda", "--dry-run", "--in-place", "--backup", cwd=tmp_path)
    assert in_place.returncode == 0, in_place.stderr
    assert tree(tmp_path) == before


def test_in_place_with_backup_usd_and_gltf_with_its_bin(assets: Path, tmp_path: Path) -> None:
    copy(assets, tmp_path, "walk.usda", "wave.gltf")
    originals = {name: (tmp_path / name).read_bytes() for name in ("walk.usda", "wave.gltf", "wave.bin")}
    proc = kfusd("compress", "walk.usda", "wave.gltf", "--in-place", "--backup", "-q", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    for name, data in originals.items():
        assert (tmp_path / f"{name}.bak").read_bytes() == data
    assert (tmp_path / "walk.usda").read_bytes() != originals["walk.usda"]
    assert keys_of(tmp_path / "walk.usda", tmp_path) < USD_KEYS
    assert keys_of(tmp_path / "wave.gltf", tmp_path) < GLTF_KEYS
    assert not (tmp_path / "walk.kf.usda").exists()
    # the backups are the originals: renamed back, they read as the dense files again
    restored = tmp_path / "restored"
    restored.mkdir()
    for name in originals:
        shutil.copy2(tmp_path / f"{name}.bak", restored / name)
    assert (
        keys_of(restored / "walk.usda", tmp_path) == USD_KEYS and keys_of(restored / "wave.gltf", tmp_path) == GLTF_KEYS
    )


def test_same_input_and_options_give_identical_output(assets: Path, tmp_path: Path) -> None:
    copy(assets, tmp_path, "walk.usdc", "wave.glb")
    kfusd("compress", "walk.usdc", "wave.glb", "-q", cwd=tmp_path)
    first = {n: digest(tmp_path / n) for n in ("walk.kf.usdc", "wave.kf.glb")}
    proc = kfusd("compress", "walk.usdc", "wave.glb", "-q", "--jobs", "2", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert {n: digest(tmp_path / n) for n in first} == first


# ------------------------------------------------------------------------------------------------ config


def test_config_found_upward_and_command_line_wins(assets: Path, tmp_path: Path) -> None:
    studio = tmp_path / "studio"
    shot = studio / "seq" / "sh010"
    copy(assets, shot, "walk.usda")
    (studio / "kfusd.toml").write_text('max_error = "2cm"\ncheck_max_savings = 0.5\n')
    # a nearer pyproject.toml without [tool.kfusd] is passed over
    (studio / "seq" / "pyproject.toml").write_text('[project]\nname = "not-kfusd"\n')
    proc = kfusd("compress", shot / "walk.usda", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((shot / "walk.kf.report.json").read_text())
    assert report["options"]["max_error_m"] == pytest.approx(0.02)
    assert report["config"] == str((studio / "kfusd.toml").resolve())
    loose_keys = report["keys_after"]

    proc = kfusd("compress", shot / "walk.usda", "--max-error", "0.2mm", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((shot / "walk.kf.report.json").read_text())
    assert report["options"]["max_error_m"] == pytest.approx(0.0002)
    assert report["keys_after"] > loose_keys

    # [tool.kfusd] in a pyproject.toml nearer the file wins over the kfusd.toml further up
    (studio / "seq" / "pyproject.toml").write_text('[project]\nname = "x"\n[tool.kfusd]\nmax_error = "0.5cm"\n')
    proc = kfusd("compress", shot / "walk.usda", "--dry-run", "--json", cwd=tmp_path)
    row = json.loads(proc.stdout)["results"][0]
    assert row["config"] == str((studio / "seq" / "pyproject.toml").resolve())
    proc = kfusd("compress", shot / "walk.usda", "--dry-run", "--json", "--no-config", cwd=tmp_path)
    assert json.loads(proc.stdout)["results"][0]["config"] is None

    # the check policy comes from the config too: 50% allowed here
    proc = kfusd("check", shot / "walk.usda", "--json", "--config", studio / "kfusd.toml", cwd=tmp_path)
    row = json.loads(proc.stdout)["results"][0]
    assert row["config"] == str(studio / "kfusd.toml")
    assert ("allows 50%" in row["reason"]) or row["passed"]


def test_bad_config_is_a_one_line_usage_error(assets: Path, tmp_path: Path) -> None:
    copy(assets, tmp_path, "walk.usda")
    (tmp_path / "kfusd.toml").write_text('max_eror = "1mm"\n')
    proc = kfusd("compress", "walk.usda", cwd=tmp_path)
    assert_one_line_error(proc, 2, "kfusd.toml", "unknown config key 'max_eror'")
    assert not (tmp_path / "walk.kf.usda").exists()
    (tmp_path / "kfusd.toml").write_text("max_error = [1\n")
    assert_one_line_error(kfusd("compress", "walk.usda", cwd=tmp_path), 2, "cannot read config")


# ------------------------------------------------------------------------------------------------ exit codes


@pytest.mark.parametrize(
    ("name", "content", "needle"),
    [
        ("missing.usda", None, "no such file"),
        ("broken.glb", b"glTF\x02\x00\x00\x00garbage", "broken.glb"),
        ("broken.usda", b"#usda 1.0\n(\n  this is not usd\n", "broken.usda"),
        ("notes.txt", b"hello", "unsupported file type"),
    ],
)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(
    tmp_path: Path, name: str, content: bytes | None, needle: str
) -> None:
    if content is not None:
        (tmp_path / name).write_bytes(content)
    before = tree(tmp_path)
    proc = kfusd("compress", name, "-o", "out" + Path(name).suffix, cwd=tmp_path)
    assert_one_line_error(proc, 2, needle)
    assert tree(tmp_path) == before


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["compress", "walk.usda", "--max-error", "lots"], "not a length"),
        (["compress", "walk.usda", "wave.glb", "-o", "x.usda"], "-o/--output names one file"),
        (["compress", "walk.usda", "--backup"], "--backup only applies with --in-place"),
        (["compress", "walk.usda", "--in-place", "-o", "x.usda"], "exclude each other"),
        (["compress", "walk.usda", "--jobs", "0"], "--jobs"),
        (["compress", "walk.usda", "--keep", "1.5"], "--keep"),
        (["compress", "walk.usda", "--json", "--report", "-"], "stdout"),
        (["compress", "nothing-*.usda"], "no USD, glTF or BVH file matches"),
        (["compress", "walk.usda", "-o", "no/such/dir/x.usda"], "output folder does not exist"),
    ],
)
def test_bad_usage_exits_2_with_one_line_and_writes_nothing(
    assets: Path, tmp_path: Path, args: list[str], needle: str
) -> None:
    copy(assets, tmp_path, "walk.usda", "wave.glb")
    before = tree(tmp_path)
    assert_one_line_error(kfusd(*args, cwd=tmp_path), 2, needle)
    assert tree(tmp_path) == before


def test_unknown_option_is_usage_exit_2(tmp_path: Path) -> None:
    proc = kfusd_process("compress", "x.usda", "--frobnicate", cwd=tmp_path)  # the process's own exit status
    assert proc.returncode == 2 and "unrecognized arguments: --frobnicate" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_bad_file_in_a_batch_does_not_stop_the_others(assets: Path, tmp_path: Path) -> None:
    copy(assets, tmp_path, "walk.usda", "wave.glb")
    (tmp_path / "broken.glb").write_bytes(b"not a glb at all")
    proc = kfusd("compress", "broken.glb", "walk.usda", "wave.glb", "--jobs", "2", "--json", cwd=tmp_path)
    assert proc.returncode == 2
    rows = json.loads(proc.stdout)["results"]
    assert [r["status"] for r in rows] == ["error", "ok", "ok"]
    assert rows[0]["exit_code"] == 2 and "broken.glb" in rows[0]["message"]
    assert (tmp_path / "walk.kf.usda").is_file() and (tmp_path / "wave.kf.glb").is_file()
    assert not (tmp_path / "broken.kf.glb").exists()
    assert_one_line_error(proc, 2, "broken.glb")


# ------------------------------------------------------------------------------------------------ check


def test_check_fails_on_dense_asset_and_passes_on_its_thinned_output(assets: Path, tmp_path: Path) -> None:
    copy(assets, tmp_path, "walk.usda", "wave.glb")
    before = tree(tmp_path)
    proc = kfusd("check", "walk.usda", "wave.glb", cwd=tmp_path)
    assert proc.returncode == 1
    assert tree(tmp_path) == before
    lines = proc.stderr.splitlines()
    assert len(lines) == 2, proc.stderr
    for line, name in zip(lines, ("walk.usda", "wave.glb"), strict=True):
        assert line.startswith(f"{name}: FAIL: could still shed ") and "run kfusd compress" in line

    assert kfusd("compress", "walk.usda", "wave.glb", "-q", cwd=tmp_path).returncode == 0
    proc = kfusd("check", "walk.kf.usda", "wave.kf.glb", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = json.loads(proc.stdout)["results"]
    for row in rows:
        assert CHECK_FIELDS | {"keys", "keys_at_tolerance", "sheddable"} <= set(row)
        assert row["passed"] and row["status"] == "ok" and row["sheddable"] <= 0.20

    # one failing file among passing ones: exit 1, only the failure printed under -q
    proc = kfusd("check", "walk.kf.usda", "walk.usda", "-q", cwd=tmp_path)
    assert proc.returncode == 1
    assert [ln.split(":")[0] for ln in proc.stderr.splitlines()] == ["walk.usda"]


def test_check_against_source_uses_the_error_budget(assets: Path, tmp_path: Path) -> None:
    copy(assets, tmp_path, "walk.usda")
    assert kfusd("compress", "walk.usda", "-o", "fine.usda", "-q", cwd=tmp_path).returncode == 0
    assert kfusd("compress", "walk.usda", "-o", "coarse.usda", "--max-error", "3cm", "-q", cwd=tmp_path).returncode == 0
    ok = kfusd("check", "fine.usda", "--against", "walk.usda", "--json", cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    row = json.loads(ok.stdout)["results"][0]
    assert row["passed"] and row["max_error_m"] <= 0.001 and row["against"] == "walk.usda"
    bad = kfusd("check", "coarse.usda", "--against", "walk.usda", cwd=tmp_path)
    assert bad.returncode == 1
    (line,) = bad.stderr.splitlines()
    assert line.startswith("coarse.usda: FAIL: error against walk.usda is ") and "over the 1 mm budget" in line
    # the same file is within a looser budget
    assert kfusd("check", "coarse.usda", "--against", "walk.usda", "--max-error", "3cm", cwd=tmp_path).returncode == 0
    # a file that is not a version of SOURCE fails, it is not compared
    copy(assets, tmp_path, "wave.glb")
    other = kfusd("check", "wave.glb", "--against", "walk.usda", cwd=tmp_path)
    assert other.returncode == 1 and "is not a conversion of walk.usda" in other.stderr


def test_check_of_unreadable_file_exits_2(tmp_path: Path) -> None:
    (tmp_path / "broken.usdc").write_bytes(b"PXR-USDC garbage")
    assert_one_line_error(kfusd("check", "broken.usdc", cwd=tmp_path), 2, "broken.usdc")


# ------------------------------------------------------------------------------------------------ samples


SAMPLE_FILES = ["cmu_131_01_short.usda", "cmu_131_01_short.glb", "cmu_131_01_short.bvh"]


@pytest.mark.skipif(not all((SAMPLES / n).is_file() for n in SAMPLE_FILES), reason="samples/ not built yet")
def test_samples_batch(tmp_path: Path) -> None:
    for name in SAMPLE_FILES:
        shutil.copy2(SAMPLES / name, tmp_path / name)
    before = {n: digest(tmp_path / n) for n in SAMPLE_FILES}
    proc = kfusd("compress", *SAMPLE_FILES, "--jobs", "2", "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = {Path(r["input"]).name: r for r in json.loads(proc.stdout)["results"]}
    assert {n: digest(tmp_path / n) for n in SAMPLE_FILES} == before
    for name in ("cmu_131_01_short.usda", "cmu_131_01_short.glb"):
        assert rows[name]["keys_after"] < rows[name]["keys_before"]
        assert (tmp_path / rows[name]["output"]).is_file()
    # BVH: USD by default, beside it; cmu_131_01_short.usda writes cmu_131_01_short.kf.usda, so the BVH's output
    # takes its whole name (issue 14.8)
    assert Path(rows["cmu_131_01_short.bvh"]["output"]).name == "cmu_131_01_short.bvh.kf.usda"
    assert len({r["output"] for r in rows.values()}) == 3
    # one stem, three files: each report is named after its input, none overwrites another
    reports = sorted(Path(r["report"]).name for r in rows.values())
    assert reports == [f"{name}.kf.report.json" for name in sorted(SAMPLE_FILES)]
    for row in rows.values():
        assert json.loads((tmp_path / row["report"]).read_text())["input"]["path"] == row["input"]
    proc = kfusd("compress", "cmu_131_01_short.bvh", "-o", "clip.glb", "-q", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert kfusd("check", "clip.glb", cwd=tmp_path).returncode == 0
    assert_one_line_error(kfusd("compress", "cmu_131_01_short.bvh", "--in-place", cwd=tmp_path), 2, "BVH")


# ------------------------------------------------------------------------------------------------ batch runner


def _die() -> None:
    """A worker initializer that kills its process (as a crash in native code would)."""
    os._exit(7)


def test_run_jobs_keeps_order_through_any_executor_and_turns_a_dead_worker_into_error_rows(assets: Path) -> None:
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

    from kfusd.batch import Job, run_jobs
    from kfusd.compress import CompressOptions

    jobs = [
        Job("compress", assets / name, CompressOptions(), dry_run=True)
        for name in ("wave.glb", "absent.glb", "walk.usda")
    ]
    here = run_jobs(jobs, None)
    assert [r["input"] for r in here] == [str(j.path) for j in jobs]
    assert [r["status"] for r in here] == ["ok", "error", "ok"]
    with ThreadPoolExecutor(1) as pool:  # USD captures fd 2: one document at a time
        threaded = run_jobs(jobs, pool)
    assert [(r["status"], r.get("keys_after")) for r in threaded] == [(r["status"], r.get("keys_after")) for r in here]
    with ProcessPoolExecutor(1, initializer=_die) as pool:
        dead = run_jobs(jobs, pool)
    assert [r["status"] for r in dead] == ["error"] * 3
    assert all("worker process died" in r["message"] and r["exit_code"] == 3 for r in dead)
    assert [r["input"] for r in dead] == [str(j.path) for j in jobs]
