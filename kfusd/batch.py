"""A batch: expanding inputs, planning every path, and running one :class:`Job` per input through any Executor.

The seam (used by the CLI, and by a farm scheduler such as a Dask ``Client.get_executor()``):

- :class:`Job`: one input and everything resolved to run it (options, output, report path, flags); a plain,
  picklable value with no argparse inside.
- :func:`run_job` ``(job) -> row``: runs one job in the current process; never raises (KeyboardInterrupt
  aside): a failure is a row with ``status`` "error" and an ``exit_code``.
- :func:`run_jobs` ``(jobs, executor=None, progress=None) -> rows``: every job's row, in input order; through
  ``executor.submit(run_job, job)`` when an Executor is given, in this process otherwise; an exception out of a
  worker (or a dead worker) becomes that input's error row.

Planning stays in the client, before anything is submitted: :func:`expand_inputs` and :func:`plan_compress`
(which refuses a path written twice or over a read file, see :mod:`kfusd.paths`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import glob
import json
import os
import re
import signal
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kfusd.compress import CompressOptions, compress_file, refuse_foreign_bin
from kfusd.errors import (
    EXIT_BAD_INPUT,
    EXIT_CHECK_FAILED,
    EXIT_INTERNAL,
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
from kfusd.io import SUPPORTED_SUFFIXES
from kfusd.io.atomic import all_or_nothing, write_bytes_atomic
from kfusd.paths import (
    PathPlan,
    Use,
    buffer_files,
    default_output_for,
    default_report_for,
    gltf_bin_of,
    input_files,
    is_regular_file,
    path_key,
)
from kfusd.report import build_report, dumps, max_position_error_m, refresh_files, summary_lines

OUTPUT_MARK = ".kf."
"""kfusd's default outputs are named ``<stem>.kf.<ext>``; folder expansion skips them so reruns are stable."""

_OUTPUT_NAME = re.compile(r"\.kf\d*\.")
"""``<stem>.kf.<ext>``, and ``<stem>.kf2.<ext>``... (the USD writer's copies of other layers when ``.kf`` is taken)."""


def _is_candidate(f: Path) -> bool:
    """A supported animation file that is not hidden (atomic-write temporaries are) and not a kfusd output."""
    return (
        f.is_file()
        and f.suffix.lower() in SUPPORTED_SUFFIXES
        and not f.name.startswith(".")
        and not _OUTPUT_NAME.search(f.name)
    )


def expand_inputs(items: Iterable[str], notes: list[str] | None = None) -> list[Path]:
    """Files as given; folders searched recursively for supported files (skipping hidden files and kfusd's own
    ``*.kf.*`` outputs); anything with ``*``, ``?`` or ``[`` that is not an existing path expanded as a glob
    (``**`` recursive), keeping the supported files it matches. Order: as given, then sorted within each folder or
    glob; duplicates dropped. Raises UsageError for a pattern or folder that matches no supported file. A
    supported name in a folder that is a symlink loop or a broken link is skipped, with a line in ``notes``."""
    out: list[Path] = []
    seen: set[str] = set()

    def add(p: Path) -> None:
        key = os.path.realpath(p)  # never raises on a symlink loop (Path.resolve does)
        if key not in seen:
            seen.add(key)
            out.append(p)

    for item in items:
        p = Path(item)
        if p.is_dir():
            entries = sorted(f for f in p.rglob("*") if not _hidden_below(f, p))
            found = [f for f in entries if _is_candidate(f)]
            if notes is not None:
                notes += [
                    f"skipped {f}: {link_problem(f)}"
                    for f in entries
                    if f.suffix.lower() in SUPPORTED_SUFFIXES and link_problem(f) is not None
                ]
            if not found:
                raise UsageError(p, "folder holds no USD, glTF or BVH files")
            for f in found:
                add(f)
        elif any(c in item for c in "*?[") and not p.exists():
            found = sorted(
                f
                for f in map(Path, glob.glob(item, recursive=True))
                if f.is_file() and f.suffix.lower() in SUPPORTED_SUFFIXES
            )
            if not found:
                raise UsageError(None, f"no USD, glTF or BVH file matches {item!r}")
            for f in found:
                add(f)
        else:
            add(p)
    return out


def link_problem(path: Path) -> str | None:
    """ "a symlink loop" or "a broken symlink" when ``path`` is a link that leads nowhere, else None."""
    if not path.is_symlink():
        return None
    try:
        os.stat(path)
    except OSError as e:
        return "a symlink loop" if e.errno == errno.ELOOP else "a broken symlink"
    return None


def _hidden_below(f: Path, root: Path) -> bool:
    """True when a folder between ``root`` and ``f`` is hidden (``.git``, ``.venv``...)."""
    return any(part.startswith(".") for part in f.relative_to(root).parts[:-1])


def plan_compress(
    paths: list[Path],
    *,
    output: Path | None,
    report: Path | None,
    in_place: bool,
    backup: bool,
    dry_run: bool,
    report_to_stdout: bool = False,
) -> tuple[list[tuple[Path | None, Path | None]], PathPlan]:
    """Every path a ``compress`` batch reads and writes, before anything is read for reduction or written.

    Returns, per input, ``(output, report)`` as it will be written (``output`` None: the document's default;
    ``report`` None: no report file, with ``--report -`` or ``--dry-run``), and the
    :class:`~kfusd.paths.PathPlan`. Raises UsageError (one line naming both paths) when a written path is a
    read path or another written path, when an output, report or backup path is a folder, or when its folder
    does not exist. ``report`` is the user's ``--report`` path (one input only), None for the defaults (which
    :func:`separate_reports` keeps apart for inputs of one stem in one folder).
    """
    plan = PathPlan()
    planned: list[tuple[Path | None, Path | None]] = []
    for p in paths:
        for f, role in input_files(p):
            plan.read(f, role, p)
        dest = p if in_place else (output if output is not None else default_output_for(p))
        if in_place:
            plan.in_place.update(path_key(f) for f in buffer_files(p))
        no_report = dry_run or report_to_stdout
        planned.append((output, None if no_report else (report or default_report_for(p, dest))))
    if report is None and not (dry_run or report_to_stdout):
        dests = [p if in_place else (output if output is not None else default_output_for(p)) for p in paths]
        reports = [
            r if dest is None else kept_apart_from_other_outputs(r, dest)
            for r, dest in zip(separate_reports(paths, dests), dests, strict=True)
        ]
        planned = [(o, r) for (o, _), r in zip(planned, reports, strict=True)]
    if dry_run:
        return planned, plan
    bins: list[tuple[Path, Path]] = []
    baks: list[Path] = []
    for p, (out, rep) in zip(paths, planned, strict=True):
        dest = p if in_place else (out if out is not None else default_output_for(p))
        if dest is not None:
            plan.write(dest, f"the output of {p}", p, output=True)
            bin_path = gltf_bin_of(dest)
            if bin_path is not None:
                plan.write(bin_path, f"the buffer of the output of {p}", p, output=True)
                bins.append((dest, bin_path))
        if rep is not None:
            plan.write(rep, f"the report of {p}", p)
        if in_place and backup:
            for f in buffer_files(p):
                plan.write(f.with_name(f.name + ".bak"), f"the backup of {f}", p)
                baks.append(f)
    for w in plan.writes:
        _check_writable_place(w.path, w.role)
    plan.check()
    for dest, bin_path in bins:
        refuse_foreign_bin(dest, bin_path)
    for f in baks:  # an earlier backup (the original of an earlier in-place run) or a user's file: never replaced
        if os.path.lexists(bak := f.with_name(f.name + ".bak")):
            raise UsageError(bak, f"exists; --backup never replaces it (move it away to back up {f.name})")
    return planned, plan


def _check_writable_place(path: Path, role: str) -> None:
    """UsageError unless ``path`` is absent or a regular file, in an existing folder."""
    if os.path.lexists(path) and not is_regular_file(path):
        kind = "a folder" if path.is_dir() else "not a regular file"
        raise UsageError(path, f"{role} must be a file path, and this is {kind}")
    if not path.parent.is_dir():
        raise UsageError(path, f"{role} cannot be written: its output folder does not exist")


def separate_reports(paths: list[Path], outputs: list[Path | None]) -> list[Path]:
    """The default report path of each input (given its output), made distinct: inputs in one folder with one
    stem (walk.usda, walk.glb) would write the same ``walk.kf.report.json``; those get
    ``<input name>.kf.report.json`` (walk.glb.kf.report.json) instead."""
    defaults = [default_report_for(p, out) for p, out in zip(paths, outputs, strict=True)]
    count: dict[str, int] = {}
    for r in defaults:
        count[path_key(r)] = count.get(path_key(r), 0) + 1
    return [
        p.with_name(f"{p.name}.kf.report.json") if count[path_key(r)] > 1 else r
        for p, r in zip(paths, defaults, strict=True)
    ]


def kept_apart_from_other_outputs(report: Path, output: Path) -> Path:
    """``report`` (a default report path of ``output``), unless it is already the report of another output that
    still exists beside it: ``-o a.glb`` and later ``-o a.usda`` (or ``walk.kf.glb`` and ``walk.kf.usda``) would
    both write ``a.report.json``, the second silently replacing the first's. Then ``<output name>.report.json``
    (``a.usda.report.json``). Stable across runs: the first output keeps ``a.report.json`` and an output whose
    report was kept apart keeps ``<output name>.report.json``, so ``--resume`` finds each report where it was
    written."""
    apart = output.with_name(f"{output.name}.report.json")
    if apart != report and (_recorded_output(apart) or "").casefold() == output.name.casefold():
        return apart  # kept apart by an earlier run: stays there
    recorded = _recorded_output(report)
    if recorded is None or recorded.casefold() == output.name.casefold():
        return report
    if not is_regular_file(report.parent / recorded):
        return report  # that other output is gone: its report is stale, and replacing it loses nothing
    return apart


MAX_PLANNED_REPORT_BYTES = 64 * 1024 * 1024
"""Largest existing report file the planner reads for the output it names (64 MiB); a larger one is replaced."""


def _recorded_output(report: Path) -> str | None:
    """The file name of the output a kfusd report at ``report`` describes; None when there is no such report (or
    it names no output, or cannot be read)."""
    try:
        if not is_regular_file(report) or report.stat().st_size > MAX_PLANNED_REPORT_BYTES:
            return None
        data = json.loads(report.read_text(encoding="utf-8"))
        out = data.get("output") if isinstance(data, dict) and data.get("tool", {}).get("name") == "kfusd" else None
        path = out.get("path") if isinstance(out, dict) else None
    except (OSError, ValueError, UnicodeDecodeError, RecursionError, AttributeError):
        return None
    return Path(path).name if isinstance(path, str) and path else None


# --------------------------------------------------------------------------------------------- jobs


@dataclass(frozen=True)
class Job:
    """One input of a batch, resolved: everything :func:`run_job` needs, picklable (worker processes, a farm)."""

    command: str
    """"compress" or "check"."""
    path: Path
    options: CompressOptions
    config: Path | None = None
    """The config file whose settings apply (shown in the row and the report), None: none."""
    output: Path | None = None
    """``-o``; None: the document's default output (``<stem>.kf.<ext>``; none for BVH)."""
    report: Path | None = None
    """Where the report goes (planned by :func:`plan_compress`); None: no report file."""
    report_to_stdout: bool = False
    """``--report -``: the row carries the report's JSON text as ``report_json`` for the client to print."""
    in_place: bool = False
    dry_run: bool = False
    plot: Path | None = None
    """``--plot DIR``: also draw PNGs there."""
    plot_joints: tuple[str, ...] | None = None
    max_savings: float = 0.2
    """check: allowed sheddable share of keys."""
    against: Path | None = None
    """check: the source to measure against."""
    debug: bool = False
    """Print tracebacks (on the worker's stderr) as well as the one-line row."""
    protect: tuple[Use, ...] = field(default=())
    """What the rest of the run reads and writes where this input writes: its writers never replace one."""
    run: str | None = None
    """The batch run's id (files the plan could not know up front are claimed under it, see
    :func:`kfusd.paths.claim`); the client removes the claims with :func:`kfusd.paths.release_claims`."""


_IN_JOB = False
"""True while :func:`run_job` runs (a worker's SIGTERM handler unwinds a job, and exits at once between jobs)."""


def run_job(job: Job) -> dict[str, Any]:
    """Run one input; never raises (except KeyboardInterrupt and :class:`~kfusd.errors.Terminated`): failures
    become rows with an exit code.

    A row: ``input``, ``status`` ("ok", "failed": a check failed, "error"), ``exit_code``, ``message`` for
    failures, and the command's fields (see :func:`_compress_one`, :func:`_check_one`)."""
    global _IN_JOB
    _IN_JOB = True
    try:
        with numeric_warnings_as_note() as notes:
            row = _run_job(job)
        if notes:
            row["notes"] = notes
            if "summary" in row:
                row["summary"] += [f"  note: {n}" for n in notes]
        return row
    finally:
        _IN_JOB = False


def _run_job(job: Job) -> dict[str, Any]:
    row: dict[str, Any] = {"input": str(job.path), "status": "ok", "exit_code": EXIT_OK}
    try:
        row.update(_compress_one(job) if job.command == "compress" else _check_one(job))
    except KfusdError as e:
        _debug(job)
        row.update(status="error", exit_code=e.exit_code, message=error_text(e))
    except MemoryError:
        _debug(job)
        row.update(status="error", exit_code=EXIT_BAD_INPUT, message=f"{one_line(str(job.path))}: {OUT_OF_MEMORY}")
    except UnicodeError as e:  # a name no UTF-8 file can hold (a lone surrogate read from JSON "\ud800")
        _debug(job)
        problem = f"holds text that is not valid Unicode ({type(e).__name__}: {e})"
        row.update(status="error", exit_code=EXIT_BAD_INPUT, message=one_line(f"{job.path}: {problem}"))
    except OSError as e:  # the environment's fault (disk full, a file-size limit, a read-only folder): exit 2
        _debug(job)
        row.update(status="error", exit_code=EXIT_BAD_INPUT, message=environment_error(job.path, e))
    except Exception as e:  # a bug: one line, traceback under --debug
        _debug(job)
        row.update(
            status="error",
            exit_code=EXIT_INTERNAL,
            message=one_line(f"{job.path}: internal error: {type(e).__name__}: {e} (rerun with --debug)"),
        )
    return row


def _debug(job: Job) -> None:
    if job.debug:
        traceback.print_exc()


def worker_failed(job: Job, e: BaseException) -> dict[str, Any]:
    """The row of an input whose worker failed outside :func:`run_job` (it died, or the executor failed)."""
    from concurrent.futures.process import BrokenProcessPool  # multiprocessing: not imported by a run without --jobs

    problem = "the worker process died" if isinstance(e, BrokenProcessPool) else f"{type(e).__name__}: {e}"
    return {
        "input": str(job.path),
        "status": "error",
        "exit_code": EXIT_INTERNAL,
        "message": one_line(f"{job.path}: internal error: {problem} (rerun with --jobs 1 --debug)"),
    }


def run_jobs(
    jobs: list[Job],
    executor: Executor | None = None,
    progress: Callable[[Iterable[Job]], Iterable[Job]] | None = None,
) -> list[dict[str, Any]]:
    """Every job's row, in input order.

    ``executor`` None runs the jobs one after the other in this process; any ``concurrent.futures.Executor``
    (a ``ProcessPoolExecutor`` for ``--jobs N``, a Dask ``Client.get_executor()``) gets ``submit(run_job, job)``
    for each job, and an exception raised by a future (a dead worker, a lost task) becomes that input's error
    row (:func:`worker_failed`), so the other rows survive. ``progress`` wraps the iteration over jobs as they
    finish in input order (e.g. a tqdm bar); it must yield the jobs it is given. On KeyboardInterrupt the
    pending futures are cancelled and the interrupt propagates.
    """
    wrap = progress or (lambda items: items)
    if executor is None:
        return [run_job(job) for job in wrap(jobs)]
    futures: dict[int, Future[dict[str, Any]]] = {}
    try:
        with blocked_stop_signals():  # a ProcessPoolExecutor forks its workers in submit()
            for i, job in enumerate(jobs):
                futures[i] = executor.submit(run_job, job)
        rows: list[dict[str, Any]] = []
        index = {id(job): i for i, job in enumerate(jobs)}
        for job in wrap(jobs):
            try:
                rows.append(futures[index[id(job)]].result())
            except Exception as e:
                rows.append(worker_failed(job, e))
        return rows
    except BaseException:
        for f in futures.values():
            f.cancel()
        raise


STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def worker_init() -> None:
    """Initializer of a worker process. A Ctrl-C reaches the whole process group, but only the parent handles it
    (it cancels the batch and terminates the workers): a worker ignores SIGINT, so it prints no traceback of its
    own. SIGTERM (from the parent, or anyone) unwinds the running job like an interrupt (temporary files removed,
    a half-committed output taken back), or ends an idle worker at once. The parent blocks both signals while it
    starts workers (see :func:`blocked_stop_signals`); they are unblocked here, once the handlers are in place."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _worker_sigterm)
    redeliver_stops_raised_in_callbacks()  # SIGTERM while numba compiles a kernel: handled once it returns
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)


def _worker_sigterm(signum: int, frame: object) -> None:
    if _IN_JOB:
        raise Terminated()
    os._exit(EXIT_TERMINATED)


@contextlib.contextmanager
def blocked_stop_signals() -> Iterator[None]:
    """SIGINT and SIGTERM held back in this thread for the block (worker processes forked inside it inherit the
    mask until :func:`worker_init` has set their handlers); pending ones are delivered at its end."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


# --------------------------------------------------------------------------------------------- commands


def _sig(x: float | None) -> float | None:
    """``x`` to 6 significant digits (no 0.0009514580000000001 in JSON)."""
    return None if x is None else float(f"{x:.6g}")


def _compress_one(job: Job) -> dict[str, Any]:
    """Reduce, write the output and the report together (or neither), and summarize: the row's fields."""
    path, options = job.path, job.options
    protect = job.protect
    if job.report is not None:
        protect = (*protect, Use(job.report, f"the report of {path}", path))
    built: dict[str, dict[str, Any]] = {}

    def prepare(result: Any) -> None:
        """Build the report before anything is written: one that cannot be made stops the run first."""
        built["report"] = build_report(result, job.config)
        dumps(built["report"])

    with all_or_nothing():  # the output files and the report stand together, or neither does
        result = compress_file(
            path,
            job.output,
            options,
            in_place=job.in_place,
            dry_run=job.dry_run,
            protect=protect,
            before_save=prepare,
            run=job.run,
        )
        report = refresh_files(built["report"], result)
        text = dumps(report)
        if job.report is not None:
            write_bytes_atomic(job.report, text.encode("utf-8"))
    lines = summary_lines(result, report)
    plots: list[str] = []
    if job.plot is not None:
        from kfusd.plot import plot_result  # matplotlib's seam: only for --plot

        joints = list(job.plot_joints) if job.plot_joints else None
        plots = [str(p) for p in plot_result(result, job.plot, joints)]
        lines.append(f"  plots: {len(plots)} PNG file(s) in {job.plot}")
    if options.method == "paper":
        from kfusd.paper import format_table  # imports scipy: loaded only for the paper method (start-up time)

        for c in result.clips:
            if c.paper is not None:
                table = c.paper.table
                rows = tuple(dataclasses.replace(r, name=printable(r.name)) for r in table.rows)
                lines += format_table(dataclasses.replace(table, rows=rows)).split("\n")
    row: dict[str, Any] = {
        "output": None if result.output is None or job.dry_run else str(result.output),
        "would_write": str(result.output) if job.dry_run and result.output is not None else None,
        "report": None if job.report is None else str(job.report),
        "keys_before": report["keys_before"],
        "keys_after": report["keys_after"],
        "bytes_before": report["input"]["bytes"],
        "bytes_after": None if report["output"] is None else report["output"]["bytes"],
        "max_error_m": _sig(max_position_error_m(report)),
        "seconds": report["wall_seconds"],
        "config": None if job.config is None else str(job.config),
        "plots": plots,
        "summary": [printable(line) for line in lines],
    }
    if job.report_to_stdout:
        row["report_json"] = text
    return row


def _check_one(job: Job) -> dict[str, Any]:
    if not 0.0 <= job.max_savings <= 1.0:
        raise UsageError(None, f"--max-savings must be a share of keys in [0, 1], got {job.max_savings}")
    from kfusd.check import check_file  # the checker and its glTF/USD matching: only for kfusd check

    outcome = check_file(job.path, job.options, max_savings=job.max_savings, against=job.against)
    row: dict[str, Any] = outcome.to_dict()
    row["config"] = None if job.config is None else str(job.config)
    if not outcome.passed:
        row.update(
            status="failed", exit_code=EXIT_CHECK_FAILED, message=one_line(f"{job.path}: FAIL: {outcome.reason}")
        )
    else:
        row["message"] = one_line(f"{job.path}: ok: {outcome.reason}")
    return row
