"""``--resume``'s rules (kfusd/resume.py) on single small files, run in-process through the CLI's ``main``: what
counts as done, and that a done input's files are left untouched. The batch cases (an interrupted run, local and
on a Dask cluster) are in test_cluster.py."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest

from kfusd.cli import main
from kfusd.resume import stamp

ROOT = Path(__file__).resolve().parents[1]


def run(capsys: pytest.CaptureFixture[str], *args: str | Path) -> list[dict]:
    code = main(["compress", *map(str, args), "--json", "--no-config"])
    rows = json.loads(capsys.readouterr().out)["results"]
    assert code == max(r["exit_code"] for r in rows)
    return rows


@pytest.fixture
def glb(tmp_path: Path) -> Path:
    src = tmp_path / "clip.glb"
    shutil.copyfile(ROOT / "samples" / "cmu_131_01_short.glb", src)
    return src


def test_resume_skips_a_done_output_and_redoes_a_changed_one(glb: Path, capsys: pytest.CaptureFixture[str]) -> None:
    first = run(capsys, glb)
    assert [r["status"] for r in first] == ["ok"]
    out, report = glb.with_name("clip.kf.glb"), glb.with_name("clip.kf.report.json")
    written = (stamp(out), stamp(report))

    again = run(capsys, glb, "--resume")
    assert [r["status"] for r in again] == ["skipped"]
    assert (stamp(out), stamp(report)) == written
    same = {k: v for k, v in again[0].items() if k not in ("status", "message", "seconds")}
    assert same == {k: v for k, v in first[0].items() if k not in ("status", "seconds")}
    assert again[0]["message"] == f"{glb}: skipped: up to date ({report})"

    out.write_bytes(out.read_bytes()[:-4])  # an output changed since its report (size)
    assert [r["status"] for r in run(capsys, glb, "--resume")] == ["ok"]
    assert [r["status"] for r in run(capsys, glb, "--resume")] == ["skipped"]

    data = json.loads(report.read_text())
    data["tool"]["version"] = "0.0.1"  # written by another kfusd
    report.write_text(json.dumps(data))
    assert [r["status"] for r in run(capsys, glb, "--resume")] == ["ok"]
    assert [r["status"] for r in run(capsys, glb, "--resume", "--virtual-distance", "5cm")] == ["ok"]
    assert [r["status"] for r in run(capsys, glb, "--resume", "--virtual-distance", "5cm")] == ["skipped"]


def test_resume_with_an_explicit_output_and_in_place(glb: Path, capsys: pytest.CaptureFixture[str]) -> None:
    web = glb.with_name("web.glb")
    assert [r["status"] for r in run(capsys, glb, "-o", web)] == ["ok"]
    assert [r["status"] for r in run(capsys, glb, "-o", web, "--resume")] == ["skipped"]
    assert [r["status"] for r in run(capsys, glb, "--resume")] == ["ok"]  # the default output is not done yet

    assert [r["status"] for r in run(capsys, glb, "--in-place")] == ["ok"]
    thinned = stamp(glb)
    assert [r["status"] for r in run(capsys, glb, "--in-place", "--resume")] == ["skipped"]
    assert stamp(glb) == thinned


def test_resume_refuses_the_report_on_stdout(glb: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compress", str(glb), "--resume", "--report", "-"]) == 2
    err = capsys.readouterr().err
    assert err == "kfusd: error: --resume reads each output's report file: it cannot be used with --report -\n"
    assert sorted(p.name for p in glb.parent.iterdir()) == ["clip.glb"]


@dataclass
class _Job:
    path: Path


def _row(job: _Job) -> dict:
    if job.path.name == "boom":
        raise RuntimeError("worker lost")
    return {
        "input": str(job.path),
        "status": "ok",
        "exit_code": 0,
        "keys_before": 10,
        "keys_after": 4,
        "bytes_before": 100,
        "bytes_after": 60,
        "max_error_m": 0.0005,
    }


def test_rows_come_back_in_input_order_and_a_lost_task_is_its_error_row() -> None:
    """kfusd.cluster.run_on through a real concurrent.futures Executor (threads here; Dask's in test_cluster)."""
    from concurrent.futures import ThreadPoolExecutor

    from kfusd.cluster import batch_summary, run_on

    jobs = [_Job(Path(f"/lib/{n}")) for n in ("a", "boom", "c")]
    lost = lambda job, e: {"input": str(job.path), "status": "error", "exit_code": 3, "message": str(e)}  # noqa: E731
    with ThreadPoolExecutor(2) as pool:
        rows = run_on(pool, _row, jobs, [None] * 3, lost, show=False)
    assert [(r["input"], r["status"]) for r in rows] == [("/lib/a", "ok"), ("/lib/boom", "error"), ("/lib/c", "ok")]
    assert rows[1]["message"] == "worker lost"
    assert batch_summary(rows, 2.04) == (
        "kfusd: 3 files (1 error, 2 ok), keys 20 -> 8, bytes 200 -> 120, worst error 0.5 mm (/lib/a), 2.0 s"
    )
