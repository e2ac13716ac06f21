"""Size and build time of the JSON sidecar report on a glb with many channels on one sampler (the report's cost).

Builds ``bench/hostile_memory.py``'s "channels on one sampler" glb (N rotation channels sharing one sampler, 30
frames; default N = 20,000), compresses it in-process (``kfusd.compress.compress_file``, default options), then
times :func:`kfusd.report.build_report` and :func:`kfusd.report.dumps` (CPU seconds) and prints the report's bytes.

    python bench/report_size.py [--channels 20000] [--work /tmp/kfusd-report-size]

CPU times on a shared machine are noisy: run it twice and give the load (``uptime``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from hostile_memory import _node_glb  # noqa: E402

from kfusd.compress import compress_file  # noqa: E402
from kfusd.report import build_report, dumps  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--channels", type=int, default=20000)
    parser.add_argument("--work", type=Path, default=None)
    args = parser.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="kfusd-report-size-"))
    work.mkdir(parents=True, exist_ok=True)
    src = work / f"channels{args.channels}.glb"
    if not src.exists():
        src.write_bytes(_node_glb(args.channels, 30, chain=False, shared_sampler=True))
    t0 = time.process_time()
    result = compress_file(src, work / "out.glb")
    t1 = time.process_time()
    report = build_report(result)
    t2 = time.process_time()
    text = dumps(report)
    t3 = time.process_time()
    groups = [g for a in report["animations"] for g in a["groups"]]
    listed = sum(len(g["tracks"]) for g in groups)
    omitted = sum(g.get("tracks_omitted", 0) for g in groups)
    print(f"input {src.name}: {args.channels} channels on one sampler, {src.stat().st_size} bytes")
    print(f"compress {t1 - t0:.2f} s CPU; build_report {t2 - t1:.2f} s CPU; dumps {t3 - t2:.2f} s CPU")
    print(f"report {len(text.encode('utf-8'))} bytes; tracks listed {listed}, omitted {omitted}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
