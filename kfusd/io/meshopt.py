"""EXT_meshopt_compression bufferViews: encode and decode them with meshoptimizer's own codec (PyPI ``meshopt``).

No codec lives here: compression, decompression and the filters are meshoptimizer's (the binding vendors its
release 1.3 sources), the same code three.js runs as ``MeshoptDecoder``. This module only shapes the data and
checks what a file claims before anything is decoded.

- :func:`encode_rows` compresses rows (count x byteStride bytes) in ATTRIBUTES mode, :func:`decode_extension`
  decompresses a bufferView's extension object and checks ``byteLength``, ``count``, ``byteStride``, ``mode`` and
  ``filter`` against each other and the buffer (:class:`MeshoptError`, a one-line reason).
- Filters as glTF stores them: :func:`quaternion_rows` (unit quaternions -> 4 x int16 the accessor reads as
  normalized SHORT VEC4), :func:`exponential_rows` (floats -> int32 the accessor reads as FLOAT), each with a bit
  depth; :func:`decode_rows` undoes a filter exactly as a client does (meshoptimizer's decoder).
- :func:`read_accessor_raw` reads an accessor whose bufferViews are compressed (the glTF reader calls it).

The binding is an optional dependency (``pip install kfusd[web]``); :func:`require` says how to get it.
"""

from __future__ import annotations

import base64
from collections import OrderedDict
from typing import Any

import numpy as np

from kfusd.io.gltf_accessors import MESHOPT, AccessorError, extension_object
from kfusd.io.gltf_accessors import read_accessor_raw as _read_plain

MODES = ("ATTRIBUTES", "TRIANGLES", "INDICES")
FILTERS = ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL")
"""Filters of EXT_meshopt_compression (COLOR belongs to KHR_meshopt_compression only)."""

MAX_DECODED_BYTES = 1 << 30
"""Largest decoded bufferView accepted (1 GiB): count x byteStride is checked before anything is allocated."""

_CACHE_VIEWS = 16
"""Decoded bufferViews kept per process (a gltfpack file puts every animation accessor of a kind in one view)."""
_cache: OrderedDict[tuple, bytes] = OrderedDict()


class MeshoptError(AccessorError):
    """Compressed data that does not decode to what the file says it holds; the message says which."""


def require() -> Any:
    """The ``meshopt`` module, or a UsageError telling how to install it."""
    try:
        import meshopt
    except ImportError:
        from kfusd.errors import UsageError

        raise UsageError(
            None, f"{MESHOPT} needs the meshopt package: pip install 'kfusd[web]' (Python 3.11 or later)"
        ) from None
    return meshopt


def available() -> bool:
    try:
        import meshopt  # noqa: F401
    except ImportError:
        return False
    return True


# --------------------------------------------------------------------------------------------- filters


def quaternion_rows(q: np.ndarray, bits: int) -> np.ndarray:
    """Unit quaternions (N, 4) xyzw through the QUATERNION filter at ``bits`` (4..16): (N, 8) uint8 rows."""
    mo = require()
    q = np.ascontiguousarray(q, dtype=np.float32).reshape(-1, 4)
    return np.asarray(mo.encode_filter_quat(q, 8, int(bits)), dtype=np.uint8).reshape(-1, 8)


def exponential_rows(values: np.ndarray, bits: int, mode: str = "Separate") -> np.ndarray:
    """Floats (N, K) through the EXPONENTIAL filter at ``bits`` of mantissa (1..24), exponents shared as ``mode``
    says ("Separate", "SharedVector", "SharedComponent"): (N, 4K) uint8 rows."""
    mo = require()
    values = np.ascontiguousarray(values, dtype=np.float32)
    values = values.reshape(len(values), -1)
    return np.asarray(mo.encode_filter_exp(values, int(bits), mode), dtype=np.uint8).reshape(len(values), -1)


def decode_rows(rows: np.ndarray, filter: str) -> np.ndarray:
    """What a client reads from filtered rows (N, stride) uint8: the decoder's own filter pass, run on the rows
    compressed and decompressed (lossless), so the result is exactly the client's."""
    mo = require()
    rows = np.ascontiguousarray(rows, dtype=np.uint8)
    count, stride = rows.shape
    data = mo.encode_gltf_buffer(rows, "ATTRIBUTES")
    return np.asarray(mo.decode_gltf_buffer(data, count, stride, "ATTRIBUTES", filter), dtype=np.uint8)


# --------------------------------------------------------------------------------------------- codec


def encode_rows(rows: np.ndarray) -> bytes:
    """Rows (count, byteStride) uint8, byteStride a multiple of 4 up to 256, compressed in ATTRIBUTES mode
    (bitstream version 0, the one EXT_meshopt_compression readers know)."""
    mo = require()
    rows = np.ascontiguousarray(rows, dtype=np.uint8)
    if rows.ndim != 2 or not rows.shape[0] or rows.shape[1] % 4 or not 4 <= rows.shape[1] <= 256:
        raise ValueError(f"ATTRIBUTES rows must be (count >= 1, stride 4..256 in fours), got {rows.shape}")
    return bytes(mo.encode_gltf_buffer(rows, "ATTRIBUTES", 0))


def extension_for(buffer: int, offset: int, compressed: int, count: int, stride: int, filter: str) -> dict:
    """The ``extensions.EXT_meshopt_compression`` object of an ATTRIBUTES bufferView."""
    ext: dict = {
        "buffer": buffer,
        "byteOffset": offset,
        "byteLength": compressed,
        "byteStride": stride,
        "mode": "ATTRIBUTES",
        "count": count,
    }
    if filter != "NONE":
        ext["filter"] = filter
    return ext


def _int(obj: dict, key: str, where: str, minimum: int, default: int | None = None) -> int:
    value = obj.get(key, default)
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise MeshoptError(f"{where}: {key} {value!r} is not an integer >= {minimum}")
    return value


def check_extension(view: dict, index: int) -> tuple[int, int, int, int, int, str, str]:
    """(buffer, byteOffset, byteLength, count, byteStride, mode, filter) of bufferView ``index``'s compressed data,
    each checked against the others and the bufferView (MeshoptError)."""
    where = f"bufferView {index} {MESHOPT}"
    ext = extension_object(view, MESHOPT)
    if ext is None:
        raise MeshoptError(f"{where}: missing")
    buffer = _int(ext, "buffer", where, 0)
    offset = _int(ext, "byteOffset", where, 0, 0)
    length = _int(ext, "byteLength", where, 1)
    count = _int(ext, "count", where, 1)
    stride = _int(ext, "byteStride", where, 1)
    mode = ext.get("mode")
    if mode not in MODES:
        raise MeshoptError(f"{where}: mode {mode!r} is not one of {', '.join(MODES)}")
    filt = ext.get("filter", "NONE")
    if filt not in FILTERS:
        raise MeshoptError(f"{where}: filter {filt!r} is not one of {', '.join(FILTERS)}")
    if mode == "ATTRIBUTES" and (stride % 4 or stride > 256):
        raise MeshoptError(f"{where}: ATTRIBUTES byteStride {stride} is not a multiple of 4 up to 256")
    if mode != "ATTRIBUTES" and stride not in (2, 4):
        raise MeshoptError(f"{where}: {mode} byteStride {stride} is not 2 or 4")
    if mode != "ATTRIBUTES" and filt != "NONE":
        raise MeshoptError(f"{where}: filter {filt} is only allowed in ATTRIBUTES mode")
    if mode == "TRIANGLES" and count % 3:
        raise MeshoptError(f"{where}: TRIANGLES count {count} is not a multiple of 3")
    need = {"OCTAHEDRAL": (4, 8), "QUATERNION": (8,)}.get(filt)
    if need is not None and stride not in need:
        raise MeshoptError(f"{where}: filter {filt} needs byteStride {' or '.join(map(str, need))}, got {stride}")
    if filt == "EXPONENTIAL" and stride % 4:
        raise MeshoptError(f"{where}: filter EXPONENTIAL needs a byteStride in fours, got {stride}")
    if count * stride > MAX_DECODED_BYTES:
        raise MeshoptError(f"{where}: count {count} x byteStride {stride} is implausibly large")
    view_length = view.get("byteLength")
    if view_length != count * stride:
        raise MeshoptError(
            f"{where}: count {count} x byteStride {stride} = {count * stride} bytes, but the bufferView's "
            f"byteLength is {view_length!r}"
        )
    return buffer, offset, length, count, stride, mode, filt


def decode_view(doc: dict, buffers: list[bytes | None], index: int) -> bytes:
    """The decoded bytes of compressed bufferView ``index`` (what a client reads), checked (MeshoptError).
    Decoded views are cached by their compressed bytes and parameters."""
    views = doc.get("bufferViews") or []
    if not isinstance(index, int) or not 0 <= index < len(views) or not isinstance(views[index], dict):
        raise MeshoptError(f"bufferView index {index!r} out of range")
    buffer, offset, length, count, stride, mode, filt = check_extension(views[index], index)
    where = f"bufferView {index} {MESHOPT}"
    if buffer >= len(buffers) or buffers[buffer] is None:
        raise MeshoptError(f"{where}: buffer {buffer} holds no data")
    data = buffers[buffer]
    assert data is not None
    if offset + length > len(data):
        raise MeshoptError(
            f"{where}: bytes {offset}..{offset + length} lie outside buffer {buffer} ({len(data)} bytes)"
        )
    compressed = bytes(data[offset : offset + length])
    key = (compressed, count, stride, mode, filt)
    if key in _cache:
        _cache.move_to_end(key)
        return _cache[key]
    mo = require()
    try:
        out = mo.decode_gltf_buffer(compressed, count, stride, mode, None if filt == "NONE" else filt)
    except (ValueError, RuntimeError) as e:
        raise MeshoptError(
            f"{where}: compressed data does not decode to {count} x {stride} bytes in {mode} mode ({e})"
        ) from None
    decoded = np.ascontiguousarray(out).view(np.uint8).tobytes()
    if len(decoded) != count * stride:
        raise MeshoptError(f"{where}: decoded {len(decoded)} bytes, expected {count * stride}")
    _cache[key] = decoded
    while len(_cache) > _CACHE_VIEWS:
        _cache.popitem(last=False)
    return decoded


def read_accessor_raw(doc: dict, buffers: list[bytes | None], index: int) -> np.ndarray:
    """Accessor ``index`` as stored (see :func:`kfusd.io.gltf_accessors.read_accessor_raw`), its compressed
    bufferViews decoded first: they are read from a copy of the document where each is a plain bufferView over
    its decoded bytes (byteStride as the plain view had it)."""
    accessors = doc.get("accessors") or []
    acc = accessors[index] if isinstance(index, int) and 0 <= index < len(accessors) else None
    if not isinstance(acc, dict):
        return _read_plain(doc, buffers, index)  # its error message
    views = list(doc.get("bufferViews") or [])
    extra = list(buffers)
    refs = [acc.get("bufferView")]
    sparse = acc.get("sparse")
    if isinstance(sparse, dict):
        refs += [
            (sparse.get(k) or {}).get("bufferView") for k in ("indices", "values") if isinstance(sparse.get(k), dict)
        ]
    for v in refs:
        if isinstance(v, int) and 0 <= v < len(views) and extension_object(views[v], MESHOPT) is not None:
            extra.append(decode_view(doc, buffers, v))
            plain = {"buffer": len(extra) - 1, "byteOffset": 0, "byteLength": len(extra[-1])}
            if views[v].get("byteStride") is not None:
                plain["byteStride"] = views[v]["byteStride"]
            views[v] = plain
    plain_doc = dict(
        doc, bufferViews=views, buffers=list(doc.get("buffers") or []) + [{}] * (len(extra) - len(buffers))
    )
    return _read_plain(plain_doc, extra, index)


def to_base64(data: bytes) -> str:
    """For node scripts and tests."""
    return base64.b64encode(data).decode("ascii")
