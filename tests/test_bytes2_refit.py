"""Issue 18, refit by default for glTF outputs: ``--refit`` is on unless given (``--no-refit``, ``refit = false``)
for a glTF output and off for USD and BVH outputs; a refit glTF output re-compressed stays within the bound from
the original (its provenance), as ``kfusd check --against`` measures it; refit rotation keys never turn a segment
the other way round (three.js's midpoints)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from builders.rigs import random_chain

from kfusd import quat
from kfusd.check import check_file
from kfusd.compress import compress_file
from kfusd.convert.to_gltf import build_document
from kfusd.io.gltf_write import to_glb
from kfusd.io.three_playback import three_play
from kfusd.model import Interpolation, Kind, Track
from kfusd.options import CompressOptions, build_options, conflicts
from kfusd.reduce import refit

BOUND_M = 1e-3


def test_refit_is_decided_by_the_output_unless_given() -> None:
    """Without --refit or --no-refit the options leave refit open (None): on for a glTF output, off for others;
    --refit, --no-refit (or ``refit = false`` in a config file) decide it for every output; both at once are
    refused in one line."""
    auto = build_options({})
    assert auto.refit is None and auto.refit_for(True) and not auto.refit_for(False)
    assert auto.for_output(True).refit is True and auto.for_output(False).refit is False
    on, off = build_options({"refit": True}), build_options({"no_refit": True})
    assert on.refit_for(False) and not off.refit_for(True)
    assert not build_options({"refit": False}, {"refit": "kfusd.toml"}).refit_for(True)
    cli_wins = build_options({"refit": True, "no_refit": True}, {"refit": "option", "no_refit": "kfusd.toml"})
    assert cli_wins.refit is True
    assert conflicts({"refit": True, "no_refit": True}) == "--refit and --no-refit exclude each other; give one"
    assert CompressOptions(refit=False).for_output(True).refit is False
    assert auto.to_dict()["refit"] is None and auto.for_output(True).to_dict()["refit"] is True


@pytest.fixture(scope="module")
def chain_glb(tmp_path_factory: pytest.TempPathFactory) -> Path:
    doc, blob = build_document(random_chain(seed=4, joints=5, frames=60))
    src = tmp_path_factory.mktemp("refit") / "chain.glb"
    src.write_bytes(to_glb(doc, blob))
    return src


def _options(**kw) -> CompressOptions:
    return CompressOptions(max_error_m=BOUND_M, max_error_share=None, **kw)


def test_refit_output_recompressed_stays_within_the_bound_from_the_original(chain_glb: Path, tmp_path: Path) -> None:
    """A refit glTF output (keys no longer the input's samples) compressed again spends only what its provenance
    leaves of the bound: ``kfusd check`` of the second output against the original passes within the bound."""
    first, second = tmp_path / "once.glb", tmp_path / "twice.glb"
    compress_file(chain_glb, first, _options(refit=True))
    again = compress_file(first, second, _options(refit=True))
    assert again.clips[0].reduced.keys <= again.clips[0].original.keys
    outcome = check_file(second, _options(), against=chain_glb)
    assert outcome.passed, outcome.reason


def test_gltf_output_refits_by_default(chain_glb: Path, tmp_path: Path) -> None:
    """The default glTF output is refit (the report says so) and keeps fewer keys than --no-refit."""
    auto = compress_file(chain_glb, tmp_path / "auto.glb", _options())
    plain = compress_file(chain_glb, tmp_path / "plain.glb", _options(refit=False))
    assert auto.options.refit is True
    assert sum(c.reduced.keys for c in auto.clips) < sum(c.reduced.keys for c in plain.clips)


def _half_turn_track(seed: int = 0) -> Track:
    """A rotation about z, noisy, with a turn of just under 180 degrees between samples 19 and 20."""
    rng = np.random.default_rng(seed)
    t = np.arange(40) / 30.0
    angle = 0.3 * np.sin(3 * t) + 0.02 * rng.normal(size=40)
    angle[20:] += np.pi * 0.99995
    q = np.stack([np.zeros(40), np.zeros(40), np.sin(angle / 2), np.cos(angle / 2)], axis=1)
    return Track("r", 0, Kind.ROTATION, t, q)


def test_refit_never_turns_a_segment_the_other_way_round() -> None:
    """Refit rotation keys keep, for every pair of consecutive keys, the sign of the quaternion dot of the
    original's samples at those times: near a half turn between two adjacent samples the least-squares keys tipped
    it (this track: the fit alone does), and three.js then slerps that segment the other way round, 180 degrees
    off the original at the midpoint (cmu_131_03: 79 mm) while every key is within the bound."""
    original = _half_turn_track()
    keep = np.array([0, 10, 19, 20, 30, 39])
    reduced = original.with_keys(original.times[keep].copy(), original.values[keep].copy())
    t, y = refit._samples(original, reduced.times)
    k, s = refit.segment_index(reduced.times, t)
    fit = quat.normalize(refit._tridiagonal_fit(k, s, y, len(keep), refit.REFIT_ITERATIONS, y[[0, -1]]))
    at_keys = y[keep]
    assert np.any((np.sum(fit[1:] * fit[:-1], -1) < 0) != (np.sum(at_keys[1:] * at_keys[:-1], -1) < 0))
    out = refit.refit_linear(original, reduced)
    dots = np.sum(out.values[1:] * out.values[:-1], -1)
    assert np.array_equal(dots < 0, np.sum(at_keys[1:] * at_keys[:-1], -1) < 0)
    mid = np.array([(original.times[19] + original.times[20]) / 2])
    played = three_play(Kind.ROTATION, Interpolation.LINEAR, out.times, out.values, mid)
    truth = three_play(Kind.ROTATION, Interpolation.LINEAR, original.times, original.values, mid)
    assert abs(float(np.sum(played * truth))) > 0.99
