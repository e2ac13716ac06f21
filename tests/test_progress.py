"""The progress bar: drawn on a real terminal (a pseudo-terminal here), never on a pipe, a file or when disabled;
erased at the end; survives file descriptor 2 being redirected meanwhile."""

from __future__ import annotations

import io
import os
import pty
import sys

import pytest

from kfusd.progress import ProgressBar, progress, should_show, stage


def read_all(fd: int) -> str:
    os.set_blocking(fd, False)
    chunks = []
    while True:
        try:
            data = os.read(fd, 65536)
        except (BlockingIOError, OSError):
            break
        if not data:
            break
        chunks.append(data)
    return b"".join(chunks).decode()


def test_a_single_file_shows_its_stages_not_a_count() -> None:
    """One file: no ``0/1 0%`` but the item and the stage it is in (issue 14.13)."""
    master, slave = pty.openpty()
    with os.fdopen(slave, "w") as tty:
        for _ in progress(["walk.usda"], label="compress", stream=tty, describe=str, tick=0):
            stage("reduce")
            stage("write")
        tty.flush()
        out = read_all(master)
    os.close(master)
    assert "walk.usda: reduce" in out and "walk.usda: write" in out
    assert "0/1" not in out and "%" not in out


def test_stage_without_a_bar_does_nothing() -> None:
    stage("read")  # off a terminal: no bar, no error


def test_no_bar_off_a_terminal_or_when_disabled() -> None:
    buf = io.StringIO()
    assert list(progress(range(5), label="x", stream=buf)) == [0, 1, 2, 3, 4]
    assert buf.getvalue() == ""
    assert not should_show(True, buf)
    master, slave = pty.openpty()
    with os.fdopen(slave, "w") as tty:
        assert should_show(True, tty) and not should_show(False, tty)
        assert list(progress(range(3), label="x", enabled=False, stream=tty)) == [0, 1, 2]
        tty.flush()
        assert read_all(master) == ""
    os.close(master)


def test_bar_on_a_terminal_counts_and_is_erased() -> None:
    master, slave = pty.openpty()
    with os.fdopen(slave, "w") as tty:
        items = list(progress(["a.usda", "b.glb"], label="compress", stream=tty, describe=str, tick=0))
        tty.flush()
        out = read_all(master)
    os.close(master)
    assert items == ["a.usda", "b.glb"]
    assert "compress" in out and "0/2" in out and "2/2" in out and "100%" in out and "a.usda" in out and "b.glb" in out
    last = out.rsplit("\r", 2)
    assert last[-1] == "" and last[-2].strip() == ""  # ends with the bar erased


def test_bar_is_erased_when_the_loop_fails() -> None:
    master, slave = pty.openpty()
    with os.fdopen(slave, "w") as tty:
        with pytest.raises(RuntimeError):
            for _ in progress(range(3), label="x", stream=tty, tick=0):
                raise RuntimeError("boom")
        tty.flush()
        out = read_all(master)
    os.close(master)
    assert out.endswith("\r") and out.rsplit("\r", 2)[-2].strip() == ""


def test_bar_writes_to_its_own_copy_of_stderr(monkeypatch: pytest.MonkeyPatch) -> None:
    """With fd 2 redirected to a file while the bar runs (as the USD adapter does), the bar still reaches the
    terminal and nothing of it lands in the file."""
    master, slave = pty.openpty()
    tty = os.fdopen(slave, "w")
    saved = os.dup(2)
    os.dup2(slave, 2)
    monkeypatch.setattr(sys, "stderr", tty)
    try:
        bar = ProgressBar(2, "compress", tick=0)
        assert bar.active and bar.stream is not sys.stderr
        r, w = os.pipe()
        os.dup2(w, 2)  # a capture of fd 2 begins
        bar.update()
        os.write(2, b"usd diagnostic\n")
        os.dup2(slave, 2)  # the capture ends
        os.close(w)
        captured = read_all(r)
        os.close(r)
        bar.close()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    tty.flush()
    out = read_all(master)
    tty.close()
    os.close(master)
    assert captured == "usd diagnostic\n"
    assert "1/2" in out
