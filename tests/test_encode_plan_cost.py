"""Issue 17, the storage plan's cost: the steps the refinement took are undone in halving steps, not one at a
time (:func:`kfusd.io.gltf_quantize._largest_fit`), plans are screened at a subset of the probe times before they
are measured at all of them, and the lattice kernel picks the best point itself; the plan stays within the budget
as both players play it at every probe time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from builders.rigs import random_chain

from kfusd.io import gltf_quantize as gq
from kfusd.io import three_playback as tp
from kfusd.io.web_plan import WebStorage, plan_web


@pytest.mark.parametrize("n", [1, 2, 3, 7, 16, 41])
def test_undo_in_halves_finds_what_undoing_one_at_a_time_finds(n: int) -> None:
    """For every boundary b (the first b of n steps fit, b + 1 do not), the search returns b, trying at most about
    2 log2(n) + 2 prefixes where undoing one at a time from the top tried n - b."""
    for b in range(n):
        tried: list[int] = []

        def fits(k: int, b: int = b, tried: list[int] = tried) -> bool:
            tried.append(k)
            return k <= b

        assert gq._largest_fit(fits, n) == b
        assert len(tried) <= 2 * math.ceil(math.log2(n + 1)) + 2
        assert all(0 < k < n for k in tried)  # the known ends are not measured again


def test_lattice_kernel_picks_the_point_three_js_plays_nearest() -> None:
    """The kernel's choice is the candidate of least deviation as three.js composes it (the rounded point on
    ties), measured here with numpy on every candidate."""
    rng = np.random.default_rng(2)
    q = rng.normal(size=(3000, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for storage in (gq.Storage.INT8_NORM, gq.Storage.INT16_NORM):
        got = gq.best_rotation_lattice(q, storage).astype(np.float64)
        m = tp.NORM_MAX[storage]
        want = tp.three_rotation_matrix(q)
        corners = np.floor(q * m)[:, None, :] + ((np.arange(16)[:, None] >> np.arange(4)) & 1)[None]
        rounded = np.clip(np.sign(q * m) * np.floor(np.abs(q * m) + 0.5), -m, m)
        cand = np.concatenate([rounded[:, None], np.clip(corners, -m, m)], axis=1)  # (N, 17, 4)
        played = (cand * (1.0 / m)).astype(np.float32).astype(np.float64)
        d = tp.three_rotation_matrix(played) - want[:, None]
        dev = np.sqrt(np.sum(d * d, axis=(-2, -1)))
        chosen = tp.three_rotation_matrix((got * (1.0 / m)).astype(np.float32).astype(np.float64)) - want
        assert np.allclose(np.sqrt(np.sum(chosen * chosen, axis=(-2, -1))), dev.min(axis=1), rtol=0, atol=1e-15)


@pytest.mark.parametrize("web", [{"quantize": True}, {"meshopt": True}], ids=["quantized", "meshopt"])
def test_screened_plan_is_within_the_budget_at_every_probe_time(monkeypatch: pytest.MonkeyPatch, web: dict) -> None:
    """With a screen of 7 of the 199 probe times (REFINE_TIMES patched), the factor loop, the key-time bits and the
    refinement's steps are screened there; the plan returned is within the budget at all of them, as three.js
    and as a spec reader play it, and the full set was measured far fewer times than the screen."""
    pytest.importorskip("meshopt", reason="the web extra (pip install 'kfusd[web]') is not installed")
    clip = random_chain(seed=4, joints=5, frames=100)
    budget = 2e-4
    monkeypatch.setattr(gq, "REFINE_TIMES", 7)
    monkeypatch.setattr(gq, "FULL_REFINE_WORK", 0)  # the refinement's steps screened too
    calls: dict[int, int] = {}
    original = tp.ThreeMeter.deviation

    def counted(self, *a, **k):  # type: ignore[no-untyped-def]
        calls[len(self.times)] = calls.get(len(self.times), 0) + 1
        return original(self, *a, **k)

    monkeypatch.setattr(tp.ThreeMeter, "deviation", counted)
    times = clip.sample_times()
    plan = plan_web(clip, WebStorage(budget_m=budget, **web), times)
    assert plan.tracks and plan.deviation_m <= budget
    probe = np.sort(np.r_[times, (times[1:] + times[:-1]) / 2])
    monkeypatch.setattr(tp.ThreeMeter, "deviation", original)
    meter = tp.ThreeMeter(clip, probe, 0.1)
    played = {i: q.played[:, 0] for i, q in plan.tracks.items()}
    key_times = {i: q.times for i, q in plan.tracks.items() if q.times is not None}
    dev = tp.played_and_read(meter, played, key_times)
    assert dev.position_m <= budget and dev.joint_m <= budget
    assert dev.position_m == pytest.approx(plan.deviation_m, rel=1e-12)
    full, screen = calls.get(len(probe), 0), sum(v for k, v in calls.items() if k < len(probe))
    assert 0 < full < screen


@pytest.mark.parametrize("web", [{"meshopt": True}], ids=["meshopt"])
def test_screening_a_bones_only_clip_changes_no_byte(monkeypatch: pytest.MonkeyPatch, web: dict) -> None:
    """A bones-only clip's plan with the screen at 7 of its 199 probe times (REFINE_TIMES patched) is the plan
    measured at all of them: the factor loop and the key-time bits only reject at the screen what all times
    reject, and the refinement tries its steps at every probe time (FULL_REFINE_WORK; screened, steps that broke
    the budget at all times were undone and the budget left unspent: noisy 20k glb 2.6% more bytes)."""
    pytest.importorskip("meshopt", reason="the web extra (pip install 'kfusd[web]') is not installed")
    clip = random_chain(seed=4, joints=5, frames=100)
    times = clip.sample_times()
    storage = WebStorage(budget_m=2e-4, **web)
    whole = plan_web(clip, storage, times)
    monkeypatch.setattr(gq, "REFINE_TIMES", 7)
    screened = plan_web(clip, storage, times)
    assert whole.storage() == screened.storage() and whole.time_bits == screened.time_bits
    assert screened.deviation_m == whole.deviation_m <= 2e-4
