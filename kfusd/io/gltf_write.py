"""glTF 2.0 writing: patch a loaded document's animation samplers and repack its binary data.

What changes and what does not:

- Each given track replaces its channel's sampler data (new input and output accessors). Keys whose time and
  value the caller left exactly as read keep their original stored bytes; a track left entirely as read keeps its
  original sampler. Byte-identical data is stored once: every sampler input (and output) points at the
  lowest-numbered accessor holding the same stored data in the same format (``componentType``, ``normalized``,
  ``type``, count; meshopt filter), the samplers left as read included, whose own copies are then dropped.
- All binary data ends up in one buffer (GLB BIN chunk, or ``<stem>.bin``); bufferViews are 4-byte aligned.
  Accessors and bufferViews that only the replaced samplers used are dropped; every accessor, bufferView and
  buffer index in the JSON is re-pointed. BufferViews used only by animation samplers are dissolved and their
  surviving accessors packed with the new ones into one animation bufferView; every other bufferView is copied
  byte for byte (mesh data, images, Draco and meshopt-compressed data included).
- Everything else in the JSON (``asset``, extensions, extras, names, key order) is kept as parsed, except that an
  animation whose keys changed records ``Clip.prior`` in ``extras.kfusd`` (provenance: what kfusd spent, so that a
  later run spends only what is left of the bound; see :func:`kfusd.model.checked_prior`).
- Documents using an extension kfusd does not know might hold accessor or bufferView indices kfusd cannot see;
  for them nothing is dropped or renumbered (old animation accessors stay, unused) and a note says so.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from kfusd.errors import UsageError
from kfusd.io import meshopt_layout
from kfusd.io.gltf_accessors import (
    DRACO,
    FLOAT,
    INSTANCING,
    MESHOPT,
    STORAGE_FORMATS,
    TYPE_COMPONENTS,
    UNSIGNED_BYTE,
    UNSIGNED_INT,
    UNSIGNED_SHORT,
    AccessorError,
    Ref,
    accessor_parts,
    accessor_refs,
    accessor_view_refs,
    dequantize,
    extension_object,
    is_meshopt_fallback,
    non_accessor_view_refs,
    quantize,
    read_accessor_raw,
)
from kfusd.io.gltf_read import ALLOWED_STORAGE, CHUNK_BIN, CHUNK_JSON, OUTPUT_TYPE, ChannelSource, clip_names
from kfusd.io.web_plan import REST_SLOT, WebPlan, WebStorage, layered_targets, node_rest, plan_web
from kfusd.model import Clip, Interpolation, Kind, Track, checked_prior
from kfusd.provenance import DIGEST_KEY, gltf_digest

KNOWN_EXTENSIONS = {
    "KHR_mesh_quantization",
    "KHR_texture_transform",
    "KHR_texture_basisu",
    "KHR_lights_punctual",
    "KHR_xmp_json_ld",
    "KHR_animation_pointer",
    "KHR_node_visibility",
    "EXT_texture_webp",
    "EXT_texture_avif",
    "EXT_lights_image_based",
    "MSFT_texture_dds",
    "MSFT_lod",
    DRACO,
    INSTANCING,
    MESHOPT,
}
"""Extensions whose objects hold no accessor, bufferView or buffer index, or whose indices the writer re-points.
Every ``KHR_materials_*`` extension is known too (materials reference textures only)."""

ALIGN = 4


def _known(name: str) -> bool:
    return name in KNOWN_EXTENSIONS or name.startswith("KHR_materials_")


def extension_names(doc: object) -> set[str]:
    """Every extension named in ``extensionsUsed`` or as a key of any ``extensions`` object."""
    names: set[str] = set()
    stack = [doc]
    while stack:
        obj = stack.pop()
        if isinstance(obj, dict):
            for key, value in obj.items():
                if key == "extensions" and isinstance(value, dict):
                    names.update(value)
                stack.append(value)
        elif isinstance(obj, list):
            stack.extend(obj)
    used = doc.get("extensionsUsed") if isinstance(doc, dict) else None
    if isinstance(used, list):
        names.update(x for x in used if isinstance(x, str))
    return names


def _remap(refs: list[Ref], mapping: dict[int, int]) -> None:
    for container, key in refs:
        container[key] = mapping[container[key]]


# --------------------------------------------------------------------------------------------- encoding


@dataclass
class _Encoded:
    """A track encoded as glTF sampler data."""

    interpolation: Interpolation
    times: np.ndarray  # float32 (N,)
    raw: np.ndarray  # (N, K, C) stored components
    component_type: int
    normalized: bool
    type: str
    sparse: bool = False
    """Store the output as a sparse accessor over zeros where that takes fewer bytes (the input's was sparse)."""
    filter_rows: np.ndarray | None = None
    """With ``WebStorage.meshopt``: the output as EXT_meshopt_compression filter rows (count, stride) uint8, whose
    decoding is ``raw``; ``filter`` names the filter."""
    filter: str = "NONE"
    time_rows: np.ndarray | None = None
    """With ``WebStorage.meshopt``: the key times as EXPONENTIAL filter rows (N, 4) uint8 decoding to ``times``."""

    def key(self) -> tuple:
        return (
            self.interpolation,
            self.times.tobytes(),
            self.component_type,
            self.normalized,
            self.raw.tobytes(),
            self.filter,
        )

    def same_as(self, source: ChannelSource) -> bool:
        """True when this is exactly the data read (then the original sampler and accessors are kept)."""
        return (
            self.interpolation == source.interpolation
            and (self.component_type, self.normalized) == STORAGE_FORMATS[source.storage]
            and np.array_equal(self.times.astype(np.float64), source.times)
            and self.raw.shape == source.raw.shape
            and self.raw.tobytes() == source.raw.tobytes()
        )


def encode_track(track: Track, source: ChannelSource, where: str) -> _Encoded:
    """glTF sampler data for a track; keys whose time and value are unchanged keep their stored bytes."""
    if track.kind != source.kind:
        raise ValueError(f"{where}: track kind {track.kind.value} does not match the channel ({source.kind.value})")
    if track.components != source.components:
        raise ValueError(f"{where}: {track.components} components, the channel has {source.components}")
    if track.storage not in STORAGE_FORMATS or track.storage not in ALLOWED_STORAGE[track.kind]:
        raise UsageError(None, f"{where}: glTF cannot store {track.kind.value} as {track.storage.value}")
    times = track.times.astype(np.float32)
    if not np.all(np.isfinite(times)) or (len(times) > 1 and not np.all(np.diff(times) > 0)):
        raise ValueError(f"{where}: key times are not finite and strictly increasing as float32 seconds")
    cubic = track.interpolation == Interpolation.CUBICSPLINE
    if cubic:
        if len(times) < 2:
            raise ValueError(f"{where}: CUBICSPLINE needs at least 2 keys in glTF")
        stack = np.stack([track.in_tangents, track.values, track.out_tangents], axis=1)
    else:
        stack = track.values[:, None, :]
    if not np.all(np.isfinite(stack)):
        raise ValueError(f"{where}: values are not finite")
    value_slot = 1 if cubic else 0
    encodable = stack.copy()
    if track.kind == Kind.ROTATION:
        v = encodable[:, value_slot]
        norms = np.linalg.norm(v, axis=-1, keepdims=True)
        if np.any(norms < 1e-6):
            raise ValueError(f"{where}: a rotation key is a zero quaternion")
        encodable[:, value_slot] = v / norms
    raw = quantize(encodable, track.storage)
    if track.storage == source.storage and track.interpolation == source.interpolation and len(source.times):
        pos = np.clip(np.searchsorted(source.times, track.times), 0, len(source.times) - 1)
        same = source.times[pos] == track.times
        same &= np.all(source.decoded[pos] == stack, axis=(1, 2))
        raw[same] = source.raw[pos[same]]
    ctype, normalized = STORAGE_FORMATS[track.storage]
    return _Encoded(track.interpolation, times, raw, ctype, normalized, OUTPUT_TYPE[track.kind], source.sparse_output)


def sparse_parts(raw: np.ndarray, components: int) -> tuple[dict, bytes, bytes] | None:
    """A glTF ``sparse`` object (bufferViews to fill in) with its index and value bytes for output data ``raw``
    over an all-zeros base, when that is smaller than storing ``raw`` densely; None otherwise. ``components``
    per accessor element (1 for SCALAR weights)."""
    elements = raw.reshape(-1, components)
    nonzero = np.flatnonzero(np.any(elements != 0, axis=1))
    dense = elements.nbytes
    if len(nonzero) == 0:
        return {}, b"", b""  # no bufferView and no sparse: the accessor is all zeros
    top = int(nonzero[-1])
    itype, idtype = (
        (UNSIGNED_BYTE, np.uint8)
        if top < 256
        else (UNSIGNED_SHORT, np.uint16)
        if top < 65536
        else (UNSIGNED_INT, np.uint32)
    )
    indices = nonzero.astype(idtype).tobytes()
    values = elements[nonzero].tobytes()
    pad = -len(indices) % ALIGN
    if len(indices) + pad + len(values) >= dense:
        return None
    sparse = {
        "count": len(nonzero),
        "indices": {"bufferView": -1, "componentType": itype},
        "values": {"bufferView": -1},
    }
    return sparse, indices, values


# --------------------------------------------------------------------------------------------- web storage


def _web_plan(
    clip: Clip,
    sources: dict[tuple[str, str], ChannelSource],
    web: WebStorage,
    notes: list[str],
    doc: dict,
) -> tuple[dict[str, object], Clip, dict[str, np.ndarray]]:
    """:func:`plan_web` measured at the input's key times of the clip's channels (and the clip's own); the rest
    values of the nodes from ``doc`` (the document the sources were read from) where ``web`` gives none."""
    tracks = [t for t in clip.tracks if (clip.name, t.id) in sources]
    times = [sources[(clip.name, t.id)].times for t in tracks] + [t.times for t in tracks]
    if web.rest is None:
        nodes = {}
        for t in tracks:
            source = sources[(clip.name, t.id)]
            node = (doc["animations"][source.animation]["channels"][source.channel].get("target") or {}).get("node")
            if isinstance(node, int) and t.joint >= 0:
                nodes[t.joint] = node
        rest = node_rest(doc, list(nodes.values()), layered_targets(doc))
        web = dataclasses.replace(web, rest=dict(zip(nodes, rest.values(), strict=True)))
    plan = plan_web(clip, web, np.unique(np.concatenate(times)) if times else np.zeros(0), only=tracks)
    notes.extend(plan.notes)
    return plan.tracks, plan.clip, plan.at_rest


def _apply_plan(enc: _Encoded, q: object) -> _Encoded:
    """``enc`` stored as the plan ``q`` (a :class:`kfusd.io.gltf_quantize.Quantized`) says."""
    assert q is not None
    storage = q.storage  # type: ignore[attr-defined]
    enc.component_type, enc.normalized = STORAGE_FORMATS[storage]
    enc.raw = np.ascontiguousarray(q.raw)  # type: ignore[attr-defined]
    enc.filter = q.filter  # type: ignore[attr-defined]
    enc.filter_rows = q.rows  # type: ignore[attr-defined]
    if q.times is not None:  # type: ignore[attr-defined]
        enc.times = q.times  # type: ignore[attr-defined]
        enc.time_rows = q.time_rows  # type: ignore[attr-defined]
    return enc


# --------------------------------------------------------------------------------------------- writer


@dataclass
class _Blob:
    """The output buffer under construction: 4-byte aligned pieces."""

    parts: list[bytes] = field(default_factory=list)
    size: int = 0

    def add(self, data: bytes) -> int:
        pad = -self.size % ALIGN
        if pad:
            self.parts.append(b"\0" * pad)
            self.size += pad
        offset = self.size
        self.parts.append(data)
        self.size += len(data)
        return offset

    def bytes(self) -> bytes:
        data = b"".join(self.parts)
        return data + b"\0" * (-len(data) % ALIGN)


def patch_document(
    doc_in: dict,
    buffers: list[bytes | None],
    sources: dict[tuple[str, str], ChannelSource],
    clips: list[Clip],
    *,
    web: WebStorage | None = None,
    plans: dict[str, WebPlan] | None = None,
) -> tuple[dict, bytes, list[str]]:
    """A new JSON document and its single binary buffer with the clips' tracks written in. ``doc_in`` must have
    passed :func:`check_document`. The returned document's main buffer (index 0) has ``byteLength`` set and no
    ``uri``; the caller adds one for .gltf output. ``web`` (off by default) quantizes and/or meshopt-compresses
    the animation data (see :class:`WebStorage`); ``plans`` by clip name: the storage :func:`plan_web` chose
    before (so that the report could include it), used instead of planning again."""
    notes: list[str] = []
    web = web if web is not None and web.active else None
    doc = copy.deepcopy(doc_in)
    accessors: list[dict] = list(doc.get("accessors") or [])
    views: list[dict] = list(doc.get("bufferViews") or [])
    n_original = len(accessors)
    new_data: dict[int, bytes | list[tuple[dict, bytes]]] = {}
    """Data of each new accessor: its bytes, or (object holding a bufferView, bytes) per part (sparse)."""
    input_accessors = _original_inputs(doc_in, buffers)  # float32 times bytes -> accessor, reused when equal
    filtered: dict[int, tuple[np.ndarray, str]] = {}
    """New output accessors stored through a meshopt filter: their filter rows and the filter's name."""

    output_accessors: dict[tuple, int] = {}
    """New output accessors by their content (:func:`_content_key`), reused when equal."""
    content: dict[int, tuple] = {}
    """Content key of each new accessor (for :func:`_share_identical`)."""

    def add_accessor(acc: dict, data: bytes | list[tuple[dict, bytes]]) -> int:
        accessors.append(acc)
        new_data[len(accessors) - 1] = data
        return len(accessors) - 1

    def sampler_accessors(enc: _Encoded) -> tuple[int, int]:
        tbytes = enc.times.tobytes()
        if tbytes not in input_accessors:
            time_filter = ("EXPONENTIAL", enc.time_rows.tobytes()) if enc.time_rows is not None else ("NONE", b"")
            content[len(accessors)] = _content_key(FLOAT, False, "SCALAR", len(enc.times), tbytes, *time_filter)
            if enc.time_rows is not None:
                filtered[len(accessors)] = (enc.time_rows, "EXPONENTIAL")
            input_accessors[tbytes] = add_accessor(
                {
                    "bufferView": -1,
                    "componentType": FLOAT,
                    "count": len(enc.times),
                    "type": "SCALAR",
                    "min": [float(enc.times.min())],
                    "max": [float(enc.times.max())],
                },
                tbytes,
            )
        out: dict = {"bufferView": -1, "componentType": enc.component_type}
        if enc.normalized:
            out["normalized"] = True
        per_element = TYPE_COMPONENTS[enc.type]
        elements = enc.raw.shape[0] * enc.raw.shape[1] * (enc.raw.shape[2] // per_element)
        out.update(count=elements, type=enc.type)
        rows = ("NONE", b"") if enc.filter_rows is None else (enc.filter, enc.filter_rows.tobytes())
        key = _content_key(enc.component_type, enc.normalized, enc.type, elements, enc.raw.tobytes(), *rows)
        if key in output_accessors:  # byte-identical output data is stored once
            return input_accessors[tbytes], output_accessors[key]
        sparse = sparse_parts(enc.raw, per_element) if enc.sparse and enc.filter_rows is None else None
        if sparse is None:
            index = add_accessor(out, enc.raw.tobytes())
            if enc.filter_rows is not None:
                filtered[index] = (enc.filter_rows, enc.filter)
        else:
            del out["bufferView"]
            spec, indices, values = sparse
            if not spec:
                index = add_accessor(out, [])
            else:
                out["sparse"] = spec
                index = add_accessor(out, [(spec["indices"], indices), (spec["values"], values)])
        content[index] = key
        output_accessors[key] = index
        return input_accessors[tbytes], index

    # 1. new sampler data per channel; a sampler shared by channels that now differ is split
    names = clip_names(doc)
    for clip in clips:
        if clip.name not in names:
            raise ValueError(f"clip {clip.name!r} is not an animation of this document (have {names})")
        a = names.index(clip.name)
        encoded: dict[int, _Encoded] = {}
        plan: dict[str, object] = {}
        at_rest: dict[str, np.ndarray] = {}
        if web is not None and plans and clip.name in plans:
            plan, clip, at_rest = plans[clip.name].tracks, plans[clip.name].clip, plans[clip.name].at_rest
        elif web is not None:
            plan, clip, at_rest = _web_plan(clip, sources, web, notes, doc_in)
        dropped: set[int] = set()
        for track in clip.tracks:
            source = sources.get((clip.name, track.id))
            if source is None or source.animation != a:
                raise ValueError(f"clip {clip.name!r}: track {track.id!r} was not read from this animation")
            if track.id in at_rest:
                _check_rest(doc_in, source, at_rest[track.id], f"{clip.name} track {track.id}")
                dropped.add(source.channel)
                continue
            enc = encode_track(track, source, f"{clip.name} track {track.id}")
            if track.id in plan:
                enc = _apply_plan(enc, plan[track.id])
            if not enc.same_as(source) or (web is not None and web.meshopt):
                encoded[source.channel] = enc
        if encoded or dropped:
            _assign_samplers(doc, doc_in, a, encoded, sampler_accessors)
            _drop_channels(doc["animations"][a], dropped)
            _record_prior(doc["animations"][a], clip, notes, _written_digest(doc_in, clip, sources, encoded, dropped))
    if clips:  # samplers left as read (and new ones) share byte-identical accessors
        _share_identical(doc, doc_in, buffers, n_original, content)

    # 2. which accessors and bufferViews survive
    unknown = sorted(n for n in extension_names(doc_in) if not _known(n))
    conservative = bool(unknown)
    if conservative:
        notes.append(
            f"extensions {', '.join(unknown)} may reference binary data kfusd cannot see: old animation "
            "accessors were kept (unused) and no index was renumbered"
        )
    used_in = {o[k] for o, k in accessor_refs(doc_in)}
    used_out = {o[k] for o, k in accessor_refs(doc)}
    anim_in = {o[k] for o, k in accessor_refs(doc_in, others=False)}
    other_in = {o[k] for o, k in accessor_refs(doc_in, animations=False)}
    keep_acc = [
        i for i in range(len(accessors)) if i in used_out or (i < n_original and (conservative or i not in used_in))
    ]
    # bufferViews only animation accessors use are dissolved: their surviving accessors move
    users: dict[int, set[int]] = {}
    for i in range(n_original):
        for o, k in accessor_view_refs(accessors[i]):
            users.setdefault(o[k], set()).add(i)
    other_views_in = {o[k] for o, k in non_accessor_view_refs(doc_in)}
    dissolve = set()
    if not conservative:
        dissolve = {
            v
            for v, accs in users.items()
            if v not in other_views_in
            and views[v].get("byteStride") is None
            and not views[v].get("extensions")
            and all(i in anim_in and i not in other_in for i in accs)
        }
    views_out = {o[k] for o, k in non_accessor_view_refs(doc)}
    for i in keep_acc:
        if i < n_original:
            views_out.update(o[k] for o, k in accessor_view_refs(accessors[i]))
    views_in = set(users) | other_views_in
    keep_views = [
        v for v in range(len(views)) if v not in dissolve and (conservative or v in views_out or v not in views_in)
    ]

    # 3. repack: kept bufferViews byte for byte, then one bufferView for all moved and new animation data
    # meshopt fallback buffers stay as they are (uri and all); the data of every other buffer goes into one
    fallback = [i for i, b in enumerate(doc_in.get("buffers") or []) if is_meshopt_fallback(b)]
    blob = _Blob()
    view_map: dict[int, int] = {}
    for v in keep_views:
        view = views[v]
        if view["buffer"] not in fallback:
            data = buffers[view["buffer"]]
            assert data is not None  # check_document
            start = view.get("byteOffset", 0)
            view["byteOffset"] = blob.add(data[start : start + view["byteLength"]])
        meshopt = extension_object(view, MESHOPT)
        if meshopt is not None:
            src = buffers[meshopt["buffer"]]
            assert src is not None  # check_document
            start = meshopt.get("byteOffset", 0)
            meshopt["byteOffset"] = blob.add(src[start : start + meshopt["byteLength"]])
            meshopt["buffer"] = -1  # the main buffer, numbered below
        view_map[v] = len(view_map)
    anim_view = len(keep_views)
    anim_start = blob.add(b"")
    moved = False
    streams: dict[tuple[int, str], list[tuple[dict, np.ndarray]]] = {}
    """With meshopt: per (byteStride, filter) the parts going into one compressed bufferView, as rows."""
    # web storage: the animation bufferView holds like data together (times, then each value format), which
    # gzips smaller than input and output interleaved per sampler (cmu_01_01: 442,244 -> 418,884 B deflated)
    layout = sorted(keep_acc, key=lambda i: _layout_key(accessors[i])) if web is not None else keep_acc
    for i in layout:
        acc = accessors[i]
        if i >= n_original:
            data = new_data[i]
            parts = [(acc, data)] if isinstance(data, bytes) else data
        else:
            parts = []
            for part, length in accessor_parts(acc):
                v = part["bufferView"]
                if v in dissolve:
                    start = views[v].get("byteOffset", 0) + part.get("byteOffset", 0)
                    parts.append((part, buffers[views[v]["buffer"]][start : start + length]))
                else:
                    part["bufferView"] = view_map[v]
        for part, data in parts:
            if web is not None and web.meshopt:
                if i in filtered and part is acc:
                    rows, filt = filtered[i]
                else:
                    rows, filt = meshopt_layout.plain_rows(acc, data), "NONE"
                streams.setdefault((rows.shape[1], filt), []).append((part, rows))
                continue
            part["bufferView"] = anim_view
            part["byteOffset"] = blob.add(data) - anim_start
            moved = True
    new_views = [views[v] for v in keep_views]
    if moved:
        new_views.append({"buffer": -1, "byteOffset": anim_start, "byteLength": blob.size - anim_start})
    compressed_views = meshopt_layout.compress_streams(streams, blob.add, len(new_views))
    new_views.extend(compressed_views)
    blob_bytes = blob.bytes()
    first_fallback = 1 if blob_bytes else 0  # buffers: [main (if any data)] + fallback buffers in order
    fallback_map = {b: first_fallback + k for k, b in enumerate(fallback)}
    for view in new_views:
        view["buffer"] = fallback_map.get(view["buffer"], 0)
        meshopt = extension_object(view, MESHOPT)
        if meshopt is not None:
            meshopt["buffer"] = 0

    # 4. renumber
    _remap(list(non_accessor_view_refs(doc)), view_map)
    _remap(list(accessor_refs(doc)), {old: new for new, old in enumerate(keep_acc)})
    for key, items in (("accessors", [accessors[i] for i in keep_acc]), ("bufferViews", new_views)):
        if items or key in doc_in:
            doc[key] = items
    _set_buffers(doc, doc_in, buffers, fallback, len(blob_bytes))
    if compressed_views:
        meshopt_layout.add_placeholder(doc, compressed_views)
    return doc, blob_bytes, notes


def animation_data(doc: dict, blob: bytes) -> bytes:
    """The bytes of every bufferView of ``doc`` (a document :func:`patch_document` returned, ``blob`` its buffer)
    that an animation sampler's accessor uses (sparse parts included), in buffer order: what a gzipped file
    carries for its animation (one bufferView in a web output: times, then each value format)."""
    views = doc.get("bufferViews") or []
    used: set[int] = set()
    for obj, key in accessor_refs(doc, others=False):
        for part, k in accessor_view_refs(doc["accessors"][obj[key]]):
            used.add(part[k])
    spans = sorted(
        (int(views[v].get("byteOffset", 0)), int(views[v]["byteLength"]))
        for v in used
        if views[v].get("buffer", 0) == 0 and extension_object(views[v], MESHOPT) is None
    )
    return b"".join(blob[start : start + length] for start, length in spans)


_LAYOUT_TYPES = {"SCALAR": 0, "VEC4": 1, "VEC3": 2, "VEC2": 3}


def _layout_key(acc: dict) -> tuple:
    """Where an accessor's data goes in the animation bufferView of a web output (a stable sort): float SCALAR
    data (key times) first, then by element type and component format, so that like data lies together."""
    atype, ctype = acc.get("type"), acc.get("componentType")
    times = atype == "SCALAR" and ctype == FLOAT and "min" in acc
    return (
        not times,
        _LAYOUT_TYPES.get(atype, 9) if isinstance(atype, str) else 9,
        str(ctype),
        bool(acc.get("normalized")),
    )


def _assign_samplers(
    doc: dict,
    doc_in: dict,
    a: int,
    encoded: dict[int, _Encoded],
    sampler_accessors: Callable[[_Encoded], tuple[int, int]],
) -> None:
    """Point each channel of animation ``a`` at a sampler holding its data: a channel's own sampler keeps its
    index; when channels sharing one sampler now hold different data, the later ones get appended copies."""
    anim = doc["animations"][a]
    samplers = anim["samplers"]
    assigned: dict[int, object] = {}
    extra: dict[tuple[int, object], int] = {}
    for c, channel in enumerate(anim.get("channels") or []):
        s = channel["sampler"]
        enc = encoded.get(c)
        content: object = ("original", s) if enc is None else enc.key()
        if s not in assigned:
            assigned[s] = content
            if enc is not None:
                _fill_sampler(samplers[s], enc, sampler_accessors)
        elif assigned[s] != content:
            if (s, content) not in extra:
                sampler = copy.deepcopy(doc_in["animations"][a]["samplers"][s])
                if enc is not None:
                    _fill_sampler(sampler, enc, sampler_accessors)
                samplers.append(sampler)
                extra[(s, content)] = len(samplers) - 1
            channel["sampler"] = extra[(s, content)]


def _check_rest(doc: dict, source: ChannelSource, value: np.ndarray, where: str) -> None:
    """ValueError unless the node the channel of ``source`` animates holds ``value`` (its rest as the plan
    measured it) for the channel's path in ``doc``: a plan made for another document."""
    target = doc["animations"][source.animation]["channels"][source.channel].get("target") or {}
    node = target.get("node")
    rest = node_rest(doc, [node])[0] if isinstance(node, int) else None
    slot = REST_SLOT.get(source.kind)
    if rest is None or slot is None or not np.array_equal(rest[slot], value):
        raise ValueError(f"{where}: planned at the node's rest value, which this document does not hold")


def _drop_channels(anim: dict, dropped: set[int]) -> None:
    """Remove the channels numbered ``dropped`` from ``anim`` (planned at rest: three.js plays the node's own
    value) and the samplers no channel uses any more, renumbering the channels' sampler indices."""
    if not dropped:
        return
    channels = [c for k, c in enumerate(anim.get("channels") or []) if k not in dropped]
    samplers = anim.get("samplers") or []
    used = sorted({c["sampler"] for c in channels})
    renumber = {old: new for new, old in enumerate(used)}
    for c in channels:
        c["sampler"] = renumber[c["sampler"]]
    anim["channels"] = channels
    anim["samplers"] = [samplers[i] for i in used]


def _written_digest(
    doc_in: dict, clip: Clip, sources: dict[tuple[str, str], ChannelSource], encoded: dict, dropped: set[int]
) -> str:
    """:func:`kfusd.provenance.gltf_digest` of the clip's channels as written (the stored components a player
    decodes: after quantization, of the keys meshopt's filters decode to), the same as the reader's
    :func:`kfusd.io.gltf_read.played_digest` of the output."""
    channels = []
    for track in clip.tracks:
        s = sources[(clip.name, track.id)]
        if s.channel in dropped:
            continue
        target = doc_in["animations"][s.animation]["channels"][s.channel]["target"]
        enc = encoded.get(s.channel)
        if enc is None:  # kept as read
            keys = (s.interpolation.value, s.times, dequantize(s.raw, STORAGE_FORMATS[s.storage][1]))
        else:
            keys = (enc.interpolation.value, enc.times, dequantize(enc.raw, enc.normalized))
        channels.append((target["node"], target["path"], *keys))
    return gltf_digest(channels)


def _record_prior(anim: dict, clip: Clip, notes: list[str], digest: str) -> None:
    """Provenance of a clip whose keys changed: ``extras.kfusd`` becomes ``clip.prior`` with ``keys_sha256`` =
    ``digest`` (:func:`_written_digest`; merged into the animation's other extras, which stay as they were); a None
    prior removes a ``kfusd`` entry read from the file, since it described other keys."""
    extras = anim.get("extras")
    if clip.prior is None:
        if isinstance(extras, dict) and "kfusd" in extras:
            del extras["kfusd"]
            if not extras:
                del anim["extras"]
        return
    prior = {**checked_prior(clip.prior), DIGEST_KEY: digest}
    if extras is None:
        anim["extras"] = {"kfusd": prior}
    elif isinstance(extras, dict):
        extras["kfusd"] = prior
    else:
        notes.append(
            f"{clip.name}: extras is not an object, so kfusd could not record what it spent; compressing this "
            "output again measures against it as if it were the original"
        )


def _original_inputs(doc: dict, buffers: list[bytes | None]) -> dict[bytes, int]:
    """The original sampler input accessors (dense float SCALAR with min/max) by their time bytes, so new
    samplers with identical times share them instead of adding a copy."""
    out: dict[bytes, int] = {}
    for obj, key in accessor_refs(doc, others=False):
        if key != "input" or obj[key] in out.values():
            continue
        acc = doc["accessors"][obj[key]]
        if acc.get("componentType") != FLOAT or acc.get("type") != "SCALAR" or "sparse" in acc or "min" not in acc:
            continue
        try:
            times = read_accessor_raw(doc, buffers, obj[key])
        except AccessorError:
            continue
        out.setdefault(times.tobytes(), obj[key])
    return out


def _content_key(ctype: int, normalized: bool, atype: str, count: int, raw: bytes, filt: str, rows: bytes) -> tuple:
    """What an animation accessor holds, as a client decodes it, and how it is stored (a meshopt filter and its
    rows, or NONE): accessors with equal keys are interchangeable byte for byte."""
    return (ctype, bool(normalized), atype, count, raw, filt, rows)


def _share_identical(doc: dict, doc_in: dict, buffers: list[bytes | None], n_original: int, content: dict) -> None:
    """Point every sampler input (and output) at the lowest-numbered accessor holding byte-identical data of the
    same format: samplers left as read keep their own copy otherwise (CesiumMan's 19 samplers each had their own
    accessor of the same 48 times). Inputs and outputs are shared among themselves only. Original accessors are
    compared as stored (sparse substitution applied) and count as unfiltered; accessors kfusd cannot decode
    (e.g. meshopt-compressed input data) are left as they are. Accessors no sampler uses any more are dropped
    by the writer like any other replaced animation accessor."""
    accessors = doc.get("accessors") or []
    keys: dict[int, tuple | None] = {}

    def key_of(i: int) -> tuple | None:
        if i not in keys:
            if i >= n_original:
                keys[i] = content.get(i)
            else:
                acc = accessors[i]
                try:
                    raw = read_accessor_raw(doc_in, buffers, i)
                except (AccessorError, KeyError, TypeError, ValueError):
                    keys[i] = None
                else:
                    ctype, atype = acc.get("componentType"), acc.get("type")
                    normalized = acc.get("normalized", False) is True
                    keys[i] = _content_key(ctype, normalized, atype, acc.get("count"), raw.tobytes(), "NONE", b"")
        return keys[i]

    for role in ("input", "output"):
        refs = [(s, role) for anim in doc.get("animations") or [] for s in anim.get("samplers") or []]
        first: dict[tuple, int] = {}
        for sampler, _ in refs:
            i = sampler.get(role)
            k = key_of(i) if isinstance(i, int) else None
            if k is not None and (k not in first or i < first[k]):
                first[k] = i
        for sampler, _ in refs:
            i = sampler.get(role)
            k = key_of(i) if isinstance(i, int) else None
            if k is not None:
                sampler[role] = first[k]


def _fill_sampler(sampler: dict, enc: _Encoded, sampler_accessors: Callable[[_Encoded], tuple[int, int]]) -> None:
    sampler["input"], sampler["output"] = sampler_accessors(enc)
    if "interpolation" in sampler or enc.interpolation != Interpolation.LINEAR:
        sampler["interpolation"] = enc.interpolation.value


def _set_buffers(doc: dict, doc_in: dict, buffers: list[bytes | None], fallback: list[int], length: int) -> None:
    originals = doc_in.get("buffers") or []
    out: list[dict] = []
    if length:
        first = next((i for i in range(len(originals)) if i not in fallback), None)
        main = copy.deepcopy(originals[first]) if first is not None else {}
        main.pop("uri", None)
        main["byteLength"] = length
        out.append(main)
    out.extend(copy.deepcopy(originals[i]) for i in fallback)
    if out:
        doc["buffers"] = out
    else:
        doc.pop("buffers", None)


def to_glb(doc: dict, blob: bytes) -> bytes:
    """A GLB container: JSON chunk padded with spaces, BIN chunk (if any) padded with zeros."""
    text = json.dumps(doc, ensure_ascii=False, separators=(",", ":"), allow_nan=False).encode("utf-8")
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), CHUNK_JSON) + text
    if blob:
        blob += b"\0" * (-len(blob) % 4)
        chunks += struct.pack("<II", len(blob), CHUNK_BIN) + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks


def to_json(doc: dict) -> bytes:
    """A .gltf file's text: indented JSON, UTF-8, trailing newline."""
    return (json.dumps(doc, ensure_ascii=False, indent=2, allow_nan=False) + "\n").encode("utf-8")
