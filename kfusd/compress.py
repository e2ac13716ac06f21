"""The main job: open a file, reduce every clip, verify, write the thinned copy and the report.

This module only orchestrates; formats live in ``kfusd.io``, algorithms in ``kfusd.reduce`` and
``kfusd.paper``, the error metric in ``kfusd.error``, the report in ``kfusd.report``.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kfusd.errors import InputError, UsageError
from kfusd.io import Document, format_of, open_document
from kfusd.model import PRIOR_VERSION, Clip
from kfusd.options import CompressOptions

METHODS = ("bounded", "paper")

PRIOR_BUDGET_FLOOR = 0.01
"""A clip kfusd thinned before is kept as it is when less than this share of a bound is left (1%)."""

PRIOR_ATTEMPTS = 4
"""Reductions tried, each with a smaller bound, before a re-thinned clip that breaks its budget between its own
keys is kept as it is."""

MAX_PRIOR_SAMPLES = 1 << 20
"""Most samples of the original's uniform grid (:func:`prior_times`) a re-compression measures at; a recorded
sample rate asking for more is not used (a note says so)."""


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
    notes: list[str] = field(default_factory=list)
    """What the user should know about this clip (an earlier kfusd run's budget, see :func:`reduce_clip`)."""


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
    """Reduce one clip with the chosen method and measure the result against the original.

    The reduced clip's :attr:`~kfusd.model.Clip.prior` records what was spent (the writers store it in the
    output), so that compressing an output again never takes it further than the bound from the *original*:
    when ``clip.prior`` says an earlier kfusd run already spent ``error_m`` (and ``weights_error``), the bounded
    method gets only what is left of ``max_error_m`` (and ``max_weight_error``); with less than
    :data:`PRIOR_BUDGET_FLOOR` of a bound left the clip is kept as it is. When the earlier run recorded the
    original's uniform sample rate, the new keys must also keep the remaining budget between the input's keys,
    at every original sample time (:func:`prior_times`): the triangle inequality then bounds the error against
    the original by the bound. The report's error is against this run's input; ``ClipResult.notes`` tell the
    total against the original.
    """
    t0 = time.perf_counter()
    if clip.prior is not None:
        return _reduce_again(clip, options, t0)
    reduced, error, paper = _reduce(clip, options, options.max_error_m, options.max_weight_error)
    prior = _spent(options, error.position_max_m, error.weights_max, uniform_rate(clip.sample_times()))
    reduced = dataclasses.replace(reduced, prior=prior)
    return ClipResult(clip, reduced, error, time.perf_counter() - t0, paper)


def _reduce(clip: Clip, options: CompressOptions, max_error_m: float, max_weight_error: float) -> tuple:
    """(reduced clip, its ClipError against ``clip``, PaperResult or None) with the chosen method."""
    from kfusd.error import measure

    if options.method == "paper":
        from kfusd.paper import reduce_paper

        paper = reduce_paper(clip, threshold=options.threshold, keep=options.keep)
        return paper.clip, measure(clip, paper.clip, virtual_distance_m=options.virtual_distance_m), paper
    from kfusd.reduce import reduce_bounded

    result = reduce_bounded(
        clip,
        max_error_m=max_error_m,
        max_rotation_deg=options.max_rotation_deg,
        max_weight_error=max_weight_error,
        virtual_distance_m=options.virtual_distance_m,
        keep=options.keep,
        refit=options.refit,
    )
    return result.clip, result.error, None


def _spent(options: CompressOptions, error_m: float, weights_error: float, rate: float | None) -> dict[str, Any]:
    """The provenance dict of a reduced clip (see :func:`kfusd.model.checked_prior`)."""
    bounded = options.method == "bounded" and options.keep is None
    return {
        "version": PRIOR_VERSION,
        "max_error_m": options.max_error_m if bounded else None,
        "error_m": float(error_m),
        "weights_error": float(weights_error),
        "sample_rate_hz": rate,
    }


def _reduce_again(clip: Clip, options: CompressOptions, t0: float) -> ClipResult:
    """:func:`reduce_clip` for a clip an earlier kfusd run thinned (``clip.prior`` set)."""
    from kfusd.error import measure
    from kfusd.units import format_length

    prior = clip.prior or {}
    spent, spent_weights = prior["error_m"], prior.get("weights_error") or 0.0
    rate = prior.get("sample_rate_hz")
    bound = format_length(options.max_error_m)
    notes: list[str] = []
    times = prior_times(clip, rate) if rate else None
    if rate and times is None:
        notes.append(f"{clip.name}: recorded sample rate {rate:g} Hz asks for too many samples; not used")
    bounded = options.method == "bounded" and options.keep is None
    left, left_weights = options.max_error_m - spent, options.max_weight_error - spent_weights
    already = f"{clip.name}: already thinned by kfusd to {format_length(spent)}"
    if bounded and (
        left < PRIOR_BUDGET_FLOOR * options.max_error_m or left_weights < PRIOR_BUDGET_FLOOR * options.max_weight_error
    ):
        notes.append(f"{already}; no error budget left under {bound}; kept as it is")
        return _unchanged(clip, options, t0, notes)
    between = None
    scale = 1.0
    for _ in range(PRIOR_ATTEMPTS if bounded else 1):
        limit, limit_weights = (left * scale, left_weights * scale) if bounded else (1.0, 1.0)
        reduced, error, paper = _reduce(clip, options, limit, limit_weights)
        if times is None or reduced.keys == clip.keys:
            break
        between = measure(clip, reduced, times=times, virtual_distance_m=options.virtual_distance_m)
        if not bounded:
            break
        over = max(between.position_max_m / left, between.weights_max / left_weights)
        if over <= 1.0:
            break
        scale *= min(0.9 / over, 0.7)
    else:
        notes.append(
            f"{already}; new keys within the {format_length(left)} left under {bound} at its own keys broke it "
            "between them; kept as it is"
        )
        return _unchanged(clip, options, t0, notes)
    position = max(error.position_max_m, between.position_max_m if between is not None else 0.0)
    weights = max(error.weights_max, between.weights_max if between is not None else 0.0)
    total = _spent(options, spent + position, spent_weights + weights, rate)
    if bounded and reduced.keys == clip.keys:
        notes.append(f"{already}; no key can go within the {format_length(left)} left under {bound}")
    elif bounded:
        notes.append(
            f"{already}; reduced within the {format_length(left)} left under {bound}: at most "
            f"{format_length(total['error_m'])} from the original"
        )
    else:
        notes.append(f"{already}; now at most {format_length(total['error_m'])} from the original")
    reduced = dataclasses.replace(reduced, prior=total)
    return ClipResult(clip, reduced, error, time.perf_counter() - t0, paper, notes)


def _unchanged(clip: Clip, options: CompressOptions, t0: float, notes: list[str]) -> ClipResult:
    from kfusd.error import measure

    error = measure(clip, clip, virtual_distance_m=options.virtual_distance_m)
    return ClipResult(clip, clip, error, time.perf_counter() - t0, None, notes)


def uniform_rate(times: np.ndarray) -> float | None:
    """The sample rate in Hz when ``times`` (seconds, increasing, at least 3) lie on one uniform grid to within a
    thousandth of a step (or float32 rounding); a rate within 1e-4 of an integer is that integer. Else None."""
    times = np.asarray(times, dtype=np.float64)
    if len(times) < 3 or not times[-1] > times[0]:
        return None
    rate = (len(times) - 1) / float(times[-1] - times[0])
    nearest = round(rate)
    if nearest >= 1 and abs(rate - nearest) <= 1e-4 * rate:
        rate = float(nearest)
    grid = times[0] + np.arange(len(times)) / rate
    tolerance = max(1e-3 / rate, 4.0 * float(np.spacing(np.float32(np.abs(times).max()))))
    return rate if float(np.abs(times - grid).max()) <= tolerance else None


def prior_times(clip: Clip, rate: float) -> np.ndarray | None:
    """The original's sample times as an earlier kfusd run recorded them: every ``1/rate`` seconds over the
    clip's time range (which thinning keeps), plus the clip's own key times. None when that would be more than
    :data:`MAX_PRIOR_SAMPLES` samples."""
    own = clip.sample_times()
    if len(own) < 2:
        return None
    steps = float(own[-1] - own[0]) * rate
    if not steps < MAX_PRIOR_SAMPLES:  # also inf and NaN
        return None
    n = int(np.floor(steps + 1e-6)) + 1
    return np.union1d(own[0] + np.arange(n) / rate, own)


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
        notes=list(doc.animations.notes) + [n for r in results for n in r.notes],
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
