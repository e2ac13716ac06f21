"""Small rigs built in memory: a random joint chain, and the same chain in Mixamo's layout (the skeleton under a
0.01-scaled "Armature" node, every translation x100), which plays identically in the world."""

from __future__ import annotations

import numpy as np

from kfusd import quat
from kfusd.model import Clip, Joint, Kind, Skeleton, Track

ARMATURE_SCALE = 0.01


def random_chain(seed: int = 0, joints: int = 5, frames: int = 40, bone_m: float = 0.3) -> Clip:
    """A chain of ``joints`` joints (metres), every joint rotating smoothly at random, the root translating."""
    rng = np.random.default_rng(seed)
    skel = Skeleton([Joint(f"j{i}", i - 1, np.array([0.0, bone_m if i else 1.0, 0.0])) for i in range(joints)])
    times = np.arange(frames) / 30.0
    tracks = []
    for j in range(joints):
        axis = quat.normalize(rng.normal(size=3).reshape(1, 3).repeat(frames, 0).reshape(frames, 3))
        angle = 0.6 * np.sin(times * rng.uniform(2, 6) + rng.uniform(0, 6)) + 0.05 * rng.normal(size=frames)
        q = np.concatenate([axis * np.sin(angle / 2)[:, None], np.cos(angle / 2)[:, None]], axis=1)
        tracks.append(Track(f"r{j}", j, Kind.ROTATION, times, q))
    pos = np.stack([np.sin(times), 1.0 + 0.1 * np.cos(3 * times), 0.2 * times], axis=1)
    tracks.append(Track("t0", 0, Kind.TRANSLATION, times, pos))
    return Clip("chain", skel, tracks)


def under_armature(clip: Clip, scale: float = ARMATURE_SCALE) -> Clip:
    """``clip`` with its joints under a new root "Armature" scaled by ``scale`` and every translation (rest and
    keys) divided by it: the same world motion, Mixamo's layout (scale 0.01, translations x100)."""
    joints = [Joint("Armature", -1, scale=np.full(3, scale))]
    for j in clip.skeleton.joints:
        joints.append(Joint(j.name, j.parent + 1, j.translation / scale, j.rotation.copy(), j.scale.copy()))
    skel = Skeleton(joints, clip.skeleton.meters_per_unit)
    tracks = []
    for t in clip.tracks:
        values = t.values / scale if t.kind == Kind.TRANSLATION else t.values
        tracks.append(Track(t.id, t.joint + 1, t.kind, t.times, values, t.interpolation, t.group))
    return Clip(clip.name, skel, tracks)
