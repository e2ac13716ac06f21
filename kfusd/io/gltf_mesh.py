"""Read what a glTF viewer draws into :class:`kfusd.mesh.MeshSet`: skins, vertex positions, morph targets.

Read-only, beside :mod:`kfusd.io.gltf_read` (the container and the node order) and
:mod:`kfusd.io.gltf_accessors` (accessor decoding, dequantization of KHR_mesh_quantization and normalized
attributes, sparse accessors). One :class:`~kfusd.mesh.Mesh` per primitive of every node with a ``mesh``; joint
indices are the reader's joint order (:func:`kfusd.io.gltf_read.node_forest`), the same for every clip.

What the spec and three.js r187 do, and this reader follows:

- A skinned primitive (its node has ``skin``) ignores its node's transform: vertex = sum_i w_i * jointWorld_i *
  inverseBind_i * p. Missing ``inverseBindMatrices`` are identities.
- Weights: every ``JOINTS_n``/``WEIGHTS_n`` set is read (three.js plays only set 0; a note says so when a file
  has more); each vertex's weights are divided by their sum (three.js ``normalizeSkinWeights``; all-zero gives
  weight 1 to the first influence) and, for normalized-integer weights, rounded back to the stored type as
  three.js writes them into the attribute.
- Morph targets: ``POSITION`` deltas (a target without one moves nothing); default weights are the node's
  ``weights``, else the mesh's, else 0.

Not readable, noted in ``MeshSet.notes`` (the set is then ``complete=False`` and a bound falls back):
KHR_draco_mesh_compression primitives, EXT_meshopt_compression data where PyPI ``meshopt`` (``kfusd[web]``) is not
installed (with it, compressed views are decoded as the animation's are), and undecodable accessors.
EXT_mesh_gpu_instancing nodes are read as one instance (noted).
"""

from __future__ import annotations

import numpy as np

from kfusd.io.gltf_accessors import (
    DRACO,
    INSTANCING,
    MESHOPT,
    AccessorError,
    DecodeBudget,
    accessor_format,
    dequantize,
    extension_object,
    read_accessor_raw,
)
from kfusd.io.gltf_read import Container, load_container, node_forest
from kfusd.mesh import Mesh, MeshSet, Morph, Skin


class _Unreadable(Exception):
    """A primitive this reader cannot decode; the message says why."""


def _accessor(container: Container, index: object, what: str) -> tuple[np.ndarray, bool, np.dtype]:
    """(float64 values (count, components), normalized flag, stored dtype) of an accessor."""
    doc = container.doc
    try:
        fmt = accessor_format(doc, index)  # type: ignore[arg-type]
        acc = doc["accessors"][index]
        views = [acc.get("bufferView")]
        sparse = acc.get("sparse")
        if isinstance(sparse, dict):
            views += [(sparse.get("indices") or {}).get("bufferView"), (sparse.get("values") or {}).get("bufferView")]
        compressed = [
            v
            for v in views
            if isinstance(v, int) and extension_object((doc.get("bufferViews") or [])[v], MESHOPT) is not None
        ]
        if compressed:
            # gltfpack -c and gltf-transform meshopt outputs: decoded by meshoptimizer's own codec (kfusd[web]),
            # as the animation data is; without it the meshes are not bounded (noted)
            from kfusd.io import meshopt

            if not meshopt.available():
                raise _Unreadable(
                    f"{what} is {MESHOPT}-compressed (bufferView {compressed[0]}; pip install 'kfusd[web]')"
                )
            DecodeBudget().charge(fmt.count * fmt.components, what)
            raw = meshopt.read_accessor_raw(doc, container.buffers, index)  # type: ignore[arg-type]
        else:
            raw = read_accessor_raw(doc, container.buffers, index)  # type: ignore[arg-type]
    except (AccessorError, IndexError, TypeError) as e:
        raise _Unreadable(f"{what}: {e}") from None
    return dequantize(raw, fmt.normalized), fmt.normalized, raw.dtype


def client_weights(weights: np.ndarray, normalized_dtype: np.dtype | None = None) -> np.ndarray:
    """Skin weights (V, I) as three.js plays them: divided by their sum (Manhattan length), all-zero rows set to
    (1, 0, ...); with ``normalized_dtype`` (an integer dtype) rounded back to it as three.js's
    ``BufferAttribute.setXYZW`` does (``Math.round(w * max)``)."""
    w = np.asarray(weights, dtype=np.float64)
    total = np.sum(np.abs(w), axis=1)
    out = np.zeros_like(w)
    ok = total > 0
    out[ok] = w[ok] / total[ok, None]
    out[~ok, 0] = 1.0
    if normalized_dtype is not None and np.dtype(normalized_dtype).kind in "iu":
        top = float(np.iinfo(normalized_dtype).max)
        out = np.floor(out * top + 0.5) / top  # Math.round: half up
    return out


def _skin(container: Container, node_index: int, node_to_joint: dict[int, int]) -> tuple:
    """(joint indices (S,), inverse bind matrices (S, 4, 4)) of a node's skin."""
    doc = container.doc
    skins = doc.get("skins") or []
    s = doc["nodes"][node_index].get("skin")
    if not isinstance(s, int) or not 0 <= s < len(skins):
        raise _Unreadable(f"skin index {s!r} out of range")
    skin = skins[s]
    joints = skin.get("joints")
    if not isinstance(joints, list) or not joints or not all(isinstance(j, int) and j in node_to_joint for j in joints):
        raise _Unreadable(f"skin {s}: joints are not node indices")
    ibm_index = skin.get("inverseBindMatrices")
    if ibm_index is None:
        ibm = np.tile(np.eye(4), (len(joints), 1, 1))
    else:
        values, _, _ = _accessor(container, ibm_index, f"skin {s} inverseBindMatrices")
        if values.shape != (len(joints), 16):
            raise _Unreadable(f"skin {s}: inverseBindMatrices holds {values.shape} values for {len(joints)} joints")
        ibm = values.reshape(-1, 4, 4).transpose(0, 2, 1)  # glTF matrices are column-major
    return np.array([node_to_joint[j] for j in joints], dtype=np.int64), ibm


def _sets(attributes: dict, prefix: str) -> list[int]:
    n = 0
    while f"{prefix}_{n}" in attributes:
        n += 1
    return list(range(n))


def _primitive(
    container: Container,
    node_index: int,
    mesh_index: int,
    p: int,
    prim: dict,
    joint: int,
    skin: tuple | None,
    notes: list[str],
) -> Mesh:
    doc = container.doc
    node = doc["nodes"][node_index]
    label = node.get("name") or f"node{node_index}"
    name = f"{label}/mesh{mesh_index}.{p}"
    if extension_object(prim, DRACO) is not None:
        raise _Unreadable(f"{name}: {DRACO}-compressed; kfusd cannot decode Draco")
    attributes = prim.get("attributes")
    if not isinstance(attributes, dict) or "POSITION" not in attributes:
        raise _Unreadable(f"{name}: no POSITION attribute")
    positions, _, _ = _accessor(container, attributes["POSITION"], f"{name} POSITION")
    if positions.shape[1] != 3 or not np.all(np.isfinite(positions)):
        raise _Unreadable(f"{name}: POSITION is not finite VEC3 data")
    v = len(positions)
    skin_obj = None
    if skin is not None:
        sets = _sets(attributes, "JOINTS")
        if not sets or _sets(attributes, "WEIGHTS") != sets:
            notes.append(f"{name}: skinned node without matching JOINTS_n/WEIGHTS_n; drawn unskinned by three.js")
        else:
            idx, wts, wdtype = [], [], None
            for n in sets:
                j, _, _ = _accessor(container, attributes[f"JOINTS_{n}"], f"{name} JOINTS_{n}")
                w, normalized, dtype = _accessor(container, attributes[f"WEIGHTS_{n}"], f"{name} WEIGHTS_{n}")
                if j.shape != (v, 4) or w.shape != (v, 4):
                    raise _Unreadable(f"{name}: JOINTS_{n}/WEIGHTS_{n} are not VEC4 per vertex")
                idx.append(j.astype(np.int64))
                wts.append(w)
                if n == 0 and normalized:
                    wdtype = dtype
            if len(sets) > 1:
                notes.append(f"{name}: {len(sets)} JOINTS/WEIGHTS sets; three.js plays only the first")
            indices = np.concatenate(idx, axis=1)
            joints, ibm = skin
            if indices.size and (indices.min() < 0 or indices.max() >= len(joints)):
                raise _Unreadable(f"{name}: a joint index is outside the skin's {len(joints)} joints")
            weights = client_weights(np.concatenate(wts, axis=1), wdtype if len(sets) == 1 else None)
            skin_obj = Skin(joints=joints, inverse_bind=ibm, indices=indices, weights=weights)
    morph = None
    targets = prim.get("targets")
    if isinstance(targets, list) and targets:
        deltas = np.zeros((len(targets), v, 3))
        for k, target in enumerate(targets):
            if isinstance(target, dict) and "POSITION" in target:
                d, _, _ = _accessor(container, target["POSITION"], f"{name} target {k} POSITION")
                if d.shape != (v, 3):
                    raise _Unreadable(f"{name}: target {k} POSITION has {d.shape} values for {v} vertices")
                deltas[k] = d
        mesh_weights = doc["meshes"][mesh_index].get("weights")
        defaults = node.get("weights", mesh_weights)
        defaults = np.asarray(defaults if isinstance(defaults, list) else [], dtype=np.float64)
        defaults = np.pad(defaults[: len(targets)], (0, max(0, len(targets) - len(defaults))))
        morph = Morph(deltas, joint, np.arange(len(targets), dtype=np.int64), defaults)
    node_joint = -1 if skin_obj is not None else joint
    key = f"{node_index}/{mesh_index}/{p}"
    return Mesh(name=name, positions=positions, node=node_joint, skin=skin_obj, morph=morph, key=key)


def read_meshes(container: Container) -> MeshSet:
    """Every primitive of every node with a mesh (see the module docstring), in node order."""
    doc = container.doc
    path = container.path
    order, _ = node_forest(path, doc)
    node_to_joint = {n: j for j, n in enumerate(order)}
    nodes = doc.get("nodes") or []
    meshes_json = doc.get("meshes") or []
    result = MeshSet(meshes=[], meters_per_unit=1.0)
    notes = result.notes
    for node_index in order:
        node = nodes[node_index]
        mesh_index = node.get("mesh")
        if mesh_index is None:
            continue
        label = node.get("name") or f"node{node_index}"
        if not isinstance(mesh_index, int) or not 0 <= mesh_index < len(meshes_json):
            notes.append(f"{label}: mesh index {mesh_index!r} out of range; not read")
            result.complete = False
            continue
        if extension_object(node, INSTANCING) is not None:
            notes.append(f"{label}: {INSTANCING}; only the untransformed instance is bounded")
        skin = None
        if node.get("skin") is not None:
            try:
                skin = _skin(container, node_index, node_to_joint)
            except _Unreadable as e:
                notes.append(f"{label}: {e}; its meshes are not bounded")
                result.complete = False
                continue
        prims = meshes_json[mesh_index].get("primitives")
        for p, prim in enumerate(prims if isinstance(prims, list) else []):
            try:
                if not isinstance(prim, dict):
                    raise _Unreadable(f"{label}/mesh{mesh_index}.{p} is not an object")
                joint = node_to_joint[node_index]
                result.meshes.append(_primitive(container, node_index, mesh_index, p, prim, joint, skin, notes))
            except _Unreadable as e:
                notes.append(f"{e}; not bounded (the bound falls back to joints and virtual points there)")
                result.complete = False
    return result


def read_gltf_meshes(path: object) -> MeshSet:
    """:func:`read_meshes` of the .glb / .gltf at ``path`` (InputError on a malformed container)."""
    from pathlib import Path

    return read_meshes(load_container(Path(str(path))))
