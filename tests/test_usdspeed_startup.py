"""Start-up of a ``kfusd compress`` process (issue 17, USD shot under 2 s): a USD or glb compress imports no
module only other commands use (tqdm off a terminal, the API, the checker, plot, inspect, the batch summary,
multiprocessing without ``--jobs``), and the process entry (``main()`` reading ``sys.argv``) raises the youngest
generation's collection threshold and freezes the garbage collector before the interpreter's shutdown, while an
in-process ``main(argv)`` leaves the caller's collector alone; ``import kfusd.cli`` and a glb compress never
import usd-core (pxr). Checked in one fresh interpreter per format through ``sys.modules`` and
``gc.get_freeze_count``."""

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
seen = {"pxr_after_import": None}
import kfusd.cli
seen["pxr_after_import"] = "pxr" in sys.modules
src, first, second, watched, usd = sys.argv[1:6]
threshold = gc.get_threshold()
seen["in_process_exit"] = kfusd.cli.main(["compress", src, "-o", first, "-q"])
seen["pxr_after_compress"] = "pxr" in sys.modules
seen["frozen_in_process"] = gc.get_freeze_count()
seen["threshold_kept_in_process"] = gc.get_threshold() == threshold
sys.argv = ["kfusd", "compress", src, "-o", second, "-q"]
seen["entry_exit"] = kfusd.cli.main()
seen["frozen_at_entry"] = gc.get_freeze_count()
seen["young_threshold_at_entry"] = gc.get_threshold()[0]
seen["loaded"] = [m for m in json.loads(watched) if m in sys.modules]
if usd:
    seen["inspect_exit"] = kfusd.cli.main(["inspect", usd])
    seen["pxr_after_usd_read"] = "pxr" in sys.modules
print(json.dumps(seen))
"""
"""One fresh interpreter: ``import kfusd.cli``, a compress through ``main(argv)``, the same through the process
entry ``main()``, then (given a USD file) ``kfusd inspect`` of it; prints what it saw as JSON."""


@pytest.fixture(scope="module")
def probes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[dict, Path, Path]]:
    """Per format, (what :data:`PROBE` saw, first output, second output). The glb probe also inspects a small
    USD file at its end, so that the usd-core checks of test_glb_compress_does_not_import_usd_core can fail."""
    out = {}
    for fmt in ("usda", "glb"):
        tmp = tmp_path_factory.mktemp(f"startup_{fmt}")
        if fmt == "usda":
            src, usd = dense_usd(tmp / "char.usda", n_frames=30, n_joints=3), ""
        else:
            src = dense_gltf(tmp / "chain.glb", n_frames=30, n_joints=3)
            usd = str(dense_usd(tmp / "char.usda", n_frames=5, n_joints=2))
        first, second = tmp / f"a.kf.{fmt}", tmp / f"b.kf.{fmt}"
        run = subprocess.run(
            [sys.executable, "-c", PROBE, str(src), str(first), str(second), json.dumps(NOT_FOR_COMPRESS), usd],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp,
        )
        assert run.returncode == 0, run.stderr
        out[fmt] = json.loads(run.stdout.strip().splitlines()[-1]), first, second
    return out


@pytest.mark.parametrize("fmt", ["usda", "glb"])
def test_compress_process_loads_only_what_it_uses_and_freezes_gc_at_exit(probes, fmt: str) -> None:
    seen, first, second = probes[fmt]
    assert seen["in_process_exit"] == 0 and seen["entry_exit"] == 0
    assert first.read_bytes() == second.read_bytes()  # the same output either way
    assert seen["loaded"] == [], f"a {fmt} compress imported {seen['loaded']}"
    assert seen["frozen_in_process"] == 0, "main(argv) froze the caller's garbage collector"
    assert seen["frozen_at_entry"] > 0, "the process entry did not freeze the garbage collector"
    assert seen["threshold_kept_in_process"], "main(argv) changed the caller's collection thresholds"
    assert seen["young_threshold_at_entry"] == GC_YOUNG_THRESHOLD


def test_glb_compress_does_not_import_usd_core(probes) -> None:
    """``import kfusd.cli`` and a glTF compress never import usd-core (pxr), which only a USD file needs (it costs
    most of a ``kfusd`` process start)."""
    seen, first, _ = probes["glb"]
    assert seen["pxr_after_import"] is False, "import kfusd.cli imported pxr"
    assert seen["in_process_exit"] == 0 and first.is_file()
    assert seen["pxr_after_compress"] is False, "compressing a .glb imported pxr"
    # the probe sees pxr once a USD file is touched (read here), so the two checks above can fail
    assert seen["inspect_exit"] == 0
    assert seen["pxr_after_usd_read"] is True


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
