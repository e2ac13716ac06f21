"""Signals sent to a real ``kfusd compress`` process mid-run (issue 19 class 7): SIGTERM is handled like Ctrl-C
(exit 143, one line, temporary files removed, no output without its report); Ctrl-C with ``--jobs 2`` prints no
worker traceback and leaves no worker behind."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from robustness_helpers import _AUDITED_MAIN, ROOT

SAMPLE = ROOT / "samples" / "cmu_131_01_short.glb"
INPUTS = 6


def _inputs(folder: Path) -> list[str]:
    names = [f"clip{i}.glb" for i in range(INPUTS)]
    for name in names:
        shutil.copy(SAMPLE, folder / name)
    return names


def _start(folder: Path, log: Path, *args: str) -> subprocess.Popen[str]:
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        "KFUSD_TEST_AUDIT_LOG": str(log),
    }
    return subprocess.Popen(
        [sys.executable, "-c", _AUDITED_MAIN, "compress", *args],
        cwd=folder,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a shell job: a "Ctrl-C" reaches it and its workers
        preexec_fn=_as_a_foreground_job,
    )


def _as_a_foreground_job() -> None:
    """In the child before exec: Ctrl-C at its default disposition, as a terminal starts a foreground job. A test
    run started in the background (``cmd &`` in a non-interactive shell) ignores SIGINT, the child would inherit
    that and Python would then install no KeyboardInterrupt handler (the shell's rule for background jobs, which
    kfusd respects)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})


def _wait_until_reading(log: Path, proc: subprocess.Popen[str], needle: str, count: int = 1) -> None:
    """Until the child (or its workers) opened ``count`` files whose path holds ``needle``: main() is running."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if log.exists() and log.read_text(errors="replace").count(needle) >= count:
            return
        if proc.poll() is not None:
            raise AssertionError(f"kfusd ended before reading: {proc.stderr.read() if proc.stderr else ''}")
        time.sleep(0.02)
    raise AssertionError("kfusd never started reading")


def _assert_clean(folder: Path, names: list[str]) -> None:
    hidden = [p.name for p in folder.iterdir() if p.name.startswith(".")]
    assert not hidden, f"temporary files left behind: {hidden}"
    for name in names:
        stem = name[: -len(".glb")]
        output, report = folder / f"{stem}.kf.glb", folder / f"{stem}.kf.report.json"
        assert output.exists() == report.exists(), f"{output.name} without its report (or the reverse)"
        assert (folder / name).read_bytes() == SAMPLE.read_bytes()


def _assert_group_gone(proc: subprocess.Popen[str]) -> None:
    """No process of the run's group (a worker) outlives it."""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    raise AssertionError("a worker process outlived kfusd")


@pytest.mark.parametrize("delay", [0.0, 0.4, 1.2])
def test_sigterm_mid_run_exits_143_in_one_line_and_leaves_nothing_half_done(tmp_path: Path, delay: float) -> None:
    names = _inputs(tmp_path)
    log = tmp_path.parent / f"{tmp_path.name}.audit"
    proc = _start(tmp_path, log, *names)
    _wait_until_reading(log, proc, "clip0.glb", count=2)  # planned (its JSON), then opened by the reader
    time.sleep(delay)
    proc.send_signal(signal.SIGTERM)
    _out, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err
    assert proc.returncode == 143, (proc.returncode, err)
    assert err.splitlines()[-1].startswith("kfusd: terminated"), err
    _assert_clean(tmp_path, names)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_with_jobs_2_prints_no_worker_traceback_and_cleans_up(tmp_path: Path, sig: signal.Signals) -> None:
    names = _inputs(tmp_path)
    log = tmp_path.parent / f"{tmp_path.name}.audit"
    proc = _start(tmp_path, log, *names, "--jobs", "2", "-q")
    _wait_until_reading(log, proc, "clip1.glb", count=2)  # planned in the parent, then read by a worker
    time.sleep(0.3)
    if sig == signal.SIGINT:
        os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C: the parent and its workers
    else:
        proc.send_signal(signal.SIGTERM)  # a job scheduler stopping kfusd: the parent only
    _out, err = proc.communicate(timeout=120)
    assert "Traceback" not in err, err
    assert proc.returncode == (130 if sig == signal.SIGINT else 143), (proc.returncode, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("kfusd: "), err
    _assert_group_gone(proc)
    _assert_clean(tmp_path, names)
