"""``kfusd check``: a pre-publish policy gate. Writes nothing.

Two rules, each failing with one line that says why:

- **Could shed more.** Reducing the asset at the tolerance would remove more than ``max_savings`` of its keys
  (default 20%, :data:`DEFAULT_MAX_SAVINGS`): the asset was published unthinned.
- **Too far from its source** (with ``against=SOURCE``): the asset's world-space error against SOURCE, measured
  at every sample time of SOURCE with the asset's own interpolation, exceeds ``max_error_m``; or its clips or
  tracks do not match SOURCE's. A thinned copy in SOURCE's format is matched by clip name and track id; an
  asset in another format (``kfusd convert`` or ``kfusd compress -o`` output: BVH -> glTF/USD, USD <-> glTF)
  is matched the way the converter names joints and clips (:mod:`kfusd.convert.match`), in SOURCE's units,
  up axis and time. A glTF that gltfpack or gltf-transform rewrote (nodes renumbered or added, channels dropped,
  keys quantized or meshopt-compressed) is matched by node name (:func:`kfusd.convert.match.processed_terms`).
  What is measured is what compress bounds: with ``bound="mesh"`` (default) and a glTF SOURCE whose meshes kfusd
  reads, every vertex of SOURCE's meshes skinned by the asset's joints, and the joint origins; else the joints
  and their virtual points.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kfusd import convert
from kfusd.convert.match import Mismatch, gltf_joint_keys, in_source_terms, processed_clip_pairs, processed_terms
from kfusd.errors import InputError, short_name
from kfusd.io import Document, format_of, open_document
from kfusd.io.gltf_accessors import DRACO, MESHOPT
from kfusd.io.gltf_read import load_container
from kfusd.io.three_playback import three_clip, three_played_error
from kfusd.mesh import MeshSet, VertexError, vertex_error
from kfusd.metric import ClipError, ErrorMeter, measure, stored_clip
from kfusd.model import Clip
from kfusd.options import DEFAULT_MAX_SAVINGS, CompressOptions
from kfusd.reduce.clip import reduce_clip
from kfusd.units import format_length

MESH_QUANTIZATION = "KHR_mesh_quantization"


@dataclass
class CheckOutcome:
    path: Path
    passed: bool
    reason: str
    figures: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"input": str(self.path), "passed": self.passed, "reason": self.reason, **self.figures}


def check_file(
    path: str | Path,
    options: CompressOptions | None = None,
    *,
    max_savings: float = DEFAULT_MAX_SAVINGS,
    against: str | Path | None = None,
) -> CheckOutcome:
    """Apply the policy to one file. Raises InputError if it (or SOURCE) cannot be read; a file that is not a
    version of SOURCE (other animations, tracks or skeleton) fails the check."""
    options = options or CompressOptions()
    path = Path(path)
    doc = open_document(path, bvh_units=options.bvh_units)
    clips = doc.animations.clips
    if against is not None:
        return _with_mesh_note(_check_against(path, doc, Path(against), options))
    before = sum(c.keys for c in clips)
    if before == 0:
        return CheckOutcome(path, True, "no animation to check", {"keys": 0})
    after = sum(reduce_clip(c, options).reduced.keys for c in clips)
    sheddable = 1.0 - after / before
    figures = {"keys": before, "keys_at_tolerance": after, "sheddable": round(sheddable, 4)}
    tol = format_length(options.max_error_m)
    if sheddable > max_savings:
        reason = (
            f"could still shed {100 * sheddable:.1f}% of its {before} keys at {tol} "
            f"(policy allows {100 * max_savings:.0f}%): run kfusd compress"
        )
        return CheckOutcome(path, False, reason, figures)
    return CheckOutcome(path, True, f"{100 * sheddable:.1f}% of {before} keys sheddable at {tol}", figures)


def _check_against(path: Path, doc: Document, source: Path, options: CompressOptions) -> CheckOutcome:
    source_doc = open_document(source, bvh_units=options.bvh_units)
    fmt, source_fmt = format_of(path), format_of(source)
    if fmt == source_fmt:
        clips, source_clips = doc.animations.clips, source_doc.animations.clips
        meshes = _source_meshes(source_doc, options) if fmt == "gltf" else None
        views = _three_views(doc, source_doc) if fmt == "gltf" else None
        outcome = _check_same_format(path, clips, source_clips, source, options, meshes, views)
        if outcome is not None:
            return outcome
    processed: str | None = None
    if fmt == source_fmt == "gltf":  # rewritten by gltfpack / gltf-transform (other node order, extra nodes)
        try:
            return _check_processed(path, doc, source, source_doc, options)
        except (Mismatch, InputError, ValueError) as e:
            processed = " ".join(str(getattr(e, "problem", None) or e).split())
    # another format (a conversion), or one format with other names (glTF -> USD -> glTF): match as convert names
    try:
        asset_clip, _ = convert.document_clip(doc)
        source_clip, _ = convert.document_clip(source_doc)
        original, asset = in_source_terms(asset_clip, fmt, source_clip)
        err = _measure_matched(original, asset, options)
    except (Mismatch, InputError, ValueError) as e:
        if processed is not None:
            return CheckOutcome(path, False, f"is not a version of {source}: {processed}")
        problem = " ".join(str(getattr(e, "problem", None) or e).split())
        return CheckOutcome(path, False, f"is not a conversion of {source} as kfusd names it: {problem}")
    joint = short_name(err.position_max_joint)
    read = Worst()
    read.take(err.position_max_m, f"{joint} at t={err.position_max_time:.3f}s", source_clip.name)
    return _verdict(path, source, read, options)


def _with_mesh_note(outcome: CheckOutcome) -> CheckOutcome:
    """Say what was measured where a glTF's meshes are stored otherwise than SOURCE's could be (Draco,
    KHR_mesh_quantization, meshopt-compressed vertex data, as gltfpack and gltf-transform write them): the file's
    joints drive SOURCE's meshes, so the figure is the animation's error; what three.js shows of the file's own
    vertices adds what that tool's mesh quantization moved them (gltf-transform quantize of CesiumMan after
    kfusd: three.js shows 1.75 mm on the vertices where the animation's error is 0.728 mm; Fox 62.7 mm against
    0.899 mm: 14-bit positions on a 162 m model). kfusd cannot decode KHR_draco_mesh_compression."""
    if format_of(outcome.path) != "gltf" or "max_error_m" not in outcome.figures:
        return outcome
    doc = load_container(outcome.path).doc
    used = doc.get("extensionsUsed") or []
    stored = [e for e in (DRACO, MESH_QUANTIZATION) if e in used]
    if MESHOPT in used and _meshopt_meshes(doc):
        stored.append(f"{MESHOPT} on mesh data")
    if not stored:
        return outcome
    outcome.figures["meshes"] = ", ".join(f"{e} (not decoded)" if e == DRACO else e for e in stored)
    measured = outcome.figures.get("measured", "joints and their virtual points")
    if measured.startswith("mesh"):
        measured = "the source's mesh vertices moved by its joints"
    decoded = ", which kfusd does not decode" if DRACO in stored else ""
    outcome.reason += (
        f" ({measured}; its meshes use {', '.join(stored)}{decoded}: the animation's error, what a viewer shows of"
        " its own vertices adds that mesh quantization)"
    )
    return outcome


def _meshopt_meshes(doc: dict) -> bool:
    """True when a mesh attribute or index accessor of ``doc`` lies in an EXT_meshopt_compression bufferView."""
    views = doc.get("bufferViews") or []
    accessors = doc.get("accessors") or []
    used: list[int] = []
    for mesh in doc.get("meshes") or []:
        for prim in mesh.get("primitives") or []:
            used += list((prim.get("attributes") or {}).values())
            used += [i for i in [prim.get("indices")] if i is not None]
    for i in used:
        acc = accessors[i] if isinstance(i, int) and 0 <= i < len(accessors) else {}
        v = acc.get("bufferView")
        if isinstance(v, int) and 0 <= v < len(views) and MESHOPT in (views[v].get("extensions") or {}):
            return True
    return False


def _measure_matched(original: Clip, asset: Clip, options: CompressOptions) -> ClipError:
    """The error of ``asset`` (values already as played, on ``original``'s joints and track ids)."""
    meter = ErrorMeter(original, virtual_distance_m=options.virtual_distance_m)
    values = meter.values(asset, already_stored=True)
    worst, origin = meter.point_errors(asset, already_stored=True, values=values)
    return meter.summarize(asset, worst, origin, meter.track_errors(asset, already_stored=True, values=values))


def _check_processed(
    path: Path, doc: Document, source: Path, source_doc: Document, options: CompressOptions
) -> CheckOutcome:
    """A glTF another tool rewrote from a glTF version of SOURCE (gltfpack, gltf-transform: nodes renumbered,
    reordered or added, constant channels dropped, quantized or meshopt-compressed keys): every clip of SOURCE,
    nodes matched by name (:func:`kfusd.convert.match.processed_terms`). Raises Mismatch."""
    asset_keys, source_keys = gltf_joint_keys(path), gltf_joint_keys(source)
    meshes = _source_meshes(source_doc, options)
    asset_views, source_views = _three_views(doc, source_doc)
    read, three = Worst(), Worst()
    for asset_clip, source_clip in processed_clip_pairs(doc.animations.clips, source_doc.animations.clips):
        original, asset = processed_terms(asset_clip, asset_keys, source_clip, source_keys)
        err = _measure_matched(original, asset, options)
        read.take(*_bounded_error(err, meshes, original, asset), source_clip.name)
        seen = processed_terms(asset_views[asset_clip.name], asset_keys, source_views[source_clip.name], source_keys)
        three.take(*_three_error(*seen, options, meshes), source_clip.name)
    return _verdict(path, source, read, options, measured=_measured(meshes), three=three)


VERTEX_CHUNK = 512
"""Sample times per vertex playback (memory: one mesh x this many times)."""


def _source_meshes(source_doc: Document, options: CompressOptions) -> MeshSet | None:
    """SOURCE's meshes where the check measures vertices: with the mesh bound (the default), a glTF SOURCE whose
    every mesh kfusd reads. The asset's joints drive SOURCE's meshes (the animation's error, whatever another tool
    did to the asset's mesh data: quantized, meshopt or Draco); None measures joints and their virtual points."""
    if options.bound != "mesh" or not hasattr(source_doc, "mesh_set"):
        return None
    meshes = source_doc.mesh_set()
    return meshes if meshes.complete and meshes.meshes else None


def _bounded_error(err: ClipError, meshes: MeshSet | None, original: Clip, asset: Clip) -> tuple[float, str]:
    """(metres, where) of what the bound covers: with ``meshes``, the worst of every mesh vertex and joint
    origin; else the joints and their virtual points (``err``)."""
    joints = f"{short_name(err.position_max_joint)} at t={err.position_max_time:.3f}s"
    if meshes is None:
        return err.position_max_m, joints
    times = original.sample_times()
    best = VertexError(0.0, None, None, None)
    for start in range(0, len(times), VERTEX_CHUNK):
        part = vertex_error(meshes, stored_clip(original), asset, times[start : start + VERTEX_CHUNK])
        if part.max_m > best.max_m:
            best = part
    if best.max_m >= err.joint_position_max_m and best.mesh is not None:
        return best.max_m, f"vertex {best.vertex} of {short_name(best.mesh)} at t={best.time:.3f}s"
    return err.joint_position_max_m, joints


def _measured(meshes: MeshSet | None) -> str:
    return "mesh vertices and joints" if meshes is not None else "joints and their virtual points"


def _check_same_format(
    path: Path,
    clips: list,
    source_clips: list,
    source: Path,
    options: CompressOptions,
    meshes: MeshSet | None,
    views: tuple[dict[str, Clip], dict[str, Clip]] | None = None,
) -> CheckOutcome | None:
    """The check of a thinned copy of SOURCE in SOURCE's format (clips by name, tracks by id); None when the
    names do not match (it may still be a conversion, see :func:`_check_against`)."""
    src_clips = {c.name: c for c in source_clips}
    names = {c.name for c in clips}
    if not clips or names != set(src_clips):
        return None
    for clip in clips:
        src = src_clips[clip.name]
        if {t.id for t in src.tracks} - {t.id for t in clip.tracks}:
            return None
        # a tool that renumbers nodes or channels (gltfpack) can keep every id: then they mean other things
        same_nodes = [(j.name, j.parent) for j in clip.skeleton.joints] == [
            (j.name, j.parent) for j in src.skeleton.joints
        ]
        by_id = {t.id: (t.joint, t.kind) for t in src.tracks}
        if not same_nodes or any(by_id.get(t.id, (t.joint, t.kind)) != (t.joint, t.kind) for t in clip.tracks):
            return None
    read, three = Worst(), None if views is None else Worst()
    for clip in clips:
        try:
            err = measure(src_clips[clip.name], clip, virtual_distance_m=options.virtual_distance_m)
        except ValueError as e:  # another skeleton, other track ids: not a version of SOURCE
            problem = " ".join(str(e).split())
            name = short_name(clip.name)
            return CheckOutcome(path, False, f"animation {name!r} does not match {source}: {problem}")
        read.take(*_bounded_error(err, meshes, src_clips[clip.name], stored_clip(clip)), clip.name)
        if three is not None and views is not None:
            three.take(*_three_error(views[1][clip.name], views[0][clip.name], options, meshes), clip.name)
    return _verdict(path, source, read, options, measured=_measured(meshes), three=three)


@dataclass
class Worst:
    """The worst figure over a file's clips (metres) and where it lies (``CLIP: what at t=...s``)."""

    value: float = 0.0
    where: str = ""

    def take(self, value: float, at: str, clip: str) -> None:
        if value >= self.value:
            self.value, self.where = value, f"{short_name(clip)}: {at}"


def _three_views(doc: Document, source_doc: Document) -> tuple[dict[str, Clip], dict[str, Clip]]:
    """Every clip of the asset and of SOURCE (both glTF) by name, its keys as three.js r187 holds them
    (:func:`kfusd.io.three_playback.three_clip`: dequantized as GLTFLoader does, rotations not normalized)."""

    def views(d: Document) -> dict[str, Clip]:
        sources = getattr(d, "_sources", {})
        return {c.name: three_clip(c, sources) for c in d.animations.clips}

    return views(doc), views(source_doc)


def _three_error(original: Clip, asset: Clip, options: CompressOptions, meshes: MeshSet | None) -> tuple[float, str]:
    """(metres, where) between SOURCE's clip and the asset's as three.js r187 plays each file (both
    :func:`_three_views`, matched on SOURCE's joints), at SOURCE's sample times: the mesh vertices and joint
    origins with ``meshes``, else the joints and their virtual points."""
    found = three_played_error(original, asset, original.sample_times(), options.virtual_distance_m, meshes)
    return found.position_m, found.where


def _verdict(
    path: Path,
    source: Path,
    read: Worst,
    options: CompressOptions,
    *,
    measured: str | None = None,
    three: Worst | None = None,
) -> CheckOutcome:
    """The outcome from the figure as kfusd's reader plays both files (``read``: rotation keys normalized, as the
    glTF spec defines them) and, for glTF files, as three.js r187 plays both (``three``: keys as stored, not
    renormalized): the worse of the two is judged and reported, each compared like with like."""
    worst = read if three is None or read.value >= three.value else three
    figures: dict[str, Any] = {"max_error_m": worst.value, "against": str(source)}
    if measured is not None:
        figures["measured"] = measured
    how = ""
    if three is not None:
        figures["spec_reader_m"], figures["three_js_m"] = read.value, three.value
        how = (
            f" (the worse of: as three.js r187 plays both files {format_length(three.value)}, as a spec reader"
            f" with rotation keys normalized {format_length(read.value)})"
        )
    if worst.value > options.max_error_m:
        budget = format_length(options.max_error_m)
        said = f"error against {source} is {format_length(worst.value)}{how}"
        return CheckOutcome(path, False, f"{said} ({worst.where}), over the {budget} budget", figures)
    said = f"error against {source} is {format_length(worst.value)}{how}"
    return CheckOutcome(path, True, f"{said}, within budget", figures)
