"""The main job: open a file, reduce every clip, verify, write the thinned copy and the report.

This module only orchestrates; formats live in ``kfusd.io``, algorithms in ``kfusd.reduce`` and
``kfusd.paper``, the error metric in ``kfusd.error``, the report in ``kfusd.report``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kfusd import convert
from kfusd.errors import InputError, UsageError
from kfusd.io import Document, format_of, open_document
from kfusd.paths import Use, buffer_files, gltf_bin_of, path_key, refuse_overlap, same_path
from kfusd.reduce.clip import (  # noqa: F401  (re-exported: kfusd.check and the report use them from here)
    MAX_PRIOR_SAMPLES,
    PRIOR_ATTEMPTS,
    PRIOR_BUDGET_FLOOR,
    ClipResult,
    prior_times,
    reduce_clip,
    uniform_rate,
)

METHODS = ("bounded", "paper")


@dataclass(frozen=True)
class CompressOptions:
    """What to keep. Defaults are visually lossless on a human-size character (see docs/architecture.md)."""

    method: str = "bounded"
    """"bounded" (default: fewest keys for a guaranteed world-space error) or "paper" (Matsuda & Kondo)."""
    max_error_m: float = 0.001
    """Max world-space position error of joints and virtual points, metres (default 1 mm)."""
    max_rotation_deg: float | None = None
    """Optional cap on each joint's local rotation error, degrees (default: none, the position bound rules)."""
    max_weight_error: float = 0.001
    """Max morph/blend-shape weight error, weight units (default 0.001)."""
    keep: float | None = None
    """Budget mode: keep this share of keys per key-sharing group (0 < keep <= 1) and minimize the error."""
    threshold: float = 0.13
    """Paper method: the ISD refinement threshold (the paper's 0.13)."""
    virtual_distance_m: float = 0.1
    """Distance of the virtual points around each joint, metres (default 10 cm)."""
    bvh_units: float | str = "auto"
    """Metres per BVH unit, or "auto" to guess from the skeleton's height."""
    refit: bool = False
    """Bounded method: least-squares refit of the kept keys' values (default off; measured 7-14% fewer keys on
    CMU mocap at the same verified bound, see bench/core_refit.py)."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise UsageError(None, f"unknown method {self.method!r}: choose one of {', '.join(METHODS)}")
        if self.keep is not None and not 0.0 < self.keep <= 1.0:
            raise UsageError(None, f"--keep must be a fraction in (0, 1], got {self.keep}")
        for name in ("max_error_m", "max_weight_error", "virtual_distance_m", "threshold"):
            if not getattr(self, name) > 0:
                raise UsageError(None, f"{name} must be positive")
        if self.max_rotation_deg is not None and not self.max_rotation_deg > 0:
            raise UsageError(None, "max_rotation_deg must be positive")

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "max_error_m": self.max_error_m,
            "max_rotation_deg": self.max_rotation_deg,
            "max_weight_error": self.max_weight_error,
            "keep": self.keep,
            "threshold": self.threshold if self.method == "paper" else None,
            "virtual_distance_m": self.virtual_distance_m,
            "refit": self.refit if self.method == "bounded" else None,
        }


@dataclass
class CompressResult:
    """Everything the report is made from."""

    input: Path
    input_format: str
    output: Path | None
    written: list[Path]
    options: CompressOptions
    clips: list[ClipResult]
    seconds: float
    notes: list[str] = field(default_factory=list)


def resolve_output(doc: Document, output: str | Path | None, in_place: bool) -> Path | None:
    """The path to write, refusing to overwrite the input unless ``in_place``."""
    src = Path(doc.path)
    if in_place:
        if output is not None:
            raise UsageError(None, "--in-place and -o/--output exclude each other")
        return src
    dest = Path(output) if output is not None else doc.default_output()
    if dest is None:
        return None
    if same_path(dest, src):
        raise UsageError(dest, "the output would overwrite the input; pass --in-place to replace it")
    return dest


def read_files(doc: Document) -> list[Path]:
    """Every file ``doc`` was read from (a glTF's external buffers and images, a USD stage's layers)."""
    files = getattr(doc, "read_files", None)
    return list(files()) if callable(files) else [Path(doc.path)]


def refuse_replacing_reads(doc: Document, dest: Path, in_place: bool, protect: Sequence[Use] = ()) -> None:
    """The writers' last-moment check: UsageError (naming both paths) when ``dest`` or the ``.bin`` of a ``.gltf``
    ``dest`` is a file ``doc`` read (except the input and its buffers in an in-place write) or one of ``protect``
    (what the rest of the run reads and writes, see :class:`kfusd.paths.PathPlan`)."""
    src = Path(doc.path)
    own = [Use(f, "the input" if i == 0 else f"a file {src} reads", src) for i, f in enumerate(read_files(doc))]
    rewritten = {path_key(f) for f in buffer_files(src)} if in_place else set()
    targets = [(dest, f"the output of {src}")]
    bin_path = gltf_bin_of(dest)
    if bin_path is not None:
        targets.append((bin_path, f"the buffer of the output of {src}"))
    for path, role in targets:
        if path_key(path) in rewritten:
            continue
        refuse_overlap(path, role, [*own, *protect])


def compress_document(
    doc: Document,
    output: str | Path | None = None,
    options: CompressOptions | None = None,
    *,
    in_place: bool = False,
    dry_run: bool = False,
    protect: Sequence[Use] = (),
    before_save: Callable[[CompressResult], object] | None = None,
) -> CompressResult:
    """Reduce every clip of an open document and write the thinned copy (unless ``dry_run``).

    Nothing the document read is replaced (except the input itself with ``in_place``), nor any of ``protect``
    (other paths of the run: see :func:`refuse_replacing_reads`). ``before_save`` is called with the result
    (``written`` still empty) after the reduction and before anything is written: the CLI builds the report
    there, so that a report that cannot be made stops the run before it writes."""
    options = options or CompressOptions()
    t0 = time.perf_counter()
    src_format = format_of(doc.path)
    dest = resolve_output(doc, output, in_place)
    if dest is not None and not dry_run and not dest.parent.is_dir():
        raise UsageError(dest, "the output folder does not exist")
    # another output format (or a BVH input, which kfusd never writes back): convert, thin, write anew
    cross_format = dest is not None and (src_format == "bvh" or convert.output_format(dest) != src_format)
    clips, conversion_notes = convert.clips_for(doc, dest) if cross_format else (list(doc.animations.clips), [])
    results = [reduce_clip(c, options) for c in clips]
    result = CompressResult(
        input=Path(doc.path),
        input_format=src_format,
        output=dest,
        written=[],
        options=options,
        clips=results,
        seconds=time.perf_counter() - t0,
        notes=list(doc.animations.notes) + conversion_notes + [n for r in results for n in r.notes],
    )
    if dest is not None and not dry_run:
        refuse_replacing_reads(doc, dest, in_place, protect)
    if before_save is not None:
        before_save(result)
    if dest is not None and not dry_run:
        if protect and hasattr(doc, "protect"):
            doc.protect = list(protect)  # the USD writer checks its copies of other layers against these
        reduced = [r.reduced for r in results]
        saved = convert.save_as(reduced, dest) if cross_format else doc.save(reduced, dest)
        result.written = [Path(p) for p in saved] if isinstance(saved, (list, tuple)) else [dest]
        result.notes = list(doc.animations.notes) + conversion_notes + [n for r in results for n in r.notes]
        result.seconds = time.perf_counter() - t0
    return result


def compress_file(
    path: str | Path,
    output: str | Path | None = None,
    options: CompressOptions | None = None,
    *,
    in_place: bool = False,
    dry_run: bool = False,
    protect: Sequence[Use] = (),
    before_save: Callable[[CompressResult], object] | None = None,
) -> CompressResult:
    """Open ``path``, reduce, write. The input is never modified unless ``in_place``; nor is any of ``protect``.
    ``before_save``: see :func:`compress_document`."""
    options = options or CompressOptions()
    path = Path(path)
    if not os.access(path, os.R_OK) and path.exists():
        raise InputError(path, "permission denied")
    doc = open_document(path, bvh_units=options.bvh_units)
    return compress_document(
        doc, output, options, in_place=in_place, dry_run=dry_run, protect=protect, before_save=before_save
    )
