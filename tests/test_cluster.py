"""Issue 15: a batch on a real Dask LocalCluster (worker processes), ``--resume``, and a worker that dies mid-file.

The CLI runs for real on a handful of small corpus files copied into a temporary folder: in a subprocess
(``python -m kfusd``) for every run on a Dask scheduler, in this process (``builders.cli.kfusd_in_process``, the
same ``main``) for the local ``--jobs 1`` and serial runs the cluster's results are compared with. Most tests
send the files to one LocalCluster of 2 worker processes started here (``--scheduler tcp://...``); the
killed-worker test starts its own (``--scheduler local:2``), since the kill hook is read from the environment the
workers start in. Dask is optional: these tests skip where it is not installed,
and fail instead under ``KFUSD_REQUIRE_INTEGRATIONS=1`` (as .ci/run sets).
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from builders.cli import kfusd_in_process

from kfusd.resume import stamp

ROOT = Path(__file__).resolve().parents[1]

CORPUS_FILES = [
    "gltf/AnimatedMorphCube.glb",
    "gltf/BoxAnimated.glb",
    "gltf/SimpleSkin.gltf",
    "gltf/AnimatedMorphCube_Quantized/AnimatedMorphCube.gltf",
    "gltf/AnimatedMorphCube_Quantized/AnimatedMorphCube.bin",
    "usd/RiggedSimple.usdz",
    "usd/openusd_bakeSkinning_lbs.usda",
]
"""Small files of every kind the writers handle: .glb, .gltf with embedded and with external buffers, .usdz,
.usda, and a BVH sample from samples/ (written as .kf.usda)."""

TIMINGS = ("seconds", "wall_seconds")


def need_dask() -> None:
    """Skip (or fail under KFUSD_REQUIRE_INTEGRATIONS=1) when dask.distributed is not installed."""
    if importlib.util.find_spec("distributed") is None:
        msg = "dask is not installed (pip install 'kfusd[dask]')"
        if os.environ.get("KFUSD_REQUIRE_INTEGRATIONS") == "1":
            pytest.fail(msg)
        pytest.skip(msg)


def kfusd(*args: str | Path, cwd: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``python -m kfusd ARGS`` in ``cwd`` with this checkout importable."""
    full = {**os.environ, **(env or {}), "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run(
        [sys.executable, "-m", "kfusd", *map(str, args)], cwd=cwd, env=full, capture_output=True, text=True, timeout=300
    )


def rows_of(proc: subprocess.CompletedProcess[str]) -> list[dict]:
    assert "Traceback" not in proc.stderr, proc.stderr
    return json.loads(proc.stdout)["results"]


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def outputs(folder: Path) -> dict[str, str]:
    """Every file kfusd wrote below ``folder`` (``*.kf.*`` and reports), relative path -> content hash, with the
    reports' timings left out (the only bytes that differ between two runs), and the note a run that replaced an
    earlier output adds ("replaced X (written before)"), and ``folder`` named LIBRARY in them."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if not p.is_file() or ".kf" not in p.name or p.name.startswith("."):
            continue
        if p.name.endswith(".report.json"):
            data = without_timings(json.loads(p.read_text()))
            data["warnings"] = [w for w in data["warnings"] if not w["message"].startswith("replaced ")]
            report = json.dumps(data)
            out[str(p.relative_to(folder))] = report.replace(str(folder), "LIBRARY")
        else:
            out[str(p.relative_to(folder))] = digest(p)
    return out


def without_timings(x):
    if isinstance(x, dict):
        return {k: without_timings(v) for k, v in x.items() if k not in TIMINGS}
    if isinstance(x, list):
        return [without_timings(v) for v in x]
    return x


def make_library(corpus: Path, dest: Path) -> Path:
    """A copy of the test files in ``dest`` (written now, so every input is older than what kfusd writes)."""
    for rel in CORPUS_FILES:
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(corpus / rel, target)
    shutil.copyfile(ROOT / "samples" / "cmu_131_01_short.bvh", dest / "bvh" / "cmu_131_01_short.bvh")
    return dest


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    """The address of a LocalCluster of 2 worker processes (1 thread each), for this module's tests."""
    need_dask()
    import logging

    import distributed

    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.ERROR
        ) as cluster,
        distributed.Client(cluster),
    ):
        yield cluster.scheduler_address


@pytest.fixture(scope="module")
def reference(corpus: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict], dict[str, str]]:
    """The library compressed locally with ``--jobs 1``: (folder, JSON rows, written files)."""
    (tmp_path_factory.getbasetemp() / "ref" / "bvh").mkdir(parents=True)
    lib = make_library(corpus, tmp_path_factory.getbasetemp() / "ref")
    proc = kfusd_in_process("compress", lib, "--jobs", "1", "--json", cwd=lib)
    assert proc.returncode == 0, proc.stderr
    return lib, rows_of(proc), outputs(lib)


def library(corpus: Path, tmp_path: Path) -> Path:
    (tmp_path / "lib" / "bvh").mkdir(parents=True)
    return make_library(corpus, tmp_path / "lib")


def moved(rows: list[dict], old: Path, new: Path) -> list[dict]:
    """``rows`` with paths under ``old`` named under ``new`` and timings left out."""
    return without_timings(json.loads(json.dumps(rows).replace(str(old), str(new))))


@pytest.mark.corpus
@pytest.mark.dask
def test_cluster_gives_the_rows_and_bytes_of_a_local_run(scheduler: str, reference, corpus: Path, tmp_path: Path):
    ref_dir, ref_rows, ref_files = reference
    lib = library(corpus, tmp_path)
    proc = kfusd("compress", lib, "--scheduler", scheduler, "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = rows_of(proc)
    assert len(rows) == 7
    assert without_timings(rows) == moved(ref_rows, ref_dir, lib)
    assert outputs(lib) == ref_files
    assert not [p for p in lib.rglob(".*") if p.is_file()], "atomic-write temporaries left behind"


@pytest.mark.corpus
@pytest.mark.dask
def test_a_bad_file_among_good_ones_is_one_error_row(scheduler: str, reference, corpus: Path, tmp_path: Path):
    ref_dir, ref_rows, ref_files = reference
    lib = library(corpus, tmp_path)
    (lib / "broken.glb").write_bytes(b"glTF\x02\x00\x00\x00 this is not a glTF file")
    proc = kfusd("compress", lib, "--scheduler", scheduler, "--json", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    rows = rows_of(proc)
    bad = [r for r in rows if r["status"] != "ok"]
    assert len(bad) == 1 and bad[0]["input"] == str(lib / "broken.glb"), bad
    assert bad[0]["exit_code"] == 2 and bad[0]["message"].startswith(f"{lib / 'broken.glb'}: ")
    assert [ln for ln in proc.stderr.splitlines() if ln.startswith("kfusd: error:")] == [
        f"kfusd: error: {bad[0]['message']}"
    ]
    good = [r for r in rows if r["status"] == "ok"]
    assert without_timings(good) == moved(ref_rows, ref_dir, lib)
    assert outputs(lib) == ref_files
    assert not list(lib.glob("broken.kf*"))


@pytest.mark.corpus
@pytest.mark.dask
def test_relative_inputs_on_workers_in_another_folder_are_refused_per_file(
    scheduler: str, corpus: Path, tmp_path: Path
):
    """The fixture's workers run in pytest's folder, not the client's: a relative path would name another file
    there, so each input is an error row saying to give absolute paths, and nothing is written."""
    lib = library(corpus, tmp_path)
    proc = kfusd("compress", "lib/usd", "--scheduler", scheduler, "--json", cwd=tmp_path)
    assert proc.returncode == 2
    rows = rows_of(proc)
    assert [r["status"] for r in rows] == ["error", "error"]
    assert all("give absolute paths" in r["message"] for r in rows)
    assert outputs(lib) == {}


@pytest.mark.corpus
@pytest.mark.dask
def test_a_worker_killed_mid_task_is_retried_and_the_output_is_written_once(reference, corpus: Path, tmp_path: Path):
    """The worker that finishes RiggedSimple.usdz kills its own process before returning the row (the output
    and report already renamed into place): the scheduler runs the task again on a worker, which finds the
    finished files and writes nothing. Same rows and bytes as the local run; the files are the first attempt's
    (same inode, size and mtime)."""
    need_dask()
    ref_dir, ref_rows, ref_files = reference
    lib = library(corpus, tmp_path)
    marker = tmp_path / "killed.txt"
    hook = {"KFUSD_TEST_KILL_WORKER_ONCE": f"RiggedSimple.usdz:{marker}"}
    proc = kfusd("compress", lib, "--scheduler", "local:2", "--json", cwd=tmp_path, env=hook)
    assert proc.returncode == 0, proc.stderr
    assert marker.is_file(), "the hook did not fire: no worker was killed"
    first = dict(line.split(" ", 1) for line in marker.read_text().splitlines())
    assert sorted(first) == [str(lib / "usd" / n) for n in ("RiggedSimple.kf.report.json", "RiggedSimple.kf.usdz")]
    for path, was in first.items():
        assert str(stamp(Path(path))) == was, f"{path} was written again by the retried task"
    rows = rows_of(proc)
    assert without_timings(rows) == moved(ref_rows, ref_dir, lib)
    assert outputs(lib) == ref_files


@pytest.mark.corpus
@pytest.mark.dask
def test_a_file_whose_workers_keep_dying_is_one_error_row(corpus: Path, tmp_path: Path):
    """With Dask's allowed-failures at 0, the one death of the worker running BoxAnimated.glb fails that task
    for good: it is one row, "the worker process died" as with a local pool (exit 3), and the other file is
    done. The inputs are given relative to the client's folder, which a LocalCluster's workers share."""
    need_dask()
    lib = tmp_path / "lib"
    lib.mkdir()
    for name in ("BoxAnimated.glb", "SimpleSkin.gltf"):
        shutil.copyfile(corpus / "gltf" / name, lib / name)
    env = {
        "KFUSD_TEST_KILL_WORKER_ONCE": f"BoxAnimated.glb:{tmp_path / 'killed.txt'}",
        "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0",
    }
    proc = kfusd("compress", ".", "--scheduler", "local:2", "--json", cwd=lib, env=env)
    assert proc.returncode == 3, proc.stderr
    rows = rows_of(proc)
    assert [(r["input"], r["status"]) for r in rows] == [("BoxAnimated.glb", "error"), ("SimpleSkin.gltf", "ok")]
    died = "BoxAnimated.glb: internal error: the worker process died (rerun with --jobs 1 --debug)"
    assert rows[0]["message"] == died
    assert f"kfusd: error: {died}" in proc.stderr.splitlines()
    assert (lib / "SimpleSkin.kf.gltf").is_file()


@pytest.mark.corpus
@pytest.mark.dask
@pytest.mark.parametrize("where", ["local", "cluster"])
def test_resume_after_an_interrupted_run_does_only_the_rest(
    where: str, request: pytest.FixtureRequest, reference, corpus: Path, tmp_path: Path
):
    """An interrupted run leaves some inputs done, one output without its report (the worker died between the
    two renames) and an atomic-write temporary; then one input is edited. ``--resume`` skips exactly the inputs
    whose output is up to date, without touching their files, and redoes the rest; the end state is the local
    run's. A rerun then skips everything; with another option it redoes everything."""
    run = ["--jobs", "1"] if where == "local" else ["--scheduler", request.getfixturevalue("scheduler")]
    cli = kfusd_in_process if where == "local" else kfusd  # a Dask client in its own process
    ref_dir, ref_rows, ref_files = reference
    lib = library(corpus, tmp_path)
    done = [lib / "gltf" / "BoxAnimated.glb", lib / "usd" / "RiggedSimple.usdz", lib / "bvh" / "cmu_131_01_short.bvh"]
    half = [lib / "gltf" / "SimpleSkin.gltf", lib / "usd" / "openusd_bakeSkinning_lbs.usda"]
    proc = kfusd_in_process("compress", *done, *half, "-q", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    (lib / "gltf" / "SimpleSkin.kf.report.json").unlink()  # died after the output, before the report
    os.utime(half[1])  # edited after its output was written
    (lib / "gltf" / ".AnimatedMorphCube.kf.glb.x1y2.glb").write_bytes(b"half a file")  # a killed atomic write
    before = {p: stamp(p) for p in lib.rglob("*.kf*")}

    proc = cli("compress", lib, "--resume", *run, "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rows = rows_of(proc)
    skipped = sorted(r["input"] for r in rows if r["status"] == "skipped")
    assert skipped == sorted(str(p) for p in done)
    assert sorted(r["input"] for r in rows if r["status"] == "ok") == sorted(
        str(p)
        for p in lib.rglob("*")
        if p.suffix in (".glb", ".gltf", ".usdz", ".usda", ".bvh")
        and ".kf" not in p.name
        and not p.name.startswith(".")
        and p not in done
    )
    for p in done:
        for f in lib.rglob(f"{p.stem}.kf*"):
            assert stamp(f) == before[f], f"{f} was rewritten although up to date"
    ok = lambda r: {**r, "status": "ok"} if r["status"] == "skipped" else r  # noqa: E731
    assert without_timings([ok({k: v for k, v in r.items() if k != "message"}) for r in rows]) == without_timings(
        [{k: v for k, v in r.items() if k != "message"} for r in moved(ref_rows, ref_dir, lib)]
    )
    assert outputs(lib) == ref_files

    if where == "cluster":
        return  # the rules below are the client's, the same for both
    again = rows_of(cli("compress", lib, "--resume", *run, "--json", cwd=tmp_path))
    assert {r["status"] for r in again} == {"skipped"}
    changed = rows_of(cli("compress", lib, "--resume", "--max-error", "2mm", *run, "--json", cwd=tmp_path))
    assert {r["status"] for r in changed} == {"ok"}


def test_scheduler_without_dask_says_what_to_install(tmp_path: Path) -> None:
    """With dask not importable (a stand-in package that raises ImportError shadows it), ``--scheduler`` is
    one line naming the extra, exit 2, and nothing is written."""
    blocker = tmp_path / "blocked" / "distributed"
    blocker.mkdir(parents=True)
    (blocker / "__init__.py").write_text("raise ImportError('blocked for this test')\n")
    src = tmp_path / "walk.bvh"
    shutil.copyfile(ROOT / "samples" / "cmu_131_01_short.bvh", src)
    env = {**os.environ, "PYTHONPATH": f"{tmp_path / 'blocked'}{os.pathsep}{ROOT}"}
    cmd = [sys.executable, "-m", "kfusd", "compress", str(src), "--scheduler", "local:2"]
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == ["kfusd: error: --scheduler needs dask: pip install 'kfusd[dask]'"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocked", "walk.bvh"]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--scheduler", "sched01"], "--scheduler 'sched01': give tcp://HOST:PORT, local or local:N"),
        (["--scheduler", "local:0"], "--scheduler local:N needs at least 1 worker"),
        (["--scheduler", "local:2", "--jobs", "2"], "--jobs and --scheduler exclude each other"),
    ],
)
def test_bad_scheduler_options_are_one_line_usage_errors(
    options: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from kfusd.cli import main

    src = tmp_path / "walk.bvh"
    shutil.copyfile(ROOT / "samples" / "cmu_131_01_short.bvh", src)
    if options[1] == "local:0":
        need_dask()
    assert main(["compress", str(src), *options]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"kfusd: error: {message}") and err.count("\n") == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walk.bvh"]
