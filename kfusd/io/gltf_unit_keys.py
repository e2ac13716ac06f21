"""What non-unit rotation keys of a glTF input look like in three.js, for the report.

The glTF reader normalizes rotation keys that are not unit length (the spec defines rotations as unit
quaternions; the Khronos validator accepts lengths within about 0.001 of 1) and kfusd measures against those unit
keys. three.js plays keys as stored: a key of length ``l`` turns the node and scales its subtree by ``l**2``, so a
page shows the input's subtrees scaled and the output's (which stores unit keys) not. kfusd keeps storing unit
keys -- what the spec defines and every normalizing player shows the same for input and output -- and says how
far three.js's picture of the input lies from those unit keys, on what the bound covers (mesh vertices, or joints
and their virtual points), at every key time and midpoint: :func:`unit_key_notes`.

Why not write the input's lengths instead: the output's keys are other keys (fewer, quantized), so the lengths
between kept keys would be an interpolation of the input's, and three.js's slerp of non-unit keys (its
``slerpFlat`` renormalizes only where it falls back to a lerp) is not the same as the input's; kfusd's meter and
reduction work on unit keys, so the bound could no longer be stated for three.js either way.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from kfusd.io.gltf_accessors import STORAGE_FORMATS, dequantize
from kfusd.model import Interpolation, Kind, Storage

NOTE_SHARE = 0.01
"""Say so when three.js's picture of the input lies more than this share of the bound from its unit keys."""


def _tolerance(storage: Storage, raw: np.ndarray) -> float:
    """The reader's tolerance on |len-1| (below it, keys count as unit: float32 or integer rounding)."""
    return 1e-5 if storage == Storage.FLOAT32 else 4.0 / np.iinfo(raw.dtype).max


def unit_key_notes(sources: dict[tuple[str, str], Any], result: Any, points: Any) -> list[str]:
    """A note for ``result`` (a :class:`kfusd.reduce.clip.ClipResult` of a glTF clip read with ``sources``, the
    reader's :class:`kfusd.io.gltf_read.ChannelSource` by (clip, track id)) when its LINEAR/STEP rotation keys
    are not unit length and three.js, playing them as stored, shows the bound's points (``points``: the mesh
    :class:`kfusd.points.PointSet`, or None for joints and virtual points) more than :data:`NOTE_SHARE` of the
    bound away from the unit keys kfusd measures against. The note gives that distance D (metres, measured with
    :func:`kfusd.io.three_playback.three_deviation` at every key time and midpoint) and what three.js can show
    between input and output: up to D plus the reported error (triangle inequality). [] otherwise."""
    clip, options = result.original, result.options
    played: dict[str, np.ndarray] = {}
    worst = 0.0
    for t in clip.tracks:
        s = sources.get((clip.name, t.id))
        if t.kind != Kind.ROTATION or s is None or t.interpolation == Interpolation.CUBICSPLINE:
            continue
        keys = dequantize(s.raw, STORAGE_FORMATS[s.storage][1])[:, 0]
        off = float(np.abs(np.linalg.norm(keys, axis=-1) - 1.0).max(initial=0.0))
        if off > _tolerance(s.storage, s.raw):
            played[t.id] = keys
            worst = max(worst, off)
    if not played or options is None:
        return []
    from kfusd.io.three_playback import three_deviation

    times = clip.sample_times()
    times = np.unique(np.concatenate([times, (times[1:] + times[:-1]) / 2]))
    shown = three_deviation(clip, played, times, options.virtual_distance_m, points=points).position_m
    bound = options.max_error_m
    if not shown > NOTE_SHARE * bound:
        return []
    reported = max(result.error.position_max_m, result.vertex.max_m if result.vertex is not None else 0.0)
    where = "mesh" if points is not None else "joints and virtual points"
    return [
        f"{clip.name}: rotation keys not unit length (max |len-1| {worst:.2g}): three.js scales their subtrees, up "
        f"to {shown * 1e3:.3g} mm at the {where}; the output stores unit keys, as the glTF spec defines rotations: "
        f"three.js shows up to {(shown + reported) * 1e3:.3g} mm of change"
    ]


def three_js_result(doc: Any, result: Any, points: Any) -> Any:
    """``result`` (a :class:`kfusd.reduce.clip.ClipResult` of a clip of ``doc``, a glTF document, written without a
    web storage plan: ``--no-quantize``) with its error raised to what three.js r187 shows between the input and
    the output, each played as three.js plays it (:meth:`kfusd.io.gltf.GltfDocument.as_three_js_shows`: the
    output's keys as the writer stores them, the input's as stored); unchanged where a plan was made (the plan
    was held to it) or three.js shows no more than the result says. ``points``: the bound's point set, or None
    for the joints and their virtual points."""
    import dataclasses

    from kfusd.io.web_plan import WebPlan
    from kfusd.reduce.clip import with_storage

    if result.storage is not None or result.error is None or result.options is None:
        return result
    sources = doc._sources
    found = [s.times for (clip, _), s in sources.items() if clip == result.original.name]
    if not found:
        return result
    at = np.unique(np.concatenate(found))
    plan = doc.as_three_js_shows(WebPlan(result.reduced), result.options.virtual_distance_m, at, points)
    if not (plan.deviation_m or plan.joint_deviation_m):
        return result
    raised = with_storage(result, plan, reduced=result.reduced)
    return dataclasses.replace(raised, storage=None, notes=[*result.notes, *plan.notes])
