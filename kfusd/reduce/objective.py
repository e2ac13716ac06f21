"""What the reduction minimizes, supplied by the format adapter: key count (the default) or stored bytes.

An :class:`Objective` prices a reduced clip (:meth:`Objective.of_clip`) and one group keeping a number of keys
(:meth:`Objective.of_group`). The multiplier search keeps the verified selection of lowest price, refinement
stops when a round saves less than a share of it, and budget mode compares group prices; the fewest-keys path
of one group (:mod:`kfusd.reduce.path`) is cheapest under every objective here, since within one group each
kept key costs the same.

- :data:`KEY_COUNT`: the number of keys of all tracks (what kfusd has minimized since issue 5).
- :class:`StoredBytes`: bytes of the animation data a writer stores: per kept key, a time (``time_bytes``) per
  distinct set of key times, where the format shares one time accessor between samplers with identical times
  (``share_times``; glTF writers may, a USD array is one attribute anyway), and each member's components at
  the bytes of its storage (:func:`kfusd.storage.component_dtype`), three times for CUBICSPLINE (tangents).
  :func:`gltf_bytes` and :func:`usd_bytes` are the adapters' figures.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from kfusd.model import Clip, Interpolation, Track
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


def _value_bytes(track: Track) -> int:
    per_key = track.components * component_dtype(track.storage).itemsize
    return per_key * (3 if track.interpolation == Interpolation.CUBICSPLINE else 1)


@dataclass(frozen=True)
class StoredBytes:
    """Bytes of stored animation data (see the module docstring)."""

    time_bytes: int = 4
    """Bytes of one key time (glTF float32: 4; USD time codes are doubles: 8)."""
    share_times: bool = True
    """Groups whose kept times are identical pay their times once (a shared time accessor)."""
    name: str = "bytes"

    def of_clip(self, clip: Clip) -> float:
        total = 0
        seen: set[bytes] = set()
        for tracks in clip.groups().values():
            times = tracks[0].times
            key = times.tobytes()
            if not self.share_times or key not in seen:
                total += self.time_bytes * len(times)
                seen.add(key)
            total += sum(_value_bytes(t) * t.keys for t in tracks)
        return float(total)

    def of_group(self, group: Group, keys: int) -> float:
        return float(keys * (self.time_bytes + sum(_value_bytes(m.track) for m in group.members)))


def gltf_bytes() -> StoredBytes:
    """glTF: float32 times in sampler input accessors, shared between samplers with identical times."""
    return StoredBytes(time_bytes=4, share_times=True)


def usd_bytes() -> StoredBytes:
    """USD: one double time code per sample of each attribute (a group is one attribute)."""
    return StoredBytes(time_bytes=8, share_times=False)
