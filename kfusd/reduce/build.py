"""Selection -> reduced clip: each group keeps the key indices chosen for it, optionally with refit values."""

from __future__ import annotations

import time

import numpy as np

from kfusd import quat
from kfusd.interpolate import evaluate
from kfusd.metric import track_error
from kfusd.model import Clip, Interpolation, Kind, Track
from kfusd.reduce.groups import Group
from kfusd.reduce.refit import refit_cubic, refit_linear
from kfusd.storage import stored_track


def _subset(track: Track, idx: np.ndarray) -> Track:
    out = track.subset(idx)
    if track.kind == Kind.ROTATION and track.interpolation != Interpolation.CUBICSPLINE:
        out.values = quat.make_continuous(out.values)  # same playback (shortest path); kinder to nlerp engines
    return out


def _constant(track: Track, group: Group, value: np.ndarray, two_keys: bool) -> Track:
    value = np.asarray(value, dtype=np.float64)
    if two_keys or track.interpolation == Interpolation.CUBICSPLINE:
        times = group.times[[0, -1]] if group.n >= 2 else group.times[:1]
        vals = np.repeat(value[None], len(times), axis=0)
        zeros = np.zeros_like(vals) if track.interpolation == Interpolation.CUBICSPLINE else None
        return track.with_keys(times.copy(), vals, zeros, None if zeros is None else zeros.copy())
    return track.with_keys(group.times[:1].copy(), value[None].copy())


def assemble(
    clip: Clip,
    groups: list[Group],
    selection: list[np.ndarray | None],
    cache: dict[str, tuple[bytes, Track]] | None = None,
) -> Clip:
    """The reduced clip: each group keeps the key indices chosen for it (None: every member collapses to its
    constant value: 1 key, or 2 for CUBICSPLINE). If collapsing would shorten the clip, one collapsed group
    keeps its first and last times (same constant) so the clip's time range does not change. ``cache``: the
    last subset built of each track id (with its kept indices), reused when the indices are the same again
    (searches and refinement change some groups at a time)."""
    new: dict[str, Track] = {}
    for g, sel in zip(groups, selection, strict=True):
        for m in g.members:
            if sel is None:
                new[m.track.id] = _constant(m.track, g, m.const_value, False)
            elif cache is None:
                new[m.track.id] = _subset(m.track, sel)
            else:
                key = sel.tobytes()
                hit = cache.get(m.track.id)
                if hit is None or hit[0] != key:
                    hit = cache[m.track.id] = (key, _subset(m.track, sel))
                new[m.track.id] = hit[1]
    if clip.tracks:
        t_first = min(float(t.times[0]) for t in clip.tracks)
        t_last = max(float(t.times[-1]) for t in clip.tracks)
        got_first = min(float(t.times[0]) for t in new.values())
        got_last = max(float(t.times[-1]) for t in new.values())
        if got_first > t_first or got_last < t_last:
            collapsed = [(g, s) for g, s in zip(groups, selection, strict=True) if s is None and g.n >= 2]
            best = [g for g, _ in collapsed if g.times[0] == t_first and g.times[-1] == t_last]
            pick = best[:1] or [g for g, _ in collapsed if g.times[-1] == t_last][:1]
            pick += [g for g, _ in collapsed if g.times[0] == t_first and got_first > t_first][:1]
            for g in pick:
                for m in g.members:
                    new[m.track.id] = _constant(m.track, g, m.const_value, True)
    return clip.with_tracks([new[t.id] for t in clip.tracks])


class Builder:
    """Selection -> reduced clip, optionally with refit key values (see kfusd.reduce.refit)."""

    def __init__(self, clip: Clip, groups: list[Group], refit: bool) -> None:
        self.clip = clip
        self.groups = groups
        self.refit = refit
        self.seconds = 0.0
        self.cache: dict[tuple[str, bytes], Track] = {}
        """Refit tracks by (track id, kept times): searches and refinement rebuild the same selections."""
        self.subsets: dict[str, tuple[bytes, Track]] = {}
        """The last subset track of each track id, with its kept indices (see :func:`assemble`)."""

    def __call__(self, selection: list[np.ndarray | None]) -> Clip:
        reduced = assemble(self.clip, self.groups, selection, self.subsets)
        if not self.refit:
            return reduced
        t0 = time.perf_counter()
        out = []
        for original, track in zip(self.clip.tracks, reduced.tracks, strict=True):
            key = (track.id, track.times.tobytes())
            if key not in self.cache:
                fitted = None
                if track.keys < 2 or track.keys == original.keys or np.all(track.values == track.values[0]):
                    pass
                elif track.interpolation == Interpolation.LINEAR:
                    fitted = refit_linear(original, track)
                elif track.interpolation == Interpolation.CUBICSPLINE:
                    fitted = refit_cubic(original, track)
                self.cache[key] = track if fitted is None else self._better(original, track, fitted)
            out.append(self.cache[key])
        self.seconds += time.perf_counter() - t0
        return reduced.with_tracks(out)

    @staticmethod
    def _better(original: Track, subset: Track, fitted: Track) -> Track:
        """The refit track if its largest local error (format-true, after storage) is smaller: the fit models
        slerp as normalized lerp, which is poor on wide rotation segments."""
        t = original.times
        ref = original.values
        a = track_error(original.kind, ref, evaluate(stored_track(subset), t)).max()
        b = track_error(original.kind, ref, evaluate(stored_track(fitted), t)).max()
        return fitted if b < a else subset
