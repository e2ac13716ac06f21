"""The Python API: what a publish tool or script calls instead of the CLI.

    import kfusd
    report = kfusd.compress_asset("shot.usda", output="shot.kf.usda", max_error="1mm")
    print(report.keys_before, report.keys_after, report.max_error_m)

The compress functions return a :class:`Report` (the same content as the JSON sidecar), :func:`check_asset`
returns the verdict of ``kfusd check``; all raise :class:`kfusd.errors.KfusdError` subclasses on bad input
(``InputError``) or bad options (``UsageError``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kfusd.check import CheckOutcome, check_file
from kfusd.compress import CompressResult, compress_document, compress_file
from kfusd.errors import UsageError
from kfusd.options import DEFAULT_MAX_SAVINGS, OPTIONS, CompressOptions, build_options, conflicts, parse_value
from kfusd.paths import Use, default_output_for, default_report_for


@dataclass(frozen=True)
class Report:
    """The outcome of one compress run. ``data`` is the JSON report (schemas/report.schema.json)."""

    data: dict[str, Any]
    result: CompressResult

    @property
    def keys_before(self) -> int:
        return int(self.data["keys_before"])

    @property
    def keys_after(self) -> int:
        return int(self.data["keys_after"])

    @property
    def max_error_m(self) -> float | None:
        """Largest verified world-space position error over all animations, metres (None: nothing measured)."""
        from kfusd.report import max_position_error_m

        return max_position_error_m(self.data)

    @property
    def output(self) -> Path | None:
        return self.result.output

    def to_json(self) -> str:
        """The report as JSON text (never ``Infinity`` or ``NaN``: non-finite numbers are null)."""
        from kfusd.report import dumps

        return dumps(self.data)


API_KEYS = tuple(o.key for o in OPTIONS if "compress" in o.commands)
"""The keyword arguments of :func:`make_options` (the config keys of :data:`kfusd.options.OPTIONS`)."""


def make_options(**values: Any) -> CompressOptions:
    """CompressOptions from user-style values, keyed like config files (see :data:`kfusd.options.OPTIONS`):
    ``method``, ``max_error``, ``virtual_distance``, ``max_rotation``, ``max_weight_error``, ``keep``,
    ``threshold``, ``refit``, ``units``. Lengths as ``"1mm"``, ``"0.5cm"``, ``"0.002m"`` or relative
    ``"0.05%"`` of the skeleton's size; in Python a number for a length is metres (``max_error=0.002``). None
    means the default. Contradictory values (``method="paper", max_error="1mm"``) raise UsageError like the CLI.
    """
    given: dict[str, Any] = {}
    for key, raw in values.items():
        if key not in API_KEYS:
            raise UsageError(None, f"unknown option {key!r}; known: {', '.join(API_KEYS)}")
        if raw is None:
            continue
        if key in ("max_error", "virtual_distance") and isinstance(raw, (int, float)) and not isinstance(raw, bool):
            raw = f"{float(raw)!r}m"
        given[key] = parse_value(key, raw)
    problem = conflicts(given)
    if problem:
        raise UsageError(None, problem)
    return build_options(given, {key: "option" for key in given})


def _default_report(output: str | Path) -> Path:
    """The sidecar of an in-memory document written to ``output``: ``<output stem>.report.json`` beside it."""
    return default_report_for(Path(output), Path(output))


def _report_path(report: str | Path | bool | None, default: Path | None) -> Path | None:
    """Where the sidecar goes: ``report`` None or True beside the output (``default``), a path there, False none."""
    if report is False:
        return None
    return default if report in (None, True) else Path(report)  # type: ignore[arg-type]


def _compress_and_report(
    run: Callable[..., CompressResult],
    report_path: Path | None,
    protect: tuple[Use, ...] = (),
    source: Path | None = None,
) -> Report:
    """``run(protect=..., before_save=...)`` and the sidecar report, written together or not at all (as the CLI
    does, :func:`kfusd.batch._compress_one`): the report is built before anything is written, so one that cannot
    be made stops the run first, and a report that cannot be written takes the output back. ``source``: the
    input file ``run`` reads, if any: its gzip size is measured while the reduction runs
    (:class:`kfusd.report.InputGzip`)."""
    from kfusd.io.atomic import all_or_nothing, write_bytes_atomic
    from kfusd.report import InputGzip, build_report, dumps, refresh_files

    built: dict[str, dict[str, Any]] = {}
    input_gzip = None if source is None else InputGzip(source)

    def prepare(result: CompressResult) -> None:
        built["report"] = build_report(result, input_gzip=input_gzip)
        dumps(built["report"])

    if report_path is not None:
        protect = (*protect, Use(report_path, "the report", report_path))
    with all_or_nothing(), input_gzip or contextlib.nullcontext():
        result = run(protect=protect, before_save=prepare)
        data = refresh_files(built["report"], result) if "report" in built else build_report(result)
        text = dumps(data)
        if report_path is not None:
            write_bytes_atomic(report_path, text.encode("utf-8"))
    return Report(data, result)


def compress(
    path: str | Path,
    output: str | Path | None = None,
    *,
    in_place: bool = False,
    dry_run: bool = False,
    report: str | Path | bool | None = None,
    **options: Any,
) -> Report:
    """Thin the animation of a USD, glTF or BVH file, like ``kfusd compress``.

    ``output`` defaults to ``<stem>.kf.<ext>`` beside the input (BVH: ``<stem>.kf.usda``); ``report`` None writes
    the sidecar beside the output, a path writes it there, False writes none. Every path written is planned first,
    as on the command line: an output or report that would replace the input, one of its buffers or layers, or
    each other, is refused (UsageError) before anything is read. ``options`` are those of :func:`make_options`.
    """
    from kfusd.batch import plan_compress

    opts = make_options(**options)
    path = Path(path)
    wanted = None if report in (None, True, False) else Path(report)  # type: ignore[arg-type]
    planned, plan = plan_compress(
        [path],
        output=None if output is None else Path(output),
        report=wanted,
        in_place=in_place,
        backup=False,
        dry_run=dry_run,
        report_to_stdout=report is False,
    )
    _, report_path = planned[0]
    dest = path if in_place else (Path(output) if output is not None else default_output_for(path) or path)
    return _compress_and_report(
        lambda **kw: compress_file(path, output, opts, in_place=in_place, dry_run=dry_run, **kw),
        None if dry_run else report_path,
        tuple(plan.protected(path, dest.parent)),
        source=path,
    )


def compress_stage(
    stage: Any, output: str | Path, *, report: str | Path | bool | None = None, **options: Any
) -> Report:
    """Thin the SkelAnimations of an open ``Usd.Stage`` and write the result to ``output``.

    The stage itself is not changed. ``options`` as in :func:`compress`.
    """
    from kfusd.io.usd import UsdDocument

    doc = UsdDocument.from_stage(stage)
    opts = make_options(**options)
    return _compress_and_report(
        lambda **kw: compress_document(doc, output, opts, **kw), _report_path(report, _default_report(output))
    )


def compress_gltf(gltf: Any, output: str | Path, *, report: str | Path | bool | None = None, **options: Any) -> Report:
    """Thin the animations of a loaded ``pygltflib.GLTF2`` (as returned by ``GLTF2().load(path)``) and write the
    result to ``output`` (.glb or .gltf). The object itself is not changed. ``options`` as in :func:`compress`.
    """
    from kfusd.io.gltf import GltfDocument

    doc = GltfDocument.from_pygltflib(gltf)
    opts = make_options(**options)
    return _compress_and_report(
        lambda **kw: compress_document(doc, output, opts, **kw), _report_path(report, _default_report(output))
    )


def check_asset(
    path: str | Path, *, against: str | Path | None = None, max_savings: float = DEFAULT_MAX_SAVINGS, **options: Any
) -> CheckOutcome:
    """The pre-publish policy of ``kfusd check`` on one file; writes nothing.

    Fails (``passed`` False, ``reason`` one line) when reducing at the tolerance would shed more than
    ``max_savings`` (share of keys, default 0.20) of the keys, or, with ``against=SOURCE``, when the file's
    world-space error against SOURCE exceeds ``max_error``. ``options`` as in :func:`compress`.
    """
    if not 0.0 <= max_savings <= 1.0:
        raise UsageError(None, f"max_savings must be a share of keys in [0, 1], got {max_savings}")
    return check_file(path, make_options(**options), max_savings=max_savings, against=against)
