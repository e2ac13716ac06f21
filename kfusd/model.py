"""The neutral animation model: what every reader produces and every writer consumes.

Data flows one way: format reader -> :class:`Clip` -> reduction core -> :class:`Clip` -> format writer.
The reduction code sees only these classes, never a file format.

Conventions (all readers convert to them, all writers convert from them):

- Times are seconds, float64, strictly increasing per track.
- Rotations are unit quaternions stored **x, y, z, w** (scalar last; the layout of glTF, of numpy views of
  USD ``quatf[]`` and of scipy).
- Translations are in the skeleton's scene units; ``Skeleton.meters_per_unit`` converts them to metres.
- Joint-local transforms compose as ``T * R * S`` (translate, then rotate, then scale), as in glTF and UsdSkel.
- A track animates one joint (or node). Tracks that a format stores together, so that they must keep
  identical key times, share a ``group`` name (all joints of one USD ``rotations`` array share one group; each
  glTF sampler is its own group).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

import numpy as np


class Kind(str, Enum):
    """What a track animates."""

    ROTATION = "rotation"
    """Unit quaternion, 4 components x, y, z, w."""
    TRANSLATION = "translation"
    """Joint-local translation, 3 components, scene units."""
    SCALE = "scale"
    """Joint-local scale, 3 components."""
    WEIGHTS = "weights"
    """Morph-target / blend-shape weights, one component per target."""

    @property
    def components(self) -> int | None:
        """Fixed component count, or None for weights (one per target)."""
        return {Kind.ROTATION: 4, Kind.TRANSLATION: 3, Kind.SCALE: 3}.get(self)


class Interpolation(str, Enum):
    """How a player evaluates a track between keys."""

    LINEAR = "LINEAR"
    """Shortest-path slerp for rotations, lerp for everything else (USD and glTF LINEAR)."""
    STEP = "STEP"
    """Hold the key's value until the next key (glTF STEP)."""
    CUBICSPLINE = "CUBICSPLINE"
    """glTF cubic Hermite: per key an in-tangent, a value and an out-tangent; tangents are per second."""


class Storage(str, Enum):
    """How a writer stores a track's values; the core measures error after this rounding."""

    FLOAT32 = "float32"
    FLOAT16 = "float16"
    INT8_NORM = "int8n"
    UINT8_NORM = "uint8n"
    INT16_NORM = "int16n"
    UINT16_NORM = "uint16n"


@dataclass
class Joint:
    """One joint (USD) or node (glTF) of a hierarchy, with its rest (unanimated) local transform."""

    name: str
    parent: int
    """Index of the parent in ``Skeleton.joints``; -1 for a root. Parents always precede children."""
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))


@dataclass
class Skeleton:
    """A joint hierarchy with rest transforms. Parents precede children."""

    joints: list[Joint]
    meters_per_unit: float = 1.0
    """Scene units to metres (USD ``metersPerUnit``; 1.0 for glTF; chosen by the BVH reader)."""
    up_axis: str = "Y"
    """"Y" or "Z": which axis points up (USD ``upAxis``; glTF and BVH are Y-up)."""
    world_scale: float = 1.0
    """Largest scale of the (static) transform above the root joints, e.g. a USD Skeleton prim's ancestors'
    xforms: a skeleton-space error of d units is at most ``d * meters_per_unit * world_scale`` metres in the
    world. 1.0 where the hierarchy is the whole scene (glTF node forest, BVH)."""

    @property
    def error_meters_per_unit(self) -> float:
        """Metres of world-space error per skeleton-space unit: ``meters_per_unit * world_scale``."""
        return self.meters_per_unit * self.world_scale

    def __post_init__(self) -> None:
        for i, j in enumerate(self.joints):
            if not -1 <= j.parent < i:
                raise ValueError(f"joint {i} ({j.name!r}) has parent {j.parent}: parents must precede children")

    @property
    def parents(self) -> np.ndarray:
        """Parent index per joint, int64 (J,); -1 for roots."""
        return np.array([j.parent for j in self.joints], dtype=np.int64)

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    def rest_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rest local translations (J,3), rotations (J,4) xyzw and scales (J,3), float64."""
        t = np.array([j.translation for j in self.joints], dtype=np.float64).reshape(-1, 3)
        r = np.array([j.rotation for j in self.joints], dtype=np.float64).reshape(-1, 4)
        s = np.array([j.scale for j in self.joints], dtype=np.float64).reshape(-1, 3)
        return t, r, s

    def __len__(self) -> int:
        return len(self.joints)


@dataclass
class Track:
    """The keys of one channel of one joint.

    ``values`` has shape (N, C); for CUBICSPLINE, ``in_tangents`` and ``out_tangents`` have the same shape and
    are in value units per second (glTF's a_k and b_k before multiplication by the segment duration).
    """

    id: str
    """Unique within its clip and stable from reader to writer; the writer finds the source data by it."""
    joint: int
    """Index into the clip's ``Skeleton.joints`` of the joint or node animated; -1 when none (USD weights)."""
    kind: Kind
    times: np.ndarray
    values: np.ndarray
    interpolation: Interpolation = Interpolation.LINEAR
    group: str = ""
    """Key-sharing group; tracks with the same group must keep identical key times. Empty: the track's id."""
    in_tangents: np.ndarray | None = None
    out_tangents: np.ndarray | None = None
    storage: Storage = Storage.FLOAT32
    euler_order: str | None = None
    """For rotations read from Euler angles (BVH): the source's intrinsic axis order, e.g. "ZYX" for channels
    ``Zrotation Yrotation Xrotation``. The paper method draws its motion graphs in this order."""

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=np.float64).reshape(-1)
        self.values = np.asarray(self.values, dtype=np.float64)
        if self.values.ndim == 1:
            self.values = self.values.reshape(len(self.times), -1)
        if not self.group:
            self.group = self.id
        n = len(self.times)
        if self.values.shape[0] != n:
            raise ValueError(f"track {self.id}: {n} times but {self.values.shape[0]} values")
        if n == 0:
            raise ValueError(f"track {self.id}: no keys")
        if n > 1 and not np.all(np.diff(self.times) > 0):
            raise ValueError(f"track {self.id}: times are not strictly increasing")
        comps = self.kind.components
        if comps is not None and self.values.shape[1] != comps:
            raise ValueError(f"track {self.id}: {self.kind.value} needs {comps} components, got {self.values.shape[1]}")
        if self.interpolation == Interpolation.CUBICSPLINE:
            if self.in_tangents is None or self.out_tangents is None:
                raise ValueError(f"track {self.id}: CUBICSPLINE needs in and out tangents")
            self.in_tangents = np.asarray(self.in_tangents, dtype=np.float64).reshape(self.values.shape)
            self.out_tangents = np.asarray(self.out_tangents, dtype=np.float64).reshape(self.values.shape)

    @property
    def keys(self) -> int:
        return len(self.times)

    @property
    def components(self) -> int:
        return self.values.shape[1]

    def with_keys(
        self,
        times: np.ndarray,
        values: np.ndarray,
        in_tangents: np.ndarray | None = None,
        out_tangents: np.ndarray | None = None,
    ) -> Track:
        """A copy of this track (same id, joint, kind, interpolation, group, storage) with other keys."""
        return replace(self, times=times, values=values, in_tangents=in_tangents, out_tangents=out_tangents)

    def subset(self, keep: np.ndarray) -> Track:
        """A copy keeping only the keys at indices (or boolean mask) ``keep``."""
        keep = np.asarray(keep)
        return self.with_keys(
            self.times[keep],
            self.values[keep],
            None if self.in_tangents is None else self.in_tangents[keep],
            None if self.out_tangents is None else self.out_tangents[keep],
        )


@dataclass
class Clip:
    """One animation: a skeleton and the tracks that animate it.

    A glTF animation is one clip over the whole node forest; a USD SkelAnimation is one clip over the Skeleton
    that uses it; a BVH file is one clip.
    """

    name: str
    skeleton: Skeleton
    tracks: list[Track]
    frame_rate: float | None = None
    """Nominal sample rate in Hz when the source states one (BVH frame time, USD timeCodesPerSecond)."""
    prior: dict[str, Any] | None = None
    """What an earlier kfusd run spent on this clip (see :func:`checked_prior`): ``error_m`` (world-space
    position error against the original, metres), ``max_error_m``, ``weights_error``, ``sample_rate_hz``.
    Readers set it from the file's provenance (glTF ``animations[i].extras.kfusd``, USD ``customData["kfusd"]``
    on the SkelAnimation); writers record it for clips whose keys they change. None: no earlier run known."""

    def __post_init__(self) -> None:
        ids = [t.id for t in self.tracks]
        if len(set(ids)) != len(ids):
            raise ValueError(f"clip {self.name}: track ids are not unique")
        for t in self.tracks:
            if t.joint >= len(self.skeleton):
                raise ValueError(f"track {t.id}: joint {t.joint} out of range")

    def groups(self) -> dict[str, list[Track]]:
        """Tracks by key-sharing group, in first-seen order."""
        out: dict[str, list[Track]] = {}
        for t in self.tracks:
            out.setdefault(t.group, []).append(t)
        return out

    def track(self, track_id: str) -> Track:
        for t in self.tracks:
            if t.id == track_id:
                return t
        raise KeyError(track_id)

    def with_tracks(self, tracks: list[Track]) -> Clip:
        return replace(self, tracks=tracks)

    def sample_times(self) -> np.ndarray:
        """Sorted union of every track's key times (seconds): where errors are measured. Tracks that share one
        times array (glTF samplers sharing an input accessor) contribute it once, so the union's memory follows
        the distinct key times, not the track count."""
        if not self.tracks:
            return np.zeros(0)
        distinct = {id(t.times): t.times for t in self.tracks}
        return np.unique(np.concatenate(list(distinct.values())))

    @property
    def keys(self) -> int:
        return sum(t.keys for t in self.tracks)

    def __iter__(self) -> Iterator[Track]:
        return iter(self.tracks)


@dataclass
class Animations:
    """What a reader returns: every clip of a file, plus reader facts for the report."""

    clips: list[Clip]
    source: str
    """The path read."""
    format: str
    """"usd", "gltf" or "bvh"."""
    notes: list[str] = field(default_factory=list)
    """Things the reader wants the user told (e.g. a channel it could not read and left untouched)."""


PRIOR_VERSION = 1
"""Version of the provenance dict :attr:`Clip.prior` (``"version"`` in the file)."""


def checked_prior(value: object) -> dict[str, Any]:
    """The provenance dict an earlier kfusd run wrote, checked and in canonical form (these keys, this order):
    ``version`` (1), ``max_error_m`` (the bound used, metres, or None without one), ``error_m`` (its measured
    position error against the original, metres, >= 0), ``weights_error`` (measured weights error, or None) and
    ``sample_rate_hz`` (the original's uniform sample rate, or None) and ``keys_sha256`` (the digest of the keys
    this provenance describes, :mod:`kfusd.provenance`; left out when absent: files older kfusd versions wrote or
    converted). Missing optional keys are None; other keys are dropped. ValueError saying what is wrong otherwise."""
    if not isinstance(value, dict):
        raise ValueError(f"not an object ({type(value).__name__})")
    version = value.get("version")
    if version != PRIOR_VERSION or isinstance(version, bool):
        raise ValueError(f"version {version!r} is not {PRIOR_VERSION}")

    def number(key: str, required: bool = False, positive: bool = False) -> float | None:
        x = value.get(key)
        if x is None and not required:
            return None
        try:
            number = float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else math.nan
        except OverflowError:  # an integer beyond float range
            number = math.nan
        if not math.isfinite(number) or number < 0:
            raise ValueError(f"{key} {repr(x)[:40]} is not a finite number >= 0")
        if positive and number == 0:
            raise ValueError(f"{key} must be positive")
        return number

    digest = value.get("keys_sha256")
    if digest is not None and not (
        isinstance(digest, str) and len(digest) == 64 and all(c in "0123456789abcdef" for c in digest)
    ):
        raise ValueError(f"keys_sha256 {repr(digest)[:40]} is not 64 lowercase hex digits")
    checked = {
        "version": PRIOR_VERSION,
        "max_error_m": number("max_error_m", positive=True),
        "error_m": number("error_m", required=True),
        "weights_error": number("weights_error"),
        "sample_rate_hz": number("sample_rate_hz", positive=True),
    }
    if digest is not None:
        checked["keys_sha256"] = digest
    return checked
