"""Format conversion through the neutral model: BVH to USD or glTF, USD to glTF, glTF to USD.

The writers build new files from a :class:`~kfusd.model.Clip` (they do not patch a source document):
:func:`write_usd` (UsdSkel: Skeleton, SkelAnimation, skinned bone mesh) and :func:`write_gltf` (joint nodes,
skin, skinned bone mesh, one animation). :func:`regroup` gives a clip the key-sharing groups and storage of an
output format, so a reducer can work on it before writing. :func:`convert` picks reader and writer by the
file extensions:

====================  =====================================
input                 outputs
====================  =====================================
``.bvh``              ``.usda .usdc .usd .usdz .glb .gltf``
``.usda .usdc .usd``  ``.glb .gltf``
``.usdz``             ``.glb .gltf``
``.glb .gltf``        ``.usda .usdc .usd .usdz``
====================  =====================================

Which clip of a USD or glTF file is converted (:func:`load_clip`): USD, the first SkelAnimation that a
Skeleton binds and that animates joints (its Skeleton gives the hierarchy and rest pose, and the Skeleton's
world transform, from its own and its parents' xformOps, is applied to the root joints, or becomes an extra
animated root joint ``<Skeleton>_xform`` when those xformOps are time-sampled); glTF, the first
animation that animates a joint of a skin, over that skin's joints plus their ancestor nodes (so joint world
positions are kept), with the morph weights of the nodes the skin deforms. Joint world positions are kept:
USD skeleton space (times metersPerUnit) equals glTF world space in metres, up to the Z-up to Y-up turn the
glTF writer applies.

The compress flow writes an output of another format than its input through this module (data flows one way:
``kfusd.io`` never imports it): :func:`clips_for` gives the clip to thin, regrouped for the output format, and
:func:`save_as` writes the thinned clip. Every file written here records the clip's provenance
(:attr:`~kfusd.model.Clip.prior`): a thinned clip's as the reducer set it, a plain conversion's from
:func:`with_conversion_provenance` (error ~0, the original's sample rate), with the digest of the keys written
(``keys_sha256``, :mod:`kfusd.provenance`), so that compressing the output later stays within the bound from the
original, verified. :mod:`kfusd.convert.match` matches a converted file back to its
source for ``kfusd check --against``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from kfusd.convert.regroup import regroup
from kfusd.convert.rig import add_parent_joint, apply_parent_transform, restrict
from kfusd.convert.to_gltf import GLTF_EXTENSIONS, write_gltf
from kfusd.convert.to_usd import USD_EXTENSIONS, check_joint_paths, time_codes, write_usd
from kfusd.convert.web import objective, plan_converted, web_storage
from kfusd.errors import InputError, UsageError
from kfusd.io import Document, open_document
from kfusd.io.gltf_read import load_container, node_forest
from kfusd.metric import measure
from kfusd.model import PRIOR_VERSION, Clip, Kind
from kfusd.options import quantize_share
from kfusd.reduce.clip import reduce_clip, uniform_rate

if TYPE_CHECKING:
    from pxr import Usd

    from kfusd.options import CompressOptions

__all__ = ["clips_for", "convert", "load_clip", "regroup", "save_as", "write_gltf", "write_usd"]

BVH_EXTENSIONS = (".bvh",)
CONVERSIONS = {("bvh", "usd"), ("bvh", "gltf"), ("usd", "gltf"), ("gltf", "usd")}
WRITTEN_FORMATS = ".usda, .usdc, .usd, .usdz, .glb or .gltf"
"""What kfusd writes (it reads BVH but never writes it), for messages."""


def file_format(path: Path) -> str | None:
    """ "bvh", "usd" or "gltf" by extension (case-insensitive), else None."""
    ext = path.suffix.lower()
    for fmt, exts in (("bvh", BVH_EXTENSIONS), ("usd", USD_EXTENSIONS), ("gltf", GLTF_EXTENSIONS)):
        if ext in exts:
            return fmt
    return None


def convert(
    src: str | Path,
    dest: str | Path,
    *,
    units: float | str = "auto",
    compress: CompressOptions | None = None,
) -> list[str]:
    """Convert ``src`` to ``dest``, formats chosen by extension (see the module). Returns notes for the user, the
    first saying what was written (:func:`conversion_summary`).

    ``units``: metres per BVH unit, or "auto" (the BVH reader's guess); ignored for USD and glTF input, which
    state their own. ``compress``: also thin the keys with these options (the clip is regrouped for the output
    format first, then reduced by :func:`kfusd.reduce.clip.reduce_clip`); a glTF output is stored as
    ``kfusd compress`` stores one (:mod:`kfusd.convert.web`: quantized by default within the bound, float with
    ``quantize=False``, EXT_meshopt_compression with ``meshopt=True``). Raises UsageError for an unsupported pair
    of extensions or ``dest`` equal to ``src``, and InputError for an unreadable input, one without a
    convertible clip, or a USD ``dest`` whose joint paths would outgrow the input
    (:func:`kfusd.convert.to_usd.check_joint_paths`; nothing is written).
    """
    src, dest = Path(src), Path(dest)
    src_fmt, dest_fmt = file_format(src), file_format(dest)
    if src_fmt is None:
        raise UsageError(src, "unknown input format: expected .bvh, .usd/.usda/.usdc/.usdz, .glb or .gltf")
    if dest_fmt is None:
        raise UsageError(dest, "unknown output format: expected .usd/.usda/.usdc/.usdz, .glb or .gltf")
    if (src_fmt, dest_fmt) not in CONVERSIONS:
        raise UsageError(
            dest, f"cannot convert {src_fmt} to {dest_fmt}: kfusd converts bvh to usd/gltf, usd to gltf, gltf to usd"
        )
    if dest.exists() and src.exists() and dest.resolve() == src.resolve():
        raise UsageError(dest, "the output would overwrite the input")
    document, clip, notes = _open_clip(src, units=units if src_fmt == "bvh" else "auto")
    if dest_fmt == "usd":
        check_joint_paths(clip.skeleton, src, source_bytes(document))
    converted, web = None, None
    if compress is not None:
        web = web_storage(compress, dest_fmt == "gltf")  # stored as kfusd compress stores a glTF output
        reserve = quantize_share(web.meshopt) if web is not None else 0.0
        result = reduce_clip(
            regroup(clip, dest_fmt), compress.for_output(dest_fmt == "gltf"), reserve=reserve, objective=objective(web)
        )
        result.reduced = with_output_rate(result.reduced, result.original, dest_fmt)
        if web is not None:
            result, converted = plan_converted(result, dest, web)
        worst = result.error.position_max_m * 1000.0
        where = f" at {result.error.position_max_joint}" if result.error.position_max_joint else ""
        bound = getattr(result.options, "max_error_m", None)
        bounded = result.paper is None and bound is not None and math.isfinite(bound)  # the paper method has none
        within = f" (bound {bound * 1000.0:.3g} mm)" if bounded else ""
        notes.append(
            f"keys thinned from {result.original.keys} to {result.reduced.keys}, max position error {worst:.3g} mm"
            f"{where}{within}"
        )
        notes += result.notes + (result.storage.notes if result.storage is not None else [])
        clip = result.reduced
    else:
        clip = with_conversion_provenance(clip, dest_fmt)
    if dest_fmt == "usd":
        write_usd(clip, dest)
    elif converted is not None:
        converted.save([converted.animations.clips[0]], dest, web=web, plans=converted.plans)  # type: ignore[attr-defined]
    else:
        write_gltf(clip, dest)
        if clip.skeleton.up_axis.upper() == "Z":
            notes.append(f"{src.name} is Z-up: the glTF root joints were turned -90 degrees about X to make it Y-up")
    return [conversion_summary(clip, src_fmt, dest_fmt), *notes]


def conversion_summary(clip: Clip, src_fmt: str, dest_fmt: str) -> str:
    """What :func:`convert` wrote, for the user: the formats, joints, animated tracks, keys and sample times of the
    written clip (``clip``, after any thinning)."""
    times = clip.sample_times()
    span = f" over {float(times[-1] - times[0]):.3g} s" if len(times) > 1 else ""
    return (
        f"converted {src_fmt} to {dest_fmt}: {len(clip.skeleton.joints)} joints, {len(clip.tracks)} animated "
        f"tracks, {clip.keys} keys at {len(times)} sample times{span}"
    )


def output_sample_rate(clip: Clip, fmt: str) -> float | None:
    """The uniform sample rate (Hz) of ``clip``'s sample times as the writer for ``fmt`` ("usd" or "gltf") will
    store them, for provenance (``sample_rate_hz``), or None when they lie on no uniform grid. USD stores a frame
    grid as time codes 0, 1, 2... at its rate; a BVH "Frame Time: .0083333" kept as times in glTF is a grid of
    120.0005 Hz, which :func:`~kfusd.reduce.clip.uniform_rate` (snapping to 120 Hz) does not accept."""
    times = clip.sample_times()
    if fmt == "usd" and len(times):
        tcps, codes = time_codes(times, clip.frame_rate)
        times = codes / tcps
    rate = uniform_rate(times)
    if rate is None and len(times) >= 3 and times[-1] > times[0]:
        fitted = (len(times) - 1) / float(times[-1] - times[0])
        grid = times[0] + np.arange(len(times)) / fitted
        tolerance = max(1e-3 / fitted, 4.0 * float(np.spacing(np.float32(np.abs(times).max()))))
        rate = fitted if float(np.abs(times - grid).max()) <= tolerance else None
    return rate


def with_output_rate(result_clip: Clip, original: Clip, fmt: str) -> Clip:
    """``result_clip`` (a reduction of ``original``) with the sample rate of its provenance filled in by
    :func:`output_sample_rate` where the reducer found none."""
    prior = result_clip.prior
    if prior is None or prior.get("sample_rate_hz") is not None:
        return result_clip
    return replace(result_clip, prior={**prior, "sample_rate_hz": output_sample_rate(original, fmt)})


def with_conversion_provenance(clip: Clip, fmt: str) -> Clip:
    """``clip`` with the provenance (:attr:`~kfusd.model.Clip.prior`) of its conversion to ``fmt`` ("usd" or
    "gltf"), so that a later ``kfusd compress`` of the output knows the original's sample rate and spends only
    what is left of its bound: the error of the output's storage (float32, USD's half scales) against ``clip``,
    measured at ``clip``'s sample times, added to what an earlier kfusd run spent (0 for a lossless conversion of
    an original; ``max_error_m`` stays that run's bound, None for an original)."""
    error = measure(clip, regroup(clip, fmt))
    before = clip.prior or {}
    prior = {
        "version": PRIOR_VERSION,
        "max_error_m": before.get("max_error_m"),
        "error_m": float(before.get("error_m") or 0.0) + error.position_max_m,
        "weights_error": float(before.get("weights_error") or 0.0) + error.weights_max,
        "sample_rate_hz": before.get("sample_rate_hz") if before else output_sample_rate(clip, fmt),
    }
    return replace(clip, prior=prior)


def load_clip(src: str | Path, *, units: float | str = "auto") -> tuple[Clip, list[str]]:
    """The clip :func:`convert` converts from ``src`` (see the module), and the reader's and converter's notes."""
    _, clip, notes = _open_clip(src, units=units)
    return clip, notes


def _open_clip(src: str | Path, *, units: float | str = "auto") -> tuple[Document, Clip, list[str]]:
    """:func:`load_clip` with the document it was read from."""
    src = Path(src)
    if file_format(src) is None:
        raise UsageError(src, "unknown input format: expected .bvh, .usd/.usda/.usdc/.usdz, .glb or .gltf")
    document = open_document(src, bvh_units=units)
    clip, notes = document_clip(document)
    return document, clip, list(document.animations.notes) + notes


def source_bytes(document: Document) -> int:
    """Bytes of the files ``document`` was read from (a .gltf's buffers, a USD stage's layers): what the limits
    of :mod:`kfusd.limits` are taken per byte of."""
    files = getattr(document, "read_files", None)
    paths = list(files()) if callable(files) else [Path(document.path)]
    return sum(p.stat().st_size for p in dict.fromkeys(paths) if p.is_file())


def document_clip(document: Document) -> tuple[Clip, list[str]]:
    """The clip :func:`convert` converts from an open document (see the module), and what the choice left out
    (the reader's own notes are in ``document.animations.notes``). InputError when there is none."""
    fmt = file_format(Path(document.path))
    if fmt == "bvh":
        return document.animations.clips[0], []
    if fmt == "usd":
        return _usd_clip(document)
    return _gltf_clip(document)


def clips_for(document: Document, dest: str | Path) -> tuple[list[Clip], list[str]]:
    """The clips a cross-format save of ``document`` to ``dest`` (:func:`save_as`) writes, before thinning: the
    one clip :func:`convert` converts, regrouped for ``dest``'s format (so that a reducer keeps that format's
    shared key times), and notes for the user. UsageError for a ``dest`` kfusd does not write (BVH, unknown);
    InputError for a USD ``dest`` whose joint paths would outgrow the input
    (:func:`~kfusd.convert.to_usd.check_joint_paths`)."""
    dest = Path(dest)
    dest_fmt = output_format(dest)
    src_fmt = file_format(Path(document.path))
    clip, notes = document_clip(document)
    if dest_fmt == "usd":
        check_joint_paths(clip.skeleton, document.path, source_bytes(document))
    if src_fmt != "bvh":
        notes.append(
            f"converted {src_fmt} to {dest_fmt}: {dest.name} holds the skeleton, a bone mesh and this animation; "
            f"meshes, materials and other scene content of {Path(document.path).name} are not carried over"
        )
    return [regroup(clip, dest_fmt)], notes


def output_format(dest: Path) -> str:
    """ "usd" or "gltf" for an output name; UsageError (one line, naming the formats kfusd writes) otherwise."""
    fmt = file_format(dest)
    if fmt == "bvh":
        raise UsageError(dest, f"kfusd does not write BVH: name a {WRITTEN_FORMATS} output")
    if fmt is None:
        raise UsageError(dest, f"unknown output format {dest.suffix or '(none)'!r}: kfusd writes {WRITTEN_FORMATS}")
    return fmt


def save_as(clips: list[Clip], dest: str | Path) -> list[Path]:
    """Write the first of ``clips`` (as :func:`clips_for` gives them, thinned or not) as a new file of
    ``dest``'s format with :func:`write_usd` or :func:`write_gltf`, recording each clip's provenance
    (:attr:`~kfusd.model.Clip.prior`). Atomic. Returns the files written (``dest`` first; a .gltf's ``.bin``)."""
    dest = Path(dest)
    if output_format(dest) == "usd":
        write_usd(clips[0], dest)
        return [dest]
    write_gltf(clips[0], dest)
    bin_path = dest.with_name(dest.stem + ".bin")
    return [dest, bin_path] if dest.suffix.lower() == ".gltf" and bin_path.is_file() else [dest]


def _usd_clip(document: Document) -> tuple[Clip, list[str]]:
    from pxr import UsdSkel  # usd-core only where a USD file is read (start-up time of every kfusd command)

    src = Path(document.path)
    notes: list[str] = []
    stage = document.stage
    skeleton_of: dict[str, Usd.Prim] = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Skeleton):
            source = UsdSkel.BindingAPI(prim).GetInheritedAnimationSource()
            if source and source.IsValid():
                skeleton_of.setdefault(str(source.GetPath()), prim)
    candidates = [c for c in document.animations.clips if c.name in skeleton_of]
    with_joints = [c for c in candidates if any(t.kind != Kind.WEIGHTS for t in c.tracks)]
    chosen = (with_joints or candidates or [None])[0]
    if chosen is None:
        raise InputError(src, "no SkelAnimation bound to a Skeleton (skel:animationSource): nothing to convert")
    others = [c.name for c in document.animations.clips if c is not chosen]
    if others:
        notes.append(f"converted {chosen.name}; {len(others)} other SkelAnimation(s) not converted ({others[0]}...)")
    skel_prim = skeleton_of[chosen.name]
    chosen = _with_skeleton_transform(chosen, skel_prim, stage, notes)
    return chosen, notes


def _with_skeleton_transform(clip: Clip, skel_prim: Usd.Prim, stage: Usd.Stage, notes: list[str]) -> Clip:
    """``clip`` (skeleton space) with the Skeleton prim's local-to-world transform applied: folded into the roots
    when fixed, as an extra animated root joint when the prim or a parent has time-sampled xformOps."""
    from pxr import Usd, UsdGeom

    xformable = UsdGeom.Xformable(skel_prim)
    codes: set[float] = set()
    for prim in _ancestors_and_self(skel_prim):
        if prim.IsA(UsdGeom.Xformable) and UsdGeom.Xformable(prim).TransformMightBeTimeVarying():
            codes.update(UsdGeom.Xformable(prim).GetTimeSamples())
    tcps = float(stage.GetTimeCodesPerSecond())
    name = skel_prim.GetName() + "_xform"
    if len(codes) > 1:
        codes.update((clip.sample_times() * tcps).tolist())
        ordered = np.array(sorted(codes))
        matrices = np.array([np.array(xformable.ComputeLocalToWorldTransform(c)).T for c in ordered])
        notes.append(
            f"{skel_prim.GetPath()} moves (animated xformOps): added root joint {name!r} with that motion, "
            f"sampled at {len(ordered)} time codes"
        )
        return add_parent_joint(clip, name, ordered / tcps, matrices)
    when = Usd.TimeCode(min(codes)) if codes else Usd.TimeCode.Default()
    world = np.array(xformable.ComputeLocalToWorldTransform(when), dtype=np.float64).T  # Gf rows -> columns
    if np.allclose(world, np.eye(4), rtol=0.0, atol=1e-12):
        return clip
    notes.append(f"the transform of {skel_prim.GetPath()} (with its parents) was applied to the root joints")
    return apply_parent_transform(clip, world, name=name)


def _ancestors_and_self(prim: Usd.Prim) -> list[Usd.Prim]:
    out = []
    while prim and not prim.IsPseudoRoot():
        out.append(prim)
        prim = prim.GetParent()
    return out


def _gltf_clip(document: Document) -> tuple[Clip, list[str]]:
    src = Path(document.path)
    notes: list[str] = []
    doc = load_container(src).doc
    order, _ = node_forest(src, doc)
    joint_of_node = {node: j for j, node in enumerate(order)}
    skins = doc.get("skins") or []
    if not skins:
        raise InputError(src, "no skin: nothing to convert (kfusd converts skinned animation)")
    skin_joints = [[joint_of_node[n] for n in skin.get("joints") or []] for skin in skins]
    for clip in document.animations.clips:
        for s, joints in enumerate(skin_joints):
            members = set(joints)
            if not any(t.joint in members for t in clip.tracks if t.kind != Kind.WEIGHTS):
                continue
            skinned_nodes = {joint_of_node[i] for i, n in enumerate(doc.get("nodes") or []) if n.get("skin") == s}
            restricted = restrict(clip, joints, weights_joint=skinned_nodes)
            dropped = len(clip.tracks) - len(restricted.tracks)
            if dropped:
                notes.append(f"{dropped} track(s) of {clip.name!r} animate nodes outside skin {s}; not converted")
            if len(document.animations.clips) > 1:
                notes.append(f"converted animation {clip.name!r}; the other animations were not converted")
            return restricted, notes
    raise InputError(src, "no animation moves a joint of a skin: nothing to convert")
