"""The reduction options, each declared once: its name, command-line flag, config key, unit and parser, default,
help text and the method it applies to (in the manner of glTF-Transform's ``XOptions`` + ``X_DEFAULTS`` and
gltfpack's ``Settings``).

Everything that takes options from a user is built from :data:`OPTIONS`: the CLI's arguments
(:func:`kfusd.cli._add_reduction_options`), config files (:mod:`kfusd.config`), :func:`kfusd.make_options`, and the
options table of ``README.md`` (:func:`markdown_table`; a test keeps the two equal). A value is parsed and checked
by its option's ``parse`` only (one message per problem, naming where the value came from);
:class:`CompressOptions` checks values given to it directly with the same checks.

Units: lengths are written with a unit (``1mm``, ``0.5cm``, ``0.002m``) or relative to the skeleton's size
(``0.05%``, see :mod:`kfusd.size`); a bare number is refused, so that ``--max-error 1`` never means one metre.
Rotations are in degrees, weights in weight units, shares of keys as fractions in (0, 1].
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any

from kfusd.errors import UsageError
from kfusd.units import LENGTH_UNITS_M, Length, OptionError, finite_number, format_length, parse_length

METHODS = ("bounded", "paper")
BOUNDS = ("mesh", "joints")
"""What the position bound covers: the mesh vertices a viewer sees (default where a file has meshes) or the
joints and their virtual points (issue 5's metric; what rigs without meshes get anyway)."""
"""The reduction methods: the error-bounded one (default) and Matsuda & Kondo's keyframe extraction."""

DEFAULT_MAX_ERROR_M = 0.001
"""The default bound's cap: 1 mm."""
DEFAULT_MAX_ERROR_SHARE = 1 / 2000
"""The default bound relative to the skeleton's size: 1/2000 (0.05%); the default bound is the smaller of the two."""
DEFAULT_VIRTUAL_DISTANCE_M = 0.1
"""The default distance of the virtual points around each joint: 10 cm."""
DEFAULT_MAX_WEIGHT_ERROR = 0.001
"""The default bound on morph-target / blend-shape weights, weight units."""
DEFAULT_THRESHOLD = 0.13
"""The paper method's ISD refinement threshold (the paper's 0.13)."""
DEFAULT_MAX_SAVINGS = 0.2
"""``kfusd check``: the share of keys an asset may still shed at the tolerance before it fails."""
QUANTIZE_SHARE = 0.1
"""The share of each bound (``--max-error``, ``--max-weight-error``) the reduction leaves to the glTF writer's
quantization (``--quantize``, ``--meshopt``): 10%. The reduction keeps keys within the other 90%; the writer
quantizes within what the reduction left (at least this share) as three.js plays the file, and the reported
error adds the measured quantization deviation."""
MESHOPT_QUANTIZE_SHARE = 0.3
"""The share for ``--meshopt`` outputs, whose bits per key the bound decides finely (QUATERNION / EXPONENTIAL
filters): 30% left to storage gave fewer animation bytes than 10% on every file measured (``python
bench/quantize_share.py --modes meshopt --shares 0.1 0.2 0.3``: CesiumMan 4,085 -> 3,563 B, cmu_131_01 67,621 ->
61,224, cmu_60_12_scaled 92,477 -> 84,928, Fox at 5.6864 mm 11,429 -> 9,598), while the default output's share
stays 10% (cmu_131_01 144,172 B at 10%, 158,184 at 30%). Read through :func:`quantize_share`."""


def quantize_share(meshopt: bool) -> float:
    """The share of each bound the reduction leaves to the glTF writer's storage: :data:`MESHOPT_QUANTIZE_SHARE`
    with ``--meshopt``, else :data:`QUANTIZE_SHARE`."""
    return MESHOPT_QUANTIZE_SHARE if meshopt else QUANTIZE_SHARE


# --------------------------------------------------------------------------------------------------- parsers


def _positive(what: str) -> Callable[[Any], float]:
    def parse(raw: Any) -> float:
        value = finite_number(raw, what)
        if not value > 0:
            raise OptionError(f"{what} must be positive, got {raw!r}")
        return value

    return parse


def _fraction(what: str) -> Callable[[Any], float]:
    def parse(raw: Any) -> float:
        if isinstance(raw, str) and raw.strip().endswith("%"):
            raise OptionError(f"{what} takes a fraction in (0, 1] such as 0.3, got {raw!r}")
        value = finite_number(raw, what)
        if not 0.0 < value <= 1.0:
            raise OptionError(f"{what} must be a fraction in (0, 1] such as 0.3, got {raw!r}")
        return value

    return parse


def _share_of_keys(what: str) -> Callable[[Any], float]:
    def parse(raw: Any) -> float:
        value = finite_number(raw, what)
        if not 0.0 <= value <= 1.0:
            raise OptionError(f"{what} must be a share of keys in [0, 1], got {raw!r}")
        return value

    return parse


def _choice(what: str, choices: tuple[str, ...]) -> Callable[[Any], str]:
    def parse(raw: Any) -> str:
        if raw not in choices:
            raise OptionError(f"{what}: unknown value {raw!r}; choose one of {', '.join(choices)}")
        return str(raw)

    return parse


def _boolean(what: str) -> Callable[[Any], bool]:
    def parse(raw: Any) -> bool:
        if not isinstance(raw, bool):
            raise OptionError(f"{what} takes true or false, got {raw!r}")
        return raw

    return parse


def _length_option(what: str, relative: bool = True) -> Callable[[Any], Length]:
    return lambda raw: parse_length(raw, what, relative)


def _units(what: str) -> Callable[[Any], float | str]:
    """BVH units: ``auto`` or metres per file unit as a length (``cm``, ``0.01m``, ``2.54cm``)."""

    def parse(raw: Any) -> float | str:
        if raw == "auto":
            return "auto"
        if isinstance(raw, str) and raw.strip() in LENGTH_UNITS_M:
            return LENGTH_UNITS_M[raw.strip()]
        try:
            length = parse_length(raw, what, relative=False)
        except OptionError:
            raise OptionError(
                f"{what} takes the length of one file unit (cm, 0.01m, 2.54cm) or auto, got {raw!r}"
            ) from None
        return float(length.metres or 0.0)

    return parse


# --------------------------------------------------------------------------------------------------- schema


@dataclass(frozen=True)
class Option:
    """One option of the reduction, declared once."""

    key: str
    """Config key and :func:`kfusd.make_options` keyword (``max_error``)."""
    flag: str
    """Command-line flag (``--max-error``)."""
    metavar: str | None
    """How --help names the value (None: a switch without value)."""
    kind: str
    """Unit or type, as the README states it (``length``, ``degrees``, ``weight``, ``fraction``, ...)."""
    default: Any
    """Default as the user would write it (``"1mm"``); None: off."""
    default_text: str
    """The default for --help and README."""
    help: str
    """What the option does (one sentence, for --help and README)."""
    parse: Callable[[Any], Any]
    """User value (CLI string or config value) -> internal value; raises OptionError."""
    methods: tuple[str, ...] = METHODS
    """The methods it applies to."""
    commands: tuple[str, ...] = ("compress", "check", "convert")
    """The commands that take it."""
    budget: bool = True
    """Whether it still applies in budget mode (``--keep``), where no bound is enforced."""


OPTIONS: tuple[Option, ...] = (
    Option(
        "method",
        "--method",
        "{bounded,paper}",
        "choice",
        "bounded",
        "bounded",
        "bounded: fewest keys within --max-error, verified; paper: Matsuda & Kondo's keyframe extraction, "
        "which ignores every bound (its error is measured and reported, not limited)",
        _choice("--method", METHODS),
    ),
    Option(
        "max_error",
        "--max-error",
        "LENGTH",
        "length",
        "auto",
        "1mm or 0.05% of the skeleton's size, whichever is smaller",
        "max world-space position error of what --bound covers (mesh vertices, or joints and virtual points), "
        "with a unit (1mm, 0.5cm, 0.002m) or relative to the skeleton's size (0.05%)",
        lambda raw: "auto" if raw == "auto" else parse_length(raw, "--max-error"),
        methods=("bounded",),
        budget=False,
    ),
    Option(
        "virtual_distance",
        "--virtual-distance",
        "LENGTH",
        "length",
        "10cm",
        "10cm",
        "distance of the virtual points around each joint, so that leaf rotations count (10cm, or 5% of the "
        "skeleton's size)",
        _length_option("--virtual-distance"),
    ),
    Option(
        "max_rotation",
        "--max-rotation",
        "DEG",
        "degrees",
        None,
        "none",
        "also cap each joint's local rotation error, degrees",
        _positive("--max-rotation"),
        methods=("bounded",),
        budget=False,
    ),
    Option(
        "max_weight_error",
        "--max-weight-error",
        "W",
        "weight",
        DEFAULT_MAX_WEIGHT_ERROR,
        "0.001",
        "max morph-target / blend-shape weight error, weight units",
        _positive("--max-weight-error"),
        methods=("bounded",),
        budget=False,
    ),
    Option(
        "bound",
        "--bound",
        "{mesh,joints}",
        "choice",
        "mesh",
        "mesh",
        "what --max-error bounds: mesh, every vertex of the skinned, morphed and rigid meshes the clip drives "
        "(where the file has meshes, all of them read); joints, the joints and their virtual points",
        _choice("--bound", BOUNDS),
    ),
    Option(
        "keep",
        "--keep",
        "FRACTION",
        "fraction",
        None,
        "none",
        "budget mode: keep this share of all keys of the file (0.3 keeps 30%), spread over the channels to minimize "
        "the largest error; no bound is enforced, so it excludes --max-error, --max-rotation and --max-weight-error",
        _fraction("--keep"),
    ),
    Option(
        "threshold",
        "--threshold",
        "T",
        "number",
        DEFAULT_THRESHOLD,
        "0.13",
        "paper method: the ISD refinement threshold",
        _positive("--threshold"),
        methods=("paper",),
    ),
    Option(
        "refit",
        "--refit",
        None,
        "switch",
        None,
        "on for glTF outputs",
        "bounded method: refit the kept keys' values by least squares (fewer keys at the same verified bound; the "
        "values are then no longer a subset of the input's samples); off for USD and BVH outputs unless given",
        _boolean("--refit"),
        methods=("bounded",),
    ),
    Option(
        "no_refit",
        "--no-refit",
        None,
        "switch",
        False,
        "off",
        "bounded method: keep the input's sample values (no refit), also for glTF outputs",
        _boolean("--no-refit"),
        methods=("bounded",),
    ),
    Option(
        "quantize",
        "--quantize",
        None,
        "switch",
        True,
        "on",
        "glTF outputs: store rotations as normalized SHORT/BYTE, weights as normalized UNSIGNED_SHORT/BYTE and "
        "translations/scales as float with low mantissa bits zeroed, per channel where three.js plays the result "
        "within the bound; the reduction leaves 10% of each bound to it (30% with --meshopt) and the reported "
        "error includes it",
        _boolean("--quantize"),
        methods=("bounded",),
        commands=("compress", "convert"),
        budget=False,
    ),
    Option(
        "no_quantize",
        "--no-quantize",
        None,
        "switch",
        False,
        "off",
        "glTF outputs: keep the input's component types (no quantization; the reduction uses the whole bound)",
        _boolean("--no-quantize"),
        methods=("bounded",),
        commands=("compress", "convert"),
    ),
    Option(
        "meshopt",
        "--meshopt",
        None,
        "switch",
        False,
        "off",
        "glTF outputs: EXT_meshopt_compression for the animation data (QUATERNION filter for rotations, "
        "EXPONENTIAL for translations, scales and times, bits per channel within the bound; the extension is "
        "required, so loaders need a meshopt decoder); needs pip install 'kfusd[web]'",
        _boolean("--meshopt"),
        methods=("bounded",),
        commands=("compress", "convert"),
        budget=False,
    ),
    Option(
        "allow_outside",
        "--allow-outside",
        None,
        "switch",
        False,
        "off",
        "USD inputs: let them use layers (sublayers, references, payloads, value clips) outside the input's folder "
        "tree, as KFUSD_ALLOW_OUTSIDE=1 does; command line only (a config file found beside an input cannot set it)",
        _boolean("--allow-outside"),
        commands=("compress",),
    ),
    Option(
        "units",
        "--units",
        "LENGTH|auto",
        "length",
        "auto",
        "auto",
        "BVH input: the length of one file unit (cm, 0.01m, 2.54cm), or auto (guessed from the skeleton's height)",
        _units("--units"),
    ),
    Option(
        "check_max_savings",
        "--max-savings",
        "FRACTION",
        "fraction",
        DEFAULT_MAX_SAVINGS,
        "0.2",
        "kfusd check: fail when more than this share of keys could still be shed at the tolerance",
        _share_of_keys("--max-savings"),
        commands=("check",),
    ),
)

BY_KEY: dict[str, Option] = {o.key: o for o in OPTIONS}
DEFAULTS: dict[str, Any] = {o.key: o.default for o in OPTIONS}
"""Every option's default, as the user would write it."""


def dest(option: Option) -> str:
    """The argparse attribute of an option (``--max-savings`` -> ``max_savings``)."""
    return option.flag.lstrip("-").replace("-", "_")


def parse_value(key: str, raw: Any, where: str | None = None) -> Any:
    """The internal value of option ``key`` from a user value; UsageError naming ``where`` (a file) if bad."""
    try:
        return BY_KEY[key].parse(raw)
    except OptionError as e:
        raise UsageError(
            where, str(e) if where is None else f"config key {key!r}: {_strip_flag(key, str(e))}"
        ) from None


def _strip_flag(key: str, message: str) -> str:
    flag = BY_KEY[key].flag
    return message[len(flag) :].lstrip(": ") if message.startswith(flag) else message


# --------------------------------------------------------------------------------------------------- options


@dataclass(frozen=True)
class CompressOptions:
    """What to keep; built by :func:`build_options` (or given directly: each value is checked, and lengths mean
    what they say: the fields' defaults are 1 mm and 10 cm, absolute).

    The tool's defaults (:func:`default_options`) are visually lossless on a skeleton of any size: the bound is
    1 mm or 1/2000 of the skeleton's size, whichever is smaller (see :mod:`kfusd.size`). Lengths given relative
    to the skeleton's size (``*_share``) are made absolute per clip by :func:`resolve`.
    """

    method: str = "bounded"
    """"bounded" (default: fewest keys for a guaranteed world-space error) or "paper" (Matsuda & Kondo)."""
    max_error_m: float = DEFAULT_MAX_ERROR_M
    """Max world-space position error of joints and virtual points, metres (default 1 mm); with
    ``max_error_share`` also set, the bound is the smaller of the two (``math.inf`` here: the share alone)."""
    max_error_share: float | None = None
    """The bound as a share of the skeleton's size; None (the default here): ``max_error_m`` alone, so that
    ``CompressOptions(max_error_m=0.002)`` means 2 mm. The tool's default (1 mm or 1/2000 of the size) is what
    :func:`build_options` (CLI, config files, :func:`kfusd.make_options`) gives when no bound is set:
    :func:`default_options`."""
    max_rotation_deg: float | None = None
    """Optional cap on each joint's local rotation error, degrees (default: none, the position bound rules)."""
    max_weight_error: float = DEFAULT_MAX_WEIGHT_ERROR
    """Max morph/blend-shape weight error, weight units (default 0.001)."""
    keep: float | None = None
    """Budget mode: keep this share of keys per key-sharing group (0 < keep <= 1) and minimize the error."""
    threshold: float = DEFAULT_THRESHOLD
    """Paper method: the ISD refinement threshold (the paper's 0.13)."""
    virtual_distance_m: float = DEFAULT_VIRTUAL_DISTANCE_M
    """Distance of the virtual points around each joint, metres (default 10 cm); replaced per clip when
    ``virtual_distance_share`` is set."""
    virtual_distance_share: float | None = None
    """The virtual distance as a share of the skeleton's size; None: ``virtual_distance_m``."""
    bvh_units: float | str = "auto"
    """Metres per BVH unit, or "auto" to guess from the skeleton's height."""
    refit: bool | None = None
    """Bounded method: least-squares refit of the kept keys' values (measured 7-14% fewer keys on CMU mocap at the
    same verified bound, see bench/core_refit.py). None (default): on for glTF outputs, off for USD and BVH
    (:meth:`for_output`, which the run applies once it knows its output); True or False: as given."""
    bound: str = "mesh"
    """What the position bound covers: "mesh" (default: the vertices of the meshes a clip drives, where the file
    has meshes and all were read; else the joints) or "joints" (joints and virtual points)."""
    quantize: bool = True
    """glTF outputs: bounded quantization of the animation outputs (default on; see :mod:`kfusd.io.gltf_quantize`):
    the reduction leaves :data:`QUANTIZE_SHARE` of each bound to it. False keeps the input's component types."""
    meshopt: bool = False
    """glTF outputs: EXT_meshopt_compression for the animation data (default off; needs the ``meshopt`` package,
    extra ``kfusd[web]``); the reduction leaves :data:`QUANTIZE_SHARE` of each bound to it."""
    allow_outside: bool = False
    """USD inputs: read layers outside the input's folder tree (default off: refused unless
    ``KFUSD_ALLOW_OUTSIDE=1``). Never taken from a config file (see :func:`build_options`)."""
    sources: tuple[tuple[str, str], ...] = ()
    """Where each option given came from: (key, "option" or the config file's path); others are defaults."""
    size_m: float | None = None
    """Set by :func:`resolve`: the skeleton's size the relative lengths were taken of, metres."""

    def __post_init__(self) -> None:
        checks: list[tuple[str, Any, Callable[[Any], Any]]] = [
            ("method", self.method, BY_KEY["method"].parse),
            ("max_weight_error", self.max_weight_error, _positive("max_weight_error")),
            ("threshold", self.threshold, _positive("threshold")),
            ("virtual_distance_m", self.virtual_distance_m, _positive("virtual_distance_m")),
            *([("refit", self.refit, _boolean("refit"))] if self.refit is not None else []),
            ("bound", self.bound, _choice("bound", BOUNDS)),
            ("quantize", self.quantize, _boolean("quantize")),
            ("meshopt", self.meshopt, _boolean("meshopt")),
        ]
        if not (self.max_error_m == math.inf and self.max_error_share is not None):
            checks.append(("max_error_m", self.max_error_m, _positive("max_error_m")))
        for name in ("max_rotation_deg", "max_error_share", "virtual_distance_share"):
            if getattr(self, name) is not None:
                checks.append((name, getattr(self, name), _positive(name)))
        if self.keep is not None:
            checks.append(("keep", self.keep, _fraction("keep")))
        if self.bvh_units != "auto":
            checks.append(("bvh_units", self.bvh_units, _positive("bvh_units")))
        for _, value, check in checks:
            try:
                check(value)
            except OptionError as e:
                raise UsageError(None, str(e)) from None

    def refit_for(self, gltf_output: bool) -> bool:
        """Whether the bounded method refits key values for an output that is (``gltf_output``) or is not glTF:
        :attr:`refit` where given, else on for glTF outputs only (bench/peers.py: 2-24% fewer animation bytes on
        the CMU clips at the same bound as three.js plays them, CPU +10-60%)."""
        return bool(gltf_output) if self.refit is None else bool(self.refit)

    def for_output(self, gltf_output: bool) -> CompressOptions:
        """These options with :attr:`refit` decided for the output (:meth:`refit_for`)."""
        return replace(self, refit=self.refit_for(gltf_output)) if self.refit is None else self

    def source(self, key: str) -> str:
        """Where option ``key`` came from: "option", a config file's path, or "default"."""
        return dict(self.sources).get(key, "default")

    def bound_text(self) -> str:
        """The position bound as the user set it (``1mm``, ``0.05% of the skeleton's size``, the default rule)."""
        if self.max_error_share is None:
            return format_length(self.max_error_m)
        share = f"{100 * self.max_error_share:g}% of the skeleton's size"
        if math.isfinite(self.max_error_m):
            return f"{format_length(self.max_error_m)} or {share}, whichever is smaller"
        return share

    def bound_entry(self, animation: str) -> dict[str, Any]:
        """The report's record of the bounds this clip was reduced with (after :func:`resolve`)."""
        return {
            "animation": animation,
            "size_m": self.size_m,
            "max_error_m": self.max_error_m,
            "virtual_distance_m": self.virtual_distance_m,
            "max_weight_error": self.max_weight_error,
        }

    def to_dict(self) -> dict[str, Any]:
        """The options as the report records them (metres, degrees, weight units; see the report schema)."""
        out: dict[str, Any] = {
            "method": self.method,
            "max_error_m": self.max_error_m if math.isfinite(self.max_error_m) else None,
            "max_rotation_deg": self.max_rotation_deg,
            "max_weight_error": self.max_weight_error,
            "keep": self.keep,
            "threshold": self.threshold if self.method == "paper" else None,
            "virtual_distance_m": self.virtual_distance_m,
            "refit": self.refit if self.method == "bounded" else None,
            "bound": self.bound,
            "max_error_share": self.max_error_share,
            "virtual_distance_share": self.virtual_distance_share,
            "max_error": self.bound_text(),
            "max_error_source": self.source("max_error"),
            "quantize": self.quantize,
            "meshopt": self.meshopt,
        }
        if self.size_m is not None:
            out["size_m"] = self.size_m
        return out


def resolve(options: CompressOptions, size_m: float | None) -> CompressOptions:
    """``options`` with its relative lengths made absolute for a skeleton of ``size_m`` metres (see
    :func:`kfusd.size.skeleton_size_m`): the bound becomes ``max_error_m`` or ``max_error_share * size_m``,
    the smaller where both are set; the virtual distance ``virtual_distance_share * size_m`` where set. A
    skeleton without extent (a single joint, no joints) keeps the absolute lengths."""
    if options.size_m is not None:
        return options  # resolved already
    if size_m is None or not (math.isfinite(size_m) and size_m > 0):
        if not math.isfinite(options.max_error_m):
            raise UsageError(None, f"--max-error {options.bound_text()} needs a skeleton, and this clip has none")
        return replace(options, max_error_share=None, virtual_distance_share=None)
    bound = options.max_error_m
    if options.max_error_share is not None:
        bound = min(bound, options.max_error_share * size_m)
    virtual = options.virtual_distance_m
    if options.virtual_distance_share is not None:
        virtual = options.virtual_distance_share * size_m
    return replace(
        options,
        max_error_m=bound,
        max_error_share=None,
        virtual_distance_m=virtual,
        virtual_distance_share=None,
        size_m=size_m,
        sources=options.sources,
    )


# --------------------------------------------------------------------------------------------------- building


def build_options(values: dict[str, Any], sources: dict[str, str] | None = None) -> CompressOptions:
    """CompressOptions from internal values by option key (as :func:`parse_value` returns them; missing keys take
    their defaults). ``sources`` names where each given value came from ("option" or a config path)."""
    merged = {o.key: o.parse(o.default) if o.default is not None else None for o in OPTIONS}
    merged.update(values)
    max_error = merged["max_error"]
    if max_error == "auto":
        max_error_m, max_error_share = DEFAULT_MAX_ERROR_M, DEFAULT_MAX_ERROR_SHARE
    elif max_error.share is not None:
        max_error_m, max_error_share = math.inf, max_error.share
    else:
        max_error_m, max_error_share = max_error.metres, None
    virtual: Length = merged["virtual_distance"]
    return CompressOptions(
        method=merged["method"],
        max_error_m=max_error_m,
        max_error_share=max_error_share,
        max_rotation_deg=merged["max_rotation"],
        max_weight_error=merged["max_weight_error"],
        keep=merged["keep"],
        threshold=merged["threshold"],
        virtual_distance_m=virtual.metres if virtual.metres is not None else DEFAULT_VIRTUAL_DISTANCE_M,
        virtual_distance_share=virtual.share,
        bvh_units=merged["units"],
        refit=_refit(merged, sources or {}),
        bound=merged["bound"],
        quantize=_quantize(merged, sources or {}),
        meshopt=bool(merged["meshopt"]),
        allow_outside=_allow_outside(merged, sources or {}),
        sources=tuple(sorted((sources or {}).items())),
    )


def _allow_outside(merged: dict[str, Any], sources: dict[str, str]) -> bool:
    """``--allow-outside`` from the command line or the API only: a config file (which may sit in the folder of
    an input someone handed over) cannot widen what an input may read."""
    source = sources.get("allow_outside")
    if merged["allow_outside"] and source not in (None, "option"):
        raise UsageError(None, f"allow_outside in {source}: only the --allow-outside flag can allow that")
    return bool(merged["allow_outside"])


def _quantize(merged: dict[str, Any], sources: dict[str, str]) -> bool:
    """``--quantize`` and ``--no-quantize`` as one setting: off when ``no_quantize`` is set, unless ``--quantize``
    was given on the command line and ``no_quantize`` came from a config file (the command line wins)."""
    if sources.get("quantize") == "option" and sources.get("no_quantize") != "option":
        return bool(merged["quantize"])
    return bool(merged["quantize"]) and not merged["no_quantize"]


def _refit(merged: dict[str, Any], sources: dict[str, str]) -> bool | None:
    """``--refit`` and ``--no-refit`` as one setting: False when ``no_refit`` is set (unless ``--refit`` was given
    on the command line and ``no_refit`` came from a config file: the command line wins), True when ``refit`` is,
    else None (decided by the output's format: :meth:`CompressOptions.refit_for`)."""
    if sources.get("refit") == "option" and sources.get("no_refit") != "option" and merged["refit"] is not None:
        return bool(merged["refit"])
    if merged["no_refit"]:
        return False
    return None if merged["refit"] is None else bool(merged["refit"])


def default_options() -> CompressOptions:
    """The options of ``kfusd compress`` without any option or config file: the bound 1 mm or 1/2000 of the
    skeleton's size, whichever is smaller."""
    return build_options({})


def conflicts(
    given: dict[str, Any], settings: dict[str, Any] | None = None, sources: dict[str, str] | None = None
) -> str | None:
    """The contradiction of an option the user gave (``given``, by key, internal values) with the settings in
    effect (``settings``: defaults, config file and ``given``; default ``given``), as one line, or None.

    The rules: an option for another method is refused (``--method paper --max-error 1mm``: the paper method
    bounds nothing); budget mode (``--keep``) enforces no bound, so it refuses ``--max-error``, ``--max-rotation``
    and ``--max-weight-error``. ``sources`` names the config file a conflicting setting came from."""
    settings = given if settings is None else settings
    sources = sources or {}

    def origin(key: str) -> str:
        where = sources.get(key, "option")
        return BY_KEY[key].flag if where == "option" else f"{BY_KEY[key].key} in {where}"

    method = settings.get("method") or DEFAULTS["method"]
    for key in given:
        o = BY_KEY[key]
        if method not in o.methods:
            why = " (the paper method does not bound the error)" if method == "paper" else ""
            via = "" if "method" in given or "method" not in sources else f" ({origin('method')})"
            return f"{o.flag} applies only to --method {' or '.join(o.methods)}, not to --method {method}{via}{why}"
    if given.get("quantize") and given.get("no_quantize"):
        return "--quantize and --no-quantize exclude each other; give one"
    if given.get("refit") and given.get("no_refit"):
        return "--refit and --no-refit exclude each other; give one"
    if settings.get("keep") is not None:
        for key in given:
            if not BY_KEY[key].budget and given[key] is not None:
                return (
                    f"{origin('keep')} and {BY_KEY[key].flag} exclude each other: --keep keeps a share of keys and "
                    "enforces no bound; give one"
                )
    return None


def markdown_table(command: str = "compress") -> str:
    """The README's table of the options ``command`` takes (kept equal to README.md by a test)."""
    lines = ["| option | default | applies to | meaning |", "|---|---|---|---|"]
    for o in OPTIONS:
        if command not in o.commands:
            continue
        flag = f"`{o.flag} {o.metavar}`" if o.metavar else f"`{o.flag}`"
        flag = flag.replace("|", "\\|")
        applies = "both methods" if o.methods == METHODS else f"`--method {o.methods[0]}`"
        lines.append(f"| {flag} | {o.default_text} | {applies} | {o.help} |")
    return "\n".join(lines) + "\n"


def option_fields() -> list[str]:
    """The fields of :class:`CompressOptions` (for the API's documentation)."""
    return [f.name for f in fields(CompressOptions)]


__all__ = [
    "DEFAULTS",
    "METHODS",
    "OPTIONS",
    "CompressOptions",
    "Length",
    "Option",
    "build_options",
    "conflicts",
    "format_length",
    "markdown_table",
    "parse_length",
    "parse_value",
    "resolve",
]
