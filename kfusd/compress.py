"""The main job: open a file, reduce every clip, verify, write the thinned copy and the report.

This module only orchestrates; formats live in ``kfusd.io``, algorithms in ``kfusd.reduce`` and
``kfusd.paper``, the error metric in ``kfusd.metric``, the report in ``kfusd.report``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from kfusd import convert
from kfusd.convert import web as convert_web
from kfusd.errors import InputError, UsageError
from kfusd.io import Document, format_of, open_document
from kfusd.io.web_plan import WebPlan, WebStorage
from kfusd.mesh import Mesh, MeshSet, mesh_point_set
from kfusd.model import Clip
from kfusd.options import CompressOptions, quantize_share
from kfusd.paths import Use, buffer_files, gltf_bin_of, path_key, refuse_overlap, same_path
from kfusd.plan_cache import PlanCache
from kfusd.points import PointSet
from kfusd.progress import stage
from kfusd.reduce.clip import (  # noqa: F401  (re-exported: kfusd.check and the report use them from here)
    MAX_PRIOR_SAMPLES,
    PRIOR_ATTEMPTS,
    PRIOR_BUDGET_FLOOR,
    VERTEX_CHUNK,
    ClipResult,
    prior_times,
    reduce_clip,
    uniform_rate,
    with_storage,
)
from kfusd.reduce.objective import Candidate, KeysThenSharedTimes, Objective, Stored

METHODS = ("bounded", "paper")


@dataclass
class CompressResult:
    """Everything the report is made from."""

    input: Path
    input_format: str
    output: Path | None
    written: list[Path]
    options: CompressOptions
    clips: list[ClipResult]
    seconds: float
    notes: list[str] = field(default_factory=list)


def resolve_output(doc: Document, output: str | Path | None, in_place: bool) -> Path | None:
    """The path to write, refusing to overwrite the input unless ``in_place``."""
    src = Path(doc.path)
    if in_place:
        if output is not None:
            raise UsageError(None, "--in-place and -o/--output exclude each other")
        return src
    dest = Path(output) if output is not None else doc.default_output()
    if dest is None:
        return None
    if same_path(dest, src):
        raise UsageError(dest, "the output would overwrite the input; pass --in-place to replace it")
    return dest


def read_files(doc: Document) -> list[Path]:
    """Every file ``doc`` was read from (a glTF's external buffers and images, a USD stage's layers)."""
    files = getattr(doc, "read_files", None)
    return list(files()) if callable(files) else [Path(doc.path)]


def refuse_replacing_reads(doc: Document, dest: Path, in_place: bool, protect: Sequence[Use] = ()) -> None:
    """The writers' last-moment check: UsageError (naming both paths) when ``dest`` or the ``.bin`` of a ``.gltf``
    ``dest`` is a file ``doc`` read (except the input and its buffers in an in-place write) or one of ``protect``
    (what the rest of the run reads and writes, see :class:`kfusd.paths.PathPlan`)."""
    src = Path(doc.path)
    own = [Use(f, "the input" if i == 0 else f"a file {src} reads", src) for i, f in enumerate(read_files(doc))]
    rewritten = {path_key(f) for f in buffer_files(src)} if in_place else set()
    targets = [(dest, f"the output of {src}")]
    bin_path = gltf_bin_of(dest)
    if bin_path is not None:
        targets.append((bin_path, f"the buffer of the output of {src}"))
    for path, role in targets:
        if path_key(path) in rewritten:
            continue
        refuse_overlap(path, role, [*own, *protect])
    if bin_path is not None and path_key(bin_path) not in rewritten:
        refuse_foreign_bin(dest, bin_path)


def refuse_foreign_bin(dest: Path, bin_path: Path) -> None:
    """UsageError when the ``<stem>.bin`` a ``.gltf`` output writes exists and is not a buffer of ``dest`` as it
    is now (a rerun replaces its own previous buffer; any other file of that name belongs to something else, for
    example another asset's buffer in the same folder, and is never replaced)."""
    if not os.path.lexists(bin_path):
        return
    own = {path_key(f) for f in buffer_files(dest)[1:]} if os.path.lexists(dest) else set()
    if path_key(bin_path) not in own:
        raise UsageError(
            bin_path,
            f"the output {dest.name} would write its buffer here, but this file exists and is not a buffer of "
            f"{dest.name}; kfusd does not replace it: choose another output name",
        )


def document_meshes(doc: Document, options: CompressOptions) -> MeshSet | dict[str, MeshSet] | None:
    """The meshes of ``doc`` for the mesh-aware bound: a glTF's one :class:`~kfusd.mesh.MeshSet`, a USD stage's
    sets by clip name, None for ``--bound joints`` and documents that carry no meshes (BVH)."""
    if options.bound != "mesh":
        return None
    if hasattr(doc, "mesh_set"):
        return doc.mesh_set()
    if hasattr(doc, "mesh_sets"):
        return doc.mesh_sets()
    return None


def mesh_bound(
    meshes: MeshSet | dict[str, MeshSet] | None, clip: Clip, cross_format: bool = False
) -> tuple[PointSet | None, MeshSet | None, list[str]]:
    """What ``clip``'s position bound covers: (the mesh point set (:func:`kfusd.mesh.mesh_point_set`), the mesh
    set, its reader's notes) when ``meshes`` (:func:`document_meshes`) hold meshes the clip drives and all of
    them were read; else (None, None, a note saying why the joints and virtual points are bounded instead).
    ``meshes`` None (``--bound joints``, BVH) gives (None, None, [])."""
    if meshes is None:
        return None, None, []
    fallback = f"{clip.name}: --max-error bounds the joints and virtual points"
    if cross_format:
        return None, None, [f"{fallback} (converted to another format: its meshes are not carried over)"]
    mesh_set = meshes.get(clip.name) if isinstance(meshes, dict) else meshes
    if mesh_set is not None and not mesh_set.complete:  # before "no mesh follows": an unread mesh is not in the set
        why = "; ".join(mesh_set.notes) or "a mesh could not be read"
        return None, None, [f"{fallback} (not every mesh was read: {why})"]
    if mesh_set is None or not any(_driven(m, clip) for m in mesh_set.meshes):
        return None, None, [f"{fallback} (no mesh follows it)"]
    notes = [f"{clip.name}: {n}" for n in mesh_set.notes]
    return mesh_point_set(mesh_set, clip), mesh_set, notes


def _driven(mesh: Mesh, clip: Clip) -> bool:
    """True when ``clip`` can move ``mesh``: skinned, under a node of the clip's skeleton, or morphed by one of
    the clip's weights tracks."""
    if mesh.skin is not None or mesh.node >= 0:
        return True
    channel = mesh.morph.channel if mesh.morph is not None else None
    return any(t.id == channel or t.joint == channel for t in clip.tracks if channel is not None)


def web_storage(options: CompressOptions, dest: Path | None) -> WebStorage | None:
    """The storage a run writes ``dest`` with (:func:`kfusd.convert.web.web_storage`; None for USD outputs and
    dry runs without an output)."""
    return convert_web.web_storage(options, dest is not None and convert.file_format(dest) == "gltf")


def _objective(web: WebStorage | None) -> Objective:
    """What the reduction minimizes for an output written with ``web`` (:func:`kfusd.convert.web.objective`)."""
    return convert_web.objective(web)


@dataclass
class StoredSizes:
    """The sizes of a candidate reduction of one clip as the glTF output of ``doc`` will store it (a
    :class:`kfusd.reduce.objective.StoredJudge`): the storage :func:`kfusd.io.web_plan.plan_web` chooses for it
    (BYTE, SHORT or float per channel, channels at rest left out) within what its verified error leaves of the
    bound, written by :func:`kfusd.io.gltf_write.patch_document` in memory; the animation bytes
    (:func:`kfusd.io.gltf_accessors.animation_bytes`) and the zlib level 9 size of the animation bufferView.
    ``web``: the output's storage with the nodes' rest values; ``keep``: the share of the bound the keys were
    given (1 - the storage reserve), so that the bound is ``limit_m / keep``; ``plans``: the run's
    :class:`kfusd.plan_cache.PlanCache` (None: each plan measured here). The plan is measured at most at
    :data:`JUDGE_TIMES` of the input's key times (evenly spread, the first and last included) and their
    midpoints: both candidates of a comparison are sized alike, and the output's own plan is measured at every
    time (:func:`_plan_storage`)."""

    doc: Document
    web: WebStorage
    points: PointSet | None
    keep: float
    plans: PlanCache | None = None

    def __call__(self, candidate: Candidate) -> Stored:
        import dataclasses

        import numpy as np

        bound, weight_bound = candidate.limit_m / self.keep, candidate.weight_limit / self.keep
        storage = dataclasses.replace(
            self.web,
            budget_m=max(bound - candidate.error_m, 0.0),
            weight_budget=max(weight_bound - candidate.weight_limit, 0.0),
            virtual_distance_m=candidate.virtual_distance_m,
        )
        clip = candidate.clip
        sources = self.doc._sources  # type: ignore[attr-defined]
        found = [sources[(clip.name, t.id)].times for t in clip.tracks if (clip.name, t.id) in sources]
        times = np.unique(np.concatenate(found)) if found else np.zeros(0)
        if len(times) > JUDGE_TIMES:
            times = times[np.unique(np.linspace(0, len(times) - 1, JUDGE_TIMES).round().astype(np.int64))]
        plan_web = self.plans.plan if self.plans is not None else self.doc.plan_web  # type: ignore[attr-defined]
        plan = plan_web(clip, storage, self.points, times=times)
        return _sizes(self.plans, self.doc, plan, storage)


JUDGE_TIMES = 512
"""Most of the input's key times :class:`StoredSizes` measures a candidate's storage plan at (the plan's cost
grows with them: on a 4,511-frame clip a plan at every time took longer than the clustering it judged)."""


def stored_sizes(doc: Document, plan: WebPlan, web: WebStorage) -> Stored:
    """The animation bytes (:func:`kfusd.io.gltf_accessors.animation_bytes`) and deflated animation bufferView
    (zlib level 9) of ``doc`` (a glTF document) written in memory with one clip stored as ``plan`` says (its
    other clips as read), and of its key times alone."""
    import zlib

    from kfusd.io.gltf_accessors import animation_bytes
    from kfusd.io.gltf_write import animation_data, patch_document

    container = doc._container  # type: ignore[attr-defined]
    out, blob, _ = patch_document(
        container.doc,
        container.buffers,
        doc._sources,
        [plan.clip],
        web=web,
        plans={plan.clip.name: plan},  # type: ignore
    )
    inputs = sorted({s["input"] for a in out.get("animations") or [] for s in a.get("samplers") or []})
    times = b"".join(_stored(out, blob, i) for i in inputs)
    return Stored(
        animation_bytes(out), len(zlib.compress(animation_data(out, blob), 9)), len(times), len(zlib.compress(times, 9))
    )


def _sizes(plans: PlanCache | None, doc: Document, plan: WebPlan, web: WebStorage) -> Stored:
    """:func:`stored_sizes` of ``plan``, once per plan of ``plans`` (:meth:`kfusd.plan_cache.PlanCache.sizes`)."""
    if plans is None:
        return stored_sizes(doc, plan, web)
    return plans.sizes(plan, web, lambda p: stored_sizes(doc, p, web))


def _stored(doc: dict, blob: bytes, index: int) -> bytes:
    """Accessor ``index`` of a written document as stored (b"" where kfusd cannot decode it, e.g. meshopt). The
    written document's first buffer is ``blob``; its others are the input's meshopt fallback buffers (no data), as
    in gltfpack -c files."""
    from kfusd.io.gltf_accessors import AccessorError, read_accessor_raw

    buffers: list[bytes | None] = [blob] + [None] * (len(doc.get("buffers") or [None]) - 1)
    try:
        return read_accessor_raw(doc, buffers, index).tobytes()
    except AccessorError:
        return b""


def _clip_objective(
    objective: Objective,
    doc: Document,
    web: WebStorage | None,
    points: PointSet | None,
    reserve: float,
    plans: PlanCache | None = None,
) -> Objective:
    """``objective`` for one clip written back into ``doc`` (a glTF document) with ``web`` storage: a
    :class:`KeysThenSharedTimes` judges shared time sets on the stored sizes (:class:`StoredSizes`, its plans
    through ``plans``)."""
    if not isinstance(objective, KeysThenSharedTimes) or web is None or not hasattr(doc, "plan_web"):
        return objective
    import dataclasses

    from kfusd.io.web_plan import layered_targets, node_rest

    container = doc._container  # type: ignore[attr-defined]
    layered = layered_targets(container.doc, doc.animations.clips, doc.joint_nodes)
    rest = node_rest(container.doc, doc.joint_nodes, layered)
    sizes = StoredSizes(doc, dataclasses.replace(web, rest=rest), points, 1.0 - reserve, plans)
    return dataclasses.replace(objective, stored=sizes)


def _plan_storage(
    doc: Document,
    results: list[ClipResult],
    bounds: list,
    web: WebStorage,
    dest: Path,
    cross_format: bool,
    plans: PlanCache | None = None,
) -> tuple[list[ClipResult], Document | None]:
    """Each result as the glTF output will store it (:func:`kfusd.reduce.clip.with_storage`), planned before the
    report is made so that its error includes the quantization as three.js plays it; with ``cross_format``
    (BVH or USD to glTF) also the converted document it is planned on and saved from
    (:func:`kfusd.convert.web.plan_converted`, as ``kfusd convert --compress`` plans it). ``plans``: the run's
    :class:`kfusd.plan_cache.PlanCache` (a plan the stored-size judgement measured on the same clip, times and
    budget serves again)."""
    import dataclasses

    from kfusd.io import gltf_stored_lengths as stored_lengths
    from kfusd.io.web_plan import layered_targets, node_rest

    if cross_format:  # the one converted clip, its times as the converter stores them
        if not results:
            return [], None
        planned, converted = convert_web.plan_converted(results[0], dest, web)
        return [planned], converted
    container = getattr(doc, "_container", None)
    rest = None
    if container is not None:
        layered = layered_targets(container.doc, doc.animations.clips, doc.joint_nodes)  # type: ignore[attr-defined]
        rest = node_rest(container.doc, doc.joint_nodes, layered)  # type: ignore[attr-defined]
    out = []
    for r, (points, mesh_set, _) in zip(results, bounds, strict=True):
        storage = dataclasses.replace(web, virtual_distance_m=r.options.virtual_distance_m, rest=rest)
        if r.options.max_weight_error is not None and r.reduced.prior is not None:
            left = r.options.max_weight_error - (r.reduced.prior.get("weights_error") or 0.0)
            storage = dataclasses.replace(storage, weight_budget=max(left, 0.0))
        spent = stored_lengths.input_deviation(doc, r.original, points, r.options.virtual_distance_m)  # qa2 Q3
        plan_web = plans.plan if plans is not None else doc.plan_web  # type: ignore[attr-defined]
        clip = stored_lengths.spending(r.reduced, spent)
        storage = _vertex_budget(r, storage, clip)
        plan = plan_web(clip, storage, points)
        planned = _played_vertex(with_storage(r, plan), mesh_set)
        for _ in range(VERTEX_REPLANS):  # the vertices as played over the bound: a smaller budget (QA Q7)
            over = planned.vertex.max_m + spent - r.options.max_error_m if planned.vertex is not None else 0.0
            if over <= 0 or plan.budget_m <= 0:
                break
            storage = dataclasses.replace(storage, budget_m=max(min(plan.budget_m, plan.deviation_m) - 2 * over, 0.0))
            plan = plan_web(clip, storage, points)
            planned = _played_vertex(with_storage(r, plan), mesh_set)
        out.append(planned)
    return out, None


VERTEX_REPLANS = 4
"""Most storage plans :func:`_plan_storage` tries again, each with the budget set to the last plan's measured
deviation less twice what the worst vertex as played lies past the bound, before it keeps the last (the report
then says it is over)."""


def _played_clip(plan: WebPlan) -> Clip:
    """The plan's clip with each planned track's keys as three.js holds them (dequantized, decoded key times), a
    track planned at rest as the one key three.js holds."""
    import dataclasses

    import numpy as np

    tracks = []
    for t in plan.clip.tracks:
        q = plan.tracks.get(t.id)
        if t.id in plan.at_rest:
            value = np.asarray(plan.at_rest[t.id], dtype=np.float64).reshape(1, -1)
            tracks.append(dataclasses.replace(t, times=t.times[:1], values=value, in_tangents=None, out_tangents=None))
        elif q is not None:
            times = t.times if q.times is None else np.asarray(q.times, dtype=np.float64)  # type: ignore[attr-defined]
            tracks.append(dataclasses.replace(t, times=times, values=q.played[:, 0]))  # type: ignore[attr-defined]
        else:
            tracks.append(t)
    return plan.clip.with_tracks(tracks)


def _played_vertex(result: ClipResult, mesh_set: MeshSet | None) -> ClipResult:
    """``result`` (planned, :func:`kfusd.reduce.clip.with_storage`) with its worst vertex measured on the stored
    keys as three.js holds them (:func:`kfusd.reduce.clip.worst_vertex`) where that is larger than the reduction's
    figure plus the plan's deviation (which is measured on the bound's point set, thinned: QA Q7)."""
    import dataclasses

    import numpy as np

    from kfusd.io.three_playback import three_world
    from kfusd.mesh import vertex_error

    plan = result.storage
    if result.vertex is None or mesh_set is None or plan is None or not plan.tracks:
        return result
    played = {i: q.played[:, 0] for i, q in plan.tracks.items()}  # type: ignore[attr-defined]
    key_times = {i: q.times for i, q in plan.tracks.items() if q.times is not None}  # type: ignore[attr-defined]
    clip, times = _played_clip(plan), result.original.sample_times()
    worst = result.vertex
    step = max(1, VERTEX_CHUNK // max((len(m.positions) for m in mesh_set.meshes), default=1))
    for i in range(0, len(times), step):
        chunk = times[i : i + step]
        lin, origin = three_world(plan.clip, played, chunk, key_times)  # as three.js composes the stored keys
        mats = np.zeros(lin.shape[:2] + (4, 4))
        mats[..., :3, :3], mats[..., :3, 3], mats[..., 3, 3] = lin, origin, 1.0
        found = vertex_error(mesh_set, result.original, clip, chunk, reduced_matrices=mats)
        if found.max_m > worst.max_m:
            worst = found
    return dataclasses.replace(result, vertex=worst) if worst is not result.vertex else result


def _vertex_budget(result: ClipResult, storage: WebStorage, clip: Clip) -> WebStorage:
    """``storage`` with its budget lowered by what ``result``'s worst vertex lies past its position figure (QA Q7):
    the plan's deviation is added to both (:func:`kfusd.reduce.clip.with_storage`), so the budget the
    position figure leaves (``budget_m``, else the provenance's bound less its spent error, of ``clip``: the clip
    planned) would carry the vertex figure past the bound."""
    import dataclasses

    vertex, err, prior = result.vertex, result.error, clip.prior or {}
    if vertex is None or err is None or vertex.max_m <= err.position_max_m:
        return storage
    budget = storage.budget_m
    if budget is None:
        bound, spent = prior.get("max_error_m"), prior.get("error_m")
        if bound is None or spent is None:
            return storage
        budget = bound - spent
    return dataclasses.replace(storage, budget_m=max(budget - (vertex.max_m - err.position_max_m), 0.0))


LARGER_RESERVES = (0.3, 0.5, 0.7)
"""Shares of the bound left to storage tried, in turn, for a clip of the quantized default glTF output whose plan
keeps rotations or weights float (storage-bound: the share :func:`kfusd.options.quantize_share` gives was too
small for normalized integers, e.g. Fox, whose vertices reach 100 units); a larger share is kept while the clip's
animation bytes and their deflated size both fall (:func:`stored_sizes`), then the next is tried."""


def _storage_bound(result: ClipResult) -> bool:
    """True when ``result``'s web plan stores a rotation, or weights normalized integers could hold (within
    [-1, 1]), as plain float (written, not at rest)."""
    import numpy as np

    from kfusd.model import Kind, Storage

    plan = result.storage
    if plan is None:
        return False
    tracks = {t.id: t for t in result.reduced.tracks}
    for i, q in plan.tracks.items():
        t = tracks.get(i)
        if t is None or i in plan.at_rest or q.storage != Storage.FLOAT32:  # type: ignore[attr-defined]
            continue
        if t.kind == Kind.ROTATION or (t.kind == Kind.WEIGHTS and float(np.abs(t.values).max(initial=0.0)) <= 1.0):
            return True
    return False


def _larger_reserves(
    doc: Document,
    clips: list[Clip],
    bounds: list,
    results: list[ClipResult],
    options: CompressOptions,
    web: WebStorage,
    objective: Objective,
    dest: Path,
    plans: PlanCache | None = None,
) -> list[ClipResult]:
    """``results`` (planned, :func:`_plan_storage`) with each storage-bound clip (:func:`_storage_bound`) reduced
    and planned again at the larger shares of :data:`LARGER_RESERVES` while its stored bytes and deflated size
    both fall."""
    out = list(results)
    for i, (clip, (points, mesh_set, _)) in enumerate(zip(clips, bounds, strict=True)):
        if not _storage_bound(out[i]):
            continue
        best = _sizes(plans, doc, out[i].storage, web)  # type: ignore[arg-type]
        for share in LARGER_RESERVES:
            clip_objective = _clip_objective(objective, doc, web, points, share, plans)
            trial = reduce_clip(clip, options, points, mesh_set, reserve=share, objective=clip_objective)
            planned = _plan_storage(doc, [trial], [bounds[i]], web, dest, False, plans)[0][0]
            sized = _sizes(plans, doc, planned.storage, web)  # type: ignore[arg-type]
            if plans is not None:
                plans.clear()
            if not (sized.bytes < best.bytes and sized.deflated < best.deflated):
                break
            out[i], best = planned, sized
            if not _storage_bound(planned):
                break
    return out


def compress_document(
    doc: Document,
    output: str | Path | None = None,
    options: CompressOptions | None = None,
    *,
    in_place: bool = False,
    dry_run: bool = False,
    protect: Sequence[Use] = (),
    before_save: Callable[[CompressResult], object] | None = None,
    run: str | None = None,
) -> CompressResult:
    """Reduce every clip of an open document and write the thinned copy (unless ``dry_run``).

    Nothing the document read is replaced (except the input itself with ``in_place``), nor any of ``protect``
    (other paths of the run: see :func:`refuse_replacing_reads`). ``before_save`` is called with the result
    (``written`` still empty) after the reduction and before anything is written: the CLI builds the report
    there, so that a report that cannot be made stops the run before it writes. ``run``: the batch run's id, under
    which the USD writer claims the layer copies it writes (see :func:`kfusd.paths.claim`)."""
    options = options or CompressOptions()
    t0 = time.perf_counter()
    src_format = format_of(doc.path)
    dest = resolve_output(doc, output, in_place)
    if dest is not None and not dry_run and not dest.parent.is_dir():
        raise UsageError(dest, "the output folder does not exist")
    # another output format (or a BVH input, which kfusd never writes back): convert, thin, write anew
    cross_format = dest is not None and (src_format == "bvh" or convert.output_format(dest) != src_format)
    options = options.for_output((convert.output_format(dest) if dest is not None else src_format) == "gltf")
    clips, conversion_notes = convert.clips_for(doc, dest) if cross_format else (list(doc.animations.clips), [])
    if dest is not None and dest.is_file() and dest != Path(doc.path):  # say so when a run replaces an output
        conversion_notes.insert(0, f"{'would replace' if dry_run else 'replaced'} {dest} (written before)")
    meshes = document_meshes(doc, options)
    bounds = [mesh_bound(meshes, c, cross_format) for c in clips]
    web = web_storage(options, dest)
    reserve = quantize_share(web.meshopt) if web is not None else 0.0
    objective = _objective(web)
    stage("reduce")
    same_doc = web is not None and dest is not None and not cross_format
    plans = PlanCache(doc) if same_doc and hasattr(doc, "plan_web") else None
    results = [
        reduce_clip(
            c,
            options,
            points,
            mesh_set,
            reserve=reserve,
            objective=_clip_objective(objective, doc, web, points, reserve, plans) if same_doc else objective,
        )
        for c, (points, mesh_set, _) in zip(clips, bounds, strict=True)
    ]
    conversion_notes += [n for _, _, notes in bounds for n in notes]
    if cross_format:  # the original's sample rate as the output stores its times, for a later re-compression
        for r in results:
            r.reduced = convert.with_output_rate(r.reduced, r.original, convert.output_format(dest))
    converted = None
    if web is not None and dest is not None:
        results, converted = _plan_storage(doc, results, bounds, web, dest, cross_format, plans)
        if same_doc and not web.meshopt:
            results = _larger_reserves(doc, clips, bounds, results, options, web, objective, dest, plans)
        if plans is not None:
            plans.clear()
    if src_format == "gltf" and not cross_format:  # three.js's picture of non-unit input rotation keys (D1)
        from kfusd.io.gltf_unit_keys import three_js_result, unit_key_notes

        for i, (r, (points, _, _)) in enumerate(zip(results, bounds, strict=True)):
            r = results[i] = three_js_result(doc, r, points) if dest is not None else r
            r.notes += unit_key_notes(getattr(doc, "_sources", {}), r, points)
        from kfusd.io import gltf_stored_lengths as stored_lengths  # qa2 Q3: three.js plays the stored lengths

        for i, (r, (points, _, _)) in enumerate(zip(results, bounds, strict=True)):
            if r.options is not None and stored_lengths.rewritten(doc, r):
                spent = stored_lengths.input_deviation(doc, r.original, points, r.options.virtual_distance_m)
                results[i] = stored_lengths.with_stored_lengths(r, spent, prior=r.storage is None)
    result = CompressResult(
        input=Path(doc.path),
        input_format=src_format,
        output=dest,
        written=[],
        options=options,
        clips=results,
        seconds=time.perf_counter() - t0,
        notes=list(doc.animations.notes) + conversion_notes + [n for r in results for n in r.notes],
    )
    if dest is not None and not dry_run:
        refuse_replacing_reads(doc, dest, in_place, protect)
    if before_save is not None:
        before_save(result)
    if dest is not None and not dry_run:
        if hasattr(doc, "protect"):  # the USD writer checks its copies of other layers against these
            doc.protect, doc.run = list(protect), run
        reduced = [r.reduced for r in results]
        stage("write")
        if converted is not None:  # BVH or USD to glTF with web storage: the converted document, planned above
            saved = converted.save([converted.animations.clips[0]], dest, web=web, plans=converted.plans)  # type: ignore
        elif cross_format:
            saved = convert.save_as(reduced, dest)
        elif web is not None:
            plans = {r.reduced.name: r.storage for r in results if r.storage is not None}
            saved = doc.save(reduced, dest, web=web, plans=plans)  # type: ignore[call-arg]
        else:
            saved = doc.save(reduced, dest)
        result.written = [Path(p) for p in saved] if isinstance(saved, (list, tuple)) else [dest]
        result.notes = list(doc.animations.notes) + conversion_notes + [n for r in results for n in r.notes]
        result.seconds = time.perf_counter() - t0
    return result


def compress_file(
    path: str | Path,
    output: str | Path | None = None,
    options: CompressOptions | None = None,
    *,
    in_place: bool = False,
    dry_run: bool = False,
    protect: Sequence[Use] = (),
    before_save: Callable[[CompressResult], object] | None = None,
    run: str | None = None,
) -> CompressResult:
    """Open ``path``, reduce, write. The input is never modified unless ``in_place``; nor is any of ``protect``.
    ``before_save``: see :func:`compress_document`."""
    options = options or CompressOptions()
    path = Path(path)
    if not os.access(path, os.R_OK) and path.exists():
        raise InputError(path, "permission denied")
    stage("read")
    doc = open_document(path, bvh_units=options.bvh_units, allow_outside=options.allow_outside or None)
    return compress_document(
        doc, output, options, in_place=in_place, dry_run=dry_run, protect=protect, before_save=before_save, run=run
    )
