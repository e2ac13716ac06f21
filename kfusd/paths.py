"""Which files a run reads and which it writes, and the refusal when one path would play two parts.

kfusd never overwrites a file it reads, and never writes two things to one path. Before anything is read for
reduction or written, the CLI builds a :class:`PathPlan` of every input (with the external buffers and images
of a glTF), every output (with the ``.bin`` of a ``.gltf`` output), every report and every ``--backup`` copy of
the batch, and :meth:`PathPlan.check` refuses the run (:class:`~kfusd.errors.UsageError`, exit 2, one line
naming both paths) when a written path is a read path or another written path. Files a run can only know later
(the USD writer's copies of other layers, layers a USD stage opens) are checked against the same plan at the
last moment, by :func:`refuse_overlap`, before they are written.

Two paths are the same when :func:`os.path.samefile` says so (both exist), or when their resolved, case-folded
spellings are equal (``walk.GLB`` and ``walk.glb``: one file on a case-insensitive file system, so kfusd never
writes both, even on one that is not).
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import struct
import time
import urllib.parse
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from kfusd.errors import UsageError
from kfusd.io.bvh import default_output as bvh_default_output

MAX_PLANNED_JSON_BYTES = 64 * 1024 * 1024
"""Largest glTF JSON (a .gltf, or a GLB's JSON chunk) the planner parses for external file URIs (64 MiB); a larger
one is planned as its own file only, and the reader's limits and the writers' last-moment checks apply."""


@dataclass(frozen=True)
class Use:
    """One path a run touches and why: ``role`` as a user reads it ("the input", "the report of shot.glb")."""

    path: Path
    role: str
    owner: Path
    """The input this use belongs to."""


def path_key(p: Path | str) -> str:
    """The resolved, case-folded spelling of ``p`` (see the module docstring)."""
    return os.path.normcase(os.path.realpath(os.fspath(p))).casefold()


def _file_id(p: Path) -> tuple[int, int] | None:
    try:
        st = os.stat(p)
    except (OSError, ValueError):
        return None
    return (st.st_dev, st.st_ino)


def same_path(a: Path | str, b: Path | str) -> bool:
    """True when ``a`` and ``b`` name one file: :func:`os.path.samefile` where both exist, else equal
    :func:`path_key`."""
    ia, ib = _file_id(Path(a)), _file_id(Path(b))
    if ia is not None and ib is not None:
        return ia == ib
    return path_key(a) == path_key(b)


def is_regular_file(p: Path) -> bool:
    """True for an existing regular file (not a folder, FIFO, device or socket); follows symlinks."""
    try:
        return stat.S_ISREG(os.stat(p).st_mode)
    except (OSError, ValueError):
        return False


@dataclass
class PathPlan:
    """Every path a run reads and writes, with the pairs allowed to coincide (an in-place rewrite)."""

    reads: list[Use] = field(default_factory=list)
    writes: list[Use] = field(default_factory=list)
    in_place: set[str] = field(default_factory=set)
    """Keys of read paths their own input's output may replace (``--in-place``: the input and its .bin)."""
    outputs: set[int] = field(default_factory=set)
    """``id`` of the uses in ``writes`` that are outputs (only those may replace an in-place input)."""
    _by_folder: dict[str, list[Use]] | None = field(default=None, repr=False)

    def read(self, path: Path, role: str, owner: Path) -> None:
        self.reads.append(Use(Path(path), role, Path(owner)))

    def write(self, path: Path, role: str, owner: Path, *, output: bool = False) -> None:
        """Plan writing ``path``; ``output``: it is the input's thinned output (or its .bin)."""
        self.writes.append(Use(Path(path), role, Path(owner)))
        if output:
            self.outputs.add(id(self.writes[-1]))

    def check(self) -> None:
        """UsageError naming both paths when a written path is also read, or written twice."""
        for w, other in self._clashes():
            if other in self.reads:
                problem = f"{w.role} would replace {other.role} {other.path}"
            else:
                problem = f"{w.role} and {other.role} are the same file ({other.path})"
            raise UsageError(w.path, f"{problem}; choose another path")

    def _clashes(self) -> Iterable[tuple[Use, Use]]:
        by_key: dict[object, list[Use]] = {}
        uses = self.writes + self.reads
        for u in uses:
            keys: list[object] = [path_key(u.path)]
            fid = _file_id(u.path)
            if fid is not None:
                keys.append(fid)
            for k in keys:
                by_key.setdefault(k, []).append(u)
        seen: set[tuple[int, int]] = set()
        for w in self.writes:
            for k in [path_key(w.path), _file_id(w.path)]:
                for other in by_key.get(k, []) if k is not None else []:
                    if other is w or (id(other), id(w)) in seen:
                        continue
                    seen.add((id(w), id(other)))
                    if not same_path(w.path, other.path):
                        continue  # same spelling but two existing files (a case-sensitive file system)
                    in_place = id(w) in self.outputs and path_key(other.path) in self.in_place
                    if other in self.reads and other.owner == w.owner and in_place:
                        continue
                    if other in self.writes and other.path == w.path and other.role == w.role:
                        continue
                    yield w, other

    def protected(self, owner: Path, folder: Path) -> tuple[Use, ...]:
        """What a writer working for ``owner`` in ``folder`` (where its output and the USD writer's layer copies
        go) must not replace at the last moment: every path read or planned for another input in that folder.
        (Paths elsewhere are out of its reach; the plan itself already checked the planned ones.)"""
        if self._by_folder is None:
            self._by_folder = {}
            for u in self.reads + self.writes:
                self._by_folder.setdefault(path_key(u.path.parent), []).append(u)
        here = self._by_folder.get(path_key(folder), [])
        return tuple(u for u in here if u.owner != owner or u in self.reads)


def refuse_overlap(path: Path, role: str, protected: Iterable[Use]) -> None:
    """UsageError naming both paths when ``path`` (about to be written as ``role``) is one of ``protected``."""
    for other in protected:
        if same_path(path, other.path):
            raise UsageError(path, f"{role} would replace {other.role} {other.path}; choose another path")


def gltf_external_files(path: Path) -> list[tuple[Path, str]]:
    """The files a .gltf or .glb names by relative URI (buffers and images), as ``(path, "buffer 0")`` pairs;
    empty when the file cannot be parsed cheaply (the reader reports that properly). Reads only regular files."""
    if not is_regular_file(path):
        return []
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            head = f.read(20)
            if head[:4] == b"glTF" and len(head) == 20:
                length, kind = struct.unpack_from("<II", head, 12)
                if kind != 0x4E4F534A or length > MAX_PLANNED_JSON_BYTES:
                    return []
                raw = f.read(length)
            elif size <= MAX_PLANNED_JSON_BYTES:
                raw = head + f.read()
            else:
                return []
        doc = json.loads(raw.decode("utf-8"))
    except (OSError, ValueError, RecursionError, struct.error):
        return []
    out: list[tuple[Path, str]] = []
    if not isinstance(doc, dict):
        return out
    for key, what in (("buffers", "buffer"), ("images", "image")):
        items = doc.get(key)
        for i, item in enumerate(items if isinstance(items, list) else []):
            uri = item.get("uri") if isinstance(item, dict) else None
            if not isinstance(uri, str) or not uri or uri.startswith("data:") or len(uri) > 4096 or "\0" in uri:
                continue
            try:
                out.append((path.parent / urllib.parse.unquote(uri), f"{what} {i}"))
            except ValueError:
                continue
    return out


def input_files(path: Path) -> list[tuple[Path, str]]:
    """``path`` and, for glTF, the external files it names: ``(path, role)`` pairs, the input first."""
    files = [(path, "the input")]
    if path.suffix.lower() in (".gltf", ".glb"):
        files += [(p, f"{what} of {path}") for p, what in gltf_external_files(path)]
    return files


def buffer_files(path: Path) -> list[Path]:
    """``path`` and, for glTF, its external buffers (not images): the files an in-place rewrite replaces or
    reads back, and that ``--backup`` copies."""
    files = [path]
    if path.suffix.lower() in (".gltf", ".glb"):
        files += [p for p, what in gltf_external_files(path) if what.startswith("buffer")]
    return files


def gltf_bin_of(output: Path) -> Path | None:
    """The ``<stem>.bin`` a ``.gltf`` output writes beside itself; None for other outputs."""
    return output.with_suffix(".bin") if output.suffix.lower() == ".gltf" else None


def default_output_for(path: Path) -> Path | None:
    """Where ``kfusd compress`` writes for ``path`` without ``-o`` (the documents' ``default_output`` rule, known
    before opening the file): ``<stem>.kf<suffix>`` for USD, ``<stem>.kf.glb`` / ``.kf.gltf`` for glTF; None for
    BVH and anything else."""
    suffix = path.suffix.lower()
    if suffix in (".usd", ".usda", ".usdc", ".usdz"):
        return path.with_name(f"{path.stem}.kf{path.suffix}")
    if suffix in (".glb", ".gltf"):
        return path.with_name(f"{path.stem}.kf{suffix}")
    if suffix == ".bvh":
        return bvh_default_output(path)
    return None


def default_report_for(input_path: Path, output: Path | None) -> Path:
    """``<output stem>.report.json`` beside the output; with no output, ``<input stem>.kf.report.json``."""
    if output is not None:
        return output.with_name(output.stem + ".report.json")
    return input_path.with_name(input_path.stem + ".kf.report.json")


CLAIM_SUFFIX = ".kfusd-claim"
"""Hidden marker ``.<name>.<run>.kfusd-claim`` beside a file a run writes that the plan could not know up front."""

CLAIM_WAIT_S = 5.0
"""Seconds a claim waits for a marker another ``--jobs`` worker created but has not yet written its owner into
(created and written are two steps: read in between, it is empty)."""


def claim(path: Path, run: str, owner: Path) -> None:
    """Claim ``path`` (about to be written for the input ``owner``) for the run ``run``, across processes: an
    exclusive marker file beside it. UsageError naming both inputs when another input of the same run claimed
    it first (two USD shots whose references lead to one layer would both write its thinned copy)."""
    marker = path.with_name(f".{path.name}.{run}{CLAIM_SUFFIX}")
    deadline = time.monotonic() + CLAIM_WAIT_S
    while True:
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
            break
        except FileExistsError:
            try:
                other = marker.read_text(encoding="utf-8", errors="replace")
            except FileNotFoundError:
                continue  # released in between: claim it again
            if not other and time.monotonic() < deadline:
                time.sleep(0.005)  # created by another worker that has not written its owner yet
                continue
            if other == str(owner):
                return
            raise UsageError(
                path,
                f"is written for {other or 'another input'} in this run, and would be replaced by another version "
                f"for {owner}; compress them in separate runs or into separate folders",
            ) from None
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(str(owner))


def release_claims(folders: Iterable[Path], run: str) -> None:
    """Remove the run's claim markers from ``folders`` (the folders its outputs went to)."""
    for folder in {path_key(f): f for f in folders}.values():
        try:
            markers = list(folder.glob(f".*.{run}{CLAIM_SUFFIX}"))
        except OSError:
            continue
        for m in markers:
            with contextlib.suppress(OSError):
                m.unlink()
