"""The Python API: what a publish tool or script calls instead of the CLI.

    import kfusd
    report = kfusd.compress("shot.usda", output="shot.kf.usda", max_error="1mm")
    print(report.keys_before, report.keys_after, report.max_error_m)

The compress functions return a :class:`Report` (the same content as the JSON sidecar), :func:`check_asset`
returns the verdict of ``kfusd check``; all raise :class:`kfusd.errors.KfusdError` subclasses on bad input
(``InputError``) or bad options (``UsageError``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kfusd.check import DEFAULT_MAX_SAVINGS, CheckOutcome, check_file
from kfusd.compress import CompressOptions, CompressResult, compress_document, compress_file
from kfusd.errors import UsageError
from kfusd.units import parse_length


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
        return json.dumps(self.data, indent=2) + "\n"


def make_options(
    *,
    method: str = "bounded",
    max_error: str | float = "1mm",
    keep: float | None = None,
    max_rotation: float | None = None,
    max_weight_error: float = 0.001,
    virtual_distance: str | float = "10cm",
    threshold: float = 0.13,
    units: float | str = "auto",
) -> CompressOptions:
    """CompressOptions from user-style values: lengths as "1mm"/"0.5cm"/"0.002m" or metres as numbers."""
    try:
        return CompressOptions(
            method=method,
            max_error_m=parse_length(max_error),
            max_rotation_deg=max_rotation,
            max_weight_error=max_weight_error,
            keep=keep,
            threshold=threshold,
            virtual_distance_m=parse_length(virtual_distance),
            bvh_units=units,
        )
    except ValueError as e:
        raise UsageError(None, str(e)) from None


def _finish(result: CompressResult, report: str | Path | bool | None) -> Report:
    from kfusd.report import build_report, default_report_path, write_report

    data = build_report(result)
    if report is not False:
        write_report(data, default_report_path(result) if report in (None, True) else Path(report))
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

    ``output`` defaults to ``<stem>.kf.<ext>`` beside the input (BVH: none unless given as .usd*/.glb/.gltf);
    ``report`` None writes the sidecar beside the output, a path writes it there, False writes none.
    ``options`` are those of :func:`make_options` (method, max_error, keep, max_rotation, max_weight_error,
    virtual_distance, threshold, units).
    """
    opts = make_options(**options)
    result = compress_file(path, output, opts, in_place=in_place, dry_run=dry_run)
    return _finish(result, False if dry_run else report)


def compress_stage(
    stage: Any, output: str | Path, *, report: str | Path | bool | None = None, **options: Any
) -> Report:
    """Thin the SkelAnimations of an open ``Usd.Stage`` and write the result to ``output``.

    The stage itself is not changed. ``options`` as in :func:`compress`.
    """
    from kfusd.io.usd import UsdDocument

    doc = UsdDocument.from_stage(stage)
    result = compress_document(doc, output, make_options(**options))
    return _finish(result, report)


def compress_gltf(gltf: Any, output: str | Path, *, report: str | Path | bool | None = None, **options: Any) -> Report:
    """Thin the animations of a loaded ``pygltflib.GLTF2`` (as returned by ``GLTF2().load(path)``) and write the
    result to ``output`` (.glb or .gltf). The object itself is not changed. ``options`` as in :func:`compress`.
    """
    from kfusd.io.gltf import GltfDocument

    doc = GltfDocument.from_pygltflib(gltf)
    result = compress_document(doc, output, make_options(**options))
    return _finish(result, report)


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
