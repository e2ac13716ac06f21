"""Keys, errors and output bytes of a few small files equal the baseline of ``bench/identity.py`` (its ``RECORD``,
recorded at a commit of main; ``bench/README.md`` says how to re-record it).

The whole corpus is compared by ``python bench/identity.py --check``; this is its fast subset, run with the
same explicit options (so that a changed default does not change what is compared), for the runs of the
reduction core only (``bounded``, ``keep``, ``paper``): the ``web`` and ``meshopt`` runs pin the glTF storage,
which the storage work changes on purpose, and take seconds on the sample; they are left to the bench script."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["gltf/SimpleSkin.gltf", "gltf/BoxAnimated.glb", "gltf/AnimatedMorphCube.glb", "usd/openusd_skinnedArm.usda"]
SAMPLE = "samples/cmu_131_01_short.glb"
CORE_RUNS = ("bounded", "keep", "paper")
"""The runs compared here (the others are left to ``bench/identity.py --check``)."""


def _identity():
    spec = importlib.util.spec_from_file_location("kfusd_bench_identity", ROOT / "bench" / "identity.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", [f"corpus/{n}" for n in SMALL] + [SAMPLE])
def test_small_files_match_recorded_figures(name: str, corpus: Path) -> None:
    identity = _identity()
    recorded = json.loads(identity.RECORD.read_text())[name]
    recorded = {run: figures for run, figures in recorded.items() if run in CORE_RUNS}
    assert recorded, f"{name} is not in {identity.RECORD.name}"
    path = (corpus / name.removeprefix("corpus/")) if name.startswith("corpus/") else ROOT / name
    now = {name: {run: identity.figures_of(path, run) for run in recorded}}
    failures, _ = identity.compare({name: recorded}, now)
    assert failures == []


def test_compare_reports_a_changed_key_count_and_changed_bytes() -> None:
    identity = _identity()
    clip = {"clip": "c", "keys_before": 10, "keys_after": 4, "position_max_m": 1e-3, "weights_max": 0.0}
    then = {"f": {"bounded": {"clips": [clip], "outputs": {".glb:f.kf.glb": "aa"}}}}
    now = {"f": {"bounded": {"clips": [dict(clip, keys_after=5)], "outputs": {".glb:f.kf.glb": "bb"}}}}
    failures, _ = identity.compare(then, now)
    assert any("keys_after 4 then, 5 now" in f for f in failures)
    assert any("bytes differ" in f for f in failures)
