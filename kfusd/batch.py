"""Many inputs: expanding files, folders and globs, and running them in parallel processes."""

from __future__ import annotations

import glob
import os
import re
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

from kfusd.errors import UsageError
from kfusd.io import SUPPORTED_SUFFIXES
from kfusd.paths import (
    PathPlan,
    buffer_files,
    default_output_for,
    default_report_for,
    gltf_bin_of,
    input_files,
    is_regular_file,
    path_key,
)

T = TypeVar("T")

OUTPUT_MARK = ".kf."
"""kfusd's default outputs are named ``<stem>.kf.<ext>``; folder expansion skips them so reruns are stable."""

_OUTPUT_NAME = re.compile(r"\.kf\d*\.")
"""``<stem>.kf.<ext>``, and ``<stem>.kf2.<ext>``... (the USD writer's copies of other layers when ``.kf`` is taken)."""


def _is_candidate(f: Path) -> bool:
    """A supported animation file that is not hidden (atomic-write temporaries are) and not a kfusd output."""
    return (
        f.is_file()
        and f.suffix.lower() in SUPPORTED_SUFFIXES
        and not f.name.startswith(".")
        and not _OUTPUT_NAME.search(f.name)
    )


def expand_inputs(items: Iterable[str]) -> list[Path]:
    """Files as given; folders searched recursively for supported files (skipping hidden files and kfusd's own
    ``*.kf.*`` outputs); anything with ``*``, ``?`` or ``[`` that is not an existing path expanded as a glob
    (``**`` recursive), keeping the supported files it matches. Order: as given, then sorted within each folder or
    glob; duplicates dropped. Raises UsageError for a pattern or folder that matches no supported file."""
    out: list[Path] = []
    seen: set[Path] = set()

    def add(p: Path) -> None:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            out.append(p)

    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if _is_candidate(f) and not _hidden_below(f, p))
            if not found:
                raise UsageError(p, "folder holds no USD, glTF or BVH files")
            for f in found:
                add(f)
        elif any(c in item for c in "*?[") and not p.exists():
            found = sorted(
                f
                for f in map(Path, glob.glob(item, recursive=True))
                if f.is_file() and f.suffix.lower() in SUPPORTED_SUFFIXES
            )
            if not found:
                raise UsageError(None, f"no USD, glTF or BVH file matches {item!r}")
            for f in found:
                add(f)
        else:
            add(p)
    return out


def _hidden_below(f: Path, root: Path) -> bool:
    """True when a folder between ``root`` and ``f`` is hidden (``.git``, ``.venv``...)."""
    return any(part.startswith(".") for part in f.relative_to(root).parts[:-1])


def run_parallel(
    func: Callable[[T], Any],
    items: list[T],
    jobs: int,
    on_error: Callable[[T, BaseException], Any] | None = None,
    progress_label: str | None = None,
) -> list[Any]:
    """``[func(i) for i in items]``, in ``jobs`` processes when jobs > 1; results in input order.

    In processes, an exception that escapes ``func`` (or a worker that dies, e.g. in native code) becomes
    ``on_error(item, exception)`` for that item when ``on_error`` is given, so the other results survive;
    without it, the exception propagates. ``progress_label`` draws a progress bar (on a terminal only).
    """
    if jobs <= 1 or len(items) <= 1:
        return [func(i) for i in items]
    with ProcessPoolExecutor(max_workers=min(jobs, len(items))) as pool:
        futures = [pool.submit(func, i) for i in items]
        results = []
        from kfusd.progress import progress

        pairs = list(zip(items, futures, strict=True))
        for item, future in progress(pairs, len(pairs), progress_label or "", progress_label is not None):
            try:
                results.append(future.result())
            except Exception as e:
                if on_error is None:
                    raise
                results.append(on_error(item, e))
        return results


def plan_compress(
    paths: list[Path],
    *,
    output: Path | None,
    report: Path | None,
    in_place: bool,
    backup: bool,
    dry_run: bool,
    report_to_stdout: bool = False,
) -> tuple[list[tuple[Path | None, Path | None]], PathPlan]:
    """Every path a ``compress`` batch reads and writes, before anything is read for reduction or written.

    Returns, per input, ``(output, report)`` as it will be written (``output`` None: the document's default,
    which for BVH is none; ``report`` None: no report file, with ``--report -`` or ``--dry-run``), and the
    :class:`~kfusd.paths.PathPlan`. Raises UsageError (one line naming both paths) when a written path is a
    read path or another written path, when an output, report or backup path is a folder, or when its folder
    does not exist. ``report`` is the user's ``--report`` path (one input only), None for the defaults (which
    :func:`separate_reports` keeps apart for inputs of one stem in one folder).
    """
    plan = PathPlan()
    planned: list[tuple[Path | None, Path | None]] = []
    for p in paths:
        for f, role in input_files(p):
            plan.read(f, role, p)
        dest = p if in_place else (output if output is not None else default_output_for(p))
        if in_place:
            plan.in_place.update(path_key(f) for f in buffer_files(p))
        no_report = dry_run or report_to_stdout
        planned.append((output, None if no_report else (report or default_report_for(p, dest))))
    if report is None and not (dry_run or report_to_stdout):
        dests = [p if in_place else (output if output is not None else default_output_for(p)) for p in paths]
        planned = [(o, r) for (o, _), r in zip(planned, separate_reports(paths, dests), strict=True)]
    if dry_run:
        return planned, plan
    for p, (out, rep) in zip(paths, planned, strict=True):
        dest = p if in_place else (out if out is not None else default_output_for(p))
        if dest is not None:
            plan.write(dest, f"the output of {p}", p, output=True)
            bin_path = gltf_bin_of(dest)
            if bin_path is not None:
                plan.write(bin_path, f"the buffer of the output of {p}", p, output=True)
        if rep is not None:
            plan.write(rep, f"the report of {p}", p)
        if in_place and backup:
            for f in buffer_files(p):
                plan.write(f.with_name(f.name + ".bak"), f"the backup of {f}", p)
    for w in plan.writes:
        _check_writable_place(w.path, w.role)
    plan.check()
    return planned, plan


def _check_writable_place(path: Path, role: str) -> None:
    """UsageError unless ``path`` is absent or a regular file, in an existing folder."""
    if os.path.lexists(path) and not is_regular_file(path):
        kind = "a folder" if path.is_dir() else "not a regular file"
        raise UsageError(path, f"{role} must be a file path, and this is {kind}")
    if not path.parent.is_dir():
        raise UsageError(path, f"{role} cannot be written: its output folder does not exist")


def separate_reports(paths: list[Path], outputs: list[Path | None]) -> list[Path]:
    """The default report path of each input (given its output), made distinct: inputs in one folder with one
    stem (walk.usda, walk.glb) would write the same ``walk.kf.report.json``; those get
    ``<input name>.kf.report.json`` (walk.glb.kf.report.json) instead."""
    defaults = [default_report_for(p, out) for p, out in zip(paths, outputs, strict=True)]
    count: dict[str, int] = {}
    for r in defaults:
        count[path_key(r)] = count.get(path_key(r), 0) + 1
    return [
        p.with_name(f"{p.name}.kf.report.json") if count[path_key(r)] > 1 else r
        for p, r in zip(paths, defaults, strict=True)
    ]
