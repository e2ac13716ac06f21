"""Random clips built in memory: hierarchies of 1-5 joints with smooth-plus-noise curves of every interpolation."""

from __future__ import annotations

import dataclasses

import numpy as np

from kfusd import quat
from kfusd.model import Clip, Interpolation, Joint, Kind, Skeleton, Storage, Track
from kfusd.storage import stored


def make_clip(seed: int, *, frames: int | None = None, usd_groups: bool | None = None) -> Clip:
    """A random hierarchy (1-5 joints, offsets up to 0.4 m) with smooth-plus-noise curves: rotations on most
    joints (LINEAR, STEP or CUBICSPLINE), a root translation, sometimes a scale and a weights track.
    ``usd_groups``: all rotations share one group (and translations another), as in a USD SkelAnimation."""
    rng = np.random.default_rng(seed)
    nj = int(rng.integers(1, 6))
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, nj)]
    mpu = float(rng.choice([1.0, 0.01]))
    joints = [
        Joint(f"j{j}", parents[j], translation=(rng.uniform(-0.4, 0.4, 3) / mpu if j else np.zeros(3)))
        for j in range(nj)
    ]
    n = frames or int(rng.integers(2, 40))
    dt = float(rng.uniform(1 / 120, 1 / 10))
    steps = rng.uniform(0.5, 1.5, n - 1) if rng.random() < 0.5 else np.ones(n - 1)
    times = np.concatenate([[0.0], np.cumsum(steps * dt)])
    noise = float(rng.choice([0.0, 0.002, 0.02]))
    usd = bool(rng.random() < 0.3) if usd_groups is None else usd_groups

    def curve(c: int) -> np.ndarray:
        f = rng.uniform(0.1, 2.0, c)
        ph = rng.uniform(0, 2 * np.pi, c)
        amp = rng.uniform(0, 1.0, c)
        return amp * np.sin(2 * np.pi * f * times[:, None] + ph) + noise * rng.normal(size=(n, c))

    tracks = []
    for j in range(nj):
        if rng.random() < 0.85:
            interp = Interpolation.LINEAR
            if not usd:
                interp = Interpolation(str(rng.choice(["LINEAR"] * 6 + ["STEP", "CUBICSPLINE"])))
            storage = Storage.INT16_NORM if rng.random() < 0.15 else Storage.FLOAT32
            q = stored(quat.make_continuous(quat.from_euler(1.5 * curve(3), "ZYX")), storage)
            kw = {}
            if interp == Interpolation.CUBICSPLINE:
                tan = stored(np.gradient(q, times, axis=0) if n > 1 else np.zeros_like(q), storage)
                kw = {"in_tangents": tan, "out_tangents": tan}
            group = "rotations" if usd else ""
            tracks.append(Track(f"j{j}/rotation", j, Kind.ROTATION, times, q, interp, group, storage=storage, **kw))
    if rng.random() < 0.7 or not tracks:
        tracks.append(
            Track(
                "j0/translation", 0, Kind.TRANSLATION, times, 0.3 * curve(3) / mpu, group="translations" if usd else ""
            )
        )
    if rng.random() < 0.15:
        j = int(rng.integers(0, nj))
        tracks.append(
            Track(
                f"j{j}/scale",
                j,
                Kind.SCALE,
                times,
                stored(1 + 0.2 * curve(3), Storage.FLOAT16),
                storage=Storage.FLOAT16,
            )
        )
    if rng.random() < 0.3:
        w = np.clip(0.5 + curve(int(rng.integers(1, 4))), 0, 1)
        tracks.append(Track("weights", -1, Kind.WEIGHTS, times, w))
    return Clip(f"random{seed}", Skeleton(joints, meters_per_unit=mpu), tracks)


PRIOR = {"version": 1, "max_error_m": 0.002, "error_m": 0.0015, "weights_error": 0.0, "sample_rate_hz": 24.0}
"""A provenance dict as kfusd.compress records it (see kfusd.model.checked_prior), for USD writer tests."""


def every_other(clips: list[Clip]) -> list[Clip]:
    """Keep every other key plus the last of every track (the same keys for a whole group)."""
    out = []
    for c in clips:
        tracks = []
        for t in c.tracks:
            keep = np.zeros(t.keys, dtype=bool)
            keep[::2] = True
            keep[-1] = True
            tracks.append(t.subset(keep))
        out.append(c.with_tracks(tracks))
    return out


def with_prior(clips: list[Clip], prior: dict | None) -> list[Clip]:
    """``clips`` with ``prior`` (a provenance dict such as :data:`PRIOR`, or None) as each one's provenance."""
    return [dataclasses.replace(c, prior=prior) for c in clips]
