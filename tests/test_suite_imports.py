"""Start-up cost: ``import kfusd.cli`` and a glTF compress never import usd-core (pxr), which only a USD file
needs (it costs most of a ``kfusd`` process start). Checked in a fresh interpreter through ``sys.modules``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from builders.pipeline import dense_gltf, dense_usd

PROBE = r"""
import json, sys
import kfusd.cli
seen = {"after_import": "pxr" in sys.modules}
code = kfusd.cli.main(["compress", sys.argv[1], "-o", sys.argv[2], "-q"])
seen["compress_exit"] = code
seen["after_glb_compress"] = "pxr" in sys.modules
code = kfusd.cli.main(["inspect", sys.argv[3]])
seen["inspect_exit"] = code
seen["after_usd_read"] = "pxr" in sys.modules
print(json.dumps(seen))
"""


def test_glb_compress_does_not_import_usd_core(tmp_path: Path) -> None:
    src = dense_gltf(tmp_path / "chain.glb", n_frames=30, n_joints=3)
    usd = dense_usd(tmp_path / "char.usda", n_frames=5, n_joints=2)
    out = tmp_path / "chain.kf.glb"
    run = subprocess.run(
        [sys.executable, "-c", PROBE, str(src), str(out), str(usd)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    seen = json.loads(run.stdout.strip().splitlines()[-1])
    assert seen["after_import"] is False, "import kfusd.cli imported pxr"
    assert seen["compress_exit"] == 0 and out.is_file()
    assert seen["after_glb_compress"] is False, "compressing a .glb imported pxr"
    # the probe sees pxr once a USD file is touched (read here), so the two checks above can fail
    assert seen["inspect_exit"] == 0
    assert seen["after_usd_read"] is True


def test_the_converter_writes_the_provenance_key_the_usd_reader_reads() -> None:
    """kfusd.convert.to_usd keeps its own copy of the customData key (importing kfusd.io.usd_read would import
    pxr at start-up): it must be the reader's."""
    from kfusd.convert import to_usd
    from kfusd.io import usd_read

    assert to_usd.PRIOR_KEY == usd_read.PRIOR_KEY
