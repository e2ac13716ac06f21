"""glTF 2.0 accessor decoding and encoding in numpy (pygltflib has no accessor decoder).

Works on the parsed JSON (plain dicts) and the bytes of each buffer. Every read is bounds-checked with Python
integers before anything is allocated, so a malformed file gives :class:`AccessorError` (the reader turns it
into :class:`kfusd.errors.InputError`) instead of an IndexError, a short slice or a huge allocation.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from kfusd import limits
from kfusd.errors import InputError
from kfusd.model import Storage
from kfusd.storage import decode_components
from kfusd.storage import encode as storage_encode

BYTE, UNSIGNED_BYTE, SHORT, UNSIGNED_SHORT, UNSIGNED_INT, FLOAT = 5120, 5121, 5122, 5123, 5125, 5126

COMPONENT_DTYPES: dict[int, np.dtype] = {
    BYTE: np.dtype("<i1"),
    UNSIGNED_BYTE: np.dtype("<u1"),
    SHORT: np.dtype("<i2"),
    UNSIGNED_SHORT: np.dtype("<u2"),
    UNSIGNED_INT: np.dtype("<u4"),
    FLOAT: np.dtype("<f4"),
}
TYPE_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}

STORAGE_FORMATS: dict[Storage, tuple[int, bool]] = {
    Storage.FLOAT32: (FLOAT, False),
    Storage.INT8_NORM: (BYTE, True),
    Storage.UINT8_NORM: (UNSIGNED_BYTE, True),
    Storage.INT16_NORM: (SHORT, True),
    Storage.UINT16_NORM: (UNSIGNED_SHORT, True),
}
"""glTF (componentType, normalized) of each storage glTF can hold (it has no half floats)."""

FORMAT_STORAGES = {fmt: s for s, fmt in STORAGE_FORMATS.items()}

MAX_ZERO_FILLED = 1 << 26
"""Most components an accessor without a bufferView (all zeros, maybe sparse) may claim: 64 Mi."""

DECODED_BYTES_PER_COMPONENT = 3 * 8
"""Memory the reader plans per accessor component: the stored array, its float64 decoding and one more float64
copy (np.diff of key times, a sparse substitution, the model's values), 8 bytes each at most."""

MEMORY_CHECK_FLOOR = 64 * 1024**2
"""Decodings estimated below this (64 MiB) skip the memory check (it reads /proc; every file has many accessors)."""


class AccessorError(ValueError):
    """Malformed accessor, bufferView or buffer data; the message says which."""


def _get(items: list, index: object, what: str) -> dict:
    if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < len(items):
        raise AccessorError(f"{what} index {index!r} out of range (there are {len(items)})")
    item = items[index]
    if not isinstance(item, dict):
        raise AccessorError(f"{what} {index} is not an object")
    return item


def _int(obj: dict, key: str, where: str, default: int | None = None, minimum: int = 0) -> int:
    value = obj.get(key, default)
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise AccessorError(f"{where}: {key} {value!r} is not an integer >= {minimum}")
    return value


@dataclass(frozen=True)
class AccessorFormat:
    """What an accessor holds: component dtype, components per element, normalized flag and count."""

    component_type: int
    components: int
    normalized: bool
    count: int
    type: str

    @property
    def dtype(self) -> np.dtype:
        return COMPONENT_DTYPES[self.component_type]

    @property
    def element_size(self) -> int:
        return self.dtype.itemsize * self.components

    @property
    def storage(self) -> Storage | None:
        return FORMAT_STORAGES.get((self.component_type, self.normalized))


def accessor_format(doc: dict, index: int, *, strict: bool = True) -> AccessorFormat:
    """The format of accessor ``index``, checked (componentType, type, count; with ``strict``, also the rules
    a decoder relies on: no normalized floats or UNSIGNED_INT, no integer matrices)."""
    acc = _get(doc.get("accessors") or [], index, "accessor")
    where = f"accessor {index}"
    ctype = acc.get("componentType")
    if not isinstance(ctype, int) or ctype not in COMPONENT_DTYPES:
        raise AccessorError(f"{where}: unsupported componentType {ctype!r}")
    atype = acc.get("type")
    if not isinstance(atype, str) or atype not in TYPE_COMPONENTS:
        raise AccessorError(f"{where}: unknown type {atype!r}")
    if strict and atype.startswith("MAT") and ctype != FLOAT:
        raise AccessorError(f"{where}: integer matrices (padded columns) are not supported")
    normalized = acc.get("normalized", False)
    if strict and not isinstance(normalized, bool):
        raise AccessorError(f"{where}: normalized {normalized!r} is not a boolean")
    if strict and normalized and ctype in (FLOAT, UNSIGNED_INT):
        raise AccessorError(f"{where}: normalized is not allowed for componentType {ctype}")
    count = _int(acc, "count", where, minimum=1)
    return AccessorFormat(ctype, TYPE_COMPONENTS[atype], normalized is True, count, atype)


def buffer_view_range(doc: dict, buffers: list[bytes | None], index: int) -> tuple[bytes, int, int, int | None]:
    """(buffer bytes, byteOffset, byteLength, byteStride) of bufferView ``index``, checked against its buffer."""
    bv = _get(doc.get("bufferViews") or [], index, "bufferView")
    where = f"bufferView {index}"
    buf_index = bv.get("buffer")
    _get(doc.get("buffers") or [], buf_index, f"{where}: buffer")
    data = buffers[buf_index]
    if data is None:
        raise AccessorError(f"{where}: buffer {buf_index} holds no data (a compression fallback)")
    offset = _int(bv, "byteOffset", where, default=0)
    length = _int(bv, "byteLength", where, minimum=1)
    if offset + length > len(data):
        raise AccessorError(
            f"{where}: bytes {offset}..{offset + length} lie outside buffer {buf_index} ({len(data)} bytes)"
        )
    stride = bv.get("byteStride")
    if stride is not None and (not isinstance(stride, int) or isinstance(stride, bool) or not 4 <= stride <= 252):
        raise AccessorError(f"{where}: byteStride {stride!r} is not an integer in 4..252")
    return data, offset, length, stride


def _read_elements(
    doc: dict,
    buffers: list[bytes | None],
    bv_index: int,
    byte_offset: int,
    count: int,
    dtype: np.dtype,
    components: int,
    where: str,
    strided: bool = True,
) -> np.ndarray:
    """Raw elements (count, components) of ``dtype`` from a bufferView, honouring byteStride."""
    data, bv_offset, bv_length, stride = buffer_view_range(doc, buffers, bv_index)
    item = dtype.itemsize * components
    if not strided or stride is None:
        stride = item
    if stride < item:
        raise AccessorError(f"{where}: byteStride {stride} is smaller than one element ({item} bytes)")
    if byte_offset % dtype.itemsize:
        raise AccessorError(f"{where}: byteOffset {byte_offset} is not a multiple of the component size")
    span = (count - 1) * stride + item
    if byte_offset + span > bv_length:
        raise AccessorError(
            f"{where}: {count} elements of {item} bytes (stride {stride}) at offset {byte_offset} need "
            f"{byte_offset + span} bytes but bufferView {bv_index} has {bv_length}"
        )
    start = bv_offset + byte_offset
    raw = np.frombuffer(data, dtype=np.uint8, count=span, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(count, item), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, components)


@dataclass
class DecodeBudget:
    """The memory the accessor decodings of one document have planned so far, checked **cumulatively**: 300
    samplers sharing one 1M-key accessor must not pass 300 separate checks (they reached 3.7 GB)."""

    planned: int = 0
    """Bytes planned so far (:data:`DECODED_BYTES_PER_COMPONENT` per component decoded)."""

    def charge(self, components: int, where: str) -> None:
        """Add one decoding of ``components`` values; AccessorError when the total would not fit the budget."""
        self.planned += components * DECODED_BYTES_PER_COMPONENT
        if self.planned < MEMORY_CHECK_FLOOR:
            return
        try:
            limits.check_memory(
                None,
                self.planned,
                f"decoding {where} ({components} components; {limits.format_bytes(self.planned)} "
                "with the document's other accessors)",
            )
        except InputError as e:
            raise AccessorError(e.problem) from None


def read_accessor_raw(
    doc: dict, buffers: list[bytes | None], index: int, budget: DecodeBudget | None = None
) -> np.ndarray:
    """Accessor ``index`` as stored: (count, components) of its component dtype, sparse substitution applied.
    ``budget``: charge the decoding to a document's cumulative budget (else it is checked alone)."""
    fmt = accessor_format(doc, index)
    acc = doc["accessors"][index]
    where = f"accessor {index}"
    components = fmt.count * fmt.components
    if acc.get("bufferView") is None and components > MAX_ZERO_FILLED:
        raise AccessorError(f"{where}: count {fmt.count} without a bufferView is implausibly large")
    if budget is None:
        _check_decoding_memory(components, where)
    else:
        budget.charge(components, where)
    if acc.get("bufferView") is not None:
        values = _read_elements(
            doc,
            buffers,
            acc["bufferView"],
            _int(acc, "byteOffset", where, default=0),
            fmt.count,
            fmt.dtype,
            fmt.components,
            where,
        )
    else:
        values = np.zeros((fmt.count, fmt.components), dtype=fmt.dtype)
    sparse = acc.get("sparse")
    if sparse is not None:
        if not isinstance(sparse, dict):
            raise AccessorError(f"{where}: sparse is not an object")
        n = _int(sparse, "count", f"{where} sparse", minimum=1)
        if n > fmt.count:
            raise AccessorError(f"{where}: sparse count {n} exceeds the accessor count {fmt.count}")
        indices, sparse_values = sparse.get("indices"), sparse.get("values")
        if not isinstance(indices, dict) or not isinstance(sparse_values, dict):
            raise AccessorError(f"{where}: sparse needs indices and values objects")
        ictype = indices.get("componentType")
        if not isinstance(ictype, int) or ictype not in (UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT):
            raise AccessorError(f"{where}: sparse indices componentType {ictype!r} is not an unsigned integer")
        idx = _read_elements(
            doc,
            buffers,
            indices.get("bufferView"),
            _int(indices, "byteOffset", f"{where} sparse indices", default=0),
            n,
            COMPONENT_DTYPES[ictype],
            1,
            f"{where} sparse indices",
            strided=False,
        )[:, 0].astype(np.int64)
        if np.any(idx >= fmt.count) or (n > 1 and np.any(np.diff(idx) <= 0)):
            raise AccessorError(f"{where}: sparse indices must be strictly increasing and below {fmt.count}")
        vals = _read_elements(
            doc,
            buffers,
            sparse_values.get("bufferView"),
            _int(sparse_values, "byteOffset", f"{where} sparse values", default=0),
            n,
            fmt.dtype,
            fmt.components,
            f"{where} sparse values",
            strided=False,
        )
        values = values.copy()
        values[idx] = vals
    return values


def _check_decoding_memory(components: int, where: str) -> None:
    """AccessorError when decoding ``components`` values would not fit :func:`kfusd.limits.memory_budget`
    (checked before anything is allocated: an accessor without a bufferView costs nothing in the file)."""
    needed = components * DECODED_BYTES_PER_COMPONENT
    if needed < MEMORY_CHECK_FLOOR:
        return
    try:
        limits.check_memory(None, needed, f"decoding {where} ({components} components)")
    except InputError as e:
        raise AccessorError(e.problem) from None


def dequantize(raw: np.ndarray, normalized: bool) -> np.ndarray:
    """float64 values of stored glTF components: :func:`kfusd.storage.decode_components` (the one decoder)."""
    return decode_components(raw, normalized)


def quantize(values: np.ndarray, storage: Storage) -> np.ndarray:
    """Stored components for float values: float32, or round-half-away(clip(f) * max) for normalized integers
    (:func:`kfusd.storage.encode`, the definition the error metric uses), as little-endian glTF components."""
    ctype, _ = STORAGE_FORMATS[storage]
    return storage_encode(values, storage).astype(COMPONENT_DTYPES[ctype])


# --------------------------------------------------------------------------------------------- references

DRACO = "KHR_draco_mesh_compression"
INSTANCING = "EXT_mesh_gpu_instancing"
MESHOPT = "EXT_meshopt_compression"

Ref = tuple[dict, str]
"""(object, key) of an index in the JSON: ``obj[key]`` is the index."""


def _refs(obj: object, key: str) -> Iterator[Ref]:
    if isinstance(obj, dict) and obj.get(key) is not None:
        yield obj, key


def extension_object(obj: object, name: str) -> dict | None:
    ext = obj.get("extensions") if isinstance(obj, dict) else None
    value = ext.get(name) if isinstance(ext, dict) else None
    return value if isinstance(value, dict) else None


def is_meshopt_fallback(buffer: object) -> bool:
    """True for a buffer marked ``EXT_meshopt_compression.fallback`` (its data is only for loaders without
    meshopt support; it may be absent)."""
    ext = extension_object(buffer, MESHOPT)
    return ext is not None and ext.get("fallback") is True


def _primitives(doc: dict) -> Iterator[dict]:
    for mesh in doc.get("meshes") or []:
        prims = mesh.get("primitives") if isinstance(mesh, dict) else None
        for prim in prims if isinstance(prims, list) else []:
            if isinstance(prim, dict):
                yield prim


def _dict_values(obj: object) -> Iterator[Ref]:
    if isinstance(obj, dict):
        for name in obj:
            yield from _refs(obj, name)


def accessor_refs(doc: dict, *, animations: bool = True, others: bool = True) -> Iterator[Ref]:
    """Every place the JSON names an accessor: mesh attributes, indices and morph targets, skins, GPU
    instancing attributes and (``animations``) animation samplers."""
    if others:
        for prim in _primitives(doc):
            yield from _dict_values(prim.get("attributes"))
            yield from _refs(prim, "indices")
            targets = prim.get("targets")
            for target in targets if isinstance(targets, list) else []:
                yield from _dict_values(target)
        for skin in doc.get("skins") or []:
            yield from _refs(skin, "inverseBindMatrices")
        for node in doc.get("nodes") or []:
            inst = extension_object(node, INSTANCING)
            if inst:
                yield from _dict_values(inst.get("attributes"))
    if animations:
        for anim in doc.get("animations") or []:
            samplers = anim.get("samplers") if isinstance(anim, dict) else None
            for sampler in samplers if isinstance(samplers, list) else []:
                yield from _refs(sampler, "input")
                yield from _refs(sampler, "output")


def accessor_view_refs(accessor: dict) -> Iterator[Ref]:
    """The bufferView indices of one accessor: its own and its sparse indices' and values'."""
    yield from _refs(accessor, "bufferView")
    sparse = accessor.get("sparse")
    if isinstance(sparse, dict):
        yield from _refs(sparse.get("indices"), "bufferView")
        yield from _refs(sparse.get("values"), "bufferView")


def non_accessor_view_refs(doc: dict) -> Iterator[Ref]:
    """BufferView indices named outside accessors: images and Draco-compressed primitives."""
    for image in doc.get("images") or []:
        yield from _refs(image, "bufferView")
    for prim in _primitives(doc):
        yield from _refs(extension_object(prim, DRACO), "bufferView")


def check_document(doc: dict, buffers: list[bytes | None]) -> None:
    """Check every accessor, bufferView and buffer index and range the writer relies on (AccessorError)."""
    accessors = doc.get("accessors") or []
    views = doc.get("bufferViews") or []
    for obj, key in accessor_refs(doc):
        _get(accessors, obj[key], f"{key}: accessor")
    for obj, key in non_accessor_view_refs(doc):
        _get(views, obj[key], f"{key}: bufferView")
    for i, acc in enumerate(accessors):
        fmt = accessor_format(doc, i, strict=False)  # animation accessors get the strict check when decoded
        for obj, key in accessor_view_refs(acc):
            _get(views, obj[key], f"accessor {i}: bufferView")
        for part, length in accessor_parts(acc):
            offset = _int(part, "byteOffset", f"accessor {i}", default=0)
            view = _get(views, part.get("bufferView"), f"accessor {i}: bufferView")
            stride = view.get("byteStride") if part is acc else None
            span = length if not isinstance(stride, int) else (fmt.count - 1) * stride + fmt.element_size
            if offset + span > _int(view, "byteLength", f"bufferView {part['bufferView']}", minimum=1):
                raise AccessorError(f"accessor {i}: data runs past the end of bufferView {part['bufferView']}")
    for v in range(len(views)):
        _get(doc.get("buffers") or [], views[v].get("buffer"), f"bufferView {v}: buffer")
        if buffers[views[v]["buffer"]] is not None:
            buffer_view_range(doc, buffers, v)
        meshopt = extension_object(views[v], MESHOPT)
        if meshopt is not None:
            _get(doc.get("buffers") or [], meshopt.get("buffer"), f"bufferView {v} {MESHOPT}: buffer")
            data = buffers[meshopt["buffer"]]
            end = _int(meshopt, "byteOffset", f"bufferView {v}", default=0) + _int(
                meshopt, "byteLength", f"bufferView {v}", minimum=1
            )
            if data is None or end > len(data):
                raise AccessorError(f"bufferView {v}: {MESHOPT} data lies outside buffer {meshopt['buffer']}")


def accessor_parts(acc: dict) -> Iterator[tuple[dict, int]]:
    """(object holding bufferView and byteOffset, packed byte length) of an accessor's data: the base part and
    the sparse indices and values. Call on checked accessors only."""
    ctype, atype = acc.get("componentType"), acc.get("type")
    if (
        not isinstance(ctype, int)
        or not isinstance(atype, str)
        or ctype not in COMPONENT_DTYPES
        or atype not in TYPE_COMPONENTS
    ):
        raise AccessorError(f"accessor has componentType {ctype!r} / type {atype!r}")
    element = COMPONENT_DTYPES[ctype].itemsize * TYPE_COMPONENTS[atype]
    if acc.get("bufferView") is not None:
        yield acc, acc["count"] * element
    sparse = acc.get("sparse")
    if isinstance(sparse, dict):
        count = _int(sparse, "count", "sparse", minimum=1)
        indices, values = sparse.get("indices"), sparse.get("values")
        if not isinstance(indices, dict) or not isinstance(values, dict):
            raise AccessorError("sparse needs indices and values objects")
        ictype = indices.get("componentType")
        if not isinstance(ictype, int) or ictype not in (UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT):
            raise AccessorError(f"sparse indices componentType {ictype!r} is not an unsigned integer")
        yield indices, count * COMPONENT_DTYPES[ictype].itemsize
        yield values, count * element


def animation_bytes(doc: dict) -> int:
    """Bytes of the data the animation samplers use: the union of the byte ranges of every input and output
    accessor (and sparse index/value arrays), padding and unrelated data sharing a bufferView excluded. A
    bufferView stored with EXT_meshopt_compression counts its compressed size. This is the one definition of a
    glTF file's animation bytes (the report's and the benchmarks'). Raises KeyError, TypeError, ValueError or
    IndexError on a malformed document (callers name the file)."""
    ranges: dict[int, list[tuple[int, int]]] = {}
    views = doc.get("bufferViews") or []
    accessors = doc.get("accessors") or []
    compressed: dict[int, int] = {}

    def add(view_index: int, offset: int, length: int) -> None:
        view = views[view_index]
        meshopt = (view.get("extensions") or {}).get("EXT_meshopt_compression")
        if meshopt is not None:
            compressed[view_index] = int(meshopt["byteLength"])
            return
        start = int(view.get("byteOffset", 0)) + offset
        ranges.setdefault(int(view.get("buffer", 0)), []).append((start, start + length))

    used = set()
    for anim in doc.get("animations") or []:
        for sampler in anim.get("samplers") or []:
            used.update((sampler["input"], sampler["output"]))
    for a in sorted(used):
        acc = accessors[a]
        elem = TYPE_COMPONENTS[acc["type"]] * COMPONENT_DTYPES[acc["componentType"]].itemsize
        count = int(acc["count"])
        if acc.get("bufferView") is not None:
            stride = int(views[acc["bufferView"]].get("byteStride") or elem)
            add(acc["bufferView"], int(acc.get("byteOffset", 0)), stride * (count - 1) + elem if count else 0)
        sparse = acc.get("sparse")
        if sparse:
            n = int(sparse["count"])
            ind, val = sparse["indices"], sparse["values"]
            add(ind["bufferView"], int(ind.get("byteOffset", 0)), n * COMPONENT_DTYPES[ind["componentType"]].itemsize)
            add(val["bufferView"], int(val.get("byteOffset", 0)), n * elem)
    total = sum(compressed.values())
    for spans in ranges.values():
        end = -1
        for a, b in sorted(spans):
            if a > end:
                total += b - a
                end = b
            elif b > end:
                total += b - end
                end = b
    return total


CHANNEL_KINDS = ("rotation", "translation", "scale", "weights", "times")
"""The kinds of animation data :func:`animation_bytes_by_kind` counts (the channel target paths, and the key
times of the sampler inputs)."""


def animation_bytes_by_kind(doc: dict) -> dict[str, int]:
    """:func:`animation_bytes` split by what the data is: ``times`` (sampler inputs), and the outputs by their
    channels' target path (``rotation``, ``translation``, ``scale``, ``weights``; ``other`` for channels without
    a node path, e.g. KHR_animation_pointer). An accessor shared by several kinds counts under the first (inputs
    first); a meshopt-compressed bufferView's compressed size is shared among its accessors by their decoded
    bytes. Each kind's figure counts its own byte ranges once, so the kinds add up to :func:`animation_bytes`
    unless accessors of different kinds overlap. Raises like :func:`animation_bytes` on a malformed document."""
    kind_of: dict[int, str] = {}
    for anim in doc.get("animations") or []:
        samplers = anim.get("samplers") or []
        for sampler in samplers:
            kind_of.setdefault(sampler["input"], "times")
        for channel in anim.get("channels") or []:
            path = (channel.get("target") or {}).get("path")
            kind = path if path in CHANNEL_KINDS[:4] else "other"
            kind_of.setdefault(samplers[channel["sampler"]]["output"], kind)
        for sampler in samplers:
            kind_of.setdefault(sampler["output"], "other")
    views = doc.get("bufferViews") or []
    accessors = doc.get("accessors") or []
    out = {k: 0 for k in CHANNEL_KINDS}
    by_kind: dict[str, list[int]] = {}
    for a, kind in kind_of.items():
        by_kind.setdefault(kind, []).append(a)
    for kind, members in sorted(by_kind.items()):
        plain: list[int] = []
        for a in members:
            view = accessors[a].get("bufferView")
            meshopt = (views[view].get("extensions") or {}).get(MESHOPT) if view is not None else None
            if meshopt is None:
                plain.append(a)
                continue
            acc = accessors[a]
            elem = TYPE_COMPONENTS[acc["type"]] * COMPONENT_DTYPES[acc["componentType"]].itemsize
            share = elem * int(acc["count"]) / max(1, int(views[view]["byteLength"]))
            out[kind] = out.get(kind, 0) + round(share * int(meshopt["byteLength"]))
        if plain:
            sub = {"bufferViews": views, "accessors": accessors}
            sub["animations"] = [{"samplers": [{"input": a, "output": a} for a in plain]}]
            out[kind] = out.get(kind, 0) + animation_bytes(sub)
    return out
