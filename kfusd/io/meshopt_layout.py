"""How the glTF writer lays out animation data as EXT_meshopt_compression bufferViews (the codec is
:mod:`kfusd.io.meshopt`): which parts share a compressed stream, in which order, and the placeholder buffer they
decode into."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from kfusd.io.gltf_accessors import COMPONENT_DTYPES, MESHOPT, TYPE_COMPONENTS

ALIGN = 4
"""Alignment of bufferViews in the placeholder buffer, bytes."""


def plain_rows(acc: dict, data: bytes) -> np.ndarray:
    """Accessor data as rows for a lossless ATTRIBUTES stream: one row per element where the element size is a
    multiple of 4 (up to 256 bytes), else rows of 4 bytes (zero-padded)."""
    ctype, atype = acc.get("componentType"), acc.get("type")
    element = COMPONENT_DTYPES[ctype].itemsize * TYPE_COMPONENTS[atype] if ctype in COMPONENT_DTYPES else 4
    stride = element if element % 4 == 0 and element <= 256 and len(data) % element == 0 else 4
    padded = data + b"\0" * (-len(data) % stride)
    return np.frombuffer(padded, dtype=np.uint8).reshape(-1, stride)


def compress_streams(
    streams: dict[tuple[int, str], list[tuple[dict, np.ndarray]]], add: Callable[[bytes], int], first_view: int
) -> list[dict]:
    """One EXT_meshopt_compression bufferView per (byteStride, filter) stream, in a fixed order: the parts'
    bufferView and byteOffset are set (offsets into the decoded view); the compressed bytes go to ``add``, which
    stores them in the output buffer 4-byte aligned and returns their offset. The views' ``buffer`` and
    ``byteOffset`` (in the placeholder buffer) are set by :func:`add_placeholder`."""
    from kfusd.io import meshopt

    out: list[dict] = []
    for (stride, filt), members in sorted(streams.items()):
        rows = np.concatenate([r for _, r in members])
        offset = 0
        for part, r in members:
            part["bufferView"] = first_view + len(out)
            part["byteOffset"] = offset
            offset += r.nbytes
        data = meshopt.encode_rows(rows)
        start = add(data)
        ext = meshopt.extension_for(0, start, len(data), len(rows), stride, filt)
        out.append({"buffer": -1, "byteLength": rows.nbytes, "extensions": {MESHOPT: ext}})
    return out


def add_placeholder(doc: dict, views: list[dict]) -> None:
    """The buffer the compressed views decode into (no data: ``fallback``), the views placed in it, and the
    extension declared used and required."""
    buffers = doc.setdefault("buffers", [])
    offset = 0
    for view in views:
        view["buffer"] = len(buffers)
        view["byteOffset"] = offset
        offset += view["byteLength"] + (-view["byteLength"] % ALIGN)
    buffers.append({"byteLength": offset, "extensions": {MESHOPT: {"fallback": True}}})
    for key in ("extensionsUsed", "extensionsRequired"):
        names = doc.setdefault(key, [])
        if MESHOPT not in names:
            names.append(MESHOPT)
