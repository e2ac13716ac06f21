""":func:`kfusd.compress.mesh_bound` says an unreadable skinned mesh was not read (qa D8, last paragraph).

A Draco-compressed skinned mesh is not in the mesh set kfusd reads (``MeshSet.complete`` False), so the clip
seemed to drive no mesh and the note said "(no mesh follows it)"; an incomplete set is now reported as such. The
rig is built here in the layout Draco files have (KHR_draco_mesh_compression required, the primitive's accessors
without bufferView, the compressed bytes in the extension's bufferView); kfusd refuses Draco before decoding, so
the bitstream is a placeholder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from builders.gltf import FLOAT, UNSIGNED_BYTE, rotation_rig

import kfusd

DRACO = "KHR_draco_mesh_compression"


def _rig(path: Path, mesh: bool) -> Path:
    t = np.arange(30) / 30.0
    b = rotation_rig(["root", "arm"], [-1, 0], [(0.5 * np.sin(3 * t), [0]), (0.8 * np.sin(2 * t), [1])], skin=True)
    if mesh:
        d = b.doc
        draco_view = b.view(b"DRACO" + bytes(27))  # placeholder bitstream: kfusd refuses before decoding
        position = {"componentType": FLOAT, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]}
        joints = {"componentType": UNSIGNED_BYTE, "count": 3, "type": "VEC4"}
        weights = {"componentType": FLOAT, "count": 3, "type": "VEC4"}
        first = len(d["accessors"])
        d["accessors"] += [position, joints, weights]
        names = ["POSITION", "JOINTS_0", "WEIGHTS_0"]
        attributes = {name: first + i for i, name in enumerate(names)}
        extension = {"bufferView": draco_view, "attributes": {name: i for i, name in enumerate(names)}}
        d["meshes"] = [{"primitives": [{"attributes": attributes, "extensions": {DRACO: extension}}]}]
        d["nodes"].append({"name": "skinned", "mesh": 0, "skin": 0})
        d["scenes"][0]["nodes"].append(len(d["nodes"]) - 1)
        d["extensionsUsed"] = d["extensionsRequired"] = [DRACO]
    return b.write(path)


def _bound_notes(src: Path, tmp: Path) -> list[str]:
    report = kfusd.compress_asset(src, tmp / f"{src.stem}.kf.glb", report=False)
    return [w["message"] for w in report.data["warnings"] if "bounds the joints and virtual points" in w["message"]]


def test_an_unread_skinned_mesh_is_not_called_no_mesh(tmp_path: Path) -> None:
    notes = _bound_notes(_rig(tmp_path / "draco.glb", mesh=True), tmp_path)
    assert len(notes) == 1, notes
    assert "not every mesh was read" in notes[0] and DRACO in notes[0], notes[0]
    assert "no mesh follows it" not in notes[0]


def test_a_rig_without_meshes_still_says_no_mesh_follows(tmp_path: Path) -> None:
    notes = _bound_notes(_rig(tmp_path / "bare.glb", mesh=False), tmp_path)
    assert len(notes) == 1 and "(no mesh follows it)" in notes[0], notes
