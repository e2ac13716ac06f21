"""The main job: open a file, reduce every clip, verify, write the thinned copy and the report.

This module only orchestrates; formats live in ``kfusd.io``, algorithms in ``kfusd.reduce`` and
``kfusd.paper``, the error metric in ``kfusd.error``, the report in ``kfusd.report``.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kfusd.errors import InputError, UsageError
from kfusd.io import Document, format_of, open_document
from kfusd.model import Clip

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
        }


@dataclass
class ClipResult:
    """One clip before and after, with its verified error."""

    original: Clip
    reduced: Clip
    error: Any
    """kfusd.error.ClipError of ``reduced`` against ``original``, measured with the output's interpolation."""
    seconds: float
    paper: Any = None
    """kfusd.paper.PaperResult when the paper method ran."""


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


def reduce_clip(clip: Clip, options: CompressOptions) -> ClipResult:
    """Reduce one clip with the chosen method and measure the result against the original."""
    from kfusd.error import measure

    t0 = time.perf_counter()
    paper = None
    if options.method == "paper":
        from kfusd.paper import reduce_paper

        paper = reduce_paper(clip, threshold=options.threshold, keep=options.keep)
        reduced = paper.clip
        error = measure(clip, reduced, virtual_distance_m=options.virtual_distance_m)
    else:
        from kfusd.reduce import reduce_bounded

        result = reduce_bounded(
            clip,
            max_error_m=options.max_error_m,
            max_rotation_deg=options.max_rotation_deg,
            max_weight_error=options.max_weight_error,
            virtual_distance_m=options.virtual_distance_m,
            keep=options.keep,
        )
        reduced, error = result.clip, result.error
    return ClipResult(clip, reduced, error, time.perf_counter() - t0, paper)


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
    if dest.exists() and dest.resolve() == src.resolve():
        raise UsageError(dest, "the output would overwrite the input; pass --in-place to replace it")
    return dest


def compress_document(
    doc: Document,
    output: str | Path | None = None,
    options: CompressOptions | None = None,
    *,
    in_place: bool = False,
    dry_run: bool = False,
) -> CompressResult:
    """Reduce every clip of an open document and write the thinned copy (unless ``dry_run``)."""
    options = options or CompressOptions()
    t0 = time.perf_counter()
    src_format = format_of(doc.path)
    dest = resolve_output(doc, output, in_place)
    if dest is not None and not dry_run and not dest.parent.is_dir():
        raise UsageError(dest, "the output folder does not exist")
    clips = list(doc.animations.clips)
    if src_format == "bvh" and dest is not None:
        from kfusd.convert import regroup

        clips = [regroup(c, format_of(dest)) for c in clips]
    results = [reduce_clip(c, options) for c in clips]
    written: list[Path] = []
    if dest is not None and not dry_run:
        saved = doc.save([r.reduced for r in results], dest)
        written = [Path(p) for p in saved] if isinstance(saved, (list, tuple)) else [dest]
    return CompressResult(
        input=Path(doc.path),
        input_format=src_format,
        output=dest,
        written=written,
        options=options,
        clips=results,
        seconds=time.perf_counter() - t0,
        notes=list(doc.animations.notes),
    )


def compress_file(
    path: str | Path,
    output: str | Path | None = None,
    options: CompressOptions | None = None,
    *,
    in_place: bool = False,
    dry_run: bool = False,
) -> CompressResult:
    """Open ``path``, reduce, write. The input is never modified unless ``in_place``."""
    options = options or CompressOptions()
    path = Path(path)
    if not os.access(path, os.R_OK) and path.exists():
        raise InputError(path, "permission denied")
    doc = open_document(path, bvh_units=options.bvh_units)
    return compress_document(doc, output, options, in_place=in_place, dry_run=dry_run)
