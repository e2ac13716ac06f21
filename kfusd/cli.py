"""The ``kfusd`` command line: a thin layer over :mod:`kfusd.compress`, :mod:`kfusd.check`, :mod:`kfusd.convert`,
:mod:`kfusd.inspect` and :mod:`kfusd.report`.

Exit codes: 0 success; 1 a check failed; 2 bad usage, or an unreadable or invalid input; 3 an internal error
(a bug: please report it with the output of ``--debug``); 130 interrupted. With several inputs, kfusd goes on
past a failing file and exits with the highest code met.
"""

from __future__ import annotations

import argparse
import errno
import json
import sys
import time
import traceback
from collections.abc import Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kfusd import __version__
from kfusd.check import DEFAULT_MAX_SAVINGS
from kfusd.errors import KfusdError, UsageError
from kfusd.paths import Use, buffer_files, is_regular_file

EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3

OUT_OF_MEMORY = (
    "out of memory: the input is larger than this machine can process "
    "(see docs/robustness.md; KFUSD_MAX_MEMORY sets the budget kfusd checks before reading)"
)

DESCRIPTION = """\
kfusd thins the keys of skeletal and morph animation in USD (SkelAnimation), glTF 2.0 and BVH files while
keeping the motion: by default it keeps the fewest keys for which every joint (and points around it) stays
within --max-error of the original in world space, measured with the format's own interpolation at every
original sample time.
"""

EPILOG = """\
exit codes: 0 success, 1 a check failed, 2 bad usage or an unreadable/invalid input, 3 internal error.
studio defaults: [tool.kfusd] in a pyproject.toml, or a kfusd.toml, found upward from each input
(command-line options win); see docs/pipeline.md.
examples:
  kfusd compress shot.usda                     # writes shot.kf.usda and shot.kf.report.json
  kfusd compress model.glb -o web.glb --max-error 0.5mm
  kfusd compress assets/ --jobs 2 --json       # every USD/glTF/BVH file below assets/
  kfusd compress clip.bvh --method paper       # the paper's method; prints its Tables 1-2 style table
  kfusd check shot.usda                        # exit 1 if it could still shed many keys
  kfusd convert clip.bvh shot.usdc --compress
"""

BUILTIN_SETTINGS: dict[str, Any] = {
    "method": "bounded",
    "max_error": "1mm",
    "virtual_distance": "10cm",
    "max_rotation": None,
    "max_weight_error": 0.001,
    "keep": None,
    "threshold": 0.13,
    "units": "auto",
    "refit": False,
    "check_max_savings": DEFAULT_MAX_SAVINGS,
}


def _add_reduction_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("reduction (defaults from a config file, else as shown)")
    g.add_argument(
        "--method",
        choices=("bounded", "paper"),
        help="bounded: fewest keys within --max-error (default); paper: Matsuda & Kondo's keyframe extraction",
    )
    g.add_argument(
        "--max-error",
        metavar="LENGTH",
        help="max world-space position error of joints and of virtual points around them, e.g. 1mm, 0.5cm, "
        "0.002m (default 1mm)",
    )
    g.add_argument(
        "--max-rotation", type=float, metavar="DEG", help="also cap each joint's local rotation error (degrees)"
    )
    g.add_argument("--max-weight-error", type=float, metavar="W", help="max morph/blend-shape weight error (0.001)")
    g.add_argument(
        "--keep",
        type=float,
        metavar="FRACTION",
        help="budget mode: keep this share of keys per key-sharing group (e.g. 0.4) and minimize the error",
    )
    g.add_argument("--threshold", type=float, help="paper method: ISD refinement threshold (default 0.13)")
    g.add_argument(
        "--virtual-distance", metavar="LENGTH", help="distance of the virtual points around each joint (10cm)"
    )
    g.add_argument(
        "--refit",
        action="store_const",
        const=True,
        help="bounded method: refit the kept keys' values by least squares (fewer keys at the same verified bound; "
        "off by default)",
    )
    g.add_argument(
        "--units", metavar="M_PER_UNIT", help="BVH: metres per file unit, or 'auto' (guess from skeleton height)"
    )
    g.add_argument("--config", metavar="TOML", help="read defaults from this file instead of searching upward")
    g.add_argument("--no-config", action="store_true", help="ignore config files")


def settings_for(args: argparse.Namespace, path: Path) -> tuple[dict[str, Any], Path | None]:
    """Built-in defaults, overridden by the config file for ``path``, overridden by explicit options."""
    from kfusd.config import find_config, load_config

    merged = dict(BUILTIN_SETTINGS)
    source = None
    if not args.no_config:
        if args.config:
            table = load_config(Path(args.config))
            found = (Path(args.config), table or {})
        else:
            found = find_config(path)
        if found is not None:
            source, table = found
            merged.update(table)
    for key in BUILTIN_SETTINGS:
        value = getattr(args, key, None)
        if value is not None:
            merged[key] = value
    return merged, source


def options_from(settings: dict[str, Any]):  # -> kfusd.compress.CompressOptions
    from kfusd.compress import CompressOptions
    from kfusd.units import parse_length

    try:
        max_error = parse_length(settings["max_error"])
        virtual = parse_length(settings["virtual_distance"])
        units_raw = settings["units"]
        units: float | str = "auto" if units_raw == "auto" else float(units_raw)
    except ValueError as e:
        raise UsageError(None, str(e)) from None
    return CompressOptions(
        method=settings["method"],
        max_error_m=max_error,
        max_rotation_deg=settings["max_rotation"],
        max_weight_error=float(settings["max_weight_error"]),
        keep=None if settings["keep"] is None else float(settings["keep"]),
        threshold=float(settings["threshold"]),
        virtual_distance_m=virtual,
        bvh_units=units,
        refit=bool(settings["refit"]),
    )


@dataclass
class Job:
    """One input of a batch, picklable for worker processes."""

    command: str
    path: Path
    args: argparse.Namespace
    report: Path | None = None
    """Report path chosen by the planner (:func:`kfusd.batch.plan_compress`); None: none written."""
    protect: tuple[Use, ...] = ()
    """What the rest of the run reads and writes: this input's writers never replace one of these."""


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


def environment_error(path: Path | None, e: OSError) -> str:
    """One line for an OSError met while reading or writing: the file, what the system said, and (for the
    usual write failures) what it means; see docs/robustness.md "When the machine says no"."""
    where = e.filename or path or "kfusd"
    what = e.strerror or type(e).__name__
    hint = {
        errno.ENOSPC: "the disk is full",
        errno.EFBIG: "a file-size limit (ulimit -f) stopped the write",
        errno.EROFS: "the file system is read-only",
        errno.EACCES: "no permission to write there",
        errno.EPERM: "no permission to write there",
        errno.EDQUOT: "the disk quota is used up",
    }.get(e.errno or 0)
    tail = f" ({hint}; nothing was written)" if hint else ""
    return f"{where}: {what}{tail}"


def _error_text(e: KfusdError) -> str:
    """The one-line message without a "kfusd:" placeholder where no file is concerned (it follows "kfusd: error:")."""
    return e.one_line() if e.path is not None else e.problem


def run_job(job: Job) -> dict[str, Any]:
    """Run one input; never raises (except KeyboardInterrupt): failures become rows with an exit code."""
    row: dict[str, Any] = {"input": str(job.path), "status": "ok", "exit_code": EXIT_OK}
    try:
        if job.command == "compress":
            row.update(_compress_one(job.path, job.args, job.report, job.protect))
        else:
            row.update(_check_one(job.path, job.args))
    except KfusdError as e:
        if job.args.debug:
            traceback.print_exc()
        row.update(status="error", exit_code=e.exit_code, message=_error_text(e))
    except MemoryError:
        if job.args.debug:
            traceback.print_exc()
        row.update(status="error", exit_code=EXIT_BAD_INPUT, message=f"{job.path}: {OUT_OF_MEMORY}")
    except OSError as e:  # the environment's fault (disk full, a file-size limit, a read-only folder): exit 2
        if job.args.debug:
            traceback.print_exc()
        row.update(status="error", exit_code=EXIT_BAD_INPUT, message=environment_error(job.path, e))
    except Exception as e:  # a bug: one line, traceback under --debug
        if job.args.debug:
            traceback.print_exc()
        row.update(
            status="error",
            exit_code=EXIT_INTERNAL,
            message=f"{job.path}: internal error: {type(e).__name__}: {_one_line(e)} (rerun with --debug)",
        )
    return row


def _sig(x: float | None) -> float | None:
    """``x`` to 6 significant digits (no 0.0009514580000000001 in JSON)."""
    return None if x is None else float(f"{x:.6g}")


def _worker_failed(job: Job, e: BaseException) -> dict[str, Any]:
    """The row of an input whose worker process failed outside :func:`run_job` (e.g. it crashed)."""
    problem = "the worker process died" if isinstance(e, BrokenProcessPool) else f"{type(e).__name__}: {_one_line(e)}"
    return {
        "input": str(job.path),
        "status": "error",
        "exit_code": EXIT_INTERNAL,
        "message": f"{job.path}: internal error: {problem} (rerun with --jobs 1 --debug)",
    }


def _compress_one(
    path: Path, args: argparse.Namespace, report_path: Path | None = None, protect: tuple[Use, ...] = ()
) -> dict[str, Any]:
    from kfusd.compress import compress_file
    from kfusd.io.atomic import all_or_nothing, write_bytes_atomic
    from kfusd.report import build_report, dumps, max_position_error_m, refresh_files, summary_lines

    settings, config = settings_for(args, path)
    options = options_from(settings)
    if args.in_place and path.suffix.lower() == ".bvh":
        raise UsageError(path, "--in-place cannot rewrite a BVH file: give -o shot.usda (or .usdc/.glb/...)")
    if report_path is not None:
        protect = (*protect, Use(report_path, f"the report of {path}", path))
    built: dict[str, dict[str, Any]] = {}

    def prepare(result: Any) -> None:
        """Build the report before anything is written: one that cannot be made stops the run first."""
        built["report"] = build_report(result, config)
        dumps(built["report"])

    with all_or_nothing():  # the output files and the report stand together, or neither does
        result = compress_file(
            path,
            args.output,
            options,
            in_place=args.in_place,
            dry_run=args.dry_run,
            protect=protect,
            before_save=prepare,
        )
        report = refresh_files(built["report"], result)
        text = dumps(report)
        if report_path is not None:
            write_bytes_atomic(report_path, text.encode("utf-8"))
    if args.report == "-":
        sys.stdout.write(text)
    lines = summary_lines(result, report)
    plots: list[str] = []
    if getattr(args, "plot", None):
        from kfusd.plot import plot_result

        joints = [j.strip() for j in args.plot_joints.split(",") if j.strip()] if args.plot_joints else None
        plots = [str(p) for p in plot_result(result, Path(args.plot), joints)]
        lines.append(f"  plots: {len(plots)} PNG file(s) in {args.plot}")
    if options.method == "paper":
        from kfusd.paper import format_table

        lines += [format_table(c.paper.table) for c in result.clips if c.paper is not None]
    return {
        "output": None if result.output is None or args.dry_run else str(result.output),
        "would_write": str(result.output) if args.dry_run and result.output is not None else None,
        "report": None if report_path is None else str(report_path),
        "keys_before": report["keys_before"],
        "keys_after": report["keys_after"],
        "bytes_before": report["input"]["bytes"],
        "bytes_after": None if report["output"] is None else report["output"]["bytes"],
        "max_error_m": _sig(max_position_error_m(report)),
        "seconds": report["wall_seconds"],
        "config": report["config"],
        "plots": plots,
        "summary": lines,
    }


def _check_one(path: Path, args: argparse.Namespace) -> dict[str, Any]:
    from kfusd.check import check_file

    settings, config = settings_for(args, path)
    options = options_from(settings)
    max_savings = args.max_savings if args.max_savings is not None else float(settings["check_max_savings"])
    if not 0.0 <= max_savings <= 1.0:
        raise UsageError(None, f"--max-savings must be a share of keys in [0, 1], got {max_savings}")
    outcome = check_file(path, options, max_savings=max_savings, against=args.against)
    row: dict[str, Any] = outcome.to_dict()
    row["config"] = None if config is None else str(config)
    if not outcome.passed:
        row.update(status="failed", exit_code=EXIT_CHECK_FAILED, message=f"{path}: FAIL: {outcome.reason}")
    else:
        row["message"] = f"{path}: ok: {outcome.reason}"
    return row


def _run_batch(command: str, args: argparse.Namespace) -> int:
    from kfusd.batch import expand_inputs, plan_compress, run_parallel
    from kfusd.resume import skip_done

    paths = expand_inputs(args.inputs)
    if getattr(args, "output", None) is not None and len(paths) > 1:
        raise UsageError(None, "-o/--output names one file; with several inputs, omit it")
    if getattr(args, "report", None) not in (None, "-") and len(paths) > 1:
        raise UsageError(None, "--report PATH names one file; with several inputs, omit it or use -")
    if args.jobs < 1:
        raise UsageError(None, "--jobs must be at least 1")
    for option, value in (("-o/--output", getattr(args, "output", None)), ("--report", getattr(args, "report", None))):
        if value not in (None, "-") and Path(value).exists() and not Path(value).is_file():
            raise UsageError(value, f"{option} must name a file (it is replaced atomically)")
    if getattr(args, "backup", False) and not getattr(args, "in_place", False):
        raise UsageError(None, "--backup only applies with --in-place")
    if getattr(args, "report", None) == "-" and args.json:
        raise UsageError(None, "--report - and --json both print on stdout; use one")
    if getattr(args, "plot", None):
        from kfusd.plot import require_matplotlib

        require_matplotlib()
    if command == "compress":
        planned, plan = plan_compress(
            paths,
            output=None if args.output is None else Path(args.output),
            report=None if args.report in (None, "-") else Path(args.report),
            in_place=args.in_place,
            backup=args.backup,
            dry_run=args.dry_run,
            report_to_stdout=args.report == "-",
        )
        if args.in_place and args.backup and not args.dry_run:
            for p in paths:
                _take_backup(p)
        jobs = [
            Job(command, p, args, report=rep, protect=tuple(plan.protected(p)))
            for p, (_out, rep) in zip(paths, planned, strict=True)
        ]
    else:
        jobs = [Job(command, p, args) for p in paths]
    show = not (args.quiet or args.debug or args.json)
    started, scheduler, resume = time.monotonic(), getattr(args, "scheduler", None), getattr(args, "resume", False)
    expected = _expected(jobs, args) if scheduler or resume else [None] * len(jobs)
    done = skip_done(expected) if resume else [None] * len(jobs)
    all_jobs, jobs = jobs, [j for j, d in zip(jobs, done, strict=True) if d is None]
    if scheduler and jobs:
        from kfusd.cluster import open_executor, run_on

        todo = [e for e, d in zip(expected, done, strict=True) if d is None]
        with open_executor(scheduler) as executor:
            rows = run_on(executor, run_job, jobs, todo, _worker_failed, command, show)
    elif args.jobs <= 1 or len(jobs) <= 1:
        from kfusd.progress import progress

        rows = [run_job(j) for j in progress(jobs, len(jobs), command, show, describe=lambda j: j.path.name)]
    else:
        rows = run_parallel(run_job, jobs, args.jobs, on_error=_worker_failed, progress_label=command if show else None)
    left = iter(rows)
    rows = [d if d is not None else next(left) for d in done]
    for row in rows:
        summary = row.pop("summary", None)
        if row["status"] == "error":
            print(f"kfusd: error: {row['message']}", file=sys.stderr)
        elif row["status"] == "failed":
            print(row["message"], file=sys.stderr)
        elif not (args.quiet or args.json):
            for line in summary or [row.get("message", "")]:
                print(line, file=sys.stderr)
    if show and command == "compress" and len(all_jobs) > 1:
        from kfusd.cluster import batch_summary

        print(batch_summary(rows, time.monotonic() - started), file=sys.stderr)
    if args.json:
        from kfusd.report import finite

        sys.stdout.write(json.dumps(finite({"command": command, "results": rows}), indent=2, allow_nan=False) + "\n")
    return max((r["exit_code"] for r in rows), default=EXIT_OK)


def _expected(jobs: list[Job], args: argparse.Namespace) -> list[Any]:
    """What each compress job leaves on disk (kfusd.resume.Expected), for --resume and cluster retries."""
    from kfusd.resume import expected_for

    if getattr(args, "scheduler", None) and args.jobs > 1:
        raise UsageError(None, "--jobs and --scheduler exclude each other: the cluster's workers run the files")
    if getattr(args, "resume", False) and getattr(args, "report", None) == "-":
        raise UsageError(None, "--resume reads each output's report file: it cannot be used with --report -")
    out = []
    for j in jobs:
        try:  # a bad config file: None here, and the job reports it
            options = options_from(settings_for(j.args, j.path)[0])
        except KfusdError:
            out.append(None)
            continue
        output = None if args.output is None else Path(args.output)
        out.append(None if args.report == "-" else expected_for(j.path, j.report, options, output, args.in_place))
    return out


def _take_backup(path: Path) -> None:
    """Copy ``path`` to ``path.bak`` (atomically) before an in-place rewrite; for a .gltf, also each external
    buffer (``scene.bin`` -> ``scene.bin.bak``), since the rewrite may replace it. Restore by renaming back."""
    from kfusd.io.atomic import write_bytes_atomic

    if is_regular_file(path):
        for f in buffer_files(path):
            if is_regular_file(f):
                write_bytes_atomic(f.with_name(f.name + ".bak"), f.read_bytes())


def _cmd_compress(args: argparse.Namespace) -> int:
    return _run_batch("compress", args)


def _cmd_check(args: argparse.Namespace) -> int:
    return _run_batch("check", args)


def _cmd_convert(args: argparse.Namespace) -> int:
    from kfusd.convert import convert

    settings, _ = settings_for(args, Path(args.source))
    options = options_from(settings)
    convert(Path(args.source), Path(args.dest), units=options.bvh_units, compress=options if args.compress else None)
    if not args.quiet:
        print(f"{args.source} -> {args.dest}", file=sys.stderr)
    return EXIT_OK


def _cmd_inspect(args: argparse.Namespace) -> int:
    from kfusd.inspect import inspect_file

    status = EXIT_OK
    for f in args.files:
        try:
            sys.stdout.write(inspect_file(Path(f)))
        except KfusdError as e:
            print(f"kfusd: error: {e.one_line()}", file=sys.stderr)
            status = max(status, e.exit_code)
    return status


def _cmd_report(args: argparse.Namespace) -> int:
    from kfusd.report import format_report_file

    sys.stdout.write(format_report_file(Path(args.report_file)))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kfusd", description=DESCRIPTION, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"kfusd {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser(
        "compress",
        help="thin the animation keys of USD, glTF or BVH files",
        description="Thin animation keys. Writes a copy beside each input (shot.usda -> shot.kf.usda, "
        "model.glb -> model.kf.glb) and a JSON report (shot.kf.report.json), never touching the input unless "
        "--in-place. BVH input writes only the report unless -o names a .usda/.usdc/.usdz/.glb/.gltf output.",
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="files, folders (searched recursively) or globs")
    p.add_argument("-o", "--output", help="output path, for one input (default: <stem>.kf.<ext> beside the input)")
    p.add_argument("--in-place", action="store_true", help="replace each input atomically")
    p.add_argument("--backup", action="store_true", help="with --in-place: keep the original as <name>.bak")
    p.add_argument("--dry-run", action="store_true", help="reduce and report what would be done; write nothing")
    p.add_argument("--report", metavar="PATH", help="report path (one input), or - for stdout")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="process N inputs in parallel (default 1)")
    p.add_argument(
        "--scheduler",
        metavar="SPEC",
        help="run the files on a Dask cluster: tcp://HOST:PORT, or local[:N] to start N worker processes "
        "(needs pip install 'kfusd[dask]'; see docs/pipeline.md)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="skip inputs whose output is up to date: newer than the input, its report recording the same options",
    )
    p.add_argument("--json", action="store_true", help="print machine-readable results on stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary on stderr (errors still print)")
    p.add_argument(
        "--plot",
        metavar="DIR",
        help="also draw PNGs into DIR: per animation the error over time, per worst joint its motion graphs before "
        "and after with the kept keys (needs matplotlib: pip install 'kfusd[plot]')",
    )
    p.add_argument(
        "--plot-joints",
        metavar="NAMES",
        help="with --plot: comma-separated joints (default: the 3 with the largest error)",
    )
    _add_reduction_options(p)
    p.set_defaults(func=_cmd_compress)

    p = sub.add_parser(
        "check",
        help="pre-publish check: fail (exit 1) when an asset breaks the policy; writes nothing",
        description="Fail (exit 1, one line per file) when an asset could still shed more than --max-savings of "
        "its keys at the tolerance, or, with --against SOURCE, when its error against SOURCE exceeds "
        "--max-error. Writes nothing.",
    )
    p.add_argument("inputs", nargs="+", metavar="FILE")
    p.add_argument("--max-savings", type=float, metavar="FRACTION", help="allowed sheddable share of keys (0.2)")
    p.add_argument("--against", metavar="SOURCE", help="check the error of FILE (a thinned asset) against SOURCE")
    p.add_argument("--jobs", type=int, default=1, metavar="N")
    p.add_argument("--json", action="store_true", help="print machine-readable results on stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="print only failures")
    p.set_defaults(func=_cmd_check, dry_run=True)
    _add_reduction_options(p)

    p = sub.add_parser(
        "convert",
        help="convert BVH to USD or glTF, USD to glTF, glTF to USD",
        description="Convert an animation between formats by extension (bvh -> usda/usdc/usdz/glb/gltf, "
        "usd -> glb/gltf, glb/gltf -> usda/usdc/usdz), optionally thinning it in the same step.",
    )
    p.add_argument("source")
    p.add_argument("dest")
    p.add_argument("--compress", action="store_true", help="thin the keys too (with the reduction options)")
    p.add_argument("-q", "--quiet", action="store_true")
    _add_reduction_options(p)
    p.set_defaults(func=_cmd_convert)

    p = sub.add_parser("inspect", help="print the animation content of files without changing them")
    p.add_argument("files", nargs="+", metavar="FILE")
    p.set_defaults(func=_cmd_inspect)

    p = sub.add_parser("report", help="print a saved JSON report as tables")
    p.add_argument("report_file", metavar="REPORT.json")
    p.set_defaults(func=_cmd_report)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return args.func(args)
    except KfusdError as e:
        if args.debug:
            traceback.print_exc()
        print(f"kfusd: error: {_error_text(e)}", file=sys.stderr)
        return e.exit_code
    except MemoryError:
        if args.debug:
            traceback.print_exc()
        print(f"kfusd: error: {OUT_OF_MEMORY}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as e:
        if args.debug:
            traceback.print_exc()
        print(f"kfusd: error: {environment_error(None, e)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("kfusd: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a bug: say so in one line, keep the traceback for --debug
        if args.debug:
            traceback.print_exc()
        print(f"kfusd: internal error: {type(e).__name__}: {_one_line(e)} (rerun with --debug)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
