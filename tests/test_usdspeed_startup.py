"""Start-up of a ``kfusd compress`` process (issue 17, USD shot under 2 s): a USD or glb compress imports no
module only other commands use (tqdm off a terminal, the API, the checker, plot, inspect, the batch summary,
multiprocessing without ``--jobs``), and the process entry (``main()`` reading ``sys.argv``) raises the youngest
generation's collection threshold and freezes the garbage collector before the interpreter's shutdown, while an
in-process ``main(argv)`` leaves the caller's collector alone. Checked in one
fresh interpreter per format through ``sys.modules`` and ``gc.get_freeze_count``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from builders.pipeline import dense_gltf, dense_usd

from kfusd.cli import GC_YOUNG_THRESHOLD

NOT_FOR_COMPRESS = (
    "tqdm",
    "kfusd.api",
    "kfusd.check",
    "kfusd.inspect",
    "kfusd.cluster",
    "kfusd.plot",
    "matplotlib",
    "multiprocessing",
    "concurrent.futures.process",
)
"""Modules a single-file ``kfusd compress -q`` never uses (stderr is a pipe here: no progress bar)."""

PROBE = r"""
import gc, json, sys
import kfusd.cli
src, first, second, watched = sys.argv[1:5]
seen = {}
threshold = gc.get_threshold()
seen["in_process_exit"] = kfusd.cli.main(["compress", src, "-o", first, "-q"])
seen["frozen_in_process"] = gc.get_freeze_count()
seen["threshold_kept_in_process"] = gc.get_threshold() == threshold
sys.argv = ["kfusd", "compress", src, "-o", second, "-q"]
seen["entry_exit"] = kfusd.cli.main()
seen["frozen_at_entry"] = gc.get_freeze_count()
seen["young_threshold_at_entry"] = gc.get_threshold()[0]
seen["loaded"] = [m for m in json.loads(watched) if m in sys.modules]
print(json.dumps(seen))
"""


@pytest.mark.parametrize("fmt", ["usda", "glb"])
def test_compress_process_loads_only_what_it_uses_and_freezes_gc_at_exit(tmp_path: Path, fmt: str) -> None:
    if fmt == "usda":
        src = dense_usd(tmp_path / "char.usda", n_frames=30, n_joints=3)
    else:
        src = dense_gltf(tmp_path / "chain.glb", n_frames=30, n_joints=3)
    first, second = tmp_path / f"a.kf.{fmt}", tmp_path / f"b.kf.{fmt}"
    run = subprocess.run(
        [sys.executable, "-c", PROBE, str(src), str(first), str(second), json.dumps(NOT_FOR_COMPRESS)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    seen = json.loads(run.stdout.strip().splitlines()[-1])
    assert seen["in_process_exit"] == 0 and seen["entry_exit"] == 0
    assert first.read_bytes() == second.read_bytes()  # the same output either way
    assert seen["loaded"] == [], f"a {fmt} compress imported {seen['loaded']}"
    assert seen["frozen_in_process"] == 0, "main(argv) froze the caller's garbage collector"
    assert seen["frozen_at_entry"] > 0, "the process entry did not freeze the garbage collector"
    assert seen["threshold_kept_in_process"], "main(argv) changed the caller's collection thresholds"
    assert seen["young_threshold_at_entry"] == GC_YOUNG_THRESHOLD


def test_api_names_load_on_first_use() -> None:
    """``import kfusd`` no longer imports kfusd.api; its names still resolve (PEP 562) and are the API's."""
    import kfusd
    from kfusd import api

    assert kfusd.compress_asset is api.compress
    assert kfusd.check_asset is api.check_asset
    assert kfusd.Report is api.Report
    assert set(kfusd.__all__) <= set(dir(kfusd))
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        kfusd.nonexistent  # noqa: B018
