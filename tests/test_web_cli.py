"""Issue 18 on the command line: glTF outputs quantized by default (``--no-quantize`` keeps the input's types),
``--meshopt``, the report's bytes per channel kind, storage per channel and gzip size, the one-line error when the
meshopt package is missing, and BVH -> glb quantized with its reported error at or above what three.js shows.

One CLI subprocess per behaviour on a small synthetic rig; the heavier three.js checks on CesiumMan are in
``tests/test_web.py``."""

from __future__ import annotations

import gzip
import json
import re
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from builders.cli import kfusd_in_process
from builders.convert import make_bvh
from builders.pipeline import dense_gltf, glb_json

from kfusd.io.gltf_accessors import MESHOPT

ROOT = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent
SCHEMA = json.loads((ROOT / "schemas" / "report.schema.json").read_text())
SLACK_M = 1e-6
"""three.js plays in float32: node positions a few 1e-7 m off a float64 evaluation of the same keys."""


def kfusd(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``kfusd ARGS --no-config`` through :func:`kfusd.cli.main` in this process (the CLI's parsing, exit code and
    streams; the process start is not what these tests check)."""
    return kfusd_in_process(*args, "--no-config", cwd=cwd)


@pytest.fixture(scope="module")
def chain(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return dense_gltf(tmp_path_factory.mktemp("webcli") / "chain.glb", n_frames=60)


def output_types(doc: dict) -> set[tuple[int, bool]]:
    return {
        (doc["accessors"][s["output"]]["componentType"], bool(doc["accessors"][s["output"]].get("normalized")))
        for a in doc["animations"]
        for s in a["samplers"]
    }


def test_default_quantizes_and_reports_bytes_by_kind_and_gzip(chain: Path, tmp_path: Path) -> None:
    out, report_path = tmp_path / "out.glb", tmp_path / "out.json"
    proc = kfusd(
        "compress", str(chain), "-o", str(out), "--max-error", "1mm", "--report", str(report_path), cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(report_path.read_text())
    jsonschema.Draft202012Validator(SCHEMA).validate(report)
    assert report["options"]["quantize"] is True and report["options"]["meshopt"] is False
    types = output_types(glb_json(out))
    assert (5122, True) in types or (5120, True) in types  # rotations as normalized SHORT / BYTE
    for side, path in (("input", chain), ("output", out)):
        assert report[side]["gzip_bytes"] == len(gzip.compress(path.read_bytes(), compresslevel=9, mtime=0))
        ab = report[side]["animation_bytes"]
        assert sum(ab["by_kind"].values()) == ab["bytes"] and ab["by_kind"]["rotation"] > 0
    assert (
        report["output"]["animation_bytes"]["by_kind"]["rotation"]
        < report["input"]["animation_bytes"]["by_kind"]["rotation"]
    )
    storage = report["animations"][0]["storage"]
    assert {c["kind"] for c in storage["channels"]} == {"rotation", "translation"}
    assert 0 < storage["deviation_mm"] <= storage["budget_mm"]
    assert storage["budget_mm"] >= 0.1 * 1.0 - 1e-9  # the reduction leaves at least 10% of the bound
    assert report["animations"][0]["error"]["position_mm"]["max"] <= 1.0
    web_line = [line for line in proc.stderr.splitlines() if "gzip -9" in line]
    stored = r"stored as .*int(8|16)n(\+lattice\d*)? x\d"  # int16n+lattice: SHORT with coarser steps (bytes)
    assert len(web_line) == 1 and "rotation" in web_line[0] and re.search(stored, web_line[0])


def test_no_quantize_keeps_the_input_types(chain: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.glb"
    proc = kfusd(
        "compress", str(chain), "-o", str(out), "--no-quantize", "--report", str(tmp_path / "r.json"), cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    assert output_types(glb_json(out)) == output_types(glb_json(chain)) == {(5126, False)}
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["options"]["quantize"] is False and report["animations"][0]["storage"] is None


@pytest.mark.node
def test_meshopt_output_validates(chain: Path, tmp_path: Path, node_modules: Path) -> None:
    pytest.importorskip("meshopt", reason="the web extra (pip install 'kfusd[web]') is not installed")
    out = tmp_path / "out.glb"
    proc = kfusd(
        "compress", str(chain), "-o", str(out), "--meshopt", "--report", str(tmp_path / "r.json"), cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    doc = glb_json(out)
    assert MESHOPT in doc["extensionsRequired"] and MESHOPT in doc["extensionsUsed"]
    report = json.loads((tmp_path / "r.json").read_text())
    names = {c["storage"] for c in report["animations"][0]["storage"]["channels"]}
    assert any("+quaternion" in n for n in names) and any("+exponential" in n for n in names)
    check = subprocess.run(
        ["node", str(HERE / "node" / "validate.mjs"), str(node_modules), str(out)], capture_output=True, text=True
    )
    result = json.loads(check.stdout.splitlines()[0])
    assert result["numErrors"] == 0, result["messages"][:5]


def test_meshopt_without_the_package_is_a_one_line_error(
    chain: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With the meshopt package not importable, --meshopt stops before the reduction and before anything is
    written: exit 2, one line saying how to install it."""
    out = tmp_path / "out.glb"
    before = chain.read_bytes()
    monkeypatch.setitem(sys.modules, "meshopt", None)  # ``import meshopt`` raises ImportError, as when not installed
    proc = kfusd("compress", str(chain), "-o", str(out), "--meshopt", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "meshopt" in lines[0] and "kfusd[web]" in lines[0], proc.stderr
    assert not out.exists() and chain.read_bytes() == before


def test_quantize_and_no_quantize_exclude_each_other() -> None:
    from kfusd.options import conflicts

    assert "exclude each other" in (conflicts({"quantize": True, "no_quantize": True}) or "")
    assert conflicts({"no_quantize": True}) is None
    from kfusd.options import build_options

    assert build_options({}).quantize is True  # on by default
    assert build_options({"no_quantize": True}, {"no_quantize": "option"}).quantize is False
    config = {"quantize": "option", "no_quantize": "kfusd.toml"}  # the command line wins over a config file
    assert build_options({"quantize": True, "no_quantize": True}, config).quantize is True


@pytest.mark.node
def test_bvh_to_glb_is_quantized_and_three_js_is_within_the_reported_error(tmp_path: Path, node_modules: Path) -> None:
    """``kfusd compress walk.bvh -o walk.glb`` (in process) quantizes the converted file; three.js plays it no
    further from the float conversion (``kfusd convert``) than the joint error kfusd reports, at every original
    frame (and midpoints, +5%)."""
    from kfusd.compress import compress_file
    from kfusd.convert import convert
    from kfusd.options import CompressOptions

    bvh = tmp_path / "walk.bvh"
    bvh.write_text(make_bvh(frames=60))
    result = compress_file(bvh, tmp_path / "walk.glb", CompressOptions(max_error_m=1e-3))
    storage = result.clips[0].storage
    assert storage is not None and storage.tracks and storage.deviation_m > 0
    assert output_types(glb_json(tmp_path / "walk.glb")) & {(5122, True), (5120, True)}
    convert(bvh, tmp_path / "float.glb")
    frames = np.arange(60) * 0.0083333
    times = np.concatenate([frames, (frames[1:] + frames[:-1]) / 2])
    request = tmp_path / "times.json"
    request.write_text(json.dumps({"0": times.tolist()}))
    pairs = [str(p) for name in ("float", "walk") for p in (tmp_path / f"{name}.glb", request)]
    proc = subprocess.run(
        ["node", str(HERE / "node" / "three_playback.mjs"), str(node_modules), *pairs], capture_output=True, text=True
    )  # both files in one node process, one JSON line each
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert len(lines) == 2, proc.stderr[-2000:]
    played = {n: json.loads(s)["animations"][0]["positions"] for n, s in zip(("float", "walk"), lines, strict=True)}
    reported = result.clips[0].error.joint_position_max_m
    worst_keys = worst_mids = 0.0
    for node, pos in played["float"].items():
        d = np.linalg.norm(np.asarray(played["walk"][node]) - np.asarray(pos), axis=-1)  # metres: glTF is metric
        worst_keys, worst_mids = max(worst_keys, float(d[:60].max())), max(worst_mids, float(d[60:].max()))
    assert worst_keys <= reported + SLACK_M and worst_mids <= 1.05 * reported + SLACK_M, (worst_keys, reported)
    assert worst_keys <= 1e-3 and worst_mids <= 1.05e-3
