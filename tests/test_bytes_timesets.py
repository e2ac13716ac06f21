"""Shared time sets in the default (quantized) glTF output: the key count's search, then the shared-time-sets
pass only where the priced bytes fall and the data deflates no larger (KeysThenSharedTimes)."""

from __future__ import annotations

from builders.rigs import random_chain

from kfusd.compress import _objective
from kfusd.io.web_plan import WebStorage
from kfusd.model import Kind
from kfusd.reduce import reduce_bounded
from kfusd.reduce.objective import KEY_COUNT, KeysThenSharedTimes, gltf_bytes

PRICED = gltf_bytes({Kind.ROTATION: 2})
OWN = gltf_bytes()


def test_the_default_output_shares_time_sets_behind_the_deflate_guard() -> None:
    assert _objective(None) is KEY_COUNT
    assert _objective(WebStorage(quantize=True)) == KeysThenSharedTimes(PRICED)
    assert _objective(WebStorage(meshopt=True)) == PRICED


def test_guarded_time_sets_never_cost_bytes_or_deflate_larger() -> None:
    """Against the key count's reduction (what the default wrote before): never more priced bytes, never more
    deflated bytes under either estimate, the bound kept; the search before the pass is the key count's."""
    clip = random_chain(seed=1, joints=6, frames=90)
    by_keys = reduce_bounded(clip, max_error_m=0.002)
    guarded = reduce_bounded(clip, max_error_m=0.002, objective=KeysThenSharedTimes(PRICED))
    assert guarded.error.position_max_m <= 0.002
    info = guarded.diagnostics["time_sets"]
    assert info["before"]["keys"] == by_keys.clip.keys  # the key count's selection, before the pass
    assert PRICED.of_clip(guarded.clip) <= PRICED.of_clip(by_keys.clip)
    for objective in (PRICED, OWN):
        assert objective.deflated(guarded.clip) <= objective.deflated(by_keys.clip)
    if info["clusters"] is not None:  # a clustering was kept: it saved bytes
        assert PRICED.of_clip(guarded.clip) < PRICED.of_clip(by_keys.clip)
