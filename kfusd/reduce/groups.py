"""Key-sharing groups prepared for selection: the members' stored keys, the original at the check times, the
tolerances, and which groups share one grid.

A *group* is a set of tracks that must keep identical key times (:attr:`kfusd.model.Track.group`). Its members
share ``times`` (N keys); errors are checked at ``check_times`` (the clip's sample times, a superset).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kfusd import quat
from kfusd.interpolate import evaluate
from kfusd.model import Clip, Interpolation, Kind, Track
from kfusd.reduce.edges import Tolerance, _error, _to_cost
from kfusd.storage import stored


@dataclass
class Member:
    """One track of a group, prepared for selection."""

    track: Track
    target: np.ndarray
    """The original's values at the group's check times (Mc, C); rotations unit length."""
    stored: np.ndarray
    """Key values as stored (N, C); LINEAR rotations made sign-continuous (playback does not change)."""
    in_tangents: np.ndarray | None
    out_tangents: np.ndarray | None
    tolerance: Tolerance
    const_value: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """The value kept when the track collapses to a constant (one of its original key values)."""
    travel: np.ndarray | None = None
    """LINEAR rotations: the original's cumulative turn (radians) at each check time (Mc,)."""

    @property
    def kind(self) -> Kind:
        return self.track.kind

    @property
    def interpolation(self) -> Interpolation:
        return self.track.interpolation


@dataclass
class Group:
    """A key-sharing group prepared for selection."""

    name: str
    members: list[Member]
    times: np.ndarray
    """Key times (N,), seconds, shared by every member."""
    check_times: np.ndarray
    """Where errors are checked (Mc,): the clip's sample times."""
    check_of_key: np.ndarray
    """Index into ``check_times`` of each key time (N,)."""
    min_keys: int
    """Fewest keys the format allows: 1, or 2 when a member is CUBICSPLINE (glTF needs 2)."""
    const_cost: float = float("inf")
    """Cost of collapsing every member to its constant value (see Member.const_value)."""
    skip_cost: np.ndarray | None = None
    """(N - 2,) cost of edge (i, i + 2), if known (NaN where not): what :func:`free_runs` measured, which the
    reach scan's first span reuses."""

    @property
    def n(self) -> int:
        return len(self.times)

    @property
    def still(self) -> bool:
        """True when no member moves at all (every original value identical)."""
        return all(bool(np.all(m.track.values == m.track.values[0])) for m in self.members)


def _const_value(track: Track, values: np.ndarray) -> np.ndarray:
    """An original key value that is close to all of a track's values: the one nearest the mid-range."""
    if track.kind == Kind.ROTATION:
        mean = quat.normalize(np.sum(values, axis=0))
        if not np.all(np.isfinite(mean)):
            return values[0].copy()
        return values[int(np.argmax(np.abs(values @ mean)))].copy()
    mid = 0.5 * (values.min(axis=0) + values.max(axis=0))
    return values[int(np.argmin(np.max(np.abs(values - mid), axis=-1)))].copy()


def prepare_groups(clip: Clip, tolerances: dict[str, Tolerance], check_times: np.ndarray) -> list[Group]:
    """Build one :class:`Group` per key-sharing group of ``clip``, in the clip's group order.

    Raises ValueError when members of one group do not share key times (the model's contract).
    """
    check_times = np.asarray(check_times, dtype=np.float64)
    groups = []
    for name, tracks in clip.groups().items():
        times = tracks[0].times
        for t in tracks[1:]:
            if t.keys != len(times) or not np.array_equal(t.times, times):
                raise ValueError(f"group {name!r}: tracks {tracks[0].id!r} and {t.id!r} have different key times")
        idx = np.searchsorted(check_times, times)
        if np.any(idx >= len(check_times)) or not np.allclose(
            check_times[np.minimum(idx, len(check_times) - 1)], times
        ):
            raise ValueError(f"group {name!r}: key times are not among the check times")
        members = []
        for t in tracks:
            decoded = stored(t.values, t.storage)
            if t.kind == Kind.ROTATION and t.interpolation != Interpolation.CUBICSPLINE:
                decoded = quat.make_continuous(decoded)
            same = len(times) == len(check_times)  # key times are among the check times: same means equal
            target = t.values.copy() if same else evaluate(t, check_times)
            if t.kind == Kind.ROTATION:
                target = quat.normalize(target)
            tin = None if t.in_tangents is None else stored(t.in_tangents, t.storage)
            tout = None if t.out_tangents is None else stored(t.out_tangents, t.storage)
            travel = None
            if t.kind == Kind.ROTATION and t.interpolation == Interpolation.LINEAR:
                travel = np.concatenate([[0.0], np.cumsum(quat.angle(target[:-1], target[1:]))])
            m = Member(t, target, decoded, tin, tout, tolerances[t.id], travel=travel)
            m.const_value = _const_value(t, decoded)
            members.append(m)
        cubic = any(t.interpolation == Interpolation.CUBICSPLINE for t in tracks)
        g = Group(name, members, times, check_times, idx.astype(np.int64), 2 if cubic and len(times) >= 2 else 1)
        g.const_cost = constant_cost(g)
        groups.append(g)
    return groups


def constant_cost(group: Group) -> float:
    """Cost of playing every member as its constant value at every check time."""
    cost = 0.0
    for m in group.members:
        target = m.target
        pred = m.const_value[None, :]
        if m.kind == Kind.ROTATION:
            pred = quat.normalize(pred)
        err = _error(m.kind, target, np.broadcast_to(pred, target.shape))
        cost = max(cost, float(np.max(_to_cost(err, m.tolerance), initial=0.0)))
    return cost


def batches(groups: list[Group]) -> list[list[int]]:
    """Indices of groups that share key and check times (they are scanned together), in first-seen order.
    One pass over the groups (a rig of 12,000 samplers on as many grids compares no pair)."""
    out: dict[tuple[bytes, bytes], list[int]] = {}
    for gi, g in enumerate(groups):
        grid = (np.ascontiguousarray(g.times).tobytes(), np.ascontiguousarray(g.check_times).tobytes())
        out.setdefault(grid, []).append(gi)
    return list(out.values())
