"""Shared fixtures: where the corpus and the npm tools are, and skips with a clear reason when absent."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"


def corpus_dir() -> Path | None:
    """``$KFUSD_CORPUS``, else ``../shared/corpus`` beside the checkout; None when neither exists."""
    env = os.environ.get("KFUSD_CORPUS")
    for cand in ([Path(env)] if env else []) + [ROOT.parent / "shared" / "corpus"]:
        if cand.is_dir():
            return cand
    return None


def node_modules_dir() -> Path | None:
    """Where scripts/setup-node.sh installed gltf-validator, three, gltf-transform and gltfpack."""
    env = os.environ.get("KFUSD_NODE_MODULES")
    for cand in ([Path(env)] if env else []) + [ROOT / "tools" / "node_modules"]:
        if (cand / "gltf-validator").is_dir():
            return cand
    return None


@pytest.fixture(scope="session")
def corpus() -> Path:
    d = corpus_dir()
    if d is None:
        pytest.skip("corpus not found: set KFUSD_CORPUS or place it at ../shared/corpus")
    return d


@pytest.fixture(scope="session")
def node_modules() -> Path:
    """The npm tools; a skip where absent, a failure under KFUSD_REQUIRE_NODE=1 (set by .ci/run)."""
    d = node_modules_dir()
    if d is None or shutil.which("node") is None:
        msg = "node tools not installed: run scripts/setup-node.sh (installs gltf-validator, three, ...)"
        if os.environ.get("KFUSD_REQUIRE_NODE") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return d
