"""Write thinned SkelAnimation samples back into USD layers (the policy is documented in :mod:`kfusd.io.usd`)."""

from __future__ import annotations

import contextlib
import errno
import os
import re
import struct
import tempfile
import zipfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Ar, Sdf, Tf, Usd

from kfusd.errors import InputError, UsageError
from kfusd.io.atomic import atomic_path
from kfusd.io.usd_read import PRIOR_KEY, USD_SUFFIXES, Channel, tf_error_message
from kfusd.model import Clip, Kind, Track, checked_prior
from kfusd.provenance import DIGEST_KEY, usd_digest

# Sdf value type name -> numpy dtype its arrays are built from
_DTYPES = {
    "quatf[]": np.float32,
    "quatd[]": np.float64,
    "quath[]": np.float16,
    "float3[]": np.float32,
    "double3[]": np.float64,
    "half3[]": np.float16,
    "float[]": np.float32,
    "double[]": np.float64,
    "half[]": np.float16,
}

_USDZ_ALIGN = 64
_USDZ_PAD_ID = 0x1986
"""Zip extra-field id usd-core itself uses to pad usdz entries to 64-byte alignment."""


@dataclass
class Samples:
    """New samples for one channel, in the stage's (composed) time codes."""

    channel: Channel
    codes: np.ndarray
    values: np.ndarray
    """(N, elements, components) float64."""
    original: np.ndarray
    """Per new code, the index of the identical original sample, or -1 for a new time."""
    prior: dict | None = None
    """The clip's provenance (:attr:`kfusd.model.Clip.prior`), recorded beside these samples."""


@dataclass
class Edit:
    """Replace every time sample of one attribute spec of one layer."""

    spec_path: Sdf.Path
    codes: list[float]
    """Layer-local time codes."""
    values: np.ndarray
    type_name: Sdf.ValueTypeName
    variability: Sdf.Variability = Sdf.VariabilityVarying
    prior: dict | None = None
    """Provenance to record as ``customData["kfusd"]`` on the prim spec of ``spec_path`` (None: remove one)."""


@dataclass
class Plan:
    """What to write: the output root, loose copies of other layers, replaced package members."""

    root_edits: list[Edit] = field(default_factory=list)
    layer_edits: dict[str, list[Edit]] = field(default_factory=dict)
    """By source layer identifier (loose copies and package members)."""
    copies: dict[str, Path] = field(default_factory=dict)
    """Source layer identifier -> where its thinned copy goes (loose layers only)."""
    members: dict[str, str] = field(default_factory=dict)
    """Source layer identifier -> its file name inside the input package (usdz input only)."""
    notes: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------------------------- samples


def new_samples(channel: Channel, tracks: dict[str, Track], tcps: float) -> Samples | None:
    """Assemble one channel's arrays from the clip's tracks; None if the clip has no track of it or its tracks
    hold exactly the samples read.

    Elements without a track in the clip (tracks left out, joints not in the Skeleton) take the original composed
    value at each new time, evaluated by USD.
    """
    present = [tracks[tid] for tid in dict.fromkeys(t for t in channel.track_ids if t is not None) if tid in tracks]
    if not present:
        return None
    times = present[0].times
    for t in present[1:]:
        if not np.array_equal(t.times, times):
            raise ValueError(f"{channel.group}: tracks {present[0].id} and {t.id} must share key times")
    codes, original = _codes_for(channel, times, tcps)
    values = np.empty((len(times), channel.elements, channel.components), dtype=np.float64)
    filled = np.zeros(channel.elements, dtype=bool)
    for e, tid in enumerate(channel.track_ids):
        if tid is None or tid not in tracks:
            continue
        tr = tracks[tid]
        if channel.kind is Kind.WEIGHTS:
            if tr.values.shape[1] != channel.elements:
                raise ValueError(f"{tid}: {tr.values.shape[1]} weights, the attribute has {channel.elements}")
            values[:, :, 0] = tr.values
            filled[:] = True
            break
        if tr.values.shape[1] != channel.components:
            raise ValueError(f"{tid}: {tr.values.shape[1]} components, expected {channel.components}")
        values[:, e, :] = tr.values
        filled[e] = True
    if not filled.all():
        query = Usd.AttributeQuery(channel.attr)
        for i, code in enumerate(codes):
            arr = np.asarray(query.Get(Usd.TimeCode(float(code))), dtype=np.float64).reshape(channel.elements, -1)
            values[i, ~filled] = arr[~filled]
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{channel.group}: NaN or infinite values to write")
    if (
        len(codes) == len(channel.codes)
        and np.array_equal(original, np.arange(len(codes)))
        and np.array_equal(_rounded(values, channel), _rounded(channel.values, channel))
    ):
        return None  # exactly the samples read: leave the attribute (and its source layer) alone
    return Samples(channel, codes, values, original)


def _rounded(values: np.ndarray, channel: Channel) -> np.ndarray:
    """Values as the attribute stores them (half or float)."""
    dtype = _DTYPES.get(str(channel.attr.GetTypeName()), np.float64)
    return values.astype(dtype)


def _codes_for(channel: Channel, seconds: np.ndarray, tcps: float) -> tuple[np.ndarray, np.ndarray]:
    """Stage time codes for ``seconds``: the exact original code where a time is an original sample's time (so a
    round trip keeps codes such as 3023.000158 and clip jump pairs t-eps, t bit for bit), else seconds * tcps."""
    codes = np.asarray(seconds, dtype=np.float64) * tcps
    original = np.full(len(codes), -1, dtype=np.int64)
    if channel.codes.size == 0:
        return codes, original
    seconds = np.asarray(seconds, dtype=np.float64)
    n = len(channel.seconds)
    idx = np.searchsorted(channel.seconds, seconds)
    # the nearer of the original samples just before and at/after each time (the earlier one on a tie)
    below, above = idx - 1, idx
    d_below = np.where(below >= 0, np.abs(channel.seconds[np.clip(below, 0, n - 1)] - seconds) * tcps, np.inf)
    d_above = np.where(above < n, np.abs(channel.seconds[np.clip(above, 0, n - 1)] - seconds) * tcps, np.inf)
    take_above = d_above < d_below
    best = np.where(take_above, above, below)
    best_d = np.where(take_above, d_above, d_below)
    tol = np.maximum(1e-9, 16 * np.spacing(np.abs(codes)))
    hit = best_d <= tol
    codes[hit] = channel.codes[best[hit]]
    original[hit] = best[hit]
    if not np.all(np.diff(codes) > 0):
        raise ValueError(f"{channel.group}: key times map to non-increasing time codes")
    return codes, original


# --------------------------------------------------------------------------------------------- planning


def plan(stage: Usd.Stage, samples: list[Samples], dest: Path, is_package: bool, channels: dict[str, Channel]) -> Plan:
    """Decide, per channel, which layer gets the new samples and where every written file goes.

    ``channels`` are all of the document's channels: a source spec that several of them compose from (an
    inherited class, one file referenced twice) is never edited, since that would change the others too.
    """
    root = stage.GetRootLayer()
    out = Plan()
    session_ids = {lyr.identifier for lyr in _session_layers(stage)}
    users: dict[tuple[str, str], list[str]] = {}
    for group, ch in channels.items():
        src = _sample_source(ch.attr, ch.codes)
        if src is not None:
            users.setdefault((src[0].identifier, str(src[1])), []).append(group)
    pending: list[tuple[Samples, Sdf.Layer, Sdf.Path, Sdf.LayerOffset]] = []
    for smp in samples:
        attr = smp.channel.attr
        where = _sample_source(attr, smp.channel.codes)
        if where is not None:
            sharing = [g for g in users.get((where[0].identifier, str(where[1])), []) if g != smp.channel.group]
            if sharing:
                _override(out, smp, f"{smp.channel.group}: shares its source samples ({where[1]}) with {sharing[0]}")
                continue
        if where is None:
            info = attr.GetResolveInfo(Usd.TimeCode(float(smp.channel.codes[0])))
            why = (
                "come from value clips"
                if info.GetSource() == Usd.ResolveInfoSourceValueClips
                else "cannot be traced to one layer's samples"
            )
            _override(out, smp, f"{smp.channel.group}: samples {why}")
            continue
        layer, spec_path, offset = where
        if layer == root:
            out.root_edits.append(_edit(smp, spec_path, offset, layer))
            continue
        pending.append((smp, layer, spec_path, offset))

    referrers = _referrers(stage) if pending else {}
    taken = {_real(dest)} | {_real(Path(p)) for p in _used_files(stage)}
    for smp, layer, spec_path, offset in pending:
        group = smp.channel.group
        if layer.identifier in session_ids:
            _override(out, smp, f"{group}: samples are in the stage's session layer")
            continue
        if layer.anonymous:
            _override(out, smp, f"{group}: samples are in an in-memory layer ({layer.identifier})")
            continue
        if Ar.IsPackageRelativePath(layer.identifier):
            outer, inner = Ar.SplitPackageRelativePathOuter(layer.identifier)
            if is_package and _same_file(outer, root.realPath):
                out.members[layer.identifier] = inner
                out.layer_edits.setdefault(layer.identifier, []).append(_edit(smp, spec_path, offset, layer))
                continue
            _override(out, smp, f"{group}: samples are inside another package ({outer})")
            continue
        if is_package:
            _override(out, smp, f"{group}: samples are in {layer.realPath}, outside the package")
            continue
        chain = _chain_to_root(layer, root, referrers)
        if chain is None:
            _override(out, smp, f"{group}: {layer.realPath} is reached through a layer kfusd cannot copy")
            continue
        for lyr in chain:
            if lyr.identifier not in out.copies:
                out.copies[lyr.identifier] = _copy_name(lyr, dest, taken)
        out.layer_edits.setdefault(layer.identifier, []).append(_edit(smp, spec_path, offset, layer))
    for ident, target in out.copies.items():
        edits = out.layer_edits.get(ident)
        what = f"thinned samples of {len(edits)} attribute(s)" if edits else "arcs retargeted to thinned copies"
        out.notes.append(f"wrote {target.name}: copy of {Sdf.Layer.Find(ident).realPath} with {what}")
        if os.path.lexists(target):
            out.notes.append(f"replaced {target.name} (this output's copy, written before)")
    for ident in out.members:
        out.notes.append(f"replaced package member {out.members[ident]} with its thinned copy")
    return out


def _override(out: Plan, smp: Samples, why: str) -> None:
    """Write the samples as an opinion in the output root layer at the stage path (strongest but the session)."""
    attr = smp.channel.attr
    out.root_edits.append(
        Edit(
            attr.GetPath(),
            [float(c) for c in smp.codes],
            smp.values,
            attr.GetTypeName(),
            attr.GetVariability(),
            smp.prior,
        )
    )
    out.notes.append(f"{why}; thinned samples written as an override in the output's root layer, source left as is")


def _edit(smp: Samples, spec_path: Sdf.Path, offset: Sdf.LayerOffset, layer: Sdf.Layer) -> Edit:
    """An Edit in the source layer's own time codes (inverse of the layer -> stage offset)."""
    local = sorted(layer.ListTimeSamplesForPath(spec_path))
    inverse = offset.GetInverse()
    codes = []
    for code, k in zip(smp.codes, smp.original, strict=True):
        codes.append(float(local[k]) if k >= 0 else float(inverse * float(code)))
    spec = layer.GetAttributeAtPath(spec_path)
    return Edit(spec_path, codes, smp.values, spec.typeName, spec.variability, smp.prior)


def _sample_source(attr: Usd.Attribute, codes: np.ndarray) -> tuple[Sdf.Layer, Sdf.Path, Sdf.LayerOffset] | None:
    """The (layer, spec path, layer-to-stage offset) whose time samples are the composed samples, when the
    composed samples are exactly that spec's samples mapped through the offset; else None (value clips...)."""
    info = attr.GetResolveInfo(Usd.TimeCode(float(codes[0])))
    if info.GetSource() != Usd.ResolveInfoSourceTimeSamples:
        return None
    for spec, offset in attr.GetPropertyStackWithLayerOffsets(Usd.TimeCode.Default()):
        layer = spec.layer
        local = sorted(layer.ListTimeSamplesForPath(spec.path))
        if not local:
            continue
        if offset.IsIdentity():
            mapped = np.asarray(local, dtype=np.float64)
        else:
            mapped = np.array([offset * float(t) for t in local], dtype=np.float64)
        if len(mapped) == len(codes) and np.allclose(mapped, codes, rtol=0, atol=1e-9 * max(1.0, np.abs(codes).max())):
            return layer, spec.path, offset
        return None
    return None


def _session_layers(stage: Usd.Stage) -> list[Sdf.Layer]:
    s = stage.GetSessionLayer()
    if not s:
        return []
    out = [s]
    for p in s.subLayerPaths:
        lyr = Sdf.Layer.Find(Sdf.ComputeAssetPathRelativeToLayer(s, p))
        if lyr:
            out.append(lyr)
    return out


def _referrers(stage: Usd.Stage) -> dict[str, list[Sdf.Layer]]:
    """Layer identifier -> the used layers whose composition arcs (sublayers, references, payloads) name it."""
    out: dict[str, list[Sdf.Layer]] = {}
    for lyr in stage.GetUsedLayers():
        for asset in lyr.GetCompositionAssetDependencies():
            target = _resolve_layer(lyr, asset)
            if target is not None and target != lyr:
                out.setdefault(target.identifier, []).append(lyr)
    return out


def _resolve_layer(anchor: Sdf.Layer, asset: str) -> Sdf.Layer | None:
    if not asset:
        return None
    return Sdf.Layer.Find(Sdf.ComputeAssetPathRelativeToLayer(anchor, asset))


def _chain_to_root(layer: Sdf.Layer, root: Sdf.Layer, referrers: dict[str, list[Sdf.Layer]]) -> list[Sdf.Layer] | None:
    """``layer`` and every layer between it and the root that must be copied so that the output root reaches the
    copy; None when one of them is not a loose file (in-memory, in a package) or the layer is unreachable."""
    chain: list[Sdf.Layer] = []
    seen: set[str] = set()
    todo = [layer]
    reaches_root = False
    while todo:
        lyr = todo.pop()
        if lyr.identifier in seen:
            continue
        seen.add(lyr.identifier)
        if lyr == root:
            reaches_root = True
            continue
        if lyr.anonymous or Ar.IsPackageRelativePath(lyr.identifier) or not lyr.realPath:
            return None
        chain.append(lyr)
        todo.extend(referrers.get(lyr.identifier, []))
    return chain if reaches_root else None


def _copy_name(layer: Sdf.Layer, dest: Path, taken: set[str]) -> Path:
    """Where the thinned copy of ``layer`` goes for the output ``dest``: ``<dest stem>.<layer stem>.kf<suffix>``
    beside ``dest`` (``shot.kf.anim.usda`` for the default output ``shot.kf.usda``, ``shot5.anim.kf.usda`` for
    ``-o shot5.usda``, ``shot.anim.kf.usda`` in place), so that outputs of different shots sharing one layer never
    share (and never replace) each other's copy, and a rerun of one output replaces its own. A name that is an
    input, already used, or a file that exists while ``dest`` does not (so it is not this output's earlier copy)
    is passed over: ``.2``, ``.3``... before the suffix."""
    src = Path(layer.realPath)
    mark = "" if re.search(r"\.kf\d*$", dest.stem) else ".kf"
    rerun = os.path.lexists(dest)
    n = 1
    while True:
        cand = dest.parent / f"{dest.stem}.{src.stem}{mark}{'' if n == 1 else f'.{n}'}{src.suffix}"
        if _real(cand) not in taken and (rerun or not os.path.lexists(cand)):
            taken.add(_real(cand))
            return cand
        n += 1


def _used_files(stage: Usd.Stage) -> list[str]:
    out = []
    for lyr in stage.GetUsedLayers():
        if lyr.anonymous:
            continue
        path = lyr.realPath
        if Ar.IsPackageRelativePath(lyr.identifier):
            path = Ar.SplitPackageRelativePathOuter(lyr.identifier)[0]
        if path:
            out.append(path)
    return out


def _real(p: Path | str) -> str:
    return os.path.realpath(os.fspath(p))


def _same_file(a: str, b: str) -> bool:
    return bool(a) and bool(b) and _real(a) == _real(b)


# --------------------------------------------------------------------------------------------- writing


def check_dest(stage: Usd.Stage, dest: Path, is_package: bool) -> None:
    """UsageError unless ``dest`` is a USD path of the input's kind in an existing folder, and is not one of the
    layers the root uses (the root itself may be replaced: that is an in-place write, which the caller decides)."""
    suffix = dest.suffix.lower()
    if suffix not in USD_SUFFIXES:
        raise UsageError(dest, f"output must end in one of {', '.join(USD_SUFFIXES)}")
    if is_package != (suffix == ".usdz"):
        kind = "a .usdz package" if is_package else "a loose layer (.usda/.usdc/.usd)"
        raise UsageError(dest, f"the input is {kind}; write the same kind")
    if not dest.parent.is_dir():
        raise UsageError(dest, "output folder does not exist")
    root = stage.GetRootLayer()
    root_file = Ar.SplitPackageRelativePathOuter(root.identifier)[0] if is_package else root.realPath
    others = {_real(p) for p in _used_files(stage)} - ({_real(root_file)} if root_file else set())
    if _real(dest) in others:
        raise UsageError(dest, "is a layer the input uses (not its root); kfusd never overwrites those")


def write(stage: Usd.Stage, the_plan: Plan, dest: Path, is_package: bool) -> list[Path]:
    """Write every file of ``the_plan``: all to temporary files first, then each renamed into place."""
    root = stage.GetRootLayer()
    written: list[Path] = []
    with contextlib.ExitStack() as stack:
        if is_package:
            tmp = stack.enter_context(atomic_path(dest))
            _write_package(root, the_plan, tmp)
            written.append(dest)
        else:
            tmp = stack.enter_context(atomic_path(dest))
            remap = _asset_remapper(root, dest, the_plan.copies)
            _export(root, tmp, the_plan.root_edits, remap, _loose_format(root, dest))
            written.append(dest)
            for ident, target in the_plan.copies.items():
                src = Sdf.Layer.Find(ident)
                tmp = stack.enter_context(atomic_path(target))
                remap = _asset_remapper(src, target, the_plan.copies)
                _export(src, tmp, the_plan.layer_edits.get(ident, []), remap, _loose_format(src, target))
                written.append(target)
    own = {_real(p) for p in _used_files(stage)}
    for p in written:
        if _real(p) not in own:  # an in-place write leaves this stage as it was read
            _reload_if_open(p)
    return written


def _export(src: Sdf.Layer, tmp: Path, edits: list[Edit], remap: Callable[[str], str] | None, fmt: str | None) -> None:
    """Copy ``src`` (all content and layer metadata), re-anchor asset paths, apply ``edits``, export to ``tmp``."""
    layer = Sdf.Layer.CreateAnonymous(f".{fmt}" if fmt else tmp.suffix)
    layer.TransferContent(src)
    if remap is not None:
        # usd-core 26.11: ModifyAssetPaths resets the offset of every sublayer whose path it changes; put them back
        from pxr import UsdUtils  # 0.025 s to import: only for an output whose asset paths need re-anchoring

        offsets = list(layer.subLayerOffsets)
        UsdUtils.ModifyAssetPaths(layer, remap)
        if len(layer.subLayerPaths) == len(offsets):
            for i, off in enumerate(offsets):
                if layer.subLayerOffsets[i] != off:
                    layer.subLayerOffsets[i] = off
    apply_edits(layer, edits)
    args = {"format": fmt} if fmt and tmp.suffix.lower() == ".usd" else {}
    try:
        ok = layer.Export(str(tmp), comment="", args=args)
    except Tf.ErrorException as exc:
        raise usd_write_error(tmp, exc) from None
    if not ok:
        raise OSError(f"USD could not write {tmp.name}")


def usd_write_error(tmp: Path, exc: BaseException) -> OSError:
    """One short OSError for a failed usd-core write (a full disk, a file-size limit, a read-only folder), instead
    of the megabytes of repeated pxr errors the exception carries: its first error, shortened, with the errno
    when the text names one (so the CLI can say "no space left" like for any other write)."""
    msg, _ = tf_error_message(exc)
    text = str(exc) if len(str(exc)) < 1_000_000 else str(exc)[:1_000_000]
    code = None
    for number, words in (
        (errno.ENOSPC, "No space left"),
        (errno.EFBIG, "File too large"),
        (errno.EROFS, "Read-only file system"),
        (errno.EACCES, "Permission denied"),
        (errno.EDQUOT, "Disk quota exceeded"),
    ):
        if words.lower() in text.lower():
            code = number
            msg = os.strerror(number)
            break
    return (
        OSError(code, f"USD could not write {tmp.name}: {msg}")
        if code
        else OSError(f"USD could not write {tmp.name}: {msg}")
    )


def apply_edits(layer: Sdf.Layer, edits: list[Edit]) -> None:
    """Replace the time samples of each edited attribute spec (creating ``over`` specs where needed)."""
    for e in edits:
        if layer.GetAttributeAtPath(e.spec_path) is None:
            prim = Sdf.CreatePrimInLayer(layer, e.spec_path.GetPrimOrPrimVariantSelectionPath())
            Sdf.AttributeSpec(prim, e.spec_path.name, e.type_name, e.variability)
    with Sdf.ChangeBlock():
        for e in edits:
            vt_type = e.type_name.type.pythonClass
            dtype = _DTYPES.get(str(e.type_name))
            if vt_type is None or dtype is None:
                raise InputError(layer.identifier, f"{e.spec_path}: cannot write values of type {e.type_name}")
            # all old samples at once (one EraseTimeSample per sample cost 13 us each in a usdc copy; same layer)
            layer.GetAttributeAtPath(e.spec_path).ClearInfo("timeSamples")
            stored = np.ascontiguousarray(e.values[:, :, 0] if e.values.shape[2] == 1 else e.values, dtype=dtype)
            for code, arr in zip(e.codes, stored, strict=True):  # rows of a C-contiguous array: no copies
                layer.SetTimeSample(e.spec_path, code, vt_type.FromNumpy(arr))
        for e in edits:
            _record_prior(layer.GetPrimAtPath(e.spec_path.GetPrimPath()), e.prior)


def _record_prior(prim: Sdf.PrimSpec, prior: dict | None) -> None:
    """``customData["kfusd"]`` of the prim spec whose samples were replaced becomes ``prior`` (its None values
    left out); other customData stays. A None prior removes an entry read from the file (it described other
    samples)."""
    data = dict(prim.customData)
    if prior is None:
        if PRIOR_KEY not in data:
            return
        del data[PRIOR_KEY]
    else:
        data[PRIOR_KEY] = {k: v for k, v in checked_prior(prior).items() if v is not None}
    if data:
        prim.customData = data
    else:
        prim.ClearInfo("customData")


def _loose_format(src: Sdf.Layer, dest: Path) -> str | None:
    """For a ``.usd`` output, the encoding of the source ("usda" or "usdc"); else None (the suffix decides)."""
    if dest.suffix.lower() != ".usd":
        return None
    fmt = src.GetFileFormat().formatId
    if fmt == "usd":
        try:
            with open(src.realPath, "rb") as f:
                return "usdc" if f.read(8) == b"PXR-USDC" else "usda"
        except OSError:
            return "usdc"
    return fmt if fmt in ("usda", "usdc") else "usdc"


def _asset_remapper(src: Sdf.Layer, target: Path, copies: dict[str, Path]) -> Callable[[str], str] | None:
    """A ModifyAssetPaths callback for a copy of ``src`` written at ``target``: arcs to copied layers point to the
    copies; relative paths to existing files are re-anchored when the copy lives in another folder."""
    src_dir = Path(src.realPath).parent if src.realPath and not src.anonymous else None
    new_dir = target.parent
    moved = src_dir is None or _real(src_dir) != _real(new_dir)
    if not copies and not moved:
        return None

    def remap(asset: str) -> str:
        if not asset or Ar.IsPackageRelativePath(asset) or "`" in asset or ":" in asset.split("/")[0]:
            return asset
        resolved = Sdf.ComputeAssetPathRelativeToLayer(src, asset) if src_dir is not None else asset
        lyr = Sdf.Layer.Find(resolved)
        if lyr is not None and lyr.identifier in copies:
            return _relative(copies[lyr.identifier], new_dir)
        if moved and src_dir is not None and not os.path.isabs(asset):
            absolute = Path(resolved)
            if absolute.parent.is_dir() and (absolute.exists() or "<UDIM>" in asset):
                return _relative(absolute, new_dir)
        return asset

    return remap


def _relative(path: Path, folder: Path) -> str:
    rel = os.path.relpath(_real(path), _real(folder)).replace(os.sep, "/")
    return rel if rel.startswith("../") else f"./{rel}"


def _write_package(root: Sdf.Layer, the_plan: Plan, tmp: Path) -> None:
    """Re-package the input usdz with its root layer (and any edited member layers) replaced; every other entry
    is copied byte for byte, in the original order and with the original timestamps."""
    package = root.realPath
    try:
        zin = zipfile.ZipFile(package)
    except (OSError, zipfile.BadZipFile) as exc:
        raise InputError(package, f"cannot read the package: {exc}") from None
    with zin, tempfile.TemporaryDirectory(prefix="kfusd-usdz-") as work:
        infos = zin.infolist()
        if not infos:
            raise InputError(package, "empty package")
        replaced: dict[str, bytes] = {}
        root_name = infos[0].filename
        replaced[root_name] = _export_member(root, root_name, the_plan.root_edits, Path(work))
        for ident, inner in the_plan.members.items():
            src = Sdf.Layer.Find(ident)
            replaced[inner] = _export_member(src, inner, the_plan.layer_edits.get(ident, []), Path(work))
        # one member in memory at a time (not the whole package); members are size-checked before (preflight)
        entries = ((i, replaced[i.filename] if i.filename in replaced else zin.read(i)) for i in infos)
        _write_zip(tmp, entries)


def _export_member(src: Sdf.Layer, name: str, edits: list[Edit], work: Path) -> bytes:
    out = work / f"{len(list(work.iterdir()))}{Path(name).suffix}"
    _export(src, out, edits, None, _loose_format(src, Path(name)))
    return out.read_bytes()


def _write_zip(dest: Path, entries: Iterable[tuple[zipfile.ZipInfo, bytes]]) -> None:
    """An uncompressed zip whose file data start on 64-byte boundaries (the usdz rules), deterministic."""
    with zipfile.ZipFile(dest, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as z:
        for src_info, data in entries:
            info = zipfile.ZipInfo(src_info.filename, date_time=src_info.date_time)
            info.compress_type = zipfile.ZIP_STORED
            info.create_system = src_info.create_system
            info.external_attr = src_info.external_attr
            assert z.fp is not None
            start = z.fp.tell() + 30 + len(info.filename.encode("utf-8"))
            pad = (-start) % _USDZ_ALIGN
            if 0 < pad < 4:
                pad += _USDZ_ALIGN
            info.extra = struct.pack("<HH", _USDZ_PAD_ID, pad - 4) + bytes(pad - 4) if pad else b""
            z.writestr(info, data)


def _reload_if_open(path: Path) -> None:
    """A layer of this name already open in this process (an earlier output) would be stale: reload it."""
    lyr = Sdf.Layer.Find(str(path))
    if lyr is not None:
        with contextlib.suppress(Exception):
            lyr.Reload(force=True)


def samples_for_clips(
    channels: dict[str, Channel], known: dict[str, list[str]], clips: list[Clip], tcps: float
) -> list[Samples]:
    """The new samples of every channel the given clips carry tracks for (matched by clip name and track id)."""
    out: list[Samples] = []
    for clip in clips:
        if clip.name not in known:
            raise ValueError(f"clip {clip.name!r} is not an animation of this document")
        tracks = {t.id: t for t in clip.tracks}
        ids = {tid for g in known[clip.name] for tid in channels[g].track_ids if tid is not None}
        unknown = sorted(set(tracks) - ids)
        if unknown:
            raise ValueError(f"clip {clip.name!r}: unknown track id {unknown[0]!r}")
        written = [(g, new_samples(channels[g], tracks, tcps)) for g in known[clip.name]]
        prior = None
        if clip.prior is not None:  # the digest of the samples as the output composes them (kfusd.provenance)
            keys = [
                (channels[g].attr.GetName(), channels[g].codes, channels[g].values) for g, smp in written if not smp
            ]
            keys += [
                (smp.channel.attr.GetName(), smp.codes, _rounded(smp.values, smp.channel)) for _, smp in written if smp
            ]
            prior = {**checked_prior(clip.prior), DIGEST_KEY: usd_digest(keys)}
        for _, smp in written:
            if smp is not None:
                smp.prior = prior
                out.append(smp)
    return out
