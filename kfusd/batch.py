"""Many inputs: expanding files, folders and globs, and running them in parallel processes."""

from __future__ import annotations

import glob
import re
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

from kfusd.errors import UsageError
from kfusd.io import SUPPORTED_SUFFIXES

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
