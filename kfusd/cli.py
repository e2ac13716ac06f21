"""The ``kfusd`` command line: a thin layer over :mod:`kfusd.compress`, :mod:`kfusd.check`, :mod:`kfusd.convert`,
:mod:`kfusd.inspect` and :mod:`kfusd.report`.

Exit codes: 0 success; 1 a check failed; 2 bad usage, an unreadable or invalid input, or the machine refusing a
write (disk full, a file-size limit, a read-only folder); 3 an internal error (a bug: please report it with the
output of ``--debug``); 130 interrupted (Ctrl-C); 143 terminated (SIGTERM). Interrupted or terminated, kfusd
removes its temporary files and takes back an output whose report was not written. With several inputs, kfusd
goes on past a failing file and exits with the highest code met.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import secrets
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from kfusd import __version__
from kfusd.batch import (
    Job,
    expand_inputs,
    link_problem,
    plan_compress,
    run_job,
    run_jobs,
    worker_failed,
    worker_init,
)
from kfusd.errors import (  # noqa: F401  (EXIT_* and OUT_OF_MEMORY: also read from here by tests and tools)
    EXIT_BAD_INPUT,
    EXIT_CHECK_FAILED,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_TERMINATED,
    OUT_OF_MEMORY,
    KfusdError,
    Terminated,
    UsageError,
    environment_error,
    error_text,
    numeric_warnings_as_note,
    one_line,
    printable,
    redeliver_stops_raised_in_callbacks,
)
from kfusd.io.atomic import write_bytes_atomic
from kfusd.options import (
    BY_KEY,
    DEFAULTS,
    METHODS,
    OPTIONS,
    CompressOptions,
    Option,
    build_options,
    conflicts,
    dest,
    parse_value,
)
from kfusd.paths import buffer_files, default_output_for, is_regular_file, release_claims
from kfusd.progress import progress
from kfusd.report import finite, format_report, format_report_file
from kfusd.resume import expected_for, skip_done

DESCRIPTION = """\
kfusd thins the keys of skeletal and morph animation in USD (SkelAnimation), glTF 2.0 and BVH files while
keeping the motion: by default it keeps the fewest keys for which every joint (and points around it) stays
within --max-error of the original in world space, measured with the format's own interpolation at every
original sample time.
"""

EPILOG = """\
exit codes: 0 success, 1 a check failed, 2 bad usage, an unreadable/invalid input or a failed write (disk full,
file-size limit, read-only folder), 3 internal error, 130 interrupted, 143 terminated (SIGTERM).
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

BUILTIN_SETTINGS: dict[str, Any] = dict(DEFAULTS)
"""The built-in defaults of the reduction options, by config key (from :data:`kfusd.options.OPTIONS`)."""


def _argument_type(option: Option) -> Any:
    """An argparse ``type`` that parses with the option's own parser (argparse then prints one line)."""

    def parse(text: str) -> Any:
        try:
            return option.parse(text)
        except ValueError as e:
            message = str(e)
            if message.startswith(option.flag):
                message = message[len(option.flag) :].lstrip(": ")
            raise argparse.ArgumentTypeError(message) from None

    parse.__name__ = option.kind
    return parse


def _add_reduction_options(p: argparse.ArgumentParser, command: str) -> None:
    """The options of :data:`kfusd.options.OPTIONS` that ``command`` takes, with their help and defaults."""
    g = p.add_argument_group(
        "reduction (defaults from a config file, else as shown; an option for the other method, or --keep with "
        "a bound, is refused)"
    )
    for o in OPTIONS:
        if command not in o.commands:
            continue
        applies = "" if o.methods == METHODS else f"[--method {o.methods[0]}] "
        text = f"{applies}{o.help} (default: {o.default_text})".replace("%", "%%")
        if o.metavar is None:
            g.add_argument(o.flag, dest=dest(o), action="store_const", const=True, default=None, help=text)
        elif o.key == "method":
            g.add_argument(o.flag, dest=dest(o), choices=METHODS, default=None, help=text)
        else:
            g.add_argument(o.flag, dest=dest(o), metavar=o.metavar, type=_argument_type(o), default=None, help=text)
    g.add_argument("--config", metavar="TOML", help="read defaults from this file instead of searching upward")
    g.add_argument("--no-config", action="store_true", help="ignore config files")


def settings_for(args: argparse.Namespace, path: Path) -> tuple[dict[str, Any], Path | None]:
    """Built-in defaults, overridden by the config file for ``path``, overridden by explicit options; every value
    parsed (internal units) and checked once by its option. ``settings["sources"]`` says where each non-default
    value came from ("option" or the config file). Options given together on the command line that contradict
    each other (:func:`kfusd.options.conflicts`) are refused; config keys for another method are ignored."""
    from kfusd.config import find_config, load_config

    given = {o.key: getattr(args, dest(o)) for o in OPTIONS if getattr(args, dest(o), None) is not None}
    merged: dict[str, Any] = {o.key: None if o.default is None else o.parse(o.default) for o in OPTIONS}
    sources: dict[str, str] = {}
    source = None
    if not args.no_config:
        if args.config:
            table = load_config(Path(args.config))
            found = (Path(args.config), table or {})
        else:
            found = find_config(path)
        if found is not None:
            source, table = found
            method = given.get("method", table.get("method", merged["method"]))
            for key, value in table.items():
                if method in BY_KEY[key].methods:
                    merged[key] = parse_value(key, value, str(source))
                    sources[key] = str(source)
    merged.update(given)
    problem = conflicts(given, merged, sources)
    if problem:
        raise UsageError(None, f"{problem} (see kfusd {args.command} --help)")
    sources.update({key: "option" for key in given})
    merged["sources"] = sources
    return merged, source


def options_from(settings: dict[str, Any]) -> CompressOptions:
    """CompressOptions from the settings of :func:`settings_for`."""
    values = {k: v for k, v in settings.items() if k in BY_KEY}
    return build_options(values, settings.get("sources"))


def _run_batch(command: str, args: argparse.Namespace) -> int:
    """Expand the inputs, plan every path (compress), resolve each input's settings, run the jobs (in worker
    processes with ``--jobs N``) and print their rows."""
    notes: list[str] = []
    paths = expand_inputs(args.inputs, notes)
    if not args.quiet:
        for note in notes:
            print(printable(f"kfusd: note: {note}"), file=sys.stderr)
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
    rows: list[dict[str, Any] | None] = []
    jobs: list[Job] = []
    run = secrets.token_hex(6)
    folders: list[Path] = []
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
    for i, p in enumerate(paths):
        try:
            job = _job_for(command, p, args)
            if command == "compress":
                output, report = planned[i]
                dest = p if args.in_place else (output or default_output_for(p) or p)
                folders.append(dest.parent)
                job = dataclasses.replace(
                    job, output=output, report=report, protect=plan.protected(p, dest.parent), run=run
                )
        except KfusdError as e:
            rows.append({"input": str(p), "status": "error", "exit_code": e.exit_code, "message": error_text(e)})
            continue
        rows.append(None)
        jobs.append(job)
    if command == "compress" and args.in_place and args.backup and not args.dry_run:
        for job in jobs:
            _take_backup(job.path)
    show = not (args.quiet or args.debug or args.json)
    started, scheduler, resume = time.monotonic(), getattr(args, "scheduler", None), getattr(args, "resume", False)
    expected = _expected(jobs, args) if scheduler or resume else [None] * len(jobs)
    skipped = skip_done(expected) if resume else [None] * len(jobs)
    todo = [(j, e) for j, e, s in zip(jobs, expected, skipped, strict=True) if s is None]
    todo_jobs = [j for j, _ in todo]

    def bar(items: Iterable[Job]) -> Iterable[Job]:
        return progress(items, len(todo_jobs), command, show, describe=lambda j: j.path.name)

    try:
        if scheduler and todo_jobs:
            from kfusd.cluster import open_executor, run_on  # optional dependency (kfusd[dask])

            with open_executor(scheduler) as executor:
                done = run_on(executor, run_job, todo_jobs, [e for _, e in todo], worker_failed, command, show)
        elif args.jobs <= 1 or len(todo_jobs) <= 1:
            done = run_jobs(todo_jobs, None, bar)
        else:
            done = _run_in_processes(todo_jobs, min(args.jobs, len(todo_jobs)), bar)
    finally:
        release_claims(folders, run)
    left = iter(done)
    job_rows = iter([s if s is not None else next(left) for s in skipped])
    rows = [r if r is not None else next(job_rows) for r in rows]
    final = [r for r in rows if r is not None]
    status = _print_rows(command, args, final)
    if show and command == "compress" and len(final) > 1:
        from kfusd.cluster import batch_summary

        print(batch_summary(final, time.monotonic() - started), file=sys.stderr)
    return status


def _job_for(command: str, path: Path, args: argparse.Namespace) -> Job:
    """The job of one input with its settings resolved (config file, options), before anything is read."""
    problem = link_problem(path)
    if problem is not None:
        raise UsageError(path, f"is {problem}")
    settings, config = settings_for(args, path)
    options = options_from(settings)
    _refuse_non_finite(options)
    if command == "check":
        max_savings = args.max_savings if args.max_savings is not None else float(settings["check_max_savings"])
        return Job(
            "check",
            path,
            options,
            config=config,
            max_savings=max_savings,
            against=None if args.against is None else Path(args.against),
            debug=args.debug,
        )
    if args.in_place and path.suffix.lower() == ".bvh":
        raise UsageError(path, "--in-place cannot rewrite a BVH file: give -o shot.usda (or .usdc/.glb/...)")
    return Job(
        "compress",
        path,
        options,
        config=config,
        report_to_stdout=args.report == "-",
        in_place=args.in_place,
        dry_run=args.dry_run,
        plot=None if args.plot is None else Path(args.plot),
        plot_joints=tuple(j.strip() for j in args.plot_joints.split(",") if j.strip()) if args.plot_joints else None,
        debug=args.debug,
    )


def _refuse_non_finite(options: CompressOptions) -> None:
    """UsageError for an option that is inf or NaN (``--max-rotation inf``, ``max_weight_error = inf`` in a
    config): refused before anything is read, so that no report can hold a number JSON has no word for."""
    for name, value in options.to_dict().items():
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(None, f"{name} must be a finite number, got {value}")
    if isinstance(options.bvh_units, float) and not math.isfinite(options.bvh_units):
        raise UsageError(None, f"bvh_units must be a finite number, got {options.bvh_units}")


def _run_in_processes(jobs: list[Job], workers: int, bar: Callable[[Iterable[Job]], Iterable[Job]]) -> list[dict]:
    """:func:`run_jobs` in a ProcessPoolExecutor whose workers ignore SIGINT and clean up on SIGTERM; on Ctrl-C
    or SIGTERM the parent cancels what has not started and terminates the workers (each removes its temporary
    files and takes back a half-written output), then the interrupt propagates."""
    from concurrent.futures import ProcessPoolExecutor  # multiprocessing: imported for --jobs N only

    pool = ProcessPoolExecutor(max_workers=workers, initializer=worker_init)
    try:
        rows = run_jobs(jobs, pool, bar)
    except BaseException:
        # the pool's own processes (no public accessor; taken before shutdown clears them): SIGTERM makes each
        # unwind its job (temporaries removed, a half-committed output taken back) and exit
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            with contextlib.suppress(Exception):
                proc.terminate()
        for proc in procs:
            with contextlib.suppress(Exception):
                proc.join(30)
        raise
    pool.shutdown(wait=True)
    return rows


def _print_rows(command: str, args: argparse.Namespace, rows: list[dict[str, Any]]) -> int:
    """Errors, failures and summaries on stderr (each one line, control characters escaped); ``--json`` rows or
    ``--report -`` JSON on stdout; returns the highest exit code."""
    for row in rows:
        summary = row.pop("summary", None)
        report_json = row.pop("report_json", None)
        if report_json is not None:
            sys.stdout.write(report_json)
        if row["status"] == "error":
            print(f"kfusd: error: {printable(row['message'])}", file=sys.stderr)
        elif row["status"] == "failed":
            print(printable(row["message"]), file=sys.stderr)
        elif not (args.quiet or args.json):
            for line in summary or [row.get("message", "")]:
                print(printable(line), file=sys.stderr)
    if args.json:
        sys.stdout.write(json.dumps(finite({"command": command, "results": rows}), indent=2, allow_nan=False) + "\n")
    return max((r["exit_code"] for r in rows), default=EXIT_OK)


def _expected(jobs: list[Job], args: argparse.Namespace) -> list[Any]:
    """What each compress job leaves on disk (kfusd.resume.Expected), for --resume and cluster retries."""
    if getattr(args, "scheduler", None) and args.jobs > 1:
        raise UsageError(None, "--jobs and --scheduler exclude each other: the cluster's workers run the files")
    if getattr(args, "resume", False) and getattr(args, "report", None) == "-":
        raise UsageError(None, "--resume reads each output's report file: it cannot be used with --report -")
    if getattr(args, "report", None) == "-" or args.dry_run:
        return [None] * len(jobs)
    return [expected_for(j.path, j.report, j.options, j.output, j.in_place) for j in jobs]


def _lines(text: str) -> str:
    """Multi-line text for a terminal: each line made printable (:func:`kfusd.errors.printable`), the line breaks
    kept (a name with a newline in it cannot start a line of its own)."""
    return "\n".join(printable(line) for line in text.split("\n"))


def _printable_strings(value: Any) -> Any:
    """``value`` (parsed JSON) with every string made :func:`~kfusd.errors.printable`."""
    if isinstance(value, str):
        return printable(value)
    if isinstance(value, list):
        return [_printable_strings(v) for v in value]
    if isinstance(value, dict):
        return {k: _printable_strings(v) for k, v in value.items()}
    return value


def _take_backup(path: Path) -> None:
    """Copy ``path`` to ``path.bak`` (atomically) before an in-place rewrite; for a .gltf, also each external
    buffer (``scene.bin`` -> ``scene.bin.bak``), since the rewrite may replace it. Restore by renaming back."""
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
    notes = convert(
        Path(args.source), Path(args.dest), units=options.bvh_units, compress=options if args.compress else None
    )
    if not args.quiet:  # what was written, then the notes (units guessed, keys thinned, ...), as compress prints
        summary, *rest = notes or [""]
        print(printable(f"{args.source} -> {args.dest}: {summary}"), file=sys.stderr)
        for note in rest:
            print(printable(f"  note: {note}"), file=sys.stderr)
    return EXIT_OK


def _cmd_inspect(args: argparse.Namespace) -> int:
    from kfusd.inspect import inspect_file

    status = EXIT_OK
    for f in args.files:
        try:
            sys.stdout.write(_lines(inspect_file(Path(f))))
        except KfusdError as e:
            print(f"kfusd: error: {e.one_line()}", file=sys.stderr)
            status = max(status, e.exit_code)
    return status


def _cmd_report(args: argparse.Namespace) -> int:
    path = Path(args.report_file)
    text = format_report_file(path)  # refuses what is not a readable report
    data = json.loads(path.read_text(encoding="utf-8"))
    safe = _printable_strings(data)
    if safe != data:  # names in the report that would forge or hide terminal lines: format them escaped
        text = format_report(safe)
    sys.stdout.write(text)
    return EXIT_OK


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``kfusd compress: error: ... (see kfusd compress --help)``, exit 2, no
    usage block (subcommand parsers are of this class too)."""

    def error(self, message: str) -> NoReturn:
        message = " ".join(message.split())
        self.exit(EXIT_BAD_INPUT, f"kfusd: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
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
    _add_reduction_options(p, "compress")
    p.set_defaults(func=_cmd_compress)

    p = sub.add_parser(
        "check",
        help="pre-publish check: fail (exit 1) when an asset breaks the policy; writes nothing",
        description="Fail (exit 1, one line per file) when an asset could still shed more than --max-savings of "
        "its keys at the tolerance, or, with --against SOURCE, when its error against SOURCE exceeds "
        "--max-error. Writes nothing.",
    )
    p.add_argument("inputs", nargs="+", metavar="FILE")
    p.add_argument("--against", metavar="SOURCE", help="check the error of FILE (a thinned asset) against SOURCE")
    p.add_argument("--jobs", type=int, default=1, metavar="N")
    p.add_argument("--json", action="store_true", help="print machine-readable results on stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="print only failures")
    p.set_defaults(func=_cmd_check, dry_run=True)
    _add_reduction_options(p, "check")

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
    _add_reduction_options(p, "convert")
    p.set_defaults(func=_cmd_convert)

    p = sub.add_parser("inspect", help="print the animation content of files without changing them")
    p.add_argument("files", nargs="+", metavar="FILE")
    p.set_defaults(func=_cmd_inspect)

    p = sub.add_parser("report", help="print a saved JSON report as tables")
    p.add_argument("report_file", metavar="REPORT.json")
    p.set_defaults(func=_cmd_report)
    return parser


def _sigterm(signum: int, frame: object) -> None:
    raise Terminated()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` (default: this process's, ``sys.argv[1:]``); return the exit code.

    ``argv`` None means the command is the process's own (``kfusd ...``, ``python -m kfusd ...``), which ends when
    this returns: see :func:`_starting_process` and :func:`_ending_process`."""
    if argv is None:
        _starting_process()
    code = _main(argv)
    if argv is None:
        _ending_process()
    return code


GC_YOUNG_THRESHOLD = 10_000
"""Allocations between two collections of the youngest generation in a ``kfusd`` process (Python's default 700)."""


def _starting_process() -> None:
    """Process-wide settings of a ``kfusd`` process, made before any work (only for the process's own command, as
    :func:`_ending_process`; a library caller's process keeps Python's and glibc's defaults):

    - Collect the youngest generation every :data:`GC_YOUNG_THRESHOLD` allocations instead of 700: importing
      numba and starting its CPU target allocates ~120,000 long-lived objects, which the default thresholds walk
      again and again (garbage collection 0.15 -> 0.09 s CPU on the 4,511 x 31 USD shot, peak memory unchanged).
      The older generations keep their thresholds.
    - One glibc malloc arena for every thread (:func:`kfusd.threads.one_malloc_arena`: what worker threads free stays
      usable by the main thread; about 80 MiB less peak on the 20k-frame glb), set before any thread starts."""
    import gc

    from kfusd.threads import one_malloc_arena

    _, older, oldest = gc.get_threshold()
    gc.set_threshold(GC_YOUNG_THRESHOLD, older, oldest)
    one_malloc_arena()


def _ending_process() -> None:
    """Spare the exiting process the garbage collector's last passes (``gc.freeze``: the objects alive now are
    never examined again). A process that has loaded numba and run its kernels holds ~125,000 tracked objects
    (its type registries, LLVM handles); the interpreter's shutdown collections over them cost 0.2-0.28 s CPU of
    a 2.4 s USD shot (``bench/usd_long_shot.py``), against 0.03 s frozen. Every file is written and closed by
    now, and atexit handlers (temporary folders) still run. Not done for an in-process ``main(argv)`` (tests,
    tools), whose caller lives on."""
    import gc

    gc.freeze()


def _main(argv: Sequence[str] | None) -> int:
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _sigterm)  # unwind like Ctrl-C: temporaries removed, no partial output
        redeliver_stops_raised_in_callbacks()  # a stop raised while numba compiles is handled after, not printed
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    try:
        with numeric_warnings_as_note() as notes:  # numpy's RuntimeWarnings: one clean note, no source paths
            code = args.func(args)
        for note in notes:
            print(f"kfusd: note: {note}", file=sys.stderr)
        return code
    except KfusdError as e:
        if args.debug:
            traceback.print_exc()
        print(f"kfusd: error: {error_text(e)}", file=sys.stderr)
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
        print("kfusd: interrupted (temporary files removed; no partial output)", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Terminated:
        print("kfusd: terminated by SIGTERM (temporary files removed; no partial output)", file=sys.stderr)
        return EXIT_TERMINATED
    except Exception as e:  # a bug: say so in one line, keep the traceback for --debug
        if args.debug:
            traceback.print_exc()
        print(f"kfusd: internal error: {type(e).__name__}: {one_line(str(e))} (rerun with --debug)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
