"""Regroup a clip's tracks by the key-sharing rules of an output format.

- ``"usd"``: a SkelAnimation stores one array per time sample per attribute, so every rotation track of the
  clip shares the group ``"<clip>.rotations"`` and the key times of that group (likewise ``.translations``,
  ``.scales``, ``.weights``). Tracks whose times differ are resampled, as the source plays them, onto the
  union of the group's key times. USD plays only LINEAR (slerp/lerp), so STEP and CUBICSPLINE tracks are
  baked to LINEAR: STEP gets an extra sample :data:`STEP_EPSILON` seconds before each following key (a
  quarter of the segment if that is shorter); CUBICSPLINE is sampled at the clip's frame rate (or
  :data:`BAKE_RATE` when the clip has none), at least twice per segment. Storage: FLOAT32, scales FLOAT16
  (``half3[]``).
- ``"gltf"``: each sampler has its own input, so each track is its own group; interpolation is kept.
  Storage: FLOAT32.

Track ids, joints, kinds and ``euler_order`` are kept.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from kfusd.convert.rig import union_times
from kfusd.interpolate import evaluate
from kfusd.model import Clip, Interpolation, Kind, Storage, Track

FORMATS = ("usd", "gltf")

STEP_EPSILON = 1e-3
"""Seconds before the next key at which a baked STEP track still holds the previous value."""
BAKE_RATE = 60.0
"""Samples per second for baking CUBICSPLINE tracks when the clip states no frame rate."""

_USD_GROUP_SUFFIX = {
    Kind.ROTATION: "rotations",
    Kind.TRANSLATION: "translations",
    Kind.SCALE: "scales",
    Kind.WEIGHTS: "weights",
}


def usd_group(clip_name: str, kind: Kind) -> str:
    """The key-sharing group of a clip's tracks of one kind in USD: ``"<clip>.rotations"`` and so on."""
    return f"{clip_name}.{_USD_GROUP_SUFFIX[kind]}"


def regroup(clip: Clip, fmt: str) -> Clip:
    """A copy of ``clip`` whose tracks follow ``fmt``'s key-sharing rules ("usd" or "gltf"; see the module)."""
    if fmt == "gltf":
        return clip.with_tracks([replace(t, group=t.id, storage=Storage.FLOAT32) for t in clip.tracks])
    if fmt != "usd":
        raise ValueError(f"unknown output format {fmt!r}; expected one of {FORMATS}")
    by_group: dict[str, list[int]] = {}
    for i, t in enumerate(clip.tracks):
        by_group.setdefault(usd_group(clip.name, t.kind), []).append(i)
    out: list[Track | None] = [None] * len(clip.tracks)
    for group, indices in by_group.items():
        tracks = [clip.tracks[i] for i in indices]
        times = _usd_sample_times(tracks, clip.frame_rate)
        for i, t in zip(indices, tracks, strict=True):
            storage = Storage.FLOAT16 if t.kind == Kind.SCALE else Storage.FLOAT32
            if t.interpolation == Interpolation.LINEAR and np.array_equal(t.times, times):
                out[i] = replace(t, group=group, storage=storage)
            else:
                out[i] = replace(
                    t,
                    times=times,
                    values=evaluate(t, times),
                    interpolation=Interpolation.LINEAR,
                    in_tangents=None,
                    out_tangents=None,
                    group=group,
                    storage=storage,
                )
    return clip.with_tracks([t for t in out if t is not None])


def _usd_sample_times(tracks: list[Track], frame_rate: float | None) -> np.ndarray:
    """Shared sample times (seconds) of one USD group: the union of the keys, plus baking samples."""
    extra: list[np.ndarray] = []
    rate = frame_rate if frame_rate and frame_rate > 0 else BAKE_RATE
    for t in tracks:
        if t.keys < 2 or t.interpolation == Interpolation.LINEAR:
            continue
        t0, t1 = t.times[:-1], t.times[1:]
        dur = t1 - t0
        if t.interpolation == Interpolation.STEP:
            extra.append(t1 - np.minimum(STEP_EPSILON, 0.25 * dur))
        else:  # CUBICSPLINE
            for a, d in zip(t0, dur, strict=True):
                n = max(2, int(np.ceil(d * rate - 1e-9)))
                extra.append(a + d * np.arange(1, n) / n)
    return union_times([t.times for t in tracks] + extra)
