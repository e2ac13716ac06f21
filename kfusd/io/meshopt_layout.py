"""How the glTF writer lays out animation data as EXT_meshopt_compression bufferViews (the codec is
:mod:`kfusd.io.meshopt`): which parts share a compressed stream, in which order, which are stored plain, and the
placeholder buffer the compressed ones decode into.

Each compressed stream costs about 33 bytes besides its data (meshoptimizer's ATTRIBUTES bitstream: a header byte
and a tail of at least 32 bytes holding the first row), so on small files fewer streams, or none, are smaller:
:func:`compress_streams` chooses, per filter, how the writer's (byteStride, filter) streams are grouped and whether
each group is compressed or stored plain (its decoded bytes, what a client reads), whichever is fewest bytes."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from kfusd.io.gltf_accessors import COMPONENT_DTYPES, MESHOPT, TYPE_COMPONENTS

ALIGN = 4
"""Alignment of bufferViews in the placeholder buffer, bytes."""

MERGE_STREAMS = 6
"""Most streams of one filter whose groupings are all tried (2^n subsets); with more, each stays on its own."""

REGROUP = ("NONE", "EXPONENTIAL")
"""Filters whose rows may be regrouped at another byteStride: NONE is lossless bytes, and EXPONENTIAL decodes each
4-byte word on its own, so rows of stride s laid end to end as rows of stride S decode to the same bytes (the
QUATERNION filter decodes 8-byte rows)."""

Stream = tuple[int, str]
"""(byteStride, filter) of a stream the writer fills."""


def plain_rows(acc: dict, data: bytes) -> np.ndarray:
    """Accessor data as rows for a lossless ATTRIBUTES stream: one row per element where the element size is a
    multiple of 4 (up to 256 bytes), else rows of 4 bytes (zero-padded)."""
    ctype, atype = acc.get("componentType"), acc.get("type")
    element = COMPONENT_DTYPES[ctype].itemsize * TYPE_COMPONENTS[atype] if ctype in COMPONENT_DTYPES else 4
    stride = element if element % 4 == 0 and element <= 256 and len(data) % element == 0 else 4
    padded = data + b"\0" * (-len(data) % stride)
    return np.frombuffer(padded, dtype=np.uint8).reshape(-1, stride)


def _as_stride(parts: list[np.ndarray], stride: int) -> np.ndarray:
    """Rows of several parts laid end to end as rows of ``stride`` bytes (the last zero-padded)."""
    data = b"".join(r.tobytes() for r in parts)
    data += b"\0" * (-len(data) % stride)
    return np.frombuffer(data, dtype=np.uint8).reshape(-1, stride)


def _grouping(
    keys: list[Stream], streams: dict[Stream, list[tuple[dict, np.ndarray]]]
) -> list[tuple[list[Stream], int | None]]:
    """Of streams ``keys`` (one filter), the groups to write and each group's byteStride (None: stored plain),
    fewest bytes in all: each stream compressed on its own (the layout where nothing is smaller), each stored
    plain, or groups of them compressed as one stream at one of their strides (:data:`REGROUP` filters)."""
    from kfusd.io import meshopt

    filt = keys[0][1]
    rows = {k: [r for _, r in streams[k]] for k in keys}
    n = len(keys)
    alone = {k: len(meshopt.encode_rows(np.concatenate(rows[k]))) for k in keys}
    plain = {k: sum(r.nbytes for r in rows[k]) for k in keys}
    # each stream on its own: compressed unless plain is strictly smaller
    single = [([k], None if plain[k] < alone[k] else k[0]) for k in keys]
    single_cost = sum(min(plain[k], alone[k]) for k in keys)
    if n == 1 or filt not in REGROUP or n > MERGE_STREAMS:
        return single
    # every grouping: cost of a subset as one group (plain, or compressed at the best of its strides), then the
    # cheapest partition of all streams into such groups
    best_of: dict[int, tuple[int, int | None]] = {}
    for mask in range(1, 1 << n):
        members = [keys[i] for i in range(n) if mask >> i & 1]
        if len(members) == 1:
            k = members[0]
            best_of[mask] = (alone[k], k[0]) if alone[k] <= plain[k] else (plain[k], None)
            continue
        parts = [r for k in members for r in rows[k]]
        best: tuple[int, int | None] = (sum(plain[k] for k in members), None)
        for stride in sorted({k[0] for k in members}):
            size = len(meshopt.encode_rows(_as_stride(parts, stride)))
            if size < best[0]:
                best = (size, stride)
        best_of[mask] = best
    full = (1 << n) - 1
    cost: dict[int, tuple[int, list[int]]] = {0: (0, [])}
    for mask in range(1, full + 1):
        low = mask & -mask
        choice: tuple[int, list[int]] | None = None
        sub = mask
        while sub:
            if sub & low:
                got = best_of[sub][0] + cost[mask ^ sub][0]
                if choice is None or got < choice[0]:
                    choice = (got, [sub] + cost[mask ^ sub][1])
            sub = (sub - 1) & mask
        assert choice is not None
        cost[mask] = choice
    total, blocks = cost[full]
    if total >= single_cost:
        return single
    out = []
    for mask in sorted(blocks, key=lambda m: m & -m):
        members = [keys[i] for i in range(n) if mask >> i & 1]
        out.append((members, best_of[mask][1]))
    return out


def compress_streams(
    streams: dict[Stream, list[tuple[dict, np.ndarray]]], add: Callable[[bytes], int], first_view: int
) -> list[dict]:
    """The bufferViews of the writer's streams (per (byteStride, filter), the parts going into it, as rows), in a
    fixed order: per filter the groups :func:`_grouping` chooses, each compressed as one EXT_meshopt_compression
    bufferView, then one plain bufferView holding the parts stored plain (their decoded bytes). The parts'
    bufferView and byteOffset are set (offsets into the decoded view); the bytes go to ``add``, which stores them
    in the output buffer 4-byte aligned and returns their offset. A plain view's ``byteOffset`` is that offset
    (its ``buffer`` -1: the output buffer); a compressed view's ``buffer`` and ``byteOffset`` (in the placeholder
    buffer) are set by :func:`add_placeholder`."""
    from kfusd.io import meshopt

    by_filter: dict[str, list[Stream]] = {}
    for key in sorted(streams):
        by_filter.setdefault(key[1], []).append(key)
    groups: list[tuple[list[Stream], int | None]] = []
    for keys in by_filter.values():
        groups += _grouping(keys, streams)
    groups.sort(key=lambda g: g[0][0])  # the streams' order, as each compressed on its own
    out: list[dict] = []
    plain: list[tuple[dict, np.ndarray, str]] = []
    for members, stride in groups:
        parts = [(part, r) for k in members for part, r in streams[k]]
        filt = members[0][1]
        if stride is None:
            plain += [(part, r, filt) for part, r in parts]
            continue
        rows = _as_stride([r for _, r in parts], stride)
        offset = 0
        for part, r in parts:
            part["bufferView"] = first_view + len(out)
            part["byteOffset"] = offset
            offset += r.nbytes
        data = meshopt.encode_rows(rows)
        start = add(data)
        ext = meshopt.extension_for(0, start, len(data), len(rows), stride, filt)
        out.append({"buffer": -1, "byteLength": rows.nbytes, "extensions": {MESHOPT: ext}})
    if plain:
        chunks = []
        offset = 0
        for part, r, filt in plain:
            part["bufferView"] = first_view + len(out)
            part["byteOffset"] = offset
            data = r.tobytes() if filt == "NONE" else meshopt.decode_rows(r, filt).tobytes()
            chunks.append(data)
            offset += len(data)
        start = add(b"".join(chunks))
        out.append({"buffer": -1, "byteOffset": start, "byteLength": offset})
    return out


def add_placeholder(doc: dict, views: list[dict]) -> None:
    """The buffer the compressed views among ``views`` decode into (no data: ``fallback``), those views placed in
    it, and the extension declared used and required; nothing when none of ``views`` is compressed."""
    compressed = [v for v in views if MESHOPT in (v.get("extensions") or {})]
    if not compressed:
        return
    buffers = doc.setdefault("buffers", [])
    offset = 0
    for view in compressed:
        view["buffer"] = len(buffers)
        view["byteOffset"] = offset
        offset += view["byteLength"] + (-view["byteLength"] % ALIGN)
    buffers.append({"byteLength": offset, "extensions": {MESHOPT: {"fallback": True}}})
    for key in ("extensionsUsed", "extensionsRequired"):
        names = doc.setdefault(key, [])
        if MESHOPT not in names:
            names.append(MESHOPT)
