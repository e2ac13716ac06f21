"""The run's storage plan cache (kfusd.plan_cache): a plan the stored-size judgement measured serves the output
only where it is the same measurement, so outputs are byte-identical with and without it."""

from __future__ import annotations

import numpy as np
import pytest

import kfusd.compress as compress
from kfusd.compress import compress_file
from kfusd.convert import write_gltf
from kfusd.model import Clip, Joint, Kind, Skeleton, Track
from kfusd.options import CompressOptions
from kfusd.plan_cache import PlanCache

FPS = 120.0


def noisy_rig(frames: int, joints: int = 6, seed: int = 3) -> Clip:
    """A chain whose rotations carry 0.002 quaternion noise (a reduction at 1 mm keeps most frames) and unit
    scale tracks: every channel keyed at every frame, as exporters write them."""
    rng = np.random.default_rng(seed)
    skeleton = Skeleton(
        [Joint(f"j{i}", i - 1, translation=np.array([0.0, 0.3 if i else 1.0, 0.0])) for i in range(joints)]
    )
    t = np.arange(frames) / FPS
    tracks = []
    for i, joint in enumerate(skeleton.joints):
        angle = 0.4 * np.sin(2 * np.pi * rng.uniform(0.2, 0.6) * t + rng.uniform(0, 6))
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        q = np.concatenate([np.outer(np.sin(angle / 2), axis), np.cos(angle / 2)[:, None]], axis=1)
        q = q + rng.normal(scale=0.002, size=q.shape)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        tr = np.tile(joint.translation, (frames, 1))
        tracks.append(Track(f"j{i}.rotation", i, Kind.ROTATION, t, q))
        tracks.append(Track(f"j{i}.translation", i, Kind.TRANSLATION, t, tr))
        tracks.append(Track(f"j{i}.scale", i, Kind.SCALE, t, np.ones((frames, 3))))
    return Clip("noisy", skeleton, tracks, frame_rate=FPS)


class _Counted(PlanCache):
    made: list[PlanCache] = []

    def __init__(self, doc, size=1):
        super().__init__(doc, size)
        _Counted.made.append(self)


class _Never(PlanCache):
    """Measures every call (a cache that holds nothing)."""

    def __init__(self, doc, size=0):
        super().__init__(doc, 0)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("plan_cache")
    src = folder / "noisy.glb"
    write_gltf(noisy_rig(200, joints=4), src, with_mesh=False)
    out = {}
    mp = pytest.MonkeyPatch()
    try:
        for name, cls in (("cached", _Counted), ("uncached", _Never)):
            mp.setattr(compress, "PlanCache", cls)
            dest = folder / f"{name}.glb"
            result = compress_file(src, dest, CompressOptions(max_error_m=0.001))
            out[name] = (dest.read_bytes(), result)
    finally:
        mp.undo()
    out["src"] = src
    return out


def test_a_judged_plan_serves_the_output(outputs):
    assert sum(c.hits for c in _Counted.made) >= 1


def test_outputs_identical_with_and_without_the_cache(outputs):
    (cached, a), (uncached, b) = outputs["cached"], outputs["uncached"]
    assert cached == uncached
    assert a.clips[0].error.position_max_m == b.clips[0].error.position_max_m
    assert a.clips[0].reduced.prior == b.clips[0].reduced.prior


def test_a_served_plan_is_sized_once_and_a_changed_budget_is_measured(outputs):
    from kfusd.io import open_document
    from kfusd.io.web_plan import WebStorage

    doc = open_document(outputs["src"])
    clip = doc.animations.clips[0]
    cache = PlanCache(doc)
    web = WebStorage(quantize=True, budget_m=0.0005)
    first = cache.plan(clip, web)
    again = cache.plan(clip, web)
    assert (cache.hits, cache.misses) == (1, 1)
    assert again.tracks == first.tracks and again.deviation_m == first.deviation_m
    measured = []
    sizes = [cache.sizes(p, web, lambda p: measured.append(p) or len(measured)) for p in (first, again)]
    assert sizes == [1, 1] and cache.size_hits == 1
    cache.plan(clip, WebStorage(quantize=True, budget_m=0.0004))
    assert cache.misses == 2
