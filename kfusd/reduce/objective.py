"""What the reduction minimizes, supplied by the format adapter: key count (the default) or stored bytes.

An :class:`Objective` prices a reduced clip (:meth:`Objective.of_clip`) and one group keeping a number of keys
(:meth:`Objective.of_group`). The multiplier search keeps the verified selection of lowest price, refinement
stops when a round saves less than a share of it, and budget mode compares group prices; the fewest-keys path
of one group (:mod:`kfusd.reduce.path`) is cheapest under every objective here, since within one group each
kept key costs the same.

- :data:`KEY_COUNT`: the number of keys of all tracks (what kfusd has minimized since issue 5).
- :class:`KeysThenSharedTimes`: the key count, then shared time sets only where the animation data as the
  writer stores it falls in bytes and deflated (the quantized default glTF output; :class:`StoredJudge`).
- :class:`StoredBytes`: bytes of the animation data a writer stores: per kept key, a time (``time_bytes``) per
  distinct set of key times, where the format shares one time accessor between samplers with identical times
  (``share_times``; glTF writers may, a USD array is one attribute anyway), and each member's components at
  the bytes of its storage (:func:`kfusd.storage.component_dtype`) or, where the writer will store a kind
  otherwise (glTF rotations as normalized SHORT: 2), at ``component_bytes[kind]``; three times for
  CUBICSPLINE (tangents). :func:`gltf_bytes` and :func:`usd_bytes` are the adapters' figures;
  :func:`objective_for` is the one a caller picks by the format it writes.

Under a :class:`StoredBytes` objective that shares times, the bounded method also chooses key times from few
shared time sets where that is smaller (:mod:`kfusd.reduce.timesets`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from kfusd.model import Clip, Interpolation, Kind, Track
from kfusd.storage import component_dtype

if TYPE_CHECKING:
    from kfusd.reduce.groups import Group


class Objective(Protocol):
    """The price of a reduction (lower is better); see the module docstring."""

    name: str

    def of_clip(self, clip: Clip) -> float:
        """The price of a whole reduced clip."""
        ...

    def of_group(self, group: Group, keys: int) -> float:
        """The price of ``group`` keeping ``keys`` key times (non-decreasing in ``keys``)."""
        ...


@dataclass(frozen=True)
class KeyCount:
    """Keys of all tracks (``Clip.keys``): the default objective."""

    name: str = "keys"

    def of_clip(self, clip: Clip) -> float:
        return clip.keys

    def of_group(self, group: Group, keys: int) -> float:
        return keys * len(group.members)


KEY_COUNT = KeyCount()
"""The default objective: key count."""


def _value_bytes(track: Track, component_bytes: Mapping[Kind, int] | None = None) -> int:
    """Bytes of one key's value (and tangents) of ``track``: its storage's, or ``component_bytes[kind]``."""
    size = (component_bytes or {}).get(track.kind)
    per_key = track.components * (component_dtype(track.storage).itemsize if size is None else int(size))
    return per_key * (3 if track.interpolation == Interpolation.CUBICSPLINE else 1)


@dataclass(frozen=True)
class StoredBytes:
    """Bytes of stored animation data (see the module docstring)."""

    time_bytes: float = 4
    """Bytes of one key time (glTF float32: 4; USD time codes are doubles: 8); a pricing may weigh them less (the
    shared-time-sets pass prices deflated bytes so, :meth:`Stored.time_weight`)."""
    share_times: bool = True
    """Groups whose kept times are identical pay their times once (a shared time accessor)."""
    component_bytes: Mapping[Kind, int] = field(default_factory=dict)
    """Bytes of one stored component per track kind where the writer will not use the track's own storage
    (e.g. ``{Kind.ROTATION: 2}`` for normalized SHORT quaternions); kinds not named use ``Track.storage``."""
    name: str = "bytes"

    def value_bytes(self, track: Track) -> int:
        """Bytes of one key's value of ``track`` as the writer stores it (tangents included)."""
        return _value_bytes(track, self.component_bytes)

    def of_clip(self, clip: Clip) -> float:
        total = 0
        seen: set[bytes] = set()
        for tracks in clip.groups().values():
            times = tracks[0].times
            key = times.tobytes()
            if not self.share_times or key not in seen:
                total += self.time_bytes * len(times)
                seen.add(key)
            total += sum(self.value_bytes(t) * t.keys for t in tracks)
        return float(total)

    def of_group(self, group: Group, keys: int) -> float:
        return float(keys * (self.time_bytes + sum(self.value_bytes(m.track) for m in group.members)))

    def time_sets(self, clip: Clip) -> int:
        """Distinct sets of key times among the groups of ``clip`` (the time accessors a glTF writer stores)."""
        return len({tracks[0].times.tobytes() for tracks in clip.groups().values()})

    def deflated(self, clip: Clip) -> int:
        """Bytes of the clip's stored data after zlib level 9 (gzip -9 less its header), laid out as the glTF
        writer lays out a web output: every group's float32 key times (once per distinct set where
        ``share_times``), then the values of weights, rotations, translations and scales; values of a kind
        priced at 2 bytes a component (``component_bytes``) as normalized SHORT (rotations normalized first),
        1 byte as normalized BYTE, others as float32. An estimate of what the animation data adds to a gzipped
        file (the writer's own storage choices may store fewer bits)."""
        import zlib

        times: list[bytes] = []
        values: dict[int, list[bytes]] = {0: [], 1: [], 2: []}
        seen: set[bytes] = set()
        for tracks in clip.groups().values():
            stored = tracks[0].times.astype(np.float32).tobytes()
            if not self.share_times or stored not in seen:
                times.append(stored)
                seen.add(stored)
            for t in tracks:
                slot = 0 if t.kind == Kind.WEIGHTS else 1 if t.kind == Kind.ROTATION else 2
                values[slot].append(_stored_values(t, self.component_bytes.get(t.kind)))
        return len(zlib.compress(b"".join(times + values[0] + values[1] + values[2]), 9))


def _stored_values(track: Track, size: int | None) -> bytes:
    """The values (and tangents) of ``track`` as :meth:`StoredBytes.deflated` assumes them stored."""
    stack = [track.values] if track.in_tangents is None else [track.in_tangents, track.values, track.out_tangents]
    values = np.stack(stack, axis=1).astype(np.float64)  # type: ignore[arg-type]
    if size in (1, 2):
        if track.kind == Kind.ROTATION:
            values = values / np.maximum(np.linalg.norm(values, axis=-1, keepdims=True), 1e-12)
        top = 32767 if size == 2 else 127
        return np.round(np.clip(values, -1.0, 1.0) * top).astype(np.int16 if size == 2 else np.int8).tobytes()
    return values.astype(np.float32).tobytes()


@dataclass(frozen=True)
class Candidate:
    """A verified reduction offered to a :class:`StoredJudge`: the clip (its tracks in their own groups), its
    verified position error (metres), the bounds its reduction was verified against (``limit_m``, weight
    units ``weight_limit``: the share of the bound the keys may take; the writer's storage gets the rest)."""

    clip: Clip
    error_m: float
    limit_m: float
    weight_limit: float
    virtual_distance_m: float
    """The virtual points' distance the reduction measured with (metres)."""


@dataclass(frozen=True)
class Stored:
    """What a writer stores for a clip: animation bytes as written, and the deflated size (zlib level 9) of the
    bufferView(s) holding them, as a gzipped file carries them."""

    bytes: int
    deflated: int
    time_bytes: int = 0
    """Of ``bytes``, the key times' (sampler inputs)."""
    time_deflated: int = 0
    """The key times deflated alone (zlib level 9)."""

    def time_weight(self) -> float:
        """How much a stored byte of key times costs after deflate against one of values (key times on a
        uniform grid deflate to a fraction of their bytes, quantized values hardly: 0.14 against 0.96 on
        CesiumMan); 1 where either part is empty."""
        values, values_deflated = self.bytes - self.time_bytes, self.deflated - self.time_deflated
        if self.time_bytes <= 0 or values <= 0 or values_deflated <= 0:
            return 1.0
        return min(1.0, (self.time_deflated / self.time_bytes) / (values_deflated / values))


class StoredJudge(Protocol):
    """Sizes a candidate reduction as the writer will store it (its real storage plan and layout): supplied by
    the caller that writes (:mod:`kfusd.compress` for a glTF output)."""

    def __call__(self, candidate: Candidate) -> Stored: ...


@dataclass(frozen=True)
class KeysThenSharedTimes:
    """The key count in the search (every result before the shared-time-sets pass is the key count's), then the
    pass of :mod:`kfusd.reduce.timesets` priced by ``bytes``, keeping a clustered result only where the file's
    animation data is smaller both in bytes and deflated (gzip): the quantized default glTF output, where the
    values of the keys shared times add can gzip worse than the irregular times they replace.

    ``stored``: the writer's sizes of a candidate (:class:`StoredJudge`: its real quantized storage, BYTE/SHORT
    or float per channel, and the written animation bufferView); a clustering is kept only where both its
    stored bytes and their deflated size fall. None (a caller without a writer at hand): two estimates stand in
    (:meth:`StoredBytes.deflated`, with rotations as ``bytes`` prices them and with every track at its own
    storage), priced bytes falling and both estimates no larger."""

    bytes: StoredBytes
    name: str = "keys+time sets"
    stored: StoredJudge | None = field(default=None, compare=False)

    def of_clip(self, clip: Clip) -> float:
        return KEY_COUNT.of_clip(clip)

    def of_group(self, group: Group, keys: int) -> float:
        return KEY_COUNT.of_group(group, keys)


def gltf_bytes(component_bytes: Mapping[Kind, int] | None = None) -> StoredBytes:
    """glTF: float32 times in sampler input accessors, shared between samplers with identical times; values at
    their storage's size, or at ``component_bytes[kind]`` (``{Kind.ROTATION: 2}``: normalized SHORT)."""
    return StoredBytes(time_bytes=4, share_times=True, component_bytes=dict(component_bytes or {}))


def usd_bytes() -> StoredBytes:
    """USD: one double time code per sample of each attribute (a group is one attribute)."""
    return StoredBytes(time_bytes=8, share_times=False)


def objective_for(fmt: str, component_bytes: Mapping[Kind, int] | None = None) -> Objective:
    """The objective of the format a caller writes (:func:`kfusd.io.format_of`'s names): glTF's bytes
    (``"gltf"``, ``"glb"``; ``component_bytes`` as in :func:`gltf_bytes`), USD's bytes (``"usd"``, ``"usda"``,
    ``"usdc"``, ``"usdz"``: every key time is shared by the whole attribute array anyway), else the key count."""
    fmt = fmt.lower().lstrip(".")
    if fmt in ("gltf", "glb"):
        return gltf_bytes(component_bytes)
    if fmt.startswith("usd"):
        return usd_bytes()
    return KEY_COUNT
