"""Read UsdSkel animation from a composed USD stage into the neutral model (see :mod:`kfusd.io.usd`).

Everything is read through the composed stage (``Usd.AttributeQuery``), so reference and sublayer time offsets
and scales, value clips, payloads (all loaded) and variant selections apply. Times are the stage's time codes
divided by its ``timeCodesPerSecond``.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import tempfile
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kfusd import limits
from kfusd.errors import InputError
from kfusd.model import Animations, Clip, Joint, Kind, Skeleton, Storage, Track, checked_prior
from kfusd.provenance import usd_digest, verified

try:
    from pxr import Ar, Sdf, Tf, Usd, UsdGeom, UsdSkel
except ImportError as exc:  # pragma: no cover - usd-core is a hard dependency
    raise ImportError("kfusd's USD support needs usd-core (pip install usd-core)") from exc

USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")

# attribute name -> (kind, storage, components per element; None = one per blend shape)
CHANNELS: dict[str, tuple[Kind, Storage, int | None]] = {
    "rotations": (Kind.ROTATION, Storage.FLOAT32, 4),
    "translations": (Kind.TRANSLATION, Storage.FLOAT32, 3),
    "scales": (Kind.SCALE, Storage.FLOAT16, 3),
    "blendShapeWeights": (Kind.WEIGHTS, Storage.FLOAT32, None),
}

CHANNEL_TYPES: dict[str, tuple[str, ...]] = {
    "rotations": ("quatf[]", "quath[]", "quatd[]"),
    "translations": ("float3[]", "half3[]", "double3[]"),
    "scales": ("half3[]", "float3[]", "double3[]"),
    "blendShapeWeights": ("float[]", "half[]", "double[]"),
}
"""Value types kfusd reads and writes per SkelAnimation attribute (the schema's first; the others are what USD
composes when a layer authors another precision). Anything else (``float rotations``, ``float4[]``) is refused."""

_MIN_QUAT_NORM = 1e-6
"""Quaternions shorter than this are refused: they encode no rotation (UsdSkel would divide by ~0)."""


@dataclass
class Channel:
    """One time-sampled array attribute of a SkelAnimation, as read (the writer's handle on it)."""

    attr: Usd.Attribute
    kind: Kind
    storage: Storage
    group: str
    """Track group and key of this channel: ``"<prim path>.<attribute name>"``."""
    codes: np.ndarray
    """Composed (stage) time codes of the samples, float64, increasing."""
    seconds: np.ndarray
    """``codes / timeCodesPerSecond``: the times the tracks carry."""
    elements: int
    """Array length of every sample (joints, or blend shapes)."""
    components: int
    """Components per element (4, 3, or 1 for weights)."""
    track_ids: list[str | None]
    """Per array element, the id of its track (None: element has no track, e.g. a joint not in the Skeleton)."""
    values: np.ndarray
    """The samples as read, (T, elements, components) float64: lets the writer leave unchanged channels alone."""


@dataclass
class ReadResult:
    animations: Animations
    channels: dict[str, Channel] = field(default_factory=dict)
    """By group name."""


# --------------------------------------------------------------------------------------------- diagnostics


@contextlib.contextmanager
def captured_stderr() -> Iterator[list[str]]:
    """Redirect file descriptor 2 (where USD prints its diagnostics) into a list of lines for the duration."""
    lines: list[str] = []
    try:
        saved = os.dup(2)
    except OSError:  # pragma: no cover - no fd 2 at all
        yield lines
        return
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            text = sink.read().decode("utf-8", "replace")
            lines.extend(ln.strip() for ln in text.splitlines() if ln.strip())


def usd_diagnostic_notes(lines: list[str], limit: int = 5) -> list[str]:
    """The distinct USD warnings/errors in captured stderr, shortened, at most ``limit`` (plus a count)."""
    out: list[str] = []
    for ln in lines:
        msg = _short_tf_message(ln)
        if msg and msg not in out:
            out.append(msg)
    if len(out) > limit:
        out = out[:limit] + [f"... and {len(out) - limit} more USD diagnostics"]
    return [f"USD: {m}" for m in out]


_TF_QUOTED = re.compile(r"(?:Warning|Error|Coding Error|Runtime Error)[^:]*?(?:in '[^']*'[^:]*)?:\s*'?(.*?)'?\s*$")


def _short_tf_message(text: str) -> str:
    """The human part of a Tf diagnostic line (drops C++ function/file/line prefixes)."""
    text = text.strip()
    m = re.search(r"at line \d+ of [^\s]+ -- (.*)$", text) or re.search(r"in file [^:]+ : '(.*)'$", text)
    if m:
        msg = m.group(1).strip().strip("'")
    else:
        m = _TF_QUOTED.search(text)
        msg = (m.group(1) if m else text).strip()
    # drop the "(instantiating stage on stage @x@ <0x55d...>)" tail: a pointer would make reports differ per run
    msg = re.sub(r"\s*\((?:instantiating|recomposing) stage on stage @[^@]*@ <0x[0-9a-fA-F]+>\)$", "", msg)
    return readable_usd_message(re.sub(r"\s*<0x[0-9a-fA-F]+>", "", msg))


_CXX_QUALIFIERS = re.compile(r"\b(?:[A-Za-z_]\w*::)+")
"""C++ namespaces and classes before a name (``pxrInternal_v0_26_11__pxrReserved__::Sdf_TextFileFormatParser::``)."""
_PARSE_ERROR = re.compile(r"parse error matching (?P<rule>.+?) at (?P<at>'.*?'(?: in <[^>]*>)?)\s*$", re.S)
_RULE_NAME = re.compile(r"\b[A-Z][A-Za-z0-9]*\b")
MAX_USD_MESSAGE = 300
"""Longest USD message kept in an error line or note (characters); longer ones are cut with "..."."""


def readable_usd_message(msg: str) -> str:
    """A USD message without C++ noise: namespace qualifiers dropped, and the usda parser's grammar rule (a PEGTL
    template such as ``pegtl::seq<...::Assignment, ...::TimeSampleMap>``) told as the grammar names it expected,
    in words: ``parse error at '{' in </Anim.rotations>: expected assignment, time sample map``. At most
    :data:`MAX_USD_MESSAGE` characters."""
    msg = _CXX_QUALIFIERS.sub("", msg)
    m = _PARSE_ERROR.search(msg)
    if m:
        names = list(dict.fromkeys(_RULE_NAME.findall(m.group("rule"))))
        if names:
            words = [re.sub(r"(?<=[a-z0-9])(?=[A-Z])", " ", n).lower() for n in names[:4]]
            expected = ", ".join(words) + (", ..." if len(names) > 4 else "")
        else:
            rule = " ".join(m.group("rule").split())
            expected = rule if len(rule) <= 60 else rule[:57] + "..."
        msg = f"{msg[: m.start()]}parse error at {m.group('at')}: expected {expected}"
    msg = " ".join(msg.split())
    return msg if len(msg) <= MAX_USD_MESSAGE else msg[: MAX_USD_MESSAGE - 3] + "..."


def tf_error_message(exc: BaseException) -> tuple[str, int | None]:
    """The first USD error of a ``Tf.ErrorException`` in one line, and a file line number when USD gives one."""
    try:
        text = str(exc)
    except UnicodeDecodeError:  # USD quotes the offending text, and pxr decodes its messages as UTF-8
        return "the file holds bytes that are not UTF-8 text (USD's own message cannot be decoded)", None
    chunks = [c for c in re.split(r"\n\t(?:Error|Warning|Coding Error|Runtime Error) in ", text) if c.strip()]
    msg = text.strip()
    if chunks:
        m = re.search(r" in file [^\n]*? : '(.*)'\s*$", chunks[0], re.S)
        msg = m.group(1) if m else chunks[0]
    msg = " ".join(msg.split())
    line = None
    m = re.match(r"^\S*?:(\d+):(\d+):\s*(.*)$", msg)
    if m:
        line, msg = int(m.group(1)), m.group(3)
    return readable_usd_message(msg), line


# --------------------------------------------------------------------------------------------- opening


def open_stage(path: Path, *, allow_outside: bool | None = None) -> tuple[Usd.Stage, list[str]]:
    """Open ``path`` with every payload loaded; InputError on anything USD cannot read. Returns the stage and
    the notes made from USD's diagnostics while opening.

    Every layer the root reaches (sublayers, references, payloads, value clips, package members) is checked by
    :func:`preflight_layers` before usd-core opens it: a regular file, within the size limit, a usdz whose
    members cannot inflate past the limits, and inside the input's folder tree unless ``allow_outside`` (default:
    the environment variable ``KFUSD_ALLOW_OUTSIDE=1``)."""
    if not path.exists():
        raise InputError(path, "no such file")
    if path.is_dir():
        raise InputError(path, "is a folder, not a USD file")
    if path.suffix.lower() not in USD_SUFFIXES:
        raise InputError(path, f"not a USD file (expected one of {', '.join(USD_SUFFIXES)})")
    limits.check_file_size(path)  # the root layer or the .usdz package; the layers it uses: see below
    head = limits.read_regular_file(path, at_most=16)
    if not head:
        raise InputError(path, "empty file")
    if allow_outside is None:
        allow_outside = outside_allowed()
    with captured_stderr() as lines:
        layers = preflight_layers(path, allow_outside)  # noqa: F841 - keeps the checked layers open for Open
        if not allow_outside:
            _CONFINED.add(os.path.realpath(path))
        try:
            stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
        except Tf.ErrorException as exc:
            stage = None
            msg, line = tf_error_message(exc)
        except Exception as exc:  # noqa: BLE001 - pxr raises bare RuntimeError/ValueError for some inputs
            stage = None
            msg, line = f"{type(exc).__name__}: {exc}", None
    if stage is None:
        if path.suffix.lower() == ".usdz" and msg.startswith("Failed to open layer"):
            msg = _usdz_problem(path) or msg
        raise InputError(path, f"USD cannot open it: {msg}", line=line)
    composition = [" ".join(str(err).split()) for err in stage.GetCompositionErrors()]
    # USD also prints each composition error as a warning: keep one copy
    notes = [n for n in usd_diagnostic_notes(lines) if not any(c[:80] in n for c in composition)]
    notes += [f"USD composition: {c}" for c in dict.fromkeys(composition)]
    return stage, notes


ALLOW_OUTSIDE_ENV = "KFUSD_ALLOW_OUTSIDE"
"""Set to 1 to let a USD input use layers outside its own folder tree (references, sublayers, payloads, clips
with absolute paths or ``..``); by default they are refused."""


def outside_allowed() -> bool:
    """True when ``KFUSD_ALLOW_OUTSIDE`` is 1/true/yes."""
    return os.environ.get(ALLOW_OUTSIDE_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def _layer_assets(layer: Sdf.Layer) -> list[tuple[str, str]]:
    """(kind, asset path) of every layer ``layer`` may make USD open: sublayers, references and payloads in every
    variant, value-clip layers, and template value clips (kind ``template value clip (N clips)``, the asset
    path the template with its ``#`` signs: :func:`template_clip_files` finds the files)."""
    out = [("sublayer", p) for p in layer.subLayerPaths]
    arcs = set(layer.GetCompositionAssetDependencies()) - set(layer.subLayerPaths)
    out += [("reference or payload", p) for p in sorted(arcs)]

    def visit(spec_path: Sdf.Path) -> None:
        if not spec_path.IsPrimPath() and not spec_path.IsPrimVariantSelectionPath():
            return
        spec = layer.GetPrimAtPath(spec_path)
        if spec is None or not spec.HasInfo("clips"):
            return
        for clip_set in dict(spec.GetInfo("clips")).values():
            if not isinstance(clip_set, dict):
                continue
            paths = list(clip_set.get("assetPaths") or []) + [clip_set.get("manifestAssetPath")]
            out.extend(("value clip", str(getattr(a, "path", a))) for a in paths if a)
            template = clip_set.get("templateAssetPath")
            if template:
                out.append((f"template value clip ({template_clip_count(clip_set)} clips)", str(template)))

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return [(k, a) for k, a in out if a]


MAX_TEMPLATE_CLIPS = 100_000
"""Most layers one template value clip set may name (``templateStartTime..templateEndTime`` by
``templateStride``): usd-core builds that many clip paths (and opens each)."""

_TEMPLATE_HASHES = re.compile(r"#+(?:\.#+)?")


def template_clip_count(clip_set: dict) -> int:
    """How many clips a template clip set names (USD: start to end by stride); -1 when the numbers make no
    sense (not finite, stride not positive), which usd-core rejects itself."""
    try:
        start = float(clip_set.get("templateStartTime", 0.0))
        end = float(clip_set.get("templateEndTime", 0.0))
        stride = float(clip_set.get("templateStride", 0.0))
    except (TypeError, ValueError):
        return -1
    if not (math.isfinite(start) and math.isfinite(end) and math.isfinite(stride)) or stride <= 0 or end < start:
        return -1
    return int((end - start) // stride) + 1


def template_clip_files(template_file: str) -> list[str]:
    """Every existing entry of the template's folder whose name the template (``clip.###.usda``, ``c.##.###.usd``)
    matches, the ``#`` runs read as digits (with an optional sign): a superset of what usd-core may open from
    it, found without formatting times the way USD does. Sorted."""
    folder, name = os.path.split(template_file)
    runs = list(_TEMPLATE_HASHES.finditer(name))
    if not runs:
        return []
    run = runs[-1]
    pattern = re.compile(
        re.escape(name[: run.start()]) + r"-?\d+(?:\.\d+)?" + re.escape(name[run.end() :]) + r"\Z", re.IGNORECASE
    )
    try:
        entries = os.listdir(folder or ".")
    except OSError:
        return []  # USD reports the missing clips itself
    return sorted(os.path.join(folder, e) for e in entries if pattern.match(e))


def _check_layer_file(source: Path, file: str, where: str, root_dir: str, allow_outside: bool) -> None:
    """The checks of :func:`preflight_layers` on one file a layer names."""
    try:
        st = os.stat(file)
    except FileNotFoundError:
        return  # USD reports the missing layer itself (a composition error)
    except OSError as e:
        raise InputError(source, f"{where}: cannot be opened ({e.strerror or e})") from None
    if not allow_outside:
        real = os.path.realpath(file)
        if os.path.commonpath([real, root_dir]) != root_dir:
            raise InputError(
                source,
                f"{where} lies outside the input's folder ({real}); pass --allow-outside (or set "
                f"{ALLOW_OUTSIDE_ENV}=1) to allow it",
            )
    try:
        limits.check_regular(file, st, "it")
    except InputError as e:
        raise InputError(source, f"{where}: {e.problem}") from None
    try:
        limits.check_file_size(file, "the layer")
    except InputError as e:
        raise InputError(source, f"{where}: {e.problem}") from None
    if file.lower().endswith(".usdz"):
        check_package(source, file, where)


def _template_layers(
    source: Path, layer: Sdf.Layer, kind: str, template: str, where: str, root_dir: str, allow_outside: bool
) -> list[str]:
    """The files a template value clip set of ``layer`` may make usd-core open, each checked like any layer
    (:func:`_check_layer_file`); InputError for more than :data:`MAX_TEMPLATE_CLIPS` clips."""
    count = int(kind.rsplit("(", 1)[1].split()[0])
    if count > MAX_TEMPLATE_CLIPS:
        raise InputError(source, f"{where} names {count} clips; kfusd reads at most {MAX_TEMPLATE_CLIPS}")
    anchored = Sdf.ComputeAssetPathRelativeToLayer(layer, template)
    if not anchored or Ar.IsPackageRelativePath(anchored) or "://" in anchored:
        return []  # inside a usdz (checked with its package) or a resolver URI USD handles itself
    files = template_clip_files(anchored)
    if len(files) > MAX_TEMPLATE_CLIPS:
        raise InputError(source, f"{where}: {len(files)} files match; kfusd reads at most {MAX_TEMPLATE_CLIPS}")
    for file in files:
        _check_layer_file(source, file, f"{where[:-1]}, {os.path.basename(file)})", root_dir, allow_outside)
    return files


def preflight_layers(source: Path, allow_outside: bool) -> list[Sdf.Layer]:
    """Open, one by one, every layer ``source`` reaches, each only after :func:`_check_layer_file` passed on its
    file: so that usd-core (which opens layers itself, with blocking reads) never opens a FIFO, a device, a
    file over the size limit, a zip bomb or (unless ``allow_outside``) a file outside ``source``'s folder tree.
    Returns the opened layers (keep them alive while the stage opens: USD then finds them in its registry).
    A layer that fails to open is left to ``Usd.Stage.Open``, which reports it as usual."""
    root_dir = os.path.realpath(source.parent)
    if source.suffix.lower() == ".usdz":
        check_package(source, str(source), "the package")
    resolver = Ar.GetResolver()
    opened: list[Sdf.Layer] = []
    seen: set[str] = set()
    todo: list[str] = [str(source)]
    while todo:
        ident = todo.pop()
        if ident in seen:
            continue
        seen.add(ident)
        try:
            layer = Sdf.Layer.FindOrOpen(ident)
        except Tf.ErrorException:
            layer = None
        if layer is None:
            continue
        opened.append(layer)
        for kind, asset in _layer_assets(layer):
            where = f"{kind} @{asset[:200]}@ (in {Path(layer.realPath or layer.identifier).name})"
            if asset.startswith("`"):
                raise InputError(source, f"{where} is a variable expression; kfusd cannot check where it leads")
            if kind.startswith("template value clip"):
                todo.extend(_template_layers(source, layer, kind, asset, where, root_dir, allow_outside))
                continue
            child = Sdf.ComputeAssetPathRelativeToLayer(layer, asset)
            if not child or child in seen:
                continue
            if Ar.IsPackageRelativePath(child):
                outer = Ar.SplitPackageRelativePathOuter(child)[0]
                outer_file = str(resolver.Resolve(outer)) or outer
                if not Ar.IsPackageRelativePath(outer_file):
                    _check_layer_file(source, outer_file, where, root_dir, allow_outside)
                todo.append(child)
                continue
            file = Sdf.Layer.SplitIdentifier(str(resolver.Resolve(child)) or child)[0]
            _check_layer_file(source, file, where, root_dir, allow_outside)
            todo.append(child)
    return opened


_CONFINED: set[str] = set()
"""Real paths of the root layers :func:`open_stage` opened confined to their folder: :func:`read_stage` checks
their used layers again after reading (value clips open lazily)."""


def check_used_layers(stage: Usd.Stage, source: Path, allow_outside: bool | None = None) -> None:
    """After reading: every layer the stage used (template value clips included, which USD opens lazily) lies in
    ``source``'s folder tree unless allowed (InputError otherwise, before anything is written)."""
    if allow_outside is None:
        allow_outside = outside_allowed()
    if allow_outside:
        return
    root_dir = os.path.realpath(source.parent)
    for layer in stage.GetUsedLayers():
        if layer.anonymous:
            continue
        file = layer.realPath
        if Ar.IsPackageRelativePath(layer.identifier):
            file = Ar.SplitPackageRelativePathOuter(layer.identifier)[0]
        if not file:
            continue
        real = os.path.realpath(file)
        if os.path.commonpath([real, root_dir]) != root_dir:
            raise InputError(
                source,
                f"layer {real} lies outside the input's folder; pass --allow-outside (or set {ALLOW_OUTSIDE_ENV}=1) "
                "to allow it",
            )


MAX_ZIP_RATIO = 100
"""Largest inflated / compressed size of a compressed usdz member kfusd accepts (ordinary data deflates 2-10x;
a zip bomb ~1000x). usdz members should be stored anyway."""


def check_package(source: Path, file: str, where: str) -> None:
    """InputError unless every member of the zip ``file`` is within the limits before anything inflates it: the
    declared sizes together within :func:`kfusd.limits.max_input_bytes` and the memory budget, each stored
    member's data inside the file, each compressed member's ratio within :data:`MAX_ZIP_RATIO`."""
    try:
        with zipfile.ZipFile(file) as z:
            infos = z.infolist()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return  # not a zip: USD says why
    size = os.stat(file).st_size
    total = 0
    for info in infos:
        name = f"{where}: member {info.filename[:100]!r}"
        if info.compress_type == zipfile.ZIP_STORED:
            if info.file_size != info.compress_size or info.header_offset + info.compress_size > size:
                raise InputError(
                    source, f"{name} declares {info.file_size} bytes that the {size}-byte package does not hold"
                )
        elif info.file_size > MAX_ZIP_RATIO * max(info.compress_size, 1):
            raise InputError(
                source,
                f"{name} inflates {info.compress_size} bytes to {info.file_size} "
                f"(over {MAX_ZIP_RATIO}x: a zip bomb?; usdz members should be stored uncompressed)",
            )
        total += info.file_size
    if total > limits.max_input_bytes():
        raise InputError(
            source,
            f"{where}: members add up to {limits.format_bytes(total)}; kfusd reads files up to "
            f"{limits.format_bytes(limits.max_input_bytes())} (set KFUSD_MAX_INPUT_BYTES)",
        )
    limits.check_memory(source, total, f"{where}: its members ({limits.format_bytes(total)})")


def _usdz_problem(path: Path) -> str | None:
    """Why a package USD would not open (USD itself only says "Failed to open layer")."""
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
            if not infos:
                return "the usdz package is empty"
            if any(i.compress_type != zipfile.ZIP_STORED for i in infos):
                return "the usdz package has compressed entries (usdz must be stored uncompressed)"
            if Path(infos[0].filename).suffix.lower() not in (".usd", ".usda", ".usdc"):
                return f"the usdz package's first entry {infos[0].filename!r} is not a USD layer"
            bad = z.testzip()
            if bad is not None:
                return f"the usdz package entry {bad!r} is damaged"
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        return f"not a valid usdz package (damaged or truncated zip: {exc})"
    return None


# --------------------------------------------------------------------------------------------- reading

MIN_TIME_CODES_PER_SECOND = 1e-6
MAX_TIME_CODES_PER_SECOND = 1e6
"""``timeCodesPerSecond`` and ``framesPerSecond`` kfusd accepts (per layer, authored or composed): 1e-6..1e6.
Outside it, seconds (codes / rate) or rates (1 / rate) overflow or lose all precision."""


MIN_METERS_PER_UNIT = 1e-12
MAX_METERS_PER_UNIT = 1e12
"""``metersPerUnit`` kfusd accepts: 1e-12..1e12 (a picometre to a billion kilometres). Outside it the error
metric's squares of unit-converted distances overflow or vanish (1e-300 gives overflow warnings and nonsense)."""


def _layer_name(layer: Sdf.Layer) -> str:
    return layer.realPath or layer.identifier


def check_stage_units(stage: Usd.Stage, source: Path) -> tuple[float, float]:
    """(timeCodesPerSecond, metersPerUnit) of the stage, refused with InputError (exit 2) unless they are finite
    and positive, and the time rates within :data:`MIN_TIME_CODES_PER_SECOND` ..
    :data:`MAX_TIME_CODES_PER_SECOND`. A negative ``metersPerUnit`` would make every error negative (so
    "within tolerance") and mirror a converted skeleton; zero, NaN or inf break every measurement. The time
    rates of every layer the stage uses are checked too (they scale the time of references and sublayers)."""
    rates: list[tuple[str, float, str]] = []
    for layer in stage.GetUsedLayers():
        if layer.HasTimeCodesPerSecond():
            rates.append(("timeCodesPerSecond", float(layer.timeCodesPerSecond), _layer_name(layer)))
        if layer.HasFramesPerSecond():
            rates.append(("framesPerSecond", float(layer.framesPerSecond), _layer_name(layer)))
    rates.append(("timeCodesPerSecond", float(stage.GetTimeCodesPerSecond()), ""))
    rates.append(("framesPerSecond", float(stage.GetFramesPerSecond()), ""))
    for key, value, layer_name in rates:
        where = f"{key} {value!r}" + (f" (layer {layer_name})" if layer_name and _real_name(layer_name, source) else "")
        if not (np.isfinite(value) and value > 0):
            raise InputError(source, f"{where}: it must be a positive, finite number")
        if not MIN_TIME_CODES_PER_SECOND <= value <= MAX_TIME_CODES_PER_SECOND:
            raise InputError(
                source,
                f"{where}: kfusd accepts {MIN_TIME_CODES_PER_SECOND:g} to {MAX_TIME_CODES_PER_SECOND:g} per second",
            )
    meters = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not (np.isfinite(meters) and meters > 0):
        raise InputError(source, f"metersPerUnit {meters!r}: it must be a positive, finite number of metres")
    if not MIN_METERS_PER_UNIT <= meters <= MAX_METERS_PER_UNIT:
        raise InputError(
            source, f"metersPerUnit {meters!r}: kfusd accepts {MIN_METERS_PER_UNIT:g} to {MAX_METERS_PER_UNIT:g} metres"
        )
    return float(stage.GetTimeCodesPerSecond()), meters


def _real_name(layer_name: str, source: Path) -> bool:
    """True when ``layer_name`` is another file than ``source`` (worth naming in the message)."""
    try:
        return os.path.realpath(layer_name) != os.path.realpath(source)
    except (OSError, ValueError):
        return True


def read_stage(stage: Usd.Stage, source: Path) -> ReadResult:
    """Every SkelAnimation of the composed stage as a Clip (named by prim path), in traversal order."""
    tcps, meters = check_stage_units(stage, source)
    up = str(UsdGeom.GetStageUpAxis(stage))
    notes: list[str] = []
    result = ReadResult(Animations(clips=[], source=str(source), format="usd", notes=notes))

    anims: list[Usd.Prim] = []
    skels: list[Usd.Prim] = []
    instance_proxies: list[str] = []
    for prim in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if prim.IsA(UsdSkel.Animation):
            if prim.IsInstanceProxy():
                instance_proxies.append(str(prim.GetPath()))
                continue
            anims.append(prim)
        elif prim.IsA(UsdSkel.Skeleton):
            skels.append(prim)
    for p in instance_proxies:
        notes.append(f"{p}: SkelAnimation inside an instance (instance proxy); not read and left as it is")

    bound: dict[Sdf.Path, list[Usd.Prim]] = {}
    for skel in skels:
        src = UsdSkel.BindingAPI(skel).GetInheritedAnimationSource()
        if src and src.IsValid():
            bound.setdefault(src.GetPath(), []).append(skel)

    if not anims:
        notes.append("no SkelAnimation prims: nothing to reduce")
    for prim in anims:
        clip = _read_animation(prim, bound.get(prim.GetPath(), []), source, tcps, meters, up, notes, result)
        result.animations.clips.append(clip)
    if os.path.realpath(source) in _CONFINED:
        check_used_layers(stage, source, allow_outside=False)
    return result


def _read_animation(
    prim: Usd.Prim,
    skel_prims: list[Usd.Prim],
    source: Path,
    tcps: float,
    meters: float,
    up: str,
    notes: list[str],
    result: ReadResult,
) -> Clip:
    path = str(prim.GetPath())
    anim = UsdSkel.Animation(prim)
    anim_joints = [str(j) for j in (anim.GetJointsAttr().Get() or [])]
    if len(set(anim_joints)) != len(anim_joints):
        raise InputError(source, f"{path}.joints: repeated joint names")
    blend_shapes = [str(b) for b in (anim.GetBlendShapesAttr().Get() or [])]

    if skel_prims:
        skel_prim = skel_prims[0]
        if len(skel_prims) > 1:
            others = ", ".join(str(s.GetPath()) for s in skel_prims[1:])
            notes.append(
                f"{path}: drives several Skeletons; errors are measured on {skel_prim.GetPath()} (also {others})"
            )
        skeleton, anim_to_skel = _bound_skeleton(skel_prim, anim_joints, source, meters, up, path, notes)
    else:
        skeleton, anim_to_skel = _own_skeleton(anim_joints, source, meters, up, path)
        if anim_joints:
            notes.append(f"{path}: not bound to any Skeleton; hierarchy from its own joint paths, identity rest pose")

    tracks: list[Track] = []
    for name, (kind, _, comps) in CHANNELS.items():
        attr = prim.GetAttribute(name)
        if not attr:
            continue
        storage = Storage.FLOAT16 if _is_half(attr) else Storage.FLOAT32  # the authored type, not the schema's
        codes = np.asarray(attr.GetTimeSamples(), dtype=np.float64)
        if codes.size == 0:
            continue  # a default value only: nothing to reduce
        type_name = _authored_type(attr)
        if type_name not in CHANNEL_TYPES[name]:
            raise InputError(
                source,
                f"{path}.{name} is {type_name or 'untyped'}; UsdSkel reads {' / '.join(CHANNEL_TYPES[name])} there",
            )
        if kind is Kind.WEIGHTS:
            names = blend_shapes
            elements = len(blend_shapes) if blend_shapes else None
        else:
            names = anim_joints
            elements = len(anim_joints)
        values = _read_samples(attr, codes, elements, comps or 1, source, path, name, kind)
        if elements is None:
            elements = values.shape[1]
        group = f"{path}.{name}"
        with np.errstate(over="ignore", invalid="ignore"):
            seconds = codes / tcps
        if not np.all(np.isfinite(seconds)):
            raise InputError(source, f"{group}: time codes divided by timeCodesPerSecond are not finite seconds")
        if not np.all(np.diff(seconds) > 0):
            raise InputError(source, f"{group}: time samples collapse to equal times in seconds")
        ids: list[str | None] = []
        if kind is Kind.WEIGHTS:
            tid = group
            tracks.append(Track(tid, -1, kind, seconds, values[:, :, 0], group=group, storage=storage))
            ids = [tid] * elements
        else:
            for e, token in enumerate(names):
                joint = anim_to_skel[e]
                if joint < 0:
                    ids.append(None)
                    continue
                tid = f"{group}:{token}"
                tracks.append(Track(tid, joint, kind, seconds, values[:, e, :], group=group, storage=storage))
                ids.append(tid)
        result.channels[group] = Channel(attr, kind, storage, group, codes, seconds, elements, comps or 1, ids, values)
    own = [result.channels[g] for g in (f"{path}.{name}" for name in CHANNELS) if g in result.channels]
    prior = read_prior(
        prim, notes, lambda: usd_digest((c.attr.GetName(), c.codes, c.values) for c in own), f"{source}: {path}"
    )
    return Clip(name=path, skeleton=skeleton, tracks=tracks, frame_rate=tcps, prior=prior)


PRIOR_KEY = "kfusd"
"""The ``customData`` key of a SkelAnimation under which kfusd records what it spent (see
:func:`kfusd.model.checked_prior`; keys whose value is None are left out, USD dictionaries cannot hold null)."""


def read_prior(
    prim: Usd.Prim, notes: list[str], digest: Callable[[], str] | None = None, where: str | None = None
) -> dict | None:
    """The composed provenance an earlier kfusd run left on a SkelAnimation, or None; a malformed one is ignored
    with a note. With ``digest`` (:func:`kfusd.provenance.usd_digest` of the samples read, computed only when
    there is a provenance), one whose ``keys_sha256`` does not match is dropped with a warning naming ``where``
    (see :func:`kfusd.provenance.verified`)."""
    value = prim.GetCustomDataByKey(PRIOR_KEY)
    if value is None:
        return None
    try:
        prior = checked_prior(value)
    except ValueError as e:
        notes.append(f"{prim.GetPath()}: customData {PRIOR_KEY} ignored ({e}); reduced as if kfusd had not thinned it")
        return None
    return (
        prior
        if digest is None
        else verified(prior, digest(), f"{where or prim.GetPath()}: customData {PRIOR_KEY}", notes)
    )


def _authored_type(attr: Usd.Attribute) -> str:
    """The value type the strongest layer authors for ``attr`` (the schema's when none does): USD composes the
    authored values whatever the schema says, so ``float rotations`` gives floats, not quaternions."""
    for spec in attr.GetPropertyStack(Usd.TimeCode.Default()):
        type_name = getattr(spec, "typeName", None)
        if type_name:
            return str(type_name)
    return str(attr.GetTypeName())


def _is_half(attr: Usd.Attribute) -> bool:
    """Half-precision storage (quath[], half[]...): the writer rounds to float16."""
    return str(attr.GetTypeName()).startswith(("half", "quath"))


def _read_samples(
    attr: Usd.Attribute,
    codes: np.ndarray,
    elements: int | None,
    comps: int,
    source: Path,
    prim_path: str,
    name: str,
    kind: Kind,
) -> np.ndarray:
    """(T, elements, comps) float64 of the composed samples, validated.

    One ``Get`` per time code (usd-core has no composed bulk read; the Gets are ~5 us each), the shape checked per
    sample, the values (finite, non-zero quaternions) checked over all samples at once (:func:`_check_values`).
    The error is the one a sample-by-sample check gives: the first sample in time order with any problem, its
    first problem in the order Get, shape, finite, quaternion length."""
    query = Usd.AttributeQuery(attr)
    out: np.ndarray | None = None
    for i, code in enumerate(codes):
        try:  # the usual sample, without building messages; anything else takes the checked path below
            # a view of the Vt array as stored (half/float/double), widened exactly to float64 by ``out[i] = arr``
            arr = np.asarray(query.Get(float(code)))
        except (Tf.ErrorException, TypeError, ValueError):
            arr = None
        if arr is not None and arr.ndim == 1 and comps == 1:
            arr = arr[:, None]
        if (
            arr is None
            or arr.dtype.kind != "f"
            or arr.ndim != 2
            or arr.shape[1] != comps
            or out is None
            or arr.shape[0] != elements
        ):
            where = f"{prim_path}.{name} at time {code:g}"
            try:
                arr = _sample_array(query, attr, float(code), comps, source, where)
                if out is None:
                    if elements is None:
                        elements = arr.shape[0]
                    # the array below, then per-element track views of it: plan for two float64 copies
                    limits.check_count(
                        source, len(codes) * elements * comps, f"{prim_path}.{name}", bytes_per_element=16
                    )
                    out = np.empty((len(codes), elements, comps), dtype=np.float64)
                if arr.shape[0] != elements:
                    what = "joints" if kind is not Kind.WEIGHTS else "blend shapes"
                    raise InputError(source, f"{where}: {arr.shape[0]} values for {elements} {what}")
            except InputError:
                if out is not None:  # a value problem of an earlier sample comes first
                    _check_values(out[:i], codes, kind, source, f"{prim_path}.{name}")
                raise
        out[i] = arr
    assert out is not None
    _check_values(out, codes, kind, source, f"{prim_path}.{name}")
    return out


def _sample_array(
    query: Usd.AttributeQuery, attr: Usd.Attribute, code: float, comps: int, source: Path, where: str
) -> np.ndarray:
    """One composed sample as (elements, comps) float64; InputError when USD cannot read it or its elements do
    not have ``comps`` components."""
    try:
        raw = query.Get(Usd.TimeCode(code))
    except Tf.ErrorException as exc:
        raise InputError(source, f"{where}: USD cannot read the value: {tf_error_message(exc)[0]}") from None
    if raw is None:
        raise InputError(source, f"{where}: no value")
    try:
        arr = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(source, f"{where}: unexpected value type {attr.GetTypeName()}") from None
    arr = arr.reshape(len(raw), -1) if arr.size else np.zeros((len(raw), comps))
    if arr.shape[1] != comps:
        raise InputError(source, f"{where}: {arr.shape[1]} components per element, expected {comps}")
    return arr


_CHECK_BLOCK = 1 << 20
"""Most numbers :func:`_check_values` tests at once (its temporaries: ~9 bytes per number of a block)."""


def _check_values(values: np.ndarray, codes: np.ndarray, kind: Kind, source: Path, what: str) -> None:
    """InputError for the first sample (in time order) of ``values`` (T, E, C) holding a NaN or infinite number,
    or, for rotations, a quaternion shorter than :data:`_MIN_QUAT_NORM` (the lowest such element named)."""
    n, per = values.shape[0], max(1, values.shape[1] * values.shape[2])
    step = max(1, _CHECK_BLOCK // per)
    for lo in range(0, n, step):
        block = values[lo : lo + step]
        bad = ~np.isfinite(block).reshape(len(block), -1).all(axis=1)
        norms = None
        if kind is Kind.ROTATION and block.shape[1]:
            norms = np.linalg.norm(block, axis=2)
            with np.errstate(invalid="ignore"):
                bad |= (norms < _MIN_QUAT_NORM).any(axis=1)
        if not bad.any():
            continue
        i = int(np.argmax(bad))
        where = f"{what} at time {codes[lo + i]:g}"
        if not np.all(np.isfinite(block[i])):
            raise InputError(source, f"{where}: NaN or infinite value")
        assert norms is not None
        raise InputError(source, f"{where}: zero-length quaternion (element {int(np.argmin(norms[i]))})")


def _bound_skeleton(
    skel_prim: Usd.Prim, anim_joints: list[str], source: Path, meters: float, up: str, anim_path: str, notes: list[str]
) -> tuple[Skeleton, list[int]]:
    """The Skeleton's joints (its order, rest pose) and, per animation joint, its skeleton index (-1: absent)."""
    skel = UsdSkel.Skeleton(skel_prim)
    spath = str(skel_prim.GetPath())
    joints = [str(j) for j in (skel.GetJointsAttr().Get() or [])]
    if len(set(joints)) != len(joints):
        raise InputError(source, f"{spath}.joints: repeated joint names")
    topo = UsdSkel.Topology(joints)
    ok, why = topo.Validate()
    if not ok:
        raise InputError(source, f"{spath}: invalid joint hierarchy: {' '.join(str(why).split())}")
    parents = [int(p) for p in topo.GetParentIndices()]
    index = {name: i for i, name in enumerate(joints)}
    anim_to_skel = [index.get(j, -1) for j in anim_joints]
    missing = [j for j, s in zip(anim_joints, anim_to_skel, strict=True) if s < 0]
    if missing:
        notes.append(
            f"{anim_path}: {len(missing)} animated joint(s) not in Skeleton {spath} (e.g. {missing[0]!r}); "
            "UsdSkel ignores them; their samples are kept as they are"
        )
    rest = skel.GetRestTransformsAttr().Get()
    if rest is not None and len(rest) == len(joints) and len(joints):
        try:
            t, r, s = UsdSkel.DecomposeTransforms(rest)
        except Tf.ErrorException:
            raise InputError(source, f"{spath}.restTransforms: a matrix cannot be decomposed into T, R, S") from None
        t, r, s = np.asarray(t, np.float64), np.asarray(r, np.float64), np.asarray(s, np.float64)
    else:
        t = np.zeros((len(joints), 3))
        r = np.tile([0.0, 0.0, 0.0, 1.0], (len(joints), 1))
        s = np.ones((len(joints), 3))
        if rest is not None and len(rest) != len(joints):
            notes.append(f"{spath}.restTransforms has {len(rest)} matrices for {len(joints)} joints; using identity")
        if set(anim_joints) != set(joints) and joints:
            notes.append(
                f"{spath}: restTransforms unset and {anim_path} animates only some joints; identity rest used "
                "(UsdSkel itself cannot pose such a skeleton)"
            )
    skeleton = Skeleton(
        [Joint(name, parents[i], t[i], r[i], s[i]) for i, name in enumerate(joints)],
        meters_per_unit=meters,
        up_axis=up,
        world_scale=_world_scale(skel_prim, spath, notes),
    )
    return skeleton, anim_to_skel


def _world_scale(skel_prim: Usd.Prim, spath: str, notes: list[str]) -> float:
    """The largest scale of the Skeleton prim's local-to-world transform (its own xform and its ancestors'),
    so that errors are measured in world metres, not skeleton units. A time-varying transform is taken at its
    largest scale over its authored times (and noted)."""
    xf = UsdGeom.Xformable(skel_prim)
    times = [Usd.TimeCode.Default()]
    if xf.TransformMightBeTimeVarying():
        cache_times: set[float] = set()
        prim = skel_prim
        while prim and not prim.IsPseudoRoot():
            x = UsdGeom.Xformable(prim)
            if x:
                cache_times.update(x.GetTimeSamples())
            prim = prim.GetParent()
        times = [Usd.TimeCode(t) for t in sorted(cache_times)] or times
    scale = 0.0
    for tc in times:
        m = np.array(xf.ComputeLocalToWorldTransform(tc), dtype=np.float64)[:3, :3]
        scale = max(scale, float(np.linalg.svd(m, compute_uv=False)[0]))
    if not (np.isfinite(scale) and scale > 0):
        return 1.0
    if abs(scale - 1.0) > 1e-6:
        notes.append(f"{spath}: its world transform scales joints by {scale:.6g}; errors are measured in world metres")
    return scale


def _own_skeleton(
    anim_joints: list[str], source: Path, meters: float, up: str, anim_path: str
) -> tuple[Skeleton, list[int]]:
    """A hierarchy from the animation's joint paths ("a/b" is a child of "a"), parents ordered first."""
    order = sorted(range(len(anim_joints)), key=lambda i: (anim_joints[i].count("/"), i))
    position = {anim_joints[i]: k for k, i in enumerate(order)}
    joints = []
    for i in order:
        name = anim_joints[i]
        parent = -1
        p = name.rsplit("/", 1)[0] if "/" in name else None
        while p is not None and parent < 0:
            parent = position.get(p, -1)
            p = p.rsplit("/", 1)[0] if "/" in p else None
        joints.append(Joint(name, parent))
    anim_to_skel = [position[j] for j in anim_joints]
    return Skeleton(joints, meters_per_unit=meters, up_axis=up), anim_to_skel
