"""The part of what three.js shows between a glTF input and its output that comes from the input's rotation keys
not being exactly unit length, added to the reported error (qa2 Q3).

kfusd measures against the input's rotation keys normalized (the glTF reader's unit keys); three.js plays keys as
stored, and a key of length ``1 + e`` scales the node's subtree by about ``1 + 2e``. Where the output stores
other keys for such a track (quantized from the unit keys, or fewer of them), three.js's picture of the output
lacks the input's scaling, so the client shows up to that much more than kfusd's figure. Keys within the
reader's tolerance (``|len - 1| <= 1e-5``, no :mod:`kfusd.io.gltf_unit_keys` note) are common in exporters'
float32 files, and a long lever makes them visible: three.js's SimpleSkinning.gltf (``|len - 1|`` up to 5e-6, a
vertex 6 units from its bone) showed 0.408 mm where kfusd reported 0.353 mm, its storage deviation.

:func:`input_deviation` measures that distance D (three.js's playback of the input's stored keys against the
unit keys, on the bound's points, at every sample time and midpoint); :func:`spending` takes it from the storage
plan's budget before the plan is made (so that quantization and D together stay within the bound);
:func:`with_stored_lengths` adds it to the result's position error and worst vertex (and to the provenance where
no plan took it): by the triangle inequality the sum bounds what three.js shows between input and output. Tracks
the output stores bit-exact (every key kept, not quantized) are the same keys on both sides and do not count; keys
unit to float32 rounding (:data:`UNIT_ROUNDING`) neither, nor keys the reader normalizes with a note
(:data:`READER_TOLERANCE`, qa D1: :mod:`kfusd.io.gltf_unit_keys`), nor normalized integers (qa2 Q2). The
reduction itself is not given less of the bound: where it drops keys of such a track, D is reported on top of its
error (and may take it over the bound).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from kfusd.io.gltf_accessors import STORAGE_FORMATS, dequantize
from kfusd.model import Interpolation, Kind, Storage

UNIT_ROUNDING = 1e-6
"""Largest ``|len - 1|`` of a rotation key taken as unit: a unit quaternion rounded to float32 is within about
2.4e-7 of 1 (four components, half an ulp each); lengths further off were stored that way."""

READER_TOLERANCE = 1e-5
"""Largest ``|len - 1|`` of float keys the glTF reader takes as unit (``kfusd.io.gltf_unit_keys._tolerance``):
tracks further off are normalized with a note, and :func:`kfusd.io.gltf_unit_keys.unit_key_notes` says what
three.js shows of them (qa D1); they are left to it here."""


def _off_unit(sources: dict[tuple[str, str], Any], clip: Any) -> dict[str, np.ndarray]:
    """The stored keys (N, 4) of each float LINEAR/STEP rotation track of ``clip`` off unit by more than
    :data:`UNIT_ROUNDING` and at most :data:`READER_TOLERANCE`, by track id. Normalized-integer keys
    (KHR_mesh_quantization, gltfpack) are left to the reader and meter, which handle their lengths on their own
    (qa2 Q2, D9)."""
    played: dict[str, np.ndarray] = {}
    for t in clip.tracks:
        s = sources.get((clip.name, t.id))
        if t.kind != Kind.ROTATION or s is None or t.interpolation == Interpolation.CUBICSPLINE:
            continue
        if s.storage != Storage.FLOAT32:  # normalized integers: three.js's meter plays them as stored (qa2 Q2)
            continue
        keys = dequantize(s.raw, STORAGE_FORMATS[s.storage][1])[:, 0]
        if UNIT_ROUNDING < float(np.abs(np.linalg.norm(keys, axis=-1) - 1.0).max(initial=0.0)) <= READER_TOLERANCE:
            played[t.id] = keys
    return played


def input_deviation(doc: Any, clip: Any, points: Any, virtual_distance_m: float) -> float:
    """D, metres: how far three.js's playback of ``clip``'s stored off-unit rotation keys (:func:`_off_unit`; the
    reader's ``doc._sources``) lies from the unit keys kfusd measures against
    (:func:`kfusd.io.three_playback.three_deviation` on ``points``, the mesh :class:`kfusd.points.PointSet` or
    None for joints and virtual points, at the clip's sample times and their midpoints). 0.0 without such keys.
    Measured once per clip and point set (kept on ``doc``: the storage plan is made again for larger reserves)."""
    cache = doc.__dict__.setdefault("_kfusd_stored_length_deviation", {})
    key = (clip.name, id(clip), id(points), float(virtual_distance_m))
    if key not in cache:
        played = _off_unit(getattr(doc, "_sources", {}), clip)
        found = 0.0
        if played:
            from kfusd.io.three_playback import three_deviation

            times = clip.sample_times()
            times = np.unique(np.concatenate([times, (times[1:] + times[:-1]) / 2]))
            found = float(three_deviation(clip, played, times, virtual_distance_m, points=points).position_m)
        cache[key] = (clip, points, found)  # the clip and points held: their ids stay theirs
    return cache[key][2]


def rewritten(doc: Any, result: Any) -> bool:
    """Whether ``result``'s output stores other keys than the input for an off-unit track (:func:`_off_unit`):
    quantized by the storage plan, left out as at rest, or not every key kept. Tracks stored bit-exact are the
    same keys in input and output, which three.js plays alike."""
    sources = getattr(doc, "_sources", {})
    plan = result.storage
    reduced = {t.id: t for t in result.reduced.tracks}
    for track_id in _off_unit(sources, result.original):
        if plan is not None and (track_id in plan.tracks or track_id in plan.at_rest):
            return True
        kept = reduced.get(track_id)
        if kept is None or kept.keys != len(sources[(result.original.name, track_id)].times):
            return True
    return False


def spending(clip: Any, deviation_m: float) -> Any:
    """``clip`` with ``deviation_m`` added to its provenance's spent error (``prior.error_m``), so that the storage
    plan (:func:`kfusd.io.web_plan.plan_web`) quantizes within what is left after it."""
    prior = clip.prior
    if not deviation_m > 0 or prior is None or prior.get("error_m") is None:
        return clip
    return dataclasses.replace(clip, prior={**prior, "error_m": float(prior["error_m"]) + deviation_m})


def with_stored_lengths(result: Any, deviation_m: float, prior: bool = True) -> Any:
    """``result`` (a :class:`kfusd.reduce.clip.ClipResult`) with ``deviation_m`` added to its position error, its
    worst vertex and, with ``prior`` (no storage plan took it, :func:`spending`), its provenance."""
    if not deviation_m > 0:
        return result
    changes: dict[str, Any] = {}
    if result.error is not None:
        changes["error"] = dataclasses.replace(result.error, position_max_m=result.error.position_max_m + deviation_m)
    if result.vertex is not None:
        changes["vertex"] = dataclasses.replace(result.vertex, max_m=result.vertex.max_m + deviation_m)
    if prior:
        changes["reduced"] = spending(result.reduced, deviation_m)
    return dataclasses.replace(result, **changes)
