"""Is an input's output already done? ``--resume`` skips such inputs, and a task retried after its worker died
returns the finished result instead of writing the same files a second time.

Evidence: the sidecar report. kfusd writes it beside the output with :func:`kfusd.io.atomic.write_bytes_atomic`
*after* the output files, so a report on disk means the output it names was complete. The report holds
everything the outcome depends on besides the input's bytes: the full options (``options``; the provenance in the
animation file, glTF ``extras.kfusd`` / USD ``customData["kfusd"]``, holds only the error spent, not the method,
virtual distance, budget or refit), the kfusd version, and the sizes of the input and of every file written.
Reading it is one small JSON file per input, where reading the output's provenance would mean opening every
output (a USD stage, a glTF document) on the client.

An output is **up to date** (:func:`up_to_date`) when its report

- is a kfusd report of this report version, written by this kfusd version, with the same ``options`` as the
  run's (the options after config files and command line, as recorded by :func:`options_record`; what the
  report adds there from the result, the bounds each animation resolved to, is not compared);
- records the input's current size, and names output files that all exist with the sizes it records
  (the expected output, where ``-o`` or ``--in-place`` fixes it);
- is not older than any output file, and (unless the output is the input, ``--in-place``) every output file is
  newer than every input file (the input, and a ``.gltf``'s external buffers).

Anything else (no report, another report version, a different option, a file changed since, an unreadable
report) means "not done": the input is processed again, which is always safe since same input and options give
byte-identical output.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kfusd import __version__

Stamp = tuple[int, int, int]
"""``(st_ino, st_size, st_mtime_ns)`` of a file: a rewrite by atomic rename changes it."""


@dataclass(frozen=True)
class Expected:
    """What a compress job will leave on disk, as the client plans it."""

    input: Path
    report: Path
    """The sidecar report the job writes."""
    options: dict[str, Any]
    """:func:`options_record` of the job's options."""
    output: Path | None = None
    """The animation file the job writes when ``-o`` or ``--in-place`` fixes it; None: the one the report names
    (kfusd's default ``<stem>.kf.<ext>``)."""
    before: Stamp | None = None
    """:func:`stamp` of the report when the run was planned (None: absent)."""


def options_record(options: Any, input_path: Path, output: Path | None = None) -> dict[str, Any]:
    """The ``options`` block a report of ``input_path`` compressed with ``options`` (a CompressOptions) into
    ``output`` (None: the input's default output) holds, as JSON would read it back (see
    :func:`kfusd.report.build_report`; the options as the run resolves them for its output, e.g. ``refit``)."""
    if output is None:
        from kfusd.paths import default_output_for

        output = default_output_for(input_path) or input_path
    for_output = getattr(options, "for_output", None)
    if callable(for_output):
        options = for_output(output.suffix.lower() in (".glb", ".gltf"))
    record = options.to_dict()
    if input_path.suffix.lower() == ".bvh":
        record["bvh_units"] = options.bvh_units
    return json.loads(json.dumps(record))


def default_report(input_path: Path, output: Path | None, in_place: bool) -> Path:
    """The report path of a compress run without ``--report``: ``<output stem>.report.json`` beside the output
    (``shot.kf.report.json`` for kfusd's default ``shot.kf.usda``, ``shot.report.json`` in place), or
    ``<input stem>.kf.report.json`` for a run that writes no animation file."""
    if in_place:
        return input_path.with_name(f"{input_path.stem}.report.json")
    if output is not None:
        out = Path(output)
        return out.with_name(f"{out.stem}.report.json")
    return input_path.with_name(f"{input_path.stem}.kf.report.json")


def stamp(path: Path) -> Stamp | None:
    """``(inode, size, mtime_ns)`` of ``path``; None when it does not exist or cannot be read."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)


def read_report(path: Path) -> dict[str, Any] | None:
    """The JSON object at ``path``; None when absent, unreadable or not an object."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return data if isinstance(data, dict) else None


def _input_files(path: Path) -> list[Path]:
    from kfusd.report import _input_files as files_of

    return files_of(path)


def up_to_date(expected: Expected) -> dict[str, Any] | None:
    """The report of ``expected.input`` when its output is up to date for ``expected.options`` (see the module
    docstring for the rules); None when the input must be processed."""
    from kfusd.report import REPORT_VERSION

    report = read_report(expected.report)
    try:
        if report is None or report.get("report_version") != REPORT_VERSION:
            return None
        if report["tool"]["version"] != __version__ or not _same_options(report["options"], expected.options):
            return None
        out = report["output"]
        in_place = out is not None and _same_file(Path(out["path"]), expected.input)
        inputs = _input_files(expected.input)
        if not in_place and os.stat(inputs[0]).st_size != report["input"]["files"][0]["bytes"]:
            return None
        newest_input = max(os.stat(f).st_mtime_ns for f in inputs if f.exists())
        report_mtime = os.stat(expected.report).st_mtime_ns
        if out is None:  # a run that wrote only its report (a BVH input, before kfusd wrote .kf.usda for it)
            if expected.output is not None or expected.input.suffix.lower() != ".bvh":
                return None
            return report if report_mtime > newest_input else None
        if not out["written"]:
            return None
        if expected.output is not None and not _same_file(Path(out["path"]), expected.output):
            return None
        for f in out["files"]:
            st = os.stat(f["path"])
            if st.st_size != f["bytes"] or st.st_mtime_ns > report_mtime:
                return None
            if not in_place and not st.st_mtime_ns > newest_input:
                return None
    except (OSError, KeyError, TypeError, IndexError, ValueError):
        return None
    return report


def _same_options(recorded: dict[str, Any], expected: dict[str, Any]) -> bool:
    """Every option of ``expected`` recorded with the same value. What the report adds from the result (the
    bounds each animation resolved to, ``bounds``) follows from the options and the input, which are checked."""
    return all(k in recorded and recorded[k] == v for k, v in expected.items())


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return False


def row_from_report(expected: Expected, report: dict[str, Any], status: str = "ok") -> dict[str, Any]:
    """The batch row of an input whose output is up to date: the fields a compress row has, read from its
    report (so a retried or resumed input gives the row the first run gave), with ``status`` "ok" (a retried
    task that found its own finished files) or "skipped" (``--resume``)."""
    from kfusd.report import max_position_error_m

    out = report["output"]
    summary = report.get("summary") or {}
    worst = summary.get("max_position_error_mm")
    where = f"{out['path']}" if out is not None else "(no animation file written)"
    line = f"{expected.input} -> {where}: keys {report['keys_before']} -> {report['keys_after']}" + (
        f", max position error {worst:.3g} mm" if worst is not None else ""
    )
    row: dict[str, Any] = {
        "input": str(expected.input),
        "status": status,
        "exit_code": 0,
        "output": None if out is None else out["path"],
        "would_write": None,
        "report": str(expected.report),
        "keys_before": report["keys_before"],
        "keys_after": report["keys_after"],
        "bytes_before": report["input"]["bytes"],
        "bytes_after": None if out is None else out["bytes"],
        "max_error_m": max_position_error_m(report),
        "seconds": report["wall_seconds"],
        "config": report.get("config"),
        "plots": [],
    }
    if status == "skipped":
        row["message"] = f"{expected.input}: skipped: up to date ({expected.report})"
        row["summary"] = [f"{line} (skipped: up to date)"]
    else:
        row["summary"] = [line]
    return row


def expected_for(
    input_path: Path, report: Path | None, options: Any, output: Path | None = None, in_place: bool = False
) -> Expected:
    """The :class:`Expected` of one compress job, stamped now. ``report``: the job's report path (None: kfusd's
    default, :func:`default_report`); ``options``: its CompressOptions, as its worker will use them;
    ``output``: ``-o``, if given."""
    report = report if report is not None else default_report(input_path, output, in_place)
    fixed = output if output is not None else (input_path if in_place else None)
    return Expected(input_path, report, options_record(options, input_path, fixed), fixed, stamp(report))


def skip_done(expected: list[Expected | None]) -> list[dict[str, Any] | None]:
    """``--resume``: per job, its "skipped" row when its output is up to date, else None (to be processed)."""
    rows: list[dict[str, Any] | None] = []
    for exp in expected:
        report = None if exp is None else up_to_date(exp)
        rows.append(None if report is None or exp is None else row_from_report(exp, report, "skipped"))
    return rows
