"""A batch on a Dask cluster (``kfusd compress LIBRARY/ --scheduler tcp://HOST:8786`` or ``--scheduler local:N``).

The client plans (expands the inputs, checks output collisions, resolves each job's report path) and gathers
the rows; each task is one input, run on a worker by the same :func:`kfusd.cli.run_job` as a local run, which
reads the input and writes the output and report on storage every worker sees under the same paths, with
kfusd's atomic writes. Each worker finds the config file of its input itself, as a local run does.

A worker that dies mid-file (killed, out of memory, a crash in native code) loses its task; the scheduler runs
it again on another worker, up to ``distributed.scheduler.allowed-failures`` times (Dask's default: 3), after
which the input is one error row. Nothing partial is left behind, since every file is written by atomic rename.
A retried task first looks at what the lost attempt left (:func:`run_task`): when the report was rewritten since
the client planned the run and it shows the output complete for the same options (:func:`kfusd.resume.up_to_date`),
the task returns the row from that report and writes nothing, so the output is written once. When the attempt
died before its report was renamed into place, the retry writes the output again: the same bytes, atomically,
since same input and options give byte-identical output.

Dask is an optional dependency (``pip install 'kfusd[dask]'``); without it ``--scheduler`` is a one-line usage
error.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, as_completed
from pathlib import Path
from typing import Any

from kfusd.errors import UsageError
from kfusd.resume import Expected, row_from_report, stamp, up_to_date

NEEDS_DASK = "--scheduler needs dask: pip install 'kfusd[dask]'"

CONNECT_TIMEOUT_S = 30
"""How long the client waits for a ``tcp://`` scheduler to answer, seconds."""

_LOCAL = re.compile(r"^local(?::(\d+))?$")
_ADDRESS = re.compile(r"^[a-z][a-z0-9+.-]*://\S+$")

KILL_ONCE_ENV = "KFUSD_TEST_KILL_WORKER_ONCE"
"""Test hook: ``<input file name>:<marker path>``. The worker that finishes that input while the marker file does
not exist writes the marker (the stamps of the files the attempt wrote, one per line) and kills its own process
before returning the row, as a worker dying mid-task would. Unset in normal use."""


@contextlib.contextmanager
def open_executor(spec: str) -> Iterator[Executor]:
    """A concurrent.futures Executor on the Dask cluster ``spec`` names, closed on exit.

    ``spec``: ``tcp://HOST:PORT`` (or another Dask address, ``tls://...``) connects to a running scheduler;
    ``local`` starts a LocalCluster of one worker process per core, ``local:N`` of N worker processes (one thread
    each, no dashboard, Dask's logs silenced below errors). UsageError (exit 2) when dask is not installed, the
    spec is malformed or the scheduler cannot be reached."""
    local = _LOCAL.match(spec)
    if local is None and not _ADDRESS.match(spec):
        raise UsageError(None, f"--scheduler {spec!r}: give tcp://HOST:PORT, local or local:N")
    try:
        import distributed
    except ImportError:
        raise UsageError(None, NEEDS_DASK) from None
    with contextlib.ExitStack() as stack:
        if local is not None:
            workers = int(local.group(1)) if local.group(1) else (os.cpu_count() or 1)
            if workers < 1:
                raise UsageError(None, "--scheduler local:N needs at least 1 worker")
            cluster = stack.enter_context(
                distributed.LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
            )
            client = stack.enter_context(distributed.Client(cluster))
        else:
            try:
                client = stack.enter_context(distributed.Client(spec, timeout=CONNECT_TIMEOUT_S))
            except (OSError, TimeoutError, ValueError) as e:  # ValueError: an address scheme Dask does not know
                raise UsageError(None, f"--scheduler {spec}: cannot reach the Dask scheduler ({e})") from None
        executor = client.get_executor(pure=False)
        try:
            yield executor
        finally:
            executor.shutdown(wait=False)


def run_task(run: Callable[[Any], dict[str, Any]], job: Any, expected: Expected | None, cwd: str) -> dict[str, Any]:
    """One input on a worker: ``run(job)`` (which never raises), unless a lost earlier attempt of this task
    already finished the output (see the module docstring). ``cwd``: the client's working folder, which relative
    input paths are relative to."""
    if not job.path.is_absolute() and os.path.realpath(os.getcwd()) != os.path.realpath(cwd):
        return {
            "input": str(job.path),
            "status": "error",
            "exit_code": 2,
            "message": f"{job.path}: a relative path, and this worker's working folder is not the client's "
            f"({cwd}): give absolute paths when running on a cluster",
        }
    if expected is not None and stamp(expected.report) != expected.before:
        try:
            report = up_to_date(expected)
        except Exception:  # never let the check cost the file: just do the work
            report = None
        if report is not None:
            return row_from_report(expected, report)
    row = run(job)
    _kill_once_for_tests(job, row)
    return row


def _kill_once_for_tests(job: Any, row: dict[str, Any]) -> None:
    hook = os.environ.get(KILL_ONCE_ENV)
    if not hook:
        return
    name, _, marker = hook.partition(":")
    if job.path.name != name or os.path.exists(marker):
        return
    written = [p for p in (row.get("output"), row.get("report")) if p]
    Path(marker).write_text("".join(f"{p} {stamp(Path(p))}\n" for p in written), encoding="utf-8")
    os._exit(1)  # dies as a killed worker would: no cleanup, no result


def run_on(
    executor: Executor,
    run: Callable[[Any], dict[str, Any]],
    jobs: Sequence[Any],
    expected: Sequence[Expected | None],
    on_error: Callable[[Any, BaseException], dict[str, Any]],
    label: str = "",
    show: bool = True,
) -> list[dict[str, Any]]:
    """Every job through ``executor`` as :func:`run_task`, rows in input order; a task that fails for good (its
    workers died ``allowed-failures`` times, or the cluster went away) is ``on_error(job, exception)``. Draws a
    progress bar as files complete (on a terminal, when ``show``)."""
    from kfusd.progress import ProgressBar

    cwd = os.getcwd()
    pairs = enumerate(zip(jobs, expected, strict=True))
    futures = {executor.submit(run_task, run, job, exp, cwd): i for i, (job, exp) in pairs}
    rows: list[dict[str, Any] | None] = [None] * len(jobs)
    with ProgressBar(len(jobs), label, show) as bar:
        for future in as_completed(futures):
            i = futures[future]
            try:
                rows[i] = future.result()
            except Exception as e:
                rows[i] = on_error(jobs[i], _as_local(e))
            bar.update()
    return [r for r in rows if r is not None]


def _as_local(e: BaseException) -> BaseException:
    """A task whose workers all died (Dask's KilledWorker, after ``allowed-failures`` retries) as the exception a
    local process pool gives for a dead worker, so that its row reads as in a local run; others unchanged."""
    if type(e).__name__ == "KilledWorker":
        from concurrent.futures.process import BrokenProcessPool

        return BrokenProcessPool(str(e))
    return e


def batch_summary(rows: Sequence[dict[str, Any]], seconds: float) -> str:
    """One line for a whole batch: files by status, keys and bytes before -> after over the files done (or
    skipped as up to date), the worst position error and its file, the wall time."""
    count: dict[str, int] = {}
    for r in rows:
        count[r["status"]] = count.get(r["status"], 0) + 1
    done = [r for r in rows if r["status"] in ("ok", "skipped") and "keys_before" in r]
    keys = f"keys {sum(r['keys_before'] for r in done)} -> {sum(r['keys_after'] for r in done)}"
    before = sum(r.get("bytes_before") or 0 for r in done)
    after = sum(r.get("bytes_after") or 0 for r in done if r.get("bytes_after") is not None)
    measured = [r for r in done if r.get("max_error_m") is not None]
    worst = max(measured, key=lambda r: r["max_error_m"], default=None)
    worst_text = "-" if worst is None else f"{worst['max_error_m'] * 1e3:.3g} mm ({worst['input']})"
    states = ", ".join(f"{n} {s}" for s, n in sorted(count.items()))
    return (
        f"kfusd: {len(rows)} files ({states}), {keys}, bytes {before} -> {after}, worst error {worst_text}, "
        f"{seconds:.1f} s"
    )
