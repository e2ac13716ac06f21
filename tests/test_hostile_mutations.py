"""Tests that would notice (issue 19.10): each one catches a mutation of a core promise that the earlier suite
let through (tried by hand: see docs/robustness.md, "Mutation audit"). They run the real command line or the
real writers on files built in ``tmp_path``."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import select
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from builders.cli import kfusd_in_process
from builders.gltf import glb_bytes
from robustness_helpers import ROOT, _usd_character, small_gltf_doc

from kfusd.io.gltf import GltfDocument
from kfusd.io.gltf_accessors import read_accessor_raw
from kfusd.io.gltf_read import load_container
from kfusd.model import Kind


def test_the_gltf_writer_normalizes_an_api_callers_rotation_keys(tmp_path: Path) -> None:
    """An API caller's |q| = 2 must not reach the file: glTF rotation outputs are unit quaternions."""
    doc, blob = small_gltf_doc(n_keys=12)
    (tmp_path / "wave.glb").write_bytes(glb_bytes(doc, blob))
    document = GltfDocument.open(tmp_path / "wave.glb")
    clip = document.animations.clips[0]
    tracks = [dataclasses.replace(t, values=t.values * 2.0) if t.kind == Kind.ROTATION else t for t in clip.tracks]
    assert any(t.kind == Kind.ROTATION for t in tracks)
    document.save([dataclasses.replace(clip, tracks=tracks)], tmp_path / "out.glb")
    out = load_container(tmp_path / "out.glb")
    for anim in out.doc["animations"]:
        for channel in anim["channels"]:
            if channel["target"]["path"] != "rotation":
                continue
            raw = read_accessor_raw(out.doc, out.buffers, anim["samplers"][channel["sampler"]]["output"])
            norms = np.linalg.norm(raw.astype(np.float64), axis=1)
            np.testing.assert_allclose(norms, 1.0, atol=1e-6)


def _keys_in(path: Path) -> dict[str, int]:
    from kfusd.io import open_document

    return {c.name: c.keys for c in open_document(path).animations.clips}


def test_per_animation_keys_after_equal_the_keys_in_the_output_file(tmp_path: Path) -> None:
    """The report's and ``kfusd report``'s per-animation ``keys_after`` are the keys the written file holds."""
    _usd_character(tmp_path / "walk.usda", n_frames=60, joints=4)
    proc = kfusd_in_process("compress", "walk.usda", "-o", "out.usda", "--report", "r.json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    written = _keys_in(tmp_path / "out.usda")
    by_name = {a["name"]: a for a in report["animations"]}
    assert set(by_name) == set(written)
    for name, keys in written.items():
        assert by_name[name]["keys_after"] == keys, (name, by_name[name]["keys_after"], keys)
        assert by_name[name]["keys_before"] == _keys_in(tmp_path / "walk.usda")[name]
    assert report["keys_after"] == sum(written.values())
    text = kfusd_in_process("report", "r.json", cwd=tmp_path)
    assert text.returncode == 0, text.stderr
    for name, keys in written.items():
        block = text.stdout.split(f"animation {name}", 1)[1]
        m = re.search(r"keys (\d+) -> (\d+)", block)
        assert m and int(m.group(2)) == keys, (name, block[:200])


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077])
def test_output_permissions_follow_the_umask(tmp_path: Path, mask: int) -> None:
    """Every file kfusd writes gets 0666 & ~umask, like any other tool's output (not the 0600 of a temp file)."""
    _usd_character(tmp_path / "walk.usda", n_frames=24)
    doc, blob = small_gltf_doc()
    (tmp_path / "wave.glb").write_bytes(glb_bytes(doc, blob))
    for name, out in (("walk.usda", "walk.out.usda"), ("wave.glb", "wave.out.glb")):
        # in this process, the umask set just before the run (a kfusd that read it once at import, or not at all,
        # fails here as it would in a fresh process)
        saved = os.umask(mask)
        try:
            proc = kfusd_in_process("compress", name, "-o", out, "--report", f"{out}.json", cwd=tmp_path)
        finally:
            os.umask(saved)
        assert proc.returncode == 0, proc.stderr
        for written in (out, f"{out}.json"):
            mode = stat.S_IMODE((tmp_path / written).stat().st_mode)
            assert mode == 0o666 & ~mask, (written, oct(mode), oct(0o666 & ~mask))


# --------------------------------------------------------------------------------------------- torn writes

_WRITER = """
import os, sys
from pathlib import Path
from kfusd.io import open_document
doc = open_document(sys.argv[1])
print("ready", flush=True)
for _ in sys.stdin:  # per line: fork a writer process that saves once; print its pid, then its exit status
    pid = os.fork()
    if pid == 0:
        try:
            doc.save(doc.animations.clips, Path(sys.argv[2]))
        except BaseException:
            os._exit(1)
        os._exit(0)
    print(pid, flush=True)
    print(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]), flush=True)
"""
"""A write server: reads the input once (a 13 MB glb: decoding it is most of a fresh writer's time), then forks one
writer process per line on stdin, each saving the unchanged clips over the destination."""


class _Lines:
    """Lines from a pipe's file descriptor, unbuffered, so that :meth:`ready` (select) tells whether the next
    line has arrived."""

    def __init__(self, fd: int) -> None:
        self.fd, self.pending = fd, b""

    def ready(self) -> bool:
        return b"\n" in self.pending or bool(select.select([self.fd], [], [], 0)[0])

    def readline(self) -> str:
        while b"\n" not in self.pending:
            chunk = os.read(self.fd, 4096)
            assert chunk, "the write server ended"
            self.pending += chunk
        line, self.pending = self.pending.split(b"\n", 1)
        return line.decode().strip()


def _partial(folder: Path, final: int) -> Path | None:
    """A file in ``folder`` (hidden temporaries included) that is being written: 0 < size < final."""
    try:
        for entry in os.scandir(folder):
            if entry.is_file() and not entry.name.endswith(".py"):
                size = entry.stat().st_size
                if 0 < size < final and entry.name != "src.glb":
                    return Path(entry.path)
    except FileNotFoundError:
        pass
    return None


def test_a_writer_killed_while_it_writes_never_leaves_a_torn_destination(tmp_path: Path) -> None:
    """The step-kill tests kill at open, chmod and rename, so a torn destination is never observed. Here a real
    subprocess writes a large glb (about 13 MB) over a previous output; the parent polls the folder and SIGKILLs
    the writer the moment any file in it is partly written (between 0 and the final size), many times. The
    destination must then be the previous file or the complete new one, never a prefix. Each writer is a process
    of its own, forked by one write server that read the input once."""
    doc, blob = small_gltf_doc(n_keys=400_000)
    src = tmp_path / "src.glb"
    src.write_bytes(glb_bytes(doc, blob))
    dest = tmp_path / "out.glb"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    server = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(src), str(dest)],
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        bufsize=0,
    )
    lines = _Lines(server.stdout.fileno())
    assert lines.readline() == "ready"

    def start_writer() -> int:
        server.stdin.write(b"\n")
        return int(lines.readline())

    start_writer()
    assert int(lines.readline()) == 0  # a complete save: the new output
    new = dest.read_bytes()
    previous = b"glTF the previous output"
    caught = 0
    for _ in range(8):
        for p in tmp_path.iterdir():
            if p.name.startswith("."):
                p.unlink()
        dest.write_bytes(previous)
        writer = start_writer()
        deadline = time.monotonic() + 60
        while not lines.ready() and time.monotonic() < deadline:
            partial = _partial(tmp_path, len(new)) is not None and _partial(tmp_path, len(new)) != dest
            if partial or dest.stat().st_size not in (len(previous), len(new)):  # or the destination itself
                with contextlib.suppress(ProcessLookupError):  # it may have ended just now
                    os.kill(writer, signal.SIGKILL)
                break
        code = int(lines.readline())  # the writer has ended: killed, or through
        assert code in (0, -signal.SIGKILL), code
        caught += code == -signal.SIGKILL
        assert dest.read_bytes() in (previous, new), "the destination is torn"
    server.stdin.close()
    assert server.wait(timeout=60) == 0
    server.stdout.close()
    assert caught >= 3, f"only {caught} of 8 kills landed while a file was partly written"
