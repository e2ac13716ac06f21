"""What the report's input gzip size costs a compress run, with and without :class:`kfusd.report.InputGzip`.

The report gives the input's and the output's ``gzip -9`` size (``input.gzip_bytes``, ``output.gzip_bytes``). The
input's was deflated while the report was built, after the reduction (0.44 s CPU of zlib on the 22 MB noisy
20,000-frame glb, 1.2-3 s wall on the loaded shared machine); ``InputGzip`` deflates it on a thread from the start
of the run instead. Each run here is ``kfusd.compress.compress_file`` in-process, as the CLI runs it (the report
built before the output is written, then refreshed): ``before`` builds the report as before (the input deflated in
``build_report``), ``after`` starts ``InputGzip`` before the input is read. Per run: the whole run's wall seconds,
the report's wall seconds (``build_report`` + ``refresh_files``) and CPU seconds of the main thread in it (less
sensitive to a loaded machine), for ``after`` how long the report waited for the thread, and the input's
``gzip_bytes`` alone timed after the run (``alone s``: what ``before`` spends on it). The reports of all runs must
be identical apart from their time fields (``wall_seconds``, each animation's ``seconds``; printed: "reports
identical"). Modes alternate.

    python bench/report_gzip.py [--frames 20000] [--repeat 1] [FILE ...]

Without FILE, the noisy 27-joint rig of ``bench/peer_speed.py`` (``synthetic_clip``) is written as a .glb in a
temporary folder. Figures are printed, never asserted; on a shared machine give the load (``uptime``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from peer_speed import synthetic_clip  # noqa: E402

from kfusd.api import make_options  # noqa: E402
from kfusd.compress import compress_file  # noqa: E402
from kfusd.convert import write_gltf  # noqa: E402
from kfusd.report import InputGzip, _input_files, build_report, dumps, gzip_bytes, refresh_files  # noqa: E402


def one_run(src: Path, dest: Path, options: Any, started: bool) -> tuple[object, float, float, float, float]:
    """One compress run: the report (:func:`without_times`), the run's wall seconds, the report's wall seconds
    and its CPU seconds in the main thread, the seconds the report waited for the input gzip thread (0 for
    ``started`` False)."""
    timing = {"report": 0.0, "wait": 0.0, "cpu": 0.0}
    built: dict[str, dict] = {}
    t0 = time.perf_counter()
    input_gzip = InputGzip(src) if started else None

    def prepare(result: object) -> None:
        t, c = time.perf_counter(), time.thread_time()
        if input_gzip is not None:
            input_gzip.result()  # what the report waits for (then free in build_report)
            timing["wait"] = time.perf_counter() - t
        built["report"] = build_report(result, input_gzip=input_gzip)  # type: ignore[arg-type]
        dumps(built["report"])
        timing["report"] += time.perf_counter() - t
        timing["cpu"] += time.thread_time() - c

    try:
        result = compress_file(src, dest, options, before_save=prepare)
        t, c = time.perf_counter(), time.thread_time()
        report = refresh_files(built["report"], result)
        timing["report"] += time.perf_counter() - t
        timing["cpu"] += time.thread_time() - c
    finally:
        if input_gzip is not None:
            input_gzip.close()
    wall = time.perf_counter() - t0
    return without_times(json.loads(dumps(report))), wall, timing["report"], timing["cpu"], timing["wait"]


def without_times(value: object) -> object:
    """The report with its time fields (``wall_seconds``, each animation's ``seconds``) left out."""
    if isinstance(value, dict):
        return {k: without_times(v) for k, v in value.items() if k not in ("wall_seconds", "seconds")}
    if isinstance(value, list):
        return [without_times(v) for v in value]
    return value


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="*", type=Path)
    parser.add_argument("--frames", type=int, default=20000)
    parser.add_argument("--repeat", type=int, default=1, help="runs per mode (default 1)")
    parser.add_argument("--max-error", default="1mm")
    args = parser.parse_args()
    options = make_options(max_error=args.max_error)  # as the CLI's --max-error
    with tempfile.TemporaryDirectory(prefix="kfusd-report-gzip-") as folder:
        work = Path(folder)
        files = list(args.files)
        if not files:
            clip, note = synthetic_clip(args.frames, noisy=True)
            files = [work / f"noisy_{args.frames}.glb"]
            write_gltf(clip, files[0], with_mesh=False)
            print(f"input: {note}")
        print(f"load: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
        print(
            f"  {'file':<24} {'mode':<7} {'run s':>8} {'report s':>9} {'cpu s':>6} {'waited s':>9} {'alone s':>8}  "
            "input gzip B"
        )
        status = 0
        for src in files:
            reports = []
            for i in range(2 * args.repeat):
                started = i % 2 == 1
                dest = work / f"out{src.suffix}"
                dest.unlink(missing_ok=True)  # no "replaced" note
                report, wall, rep, cpu, wait = one_run(src, dest, options, started)
                reports.append(report)
                mode = "after" if started else "before"
                waited = f"{wait:>9.2f}" if started else f"{'-':>9}"
                t = time.perf_counter()
                gzip_bytes(_input_files(src))  # the input's gzip alone, now
                alone = time.perf_counter() - t
                gz = report["input"]["gzip_bytes"]  # type: ignore[index]
                line = f"{wall:>8.2f} {rep:>9.2f} {cpu:>6.2f} {waited} {alone:>8.2f}  {gz}"
                print(f"  {src.name[:24]:<24} {mode:<7} {line}", flush=True)
            same = all(r == reports[0] for r in reports)
            print(f"  {src.name}: reports {'identical' if same else 'DIFFER'} apart from time fields")
            status |= 0 if same else 1
    return status


if __name__ == "__main__":
    raise SystemExit(main())
