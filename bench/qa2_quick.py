"""QA (session 7): the quick check of one promise per file, for many files: kfusd's reported error against what
three.js r187 shows, and the Khronos validator on the output.

    python bench/qa2_quick.py FILE.glb... [--opts "--meshopt"] [--work DIR]

Per file: ``kfusd compress FILE -o OUT --report R`` with the options, then tests/node/three_vertices.mjs
``compare FILE OUT`` (GLTFLoader + MeshoptDecoder + AnimationMixer, every mesh vertex and node at every original
key time and midpoint), then tests/node/validate.mjs on OUT. One row per file: keys, the reported error (the larger
of position and vertex figures, mm), three.js's vertex and node figures (mm), the bound (mm), validator errors,
and ``!`` where three.js shows more than kfusd reported or more than the bound. (bench/qa_assets.py does the full
sweep: repeat, re-compression, non-animation bytes.)
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NODE_MODULES = Path(os.environ.get("KFUSD_NODE_MODULES", ROOT / "tools" / "node_modules"))


def run(args: list[str], timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout)


def reported_mm(report: dict) -> tuple[float, float]:
    """(largest reported error: position or vertex, bound) of the report, mm."""
    summary = report.get("summary") or {}
    worst = max(summary.get("max_position_error_mm") or 0.0, summary.get("max_vertex_error_mm") or 0.0)
    bounds = [b["max_error_m"] for b in (report.get("options") or {}).get("bounds") or [] if b.get("max_error_m")]
    return worst, min(bounds) * 1e3 if bounds else float("inf")


def one(src: Path, opts: list[str], work: Path) -> dict:
    out = work / f"{src.stem}.out{src.suffix if src.suffix != '.bvh' else '.glb'}"
    rep = work / f"{src.stem}.report.json"
    p = run([sys.executable, "-m", "kfusd", "compress", str(src), "-o", str(out), "--report", str(rep), *opts])
    row: dict = {"file": src.name, "rc": p.returncode, "stderr": p.stderr.strip().splitlines()[-3:]}
    if p.returncode != 0 or not out.exists():
        return row
    report = json.loads(rep.read_text())
    row["report_mm"], row["bound_mm"] = reported_mm(report)
    row["keys"] = f"{report.get('keys_before', '?')}->{report.get('keys_after', '?')}"
    c = run(["node", str(ROOT / "tests/node/three_vertices.mjs"), str(NODE_MODULES), "compare", str(src), str(out)])
    if c.returncode == 0:
        d = json.loads(c.stdout)
        row["three_vertex_mm"] = (d.get("vertex_max_m") or 0) * 1e3
        row["three_node_mm"] = (d.get("node_max_m") or 0) * 1e3
    else:
        row["three"] = c.stderr.strip()[-300:]
    v = run(["node", str(ROOT / "tests/node/validate.mjs"), str(NODE_MODULES), str(out)])
    try:
        vj = json.loads(v.stdout.splitlines()[0])
        row["validator_errors"] = vj["numErrors"]
        row["validator_codes"] = sorted({m["code"] for m in vj["messages"] if m["severity"] == 0})
    except (IndexError, ValueError, KeyError):
        row["validator"] = v.stderr[-200:]
    three = max(row.get("three_vertex_mm", 0), row.get("three_node_mm", 0))
    row["flag"] = "!" if three > row["report_mm"] * 1.0001 + 1e-9 or three > row["bound_mm"] * 1.05 else ""
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("inputs", nargs="+", type=Path)
    ap.add_argument("--opts", default="", help="extra kfusd compress options, one string")
    ap.add_argument("--work", type=Path)
    a = ap.parse_args(argv)
    work = a.work or Path(tempfile.mkdtemp(prefix="qa2_"))
    work.mkdir(parents=True, exist_ok=True)
    for src in a.inputs:
        row = one(src, shlex.split(a.opts), work)
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
