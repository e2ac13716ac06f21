"""Reduce one clip with the chosen method and measure it, keeping what an earlier kfusd run spent in mind.

:func:`reduce_clip` is the step between a format reader and a writer: it runs the bounded reducer
(:func:`kfusd.reduce.bounded.reduce_bounded`) or the paper's method (:func:`kfusd.paper.reduce_paper`), measures
the result with the output's interpolation (:func:`kfusd.metric.measure`) and records the provenance the writers
store (``Clip.prior``). A clip that carries provenance (it was thinned by kfusd before) is re-compressed within
what is left of the bound (:func:`_reduce_again`). Provenance is read from the file, so it is untrusted input:
the grid of original sample times it asks for is capped (:data:`MAX_PRIOR_SAMPLES`,
:data:`PRIOR_SAMPLES_PER_KEY`).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kfusd.mesh import MeshSet, VertexError, mesh_weight_bound, vertex_error
from kfusd.metric import ErrorMeter
from kfusd.model import PRIOR_VERSION, Clip, Kind
from kfusd.options import CompressOptions, resolve
from kfusd.points import PointSet
from kfusd.reduce.bounded import reduce_bounded
from kfusd.reduce.objective import KEY_COUNT, Objective
from kfusd.size import skeleton_size_m
from kfusd.units import format_length

PRIOR_BUDGET_FLOOR = 0.01
"""A clip kfusd thinned before is kept as it is when less than this share of a bound is left (1%)."""

PRIOR_ATTEMPTS = 4
"""Reductions tried, each with a smaller bound, before a re-thinned clip that breaks its budget between its own
keys is kept as it is."""

MAX_PRIOR_SAMPLES = 1 << 20
"""Most samples of the original's uniform grid (:func:`prior_times`) a re-compression measures at; a recorded
sample rate asking for more is not used (a note says so)."""

PRIOR_SAMPLES_PER_KEY = 256
"""Most samples of that grid per sample time of the clip itself (its key times): a recorded sample rate asking
for more is not used either. Provenance is untrusted input: a 9.5 kB file claiming a 1 Hz grid over 10^6 s
must not make kfusd measure a million samples (3.8 GB); a real output keeps more than 1/256 of its
original's samples in all but extreme cases, which then lose only the check between their own keys."""


@dataclass
class ClipResult:
    """One clip before and after, with its verified error."""

    original: Clip
    reduced: Clip
    error: Any
    """kfusd.metric.ClipError of ``reduced`` against ``original``, measured with the output's interpolation."""
    seconds: float
    paper: Any = None
    """kfusd.paper.PaperResult when the paper method ran."""
    notes: list[str] = field(default_factory=list)
    """What the user should know about this clip (an earlier kfusd run's budget, see :func:`reduce_clip`)."""
    options: Any = None
    """The CompressOptions as resolved for this clip (kfusd.options.resolve: absolute bounds, skeleton size)."""
    bound: str = "joints"
    """What the position bound covered: "mesh" (the vertices of the meshes the clip drives) or "joints" (joints
    and virtual points)."""
    vertex: VertexError | None = None
    """The worst mesh vertex of ``reduced`` against ``original`` at every original sample time, world metres
    (kfusd.mesh.vertex_error), when a mesh set was given."""
    storage: Any = None
    """kfusd.io.web_plan.WebPlan: how a glTF output stores the keys (quantized, meshopt), when it does; then
    ``error`` and ``vertex`` include its measured deviation (:func:`with_storage`)."""


def reduce_clip(
    clip: Clip,
    options: CompressOptions,
    points: PointSet | None = None,
    mesh_set: MeshSet | None = None,
    *,
    reserve: float = 0.0,
    objective: Objective = KEY_COUNT,
) -> ClipResult:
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

    ``points``: what the position bound covers (:class:`kfusd.points.PointSet`, e.g.
    :func:`kfusd.mesh.mesh_point_set`; None: joints and virtual points). ``mesh_set``: the meshes the clip drives;
    their morph targets tighten ``max_weight_error`` to :func:`kfusd.mesh.mesh_weight_bound` where smaller, and
    the result names the worst vertex (``ClipResult.vertex``).

    ``reserve``: the share of each bound (of what is left of it, for a clip thinned before) the reduction leaves
    to the writer's storage (:data:`kfusd.options.QUANTIZE_SHARE` for quantized glTF outputs; default 0): the
    keys are chosen within the rest, the provenance records the whole bound, so that the writer may spend
    ``max_error_m - error_m`` (see :func:`with_storage`).

    ``objective``: what the bounded method minimizes (:mod:`kfusd.reduce.objective`; default the key count; a
    glTF output's bytes, :func:`kfusd.reduce.objective.objective_for`, also shares time sets between samplers).
    """
    t0 = time.perf_counter()
    options = resolve(options, skeleton_size_m(clip))  # relative lengths -> metres for this skeleton
    weight_bound = mesh_weight_bound(mesh_set, clip, options.max_error_m) if mesh_set is not None else None
    if weight_bound is not None and weight_bound < options.max_weight_error:
        options = dataclasses.replace(options, max_weight_error=weight_bound)
    keep = 1.0 - reserve
    if clip.prior is not None:
        result = dataclasses.replace(_reduce_again(clip, options, t0, points, keep, objective), options=options)
    else:
        limit, limit_weights = options.max_error_m * keep, options.max_weight_error * keep
        reduced, error, paper = _reduce(clip, options, limit, limit_weights, points, objective)
        prior = _spent(options, error.position_max_m, error.weights_max, uniform_rate(clip.sample_times()))
        reduced = dataclasses.replace(reduced, prior=prior)
        result = ClipResult(clip, reduced, error, time.perf_counter() - t0, paper, options=options)
    result.bound = points.label if points is not None else "joints"
    if mesh_set is not None:
        result.vertex = worst_vertex(mesh_set, clip, result.reduced)
    return result


def with_storage(result: ClipResult, plan: Any, reduced: Clip | None = None) -> ClipResult:
    """``result`` as its output stores it: the reduced clip with the storage plan's provenance
    (:class:`kfusd.io.web_plan.WebPlan`), and the error raised by the plan's measured deviation (three.js's
    playback of the stored keys against the float keys): position, joint origins, weights tracks and the worst
    vertex. By the triangle inequality the sum bounds the error of the stored file against the original.
    ``reduced``: the reduced clip to keep (default the plan's clip; a converted file's plan holds the converted
    clip, whose track ids are the output's)."""
    err = result.error
    dev, joint, weights = plan.deviation_m, plan.joint_deviation_m, plan.weights_deviation
    if err is not None and (dev or joint or weights):
        tracks = [dataclasses.replace(t, max=t.max + weights) if t.kind == Kind.WEIGHTS else t for t in err.tracks]
        err = dataclasses.replace(
            err,
            position_max_m=err.position_max_m + dev,
            joint_position_max_m=err.joint_position_max_m + joint,
            tracks=tracks,
        )
    vertex = result.vertex
    if vertex is not None and dev:
        vertex = dataclasses.replace(vertex, max_m=vertex.max_m + dev)
    reduced = plan.clip if reduced is None else reduced
    return dataclasses.replace(result, reduced=reduced, error=err, vertex=vertex, storage=plan)


VERTEX_CHUNK = 1 << 21
"""Most (time, vertex) pairs :func:`worst_vertex` plays at once (memory: about 128 bytes per pair per influence)."""


def worst_vertex(mesh_set: MeshSet, original: Clip, reduced: Clip) -> VertexError:
    """:func:`kfusd.mesh.vertex_error` at every original sample time, played in chunks of times."""
    times = original.sample_times()
    vertices = max((len(m.positions) for m in mesh_set.meshes), default=1)
    step = max(1, VERTEX_CHUNK // max(vertices, 1))
    worst = VertexError(0.0, None, None, None)
    for i in range(0, len(times), step):
        found = vertex_error(mesh_set, original, reduced, times[i : i + step])
        if found.max_m > worst.max_m:
            worst = found
    return worst


def _measure(original: Clip, reduced: Clip, options: CompressOptions, points: PointSet | None, times=None):
    """The ClipError of ``reduced`` with the bound's point set (kfusd.metric.ErrorMeter)."""
    return ErrorMeter(original, times, options.virtual_distance_m, points).measure(reduced)


def _reduce(
    clip: Clip,
    options: CompressOptions,
    max_error_m: float,
    max_weight_error: float,
    points: PointSet | None,
    objective: Objective = KEY_COUNT,
) -> tuple:
    """(reduced clip, its ClipError against ``clip``, PaperResult or None) with the chosen method."""
    if options.method == "paper":
        from kfusd.paper import reduce_paper  # imports scipy: loaded only for the paper method (start-up time)

        paper = reduce_paper(clip, threshold=options.threshold, keep=options.keep)
        return paper.clip, _measure(clip, paper.clip, options, points), paper
    result = reduce_bounded(
        clip,
        max_error_m=max_error_m,
        max_rotation_deg=options.max_rotation_deg,
        max_weight_error=max_weight_error,
        virtual_distance_m=options.virtual_distance_m,
        keep=options.keep,
        refit=options.refit,
        points=points,
        objective=objective,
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


def _reduce_again(
    clip: Clip,
    options: CompressOptions,
    t0: float,
    points: PointSet | None,
    keep: float = 1.0,
    objective: Objective = KEY_COUNT,
) -> ClipResult:
    """:func:`reduce_clip` for a clip an earlier kfusd run thinned (``clip.prior`` set)."""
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
        return _unchanged(clip, options, t0, notes, points)
    between = None
    between_meter: ErrorMeter | None = None  # the input played at the original's times: evaluated once, not per try
    scale = 1.0
    for _ in range(PRIOR_ATTEMPTS if bounded else 1):
        limit, limit_weights = (left * scale * keep, left_weights * scale * keep) if bounded else (1.0, 1.0)
        reduced, error, paper = _reduce(clip, options, limit, limit_weights, points, objective)
        if times is None or reduced.keys == clip.keys:
            break
        if np.array_equal(times, clip.sample_times()):
            between = error  # at the input's own sample times: the reduction's final error is this measurement
        else:
            if between_meter is None:
                between_meter = ErrorMeter(clip, times, options.virtual_distance_m, points)
            between = between_meter.measure(reduced)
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
        return _unchanged(clip, options, t0, notes, points)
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


def _unchanged(
    clip: Clip, options: CompressOptions, t0: float, notes: list[str], points: PointSet | None
) -> ClipResult:
    error = _measure(clip, clip, options, points)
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
    :data:`MAX_PRIOR_SAMPLES` samples, or more than :data:`PRIOR_SAMPLES_PER_KEY` per sample time of the clip."""
    own = clip.sample_times()
    if len(own) < 2:
        return None
    steps = float(own[-1] - own[0]) * rate
    if not steps < min(MAX_PRIOR_SAMPLES, PRIOR_SAMPLES_PER_KEY * len(own)):  # also inf and NaN
        return None
    n = int(np.floor(steps + 1e-6)) + 1
    return np.union1d(own[0] + np.arange(n) / rate, own)
