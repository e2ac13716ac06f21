"""Helpers for the bad-input, guarantee and fuzz tests: run the real CLI in a subprocess (optionally under a memory
limit and with a Python audit hook that records every file opened and every socket call), snapshot folders, and
build small valid glTF / USD / BVH files to break."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

import numpy as np
from builders.bvh import SMALL
from builders.gltf import glb_bytes  # noqa: F401  (the one GLB builder; tests import it from here too)

ROOT = Path(__file__).resolve().parents[1]

MEMORY_LIMIT_BYTES = 1 << 30
"""Address-space limit (RLIMIT_AS) for the subprocess in the must-not-allocate tests: 1 GiB."""

_AUDITED_MAIN = textwrap.dedent(
    """\
    import os, sys
    log = os.environ.get("KFUSD_TEST_AUDIT_LOG")
    if log:
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        def hook(event, args, fd=fd):
            if event == "open" and args and isinstance(args[0], (str, bytes, os.PathLike)):
                os.write(fd, b"open\\t" + os.fsencode(args[0]) + b"\\n")
            elif event.startswith("socket."):
                os.write(fd, ("socket\\t" + event + "\\n").encode())
            elif event in ("urllib.Request", "http.client.connect"):
                os.write(fd, ("socket\\t" + event + "\\n").encode())
        sys.addaudithook(hook)
    from kfusd.cli import main
    sys.argv[0] = "kfusd"
    sys.exit(main(sys.argv[1:]))
    """
)


def _limit_memory(limit: int) -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def kfusd(
    *args: str | os.PathLike[str],
    cwd: Path,
    memory_limit: int | None = None,
    audit_log: Path | None = None,
    env: dict[str, str] | None = None,
    timeout: float = 300,
) -> subprocess.CompletedProcess[str]:
    """Run the ``kfusd`` command line (``kfusd.cli.main``) in a fresh Python in ``cwd``.

    ``memory_limit``: RLIMIT_AS in bytes for the child. ``audit_log``: a file (outside ``cwd``) the child appends
    one line to per file it opens (``open<TAB>path``) and per socket/URL call (``socket<TAB>event``).
    """
    full_env = {
        **os.environ,
        "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        **(env or {}),
    }
    if audit_log is not None:
        full_env["KFUSD_TEST_AUDIT_LOG"] = str(audit_log)
    return subprocess.run(
        [sys.executable, "-c", _AUDITED_MAIN, *map(str, args)],
        cwd=cwd,
        env=full_env,
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=None if memory_limit is None else (lambda: _limit_memory(memory_limit)),
    )


def audit_events(log: Path) -> tuple[list[str], list[str]]:
    """(paths opened, socket events) recorded by :func:`kfusd` with ``audit_log``."""
    opened, sockets = [], []
    if log.exists():
        for line in log.read_bytes().decode("utf-8", "replace").splitlines():
            kind, _, what = line.partition("\t")
            (opened if kind == "open" else sockets).append(what)
    return opened, sockets


BIG_FILE = 256 * 1024**2
"""Files above this (the sparse multi-GiB inputs of the limit tests) are compared by size, modification time and
the hash of their first and last MiB instead of reading them whole."""


def digest(path: Path) -> str:
    """SHA-256 of the content (of a symlink: of its target name); see :data:`BIG_FILE` for huge files."""
    if path.is_symlink():
        return "link:" + os.readlink(path)
    st = path.stat()
    if st.st_size <= BIG_FILE:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    h = hashlib.sha256(f"{st.st_size}:{st.st_mtime_ns}".encode())
    with path.open("rb") as f:
        h.update(f.read(1024**2))
        f.seek(-(1024**2), os.SEEK_END)
        h.update(f.read())
    return h.hexdigest()


def tree(folder: Path) -> dict[str, str]:
    """Every file below ``folder``, hidden ones (temporary files) included: relative path -> content hash."""
    return {str(p.relative_to(folder)): digest(p) for p in sorted(folder.rglob("*")) if p.is_file() or p.is_symlink()}


def assert_one_line_error(proc: subprocess.CompletedProcess[str], code: int, *needles: str) -> str:
    """The CLI failed with ``code``, printed exactly one line (no traceback) holding every needle; returns it."""
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("kfusd: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def reducer_available() -> bool:
    """True once ``kfusd.reduce.reduce_bounded`` exists (``kfusd compress`` needs it)."""
    try:
        from kfusd.reduce import reduce_bounded  # noqa: F401
    except ImportError:
        return False
    return True


# --------------------------------------------------------------------------------------------- glTF


def small_gltf_doc(n_keys: int = 8) -> tuple[dict, bytearray]:
    """A valid two-node glTF (JSON dict without ``buffers``, and its binary blob): one animation with a rotation
    sampler (accessors 0 times, 1 rotations) and a translation sampler (accessor 2) sharing the times."""
    times = (np.arange(n_keys) / 24.0).astype("<f4")
    angle = np.linspace(0.0, 1.0, n_keys)
    rot = np.zeros((n_keys, 4), dtype="<f4")
    rot[:, 2], rot[:, 3] = np.sin(angle / 2), np.cos(angle / 2)
    trans = np.stack([np.linspace(0, 1, n_keys), np.zeros(n_keys), np.zeros(n_keys)], axis=1).astype("<f4")
    blob = bytearray()
    views, accessors = [], []
    for data, kind in ((times, "SCALAR"), (rot, "VEC4"), (trans, "VEC3")):
        raw = data.tobytes()
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(raw)})
        blob.extend(raw)
        acc = {"bufferView": len(views) - 1, "componentType": 5126, "count": n_keys, "type": kind}
        if kind == "SCALAR":
            acc["min"], acc["max"] = [float(times[0])], [float(times[-1])]
        accessors.append(acc)
    doc = {
        "asset": {"version": "2.0", "generator": "kfusd robustness tests"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "root", "children": [1]}, {"name": "arm", "translation": [0.0, 0.3, 0.0]}],
        "accessors": accessors,
        "bufferViews": views,
        "animations": [
            {
                "name": "wave",
                "samplers": [{"input": 0, "output": 1}, {"input": 0, "output": 2}],
                "channels": [
                    {"sampler": 0, "target": {"node": 1, "path": "rotation"}},
                    {"sampler": 1, "target": {"node": 0, "path": "translation"}},
                ],
            }
        ],
    }
    return doc, blob


def write_gltf(path: Path, doc: dict, blob: bytes, uri: str | None = None) -> Path:
    """``path`` as .gltf with the blob in ``<stem>.bin`` (or at the given buffer ``uri``, which is not written)."""
    doc = json.loads(json.dumps(doc))
    if uri is None:
        path.with_suffix(".bin").write_bytes(bytes(blob))
        uri = path.with_suffix(".bin").name
    doc.setdefault("buffers", [{"uri": uri, "byteLength": len(blob)}])
    path.write_text(json.dumps(doc, indent=1))
    return path


# --------------------------------------------------------------------------------------------- BVH


def bvh_text(frames: int = 30, seed: int = 0) -> str:
    """A small valid BVH: Hips (6 channels) > Spine > Head > End Site, and a Leg; ``frames`` smooth frames."""
    rng = np.random.default_rng(seed)
    head = SMALL.split("MOTION")[0] + "MOTION\n"  # the hand-made hierarchy of test_bvh
    t = np.arange(frames)[:, None] / 30.0
    phase = rng.uniform(0, 2 * np.pi, size=15)
    amp = rng.uniform(1, 40, size=15)
    motion = amp * np.sin(2 * np.pi * 0.7 * t + phase)
    lines = [" ".join(f"{v:.4f}" for v in row) for row in motion]
    return head + f"Frames: {frames}\nFrame Time: 0.0333333\n" + "\n".join(lines) + "\n"


def refused(
    folder: Path, name: str, *needles: str, args: tuple[str, ...] = (), in_process: bool = False, **run: object
) -> str:
    """Run ``kfusd compress name`` in ``folder``; assert the one-line exit-2 refusal naming ``name`` and every
    needle, and that no file in the folder was added, removed or changed. Returns the error line.

    ``in_process``: run :func:`kfusd.cli.main` in this process (:func:`builders.cli.kfusd_in_process`, the same
    code and the same fd-level stderr) where no process setting (``run``: memory limit, env, timeout) is asked."""
    before = tree(folder)
    if in_process:
        assert not run, f"in_process runs take no process settings: {run}"
        from builders.cli import kfusd_in_process

        proc = kfusd_in_process("compress", name, *args, cwd=folder)
    else:
        proc = kfusd("compress", name, *args, cwd=folder, **run)
    line = assert_one_line_error(proc, 2, name, *needles)
    assert tree(folder) == before, "the folder changed"
    return line


class Batch:
    """Many bad files, each in its own folder, refused by ONE ``kfusd compress --json`` run (a batch goes on past
    a failing file; each file gets its own row with its own exit code and its own one-line error on stderr), so
    that dozens of cases cost one interpreter start. :meth:`check` asserts one case."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.cases: dict[str, tuple[str, tuple[str, ...], Path, dict[str, str]]] = {}
        self.proc = None
        self.rows: dict[str, dict] = {}

    def add(self, case: str, build: Callable[[Path], tuple[str, tuple[str, ...]]]) -> None:
        folder = self.root / f"case{len(self.cases):02d}"
        folder.mkdir()
        name, needles = build(folder)
        self.cases[case] = (f"{folder.name}/{name}", needles, folder, tree(folder))

    def run(self, **run: object) -> Batch:
        self.proc = kfusd("compress", "--json", *[rel for rel, *_ in self.cases.values()], cwd=self.root, **run)
        assert self.proc.returncode == 2, self.proc.stderr
        assert "Traceback" not in self.proc.stderr, self.proc.stderr
        self.rows = {row["input"]: row for row in json.loads(self.proc.stdout)["results"]}
        return self

    def check(self, case: str) -> str:
        rel, needles, folder, before = self.cases[case]
        row = self.rows[rel]
        assert (row["status"], row["exit_code"]) == ("error", 2), row
        lines = [ln for ln in self.proc.stderr.splitlines() if ln.startswith(f"kfusd: error: {rel}:")]
        assert len(lines) == 1, self.proc.stderr
        assert lines[0] == f"kfusd: error: {row['message']}" and "\n" not in row["message"]
        for needle in needles:
            assert needle in lines[0], (needle, lines[0])
        assert tree(folder) == before, "the folder changed"
        return lines[0]

    def check_stderr_is_only_these_errors(self) -> None:
        lines = [ln for ln in self.proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == len(self.cases) and all(ln.startswith("kfusd: error: ") for ln in lines), lines


def _usd_character(path: Path, n_frames: int = 12, joints: int = 3) -> Path:
    from builders.pipeline import dense_usd

    return dense_usd(path, n_frames=n_frames, n_joints=joints)
