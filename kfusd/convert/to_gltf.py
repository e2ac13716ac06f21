"""Write a neutral :class:`~kfusd.model.Clip` as a new glTF 2.0 file: ``.glb``, or ``.gltf`` plus ``<stem>.bin``.

What is written:

- One node per joint (named after the joint; the part after the last "/" for USD joint paths), with the
  joint's rest translation/rotation/scale, parents before children. The scene's roots are the root joints.
- A skin over all joints: ``inverseBindMatrices`` (MAT4 float, column-major) are the inverses of the joints'
  rest world matrices; ``skeleton`` is the root joint when there is one root.
- With ``with_mesh`` (default): a skinned mesh "Bones" on its own root node, one thin octahedron per bone,
  each vertex bound to the bone's parent joint (JOINTS_0 UNSIGNED_BYTE, or UNSIGNED_SHORT above 256 joints;
  WEIGHTS_0 float, weight 1). Without it the file holds the skin and joints only ("bones only"; the
  validator lists the unused skin as an info).
- One animation named after the clip (with the clip's provenance ``Clip.prior`` in ``extras.kfusd``, as
  :mod:`kfusd.io.gltf_write` records it), one sampler per track (translation, rotation, scale), keeping the
  track's interpolation (LINEAR, STEP or CUBICSPLINE; a CUBICSPLINE track with a single key is written
  LINEAR). Input accessors are float32 seconds with min/max, shared between samplers whose float32 times
  are identical. Keys whose float32 times would not increase (closer than float32 resolution) are dropped,
  keeping the later key. Rotations are normalized before the float32 cast.
- Weights tracks (morph weights): only if the clip has any. Each gets its own node (a child of the track's
  joint, or a scene root for joint -1) with a one-triangle mesh holding one morph target per weight, so the
  ``weights`` channel has something to drive. A clip without weights gets no morph meshes.

Units and orientation: glTF is metres and Y-up. Lengths (rest translations and translation keys) are
multiplied by ``skeleton.meters_per_unit``, so a CMU BVH (0.05644 m per unit) comes out human-size. A Z-up
source (USD ``upAxis = "Z"``) is turned -90 degrees about X at its root joints (rest and keys) so it stands
up; nothing below the roots changes. A clip with negative key times is shifted so its first key is at 0 s
(glTF times cannot be negative).

The file's ``asset.generator`` is "kfusd <version>". Output is written atomically and is byte-identical for
identical input.
"""

from __future__ import annotations

import json
import urllib.parse
from dataclasses import replace
from pathlib import Path

import numpy as np

from kfusd import __version__
from kfusd.convert.regroup import regroup
from kfusd.convert.rig import bone_mesh, reorient, rest_world_matrices, scale_units, skeleton_size
from kfusd.errors import UsageError
from kfusd.io.atomic import write_bytes_atomic
from kfusd.io.gltf_write import to_glb
from kfusd.model import Clip, Interpolation, Kind, Track, checked_prior
from kfusd.provenance import DIGEST_KEY, gltf_digest

GLTF_EXTENSIONS = (".glb", ".gltf")

FLOAT, UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT = 5126, 5121, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
_PATH = {Kind.TRANSLATION: "translation", Kind.ROTATION: "rotation", Kind.SCALE: "scale", Kind.WEIGHTS: "weights"}
_TYPE = {1: "SCALAR", 3: "VEC3", 4: "VEC4", 16: "MAT4"}


class _Binary:
    """The one binary buffer: bufferViews at 4-byte aligned offsets, and their accessors."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.length = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, data: bytes, target: int | None = None) -> int:
        pad = -self.length % 4
        if pad:
            self.parts.append(b"\0" * pad)
            self.length += pad
        view: dict = {"buffer": 0, "byteOffset": self.length, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.parts.append(data)
        self.length += len(data)
        self.views.append(view)
        return len(self.views) - 1

    def accessor(
        self,
        array: np.ndarray,
        component_type: int,
        *,
        target: int | None = None,
        bounds: bool = False,
        type_: str | None = None,
    ) -> int:
        """Append ``array`` (count, components) as one accessor in its own bufferView."""
        dtype = {FLOAT: "<f4", UNSIGNED_BYTE: "<u1", UNSIGNED_SHORT: "<u2", UNSIGNED_INT: "<u4"}[component_type]
        a = np.ascontiguousarray(array, dtype=dtype)
        a2 = a.reshape(len(a), -1)
        acc: dict = {
            "bufferView": self.view(a.tobytes(), target),
            "componentType": component_type,
            "count": len(a2),
            "type": type_ or _TYPE[a2.shape[1]],
        }
        if bounds:
            conv = float if component_type == FLOAT else int
            acc["min"] = [conv(x) for x in a2.min(axis=0)]
            acc["max"] = [conv(x) for x in a2.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def blob(self) -> bytes:
        data = b"".join(self.parts)
        return data + b"\0" * (-len(data) % 4)


def write_gltf(clip: Clip, dest: str | Path, *, with_mesh: bool = True) -> None:
    """Write ``clip`` to ``dest`` (.glb, or .gltf with ``<stem>.bin`` beside it); see the module docstring.

    Raises UsageError for another extension.
    """
    dest = Path(dest)
    ext = dest.suffix.lower()
    if ext not in GLTF_EXTENSIONS:
        raise UsageError(dest, "not a glTF file name: expected .glb or .gltf")
    doc, blob = build_document(clip, with_mesh=with_mesh)
    if ext == ".glb":
        write_bytes_atomic(dest, to_glb(doc, blob))
        return
    if blob:
        bin_name = dest.stem + ".bin"
        doc["buffers"][0]["uri"] = urllib.parse.quote(bin_name)
        write_bytes_atomic(dest.with_name(bin_name), blob)
    write_bytes_atomic(dest, (json.dumps(doc, indent=1, ensure_ascii=False) + "\n").encode("utf-8"))


def prepare(clip: Clip) -> Clip:
    """The clip as glTF wants it: one group per track, metres (meters_per_unit 1), Y-up, no negative times."""
    clip = regroup(clip, "gltf")
    clip = scale_units(clip, clip.skeleton.meters_per_unit)
    clip = reorient(clip, "Y")
    if clip.tracks:
        first = min(float(t.times[0]) for t in clip.tracks)
        if first < 0:
            clip = clip.with_tracks([replace(t, times=t.times - first) for t in clip.tracks])
    return clip


def build_document(clip: Clip, *, with_mesh: bool = True) -> tuple[dict, bytes]:
    """The glTF JSON (as a dict, without buffer URI) and the binary buffer for ``clip``."""
    clip = prepare(clip)
    skeleton = clip.skeleton
    binary = _Binary()
    nodes: list[dict] = []
    for joint in skeleton.joints:
        node: dict = {"name": joint.name.rsplit("/", 1)[-1] or joint.name}
        t = np.asarray(joint.translation, dtype=np.float64)
        r = np.asarray(joint.rotation, dtype=np.float64)
        r = r / np.linalg.norm(r)
        s = np.asarray(joint.scale, dtype=np.float64)
        if np.any(t != 0):
            node["translation"] = [float(x) for x in t]
        if np.any(r != [0.0, 0.0, 0.0, 1.0]):
            node["rotation"] = [float(x) for x in r]
        if np.any(s != 1):
            node["scale"] = [float(x) for x in s]
        nodes.append(node)
    for i, joint in enumerate(skeleton.joints):
        if joint.parent >= 0:
            nodes[joint.parent].setdefault("children", []).append(i)
    scene_nodes = [i for i, j in enumerate(skeleton.joints) if j.parent < 0]
    doc: dict = {"asset": {"version": "2.0", "generator": f"kfusd {__version__}"}, "scene": 0}
    meshes: list[dict] = []
    skins: list[dict] = []

    if len(skeleton):
        inverse_bind = np.linalg.inv(rest_world_matrices(skeleton))
        skin: dict = {
            "name": clip.name,
            "inverseBindMatrices": binary.accessor(np.swapaxes(inverse_bind, 1, 2).reshape(-1, 16), FLOAT),
            "joints": list(range(len(skeleton))),
        }
        if len(scene_nodes) == 1:
            skin["skeleton"] = scene_nodes[0]
        skins.append(skin)
        bones = bone_mesh(skeleton) if with_mesh else None
        if bones is not None and len(bones.points):
            joint_type = UNSIGNED_BYTE if len(skeleton) <= 256 else UNSIGNED_SHORT
            joints0 = np.zeros((len(bones.points), 4), dtype=np.int64)
            joints0[:, 0] = bones.joint_of_point
            weights0 = np.zeros((len(bones.points), 4))
            weights0[:, 0] = 1.0
            index_type = UNSIGNED_SHORT if len(bones.points) < 65535 else UNSIGNED_INT
            primitive = {
                "attributes": {
                    "POSITION": binary.accessor(bones.points, FLOAT, target=ARRAY_BUFFER, bounds=True),
                    "JOINTS_0": binary.accessor(joints0, joint_type, target=ARRAY_BUFFER),
                    "WEIGHTS_0": binary.accessor(weights0, FLOAT, target=ARRAY_BUFFER),
                },
                "indices": binary.accessor(
                    bones.triangles.reshape(-1, 1), index_type, target=ELEMENT_ARRAY_BUFFER, bounds=True
                ),
            }
            meshes.append({"name": "Bones", "primitives": [primitive]})
            nodes.append({"name": "Bones", "mesh": len(meshes) - 1, "skin": 0})
            scene_nodes.append(len(nodes) - 1)

    morph_node: dict[str, int] = {}
    size = skeleton_size(skeleton)
    for track in clip.tracks:
        if track.kind != Kind.WEIGHTS:
            continue
        meshes.append(_morph_mesh(binary, track, size))
        nodes.append({"name": f"{track.id} morph", "mesh": len(meshes) - 1})
        morph_node[track.id] = len(nodes) - 1
        if track.joint >= 0:
            nodes[track.joint].setdefault("children", []).append(len(nodes) - 1)
        else:
            scene_nodes.append(len(nodes) - 1)

    samplers: list[dict] = []
    channels: list[dict] = []
    played: list[tuple[int, str, str, np.ndarray, np.ndarray]] = []  # the keys as written, for the digest
    inputs: dict[bytes, int] = {}
    for track in clip.tracks:
        if track.kind == Kind.WEIGHTS:
            target_node = morph_node[track.id]
        elif track.joint >= 0:
            target_node = track.joint
        else:
            continue
        times, values, a, b, interpolation = _gltf_keys(track)
        key = times.tobytes()
        if key not in inputs:
            inputs[key] = binary.accessor(times.reshape(-1, 1), FLOAT, bounds=True)
        per_key = np.stack([a, values, b], axis=1) if interpolation == Interpolation.CUBICSPLINE else values[:, None]
        out = per_key.reshape(-1, values.shape[1])
        played.append((target_node, _PATH[track.kind], interpolation.value, times, per_key.astype("<f4")))
        if track.kind == Kind.WEIGHTS:
            out = out.reshape(-1, 1)
        samplers.append(
            {"input": inputs[key], "interpolation": interpolation.value, "output": binary.accessor(out, FLOAT)}
        )
        channels.append({"sampler": len(samplers) - 1, "target": {"node": target_node, "path": _PATH[track.kind]}})

    doc["scenes"] = [{"name": clip.name, "nodes": scene_nodes}]
    doc["nodes"] = nodes
    if meshes:
        doc["meshes"] = meshes
    if skins:
        doc["skins"] = skins
    if channels:
        animation: dict = {"name": clip.name, "samplers": samplers, "channels": channels}
        if clip.prior is not None:  # provenance, as the glTF adapter records it (kfusd.io.gltf_write)
            animation["extras"] = {"kfusd": {**checked_prior(clip.prior), DIGEST_KEY: gltf_digest(played)}}
        doc["animations"] = [animation]
    blob = binary.blob()
    if binary.accessors:
        doc["accessors"] = binary.accessors
        doc["bufferViews"] = binary.views
        doc["buffers"] = [{"byteLength": len(blob)}]
    return doc, blob


def _gltf_keys(track: Track) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, Interpolation]:
    """float32 times (strictly increasing), values and tangents of a track, and the interpolation to write."""
    t32 = track.times.astype(np.float32)
    keep = np.ones(len(t32), dtype=bool)
    keep[:-1] = t32[1:] > t32[:-1]  # float64 times increase, so float32 ones only tie: of tied keys keep the last
    values = track.values[keep]
    a = None if track.in_tangents is None else track.in_tangents[keep]
    b = None if track.out_tangents is None else track.out_tangents[keep]
    interpolation = track.interpolation
    if interpolation == Interpolation.CUBICSPLINE and int(keep.sum()) < 2:
        interpolation = Interpolation.LINEAR
    if track.kind == Kind.ROTATION:
        values = values / np.linalg.norm(values, axis=-1, keepdims=True)
    return t32[keep], values, a, b, interpolation


def _morph_mesh(binary: _Binary, track: Track, size: float) -> dict:
    """A one-triangle mesh with one morph target per weight of ``track`` (target k lifts a corner)."""
    edge = 0.05 * size
    points = np.array([[0.0, 0.0, 0.0], [edge, 0.0, 0.0], [0.0, 0.0, edge]])
    targets = []
    for k in range(track.components):
        delta = np.zeros((3, 3))
        delta[k % 3, 1] = edge * (1 + k // 3)
        targets.append({"POSITION": binary.accessor(delta, FLOAT, target=ARRAY_BUFFER, bounds=True)})
    primitive = {
        "attributes": {"POSITION": binary.accessor(points, FLOAT, target=ARRAY_BUFFER, bounds=True)},
        "targets": targets,
    }
    return {"name": f"{track.id} morph", "primitives": [primitive], "weights": [0.0] * track.components}
