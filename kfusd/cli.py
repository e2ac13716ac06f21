"""The ``kfusd`` command line: a thin layer over :mod:`kfusd.compress`, :mod:`kfusd.convert` and friends.

Exit codes: 0 success; 1 a check failed; 2 bad usage, or an unreadable or invalid input; 3 an internal error
(a bug: please report it with the output of ``--debug``); 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from kfusd import __version__
from kfusd.errors import KfusdError, UsageError

EXIT_OK, EXIT_CHECK_FAILED, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3

DESCRIPTION = """\
kfusd thins the keys of skeletal and morph animation in USD (SkelAnimation), glTF 2.0 and BVH files while
keeping the motion: by default it keeps the fewest keys for which every joint (and points around it) stays
within --max-error of the original in world space, measured with the format's own interpolation at every
original sample time.
"""

EPILOG = """\
exit codes: 0 success, 1 a check failed, 2 bad usage or an unreadable/invalid input, 3 internal error.
examples:
  kfusd compress shot.usda                     # writes shot.kf.usda and shot.kf.report.json
  kfusd compress model.glb -o web.glb --max-error 0.5mm
  kfusd compress clip.bvh --method paper       # the paper's method; prints its Tables 1-2 style table
  kfusd convert clip.bvh shot.usdc --compress
"""


def _add_reduction_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("reduction")
    g.add_argument(
        "--method",
        choices=("bounded", "paper"),
        default="bounded",
        help="bounded: fewest keys within --max-error (default); paper: Matsuda & Kondo's keyframe extraction",
    )
    g.add_argument(
        "--max-error",
        default="1mm",
        metavar="LENGTH",
        help="max world-space position error of joints and of virtual points around them, e.g. 1mm, 0.5cm, "
        "0.002m (default 1mm)",
    )
    g.add_argument(
        "--max-rotation",
        type=float,
        default=None,
        metavar="DEG",
        help="also cap each joint's local rotation error, degrees (default: no cap)",
    )
    g.add_argument(
        "--max-weight-error",
        type=float,
        default=0.001,
        metavar="W",
        help="max morph/blend-shape weight error (default 0.001)",
    )
    g.add_argument(
        "--keep",
        type=float,
        default=None,
        metavar="FRACTION",
        help="budget mode: keep this share of keys per key-sharing group (e.g. 0.4) and minimize the error",
    )
    g.add_argument(
        "--threshold",
        type=float,
        default=0.13,
        help="paper method: ISD refinement threshold (default 0.13, the paper's)",
    )
    g.add_argument(
        "--virtual-distance",
        default="10cm",
        metavar="LENGTH",
        help="distance of the virtual points around each joint (default 10cm)",
    )
    g.add_argument(
        "--units",
        default="auto",
        metavar="M_PER_UNIT",
        help="BVH only: metres per file unit, or 'auto' to guess from the skeleton height (default auto)",
    )


def _options(args: argparse.Namespace):  # -> CompressOptions
    from kfusd.compress import CompressOptions
    from kfusd.units import parse_length

    try:
        max_error = parse_length(args.max_error)
        virtual = parse_length(args.virtual_distance)
        units: float | str = "auto" if args.units == "auto" else float(args.units)
    except ValueError as e:
        raise UsageError(None, str(e)) from None
    return CompressOptions(
        method=args.method,
        max_error_m=max_error,
        max_rotation_deg=args.max_rotation,
        max_weight_error=args.max_weight_error,
        keep=args.keep,
        threshold=args.threshold,
        virtual_distance_m=virtual,
        bvh_units=units,
    )


def _cmd_compress(args: argparse.Namespace) -> int:
    from kfusd.compress import compress_file
    from kfusd.report import build_report, default_report_path, dumps, summary_lines, write_report

    options = _options(args)
    if args.output is not None and len(args.inputs) > 1:
        raise UsageError(None, "-o/--output names one file; with several inputs, omit it")
    status = EXIT_OK
    for src in args.inputs:
        result = compress_file(src, args.output, options, in_place=args.in_place, dry_run=args.dry_run)
        report = build_report(result)
        if args.report == "-":
            sys.stdout.write(dumps(report))
        elif not args.dry_run:
            write_report(report, Path(args.report) if args.report else default_report_path(result))
        if not args.quiet:
            for line in summary_lines(result):
                print(line, file=sys.stderr)
            if options.method == "paper":
                from kfusd.paper import format_table

                for c in result.clips:
                    if c.paper is not None:
                        print(format_table(c.paper.table), file=sys.stderr)
    return status


def _cmd_convert(args: argparse.Namespace) -> int:
    from kfusd.convert import convert

    options = _options(args) if args.compress else None
    convert(Path(args.source), Path(args.dest), units=_options(args).bvh_units, compress=options)
    if not args.quiet:
        print(f"{args.source} -> {args.dest}", file=sys.stderr)
    return EXIT_OK


def _cmd_inspect(args: argparse.Namespace) -> int:
    from kfusd.inspect import inspect_file

    for f in args.files:
        sys.stdout.write(inspect_file(Path(f)))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kfusd",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"kfusd {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser(
        "compress",
        help="thin the animation keys of USD, glTF or BVH files",
        description="Thin animation keys. Writes a copy beside the input (shot.usda -> shot.kf.usda, "
        "model.glb -> model.kf.glb) and a JSON report (shot.kf.report.json), never touching the input unless "
        "--in-place. BVH input writes only the report unless -o names a .usda/.usdc/.usdz/.glb/.gltf output.",
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="a .usd/.usda/.usdc/.usdz, .glb/.gltf or .bvh file")
    p.add_argument("-o", "--output", default=None, help="output path (default: <input>.kf.<ext> beside the input)")
    p.add_argument("--in-place", action="store_true", help="replace the input atomically")
    p.add_argument("--dry-run", action="store_true", help="reduce and report, write nothing")
    p.add_argument("--report", default=None, metavar="PATH", help="report path, or - for stdout")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary on stderr")
    _add_reduction_options(p)
    p.set_defaults(func=_cmd_compress)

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
        print(f"kfusd: error: {e.one_line()}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("kfusd: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a bug: say so in one line, keep the traceback for --debug
        if args.debug:
            traceback.print_exc()
        print(f"kfusd: internal error: {type(e).__name__}: {e} (rerun with --debug for details)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
