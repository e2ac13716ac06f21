"""glTF 2.0 reading: the container (.glb / .gltf + .bin / data URIs), safe buffer loading and the animations.

The JSON is parsed with :mod:`json` (key order and unknown fields kept for the writer); accessors are decoded by
:mod:`kfusd.io.gltf_accessors`. Every malformed input raises :class:`kfusd.errors.InputError` naming the file.
"""

from __future__ import annotations

import base64
import binascii
import functools
import json
import re
import struct
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from kfusd import limits, quat
from kfusd.errors import InputError
from kfusd.io.gltf_accessors import (
    FLOAT,
    MESHOPT,
    STORAGE_FORMATS,
    AccessorError,
    AccessorFormat,
    DecodeBudget,
    accessor_format,
    dequantize,
    is_meshopt_fallback,
    read_accessor_raw,
)
from kfusd.model import Animations, Clip, Interpolation, Joint, Kind, Skeleton, Storage, Track, checked_prior
from kfusd.provenance import gltf_digest, verified

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942

MAX_URI_LENGTH = 2048
"""Longest buffer URI (characters) kfusd resolves as a file name; data URIs are not limited by it."""

_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*:")
_PATH_KIND = {"translation": Kind.TRANSLATION, "rotation": Kind.ROTATION, "scale": Kind.SCALE, "weights": Kind.WEIGHTS}
OUTPUT_TYPE = {Kind.TRANSLATION: "VEC3", Kind.ROTATION: "VEC4", Kind.SCALE: "VEC3", Kind.WEIGHTS: "SCALAR"}
ALLOWED_STORAGE = {
    Kind.TRANSLATION: {Storage.FLOAT32},
    Kind.SCALE: {Storage.FLOAT32},
    Kind.ROTATION: {Storage.FLOAT32, Storage.INT8_NORM, Storage.UINT8_NORM, Storage.INT16_NORM, Storage.UINT16_NORM},
    Kind.WEIGHTS: {Storage.FLOAT32, Storage.INT8_NORM, Storage.UINT8_NORM, Storage.INT16_NORM, Storage.UINT16_NORM},
}
"""Output formats the glTF 2.0 spec allows per animated path (no extension widens them for animation)."""


@dataclass
class Container:
    """A loaded glTF file: parsed JSON, the bytes of every buffer (None for a meshopt fallback buffer)."""

    path: Path
    doc: dict
    buffers: list[bytes | None]
    binary: bool


@dataclass
class ChannelSource:
    """Where a track came from, and its keys exactly as stored, so the writer can keep untouched keys bit-exact."""

    animation: int
    channel: int
    sampler: int
    kind: Kind
    interpolation: Interpolation
    storage: Storage
    components: int
    times: np.ndarray
    """(N,) float64 key times (exact float32 values)."""
    raw: np.ndarray
    """(N, K, C) stored components per key; K = 3 (in-tangent, value, out-tangent) for CUBICSPLINE, else 1."""
    decoded: np.ndarray
    """(N, K, C) float64 as handed to the Track (dequantized; rotation values normalized where their length is off
    by more than the reader's tolerance, else as stored, so that storing them again gives the stored components)."""
    sparse_output: bool = False
    """The output accessor was sparse: the writer stores new output data sparse too where that is smaller."""


# --------------------------------------------------------------------------------------------- container


def load_container(path: str | Path) -> Container:
    """Read a .glb or .gltf and every buffer it uses. Raises InputError on anything malformed or unsafe."""
    path = Path(path)
    size = limits.check_file_size(path)
    suffix = path.suffix.lower()
    # a .gltf is all JSON; a GLB is read whole, then its chunks are copied out (JSON checked below)
    per_byte = limits.JSON_MEMORY_PER_BYTE if suffix == ".gltf" else 2
    limits.check_memory(path, size * per_byte, f"reading this {limits.format_bytes(size)} glTF")
    data = limits.read_regular_file(path)
    binary = suffix == ".glb" or (suffix != ".gltf" and data[:4] == GLB_MAGIC)
    if binary:
        json_bytes, bin_chunk = _parse_glb(path, data)
        needed = size * 2 + len(json_bytes) * limits.JSON_MEMORY_PER_BYTE
        limits.check_memory(path, needed, f"parsing this {limits.format_bytes(size)} GLB")
    else:
        json_bytes, bin_chunk = data, None
    return container_from_json(path, json_bytes, bin_chunk, binary)


def container_from_json(path: Path, json_bytes: bytes, bin_chunk: bytes | None, binary: bool) -> Container:
    """A container from glTF JSON text and an optional GLB BIN chunk; ``path`` names the asset (external
    buffers resolve beside it) and appears in errors."""
    doc = _parse_json(path, json_bytes)
    buffers = _load_buffers(path, doc, bin_chunk)
    return Container(path, doc, buffers, binary)


def _parse_glb(path: Path, data: bytes) -> tuple[bytes, bytes | None]:
    if len(data) < 12:
        raise InputError(path, f"not a GLB file: {len(data)} bytes is shorter than the 12-byte header")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != GLB_MAGIC:
        raise InputError(path, f"not a GLB file: magic {magic!r}, expected b'glTF'")
    if version != 2:
        raise InputError(path, f"GLB version {version} is not supported (only glTF 2.0)")
    if length > len(data):
        raise InputError(path, f"GLB is truncated: header says {length} bytes, file has {len(data)}")
    json_chunk = bin_chunk = None
    offset, index = 12, 0
    while offset < length:
        if offset + 8 > length:
            raise InputError(path, f"GLB is truncated: chunk header at byte {offset} runs past the end")
        chunk_length, chunk_type = struct.unpack_from("<II", data, offset)
        start, end = offset + 8, offset + 8 + chunk_length
        if end > length:
            raise InputError(path, f"GLB is truncated: chunk {index} needs {end} bytes, file has {length}")
        if index == 0:
            if chunk_type != CHUNK_JSON:
                raise InputError(path, "GLB's first chunk is not JSON")
            json_chunk = data[start:end]
        elif chunk_type == CHUNK_BIN and bin_chunk is None:
            if index != 1:
                raise InputError(path, "GLB's BIN chunk must directly follow the JSON chunk")
            bin_chunk = data[start:end]
        offset, index = end, index + 1
    if json_chunk is None:
        raise InputError(path, "GLB has no JSON chunk")
    return json_chunk, bin_chunk


def _reject_constant(name: str) -> None:
    raise ValueError(f"{name} is not valid JSON")


MAX_JSON_DEPTH = 128
"""Deepest nesting of arrays and objects kfusd accepts in glTF JSON (a real glTF nests about 8 deep; 700-deep
``extras`` made the writer's recursive copies fail)."""

_SURROGATE = re.compile("[\ud800-\udfff]")


def _finite_float(text: str) -> float:
    value = float(text)
    if value in (float("inf"), float("-inf")):
        raise ValueError(f"the number {text[:40]} does not fit a 64-bit float")
    return value


def _check_json_tree(path: Path, doc: object) -> None:
    """InputError for nesting deeper than :data:`MAX_JSON_DEPTH` or a string holding a lone surrogate (``"\\ud800"``
    is valid JSON but not Unicode text: it cannot be written back as UTF-8). Iterative: no recursion limit."""
    stack: list[tuple[object, int]] = [(doc, 1)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict):
            items = list(node.items())
            for k, _ in items:
                if _SURROGATE.search(k):
                    shown = k.encode("utf-8", "backslashreplace")[:60].decode("ascii", "replace")
                    raise InputError(path, f'glTF JSON key "{shown}" holds a lone surrogate (not Unicode text)')
            children = [v for _, v in items]
        elif isinstance(node, list):
            children = node
        else:
            if isinstance(node, str) and _SURROGATE.search(node):
                shown = node.encode("utf-8", "backslashreplace")[:60].decode("ascii", "replace")
                raise InputError(path, f'glTF JSON string "{shown}" holds a lone surrogate (not Unicode text)')
            continue
        if depth > MAX_JSON_DEPTH:
            raise InputError(path, f"glTF JSON nests deeper than {MAX_JSON_DEPTH} levels")
        stack.extend((c, depth + 1) for c in children if isinstance(c, (dict, list, str)))


def _parse_json(path: Path, raw: bytes) -> dict:
    try:
        text = bytes(raw).decode("utf-8-sig").rstrip(" \t\r\n\0")
        doc = json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
    except UnicodeDecodeError:
        raise InputError(path, "glTF JSON is not UTF-8 text") from None
    except (ValueError, RecursionError) as e:
        raise InputError(path, f"invalid glTF JSON: {str(e)[:200]}") from None
    _check_json_tree(path, doc)
    if not isinstance(doc, dict):
        raise InputError(path, "glTF JSON is not an object")
    asset = doc.get("asset")
    version = asset.get("version") if isinstance(asset, dict) else None
    if not isinstance(version, str) or not version.startswith("2."):
        raise InputError(path, f"not a glTF 2.0 asset (asset.version {version!r})")
    for key in ("accessors", "bufferViews", "buffers", "nodes", "animations", "meshes", "skins", "scenes"):
        if key in doc and not (isinstance(doc[key], list) and all(isinstance(x, dict) for x in doc[key])):
            raise InputError(path, f"glTF '{key}' is not an array of objects")
    return doc


def resolve_relative_uri(path: Path, uri: str, what: str) -> Path:
    """The file a relative URI names, refusing anything that could leave the asset's folder or the disk."""
    if _SCHEME.match(uri):
        raise InputError(path, f"{what}: URI {uri[:60]!r} has a scheme; only relative file names are allowed")
    rel = urllib.parse.unquote(uri)
    if not rel or rel.startswith(("/", "\\")) or "\\" in rel or "\0" in rel or _SCHEME.match(rel):
        raise InputError(path, f"{what}: URI {uri[:60]!r} is not a relative file name inside the asset's folder")
    if ".." in PurePosixPath(rel).parts:
        raise InputError(path, f"{what}: URI {uri[:60]!r} points outside the asset's folder")
    if len(uri) > MAX_URI_LENGTH:
        raise InputError(path, f"{what}: URI of {len(uri)} characters is longer than {MAX_URI_LENGTH}")
    try:
        base = path.parent.resolve()
        target = (base / rel).resolve()
    except (OSError, RuntimeError, ValueError) as e:  # a symlink loop, a name too long for the file system
        why = "a symlink loop" if isinstance(e, RuntimeError) else (getattr(e, "strerror", None) or str(e))
        raise InputError(path, f"{what}: URI {uri[:60]!r} cannot be resolved ({why})") from None
    if not target.is_relative_to(base):
        raise InputError(path, f"{what}: URI {uri[:60]!r} resolves outside the asset's folder")
    return target


def decode_data_uri(path: Path, uri: str, what: str) -> bytes:
    """Bytes of a base64 data URI (application/octet-stream or application/gltf-buffer)."""
    header, sep, payload = uri.partition(",")
    if not sep or not header.endswith(";base64"):
        raise InputError(path, f"{what}: data URI is not base64-encoded")
    mime = header[len("data:") : -len(";base64")]
    if mime not in ("application/octet-stream", "application/gltf-buffer", ""):
        raise InputError(path, f"{what}: data URI MIME type {mime!r} is not a glTF buffer type")
    try:
        return base64.b64decode(payload, validate=True)
    except (binascii.Error, ValueError):
        raise InputError(path, f"{what}: data URI holds invalid base64") from None


def _load_buffers(path: Path, doc: dict, bin_chunk: bytes | None) -> list[bytes | None]:
    out: list[bytes | None] = []
    for i, buffer in enumerate(doc.get("buffers") or []):
        what = f"buffer {i}"
        length = buffer.get("byteLength")
        if not isinstance(length, int) or isinstance(length, bool) or length < 1:
            raise InputError(path, f"{what}: byteLength {length!r} is not a positive integer")
        uri = buffer.get("uri")
        if uri is None:
            if i == 0 and bin_chunk is not None:
                data = bin_chunk
            elif is_meshopt_fallback(buffer):
                out.append(None)
                continue
            elif i == 0 and path.suffix.lower() == ".glb":
                raise InputError(path, "GLB buffer 0 has no uri but the file has no BIN chunk")
            else:
                raise InputError(path, f"{what} has no uri")
        elif not isinstance(uri, str):
            raise InputError(path, f"{what}: uri is not a string")
        elif uri.startswith("data:"):
            data = decode_data_uri(path, uri, what)
        else:
            target = resolve_relative_uri(path, uri, what)
            if not target.exists():
                if is_meshopt_fallback(buffer):  # only loaders without meshopt support need it
                    out.append(None)
                    continue
                raise InputError(path, f"{what}: file {uri[:60]!r} not found beside the asset")
            name = f"file {uri[:60]!r}"
            try:
                size = limits.check_file_size(target, name)
                if size < length:
                    raise InputError(path, f"{what}: byteLength is {length} but only {size} bytes are present")
                limits.check_memory(path, length, f"reading {what} ({limits.format_bytes(length)})")
                data = limits.read_regular_file(target, name, length=length)  # only what byteLength declares
            except InputError as e:
                if e.path == str(path):
                    raise
                raise InputError(path, f"{what}: {e.problem}") from None
        if len(data) < length:
            raise InputError(path, f"{what}: byteLength is {length} but only {len(data)} bytes are present")
        out.append(data[:length] if len(data) > length else data)
    return out


# --------------------------------------------------------------------------------------------- skeleton


def node_forest(path: Path, doc: dict) -> tuple[list[int], list[int]]:
    """(order, parent) for every node: ``order`` lists node indices so parents precede children (depth first,
    roots and children in file order); ``parent[node]`` is the parent node or -1. Refuses cycles and
    nodes with two parents."""
    nodes = doc.get("nodes") or []
    parent = [-1] * len(nodes)
    for i, node in enumerate(nodes):
        children = node.get("children") or []
        if not isinstance(children, list):
            raise InputError(path, f"node {i}: children is not an array")
        for c in children:
            if not isinstance(c, int) or isinstance(c, bool) or not 0 <= c < len(nodes):
                raise InputError(path, f"node {i}: child index {c!r} out of range (there are {len(nodes)} nodes)")
            if c == i or parent[c] != -1:
                raise InputError(path, f"node {c} has more than one parent (or is its own child)")
            parent[c] = i
    order: list[int] = []
    for root in (i for i in range(len(nodes)) if parent[i] == -1):
        stack = [root]
        while stack:
            n = stack.pop()
            order.append(n)
            stack.extend(reversed(nodes[n].get("children") or []))
    if len(order) != len(nodes):
        raise InputError(path, "the node hierarchy contains a cycle")
    return order, parent


def _vector(path: Path, node: dict, index: int, key: str, size: int, default: list[float]) -> np.ndarray:
    if key not in node:  # the common case, without numpy's checks (a file may have 100k nodes)
        return np.array(default, dtype=np.float64)
    value = node[key]
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise InputError(path, f"node {index}: {key} is not {size} finite numbers")
    return arr


def rest_transform(path: Path, node: dict, index: int, notes: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rest translation, rotation (xyzw) and scale of a node; a ``matrix`` is decomposed (shear approximated)."""
    if "matrix" in node:
        m = _vector(path, node, index, "matrix", 16, []).reshape(4, 4).T  # glTF matrices are column-major
        linear = m[:3, :3]
        scale = np.linalg.norm(linear, axis=0)
        if np.linalg.det(linear) < 0:
            scale[0] = -scale[0]  # a mirror becomes a negative x scale
        u, _, vt = np.linalg.svd(linear / np.where(scale == 0, 1.0, scale))
        rotation = u @ vt  # the nearest rotation (exact unless there is shear)
        if np.linalg.det(rotation) < 0:
            rotation = np.eye(3)  # degenerate (zero scale)
        residual = np.abs(rotation * scale - linear).max()
        if residual > 1e-6 * max(1.0, float(np.abs(linear).max())) or np.abs(m[3] - [0, 0, 0, 1]).max() > 1e-9:
            notes.append(
                f"node {index} ({node.get('name', '')}): matrix has shear or projection; approximated as "
                f"translation * rotation * scale (max deviation {residual:.3g})"
            )
        return m[:3, 3].copy(), quat.from_matrix(rotation), scale
    t = _vector(path, node, index, "translation", 3, [0.0, 0.0, 0.0])
    r = _vector(path, node, index, "rotation", 4, [0.0, 0.0, 0.0, 1.0])
    s = _vector(path, node, index, "scale", 3, [1.0, 1.0, 1.0])
    norm = np.linalg.norm(r)
    if norm < 1e-8:
        raise InputError(path, f"node {index}: rotation is a zero quaternion")
    return t, r / norm, s


def morph_target_count(path: Path, doc: dict, node_index: int) -> int | None:
    """Number of morph targets of a node's mesh, or None when it has no mesh."""
    node = doc["nodes"][node_index]
    mesh_index = node.get("mesh")
    if mesh_index is None:
        return None
    meshes = doc.get("meshes") or []
    if not isinstance(mesh_index, int) or not 0 <= mesh_index < len(meshes):
        raise InputError(path, f"node {node_index}: mesh index {mesh_index!r} out of range")
    primitives = meshes[mesh_index].get("primitives")
    first = primitives[0] if isinstance(primitives, list) and primitives else None
    targets = first.get("targets") if isinstance(first, dict) else None
    return len(targets) if isinstance(targets, list) else 0


# --------------------------------------------------------------------------------------------- animations


def clip_names(doc: dict) -> list[str]:
    """One unique clip name per animation: its name, else "animation <i>"; repeats get "#<i>" appended."""
    names: list[str] = []
    for i, anim in enumerate(doc.get("animations") or []):
        name = anim.get("name")
        name = name if isinstance(name, str) and name else f"animation {i}"
        if name in names:
            name = f"{name}#{i}"
        names.append(name)
    return names


def _storage_name(fmt: AccessorFormat) -> str:
    return f"{fmt.type} componentType {fmt.component_type}{' normalized' if fmt.normalized else ''}"


def read_animations(container: Container) -> tuple[Animations, dict[tuple[str, str], ChannelSource]]:
    """Every glTF animation as a Clip over the whole node forest, and the source of each track by (clip, id)."""
    path, doc = container.path, container.doc
    notes: list[str] = []
    order, node_parent = node_forest(path, doc)
    node_to_joint = {n: j for j, n in enumerate(order)}
    nodes = doc.get("nodes") or []
    joints = []
    for n in order:
        t, r, s = rest_transform(path, nodes[n], n, notes)
        name = nodes[n].get("name")
        name = name if isinstance(name, str) and name else f"node{n}"
        parent = node_to_joint[node_parent[n]] if node_parent[n] >= 0 else -1
        joints.append(Joint(name, parent, t, r, s))
    skeleton = Skeleton(joints, meters_per_unit=1.0, up_axis="Y")

    clips: list[Clip] = []
    sources: dict[tuple[str, str], ChannelSource] = {}
    decoder = _Decoder(container)
    decoded_samplers: dict[tuple, tuple] = {}  # over the document: samplers sharing accessors share arrays
    for a, (anim, clip_name) in enumerate(zip(doc.get("animations") or [], clip_names(doc), strict=True)):
        samplers = anim.get("samplers") or []
        channels = anim.get("channels") or []
        if not isinstance(samplers, list) or not isinstance(channels, list):
            raise InputError(path, f"animation {a} ({clip_name}): samplers/channels are not arrays")
        label = f"animation {a}" + (f" ({anim['name']})" if isinstance(anim.get("name"), str) else "")
        tracks: list[Track] = []
        seen_targets: set[tuple[int, str]] = set()
        twice: list[tuple[int, int, str]] = []  # (channel, node, path) of targets an earlier channel animates
        for c, channel in enumerate(channels):
            if not isinstance(channel, dict):
                raise InputError(path, f"{label} channel {c} is not an object")
            s = channel.get("sampler")
            if not isinstance(s, int) or isinstance(s, bool) or not 0 <= s < len(samplers):
                raise InputError(path, f"{label} channel {c}: sampler {s!r} out of range ({len(samplers)})")
            target = channel.get("target")
            if not isinstance(target, dict):
                raise InputError(path, f"{label} channel {c}: target is not an object")
            node_index, target_path = target.get("node"), target.get("path")
            if not isinstance(target_path, str):
                raise InputError(path, f"{label} channel {c}: target path {target_path!r} is not a string")
            if node_index is None or target_path not in _PATH_KIND:
                why = "KHR_animation_pointer" if target_path == "pointer" else f"path {target_path!r}"
                if node_index is None and target_path in _PATH_KIND:
                    why = "no target node"
                notes.append(f"{label} channel {c}: {why} is not reduced; left untouched")
                continue
            if not isinstance(node_index, int) or isinstance(node_index, bool) or not 0 <= node_index < len(nodes):
                raise InputError(path, f"{label} channel {c}: target node {node_index!r} out of range")
            kind = _PATH_KIND[target_path]
            if (node_index, target_path) in seen_targets:
                twice.append((c, node_index, target_path))
            seen_targets.add((node_index, target_path))
            if kind == Kind.WEIGHTS:
                targets = morph_target_count(path, doc, node_index)
                if not targets:
                    raise InputError(path, f"{label} channel {c}: weights target node {node_index} has no morph target")
                components = targets
            else:
                components = kind.components or 0
            key = (*_sampler_key(samplers[s], a, s), kind, components)
            if key not in decoded_samplers:
                decoded_samplers[key] = _read_sampler(container, decoder, a, label, s, kind, components, notes)
            interp, times, raw, decoded, storage = decoded_samplers[key]
            track_id = f"anim{a}/ch{c}"
            cubic = interp == Interpolation.CUBICSPLINE
            tracks.append(
                Track(
                    id=track_id,
                    joint=node_to_joint[node_index],
                    kind=kind,
                    times=times,
                    values=decoded[:, 1 if cubic else 0],
                    interpolation=interp,
                    group=f"anim{a}/s{s}",
                    in_tangents=decoded[:, 0] if cubic else None,
                    out_tangents=decoded[:, 2] if cubic else None,
                    storage=storage,
                )
            )
            output = doc["accessors"][doc["animations"][a]["samplers"][s]["output"]]
            sources[(clip_name, track_id)] = ChannelSource(
                a, c, s, kind, interp, storage, components, times, raw, decoded, "sparse" in output
            )
        if twice:  # one note, however many (a crafted file: 200k channels on one node made 200k warnings)
            c, n, what = twice[0]
            more = f"; {len(twice) - 1} more channel(s) of it repeat a target" if len(twice) > 1 else ""
            notes.append(f"{label} channel {c}: node {n} {what} is animated twice (glTF forbids it){more}")
        used = [sources[(clip_name, t.id)] for t in tracks]
        prior = read_prior(anim, label, notes, functools.partial(played_digest, anim, used), f"{path}: {label}")
        clips.append(Clip(clip_name, skeleton, tracks, prior=prior))
    animations = Animations(clips, source=str(path), format="gltf", notes=notes)
    return animations, sources


def read_prior(
    anim: dict, label: str, notes: list[str], digest: Callable[[], str] | None = None, where: str | None = None
) -> dict | None:
    """The provenance an earlier kfusd run left on an animation (``extras.kfusd``, see
    :func:`kfusd.model.checked_prior`), or None; a malformed one is ignored with a note. With ``digest`` (the
    animation's :func:`played_digest`, computed only when there is a provenance), one whose ``keys_sha256``
    does not match is dropped with a warning naming ``where`` (see :func:`kfusd.provenance.verified`)."""
    extras = anim.get("extras")
    if not isinstance(extras, dict) or "kfusd" not in extras:
        return None
    try:
        prior = checked_prior(extras["kfusd"])
    except ValueError as e:
        notes.append(f"{label}: extras.kfusd ignored ({e}); reduced as if kfusd had not thinned it before")
        return None
    return prior if digest is None else verified(prior, digest(), f"{where or label}: extras.kfusd", notes)


def played_digest(anim: dict, used: list[ChannelSource]) -> str:
    """:func:`kfusd.provenance.gltf_digest` of the channels read from ``anim``: the keys as stored, decoded as a
    player decodes them (rotations not normalized)."""
    channels = anim["channels"]
    return gltf_digest(
        (
            channels[s.channel]["target"]["node"],
            channels[s.channel]["target"]["path"],
            s.interpolation.value,
            s.times,
            dequantize(s.raw, STORAGE_FORMATS[s.storage][1]),
        )
        for s in used
    )


def _accessor_buffer_views(doc: dict, index: int) -> list[int]:
    acc = doc["accessors"][index]
    views = [acc.get("bufferView")]
    sparse = acc.get("sparse")
    if isinstance(sparse, dict):
        views += [(sparse.get("indices") or {}).get("bufferView"), (sparse.get("values") or {}).get("bufferView")]
    return [v for v in views if isinstance(v, int) and 0 <= v < len(doc.get("bufferViews") or [])]


def _sampler_key(sampler: object, a: int, s: int) -> tuple:
    """What a sampler's decoding depends on (its accessors and interpolation), so that samplers naming the same
    accessors are decoded once; a malformed sampler gets a key of its own (its error is raised when read)."""
    if isinstance(sampler, dict):
        parts = (sampler.get("input"), sampler.get("output"), sampler.get("interpolation", "LINEAR"))
        if all(isinstance(p, (int, str)) and not isinstance(p, bool) for p in parts):
            return ("shared", *parts)
    return ("own", a, s)


class _Decoder:
    """Decodes each accessor of a container once, charging every decoding to one cumulative budget."""

    def __init__(self, container: Container) -> None:
        self.container = container
        self.budget = DecodeBudget()
        self.cache: dict[int, tuple[AccessorFormat, np.ndarray]] = {}

    def decode(self, index: object, label: str) -> tuple[AccessorFormat, np.ndarray]:
        if isinstance(index, int) and not isinstance(index, bool) and index in self.cache:
            return self.cache[index]
        result = _decode(self.container, index, label, self.budget)  # type: ignore[arg-type]
        self.cache[index] = result  # type: ignore[index]
        return result


def _decode(
    container: Container, index: int, label: str, budget: DecodeBudget | None = None
) -> tuple[AccessorFormat, np.ndarray]:
    doc = container.doc
    try:
        fmt = accessor_format(doc, index)
        # --- web (issue 18): EXT_meshopt_compression animation data is decoded by kfusd.io.meshopt ---
        views = _accessor_buffer_views(doc, index)
        if any(MESHOPT in (doc["bufferViews"][bv].get("extensions") or {}) for bv in views):
            from kfusd.io import meshopt  # optional dependency (kfusd[web])

            meshopt.require()
            if budget is not None:  # hostile (19.4): meshopt decodings count against the same budget
                budget.charge(fmt.count * fmt.components, f"accessor {index}")
            return fmt, meshopt.read_accessor_raw(doc, container.buffers, index)
        # --- end web ---
        return fmt, read_accessor_raw(doc, container.buffers, index, budget)
    except AccessorError as e:
        raise InputError(container.path, f"{label}: {e}") from None


def _read_sampler(
    container: Container,
    decoder: _Decoder,
    a: int,
    label: str,
    s: int,
    kind: Kind,
    components: int,
    notes: list[str],
) -> tuple[Interpolation, np.ndarray, np.ndarray, np.ndarray, Storage]:
    path = container.path
    sampler = container.doc["animations"][a]["samplers"][s]
    where = f"{label} sampler {s}"
    if not isinstance(sampler, dict):
        raise InputError(path, f"{where} is not an object")
    interp_name = sampler.get("interpolation", "LINEAR")
    try:
        interp = Interpolation(interp_name)
    except ValueError:
        raise InputError(path, f"{where}: unknown interpolation {interp_name!r}") from None
    in_fmt, times_raw = decoder.decode(sampler.get("input"), f"{where} input")
    if in_fmt.type != "SCALAR" or in_fmt.component_type != FLOAT:
        raise InputError(path, f"{where}: input accessor must be SCALAR float, got {_storage_name(in_fmt)}")
    times = dequantize(times_raw[:, 0], False)
    if not np.all(np.isfinite(times)):
        raise InputError(path, f"{where}: key times are not finite")
    if len(times) > 1 and not np.all(np.diff(times) > 0):
        bad = int(np.argmax(np.diff(times) <= 0)) + 1
        raise InputError(path, f"{where}: key times are not strictly increasing (key {bad}: {times[bad]:g} s)")
    per_key = 3 if interp == Interpolation.CUBICSPLINE else 1
    if interp == Interpolation.CUBICSPLINE and len(times) < 2:
        raise InputError(path, f"{where}: CUBICSPLINE needs at least 2 keys (glTF 2.0 spec), this one has {len(times)}")
    try:
        out_fmt = accessor_format(container.doc, sampler.get("output"))
    except AccessorError as e:
        raise InputError(path, f"{where} output: {e}") from None
    storage = out_fmt.storage
    if out_fmt.type != OUTPUT_TYPE[kind] or storage not in ALLOWED_STORAGE[kind]:
        raise InputError(path, f"{where}: output {_storage_name(out_fmt)} is not allowed for {kind.value}")
    elements_per_key = per_key * (components if kind == Kind.WEIGHTS else 1)
    if out_fmt.count != len(times) * elements_per_key:
        raise InputError(
            path,
            f"{where}: output has {out_fmt.count} elements, expected {len(times)} keys x {elements_per_key}",
        )
    _, raw = decoder.decode(sampler["output"], f"{where} output")
    raw = raw.reshape(len(times), per_key, components)
    decoded = dequantize(raw, out_fmt.normalized)
    if not np.all(np.isfinite(decoded)):
        raise InputError(path, f"{where}: output values are not finite")
    if kind == Kind.ROTATION:
        values = decoded[:, per_key // 2]
        norms = np.linalg.norm(values, axis=-1)
        if np.any(norms < 1e-6):
            bad = int(np.argmax(norms < 1e-6))
            raise InputError(path, f"{where}: rotation key {bad} is a zero quaternion")
        deviation = float(np.abs(norms - 1.0).max())
        tolerance = 1e-5 if storage == Storage.FLOAT32 else 4.0 / np.iinfo(raw.dtype).max
        if deviation > tolerance:
            notes.append(f"{where}: rotation keys not unit length (max |len-1| {deviation:.3g}); normalized")
            decoded[:, per_key // 2] = values / norms[:, None]
        # within the tolerance the keys are kept as stored (every player of kfusd normalizes after playing): a
        # normalized copy re-encodes to other integers (a SHORT key of length 1 - 2e-5 rounds its w one step
        # off), so the metric measured integers the writer never writes (it keeps the stored ones: D9)
    return interp, times, raw, decoded, storage
