"""The part of what three.js shows between a glTF input and its output that comes from the input's rotation keys
not being exactly unit length, added to the reported error (qa2 Q3).

kfusd measures against the input's rotation keys normalized (the glTF reader's unit keys); three.js plays keys as
stored, and a key of length ``1 + e`` scales the node's subtree by about ``1 + 2e``. Where the output stores
other keys for such a track (quantized from the unit keys, or fewer of them), three.js's picture of the output
lacks the input's scaling, so the client shows up to that much more than kfusd's figure. Keys within the
reader's tolerance (``|len - 1| <= 1e-5``, no :mod:`kfusd.io.gltf_unit_keys` note) are common in exporters'
float32 files, and a long lever makes them visible: three.js's SimpleSkinning.gltf (``|len - 1|`` up to 5e-6, a
vertex 6 units from its bone) showed 0.408 mm where kfusd reported 0.353 mm, its storage deviation.

:func:`stored_length_deviation` measures that distance D (three.js's playback of the input's stored keys against
the unit keys, on the bound's points, at every sample time and midpoint); :func:`with_stored_lengths` adds it to
the result's position error, worst vertex and provenance: by the triangle inequality the sum bounds what three.js
shows between input and output. Tracks the output stores bit-exact (every key kept, not quantized) are the same
keys on both sides and do not count; keys unit to float32 rounding (:data:`UNIT_ROUNDING`) neither.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from kfusd.io.gltf_accessors import STORAGE_FORMATS, dequantize
from kfusd.model import Interpolation, Kind

UNIT_ROUNDING = 1e-6
"""Largest ``|len - 1|`` of a rotation key taken as unit: a unit quaternion rounded to float32 is within about
2.4e-7 of 1 (four components, half an ulp each); lengths further off were stored that way."""


def _rewritten(result: Any, track_id: str, source: Any) -> bool:
    """Whether the output stores other keys than the input for ``track_id``: quantized by the storage plan, left
    out as at rest, or not every key kept."""
    plan = result.storage
    if plan is not None and (track_id in plan.tracks or track_id in plan.at_rest):
        return True
    reduced = {t.id: t for t in result.reduced.tracks}.get(track_id)
    return reduced is None or reduced.keys != len(source.times)


def stored_length_deviation(sources: dict[tuple[str, str], Any], result: Any, points: Any) -> float:
    """D, metres: how far three.js's playback of the input's stored LINEAR/STEP rotation keys lies from the unit
    keys kfusd measures against (:func:`kfusd.io.three_playback.three_deviation` on ``points``, the mesh
    :class:`kfusd.points.PointSet` or None for joints and virtual points, at the input's sample times and their
    midpoints), when a track whose keys are off unit by more than :data:`UNIT_ROUNDING` is rewritten by the
    output; every such track is played as stored. 0.0 otherwise."""
    clip, options = result.original, result.options
    played: dict[str, np.ndarray] = {}
    rewritten = False
    for t in clip.tracks:
        s = sources.get((clip.name, t.id))
        if t.kind != Kind.ROTATION or s is None or t.interpolation == Interpolation.CUBICSPLINE:
            continue
        keys = dequantize(s.raw, STORAGE_FORMATS[s.storage][1])[:, 0]
        if float(np.abs(np.linalg.norm(keys, axis=-1) - 1.0).max(initial=0.0)) > UNIT_ROUNDING:
            played[t.id] = keys
            rewritten = rewritten or _rewritten(result, t.id, s)
    if not rewritten or options is None:
        return 0.0
    from kfusd.io.three_playback import three_deviation

    times = clip.sample_times()
    times = np.unique(np.concatenate([times, (times[1:] + times[:-1]) / 2]))
    return float(three_deviation(clip, played, times, options.virtual_distance_m, points=points).position_m)


def with_stored_lengths(result: Any, deviation_m: float) -> Any:
    """``result`` (a :class:`kfusd.reduce.clip.ClipResult`) with ``deviation_m`` added to its position error, its
    worst vertex and the provenance its output records (``prior.error_m``)."""
    if not deviation_m > 0:
        return result
    changes: dict[str, Any] = {}
    if result.error is not None:
        changes["error"] = dataclasses.replace(result.error, position_max_m=result.error.position_max_m + deviation_m)
    if result.vertex is not None:
        changes["vertex"] = dataclasses.replace(result.vertex, max_m=result.vertex.max_m + deviation_m)
    prior = result.reduced.prior
    if prior is not None and prior.get("error_m") is not None:
        changes["reduced"] = dataclasses.replace(
            result.reduced, prior={**prior, "error_m": float(prior["error_m"]) + deviation_m}
        )
    return dataclasses.replace(result, **changes)
